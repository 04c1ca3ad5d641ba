//! EnvSpec -> MJCF. The ant body is HIRO's (docs/reference.md#ant-body); the maze around it comes
//! from the spec's layout: walls, platforms, movable blocks, chasm.

use std::fmt::Write;

use shared::env::{AxisFreedom, BoxGeom, CellBox, EnvSpec, PHYSICS_TIMESTEP};

/// Capsule radius of every leg segment.
const LEG_RADIUS: f64 = 0.08;
/// Torso sphere radius.
const TORSO_RADIUS: f64 = 0.25;
/// In-plane extent (x = y, before quadrant signs) of hip link, thigh and shin.
const HIP_LINK: f64 = 0.2;
const THIGH: f64 = 0.2;
const SHIN: f64 = 0.4;
/// Hips rotate about z within ±HIP_RANGE degrees.
const HIP_RANGE: f64 = 30.0;
/// Ankle range magnitude, degrees.
const ANKLE_RANGE: (f64, f64) = (30.0, 70.0);
const MOTOR_RANGE: f64 = shared::env::ACTION_BOUND as f64;
const FLOOR_HALF_SIZE: f64 = 40.0;
/// Solver impedance of all geoms; HIRO stiffens contacts when a block can be pushed.
const SOLIMP_DEFAULT: &str = "0.8 0.8 0.01";
const SOLIMP_WITH_BLOCKS: &str = "0.995 0.995 0.01";

/// One leg: the quadrant signs of its direction and its ankle axis and range sign.
struct Leg {
    index: usize,
    sx: f64,
    sy: f64,
    ankle_axis: &'static str,
    /// +1: ankle range (30, 70); -1: (-70, -30).
    ankle_sign: f64,
}

const LEGS: [Leg; 4] = [
    Leg { index: 1, sx: 1.0, sy: 1.0, ankle_axis: "-1 1 0", ankle_sign: 1.0 },
    Leg { index: 2, sx: -1.0, sy: 1.0, ankle_axis: "1 1 0", ankle_sign: -1.0 },
    Leg { index: 3, sx: -1.0, sy: -1.0, ankle_axis: "-1 1 0", ankle_sign: -1.0 },
    Leg { index: 4, sx: 1.0, sy: -1.0, ankle_axis: "1 1 0", ankle_sign: 1.0 },
];

/// Motor order: hip4, ankle4, hip1, ankle1, hip2, ankle2, hip3, ankle3.
const MOTOR_LEG_ORDER: [usize; 4] = [4, 1, 2, 3];

/// Name of the wall geom of cell (row, col); tests and tools find walls by it.
pub fn wall_name(row: usize, col: usize) -> String {
    format!("wall_{row}_{col}")
}

pub fn platform_name(row: usize, col: usize) -> String {
    format!("platform_{row}_{col}")
}

pub fn block_name(row: usize, col: usize) -> String {
    format!("block_{row}_{col}")
}

pub const TORSO_BODY: &str = "torso";
/// The floor plane's geom.
pub const FLOOR_GEOM: &str = "floor";

fn vec3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// The complete model XML for one env.
pub fn model_xml(spec: &EnvSpec) -> String {
    let solimp = if spec.movable_blocks().is_empty() { SOLIMP_DEFAULT } else { SOLIMP_WITH_BLOCKS };
    let mut x = String::new();
    let w = &mut x;
    // writeln! into a String cannot fail.
    let _ = writeln!(w, r#"<mujoco model="{}">"#, spec.name);
    let _ = writeln!(w, r#"  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>"#);
    let _ = writeln!(w, r#"  <option timestep="{PHYSICS_TIMESTEP}" integrator="RK4"/>"#);
    let _ = writeln!(w, "  <default>");
    let _ = writeln!(w, r#"    <joint armature="1" damping="1" limited="true"/>"#);
    let _ = writeln!(
        w,
        r#"    <geom conaffinity="0" condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01" solref="0.02 1" solimp="{solimp}" rgba="0.8 0.6 0.4 1"/>"#
    );
    let _ = writeln!(w, "  </default>");
    let _ = writeln!(w, "  <worldbody>");
    let _ = writeln!(w, r#"    <light directional="true" diffuse="0.8 0.8 0.8" pos="0 0 100" dir="0 0 -1"/>"#);
    let _ = writeln!(
        w,
        r#"    <geom name="{FLOOR_GEOM}" type="plane" conaffinity="1" pos="0 0 0" size="{FLOOR_HALF_SIZE} {FLOOR_HALF_SIZE} {FLOOR_HALF_SIZE}" rgba="0.8 0.9 0.8 1"/>"#
    );
    write_ant(w, spec.torso_start_z());
    write_maze(w, spec);
    let _ = writeln!(w, "  </worldbody>");
    let _ = writeln!(w, "  <actuator>");
    for leg in MOTOR_LEG_ORDER {
        for joint in ["hip", "ankle"] {
            let _ = writeln!(
                w,
                r#"    <motor joint="{joint}_{leg}" gear="1" ctrllimited="true" ctrlrange="-{MOTOR_RANGE} {MOTOR_RANGE}"/>"#
            );
        }
    }
    let _ = writeln!(w, "  </actuator>");
    let _ = writeln!(w, "</mujoco>");
    x
}

/// The ant: a torso with a free joint and four legs of hip link, thigh, shin.
fn write_ant(w: &mut String, torso_z: f64) {
    let _ = writeln!(w, r#"    <body name="{TORSO_BODY}" pos="0 0 {torso_z}">"#);
    let _ = writeln!(w, r#"      <geom name="torso_geom" type="sphere" size="{TORSO_RADIUS}" pos="0 0 0"/>"#);
    let _ = writeln!(w, r#"      <joint name="root" type="free" armature="0" damping="0" limited="false" margin="0.01" pos="0 0 0"/>"#);
    for leg in &LEGS {
        let (i, sx, sy) = (leg.index, leg.sx, leg.sy);
        let seg = |len: f64| format!("0 0 0 {} {} 0", sx * len, sy * len);
        let (lo, hi) = if leg.ankle_sign > 0.0 { ANKLE_RANGE } else { (-ANKLE_RANGE.1, -ANKLE_RANGE.0) };
        let _ = writeln!(w, r#"      <body name="leg_{i}" pos="0 0 0">"#);
        let _ = writeln!(w, r#"        <geom name="hip_link_{i}" type="capsule" size="{LEG_RADIUS}" fromto="{}"/>"#, seg(HIP_LINK));
        let _ = writeln!(w, r#"        <body name="thigh_{i}" pos="{} {} 0">"#, sx * HIP_LINK, sy * HIP_LINK);
        let _ = writeln!(w, r#"          <joint name="hip_{i}" type="hinge" axis="0 0 1" pos="0 0 0" range="-{HIP_RANGE} {HIP_RANGE}"/>"#);
        let _ = writeln!(w, r#"          <geom name="thigh_{i}" type="capsule" size="{LEG_RADIUS}" fromto="{}"/>"#, seg(THIGH));
        let _ = writeln!(w, r#"          <body name="shin_{i}" pos="{} {} 0">"#, sx * THIGH, sy * THIGH);
        let _ = writeln!(
            w,
            r#"            <joint name="ankle_{i}" type="hinge" axis="{}" pos="0 0 0" range="{lo} {hi}"/>"#,
            leg.ankle_axis
        );
        let _ = writeln!(w, r#"            <geom name="shin_{i}" type="capsule" size="{LEG_RADIUS}" fromto="{}"/>"#, seg(SHIN));
        let _ = writeln!(w, "          </body>");
        let _ = writeln!(w, "        </body>");
        let _ = writeln!(w, "      </body>");
    }
    let _ = writeln!(w, "    </body>");
}

fn write_box(w: &mut String, name: &str, b: &BoxGeom, rgba: &str) {
    let _ = writeln!(
        w,
        r#"    <geom name="{name}" type="box" pos="{}" size="{}" contype="1" conaffinity="1" rgba="{rgba}"/>"#,
        vec3(b.center),
        vec3(b.half)
    );
}

/// Walls and platforms are static geoms; movable blocks are bodies with slide joints,
/// after the ant so that the ant's qpos/qvel come first.
fn write_maze(w: &mut String, spec: &EnvSpec) {
    for CellBox { cell: (i, j), geom } in spec.platforms() {
        write_box(w, &platform_name(i, j), &geom, "0.6 0.6 0.6 1");
    }
    for CellBox { cell: (i, j), geom } in spec.walls() {
        write_box(w, &wall_name(i, j), &geom, "0.4 0.4 0.4 1");
    }
    for (CellBox { cell: (i, j), geom }, block) in spec.movable_blocks() {
        let name = block_name(i, j);
        let _ = writeln!(w, r#"    <body name="{name}" pos="{}">"#, vec3(geom.center));
        for (axis, freedom) in ["x", "y", "z"].iter().zip(block.axes) {
            let limits = match freedom {
                AxisFreedom::Fixed => continue,
                AxisFreedom::Free => r#"limited="false""#.to_string(),
                AxisFreedom::Limited { lo, hi } => format!(r#"limited="true" range="{lo} {hi}""#),
            };
            let direction = match *axis { "x" => "1 0 0", "y" => "0 1 0", _ => "0 0 1" };
            let _ = writeln!(
                w,
                r#"      <joint name="{name}_slide_{axis}" type="slide" axis="{direction}" armature="0" damping="0" margin="0.01" pos="0 0 0" {limits}/>"#
            );
        }
        let _ = writeln!(
            w,
            r#"      <geom name="{name}" type="box" pos="0 0 0" size="{}" mass="{}" contype="1" conaffinity="1" rgba="0.9 0.1 0.1 1"/>"#,
            vec3(geom.half),
            block.mass
        );
        let _ = writeln!(w, "    </body>");
    }
}

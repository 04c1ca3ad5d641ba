//! The scene's static entities, Foxglove primitives of what MuJoCo simulates: every
//! geom of the compiled model (the MJCF that `mjcf.rs` builds from the env spec)
//! with its own size, pose and colour, and the two things of the spec that are no
//! geom: the chasm and the goal's success region.
//!
//! Geoms of the world body stand in the `world` frame; a body's geoms are locked to
//! that body's frame, which the scene's FrameTransforms move.

use anyhow::bail;
use foxglove::messages::{Color, CubePrimitive, CylinderPrimitive, KeyValuePair, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3};
use mujoco_rs::prelude::*;
use shared::env::EnvSpec;

use super::kinematics::in_ant;

/// The fixed frame everything is placed in.
pub const WORLD_FRAME: &str = "world";
/// Thickness of the box a MuJoCo plane (the floor) is drawn as, its top face on the plane.
const PLANE_THICKNESS: f64 = 0.05;
/// The chasm: a dark, see-through volume over each chasm cell, as deep as the platforms.
const CHASM_RGBA: [f64; 4] = [0.24, 0.24, 0.35, 0.35];
/// The goal's success region: see-through green.
const GOAL_RGBA: [f64; 4] = [0.08, 0.59, 0.24, 0.3];
/// The goal point itself: a small opaque sphere.
const GOAL_MARK_RGBA: [f64; 4] = [0.08, 0.59, 0.24, 1.0];
const GOAL_MARK_DIAMETER: f64 = 0.5;
/// Height of the disc that marks a goal judged in x, y only.
const GOAL_DISC_HEIGHT: f64 = 0.05;
/// Entity ids of what is not a geom.
pub const CHASM_ENTITY: &str = "chasm";
pub const GOAL_ENTITY: &str = "goal";

pub fn vec3(v: [f64; 3]) -> Vector3 {
    Vector3 { x: v[0], y: v[1], z: v[2] }
}

/// MuJoCo's (w, x, y, z) as Foxglove's quaternion.
pub fn quaternion(q: [f64; 4]) -> Quaternion {
    Quaternion { x: q[1], y: q[2], z: q[3], w: q[0] }
}

pub fn color(c: [f64; 4]) -> Color {
    Color { r: c[0], g: c[1], b: c[2], a: c[3] }
}

fn pose(pos: [f64; 3], quat: [f64; 4]) -> Option<Pose> {
    Some(Pose { position: Some(vec3(pos)), orientation: Some(quaternion(quat)) })
}

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

/// `v` rotated by the unit quaternion `q` (w, x, y, z).
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z).
    let c = [y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]];
    let cc = [y * c[2] - z * c[1], z * c[0] - x * c[2], x * c[1] - y * c[0]];
    [v[0] + 2.0 * (w * c[0] + cc[0]), v[1] + 2.0 * (w * c[1] + cc[1]), v[2] + 2.0 * (w * c[2] + cc[2])]
}

pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn key_value(key: &str, value: impl ToString) -> KeyValuePair {
    KeyValuePair { key: key.to_string(), value: value.to_string() }
}

/// An entity that never expires, in `frame`.
fn entity(id: String, frame: String, frame_locked: bool, at: Timestamp) -> SceneEntity {
    SceneEntity { timestamp: Some(at), frame_id: frame, id, lifetime: None, frame_locked, ..SceneEntity::default() }
}

/// The scene's two static updates: the maze (every geom outside the ant, the chasm,
/// the goal) and the ant (its geoms, each locked to its body's frame).
pub struct StaticScene {
    pub maze: SceneUpdate,
    pub ant: SceneUpdate,
}

pub fn static_scene(model: &MjModel, spec: &EnvSpec, at: Timestamp) -> anyhow::Result<StaticScene> {
    let (mut maze, mut ant) = (SceneUpdate::default(), SceneUpdate::default());
    for g in 0..model.ffi().ngeom as usize {
        let e = geom_entity(model, g, at)?;
        if in_ant(model, model.geom_bodyid()[g] as usize) {
            ant.entities.push(e);
        } else {
            maze.entities.push(e);
        }
    }
    if let Some(chasm) = chasm_entity(spec, at) {
        maze.entities.push(chasm);
    }
    maze.entities.push(goal_entity(spec, at));
    Ok(StaticScene { maze, ant })
}

/// One geom as an entity named after it, in its body's frame.
fn geom_entity(model: &MjModel, g: usize, at: Timestamp) -> anyhow::Result<SceneEntity> {
    let body = model.geom_bodyid()[g] as usize;
    let name = model.id_to_name(MjtObjBase::mjOBJ_GEOM, g).map_or_else(|| format!("geom_{g}"), str::to_string);
    let frame = if body == 0 { WORLD_FRAME.to_string() } else { model.id_to_name(MjtObjBase::mjOBJ_BODY, body).map_or_else(|| format!("body_{body}"), str::to_string) };
    let mut e = entity(name, frame, body != 0, at);
    let (pos, quat, size) = (model.geom_pos()[g], model.geom_quat()[g], model.geom_size()[g]);
    let rgba = model.geom_rgba()[g];
    let c = Some(color([rgba[0] as f64, rgba[1] as f64, rgba[2] as f64, rgba[3] as f64]));
    let sphere = |center: [f64; 3], r: f64| SpherePrimitive { pose: pose(center, quat), size: Some(vec3([2.0 * r; 3])), color: c };
    match model.geom_type()[g] {
        MjtGeomBase::mjGEOM_BOX => e.cubes.push(CubePrimitive { pose: pose(pos, quat), size: Some(vec3(size.map(|h| 2.0 * h))), color: c }),
        MjtGeomBase::mjGEOM_SPHERE => e.spheres.push(sphere(pos, size[0])),
        MjtGeomBase::mjGEOM_CAPSULE => {
            // A capsule is a cylinder along its z axis with a hemisphere on each end.
            let (r, half) = (size[0], size[1]);
            e.cylinders.push(CylinderPrimitive { pose: pose(pos, quat), size: Some(vec3([2.0 * r, 2.0 * r, 2.0 * half])), bottom_scale: 1.0, top_scale: 1.0, color: c });
            for end in [half, -half] {
                e.spheres.push(sphere(add(pos, rotate(quat, [0.0, 0.0, end])), r));
            }
        }
        MjtGeomBase::mjGEOM_PLANE => {
            let center = add(pos, rotate(quat, [0.0, 0.0, -PLANE_THICKNESS / 2.0]));
            e.cubes.push(CubePrimitive { pose: pose(center, quat), size: Some(vec3([2.0 * size[0], 2.0 * size[1], PLANE_THICKNESS])), color: c });
        }
        other => bail!("geom {} is a {other:?}, which the scene does not draw", e.id),
    }
    Ok(e)
}

/// The chasm cells as one entity, or None where the maze has none.
fn chasm_entity(spec: &EnvSpec, at: Timestamp) -> Option<SceneEntity> {
    let cells = spec.chasms();
    if cells.is_empty() {
        return None;
    }
    let mut e = entity(CHASM_ENTITY.into(), WORLD_FRAME.into(), false, at);
    let depth = spec.block_height;
    for [x, y] in cells {
        e.cubes.push(CubePrimitive {
            pose: pose([x, y, depth / 2.0], IDENTITY),
            size: Some(vec3([spec.cell_size, spec.cell_size, depth])),
            color: Some(color(CHASM_RGBA)),
        });
    }
    Some(e)
}

/// The goal and the region where an episode ends a success: a sphere where the env
/// judges in 3-D (Ant-Fall), else a disc on the floor.
fn goal_entity(spec: &EnvSpec, at: Timestamp) -> SceneEntity {
    let mut e = entity(GOAL_ENTITY.into(), WORLD_FRAME.into(), false, at);
    let r = spec.success_threshold;
    let z = spec.goal_z.unwrap_or(spec.floor_height());
    let center = [spec.goal[0], spec.goal[1], z];
    match spec.goal_z {
        Some(_) => e.spheres.push(SpherePrimitive { pose: pose(center, IDENTITY), size: Some(vec3([2.0 * r; 3])), color: Some(color(GOAL_RGBA)) }),
        None => e.cylinders.push(CylinderPrimitive {
            pose: pose(add(center, [0.0, 0.0, GOAL_DISC_HEIGHT / 2.0]), IDENTITY),
            size: Some(vec3([2.0 * r, 2.0 * r, GOAL_DISC_HEIGHT])),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(color(GOAL_RGBA)),
        }),
    }
    e.spheres.push(SpherePrimitive { pose: pose(center, IDENTITY), size: Some(vec3([GOAL_MARK_DIAMETER; 3])), color: Some(color(GOAL_MARK_RGBA)) });
    e.metadata.push(key_value("success_threshold", r));
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::AntEnv;
    use crate::mjcf;
    use shared::env::EnvName;

    fn at() -> Timestamp {
        Timestamp::new(0, 0)
    }

    fn entity_named<'a>(u: &'a SceneUpdate, id: &str) -> &'a SceneEntity {
        u.entities.iter().find(|e| e.id == id).unwrap_or_else(|| panic!("no entity {id}"))
    }

    #[test]
    fn rotation_turns_axes() {
        let quarter_z = [std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f64::consts::FRAC_1_SQRT_2];
        let v = rotate(quarter_z, [1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12 && v[2].abs() < 1e-12, "{v:?}");
        assert_eq!(rotate(IDENTITY, [1.0, 2.0, 3.0]), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn every_wall_platform_and_block_of_the_spec_is_a_cube_of_its_size() {
        for name in EnvName::ALL {
            let spec = name.spec();
            let env = AntEnv::new(spec.clone()).unwrap();
            let scene = static_scene(env.model(), &spec, at()).unwrap();
            let boxes = spec.walls().into_iter().map(|w| (mjcf::wall_name(w.cell.0, w.cell.1), w.geom, WORLD_FRAME.to_string()));
            let boxes = boxes.chain(spec.platforms().into_iter().map(|p| (mjcf::platform_name(p.cell.0, p.cell.1), p.geom, WORLD_FRAME.to_string())));
            let mut count = 0;
            for (id, geom, frame) in boxes {
                let e = entity_named(&scene.maze, &id);
                assert_eq!((e.frame_id.as_str(), e.frame_locked), (frame.as_str(), false), "{name} {id}");
                let cube = e.cubes[0];
                assert_eq!(cube.pose.unwrap().position, Some(vec3(geom.center)), "{name} {id}");
                assert_eq!(cube.size, Some(vec3(geom.half.map(|h| 2.0 * h))), "{name} {id}");
                count += 1;
            }
            for (b, _) in spec.movable_blocks() {
                // A block's geom sits at its body's origin, and moves with it.
                let id = mjcf::block_name(b.cell.0, b.cell.1);
                let e = entity_named(&scene.maze, &id);
                assert_eq!((e.frame_id.as_str(), e.frame_locked), (id.as_str(), true), "{name}");
                assert_eq!(e.cubes[0].pose.unwrap().position, Some(vec3([0.0; 3])), "{name}");
                assert_eq!(e.cubes[0].size, Some(vec3(b.geom.half.map(|h| 2.0 * h))), "{name}");
                count += 1;
            }
            // Plus the floor, the goal and (Ant-Fall) the chasm.
            let extra = 2 + usize::from(!spec.chasms().is_empty());
            assert_eq!(scene.maze.entities.len(), count + extra, "{name}");
            assert_eq!(entity_named(&scene.maze, mjcf::FLOOR_GEOM).cubes.len(), 1);
        }
    }

    #[test]
    fn the_ant_is_its_thirteen_bodies_geoms_locked_to_them() {
        let spec = EnvName::AntMaze.spec();
        let env = AntEnv::new(spec.clone()).unwrap();
        let scene = static_scene(env.model(), &spec, at()).unwrap();
        // Torso sphere, and a hip link, thigh and shin capsule per leg.
        assert_eq!(scene.ant.entities.len(), 13);
        let torso = entity_named(&scene.ant, "torso_geom");
        assert_eq!((torso.frame_id.as_str(), torso.frame_locked, torso.spheres.len()), (mjcf::TORSO_BODY, true, 1));
        let shin = entity_named(&scene.ant, "shin_1");
        assert_eq!((shin.frame_id.as_str(), shin.cylinders.len(), shin.spheres.len()), ("shin_1", 1, 2));
        // The shin runs from its body's origin to (0.4, 0.4, 0): its end caps are there.
        let ends: Vec<Vector3> = shin.spheres.iter().map(|s| s.pose.unwrap().position.unwrap()).collect();
        let near = |v: &Vector3, x: f64, y: f64| (v.x - x).abs() < 1e-9 && (v.y - y).abs() < 1e-9 && v.z.abs() < 1e-9;
        assert!(ends.iter().any(|v| near(v, 0.0, 0.0)) && ends.iter().any(|v| near(v, 0.4, 0.4)), "{ends:?}");
    }

    #[test]
    fn the_goal_is_a_sphere_where_success_is_3d_else_a_disc() {
        for (name, sphere) in [(EnvName::AntMaze, false), (EnvName::AntFall, true)] {
            let spec = name.spec();
            let e = goal_entity(&spec, at());
            assert_eq!(e.cylinders.len(), usize::from(!sphere), "{name}");
            assert_eq!(e.spheres.len(), 1 + usize::from(sphere), "{name}");
            let mark = e.spheres.last().unwrap().pose.unwrap().position.unwrap();
            assert_eq!((mark.x, mark.y, mark.z), (spec.goal[0], spec.goal[1], spec.goal_z.unwrap_or(0.0)), "{name}");
        }
        assert!(chasm_entity(&EnvName::AntMaze.spec(), at()).is_none());
        assert_eq!(chasm_entity(&EnvName::AntFall.spec(), at()).unwrap().cubes.len(), 2);
    }
}

//! A top-down PNG of an exported scene, drawn from the file's own messages (read
//! back and decoded with Foxglove's schemas): the maze, the last generation's
//! torso paths in their colours, and its best episode's ant at its last step. A
//! preview of what the scene holds, not a picture of the Foxglove app.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use foxglove::messages::{Color, FrameTransforms, Pose, SceneEntity, SceneUpdate};
use foxglove::Decode;
use plotters::prelude::*;
// The style trait (filled, stroke_width): foxglove's Color type has its name.
use plotters::style::Color as _;
use serde::Serialize;

use super::geometry::{add, rotate};
use super::{ANT_TOPIC, MAZE_TOPIC, PATHS_TOPIC, TRANSFORMS_TOPIC};
use crate::mjcf::FLOOR_GEOM;

/// Pixels of the longer side of the maze; the image adds a margin.
const MAZE_PIXELS: f64 = 760.0;
const MARGIN: i32 = 20;
/// Segments of a drawn circle.
const CIRCLE_SEGMENTS: usize = 48;

/// What the preview shows.
#[derive(Debug, Serialize)]
pub struct PreviewSummary {
    pub png: String,
    pub generation_time_s: f64,
    pub paths: usize,
    pub ant_at_time_s: Option<f64>,
}

/// A pose as a 2-D map: rotate by the quaternion, then translate; z is kept for order.
#[derive(Clone, Copy)]
struct Placement {
    t: [f64; 3],
    q: [f64; 4],
}

impl Placement {
    const IDENTITY: Placement = Placement { t: [0.0; 3], q: [1.0, 0.0, 0.0, 0.0] };

    fn from_pose(p: Option<&Pose>) -> Placement {
        let t = p.and_then(|p| p.position).map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let q = p.and_then(|p| p.orientation).map_or([1.0, 0.0, 0.0, 0.0], |q| [q.w, q.x, q.y, q.z]);
        Placement { t, q }
    }

    fn apply(&self, v: [f64; 3]) -> [f64; 3] {
        add(rotate(self.q, v), self.t)
    }

    /// This placement after `inner` (inner's frame is in this one).
    fn then(&self, inner: &Placement) -> Placement {
        let [w1, x1, y1, z1] = self.q;
        let [w2, x2, y2, z2] = inner.q;
        let q = [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ];
        Placement { t: self.apply(inner.t), q }
    }
}

/// How wide a segment is drawn.
#[derive(Clone, Copy)]
enum Width {
    /// Screen pixels (Foxglove's scale-invariant lines).
    Pixels(f64),
    /// World units (a capsule's diameter).
    World(f64),
}

/// What an entity looks like from above, in world (x, y).
enum Outline {
    Polygon(Vec<[f64; 2]>),
    Disc([f64; 2], f64),
    Segment([f64; 2], [f64; 2], Width),
}

/// An outline with its colour and its top's height (lower ones are drawn first).
struct Shape {
    outline: Outline,
    color: Color,
    top: f64,
}

/// The shapes of an entity as seen from above, placed by its frame's pose.
fn shapes(e: &SceneEntity, frame: &Placement) -> Vec<Shape> {
    let mut out = Vec::new();
    let color = |c: Option<Color>| c.unwrap_or(Color { r: 0.5, g: 0.5, b: 0.5, a: 1.0 });
    for cube in &e.cubes {
        let place = frame.then(&Placement::from_pose(cube.pose.as_ref()));
        let s = cube.size.map_or([1.0; 3], |v| [v.x, v.y, v.z]);
        let corners = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]].map(|[a, b]| {
            let p = place.apply([a * s[0] / 2.0, b * s[1] / 2.0, s[2] / 2.0]);
            [p[0], p[1]]
        });
        out.push(Shape { outline: Outline::Polygon(corners.to_vec()), color: color(cube.color), top: place.t[2] + s[2] / 2.0 });
    }
    for sphere in &e.spheres {
        let place = frame.then(&Placement::from_pose(sphere.pose.as_ref()));
        let d = sphere.size.map_or(1.0, |v| v.x);
        out.push(Shape { outline: Outline::Disc([place.t[0], place.t[1]], d / 2.0), color: color(sphere.color), top: place.t[2] + d / 2.0 });
    }
    for cyl in &e.cylinders {
        let place = frame.then(&Placement::from_pose(cyl.pose.as_ref()));
        let s = cyl.size.map_or([1.0; 3], |v| [v.x, v.y, v.z]);
        let (a, b) = (place.apply([0.0, 0.0, -s[2] / 2.0]), place.apply([0.0, 0.0, s[2] / 2.0]));
        let outline = if (a[0] - b[0]).hypot(a[1] - b[1]) < s[0] / 2.0 {
            // Standing up (the goal's disc): its round face.
            Outline::Disc([place.t[0], place.t[1]], s[0] / 2.0)
        } else {
            Outline::Segment([a[0], a[1]], [b[0], b[1]], Width::World(s[0]))
        };
        out.push(Shape { outline, color: color(cyl.color), top: a[2].max(b[2]) });
    }
    for line in &e.lines {
        let place = frame.then(&Placement::from_pose(line.pose.as_ref()));
        let pts: Vec<[f64; 3]> = line.points.iter().map(|p| place.apply([p.x, p.y, p.z])).collect();
        let top = pts.iter().map(|p| p[2]).fold(f64::MIN, f64::max);
        let width = if line.scale_invariant { Width::Pixels(line.thickness) } else { Width::World(line.thickness) };
        for w in pts.windows(2) {
            out.push(Shape { outline: Outline::Segment([w[0][0], w[0][1]], [w[1][0], w[1][1]], width), color: color(line.color), top });
        }
    }
    out
}

/// The messages the preview needs, decoded.
struct Picked {
    maze: SceneUpdate,
    ant: SceneUpdate,
    paths: Option<(u64, SceneUpdate)>,
    /// Every frame's latest pose at the preview's moment.
    frames: BTreeMap<String, Placement>,
    ant_at: Option<u64>,
}

fn decode<T: Decode>(data: &[u8], topic: &str) -> anyhow::Result<T>
where
    T::Error: Send + Sync + 'static,
{
    T::decode(data).with_context(|| format!("cannot decode a {topic} message"))
}

/// Reads the scene in file order, which `export` writes in log-time order: the
/// last paths message is the last generation's, and the frames' poses once every
/// transform is read are those at the end of its best episode.
fn pick(bytes: &[u8]) -> anyhow::Result<Picked> {
    let mut maze = None;
    let mut ant = None;
    let mut paths: Option<(u64, SceneUpdate)> = None;
    let mut frames = BTreeMap::new();
    let mut ant_at = None;
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        match m.channel.topic.as_str() {
            MAZE_TOPIC => maze = Some(decode::<SceneUpdate>(&m.data, MAZE_TOPIC)?),
            ANT_TOPIC => ant = Some(decode::<SceneUpdate>(&m.data, ANT_TOPIC)?),
            PATHS_TOPIC => paths = Some((m.log_time, decode(&m.data, PATHS_TOPIC)?)),
            TRANSFORMS_TOPIC => {
                for f in decode::<FrameTransforms>(&m.data, TRANSFORMS_TOPIC)?.transforms {
                    let place = Placement::from_pose(Some(&Pose { position: f.translation, orientation: f.rotation }));
                    frames.insert(f.child_frame_id, place);
                }
                ant_at = Some(m.log_time);
            }
            _ => {}
        }
    }
    Ok(Picked {
        maze: maze.context("the scene has no maze")?,
        ant: ant.context("the scene has no ant")?,
        paths,
        frames,
        ant_at,
    })
}

fn rgba(c: Color) -> RGBAColor {
    let byte = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBAColor(byte(c.r), byte(c.g), byte(c.b), c.a.clamp(0.0, 1.0))
}

/// Draws the preview of the scene file `scene` into `png`.
pub fn draw(scene: &Path, png: &Path) -> anyhow::Result<PreviewSummary> {
    let file = File::open(scene).with_context(|| format!("cannot open {}", scene.display()))?;
    // SAFETY: a read-only map of a file this process has just written and closed;
    // nothing in nsrl changes a scene file while it is read.
    let bytes = unsafe { memmap2::Mmap::map(&file) }.with_context(|| format!("cannot read {}", scene.display()))?;
    let picked = pick(&bytes).with_context(|| format!("{}", scene.display()))?;
    let frame_of = |e: &SceneEntity| if e.frame_locked { picked.frames.get(&e.frame_id).copied() } else { Some(Placement::IDENTITY) };
    // Layers, each drawn low to high: the maze, the paths (the best one last), the ant.
    let mut maze = Vec::new();
    let mut extent = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for e in &picked.maze.entities {
        let Some(frame) = frame_of(e) else { continue };
        for s in shapes(e, &frame) {
            // The maze's extent leaves out the floor, a plane far larger than the maze.
            if let (Outline::Polygon(pts), false) = (&s.outline, e.id == FLOOR_GEOM) {
                for p in pts {
                    extent = (extent.0.min(p[0]), extent.1.min(p[1]), extent.2.max(p[0]), extent.3.max(p[1]));
                }
            }
            maze.push(s);
        }
    }
    anyhow::ensure!(extent.0 < extent.2 && extent.1 < extent.3, "the scene's maze has no walls to frame the preview");
    maze.sort_by(|a, b| a.top.total_cmp(&b.top));
    let mut paths = Vec::new();
    if let Some((_, u)) = &picked.paths {
        let mut entities: Vec<&SceneEntity> = u.entities.iter().collect();
        entities.sort_by_key(|e| e.metadata.iter().any(|kv| kv.key == "best" && kv.value == "true"));
        for e in entities {
            paths.extend(shapes(e, &Placement::IDENTITY));
        }
    }
    let mut ant = Vec::new();
    for e in &picked.ant.entities {
        if let Some(frame) = frame_of(e) {
            ant.extend(shapes(e, &frame));
        }
    }
    ant.sort_by(|a, b| a.top.total_cmp(&b.top));

    let scale = MAZE_PIXELS / (extent.2 - extent.0).max(extent.3 - extent.1);
    let w = ((extent.2 - extent.0) * scale).round() as i32 + 2 * MARGIN;
    let h = ((extent.3 - extent.1) * scale).round() as i32 + 2 * MARGIN;
    let px = |p: [f64; 2]| (MARGIN + ((p[0] - extent.0) * scale).round() as i32, MARGIN + ((extent.3 - p[1]) * scale).round() as i32);
    let size = (w as u32, h as u32);
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        let err = |e| anyhow::anyhow!("drawing the preview: {e:?}");
        root.fill(&WHITE).map_err(err)?;
        for s in maze.iter().chain(&paths).chain(&ant) {
            let c = rgba(s.color);
            match &s.outline {
                Outline::Polygon(pts) => root.draw(&Polygon::new(pts.iter().map(|&p| px(p)).collect::<Vec<_>>(), c.filled())).map_err(err)?,
                Outline::Disc(center, r) => {
                    let ring = (0..CIRCLE_SEGMENTS).map(|k| {
                        let a = k as f64 * std::f64::consts::TAU / CIRCLE_SEGMENTS as f64;
                        px([center[0] + r * a.cos(), center[1] + r * a.sin()])
                    });
                    root.draw(&Polygon::new(ring.collect::<Vec<_>>(), c.filled())).map_err(err)?
                }
                Outline::Segment(a, b, width) => {
                    let pixels = match *width {
                        Width::Pixels(p) => p,
                        Width::World(w) => w * scale,
                    };
                    root.draw(&PathElement::new(vec![px(*a), px(*b)], c.stroke_width(pixels.round().max(1.0) as u32))).map_err(err)?
                }
            }
        }
        root.present().map_err(err)?;
    }
    let file = File::create(png).with_context(|| format!("cannot create {}", png.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().with_context(|| format!("cannot write {}", png.display()))?;
    writer.write_image_data(&buf).with_context(|| format!("cannot write {}", png.display()))?;
    writer.finish().with_context(|| format!("cannot write {}", png.display()))?;
    Ok(PreviewSummary {
        png: png.display().to_string(),
        generation_time_s: picked.paths.as_ref().map_or(0.0, |(t, _)| *t as f64 / 1e9),
        paths: picked.paths.as_ref().map_or(0, |(_, u)| u.entities.len()),
        ant_at_time_s: picked.ant_at.map(|t| t as f64 / 1e9),
    })
}

//! The paper's figures as PNGs, drawn with plotters' bitmap backend: the archive over
//! the maze (Figs. 6-8), the k policies' novelty before and after improvement (Fig. 4)
//! and the episodes to goal of several runs (Fig. 5). Their text is drawn here from
//! an 8x8 bitmap font, because plotters' own text needs system fonts.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use shared::env::EnvSpec;

/// One BC of the archive.
#[derive(Clone, Copy, Debug)]
pub struct ArchivePoint {
    pub xy: [f64; 2],
    pub generation: u32,
    pub improved: bool,
}

pub const INK: RGBColor = RGBColor(30, 30, 30);
pub const GRID: RGBColor = RGBColor(225, 225, 225);
pub const WALL: RGBColor = RGBColor(150, 150, 150);
pub const CHASM: RGBColor = RGBColor(60, 60, 90);
pub const BLOCK: RGBColor = RGBColor(215, 150, 60);
pub const POPULATION: RGBColor = RGBColor(40, 100, 200);
pub const IMPROVED: RGBColor = RGBColor(210, 40, 40);
pub const GOAL: RGBColor = RGBColor(20, 150, 60);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing failed: {e:?}")
}

/// Text from the 8x8 bitmap font (ASCII), each font pixel a `scale` x `scale` square;
/// (x, y) is the top-left corner.
fn text(area: &Area, s: &str, (x, y): (i32, i32), scale: i32, color: RGBColor) -> anyhow::Result<()> {
    for (i, ch) in s.chars().enumerate() {
        let code = if ch.is_ascii() { ch as usize } else { b'?' as usize };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        let x0 = x + i as i32 * 8 * scale;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    let (px, py) = (x0 + col * scale, y + row as i32 * scale);
                    area.draw(&Rectangle::new([(px, py), (px + scale, py + scale)], color.filled())).map_err(plot_err)?;
                }
            }
        }
    }
    Ok(())
}

fn text_width(s: &str, scale: i32) -> i32 {
    s.chars().count() as i32 * 8 * scale
}

/// Round tick steps: 1, 2 or 5 times a power of ten, about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(f64::MIN_POSITIVE);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag)
}

fn ticks(lo: f64, hi: f64, n: f64) -> Vec<f64> {
    ticks_with_step(lo, hi, tick_step(hi - lo, n))
}

/// Whole-number ticks (generations).
fn integer_ticks(lo: f64, hi: f64, n: f64) -> Vec<f64> {
    ticks_with_step(lo, hi, tick_step(hi - lo, n).max(1.0).round())
}

fn ticks_with_step(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn label(v: f64) -> String {
    if v.fract().abs() < 1e-9 {
        format!("{}", v as i64)
    } else {
        format!("{v:.2}").trim_end_matches('0').to_string()
    }
}

fn save_png(path: &Path, buf: &[u8], (w, h): (u32, u32)) -> anyhow::Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().with_context(|| format!("cannot write {}", path.display()))?;
    writer.write_image_data(buf).with_context(|| format!("cannot write {}", path.display()))?;
    writer.finish().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// What the x axis is labelled with.
#[derive(Clone, Copy, PartialEq, Eq)]
enum XTicks {
    Numbers,
    /// Whole numbers only (generations).
    Integers,
    /// No numbers: the chart labels its own categories.
    None,
}

/// Axis ticks and labels around a chart's plotting area, in pixels of `root`.
fn axes<F: Fn(f64, f64) -> (i32, i32)>(root: &Area, to_px: F, x: (f64, f64), y: (f64, f64), names: (&str, &str), x_ticks: XTicks) -> anyhow::Result<()> {
    let (x0, y0) = to_px(x.0, y.0);
    let (x1, y1) = to_px(x.1, y.1);
    root.draw(&Rectangle::new([(x0, y1), (x1, y0)], INK.stroke_width(1))).map_err(plot_err)?;
    let x_ticks = match x_ticks {
        XTicks::Numbers => ticks(x.0, x.1, 8.0),
        XTicks::Integers => integer_ticks(x.0, x.1, 8.0),
        XTicks::None => Vec::new(),
    };
    for t in x_ticks {
        let (px, _) = to_px(t, y.0);
        root.draw(&PathElement::new(vec![(px, y0), (px, y0 + 5)], INK)).map_err(plot_err)?;
        let l = label(t);
        text(root, &l, (px - text_width(&l, 1) / 2, y0 + 9), 1, INK)?;
    }
    for t in ticks(y.0, y.1, 8.0) {
        let (_, py) = to_px(x.0, t);
        root.draw(&PathElement::new(vec![(x0 - 5, py), (x0, py)], INK)).map_err(plot_err)?;
        let l = label(t);
        text(root, &l, (x0 - 9 - text_width(&l, 1), py - 4), 1, INK)?;
    }
    text(root, names.0, ((x0 + x1) / 2 - text_width(names.0, 1) / 2, y0 + 24), 1, INK)?;
    // The y axis's name above its top end, where it has room.
    text(root, names.1, (x0 - 9 - text_width("00", 1), y1 - 14), 1, INK)?;
    Ok(())
}

/// Legend entries, a colour swatch and its text each, left to right, wrapping
/// before `right`.
struct Legend {
    left: i32,
    right: i32,
    at: (i32, i32),
}

impl Legend {
    fn add(&mut self, root: &Area, color: RGBColor, s: &str) -> anyhow::Result<()> {
        let width = 15 + text_width(s, 1);
        if self.at.0 + width > self.right && self.at.0 > self.left {
            self.at = (self.left, self.at.1 + 18);
        }
        let (x, y) = self.at;
        root.draw(&Rectangle::new([(x, y), (x + 10, y + 10)], color.filled())).map_err(plot_err)?;
        text(root, s, (x + 15, y + 1), 1, INK)?;
        self.at.0 = x + width + 20;
        Ok(())
    }
}

/// The shares of a run's generations at which Figs. 6-8 show its archive (§V.D).
pub const ARCHIVE_SHARES_PCT: [u32; 5] = [20, 40, 60, 80, 100];

/// How many generations `pct`% of a run's `generations` are: the first
/// ceil(pct% of them), at least one.
pub fn generations_at_share(generations: u32, pct: u32) -> u32 {
    let upto = (u64::from(generations) * u64::from(pct)).div_ceil(100).max(1);
    u32::try_from(upto).unwrap_or(u32::MAX)
}

/// The archive as it stood after `upto` generations: the BCs of generations before it.
pub fn shown_after(points: &[ArchivePoint], upto: u32) -> Vec<&ArchivePoint> {
    points.iter().filter(|p| p.generation < upto).collect()
}

/// Where a maze is drawn: its whole grid of cells (whatever the layout) with square
/// cells, fitted into the `side` x `side` square at (left, top), centred across it.
fn maze_frame(spec: &EnvSpec, (left, top): (i32, i32), side: f64) -> Frame {
    let (rows, cols) = (spec.layout.rows(), spec.layout.cols());
    let [x_lo, y_lo] = spec.cell_center(0, 0);
    let [x_hi, y_hi] = spec.cell_center(rows - 1, cols - 1);
    let half = spec.cell_size / 2.0;
    let (x, y) = ((x_lo - half, x_hi + half), (y_lo - half, y_hi + half));
    let scale = (side / (x.1 - x.0)).min(side / (y.1 - y.0));
    let w = ((x.1 - x.0) * scale).round() as i32;
    let h = ((y.1 - y.0) * scale).round() as i32;
    Frame { left: left + (side as i32 - w) / 2, top, w, h, x, y }
}

/// One maze with archive BCs over it (Figs. 6-8), in `frame`: the cell grid, walls,
/// chasms, movable blocks, the goal's success ring, the goal and the start, and the
/// BCs over them (improved ones on top). The single-run figure and the grid both draw this.
fn draw_maze_panel(root: &Area, frame: Frame, spec: &EnvSpec, shown: &[&ArchivePoint]) -> anyhow::Result<()> {
    let (xr, yr) = (frame.x, frame.y);
    let half = spec.cell_size / 2.0;
    let mut chart = frame.plain_chart(root)?;
    // Cell grid lines, light.
    for j in 0..=spec.layout.cols() {
        let gx = xr.0 + j as f64 * spec.cell_size;
        chart.draw_series(std::iter::once(PathElement::new(vec![(gx, yr.0), (gx, yr.1)], GRID))).map_err(plot_err)?;
    }
    for i in 0..=spec.layout.rows() {
        let gy = yr.0 + i as f64 * spec.cell_size;
        chart.draw_series(std::iter::once(PathElement::new(vec![(xr.0, gy), (xr.1, gy)], GRID))).map_err(plot_err)?;
    }
    let footprint = |c: [f64; 3], h: [f64; 3]| [(c[0] - h[0], c[1] - h[1]), (c[0] + h[0], c[1] + h[1])];
    chart
        .draw_series(spec.walls().iter().map(|w| Rectangle::new(footprint(w.geom.center, w.geom.half), WALL.filled())))
        .map_err(plot_err)?;
    chart
        .draw_series(spec.chasms().into_iter().map(|c| Rectangle::new([(c[0] - half, c[1] - half), (c[0] + half, c[1] + half)], CHASM.filled())))
        .map_err(plot_err)?;
    chart
        .draw_series(spec.movable_blocks().into_iter().map(|(b, _)| Rectangle::new(footprint(b.geom.center, b.geom.half), BLOCK.stroke_width(3))))
        .map_err(plot_err)?;
    // The goal and its success radius (drawn in data units, so a polygon).
    let ring: Vec<(f64, f64)> = (0..=GOAL_RING_SEGMENTS)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / GOAL_RING_SEGMENTS as f64;
            (spec.goal[0] + spec.success_threshold * a.cos(), spec.goal[1] + spec.success_threshold * a.sin())
        })
        .collect();
    chart.draw_series(std::iter::once(PathElement::new(ring, GOAL.stroke_width(2)))).map_err(plot_err)?;
    chart.draw_series(std::iter::once(Cross::new((spec.goal[0], spec.goal[1]), 6, GOAL.stroke_width(3)))).map_err(plot_err)?;
    chart.draw_series(std::iter::once(TriangleMarker::new((0.0, 0.0), 7, INK.filled()))).map_err(plot_err)?;
    // The BCs over everything, so that none hides under the start or the goal; the
    // population first, improved on top: they are fewer.
    for (want_improved, color) in [(false, POPULATION), (true, IMPROVED)] {
        chart
            .draw_series(shown.iter().filter(|p| p.improved == want_improved).map(|p| Circle::new((p.xy[0], p.xy[1]), 2, color.filled())))
            .map_err(plot_err)?;
    }
    Ok(())
}

/// Points of the circle drawn for the goal's success radius.
const GOAL_RING_SEGMENTS: usize = 72;

/// The legend of a maze figure: the BCs' colours and what of the maze `spec` has.
fn maze_legend(root: &Area, legend: &mut Legend, spec: &EnvSpec) -> anyhow::Result<()> {
    legend.add(root, POPULATION, "population")?;
    legend.add(root, IMPROVED, "improved (RL)")?;
    legend.add(root, WALL, "wall")?;
    if !spec.chasms().is_empty() {
        legend.add(root, CHASM, "chasm")?;
    }
    if !spec.movable_blocks().is_empty() {
        legend.add(root, BLOCK, "movable block")?;
    }
    legend.add(root, GOAL, &format!("goal, success within {}", label(spec.success_threshold)))
}

/// Text at the scale of a figure's head line: double where it fits in `room` pixels.
fn head_scale(s: &str, room: i32) -> i32 {
    if text_width(s, 2) <= room {
        2
    } else {
        1
    }
}

/// Figs. 6-8 for one run: the archive's BCs over the maze, as they stood after
/// `upto` of its `generations` (`pct`%).
pub fn draw_archive(path: &Path, spec: &EnvSpec, points: &[ArchivePoint], upto: u32, generations: u32, pct: u32, title: &str) -> anyhow::Result<()> {
    const SIZE: (u32, u32) = (760, 820);
    // The plot fits a 660-pixel square whatever the maze's shape (Ant-Fall is 6 x 4).
    const LEFT: i32 = 70;
    let frame = maze_frame(spec, (LEFT, 80), 660.0);
    let shown = shown_after(points, upto);
    let improved = shown.iter().filter(|p| p.improved).count();
    render(path, SIZE, |root| {
        draw_maze_panel(root, frame, spec, &shown)?;
        axes(root, |x, y| frame.to_px(x, y), frame.x, frame.y, ("torso x", "torso y"), XTicks::Numbers)?;
        let head = format!("Archive at generation {upto} of {generations} ({pct}%)");
        text(root, &head, (LEFT, 14), head_scale(&head, SIZE.0 as i32 - LEFT), INK)?;
        let sub = format!("{title}: {} BCs ({} population, {} improved), final torso x, y", shown.len(), shown.len() - improved, improved);
        text(root, &sub, (LEFT, 40), 1, INK)?;
        let mut legend = Legend { left: LEFT, right: SIZE.0 as i32 - 10, at: (LEFT, frame.top + frame.h + 44) };
        maze_legend(root, &mut legend, spec)
    })
}

/// One row of the archive grid (Figs. 6-8 across methods): one run's archive.
#[derive(Clone, Debug)]
pub struct ArchiveRow {
    /// Lines of text left of the row (method, preset, which run).
    pub label: Vec<String>,
    pub spec: EnvSpec,
    pub points: Vec<ArchivePoint>,
    /// The run's generations up to where it stopped: the shares are of these.
    pub generations: u32,
}

/// A rectangle of an image in pixels: `width` x `height` from (left, top).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelBox {
    pub left: i32,
    pub top: i32,
    pub width: i32,
    pub height: i32,
}

// The archive grid's layout, in pixels: room for the head lines, the row labels,
// each panel's title above its maze, and the legend.
const GRID_HEAD_H: i32 = 60;
// Row labels: the margin and 16 characters of 8 pixels ("1000 generations").
const GRID_LABEL_W: i32 = 150;
const GRID_PANEL_SIDE: i32 = 220;
const GRID_PANEL_GAP: i32 = 14;
const GRID_TITLE_H: i32 = 16;
const GRID_ROW_GAP: i32 = 14;
const GRID_LEGEND_H: i32 = 50;
const GRID_MARGIN: i32 = 16;
/// Line height of the row labels.
const GRID_LABEL_LINE: i32 = 12;

/// Width and height of the archive grid of `rows` rows.
pub fn archive_grid_size(rows: usize) -> (u32, u32) {
    let panels = ARCHIVE_SHARES_PCT.len() as i32;
    let w = GRID_LABEL_W + panels * GRID_PANEL_SIDE + (panels - 1) * GRID_PANEL_GAP + GRID_MARGIN;
    let h = GRID_HEAD_H + rows as i32 * (GRID_TITLE_H + GRID_PANEL_SIDE + GRID_ROW_GAP) + GRID_LEGEND_H;
    (w as u32, h as u32)
}

/// Top-left corner of the cell of the grid's panel `col` in row `row` (its title above it).
fn grid_cell(row: usize, col: usize) -> (i32, i32) {
    (GRID_LABEL_W + col as i32 * (GRID_PANEL_SIDE + GRID_PANEL_GAP), GRID_HEAD_H + row as i32 * (GRID_TITLE_H + GRID_PANEL_SIDE + GRID_ROW_GAP))
}

fn grid_frame(spec: &EnvSpec, row: usize, col: usize) -> Frame {
    let (left, top) = grid_cell(row, col);
    maze_frame(spec, (left, top + GRID_TITLE_H), GRID_PANEL_SIDE as f64)
}

/// Where the maze of panel `col` (a share of [`ARCHIVE_SHARES_PCT`]) of row `row`
/// is drawn in the archive grid.
pub fn archive_grid_panel(spec: &EnvSpec, row: usize, col: usize) -> PixelBox {
    let f = grid_frame(spec, row, col);
    PixelBox { left: f.left, top: f.top, width: f.w, height: f.h }
}

/// Figs. 6-8 across runs: a row per run, its archive over the maze after each share of
/// [`ARCHIVE_SHARES_PCT`] of its generations, the generations shown in each panel's title.
pub fn draw_archive_grid(path: &Path, rows: &[ArchiveRow], title: &str) -> anyhow::Result<()> {
    anyhow::ensure!(!rows.is_empty(), "no runs to plot");
    let size = archive_grid_size(rows.len());
    render(path, size, |root| {
        let head = "Archive at 20/40/60/80/100% of each run's generations";
        text(root, head, (GRID_MARGIN, 14), head_scale(head, size.0 as i32 - GRID_MARGIN), INK)?;
        text(root, title, (GRID_MARGIN, 40), 1, INK)?;
        for (r, row) in rows.iter().enumerate() {
            for (c, &pct) in ARCHIVE_SHARES_PCT.iter().enumerate() {
                let upto = generations_at_share(row.generations, pct);
                let frame = grid_frame(&row.spec, r, c);
                draw_maze_panel(root, frame, &row.spec, &shown_after(&row.points, upto))?;
                root.draw(&Rectangle::new([(frame.left, frame.top), (frame.left + frame.w, frame.top + frame.h)], INK.stroke_width(1))).map_err(plot_err)?;
                let (left, top) = grid_cell(r, c);
                text(root, &format!("generation {upto} ({pct}%)"), (left, top + 2), 1, INK)?;
            }
            let (_, top) = grid_cell(r, 0);
            for (i, l) in row.label.iter().enumerate() {
                text(root, l, (GRID_MARGIN, top + GRID_TITLE_H + i as i32 * GRID_LABEL_LINE), 1, INK)?;
            }
        }
        let top = size.1 as i32 - GRID_LEGEND_H + 16;
        let mut legend = Legend { left: GRID_MARGIN, right: size.0 as i32 - 10, at: (GRID_MARGIN, top) };
        maze_legend(root, &mut legend, &rows[0].spec)
    })
}

/// Draws a figure of `size` on white with `draw` and writes it to `path` as a PNG.
fn render(path: &Path, size: (u32, u32), draw: impl FnOnce(&Area) -> anyhow::Result<()>) -> anyhow::Result<()> {
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        draw(&root)?;
        root.present().map_err(plot_err)?;
    }
    save_png(path, &buf, size)
}

/// A chart's plotting box in pixels of the image and the data ranges it shows.
#[derive(Clone, Copy)]
struct Frame {
    left: i32,
    top: i32,
    w: i32,
    h: i32,
    x: (f64, f64),
    y: (f64, f64),
}

type Chart<'a> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

impl Frame {
    fn to_px(self, x: f64, y: f64) -> (i32, i32) {
        let px = self.left + ((x - self.x.0) / (self.x.1 - self.x.0) * self.w as f64).round() as i32;
        let py = self.top + self.h - ((y - self.y.0) / (self.y.1 - self.y.0) * self.h as f64).round() as i32;
        (px, py)
    }

    /// The chart over the box, in data units.
    fn plain_chart<'a>(&self, root: &Area<'a>) -> anyhow::Result<Chart<'a>> {
        let plot = root.clone().shrink((self.left, self.top), (self.w as u32, self.h as u32));
        ChartBuilder::on(&plot).build_cartesian_2d(self.x.0..self.x.1, self.y.0..self.y.1).map_err(plot_err)
    }

    /// The chart over the box, with light horizontal lines at the y ticks.
    fn chart<'a>(&self, root: &Area<'a>) -> anyhow::Result<Chart<'a>> {
        let mut chart = self.plain_chart(root)?;
        for t in ticks(self.y.0, self.y.1, 8.0) {
            chart.draw_series(std::iter::once(PathElement::new(vec![(self.x.0, t), (self.x.1, t)], GRID))).map_err(plot_err)?;
        }
        Ok(chart)
    }
}

/// Fig. 4: mean novelty of the k policies before and after improvement, per generation.
pub fn draw_k_novelty(path: &Path, k: &[(u32, f64, f64)], title: &str) -> anyhow::Result<()> {
    const SIZE: (u32, u32) = (900, 560);
    let g_lo = k.first().map_or(0, |p| p.0) as f64;
    let g_hi = (k.last().map_or(1, |p| p.0) as f64).max(g_lo + 1.0);
    let v_hi = k.iter().map(|p| p.1.max(p.2)).fold(0.0f64, f64::max);
    let v_hi = if v_hi > 0.0 { v_hi * 1.08 } else { 1.0 };
    let (xr, yr) = ((g_lo, g_hi), (0.0, v_hi));
    render(path, SIZE, |root| {
        let frame = Frame { left: 80, top: 70, w: 790, h: 400, x: xr, y: yr };
        let (left, top, h) = (frame.left, frame.top, frame.h);
        let to_px = |x: f64, y: f64| frame.to_px(x, y);
        let mut chart = frame.chart(root)?;
        for (pick, color) in [(0usize, POPULATION), (1, IMPROVED)] {
            let series: Vec<(f64, f64)> = k.iter().map(|p| (p.0 as f64, if pick == 0 { p.1 } else { p.2 })).collect();
            chart.draw_series(LineSeries::new(series.clone(), color.stroke_width(2))).map_err(plot_err)?;
            chart.draw_series(series.into_iter().map(|xy| Circle::new(xy, 3, color.filled()))).map_err(plot_err)?;
        }
        axes(root, to_px, xr, yr, ("generation", "mean novelty"), XTicks::Integers)?;
        let head = "Novelty of the k improved policies";
        text(root, head, (left, 14), head_scale(head, SIZE.0 as i32 - left), INK)?;
        let gain = k.iter().filter(|p| p.2 > p.1).count();
        let sub = format!("{title}: mean over the k; after > before in {gain} of {} generations", k.len());
        text(root, &sub, (left, 40), 1, INK)?;
        let mut legend = Legend { left, right: SIZE.0 as i32 - 10, at: (left, top + h + 44) };
        legend.add(root, POPULATION, "before improvement")?;
        legend.add(root, IMPROVED, "after improvement")?;
        Ok(())
    })
}

/// Fig. 5's colours: a run that reached the goal, one that did not (drawn at the
/// episodes it ran, a lower bound), and the paper's mean.
pub const RUN_REACHED: RGBColor = RGBColor(40, 100, 200);
pub const RUN_NOT_REACHED: RGBColor = RGBColor(210, 40, 40);
pub const PAPER_MEAN: RGBColor = RGBColor(20, 150, 60);

/// One box of Fig. 5: the runs of one method (and preset) on one env.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodesBox {
    /// Lines of text under the box.
    pub label: Vec<String>,
    /// Episodes to goal of the runs that reached it.
    pub reached: Vec<f64>,
    /// Episodes run by those that did not.
    pub not_reached: Vec<f64>,
    /// The paper's mean episodes to goal (Table 1), where it has one.
    pub paper_mean: Option<f64>,
}

/// The q-quantile of sorted values, linearly interpolated between order statistics.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of nothing");
    let at = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo as f64)
}

/// Fig. 5: episodes to goal per method, a box (quartiles, median, min to max) over
/// the runs that reached the goal, every run as a dot beside it.
pub fn draw_episodes_to_goal(path: &Path, boxes: &[EpisodesBox], title: &str) -> anyhow::Result<()> {
    const SIZE: (u32, u32) = (900, 600);
    anyhow::ensure!(!boxes.is_empty(), "no runs to plot");
    let all = boxes.iter().flat_map(|b| b.reached.iter().chain(&b.not_reached).chain(&b.paper_mean));
    let v_hi = all.copied().fold(0.0f64, f64::max);
    let (xr, yr) = ((0.5, boxes.len() as f64 + 0.5), (0.0, if v_hi > 0.0 { v_hi * 1.1 } else { 1.0 }));
    render(path, SIZE, |root| {
        let frame = Frame { left: 80, top: 70, w: 790, h: 380, x: xr, y: yr };
        let (left, top, h) = (frame.left, frame.top, frame.h);
        let to_px = |x: f64, y: f64| frame.to_px(x, y);
        let mut chart = frame.chart(root)?;
        for (i, b) in boxes.iter().enumerate() {
            let x = i as f64 + 1.0;
            let mut sorted = b.reached.clone();
            sorted.sort_by(f64::total_cmp);
            if let (Some(&lo), Some(&hi)) = (sorted.first(), sorted.last()) {
                let (q1, median, q3) = (quantile(&sorted, 0.25), quantile(&sorted, 0.5), quantile(&sorted, 0.75));
                let line = |pts: Vec<(f64, f64)>, width: u32| PathElement::new(pts, INK.stroke_width(width));
                chart.draw_series(std::iter::once(Rectangle::new([(x - 0.2, q1), (x + 0.2, q3)], INK.stroke_width(2)))).map_err(plot_err)?;
                chart
                    .draw_series([
                        line(vec![(x - 0.2, median), (x + 0.2, median)], 3),
                        line(vec![(x, q3), (x, hi)], 1),
                        line(vec![(x, q1), (x, lo)], 1),
                        line(vec![(x - 0.1, hi), (x + 0.1, hi)], 1),
                        line(vec![(x - 0.1, lo), (x + 0.1, lo)], 1),
                    ])
                    .map_err(plot_err)?;
            }
            // The runs themselves, to the right of the box: n is small.
            chart.draw_series(b.reached.iter().map(|&v| Circle::new((x + 0.3, v), 4, RUN_REACHED.filled()))).map_err(plot_err)?;
            chart.draw_series(b.not_reached.iter().map(|&v| Circle::new((x + 0.3, v), 4, RUN_NOT_REACHED.stroke_width(2)))).map_err(plot_err)?;
            if let Some(p) = b.paper_mean {
                chart.draw_series(std::iter::once(Cross::new((x - 0.3, p), 6, PAPER_MEAN.stroke_width(3)))).map_err(plot_err)?;
            }
            let (px, _) = to_px(x, yr.0);
            for (row, l) in b.label.iter().enumerate() {
                text(root, l, (px - text_width(l, 1) / 2, top + h + 12 + row as i32 * 12), 1, INK)?;
            }
        }
        axes(root, to_px, xr, yr, ("", "episodes"), XTicks::None)?;
        let head = "Episodes to goal";
        text(root, head, (left, 14), 2, INK)?;
        text(root, title, (left, 40), 1, INK)?;
        let rows = boxes.iter().map(|b| b.label.len()).max().unwrap_or(0) as i32;
        let mut legend = Legend { left, right: SIZE.0 as i32 - 10, at: (left, top + h + 24 + rows * 12) };
        legend.add(root, RUN_REACHED, "run that reached the goal")?;
        legend.add(root, RUN_NOT_REACHED, "run that did not (episodes it ran)")?;
        legend.add(root, PAPER_MEAN, "paper's mean (Table 1)")?;
        Ok(())
    })
}

/// Width, height and RGB pixels of a PNG written here (for checking figures).
pub fn read_png(path: &Path) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut reader = png::Decoder::new(file).read_info().with_context(|| format!("{} is not a PNG", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).with_context(|| format!("cannot decode {}", path.display()))?;
    anyhow::ensure!(info.color_type == png::ColorType::Rgb, "{}: not RGB", path.display());
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// How many pixels have exactly this colour.
pub fn pixels_of(pixels: &[u8], color: RGBColor) -> usize {
    pixels.chunks_exact(3).filter(|p| *p == [color.0, color.1, color.2]).count()
}

/// How many pixels of `region` have exactly this colour, in RGB `pixels` of an image
/// `width` pixels wide.
pub fn pixels_of_within(pixels: &[u8], width: u32, region: PixelBox, color: RGBColor) -> usize {
    let row_len = width as usize * 3;
    pixels
        .chunks_exact(row_len)
        .skip(region.top.max(0) as usize)
        .take(region.height.max(0) as usize)
        .map(|row| {
            let from = region.left.max(0) as usize * 3;
            let to = (from + region.width.max(0) as usize * 3).min(row_len);
            pixels_of(&row[from.min(to)..to], color)
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_numbers() {
        assert_eq!(ticks(-12.0, 28.0, 8.0), [-10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0, 25.0]);
        assert_eq!(ticks(0.0, 1.0, 8.0), [0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]);
        assert_eq!(label(0.6000000000000001), "0.6");
        assert_eq!(label(-5.0), "-5");
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let v = [1.0, 2.0, 4.0, 8.0, 16.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 0.5), 4.0);
        assert_eq!(quantile(&v, 0.25), 2.0);
        assert_eq!(quantile(&v, 0.875), 12.0);
        assert_eq!(quantile(&v, 1.0), 16.0);
        assert_eq!(quantile(&[7.0], 0.3), 7.0);
    }

    #[test]
    fn shares_of_generations_round_up_to_whole_generations() {
        let at = |g| ARCHIVE_SHARES_PCT.map(|pct| generations_at_share(g, pct));
        assert_eq!(at(10), [2, 4, 6, 8, 10]);
        assert_eq!(at(4), [1, 2, 3, 4, 4]);
        assert_eq!(at(2), [1, 1, 2, 2, 2]);
        assert_eq!(at(1), [1; 5]);
        // A run with no finished generation still shows its first.
        assert_eq!(at(0), [1; 5]);
        assert_eq!(at(u32::MAX)[4], u32::MAX);
    }

    /// `n` BCs of `generations` generations (as even a share as they divide into),
    /// 2 units apart in two lines below the start: far from the start's and the
    /// goal's markers and from each other, so each is a whole dot of its own.
    fn spread_points(n: usize, generations: u32, improved_every: Option<usize>) -> Vec<ArchivePoint> {
        (0..n)
            .map(|i| ArchivePoint {
                xy: [-10.0 + 2.0 * (i % 18) as f64, -10.0 + 2.0 * (i / 18) as f64],
                generation: (i * generations as usize / n) as u32,
                improved: improved_every.is_some_and(|k| i % k == k - 1),
            })
            .collect()
    }

    #[test]
    fn the_archive_grid_shows_each_rows_run_at_each_share_of_its_own_generations() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("grid.png");
        let spec = shared::env::EnvName::AntMaze.spec();
        let row = |label: &str, points, generations| ArchiveRow { label: vec![label.to_string()], spec: spec.clone(), points, generations };
        let rows = [
            // 2 BCs a generation for 10 generations.
            row("ten", spread_points(20, 10, None), 10),
            // 2 a generation for 5, every second one improved.
            row("five", spread_points(10, 5, Some(2)), 5),
            row("one", spread_points(1, 1, None), 1),
        ];
        draw_archive_grid(&path, &rows, "test").unwrap();
        let (w, h, px) = read_png(&path).unwrap();
        assert_eq!((w, h), archive_grid_size(3));
        assert_eq!((w, h), (1322, 860));
        let count = |r: usize, c: usize, color| pixels_of_within(&px, w, archive_grid_panel(&spec, r, c), color);
        // One BC's dot, from the row that has one in every panel.
        let dot = count(2, 0, POPULATION);
        assert!(dot > 4, "{dot}");
        for c in 0..ARCHIVE_SHARES_PCT.len() {
            assert_eq!(count(2, c, POPULATION), dot);
            // 20% of 10 generations is 2: 4 BCs, then 8, 12, 16, 20.
            assert_eq!(count(0, c, POPULATION), dot * 4 * (c + 1), "panel {c}");
            assert_eq!(count(0, c, IMPROVED), 0);
            // 20% of 5 is 1: one population BC and one improved, then 2 of each, ...
            assert_eq!((count(1, c, POPULATION), count(1, c, IMPROVED)), (dot * (c + 1), dot * (c + 1)), "panel {c}");
            // The maze under them: Ant-Maze is 18 wall cells of 25.
            for r in 0..3 {
                let b = archive_grid_panel(&spec, r, c);
                assert!(count(r, c, WALL) > (b.width * b.height) as usize / 2, "row {r} panel {c}: {}", count(r, c, WALL));
            }
        }
        // Every dot lies in its panel: outside them is only the legend's swatch.
        let in_panels: usize = (0..3).flat_map(|r| (0..5).map(move |c| (r, c))).map(|(r, c)| count(r, c, POPULATION)).sum();
        assert_eq!(pixels_of(&px, POPULATION) - in_panels, LEGEND_SWATCH);
        // Panels are side by side and rows one under the other, none overlapping.
        let (a, b, below) = (archive_grid_panel(&spec, 0, 0), archive_grid_panel(&spec, 0, 1), archive_grid_panel(&spec, 1, 0));
        assert!(a.left + a.width < b.left && a.top + a.height < below.top, "{a:?} {b:?} {below:?}");
        assert!(draw_archive_grid(&path, &[], "t").is_err());
    }

    /// A legend entry's swatch: 10 x 10 pixels.
    const LEGEND_SWATCH: usize = 100;

    #[test]
    fn episodes_to_goal_draws_boxes_runs_and_the_papers_means() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fig5.png");
        let boxes = [
            EpisodesBox { label: vec!["ns-rl".into(), "paper".into()], reached: vec![20_000.0, 23_580.0, 30_000.0], not_reached: vec![], paper_mean: Some(26_856.0) },
            EpisodesBox { label: vec!["ns-ga".into(), "paper".into()], reached: vec![], not_reached: vec![50_000.0], paper_mean: Some(33_290.0) },
        ];
        draw_episodes_to_goal(&path, &boxes, "ant-maze").unwrap();
        let (w, h, px) = read_png(&path).unwrap();
        assert_eq!((w, h), (900, 600));
        // Three filled dots and a legend swatch; a hollow dot and its swatch; two crosses and a swatch.
        assert!(pixels_of(&px, RUN_REACHED) > 3 * 40, "{}", pixels_of(&px, RUN_REACHED));
        assert!(pixels_of(&px, RUN_NOT_REACHED) > 100 + 20);
        assert!(pixels_of(&px, PAPER_MEAN) > 2 * 30 + 100);
        // Without runs or a paper mean in a colour, that colour is only its legend swatch.
        let only_reached = [EpisodesBox { label: vec!["x".into()], reached: vec![5.0], not_reached: vec![], paper_mean: None }];
        draw_episodes_to_goal(&path, &only_reached, "t").unwrap();
        let (_, _, px) = read_png(&path).unwrap();
        assert_eq!(pixels_of(&px, PAPER_MEAN), 100);
        assert_eq!(pixels_of(&px, RUN_NOT_REACHED), 100);
        assert!(draw_episodes_to_goal(&path, &[], "t").is_err());
    }
}

//! The typed spec of one maze environment and the geometry it implies.

use super::name::EnvName;
use super::layout::{Cell, Layout};

/// Rest height of the ant's torso above its floor.
pub const TORSO_REST_Z: f64 = 0.75;

/// How a movable block may move along one world axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AxisFreedom {
    Fixed,
    /// Unlimited slide joint.
    Free,
    /// Slide joint limited to [lo, hi] around the rest position.
    Limited { lo: f64, hi: f64 },
}

/// The movable block `B` of a layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MovableBlock {
    /// Freedom along x, y, z.
    pub axes: [AxisFreedom; 3],
    pub mass: f64,
    /// Horizontal size factor of the block's box (HIRO shrinks falling blocks so they fit the chasm).
    pub shrink: f64,
}

/// An axis-aligned box: centre and half-extents.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxGeom {
    pub center: [f64; 3],
    pub half: [f64; 3],
}

impl BoxGeom {
    /// Whether (x, y) lies inside the box's footprint.
    pub fn contains_xy(&self, x: f64, y: f64) -> bool {
        (x - self.center[0]).abs() <= self.half[0] && (y - self.center[1]).abs() <= self.half[1]
    }

    /// Top face height.
    pub fn top(&self) -> f64 {
        self.center[2] + self.half[2]
    }
}

/// A box standing on one maze cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellBox {
    /// (row, column) in the layout.
    pub cell: (usize, usize),
    pub geom: BoxGeom,
}

/// One environment, fully specified: what `sim-pool` builds and what the goal is.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    pub name: EnvName,
    pub layout: Layout,
    /// Side of one maze cell (HIRO's size_scaling).
    pub cell_size: f64,
    /// Height of walls, blocks and platforms.
    pub block_height: f64,
    /// Every non-chasm cell stands on a platform of `block_height`.
    pub elevated: bool,
    /// Goal (x, y).
    pub goal: [f64; 2],
    /// Goal height, where success is judged in 3-D (Ant-Fall).
    pub goal_z: Option<f64>,
    /// The block `B` cells become, if the layout has any.
    pub block: Option<MovableBlock>,
    /// An episode succeeds when its final distance to the goal is below this.
    pub success_threshold: f64,
    /// The route from the start cell to the goal's as the layout cells its legs run
    /// between, where every leg either runs along one row or joins two rows (Ant-Maze's
    /// U); None where the route is not such a chain (a block must be pushed first).
    pub corridor: Option<Vec<(usize, usize)>>,
}

impl EnvSpec {
    /// World (x, y) of a cell's centre: the start cell sits at the origin.
    pub fn cell_center(&self, row: usize, col: usize) -> [f64; 2] {
        let (ri, rj) = self.layout.start();
        [self.cell_size * (col as f64 - rj as f64), self.cell_size * (row as f64 - ri as f64)]
    }

    /// The cell whose square holds (x, y), if inside the grid.
    pub fn cell_at(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let (ri, rj) = self.layout.start();
        let col = (x / self.cell_size + rj as f64).round();
        let row = (y / self.cell_size + ri as f64).round();
        let inside = |v: f64, n: usize| v >= 0.0 && v < n as f64;
        (inside(row, self.layout.rows()) && inside(col, self.layout.cols())).then_some((row as usize, col as usize))
    }

    /// Height of the walkable surface: the platform top when elevated.
    pub fn floor_height(&self) -> f64 {
        if self.elevated {
            self.block_height
        } else {
            0.0
        }
    }

    /// Torso height at reset.
    pub fn torso_start_z(&self) -> f64 {
        TORSO_REST_Z + self.floor_height()
    }

    fn cell_box(&self, (row, col): (usize, usize), base_z: f64, shrink: f64) -> CellBox {
        let [x, y] = self.cell_center(row, col);
        let half = 0.5 * self.cell_size * shrink;
        let geom = BoxGeom { center: [x, y, base_z + 0.5 * self.block_height], half: [half, half, 0.5 * self.block_height] };
        CellBox { cell: (row, col), geom }
    }

    fn cells_of(&self, kind: Cell) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.layout.iter().filter(move |&(_, c)| c == kind).map(|(rc, _)| rc)
    }

    /// Fixed wall boxes, standing on the floor or platform.
    pub fn walls(&self) -> Vec<CellBox> {
        self.cells_of(Cell::Wall).map(|rc| self.cell_box(rc, self.floor_height(), 1.0)).collect()
    }

    /// Platform boxes under every non-chasm cell (none unless elevated).
    pub fn platforms(&self) -> Vec<CellBox> {
        if !self.elevated {
            return Vec::new();
        }
        self.layout
            .iter()
            .filter(|&(_, c)| c != Cell::Chasm)
            .map(|(rc, _)| self.cell_box(rc, 0.0, 1.0))
            .collect()
    }

    /// Movable blocks at rest, with their freedom.
    pub fn movable_blocks(&self) -> Vec<(CellBox, MovableBlock)> {
        let Some(block) = self.block else { return Vec::new() };
        self.cells_of(Cell::Block).map(|rc| (self.cell_box(rc, self.floor_height(), block.shrink), block)).collect()
    }

    /// Chasm cells' centres.
    pub fn chasms(&self) -> Vec<[f64; 2]> {
        self.cells_of(Cell::Chasm).map(|(i, j)| self.cell_center(i, j)).collect()
    }

    /// Distance from a final torso position to the goal: x, y, and z where the env judges in 3-D.
    pub fn goal_distance(&self, torso: [f64; 3]) -> f64 {
        let dx = torso[0] - self.goal[0];
        let dy = torso[1] - self.goal[1];
        let dz = self.goal_z.map_or(0.0, |z| torso[2] - z);
        (dx * dx + dy * dy + dz * dz).sqrt()
    }

    pub fn is_success(&self, torso: [f64; 3]) -> bool {
        self.goal_distance(torso) < self.success_threshold
    }

    /// How far along [`EnvSpec::corridor`] a final (x, y) is: the length of the legs
    /// before the leg that owns the point's row, plus the point's offset along that
    /// leg from its first cell (not clamped: a point past a corner counts on). A leg
    /// along a row owns that row; a leg between two rows owns the rows strictly
    /// between; a row outside the corridor's counts as the nearest corridor row.
    /// README's "furthest along the corridor" figures (`results --corridor-at`): the
    /// goal is 48 on Ant-Maze, where the distance to the goal says little until the
    /// last leg.
    pub fn corridor_progress(&self, x: f64, y: f64) -> Option<f64> {
        let cells = self.corridor.as_ref()?;
        let (ri, _) = self.layout.start();
        let (lo, hi) = cells.iter().fold((usize::MAX, 0), |(lo, hi), &(r, _)| (lo.min(r), hi.max(r)));
        let row = (y / self.cell_size + ri as f64).round().clamp(lo as f64, hi as f64) as usize;
        let mut before = 0.0;
        for leg in cells.windows(2) {
            let (a, b) = (self.cell_center(leg[0].0, leg[0].1), self.cell_center(leg[1].0, leg[1].1));
            let length = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let (r0, r1) = (leg[0].0.min(leg[1].0), leg[0].0.max(leg[1].0));
            let owns = if r0 == r1 { row == r0 } else { r0 < row && row < r1 };
            if owns {
                let along = ((x - a[0]) * (b[0] - a[0]) + (y - a[1]) * (b[1] - a[1])) / length;
                return Some(before + along);
            }
            before += length;
        }
        None
    }

    /// The same env with another success threshold.
    pub fn with_success_threshold(mut self, threshold: f64) -> EnvSpec {
        self.success_threshold = threshold;
        self
    }
}

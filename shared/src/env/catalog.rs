//! The three environments of the paper, as data (docs/reference.md#envs): the
//! spec behind each [`EnvName`].

use super::layout::Layout;
use super::name::EnvName;
use super::spec::{AxisFreedom, EnvSpec, MovableBlock};
use super::DEFAULT_SUCCESS_THRESHOLD;

/// HIRO's size_scaling and maze height (0.5 * 8).
const CELL_SIZE: f64 = 8.0;
const BLOCK_HEIGHT: f64 = 4.0;

impl EnvName {
    /// The env's full spec with the default success threshold.
    pub fn spec(self) -> EnvSpec {
        let corridor = match self {
            // Right along row 1, up the right-hand column, back left along row 3.
            EnvName::AntMaze => Some(vec![(1, 1), (1, 3), (3, 3), (3, 1)]),
            EnvName::AntPush | EnvName::AntFall => None,
        };
        let (layout, goal, goal_z, elevated, block) = match self {
            // U-shaped corridor: right, down, back left.
            EnvName::AntMaze => ("11111 / 1r001 / 11101 / 10001 / 11111", [0.0, 16.0], None, false, None),
            // Go left, push B right, then go up.
            EnvName::AntPush => (
                "11111 / 10r11 / 10B01 / 11011 / 11111",
                [0.0, 19.0],
                None,
                false,
                Some(MovableBlock { axes: [AxisFreedom::Free, AxisFreedom::Free, AxisFreedom::Fixed], mass: 0.0002, shrink: 1.0 }),
            ),
            // Push B into the chasm, then walk over it.
            EnvName::AntFall => (
                "1111 / 1r01 / 10B1 / 1--1 / 1001 / 1111",
                [0.0, 27.0],
                Some(4.5),
                true,
                Some(MovableBlock {
                    axes: [
                        AxisFreedom::Fixed,
                        AxisFreedom::Limited { lo: -CELL_SIZE, hi: CELL_SIZE },
                        AxisFreedom::Limited { lo: -BLOCK_HEIGHT, hi: 0.0 },
                    ],
                    mass: 0.001,
                    shrink: 0.99,
                }),
            ),
        };
        EnvSpec {
            name: self,
            layout: Layout::parse(layout).expect("built-in layouts are valid"),
            cell_size: CELL_SIZE,
            block_height: BLOCK_HEIGHT,
            elevated,
            goal,
            goal_z,
            block,
            success_threshold: DEFAULT_SUCCESS_THRESHOLD,
            corridor,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Cell, CellBox};

    // Facts below are typed in from docs/reference.md#mazes, independently of the
    // layout strings above.

    fn centers(boxes: &[CellBox]) -> Vec<[f64; 3]> {
        let mut c: Vec<[f64; 3]> = boxes.iter().map(|b| b.geom.center).collect();
        c.sort_by(|a, b| a.partial_cmp(b).unwrap());
        c
    }

    #[test]
    fn ant_maze_geometry() {
        let s = EnvName::AntMaze.spec();
        assert_eq!((s.layout.rows(), s.layout.cols()), (5, 5));
        assert_eq!(s.cell_center(1, 1), [0.0, 0.0]);
        assert_eq!(s.goal, [0.0, 16.0]);
        assert_eq!(s.cell_at(0.0, 16.0), Some((3, 1)));
        assert_ne!(s.layout.cell(3, 1), Cell::Wall);
        // 25 cells minus the free corridor (1,1) (1,2) (1,3) (2,3) (3,1) (3,2) (3,3).
        let walls = s.walls();
        assert_eq!(walls.len(), 18);
        for w in &walls {
            assert_eq!(w.geom.half, [4.0, 4.0, 2.0]);
            assert_eq!(w.geom.center[2], 2.0);
            assert_eq!(s.layout.cell(w.cell.0, w.cell.1), Cell::Wall);
        }
        // The inner wall of the U: cells (2,1) and (2,2) at y = 8.
        let inner: Vec<[f64; 3]> = centers(&walls).into_iter().filter(|c| c[1] == 8.0).collect();
        assert_eq!(inner, vec![[-8.0, 8.0, 2.0], [0.0, 8.0, 2.0], [8.0, 8.0, 2.0], [24.0, 8.0, 2.0]]);
        assert!(s.platforms().is_empty() && s.movable_blocks().is_empty() && s.chasms().is_empty());
        assert_eq!(s.torso_start_z(), 0.75);
    }

    #[test]
    fn ant_maze_corridor_progress_runs_along_the_u() {
        let s = EnvName::AntMaze.spec();
        let at = |x: f64, y: f64| s.corridor_progress(x, y).unwrap();
        // The first corridor (y below 4) counts x, the right-hand one 16 + y, the top
        // one 32 + (16 - x): the goal (0, 16) is 48, the path's length.
        for (x, y, want) in [(0.0, 0.0, 0.0), (-3.0, 1.0, -3.0), (10.0, -2.0, 10.0), (19.0, 3.9, 19.0), (17.0, 4.0, 20.0), (15.0, 11.0, 27.0), (16.0, 12.0, 32.0), (8.0, 18.0, 40.0), (0.0, 16.0, 48.0), (-2.0, 30.0, 50.0)] {
            assert!((at(x, y) - want).abs() < 1e-12, "({x}, {y}): {} not {want}", at(x, y));
        }
        assert!(EnvName::AntPush.spec().corridor_progress(0.0, 0.0).is_none() && EnvName::AntFall.spec().corridor.is_none());
    }

    #[test]
    fn ant_push_geometry() {
        let s = EnvName::AntPush.spec();
        assert_eq!(s.layout.start(), (1, 2));
        assert_eq!(s.goal, [0.0, 19.0]);
        let (goal_row, goal_col) = s.cell_at(0.0, 19.0).unwrap();
        assert_ne!(s.layout.cell(goal_row, goal_col), Cell::Wall);
        let blocks = s.movable_blocks();
        assert_eq!(blocks.len(), 1);
        let (CellBox { cell, geom }, block) = blocks[0];
        assert_eq!(cell, (2, 2));
        assert_eq!(geom.center, [0.0, 8.0, 2.0]);
        assert_eq!(geom.half, [4.0, 4.0, 2.0]);
        assert_eq!(block.mass, 0.0002);
        assert_eq!(block.axes, [AxisFreedom::Free, AxisFreedom::Free, AxisFreedom::Fixed]);
        // Free cells: (1,1) (1,2)=r (2,1) (2,3) (3,2), plus B at (2,2).
        assert_eq!(s.walls().len(), 25 - 6);
        let free = [[-8.0, 0.0], [0.0, 0.0], [-8.0, 8.0], [8.0, 8.0], [0.0, 16.0], [0.0, 8.0]];
        assert!(s.walls().iter().all(|w| !free.iter().any(|f| w.geom.contains_xy(f[0], f[1]))));
    }

    #[test]
    fn ant_fall_geometry() {
        let s = EnvName::AntFall.spec();
        assert_eq!((s.layout.rows(), s.layout.cols()), (6, 4));
        assert_eq!(s.goal, [0.0, 27.0]);
        assert_eq!(s.goal_z, Some(4.5));
        assert_eq!(s.torso_start_z(), 4.75);
        let mut chasms = s.chasms();
        chasms.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(chasms, vec![[0.0, 16.0], [8.0, 16.0]]);
        let platforms = s.platforms();
        assert_eq!(platforms.len(), 24 - 2);
        for p in &platforms {
            assert_eq!(p.geom.center[2], 2.0);
            assert_eq!(p.geom.top(), 4.0);
            assert!(!chasms.iter().any(|c| p.geom.center[..2] == c[..]));
        }
        assert!(s.walls().iter().all(|w| w.geom.center[2] == 6.0));
        let (CellBox { geom, .. }, block) = s.movable_blocks()[0];
        assert_eq!(geom.center, [8.0, 8.0, 6.0]);
        assert!((geom.half[0] - 3.96).abs() < 1e-12 && (geom.half[1] - 3.96).abs() < 1e-12 && geom.half[2] == 2.0);
        assert_eq!(block.mass, 0.001);
        assert_eq!(block.axes[1], AxisFreedom::Limited { lo: -8.0, hi: 8.0 });
        assert_eq!(block.axes[2], AxisFreedom::Limited { lo: -4.0, hi: 0.0 });
        let (goal_row, goal_col) = s.cell_at(0.0, 27.0).unwrap();
        assert_eq!(s.layout.cell(goal_row, goal_col), Cell::Free);
    }

    #[test]
    fn success_uses_threshold_and_fall_height() {
        let maze = EnvName::AntMaze.spec();
        assert!(maze.is_success([0.0, 12.0, 0.5]));
        assert!(!maze.is_success([0.0, 10.0, 0.5]));
        assert!(!maze.clone().with_success_threshold(3.0).is_success([0.0, 12.0, 0.5]));
        let fall = EnvName::AntFall.spec();
        assert!(fall.is_success([0.0, 24.0, 4.5]));
        // 3 away in x, y and fallen to the ground: z adds 4 to the distance.
        assert!(!fall.is_success([0.0, 24.0, 0.5]));
        assert!((fall.goal_distance([0.0, 24.0, 0.5]) - 5.0).abs() < 1e-12);
    }
}

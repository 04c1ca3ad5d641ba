//! Maze layouts as HIRO writes them: rows of cells, row 0 first.

use std::fmt;

/// One maze cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cell {
    /// `1`: a fixed wall block.
    Wall,
    /// `0`: free floor (or platform, when elevated).
    Free,
    /// `r`: the ant's start; free floor.
    Start,
    /// `B`: a movable block resting on this cell.
    Block,
    /// `-`: no floor and no platform (only meaningful when elevated).
    Chasm,
}

impl Cell {
    fn from_char(c: char) -> Option<Cell> {
        Some(match c {
            '1' => Cell::Wall,
            '0' => Cell::Free,
            'r' => Cell::Start,
            'B' => Cell::Block,
            '-' => Cell::Chasm,
            _ => return None,
        })
    }
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum LayoutError {
    #[error("layout is empty")]
    Empty,
    #[error("layout row {row} has {len} cells, row 0 has {expected}")]
    Ragged { row: usize, len: usize, expected: usize },
    #[error("layout row {row} column {col}: unknown cell {found:?} (expected one of 1 0 r B -)")]
    UnknownCell { row: usize, col: usize, found: char },
    #[error("layout needs exactly one start cell `r`, found {0}")]
    StartCount(usize),
}

/// A rectangular grid of cells with exactly one start.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    rows: usize,
    cols: usize,
    cells: Vec<Cell>,
    start: (usize, usize),
}

impl Layout {
    /// Parses rows separated by `/` (spaces ignored), e.g. `11111 / 1r001 / ...`.
    pub fn parse(text: &str) -> Result<Layout, LayoutError> {
        let rows: Vec<Vec<char>> = text
            .split('/')
            .map(|row| row.chars().filter(|c| !c.is_whitespace()).collect::<Vec<_>>())
            .filter(|row| !row.is_empty())
            .collect();
        let expected = rows.first().map(Vec::len).ok_or(LayoutError::Empty)?;
        let mut cells = Vec::with_capacity(rows.len() * expected);
        let mut starts = Vec::new();
        for (i, row) in rows.iter().enumerate() {
            if row.len() != expected {
                return Err(LayoutError::Ragged { row: i, len: row.len(), expected });
            }
            for (j, &c) in row.iter().enumerate() {
                let cell = Cell::from_char(c).ok_or(LayoutError::UnknownCell { row: i, col: j, found: c })?;
                if cell == Cell::Start {
                    starts.push((i, j));
                }
                cells.push(cell);
            }
        }
        if starts.len() != 1 {
            return Err(LayoutError::StartCount(starts.len()));
        }
        Ok(Layout { rows: rows.len(), cols: expected, cells, start: starts[0] })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// (row, column) of the start cell `r`.
    pub fn start(&self) -> (usize, usize) {
        self.start
    }

    pub fn cell(&self, row: usize, col: usize) -> Cell {
        self.cells[row * self.cols + col]
    }

    /// Every cell with its (row, column), row-major.
    pub fn iter(&self) -> impl Iterator<Item = ((usize, usize), Cell)> + '_ {
        self.cells.iter().enumerate().map(move |(k, &c)| ((k / self.cols, k % self.cols), c))
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for i in 0..self.rows {
            if i > 0 {
                f.write_str(" / ")?;
            }
            for j in 0..self.cols {
                let c = match self.cell(i, j) {
                    Cell::Wall => '1',
                    Cell::Free => '0',
                    Cell::Start => 'r',
                    Cell::Block => 'B',
                    Cell::Chasm => '-',
                };
                write!(f, "{c}")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_back() {
        let text = "11111 / 1r001 / 11101 / 10001 / 11111";
        let layout = Layout::parse(text).unwrap();
        assert_eq!((layout.rows(), layout.cols()), (5, 5));
        assert_eq!(layout.start(), (1, 1));
        assert_eq!(layout.cell(2, 3), Cell::Free);
        assert_eq!(layout.cell(2, 2), Cell::Wall);
        assert_eq!(layout.to_string(), text);
    }

    #[test]
    fn rejects_bad_layouts() {
        assert_eq!(Layout::parse(""), Err(LayoutError::Empty));
        assert_eq!(Layout::parse("1r1/11"), Err(LayoutError::Ragged { row: 1, len: 2, expected: 3 }));
        assert_eq!(Layout::parse("1r1/1x1"), Err(LayoutError::UnknownCell { row: 1, col: 1, found: 'x' }));
        assert_eq!(Layout::parse("111/101"), Err(LayoutError::StartCount(0)));
        assert_eq!(Layout::parse("rr1/101"), Err(LayoutError::StartCount(2)));
    }
}

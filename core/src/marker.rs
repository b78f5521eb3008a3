//! The marker pattern of FORMATS.md §2: geometry in the marker frame M,
//! encoding of an ID to its cell grid, and decoding in any rotation.
//!
//! A marker is a square retro-reflective frame around an `N x N` grid of
//! small squares. Cell `(0, 0)` is always set (it fixes the orientation), the
//! three other corner cells are always blank, and the remaining `N*N - 4`
//! cells carry the ID bits in row-major order, most significant first.

use crate::error::{Error, Result};

/// Smallest supported grid size N.
pub const MIN_GRID: u32 = 3;
/// Largest supported grid size N (`8*8 - 4 = 60` bits fit a `u64`).
pub const MAX_GRID: u32 = 8;

/// The physical shape of a family of markers (FORMATS.md §2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerType {
    /// Outer edge length of the square frame, in metres.
    pub edge_m: f64,
    /// Width of the retro-reflective frame, in metres.
    pub frame_m: f64,
    /// Number of grid points per side inside the frame (N).
    pub grid: u32,
    /// Edge length of each small retro-reflective square, in metres.
    pub cell_m: f64,
}

impl MarkerType {
    /// The reference experiment's small marker: 16 cm, 1 cm frame, 4x4, 1 cm cells.
    pub const SMALL: MarkerType = MarkerType {
        edge_m: 0.16,
        frame_m: 0.01,
        grid: 4,
        cell_m: 0.01,
    };
    /// The reference experiment's large marker: 28 cm, 1 cm frame, 4x4, 2 cm cells.
    pub const LARGE: MarkerType = MarkerType {
        edge_m: 0.28,
        frame_m: 0.01,
        grid: 4,
        cell_m: 0.02,
    };

    /// A validated marker type.
    pub fn new(edge_m: f64, frame_m: f64, grid: u32, cell_m: f64) -> Result<Self> {
        let t = MarkerType {
            edge_m,
            frame_m,
            grid,
            cell_m,
        };
        t.validate()?;
        Ok(t)
    }

    /// Checks that the numbers describe a buildable marker: positive sizes,
    /// a frame narrower than half the edge, a supported grid, and cells that
    /// fit their pitch without touching each other or the frame.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(Error::InvalidMarkerType(why));
        if !(self.edge_m.is_finite() && self.edge_m > 0.0) {
            return bad(format!("edge_m must be positive, got {}", self.edge_m));
        }
        if !(self.frame_m.is_finite() && self.frame_m > 0.0) {
            return bad(format!("frame_m must be positive, got {}", self.frame_m));
        }
        if 2.0 * self.frame_m >= self.edge_m {
            return bad(format!(
                "frame_m {} leaves no room inside an edge of {}",
                self.frame_m, self.edge_m
            ));
        }
        if !(MIN_GRID..=MAX_GRID).contains(&self.grid) {
            return Err(Error::UnsupportedGrid(self.grid));
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return bad(format!("cell_m must be positive, got {}", self.cell_m));
        }
        if self.cell_m >= self.pitch_m() {
            return bad(format!(
                "cell_m {} does not fit the grid pitch {:.6} (cells would touch)",
                self.cell_m,
                self.pitch_m()
            ));
        }
        Ok(())
    }

    /// Grid pitch `p = (edge_m - 2 frame_m) / N`.
    pub fn pitch_m(&self) -> f64 {
        (self.edge_m - 2.0 * self.frame_m) / f64::from(self.grid)
    }

    /// Number of ID bits, `N*N - 4`.
    pub fn id_bits(&self) -> u32 {
        id_bits(self.grid)
    }

    /// Number of distinct IDs, `2^(N*N - 4)`.
    pub fn id_count(&self) -> u64 {
        1u64 << self.id_bits()
    }

    /// The outer corners of the frame in M (z = 0), in FORMATS.md §2 order:
    /// top-left, top-right, bottom-right, bottom-left.
    pub fn corners_m(&self) -> [[f64; 2]; 4] {
        let h = self.edge_m / 2.0;
        [[-h, h], [h, h], [h, -h], [-h, -h]]
    }

    /// The inner corners of the frame (the hole's edge), same order.
    pub fn inner_corners_m(&self) -> [[f64; 2]; 4] {
        let h = self.edge_m / 2.0 - self.frame_m;
        [[-h, h], [h, h], [h, -h], [-h, -h]]
    }

    /// Centre of cell `(row, col)` in M.
    pub fn cell_centre_m(&self, row: u32, col: u32) -> [f64; 2] {
        let p = self.pitch_m();
        let x = -self.edge_m / 2.0 + self.frame_m + (f64::from(col) + 0.5) * p;
        let y = self.edge_m / 2.0 - self.frame_m - (f64::from(row) + 0.5) * p;
        [x, y]
    }

    /// The corners of the square of cell `(row, col)` in M, in the same
    /// top-left, top-right, bottom-right, bottom-left order.
    pub fn cell_square_m(&self, row: u32, col: u32) -> [[f64; 2]; 4] {
        let [x, y] = self.cell_centre_m(row, col);
        let h = self.cell_m / 2.0;
        [
            [x - h, y + h],
            [x + h, y + h],
            [x + h, y - h],
            [x - h, y - h],
        ]
    }

    /// The cell grid of `id`, or an error if it does not fit the grid.
    pub fn encode(&self, id: u64) -> Result<CellGrid> {
        CellGrid::encode(self.grid, id)
    }

    /// Whether the point `(x, y)` of M lies on retro-reflective film of the
    /// marker whose cells are `grid`: in the frame or in a set cell.
    /// Boundaries are half-open so that tiling samples count each area once.
    pub fn is_reflective(&self, cells: &CellGrid, x: f64, y: f64) -> bool {
        let h = self.edge_m / 2.0;
        if !(x >= -h && x < h && y > -h && y <= h) {
            return false;
        }
        let hi = h - self.frame_m;
        if !(x >= -hi && x < hi && y > -hi && y <= hi) {
            return true; // in the frame
        }
        let p = self.pitch_m();
        let col_f = (x + hi) / p;
        let row_f = (hi - y) / p;
        let (col, row) = (col_f.floor(), row_f.floor());
        if col < 0.0 || row < 0.0 || col >= f64::from(self.grid) || row >= f64::from(self.grid) {
            return false;
        }
        // Offset from the cell centre, in metres.
        let dx = (col_f - col - 0.5) * p;
        let dy = (row_f - row - 0.5) * p;
        let hc = self.cell_m / 2.0;
        // Truncation is exact here: row and col are small non-negative integers.
        let (row, col) = (row as u32, col as u32);
        dx >= -hc && dx < hc && dy >= -hc && dy < hc && cells.get(row, col)
    }
}

/// Number of ID bits of an `n x n` grid.
pub fn id_bits(n: u32) -> u32 {
    n * n - 4
}

/// The set/blank state of every cell of an `N x N` marker grid.
///
/// Bit `r * N + c` is cell `(r, c)`; rows count from the top, columns from
/// the left, as read on the reflective face with the orientation cell
/// top-left (FORMATS.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CellGrid {
    n: u32,
    bits: u64,
}

/// A decoded grid: the ID and how the grid was turned when it was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    /// The marker ID.
    pub id: u64,
    /// Clockwise quarter turns that bring the sampled grid upright
    /// (orientation cell top-left): `sampled.rotated_cw(rotation)` is the
    /// canonical grid of `id`.
    pub rotation: u8,
}

impl CellGrid {
    /// An all-blank `n x n` grid (not a valid marker: the orientation cell
    /// is not set). Fails for unsupported sizes.
    pub fn blank(n: u32) -> Result<Self> {
        if !(MIN_GRID..=MAX_GRID).contains(&n) {
            return Err(Error::UnsupportedGrid(n));
        }
        Ok(CellGrid { n, bits: 0 })
    }

    /// The canonical grid of `id` on an `n x n` marker.
    pub fn encode(n: u32, id: u64) -> Result<Self> {
        let blank = Self::blank(n)?;
        let bits = id_bits(n);
        let max = (1u64 << bits) - 1;
        if id > max {
            return Err(Error::IdOutOfRange { id, grid: n, max });
        }
        // The orientation cell, then the ID's bits into the data cells in
        // `data_cells` order (row-major, corners skipped), set directly:
        // the server encodes every detection a wearable sends.
        let mut grid = 1u64;
        let mut k = bits;
        let m = n - 1;
        for r in 0..n {
            for c in 0..n {
                if (r == 0 || r == m) && (c == 0 || c == m) {
                    continue;
                }
                k -= 1;
                grid |= ((id >> k) & 1) << (r * n + c);
            }
        }
        Ok(CellGrid {
            bits: grid,
            ..blank
        })
    }

    /// A grid from its raw bits (bit `r * n + c` is cell `(r, c)`).
    pub fn from_bits(n: u32, bits: u64) -> Result<Self> {
        let g = Self::blank(n)?;
        let mask = if n * n == 64 {
            u64::MAX
        } else {
            (1u64 << (n * n)) - 1
        };
        Ok(CellGrid {
            bits: bits & mask,
            ..g
        })
    }

    /// Grid size N.
    pub fn size(&self) -> u32 {
        self.n
    }

    /// Raw bits, `r * N + c`.
    pub fn bits(&self) -> u64 {
        self.bits
    }

    /// Whether cell `(row, col)` is set. Cells outside the grid are blank.
    pub fn get(&self, row: u32, col: u32) -> bool {
        row < self.n && col < self.n && (self.bits >> (row * self.n + col)) & 1 == 1
    }

    /// Sets or clears cell `(row, col)`; cells outside the grid are ignored.
    pub fn set(&mut self, row: u32, col: u32, value: bool) {
        if row >= self.n || col >= self.n {
            return;
        }
        let bit = 1u64 << (row * self.n + col);
        if value {
            self.bits |= bit;
        } else {
            self.bits &= !bit;
        }
    }

    /// The grid turned clockwise by `quarter_turns` quarter turns, as the
    /// picture of the marker would turn: the top-left cell goes top-right.
    pub fn rotated_cw(&self, quarter_turns: u8) -> CellGrid {
        let mut g = *self;
        for _ in 0..quarter_turns % 4 {
            let mut out = CellGrid { n: self.n, bits: 0 };
            for r in 0..self.n {
                for c in 0..self.n {
                    // new(r, c) = old(N-1-c, r)
                    out.set(r, c, g.get(self.n - 1 - c, r));
                }
            }
            g = out;
        }
        g
    }

    /// Number of cells in which two grids of the same size differ
    /// (`u32::MAX` for grids of different sizes).
    pub fn hamming(&self, other: &CellGrid) -> u32 {
        if self.n != other.n {
            return u32::MAX;
        }
        (self.bits ^ other.bits).count_ones()
    }

    /// Whether the corner cells follow the rule: `(0, 0)` set, the other
    /// three blank.
    pub fn is_upright(&self) -> bool {
        let m = self.n - 1;
        self.get(0, 0) && !self.get(0, m) && !self.get(m, 0) && !self.get(m, m)
    }

    /// The ID of an upright grid, or `None` if its corners break the rule.
    pub fn id(&self) -> Option<u64> {
        if !self.is_upright() {
            return None;
        }
        let mut id = 0u64;
        for (r, c) in data_cells(self.n) {
            id = (id << 1) | u64::from(self.get(r, c));
        }
        Some(id)
    }

    /// Decodes a grid sampled in any of the four rotations. Exactly one
    /// rotation can satisfy the corner rule, since exactly one corner is set;
    /// a grid with zero or several set corners is refused (`None`).
    pub fn decode(&self) -> Option<Decoded> {
        (0..4u8).find_map(|k| {
            self.rotated_cw(k)
                .id()
                .map(|id| Decoded { id, rotation: k })
        })
    }
}

/// The data cells of an `n x n` grid in bit order (row-major, corners
/// skipped), most significant bit first.
pub fn data_cells(n: u32) -> impl Iterator<Item = (u32, u32)> {
    let m = n.saturating_sub(1);
    (0..n)
        .flat_map(move |r| (0..n).map(move |c| (r, c)))
        .filter(move |&(r, c)| !((r == 0 || r == m) && (c == 0 || c == m)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_puts_the_bits_in_data_cells_order() {
        for n in MIN_GRID..=MAX_GRID {
            let max = (1u64 << id_bits(n)) - 1;
            for id in [0, 1, 0b1011 & max, max, 0x5a5a_5a5a_5a5a & max] {
                let mut g = CellGrid::blank(n).unwrap();
                g.set(0, 0, true);
                let mut k = id_bits(n);
                for (r, c) in data_cells(n) {
                    k -= 1;
                    g.set(r, c, (id >> k) & 1 == 1);
                }
                assert_eq!(CellGrid::encode(n, id).unwrap(), g, "n {n} id {id}");
            }
        }
    }

    /// Builds a grid from rows of `#` (set) and `.` (blank).
    fn grid(rows: &[&str]) -> CellGrid {
        let n = rows.len() as u32;
        let mut g = CellGrid::blank(n).unwrap();
        for (r, row) in rows.iter().enumerate() {
            assert_eq!(row.len(), rows.len(), "rows must be square");
            for (c, ch) in row.chars().enumerate() {
                g.set(r as u32, c as u32, ch == '#');
            }
        }
        g
    }

    #[track_caller]
    fn check_encode(id: u64, rows: &[&str]) {
        let expected = grid(rows);
        assert_eq!(CellGrid::encode(4, id).unwrap(), expected, "encode({id})");
        assert_eq!(expected.decode(), Some(Decoded { id, rotation: 0 }));
    }

    #[test]
    fn hand_worked_examples_n4() {
        // 12 data bits, row-major skipping the corners:
        // row 0: (0,1) (0,2)         -> bits 11, 10
        // row 1: (1,0) .. (1,3)      -> bits 9..6
        // row 2: (2,0) .. (2,3)      -> bits 5..2
        // row 3: (3,1) (3,2)         -> bits 1, 0
        check_encode(0, &["#...", "....", "....", "...."]);
        check_encode(1, &["#...", "....", "....", "..#."]);
        check_encode(2, &["#...", "....", "....", ".#.."]);
        // 17 = 0b0000_0001_0001: bit 4 -> (2,1), bit 0 -> (3,2)
        check_encode(17, &["#...", "....", ".#..", "..#."]);
        // 2048 = bit 11 -> (0,1)
        check_encode(2048, &["##..", "....", "....", "...."]);
        // 4095: every data cell set
        check_encode(4095, &["###.", "####", "####", ".##."]);
        // 0b1010_0101_1100: bits 11..0 = 1 0 | 1 0 0 1 | 0 1 1 1 | 0 0
        check_encode(0b1010_0101_1100, &["##..", "#..#", ".###", "...."]);
    }

    #[test]
    fn rotation_moves_top_left_to_top_right() {
        let g = grid(&["#...", "....", "....", "...."]);
        assert_eq!(g.rotated_cw(1), grid(&["...#", "....", "....", "...."]));
        assert_eq!(g.rotated_cw(2), grid(&["....", "....", "....", "...#"]));
        assert_eq!(g.rotated_cw(3), grid(&["....", "....", "....", "#..."]));
        let h = grid(&["##..", "....", "....", "...."]);
        assert_eq!(h.rotated_cw(1), grid(&["...#", "...#", "....", "...."]));
    }

    #[test]
    fn decode_reports_rotation() {
        // id 17 turned a quarter clockwise must be turned three more to be upright.
        let g = CellGrid::encode(4, 17).unwrap();
        let turned = g.rotated_cw(1);
        assert_eq!(
            turned.decode(),
            Some(Decoded {
                id: 17,
                rotation: 3
            })
        );
        assert_eq!(turned.rotated_cw(3), g);
    }

    #[test]
    fn exhaustive_round_trip_n4() {
        for id in 0..4096 {
            let g = CellGrid::encode(4, id).unwrap();
            for k in 0..4u8 {
                let d = g.rotated_cw(k).decode().unwrap();
                assert_eq!(d.id, id);
                assert_eq!(g.rotated_cw(k).rotated_cw(d.rotation), g);
            }
        }
    }

    #[test]
    fn round_trip_n3_to_n6() {
        for n in 3..=6u32 {
            let count = 1u64 << id_bits(n);
            // N = 3, 4 exhaustive; 5 and 6 on a spread of IDs incl. the extremes.
            let step = (count / 20_000).max(1);
            let ids = (0..count)
                .step_by(step as usize)
                .chain([count - 1, count / 2 + 1]);
            for id in ids {
                let g = CellGrid::encode(n, id).unwrap();
                assert!(g.is_upright());
                for k in 0..4u8 {
                    let d = g.rotated_cw(k).decode().unwrap();
                    assert_eq!((d.id, g.rotated_cw(k).rotated_cw(d.rotation)), (id, g));
                }
            }
        }
    }

    #[test]
    fn corner_rule_violations_are_refused() {
        assert_eq!(grid(&["....", "....", "....", "...."]).decode(), None);
        assert_eq!(grid(&["#..#", "....", "....", "...."]).decode(), None);
        assert_eq!(grid(&["#...", "....", "....", "#..#"]).decode(), None);
        assert_eq!(grid(&["#..#", "....", "....", "#..#"]).decode(), None);
    }

    #[test]
    fn id_out_of_range_is_an_error() {
        assert!(matches!(
            CellGrid::encode(4, 4096),
            Err(Error::IdOutOfRange { max: 4095, .. })
        ));
        assert!(CellGrid::encode(8, (1 << 60) - 1).is_ok());
        assert_eq!(CellGrid::encode(2, 0), Err(Error::UnsupportedGrid(2)));
        assert_eq!(CellGrid::encode(9, 0), Err(Error::UnsupportedGrid(9)));
    }

    #[test]
    fn geometry_matches_formats() {
        let s = MarkerType::SMALL;
        s.validate().unwrap();
        MarkerType::LARGE.validate().unwrap();
        assert!((s.pitch_m() - 0.035).abs() < 1e-12);
        // Cell (0,0): x = -0.08 + 0.01 + 0.5*0.035
        let [x, y] = s.cell_centre_m(0, 0);
        assert!((x - (-0.0525)).abs() < 1e-12 && (y - 0.0525).abs() < 1e-12);
        let [x, y] = s.cell_centre_m(3, 2);
        assert!((x - 0.0175).abs() < 1e-12 && (y + 0.0525).abs() < 1e-12);
        assert_eq!(s.corners_m()[0], [-0.08, 0.08]);
        assert_eq!(s.corners_m()[2], [0.08, -0.08]);
        let cells = s.encode(17).unwrap();
        assert!(s.is_reflective(&cells, -0.075, 0.0)); // frame
        assert!(s.is_reflective(&cells, -0.0525, 0.0525)); // orientation cell
        assert!(!s.is_reflective(&cells, 0.0525, 0.0525)); // blank corner
        assert!(!s.is_reflective(&cells, -0.0525 + 0.006, 0.0525)); // beside the cell
        assert!(!s.is_reflective(&cells, 0.0, 0.081)); // outside
    }

    #[test]
    fn invalid_types_are_refused() {
        assert!(MarkerType::new(0.16, 0.08, 4, 0.01).is_err());
        assert!(MarkerType::new(0.16, 0.01, 4, 0.035).is_err());
        assert!(MarkerType::new(-1.0, 0.01, 4, 0.01).is_err());
        assert!(MarkerType::new(0.16, 0.01, 10, 0.01).is_err());
        assert!(MarkerType::new(f64::NAN, 0.01, 4, 0.01).is_err());
    }
}

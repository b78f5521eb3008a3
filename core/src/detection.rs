//! What the detector reports for one marker, and what the pose solver uses.

use nalgebra::Point2;

use crate::marker::CellGrid;

/// One measured set cell of a detected marker: its centre in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellObservation {
    /// Row of the cell in the upright grid (orientation cell at (0, 0)).
    pub row: u32,
    /// Column of the cell in the upright grid.
    pub col: u32,
    /// Measured centre of the cell's image, pixels of the distorted image.
    pub centre_px: Point2<f64>,
    /// One-sigma uncertainty of the centre, pixels.
    pub sigma_px: f64,
}

/// One decoded marker in a frame pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Marker ID.
    pub id: u64,
    /// Grid size N.
    pub grid: u32,
    /// The cells as decoded (upright).
    pub cells: CellGrid,
    /// Outer frame corners in FORMATS.md §2 order (top-left, top-right,
    /// bottom-right, bottom-left of the upright marker), pixels of the
    /// distorted image.
    pub corners_px: [Point2<f64>; 4],
    /// One-sigma uncertainty of each corner, pixels.
    pub corner_sigma_px: [f64; 4],
    /// Measured centres of the set cells.
    pub cells_px: Vec<CellObservation>,
    /// The decision's margin, 0 to 1, higher is surer.
    pub score: f64,
    /// Found by a guided fit where a fix predicted it (its ID and cells
    /// are the map's, not read): see `Detector::find_predicted`.
    pub guided: bool,
}

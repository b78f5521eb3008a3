//! Errors of the core crate: one enum, structured fields, no I/O causes.

/// Everything that can go wrong in `retroloc-core`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A marker type whose numbers cannot describe a real marker.
    #[error("invalid marker type: {0}")]
    InvalidMarkerType(String),
    /// An ID that does not fit the grid's `N*N - 4` bits.
    #[error("id {id} does not fit a {grid}x{grid} grid (at most {max})")]
    IdOutOfRange {
        /// The offending ID.
        id: u64,
        /// The grid size N.
        grid: u32,
        /// The largest valid ID.
        max: u64,
    },
    /// A grid size outside 3..=8.
    #[error("grid {0} is not supported (3 to 8)")]
    UnsupportedGrid(u32),
    /// A camera model whose numbers cannot describe a real camera.
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// A frame buffer that does not match the size it claims.
    #[error("invalid frame: {0}")]
    InvalidFrame(String),
    /// Settings that cannot work (a thin encoder's quantizer, say).
    #[error("invalid settings: {0}")]
    InvalidSettings(String),
}

/// Result with the core [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

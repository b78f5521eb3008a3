//! retroloc-core: the pure vision and geometry of retroloc.
//!
//! No I/O, no async, no serde: frames come in as borrowed byte slices and
//! geometry as plain numbers, so every stage can be tested and benchmarked
//! alone. See ARCHITECTURE.md at the repository root for the map.

pub mod camera;
pub mod coverage;
pub mod detect;
pub mod detection;
pub mod error;
pub mod geo;
pub mod health;
mod homography;
pub mod ids;
pub mod locate;
pub mod locator;
pub mod map;
pub mod marker;
pub mod motion;
pub mod occupancy;
pub mod pose;
pub mod smooth;
pub mod survey;
pub mod track;

pub use camera::CameraModel;
pub use detection::{CellObservation, Detection};
pub use error::{Error, Result};
pub use map::BuildingMap;
pub use marker::{CellGrid, Decoded, MarkerType};

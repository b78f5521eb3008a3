//! retroloc-proto: the file and wire types of FORMATS.md, in one place.
//!
//! Plain serde structs that read and write the contract exactly, plus the
//! conversions to and from the `retroloc-core` domain types, written here at
//! the border so that core stays free of serde.

pub mod camera;
pub mod detections;
pub mod figures;
pub mod files;
pub mod frame;
pub mod geojson;
pub mod locate;
pub mod map;
pub mod map_diff;
pub mod opencv;
pub mod outline;
pub mod schemas;
pub mod truth;
pub mod whole;
pub mod wire;

pub use camera::CameraFile;
pub use detections::{DetectionRecord, DetectionsLine};
pub use locate::LocateLine;
pub use map::{MapError, MapFile, parse_map};
pub use map_diff::{MapDiff, diff_maps};
pub use truth::{GroundTruth, TruthMarker};

//! Detections of a pair as `retroloc detect` prints them (FORMATS.md §8).

use nalgebra::Point2;
use retroloc_core::CellGrid;
use retroloc_core::detection::Detection;
use serde::{Deserialize, Serialize};

use crate::figures::{PIXEL_DECIMALS, round_decimals};

/// One detected marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRecord {
    /// Marker ID.
    #[serde(deserialize_with = "crate::whole::de")]
    pub id: u64,
    /// Grid size N.
    #[serde(deserialize_with = "crate::whole::de")]
    pub grid: u32,
    /// Outer corners, FORMATS.md §2 order, pixels of the distorted image.
    pub corners_px: [[f64; 2]; 4],
    /// The decision's margin, 0 to 1, higher is surer.
    pub score: f64,
    /// One-sigma uncertainty of each corner, pixels (an extension).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_sigma_px: Option<[f64; 4]>,
    /// Found by the map-guided search where a fix predicted it, its ID the
    /// map's rather than read (an extension; written only when true).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub guided: bool,
}

impl DetectionRecord {
    /// The record of a detection, in thousandths of a pixel (finer digits
    /// are noise): what `retroloc detect` prints and a wearable sends.
    pub fn from_detection(d: &Detection) -> Self {
        DetectionRecord {
            id: d.id,
            grid: d.grid,
            corners_px: d.corners_px.map(|p| {
                [
                    round_decimals(p.x, PIXEL_DECIMALS),
                    round_decimals(p.y, PIXEL_DECIMALS),
                ]
            }),
            score: round_decimals(d.score, 3),
            corner_sigma_px: Some(d.corner_sigma_px.map(|v| round_decimals(v, PIXEL_DECIMALS))),
            guided: d.guided,
        }
    }
}

/// A detection record the solver cannot take: its grid and ID do not make
/// a marker, or a corner is not finite.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct RecordError(String);

impl DetectionRecord {
    /// The detection of this record (its cells from its grid and ID; no
    /// cell centres, which a record does not carry).
    pub fn to_detection(&self) -> Result<Detection, RecordError> {
        let cells = CellGrid::encode(self.grid, self.id)
            .map_err(|e| RecordError(format!("id {} grid {}: {e}", self.id, self.grid)))?;
        if !self.corners_px.iter().flatten().all(|v| v.is_finite()) {
            return Err(RecordError("corners_px: not finite".into()));
        }
        Ok(Detection {
            id: self.id,
            grid: self.grid,
            cells,
            corners_px: self.corners_px.map(|[x, y]| Point2::new(x, y)),
            corner_sigma_px: self.corner_sigma_px.unwrap_or([0.0; 4]),
            cells_px: Vec::new(),
            score: self.score,
            guided: self.guided,
        })
    }
}

/// A list of detection records that the solver cannot take: the first
/// record that does not make a detection.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("detections[{index}]: {fault}")]
pub struct RecordsError {
    /// The record's index in the list.
    pub index: usize,
    /// What is wrong with it.
    pub fault: RecordError,
}

/// The detections of `records` ([`DetectionRecord::to_detection`] of each),
/// or the first that is not one: what a server does with a wearable's or a
/// locate request's detections.
pub fn to_detections(records: &[DetectionRecord]) -> Result<Vec<Detection>, RecordsError> {
    records
        .iter()
        .enumerate()
        .map(|(index, r)| {
            r.to_detection()
                .map_err(|fault| RecordsError { index, fault })
        })
        .collect()
}

/// A candidate the detector dropped, and why (an extension, `--debug`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectedRecord {
    /// Bounding box: min x, min y, max x, max y, pixels.
    pub bbox: [u16; 4],
    /// Why it was dropped.
    pub reason: String,
}

/// One output line: the detections of one pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionsLine {
    /// The pair's stem.
    pub frame: String,
    /// Its detections.
    pub detections: Vec<DetectionRecord>,
    /// Dropped candidates (an extension, only with `--debug`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected: Vec<RejectedRecord>,
    /// Capture time of the pair, ms since the epoch (an extension: a
    /// session recording's lines carry it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_ms: Option<u64>,
}

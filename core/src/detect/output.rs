//! What a call of the detector reports: its detections, its rejected
//! candidates with their reasons, and its stage times.

use std::time::Duration;

use nalgebra::Point2;

use super::decode::DecodeFailure;
use super::edges::EdgeFailure;
use super::guided::GuidedFailure;
use crate::detection::Detection;

/// Wall time of each stage of the last call.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// on - off and tile extrema.
    pub difference: Duration,
    /// Local thresholds and runs.
    pub threshold: Duration,
    /// Connected components.
    pub components: Duration,
    /// Ring test, hull and quad.
    pub quads: Duration,
    /// Sub-pixel edges and corners.
    pub edges: Duration,
    /// Sampling, decoding and cell centres.
    pub decode: Duration,
}

impl StageTimes {
    /// Sum of all stages.
    pub fn total(&self) -> Duration {
        self.difference + self.threshold + self.components + self.quads + self.edges + self.decode
    }
}

/// Why a candidate was dropped.
#[derive(Debug, Clone, PartialEq)]
pub enum RejectReason {
    /// A corner lies outside the image: the marker is cut by the border.
    TouchesBorder,
    /// It holds saturated pixels of the LED-on frame.
    Saturated,
    /// It is filled, not a ring (a lamp, the sun, a cell).
    NotARing {
        /// Foreground fraction of its hull.
        fill: f64,
    },
    /// No quadrilateral fits its outline.
    NoQuad,
    /// The quad is far from its hull: not a square seen in perspective.
    PoorQuad {
        /// Fraction of the hull's area the quad covers.
        coverage: f64,
    },
    /// The sub-pixel edge fit failed.
    Edge(EdgeFailure),
    /// The grid did not read.
    Decode(DecodeFailure),
    /// It decoded to an ID the map does not hold.
    UnknownId(u64),
    /// A map marker predicted here by a fix was not found by the guided fit.
    Guided {
        /// The predicted marker.
        id: u64,
        /// Why.
        why: GuidedFailure,
    },
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RejectReason::TouchesBorder => write!(f, "cut by the image border"),
            RejectReason::Saturated => write!(f, "saturated pixels"),
            RejectReason::NotARing { fill } => write!(f, "not a ring (fill {fill:.2})"),
            RejectReason::NoQuad => write!(f, "no quadrilateral"),
            RejectReason::PoorQuad { coverage } => {
                write!(f, "quad covers {coverage:.2} of the outline")
            }
            RejectReason::Edge(EdgeFailure::OutsideLens) => write!(f, "outside the lens model"),
            RejectReason::Edge(EdgeFailure::TooFewPoints { side }) => {
                write!(f, "too few edge points on side {side} (occluded or cut)")
            }
            RejectReason::Edge(EdgeFailure::Degenerate) => write!(f, "degenerate edges"),
            RejectReason::Decode(d) => write!(
                f,
                "{}",
                match d {
                    DecodeFailure::OutOfImage => "cells outside the image or saturated",
                    DecodeFailure::LowContrast => "frame hardly brighter than its gaps",
                    DecodeFailure::GapNotDark => "a gap between cells is bright",
                    DecodeFailure::CornerRule => "corner cells break the rule",
                    DecodeFailure::LowMargin => "a cell is too close to the threshold",
                    DecodeFailure::Ambiguous => "no map ID fits clearly better than the others",
                }
            ),
            RejectReason::UnknownId(id) => write!(f, "id {id} is not in the map"),
            RejectReason::Guided { id, why } => write!(f, "predicted id {id}: {why}"),
        }
    }
}

/// A dropped candidate and why (debug mode).
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Bounding box: min x, min y, max x, max y.
    pub bbox: [u16; 4],
    /// Its quad, if it got that far.
    pub quad_px: Option<[Point2<f64>; 4]>,
    /// Why it was dropped.
    pub reason: RejectReason,
}

/// Everything one call found.
#[derive(Debug, Clone, Default)]
pub struct DetectOutput {
    /// Decoded markers, in the order found (top to bottom).
    pub detections: Vec<Detection>,
    /// Dropped candidates with reasons (only with `debug`).
    pub rejected: Vec<Rejection>,
    /// Pixels saturated in the LED-on frame (where nothing can be measured).
    pub saturated_px: usize,
    /// Stage timings of the call.
    pub times: StageTimes,
}

//! Turns a captured pair into the message the server's session takes: a
//! thin frame-pair message (the wearable's segmentation and the pixels
//! around its candidates; the server runs the rest of the detector), or one
//! with both frames PNG-compressed, or the detections of the wearable's own
//! detector (JSON) — with the building's map, those that read and those the
//! map-guided search found where a fix from them puts the markers too faint
//! to read.

use retroloc_core::CameraModel;
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame, ThinConfig};
use retroloc_core::locate::{LocateOptions, locate_pair};
use retroloc_core::map::BuildingMap;
use retroloc_core::pose::{Solver, SolverConfig};
use retroloc_proto::DetectionRecord;
use retroloc_proto::frame::encode_png;
use retroloc_proto::wire::{ClientMessage, Detections, PairError, PairFrames, PairMessage};

use crate::capture::PairRef;

/// What the wearable sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SendMode {
    /// Thin frame pairs, the frame-pair default: the wearable segments the
    /// pair and sends its candidates with the pixels around them
    /// (docs/PROTOCOL.md, the thin encoding); the server runs the rest of
    /// the detector. Also `thin`.
    #[value(alias = "thin")]
    Pairs,
    /// Thin frame pairs whose pixels are the linear difference quantized,
    /// one byte a pixel instead of two (about half the bytes; corners move
    /// by a fraction of their own noise: docs/ACCURACY.md, "Thin pairs").
    CompactPairs,
    /// Frame pairs, both frames PNG-compressed; the server runs the whole
    /// detector.
    PngPairs,
    /// The wearable runs the detector and sends the detections (a few
    /// hundred bytes a pair).
    Detections,
}

/// One observation ready to send.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Sequence number, echoed in the fix.
    pub seq: u64,
    /// Capture time, ms since the epoch.
    pub capture_ms: u64,
    /// The newer frame's sequence number (for matching truth in the sim).
    pub frame_sequence: u64,
    /// The LED-on frame's sequence number.
    pub on_sequence: u64,
    /// The message.
    pub message: OutgoingMessage,
}

/// The WebSocket message of an observation.
#[derive(Debug, Clone, PartialEq)]
pub enum OutgoingMessage {
    /// A `detections` text message.
    Text(String),
    /// A binary frame-pair message (FORMATS: docs/PROTOCOL.md).
    Binary(Vec<u8>),
}

/// An observation could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ObserveError {
    /// The detector refused the frames.
    #[error("detector: {0}")]
    Detect(#[from] retroloc_core::Error),
    /// PNG encoding failed.
    #[error(transparent)]
    Png(#[from] retroloc_proto::frame::EncodeError),
    /// The thin pair's compression failed.
    #[error(transparent)]
    Thin(#[from] PairError),
}

/// Builds observations from pairs; owns the detector and its buffers.
pub struct ObservationBuilder {
    mode: SendMode,
    detector: Detector,
    /// With a map: the map, the camera and a solver for the guided search.
    guide: Option<(BuildingMap, CameraModel, Solver)>,
    png: [Vec<u8>; 2],
    next_seq: u64,
}

impl std::fmt::Debug for ObservationBuilder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObservationBuilder")
            .field("mode", &self.mode)
            .field("next_seq", &self.next_seq)
            .finish_non_exhaustive()
    }
}

impl ObservationBuilder {
    /// A builder for `mode`; the detector (detections mode) uses the camera
    /// model, and when a map is given its IDs and the map-guided search.
    pub fn new(mode: SendMode, camera: &CameraModel, map: Option<&BuildingMap>) -> Self {
        let mut detector = Detector::new(DetectorConfig::default());
        detector.set_camera(Some(camera));
        if let Some(map) = map {
            detector.set_map(map);
        }
        let guide = map.map(|m| {
            (
                m.clone(),
                camera.clone(),
                Solver::new(SolverConfig::default()),
            )
        });
        ObservationBuilder {
            mode,
            detector,
            guide,
            png: [Vec::new(), Vec::new()],
            next_seq: 1,
        }
    }

    /// The observation of `pair`, numbered in sequence.
    pub fn build(&mut self, pair: &PairRef<'_>) -> Result<Outgoing, ObserveError> {
        let seq = self.next_seq;
        self.next_seq += 1;
        let capture_ms = pair.capture_ms();
        let message = match self.mode {
            SendMode::Detections => {
                let (w, h) = (pair.on.width as usize, pair.on.height as usize);
                let on = GrayFrame::packed(&pair.on.data, w, h)?;
                let off = GrayFrame::packed(&pair.off.data, w, h)?;
                let found = match self.guide.as_mut() {
                    Some((map, camera, solver)) => {
                        locate_pair(
                            &mut self.detector,
                            solver,
                            map,
                            camera,
                            &on,
                            &off,
                            &LocateOptions::ALONE,
                        )?
                        .detections
                    }
                    None => self.detector.detect(&on, &off)?.detections.clone(),
                };
                let detections: Vec<DetectionRecord> =
                    found.iter().map(DetectionRecord::from_detection).collect();
                OutgoingMessage::Text(
                    ClientMessage::Detections(Detections {
                        seq: Some(seq),
                        capture_ms: Some(capture_ms),
                        detections,
                    })
                    .to_text(),
                )
            }
            SendMode::PngPairs => {
                for (buf, frame) in self.png.iter_mut().zip([pair.on, pair.off]) {
                    encode_png(&frame.data, frame.width, frame.height, buf)?;
                }
                let message = PairMessage {
                    capture_ms,
                    seq,
                    width: pair.on.width,
                    height: pair.on.height,
                    frames: PairFrames::files(self.png[0].clone(), self.png[1].clone()),
                };
                OutgoingMessage::Binary(message.to_bytes())
            }
            SendMode::Pairs | SendMode::CompactPairs => {
                let (w, h) = (pair.on.width as usize, pair.on.height as usize);
                let on = GrayFrame::packed(&pair.on.data, w, h)?;
                let off = GrayFrame::packed(&pair.off.data, w, h)?;
                let config = if self.mode == SendMode::CompactPairs {
                    ThinConfig::compact()
                } else {
                    ThinConfig::default()
                };
                let thin = self.detector.thin_pair(&on, &off, &config)?;
                OutgoingMessage::Binary(PairMessage::thin(capture_ms, seq, &thin)?.to_bytes())
            }
        };
        Ok(Outgoing {
            seq,
            capture_ms,
            frame_sequence: pair.sequence(),
            on_sequence: pair.on.sequence,
            message,
        })
    }
}

#[cfg(test)]
mod tests {
    use clap::ValueEnum;

    use super::SendMode;

    #[test]
    fn frame_pairs_are_thin_unless_png_is_asked_for() {
        let mode = |s: &str| SendMode::from_str(s, false);
        assert_eq!(mode("pairs"), Ok(SendMode::Pairs));
        assert_eq!(mode("thin"), Ok(SendMode::Pairs));
        assert_eq!(mode("compact-pairs"), Ok(SendMode::CompactPairs));
        assert_eq!(mode("png-pairs"), Ok(SendMode::PngPairs));
        assert_eq!(mode("detections"), Ok(SendMode::Detections));
        assert!(mode("png").is_err());
    }
}

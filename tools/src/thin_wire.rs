//! A pair through the thin encoding as a wearable sends it and a server
//! reads it: segmented by a wearable's detector, written as a frame-pair
//! message, parsed and decoded again. The offline commands' `--thin` and
//! `retroloc uplink` use it, so that what they measure is the wire's.

use retroloc_core::CameraModel;
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame, ThinConfig, ThinPair};
use retroloc_proto::wire::{DecodedPair, PairMessage};

use crate::ToolError;

/// A wearable's thin encoder: a detector with the camera (no map: a thin
/// wearable segments, it reads no IDs).
pub struct ThinWire {
    encoder: Detector,
    config: ThinConfig,
}

impl std::fmt::Debug for ThinWire {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ThinWire")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

/// One pair after the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct ThinSent {
    /// What the server decoded.
    pub pair: ThinPair,
    /// The message's bytes, header included.
    pub bytes: usize,
}

impl ThinWire {
    /// The encoder of a wearable with `camera`, segmenting as the default
    /// detector does (a server's).
    pub fn new(camera: &CameraModel) -> Self {
        Self::with_config(camera, DetectorConfig::default())
    }

    /// The encoder of a wearable with `camera`, segmenting as `config`
    /// says (its segmentation and candidate settings must be the server's).
    pub fn with_config(camera: &CameraModel, config: DetectorConfig) -> Self {
        let mut encoder = Detector::new(config);
        encoder.set_camera(Some(camera));
        ThinWire {
            encoder,
            config: ThinConfig::default(),
        }
    }

    /// The same encoder with the thin settings `config` (lossless, or the
    /// difference's quantizer).
    pub fn with_thin_config(mut self, config: ThinConfig) -> Self {
        self.config = config;
        self
    }

    /// The frame-pair message of `on` and `off`, thin, as the wearable
    /// sends it (`seq` and `capture_ms` 0).
    pub fn message(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
    ) -> Result<Vec<u8>, ToolError> {
        let fail = |e: &dyn std::fmt::Display| ToolError::Thin(e.to_string());
        let thin = self
            .encoder
            .thin_pair(on, off, &self.config)
            .map_err(|e| fail(&e))?;
        Ok(PairMessage::thin(0, 0, &thin)
            .map_err(|e| fail(&e))?
            .to_bytes())
    }

    /// `on` and `off` encoded, written, parsed and decoded.
    pub fn send(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>) -> Result<ThinSent, ToolError> {
        let fail = |e: &dyn std::fmt::Display| ToolError::Thin(e.to_string());
        let bytes = self.message(on, off)?;
        let decoded = PairMessage::parse(&bytes)
            .and_then(PairMessage::decode)
            .map_err(|e| fail(&e))?;
        match decoded {
            DecodedPair::Thin(pair) => Ok(ThinSent {
                pair,
                bytes: bytes.len(),
            }),
            DecodedPair::Gray(_) => Err(fail(&"decoded as whole frames")),
        }
    }
}

//! The wearable's local mode: every pair located on the wearable itself by
//! the tracked locator of `retroloc_core::locator` (the loop a server
//! session runs), against a map file, with no server. For a building
//! without a network, for checking a mounting or a map on site, and for a
//! wearer's own display.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use retroloc_core::detect::GrayFrame;
use retroloc_core::locator::{Locator, LocatorConfig};
use retroloc_core::track::TrackerConfig;
use retroloc_core::{BuildingMap, CameraModel};
use retroloc_proto::wire::FixOut;

use crate::capture::{CaptureLoop, PairRef};
use crate::hw::{Camera, Led};
use crate::stream::wearable::{CaptureReport, Recalibrate, WearableError, drive};

/// Who and where, for the fixes' fields.
#[derive(Debug, Clone)]
pub struct LocalTarget<'a> {
    /// The user the fixes are for.
    pub user: &'a str,
    /// The building's map.
    pub map: &'a BuildingMap,
    /// The camera's calibration.
    pub camera: &'a CameraModel,
}

/// Locates pairs one by one as they are captured.
pub struct LocalLocator<'a> {
    target: LocalTarget<'a>,
    locator: Locator,
    seq: u64,
}

impl<'a> LocalLocator<'a> {
    /// A tracked locator for this map and camera.
    pub fn new(target: LocalTarget<'a>) -> Self {
        LocalLocator {
            target,
            locator: Locator::new(&LocatorConfig {
                tracker: Some(TrackerConfig::default()),
                ..LocatorConfig::default()
            }),
            seq: 0,
        }
    }

    /// The fix of one pair, in the form a server's session gives it
    /// (`tracked`, `seq` counting from 1, `map_version` 0: a local file);
    /// `None` if the frames do not fit the camera.
    pub fn locate(&mut self, pair: &PairRef<'_>) -> Option<FixOut> {
        let (w, h) = (pair.on.width as usize, pair.on.height as usize);
        let on = GrayFrame::packed(&pair.on.data, w, h).ok()?;
        let off = GrayFrame::packed(&pair.off.data, w, h).ok()?;
        let capture_ms = pair.capture_ms();
        let t = self.target.clone();
        let located = self
            .locator
            .locate_pair(t.map, t.camera, capture_ms as f64 / 1000.0, &on, &off)
            .ok()?;
        self.seq += 1;
        let mut out = FixOut::without_fix(&t.map.building, 0, Some(self.seq), capture_ms);
        out.user = Some(t.user.to_string());
        out.set_located(t.map, &located, true);
        Some(out)
    }
}

/// Captures and locates until `stop` is set or `duration` has passed,
/// handing every fix to `on_fix`. Pairs whose frames do not fit the camera
/// are counted in the report's `build_errors`.
pub fn run_local<C: Camera, L: Led>(
    capture_loop: &mut CaptureLoop<C, L>,
    target: LocalTarget<'_>,
    stop: &AtomicBool,
    duration: Option<Duration>,
    recalibrate: Option<Recalibrate<C, L>>,
    mut on_fix: impl FnMut(&FixOut),
) -> Result<CaptureReport, WearableError> {
    let mut local = LocalLocator::new(target);
    drive(
        capture_loop,
        stop,
        duration,
        recalibrate,
        |pair| match local.locate(pair) {
            Some(fix) => {
                on_fix(&fix);
                true
            }
            None => false,
        },
    )
}

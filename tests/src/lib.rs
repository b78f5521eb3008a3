//! Shared helpers of retroloc's end-to-end tests and benchmarks: rendering
//! sim scenes and running the detector on them.

use retroloc_core::detect::{DetectOutput, Detector, DetectorConfig, GrayFrame};
use retroloc_core::locate::{PairOutcome, locate_pair};
use retroloc_core::pose::Solver;
use retroloc_sim::{RenderedPair, Scene};

/// A detector set up for a scene as a deployment would be: the scene's
/// camera and map.
pub fn detector_for(scene: &Scene) -> Detector {
    let mut d = Detector::new(DetectorConfig::default());
    d.set_camera(Some(&scene.camera));
    d.set_map(&scene.map);
    d
}

/// Runs the detector on a rendered pair.
pub fn detect<'d>(
    detector: &'d mut Detector,
    pair: &RenderedPair,
) -> retroloc_core::Result<&'d DetectOutput> {
    let (w, h) = (pair.width as usize, pair.height as usize);
    let on = GrayFrame::packed(&pair.on, w, h)?;
    let off = GrayFrame::packed(&pair.off, w, h)?;
    detector.detect(&on, &off)
}

/// [`locate_pair`] on one pair against the scene's own map and camera, each
/// pair on its own (no prior, no warm start), the map-guided search on or
/// off.
pub fn locate_in_scene(
    detector: &mut Detector,
    solver: &mut Solver,
    scene: &Scene,
    on: &GrayFrame<'_>,
    off: &GrayFrame<'_>,
    guided: bool,
) -> retroloc_core::Result<PairOutcome> {
    locate_pair(
        detector,
        solver,
        &scene.map,
        &scene.camera,
        on,
        off,
        None,
        None,
        guided,
    )
}

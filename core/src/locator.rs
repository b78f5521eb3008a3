//! The tracked locator: one user's stream of observations to a stream of
//! poses. Each observation is detected (a frame pair) or taken as it is
//! (the wearable's own detections), solved with the track's prediction as
//! the prior and its state as the warm start, searched for the map's other
//! markers where that fix puts them ([`crate::locate`]), and fed to the
//! [`Tracker`]. Server sessions, `retroloc locate --track` / `--smooth` and
//! the wearable's local mode all run this one loop.
//!
//! Without a tracker ([`LocatorConfig::tracker`] `None`) every observation
//! is solved alone: the stateless locate.

use nalgebra::Isometry3;

use crate::camera::CameraModel;
use crate::detect::{Detector, DetectorConfig, GrayFrame, ThinFrames, ThinPair};
use crate::detection::Detection;
use crate::error::Result;
use crate::locate::{
    LocateOptions, PairOutcome, locate_pair, locate_thin, with_misreads_relabelled,
};
use crate::map::BuildingMap;
use crate::pose::{Fix, NoFix, Solver, SolverConfig, WarmStart};
use crate::track::{TrackState, Tracker, TrackerConfig};

/// How a [`Locator`] works.
#[derive(Debug, Clone, Default)]
pub struct LocatorConfig {
    /// The detector's settings.
    pub detector: DetectorConfig,
    /// The solver's settings.
    pub solver: SolverConfig,
    /// The track's settings; `None`: every observation alone.
    pub tracker: Option<TrackerConfig>,
    /// Turn the map-guided search off (it is on by default).
    pub no_guided: bool,
}

/// What one observation gave.
#[derive(Debug, Clone)]
pub struct Located {
    /// The observation's own fix, or why there is none.
    pub fix: std::result::Result<Fix, NoFix>,
    /// The track after this observation (with a tracker, while it lives).
    pub track: Option<TrackState>,
    /// The detections solved: those read, then those the guided search
    /// found (marked `guided`).
    pub detections: Vec<Detection>,
    /// How many of them the guided search added.
    pub guided: usize,
    /// The floor's confidence ([`Fix::floor_confidence`]) of this fix, or
    /// of the last one while the track holds the pose without a fix.
    pub floor_confidence: f64,
}

/// Detector, solver and tracker of one user, with their scratch space,
/// reused across observations. The detector (and its lens table, a few
/// megabytes for a VGA camera) is built at the first frame pair, so a user
/// who sends detections never holds one.
pub struct Locator {
    detector_config: DetectorConfig,
    detector: Option<Detector>,
    solver: Solver,
    tracker: Option<Tracker>,
    guided: bool,
    floor_confidence: f64,
}

impl Locator {
    /// A locator.
    pub fn new(config: &LocatorConfig) -> Self {
        Locator {
            detector_config: config.detector.clone(),
            detector: None,
            solver: Solver::new(config.solver.clone()),
            tracker: config.tracker.clone().map(Tracker::new),
            guided: !config.no_guided,
            floor_confidence: 1.0,
        }
    }

    /// The camera or the map changed (a new map version): the detector is
    /// built again for them at the next pair. The track stays (see
    /// [`Locator::reset_track`]).
    pub fn scene_changed(&mut self) {
        self.detector = None;
    }

    /// Forgets the track (a map whose floors differ).
    pub fn reset_track(&mut self) {
        if let Some(t) = self.tracker.as_mut() {
            t.reset();
        }
    }

    /// Whether observations are tracked.
    pub fn is_tracking(&self) -> bool {
        self.tracker.is_some()
    }

    /// The track's prediction at `t_s` and the warm start it gives.
    fn track_prior(&self, t_s: f64) -> (Option<Isometry3<f64>>, Option<WarmStart>) {
        let Some(tracker) = self.tracker.as_ref() else {
            return (None, None);
        };
        let prior = tracker.predict(t_s);
        // The tracked pose starts the solve where it explains the data.
        let warm = tracker
            .floor_index()
            .zip(prior)
            .map(|(floor_index, floor_from_camera)| WarmStart {
                floor_index,
                floor_from_camera,
            });
        (prior, warm)
    }

    /// Feeds the fix to the track, and keeps its floor's confidence.
    fn track(&mut self, t_s: f64, fix: &std::result::Result<Fix, NoFix>) -> Option<TrackState> {
        if let Ok(fix) = fix {
            self.floor_confidence = fix.floor_confidence();
        }
        self.tracker
            .as_mut()
            .and_then(|t| t.update(t_s, fix.as_ref().ok()))
    }

    /// Locates one frame pair taken at `t_s` seconds, with the camera and
    /// map of the locator's scene (the same from one call to the next until
    /// [`Locator::scene_changed`]). Fails only on frames that do not fit
    /// the detector (sizes).
    pub fn locate_pair(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        t_s: f64,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
    ) -> Result<Located> {
        self.locate_with(map, camera, t_s, |detector, solver, options| {
            locate_pair(detector, solver, map, camera, on, off, options)
        })
    }

    /// Locates one thin frame pair ([`ThinPair`]: a wearable's candidates
    /// and the pixels around them) taken at `t_s` seconds, its pixels placed
    /// in `frames` (the caller's, so that many users can share a few: a
    /// server keeps one a worker thread). Fails, naming the fault, on a
    /// pair that does not fit the camera or whose spans or runs are
    /// malformed.
    pub fn locate_thin(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        t_s: f64,
        thin: &ThinPair,
        frames: &mut ThinFrames,
    ) -> Result<Located> {
        self.locate_with(map, camera, t_s, |detector, solver, options| {
            locate_thin(detector, solver, map, camera, thin, frames, options)
        })
    }

    /// One pair at `t_s` through `locate`, with the track's prior and warm
    /// start and the detector for `map` and `camera`, then tracked.
    fn locate_with(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        t_s: f64,
        locate: impl FnOnce(&mut Detector, &mut Solver, &LocateOptions<'_>) -> Result<PairOutcome>,
    ) -> Result<Located> {
        let (prior, warm) = self.track_prior(t_s);
        let options = LocateOptions {
            prior: prior.as_ref(),
            warm: warm.as_ref(),
            guided: self.guided,
        };
        let config = &self.detector_config;
        let detector = self
            .detector
            .get_or_insert_with(|| new_detector(config, map, camera));
        let out = locate(detector, &mut self.solver, &options)?;
        Ok(self.located(t_s, out))
    }

    /// A pair's outcome tracked.
    fn located(&mut self, t_s: f64, out: PairOutcome) -> Located {
        let track = self.track(t_s, &out.fix);
        Located {
            fix: out.fix,
            track,
            detections: out.detections,
            guided: out.guided,
            floor_confidence: self.floor_confidence,
        }
    }

    /// Locates one observation given as detections (the wearable ran the
    /// detector) taken at `t_s` seconds.
    pub fn locate_detections(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        t_s: f64,
        detections: Vec<Detection>,
    ) -> Located {
        let (prior, warm) = self.track_prior(t_s);
        let fix = self
            .solver
            .solve_warm(map, camera, &detections, prior.as_ref(), warm.as_ref());
        // The wearable's misreads of the map's markers take their IDs, and
        // its second reads of an ID held elsewhere go, as a pair's do
        // (`locate::relabel_misreads`, `locate::drop_second_reads`).
        let (fix, detections) = match fix {
            Ok(f) if self.guided => {
                let (f, d) = with_misreads_relabelled(
                    &mut self.solver,
                    map,
                    camera,
                    prior.as_ref(),
                    f,
                    detections,
                );
                (Ok(f), d)
            }
            other => (other, detections),
        };
        let guided = detections.iter().filter(|d| d.guided).count();
        let track = self.track(t_s, &fix);
        Located {
            fix,
            track,
            detections,
            guided,
            floor_confidence: self.floor_confidence,
        }
    }
}

/// A detector for `map` and `camera` with `config`.
fn new_detector(config: &DetectorConfig, map: &BuildingMap, camera: &CameraModel) -> Detector {
    let mut d = Detector::new(config.clone());
    d.set_camera(Some(camera));
    d.set_map(map);
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::testing::{Rng, camera_pose, observe, paper_map};

    fn walk(t: f64) -> Isometry3<f64> {
        camera_pose(
            [0.1 + 0.8 * (0.5 - 0.5 * (t * 0.9).cos()), 0.6, 1.5],
            [2.0 * (t * 2.0).sin(), 2.0 * (t * 1.7).cos(), 10.0 * t],
        )
    }

    /// The tracked locator follows a walk from detections no worse than the
    /// fixes alone, and without a tracker it gives the fixes alone.
    #[test]
    fn a_tracked_walk_is_no_worse_than_its_fixes_and_untracked_is_the_fixes() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let tracked_config = LocatorConfig {
            tracker: Some(TrackerConfig::default()),
            ..LocatorConfig::default()
        };
        let mut tracked = Locator::new(&tracked_config);
        let mut alone = Locator::new(&LocatorConfig::default());
        assert!(tracked.is_tracking() && !alone.is_tracking());
        let mut solver = Solver::new(SolverConfig::default());
        let mut rng = Rng::new(5);
        let (mut raw_err, mut track_err) = (0.0, 0.0);
        for k in 0..90 {
            let t = f64::from(k) / 15.0;
            let truth = walk(t);
            let dets = observe(&map, &camera, 0, &truth, 0.2, 0.2, &mut rng);
            let by_hand = solver.solve(&map, &camera, &dets, None).unwrap();
            let one = alone.locate_detections(&map, &camera, t, dets.clone());
            let fix = one.fix.unwrap();
            assert!(one.track.is_none());
            assert_eq!(fix.floor_from_camera, by_hand.floor_from_camera);
            let located = tracked.locate_detections(&map, &camera, t, dets);
            let state = located.track.expect("a track from the first fix");
            let err = |p: &Isometry3<f64>| (p.translation.vector - truth.translation.vector).norm();
            raw_err += err(&fix.floor_from_camera);
            track_err += err(&state.floor_from_camera);
        }
        assert!(
            track_err <= raw_err,
            "tracked {track_err} vs fixes {raw_err}"
        );
        tracked.reset_track();
        let lost = tracked.locate_detections(&map, &camera, 100.0, Vec::new());
        assert!(lost.fix.is_err() && lost.track.is_none());
    }
}

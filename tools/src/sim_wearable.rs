//! A simulated wearable streaming to a server: the simulator's camera and
//! LED ([`crate::sim_rig`]) walking through a scene, the capture
//! loop with its calibration, a session, and every fix scored against the
//! simulator's ground truth. Used by `retroloc run --sim`, `retroloc demo`
//! and the end-to-end tests.

use std::collections::HashMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use nalgebra::Vector3;
use retroloc_core::map::rotation_from_wxyz;
use retroloc_proto::wire::FixOut;
use retroloc_sim::{PoseLayers, Scene};

use crate::sim_rig::{Pacing, RigTiming, SimRig, SimWalk, calibrate_rig};
use retroloc_client::capture::{Calibration, CaptureLoop};
use retroloc_client::stream::observe::{ObservationBuilder, SendMode};
use retroloc_client::stream::session::{SessionConfig, SessionEvent, SessionSummary};
use retroloc_client::stream::wearable::{CaptureReport, RunError, run_wearable};

/// One simulated wearable.
#[derive(Debug, Clone)]
pub struct SimWearable {
    /// The scene (its map, camera and conditions).
    pub scene: Arc<Scene>,
    /// The rendered poses of its walk.
    pub poses: Arc<Vec<PoseLayers>>,
    /// Camera and LED timing.
    pub timing: RigTiming,
    /// Wall clock or virtual.
    pub pacing: Pacing,
    /// Noise seed.
    pub seed: u64,
    /// What to send.
    pub mode: SendMode,
}

/// A fix with its error against the truth.
#[derive(Debug, Clone)]
pub struct ScoredFix {
    /// The fix as the server sent it.
    pub fix: FixOut,
    /// From sending the observation to the answer.
    pub latency: Duration,
    /// Position error, metres (`None`: no position in the fix).
    pub position_error_m: Option<f64>,
    /// Orientation error, degrees.
    pub rotation_error_deg: Option<f64>,
    /// Whether the floor is the true one (`None`: no floor).
    pub floor_right: Option<bool>,
}

/// What a simulated wearable's run gave.
#[derive(Debug, Clone)]
pub struct SimRunResult {
    /// The calibration the run used.
    pub calibration: Calibration,
    /// The capture side's counts and rate.
    pub capture: CaptureReport,
    /// The session's counts.
    pub session: SessionSummary,
    /// Every fix received, scored.
    pub fixes: Vec<ScoredFix>,
}

/// Scores `fix` against the pose of the LED-on frame it was made from.
pub fn score(fix: &FixOut, scene: &Scene, truth: &PoseLayers, latency: Duration) -> ScoredFix {
    let pose = &truth.pose.floor_from_camera;
    let position_error_m = fix
        .position_m
        .map(|p| (Vector3::from(p) - pose.translation.vector).norm());
    let rotation_error_deg = fix
        .rotation_wxyz
        .map(|q| rotation_from_wxyz(q).angle_to(&pose.rotation).to_degrees());
    let floor_right = fix.floor.as_ref().map(|f| {
        scene
            .map
            .floors
            .get(truth.pose.floor_index)
            .is_some_and(|t| t.id == f.id)
    });
    ScoredFix {
        fix: fix.clone(),
        latency,
        position_error_m,
        rotation_error_deg,
        floor_right,
    }
}

impl SimWearable {
    /// Calibrates the LED timing on the rig (the loop every wearable runs
    /// before streaming), then streams to the server until `stop` or
    /// `duration`; `on_fix` sees every scored fix as it arrives.
    pub async fn run(
        &self,
        session: &SessionConfig,
        stop: Arc<AtomicBool>,
        duration: Option<Duration>,
        mut on_fix: impl FnMut(&ScoredFix),
        mut on_other: impl FnMut(&SessionEvent),
    ) -> Result<SimRunResult, RunError> {
        let rig = || {
            SimRig::new(
                Arc::clone(&self.scene),
                Arc::clone(&self.poses),
                self.timing.clone(),
                self.pacing,
                self.seed,
            )
            .start()
        };
        // Calibrate on the rig, as a wearable does at start-up (blocking:
        // off the async threads).
        let (camera, led) = rig();
        let (camera, led, calibration) = tokio::task::spawn_blocking(move || {
            let (mut camera, mut led) = (camera, led);
            let result = calibrate_rig(&mut camera, &mut led);
            (camera, led, result)
        })
        .await
        .map_err(|e| RunError::Thread(e.to_string()))?;
        let calibration = calibration.map_err(|e| RunError::Capture(e.into()))?;
        let walk: SimWalk = camera.walk();
        let capture_loop = CaptureLoop::new(camera, led, calibration.timing, Some(&calibration));
        let builder = ObservationBuilder::new(self.mode, &self.scene.camera, Some(&self.scene.map));
        // seq -> sequence of the LED-on frame, to find the truth of a fix.
        let on_frames: Arc<Mutex<HashMap<u64, u64>>> = Arc::default();
        let record = Arc::clone(&on_frames);
        let on_observation = move |o: &retroloc_client::stream::Outgoing| {
            let mut m = record.lock().unwrap_or_else(PoisonError::into_inner);
            m.insert(o.seq, o.on_sequence);
        };
        let mut fixes = Vec::new();
        let scene = Arc::clone(&self.scene);
        let on_event = |event: SessionEvent| match event {
            SessionEvent::Fix { fix, latency } => {
                let on_sequence = fix.seq.and_then(|seq| {
                    on_frames
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .remove(&seq)
                });
                if let Some(on_sequence) = on_sequence {
                    let scored = score(&fix, &scene, walk.pose_of(on_sequence), latency);
                    on_fix(&scored);
                    fixes.push(scored);
                }
            }
            other => on_other(&other),
        };
        let recalibrate: retroloc_client::stream::wearable::Recalibrate<_, _> =
            Box::new(calibrate_rig);
        let (capture, session_summary) = run_wearable(
            capture_loop,
            builder,
            session,
            stop,
            duration,
            Some(recalibrate),
            on_observation,
            on_event,
        )
        .await?;
        Ok(SimRunResult {
            calibration,
            capture,
            session: session_summary,
            fixes,
        })
    }
}

/// Accuracy and rate over the fixes of one or more runs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Accuracy {
    /// Fixes received.
    pub fixes: usize,
    /// Fixes with a position.
    pub located: usize,
    /// Mean and max position error, metres.
    pub position_mean_m: f64,
    /// Max position error, metres.
    pub position_max_m: f64,
    /// Mean orientation error, degrees.
    pub rotation_mean_deg: f64,
    /// Max orientation error, degrees.
    pub rotation_max_deg: f64,
    /// Share of located fixes on the true floor.
    pub right_floor: f64,
    /// Median and 99th percentile of send-to-answer latency.
    pub latency_p50: Duration,
    /// 99th percentile latency.
    pub latency_p99: Duration,
}

impl Accuracy {
    /// Over `fixes`.
    pub fn of<'a>(fixes: impl IntoIterator<Item = &'a ScoredFix>) -> Accuracy {
        let fixes: Vec<&ScoredFix> = fixes.into_iter().collect();
        let pos: Vec<f64> = fixes.iter().filter_map(|f| f.position_error_m).collect();
        let rot: Vec<f64> = fixes.iter().filter_map(|f| f.rotation_error_deg).collect();
        let floors: Vec<bool> = fixes.iter().filter_map(|f| f.floor_right).collect();
        let mut lat: Vec<Duration> = fixes.iter().map(|f| f.latency).collect();
        lat.sort();
        let mean = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        let pct = |p: f64| {
            lat.get(((lat.len() as f64 - 1.0) * p).round() as usize)
                .copied()
                .unwrap_or_default()
        };
        Accuracy {
            fixes: fixes.len(),
            located: pos.len(),
            position_mean_m: mean(&pos),
            position_max_m: max(&pos),
            rotation_mean_deg: mean(&rot),
            rotation_max_deg: max(&rot),
            right_floor: if floors.is_empty() {
                0.0
            } else {
                floors.iter().filter(|&&b| b).count() as f64 / floors.len() as f64
            },
            latency_p50: pct(0.5),
            latency_p99: pct(0.99),
        }
    }
}

//! The CPU side of an answer: detections (or a frame pair, through the
//! detector) to a fix with the building's map and the camera, optionally
//! through a user's tracker. Runs in the pool, never on the async threads.

use std::sync::Arc;

use nalgebra::{Matrix6, Point2};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_core::locate::locate_pair;
use retroloc_core::map::wxyz_from_rotation;
use retroloc_core::pose::{DropReason, Fix, NoFix, Solver, SolverConfig, WarmStart};
use retroloc_core::track::{TrackState, Tracker, TrackerConfig};
use retroloc_core::{BuildingMap, CameraModel, CellGrid, Detection};
use retroloc_proto::DetectionRecord;
use retroloc_proto::figures::{round_decimals, round_significant};

use retroloc_proto::wire::{PairError, PairMessage};
use crate::store::now_ms;
use retroloc_proto::wire::{DroppedOut, FixOut, FloorOut, ZoneOut};

/// A building's map as the sessions use it.
#[derive(Debug, Clone)]
pub struct LiveMap {
    /// The building.
    pub building: String,
    /// Version number in the store.
    pub version: u64,
    /// The compiled map.
    pub map: Arc<BuildingMap>,
}

/// What one observation carries.
#[derive(Debug, Clone)]
pub enum ObservationData {
    /// Detections made by the client.
    Detections(Vec<DetectionRecord>),
    /// A frame pair (the server detects).
    Pair(PairMessage),
}

/// One observation of a wearable.
#[derive(Debug, Clone)]
pub struct Observation {
    /// Client sequence number.
    pub seq: Option<u64>,
    /// Capture time, ms since the epoch.
    pub capture_ms: u64,
    /// The data.
    pub data: ObservationData,
}

/// An observation the engine refuses: the client's fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// A detection is malformed.
    #[error("detections[{index}]: {message}")]
    Detection {
        /// Its index.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// The pair message is malformed, or a frame does not decode.
    #[error("{0}")]
    Pair(#[from] PairError),
    /// The frames are not of the camera's size.
    #[error("pair: frames are {width}x{height} but the camera is {camera_width}x{camera_height}")]
    PairSize {
        /// The frames' width.
        width: u32,
        /// The frames' height.
        height: u32,
        /// The camera's width.
        camera_width: u32,
        /// The camera's height.
        camera_height: u32,
    },
    /// The detector refused the frames.
    #[error("pair: {0}")]
    Detector(#[from] retroloc_core::Error),
}

/// Converts wire detections to the solver's, checking each.
pub fn to_detections(records: &[DetectionRecord]) -> Result<Vec<Detection>, ObservationError> {
    records
        .iter()
        .enumerate()
        .map(|(index, r)| {
            let fail = |message: String| ObservationError::Detection { index, message };
            let cells = CellGrid::encode(r.grid, r.id)
                .map_err(|e| fail(format!("id {} grid {}: {e}", r.id, r.grid)))?;
            if !r.corners_px.iter().flatten().all(|v| v.is_finite()) {
                return Err(fail("corners_px: not finite".into()));
            }
            Ok(Detection {
                id: r.id,
                grid: r.grid,
                cells,
                corners_px: r.corners_px.map(|[x, y]| Point2::new(x, y)),
                corner_sigma_px: r.corner_sigma_px.unwrap_or([0.0; 4]),
                cells_px: Vec::new(),
                score: r.score,
                guided: r.guided,
            })
        })
        .collect()
}

/// Solver, detector and (for sessions) tracker of one user, with their
/// scratch space, reused across observations.
pub struct Engine {
    solver: Solver,
    tracker: Option<Tracker>,
    detector: Option<(Detector, u64, CameraModel)>,
    floors: Vec<String>,
    last_confidence: f64,
}

impl Engine {
    /// An engine; with `tracking`, fixes go through a tracker.
    pub fn new(tracking: bool) -> Self {
        Engine::with_solver(tracking, SolverConfig::default())
    }

    /// [`Engine::new`] with these solver settings (`Config::solver_config`).
    pub fn with_solver(tracking: bool, solver: SolverConfig) -> Self {
        Engine {
            solver: Solver::new(solver),
            tracker: tracking.then(|| Tracker::new(TrackerConfig::default())),
            detector: None,
            floors: Vec::new(),
            last_confidence: 1.0,
        }
    }

    /// Solves one observation: the wearable's own detections, or a frame
    /// pair run through the detector, the solve and the map-guided search
    /// for the markers too faint to read (`retroloc_core::locate`).
    fn solve_observation(
        &mut self,
        live: &LiveMap,
        camera: &CameraModel,
        obs: Observation,
        prior: Option<&nalgebra::Isometry3<f64>>,
        warm: Option<&WarmStart>,
    ) -> Result<Result<Fix, NoFix>, ObservationError> {
        let map = &*live.map;
        match obs.data {
            ObservationData::Detections(r) => {
                let detections = to_detections(&r)?;
                Ok(self
                    .solver
                    .solve_warm(map, camera, &detections, prior, warm))
            }
            ObservationData::Pair(p) => {
                if (p.width, p.height) != (camera.width, camera.height) {
                    return Err(ObservationError::PairSize {
                        width: p.width,
                        height: p.height,
                        camera_width: camera.width,
                        camera_height: camera.height,
                    });
                }
                let pair = p.decode()?;
                let fresh =
                    !matches!(&self.detector, Some((_, v, c)) if *v == live.version && c == camera);
                if fresh {
                    let mut d = Detector::new(DetectorConfig::default());
                    d.set_camera(Some(camera));
                    d.set_map(&live.map);
                    self.detector = Some((d, live.version, camera.clone()));
                }
                let Some((detector, _, _)) = self.detector.as_mut() else {
                    return Ok(Err(NoFix::NoDetections));
                };
                let (w, h) = (pair.width as usize, pair.height as usize);
                let on = GrayFrame::packed(&pair.on, w, h)?;
                let off = GrayFrame::packed(&pair.off, w, h)?;
                let out = locate_pair(
                    detector,
                    &mut self.solver,
                    map,
                    camera,
                    &on,
                    &off,
                    prior,
                    warm,
                    true,
                )?;
                Ok(out.fix)
            }
        }
    }

    /// Answers one observation.
    pub fn process(
        &mut self,
        live: &LiveMap,
        camera: &CameraModel,
        obs: Observation,
    ) -> Result<FixOut, ObservationError> {
        let map = &*live.map;
        let same_floors = map.floors.len() == self.floors.len()
            && map
                .floors
                .iter()
                .zip(&self.floors)
                .all(|(f, id)| f.id == *id);
        if !same_floors {
            // Floor indices of the old map mean nothing in the new one.
            if let Some(t) = self.tracker.as_mut() {
                t.reset();
            }
            self.floors = map.floors.iter().map(|f| f.id.clone()).collect();
        }
        let (seq, capture_ms) = (obs.seq, obs.capture_ms);
        let t_s = capture_ms as f64 / 1000.0;
        let prior = self.tracker.as_ref().and_then(|t| t.predict(t_s));
        // The tracked pose starts the solve where it explains the data.
        let warm = self
            .tracker
            .as_ref()
            .and_then(Tracker::floor_index)
            .zip(prior)
            .map(|(floor_index, floor_from_camera)| WarmStart {
                floor_index,
                floor_from_camera,
            });
        let solved = self.solve_observation(live, camera, obs, prior.as_ref(), warm.as_ref())?;
        let mut out = FixOut::without_fix(&live.building, live.version, seq, capture_ms);
        match &solved {
            Ok(fix) => {
                out.markers.clone_from(&fix.markers);
                out.dropped = fix.dropped.iter().map(dropped).collect();
                out.rms_px = Some(round_decimals(fix.corner_rms_px, 3));
                self.last_confidence = confidence(fix);
            }
            Err(no) => {
                out.reason = Some(no.to_string());
                out.dropped = nofix_dropped(no);
            }
        }
        if let Some(tracker) = self.tracker.as_mut() {
            if let Some(state) = tracker.update(t_s, solved.as_ref().ok()) {
                fill_tracked(&mut out, map, &state, self.last_confidence);
            }
        } else if let Ok(fix) = &solved {
            fill_fix(&mut out, map, fix);
        }
        out.answer_ms = now_ms();
        Ok(out)
    }
}

fn dropped(d: &retroloc_core::pose::DroppedMarker) -> DroppedOut {
    DroppedOut {
        id: d.id,
        reason: d.reason.to_string(),
    }
}

fn nofix_dropped(no: &NoFix) -> Vec<DroppedOut> {
    match no {
        NoFix::NoKnownMarkers { dropped: d } | NoFix::Inconsistent { dropped: d, .. } => {
            d.iter().map(dropped).collect()
        }
        _ => Vec::new(),
    }
}

/// Share of the known markers on the fix's floor.
fn confidence(fix: &Fix) -> f64 {
    let other = fix
        .dropped
        .iter()
        .filter(|d| matches!(d.reason, DropReason::OtherFloor { .. }))
        .count();
    let used = fix.markers.len();
    if used + other == 0 {
        0.0
    } else {
        used as f64 / (used + other) as f64
    }
}

fn floor_out(map: &BuildingMap, index: usize, confidence: f64) -> Option<FloorOut> {
    map.floors.get(index).map(|f| FloorOut {
        id: f.id.clone(),
        name: f.name.clone(),
        ordinal: f.ordinal,
        elevation_m: f.elevation_m,
        confidence,
    })
}

fn zones_at(map: &BuildingMap, index: usize, p: [f64; 3]) -> Vec<ZoneOut> {
    map.floors.get(index).map_or_else(Vec::new, |f| {
        f.zones
            .iter()
            .filter(|z| z.contains(p[0], p[1]))
            .map(|z| ZoneOut {
                id: z.id.clone(),
                name: z.name.clone(),
            })
            .collect()
    })
}

/// The covariance row-major, each entry to four significant digits (its
/// own uncertainty is far larger; 17 digits would triple the fix's size
/// on the wire for nothing).
fn flat(m: &Matrix6<f64>) -> Vec<f64> {
    (0..6)
        .flat_map(|r| (0..6).map(move |c| round_significant(m[(r, c)], 4)))
        .collect()
}

/// Positions to the micrometre.
fn position_out(p: [f64; 3]) -> [f64; 3] {
    p.map(|x| round_decimals(x, 6))
}

/// Quaternion components to 1e-9 (about 1e-7 degrees).
fn rotation_out(q: [f64; 4]) -> [f64; 4] {
    q.map(|x| round_decimals(x, 9))
}

fn fill_fix(out: &mut FixOut, map: &BuildingMap, fix: &Fix) {
    let p = fix.position_m();
    out.floor = floor_out(map, fix.floor_index, confidence(fix));
    out.position_m = Some(position_out(p));
    out.rotation_wxyz = Some(rotation_out(wxyz_from_rotation(
        &fix.floor_from_camera.rotation,
    )));
    out.zones = zones_at(map, fix.floor_index, p);
    out.accuracy_radius_m = Some(round_decimals(fix.accuracy_radius_m, 6));
    out.covariance = Some(flat(&fix.covariance));
}

fn fill_tracked(out: &mut FixOut, map: &BuildingMap, s: &TrackState, confidence: f64) {
    let t = s.floor_from_camera.translation.vector;
    let p = [t.x, t.y, t.z];
    let mut cov = Matrix6::zeros();
    cov.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&s.position_covariance);
    cov.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&s.rotation_covariance);
    out.floor = floor_out(map, s.floor_index, confidence);
    out.position_m = Some(position_out(p));
    out.rotation_wxyz = Some(rotation_out(wxyz_from_rotation(
        &s.floor_from_camera.rotation,
    )));
    out.zones = zones_at(map, s.floor_index, p);
    out.accuracy_radius_m = Some(round_decimals(s.accuracy_radius_m, 6));
    out.covariance = Some(flat(&cov));
    out.stale = s.stale;
    out.tracked = true;
}

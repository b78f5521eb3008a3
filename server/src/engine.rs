//! The CPU side of an answer: detections (or a frame pair, through the
//! detector) to a fix with the building's map and the camera, optionally
//! through a user's tracker. Runs in the pool, never on the async threads.

use std::cell::RefCell;
use std::sync::Arc;

use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame, ThinFrames};
use retroloc_core::health::expected_unseen;
use retroloc_core::locator::{Located, Locator, LocatorConfig};
use retroloc_core::pose::SolverConfig;
use retroloc_core::track::TrackerConfig;
use retroloc_core::{BuildingMap, CameraModel, Detection};
use retroloc_proto::DetectionRecord;

use crate::store::now_ms;
use retroloc_proto::wire::FixOut;
use retroloc_proto::wire::{DecodedPair, PairError, PairMessage};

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

thread_local! {
    /// The frames thin pairs are placed in, one pair of frames a thread of
    /// the pool rather than one a session: 600 kB each at VGA, a thousand
    /// sessions would keep 600 MB.
    static THIN_FRAMES: RefCell<ThinFrames> = RefCell::new(ThinFrames::default());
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

/// Converts wire detections to the solver's, checking each
/// ([`retroloc_proto::detections::to_detections`]).
pub fn to_detections(records: &[DetectionRecord]) -> Result<Vec<Detection>, ObservationError> {
    retroloc_proto::detections::to_detections(records).map_err(|e| ObservationError::Detection {
        index: e.index,
        message: e.fault.to_string(),
    })
}

/// One user's tracked locator (`retroloc_core::locator`), and what the
/// answers need beside it.
pub struct Engine {
    locator: Locator,
    /// The map version and camera the locator's detector is built for.
    scene: Option<(u64, CameraModel)>,
    floors: Vec<String>,
    /// A recorded session's: what it reads of each observation for the
    /// recording.
    recording: Option<RecordingReader>,
}

/// What a recorded session reads of each observation: a wearable's
/// detections as they came; of a frame pair, every marker of the map's
/// types and grids, in the map or not (a survey walk measures markers the
/// map does not hold yet), which the locator's detector, held to the map's
/// IDs, does not give.
struct RecordingReader {
    /// The detector, for the map version and camera it is set up for.
    detector: Option<(u64, CameraModel, Box<Detector>)>,
    /// The last observation's reads, until the session takes them.
    reads: Option<Vec<DetectionRecord>>,
}

impl RecordingReader {
    /// The detector for `live`'s map version and `camera`.
    fn detector(&mut self, live: &LiveMap, camera: &CameraModel) -> &mut Detector {
        let fresh = !matches!(&self.detector, Some((v, c, _)) if *v == live.version && c == camera);
        if fresh {
            self.detector = None;
        }
        let (_, _, detector) = self.detector.get_or_insert_with(|| {
            let mut d = Detector::new(DetectorConfig {
                shapes: live.map.shapes(),
                ..DetectorConfig::default()
            });
            d.set_camera(Some(camera));
            (live.version, camera.clone(), Box::new(d))
        });
        detector
    }
}

/// Records of detections, as a wearable sends them.
fn records_of(detections: &[Detection]) -> Vec<DetectionRecord> {
    detections
        .iter()
        .map(DetectionRecord::from_detection)
        .collect()
}

impl Engine {
    /// An engine; with `tracking`, fixes go through a tracker.
    pub fn new(tracking: bool) -> Self {
        Engine::with_solver(tracking, SolverConfig::default())
    }

    /// [`Engine::new`] with these solver settings (`Config::solver_config`).
    pub fn with_solver(tracking: bool, solver: SolverConfig) -> Self {
        Engine {
            locator: Locator::new(&LocatorConfig {
                solver,
                tracker: tracking.then(TrackerConfig::default),
                ..LocatorConfig::default()
            }),
            scene: None,
            floors: Vec::new(),
            recording: None,
        }
    }

    /// Keeps, from now on, what each observation reads for a recording
    /// ([`Engine::take_recorded`]).
    pub fn record(&mut self) {
        self.recording = Some(RecordingReader {
            detector: None,
            reads: None,
        });
    }

    /// What the last observation read, when recording: the wearable's
    /// detections, or every marker of the map's types read in the pair.
    pub fn take_recorded(&mut self) -> Option<Vec<DetectionRecord>> {
        self.recording.as_mut().and_then(|r| r.reads.take())
    }

    /// Locates one observation: the wearable's own detections, or a frame
    /// pair run through the detector, the solve and the map-guided search
    /// for the markers too faint to read.
    fn locate(
        &mut self,
        live: &LiveMap,
        camera: &CameraModel,
        obs: Observation,
    ) -> Result<Located, ObservationError> {
        let map = &*live.map;
        let t_s = obs.capture_ms as f64 / 1000.0;
        match obs.data {
            ObservationData::Detections(r) => {
                let detections = to_detections(&r)?;
                if let Some(rec) = &mut self.recording {
                    rec.reads = Some(r);
                }
                Ok(self.locator.locate_detections(map, camera, t_s, detections))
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
                match p.decode()? {
                    DecodedPair::Gray(pair) => {
                        let (w, h) = (pair.width as usize, pair.height as usize);
                        let on = GrayFrame::packed(&pair.on, w, h)?;
                        let off = GrayFrame::packed(&pair.off, w, h)?;
                        if let Some(rec) = &mut self.recording {
                            let read = rec.detector(live, camera).detect(&on, &off)?;
                            rec.reads = Some(records_of(&read.detections));
                        }
                        Ok(self.locator.locate_pair(map, camera, t_s, &on, &off)?)
                    }
                    DecodedPair::Thin(thin) => THIN_FRAMES.with(|frames| {
                        let frames = &mut frames.borrow_mut();
                        if let Some(rec) = &mut self.recording {
                            let read = rec.detector(live, camera).detect_thin(&thin, frames)?;
                            rec.reads = Some(records_of(&read.detections));
                        }
                        Ok(self.locator.locate_thin(map, camera, t_s, &thin, frames)?)
                    }),
                }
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
            self.locator.reset_track();
            self.floors = map.floors.iter().map(|f| f.id.clone()).collect();
        }
        if !matches!(&self.scene, Some((v, c)) if *v == live.version && c == camera) {
            self.locator.scene_changed();
            self.scene = Some((live.version, camera.clone()));
        }
        let (seq, capture_ms) = (obs.seq, obs.capture_ms);
        let located = self.locate(live, camera, obs)?;
        let mut out = FixOut::without_fix(&live.building, live.version, seq, capture_ms);
        out.set_located(map, &located, self.locator.is_tracking());
        if let Ok(fix) = &located.fix {
            // What the observation showed: used, and dropped for any reason.
            let shown: Vec<u64> = fix
                .markers
                .iter()
                .copied()
                .chain(fix.dropped.iter().map(|d| d.id))
                .collect();
            out.unseen =
                expected_unseen(map, camera, fix.floor_index, &fix.floor_from_camera, &shown);
        }
        out.answer_ms = now_ms();
        Ok(out)
    }
}

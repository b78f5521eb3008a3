//! One frame pair to one fix: detect, solve, look for the map's other
//! markers where that fix says they are, and solve again with the ones
//! found.
//!
//! The second step is the map-guided search of
//! [`Detector::find_predicted`]: a marker far off axis whose cells are a
//! pixel wide does not read, but from the markers that did, the fix knows
//! where it is to a fraction of a pixel, and a fit of its whole known
//! pattern measures its corners. When the first fix could not tell the two
//! flip solutions apart, both are searched, and the one whose predicted
//! markers are there wins.
//!
//! What it does not do: verify a faint marker's ID. At the signal-to-noise
//! ratio the search is for, the cells are too small a part of the
//! marker's light to tell one ID (or turn) from another; the fit confirms
//! that *a* marker is where the fix says. So the search starts only from a
//! fix on at least [`MIN_READ_MARKERS`] read markers, which the solver's
//! consensus has checked against each other.

use nalgebra::{Isometry3, Point3};

use crate::camera::CameraModel;
use crate::detect::{Detector, GrayFrame, Prediction, ThinFrames, ThinPair};
use crate::detection::Detection;
use crate::error::Result;
use crate::map::BuildingMap;
use crate::pose::{Ambiguity, Fix, NoFix, Solver, WarmStart};

/// Least read markers in the first fix for the guided search to start.
pub const MIN_READ_MARKERS: usize = 2;

/// What [`locate_pair`] found in one pair.
#[derive(Debug, Clone)]
pub struct PairOutcome {
    /// Every detection: those read, then those found by the guided search
    /// (marked `guided`).
    pub detections: Vec<Detection>,
    /// The fix from all of them, or why there is none.
    pub fix: std::result::Result<Fix, NoFix>,
    /// How many detections the guided search added.
    pub guided: usize,
}

/// The map's markers of floor `floor_index` that a camera at
/// `floor_from_camera` sees wholly inside the image, from their reflective
/// side, except those `skip` names: where it would see them.
pub fn predict_markers(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    floor_from_camera: &Isometry3<f64>,
    skip: &dyn Fn(u64) -> bool,
) -> Vec<Prediction> {
    let camera_from_floor = floor_from_camera.inverse();
    let eye = floor_from_camera * Point3::origin();
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let mut out = Vec::new();
    for m in &map.markers {
        if m.floor_index != floor_index || skip(m.id) {
            continue;
        }
        // The camera must be on the marker's reflective side (z > 0).
        if (m.floor_from_marker.inverse() * eye).z <= 0.0 {
            continue;
        }
        let mut corners_px = [nalgebra::Point2::origin(); 4];
        let mut inside = true;
        for (k, p) in map.corners_floor(m).iter().enumerate() {
            match camera.project(&(camera_from_floor * p).coords) {
                Some(px) if px.x >= 0.0 && px.y >= 0.0 && px.x <= w - 1.0 && px.y <= h - 1.0 => {
                    corners_px[k] = px;
                }
                _ => {
                    inside = false;
                    break;
                }
            }
        }
        if inside {
            out.push(Prediction {
                id: m.id,
                shape: *map.shape(m),
                cells: m.cells,
                corners_px,
            });
        }
    }
    out
}

/// What [`locate_pair`] starts from, beyond the pair itself.
#[derive(Debug, Clone, Copy)]
pub struct LocateOptions<'a> {
    /// A pose the camera is probably near (a track's prediction): the
    /// solver prefers solutions close to it ([`Solver::solve_warm`]).
    pub prior: Option<&'a Isometry3<f64>>,
    /// A pose to start the solve from, on its floor (a track's state).
    pub warm: Option<&'a WarmStart>,
    /// Look for the map's markers that did not read where the first fix
    /// puts them (the guided search).
    pub guided: bool,
}

impl LocateOptions<'_> {
    /// One pair on its own: no prior, no warm start, the guided search on.
    pub const ALONE: LocateOptions<'static> = LocateOptions {
        prior: None,
        warm: None,
        guided: true,
    };
}

/// The guided search from a first fix: the map's other markers of its floor
/// looked for where the fix puts them, and where its flip puts them when
/// the data could not choose; the pose whose predictions found the most,
/// with what they found. Only predictions that `sent` accepts are fitted
/// (a thin pair's: those whose pixels it holds).
#[allow(clippy::too_many_arguments)] // the pair, its fix and what of it was sent
fn search_predicted(
    detector: &mut Detector,
    map: &BuildingMap,
    camera: &CameraModel,
    on: &GrayFrame<'_>,
    off: &GrayFrame<'_>,
    first: &Fix,
    read: &[Detection],
    sent: &dyn Fn(&Prediction) -> bool,
) -> Result<Option<(Isometry3<f64>, Vec<Detection>)>> {
    let mut poses = vec![first.floor_from_camera];
    if first.ambiguity == Ambiguity::Unresolved {
        if let Some(alt) = &first.alternative {
            poses.push(alt.floor_from_camera);
        }
    }
    let read: Vec<u64> = read.iter().map(|d| d.id).collect();
    let mut best: Option<(Isometry3<f64>, Vec<Detection>)> = None;
    for pose in poses {
        let mut predicted = predict_markers(map, camera, first.floor_index, &pose, &|id| {
            read.contains(&id)
        });
        predicted.retain(|p| sent(p));
        if predicted.is_empty() {
            continue;
        }
        let found = detector.find_predicted(on, off, &predicted)?;
        if best.as_ref().is_none_or(|(_, b)| found.len() > b.len()) {
            best = Some((pose, found));
        }
    }
    Ok(best)
}

/// Detects, solves, searches the map's other markers where the fix puts
/// them (when `options.guided`), and solves again with them. Fails only on
/// frames that do not fit the detector (sizes).
pub fn locate_pair(
    detector: &mut Detector,
    solver: &mut Solver,
    map: &BuildingMap,
    camera: &CameraModel,
    on: &GrayFrame<'_>,
    off: &GrayFrame<'_>,
    options: &LocateOptions<'_>,
) -> Result<PairOutcome> {
    let detections = detector.detect(on, off)?.detections.clone();
    let frames = Frames { on, off };
    locate_detected(
        detector,
        solver,
        map,
        camera,
        detections,
        frames,
        options,
        &|_| true,
    )
}

/// Least pixels of a thin pair around a predicted marker's corners for the
/// guided search to fit it: the allowed move and three sigmas of blur that
/// its region adds (`guided::fit_region`), and a pixel more.
pub const THIN_GUIDED_MARGIN_PX: i64 = 6;

/// [`locate_pair`] of a thin pair, its pixels placed in `frames`
/// ([`Detector::detect_thin`]): its candidates detected, and the guided
/// search over the predicted markers whose region it sent (a marker too
/// faint for a candidate of its own has no pixels in it).
pub fn locate_thin(
    detector: &mut Detector,
    solver: &mut Solver,
    map: &BuildingMap,
    camera: &CameraModel,
    thin: &ThinPair,
    frames: &mut ThinFrames,
    options: &LocateOptions<'_>,
) -> Result<PairOutcome> {
    let detections = detector.detect_thin(thin, frames)?.detections.clone();
    let (on, off) = (frames.on()?, frames.off()?);
    let sent = |p: &Prediction| thin.covers(prediction_region(p, THIN_GUIDED_MARGIN_PX));
    let frames = Frames { on: &on, off: &off };
    locate_detected(
        detector, solver, map, camera, detections, frames, options, &sent,
    )
}

/// The pixel box of a prediction's corners grown by `margin`, inclusive.
fn prediction_region(p: &Prediction, margin: i64) -> [i64; 4] {
    let (xs, ys) = (p.corners_px.map(|c| c.x), p.corners_px.map(|c| c.y));
    let lo = |v: [f64; 4]| v.into_iter().fold(f64::MAX, f64::min).floor() as i64 - margin;
    let hi = |v: [f64; 4]| v.into_iter().fold(f64::MIN, f64::max).ceil() as i64 + margin;
    [lo(xs), lo(ys), hi(xs), hi(ys)]
}

/// The two frames a pair's guided search reads.
#[derive(Clone, Copy)]
struct Frames<'a, 'f> {
    on: &'a GrayFrame<'f>,
    off: &'a GrayFrame<'f>,
}

/// The rest of [`locate_pair`] from the pair's detections: the solve, the
/// guided search over the predictions `sent` accepts, the solve again.
#[allow(clippy::too_many_arguments)] // the pair, its detections and what of it was sent
fn locate_detected(
    detector: &mut Detector,
    solver: &mut Solver,
    map: &BuildingMap,
    camera: &CameraModel,
    mut detections: Vec<Detection>,
    frames: Frames<'_, '_>,
    options: &LocateOptions<'_>,
    sent: &dyn Fn(&Prediction) -> bool,
) -> Result<PairOutcome> {
    let LocateOptions {
        prior,
        warm,
        guided,
    } = *options;
    let fix = solver.solve_warm(map, camera, &detections, prior, warm);
    // The search trusts the fix it starts from: its markers are predicted
    // there, and their IDs are the map's, not read. A fix on one read marker
    // could be a misread that the search would then seem to confirm (on a
    // regular grid of markers, a neighbour is where the misread puts it), so
    // it needs at least two read markers that agree.
    let first = match fix {
        Ok(f) if guided && f.markers.len() >= MIN_READ_MARKERS => f,
        other => {
            return Ok(PairOutcome {
                detections,
                fix: other,
                guided: 0,
            });
        }
    };
    let Frames { on, off } = frames;
    let best = search_predicted(detector, map, camera, on, off, &first, &detections, sent)?;
    let Some((pose, found)) = best.filter(|(_, f)| !f.is_empty()) else {
        return Ok(PairOutcome {
            detections,
            fix: Ok(first),
            guided: 0,
        });
    };
    let added = found.len();
    detections.extend(found);
    let warm = WarmStart {
        floor_index: first.floor_index,
        floor_from_camera: pose,
    };
    match solver.solve_warm(map, camera, &detections, prior, Some(&warm)) {
        Ok(fix) => Ok(PairOutcome {
            detections,
            fix: Ok(fix),
            guided: added,
        }),
        // The first fix stands if the guided markers spoil the solve.
        Err(_) => {
            detections.truncate(detections.len() - added);
            Ok(PairOutcome {
                detections,
                fix: Ok(first),
                guided: 0,
            })
        }
    }
}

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
//!
//! After each solve, a read the fix dropped as placed elsewhere that sits
//! where the fix puts another map marker of an ID a few cells away is that
//! marker misread ([`relabel_misreads`]): it takes the map's ID, and the
//! pair is solved again. A read of an ID that the fix holds from another
//! read of the pair, away from that marker, is another marker misread and
//! leaves the detections ([`drop_second_reads`]).

use nalgebra::{Isometry3, Point2, Point3, Vector2};

use crate::camera::CameraModel;
use crate::detect::{Detector, GrayFrame, Prediction, ThinFrames, ThinPair};
use crate::detection::Detection;
use crate::error::Result;
use crate::ids::grid_distance;
use crate::map::BuildingMap;
use crate::pose::{Ambiguity, DropReason, Fix, NoFix, Solver, WarmStart};

/// Least read markers in the first fix for the guided search to start.
pub const MIN_READ_MARKERS: usize = 2;

/// Largest distance of a corner of a dropped read from the prediction of
/// the map marker it is taken for, pixels ([`relabel_misreads`]).
pub const MISREAD_MAX_PX: f64 = 3.0;

/// Most cells in which a dropped read's ID may differ from the map marker
/// it sits on for the read to be taken as that marker misread: a dark blob
/// over part of a marker turns up to three of its cells.
pub const MISREAD_MAX_CELLS: u32 = 3;

/// What [`locate_pair`] found in one pair.
#[derive(Debug, Clone)]
pub struct PairOutcome {
    /// Every detection but second reads ([`drop_second_reads`]): those
    /// read, then those found by the guided search (marked `guided`).
    pub detections: Vec<Detection>,
    /// The fix from all of them, or why there is none.
    pub fix: std::result::Result<Fix, NoFix>,
    /// How many detections have their ID from the map (`guided`): found
    /// by the guided search, or read as another ID where the fix puts
    /// this one ([`relabel_misreads`]).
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
        let mut corners_px = [Point2::origin(); 4];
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

/// The reads of an ID that `fix` holds from another read of the same pair,
/// taken out of `detections`: a marker is in one place, so where one read
/// of its ID sits on it (within half its side of where the fix puts it)
/// and the fix dropped the others as placed elsewhere, away from it, those
/// are other markers misread (on a map of IDs chosen at random, one a cell
/// or two from it, under a dark blob). Their entries in `fix.dropped`
/// become [`DropReason::ReadTwice`], so that nothing counts them against
/// the marker whose ID they took (map health counts outliers). Only from a
/// fix on at least [`MIN_READ_MARKERS`] markers, and only where every read
/// away from the marker is one of those entries. Returns how many.
pub fn drop_second_reads(
    map: &BuildingMap,
    camera: &CameraModel,
    fix: &mut Fix,
    detections: &mut Vec<Detection>,
) -> usize {
    if fix.markers.len() < MIN_READ_MARKERS {
        return 0;
    }
    let mut dropped = 0;
    for id in fix.markers.clone() {
        let entries: Vec<usize> = (0..fix.dropped.len())
            .filter(|&k| fix.dropped[k].id == id && placed_elsewhere(&fix.dropped[k].reason))
            .collect();
        if entries.is_empty() {
            continue;
        }
        let Some(predicted) = predict_markers(
            map,
            camera,
            fix.floor_index,
            &fix.floor_from_camera,
            &|other| other != id,
        )
        .pop() else {
            continue;
        };
        let half_side = 0.5 * mean_side(&predicted.corners_px);
        let off = |d: &Detection| centre_distance(&d.corners_px, &predicted.corners_px);
        let reads = detections.iter().filter(|d| d.id == id);
        let (near, away): (Vec<&Detection>, Vec<&Detection>) =
            reads.partition(|d| off(d) <= half_side);
        if near.len() != 1 || away.len() != entries.len() {
            continue;
        }
        for k in entries {
            let rms_px = match fix.dropped[k].reason {
                DropReason::Outlier { rms_px, .. } | DropReason::OtherFloor { rms_px, .. } => {
                    Some(rms_px)
                }
                _ => None,
            };
            fix.dropped[k].reason = DropReason::ReadTwice { rms_px };
        }
        let before = detections.len();
        detections.retain(|d| d.id != id || off(d) <= half_side);
        dropped += before - detections.len();
    }
    dropped
}

/// The distance between two quads' centres, pixels.
fn centre_distance(a: &[Point2<f64>; 4], b: &[Point2<f64>; 4]) -> f64 {
    let centre = |q: &[Point2<f64>; 4]| q.iter().fold(Vector2::zeros(), |s, p| s + p.coords) / 4.0;
    (centre(a) - centre(b)).norm()
}

/// A quad's mean side, pixels.
fn mean_side(q: &[Point2<f64>; 4]) -> f64 {
    (0..4).map(|k| (q[k] - q[(k + 1) % 4]).norm()).sum::<f64>() / 4.0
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

/// The read detections that `fix` dropped as placed elsewhere (outliers,
/// markers of another floor, or facing away) and that sit where
/// it puts another of the map's markers (every corner within
/// [`MISREAD_MAX_PX`] of that marker's, in some turn), whose cells differ
/// from the read's in at most [`MISREAD_MAX_CELLS`]: that marker, misread
/// (a blob over a cell, a cell near the threshold). Each is given that
/// marker's ID, cells and corner order, and marked `guided` (its ID is the
/// map's, not read); the cell centres it measured are dropped (some are
/// of cells the marker does not have). Returns how many.
///
/// A read of an ID the map places elsewhere is dropped by the solve either
/// way; relabelled, it no longer reports a marker that is not there, and
/// the marker it is counts in the fix. A marker that moved is not taken
/// for another: it would have to sit on one of the map's markers, of an
/// ID at most three cells from its own.
pub fn relabel_misreads(
    map: &BuildingMap,
    camera: &CameraModel,
    fix: &Fix,
    detections: &mut [Detection],
) -> usize {
    let outliers: Vec<u64> = fix
        .dropped
        .iter()
        .filter(|d| placed_elsewhere(&d.reason))
        .map(|d| d.id)
        .collect();
    if outliers.is_empty() {
        return 0;
    }
    let present: Vec<u64> = detections.iter().map(|d| d.id).collect();
    let predicted = predict_markers(
        map,
        camera,
        fix.floor_index,
        &fix.floor_from_camera,
        &|id| present.contains(&id),
    );
    let mut taken: Vec<u64> = Vec::new();
    let mut relabelled = 0;
    for d in detections
        .iter_mut()
        .filter(|d| !d.guided && outliers.contains(&d.id))
    {
        let best = predicted
            .iter()
            .filter(|p| p.shape.grid == d.grid && !taken.contains(&p.id))
            .filter(|p| grid_distance(&d.cells, &p.cells) <= MISREAD_MAX_CELLS)
            .filter_map(|p| {
                let (turn, err) = (0..4)
                    .map(|t| {
                        let err = (0..4)
                            .map(|k| (d.corners_px[(k + t) % 4] - p.corners_px[k]).norm())
                            .fold(0.0, f64::max);
                        (t, err)
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))?;
                (err <= MISREAD_MAX_PX).then_some((p, turn, err))
            })
            .min_by(|a, b| a.2.total_cmp(&b.2));
        let Some((p, turn, _)) = best else {
            continue;
        };
        d.corners_px = std::array::from_fn(|k| d.corners_px[(k + turn) % 4]);
        d.corner_sigma_px = std::array::from_fn(|k| d.corner_sigma_px[(k + turn) % 4]);
        d.id = p.id;
        d.cells = p.cells;
        d.cells_px.clear();
        d.guided = true;
        taken.push(p.id);
        relabelled += 1;
    }
    relabelled
}

/// Whether a detection dropped for `reason` is one the map places
/// elsewhere than where it was seen (a misread is one of those).
fn placed_elsewhere(reason: &DropReason) -> bool {
    matches!(
        reason,
        DropReason::Outlier { .. } | DropReason::OtherFloor { .. } | DropReason::WrongSide
    )
}

/// `fix` and its detections with [`relabel_misreads`] applied, solved
/// again from `fix` when any was (the first fix stands, and the reads stay
/// as they were, if the new solve fails), then [`drop_second_reads`].
pub(crate) fn with_misreads_relabelled(
    solver: &mut Solver,
    map: &BuildingMap,
    camera: &CameraModel,
    prior: Option<&Isometry3<f64>>,
    fix: Fix,
    detections: Vec<Detection>,
) -> (Fix, Vec<Detection>) {
    // Most pairs drop nothing: they cost no copy.
    if !fix.dropped.iter().any(|d| placed_elsewhere(&d.reason)) {
        return (fix, detections);
    }
    let mut relabelled = detections.clone();
    let (mut fix, mut detections) = if relabel_misreads(map, camera, &fix, &mut relabelled) == 0 {
        (fix, detections)
    } else {
        let warm = WarmStart {
            floor_index: fix.floor_index,
            floor_from_camera: fix.floor_from_camera,
        };
        match solver.solve_warm(map, camera, &relabelled, prior, Some(&warm)) {
            Ok(again) => (again, relabelled),
            Err(_) => (fix, detections),
        }
    };
    drop_second_reads(map, camera, &mut fix, &mut detections);
    (fix, detections)
}

/// The rest of [`locate_pair`] from the pair's detections: the solve, the
/// guided search over the predictions `sent` accepts, the solve again.
#[allow(clippy::too_many_arguments)] // the pair, its detections and what of it was sent
fn locate_detected(
    detector: &mut Detector,
    solver: &mut Solver,
    map: &BuildingMap,
    camera: &CameraModel,
    detections: Vec<Detection>,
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
    let (first, detections) = match fix {
        Ok(f) if guided => with_misreads_relabelled(solver, map, camera, prior, f, detections),
        Ok(f) => (f, detections),
        Err(e) => {
            return Ok(PairOutcome {
                detections,
                fix: Err(e),
                guided: 0,
            });
        }
    };
    let mut detections = detections;
    let relabelled = detections.iter().filter(|d| d.guided).count();
    if !guided || first.markers.len() < MIN_READ_MARKERS {
        return Ok(PairOutcome {
            detections,
            fix: Ok(first),
            guided: relabelled,
        });
    }
    let Frames { on, off } = frames;
    let best = search_predicted(detector, map, camera, on, off, &first, &detections, sent)?;
    let Some((pose, found)) = best.filter(|(_, f)| !f.is_empty()) else {
        return Ok(PairOutcome {
            detections,
            fix: Ok(first),
            guided: relabelled,
        });
    };
    let added = found.len();
    detections.extend(found);
    let warm = WarmStart {
        floor_index: first.floor_index,
        floor_from_camera: pose,
    };
    match solver.solve_warm(map, camera, &detections, prior, Some(&warm)) {
        Ok(fix) => {
            let (fix, detections) =
                with_misreads_relabelled(solver, map, camera, prior, fix, detections);
            let guided = detections.iter().filter(|d| d.guided).count();
            Ok(PairOutcome {
                detections,
                fix: Ok(fix),
                guided,
            })
        }
        // The first fix stands if the guided markers spoil the solve.
        Err(_) => {
            detections.truncate(detections.len() - added);
            Ok(PairOutcome {
                detections,
                fix: Ok(first),
                guided: relabelled,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::marker::CellGrid;
    use crate::pose::SolverConfig;
    use crate::pose::testing::{
        Rng, camera_pose, observe, paper_map, with_marker_moved, with_markers,
    };

    /// The paper map with the marker of `far` given the ID that `near`'s
    /// cells read as with its cell (1, 1) flipped: a misread of `near` then
    /// names a marker the map places at `far`.
    fn map_with_close_id(near: u64, far: u64) -> (BuildingMap, u64, CellGrid) {
        let map = paper_map();
        let mut cells = map.marker(near).unwrap().cells;
        cells.set(1, 1, !cells.get(1, 1));
        let close = cells.id().unwrap();
        assert!(map.marker(close).is_none());
        let markers = map
            .markers
            .iter()
            .map(|m| {
                let mut m = m.clone();
                if m.id == far {
                    (m.id, m.cells) = (close, cells);
                }
                m
            })
            .collect();
        (with_markers(&map, markers), close, cells)
    }

    #[test]
    fn a_read_of_a_close_id_where_the_fix_puts_another_marker_is_that_marker() {
        let camera = CameraModel::reference();
        let pose = camera_pose([0.52, 0.6, 1.3], [3.0, -2.0, 30.0]);
        let ids = paper_map().markers.iter().map(|m| m.id).collect::<Vec<_>>();
        let (near, far) = (ids[4], ids[ids.len() - 1]);
        let (map, close, cells) = map_with_close_id(near, far);
        let mut dets = observe(&map, &camera, 0, &pose, 0.1, 0.2, &mut Rng::new(9));
        // The far marker is hidden; the near one reads as the close ID.
        dets.retain(|d| d.id != close);
        let d = dets.iter_mut().find(|d| d.id == near).expect("in view");
        (d.id, d.cells) = (close, cells);
        let read = d.clone();
        let mut solver = Solver::new(SolverConfig::default());
        let fix = solver.solve(&map, &camera, &dets, None).unwrap();
        assert!(!fix.markers.contains(&close) && !fix.markers.contains(&near));
        let (again, relabelled) =
            with_misreads_relabelled(&mut solver, &map, &camera, None, fix, dets.clone());
        let d = relabelled
            .iter()
            .find(|d| d.id == near)
            .expect("relabelled");
        assert!(d.guided && d.cells_px.is_empty());
        assert_eq!(d.cells, map.marker(near).unwrap().cells);
        assert_eq!(d.corners_px, read.corners_px, "observed upright: no turn");
        assert!(relabelled.iter().all(|d| d.id != close));
        assert!(again.markers.contains(&near), "{:?}", again.markers);
    }

    #[test]
    fn a_moved_marker_keeps_its_id() {
        // Dropped as an outlier, but no other marker is where it is seen.
        let camera = CameraModel::reference();
        let pose = camera_pose([0.52, 0.6, 1.3], [3.0, -2.0, 30.0]);
        let truth = paper_map();
        let id = truth.markers[4].id;
        let map = with_marker_moved(&truth, id, nalgebra::Vector3::new(0.05, 0.0, 0.0));
        let dets = observe(&truth, &camera, 0, &pose, 0.1, 0.2, &mut Rng::new(9));
        let mut solver = Solver::new(SolverConfig::default());
        let fix = solver.solve(&map, &camera, &dets, None).unwrap();
        assert!(fix.dropped.iter().any(|d| d.id == id), "{:?}", fix.dropped);
        let mut relabelled = dets.clone();
        assert_eq!(relabel_misreads(&map, &camera, &fix, &mut relabelled), 0);
        assert_eq!(relabelled, dets);
        // Read once, it stays, an outlier (map health counts it so).
        let (again, kept) = with_misreads_relabelled(&mut solver, &map, &camera, None, fix, dets);
        assert_eq!(kept, relabelled);
        let dropped = again.dropped.iter().find(|d| d.id == id).unwrap();
        assert!(matches!(dropped.reason, DropReason::Outlier { .. }));
    }

    #[test]
    fn a_second_read_of_an_id_away_from_its_marker_is_dropped() {
        let camera = CameraModel::reference();
        let pose = camera_pose([0.52, 0.6, 1.3], [3.0, -2.0, 30.0]);
        let truth = paper_map();
        let mut dets = observe(&truth, &camera, 0, &pose, 0.1, 0.2, &mut Rng::new(9));
        let (near, other) = (dets[2].id, dets[5].id);
        // `other` is missing from the map, so no marker of the map sits
        // where it is seen, and it reads as `near`, which is read too.
        let markers = truth.markers.iter().filter(|m| m.id != other).cloned();
        let map = with_markers(&truth, markers.collect());
        let cells = dets[2].cells;
        (dets[5].id, dets[5].cells) = (near, cells);
        let right = dets[2].clone();
        let mut solver = Solver::new(SolverConfig::default());
        let fix = solver.solve(&map, &camera, &dets, None).unwrap();
        assert!(fix.markers.contains(&near));
        assert!(
            fix.dropped.iter().any(|d| d.id == near),
            "{:?}",
            fix.dropped
        );
        // Held by one marker alone, the fix may have chosen the misread.
        let mut alone = fix.clone();
        alone.markers = vec![near];
        let mut untouched = dets.clone();
        assert_eq!(
            drop_second_reads(&map, &camera, &mut alone, &mut untouched),
            0
        );
        assert_eq!(untouched, dets);
        let (again, kept) =
            with_misreads_relabelled(&mut solver, &map, &camera, None, fix, dets.clone());
        assert_eq!(kept.len(), dets.len() - 1);
        let reads: Vec<_> = kept.iter().filter(|d| d.id == near).collect();
        assert_eq!(reads, [&right], "the read where the fix puts it stays");
        let dropped = again.dropped.iter().find(|d| d.id == near).unwrap();
        assert!(matches!(dropped.reason, DropReason::ReadTwice { .. }));
        assert!(
            dropped
                .reason
                .to_string()
                .contains("another marker misread")
        );
        assert!(again.markers.contains(&near));

        // Two markers read as `near`: both go.
        let third = dets[7].id;
        let markers = map.markers.iter().filter(|m| m.id != third).cloned();
        let map = with_markers(&map, markers.collect());
        let mut two = dets.clone();
        (two[7].id, two[7].cells) = (near, cells);
        let fix = solver.solve(&map, &camera, &two, None).unwrap();
        let (again, kept) =
            with_misreads_relabelled(&mut solver, &map, &camera, None, fix, two.clone());
        assert_eq!(kept.len(), two.len() - 2);
        assert_eq!(kept.iter().filter(|d| d.id == near).count(), 1);
        let twice: Vec<_> = again.dropped.iter().filter(|d| d.id == near).collect();
        assert_eq!(twice.len(), 2);
        assert!(
            twice
                .iter()
                .all(|d| matches!(d.reason, DropReason::ReadTwice { .. }))
        );
    }
}

//! The first placement of cameras and markers, grown from the anchors
//! along the walk (see the module above).

use std::collections::{BTreeMap, HashMap, HashSet};

use nalgebra::{Isometry3, Point2, Translation3, Vector3};

use super::{Duplicate, SurveyConfig, SurveyFrame};
use crate::camera::CameraModel;
use crate::detection::Detection;
use crate::map::{BuildingMap, PlacedMarker};
use crate::marker::CellGrid;
use crate::pose::{Solver, SolverConfig, marker_poses};

/// Passes over the frames at most: each places what the last made
/// reachable.
const MAX_PASSES: usize = 30;
/// The cameras' estimates of a marker must agree within this (the median
/// distance to their median), metres, for it to be placed.
const AGREEMENT_M: f64 = 0.02;
/// The spread allowed at the end, for markers the growth left out, metres.
const FINAL_AGREEMENT_M: f64 = 0.10;
/// A single marker's IPPE pose whose reprojection error exceeds this,
/// pixels, is no estimate.
const MAX_ESTIMATE_RMS_PX: f64 = 2.0;

/// A camera placed by the markers known when its frame was read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PlacedCamera {
    /// The floor its markers are on.
    pub floor_index: usize,
    /// Its pose.
    pub camera_from_floor: Isometry3<f64>,
}

/// A marker to adjust (or to hold, an anchor).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Entry {
    /// The marker at its first placement.
    pub marker: PlacedMarker,
    /// Held fixed.
    pub anchor: bool,
}

/// What the placement gives the adjustment.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Placed {
    /// The markers, anchors first, then by ID.
    pub markers: Vec<Entry>,
    /// By frame: its camera, if the markers it saw placed it.
    pub cameras: Vec<Option<PlacedCamera>>,
    /// Reads (frame, ID) left out: the same ID in another place, or a
    /// stray misread.
    pub excluded: HashSet<(usize, u64)>,
    /// IDs read in two places.
    pub duplicates: Vec<Duplicate>,
    /// IDs read but never placed.
    pub unplaced: Vec<u64>,
}

/// One camera's estimate of a marker's pose, for one of its possible types.
#[derive(Debug, Clone, Copy)]
struct Estimate {
    type_index: usize,
    floor_index: usize,
    frame: usize,
    floor_from_marker: Isometry3<f64>,
    /// Area of its image, px² (the largest gives the surest rotation).
    area_px: f64,
}

/// The area of a detection's quadrilateral, px².
fn area_px(corners: &[Point2<f64>; 4]) -> f64 {
    let mut twice = 0.0;
    for k in 0..4 {
        let (a, b) = (corners[k], corners[(k + 1) % 4]);
        twice += a.x * b.y - b.x * a.y;
    }
    0.5 * twice.abs()
}

/// The component-wise median of some points.
fn median(points: &[Vector3<f64>]) -> Vector3<f64> {
    let mut out = Vector3::zeros();
    for axis in 0..3 {
        let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        out[axis] = v[v.len() / 2];
    }
    out
}

/// The median distance of `points` to `centre`.
fn spread(points: &[Vector3<f64>], centre: &Vector3<f64>) -> f64 {
    let mut d: Vec<f64> = points.iter().map(|p| (p - centre).norm()).collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// The type a marker's estimates agree on, with its median position and
/// the estimates of that type; `None` until enough cameras agree.
fn agreed(estimates: &[Estimate], min: usize) -> Option<(usize, Vector3<f64>, Vec<Estimate>)> {
    agreed_within(estimates, min, AGREEMENT_M)
}

/// As [`agreed`], with the spread allowed up to `limit_m`.
fn agreed_within(
    estimates: &[Estimate],
    min: usize,
    limit_m: f64,
) -> Option<(usize, Vector3<f64>, Vec<Estimate>)> {
    let mut by_type: BTreeMap<usize, Vec<Estimate>> = BTreeMap::new();
    for e in estimates {
        by_type.entry(e.type_index).or_default().push(*e);
    }
    by_type
        .into_iter()
        .filter(|(_, v)| v.len() >= min)
        .map(|(t, v)| {
            let points: Vec<Vector3<f64>> = v
                .iter()
                .map(|e| e.floor_from_marker.translation.vector)
                .collect();
            let centre = median(&points);
            (spread(&points, &centre), t, centre, v)
        })
        .filter(|(s, ..)| *s <= limit_m)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, t, centre, v)| (t, centre, v))
}

/// The marker placed from the estimates of its type near `centre`: there,
/// turned as in the largest image of it, on the floor most of them saw.
fn placed_marker(
    map: &BuildingMap,
    id: u64,
    type_index: usize,
    centre: Vector3<f64>,
    near: &[&Estimate],
) -> Option<PlacedMarker> {
    let best = near.iter().max_by(|a, b| a.area_px.total_cmp(&b.area_px))?;
    let mut floors: BTreeMap<usize, usize> = BTreeMap::new();
    for e in near {
        *floors.entry(e.floor_index).or_default() += 1;
    }
    let floor_index = floors.into_iter().max_by_key(|&(_, n)| n)?.0;
    let shape = map.marker_types[type_index].shape;
    let cells = CellGrid::encode(shape.grid, id).ok()?;
    Some(PlacedMarker {
        id,
        type_index,
        floor_index,
        floor_from_marker: Isometry3::from_parts(
            Translation3::from(centre),
            best.floor_from_marker.rotation,
        ),
        cells,
        uncertainty: None,
    })
}

/// The map of the markers known so far, with `start`'s types and floors.
fn known_map(start: &BuildingMap, known: &BTreeMap<u64, PlacedMarker>) -> BuildingMap {
    BuildingMap::new(
        start.building.clone(),
        start.name.clone(),
        start.marker_types.clone(),
        start.floors.clone(),
        known.values().cloned().collect(),
    )
}

/// The estimates a placed camera gives of the markers it sees (anchors
/// aside): one per type of the detection's grid.
fn estimates_of(
    start: &BuildingMap,
    camera: &CameraModel,
    frame: usize,
    floor_index: usize,
    floor_from_camera: &Isometry3<f64>,
    detection: &Detection,
) -> Vec<Estimate> {
    start
        .marker_types
        .iter()
        .enumerate()
        .filter(|(_, t)| t.shape.grid == detection.grid)
        .filter_map(|(type_index, t)| {
            let [best, _] = marker_poses(camera, &t.shape, detection).ok()?;
            (best.rms_px <= MAX_ESTIMATE_RMS_PX).then(|| Estimate {
                type_index,
                floor_index,
                frame,
                floor_from_marker: floor_from_camera * best.camera_from_marker,
                area_px: area_px(&detection.corners_px),
            })
        })
        .collect()
}

/// Places the cameras and markers of `frames`, grown from `anchors` (and
/// the other markers of `start`, used to place cameras until the walk
/// places them anew).
pub(super) fn place(
    start: &BuildingMap,
    camera: &CameraModel,
    frames: &[SurveyFrame],
    anchors: &[u64],
    config: &SurveyConfig,
) -> Placed {
    let anchor_set: HashSet<u64> = anchors.iter().copied().collect();
    let mut known: BTreeMap<u64, PlacedMarker> =
        start.markers.iter().map(|m| (m.id, m.clone())).collect();
    let mut solver = Solver::new(SolverConfig::default());
    let mut cameras: Vec<Option<PlacedCamera>> = vec![None; frames.len()];
    let mut estimates: HashMap<u64, Vec<Estimate>> = HashMap::new();
    let mut map = known_map(start, &known);
    for _ in 0..MAX_PASSES {
        estimates.clear();
        let before = known.len();
        let mut dirty = false;
        for (fi, frame) in frames.iter().enumerate() {
            let seen: Vec<Detection> = frame
                .detections
                .iter()
                .filter(|d| known.contains_key(&d.id))
                .cloned()
                .collect();
            if seen.is_empty() {
                continue;
            }
            if dirty {
                map = known_map(start, &known);
                dirty = false;
            }
            let Ok(fix) = solver.solve(&map, camera, &seen, None) else {
                cameras[fi] = None;
                continue;
            };
            cameras[fi] = Some(PlacedCamera {
                floor_index: fix.floor_index,
                camera_from_floor: fix.floor_from_camera.inverse(),
            });
            for d in frame
                .detections
                .iter()
                .filter(|d| !anchor_set.contains(&d.id))
            {
                let list = estimates.entry(d.id).or_default();
                list.extend(estimates_of(
                    start,
                    camera,
                    fi,
                    fix.floor_index,
                    &fix.floor_from_camera,
                    d,
                ));
                if known.contains_key(&d.id) {
                    continue;
                }
                if let Some((t, centre, v)) = agreed(list, config.min_estimates) {
                    let near: Vec<&Estimate> = v.iter().collect();
                    if let Some(m) = placed_marker(start, d.id, t, centre, &near) {
                        known.insert(d.id, m);
                        dirty = true;
                    }
                }
            }
        }
        if known.len() == before {
            break;
        }
    }
    finish(start, anchors, &known, &estimates, cameras, config)
}

/// The markers to adjust, placed anew from the last pass's estimates (the
/// start map's too, so that one that moved starts where it is now), and
/// the reads of an ID far from where most cameras put it left out.
fn finish(
    start: &BuildingMap,
    anchors: &[u64],
    known: &BTreeMap<u64, PlacedMarker>,
    estimates: &HashMap<u64, Vec<Estimate>>,
    cameras: Vec<Option<PlacedCamera>>,
    config: &SurveyConfig,
) -> Placed {
    let mut markers: Vec<Entry> = anchors
        .iter()
        .filter_map(|id| start.marker(*id))
        .map(|m| Entry {
            marker: m.clone(),
            anchor: true,
        })
        .collect();
    let mut excluded = HashSet::new();
    let mut duplicates = Vec::new();
    let mut unplaced = Vec::new();
    let mut ids: Vec<u64> = estimates.keys().copied().collect();
    ids.sort_unstable();
    for id in ids {
        let list = &estimates[&id];
        // At the end, a marker whose estimates scatter more than the
        // growth allowed is still placed where most of them are (the
        // adjustment then places it from its points).
        let Some((t, centre, v)) = agreed(list, config.min_estimates)
            .or_else(|| agreed_within(list, config.min_estimates, FINAL_AGREEMENT_M))
            .or_else(|| {
                // A marker of the start map whose estimates do not agree at
                // the strict spread: still placed from its own type's.
                let m = known.get(&id)?;
                let own: Vec<Estimate> = list
                    .iter()
                    .filter(|e| e.type_index == m.type_index)
                    .copied()
                    .collect();
                (!own.is_empty()).then(|| {
                    let points: Vec<Vector3<f64>> = own
                        .iter()
                        .map(|e| e.floor_from_marker.translation.vector)
                        .collect();
                    (m.type_index, median(&points), own)
                })
            })
        else {
            unplaced.push(id);
            continue;
        };
        let (near, far): (Vec<&Estimate>, Vec<&Estimate>) = v.iter().partition(|e| {
            (e.floor_from_marker.translation.vector - centre).norm() <= config.duplicate_m
        });
        for e in &far {
            excluded.insert((e.frame, id));
        }
        if far.len() >= config.min_estimates {
            let points: Vec<Vector3<f64>> = far
                .iter()
                .map(|e| e.floor_from_marker.translation.vector)
                .collect();
            let other = median(&points);
            duplicates.push(Duplicate {
                id,
                kept_m: centre.into(),
                other_m: other.into(),
                frames: far.len(),
            });
        }
        // The median of the near ones only.
        let points: Vec<Vector3<f64>> = near
            .iter()
            .map(|e| e.floor_from_marker.translation.vector)
            .collect();
        if points.is_empty() {
            unplaced.push(id);
            continue;
        }
        if let Some(marker) = placed_marker(start, id, t, median(&points), &near) {
            markers.push(Entry {
                marker,
                anchor: false,
            });
        }
    }
    Placed {
        markers,
        cameras,
        excluded,
        duplicates,
        unplaced,
    }
}

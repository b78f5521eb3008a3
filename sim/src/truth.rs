//! Ground truth of a pair (FORMATS.md §7): which markers are fully in view
//! at the LED-on exposure, their corners projected with the exact camera
//! model, which of them an occluder covers, and which are only partly in view.

use nalgebra::{Point2, Point3};
use retroloc_proto::{GroundTruth, TruthMarker};

use crate::frame::pose_wxyz;
use crate::occluder::Occluder;
use crate::scene::Scene;
use crate::trajectory::CameraPose;

/// A marker whose four corners project inside the image.
#[derive(Debug, Clone, PartialEq)]
pub struct VisibleMarker {
    /// Marker ID.
    pub id: u64,
    /// Projected corners, FORMATS.md §2 order, pixels.
    pub corners_px: [Point2<f64>; 4],
    /// The corners in the floor frame.
    pub corners_floor: [Point3<f64>; 4],
}

/// The markers of the camera's floor that face the camera, split into
/// those whose four outer corners project inside the image (in map order)
/// and the IDs of those only partly in it (some point of the square inside,
/// some corner outside).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InView {
    /// Fully in the image.
    pub full: Vec<VisibleMarker>,
    /// Partly in the image.
    pub partial: Vec<u64>,
}

/// Points sampled per edge of a marker's square to decide whether part of
/// it is in the image.
const PARTIAL_SAMPLES_PER_EDGE: usize = 16;

/// Classifies the markers of the camera's floor (see [`InView`]).
pub fn markers_in_view(scene: &Scene, pose: &CameraPose) -> InView {
    let camera_from_floor = pose.floor_from_camera.inverse();
    let eye = Point3::from(pose.floor_from_camera.translation.vector);
    let mut out = InView::default();
    for m in scene
        .map
        .markers
        .iter()
        .filter(|m| m.floor_index == pose.floor_index)
    {
        let normal = m.floor_from_marker.rotation * nalgebra::Vector3::z();
        let centre = Point3::from(m.floor_from_marker.translation.vector);
        if normal.dot(&(eye - centre)) <= 0.0 {
            continue;
        }
        let inside = |p: &Point3<f64>| {
            scene
                .camera
                .project(&(camera_from_floor * p).coords)
                .filter(|px| scene.camera.contains(*px))
        };
        let corners_floor = scene.map.corners_floor(m);
        let corners: Vec<Point2<f64>> = corners_floor.iter().filter_map(inside).collect();
        if let [a, b, c, d] = corners[..] {
            out.full.push(VisibleMarker {
                id: m.id,
                corners_px: [a, b, c, d],
                corners_floor,
            });
            continue;
        }
        let partly = !corners.is_empty()
            || (0..4).any(|i| {
                let (a, b) = (corners_floor[i], corners_floor[(i + 1) % 4]);
                (1..PARTIAL_SAMPLES_PER_EDGE).any(|k| {
                    let t = k as f64 / PARTIAL_SAMPLES_PER_EDGE as f64;
                    inside(&(a + (b - a) * t)).is_some()
                })
            })
            || inside(&centre).is_some();
        if partly {
            out.partial.push(m.id);
        }
    }
    out
}

/// The truth record of a pair: the visible markers that no occluder covers
/// in `markers`, the covered ones in `occluded`.
pub fn ground_truth(
    scene: &Scene,
    pose_on: &CameraPose,
    pose_off: &CameraPose,
    in_view: &InView,
    occluders: &[Occluder],
) -> GroundTruth {
    let eye = Point3::from(pose_on.floor_from_camera.translation.vector);
    let mut markers = Vec::new();
    let mut occluded = Vec::new();
    for v in &in_view.full {
        if occluders.iter().any(|o| o.covers(&eye, &v.corners_floor)) {
            occluded.push(v.id);
        } else {
            markers.push(TruthMarker {
                id: v.id,
                corners_px: v.corners_px.map(|p| [p.x, p.y]),
            });
        }
    }
    let moved = pose_off.floor_from_camera != pose_on.floor_from_camera;
    let t = pose_on.floor_from_camera.translation.vector;
    let t_off = pose_off.floor_from_camera.translation.vector;
    GroundTruth {
        floor: scene.map.floors[pose_on.floor_index].id.clone(),
        position_m: [t.x, t.y, t.z],
        rotation_wxyz: pose_wxyz(pose_on),
        markers,
        off_position_m: moved.then_some([t_off.x, t_off.y, t_off.z]),
        off_rotation_wxyz: moved.then(|| pose_wxyz(pose_off)),
        occluded,
        in_view: in_view.partial.clone(),
    }
}

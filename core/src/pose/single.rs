//! One detected marker alone: its two IPPE poses through the camera model,
//! each with its RMS reprojection error in pixels, the better first.

use nalgebra::{Isometry3, Point3, Vector2};

use super::ippe::{PlanePoint, ippe};
use super::project::project;
use crate::camera::CameraModel;
use crate::detection::Detection;
use crate::marker::MarkerType;

/// One solution of a single marker's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerPose {
    /// Maps marker-frame points into the camera frame.
    pub camera_from_marker: Isometry3<f64>,
    /// RMS reprojection error of the marker's corners and cell centres
    /// through the camera model, pixels (infinite if a point does not
    /// project).
    pub rms_px: f64,
}

/// Why one marker gives no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MarkerPoseError {
    /// A corner lies where the lens model cannot be inverted.
    #[error("corner {corner} lies outside the lens model's valid field")]
    OutsideLens {
        /// Index of the corner (FORMATS.md §2 order).
        corner: usize,
    },
    /// The corners are degenerate (collinear, or the marker edge-on).
    #[error("degenerate corners")]
    Degenerate,
}

/// Both poses of one marker of shape `shape` from its detection: IPPE on
/// the undistorted corners and the centres of the set cells (cells that the
/// detection's grid does not set are ignored), each solution's error
/// measured in pixels through the lens model.
pub fn marker_poses(
    camera: &CameraModel,
    shape: &MarkerType,
    detection: &Detection,
) -> Result<[MarkerPose; 2], MarkerPoseError> {
    let mut plane = Vec::with_capacity(4 + detection.cells_px.len());
    let mut measured = Vec::with_capacity(plane.capacity());
    for (corner, (xy, px)) in shape
        .corners_m()
        .iter()
        .zip(detection.corners_px.iter())
        .enumerate()
    {
        let n = camera
            .undistort_pixel(*px)
            .ok_or(MarkerPoseError::OutsideLens { corner })?;
        plane.push(PlanePoint {
            plane_xy: Vector2::new(xy[0], xy[1]),
            image_n: n,
        });
        measured.push(*px);
    }
    for c in &detection.cells_px {
        if !detection.cells.get(c.row, c.col) {
            continue;
        }
        let Some(n) = camera.undistort_pixel(c.centre_px) else {
            continue;
        };
        let [x, y] = shape.cell_centre_m(c.row, c.col);
        plane.push(PlanePoint {
            plane_xy: Vector2::new(x, y),
            image_n: n,
        });
        measured.push(c.centre_px);
    }
    let sols = ippe(&plane).ok_or(MarkerPoseError::Degenerate)?;
    let mut out = sols.map(|s| {
        let mut sum = 0.0;
        for (p, m) in plane.iter().zip(&measured) {
            let pc = s.camera_from_plane * Point3::new(p.plane_xy.x, p.plane_xy.y, 0.0);
            match project(camera, &pc.coords) {
                Some(px) => sum += (px - m).norm_squared(),
                None => sum = f64::INFINITY,
            }
        }
        MarkerPose {
            camera_from_marker: s.camera_from_plane,
            rms_px: (sum / plane.len() as f64).sqrt(),
        }
    });
    if out[1].rms_px < out[0].rms_px {
        out.swap(0, 1);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::testing::{self, Rng, rotation_angle};

    #[test]
    fn truth_is_among_the_two_poses() {
        let camera = CameraModel::reference();
        let map = testing::paper_map();
        let mut rng = Rng::new(3);
        let pose = testing::camera_pose([0.4, 0.5, 1.5], [3.0, -2.0, 20.0]);
        let dets = testing::observe(&map, &camera, 0, &pose, 0.0, 0.1, &mut rng);
        assert!(!dets.is_empty());
        for d in &dets {
            let pm = map.marker(d.id).unwrap();
            let truth = pose.inverse() * pm.floor_from_marker;
            let sols = marker_poses(&camera, map.shape(pm), d).unwrap();
            let err = sols
                .iter()
                .map(|s| {
                    rotation_angle(&s.camera_from_marker.rotation, &truth.rotation).max(
                        (s.camera_from_marker.translation.vector - truth.translation.vector).norm(),
                    )
                })
                .fold(f64::INFINITY, f64::min);
            assert!(err < 1e-9, "marker {}: {err:e}", d.id);
            assert!(sols[0].rms_px < 1e-6 && sols[0].rms_px <= sols[1].rms_px);
        }
    }
}

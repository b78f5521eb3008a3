//! Projection of floor-frame points through a `camera_from_floor` pose and
//! the lens model, with the analytic Jacobian of the pixel with respect to
//! a pose perturbation.
//!
//! The perturbation is `xi = [dt, w]` applied on the left of
//! `camera_from_floor`: `p_c' = exp(w) p_c + dt` (so `dt` is in the camera
//! frame, metres, and `w` a rotation vector, radians).

use nalgebra::{Isometry3, Matrix3, Point2, Vector2, Vector3};

use crate::camera::CameraModel;

/// Smallest depth in front of the camera that still projects, metres.
const MIN_DEPTH_M: f64 = 1e-6;

/// One measured point of the pose solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ObsPoint {
    /// The point in its floor's frame, metres.
    pub p_floor: Vector3<f64>,
    /// Where it was measured, pixels of the distorted image.
    pub px: Point2<f64>,
    /// `1 / sigma_px` of the measurement.
    pub weight: f64,
}

/// A pose as a rotation matrix and a translation, for fast projection.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Frame {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Frame {
    /// The frame of a `camera_from_floor` pose.
    pub fn new(camera_from_floor: &Isometry3<f64>) -> Self {
        Frame {
            r: camera_from_floor.rotation.to_rotation_matrix().into_inner(),
            t: camera_from_floor.translation.vector,
        }
    }

    /// The point in the camera frame.
    #[inline]
    pub fn in_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }
}

/// Pixel of a camera-frame point, `None` behind the camera or outside the
/// lens model's valid field.
#[inline]
pub(crate) fn project(camera: &CameraModel, pc: &Vector3<f64>) -> Option<Point2<f64>> {
    if pc.z <= MIN_DEPTH_M {
        return None;
    }
    let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
    let rmax = camera.max_radius();
    if n.norm_squared() > rmax * rmax {
        return None;
    }
    Some(camera.normalized_to_pixel(camera.dist.distort(n)))
}

/// Pixel of a camera-frame point and its 2x6 Jacobian (two rows) with
/// respect to the left pose perturbation `[dt, w]`. Always inlined: the
/// normal equations call it for every point of every Levenberg–Marquardt
/// step, and returning its 14 numbers through memory cost a fifth of it.
#[inline(always)]
pub(crate) fn project_with_jacobian(
    camera: &CameraModel,
    pc: &Vector3<f64>,
) -> Option<(Point2<f64>, [[f64; 6]; 2])> {
    if pc.z <= MIN_DEPTH_M {
        return None;
    }
    let iz = 1.0 / pc.z;
    let (x, y) = (pc.x * iz, pc.y * iz);
    let n = Vector2::new(x, y);
    let rmax = camera.max_radius();
    if n.norm_squared() > rmax * rmax {
        return None;
    }
    let (d, jd) = camera.dist.distort_with_jacobian(n);
    // d n / d xi: the classic normalized-plane Jacobian, then through the
    // lens (2 x 2) and the focal lengths, written out: this runs for every
    // point of every Levenberg–Marquardt iteration.
    let n0 = [iz, 0.0, -x * iz, -x * y, 1.0 + x * x, -y];
    let n1 = [0.0, iz, -y * iz, -(1.0 + y * y), x * y, x];
    let (a0, a1) = (camera.fx * jd[(0, 0)], camera.fx * jd[(0, 1)]);
    let (b0, b1) = (camera.fy * jd[(1, 0)], camera.fy * jd[(1, 1)]);
    let mut j = [[0.0; 6]; 2];
    for c in 0..6 {
        j[0][c] = a0 * n0[c] + a1 * n1[c];
        j[1][c] = b0 * n0[c] + b1 * n1[c];
    }
    Some((camera.normalized_to_pixel(d), j))
}

/// [`residuals`] of a marker's points (its four corners first), and the
/// plain squared pixel error sum of the corners alone (infinite if one
/// does not project), from one projection of each point: the same sums
/// as [`residuals`] and four terms of it, added in the same order.
pub(crate) fn residuals_with_corners(
    camera: &CameraModel,
    frame: &Frame,
    points: &[ObsPoint],
) -> (Option<(f64, f64)>, f64) {
    let mut chi2 = 0.0;
    let mut sq_px = 0.0;
    let mut corners = f64::INFINITY;
    for (k, p) in points.iter().enumerate() {
        let Some(px) = project(camera, &frame.in_camera(&p.p_floor)) else {
            return (None, corners);
        };
        let e2 = (px - p.px).norm_squared();
        sq_px += e2;
        chi2 += e2 * p.weight * p.weight;
        if k == 3 {
            corners = sq_px;
        }
    }
    (Some((chi2, sq_px)), corners)
}

/// Weighted squared residual sum and plain squared pixel error sum of
/// points under a pose; `None` if any point does not project.
pub(crate) fn residuals(
    camera: &CameraModel,
    frame: &Frame,
    points: &[ObsPoint],
) -> Option<(f64, f64)> {
    let mut chi2 = 0.0;
    let mut sq_px = 0.0;
    for p in points {
        let px = project(camera, &frame.in_camera(&p.p_floor))?;
        let e2 = (px - p.px).norm_squared();
        sq_px += e2;
        chi2 += e2 * p.weight * p.weight;
    }
    Some((chi2, sq_px))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector6};

    #[test]
    fn jacobian_matches_finite_differences() {
        let camera = CameraModel::reference();
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let p = Vector3::new(0.4, 0.3, 1.4);
        let pc = pose * nalgebra::Point3::from(p);
        let (_, j) = project_with_jacobian(&camera, &pc.coords).unwrap();
        let h = 1e-7;
        for k in 0..6 {
            let mut xi = Vector6::zeros();
            xi[k] = h;
            let f = |s: f64| {
                let dq = UnitQuaternion::from_scaled_axis(xi.fixed_rows::<3>(3) * s);
                let pc2 = dq * pc.coords + xi.fixed_rows::<3>(0) * s;
                project(&camera, &pc2).unwrap()
            };
            let num = (f(1.0) - f(-1.0)) / (2.0 * h);
            let col = Vector2::new(j[0][k], j[1][k]);
            assert!((num - col).norm() < 1e-4, "column {k}: {num} vs {col}");
        }
    }
}

//! IPPE — infinitesimal plane-based pose estimation (Collins & Bartoli,
//! IJCV 2014): the pose of a plane from ideal normalized image points, with
//! both solutions of the two-fold ambiguity and the error of each.
//!
//! The plane's homography is fitted (normalized DLT), its Jacobian at the
//! plane's origin gives the rotation up to the classic flip, and each
//! rotation's translation follows by linear least squares.

use crate::homography::square_to_quad;
use nalgebra::{
    Isometry3, Matrix2, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion,
    Vector2, Vector3,
};

/// One correspondence of a plane point and its image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanePoint {
    /// Point on the plane `z = 0` of the plane's frame, metres.
    pub plane_xy: Vector2<f64>,
    /// Its ideal (undistorted) normalized image point `(X/Z, Y/Z)`.
    pub image_n: Vector2<f64>,
}

/// One solution of a plane's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarPose {
    /// Maps points of the plane's frame into the camera frame.
    pub camera_from_plane: Isometry3<f64>,
    /// RMS reprojection error over the points, normalized image units
    /// (multiply by the focal length for pixels); infinite if a point falls
    /// behind the camera.
    pub rms_n: f64,
}

/// Both IPPE solutions for a plane seen in at least four points (the
/// plane's origin should lie among them, as a marker's centre does), the
/// better (lower error) first. `None` for fewer than four points or a
/// degenerate configuration (collinear points, the plane seen edge-on).
pub fn ippe(points: &[PlanePoint]) -> Option<[PlanarPose; 2]> {
    if points.len() < 4 {
        return None;
    }
    let h = if points.len() == 4 {
        homography4(points)?
    } else {
        homography(points)?
    };
    // Jacobian of the homography at the plane's origin, and the origin's
    // image (H is scaled so that h22 = 1).
    let j = Matrix2::new(
        h[(0, 0)] - h[(2, 0)] * h[(0, 2)],
        h[(0, 1)] - h[(2, 1)] * h[(0, 2)],
        h[(1, 0)] - h[(2, 0)] * h[(1, 2)],
        h[(1, 1)] - h[(2, 1)] * h[(1, 2)],
    );
    let v = Vector2::new(h[(0, 2)], h[(1, 2)]);
    let [r1, r2] = rotations(&j, &v)?;
    let mut out = [r1, r2].map(|r| {
        let t = translation(points, &r);
        let camera_from_plane = Isometry3::from_parts(Translation3::from(t), r);
        PlanarPose {
            camera_from_plane,
            rms_n: rms_n(points, &camera_from_plane),
        }
    });
    if out[1].rms_n < out[0].rms_n {
        out.swap(0, 1);
    }
    Some(out)
}

/// RMS normalized reprojection error of `points` under a pose (infinite if
/// a point is behind the camera).
pub fn rms_n(points: &[PlanePoint], camera_from_plane: &Isometry3<f64>) -> f64 {
    let mut sum = 0.0;
    for p in points {
        let pc = camera_from_plane * nalgebra::Point3::new(p.plane_xy.x, p.plane_xy.y, 0.0);
        if pc.z <= 0.0 {
            return f64::INFINITY;
        }
        let e = Vector2::new(pc.x / pc.z, pc.y / pc.z) - p.image_n;
        sum += e.norm_squared();
    }
    (sum / points.len() as f64).sqrt()
}

/// Similarity that moves a point set's centroid to the origin and its mean
/// distance from it to sqrt(2) (Hartley's normalization).
fn normalizer(pts: impl Iterator<Item = Vector2<f64>> + Clone) -> Option<Matrix3<f64>> {
    let n = pts.clone().count() as f64;
    let c = pts.clone().fold(Vector2::zeros(), |a, p| a + p) / n;
    let d = pts.map(|p| (p - c).norm()).sum::<f64>() / n;
    if d.is_nan() || d <= 1e-300 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / d;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// The homography mapping plane `(x, y, 1)` to image `(u, v, 1)`, by the
/// normalized DLT (least squares with the last entry fixed, for more than
/// four points: four take [`homography4`]), scaled so that `h22 = 1`.
fn homography(points: &[PlanePoint]) -> Option<Matrix3<f64>> {
    let tp = normalizer(points.iter().map(|p| p.plane_xy))?;
    let ti = normalizer(points.iter().map(|p| p.image_n))?;
    let mut ata = SMatrix::<f64, 8, 8>::zeros();
    let mut atb = SVector::<f64, 8>::zeros();
    for p in points {
        let x = tp[(0, 0)] * p.plane_xy.x + tp[(0, 2)];
        let y = tp[(1, 1)] * p.plane_xy.y + tp[(1, 2)];
        let u = ti[(0, 0)] * p.image_n.x + ti[(0, 2)];
        let v = ti[(1, 1)] * p.image_n.y + ti[(1, 2)];
        let rows = [
            (
                SVector::<f64, 8>::from([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]),
                u,
            ),
            (
                SVector::<f64, 8>::from([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]),
                v,
            ),
        ];
        for (a, b) in rows {
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let h = ata.lu().solve(&atb)?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    let ti_inv = ti.try_inverse()?;
    let full = ti_inv * hn * tp;
    let s = full[(2, 2)];
    if s.is_nan() || s.abs() <= 1e-300 || !full.iter().all(|x| x.is_finite()) {
        return None;
    }
    Some(full / s)
}

/// The homography of exactly four points (a marker's corners), in closed
/// form: each quadrilateral is the image of the unit square under a
/// projective map (Heckbert 1989, "Fundamentals of texture mapping",
/// square-to-quad), and `H = Q_image Q_plane^-1`. The same `H` as the DLT's
/// exact solve, without its 8 x 8 system (this runs for every detection
/// the server solves). Scaled so that `h22 = 1`.
fn homography4(points: &[PlanePoint]) -> Option<Matrix3<f64>> {
    let [a, b, c, d] = points.get(..4)? else {
        return None;
    };
    let q_plane = square_to_quad(&[a.plane_xy, b.plane_xy, c.plane_xy, d.plane_xy])?;
    let q_image = square_to_quad(&[a.image_n, b.image_n, c.image_n, d.image_n])?;
    let full = q_image * q_plane.try_inverse()?;
    let s = full[(2, 2)];
    if s.is_nan() || s.abs() <= 1e-300 || !full.iter().all(|x| x.is_finite()) {
        return None;
    }
    Some(full / s)
}

/// The two rotations of IPPE from the homography's Jacobian `j` at the
/// plane's origin and the origin's image `v`.
fn rotations(j: &Matrix2<f64>, v: &Vector2<f64>) -> Option<[UnitQuaternion<f64>; 2]> {
    // Rv turns the optical axis onto the ray through v.
    // The smallest such rotation, in closed form (Rodrigues about z x ray;
    // the ray's z is positive, so 1 + c never vanishes).
    let ray = Vector3::new(v.x, v.y, 1.0).normalize();
    let (a, b, c) = (ray.x, ray.y, ray.z);
    let k = 1.0 / (1.0 + c);
    let rv = Matrix3::new(
        1.0 - a * a * k,
        -a * b * k,
        a,
        -a * b * k,
        1.0 - b * b * k,
        b,
        -a,
        -b,
        c,
    );
    // B = [I | -v] Rv[:, 0..2]
    let b = Matrix2::new(
        rv[(0, 0)] - v.x * rv[(2, 0)],
        rv[(0, 1)] - v.x * rv[(2, 1)],
        rv[(1, 0)] - v.y * rv[(2, 0)],
        rv[(1, 1)] - v.y * rv[(2, 1)],
    );
    let a = b.try_inverse()? * j;
    // Largest singular value of A.
    let (p, q, r) = (
        a[(0, 0)] * a[(0, 0)] + a[(0, 1)] * a[(0, 1)],
        a[(0, 0)] * a[(1, 0)] + a[(0, 1)] * a[(1, 1)],
        a[(1, 0)] * a[(1, 0)] + a[(1, 1)] * a[(1, 1)],
    );
    let gamma2 = 0.5 * (p + r + ((p - r) * (p - r) + 4.0 * q * q).sqrt());
    if !gamma2.is_finite() || gamma2 <= 1e-300 {
        return None;
    }
    let rt = a / gamma2.sqrt();
    let b0 = (1.0 - rt[(0, 0)].powi(2) - rt[(1, 0)].powi(2))
        .max(0.0)
        .sqrt();
    let mut b1 = (1.0 - rt[(0, 1)].powi(2) - rt[(1, 1)].powi(2))
        .max(0.0)
        .sqrt();
    if -rt[(0, 0)] * rt[(0, 1)] - rt[(1, 0)] * rt[(1, 1)] < 0.0 {
        b1 = -b1;
    }
    let make = |s: f64| {
        // Complete the columns, then Gram–Schmidt away the rounding (and the
        // clamp of b0, b1 under noise).
        let c0 = Vector3::new(rt[(0, 0)], rt[(1, 0)], s * b0).normalize();
        let c1 = Vector3::new(rt[(0, 1)], rt[(1, 1)], s * b1);
        let c1 = (c1 - c0 * c0.dot(&c1)).normalize();
        let c2 = c0.cross(&c1);
        let m = rv * Matrix3::from_columns(&[c0, c1, c2]);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
    };
    Some([make(1.0), make(-1.0)])
}

/// The translation that best aligns the rays for a given rotation (linear
/// least squares on the cross-product form of the projection).
fn translation(points: &[PlanePoint], r: &UnitQuaternion<f64>) -> Vector3<f64> {
    let rm = r.to_rotation_matrix().into_inner();
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let x = rm * Vector3::new(p.plane_xy.x, p.plane_xy.y, 0.0);
        let (u, v) = (p.image_n.x, p.image_n.y);
        let rows = [
            (Vector3::new(1.0, 0.0, -u), -(x.x - u * x.z)),
            (Vector3::new(0.0, 1.0, -v), -(x.y - v * x.z)),
        ];
        for (a, b) in rows {
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    ata.lu().solve(&atb).unwrap_or_else(Vector3::zeros)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::testing::{Rng, rotation_angle};
    use nalgebra::Point3;

    fn square(h: f64) -> Vec<Vector2<f64>> {
        vec![
            Vector2::new(-h, h),
            Vector2::new(h, h),
            Vector2::new(h, -h),
            Vector2::new(-h, -h),
        ]
    }

    fn observe(plane: &[Vector2<f64>], camera_from_plane: &Isometry3<f64>) -> Vec<PlanePoint> {
        plane
            .iter()
            .map(|&xy| {
                let pc = camera_from_plane * Point3::new(xy.x, xy.y, 0.0);
                PlanePoint {
                    plane_xy: xy,
                    image_n: Vector2::new(pc.x / pc.z, pc.y / pc.z),
                }
            })
            .collect()
    }

    #[track_caller]
    fn check_recovers(truth: &Isometry3<f64>, plane: &[Vector2<f64>], tol: f64) {
        let sols = ippe(&observe(plane, truth)).unwrap();
        let best = sols
            .iter()
            .map(|s| {
                let dr = rotation_angle(&s.camera_from_plane.rotation, &truth.rotation);
                let dt = (s.camera_from_plane.translation.vector - truth.translation.vector).norm();
                dr.max(dt)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < tol, "truth not among the solutions: {best:e}");
        assert!(sols[0].rms_n < 1e-12, "{}", sols[0].rms_n);
        assert!(sols[0].rms_n <= sols[1].rms_n);
    }

    #[test]
    fn noise_free_square_is_recovered_exactly() {
        let mut rng = Rng::new(7);
        for _ in 0..200 {
            let axis = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian());
            let angle = rng.uniform() * 0.9;
            let r = UnitQuaternion::from_scaled_axis(axis.normalize() * angle);
            let t = Vector3::new(
                rng.gaussian() * 0.4,
                rng.gaussian() * 0.3,
                0.8 + rng.uniform(),
            );
            let truth = Isometry3::from_parts(Translation3::from(t), r);
            check_recovers(&truth, &square(0.08), 1e-9);
        }
    }

    #[test]
    fn more_points_than_corners_work_too() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 1.2),
            UnitQuaternion::from_euler_angles(0.1, -0.05, 0.7),
        );
        let mut plane = square(0.14);
        plane.extend([Vector2::new(-0.1, 0.1), Vector2::new(0.03, -0.02)]);
        check_recovers(&truth, &plane, 1e-9);
    }

    #[test]
    fn straight_on_solutions_coincide_and_tilted_ones_differ() {
        let straight = Isometry3::translation(0.0, 0.0, 1.2);
        let sols = ippe(&observe(&square(0.08), &straight)).unwrap();
        let d = rotation_angle(
            &sols[0].camera_from_plane.rotation,
            &sols[1].camera_from_plane.rotation,
        );
        assert!(d < 1e-6, "{d}");
        let tilted = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.2),
            UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0),
        );
        let sols = ippe(&observe(&square(0.08), &tilted)).unwrap();
        let d = rotation_angle(
            &sols[0].camera_from_plane.rotation,
            &sols[1].camera_from_plane.rotation,
        );
        assert!(d > 0.1, "{d}");
    }

    #[test]
    fn four_point_homography_matches_the_dlt() {
        let mut rng = Rng::new(11);
        for _ in 0..200 {
            let truth = Isometry3::from_parts(
                Translation3::new(
                    rng.gaussian() * 0.4,
                    rng.gaussian() * 0.3,
                    0.8 + rng.uniform(),
                ),
                UnitQuaternion::from_scaled_axis(
                    Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.3,
                ),
            );
            let mut plane = square(0.08);
            // Not only squares: any four points in general position.
            plane[2] += Vector2::new(rng.gaussian() * 0.02, rng.gaussian() * 0.02);
            let points = observe(&plane, &truth);
            let closed = homography4(&points).unwrap();
            let dlt = homography(&points).unwrap();
            let diff = (closed - dlt).abs().max();
            assert!(diff < 1e-9 * dlt.abs().max(), "{closed} vs {dlt}");
        }
    }

    #[test]
    fn degenerate_input_is_refused() {
        let p = PlanePoint {
            plane_xy: Vector2::new(0.0, 0.0),
            image_n: Vector2::new(0.0, 0.0),
        };
        assert!(ippe(&[p; 3]).is_none());
        assert!(ippe(&[p; 4]).is_none());
        assert!(ippe(&[p; 5]).is_none());
        // Three corners on a line.
        let line: Vec<PlanePoint> = [0.0, 0.1, 0.2, 0.05]
            .iter()
            .enumerate()
            .map(|(k, &x)| PlanePoint {
                plane_xy: Vector2::new(x, if k == 3 { 0.1 } else { 0.0 }),
                image_n: Vector2::new(x, if k == 3 { 0.1 } else { 0.0 }),
            })
            .collect();
        assert!(ippe(&line).is_none());
    }
}

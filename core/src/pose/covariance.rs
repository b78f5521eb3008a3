//! The fix's uncertainty: the 6x6 covariance of the refined pose moved from
//! the solver's parameters into the floor frame, scaled by the residuals
//! when they show the a-priori sigmas too small, and the horizontal
//! accuracy radius that follows.

use nalgebra::{Isometry3, Matrix2, Matrix6, SMatrix};

/// The survey error of the markers used, for [`floor_covariance`]: each
/// marker's surveyed position off by an isotropic Gaussian of `sigma_m` per
/// axis, which moves all of its points together. `sensitivities` holds, per
/// marker, `B = sum_i J_i^T W_i A_i` (the weighted pose Jacobians of its
/// points times their pixels' derivatives with respect to the marker's
/// position); the solve moves by `-H^-1 B delta`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Placement<'a> {
    pub sensitivities: &'a [SMatrix<f64, 6, 3>],
    pub sigma_m: f64,
}

/// Covariance in the floor frame, order `[tx, ty, tz, rx, ry, rz]` (camera
/// centre in F, then a left rotation vector in F), from the Gauss–Newton
/// information `J^T W J` of the `camera_from_floor` left perturbation
/// `[dt, w]` multiplied by `scale2`, plus, when given, the markers'
/// placement error `H^-1 (sum B B^T) H^-1 sigma^2`.
///
/// With `camera_from_floor' = (exp(w), dt) * camera_from_floor`, the centre
/// moves by `-R_fc dt` and `floor_from_camera` turns by `exp(-R_fc w)` on the
/// left, so the map is `blockdiag(R_fc, R_fc)` up to a sign that cancels.
pub(crate) fn floor_covariance(
    hessian: &Matrix6<f64>,
    floor_from_camera: &Isometry3<f64>,
    scale2: f64,
    placement: Option<Placement<'_>>,
) -> Option<Matrix6<f64>> {
    let inv = hessian.cholesky()?.inverse();
    let mut params = inv * scale2;
    if let Some(p) = placement {
        let mut spread = Matrix6::zeros();
        for b in p.sensitivities {
            spread += b * b.transpose();
        }
        params += inv * spread * inv * (p.sigma_m * p.sigma_m);
    }
    let r = floor_from_camera.rotation.to_rotation_matrix().into_inner();
    let mut b = Matrix6::zeros();
    b.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    b.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    let c = b * params * b.transpose();
    // Exact symmetry for the consumers (the tracker inverts blocks of it).
    Some((c + c.transpose()) * 0.5)
}

/// The horizontal radius `k * sqrt(max eigenvalue)` of the x-y block.
pub(crate) fn horizontal_radius_m(covariance: &Matrix6<f64>, k: f64) -> f64 {
    let xy: Matrix2<f64> = covariance.fixed_view::<2, 2>(0, 0).into_owned();
    let (a, b, d) = (xy[(0, 0)], 0.5 * (xy[(0, 1)] + xy[(1, 0)]), xy[(1, 1)]);
    let max_eig = 0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt();
    k * max_eig.max(0.0).sqrt()
}

/// The sigma scale squared from the residuals: `chi2 / (residuals - 6)`
/// when that exceeds 1 (the sigmas were too small), else 1 (keep the
/// a-priori sigmas; too few residuals say nothing).
pub(crate) fn sigma_scale2(chi2: f64, residuals: usize) -> f64 {
    if residuals <= 6 {
        return 1.0;
    }
    (chi2 / (residuals - 6) as f64).max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn radius_of_a_round_covariance() {
        let mut c = Matrix6::identity() * 1e-6;
        c[(0, 0)] = 4e-6;
        assert!((horizontal_radius_m(&c, 2.0) - 4e-3).abs() < 1e-12);
    }

    #[test]
    fn position_block_turns_with_the_camera() {
        // Camera turned a quarter about z: its x is the floor's y.
        let pose = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 1.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let mut h = Matrix6::identity();
        h[(0, 0)] = 0.25; // uncertain along camera x (sigma 2)
        let c = floor_covariance(&h, &pose, 1.0, None).unwrap();
        assert!((c[(1, 1)] - 4.0).abs() < 1e-9 && (c[(0, 0)] - 1.0).abs() < 1e-9);
        assert_eq!(sigma_scale2(10.0, 6), 1.0);
        assert_eq!(sigma_scale2(40.0, 16), 4.0);
        assert_eq!(sigma_scale2(2.0, 16), 1.0);
    }
}

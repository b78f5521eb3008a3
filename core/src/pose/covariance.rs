//! The fix's uncertainty: the 6x6 covariance of the refined pose moved from
//! the solver's parameters into the floor frame, scaled by the residuals
//! when they show the a-priori sigmas too small, and the horizontal
//! accuracy radius that follows.

use nalgebra::{Isometry3, Matrix2, Matrix6};

/// Covariance in the floor frame, order `[tx, ty, tz, rx, ry, rz]` (camera
/// centre in F, then a left rotation vector in F), from the Gauss–Newton
/// information `J^T W J` of the `camera_from_floor` left perturbation
/// `[dt, w]` multiplied by `scale2`, plus, when given, the spread of the
/// systematic errors that the residuals cannot show, `H^-1 S H^-1`.
///
/// `S = sum_k s_k s_k^T sigma_k^2` over independent error sources `k` (a
/// marker's survey error per axis, the focal length's scale), with
/// `s_k = sum_i J_i^T W_i (d px_i / d e_k)` the weighted pull of source
/// `k` on the solve's normal equations: an error `e_k` moves the solution
/// by `-H^-1 s_k e_k`.
///
/// With `camera_from_floor' = (exp(w), dt) * camera_from_floor`, the centre
/// moves by `-R_fc dt` and `floor_from_camera` turns by `exp(-R_fc w)` on the
/// left, so the map is `blockdiag(R_fc, R_fc)` up to a sign that cancels.
pub(crate) fn floor_covariance(
    hessian: &Matrix6<f64>,
    floor_from_camera: &Isometry3<f64>,
    scale2: f64,
    systematic: Option<&Matrix6<f64>>,
) -> Option<Matrix6<f64>> {
    let inv = hessian.cholesky()?.inverse();
    let mut params = inv * scale2;
    if let Some(spread) = systematic {
        params += inv * spread * inv;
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

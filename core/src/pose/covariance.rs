//! The fix's uncertainty: the 6x6 covariance of the refined pose moved from
//! the solver's parameters into the floor frame, scaled by the residuals
//! when they show the a-priori sigmas too small, widened by the shift
//! common to each marker's points that the residuals show (a variance
//! component), and the horizontal accuracy radius that follows.

use nalgebra::{Isometry3, Matrix2, Matrix6, Vector2};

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

/// Fewest markers from whose mean residuals [`variance_components`]
/// estimates a shift: the pose absorbs 6 of their `2 M` components.
pub(crate) const MIN_SHIFT_MARKERS: usize = 4;

/// One marker's residuals (observed minus projected, px) under the solved
/// pose, for [`variance_components`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct MarkerResiduals {
    /// `sum_i w_i^2 r_i / sum_i w_i^2`.
    pub mean: Vector2<f64>,
    /// `sum_i w_i^2` (`w = 1 / sigma`).
    pub w2_sum: f64,
    /// `sum_i w_i^2 |r_i|^2`.
    pub chi2: f64,
    /// Number of points.
    pub points: usize,
    /// Variance per image axis (px^2) of the marker's shift that the
    /// declared systematic errors already account for.
    pub declared_var: f64,
}

/// The two variance components of a fix's residuals, as in a
/// random-effects model: the scale squared of the point sigmas from the
/// scatter of each marker's points about their mean (at least 1, as
/// [`sigma_scale2`]), and the variance per image axis (px^2) of a shift
/// common to all points of one marker and independent between markers.
/// A marker's weighted mean residual holds its shift plus its points'
/// noise (variance `scale2 / sum w^2` per axis), and the pose absorbs 6 of
/// the `2 M` components; the excess over the noise, less what the declared
/// errors already explain, is the shift. `None` with fewer than
/// [`MIN_SHIFT_MARKERS`] markers or too few points to tell.
pub(crate) fn variance_components(markers: &[MarkerResiduals]) -> Option<(f64, f64)> {
    let m = markers.len();
    let points: usize = markers.iter().map(|r| r.points).sum();
    if m < MIN_SHIFT_MARKERS || points <= m {
        return None;
    }
    let within: f64 = markers
        .iter()
        .map(|r| r.chi2 - r.w2_sum * r.mean.norm_squared())
        .sum();
    let scale2 = (within / (2 * (points - m)) as f64).max(1.0);
    let excess: f64 = markers
        .iter()
        .map(|r| r.mean.norm_squared() - 2.0 * scale2 / r.w2_sum)
        .sum();
    let declared = markers.iter().map(|r| r.declared_var).sum::<f64>() / m as f64;
    let shift = (excess / (2 * m - 6) as f64 - declared).max(0.0);
    Some((scale2, shift))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn variance_components_split_within_and_between() {
        let marker = |mean: [f64; 2], chi2: f64| MarkerResiduals {
            mean: Vector2::new(mean[0], mean[1]),
            w2_sum: 100.0,
            chi2,
            points: 9,
            declared_var: 0.0,
        };
        // Three markers say nothing.
        assert!(variance_components(&[marker([0.0, 0.0], 16.0); 3]).is_none());
        // Means at zero: no shift; the scatter within (2 x 8 dof a marker)
        // at twice the a-priori variance gives scale 2.
        let (scale2, shift) = variance_components(&[marker([0.0, 0.0], 32.0); 5]).unwrap();
        assert_eq!((scale2, shift), (2.0, 0.0));
        // Means of 0.3 px per axis over noise of 0.1 px per axis: the
        // excess 0.18 - 0.02 a marker over 2 * 5 - 6 components.
        let m = marker([0.3, 0.3], 16.0 + 100.0 * 0.18);
        let (scale2, shift) = variance_components(&[m; 5]).unwrap();
        assert_eq!(scale2, 1.0);
        assert!((shift - 5.0 * 0.16 / 4.0).abs() < 1e-12, "{shift}");
        // What the declared errors explain is not counted again.
        let declared = MarkerResiduals {
            declared_var: 0.15,
            ..m
        };
        let (_, shift) = variance_components(&[declared; 5]).unwrap();
        assert!((shift - 0.05).abs() < 1e-12, "{shift}");
    }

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

//! Consensus over markers: the statistics of one marker against a pose, the
//! robust sigma scale of a set of markers, and the chi-square test that
//! names a marker an outlier (a wrong ID, or a marker moved since the map
//! was made).

/// How one marker fits a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MarkerStats {
    /// Weighted squared residual sum of its points (infinite if a point does
    /// not project).
    pub chi2: f64,
    /// Plain squared pixel error sum.
    pub sq_px: f64,
    /// Plain squared pixel error sum of its four corners alone (infinite
    /// if a corner does not project).
    pub corner_sq_px: f64,
    /// Number of points.
    pub points: usize,
    /// Whether the pose puts the camera behind the marker's reflective face.
    pub wrong_side: bool,
}

impl MarkerStats {
    /// Residual count, two per point.
    pub fn dof(&self) -> usize {
        2 * self.points
    }

    /// RMS pixel error of its points.
    pub fn rms_px(&self) -> f64 {
        if self.points == 0 {
            return 0.0;
        }
        (self.sq_px / self.points as f64).sqrt()
    }

    /// Chi-square per residual.
    pub fn ratio(&self) -> f64 {
        self.chi2 / self.dof().max(1) as f64
    }
}

/// The verdict of the outlier test on one marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Verdict {
    /// Consistent with the pose.
    Inlier,
    /// The camera is behind its face.
    WrongSide,
    /// Residuals far above the sigmas.
    Outlier {
        /// `chi2 / threshold`, to rank outliers (higher is worse).
        excess: f64,
        /// The threshold exceeded (after the scale).
        threshold: f64,
    },
}

/// The parameters of the test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct OutlierTest {
    /// A marker whose RMS is below this is never an outlier, pixels.
    pub min_rms_px: f64,
    /// The standard normal quantile of the confidence, for the chi-square
    /// quantiles (computed once, not per marker).
    z: f64,
}

impl OutlierTest {
    /// The test that keeps a consistent marker with probability
    /// `confidence` (the chi-square quantile) and never drops one whose RMS
    /// is below `min_rms_px`.
    pub fn new(confidence: f64, min_rms_px: f64) -> Self {
        OutlierTest {
            min_rms_px,
            z: inverse_normal_cdf(confidence),
        }
    }

    /// The chi-square quantile of the confidence at `dof` degrees of
    /// freedom.
    pub fn quantile(&self, dof: usize) -> f64 {
        chi2_quantile_at(dof, self.z)
    }

    /// Tests a marker, the a-priori sigmas scaled by `sqrt(scale2)`.
    pub fn verdict(&self, s: &MarkerStats, scale2: f64) -> Verdict {
        if s.wrong_side {
            return Verdict::WrongSide;
        }
        let threshold = self.quantile(s.dof()) * scale2;
        if s.chi2 > threshold && s.rms_px() > self.min_rms_px {
            Verdict::Outlier {
                excess: s.chi2 / threshold,
                threshold,
            }
        } else {
            Verdict::Inlier
        }
    }
}

/// The robust sigma scale squared of a set of markers: the median of their
/// chi-square per residual, at least 1 (sigmas too small are inflated,
/// never shrunk).
pub(crate) fn robust_scale2(stats: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = stats.filter(|r| r.is_finite()).collect();
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let m = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    m.max(1.0)
}

/// The `p` quantile of the chi-square distribution with `dof` degrees of
/// freedom, from `z`, the standard normal quantile of `p`
/// ([`inverse_normal_cdf`]; Wilson–Hilferty, within 1 % for dof >= 2 in
/// the tails used).
fn chi2_quantile_at(dof: usize, z: f64) -> f64 {
    let k = dof.max(1) as f64;
    let a = 2.0 / (9.0 * k);
    let c = 1.0 - a + z * a.sqrt();
    k * c.max(0.0).powi(3)
}

/// The standard normal quantile (Acklam's rational approximation, relative
/// error below 1.2e-9).
pub(crate) fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let low = 0.02425;
    if p < low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -inverse_normal_cdf(1.0 - p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_tables() {
        assert!((inverse_normal_cdf(0.975) - 1.959_964).abs() < 1e-6);
        assert!((inverse_normal_cdf(0.001) + 3.090_232).abs() < 1e-6);
        // chi2 table: dof 8 at 0.999 is 26.12; dof 18 is 42.31; dof 3 at
        // 0.999 is 16.27.
        for (k, q) in [(8, 26.12), (18, 42.31), (3, 16.27), (30, 59.70)] {
            let got = OutlierTest::new(0.999, 0.0).quantile(k);
            assert!((got - q).abs() / q < 0.02, "dof {k}: {got}");
        }
    }

    #[test]
    fn outlier_needs_both_chi2_and_pixels() {
        let t = OutlierTest::new(0.999, 1.0);
        let s = |chi2: f64, sq_px: f64| MarkerStats {
            chi2,
            sq_px,
            corner_sq_px: sq_px,
            points: 4,
            wrong_side: false,
        };
        assert_eq!(t.verdict(&s(8.0, 0.1), 1.0), Verdict::Inlier);
        // Far above sigma, but the pixels are tiny: kept.
        assert_eq!(t.verdict(&s(1e4, 0.4), 1.0), Verdict::Inlier);
        assert!(matches!(
            t.verdict(&s(1e4, 400.0), 1.0),
            Verdict::Outlier { .. }
        ));
        // The same marker with sigmas known to be 100x too small: kept.
        assert_eq!(t.verdict(&s(1e4, 400.0), 1e4), Verdict::Inlier);
        assert_eq!(robust_scale2([0.5, 9.0, 1.5].into_iter()), 1.5);
        assert_eq!(robust_scale2([0.5, 0.7].into_iter()), 1.0);
    }
}

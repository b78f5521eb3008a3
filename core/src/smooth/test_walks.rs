//! Synthetic walks and fixes for the smoother's tests.

use nalgebra::{Matrix3, Vector3};

use super::{MeasuredPosition, Sample};
use crate::pose::Fix;
use crate::pose::testing::synthetic_fix;

/// A small deterministic generator (xorshift) with Gaussian draws. Not
/// `pose::testing::Rng`: these tests' bounds were set on these draws.
pub(super) struct Noise(pub(super) u64);
impl Noise {
    pub(super) fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    pub(super) fn gauss(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

pub(super) const RATE_HZ: f64 = 15.0;

/// A walk at `speed` m/s with a vertical bob of `bob_m` at `step_hz`
/// and a lateral sway of half that frequency.
pub(super) fn walk(t: f64, speed: f64, bob_m: f64, step_hz: f64) -> Vector3<f64> {
    let w = 2.0 * std::f64::consts::PI * step_hz;
    Vector3::new(
        0.03 * (0.5 * w * t).sin(),
        speed * t,
        1.5 + bob_m * (w * t).cos(),
    )
}

/// Fixes of `truth` at 15 Hz with isotropic noise `sigma_m`, every
/// `skip`-th pair without a fix.
pub(super) fn samples(
    n: usize,
    sigma_m: f64,
    skip: Option<usize>,
    truth: impl Fn(f64) -> Vector3<f64>,
) -> Vec<Sample> {
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    (0..n)
        .map(|i| {
            let t_s = i as f64 / RATE_HZ;
            let noisy =
                truth(t_s) + Vector3::new(noise.gauss(), noise.gauss(), noise.gauss()) * sigma_m;
            let missing = skip.is_some_and(|k| i % k == k - 1);
            Sample {
                t_s,
                fix: (!missing).then(|| MeasuredPosition {
                    position_m: noisy,
                    covariance: Matrix3::identity() * sigma_m * sigma_m,
                }),
            }
        })
        .collect()
}

/// A fix at `position` with isotropic sigma `sigma_m` on floor
/// `floor_index`, from three markers (so a jump on them restarts the track).
pub(super) fn fix_at(position: Vector3<f64>, floor_index: usize, sigma_m: f64) -> Fix {
    let mut fix = synthetic_fix(
        nalgebra::Isometry3::translation(position.x, position.y, position.z),
        sigma_m,
        1e-3,
    );
    fix.floor_index = floor_index;
    fix.markers = vec![1, 2, 3];
    fix.marker_rms_px = vec![0.1; 3];
    fix
}

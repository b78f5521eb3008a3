//! The sensor: defocus blur of the linear image, shot and read noise in
//! electrons, clipping at full scale, gamma encoding and 8-bit quantisation.
//! Noise uses one random stream per row, so the result does not depend on
//! how rows are spread over threads.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::conditions::Sensor;

/// Blurs a linear image in place with a separable Gaussian of standard
/// deviation `sigma_px` (edges clamped). Does nothing for `sigma_px <= 0`.
pub fn blur(image: &mut [f32], width: usize, height: usize, sigma_px: f64) {
    if sigma_px <= 0.0 || width == 0 || height == 0 {
        return;
    }
    let radius = (3.0 * sigma_px).ceil() as isize;
    let mut kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    // Rows.
    let mut tmp = vec![0f32; image.len()];
    tmp.par_chunks_mut(width)
        .zip(image.par_chunks(width))
        .for_each(|(out, row)| {
            for (u, o) in out.iter_mut().enumerate() {
                let mut s = 0.0;
                for (k, w) in kernel.iter().enumerate() {
                    s += w * row[clamp(u as isize + k as isize - radius, width)];
                }
                *o = s;
            }
        });
    // Columns.
    image
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(v, out)| {
            for (k, w) in kernel.iter().enumerate() {
                let src = clamp(v as isize + k as isize - radius, height);
                let row = &tmp[src * width..(src + 1) * width];
                if k == 0 {
                    out.iter_mut().zip(row).for_each(|(o, r)| *o = w * r);
                } else {
                    out.iter_mut().zip(row).for_each(|(o, r)| *o += w * r);
                }
            }
        });
}

/// Turns a (blurred) linear signal image into 8-bit pixels: electrons with
/// shot and read noise (if enabled), clipping at full scale, gamma, rounding.
/// `seed` with `stream_base + row` selects each row's random stream.
pub fn expose(
    linear: &[f32],
    width: usize,
    sensor: &Sensor,
    seed: [u8; 32],
    stream_base: u64,
) -> Vec<u8> {
    let mut out = vec![0u8; linear.len()];
    expose_into(linear, width, sensor, seed, stream_base, &mut out);
    out
}

/// [`expose`] into a caller's buffer of `linear.len()` bytes.
pub fn expose_into(
    linear: &[f32],
    width: usize,
    sensor: &Sensor,
    seed: [u8; 32],
    stream_base: u64,
    out: &mut [u8],
) {
    let full_well = sensor.full_well_e.max(1.0);
    let read_variance = sensor.read_noise_e * sensor.read_noise_e;
    let encode = GammaEncoder::new(sensor.gamma);
    out.par_chunks_mut(width)
        .zip(linear.par_chunks(width))
        .enumerate()
        .for_each(|(v, (out, row))| {
            let mut rng = ChaCha8Rng::from_seed(seed);
            rng.set_stream(stream_base + v as u64);
            for (o, &signal) in out.iter_mut().zip(row) {
                let mut s = f64::from(signal).max(0.0);
                if sensor.noise {
                    // Shot noise (variance = electrons) and read noise are
                    // independent Gaussians: one draw with the summed
                    // variance is the same distribution.
                    let electrons = s * full_well;
                    let sigma = (electrons + read_variance).sqrt();
                    let z: f64 = rng.sample(StandardNormal);
                    s = (electrons + z * sigma) / full_well;
                }
                *o = encode.encode(s);
            }
        });
}

/// Gamma encoding and 8-bit quantisation, `floor(255 * s^(1/gamma) +
/// 0.5)` for `s` clamped to 0..=1, without a `powf` per pixel: a table over
/// `sqrt(s)` in buckets finer than the gap between any two code steps
/// gives the code at the bucket's start, and one comparison with the next
/// step finishes it (the same codes as the formula).
struct GammaEncoder {
    /// `steps[c]`: the smallest signal coded `c + 1` (`steps[255]` = ∞).
    steps: [f64; 256],
    /// Code at the start of each `sqrt(s)` bucket.
    table: Vec<u8>,
}

/// Buckets of the table over `sqrt(s)` in 0..=1.
const ENCODE_BUCKETS: usize = 16384;

impl GammaEncoder {
    fn new(gamma: f64) -> Self {
        let gamma = gamma.max(1e-6);
        let mut steps = [f64::INFINITY; 256];
        for (c, step) in steps.iter_mut().take(255).enumerate() {
            *step = ((c as f64 + 0.5) / 255.0).powf(gamma);
        }
        let code = |s: f64| steps.iter().take_while(|&&t| t <= s).count().min(255) as u8;
        let table = (0..=ENCODE_BUCKETS)
            .map(|i| {
                let r = i as f64 / ENCODE_BUCKETS as f64;
                code(r * r)
            })
            .collect();
        GammaEncoder { steps, table }
    }

    #[inline]
    fn encode(&self, s: f64) -> u8 {
        let s = s.clamp(0.0, 1.0);
        let bucket = ((s.sqrt() * ENCODE_BUCKETS as f64) as usize).min(ENCODE_BUCKETS);
        let mut c = self.table[bucket];
        // A bucket holds at most one step for gammas up to about 3; loop
        // for any gamma.
        while s >= self.steps[usize::from(c)] {
            c += 1;
        }
        c
    }
}

/// The linear signal of an 8-bit value (the inverse of the gamma encoding,
/// without noise): for measurements on rendered images.
pub fn decode(value: u8, gamma: f64) -> f64 {
    (f64::from(value) / 255.0).powf(gamma)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_encoder_matches_the_formula() {
        for gamma in [1.0, 1.8, 2.2, 2.4] {
            let e = GammaEncoder::new(gamma);
            for i in 0..=20_000 {
                let s = i as f64 / 20_000.0;
                let formula = (255.0 * s.powf(1.0 / gamma) + 0.5).floor().min(255.0) as u8;
                let got = e.encode(s);
                assert!(
                    got.abs_diff(formula) <= 1
                        && (got == formula || {
                            // Only exactly at a step can rounding differ.
                            let c = u32::from(got.max(formula));
                            ((f64::from(c) - 0.5) / 255.0).powf(gamma) - s < 1e-12
                        }),
                    "gamma {gamma} s {s}: {got} vs {formula}"
                );
            }
            assert_eq!(e.encode(0.0), 0);
            assert_eq!(e.encode(1.0), 255);
            assert_eq!(e.encode(5.0), 255);
        }
    }

    #[test]
    fn blur_keeps_the_mean_and_spreads_a_point() {
        let (w, h) = (9, 7);
        let mut img = vec![0f32; w * h];
        img[3 * w + 4] = 1.0;
        blur(&mut img, w, h, 0.5);
        let sum: f32 = img.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        assert!(img[3 * w + 4] < 0.7 && img[3 * w + 5] > 0.05);
    }

    #[test]
    fn noise_free_exposure_is_gamma_encoded() {
        let sensor = Sensor {
            noise: false,
            ..Sensor::default()
        };
        let out = expose(&[0.0, 0.5, 1.0, 7.0], 4, &sensor, [0; 32], 0);
        assert_eq!(out, vec![0, 186, 255, 255]);
        assert!((decode(186, 2.2) - 0.5).abs() < 0.005);
    }
}

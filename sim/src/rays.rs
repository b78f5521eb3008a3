//! The camera's rays, computed once per camera and supersampling: for every
//! sub-sample of every pixel the ideal normalized point `(X/Z, Y/Z)` that the
//! exact distortion model maps there, plus each pixel's relative
//! illumination. Undistortion is the expensive part of rendering and does
//! not change between frames, so tables are cached process-wide.
//!
//! Sub-sample positions follow a multi-jittered pattern fixed per pixel (a
//! hash of its coordinates, not of the run's seed): `n x n` stratified and
//! `n^2`-rooks in both axes, so the coverage of any edge, axis-aligned or
//! not, is estimated without bias.

use std::sync::{Arc, Mutex};

use nalgebra::Vector2;
use rayon::prelude::*;
use retroloc_core::CameraModel;

/// Per-camera ray table (see the module documentation).
#[derive(Debug)]
pub struct RayTable {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Sub-samples per pixel side.
    pub supersampling: u32,
    /// Ideal normalized points of the sub-samples, pixel-major
    /// (`(v * width + u) * n^2 + k`); NaN where the model cannot be inverted.
    samples: Vec<[f32; 2]>,
    /// Ideal normalized point of each pixel centre; NaN where invalid.
    centres: Vec<[f32; 2]>,
    /// Cosine of each pixel centre's angle off the optical axis.
    cos_field: Vec<f32>,
    /// Solid angle of each pixel relative to a pixel at the principal point.
    solid_angle_ratio: Vec<f32>,
}

/// Largest number of tables kept in the process-wide cache.
const CACHE_CAPACITY: usize = 4;

/// Cache key: the camera's numbers, bit for bit, and the supersampling.
type Key = (Vec<u64>, u32);

fn key(camera: &CameraModel, supersampling: u32) -> Key {
    let mut k = vec![
        u64::from(camera.width),
        u64::from(camera.height),
        camera.fx.to_bits(),
        camera.fy.to_bits(),
        camera.cx.to_bits(),
        camera.cy.to_bits(),
    ];
    k.extend(camera.dist.to_opencv().iter().map(|c| c.to_bits()));
    (k, supersampling)
}

/// The process-wide cache.
type Cache = Mutex<Vec<(Key, Arc<RayTable>)>>;
static CACHE: Cache = Mutex::new(Vec::new());

impl RayTable {
    /// The table of `camera` at `supersampling` x `supersampling` samples a
    /// pixel, from the cache or built now (about a second for 640 x 480 at
    /// 4 x 4 on one core; built in parallel).
    pub fn shared(camera: &CameraModel, supersampling: u32) -> Arc<RayTable> {
        let k = key(camera, supersampling);
        {
            let cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((_, t)) = cache.iter().find(|(key, _)| *key == k) {
                return Arc::clone(t);
            }
        }
        // Built outside the lock: two threads may race to build the same
        // table, which costs time but never correctness.
        let table = Arc::new(RayTable::build(camera, supersampling));
        let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, t)) = cache.iter().find(|(key, _)| *key == k) {
            return Arc::clone(t);
        }
        if cache.len() >= CACHE_CAPACITY {
            cache.remove(0);
        }
        cache.push((k, Arc::clone(&table)));
        table
    }

    /// Builds a table without the cache.
    pub fn build(camera: &CameraModel, supersampling: u32) -> RayTable {
        let n = supersampling.max(1);
        let (w, h) = (camera.width as usize, camera.height as usize);
        let per_pixel = (n * n) as usize;
        let mut samples = vec![[f32::NAN; 2]; w * h * per_pixel];
        let mut centres = vec![[f32::NAN; 2]; w * h];
        let mut cos_field = vec![0f32; w * h];
        let mut solid_angle_ratio = vec![0f32; w * h];
        samples
            .par_chunks_mut(w * per_pixel)
            .zip(centres.par_chunks_mut(w))
            .zip(cos_field.par_chunks_mut(w))
            .zip(solid_angle_ratio.par_chunks_mut(w))
            .enumerate()
            .for_each(|(v, (((row_samples, row_centres), row_cos), row_omega))| {
                let mut offsets = vec![[0f64; 2]; per_pixel];
                for u in 0..w {
                    let d0 = camera.pixel_to_normalized(nalgebra::Point2::new(u as f64, v as f64));
                    let Some(c) = camera.undistort_normalized(d0) else {
                        continue;
                    };
                    row_centres[u] = [c.x as f32, c.y as f32];
                    let r2 = c.norm_squared();
                    let cos = 1.0 / (1.0 + r2).sqrt();
                    row_cos[u] = cos as f32;
                    // Pixel solid angle: area on the z = 1 plane (1 / |det J|
                    // of the distortion, in normalized units) times cos^3.
                    let (_, j) = camera.dist.distort_with_jacobian(c);
                    let det = j.determinant().abs();
                    if det > 0.0 {
                        row_omega[u] = (cos * cos * cos / det) as f32;
                    }
                    multi_jitter(n, u as u32, v as u32, &mut offsets);
                    let jac_inv = j.try_inverse();
                    for (k, [ox, oy]) in offsets.iter().enumerate() {
                        let d = d0 + Vector2::new(ox / camera.fx, oy / camera.fy);
                        let guess = match jac_inv {
                            Some(ji) => c + ji * (d - d0),
                            None => c,
                        };
                        if let Some(p) = undistort_near(camera, d, guess) {
                            row_samples[u * per_pixel + k] = [p.x as f32, p.y as f32];
                        }
                    }
                }
            });
        // The solid angles are relative to the principal point's already:
        // there n = 0 and J = I, so cos^3 / |det J| = 1.
        RayTable {
            width: camera.width,
            height: camera.height,
            supersampling: n,
            samples,
            centres,
            cos_field,
            solid_angle_ratio,
        }
    }

    /// Sub-samples per pixel.
    pub fn samples_per_pixel(&self) -> usize {
        (self.supersampling * self.supersampling) as usize
    }

    /// The sub-sample points of pixel `(u, v)`.
    pub fn pixel_samples(&self, u: usize, v: usize) -> &[[f32; 2]] {
        let n = self.samples_per_pixel();
        let i = (v * self.width as usize + u) * n;
        &self.samples[i..i + n]
    }

    /// The ideal normalized point of pixel `(u, v)`'s centre (NaN if none).
    pub fn centre(&self, u: usize, v: usize) -> [f32; 2] {
        self.centres[v * self.width as usize + u]
    }

    /// Relative illumination of pixel `(u, v)`: `cos(field)^(power - 3)`
    /// times the pixel's solid angle relative to the centre's. With
    /// `power = 4` this is the natural vignetting of a lens with this
    /// distortion (cos^4 for a pinhole).
    pub fn illumination(&self, u: usize, v: usize, power: f64) -> f64 {
        let i = v * self.width as usize + u;
        let cos = f64::from(self.cos_field[i]);
        let omega = f64::from(self.solid_angle_ratio[i]);
        if power == 4.0 {
            cos * omega
        } else {
            cos.powf(power - 3.0) * omega
        }
    }
}

/// Newton's method on the exact distortion model from a nearby guess (one
/// or two steps for sub-pixel offsets); falls back to the core's own
/// undistortion if it does not converge.
fn undistort_near(
    camera: &CameraModel,
    d: Vector2<f64>,
    guess: Vector2<f64>,
) -> Option<Vector2<f64>> {
    let mut p = guess;
    let max_r2 = camera.max_radius() * camera.max_radius();
    for _ in 0..8 {
        let (f, j) = camera.dist.distort_with_jacobian(p);
        let e = f - d;
        if e.norm() < 1e-12 {
            return (p.norm_squared() <= max_r2).then_some(p);
        }
        let Some(step) = j.lu().solve(&e) else {
            break;
        };
        p -= step;
    }
    camera.undistort_normalized(d)
}

/// SplitMix64: a small, good mixing function for hashes and seeds.
pub(crate) fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Fills `out` with the `n x n` multi-jittered sub-sample offsets of pixel
/// `(u, v)`, in pixels from its centre (each within -0.5 .. 0.5).
fn multi_jitter(n: u32, u: u32, v: u32, out: &mut [[f64; 2]]) {
    let n = n as usize;
    let mut state = splitmix64((u64::from(v) << 32) ^ u64::from(u) ^ 0x005E_ED0F_5A4D);
    let mut next = move || {
        state = splitmix64(state);
        state
    };
    let unit = |x: u64| (x >> 11) as f64 / (1u64 << 53) as f64;
    // Canonical arrangement: sample (i, j) in coarse cell (i, j), at fine x
    // stratum i*n + j and fine y stratum j*n + i.
    let mut fine_x = vec![0usize; n * n];
    let mut fine_y = vec![0usize; n * n];
    for j in 0..n {
        for i in 0..n {
            fine_x[j * n + i] = j;
            fine_y[j * n + i] = i;
        }
    }
    // Shuffle the fine x strata within each coarse column, the fine y
    // strata within each coarse row: both stratifications survive.
    for i in 0..n {
        for a in (1..n).rev() {
            let b = (next() % (a as u64 + 1)) as usize;
            fine_x.swap(a * n + i, b * n + i);
        }
    }
    for j in 0..n {
        for a in (1..n).rev() {
            let b = (next() % (a as u64 + 1)) as usize;
            fine_y.swap(j * n + a, j * n + b);
        }
    }
    let nf = n as f64;
    for j in 0..n {
        for i in 0..n {
            let k = j * n + i;
            let x = (i as f64 + (fine_x[k] as f64 + unit(next())) / nf) / nf;
            let y = (j as f64 + (fine_y[k] as f64 + unit(next())) / nf) / nf;
            out[k] = [x - 0.5, y - 0.5];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multi_jitter_is_stratified_both_ways() {
        let n = 4usize;
        let mut out = vec![[0.0; 2]; n * n];
        for (u, v) in [(0, 0), (17, 3), (639, 479)] {
            multi_jitter(4, u, v, &mut out);
            let mut coarse = vec![false; n * n];
            let mut rooks_x = vec![false; n * n];
            let mut rooks_y = vec![false; n * n];
            for [x, y] in &out {
                let (x, y) = (x + 0.5, y + 0.5);
                assert!((0.0..1.0).contains(&x) && (0.0..1.0).contains(&y));
                coarse[(y * n as f64) as usize * n + (x * n as f64) as usize] = true;
                rooks_x[(x * (n * n) as f64) as usize] = true;
                rooks_y[(y * (n * n) as f64) as usize] = true;
            }
            assert!(coarse.iter().all(|&b| b));
            assert!(rooks_x.iter().all(|&b| b));
            assert!(rooks_y.iter().all(|&b| b));
        }
    }
}

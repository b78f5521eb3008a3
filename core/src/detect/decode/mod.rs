//! Reading a refined quad: the homography from the marker square to ideal
//! coordinates, cell sampling against the marker's own frame brightness,
//! the checks of the gaps between cells, the ID and its margin, and the
//! measured centres of the set cells.
//!
//! This file holds the types and the hard (cell by cell) read; the set
//! cells' centroids are `centroid.rs`'s, the soft read against the map's
//! IDs `soft.rs`'s, and the robust statistics both use `stats.rs`'s.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};

mod centroid;
mod soft;
mod stats;
#[cfg(test)]
mod tests;

pub use soft::{IdBook, SoftParams, SoftRead};

use super::lens::Lens;
use super::linear::LinearDiff;
use crate::marker::{CellGrid, MAX_GRID, MarkerType};
use stats::{finite_into, median, median_deviation};

/// A plane homography from marker fractions `(s, t)` (s right, t down, the
/// quad's corner 0 at (0, 0), corner 1 at (1, 0), corner 2 at (1, 1)) to
/// ideal image coordinates.
#[derive(Debug, Clone, Copy)]
pub struct SquareHomography(Matrix3<f64>);

impl SquareHomography {
    /// The homography taking the unit square's corners to `corners`
    /// (`(0, 0)`, `(1, 0)`, `(1, 1)`, `(0, 1)` to corners 0 to 3: the
    /// crate's closed-form square-to-quad map); `None` where no homography
    /// maps the square onto them (corners 1, 2 and 3 in a line, or a
    /// singular or non-finite result).
    pub fn from_corners(corners: &[Vector2<f64>; 4]) -> Option<Self> {
        let m = crate::homography::square_to_quad(corners)?;
        let det = m.determinant();
        (det != 0.0 && det.is_finite()).then_some(SquareHomography(m))
    }

    /// Ideal coordinates of marker fractions `(s, t)`.
    pub fn map(&self, s: f64, t: f64) -> Vector2<f64> {
        let v = self.0 * Vector3::new(s, t, 1.0);
        // One division (as `map_lanes` takes it).
        let w = 1.0 / v.z;
        Vector2::new(v.x * w, v.y * w)
    }

    /// [`Self::map`] of the marker fractions of every lane `i` of `xm`,
    /// `ym` (marker metres, all slices of one length; the fractions as
    /// [`GridSampler::frac_of`] takes them for edge `e`) into `x[i]`,
    /// `y[i]`: the same products and sums in the same order as the
    /// matrix-vector product (column by column), so the results are
    /// bit-identical, in a loop that vectorizes. The fractions are taken
    /// lane by lane in the loop, not kept in arrays of their own (which
    /// were zeroed for every batch).
    #[inline(always)]
    fn map_lanes(&self, e: f64, xm: &[f64], ym: &[f64], x: &mut [f64], y: &mut [f64]) {
        let m = &self.0;
        let n = xm.len();
        let (ym, x, y) = (&ym[..n], &mut x[..n], &mut y[..n]);
        for i in 0..n {
            let (s, t) = marker_fractions(e, xm[i], ym[i]);
            let vx = m[(0, 0)] * s + m[(0, 1)] * t + m[(0, 2)] * 1.0;
            let vy = m[(1, 0)] * s + m[(1, 1)] * t + m[(1, 2)] * 1.0;
            let vz = m[(2, 0)] * s + m[(2, 1)] * t + m[(2, 2)] * 1.0;
            let w = 1.0 / vz;
            (x[i], y[i]) = (vx * w, vy * w);
        }
    }

    /// The inverse mapping (ideal coordinates to marker fractions), as a
    /// homography to be applied with [`SquareHomography::map_frac`].
    pub fn inverse(&self) -> Option<Self> {
        self.0.try_inverse().map(SquareHomography)
    }

    /// This homography applied to the point `q`, as a pair.
    #[inline]
    pub fn map_frac(&self, q: Vector2<f64>) -> (f64, f64) {
        let m = &self.0;
        let z = m[(2, 0)] * q.x + m[(2, 1)] * q.y + m[(2, 2)];
        (
            (m[(0, 0)] * q.x + m[(0, 1)] * q.y + m[(0, 2)]) / z,
            (m[(1, 0)] * q.x + m[(1, 1)] * q.y + m[(1, 2)]) / z,
        )
    }
}

/// Parameters of the decode stage.
#[derive(Debug, Clone, Copy)]
pub struct DecodeParams {
    /// Least (frame - background) contrast, linear gray levels.
    pub min_contrast: f32,
    /// Least decision margin (0..1) for the grid to be accepted.
    pub min_margin: f64,
    /// Standard deviation of the optics' blur plus the pixel aperture,
    /// pixels: small cells and thin frames lose peak brightness to it, and
    /// the expected level of a set cell is scaled accordingly.
    pub psf_sigma_px: f64,
    /// Judge each cell against the frame's level beside it (a plane fitted
    /// to the frame), not the frame's median.
    pub frame_plane: bool,
}

/// The error function (Abramowitz and Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// Peak of a bar `width_px` wide after a Gaussian blur, relative to an
/// unblurred bar.
fn bar_peak(width_px: f64, sigma_px: f64) -> f64 {
    erf(width_px / (2.0 * std::f64::consts::SQRT_2 * sigma_px))
}

/// Why a quad did not decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeFailure {
    /// A sample fell outside the image or on saturated pixels.
    OutOfImage,
    /// The frame is hardly brighter than the gaps.
    LowContrast,
    /// A gap between cells, or the band outside the frame, is bright.
    GapNotDark,
    /// The corner cells break the rule.
    CornerRule,
    /// A cell is too close to the threshold to be sure.
    LowMargin,
    /// The soft read against the map's IDs found no ID (and turn) clearly
    /// better than every other.
    Ambiguous,
}

/// The frame's brightness as a plane over the marker, `a + b x + c y` in
/// half-edge units: a least-squares fit, then again without the samples
/// far from it (a cell's glow, a speck of noise). A fit that tilts by more
/// than the level itself is not trusted: the level is then flat.
#[derive(Debug, Clone, Copy)]
struct FramePlane {
    a: f32,
    b: f32,
    c: f32,
}

impl FramePlane {
    fn at(&self, x: f64, y: f64) -> f32 {
        self.a + self.b * x as f32 + self.c * y as f32
    }

    /// The least-squares plane through the samples `keep` accepts (by
    /// index), or `None` where their normal equations are singular.
    fn solve(
        v: &[f32; 24],
        at: &[(f64, f64); 24],
        keep: impl Fn(usize) -> bool,
    ) -> Option<FramePlane> {
        // Normal equations of a plane, 3 x 3: the sums of q q^T and q v for
        // q = (1, x, y), element by element (the products by 1 are the
        // factors themselves, x y is y x, and the matrix is symmetric).
        let (mut n, mut sx, mut sy, mut sxx, mut sxy, mut syy) =
            (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
        let (mut sv, mut sxv, mut syv) = (0f64, 0f64, 0f64);
        for i in (0..24).filter(|&i| keep(i)) {
            let ((x, y), v) = (at[i], f64::from(v[i]));
            n += 1.0;
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
            sv += v;
            sxv += x * v;
            syv += y * v;
        }
        let m = nalgebra::Matrix3::new(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
        let r = nalgebra::Vector3::new(sv, sxv, syv);
        let x = m.lu().solve(&r)?;
        Some(FramePlane {
            a: x[0] as f32,
            b: x[1] as f32,
            c: x[2] as f32,
        })
    }

    fn fit(v: &[f32; 24], at: &[(f64, f64); 24], level: f32) -> FramePlane {
        let flat = FramePlane {
            a: level,
            b: 0.0,
            c: 0.0,
        };
        let Some(first) = Self::solve(v, at, |i| v[i].is_finite()) else {
            return flat;
        };
        let mut dev = [0f32; 24];
        for i in 0..24 {
            dev[i] = (v[i] - first.at(at[i].0, at[i].1)).abs();
        }
        let mut sorted = [0f32; 24];
        let finite = finite_into(&dev, &mut sorted);
        if finite.is_empty() {
            return flat;
        }
        let limit = (median(finite) * 1.4826 * 2.5).max(1e-3);
        let keep = |i: usize| v[i].is_finite() && dev[i] <= limit;
        // With no sample dropped the second solve would sum the same
        // samples in the same order: it would be the first, bit for bit.
        let dropped = (0..24).any(|i| v[i].is_finite() && !keep(i));
        let mut second = if dropped {
            Self::solve(v, at, keep).unwrap_or(first)
        } else {
            first
        };
        // Only a tilt the noise cannot explain is kept: each slope shrinks
        // by twice its standard error (soft threshold).
        let (mut ss, mut sxx, mut syy, mut count) = (0f64, 0f64, 0f64, 0usize);
        for i in (0..24).filter(|&i| keep(i)) {
            ss += f64::from(v[i] - second.at(at[i].0, at[i].1)).powi(2);
            sxx += at[i].0 * at[i].0;
            syy += at[i].1 * at[i].1;
            count += 1;
        }
        let sigma = (ss / (count as f64 - 3.0).max(1.0)).sqrt();
        let shrink = |slope: f32, s2: f64| {
            let se = (2.0 * sigma / s2.max(1e-9).sqrt()) as f32;
            slope.signum() * (slope.abs() - se).max(0.0)
        };
        second.b = shrink(second.b, sxx);
        second.c = shrink(second.c, syy);
        // The level stays the median's, robust to a few bright samples.
        second.a = level;
        let tilt = second.b.abs() + second.c.abs();
        if !(second.a > 0.0 && tilt < second.a) {
            return flat;
        }
        second
    }
}

/// A decoded grid with its evidence.
#[derive(Debug, Clone)]
pub struct GridRead {
    /// The grid as sampled (corner 0 of the quad top-left).
    pub sampled: CellGrid,
    /// Frame brightness, linear.
    pub frame_level: f32,
    /// Gap brightness, linear.
    pub gap_level: f32,
    /// Noise estimate from the gaps, linear.
    pub noise: f32,
    /// Decision margin 0..1.
    pub margin: f64,
    /// The frame's brightness plane over the marker, `[a, b, c]` of `a + b
    /// x + c y` in half-edge units (flat, `[frame_level, 0, 0]`, where
    /// none was fitted): the light's gradient across the marker, which
    /// pulls each cell's centroid toward the brighter side.
    pub frame_plane: [f32; 3],
}

/// Most cells of a grid.
const CELLS: usize = (MAX_GRID * MAX_GRID) as usize;

/// Pixel positions a hard read ([`GridSampler::read`]) mapped, kept for
/// the cell centroids of [`GridSampler::cell_centroid`] so that they are
/// not mapped again. Outside the read's result, which stays small to move.
#[derive(Debug, Clone)]
pub struct ReadPoints {
    /// Each cell's centre, index `r * N + c`.
    pub centres_px: [Point2<f64>; CELLS],
    /// The gap midpoint right of each cell, index `r * N + c` (for
    /// `c + 1 < N`).
    pub right_gaps_px: [Point2<f64>; CELLS],
}

impl Default for ReadPoints {
    fn default() -> Self {
        ReadPoints {
            centres_px: [Point2::origin(); CELLS],
            right_gaps_px: [Point2::origin(); CELLS],
        }
    }
}

/// The arrays a [`GridSampler::read`] fills, kept between reads so that
/// they are not zeroed for every quad and shape (about 12 KB a read). Every
/// slot a read uses it writes first.
#[derive(Debug, Clone)]
pub struct ReadScratch {
    gap_at: Samples<MAX_GAPS>,
    gap_x: [f64; MAX_GAPS],
    gap_y: [f64; MAX_GAPS],
    gap_px: [f64; MAX_GAPS],
    gap_py: [f64; MAX_GAPS],
    gap_v: [Option<f32>; MAX_GAPS],
    right_of: [usize; MAX_GAPS],
    sorted: [f32; MAX_GAPS],
    cell_xm: [f64; CELLS],
    cell_ym: [f64; CELLS],
    cell_px: [f64; CELLS],
    cell_py: [f64; CELLS],
    cell_v: [Option<f32>; CELLS],
}

impl Default for ReadScratch {
    fn default() -> Self {
        ReadScratch {
            gap_at: Samples::new(),
            gap_x: [0.0; MAX_GAPS],
            gap_y: [0.0; MAX_GAPS],
            gap_px: [0.0; MAX_GAPS],
            gap_py: [0.0; MAX_GAPS],
            gap_v: [None; MAX_GAPS],
            right_of: [usize::MAX; MAX_GAPS],
            sorted: [0.0; MAX_GAPS],
            cell_xm: [0.0; CELLS],
            cell_ym: [0.0; CELLS],
            cell_px: [0.0; CELLS],
            cell_py: [0.0; CELLS],
            cell_v: [None; CELLS],
        }
    }
}

/// The frame's midline samples of [`GridSampler::frame_midline`].
struct FrameSamples {
    levels: [f32; 24],
    at: [(f64, f64); 24],
    level: f32,
}

/// Sixteen points (marker metres) on the square at distance `out` from the
/// centre of a marker of edge `e`, four a side: the band outside the frame.
fn band_points(e: f64, out: f64) -> impl Iterator<Item = (f64, f64)> {
    (0..4).flat_map(move |k| {
        let u = -e / 2.0 + e * (f64::from(k) + 0.5) / 4.0;
        [(u, out), (out, -u), (-u, -out), (-out, u)]
    })
}

/// Most gap samples of a grid: midpoints between horizontally, vertically
/// and diagonally adjacent cells, `2 N (N - 1) + (N - 1)^2 < 3 N^2`.
const MAX_GAPS: usize = 3 * (MAX_GRID * MAX_GRID) as usize;

/// Points [`GridSampler::pixels_of`] maps at a time.
const LANES: usize = 64;

/// Samples of the band outside the frame ([`band_points`]).
const BAND: usize = 16;

/// Levels at marker points (metres), up to `CAP` of them, on the stack: a
/// read's gap and band samples without an allocation each.
#[derive(Debug, Clone)]
struct Samples<const CAP: usize> {
    levels: [f32; CAP],
    at: [(f64, f64); CAP],
    len: usize,
}

impl<const CAP: usize> Samples<CAP> {
    fn new() -> Self {
        Samples {
            levels: [0.0; CAP],
            at: [(0.0, 0.0); CAP],
            len: 0,
        }
    }

    /// Empties it; the slots are overwritten by the next pushes.
    fn clear(&mut self) {
        self.len = 0;
    }

    fn push(&mut self, v: f32, x: f64, y: f64) {
        self.levels[self.len] = v;
        self.at[self.len] = (x, y);
        self.len += 1;
    }

    fn levels(&self) -> &[f32] {
        &self.levels[..self.len]
    }

    /// `(level, x, y)` per sample, in order.
    fn iter(&self) -> impl Iterator<Item = (f32, f64, f64)> + '_ {
        self.levels()
            .iter()
            .zip(&self.at)
            .map(|(&v, &(x, y))| (v, x, y))
    }
}

/// Sampling positions and levels of one quad against one marker shape.
pub struct GridSampler<'a> {
    /// Homography of the quad.
    pub h: SquareHomography,
    /// The shape being tried.
    pub shape: &'a MarkerType,
    /// Image access.
    pub img: &'a LinearDiff<'a>,
    /// Pixel mapping.
    pub lens: &'a Lens,
    /// Correct each set cell's centroid for the light's gradient across
    /// the marker ([`super::super::DecodeConfig::cell_light_gradient`]).
    pub light_gradient: bool,
}

/// The unit-square fractions `(s, t)` of a point `(x_m, y_m)` of a marker
/// of edge `e` metres (its centre at the origin, y up; s right, t down).
#[inline(always)]
fn marker_fractions(e: f64, x_m: f64, y_m: f64) -> (f64, f64) {
    ((x_m + e / 2.0) / e, (e / 2.0 - y_m) / e)
}

impl GridSampler<'_> {
    fn frac_of(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        marker_fractions(self.shape.edge_m, x_m, y_m)
    }

    /// Pixel position of a marker-frame point (metres in M).
    pub fn pixel_of(&self, x_m: f64, y_m: f64) -> Point2<f64> {
        let (s, t) = self.frac_of(x_m, y_m);
        self.lens.to_pixel(self.h.map(s, t))
    }

    /// [`Self::pixel_of`] of every marker-frame point `(xm[i], ym[i])`
    /// into `(px[i], py[i])`, bit-identical, [`LANES`] at a time in loops
    /// that vectorize, compiled for AVX2 where the CPU has it (four lanes a
    /// step, not two; the same operations in the same order).
    fn pixels_of(&self, xm: &[f64], ym: &[f64], px: &mut [f64], py: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = super::simd::Avx2::detect() {
            // SAFETY: the CPU has AVX2: `avx2` exists.
            #[allow(unsafe_code)]
            return unsafe { self.pixels_of_avx2(avx2, xm, ym, px, py) };
        }
        self.pixels_of_body(xm, ym, px, py);
    }

    /// [`Self::pixels_of_body`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn pixels_of_avx2(
        &self,
        _avx2: super::simd::Avx2,
        xm: &[f64],
        ym: &[f64],
        px: &mut [f64],
        py: &mut [f64],
    ) {
        self.pixels_of_body(xm, ym, px, py);
    }

    /// [`Self::pixels_of`]'s work, inlined into it.
    #[inline(always)]
    fn pixels_of_body(&self, xm: &[f64], ym: &[f64], px: &mut [f64], py: &mut [f64]) {
        let e = self.shape.edge_m;
        for (k, xm) in xm.chunks(LANES).enumerate() {
            let (n, at) = (xm.len(), k * LANES);
            let ym = &ym[at..at + n];
            let (mut ix, mut iy) = ([0f64; LANES], [0f64; LANES]);
            self.h.map_lanes(e, xm, ym, &mut ix[..n], &mut iy[..n]);
            self.lens
                .to_pixel_lanes(&ix[..n], &iy[..n], &mut px[at..], &mut py[at..]);
        }
    }

    /// The frame's midline, 6 points a side away from the corners: each
    /// sample (NaN where saturated or outside the image), its position in
    /// units of the half edge, and the median level. A lamp over a corner
    /// may hide a few samples; three quarters must be readable.
    fn frame_midline(&self) -> Result<FrameSamples, DecodeFailure> {
        let s = self.shape;
        let half = s.edge_m / 2.0;
        let mid = half - s.frame_m / 2.0;
        let mut levels = [0f32; 24];
        let mut at = [(0.0f64, 0.0f64); 24];
        let (mut xm, mut ym) = ([0f64; 24], [0f64; 24]);
        for k in 0..6usize {
            let u = -mid + 2.0 * mid * (k as f64 + 0.5) / 6.0;
            for (j, (x, y)) in [(u, mid), (mid, -u), (-u, -mid), (-mid, u)]
                .into_iter()
                .enumerate()
            {
                (xm[4 * k + j], ym[4 * k + j]) = (x, y);
            }
        }
        let (mut px, mut py) = ([0f64; 24], [0f64; 24]);
        self.pixels_of(&xm, &ym, &mut px, &mut py);
        let mut sampled = [None; 24];
        self.img.sample_lanes(&px, &py, &mut sampled);
        for i in 0..24 {
            levels[i] = sampled[i].unwrap_or(f32::NAN);
            at[i] = (xm[i] / half, ym[i] / half);
        }
        let mut sorted = [0f32; 24];
        let finite = finite_into(&levels, &mut sorted);
        if finite.len() < 18 {
            return Err(DecodeFailure::OutOfImage);
        }
        let level = median(finite);
        Ok(FrameSamples { levels, at, level })
    }

    /// Reads the grid: frame level from the frame's midline, gap level from
    /// between the cells, each cell against their midpoint.
    /// The pixel positions of the cell centres and of the gaps right of
    /// them go to `points` (valid after a successful read); `scratch` holds
    /// the working arrays.
    pub fn read(
        &self,
        params: &DecodeParams,
        points: &mut ReadPoints,
        scratch: &mut ReadScratch,
    ) -> Result<GridRead, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        let e = s.edge_m;
        let half = e / 2.0;
        let (frame_level, plane) = self.frame_plane(params)?;
        // Larger grids are refused when a shape is validated.
        if n > MAX_GRID {
            return Err(DecodeFailure::CornerRule);
        }
        self.sample_gaps(scratch, &mut points.right_gaps_px)?;
        let gaps = scratch.gap_at.levels();
        let sorted = &mut scratch.sorted[..gaps.len()];
        sorted.copy_from_slice(gaps);
        let gap_level = median(sorted);
        let noise = (median_deviation(gaps, gap_level, &mut scratch.sorted) * 1.4826).max(0.5);
        let contrast = frame_level - gap_level;
        if contrast < params.min_contrast {
            return Err(DecodeFailure::LowContrast);
        }
        // The band just outside the frame must be dark too.
        let outside = self.sample_band(half + s.frame_m * 0.9);
        self.sample_cells(scratch);
        let ratio = self.cell_level_ratio(scratch, params.psf_sigma_px);
        // Threshold and half-contrast at a marker point, from the plane.
        let local = |x: f64, y: f64| {
            let c = (plane.at(x / half, y / half) - gap_level).max(0.5 * contrast) * ratio;
            (gap_level + 0.5 * c, 0.5 * f64::from(c))
        };
        // Inside, between the cells, a marker is as dark as the ceiling
        // around it. An interior lit above its surroundings is something in
        // front of it (a glowing hand, a brim) that hides its cells: they
        // would read blank, a wrong ID.
        if outside.len >= 8 {
            let mut around = outside.levels;
            let around = median(&mut around[..outside.len]);
            if gap_level - around > 0.1 * contrast * ratio {
                return Err(DecodeFailure::GapNotDark);
            }
        }
        let mut margin: f64 = 1.0;
        for (g, x, y) in scratch.gap_at.iter().chain(outside.iter()) {
            let (threshold, half_contrast) = local(x, y);
            if g >= threshold {
                return Err(DecodeFailure::GapNotDark);
            }
            margin = margin.min(f64::from(threshold - g) / half_contrast);
        }
        let (sampled, margin) = self.read_cells(scratch, &mut points.centres_px, &local, margin)?;
        let margin = margin.clamp(0.0, 1.0);
        if margin < params.min_margin {
            return Err(DecodeFailure::LowMargin);
        }
        Ok(GridRead {
            sampled,
            frame_level,
            gap_level,
            noise,
            margin,
            frame_plane: [plane.a, plane.b, plane.c],
        })
    }

    /// The frame's level (the median of its midline) and, with
    /// [`DecodeParams::frame_plane`], its plane over the marker: LED
    /// fall-off and vignetting tilt the brightness across a marker far off
    /// axis, so every cell is judged against the frame beside it.
    fn frame_plane(&self, params: &DecodeParams) -> Result<(f32, FramePlane), DecodeFailure> {
        let FrameSamples {
            levels: frame,
            at: frame_at,
            level: frame_level,
        } = self.frame_midline()?;
        let plane = if params.frame_plane {
            FramePlane::fit(&frame, &frame_at, frame_level)
        } else {
            FramePlane {
                a: frame_level,
                b: 0.0,
                c: 0.0,
            }
        };
        Ok((frame_level, plane))
    }

    /// The gaps: midpoints between horizontally, vertically and diagonally
    /// adjacent cell centres, in reading order (and, for a gap right of a
    /// cell, that cell's index), mapped to pixels all at once, then
    /// sampled into `scratch.gap_at`; the pixel position of the gap right
    /// of each cell into `right_gaps_px`. Fails unless three quarters of
    /// them read.
    fn sample_gaps(
        &self,
        scratch: &mut ReadScratch,
        right_gaps_px: &mut [Point2<f64>; CELLS],
    ) -> Result<(), DecodeFailure> {
        let ReadScratch {
            gap_at,
            gap_x: gx,
            gap_y: gy,
            gap_px,
            gap_py,
            gap_v,
            right_of,
            ..
        } = scratch;
        let s = self.shape;
        let n = s.grid;
        let p = s.pitch_m();
        gap_at.clear();
        let mut expected = 0usize;
        for r in 0..n {
            for c in 0..n {
                let [x, y] = s.cell_centre_m(r, c);
                let mut push = |x: f64, y: f64, right: usize| {
                    (gx[expected], gy[expected]) = (x, y);
                    right_of[expected] = right;
                    expected += 1;
                };
                if c + 1 < n {
                    push(x + p / 2.0, y, (r * n + c) as usize);
                }
                if r + 1 < n {
                    push(x, y - p / 2.0, usize::MAX);
                }
                if r + 1 < n && c + 1 < n {
                    push(x + p / 2.0, y - p / 2.0, usize::MAX);
                }
            }
        }
        let (px, py) = (gap_px, gap_py);
        self.pixels_of(&gx[..expected], &gy[..expected], px, py);
        let sampled = &mut gap_v[..expected];
        self.img.sample_lanes(px, py, sampled);
        for i in 0..expected {
            let q = Point2::new(px[i], py[i]);
            if let Some(v) = sampled[i] {
                gap_at.push(v, gx[i], gy[i]);
            }
            if right_of[i] != usize::MAX {
                right_gaps_px[right_of[i]] = q;
            }
        }
        if gap_at.len == 0 || 4 * gap_at.len < 3 * expected {
            return Err(DecodeFailure::OutOfImage);
        }
        Ok(())
    }

    /// The band of [`band_points`] at `out_m` from the centre, sampled
    /// (the points outside the image or saturated left out).
    fn sample_band(&self, out_m: f64) -> Samples<BAND> {
        let e = self.shape.edge_m;
        let mut outside = Samples::<BAND>::new();
        let (mut bx, mut by) = ([0f64; BAND], [0f64; BAND]);
        for (i, (x, y)) in band_points(e, out_m).enumerate() {
            (bx[i], by[i]) = (x, y);
        }
        let (mut px, mut py) = ([0f64; BAND], [0f64; BAND]);
        self.pixels_of(&bx, &by, &mut px, &mut py);
        let mut sampled = [None; BAND];
        self.img.sample_lanes(&px, &py, &mut sampled);
        for i in 0..BAND {
            if let Some(v) = sampled[i] {
                outside.push(v, bx[i], by[i]);
            }
        }
        outside
    }

    /// The cell centres into `scratch`: marker metres, pixels, all mapped
    /// at once, and sampled (read by [`Self::read_cells`]: a sample has no
    /// side effect, the first cell outside the image still ends the read).
    fn sample_cells(&self, scratch: &mut ReadScratch) {
        let s = self.shape;
        let n = s.grid;
        let cells = (n * n) as usize;
        let ReadScratch {
            cell_xm: cx_m,
            cell_ym: cy_m,
            cell_px: cell_x,
            cell_py: cell_y,
            cell_v,
            ..
        } = scratch;
        for r in 0..n {
            for c in 0..n {
                let i = (r * n + c) as usize;
                [cx_m[i], cy_m[i]] = s.cell_centre_m(r, c);
            }
        }
        self.pixels_of(&cx_m[..cells], &cy_m[..cells], cell_x, cell_y);
        self.img.sample_lanes(cell_x, cell_y, &mut cell_v[..cells]);
    }

    /// A set cell's expected level over the frame's: how much more (or
    /// less) of its peak the blur takes from a square of the cell's
    /// apparent size than from a bar of the frame's apparent width, both
    /// measured at the middle cell (mapped by [`Self::sample_cells`]).
    fn cell_level_ratio(&self, scratch: &ReadScratch, psf_sigma_px: f64) -> f32 {
        let s = self.shape;
        let n = s.grid;
        let half = s.edge_m / 2.0;
        let middle = (n / 2 * n + n / 2) as usize;
        let (cx, cy) = (scratch.cell_xm[middle], scratch.cell_ym[middle]);
        let centre = Point2::new(scratch.cell_px[middle], scratch.cell_py[middle]);
        let size_px = |dx: f64, dy: f64| (self.pixel_of(cx + dx, cy + dy) - centre).norm();
        let cell_px = size_px(s.cell_m, 0.0).min(size_px(0.0, s.cell_m));
        let frame_px = (self.pixel_of(half, 0.0) - self.pixel_of(half - s.frame_m, 0.0))
            .norm()
            .min((self.pixel_of(0.0, half) - self.pixel_of(0.0, half - s.frame_m)).norm());
        let sigma = psf_sigma_px;
        let ratio = (bar_peak(cell_px, sigma).powi(2) / bar_peak(frame_px, sigma)).clamp(0.2, 1.5);
        ratio as f32
    }

    /// Each cell against the threshold `local` gives at its centre: the
    /// grid as sampled and the least margin, from `margin` (the gaps'); the
    /// cells' pixel positions into `centres_px`. The grid's size is checked
    /// before any cell is read, as ever; the cells' bits are gathered
    /// without a branch each and set at once.
    fn read_cells(
        &self,
        scratch: &ReadScratch,
        centres_px: &mut [Point2<f64>; CELLS],
        local: &impl Fn(f64, f64) -> (f32, f64),
        mut margin: f64,
    ) -> Result<(CellGrid, f64), DecodeFailure> {
        let n = self.shape.grid;
        CellGrid::blank(n).map_err(|_| DecodeFailure::CornerRule)?;
        let mut bits = 0u64;
        for r in 0..n {
            for c in 0..n {
                let i = (r * n + c) as usize;
                let (x, y) = (scratch.cell_xm[i], scratch.cell_ym[i]);
                let q = Point2::new(scratch.cell_px[i], scratch.cell_py[i]);
                centres_px[i] = q;
                let v = scratch.cell_v[i].ok_or(DecodeFailure::OutOfImage)?;
                let (threshold, half_contrast) = local(x, y);
                bits |= u64::from(v > threshold) << (r * n + c);
                margin = margin.min(f64::from((v - threshold).abs()) / half_contrast);
            }
        }
        let sampled = CellGrid::from_bits(n, bits).map_err(|_| DecodeFailure::CornerRule)?;
        Ok((sampled, margin))
    }
}

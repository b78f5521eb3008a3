//! Reading a refined quad: the homography from the marker square to ideal
//! coordinates, cell sampling against the marker's own frame brightness,
//! the checks of the gaps between cells, the ID and its margin, and the
//! measured centres of the set cells.

use nalgebra::{Matrix3, Point2, Vector2, Vector3};

use super::lens::Lens;
use super::linear::{LinearDiff, round_i64};
use crate::marker::{CellGrid, MAX_GRID, MarkerType};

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

/// The upper median (the element at `len / 2` in sorted order), by
/// selection; may reorder `v`.
fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    if v.len() <= RANK_SELECT_MAX {
        if let Some(m) = rank_select(v, mid) {
            return m;
        }
    }
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Most values [`rank_select`] takes (a read's gaps up to a 5 x 5 grid, its
/// frame and band samples).
const RANK_SELECT_MAX: usize = 64;

/// An integer that orders as `x` does under `f32::total_cmp` (the same
/// key that comparison computes), so equal keys are equal bits.
#[inline]
fn total_order_key(x: f32) -> i32 {
    let bits = x.to_bits() as i32;
    bits ^ (((bits >> 31) as u32) >> 1) as i32
}

/// The element of `v` (at most [`RANK_SELECT_MAX`] long) at index `k` of
/// its `total_cmp` order: the value with at most `k` values below it and
/// more than `k` at or below it, which is unique. Counting a value's rank
/// is a handful of vector compares over so few values. The values are
/// tried in order, but only those strictly between the nearest tried ones
/// found below and above the answer (the others cannot be it): for the
/// median of 33 distinct values in random order, 5.9 counts on average
/// instead of 17.1, and the answer the same whichever are tried. `None`
/// only if `v` is too long or `k` out of range.
fn rank_select(v: &[f32], k: usize) -> Option<f32> {
    let mut keys = [0i32; RANK_SELECT_MAX];
    let keys = keys.get_mut(..v.len())?;
    for (key, &x) in keys.iter_mut().zip(v) {
        *key = total_order_key(x);
    }
    let keys = &*keys;
    // The answer's key lies strictly between `lo` and `hi`.
    let (mut lo, mut hi) = (i64::MIN, i64::MAX);
    for (at, &candidate) in keys.iter().enumerate() {
        let c = i64::from(candidate);
        if c <= lo || c >= hi {
            continue;
        }
        let (mut below, mut at_or_below) = (0u32, 0u32);
        for &other in keys {
            below += u32::from(other < candidate);
            at_or_below += u32::from(other <= candidate);
        }
        if k < below as usize {
            hi = c;
        } else if k >= at_or_below as usize {
            lo = c;
        } else {
            return Some(v[at]);
        }
    }
    None
}

/// The finite values of `v`, in order, copied to the front of `out`.
fn finite_into<'o>(v: &[f32], out: &'o mut [f32]) -> &'o mut [f32] {
    let mut len = 0;
    for &x in v.iter().filter(|x| x.is_finite()) {
        out[len] = x;
        len += 1;
    }
    &mut out[..len]
}

/// The median absolute deviation of `v` from `level` (unscaled), through
/// the scratch `dev` (at least as long as `v`).
fn median_deviation(v: &[f32], level: f32, dev: &mut [f32]) -> f32 {
    let dev = &mut dev[..v.len()];
    for (d, &x) in dev.iter_mut().zip(v) {
        *d = (x - level).abs();
    }
    median(dev)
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

    /// The brightness-weighted centre of a cell's image around its
    /// predicted position, with the one-sigma uncertainty per axis that its
    /// pixels' noise gives (the caller adds the centroid's model error);
    /// `None` if the blob is not where it should be. `points`: the positions the hard read
    /// mapped (`None` after a soft read: they are mapped here).
    pub fn cell_centroid(
        &self,
        r: u32,
        c: u32,
        read: &GridRead,
        points: Option<&ReadPoints>,
    ) -> Option<(Point2<f64>, f64)> {
        let [x, y] = self.shape.cell_centre_m(r, c);
        let n = self.shape.grid;
        let i = (r * n + c) as usize;
        let centre = match points {
            Some(pts) => pts.centres_px[i],
            None => self.pixel_of(x, y),
        };
        // The window holds the cell's blurred image (half its size plus two
        // pixels of blur) and stays clear of its neighbours (within 0.8 of
        // half the pitch).
        let (p, half_cell) = (self.shape.pitch_m(), self.shape.cell_m / 2.0);
        let span = |dx: f64, dy: f64| (self.pixel_of(x + dx, y + dy) - centre).norm();
        // The gap to the right is the read's own sample point (`y + 0.0`
        // is `y`, up to the sign of a zero, which the fraction loses).
        let right = match points {
            Some(pts) if c + 1 < n => (pts.right_gaps_px[i] - centre).norm(),
            _ => span(p / 2.0, 0.0),
        };
        let reach = right.min(span(0.0, p / 2.0));
        let cell = span(half_cell, 0.0).max(span(0.0, half_cell));
        let hw = (cell + 2.0)
            .min(reach * 0.8)
            .floor()
            .clamp(1.0, MAX_HW as f64) as i64;
        let floor = read.gap_level + 0.25 * (read.frame_level - read.gap_level);
        let (cx, cy) = (round_i64(centre.x), round_i64(centre.y));
        let WindowSums {
            sw,
            sx,
            sy,
            packed,
            s1y,
            s2y,
        } = self.window_sums(cx, cy, hw, floor)?;
        let n = packed >> COUNT_SHIFT;
        let s1x = (packed & FIELD) - DX_OFFSET * n;
        let s2 = ((packed >> DX2_SHIFT) & FIELD) + s2y;
        if sw <= 0.0 {
            return None;
        }
        let (mx, my) = (sx / sw, sy / sw);
        let m = Point2::new(cx as f64 + mx, cy as f64 + my);
        if (m - centre).norm() > 0.75 {
            return None;
        }
        // Centroid noise: each pixel's noise moves it by (position - mean)/sum.
        let (n, s1x, s1y, s2) = (n as f64, s1x as f64, s1y as f64, s2 as f64);
        let spread2 = (s2 - 2.0 * (mx * s1x + my * s1y) + n * (mx * mx + my * my)).max(0.0);
        let noise = f64::from(read.noise) * (spread2 / 2.0).sqrt() / sw;
        Some((m, noise))
    }

    /// The sums of [`Self::cell_centroid`] over the window of half-width
    /// `hw` around pixel `(cx, cy)`, over the pixels above `floor`; `None`
    /// unless the whole window lies inside the image, unsaturated.
    #[inline(always)]
    fn window_sums(&self, cx: i64, cy: i64, hw: i64, floor: f32) -> Option<WindowSums> {
        // Sums over the pixels above the floor, positions relative to the
        // window's centre: weights and weighted positions (f64), and the
        // count and the sums of positions and squared positions of the
        // pixels themselves (for the spread about the mean, without keeping
        // them). Those are integers: summed as such, they are the very
        // values the f64 sums held (every partial sum below 2^53 is exact).
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        // The pixel sums of `dx` and `dx^2` go into one packed integer
        // (see `COLUMN_PACKED`), the count per row with them.
        let (mut packed, mut s1y, mut s2y) = (0i64, 0i64, 0i64);
        let lut = self.img.lut();
        let side = (2 * hw + 1) as usize;
        // The window's columns in the tables (hw is 0 to 12).
        let columns = (MAX_HW - hw) as usize..(MAX_HW + hw + 1) as usize;
        let (column_dx, column_packed) = (&COLUMN_DX[columns.clone()], &COLUMN_PACKED[columns]);
        for dy in -hw..=hw {
            // The whole window must lie inside the image, unsaturated: a
            // saturated pixel is noted on the way through the row rather
            // than searched for before it.
            let (on, off) = self.img.rows(cx - hw, cy + dy, side)?;
            let mut saturated = false;
            let (mut rw, mut rx) = (0.0f64, 0.0f64);
            let mut row = 0i64;
            for (((&a, &b), &dxf), &column) in on.iter().zip(off).zip(column_dx).zip(column_packed)
            {
                saturated |= a == u8::MAX;
                let v = lut[a as usize] - lut[b as usize];
                let w = f64::from(v - floor).max(0.0);
                // Without a branch (whether a pixel clears the floor is
                // data, mispredicted at the blob's edges): a pixel below
                // adds a zero weight, which leaves the f64 sums as they
                // were (they never hold -0), and nothing to the counts.
                let above = -i64::from(w > 0.0);
                rw += w;
                rx += w * dxf;
                row += column & above;
            }
            if saturated {
                return None;
            }
            sw += rw;
            sx += rx;
            sy += rw * dy as f64;
            let rn = row >> COUNT_SHIFT;
            packed += row;
            s1y += rn * dy;
            s2y += rn * dy * dy;
        }
        Some(WindowSums {
            sw,
            sx,
            sy,
            packed,
            s1y,
            s2y,
        })
    }
}

/// The window sums of [`GridSampler::cell_centroid`]: weights and
/// weighted positions (f64), and the count and the sums of positions and
/// squared positions of the pixels above the floor, relative to the
/// window's centre (integers: the `x` ones packed, see [`COLUMN_PACKED`]).
struct WindowSums {
    sw: f64,
    sx: f64,
    sy: f64,
    packed: i64,
    s1y: i64,
    s2y: i64,
}

/// Widest half window of [`GridSampler::cell_centroid`], pixels.
const MAX_HW: i64 = 12;

/// `dx as f64` for the window column `k` (`dx = k - MAX_HW`), exact.
const COLUMN_DX: [f64; (2 * MAX_HW + 1) as usize] = {
    let mut t = [0.0; (2 * MAX_HW + 1) as usize];
    let mut k = 0;
    while k < t.len() {
        t[k] = (k as i64 - MAX_HW) as f64;
        k += 1;
    }
    t
};

/// Where the fields of [`COLUMN_PACKED`] start: `dx + DX_OFFSET` at bit 0,
/// `dx^2` at [`DX2_SHIFT`], 1 at [`COUNT_SHIFT`], each [`FIELD`] wide.
const DX2_SHIFT: u32 = 21;
const COUNT_SHIFT: u32 = 42;
const FIELD: i64 = (1 << 21) - 1;
/// Makes every `dx` field positive.
const DX_OFFSET: i64 = 16;

/// For the window column `k` (`dx = k - MAX_HW`): 1, `dx^2` and `dx +
/// DX_OFFSET` packed, so one integer add per pixel sums the count and the
/// pixels' `dx` and `dx^2`. The fields never carry into each other: over
/// a whole window (at most 25 x 25 pixels) the count stays below 626, the
/// `dx^2` sum below 25 * 1300 and the offset `dx` sum below 625 * 28, all
/// under 2^21; the count field ends at bit 52. Integer sums, so exact.
const COLUMN_PACKED: [i64; (2 * MAX_HW + 1) as usize] = {
    let mut t = [0; (2 * MAX_HW + 1) as usize];
    let mut k = 0;
    while k < t.len() {
        let dx = k as i64 - MAX_HW;
        t[k] = (1 << COUNT_SHIFT) | ((dx * dx) << DX2_SHIFT) | (dx + DX_OFFSET);
        k += 1;
    }
    t
};

/// The map's IDs of one shape, each as the bit masks (`r * N + c`) of the
/// grid it would be sampled as in each of the four turns: `masks[k]` is the
/// sampled grid whose reading needs `k` clockwise quarter turns.
#[derive(Debug, Clone, Default)]
pub struct IdBook {
    /// `(id, masks)` per ID.
    pub entries: Vec<(u64, [u64; 4])>,
}

impl IdBook {
    /// Adds an ID of an `n x n` grid (ignored if out of range).
    pub fn push(&mut self, n: u32, id: u64) {
        let Ok(canonical) = CellGrid::encode(n, id) else {
            return;
        };
        // sampled.rotated_cw(k) == canonical  <=>  sampled == canonical
        // turned by 4 - k.
        let masks = [0u8, 1, 2, 3].map(|k| canonical.rotated_cw((4 - k) % 4).bits());
        self.entries.push((id, masks));
    }
}

/// Parameters of the soft read.
#[derive(Debug, Clone, Copy)]
pub struct SoftParams {
    /// Least gain in squared residual (in noise variances) of the best
    /// (ID, turn) over the runner-up.
    pub min_separation: f64,
    /// Least set-minus-blank level of the best hypothesis, in noise sigmas.
    pub min_contrast_sigmas: f64,
}

/// The outcome of a soft read.
#[derive(Debug, Clone)]
pub struct SoftRead {
    /// The evidence, `sampled` being the chosen ID's grid as sampled.
    pub read: GridRead,
    /// The chosen ID and turn.
    pub decoded: crate::marker::Decoded,
    /// Squared-residual gain over the runner-up, in noise variances.
    pub separation: f64,
}

impl GridSampler<'_> {
    /// Mean of the linear difference over the square of half-side `half_m`
    /// (marker metres) around a marker point, 4 x 4 bilinear samples: it
    /// follows a cell's footprint however the marker is tilted. Over so
    /// small a square the mapping through the homography and the lens is
    /// affine, so three points are mapped and the samples placed from them.
    fn area_mean(&self, x_m: f64, y_m: f64, half_m: f64) -> Option<f32> {
        let c = self.pixel_of(x_m, y_m);
        let ex = self.pixel_of(x_m + half_m, y_m) - c;
        let ey = self.pixel_of(x_m, y_m + half_m) - c;
        let mut sum = 0f32;
        for j in 0..4 {
            let fy = (f64::from(j) + 0.5) / 2.0 - 1.0;
            for i in 0..4 {
                let fx = (f64::from(i) + 0.5) / 2.0 - 1.0;
                let p = c + ex * fx + ey * fy;
                sum += self.img.sample(p.x, p.y)?;
            }
        }
        Some(sum / 16.0)
    }

    /// Soft read for cells too small to threshold one by one: each cell's
    /// level averaged over its footprint and levelled by the frame's plane,
    /// then the (ID, turn) among `book` whose two-level pattern fits the
    /// levels best (least squares, the set and blank levels fitted per
    /// hypothesis). Accepted only if it beats every other hypothesis by
    /// `min_separation` noise variances, its set cells stand out of its
    /// blank ones, every cell lies on its side of the midway level, the
    /// cells fit two levels, the blank ones are as dark as the ceiling
    /// around, and the ID has at least three set cells. Since the map's IDs differ in
    /// at least three cells (two for turns of one ID), a wrong pick needs
    /// several cells to be misread at once.
    pub fn read_soft(&self, params: &SoftParams, book: &IdBook) -> Result<SoftRead, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        if n * n > 64 || book.entries.is_empty() {
            return Err(DecodeFailure::Ambiguous);
        }
        let e = s.edge_m;
        let half = e / 2.0;
        let FrameSamples {
            levels: frame,
            at: frame_at,
            level: frame_level,
        } = self.frame_midline()?;
        if frame_level <= 0.0 {
            return Err(DecodeFailure::LowContrast);
        }
        let plane = FramePlane::fit(&frame, &frame_at, frame_level);
        let gain = |x: f64, y: f64| (plane.at(x / half, y / half) / plane.a).clamp(0.5, 2.0);
        // The footprint: the cell itself, kept clear of its neighbours'
        // blur.
        let area = (s.cell_m / 2.0).max(0.3 * s.pitch_m().min(2.0 * s.cell_m));
        let mut v = [0f32; 64];
        let cells = (n * n) as usize;
        for r in 0..n {
            for c in 0..n {
                let [x, y] = s.cell_centre_m(r, c);
                let a = self
                    .area_mean(x, y, area)
                    .ok_or(DecodeFailure::OutOfImage)?;
                v[(r * n + c) as usize] = a / gain(x, y);
            }
        }
        let v = &v[..cells];
        let ((rss, id, k, mask), second) = best_two(v, book);
        if !rss.is_finite() {
            return Err(DecodeFailure::LowContrast);
        }
        let (mu1, mu0) = two_levels(v, mask)?;
        // Noise of a footprint mean: the fit's own residual, but never below
        // what the same footprint reads between the cells.
        let gap_sigma = self.soft_gap_sigma(area, &gain)?;
        let dof = (cells as f64 - 2.0).max(1.0);
        let sigma = (rss / dof).sqrt().max(gap_sigma).max(0.05);
        if (mu1 - mu0) / sigma < params.min_contrast_sigmas {
            return Err(DecodeFailure::LowContrast);
        }
        let (around, out_sigma) = self.soft_ceiling(half + s.frame_m * 0.9 + area, area, &gain)?;
        // The blank cells of a marker are as dark as the ceiling around
        // it; a glowing occluder in front of it lifts them, hiding cells.
        // Allowed: a tenth of the frame's contrast (as the cell-by-cell
        // read allows), plus the noise of the two levels.
        if mu0 - around > 0.1 * (f64::from(frame_level) - around) + out_sigma {
            return Err(DecodeFailure::GapNotDark);
        }
        // A marker's cells take two levels, up to the noise and some
        // unevenness; a speckled occluder or a stray blob fits no two-level
        // pattern, whichever ID it resembles most.
        let unevenness = 0.2 * (mu1 - mu0);
        if rss / dof > (3.0 * out_sigma).powi(2) + unevenness * unevenness {
            return Err(DecodeFailure::Ambiguous);
        }
        let separation = (second - rss) / (sigma * sigma);
        if separation < params.min_separation {
            return Err(DecodeFailure::Ambiguous);
        }
        let sampled = CellGrid::from_bits(n, mask).map_err(|_| DecodeFailure::CornerRule)?;
        Ok(SoftRead {
            read: GridRead {
                sampled,
                frame_level,
                gap_level: mu0 as f32,
                noise: sigma as f32,
                margin: (separation / (4.0 * params.min_separation)).min(1.0),
            },
            decoded: crate::marker::Decoded { id, rotation: k },
            separation,
        })
    }

    /// The noise of a footprint mean between the cells (diagonal
    /// midpoints, farthest from every cell), levelled by `gain`: the
    /// scaled median deviation of those means.
    fn soft_gap_sigma(
        &self,
        area: f64,
        gain: &impl Fn(f64, f64) -> f32,
    ) -> Result<f64, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        let p = s.pitch_m();
        let (mut gaps, mut len) = ([0f32; 64], 0);
        for r in 0..n - 1 {
            for c in 0..n - 1 {
                let [x, y] = s.cell_centre_m(r, c);
                let (gx, gy) = (x + p / 2.0, y - p / 2.0);
                if let Some(g) = self.area_mean(gx, gy, area) {
                    gaps[len] = g / gain(gx, gy);
                    len += 1;
                }
            }
        }
        if len < 2 {
            return Err(DecodeFailure::OutOfImage);
        }
        let gaps = &mut gaps[..len];
        let gap_level = median(gaps);
        let mut dev = [0f32; 64];
        Ok(f64::from(median_deviation(gaps, gap_level, &mut dev)) * 1.4826)
    }

    /// The ceiling around the marker, read with the same footprint on the
    /// band at `out_m` beyond the frame's blur: its level, and the noise of
    /// a footprint mean where nothing is in front of the marker.
    fn soft_ceiling(
        &self,
        out_m: f64,
        area: f64,
        gain: &impl Fn(f64, f64) -> f32,
    ) -> Result<(f64, f64), DecodeFailure> {
        let (mut outside, mut len) = ([0f32; BAND], 0);
        for (x, y) in band_points(self.shape.edge_m, out_m) {
            if let Some(o) = self.area_mean(x, y, area) {
                outside[len] = o / gain(x, y);
                len += 1;
            }
        }
        if len < 12 {
            return Err(DecodeFailure::OutOfImage);
        }
        let outside = &mut outside[..len];
        let around = median(outside);
        let mut dev = [0f32; 64];
        Ok((
            f64::from(around),
            (f64::from(median_deviation(outside, around, &mut dev)) * 1.4826).max(0.05),
        ))
    }
}

/// The best and the runner-up (ID, turn) of `book` for the cell levels
/// `v` by residual sum of squares of a two-level fit (the set and blank
/// levels fitted per hypothesis): `(rss, id, turn, mask)` of the best, and
/// the runner-up's rss (infinite where none fits).
fn best_two(v: &[f32], book: &IdBook) -> ((f64, u64, u8, u64), f64) {
    let cells = v.len();
    let total: f64 = v.iter().map(|&x| f64::from(x)).sum();
    let total2: f64 = v.iter().map(|&x| f64::from(x).powi(2)).sum();
    let (mut best, mut second) = ((f64::INFINITY, 0u64, 0u8, 0u64), f64::INFINITY);
    for &(id, masks) in &book.entries {
        for (k, &m) in masks.iter().enumerate() {
            let (mut s1, mut n1) = (0f64, 0u32);
            let mut bits = m;
            while bits != 0 {
                let i = bits.trailing_zeros() as usize;
                s1 += f64::from(v[i]);
                n1 += 1;
                bits &= bits - 1;
            }
            let n0 = cells as u32 - n1;
            // At least three set cells, so the set level rests on more
            // than one or two of them: a marker whose cells are hidden
            // (an occluder darkens them) leans towards IDs of few set
            // cells, and those must read cell by cell.
            if n1 < 3 || n0 == 0 {
                continue;
            }
            let s0 = total - s1;
            if s1 / f64::from(n1) <= s0 / f64::from(n0) {
                continue;
            }
            let rss = total2 - s1 * s1 / f64::from(n1) - s0 * s0 / f64::from(n0);
            if rss < best.0 {
                second = best.0;
                best = (rss, id, k as u8, m);
            } else if rss < second {
                second = rss;
            }
        }
    }
    (best, second)
}

/// The set and blank levels `(mu1, mu0)` of the cell levels `v` under the
/// hypothesis `mask`. Every cell must lie on its hypothesis' side of the
/// midway level: the soft read only settles cells too faint for a fixed
/// margin, it never overrules a cell. So a marker the map lacks, one cell
/// from a map ID, still does not read as that ID.
fn two_levels(v: &[f32], mask: u64) -> Result<(f64, f64), DecodeFailure> {
    let cells = v.len();
    let n1 = mask.count_ones();
    let n0 = cells as u32 - n1;
    let (mut s1, mut s0) = (0f64, 0f64);
    for (i, &x) in v.iter().enumerate() {
        if mask >> i & 1 == 1 {
            s1 += f64::from(x);
        } else {
            s0 += f64::from(x);
        }
    }
    let (mu1, mu0) = (s1 / f64::from(n1), s0 / f64::from(n0));
    let midway = 0.5 * (mu0 + mu1);
    let against = v
        .iter()
        .enumerate()
        .any(|(i, &x)| (mask >> i & 1 == 1) != (f64::from(x) > midway));
    if against {
        return Err(DecodeFailure::Ambiguous);
    }
    Ok((mu1, mu0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_square_homography_takes_the_corners_and_the_centre_where_they_belong() {
        // A projective map takes the square's corners to the quad's and
        // its centre to where the quad's diagonals cross.
        let quads = [
            [(100.0, 90.0), (300.0, 110.0), (290.0, 320.0), (95.0, 300.0)],
            [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)],
            [(10.0, 10.0), (60.0, 12.0), (58.0, 40.0), (12.0, 38.0)],
            [(-0.3, 0.1), (0.2, -0.25), (0.35, 0.3), (-0.2, 0.28)],
        ];
        for q in quads {
            let c = q.map(|(x, y)| Vector2::new(x, y));
            let h = SquareHomography::from_corners(&c).unwrap();
            let scale = (c[2] - c[0]).norm();
            for (k, (s, t)) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
                .into_iter()
                .enumerate()
            {
                assert!(
                    (h.map(s, t) - c[k]).norm() < 1e-12 * scale,
                    "{q:?} corner {k}"
                );
            }
            // Diagonals c0 + u (c2 - c0) and c1 + v (c3 - c1).
            let (a, b) = (c[2] - c[0], c[3] - c[1]);
            let r = c[1] - c[0];
            let u = (r.x * b.y - r.y * b.x) / (a.x * b.y - a.y * b.x);
            let cross = c[0] + a * u;
            assert!((h.map(0.5, 0.5) - cross).norm() < 1e-12 * scale, "{q:?}");
        }
        // Three corners in a line: no homography.
        let flat =
            [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)].map(|(x, y)| Vector2::new(x, y));
        assert!(SquareHomography::from_corners(&flat).is_none());
    }

    #[test]
    fn erf_matches_known_values() {
        for (x, e) in [
            (0.0, 0.0),
            (0.5, 0.520_499_878),
            (1.0, 0.842_700_793),
            (-2.0, -0.995_322_265),
        ] {
            assert!((erf(x) - e).abs() < 2e-7, "{x}");
        }
        assert!(bar_peak(10.0, 0.7) > 0.999 && bar_peak(1.0, 0.7) < 0.6);
    }

    /// The frame's 24 sample places (half-edge units) of `read`.
    fn frame_places() -> [(f64, f64); 24] {
        let mid = 0.9;
        let mut at = [(0.0, 0.0); 24];
        for k in 0..6usize {
            let u = -mid + 2.0 * mid * (k as f64 + 0.5) / 6.0;
            for (j, p) in [(u, mid), (mid, -u), (-u, -mid), (-mid, u)]
                .into_iter()
                .enumerate()
            {
                at[4 * k + j] = p;
            }
        }
        at
    }

    #[test]
    fn the_frame_plane_follows_a_tilt_and_ignores_noise() {
        let at = frame_places();
        // Falling from 100 on the left to 40 on the right, one bright
        // outlier (a cell's glow).
        let mut v = [0f32; 24];
        for (i, &(x, y)) in at.iter().enumerate() {
            v[i] = (70.0 - 30.0 * x + 5.0 * y) as f32;
        }
        v[3] += 60.0;
        let mut sorted = v;
        let level = median(&mut sorted);
        let p = FramePlane::fit(&v, &at, level);
        assert!((p.b + 30.0).abs() < 2.0 && (p.c - 5.0).abs() < 2.0, "{p:?}");
        assert!((p.at(-1.0, 0.0) - 100.0).abs() < 4.0, "{p:?}");
        // Noise alone (alternating +-3): no tilt survives the shrinking.
        let mut w = [0f32; 24];
        for (i, x) in w.iter_mut().enumerate() {
            *x = 50.0 + if i % 3 == 0 { 3.0 } else { -1.5 };
        }
        let q = FramePlane::fit(&w, &at, 50.0);
        assert!(q.b.abs() < 1.0 && q.c.abs() < 1.0, "{q:?}");
        assert_eq!(q.a, 50.0);
    }

    #[test]
    fn rank_selection_finds_every_rank_of_a_full_sort() {
        let mut state = 777u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        let specials = [
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        for len in 1..=RANK_SELECT_MAX {
            for round in 0..6 {
                let v: Vec<f32> = (0..len)
                    .map(|_| {
                        let r = next();
                        if round % 3 == 0 && r % 4 == 0 {
                            specials[(r / 4) as usize % specials.len()]
                        } else if round % 2 == 0 {
                            (r % 7) as f32 - 3.0
                        } else {
                            (r % 100_000) as f32 * 0.37 - 1e4
                        }
                    })
                    .collect();
                let mut sorted = v.clone();
                sorted.sort_by(f32::total_cmp);
                for (k, want) in sorted.iter().enumerate() {
                    let got = rank_select(&v, k).map(f32::to_bits);
                    assert_eq!(got, Some(want.to_bits()), "{v:?} rank {k}");
                }
                assert_eq!(rank_select(&v, len), None);
            }
        }
    }

    /// The plane's normal equations as nalgebra's `q q^T` and `q v` sums,
    /// the way [`FramePlane::solve`] summed them before it summed the
    /// elements itself.
    fn solve_by_outer_products(
        v: &[f32; 24],
        at: &[(f64, f64); 24],
        keep: impl Fn(usize) -> bool,
    ) -> Option<FramePlane> {
        let mut m = nalgebra::Matrix3::<f64>::zeros();
        let mut r = nalgebra::Vector3::<f64>::zeros();
        for i in (0..24).filter(|&i| keep(i)) {
            let q = nalgebra::Vector3::new(1.0, at[i].0, at[i].1);
            m += q * q.transpose();
            r += q * f64::from(v[i]);
        }
        let x = m.lu().solve(&r)?;
        Some(FramePlane {
            a: x[0] as f32,
            b: x[1] as f32,
            c: x[2] as f32,
        })
    }

    #[test]
    fn the_plane_solve_sums_the_bits_of_the_outer_products() {
        let mut state = 4242u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        let base = frame_places();
        let bits = |p: Option<FramePlane>| p.map(|p| [p.a, p.b, p.c].map(f32::to_bits));
        for round in 0..2000 {
            let mut at = base;
            let mut v = [0f32; 24];
            for i in 0..24 {
                let jitter = |r: u32| (f64::from(r % 20_001) - 10_000.0) * 1e-6;
                at[i] = (at[i].0 + jitter(next()), at[i].1 + jitter(next()));
                v[i] = (next() % 100_000) as f32 * 0.0031 + 20.0;
                if round % 5 == 0 && next() % 6 == 0 {
                    v[i] = f32::NAN;
                }
            }
            let mask = (next() % (1 << 24)) | if round % 3 == 0 { 0xff_ffff } else { 0 };
            let keep = |i: usize| v[i].is_finite() && (mask >> i) & 1 == 1;
            assert_eq!(
                bits(FramePlane::solve(&v, &at, keep)),
                bits(solve_by_outer_products(&v, &at, keep)),
                "round {round}"
            );
        }
        // Too few samples for a plane: the same either way, and no sample
        // at all is singular.
        let v = [1f32; 24];
        for count in 0..4 {
            let keep = |i: usize| i < count;
            assert_eq!(
                bits(FramePlane::solve(&v, &base, keep)),
                bits(solve_by_outer_products(&v, &base, keep)),
                "{count} samples"
            );
        }
        assert!(FramePlane::solve(&v, &base, |_| false).is_none());
    }

    #[test]
    fn packed_column_sums_unpack_to_the_direct_sums() {
        let mut state = 99u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        for hw in 0..=MAX_HW {
            let columns = (MAX_HW - hw) as usize..(MAX_HW + hw + 1) as usize;
            for round in 0..50 {
                // Every pixel above the floor (the largest sums), or some.
                let (mut packed, mut n, mut s1x, mut s2x) = (0i64, 0, 0, 0);
                for _ in -hw..=hw {
                    let mut row = 0i64;
                    let mut rn = 0;
                    for (k, &column) in columns.clone().zip(&COLUMN_PACKED[columns.clone()]) {
                        let dx = k as i64 - MAX_HW;
                        assert_eq!(COLUMN_DX[k], dx as f64);
                        if round == 0 || next() % 3 == 0 {
                            row += column;
                            (rn, s1x, s2x) = (rn + 1, s1x + dx, s2x + dx * dx);
                        }
                    }
                    assert_eq!(row >> COUNT_SHIFT, rn);
                    n += rn;
                    packed += row;
                }
                assert_eq!(packed >> COUNT_SHIFT, n, "hw {hw}");
                assert_eq!((packed & FIELD) - DX_OFFSET * n, s1x, "hw {hw}");
                assert_eq!((packed >> DX2_SHIFT) & FIELD, s2x, "hw {hw}");
            }
        }
    }

    #[test]
    fn the_median_is_the_element_a_full_sort_puts_in_the_middle() {
        // Ties, both zeros, infinities and a NaN, odd and even lengths,
        // and lengths either side of the rank selection's limit.
        let mut state = 12345u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        let specials = [0.0, -0.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1.5];
        for len in 1..=80usize {
            for round in 0..20 {
                let v: Vec<f32> = (0..len)
                    .map(|_| {
                        let r = next();
                        if round % 4 == 0 && r % 5 == 0 {
                            specials[(r / 5) as usize % specials.len()]
                        } else {
                            (r % 9) as f32 - 4.0 + if round % 2 == 0 { 0.25 } else { 0.0 }
                        }
                    })
                    .collect();
                let mut sorted = v.clone();
                sorted.sort_by(f32::total_cmp);
                let mut scratch = v.clone();
                let m = median(&mut scratch);
                assert_eq!(m.to_bits(), sorted[len / 2].to_bits(), "{v:?}");
            }
        }
    }

    #[test]
    fn grid_points_map_to_the_bits_of_pixel_of() {
        use crate::camera::{CameraModel, Distortion};
        use crate::detect::frame::GrayFrame;
        let rational =
            Distortion::from_opencv(&[-0.1, 0.02, 0.001, -0.0008, 0.0, 0.05, 0.001, 0.0]).unwrap();
        let rational = CameraModel::new(640, 480, [400.0, 401.0, 320.2, 241.1], rational).unwrap();
        let pixels = vec![0u8; 640 * 480];
        let frame = GrayFrame::packed(&pixels, 640, 480).unwrap();
        let lut = super::super::linear::linear_lut(2.2);
        let img = LinearDiff::new(frame, frame, &lut);
        let shape = MarkerType::LARGE;
        for lens in [
            Lens::pinhole(),
            Lens::for_camera(&CameraModel::reference()),
            Lens::for_camera(&rational),
        ] {
            // A quad seen obliquely, in ideal coordinates of the lens.
            let corners =
                [(100.0, 90.0), (300.0, 110.0), (290.0, 320.0), (95.0, 300.0)].map(|(x, y)| {
                    lens.to_ideal(Point2::new(x, y))
                        .unwrap_or(Vector2::new(x, y))
                });
            let h = SquareHomography::from_corners(&corners).unwrap();
            let sampler = GridSampler {
                h,
                shape: &shape,
                img: &img,
                lens: &lens,
            };
            let e = shape.edge_m;
            // More than one batch of lanes, the last one partial.
            let count = 2 * LANES + 5;
            let (xm, ym): (Vec<f64>, Vec<f64>) = (0..count)
                .map(|i| {
                    let f = i as f64 / count as f64;
                    (e * (f - 0.5) * 1.3, e * (0.37 - f * 0.9))
                })
                .unzip();
            let (mut px, mut py) = (vec![0f64; count], vec![0f64; count]);
            sampler.pixels_of(&xm, &ym, &mut px, &mut py);
            for i in 0..count {
                let want = sampler.pixel_of(xm[i], ym[i]);
                assert_eq!(
                    (px[i].to_bits(), py[i].to_bits()),
                    (want.x.to_bits(), want.y.to_bits()),
                    "point {i}"
                );
            }
        }
    }

    #[test]
    fn homography_maps_corners() {
        let c = [
            Vector2::new(10.0, 12.0),
            Vector2::new(50.0, 8.0),
            Vector2::new(55.0, 60.0),
            Vector2::new(7.0, 52.0),
        ];
        let h = SquareHomography::from_corners(&c).unwrap();
        for (k, (s, t)) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
            .iter()
            .enumerate()
        {
            assert!((h.map(*s, *t) - c[k]).norm() < 1e-9);
        }
    }
}

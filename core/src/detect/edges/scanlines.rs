//! Reading a side's scanlines: each profile across the edge read from the
//! linear difference (the whole window unchecked where it lies inside the
//! image, pixel by pixel at the border), the steepest inward rise located
//! and its sub-pixel peak; eight scanlines at a time by `simd`'s AVX2
//! kernels where the CPU has them.

use nalgebra::{Point2, Vector2};

use super::{EdgeParams, ScanLanes};
use crate::detect::lens::BATCH;
use crate::detect::linear::{LinearDiff, round_i64};
use crate::detect::simd::peak_offset;
#[cfg(target_arch = "x86_64")]
use crate::detect::simd::{Avx2, PROFILE_LEN, ProfileStarts, RISE_LANES, profile_fits};

impl ScanLanes {
    /// Reads the first `samples` scanlines (the side running along `t_px`,
    /// more along x than y if `HORIZONTAL`), their pixels and Jacobians in
    /// `near`: marks those through saturated pixels in `status`, packs
    /// those that found an edge point at the front of `near` and the
    /// `found_*` lanes, and returns how many did.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn read_scanlines<const HORIZONTAL: bool>(
        &mut self,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        half_taps: usize,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let samples = samples.min(BATCH);
        // The origins first, lane by lane, so that no scanline's reads wait
        // on its own rounding and division.
        let [px, py] = &self.near.px;
        let [ox, oy] = &mut self.origin;
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect() {
            let (px, py) = (&px[..samples], &py[..samples]);
            avx2.scan_origins(HORIZONTAL, px, py, [t_px.x, t_px.y], ox, oy);
            if half_taps == 0 && 2 * r + 2 == PROFILE_LEN as i64 {
                return self.read_scanlines_avx2::<HORIZONTAL>(
                    avx2, samples, t_px, r, img, params, status,
                );
            }
            return self.read_scanlines_one_by_one::<HORIZONTAL>(
                samples, t_px, r, half_taps, img, params, status,
            );
        }
        for s in 0..samples {
            (ox[s], oy[s]) = scan_origin::<HORIZONTAL>(Point2::new(px[s], py[s]), t_px);
        }
        self.read_scanlines_one_by_one::<HORIZONTAL>(
            samples, t_px, r, half_taps, img, params, status,
        )
    }

    /// [`Self::read_scanlines`] one scanline at a time, from the origins.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn read_scanlines_one_by_one<const HORIZONTAL: bool>(
        &mut self,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        half_taps: usize,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let mut found = 0;
        for s in 0..samples {
            let origin = (self.origin[0][s], self.origin[1][s]);
            let scan = scan_one::<HORIZONTAL>(origin, t_px, r, half_taps, img, params);
            self.keep(s, scan, &mut found, status);
        }
        found
    }

    /// Files scanline `s`'s outcome: an edge point is packed into lane
    /// `found` (which then moves on), saturation marked in `status`.
    #[inline(always)]
    fn keep(&mut self, s: usize, scan: Scan, found: &mut usize, status: &mut [u8; BATCH]) {
        match scan {
            Scan::Point(pt, weight) => {
                let f = *found;
                self.near.move_lane(s, f);
                (self.found_px[0][f], self.found_px[1][f]) = (pt.x, pt.y);
                self.found_weight[f] = weight;
                self.found_scanline[f] = s as u8;
                *found += 1;
            }
            Scan::Saturated => status[s] = 2,
            Scan::Nothing => {}
        }
    }

    /// [`Self::read_scanlines`] for single-pixel profiles of
    /// [`PROFILE_LEN`] samples, eight scanlines at a time with AVX2
    /// ([`Avx2::profile_rises`]: the same operations as [`scan_one`], so
    /// the same points); a scanline whose window leaves the image is read
    /// by [`scan_one`] alone.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)] // lanes index several arrays
    #[inline(always)]
    pub(super) fn read_scanlines_avx2<const HORIZONTAL: bool>(
        &mut self,
        avx2: Avx2,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let (on, off) = img.frames();
        let (on_data, off_data) = (on.data(), off.data());
        // The gathers index the buffers with 32-bit offsets.
        if on_data.len() >= i32::MAX as usize || off_data.len() >= i32::MAX as usize {
            return self
                .read_scanlines_one_by_one::<HORIZONTAL>(samples, t_px, r, 0, img, params, status);
        }
        let (on_s, off_s) = (on.stride() as i64, off.stride() as i64);
        let step = scan_step::<HORIZONTAL>(t_px);
        let (walk_on, walk_off) = (step.0 + step.1 * on_s, step.0 + step.1 * off_s);
        // A lane's first pixel in a buffer, if every 4-byte word the
        // gathers read from its samples lies inside it.
        let start_in = |x0: i64, y0: i64, stride: i64, walk: i64, len: usize| {
            let a = x0 + y0 * stride + (-r - 1) * walk;
            profile_fits(a, walk, len).then_some(a as i32)
        };
        let mut found = 0;
        for c in (0..samples).step_by(RISE_LANES) {
            let lanes = (samples - c).min(RISE_LANES);
            let mut starts = ProfileStarts {
                on_walk: walk_on as i32,
                off_walk: walk_off as i32,
                ..ProfileStarts::default()
            };
            let mut vector = [false; RISE_LANES];
            let mut first = None;
            for l in 0..lanes {
                let (x0, y0) = (self.origin[0][c + l], self.origin[1][c + l]);
                if !window_inside::<HORIZONTAL>((x0, y0), step, r, 0, img) {
                    continue;
                }
                let (Some(a), Some(b)) = (
                    start_in(x0, y0, on_s, walk_on, on_data.len()),
                    start_in(x0, y0, off_s, walk_off, off_data.len()),
                ) else {
                    continue;
                };
                (starts.on_start[l], starts.off_start[l], vector[l]) = (a, b, true);
                first.get_or_insert(l);
            }
            // Lanes read one by one borrow a vector lane's positions (their
            // results are not used).
            let rises = first.map(|f| {
                for l in 0..RISE_LANES {
                    if !vector[l] {
                        (starts.on_start[l], starts.off_start[l]) =
                            (starts.on_start[f], starts.off_start[f]);
                    }
                }
                avx2.profile_rises(on_data, off_data, &starts, img.lut(), params.min_step)
            });
            for l in 0..lanes {
                let s = c + l;
                let origin = (self.origin[0][s], self.origin[1][s]);
                let scan = match &rises {
                    Some(rises) if vector[l] => match rises.status[l] {
                        2 => Scan::Saturated,
                        1 => rise_point(
                            usize::from(rises.best[l]),
                            rises.rise[l],
                            rises.offset[l],
                            r,
                            origin,
                            step,
                        ),
                        _ => Scan::Nothing,
                    },
                    _ => scan_one::<HORIZONTAL>(origin, t_px, r, 0, img, params),
                };
                self.keep(s, scan, &mut found, status);
            }
        }
        found
    }
}

/// What one scanline gave.
enum Scan {
    /// The steepest inward rise: its position in pixels and its size.
    Point(Point2<f64>, f64),
    /// The profile holds saturated pixels (a lie: nothing measured).
    Saturated,
    /// No edge (too weak, lit outside, or cut by the border).
    Nothing,
}

/// The pixel a scanline through pixel position `p` across an edge running
/// along `t_px` starts from (see [`scan_one`]): on the integer column (row)
/// nearest `p`, the predicted crossing moved along the edge direction.
#[inline(always)]
pub(super) fn scan_origin<const HORIZONTAL: bool>(
    p: Point2<f64>,
    t_px: Vector2<f64>,
) -> (i64, i64) {
    // The nearest column (row) is already an integer: rounding it again
    // as a float would give it back.
    if HORIZONTAL {
        let x0 = round_i64(p.x);
        let x = x0 as f64;
        (x0, round_i64(p.y + (x - p.x) * t_px.y / t_px.x))
    } else {
        let y0 = round_i64(p.y);
        let y = y0 as f64;
        (round_i64(p.x + (y - p.y) * t_px.x / t_px.y), y0)
    }
}

/// The pixel step of a scanline across an edge running along `t_px`,
/// inwards (the corners run clockwise on screen, so the inward normal is
/// `(-t.y, t.x)`): down or up a column if `HORIZONTAL`, else along a row.
#[inline(always)]
fn scan_step<const HORIZONTAL: bool>(t_px: Vector2<f64>) -> (i64, i64) {
    let inward = Vector2::new(-t_px.y, t_px.x);
    if HORIZONTAL {
        (0, if inward.y >= 0.0 { 1 } else { -1 })
    } else {
        (if inward.x >= 0.0 { 1 } else { -1 }, 0)
    }
}

/// Whether the whole window of a scanline from `(x0, y0)` lies inside the
/// image: its samples at offsets `-r - 1 ..= r` along `step`, each with
/// `half` pixels either side across the scan.
#[inline(always)]
fn window_inside<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
    r: i64,
    half: i64,
    img: &LinearDiff<'_>,
) -> bool {
    let (x_lo, x_hi, y_lo, y_hi) = if HORIZONTAL {
        let (a, b) = (y0 + step_y * (-r - 1), y0 + step_y * r);
        (x0 - half, x0 + half, a.min(b), a.max(b))
    } else {
        let (a, b) = (x0 + step_x * (-r - 1), x0 + step_x * r);
        (a.min(b), a.max(b), y0 - half, y0 + half)
    };
    img.contains(x_lo, y_lo) && img.contains(x_hi, y_hi)
}

/// One scanline from pixel `(x0, y0)` (from [`scan_origin`]) across an edge
/// running along `t_px`, down a column if `HORIZONTAL` (the edge runs more
/// along x than y), else along a row: the position of the steepest inward
/// rise and its size. (A side's scanlines all run one way: one copy for
/// each, so neither computes the other's geometry.)
fn scan_one<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    t_px: Vector2<f64>,
    r: i64,
    half_taps: usize,
    img: &LinearDiff<'_>,
    params: &EdgeParams,
) -> Scan {
    let horizontal = HORIZONTAL;
    let (step_x, step_y) = scan_step::<HORIZONTAL>(t_px);
    let n = (2 * r + 1) as usize;
    let mut vals = [0f32; 16];
    if n + 1 > vals.len() {
        return Scan::Nothing;
    }
    // Each profile sample averages `2 half + 1` pixels along the edge (the
    // row of a column scan, the column of a row scan): for a straight edge
    // that is a symmetric blur of the profile across it, so the steepest
    // rise stays on the edge, and the noise falls by the root of the taps.
    let half = half_taps as i64;
    // The whole window inside the image (the common case): read it without
    // per-pixel bounds checks, the same values in the same order as below.
    if window_inside::<HORIZONTAL>((x0, y0), (step_x, step_y), r, half, img) {
        if !read_window(
            img,
            x0,
            y0,
            step_x,
            step_y,
            r,
            half,
            horizontal,
            &mut vals[..=n],
        ) {
            return Scan::Saturated;
        }
        return locate_rise(&vals, 0, n, r, x0, y0, step_x, step_y, params);
    }
    scan_one_at_border::<HORIZONTAL>((x0, y0), (step_x, step_y), r, half, img, params, vals)
}

/// [`scan_one`] where its window leaves the image: the profile may be cut
/// by the image border at either end, so the stretch around the predicted
/// edge is kept, each pixel read with its bounds checked. `vals` has room
/// for the whole window.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scan_one_at_border<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
    r: i64,
    half: i64,
    img: &LinearDiff<'_>,
    params: &EdgeParams,
    mut vals: [f32; 16],
) -> Scan {
    let n = (2 * r + 1) as usize;
    let centre = (r + 1) as usize;
    let (mut lo, mut hi) = (centre, centre);
    let (px, py) = if HORIZONTAL { (1i64, 0i64) } else { (0, 1) };
    let scale = 1.0 / (2 * half + 1) as f32;
    let read = |x: i64, y: i64| -> Option<f32> {
        if half == 0 {
            return img.at(x, y);
        }
        let mut s = 0.0;
        for j in -half..=half {
            s += img.at(x + px * j, y + py * j)?;
        }
        Some(s * scale)
    };
    let inside = |x: i64, y: i64| {
        img.contains(x - px * half, y - py * half) && img.contains(x + px * half, y + py * half)
    };
    vals[centre] = match read(x0, y0) {
        Some(v) => v,
        None if inside(x0, y0) => return Scan::Saturated,
        None => return Scan::Nothing,
    };
    while lo > 0 {
        let off = (lo - 1) as i64 - r - 1;
        let (x, y) = (x0 + step_x * off, y0 + step_y * off);
        match read(x, y) {
            Some(v) => {
                lo -= 1;
                vals[lo] = v;
            }
            // Saturated pixels inside the image make the profile a lie.
            None if inside(x, y) => return Scan::Saturated,
            None => break,
        }
    }
    while hi < n {
        let off = (hi + 1) as i64 - r - 1;
        let (x, y) = (x0 + step_x * off, y0 + step_y * off);
        match read(x, y) {
            Some(v) => {
                hi += 1;
                vals[hi] = v;
            }
            None if inside(x, y) => return Scan::Saturated,
            None => break,
        }
    }
    locate_rise(&vals, lo, hi, r, x0, y0, step_x, step_y, params)
}

/// Reads the profile samples `vals[i]` at offsets `i - r - 1` along the scan
/// from `(x0, y0)`, each the mean of `2 half + 1` pixels across it (summed
/// in the order of the checked reads); all pixels must lie in the image.
/// False if one of the LED-on pixels is saturated.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn read_window(
    img: &LinearDiff<'_>,
    x0: i64,
    y0: i64,
    step_x: i64,
    step_y: i64,
    r: i64,
    half: i64,
    horizontal: bool,
    vals: &mut [f32],
) -> bool {
    let (on, off) = img.frames();
    let (on_data, off_data) = (on.data(), off.data());
    let (on_s, off_s) = (on.stride() as i64, off.stride() as i64);
    let lut = img.lut();
    // Offsets of the pixels of one sample across the scan, and of the
    // samples along it, in each buffer.
    let (tap_on, tap_off) = if horizontal { (1, 1) } else { (on_s, off_s) };
    let (walk_on, walk_off) = (step_x + step_y * on_s, step_x + step_y * off_s);
    let start = -r - 1;
    let mut i_on = x0 + y0 * on_s + start * walk_on;
    let mut i_off = x0 + y0 * off_s + start * walk_off;
    let scale = 1.0 / (2 * half + 1) as f32;
    let mut saturated = false;
    for v in vals.iter_mut() {
        if half == 0 {
            let a = on_data[i_on as usize];
            saturated |= a == u8::MAX;
            *v = lut[a as usize] - lut[off_data[i_off as usize] as usize];
        } else {
            let mut s = 0.0;
            for j in -half..=half {
                let a = on_data[(i_on + tap_on * j) as usize];
                saturated |= a == u8::MAX;
                s += lut[a as usize] - lut[off_data[(i_off + tap_off * j) as usize] as usize];
            }
            *v = s * scale;
        }
        i_on += walk_on;
        i_off += walk_off;
    }
    !saturated
}

/// The steepest inward rise of the profile `vals[lo..=hi]` (sample `i` at
/// offset `i - r - 1` from `(x0, y0)` along the scan), as [`scan_one`]
/// returns it.
#[allow(clippy::too_many_arguments)]
#[inline]
fn locate_rise(
    vals: &[f32; 16],
    lo: usize,
    hi: usize,
    r: i64,
    x0: i64,
    y0: i64,
    step_x: i64,
    step_y: i64,
    params: &EdgeParams,
) -> Scan {
    if hi - lo < 4 {
        return Scan::Nothing;
    }
    // Differences between neighbours, d[k] sits between vals[k] and vals[k+1].
    let mut best = lo;
    let mut best_d = f32::MIN;
    for k in lo..hi {
        let d = vals[k + 1] - vals[k];
        if d > best_d {
            best_d = d;
            best = k;
        }
    }
    if best_d < params.min_step || best == lo || best + 1 >= hi {
        return Scan::Nothing;
    }
    // The outer edge rises from the dark: where the outside is lit too (a
    // lamp's flicker or motion residue), the rise is not the frame's edge.
    let (outside, outside_max) = vals[lo..best]
        .iter()
        .fold((f32::MAX, f32::MIN), |(min, max), &v| {
            (min.min(v), max.max(v))
        });
    let inside = vals[best + 1];
    if outside_max - outside > 0.5 * (inside - outside) {
        return Scan::Nothing;
    }
    let (before, after) = (vals[best] - vals[best - 1], vals[best + 2] - vals[best + 1]);
    let offset = peak_offset(before, best_d, after);
    rise_point(best, best_d, offset, r, (x0, y0), (step_x, step_y))
}

/// The edge point of a profile's steepest rise `rise` from sample `best`
/// to `best + 1` (sample `i` at offset `i - r - 1` along the scan from
/// `origin`), the derivative's peak `offset` samples from the rise's
/// middle ([`peak_offset`]).
#[inline]
fn rise_point(
    best: usize,
    rise: f32,
    offset: f32,
    r: i64,
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
) -> Scan {
    // Position along the scan of the rise: between samples best and best+1.
    let along = (best as i64 - r - 1) as f64 + 0.5 + f64::from(offset);
    let pt = Point2::new(
        x0 as f64 + step_x as f64 * along,
        y0 as f64 + step_y as f64 * along,
    );
    Scan::Point(pt, f64::from(rise))
}

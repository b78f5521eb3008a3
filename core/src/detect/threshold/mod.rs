//! Difference and local threshold: one pass builds the (on - off) image and
//! per-tile minima and maxima, a second turns the pixels above their tile's
//! threshold into horizontal runs.
//!
//! Thresholds are local (tiles of `TILE` pixels, each judged with its eight
//! neighbours) because the LEDs light the centre of the image far more than
//! its edge. Tiles without enough contrast hold nothing, and rows of tiles
//! that all hold nothing are not read at all.
//!
//! Pass 1 (the difference) is `full.rs`'s at full resolution and
//! `half.rs`'s at half resolution; pass 2 ([`ThresholdScratch::binarize`])
//! and the helpers both passes share are here.

mod full;
mod half;
#[cfg(test)]
mod tests;

use super::frame::GrayFrame;

/// Tile edge in pixels.
pub const TILE: usize = 8;

/// Tile edge of the half-resolution pass, in bins of 2 x 2 pixels: the
/// same `TILE` pixels of the frame, so the thresholds mean the same.
pub const HALF_TILE: usize = TILE / 2;

/// A horizontal run of foreground pixels `x0..=x1` on row `y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    /// Row.
    pub y: u16,
    /// First pixel.
    pub x0: u16,
    /// Last pixel (inclusive).
    pub x1: u16,
}

/// Scratch space of the threshold stage, reused across frames.
#[derive(Debug, Default)]
pub struct ThresholdScratch {
    /// The saturating difference `on - off`, row-major, `width` stride.
    pub diff: Vec<u8>,
    tile_min: Vec<u8>,
    tile_max: Vec<u8>,
    /// Per tile: mean difference, rounded up.
    tile_mean: Vec<u8>,
    /// Per tile: the least mean of its 3 x 3 neighbourhood (the local
    /// background: a marker's ring fills few of nine tiles).
    nb_mean: Vec<u8>,
    /// Per tile: threshold, or `u8::MAX` where the tile holds nothing.
    tile_thr: Vec<u8>,
    /// Tile minima over each tile's row neighbours.
    nb_min: Vec<u8>,
    /// Tile maxima over each tile's row neighbours.
    nb_max: Vec<u8>,
    /// Minima, maxima and background of the current row of tile
    /// neighbourhoods.
    row_lo: Vec<u8>,
    row_hi: Vec<u8>,
    row_bg: Vec<u8>,
    /// Foreground bits of the current row, 64 pixels a word.
    bits: Vec<u64>,
    /// Raw difference of the current row (smoothing only).
    raw: Vec<u8>,
    /// Ring of three rows of horizontal 3-sums (smoothing only).
    hsum: Vec<u16>,
    /// Ring of `RING` padded rows of the raw difference (the AVX2 smoothing
    /// only; see `simd::Avx2::difference_row`).
    #[cfg(target_arch = "x86_64")]
    ring: Vec<u8>,
    /// Column-wise minima of the current tile row.
    row_min: Vec<u8>,
    /// Column-wise maxima of the current tile row.
    row_max: Vec<u8>,
    /// Column-wise sums of the current tile row.
    row_sum: Vec<u16>,
    /// Per tile of the current tile row: the sum of its pixels.
    red_u16: Vec<u16>,
    /// Per column: the last row read so far whose LED-on pixel there is
    /// saturated (saturation masking only).
    sat_last: Vec<i32>,
    /// 0/1 per column: a saturated pixel within the margin vertically.
    sat_near: Vec<u8>,
    /// Per tile: whether any pixel of the LED-on frame is saturated (at
    /// half resolution also: whether any bin of it is masked).
    pub tile_saturated: Vec<bool>,
    /// Saturated pixels of the last LED-on frame (none: no tile is marked
    /// in `tile_saturated`).
    saturated_px: usize,
    /// Tiles across and down.
    pub tiles_x: usize,
    /// Tiles down.
    pub tiles_y: usize,
    /// Foreground runs in row order, each row's runs in column order.
    pub runs: Vec<Run>,
    /// Index into `runs` of the first run of each row, plus one final entry.
    pub row_start: Vec<u32>,
    /// Tile edge of the last pass, in pixels of `diff`: `TILE` at full
    /// resolution, `HALF_TILE` at half.
    pub tile: usize,
    /// Width and height of `diff` (the frame's, or half of it rounded up).
    pub size: (usize, usize),
    /// Half resolution only: 255 where every pixel of the bin lies within
    /// the saturation margin of a saturated LED-on pixel (any pixel, for
    /// `Segmentation::HalfMax`), else 0 (`size`, packed).
    pub sat_bins: Vec<u8>,
    /// Half resolution only: the current tile row's threshold per bin.
    thr_px: Vec<u8>,
    /// Half resolution only: the rows of `sat_bins` with marked bins.
    sat_rows: Vec<usize>,
    /// Variant 2 only: the buffer `diff` swaps with (the smoothed
    /// full-resolution image, or the last call's bins).
    spare: Vec<u8>,
    /// Half resolution only: a row's saturated pixels, 64 a word, and the
    /// thresholds (254 per tile) that find them.
    sat_bits: Vec<u64>,
    sat_thr: Vec<u8>,
    /// Half resolution only: `sat_bits` dilated along the row.
    sat_dil: Vec<u64>,
    /// Half resolution only: per bin, which of its pixels (bit `2 j + i`
    /// for pixel `(2 x + i, 2 y + j)`) lie within the saturation margin.
    sat_mask: Vec<u8>,
    /// Half resolution only: the tile reduction's column pairs and fours
    /// (see `reduce_half_tiles`).
    pair_min: Vec<u8>,
    four_min: Vec<u8>,
    pair_max: Vec<u8>,
    four_max: Vec<u8>,
    pair_sum: Vec<u16>,
    four_sum: Vec<u16>,
}

/// Threshold parameters.
#[derive(Debug, Clone, Copy)]
pub struct ThresholdParams {
    /// Least max - background difference in a tile neighbourhood for its
    /// pixels to count, in gray levels of the difference image.
    pub min_contrast: u8,
    /// Least difference above the local background for a pixel to be
    /// foreground at all.
    pub min_value: u8,
    /// Where between the neighbourhood's min and max the threshold sits
    /// (0..1), in 1/256 steps.
    pub fraction_256: u16,
    /// Pixels within this distance (Chebyshev) of a saturated pixel of the
    /// LED-on frame are never foreground: a lamp's rim and its flicker and
    /// motion residue then stay apart from a marker beside it, and no
    /// candidate holds a saturated pixel.
    pub saturation_margin: u8,
}

impl ThresholdScratch {
    /// Pass 1, one sweep over the frames: the difference, smoothed by a
    /// 3 x 3 box when `smooth` (it triples the signal-to-noise ratio of a
    /// faint frame a few pixels wide), the saturation flags and the tile
    /// extrema. Returns the number of saturated pixels of the LED-on frame.
    /// Smoothing on a CPU with AVX2 runs the hand-written kernels of `simd`
    /// (`difference_smooth_avx2`); otherwise three rows of horizontal sums
    /// live in a ring buffer and every inner loop runs over whole rows so
    /// that it vectorizes. Both give the same output, bit for bit.
    pub fn difference(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>, smooth: bool) -> usize {
        self.tile = TILE;
        self.size = (on.width(), on.height());
        self.saturated_px = self.difference_any(on, off, smooth);
        self.saturated_px
    }

    /// [`Self::binarize`] of the half-resolution difference, the saturated
    /// bins standing in for the LED-on frame (`saturation_margin` in bins).
    pub fn binarize_half(&mut self, params: ThresholdParams) {
        let sat = std::mem::take(&mut self.sat_bins);
        let (w2, h2) = self.size;
        match GrayFrame::packed(&sat, w2, h2) {
            Ok(bins) => self.binarize(&bins, params),
            Err(_) => {
                self.runs.clear();
                self.row_start.clear();
                self.row_start.push(0);
            }
        }
        self.sat_bins = sat;
    }

    /// Whether pixel `(x, y)` of the last pass's `diff` holds a saturated
    /// LED-on pixel (`on` is the LED-on frame, read at full resolution);
    /// at half resolution, whether bin `(x, y)` is masked (all its pixels
    /// within the saturation margin; any of them for `HalfMax`).
    pub fn saturated_at(&self, on: &GrayFrame<'_>, x: usize, y: usize) -> bool {
        if self.half_resolution() {
            self.sat_bins[y * self.size.0 + x] == u8::MAX
        } else {
            on.at(x, y) == u8::MAX
        }
    }

    /// Whether the last pass segmented at half resolution (its `diff`,
    /// tiles and runs in bins of 2 x 2 pixels).
    pub fn half_resolution(&self) -> bool {
        self.tile == HALF_TILE
    }

    /// Pass 2: per-tile thresholds from each 3x3 tile neighbourhood, then
    /// the runs of pixels above them, saturated pixels of `on` and their
    /// surroundings left out.
    pub fn binarize(&mut self, on: &GrayFrame<'_>, params: ThresholdParams) {
        self.tile_thresholds(params);
        self.foreground_runs(on, params);
    }

    /// Each tile's threshold (`tile_thr`) from the extrema and means of its
    /// 3 x 3 tile neighbourhood; 255 for a tile whose neighbourhood is too
    /// weak to hold foreground.
    fn tile_thresholds(&mut self, params: ThresholdParams) {
        let (tx, ty) = (self.tiles_x, self.tiles_y);
        self.tile_thr.clear();
        self.tile_thr.resize(tx * ty, u8::MAX);
        // 3 x 3 neighbourhood extrema, separably: across, then down.
        self.nb_min.clear();
        self.nb_min.resize(tx * ty, u8::MAX);
        self.nb_max.clear();
        self.nb_max.resize(tx * ty, 0);
        self.nb_mean.clear();
        self.nb_mean.resize(tx * ty, u8::MAX);
        // Each pass is elementwise over whole rows of tiles (neighbours as
        // shifted slices), so that it vectorizes.
        for j in 0..ty {
            let r = j * tx..(j + 1) * tx;
            across(
                &self.tile_min[r.clone()],
                &mut self.nb_min[r.clone()],
                u8::min,
            );
            across(
                &self.tile_max[r.clone()],
                &mut self.nb_max[r.clone()],
                u8::max,
            );
            across(&self.tile_mean[r.clone()], &mut self.nb_mean[r], u8::min);
        }
        self.row_lo.resize(tx, 0);
        self.row_hi.resize(tx, 0);
        self.row_bg.resize(tx, 0);
        for j in 0..ty {
            let (a, b) = (j.saturating_sub(1), (j + 2).min(ty));
            fn row(v: &[u8], jj: usize, tx: usize) -> &[u8] {
                &v[jj * tx..(jj + 1) * tx]
            }
            self.row_lo.copy_from_slice(row(&self.nb_min, a, tx));
            self.row_hi.copy_from_slice(row(&self.nb_max, a, tx));
            self.row_bg.copy_from_slice(row(&self.nb_mean, a, tx));
            for jj in a + 1..b {
                fold(&mut self.row_lo, row(&self.nb_min, jj, tx), u8::min);
                fold(&mut self.row_hi, row(&self.nb_max, jj, tx), u8::max);
                fold(&mut self.row_bg, row(&self.nb_mean, jj, tx), u8::min);
            }
            let thr = &mut self.tile_thr[j * tx..(j + 1) * tx];
            // One length for all, and the weak tiles' 255 set by a mask,
            // not a branch, so that the loop vectorizes (with a branch the
            // compiler skips the arithmetic of weak tiles, one at a time).
            let n = thr.len().min(tx);
            let (lo, hi, bg) = (&self.row_lo[..n], &self.row_hi[..n], &self.row_bg[..n]);
            for (i, t) in thr[..n].iter_mut().enumerate() {
                let (lo, hi, bg) = (lo[i], hi[i], bg[i]);
                // Contrast and floor count from the local background (the
                // diffuse ceiling under the LEDs, or the rectified noise),
                // not from zero: a faint ring on the dark edge of the image
                // still counts, a bright, grainy background needs more.
                let floor = bg.saturating_add(params.min_value);
                let range = u16::from(hi.saturating_sub(lo));
                let mid = (u16::from(lo) + ((range * params.fraction_256) >> 8)) as u8;
                let weak = u8::from(hi.saturating_sub(bg) < params.min_contrast);
                *t = mid.max(floor) | 0u8.wrapping_sub(weak);
            }
        }
    }

    /// The foreground runs of every row against its tiles' thresholds,
    /// pixels within the saturation margin masked; `row_start` indexes
    /// them by row.
    fn foreground_runs(&mut self, on: &GrayFrame<'_>, params: ThresholdParams) {
        let (width, height) = (on.width(), on.height());
        let tx = self.tiles_x;
        let tile = self.tile;
        self.runs.clear();
        self.row_start.clear();
        let margin = usize::from(params.saturation_margin);
        let any_sat = self.saturated_px > 0;
        if any_sat {
            self.sat_last.clear();
            self.sat_last.resize(width, i32::MIN / 2);
            self.sat_near.resize(width, 0);
            for ya in 0..margin.min(height) {
                self.read_saturated(on, ya);
            }
        }
        self.bits.resize(width.div_ceil(64), 0);
        let mut active = false;
        for y in 0..height {
            let tile_row = (y / tile) * tx..(y / tile + 1) * tx;
            if y % tile == 0 {
                // A tile that holds nothing has threshold 255, which no
                // difference exceeds; a tile row holding nothing at all is
                // not read.
                active = self.tile_thr[tile_row.clone()]
                    .iter()
                    .any(|&t| t != u8::MAX);
                if active && self.half_resolution() {
                    // Half resolution: one threshold per bin.
                    self.thr_px.resize(tx * HALF_TILE, u8::MAX);
                    let thr = &self.tile_thr[tile_row.clone()];
                    for (px, &t) in self.thr_px.chunks_exact_mut(HALF_TILE).zip(thr) {
                        px.copy_from_slice(&[t; HALF_TILE]);
                    }
                }
            }
            self.row_start.push(self.runs.len() as u32);
            if any_sat && y + margin < height {
                self.read_saturated(on, y + margin);
            }
            if !active {
                continue;
            }
            let row = &self.diff[y * width..(y + 1) * width];
            if !self.half_resolution() {
                super::simd::bits_above(row, &self.tile_thr[tile_row], &mut self.bits);
            } else {
                super::simd::bits_above_each(row, &self.thr_px, &mut self.bits);
            }
            if any_sat {
                // The tile rows within `margin` of this row.
                let (r0, r1) = (
                    y.saturating_sub(margin) / tile,
                    (y + margin).min(height - 1) / tile,
                );
                if (r0..=r1).any(|j| self.tile_saturated[j * tx..(j + 1) * tx].iter().any(|&s| s)) {
                    self.mask_saturated(y, width, margin, r0, r1);
                }
            }
            push_runs(y, width, &self.bits, &mut self.runs);
        }
        self.row_start.push(self.runs.len() as u32);
    }
}

impl ThresholdScratch {
    /// Records the saturated pixels of row `y` of `on` in `sat_last`; rows
    /// of tiles without saturation are skipped unread.
    fn read_saturated(&mut self, on: &GrayFrame<'_>, y: usize) {
        let t = (y / self.tile) * self.tiles_x;
        if !self.tile_saturated[t..t + self.tiles_x].iter().any(|&s| s) {
            return;
        }
        for (last, &v) in self.sat_last.iter_mut().zip(on.row(y)) {
            if v == u8::MAX {
                *last = y as i32;
            }
        }
    }

    /// Clears the foreground bits of row `y` within `margin` of a saturated
    /// pixel.
    /// Only the columns of tiles with saturated pixels in the rows within
    /// `margin` (`r0..=r1` in tile rows) can be near one, so only they and
    /// their `margin` beside them are visited.
    fn mask_saturated(&mut self, y: usize, width: usize, margin: usize, r0: usize, r1: usize) {
        let top = y as i32 - margin as i32;
        let tx = self.tiles_x;
        let mut i = 0;
        while i < tx {
            let sat = |i: usize| (r0..=r1).any(|j| self.tile_saturated[j * tx + i]);
            if !sat(i) {
                i += 1;
                continue;
            }
            // A stretch of saturated tile columns i..e.
            let mut e = i + 1;
            while e < tx && sat(e) {
                e += 1;
            }
            let (c0, c1) = (i * self.tile, (e * self.tile).min(width));
            i = e;
            for (n, &last) in self.sat_near[c0..c1].iter_mut().zip(&self.sat_last[c0..c1]) {
                *n = u8::from(last >= top);
            }
            // Horizontal dilation by `margin`: a running count of near
            // columns in the window x - margin ..= x + margin.
            let (x0, x1) = (c0.saturating_sub(margin), (c1 + margin).min(width));
            let near = |x: usize| usize::from((c0..c1).contains(&x) && self.sat_near[x] == 1);
            let mut count = 0usize;
            for x in x0..(x0 + margin).min(width) {
                count += near(x);
            }
            for x in x0..x1 {
                if x + margin < width {
                    count += near(x + margin);
                }
                if count > 0 {
                    self.bits[x / 64] &= !(1u64 << (x % 64));
                }
                if x >= x0 + margin {
                    count -= near(x - margin);
                }
            }
        }
    }
}

/// A tile's mean rounded up, from the total of its `n` pixels (at most
/// 255); a whole tile (the common case: 64 pixels, or 16 bins at half
/// resolution) divides by a shift, not by a hardware division, which took
/// a third of the half-resolution pass's time at one a tile.
#[inline(always)]
fn ceil_mean(total: u32, n: u32) -> u8 {
    let mean = if n.is_power_of_two() {
        (total + n - 1) >> n.trailing_zeros()
    } else {
        total.div_ceil(n)
    };
    mean.min(255) as u8
}

/// `out[i] = f(v[i - 1], v[i], v[i + 1])`, over the neighbours that exist.
fn across(v: &[u8], out: &mut [u8], f: impl Fn(u8, u8) -> u8) {
    let n = v.len();
    match n {
        0 => {}
        1 => out[0] = v[0],
        _ => {
            out[0] = f(v[0], v[1]);
            out[n - 1] = f(v[n - 2], v[n - 1]);
            for (((o, &l), &c), &r) in out[1..n - 1]
                .iter_mut()
                .zip(&v[..n - 2])
                .zip(&v[1..n - 1])
                .zip(&v[2..])
            {
                *o = f(f(l, c), r);
            }
        }
    }
}

/// Appends the runs of set bits of row `y` (`width` pixels) in column
/// order. A run starts where a bit is set and the one before it is not, and
/// ends before the first clear bit after it: the changes between
/// neighbouring bits, one XOR a word, are visited set bit by set bit, so an
/// empty word costs a few instructions and a run two.
fn push_runs(y: usize, width: usize, bits: &[u64], runs: &mut Vec<Run>) {
    // The bit before the current word (the row's first pixel has a clear
    // one before it).
    let mut carry = 0u64;
    let mut x0 = 0u16;
    for (bi, &word) in bits.iter().enumerate() {
        let base = bi * 64;
        if base >= width {
            break;
        }
        let len = (width - base).min(64);
        let word = if len == 64 {
            word
        } else {
            word & ((1u64 << len) - 1)
        };
        let mut changes = word ^ ((word << 1) | carry);
        while changes != 0 {
            let pos = changes.trailing_zeros() as usize;
            changes &= changes - 1;
            if (word >> pos) & 1 == 1 {
                x0 = (base + pos) as u16;
            } else {
                runs.push(Run {
                    y: y as u16,
                    x0,
                    x1: (base + pos - 1) as u16,
                });
            }
        }
        // A partial last word was masked, so a run reaching the row's end
        // closed at its first masked bit above.
        carry = word >> 63;
    }
    if carry == 1 {
        runs.push(Run {
            y: y as u16,
            x0,
            x1: (width - 1) as u16,
        });
    }
}

/// `out[i] = f(v[i], v[i + step])` where both exist (`out[i]` as it was
/// elsewhere); elementwise over shifted slices, so that it vectorizes.
#[inline(always)]
fn fold_shifted<T: Copy>(v: &[T], out: &mut [T], step: usize, f: impl Fn(T, T) -> T) {
    let Some(n) = v.len().checked_sub(step) else {
        return;
    };
    for ((o, &a), &b) in out[..n].iter_mut().zip(&v[..n]).zip(&v[step..]) {
        *o = f(a, b);
    }
}

/// `acc[i] = f(acc[i], v[i])`.
fn fold(acc: &mut [u8], v: &[u8], f: impl Fn(u8, u8) -> u8) {
    for (a, &b) in acc.iter_mut().zip(v) {
        *a = f(*a, b);
    }
}

/// `out[x] = d[x-1] + d[x] + d[x+1]`, the ends repeated.
#[inline(always)]
fn horizontal_sum3(d: &[u8], out: &mut [u16]) {
    let n = d.len();
    if n < 2 {
        if let (Some(o), Some(&v)) = (out.first_mut(), d.first()) {
            *o = 3 * u16::from(v);
        }
        return;
    }
    for (((o, &l), &c), &r) in out[1..n - 1]
        .iter_mut()
        .zip(&d[..n - 2])
        .zip(&d[1..n - 1])
        .zip(&d[2..])
    {
        *o = u16::from(l) + u16::from(c) + u16::from(r);
    }
    out[0] = 2 * u16::from(d[0]) + u16::from(d[1]);
    out[n - 1] = u16::from(d[n - 2]) + 2 * u16::from(d[n - 1]);
}

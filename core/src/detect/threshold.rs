//! Difference and local threshold: one pass builds the (on - off) image and
//! per-tile minima and maxima, a second turns the pixels above their tile's
//! threshold into horizontal runs.
//!
//! Thresholds are local (tiles of `TILE` pixels, each judged with its eight
//! neighbours) because the LEDs light the centre of the image far more than
//! its edge. Tiles without enough contrast hold nothing, and rows of tiles
//! that all hold nothing are not read at all.

use super::frame::GrayFrame;
use super::simd::BinColumns;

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

    /// Pass 1 at half resolution, one sweep over the frames: each 2 x 2 bin
    /// of pixels becomes one pixel of `diff`, the mean of its `on - off`
    /// (each clamped at 0) rounded to nearest (a last row or column of an
    /// odd size repeats itself), with the tile extrema and means over
    /// `HALF_TILE` x `HALF_TILE` bins (the frame's `TILE` x `TILE` pixels)
    /// and the saturated pixels found at full resolution, their margin of
    /// `margin_px` kept in pixels: a bin all of whose pixels lie within it
    /// is marked in `sat_bins` (binarize with no margin in bins), a bin
    /// partly within it becomes the mean of its other pixels, and the
    /// tiles of the saturated pixels and of the marked bins are flagged in
    /// `tile_saturated`. No smoothing: the bin mean halves
    /// the noise as the 3 x 3 box cuts it by three. Returns the number of
    /// saturated pixels of the LED-on frame.
    pub fn difference_half(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        margin_px: u8,
    ) -> usize {
        let saturated = self.difference_half_any(on, off, usize::from(margin_px));
        self.remean_masked_bins(on, off);
        saturated
    }

    /// [`Self::difference_half`]'s pass by the fastest kernel this CPU has.
    fn difference_half_any(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        margin: usize,
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = super::simd::Avx2::detect() {
            // SAFETY: the CPU has AVX2: `avx2` exists.
            #[allow(unsafe_code)]
            return unsafe { self.difference_half_avx2(avx2, on, off, margin) };
        }
        self.difference_half_pass(on, margin, |r0, r1, out, cols| {
            super::simd::pool_tail(
                on.row(r0),
                off.row(r0),
                on.row(r1),
                off.row(r1),
                out,
                cols,
                0,
            )
        })
    }

    /// Each bin partly within the saturation margin becomes the mean of
    /// its pixels outside it (rounded to nearest, as the pool rounds): a
    /// bin is left out of the foreground only when all its pixels are, so
    /// the masked area is the full-resolution margin's, to the pixel, and
    /// a ring beside a lamp keeps its pixels beyond the margin. The tile
    /// statistics keep the pooled values, as at full resolution they keep
    /// every pixel.
    fn remean_masked_bins(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>) {
        let (w, h) = (on.width(), on.height());
        let w2 = self.size.0;
        for &y2 in &self.sat_rows {
            let rows = [2 * y2, (2 * y2 + 1).min(h - 1)];
            for x2 in 0..w2 {
                let mask = self.sat_mask[y2 * w2 + x2];
                if mask == 0 || self.sat_bins[y2 * w2 + x2] == u8::MAX {
                    continue;
                }
                let cols = [2 * x2, (2 * x2 + 1).min(w - 1)];
                let (mut sum, mut count) = (0u32, 0u32);
                for (j, &y) in rows.iter().enumerate() {
                    for (i, &x) in cols.iter().enumerate() {
                        // A clamped pixel has its original's bit.
                        let bit = 2 * (y - 2 * y2) + (x - 2 * x2);
                        debug_assert!(i + 2 * j >= bit);
                        if mask & (1 << bit) == 0 {
                            sum += u32::from(on.at(x, y).saturating_sub(off.at(x, y)));
                            count += 1;
                        }
                    }
                }
                // A clamped edge pixel counts twice, as in the pool.
                self.diff[y2 * w2 + x2] = ((sum + count / 2) / count.max(1)) as u8;
            }
        }
    }

    /// [`Self::difference_half`] of variant 2 (`Segmentation::HalfMax`):
    /// the full-resolution difference smoothed by the 3 x 3 box as in
    /// [`Self::difference`], then each bin the greatest of its four
    /// smoothed pixels (a thin frame keeps its peak), with the same tiles
    /// and saturation flags as [`Self::difference_half`].
    pub fn difference_half_max(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        margin_px: u8,
    ) -> usize {
        let saturated = self.difference(on, off, true);
        // The smoothed image moves aside; the bins go to the other buffer.
        let full = std::mem::take(&mut self.diff);
        self.diff = std::mem::take(&mut self.spare);
        let w = on.width();
        let pool = |r0: usize, r1: usize, out: &mut [u8], cols: &mut BinColumns<'_>| {
            let (s0, s1) = (&full[r0 * w..(r0 + 1) * w], &full[r1 * w..(r1 + 1) * w]);
            let pairs = s0.chunks(2).zip(s1.chunks(2));
            for (b, (o, (p, q))) in out.iter_mut().zip(pairs).enumerate() {
                *o = p.iter().chain(q).fold(0, |m, &v| m.max(v));
                cols.fold(b, *o);
            }
            let top = |r: usize| on.row(r).iter().fold(0u8, |m, &v| m.max(v));
            top(r0).max(top(r1))
        };
        self.difference_half_pass(on, usize::from(margin_px), pool);
        // A bin's maximum would carry a masked pixel's smoothed value (the
        // lamp's 255 within its 3 x 3 box): here any pixel within the
        // margin masks the whole bin.
        let w2 = self.size.0;
        for &y2 in &self.sat_rows {
            let row = y2 * w2..(y2 + 1) * w2;
            for (bin, &mask) in self.sat_bins[row.clone()]
                .iter_mut()
                .zip(&self.sat_mask[row])
            {
                if mask != 0 {
                    *bin = u8::MAX;
                }
            }
        }
        self.spare = full;
        self.saturated_px = saturated;
        saturated
    }

    /// [`Self::difference_half`] compiled for AVX2 (its folds then take 32
    /// bins a step), its bins and their column folds by `simd`'s pooling
    /// kernel.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn difference_half_avx2(
        &mut self,
        avx2: super::simd::Avx2,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        margin: usize,
    ) -> usize {
        self.difference_half_pass(on, margin, |r0, r1, out, cols| {
            avx2.pool_rows(on.row(r0), off.row(r0), on.row(r1), off.row(r1), out, cols)
        })
    }

    /// [`Self::difference_half`], inlined into the caller so that its loops
    /// are compiled for the caller's instruction set; `pool(r0, r1, out,
    /// cols)` makes one row of bins from rows `r0` and `r1` (as
    /// [`super::simd::pool_tail`]), folds them into the tile row's columns
    /// `cols`, and returns their brightest LED-on
    /// pixel; `margin` is the saturation margin in pixels.
    #[inline(always)]
    fn difference_half_pass(
        &mut self,
        on: &GrayFrame<'_>,
        margin: usize,
        pool: impl Fn(usize, usize, &mut [u8], &mut BinColumns<'_>) -> u8,
    ) -> usize {
        let (w, h) = (on.width(), on.height());
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        self.tile = HALF_TILE;
        let (tx, ty) = (w2.div_ceil(HALF_TILE), h2.div_ceil(HALF_TILE));
        (self.tiles_x, self.tiles_y) = (tx, ty);
        self.diff.resize(w2 * h2, 0);
        // Only the rows of bins marked last time need clearing.
        if self.size != (w2, h2) || self.sat_bins.len() != w2 * h2 {
            self.sat_bins.clear();
            self.sat_bins.resize(w2 * h2, 0);
            self.sat_mask.clear();
            self.sat_mask.resize(w2 * h2, 0);
            self.sat_rows.clear();
        }
        self.size = (w2, h2);
        for &y2 in &self.sat_rows {
            self.sat_bins[y2 * w2..(y2 + 1) * w2].fill(0);
            self.sat_mask[y2 * w2..(y2 + 1) * w2].fill(0);
        }
        self.sat_rows.clear();
        self.tile_min.resize(tx * ty, 0);
        self.tile_max.resize(tx * ty, 0);
        self.tile_mean.resize(tx * ty, 0);
        self.tile_saturated.clear();
        self.tile_saturated.resize(tx * ty, false);
        self.row_min.clear();
        self.row_min.resize(w2, u8::MAX);
        self.row_max.clear();
        self.row_max.resize(w2, 0);
        self.row_sum.clear();
        self.row_sum.resize(w2, 0);
        let mut saturated = 0usize;
        for y2 in 0..h2 {
            let (r0, r1) = (2 * y2, (2 * y2 + 1).min(h - 1));
            let (a0, a1) = (on.row(r0), on.row(r1));
            let out = &mut self.diff[y2 * w2..(y2 + 1) * w2];
            // The bins and, in the same sweep, the tile row's column-wise
            // extrema and sums (at most HALF_TILE rows of 255: 16 bits).
            let mut cols = BinColumns {
                min: &mut self.row_min,
                max: &mut self.row_max,
                sum: &mut self.row_sum,
            };
            if pool(r0, r1, out, &mut cols) == u8::MAX {
                saturated += self.flag_saturated_half(r0, a0, h, margin);
                if r1 != r0 {
                    saturated += self.flag_saturated_half(r1, a1, h, margin);
                }
            }
            if (y2 + 1) % HALF_TILE == 0 || y2 + 1 == h2 {
                let t0 = (y2 / HALF_TILE) * tx;
                let rows = (y2 % HALF_TILE + 1) as u32;
                self.reduce_half_tiles(t0, rows);
                self.row_min.fill(u8::MAX);
                self.row_max.fill(0);
                self.row_sum.fill(0);
            }
        }
        self.saturated_px = saturated;
        saturated
    }

    /// The half-resolution pass's tile row from `t0` on: its column-wise
    /// extrema and sums (`rows` rows of them) reduced to one value per tile
    /// of `HALF_TILE` columns. Neighbouring columns are folded by two
    /// elementwise passes over shifted slices (pairs, then fours), which
    /// vectorize, and each tile's value is then read at its first column.
    #[inline(always)]
    fn reduce_half_tiles(&mut self, t0: usize, rows: u32) {
        let w2 = self.row_min.len();
        let tx = self.tiles_x;
        for v in [
            &mut self.pair_min,
            &mut self.four_min,
            &mut self.pair_max,
            &mut self.four_max,
        ] {
            v.resize(w2, 0);
        }
        self.pair_sum.resize(w2, 0);
        self.four_sum.resize(w2, 0);
        fold_shifted(&self.row_min, &mut self.pair_min, 1, u8::min);
        fold_shifted(&self.pair_min, &mut self.four_min, 2, u8::min);
        fold_shifted(&self.row_max, &mut self.pair_max, 1, u8::max);
        fold_shifted(&self.pair_max, &mut self.four_max, 2, u8::max);
        fold_shifted(&self.row_sum, &mut self.pair_sum, 1, |a, b| a + b);
        fold_shifted(&self.pair_sum, &mut self.four_sum, 2, |a, b| a + b);
        let whole = w2 / HALF_TILE;
        let (tiles, n) = (t0..t0 + whole, rows * HALF_TILE as u32);
        // Each tile's value at its first column, by zipped iterators (no
        // bounds check a tile).
        let firsts = |v: &[u8], out: &mut [u8]| {
            for (t, &first) in out.iter_mut().zip(v.iter().step_by(HALF_TILE)) {
                *t = first;
            }
        };
        firsts(&self.four_min, &mut self.tile_min[tiles.clone()]);
        firsts(&self.four_max, &mut self.tile_max[tiles.clone()]);
        let sums = self.four_sum.iter().step_by(HALF_TILE).take(whole);
        for (t, &total) in self.tile_mean[tiles].iter_mut().zip(sums) {
            *t = ceil_mean(u32::from(total), n);
        }
        if whole < tx {
            self.reduce_narrow_tile(t0 + whole, whole * HALF_TILE..w2, rows);
        }
    }

    /// Tile `t` from the tile row's column-wise extrema and sums over
    /// columns `c` (`rows` rows of them), column by column: a row's last,
    /// narrower tile.
    fn reduce_narrow_tile(&mut self, t: usize, c: std::ops::Range<usize>, rows: u32) {
        self.tile_min[t] = self.row_min[c.clone()]
            .iter()
            .fold(u8::MAX, |m, &v| m.min(v));
        self.tile_max[t] = self.row_max[c.clone()].iter().fold(0, |m, &v| m.max(v));
        let n = rows * c.len() as u32;
        let total: u32 = self.row_sum[c].iter().map(|&v| u32::from(v)).sum();
        self.tile_mean[t] = ceil_mean(total, n);
    }

    /// Marks the bins (in `sat_bins`) and tiles near the saturated pixels
    /// of full-resolution LED-on row `r` (`a`) of a frame `h` rows high;
    /// their count. Each bin records in `sat_mask` which of its pixels lie
    /// within `margin` pixels (Chebyshev) of a saturated pixel, and is marked in
    /// `sat_bins` when all of them do: the full-resolution margin, to the
    /// pixel (a margin of whole bins around each saturated pixel's bin
    /// would mask six pixels for one, a ring's side beside a lamp). The
    /// tiles of the saturated pixels and of the marked bins are flagged.
    /// The row's saturated pixels become bits first (one
    /// compare per 32 pixels, as the foreground bits), are dilated along
    /// the row a pixel a step, and mark the bin rows within the margin.
    #[inline(always)]
    fn flag_saturated_half(&mut self, r: usize, a: &[u8], h: usize, margin: usize) -> usize {
        let w2 = self.size.0;
        self.sat_thr.resize(a.len().div_ceil(TILE), u8::MAX - 1);
        self.sat_bits.resize(a.len().div_ceil(64), 0);
        super::simd::bits_above(a, &self.sat_thr, &mut self.sat_bits);
        let count: usize = self.sat_bits.iter().map(|w| w.count_ones() as usize).sum();
        if count == 0 {
            return 0;
        }
        // The tiles holding the saturated pixels themselves (whatever the
        // margin: `near_saturation` looks for them).
        let t_row = (r / TILE) * self.tiles_x;
        for (k, &word) in self.sat_bits.iter().enumerate() {
            for t in (0..8).filter(|t| (word >> (8 * t)) & 0xff != 0) {
                self.tile_saturated[t_row + k * 8 + t] = true;
            }
        }
        let words = self.sat_bits.len();
        self.sat_dil.clear();
        self.sat_dil.extend_from_slice(&self.sat_bits);
        for _ in 0..margin {
            // Each word with its neighbours' adjacent bits, as they were
            // before this step.
            let mut below = 0u64;
            for k in 0..words {
                let word = self.sat_dil[k];
                let above = if k + 1 < words {
                    self.sat_dil[k + 1] & 1
                } else {
                    0
                };
                self.sat_dil[k] = word | (word << 1) | below | (word >> 1) | (above << 63);
                below = word >> 63;
            }
        }
        // No bit for a pixel beyond the row's end.
        let w = a.len();
        if w % 64 != 0 {
            self.sat_dil[words - 1] &= (1u64 << (w % 64)) - 1;
        }
        let tx = self.tiles_x;
        for y in r.saturating_sub(margin)..=(r + margin).min(h - 1) {
            let y2 = y / 2;
            // Rows come in order, so a row is recorded once.
            if self.sat_rows.last().is_none_or(|&l| l < y2) {
                self.sat_rows.push(y2);
            }
            // The bin's pixels: bit 2 j + i for pixel (2 x2 + i, 2 y2 + j);
            // a last odd row or column is its bin's only one.
            let (row_bit, full_rows) = (2 * (y % 2), if 2 * y2 + 1 < h { 0b11 } else { 0b01 });
            let bins = &mut self.sat_bins[y2 * w2..(y2 + 1) * w2];
            let masks = &mut self.sat_mask[y2 * w2..(y2 + 1) * w2];
            let t0 = (y2 / HALF_TILE) * tx;
            for (k, &word) in self.sat_dil.iter().enumerate() {
                let mut bits = word;
                while bits != 0 {
                    let x = k * 64 + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let x2 = x / 2;
                    masks[x2] |= 1 << (row_bit + x % 2);
                    let cols = if 2 * x2 + 1 < w { 0b11 } else { 0b01 };
                    let full = if full_rows == 0b11 {
                        cols | (cols << 2)
                    } else {
                        cols
                    };
                    if masks[x2] == full {
                        bins[x2] = u8::MAX;
                        self.tile_saturated[t0 + x2 / HALF_TILE] = true;
                    }
                }
            }
        }
        count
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

    /// [`Self::difference`] by the fastest pass this CPU has.
    fn difference_any(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>, smooth: bool) -> usize {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = super::simd::Avx2::detect() {
            if smooth {
                return self.difference_smooth_avx2(avx2, on, off);
            }
            // SAFETY: the CPU has AVX2: `avx2` exists.
            #[allow(unsafe_code)]
            return unsafe { self.difference_avx2(on, off, smooth) };
        }
        self.difference_pass(on, off, smooth)
    }

    /// [`Self::difference`] compiled for AVX2: the same arithmetic with
    /// twice the lanes.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn difference_avx2(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>, smooth: bool) -> usize {
        self.difference_pass(on, off, smooth)
    }

    /// [`Self::difference`] with smoothing, by the hand-written AVX2 kernels
    /// of `simd`: a tile row at a time, its rows' raw differences (and the
    /// rows just above and below) in a ring of padded rows, then the
    /// smoothed tile row with its tiles' extrema and sums in one kernel
    /// call. The same arithmetic as [`Self::difference_pass`], bit for bit.
    #[cfg(target_arch = "x86_64")]
    fn difference_smooth_avx2(
        &mut self,
        avx2: super::simd::Avx2,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
    ) -> usize {
        /// Rows in the ring: a tile row needs the ten from the one above it
        /// to the one below, and a power of two makes the slot a mask.
        const RING: usize = 16;
        let (w, h) = (on.width(), on.height());
        let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        (self.tiles_x, self.tiles_y) = (tx, ty);
        // Every tile's extrema and mean, and every pixel, are written below.
        self.diff.resize(w * h, 0);
        self.tile_min.resize(tx * ty, 0);
        self.tile_max.resize(tx * ty, 0);
        self.tile_mean.resize(tx * ty, 0);
        self.tile_saturated.clear();
        self.tile_saturated.resize(tx * ty, false);
        self.red_u16.resize(tx, 0);
        let lp = super::simd::padded_len(w);
        self.ring.resize(RING * lp, 0);
        let slot = |y: usize| (y % RING) * lp..(y % RING + 1) * lp;
        let mut saturated = 0usize;
        // The first row whose difference is not in the ring yet.
        let mut next = 0;
        for j in 0..ty {
            let (y0, y1) = (j * TILE, ((j + 1) * TILE).min(h));
            // Rows y0 - 1 ..= y1, the frame's first and last standing in
            // outside it.
            let row_at = |k: usize| (y0 + k).saturating_sub(1).min(h - 1);
            while next <= row_at(y1 - y0 + 1) {
                let top =
                    avx2.difference_row(on.row(next), off.row(next), &mut self.ring[slot(next)]);
                if top == u8::MAX {
                    saturated += self.flag_saturated(next, on.row(next));
                }
                next += 1;
            }
            let mut rows: [&[u8]; TILE + 2] = [&[]; TILE + 2];
            for (k, r) in rows[..y1 - y0 + 2].iter_mut().enumerate() {
                *r = &self.ring[slot(row_at(k))];
            }
            let t = j * tx..(j + 1) * tx;
            avx2.smooth_tile_row(
                &rows[..y1 - y0 + 2],
                w,
                &mut self.diff[y0 * w..y1 * w],
                &mut self.tile_min[t.clone()],
                &mut self.tile_max[t.clone()],
                &mut self.red_u16,
            );
            // Means rounded up, as `reduce_tiles` has them.
            let rows = y1 - y0;
            let (means, sums) = (&mut self.tile_mean[t], &self.red_u16[..tx]);
            for (i, (m, &total)) in means.iter_mut().zip(sums).enumerate() {
                let n = (rows * (w - i * TILE).min(TILE)) as u32;
                *m = ceil_mean(u32::from(total), n);
            }
        }
        saturated
    }

    /// [`Self::difference`], inlined into the caller so that its loops are
    /// compiled for the caller's instruction set.
    #[inline(always)]
    fn difference_pass(&mut self, on: &GrayFrame<'_>, off: &GrayFrame<'_>, smooth: bool) -> usize {
        let (w, h) = (on.width(), on.height());
        self.tiles_x = w.div_ceil(TILE);
        self.tiles_y = h.div_ceil(TILE);
        let tiles = self.tiles_x * self.tiles_y;
        self.diff.resize(w * h, 0);
        self.tile_min.clear();
        self.tile_min.resize(tiles, u8::MAX);
        self.tile_max.clear();
        self.tile_max.resize(tiles, 0);
        self.tile_saturated.clear();
        self.tile_saturated.resize(tiles, false);
        self.row_min.clear();
        self.row_min.resize(w, u8::MAX);
        self.row_max.clear();
        self.row_max.resize(w, 0);
        self.row_sum.clear();
        self.row_sum.resize(w, 0);
        self.red_u16.resize(w / TILE, 0);
        self.tile_mean.clear();
        self.tile_mean.resize(tiles, 0);
        self.raw.resize(w, 0);
        self.hsum.resize(3 * w, 0);
        let mut saturated = 0usize;
        for y in 0..h {
            let (a, b) = (on.row(y), off.row(y));
            if !smooth {
                if a.iter().fold(0u8, |m, &v| m.max(v)) == u8::MAX {
                    saturated += self.flag_saturated(y, a);
                }
                let out = &mut self.diff[y * w..(y + 1) * w];
                for ((o, &p), &q) in out.iter_mut().zip(a).zip(b) {
                    *o = p.saturating_sub(q);
                }
                self.extrema_row(y, w, h);
                continue;
            }
            // The difference and the row's brightest LED-on pixel, in one
            // loop.
            let mut top = 0u8;
            for ((o, &p), &q) in self.raw.iter_mut().zip(a).zip(b) {
                *o = p.saturating_sub(q);
                top = top.max(p);
            }
            if top == u8::MAX {
                saturated += self.flag_saturated(y, a);
            }
            let slot = y % 3;
            horizontal_sum3(&self.raw, &mut self.hsum[slot * w..(slot + 1) * w]);
            if y == 0 {
                continue;
            }
            // Row y - 1 now has both neighbours (row -1 repeats row 0).
            self.smooth_row(y - 1, w, h);
        }
        if smooth {
            self.smooth_row(h - 1, w, h);
        }
        saturated
    }

    /// Marks the tiles of row `y` holding saturated pixels; their count.
    #[inline(always)]
    fn flag_saturated(&mut self, y: usize, a: &[u8]) -> usize {
        let t0 = (y / TILE) * self.tiles_x;
        let mut count = 0;
        let sats = &mut self.tile_saturated[t0..t0 + self.tiles_x];
        for (src, sat) in a.chunks(TILE).zip(sats.iter_mut()) {
            let s = src.iter().filter(|&&v| v == u8::MAX).count();
            if s > 0 {
                *sat = true;
                count += s;
            }
        }
        count
    }

    /// Writes smoothed row `y` from the ring of horizontal sums and folds
    /// it into its tile row's extrema and sums in the same loop; the last
    /// row of a tile row reduces them to one value per tile.
    #[inline(always)]
    fn smooth_row(&mut self, y: usize, w: usize, h: usize) {
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let ring = |r: usize| (r % 3) * w;
        let (i0, i1, i2) = (ring(up), ring(y), ring(down));
        let out = &mut self.diff[y * w..(y + 1) * w];
        let hs = &self.hsum;
        let (p, q, r) = (&hs[i0..i0 + w], &hs[i1..i1 + w], &hs[i2..i2 + w]);
        let (mn, mx, sm) = (
            &mut self.row_min[..w],
            &mut self.row_max[..w],
            &mut self.row_sum[..w],
        );
        for x in 0..w {
            // (p + q + r) / 9 in fixed point: the sum fits 16 bits, so the
            // product's high half is one 16-bit multiply.
            let sum = p[x] + q[x] + r[x];
            let v = ((u32::from(sum) * 7282) >> 16) as u16 as u8;
            out[x] = v;
            mn[x] = mn[x].min(v);
            mx[x] = mx[x].max(v);
            // At most TILE rows of 255: fits 16 bits.
            sm[x] += u16::from(v);
        }
        self.reduce_tiles(y, h);
    }

    /// Folds row `y` of the difference into its tile row's extrema; the
    /// last row of a tile row reduces them to one value per tile.
    #[inline(always)]
    fn extrema_row(&mut self, y: usize, w: usize, h: usize) {
        let d = &self.diff[y * w..(y + 1) * w];
        for ((mn, mx), &v) in self.row_min.iter_mut().zip(self.row_max.iter_mut()).zip(d) {
            *mn = (*mn).min(v);
            *mx = (*mx).max(v);
        }
        // At most TILE rows of 255: fits 16 bits. A loop of its own, so
        // that both vectorize.
        for (sm, &v) in self.row_sum.iter_mut().zip(d) {
            *sm += u16::from(v);
        }
        self.reduce_tiles(y, h);
    }

    /// After row `y` of a tile row's last row: the tile row's column-wise
    /// extrema and sums reduced to one value per tile, and reset. The
    /// reduction over each tile's `TILE` columns is three elementwise passes
    /// over shifted slices (pairs, fours, eights), which vectorize; a last
    /// tile narrower than `TILE` is folded on its own.
    #[inline(always)]
    fn reduce_tiles(&mut self, y: usize, h: usize) {
        if (y + 1) % TILE == 0 || y + 1 == h {
            let t0 = (y / TILE) * self.tiles_x;
            let rows = (y % TILE + 1) as u32;
            let w = self.row_min.len();
            let full = super::simd::reduce_tiles(
                &self.row_min,
                &self.row_max,
                &self.row_sum,
                &mut self.tile_min[t0..t0 + w / TILE],
                &mut self.tile_max[t0..t0 + w / TILE],
                &mut self.red_u16,
            );
            let n = rows * TILE as u32;
            for (t, &total) in self.tile_mean[t0..t0 + full].iter_mut().zip(&self.red_u16) {
                *t = ceil_mean(u32::from(total), n);
            }
            if full * TILE < w {
                self.reduce_narrow_tile(t0 + full, full * TILE..w, rows);
            }
            self.row_min.fill(u8::MAX);
            self.row_max.fill(0);
            self.row_sum.fill(0);
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_frames_give_no_runs() {
        let img: Vec<u8> = (0..64 * 48).map(|i| (i * 7 % 251) as u8).collect();
        let f = GrayFrame::packed(&img, 64, 48).unwrap();
        let mut s = ThresholdScratch::default();
        s.difference(&f, &f, true);
        s.binarize(
            &f,
            ThresholdParams {
                min_contrast: 16,
                min_value: 8,
                fraction_256: 128,
                saturation_margin: 2,
            },
        );
        assert!(s.diff.iter().all(|&d| d == 0));
        assert!(s.runs.is_empty());
    }

    /// 48 x 24 frames: a bright bar (rows 10..13, columns 5..30) whose
    /// right end meets a saturated block (rows 6..18, columns 30..40) on a
    /// dim ground, and the LED-off frame (the ground alone).
    fn bar_and_block() -> (usize, usize, Vec<u8>, Vec<u8>) {
        let (w, h) = (48, 24);
        let off = vec![10u8; w * h];
        let mut on = off.clone();
        for y in 10..13 {
            for x in 5..30 {
                on[y * w + x] = 200;
            }
        }
        for y in 6..18 {
            for x in 30..40 {
                on[y * w + x] = 255;
            }
        }
        (w, h, on, off)
    }

    #[test]
    fn pixels_next_to_saturation_are_not_foreground() {
        // A bright bar whose right end meets a saturated block (a lamp whose
        // LED-off image moved away, so the difference is high there too).
        let (w, h, on, off) = bar_and_block();
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        let mut s = ThresholdScratch::default();
        assert_eq!(s.difference(&fon, &foff, false), 120);
        let params = |margin| ThresholdParams {
            min_contrast: 16,
            min_value: 8,
            fraction_256: 128,
            saturation_margin: margin,
        };
        s.binarize(&fon, params(2));
        // The bar stops two pixels short of the block; nothing saturated
        // and nothing within two pixels of it (rows 4..20) is kept.
        assert_eq!(
            s.runs,
            (10..13)
                .map(|y| Run { y, x0: 5, x1: 27 })
                .collect::<Vec<_>>()
        );
        // Without a margin only the saturated pixels themselves go.
        s.binarize(&fon, params(0));
        assert_eq!(
            s.runs,
            (10..13)
                .map(|y| Run { y, x0: 5, x1: 29 })
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn tile_extrema_and_means_match_a_plain_fold() {
        // Widths and heights that are and are not whole tiles; both the
        // smoothed and the raw difference.
        for (w, h) in [(64usize, 48usize), (61, 37), (7, 9), (8, 8), (130, 17)] {
            let on: Vec<u8> = (0..w * h).map(|i| ((i * 37 + i / 7) % 256) as u8).collect();
            let off: Vec<u8> = (0..w * h).map(|i| ((i * 11) % 97) as u8).collect();
            let (fon, foff) = (
                GrayFrame::packed(&on, w, h).unwrap(),
                GrayFrame::packed(&off, w, h).unwrap(),
            );
            for smooth in [false, true] {
                let mut s = ThresholdScratch::default();
                s.difference(&fon, &foff, smooth);
                for ty in 0..s.tiles_y {
                    for tx in 0..s.tiles_x {
                        let ys = ty * TILE..((ty + 1) * TILE).min(h);
                        let xs = tx * TILE..((tx + 1) * TILE).min(w);
                        let px: Vec<u8> = ys
                            .flat_map(|y| xs.clone().map(move |x| (y, x)))
                            .map(|(y, x)| s.diff[y * w + x])
                            .collect();
                        let t = ty * s.tiles_x + tx;
                        let total: u32 = px.iter().map(|&v| u32::from(v)).sum();
                        assert_eq!(s.tile_min[t], *px.iter().min().unwrap(), "{w}x{h} {t}");
                        assert_eq!(s.tile_max[t], *px.iter().max().unwrap(), "{w}x{h} {t}");
                        assert_eq!(
                            u32::from(s.tile_mean[t]),
                            total.div_ceil(px.len() as u32).min(255),
                            "{w}x{h} {t}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_half_pass_bins_tiles_and_saturation_match_a_plain_fold() {
        for (w, h) in [
            (64usize, 48usize),
            (61, 37),
            (7, 9),
            (8, 8),
            (130, 17),
            (1, 1),
        ] {
            let on: Vec<u8> = (0..w * h)
                .map(|i| {
                    if i % 29 == 3 {
                        255
                    } else {
                        ((i * 37 + i / 7) % 256) as u8
                    }
                })
                .collect();
            let off: Vec<u8> = (0..w * h).map(|i| ((i * 11) % 97) as u8).collect();
            let (fon, foff) = (
                GrayFrame::packed(&on, w, h).unwrap(),
                GrayFrame::packed(&off, w, h).unwrap(),
            );
            let mut s = ThresholdScratch::default();
            for margin in [1u8, 0, 2] {
                let m = usize::from(margin);
                let sat = s.difference_half(&fon, &foff, margin);
                assert_eq!(sat, on.iter().filter(|&&v| v == 255).count(), "{w}x{h}");
                // Within the margin (Chebyshev) of a saturated pixel.
                let near = |x: usize, y: usize| {
                    (y.saturating_sub(m)..=(y + m).min(h - 1)).any(|sy| {
                        (x.saturating_sub(m)..=(x + m).min(w - 1)).any(|sx| on[sy * w + sx] == 255)
                    })
                };
                let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
                assert_eq!(s.size, (w2, h2));
                // The bins as pooled, before the masked pixels are left out.
                let mut pooled = vec![0u8; w2 * h2];
                assert_eq!((s.tiles_x, s.tiles_y), (w.div_ceil(TILE), h.div_ceil(TILE)));
                for y2 in 0..h2 {
                    for x2 in 0..w2 {
                        let px = |x: usize, y: usize| (x.min(w - 1), y.min(h - 1));
                        let bin = [
                            px(2 * x2, 2 * y2),
                            px(2 * x2 + 1, 2 * y2),
                            px(2 * x2, 2 * y2 + 1),
                            px(2 * x2 + 1, 2 * y2 + 1),
                        ];
                        let d = |&(x, y): &(usize, usize)| {
                            u32::from(on[y * w + x].saturating_sub(off[y * w + x]))
                        };
                        let sum: u32 = bin.iter().map(d).sum();
                        pooled[y2 * w2 + x2] = ((sum + 2) / 4) as u8;
                        // A partly masked bin: the mean of its other pixels (a
                        // clamped pixel counted as often as it appears).
                        let outside: Vec<u32> =
                            bin.iter().filter(|&&(x, y)| !near(x, y)).map(d).collect();
                        let n = outside.len() as u32;
                        let expected = if n == 0 || n == 4 {
                            (sum + 2) / 4
                        } else {
                            (outside.iter().sum::<u32>() + n / 2) / n
                        };
                        assert_eq!(
                            u32::from(s.diff[y2 * w2 + x2]),
                            expected,
                            "{w}x{h} margin {m} bin {x2},{y2}"
                        );
                        let saturated = bin.iter().all(|&(x, y)| near(x, y));
                        assert_eq!(
                            s.saturated_at(&fon, x2, y2),
                            saturated,
                            "{w}x{h} margin {m} bin {x2},{y2}"
                        );
                    }
                }
                for ty in 0..s.tiles_y {
                    for tx in 0..s.tiles_x {
                        let ys = ty * HALF_TILE..((ty + 1) * HALF_TILE).min(h2);
                        let xs = tx * HALF_TILE..((tx + 1) * HALF_TILE).min(w2);
                        let px: Vec<u8> = ys
                            .flat_map(|y| xs.clone().map(move |x| (y, x)))
                            .map(|(y, x)| pooled[y * w2 + x])
                            .collect();
                        let t = ty * s.tiles_x + tx;
                        let total: u32 = px.iter().map(|&v| u32::from(v)).sum();
                        assert_eq!(s.tile_min[t], *px.iter().min().unwrap(), "{w}x{h} {t}");
                        assert_eq!(s.tile_max[t], *px.iter().max().unwrap(), "{w}x{h} {t}");
                        assert_eq!(
                            u32::from(s.tile_mean[t]),
                            total.div_ceil(px.len() as u32),
                            "{w}x{h} {t}"
                        );
                        // A saturated pixel in the tile, or a masked bin.
                        let pixel = (ty * TILE..((ty + 1) * TILE).min(h)).any(|y| {
                            (tx * TILE..((tx + 1) * TILE).min(w)).any(|x| on[y * w + x] == 255)
                        });
                        let bin = (ty * HALF_TILE..((ty + 1) * HALF_TILE).min(h2)).any(|y2| {
                            (tx * HALF_TILE..((tx + 1) * HALF_TILE).min(w2))
                                .any(|x2| s.saturated_at(&fon, x2, y2))
                        });
                        let any_sat = pixel || bin;
                        assert_eq!(s.tile_saturated[t], any_sat, "{w}x{h} margin {m} {t}");
                    }
                }
            }
        }
    }

    #[test]
    fn half_resolution_saturation_margin_is_in_pixels() {
        // The bar and block of `pixels_next_to_saturation_are_not_foreground`
        // at half resolution. Only bin row 5 (rows 10 and 11) is all bar:
        // bin row 6 holds one bar row and bin 2 one bar column, so their
        // mean, 95, is half the bar's and not above the threshold (95,
        // halfway up). The bar is bins 3..=14 (columns 6..30), the block
        // (columns 30..40) bins 15..=19.
        let (w, h, on, off) = bar_and_block();
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        let mut s = ThresholdScratch::default();
        let params = ThresholdParams {
            min_contrast: 16,
            min_value: 8,
            fraction_256: 128,
            saturation_margin: 0,
        };
        // The margin is in pixels: a bin goes only when all its pixels lie
        // within it, and a bin partly within it is the mean of the others.
        // One pixel (the default) reaches column 29, so bin 14 (columns 28
        // and 29) reads column 28 alone and stays; two take bin 14 whole;
        // three leave column 26 to bin 13, four take it.
        for (margin, last) in [(1u8, 14u16), (0, 14), (2, 13), (3, 13), (4, 12)] {
            assert_eq!(s.difference_half(&fon, &foff, margin), 120);
            s.binarize_half(params);
            assert_eq!(
                s.runs,
                vec![Run {
                    y: 5,
                    x0: 3,
                    x1: last
                }],
                "margin {margin}"
            );
        }
        // Variant 2's bins are maxima of the smoothed difference, and bin
        // 14's would carry the block through pixel 29's 3 x 3 box: a bin
        // with any pixel in the margin goes whole there.
        assert_eq!(s.difference_half_max(&fon, &foff, 1), 120);
        s.binarize_half(params);
        assert!(!s.runs.is_empty());
        assert!(s.runs.iter().all(|r| r.x1 <= 13), "{:?}", s.runs);
    }

    /// Random LED-on and LED-off frames of `w` x `h` with row stride
    /// `stride`: mostly dim, some bright, about one LED-on pixel in 16
    /// saturated, some LED-off pixels brighter than their LED-on ones.
    #[cfg(target_arch = "x86_64")]
    fn random_pair(w: usize, h: usize, stride: usize, seed: &mut u64) -> (Vec<u8>, Vec<u8>) {
        let len = stride * (h - 1) + w;
        let mut next = || {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (*seed >> 33) as u32
        };
        let mut on = vec![0u8; len];
        let mut off = vec![0u8; len];
        for (a, b) in on.iter_mut().zip(off.iter_mut()) {
            let r = next();
            *a = match r % 16 {
                0 => 255,
                1..=3 => (r >> 8) as u8 | 0x80,
                _ => (r >> 8) as u8 & 0x3f,
            };
            *b = (r >> 16) as u8 & 0x7f;
        }
        (on, off)
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_smoothing_matches_the_plain_pass() {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: the smoothing kernels are not run");
            return;
        }
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        // One scratch for every size, so that left-over state would show.
        let mut fast = ThresholdScratch::default();
        for w in [1usize, 7, 8, 9, 31, 32, 33, 40, 65, 96, 641, 647] {
            for h in [1usize, 2, 3, 8, 9, 16, 17] {
                for pad in [0usize, 5] {
                    let stride = w + pad;
                    let (on, off) = random_pair(w, h, stride, &mut seed);
                    let (fon, foff) = (
                        GrayFrame::new(&on, w, h, stride).unwrap(),
                        GrayFrame::new(&off, w, h, stride).unwrap(),
                    );
                    let mut plain = ThresholdScratch::default();
                    let want = plain.difference_pass(&fon, &foff, true);
                    let got = fast.difference(&fon, &foff, true);
                    let case = format!("{w}x{h} stride {stride}");
                    assert!(want > 0 || w * h < 100, "{case}: no saturated pixels");
                    assert_eq!(got, want, "{case}: saturated count");
                    assert_eq!((fast.tiles_x, fast.tiles_y), (plain.tiles_x, plain.tiles_y));
                    assert_eq!(fast.diff, plain.diff, "{case}: smoothed image");
                    assert_eq!(fast.tile_min, plain.tile_min, "{case}: tile minima");
                    assert_eq!(fast.tile_max, plain.tile_max, "{case}: tile maxima");
                    assert_eq!(fast.tile_mean, plain.tile_mean, "{case}: tile means");
                    assert_eq!(
                        fast.tile_saturated, plain.tile_saturated,
                        "{case}: saturated tiles"
                    );
                }
            }
        }
        // The extremes: all saturated (the largest sums), and all zero.
        for v in [255u8, 0] {
            let (w, h) = (37, 11);
            let (on, off) = (vec![v; w * h], vec![0u8; w * h]);
            let (fon, foff) = (
                GrayFrame::packed(&on, w, h).unwrap(),
                GrayFrame::packed(&off, w, h).unwrap(),
            );
            let mut plain = ThresholdScratch::default();
            assert_eq!(
                fast.difference(&fon, &foff, true),
                plain.difference_pass(&fon, &foff, true)
            );
            assert_eq!(fast.diff, plain.diff);
            assert!(fast.diff.iter().all(|&d| d == v));
            assert_eq!(
                (&fast.tile_min, &fast.tile_max, &fast.tile_mean),
                (&plain.tile_min, &plain.tile_max, &plain.tile_mean)
            );
        }
    }

    #[test]
    fn runs_are_the_stretches_of_set_bits() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for width in [1usize, 2, 63, 64, 65, 127, 128, 129, 640, 641] {
            for density in [1u64, 4, 8, 12, 15] {
                let mut bits = vec![0u64; width.div_ceil(64)];
                let mut set = vec![false; width];
                for (x, s) in set.iter_mut().enumerate() {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    *s = (seed >> 60) < density;
                    bits[x / 64] |= u64::from(*s) << (x % 64);
                }
                let mut want = Vec::new();
                let mut x = 0;
                while x < width {
                    if set[x] {
                        let x0 = x;
                        while x < width && set[x] {
                            x += 1;
                        }
                        want.push(Run {
                            y: 3,
                            x0: x0 as u16,
                            x1: (x - 1) as u16,
                        });
                    } else {
                        x += 1;
                    }
                }
                let mut got = Vec::new();
                push_runs(3, width, &bits, &mut got);
                assert_eq!(got, want, "width {width}, density {density}");
            }
        }
        // All set, all clear.
        let mut got = Vec::new();
        push_runs(0, 130, &[u64::MAX; 3], &mut got);
        assert_eq!(
            got,
            vec![Run {
                y: 0,
                x0: 0,
                x1: 129
            }]
        );
        got.clear();
        push_runs(0, 130, &[0; 3], &mut got);
        assert!(got.is_empty());
    }

    #[test]
    fn a_bright_bar_becomes_runs() {
        let (w, h) = (40, 24);
        let off = vec![10u8; w * h];
        let mut on = off.clone();
        for y in 10..13 {
            for x in 5..30 {
                on[y * w + x] = 200;
            }
        }
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        let mut s = ThresholdScratch::default();
        assert_eq!(s.difference(&fon, &foff, false), 0);
        s.binarize(
            &fon,
            ThresholdParams {
                min_contrast: 16,
                min_value: 8,
                fraction_256: 128,
                saturation_margin: 2,
            },
        );
        assert_eq!(
            s.runs,
            (10..13)
                .map(|y| Run { y, x0: 5, x1: 29 })
                .collect::<Vec<_>>()
        );
    }
}

//! Pass 1 at half resolution: each 2 x 2 bin the mean (or, for
//! `Segmentation::HalfMax`, the greatest smoothed pixel) of its
//! differences, tile extrema and means over bins, saturation found at full
//! resolution and its margin kept in pixels.

use super::*;
use crate::detect::frame::GrayFrame;
use crate::detect::simd::BinColumns;

impl ThresholdScratch {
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
        if let Some(avx2) = crate::detect::simd::Avx2::detect() {
            // SAFETY: the CPU has AVX2: `avx2` exists.
            #[allow(unsafe_code)]
            return unsafe { self.difference_half_avx2(avx2, on, off, margin) };
        }
        self.difference_half_pass(on, margin, |r0, r1, out, cols| {
            crate::detect::simd::pool_tail(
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
        avx2: crate::detect::simd::Avx2,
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
    /// [`crate::detect::simd::pool_tail`]), folds them into the tile row's columns
    /// `cols`, and returns their brightest LED-on
    /// pixel; `margin` is the saturation margin in pixels.
    #[inline(always)]
    pub(super) fn difference_half_pass(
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
    pub(super) fn reduce_narrow_tile(&mut self, t: usize, c: std::ops::Range<usize>, rows: u32) {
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
        crate::detect::simd::bits_above(a, &self.sat_thr, &mut self.sat_bits);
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
}

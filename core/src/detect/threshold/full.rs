//! Pass 1 at full resolution: the difference (3 x 3 box-smoothed or not),
//! the saturation flags and the tile extrema, by `simd`'s AVX2 kernels
//! where the CPU has them, else by a plain pass written to vectorize.

use super::*;
use crate::detect::frame::GrayFrame;

impl ThresholdScratch {
    /// [`Self::difference`] by the fastest pass this CPU has.
    pub(super) fn difference_any(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        smooth: bool,
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = crate::detect::simd::Avx2::detect() {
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
        avx2: crate::detect::simd::Avx2,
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
        let lp = crate::detect::simd::padded_len(w);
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
    pub(super) fn difference_pass(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        smooth: bool,
    ) -> usize {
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
            let full = crate::detect::simd::reduce_tiles(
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
}

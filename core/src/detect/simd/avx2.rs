//! The AVX2 kernels, behind [`Avx2`], a token only the run-time CPU check
//! makes: holding one proves the CPU has AVX2, so its methods are safe to
//! call. Each method checks the sizes its kernel relies on, then calls the
//! `#[target_feature(enable = "avx2")]` kernel.
//!
//! Segmentation (this file):
//! - foreground bits, 32 pixels a compare: a word's eight tile thresholds
//!   broadcast and spread over its pixels by one byte shuffle per 32
//!   pixels, so a 64-pixel word takes two compares and two movemasks
//!   ([`bits_above_avx2`]); one threshold per pixel for the
//!   half-resolution pass ([`bits_above_each_avx2`]);
//! - the half-resolution pooling ([`Avx2::pool_rows`]): 64 columns (32
//!   bins) a step, each bin the rounded mean of its 2 x 2 differences,
//!   folded into the tile row's column extrema and sums
//!   ([`super::BinColumns`]) as it is written, so the tile statistics need
//!   no second sweep over the row;
//! - the smoothed difference ([`Avx2::difference_row`],
//!   [`Avx2::smooth_tile_row`]): what the compiler would not find in
//!   `threshold.rs`'s plain pass, done by hand. The raw difference is
//!   written into a ring of padded rows (one byte in, the ends repeated,
//!   room for the last step's loads: [`padded_len`]); a tile row is then
//!   smoothed in 32-column strips with all eight rows' extrema and sums in
//!   registers, the horizontal 3-sums from two loads and a multiply-add,
//!   and the division by nine as a 16-bit high multiply (`(sum * 7282) >>
//!   16`). The results are the plain pass's bit for bit (tested against it
//!   and against a plain 3 x 3 box); the plain pass stays for CPUs
//!   without AVX2 and for the unsmoothed difference.
//!
//! The edge stage's kernels are [`profiles`]'s.

mod profiles;

pub use profiles::{PROFILE_LEN, ProfileStarts, RISE_LANES, profile_fits};

use super::{BinColumns, TILE, pool_tail};

/// Proof that the CPU has AVX2: made only by [`Avx2::detect`], it lets the
/// AVX2 kernels of the smoothed difference be called without `unsafe`.
#[derive(Debug, Clone, Copy)]
pub struct Avx2(());

impl Avx2 {
    /// The token, where the CPU has AVX2.
    pub fn detect() -> Option<Self> {
        std::is_x86_feature_detected!("avx2").then_some(Avx2(()))
    }

    /// The saturating difference `on - off` into a padded row: `out[1 + x]`
    /// for pixel `x`, `out[0]` and `out[width + 1]` repeating the first and
    /// last pixel (the horizontal box then needs no edge cases); bytes after
    /// those are left as they are. Returns the brightest pixel of `on`.
    /// `out` must hold [`padded_len`]`(on.len())` bytes and `off` as many
    /// pixels as `on`.
    pub fn difference_row(self, on: &[u8], off: &[u8], out: &mut [u8]) -> u8 {
        let w = on.len();
        assert!(w > 0 && off.len() == w && out.len() >= padded_len(w));
        // SAFETY: `self` proves the CPU has AVX2.
        unsafe { difference_row_avx2(on, off, out) }
    }

    /// One row of the half-resolution difference: `out[i]` is the mean of
    /// `on - off` (each clamped at 0) over the 2 x 2 bin of full-resolution
    /// columns `2i, 2i + 1` of the rows `on0`/`off0` and `on1`/`off1`,
    /// rounded to nearest (`(sum + 2) >> 2`); a last bin of one column (odd
    /// width) takes its column twice. Returns the brightest pixel of `on0`
    /// and `on1`, and folds the bins into `cols` (see [`BinColumns`]).
    /// All four rows must be equally long, `out` and `cols`' slices hold
    /// `on0.len().div_ceil(2)` bins.
    pub fn pool_rows(
        self,
        on0: &[u8],
        off0: &[u8],
        on1: &[u8],
        off1: &[u8],
        out: &mut [u8],
        cols: &mut BinColumns<'_>,
    ) -> u8 {
        let w = on0.len();
        let bins = w.div_ceil(2);
        assert!(off0.len() == w && on1.len() == w && off1.len() == w);
        assert!(out.len() >= bins);
        assert!(cols.min.len() >= bins && cols.max.len() >= bins && cols.sum.len() >= bins);
        // SAFETY: `self` proves the CPU has AVX2; the sizes are checked just
        // above.
        unsafe { pool_rows_avx2(on0, off0, on1, off1, out, cols) }
    }

    /// One tile row of the 3 x 3 box-smoothed difference and its tiles'
    /// extrema and sums. `rows` are the padded difference rows (see
    /// [`Self::difference_row`]) from the one above the tile row to the one
    /// below it, the frame's first and last row standing in for those
    /// outside it: `2 + n` rows for a tile row of `n` (1 ..= 8) rows, each
    /// of [`padded_len`]`(width)` bytes at least. Writes the `n` smoothed
    /// rows, `(sum * 7282) >> 16` of each pixel's nine-pixel sum, to `out`
    /// (`n * width` bytes, packed), and per tile of the tile row (`tile_min`,
    /// `tile_max` and `tile_sum` each `width.div_ceil(8)` long) its least
    /// and greatest smoothed pixel and their total.
    pub fn smooth_tile_row(
        self,
        rows: &[&[u8]],
        width: usize,
        out: &mut [u8],
        tile_min: &mut [u8],
        tile_max: &mut [u8],
        tile_sum: &mut [u16],
    ) {
        let n = rows.len().wrapping_sub(2);
        let tiles = width.div_ceil(TILE);
        assert!((1..=TILE).contains(&n) && width > 0 && out.len() == n * width);
        assert!(rows.iter().all(|r| r.len() >= padded_len(width)));
        assert!(tile_min.len() >= tiles && tile_max.len() >= tiles && tile_sum.len() >= tiles);
        // SAFETY: `self` proves the CPU has AVX2; the sizes are checked just
        // above.
        unsafe { smooth_tile_row_avx2(rows, width, out, tile_min, tile_max, tile_sum) }
    }
}

/// Pixels of one step of the smoothing kernel.
const STEP: usize = 32;

/// Length of a padded difference row of `width` pixels for
/// [`Avx2::difference_row`] and [`Avx2::smooth_tile_row`]: the row one
/// byte in, its ends repeated once on either side, and room for the last
/// step's loads past the end.
pub fn padded_len(width: usize) -> usize {
    width.div_ceil(STEP) * STEP + 2
}

/// Whole 64-pixel words of [`super::bits_above`] with AVX2; returns how many.
/// A word's eight thresholds, broadcast, are spread over its pixels by one
/// byte shuffle per 32 pixels, so a word takes two compares and two
/// movemasks.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn bits_above_avx2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
    use std::arch::x86_64::{
        __m256i, _mm256_cmpeq_epi8, _mm256_loadu_si256, _mm256_max_epu8, _mm256_movemask_epi8,
        _mm256_set1_epi64x, _mm256_setr_epi8, _mm256_shuffle_epi8,
    };
    // Byte k of each 128-bit lane takes threshold k / 8 (low half of the
    // word) or 4 + k / 8 (high half), from the broadcast thresholds.
    #[rustfmt::skip]
    let (spread_lo, spread_hi) = (
        _mm256_setr_epi8(
            0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1,
            2, 2, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 3,
        ),
        _mm256_setr_epi8(
            4, 4, 4, 4, 4, 4, 4, 4, 5, 5, 5, 5, 5, 5, 5, 5,
            6, 6, 6, 6, 6, 6, 6, 6, 7, 7, 7, 7, 7, 7, 7, 7,
        ),
    );
    let words = row.len() / 64;
    for (w, (block, out)) in row.chunks_exact(64).zip(bits.iter_mut()).enumerate() {
        let t = &thr[w * 8..w * 8 + 8];
        let t8 = u64::from_le_bytes([t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7]]);
        let tv = _mm256_set1_epi64x(t8 as i64);
        let (t_lo, t_hi) = (
            _mm256_shuffle_epi8(tv, spread_lo),
            _mm256_shuffle_epi8(tv, spread_hi),
        );
        // SAFETY: `block` is 64 bytes, so both unaligned 32-byte loads stay
        // inside it.
        let (d_lo, d_hi) = unsafe {
            (
                _mm256_loadu_si256(block.as_ptr().cast::<__m256i>()),
                _mm256_loadu_si256(block[32..].as_ptr().cast::<__m256i>()),
            )
        };
        // d <= t exactly where max(d, t) == t.
        let at_most_lo = _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(d_lo, t_lo), t_lo));
        let at_most_hi = _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(d_hi, t_hi), t_hi));
        *out = !(u64::from(at_most_lo as u32) | (u64::from(at_most_hi as u32) << 32));
    }
    words
}

/// Whole 64-pixel words of [`super::bits_above_each`] with AVX2; returns how many.
///
/// # Safety
/// The CPU must have AVX2, and `thr` must be at least as long as `row`.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn bits_above_each_avx2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
    use std::arch::x86_64::{
        __m256i, _mm256_cmpeq_epi8, _mm256_loadu_si256, _mm256_max_epu8, _mm256_movemask_epi8,
    };
    let words = row.len() / 64;
    for (w, out) in bits.iter_mut().enumerate().take(words) {
        let x = w * 64;
        // SAFETY: x + 64 <= row.len() <= thr.len(): every load stays inside.
        let (at_most_lo, at_most_hi) = unsafe {
            let p = |v: &[u8], k: usize| v.as_ptr().add(x + k).cast::<__m256i>();
            let (d_lo, d_hi) = (
                _mm256_loadu_si256(p(row, 0)),
                _mm256_loadu_si256(p(row, 32)),
            );
            let (t_lo, t_hi) = (
                _mm256_loadu_si256(p(thr, 0)),
                _mm256_loadu_si256(p(thr, 32)),
            );
            (
                _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(d_lo, t_lo), t_lo)),
                _mm256_movemask_epi8(_mm256_cmpeq_epi8(_mm256_max_epu8(d_hi, t_hi), t_hi)),
            )
        };
        *out = !(u64::from(at_most_lo as u32) | (u64::from(at_most_hi as u32) << 32));
    }
    words
}

/// [`Avx2::pool_rows`], 64 columns (32 bins) a step: the two rows'
/// differences, their column pairs summed by a multiply-add against ones,
/// the rows added, rounded, shifted and packed back to bytes; the bins
/// folded into the columns' extrema (bytes) and sums (the 16-bit bins
/// before the pack, already in column order).
///
/// # Safety
/// The CPU must have AVX2, and the sizes must be as [`Avx2::pool_rows`]
/// checks.
#[target_feature(enable = "avx2")]
unsafe fn pool_rows_avx2(
    on0: &[u8],
    off0: &[u8],
    on1: &[u8],
    off1: &[u8],
    out: &mut [u8],
    cols: &mut BinColumns<'_>,
) -> u8 {
    use std::arch::x86_64::{
        __m256i, _mm256_add_epi16, _mm256_loadu_si256, _mm256_maddubs_epi16, _mm256_max_epu8,
        _mm256_min_epu8, _mm256_packus_epi16, _mm256_permute4x64_epi64, _mm256_set1_epi8,
        _mm256_set1_epi16, _mm256_setzero_si256, _mm256_srli_epi16, _mm256_storeu_si256,
        _mm256_subs_epu8,
    };
    const COLS: usize = 2 * STEP;
    let w = on0.len();
    let whole = w / COLS * COLS;
    let ones = _mm256_set1_epi8(1);
    let two = _mm256_set1_epi16(2);
    let mut top = _mm256_setzero_si256();
    let mut x = 0;
    while x < whole {
        // SAFETY: x + 64 <= w, so every load stays inside its row, and the
        // store of bins x / 2 .. x / 2 + 32 inside `out` (w.div_ceil(2) long).
        unsafe {
            let p = |r: &[u8], k: usize| r.as_ptr().add(x + k).cast::<__m256i>();
            let mut sums = [_mm256_setzero_si256(); 2];
            for (h, s) in sums.iter_mut().enumerate() {
                let k = h * STEP;
                let (a0, a1) = (_mm256_loadu_si256(p(on0, k)), _mm256_loadu_si256(p(on1, k)));
                top = _mm256_max_epu8(top, _mm256_max_epu8(a0, a1));
                let d0 = _mm256_subs_epu8(a0, _mm256_loadu_si256(p(off0, k)));
                let d1 = _mm256_subs_epu8(a1, _mm256_loadu_si256(p(off1, k)));
                // Unsigned bytes times signed ones: the pair sums, at most
                // 510, as 16-bit lanes.
                let pairs = _mm256_add_epi16(
                    _mm256_maddubs_epi16(d0, ones),
                    _mm256_maddubs_epi16(d1, ones),
                );
                *s = _mm256_srli_epi16(_mm256_add_epi16(pairs, two), 2);
            }
            // The pack interleaves the 128-bit lanes: put them back in order.
            let packed =
                _mm256_permute4x64_epi64(_mm256_packus_epi16(sums[0], sums[1]), 0b11_01_10_00);
            let b = x / 2;
            _mm256_storeu_si256(out.as_mut_ptr().add(b).cast::<__m256i>(), packed);
            // The same bins into the columns: `cols`' slices are as long
            // as `out` (checked by `pool_rows`).
            let mn = cols.min.as_mut_ptr().add(b).cast::<__m256i>();
            _mm256_storeu_si256(mn, _mm256_min_epu8(_mm256_loadu_si256(mn), packed));
            let mx = cols.max.as_mut_ptr().add(b).cast::<__m256i>();
            _mm256_storeu_si256(mx, _mm256_max_epu8(_mm256_loadu_si256(mx), packed));
            for (h, &bins) in sums.iter().enumerate() {
                let sm = cols.sum.as_mut_ptr().add(b + 16 * h).cast::<__m256i>();
                _mm256_storeu_si256(sm, _mm256_add_epi16(_mm256_loadu_si256(sm), bins));
            }
        }
        x += COLS;
    }
    let mut lanes = [0u8; STEP];
    // SAFETY: `lanes` is 32 bytes.
    unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast::<__m256i>(), top) };
    let top = lanes.iter().fold(0u8, |m, &v| m.max(v));
    top.max(pool_tail(on0, off0, on1, off1, out, cols, whole))
}

/// [`Avx2::difference_row`], 32 pixels a step.
///
/// # Safety
/// The CPU must have AVX2; `off` must be as long as `on` and `out` at least
/// [`padded_len`]`(on.len())` bytes long.
#[target_feature(enable = "avx2")]
unsafe fn difference_row_avx2(on: &[u8], off: &[u8], out: &mut [u8]) -> u8 {
    use std::arch::x86_64::{
        __m256i, _mm256_loadu_si256, _mm256_max_epu8, _mm256_setzero_si256, _mm256_storeu_si256,
        _mm256_subs_epu8,
    };
    let w = on.len();
    let whole = w / STEP * STEP;
    let mut top = _mm256_setzero_si256();
    let dst = out[1..].as_mut_ptr();
    for x in (0..whole).step_by(STEP) {
        // SAFETY: x + 32 <= w, so both loads stay inside `on` and `off`, and
        // the store ends at 1 + x + 32 <= w + 1 < padded_len(w).
        unsafe {
            let a = _mm256_loadu_si256(on.as_ptr().add(x).cast::<__m256i>());
            let b = _mm256_loadu_si256(off.as_ptr().add(x).cast::<__m256i>());
            // The brightest LED-on pixel per lane, and on - off clamped at 0.
            top = _mm256_max_epu8(top, a);
            _mm256_storeu_si256(dst.add(x).cast::<__m256i>(), _mm256_subs_epu8(a, b));
        }
    }
    let mut lanes = [0u8; STEP];
    // SAFETY: `lanes` is 32 bytes.
    unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast::<__m256i>(), top) };
    let mut top = lanes.iter().fold(0u8, |m, &v| m.max(v));
    // The pixels after the last whole step.
    for x in whole..w {
        out[1 + x] = on[x].saturating_sub(off[x]);
        top = top.max(on[x]);
    }
    out[0] = out[1];
    out[w + 1] = out[w];
    top
}

/// [`Avx2::smooth_tile_row`], a strip of 32 columns at a time, the rows of
/// the tile row inside it. Each row's horizontal 3-sums are made once per
/// strip and kept for the two rows below it (only the rows above and below
/// the tile row are made twice, once for each tile row they border), and
/// the tile extrema and sums stay in registers until the strip's last row.
///
/// # Safety
/// The CPU must have AVX2, and the sizes must be as
/// [`Avx2::smooth_tile_row`] checks.
#[target_feature(enable = "avx2")]
unsafe fn smooth_tile_row_avx2(
    rows: &[&[u8]],
    width: usize,
    out: &mut [u8],
    tile_min: &mut [u8],
    tile_max: &mut [u8],
    tile_sum: &mut [u16],
) {
    let n = rows.len() - 2;
    let mut src = [std::ptr::null::<u8>(); TILE + 2];
    for (p, r) in src.iter_mut().zip(rows) {
        *p = r.as_ptr();
    }
    let tiles = &mut Tiles {
        min: tile_min,
        max: tile_max,
        sum: tile_sum,
    };
    let whole = width / STEP * STEP;
    // SAFETY (all four): as this function's; x0 + 32 <= width in the loops,
    // x0 < width after them.
    if n == TILE {
        // A whole tile row: eight rows, a constant count the compiler
        // unrolls.
        for x0 in (0..whole).step_by(STEP) {
            unsafe { smooth_strip::<false, true>(&src, n, x0, width, out, tiles) };
        }
        if whole < width {
            unsafe { smooth_strip::<true, true>(&src, n, whole, width, out, tiles) };
        }
    } else {
        for x0 in (0..whole).step_by(STEP) {
            unsafe { smooth_strip::<false, false>(&src, n, x0, width, out, tiles) };
        }
        if whole < width {
            unsafe { smooth_strip::<true, false>(&src, n, whole, width, out, tiles) };
        }
    }
}

/// The per-tile outputs of [`smooth_tile_row_avx2`].
struct Tiles<'a> {
    min: &'a mut [u8],
    max: &'a mut [u8],
    sum: &'a mut [u16],
}

/// Columns `x0 .. x0 + 32` of [`smooth_tile_row_avx2`] over `n` rows (`n`
/// is 8 when `FULL`). With `TAIL` fewer than 32 of them are inside the row:
/// the ones past it are then left out of the tiles and not written.
///
/// The horizontal sums come in two vectors of sixteen 16-bit lanes, lane k
/// holding the sum at column `x0 + 2k` (even) or `x0 + 2k + 1` (odd): a
/// multiply-add with ones sums neighbouring bytes in pairs, so two loads
/// two bytes apart give all of them (see `hsum3`), and the smoothed even
/// and odd pixels interleave again by a pack and a byte shuffle.
///
/// # Safety
/// As [`smooth_tile_row_avx2`]'s, `src[..n + 2]` pointing at its rows; `x0`
/// a multiple of 32 below `width`, and `x0 + 32 <= width` unless `TAIL`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn smooth_strip<const TAIL: bool, const FULL: bool>(
    src: &[*const u8; TILE + 2],
    n: usize,
    x0: usize,
    width: usize,
    out: &mut [u8],
    tiles: &mut Tiles<'_>,
) {
    use std::arch::x86_64::{
        __m256i, _mm_cvtsi128_si64, _mm_extract_epi64, _mm_or_si128, _mm256_add_epi16,
        _mm256_add_epi64, _mm256_and_si256, _mm256_andnot_si256, _mm256_blend_epi16,
        _mm256_castsi256_si128, _mm256_cmpgt_epi8, _mm256_extracti128_si256, _mm256_loadu_si256,
        _mm256_maddubs_epi16, _mm256_max_epu8, _mm256_min_epu8, _mm256_mulhi_epu16,
        _mm256_or_si256, _mm256_packus_epi16, _mm256_sad_epu8, _mm256_set1_epi8, _mm256_set1_epi16,
        _mm256_setr_epi8, _mm256_setzero_si256, _mm256_shuffle_epi8, _mm256_slli_epi64,
        _mm256_srli_epi16, _mm256_srli_epi64, _mm256_storeu_si256,
    };
    /// Horizontal 3-sums of padded row `p` at columns `x0 .. x0 + 32`:
    /// (even columns, odd columns). Column x's pixels x - 1, x, x + 1 sit
    /// at padded bytes x, x + 1, x + 2; with `a` the 32 bytes from x0 and
    /// `b` those from x0 + 2, column x0 + 2k sums pair k of `a` and the low
    /// byte of lane k of `b`, column x0 + 2k + 1 pair k of `b` and the high
    /// byte of lane k of `a`.
    ///
    /// # Safety
    /// AVX2, and `p + x0 + 34` within the row.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn hsum3(p: *const u8, x0: usize) -> (__m256i, __m256i) {
        // SAFETY: the caller's; the second load ends at x0 + 2 + 32.
        let (a, b) = unsafe {
            (
                _mm256_loadu_si256(p.add(x0).cast::<__m256i>()),
                _mm256_loadu_si256(p.add(x0 + 2).cast::<__m256i>()),
            )
        };
        let ones = _mm256_set1_epi8(1);
        let low = _mm256_set1_epi16(0xff);
        (
            _mm256_add_epi16(_mm256_maddubs_epi16(a, ones), _mm256_and_si256(b, low)),
            _mm256_add_epi16(_mm256_maddubs_epi16(b, ones), _mm256_srli_epi16(a, 8)),
        )
    }
    let n = if FULL { TILE } else { n };
    let cols = if TAIL { (width - x0).min(STEP) } else { STEP };
    #[rustfmt::skip]
    let inside = _mm256_cmpgt_epi8(
        _mm256_set1_epi8(cols as i8),
        _mm256_setr_epi8(
            0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
            16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31,
        ),
    );
    let outside = _mm256_andnot_si256(inside, _mm256_set1_epi8(-1));
    #[rustfmt::skip]
    let interleave = _mm256_setr_epi8(
        0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15,
        0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15,
    );
    // The plain pass's (sum * 7282) >> 16 (which is sum / 9 rounded down
    // for every sum up to 9 * 255); the high half of the 16 x 16-bit
    // product is exactly that.
    let ninth = _mm256_set1_epi16(7282);
    // Running column minima and maxima, and the tiles' running sums (one
    // per 64-bit lane).
    let (mut mn, mut mx, mut sum) = (
        _mm256_set1_epi8(-1),
        _mm256_setzero_si256(),
        _mm256_setzero_si256(),
    );
    // Horizontal sums of the row above and of the current row.
    // SAFETY (all `hsum3` calls): every row holds padded_len(width) >=
    // x0 + 34 bytes, as the caller checked.
    let (mut above, mut here) = unsafe { (hsum3(src[0], x0), hsum3(src[1], x0)) };
    for r in 0..n {
        let below = unsafe { hsum3(src[r + 2], x0) };
        // The nine-pixel sums (at most 9 * 255, so 16 bits hold them), and
        // (sum * 7282) >> 16.
        let even = _mm256_mulhi_epu16(
            _mm256_add_epi16(_mm256_add_epi16(above.0, here.0), below.0),
            ninth,
        );
        let odd = _mm256_mulhi_epu16(
            _mm256_add_epi16(_mm256_add_epi16(above.1, here.1), below.1),
            ninth,
        );
        // Both below 256, so packing keeps them: each 128-bit lane holds
        // eight even pixels, then the eight odd ones between them, and a
        // byte shuffle interleaves them into column order.
        let mut v = _mm256_shuffle_epi8(_mm256_packus_epi16(even, odd), interleave);
        let at = r * width + x0;
        if TAIL {
            let mut lanes = [0u8; STEP];
            // SAFETY: `lanes` is 32 bytes.
            unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast::<__m256i>(), v) };
            out[at..at + cols].copy_from_slice(&lanes[..cols]);
            // Columns past the row lower no minimum (OR 255), raise no
            // maximum and add nothing (AND 0).
            mn = _mm256_min_epu8(mn, _mm256_or_si256(v, outside));
            v = _mm256_and_si256(v, inside);
        } else {
            // SAFETY: x0 + 32 <= width, so the store ends inside row r of
            // `out` (n rows of `width`, as the caller checked).
            unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(at).cast::<__m256i>(), v) };
            mn = _mm256_min_epu8(mn, v);
        }
        mx = _mm256_max_epu8(mx, v);
        // Each 64-bit lane is a tile's eight columns: their sum.
        sum = _mm256_add_epi64(sum, _mm256_sad_epu8(v, _mm256_setzero_si256()));
        (above, here) = (here, below);
    }
    // Each 64-bit quarter is a tile: three shifts fold its minimum into
    // its lowest byte and its maximum into its highest; its sum (at most
    // 64 * 255) moves to bytes 2 and 3 of the quarter.
    let mn = _mm256_min_epu8(mn, _mm256_srli_epi64(mn, 8));
    let mn = _mm256_min_epu8(mn, _mm256_srli_epi64(mn, 16));
    let mn = _mm256_min_epu8(mn, _mm256_srli_epi64(mn, 32));
    let mx = _mm256_max_epu8(mx, _mm256_slli_epi64(mx, 8));
    let mx = _mm256_max_epu8(mx, _mm256_slli_epi64(mx, 16));
    let mx = _mm256_max_epu8(mx, _mm256_slli_epi64(mx, 32));
    let q = _mm256_blend_epi16(mn, _mm256_slli_epi64(sum, 16), 0b0010_0010);
    let q = _mm256_blend_epi16(q, mx, 0b1000_1000);
    // Gathered, tiles 0 and 1 from the low 128-bit lane, 2 and 3 from the
    // high one: bytes 0..4 the minima, 4..8 the maxima, 8..16 the sums.
    #[rustfmt::skip]
    let gather = _mm256_setr_epi8(
        0, 8, -1, -1, 7, 15, -1, -1, 2, 3, 10, 11, -1, -1, -1, -1,
        -1, -1, 0, 8, -1, -1, 7, 15, -1, -1, -1, -1, 2, 3, 10, 11,
    );
    let g = _mm256_shuffle_epi8(q, gather);
    let g = _mm_or_si128(_mm256_castsi256_si128(g), _mm256_extracti128_si256(g, 1));
    let (lo, hi) = (_mm_cvtsi128_si64(g) as u64, _mm_extract_epi64(g, 1) as u64);
    let (t0, count) = (x0 / TILE, cols.div_ceil(TILE));
    let (mins, maxs) = ((lo as u32).to_le_bytes(), ((lo >> 32) as u32).to_le_bytes());
    let sums = [
        hi as u16,
        (hi >> 16) as u16,
        (hi >> 32) as u16,
        (hi >> 48) as u16,
    ];
    tiles.min[t0..t0 + count].copy_from_slice(&mins[..count]);
    tiles.max[t0..t0 + count].copy_from_slice(&maxs[..count]);
    tiles.sum[t0..t0 + count].copy_from_slice(&sums[..count]);
}

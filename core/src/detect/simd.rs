//! The one place with explicit SIMD: a row of the difference image turned
//! into foreground bits against per-tile thresholds, a tile row's column
//! extrema and sums folded into one value per tile, and (AVX2 only) the
//! 3 x 3 box-smoothed difference with its tile extrema and sums, and the
//! edge stage's profiles eight scanlines at a time ([`Avx2::profile_rises`]:
//! gathered pixels, the gamma table, the steepest rise and its checks).
//!
//! Compilers cannot turn a byte comparison into a bit mask well on their
//! own (there is no portable movemask), nor fold eight neighbouring lanes,
//! and the detector does both for every pixel of every frame. On x86-64
//! (whose baseline has SSE2) 16 pixels take a max, a compare and a
//! movemask, or 32 where the CPU has AVX2 (detected at run time), and a
//! vector's two tiles fold by three shifts; elsewhere portable versions
//! give the same results. All are compiled and tested on every machine
//! against plain comparisons and folds (the x86-64 ones on x86-64).
//!
//! The smoothing kernels ([`Avx2`]) do by hand what the compiler would not
//! find in `threshold.rs`'s plain pass: a tile row's 32-column strips with
//! all eight rows' extrema and sums in registers, the horizontal 3-sums
//! from two loads and a multiply-add, and the division by nine as a 16-bit
//! high multiply. Their results are those of the plain pass bit for bit
//! (tested against it and against a plain 3 x 3 box); the plain pass stays
//! for CPUs without AVX2 and for the unsmoothed difference.
//!
//! This module allows `unsafe` for the SSE2 and AVX2 intrinsics alone
//! (their unaligned loads and stores read and write 16- and 32-byte
//! slices, or ranges their functions check before the first one; the edge
//! profiles' gathers read 4-byte words whose every position
//! `ProfileStarts::fits` checks inside the frame's buffer first; and the
//! AVX2 code is called only after checking the CPU: by hand, or by holding
//! an [`Avx2`], which only the check makes). The only other `unsafe` in the
//! crate are the calls into the AVX2-compiled copies of the difference pass
//! (`threshold.rs`), the edge stage's side scan (`edges.rs`) and the
//! decode's marker-to-pixel mapping (`decode.rs`), each after checking that
//! the CPU has AVX2.

/// Tile edge the thresholds are given per, in pixels.
const TILE: usize = 8;

/// Bit `x % 64` of `bits[x / 64]` is set when `row[x] > thr[x / TILE]`.
/// `bits` must hold `row.len().div_ceil(64)` words and `thr`
/// `row.len().div_ceil(TILE)` thresholds; a threshold of 255 sets nothing.
pub fn bits_above(row: &[u8], thr: &[u8], bits: &mut [u64]) {
    assert!(bits.len() >= row.len().div_ceil(64) && thr.len() >= row.len().div_ceil(TILE));
    #[cfg(target_arch = "x86_64")]
    let done = if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { bits_above_avx2(row, thr, bits) }
    } else {
        bits_above_sse2(row, thr, bits)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = bits_above_words(row, thr, bits);
    // The pixels after the last whole 64: the plain comparison.
    let tail = done * 64;
    if tail < row.len() {
        let mut word = 0u64;
        for (k, &d) in row[tail..].iter().enumerate() {
            word |= u64::from(d > thr[(tail + k) / TILE]) << k;
        }
        bits[done] = word;
    }
}

/// Whole 64-pixel words of [`bits_above`] with SSE2; returns how many.
#[cfg(target_arch = "x86_64")]
fn bits_above_sse2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
    use std::arch::x86_64::{
        __m128i, _mm_cmpeq_epi8, _mm_loadu_si128, _mm_max_epu8, _mm_movemask_epi8, _mm_set_epi64x,
    };
    const ONES: u64 = 0x0101_0101_0101_0101;
    let words = row.len() / 64;
    for (w, (block, out)) in row.chunks_exact(64).zip(bits.iter_mut()).enumerate() {
        let t = &thr[w * 8..w * 8 + 8];
        let mut word = 0u64;
        for (q, px) in block.chunks_exact(16).enumerate() {
            let (t0, t1) = (u64::from(t[2 * q]) * ONES, u64::from(t[2 * q + 1]) * ONES);
            // SAFETY: SSE2 is part of the x86-64 baseline, and `px` is a
            // 16-byte slice, so the unaligned 16-byte load stays inside it.
            let below_or_at = unsafe {
                let d = _mm_loadu_si128(px.as_ptr().cast::<__m128i>());
                let tv = _mm_set_epi64x(t1 as i64, t0 as i64);
                // d <= t exactly where max(d, t) == t.
                _mm_movemask_epi8(_mm_cmpeq_epi8(_mm_max_epu8(d, tv), tv))
            };
            word |= u64::from(!below_or_at as u16) << (16 * q);
        }
        *out = word;
    }
    words
}

/// Whole 64-pixel words of [`bits_above`] with AVX2; returns how many.
/// A word's eight thresholds, broadcast, are spread over its pixels by one
/// byte shuffle per 32 pixels, so a word takes two compares and two
/// movemasks.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bits_above_avx2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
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

/// Whole 64-pixel words of [`bits_above`], a tile (8 bytes) at a time,
/// portably; returns how many.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn bits_above_words(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
    let words = row.len() / 64;
    for (w, (block, out)) in row.chunks_exact(64).zip(bits.iter_mut()).enumerate() {
        let mut word = 0u64;
        for (k, px) in block.chunks_exact(TILE).enumerate() {
            let x = u64::from_le_bytes([px[0], px[1], px[2], px[3], px[4], px[5], px[6], px[7]]);
            word |= gather_high_bits(bytes_above(x, thr[w * 8 + k])) << (8 * k);
        }
        *out = word;
    }
    words
}

/// Per byte of `x`, whether it exceeds `t`, as the byte's high bit, without
/// carries between bytes and without branches: the low seven bits are
/// compared by a subtraction whose borrow each byte's own high bit absorbs,
/// and the high bits settle the rest.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn bytes_above(x: u64, t: u8) -> u64 {
    const HIGH: u64 = 0x8080_8080_8080_8080;
    const ONES: u64 = 0x0101_0101_0101_0101;
    // x > t is x >= u for u = t + 1; t = 255 (u = 256) is never exceeded.
    let u = u64::from(t) + 1;
    let none = 0u64.wrapping_sub(u >> 8);
    // High bit per byte: low seven bits of x >= low seven bits of u.
    let low_ge = ((x | HIGH) - (u & 0x7f) * ONES) & HIGH;
    // u >= 128: both the high bit and the low bits must reach u's; else the
    // high bit alone suffices.
    let high_u = 0u64.wrapping_sub((u >> 7) & 1);
    let ge = (high_u & x & low_ge) | (!high_u & (x | low_ge));
    ge & HIGH & !none
}

/// Eight high bits, one per byte, gathered into the low byte (one multiply).
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn gather_high_bits(v: u64) -> u64 {
    ((v >> 7).wrapping_mul(0x0102_0408_1020_4080)) >> 56
}

/// Per whole tile of `TILE` columns: the least and greatest of `mins` and
/// `maxs` and the total of `sums` over its columns, written to
/// `tile_min[i]`, `tile_max[i]` and `tile_sum[i]` for tile `i`. Returns the
/// number of whole tiles (`mins.len() / TILE`); a narrower last tile is the
/// caller's. Each column sum must be at most `TILE * 255` (a tile row's
/// column), so that a tile's total fits 16 bits.
pub fn reduce_tiles(
    mins: &[u8],
    maxs: &[u8],
    sums: &[u16],
    tile_min: &mut [u8],
    tile_max: &mut [u8],
    tile_sum: &mut [u16],
) -> usize {
    let whole = mins.len() / TILE;
    assert!(maxs.len() >= whole * TILE && sums.len() >= whole * TILE);
    assert!(tile_min.len() >= whole && tile_max.len() >= whole && tile_sum.len() >= whole);
    #[cfg(target_arch = "x86_64")]
    let done = reduce_tile_pairs_sse2(mins, maxs, sums, tile_min, tile_max, tile_sum, whole / 2);
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    // The tiles left (all of them off x86-64): plain folds.
    let c = done * TILE..whole * TILE;
    reduce_tiles_plain(
        &mins[c.clone()],
        &maxs[c.clone()],
        &sums[c],
        &mut tile_min[done..whole],
        &mut tile_max[done..whole],
        &mut tile_sum[done..whole],
        whole - done,
    );
    whole
}

/// The first `2 * pairs` tiles of [`reduce_tiles`] with SSE2: a 16-byte
/// vector holds two tiles' columns; three shifts within each 64-bit half
/// fold its eight bytes into its lowest; eight 16-bit sums fold by a
/// multiply-add with ones and two shuffles. Returns the tiles done.
#[cfg(target_arch = "x86_64")]
fn reduce_tile_pairs_sse2(
    mins: &[u8],
    maxs: &[u8],
    sums: &[u16],
    tile_min: &mut [u8],
    tile_max: &mut [u8],
    tile_sum: &mut [u16],
    pairs: usize,
) -> usize {
    use std::arch::x86_64::{
        __m128i, _mm_add_epi32, _mm_cvtsi128_si32, _mm_extract_epi16, _mm_loadu_si128,
        _mm_madd_epi16, _mm_max_epu8, _mm_min_epu8, _mm_set1_epi16, _mm_shuffle_epi32,
        _mm_srli_epi64,
    };
    // SAFETY (all blocks below): SSE2 is part of the x86-64 baseline; each
    // load reads 16 bytes from a slice of exactly 16 bytes.
    #[inline(always)]
    fn fold8(v: __m128i, f: impl Fn(__m128i, __m128i) -> __m128i) -> (u8, u8) {
        let v = f(v, unsafe { _mm_srli_epi64(v, 8) });
        let v = f(v, unsafe { _mm_srli_epi64(v, 16) });
        let v = f(v, unsafe { _mm_srli_epi64(v, 32) });
        let lo = unsafe { _mm_extract_epi16(v, 0) } as u8;
        let hi = unsafe { _mm_extract_epi16(v, 4) } as u8;
        (lo, hi)
    }
    for p in 0..pairs {
        let c = p * 16..p * 16 + 16;
        let (mn, mx) = unsafe {
            (
                _mm_loadu_si128(mins[c.clone()].as_ptr().cast::<__m128i>()),
                _mm_loadu_si128(maxs[c].as_ptr().cast::<__m128i>()),
            )
        };
        let (a, b) = fold8(mn, |x, y| unsafe { _mm_min_epu8(x, y) });
        tile_min[2 * p] = a;
        tile_min[2 * p + 1] = b;
        let (a, b) = fold8(mx, |x, y| unsafe { _mm_max_epu8(x, y) });
        tile_max[2 * p] = a;
        tile_max[2 * p + 1] = b;
    }
    for (cols, out) in sums
        .chunks_exact(TILE)
        .zip(tile_sum.iter_mut())
        .take(2 * pairs)
    {
        let total = unsafe {
            let v = _mm_loadu_si128(cols.as_ptr().cast::<__m128i>());
            // Column sums are at most 8 * 255, so they are positive as i16.
            let s = _mm_madd_epi16(v, _mm_set1_epi16(1));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
            _mm_cvtsi128_si32(s)
        };
        *out = total as u16;
    }
    2 * pairs
}

/// The first `whole` tiles of [`reduce_tiles`] by plain folds, portably.
fn reduce_tiles_plain(
    mins: &[u8],
    maxs: &[u8],
    sums: &[u16],
    tile_min: &mut [u8],
    tile_max: &mut [u8],
    tile_sum: &mut [u16],
    whole: usize,
) {
    for i in 0..whole {
        let c = i * TILE..(i + 1) * TILE;
        tile_min[i] = mins[c.clone()].iter().fold(u8::MAX, |m, &v| m.min(v));
        tile_max[i] = maxs[c.clone()].iter().fold(0, |m, &v| m.max(v));
        tile_sum[i] = sums[c].iter().sum();
    }
}

/// Proof that the CPU has AVX2: made only by [`Avx2::detect`], it lets the
/// AVX2 kernels of the smoothed difference be called without `unsafe`.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub struct Avx2(());

/// Pixels of one step of the smoothing kernel.
#[cfg(target_arch = "x86_64")]
const STEP: usize = 32;

/// Length of a padded difference row of `width` pixels for
/// [`Avx2::difference_row`] and [`Avx2::smooth_tile_row`]: the row one
/// byte in, its ends repeated once on either side, and room for the last
/// step's loads past the end.
#[cfg(target_arch = "x86_64")]
pub fn padded_len(width: usize) -> usize {
    width.div_ceil(STEP) * STEP + 2
}

#[cfg(target_arch = "x86_64")]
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

/// The running column-wise extrema and sums of a tile row of bins, one
/// entry a bin column, which [`Avx2::pool_rows`] and [`pool_tail`] fold
/// each row of bins into as they write it (the tile statistics of the
/// half-resolution pass, without a second sweep over the row).
pub struct BinColumns<'a> {
    /// Least bin so far, per column.
    pub min: &'a mut [u8],
    /// Greatest bin so far, per column.
    pub max: &'a mut [u8],
    /// Sum of the bins so far, per column (at most 257 rows of 255).
    pub sum: &'a mut [u16],
}

impl BinColumns<'_> {
    /// Folds bin value `v` into column `b`.
    #[inline(always)]
    pub fn fold(&mut self, b: usize, v: u8) {
        self.min[b] = self.min[b].min(v);
        self.max[b] = self.max[b].max(v);
        self.sum[b] += u16::from(v);
    }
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
#[cfg(target_arch = "x86_64")]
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

/// Bins of columns `from..` of [`Avx2::pool_rows`] (and of the portable
/// pass), one at a time, folded into `cols` as well; `from` must be even.
/// Returns the brightest LED-on pixel of those columns.
pub fn pool_tail(
    on0: &[u8],
    off0: &[u8],
    on1: &[u8],
    off1: &[u8],
    out: &mut [u8],
    cols: &mut BinColumns<'_>,
    from: usize,
) -> u8 {
    debug_assert!(from % 2 == 0, "a bin starts at an even column");
    let w = on0.len();
    let mut top = 0u8;
    let mut x = from;
    while x < w {
        let x1 = (x + 1).min(w - 1);
        let d = |a: &[u8], b: &[u8], c: usize| u16::from(a[c].saturating_sub(b[c]));
        let sum = d(on0, off0, x) + d(on0, off0, x1) + d(on1, off1, x) + d(on1, off1, x1);
        let (b, v) = (x / 2, ((sum + 2) >> 2) as u8);
        out[b] = v;
        cols.fold(b, v);
        top = top.max(on0[x]).max(on0[x1]).max(on1[x]).max(on1[x1]);
        x += 2;
    }
    top
}

/// Bit `x % 64` of `bits[x / 64]` is set when `row[x] > thr[x]`: one
/// threshold per pixel (the half-resolution pass, whose tiles are too
/// narrow for [`bits_above`]). `thr` and `bits` must be as long as `row`
/// and `row.len().div_ceil(64)`.
pub fn bits_above_each(row: &[u8], thr: &[u8], bits: &mut [u64]) {
    assert!(thr.len() >= row.len() && bits.len() >= row.len().div_ceil(64));
    #[cfg(target_arch = "x86_64")]
    let done = if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above; the sizes are
        // checked above that.
        unsafe { bits_above_each_avx2(row, thr, bits) }
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    for (w, out) in bits
        .iter_mut()
        .enumerate()
        .take(row.len().div_ceil(64))
        .skip(done)
    {
        let base = w * 64;
        let end = (base + 64).min(row.len());
        let mut word = 0u64;
        for (k, (&d, &t)) in row[base..end].iter().zip(&thr[base..end]).enumerate() {
            word |= u64::from(d > t) << k;
        }
        *out = word;
    }
}

/// Whole 64-pixel words of [`bits_above_each`] with AVX2; returns how many.
///
/// # Safety
/// The CPU must have AVX2, and `thr` must be at least as long as `row`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bits_above_each_avx2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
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

/// [`Avx2::difference_row`], 32 pixels a step.
///
/// # Safety
/// The CPU must have AVX2; `off` must be as long as `on` and `out` at least
/// [`padded_len`]`(on.len())` bytes long.
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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

/// `ln 2` split so that `e * LN2_HI` is exact for exponents up to 2^9.
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;

/// The natural logarithm of a positive normal `x`, to about 2e-7 of the
/// larger of 1 and the result: `x = m 2^e` with `m` in `[sqrt 1/2, sqrt
/// 2)`, and `ln m = 2 atanh s` with `s = (m - 1) / (m + 1)`, by its series
/// to `s^9`. Written op for op like the lanes of its vector twin (used by
/// [`Avx2::profile_rises`]), so both give the same bits (no FMA either
/// side). Other inputs give a meaningless value, never a panic.
#[inline]
pub fn ln_f32(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    // m in [1, 2): above sqrt 2 halve it (exact) and count one more.
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let p = 2.0 + z * (0.666_666_7 + z * (0.4 + z * (0.285_714_3 + z * 0.222_222_22)));
    let ef = e as f32;
    ef * LN2_HI + (s * p + ef * LN2_LO)
}

/// Offset in `[-0.5, 0.5]` of the peak of three samples `a`, `b`, `c`
/// around a maximum `b`: a Gaussian through them (a parabola through their
/// logarithms) when all are positive, a parabola through them otherwise,
/// 0 where the curve has no maximum. In f32 (the samples are f32, and its
/// rounding, about 1e-7 of a sample, is far below their noise), with
/// [`ln_f32`], so that the vector scan gives the same bits.
#[inline]
pub fn peak_offset(a: f32, b: f32, c: f32) -> f32 {
    let off = if a > 0.0 && c > 0.0 {
        // ln a - 2 ln b + ln c and ln a - ln c, with two logarithms.
        let den = ln_f32(a * c / (b * b));
        if den < 0.0 {
            0.5 * ln_f32(a / c) / den
        } else {
            0.0
        }
    } else {
        let den = a - 2.0 * b + c;
        if den < 0.0 { 0.5 * (a - c) / den } else { 0.0 }
    };
    off.clamp(-0.5, 0.5)
}

/// Samples of an edge profile the vector scan reads: a search window of
/// three pixels either side of the predicted edge (the detector's default),
/// `2 * 3 + 2` samples.
#[cfg(target_arch = "x86_64")]
pub const PROFILE_LEN: usize = 8;

/// Scanlines one call of [`Avx2::profile_rises`] reads, one a lane.
#[cfg(target_arch = "x86_64")]
pub const RISE_LANES: usize = 8;

/// What [`Avx2::profile_rises`] found on each scanline.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RiseLanes {
    /// 0: no edge point; 1: a rise (the fields below hold it); 2: the
    /// LED-on samples hold a saturated pixel.
    pub status: [u8; RISE_LANES],
    /// The sample `k` the steepest rise starts from (it runs to `k + 1`).
    pub best: [u8; RISE_LANES],
    /// That rise, `v[k + 1] - v[k]`.
    pub rise: [f32; RISE_LANES],
    /// Where the derivative peaks, in samples from the middle of the rise:
    /// [`peak_offset`] of the rises before, at and after it.
    pub offset: [f32; RISE_LANES],
}

/// The buffer positions of one batch of profiles for
/// [`Avx2::profile_rises`]: sample `j` of lane `l` is pixel
/// `on_start[l] + j * on_walk` of the LED-on buffer and `off_start[l] + j *
/// off_walk` of the LED-off one.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy, Default)]
pub struct ProfileStarts {
    /// Each lane's first LED-on pixel.
    pub on_start: [i32; RISE_LANES],
    /// Each lane's first LED-off pixel.
    pub off_start: [i32; RISE_LANES],
    /// Step from one sample to the next in the LED-on buffer.
    pub on_walk: i32,
    /// Step from one sample to the next in the LED-off buffer.
    pub off_walk: i32,
}

/// Whether a profile of [`PROFILE_LEN`] samples from buffer position
/// `start`, `walk` apart, and the three bytes after each (a gather reads
/// four) lie inside a buffer of `len` bytes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn profile_fits(start: i64, walk: i64, len: usize) -> bool {
    let end = start + (PROFILE_LEN as i64 - 1) * walk;
    start.min(end) >= 0 && start.max(end) + 3 < len as i64
}

#[cfg(target_arch = "x86_64")]
impl ProfileStarts {
    /// Whether every lane's profile fits buffers of these lengths
    /// ([`profile_fits`]).
    fn fits(&self, on_len: usize, off_len: usize) -> bool {
        (0..RISE_LANES).all(|l| {
            profile_fits(self.on_start[l].into(), self.on_walk.into(), on_len)
                && profile_fits(self.off_start[l].into(), self.off_walk.into(), off_len)
        })
    }
}

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// The origins of scanlines across an edge running along `t`, one a
    /// lane: for the pixel positions `(px[i], py[i])`, the nearest column
    /// `x0` (if `horizontal`, the edge running more along x than y) and the
    /// row `y0` nearest the edge's crossing of it, `py + (x0 - px) t.y /
    /// t.x`, or the nearest row and the column nearest the crossing, each
    /// rounded half away from zero. The same operations as the edge stage's
    /// `scan_origin`, four lanes a step, so the same integers; a lane
    /// beyond 2^30 pixels (or not a number) takes the scalar rounding.
    #[allow(clippy::too_many_arguments)]
    pub fn scan_origins(
        self,
        horizontal: bool,
        px: &[f64],
        py: &[f64],
        t: [f64; 2],
        ox: &mut [i64],
        oy: &mut [i64],
    ) {
        let n = px.len();
        assert!(py.len() == n && ox.len() >= n && oy.len() >= n);
        // SAFETY: `self` proves the CPU has AVX2; the lengths are checked.
        unsafe { scan_origins_avx2(horizontal, px, py, t, ox, oy) }
    }

    /// Eight edge profiles at once, a lane each: the linear difference
    /// `v[j] = lut[on] - lut[off]` of their [`PROFILE_LEN`] samples, and
    /// of each the search of the edge stage's `locate_rise` over the whole
    /// profile — the steepest rise `v[k + 1] - v[k]` (the first of equal
    /// ones), refused if it is below `min_step`, at either end, or where
    /// the samples before it vary by more than half the step from their
    /// least to `v[k + 1]` (a lit outside) — with the same operations, so
    /// the same bits. A profile with a saturated LED-on sample is marked
    /// so before anything else. Panics unless every sample lies inside the
    /// buffers (with three bytes to spare) and they are shorter than
    /// `i32::MAX`.
    pub fn profile_rises(
        self,
        on: &[u8],
        off: &[u8],
        starts: &ProfileStarts,
        lut: &[f32; 256],
        min_step: f32,
    ) -> RiseLanes {
        assert!(on.len() < i32::MAX as usize && off.len() < i32::MAX as usize);
        assert!(
            starts.fits(on.len(), off.len()),
            "profile outside the frames"
        );
        // SAFETY: `self` proves the CPU has AVX2, and every gathered
        // 4-byte word lies inside its buffer (checked just above).
        unsafe { profile_rises_avx2(on, off, starts, lut, min_step) }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
impl Avx2 {
    /// [`ln_f32`] of eight lanes by the vector code.
    fn ln_lanes(self, x: [f32; 8]) -> [f32; 8] {
        use std::arch::x86_64::{_mm256_loadu_ps, _mm256_storeu_ps};
        let mut out = [0f32; 8];
        // SAFETY: `self` proves AVX2; the arrays are 32 bytes.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), ln_ps(_mm256_loadu_ps(x.as_ptr()))) };
        out
    }

    /// [`peak_offset`] of eight lanes by the vector code.
    fn peak_offset_lanes(self, a: [f32; 8], b: [f32; 8], c: [f32; 8]) -> [f32; 8] {
        use std::arch::x86_64::{_mm256_loadu_ps, _mm256_storeu_ps};
        let mut out = [0f32; 8];
        // SAFETY: `self` proves AVX2; the arrays are 32 bytes.
        unsafe {
            let (a, b, c) = (
                _mm256_loadu_ps(a.as_ptr()),
                _mm256_loadu_ps(b.as_ptr()),
                _mm256_loadu_ps(c.as_ptr()),
            );
            _mm256_storeu_ps(out.as_mut_ptr(), peak_offset_ps(a, b, c));
        }
        out
    }
}

/// The [`PROFILE_LEN`] pixels of eight profiles from one buffer, a vector
/// of lane values each: pixel `start[l] + j * walk` of `data` as lane `l`
/// of vector `j`. Profiles along a row (`walk` of 1 or -1) take two 4-byte
/// gathers a lane, each word holding four of its samples; others one a
/// sample.
///
/// # Safety
/// The CPU must have AVX2, and the four bytes from every sample's position
/// must lie inside `data`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gather_profile_bytes(
    data: &[u8],
    start: &[i32; RISE_LANES],
    walk: i32,
) -> [std::arch::x86_64::__m256i; PROFILE_LEN] {
    use std::arch::x86_64::{
        __m256i, _mm256_add_epi32, _mm256_and_si256, _mm256_i32gather_epi32, _mm256_loadu_si256,
        _mm256_set1_epi32, _mm256_setzero_si256, _mm256_srlv_epi32,
    };
    let byte = _mm256_set1_epi32(0xff);
    // SAFETY: `start` is eight i32, 32 bytes.
    let first = unsafe { _mm256_loadu_si256(start.as_ptr().cast::<__m256i>()) };
    let mut out = [_mm256_setzero_si256(); PROFILE_LEN];
    let ptr = data.as_ptr().cast::<i32>();
    let byte_of = |word: __m256i, k: i32| {
        _mm256_and_si256(_mm256_srlv_epi32(word, _mm256_set1_epi32(8 * k)), byte)
    };
    if walk == 1 || walk == -1 {
        // Along +x the word at sample 0 holds samples 0..4 in its bytes
        // 0..4 and the one at sample 4 the rest; along -x the word ending
        // at sample 0 holds samples 3..0 and the one ending at sample 4
        // samples 7..4. Every word lies within the samples' span.
        let (w0, w1) = if walk == 1 {
            (first, _mm256_add_epi32(first, _mm256_set1_epi32(4)))
        } else {
            (
                _mm256_add_epi32(first, _mm256_set1_epi32(-3)),
                _mm256_add_epi32(first, _mm256_set1_epi32(-7)),
            )
        };
        // SAFETY: both words lie inside the samples' span, which the
        // caller guarantees inside `data`.
        let (w0, w1) = unsafe {
            (
                _mm256_i32gather_epi32::<1>(ptr, w0),
                _mm256_i32gather_epi32::<1>(ptr, w1),
            )
        };
        for (j, o) in out.iter_mut().enumerate() {
            let (word, k) = if j < 4 {
                (w0, j as i32)
            } else {
                (w1, j as i32 - 4)
            };
            *o = byte_of(word, if walk == 1 { k } else { 3 - k });
        }
    } else {
        let (mut at, step) = (first, _mm256_set1_epi32(walk));
        for o in &mut out {
            // SAFETY: the caller guarantees the four bytes from every
            // sample's position inside `data`.
            *o = _mm256_and_si256(unsafe { _mm256_i32gather_epi32::<1>(ptr, at) }, byte);
            at = _mm256_add_epi32(at, step);
        }
    }
    out
}

/// [`Avx2::scan_origins`].
///
/// # Safety
/// The CPU must have AVX2; `py` as long as `px`, `ox` and `oy` at least.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scan_origins_avx2(
    horizontal: bool,
    px: &[f64],
    py: &[f64],
    t: [f64; 2],
    ox: &mut [i64],
    oy: &mut [i64],
) {
    use super::linear::round_i64;
    use std::arch::x86_64::{
        __m128i, __m256d, _CMP_GE_OQ, _CMP_LE_OQ, _CMP_LT_OQ, _MM_FROUND_NO_EXC,
        _MM_FROUND_TO_ZERO, _mm_storeu_si128, _mm256_add_pd, _mm256_and_pd, _mm256_andnot_pd,
        _mm256_cmp_pd, _mm256_cvttpd_epi32, _mm256_div_pd, _mm256_loadu_pd, _mm256_movemask_pd,
        _mm256_mul_pd, _mm256_round_pd, _mm256_set1_pd, _mm256_sub_pd,
    };
    // Along the edge's main direction the nearest integer; across it the
    // crossing, `c + (a0 - a) * ta / tb`.
    let (along, across, ta_s, tb_s) = if horizontal {
        (px, py, t[1], t[0])
    } else {
        (py, px, t[0], t[1])
    };
    // One lane the scalar way (`scan_origin`'s operations).
    let scalar = |i: usize| {
        let a0 = round_i64(along[i]);
        (
            a0,
            round_i64(across[i] + (a0 as f64 - along[i]) * ta_s / tb_s),
        )
    };
    let n = px.len();
    let one = _mm256_set1_pd(1.0);
    let (half, neg_half) = (_mm256_set1_pd(0.5), _mm256_set1_pd(-0.5));
    let limit = _mm256_set1_pd(f64::from(1u32 << 30));
    let sign = _mm256_set1_pd(-0.0);
    // `round_i64` of integral-valued doubles: trunc, then one more or less
    // where the remainder reaches a half.
    let round = |x: __m256d| {
        let t = _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(x);
        let r = _mm256_sub_pd(x, t);
        _mm256_sub_pd(
            _mm256_add_pd(t, _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(r, half), one)),
            _mm256_and_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(r, neg_half), one),
        )
    };
    let small = |x: __m256d| _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_andnot_pd(sign, x), limit);
    let (ta, tb) = (_mm256_set1_pd(ta_s), _mm256_set1_pd(tb_s));
    let (out_along, out_across) = if horizontal { (ox, oy) } else { (oy, ox) };
    let whole = n / 4 * 4;
    for i in (0..whole).step_by(4) {
        // SAFETY: i + 4 <= n, the length of `along` and `across`.
        let (a, c) = unsafe {
            (
                _mm256_loadu_pd(along.as_ptr().add(i)),
                _mm256_loadu_pd(across.as_ptr().add(i)),
            )
        };
        let a0 = round(a);
        let arg = _mm256_add_pd(
            c,
            _mm256_div_pd(_mm256_mul_pd(_mm256_sub_pd(a0, a), ta), tb),
        );
        let c0 = round(arg);
        let fine = _mm256_movemask_pd(_mm256_and_pd(small(a), small(arg)));
        let (mut ia, mut ic) = ([0i32; 4], [0i32; 4]);
        // SAFETY: the arrays are 16 bytes.
        unsafe {
            _mm_storeu_si128(ia.as_mut_ptr().cast::<__m128i>(), _mm256_cvttpd_epi32(a0));
            _mm_storeu_si128(ic.as_mut_ptr().cast::<__m128i>(), _mm256_cvttpd_epi32(c0));
        }
        for k in 0..4 {
            if fine & (1 << k) != 0 {
                out_along[i + k] = i64::from(ia[k]);
                out_across[i + k] = i64::from(ic[k]);
            } else {
                (out_along[i + k], out_across[i + k]) = scalar(i + k);
            }
        }
    }
    for i in whole..n {
        (out_along[i], out_across[i]) = scalar(i);
    }
}

/// [`Avx2::profile_rises`].
///
/// # Safety
/// The CPU must have AVX2, and for every lane and sample the four bytes
/// from the sample's position must lie inside its buffer.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn profile_rises_avx2(
    on: &[u8],
    off: &[u8],
    starts: &ProfileStarts,
    lut: &[f32; 256],
    min_step: f32,
) -> RiseLanes {
    use std::arch::x86_64::{
        __m256i, _CMP_GT_OQ, _CMP_LT_OQ, _mm256_blendv_epi8, _mm256_blendv_ps, _mm256_castps_si256,
        _mm256_castsi256_ps, _mm256_cmp_ps, _mm256_cmpeq_epi32, _mm256_cmpgt_epi32,
        _mm256_i32gather_ps, _mm256_max_ps, _mm256_min_ps, _mm256_mul_ps, _mm256_or_si256,
        _mm256_set1_epi32, _mm256_set1_ps, _mm256_setzero_si256, _mm256_storeu_ps,
        _mm256_storeu_si256, _mm256_sub_ps,
    };
    let byte = _mm256_set1_epi32(0xff);
    // SAFETY: the caller guarantees four bytes from every lane's sample
    // positions inside the buffers.
    let (on_px, off_px) = unsafe {
        (
            gather_profile_bytes(on, &starts.on_start, starts.on_walk),
            gather_profile_bytes(off, &starts.off_start, starts.off_walk),
        )
    };
    let mut saturated = _mm256_setzero_si256();
    let mut v = [_mm256_set1_ps(0.0); PROFILE_LEN];
    for (j, vj) in v.iter_mut().enumerate() {
        let (a, b) = (on_px[j], off_px[j]);
        saturated = _mm256_or_si256(saturated, _mm256_cmpeq_epi32(a, byte));
        // SAFETY: the table indices are bytes, inside its 256 entries.
        *vj = unsafe {
            _mm256_sub_ps(
                _mm256_i32gather_ps::<4>(lut.as_ptr(), a),
                _mm256_i32gather_ps::<4>(lut.as_ptr(), b),
            )
        };
    }
    // The rises between neighbours, d[k] between v[k] and v[k + 1], and the
    // first steepest one.
    let mut d = [_mm256_set1_ps(0.0); PROFILE_LEN - 1];
    for k in 0..PROFILE_LEN - 1 {
        d[k] = _mm256_sub_ps(v[k + 1], v[k]);
    }
    let (mut best_d, mut best) = (d[0], _mm256_setzero_si256());
    for (k, &dk) in d.iter().enumerate().skip(1) {
        let steeper = _mm256_cmp_ps::<_CMP_GT_OQ>(dk, best_d);
        best_d = _mm256_blendv_ps(best_d, dk, steeper);
        best = _mm256_blendv_epi8(
            best,
            _mm256_set1_epi32(k as i32),
            _mm256_castps_si256(steeper),
        );
    }
    // Per lane: the samples before the rise (their least and greatest),
    // the one after it, and the rises either side of it.
    let (mut least, mut most) = (_mm256_set1_ps(f32::MAX), _mm256_set1_ps(f32::MIN));
    let (mut inside, mut before, mut after) = (v[0], d[0], d[0]);
    for j in 0..PROFILE_LEN - 1 {
        let jv = _mm256_set1_epi32(j as i32);
        let is_before = _mm256_castsi256_ps(_mm256_cmpgt_epi32(best, jv));
        least = _mm256_blendv_ps(least, _mm256_min_ps(least, v[j]), is_before);
        most = _mm256_blendv_ps(most, _mm256_max_ps(most, v[j]), is_before);
        // v[best + 1] is v[j + 1] where best == j; d[best - 1] is d[j]
        // where best == j + 1, and d[best + 1] where best == j - 1.
        let at = _mm256_castsi256_ps(_mm256_cmpeq_epi32(best, jv));
        inside = _mm256_blendv_ps(inside, v[j + 1], at);
        let ahead = _mm256_castsi256_ps(_mm256_cmpeq_epi32(best, _mm256_set1_epi32(j as i32 + 1)));
        before = _mm256_blendv_ps(before, d[j], ahead);
        let behind = _mm256_castsi256_ps(_mm256_cmpeq_epi32(best, _mm256_set1_epi32(j as i32 - 1)));
        after = _mm256_blendv_ps(after, d[j], behind);
    }
    let offset = peak_offset_ps(before, best_d, after);
    let weak = _mm256_cmp_ps::<_CMP_LT_OQ>(best_d, _mm256_set1_ps(min_step));
    let lit_outside = _mm256_cmp_ps::<_CMP_GT_OQ>(
        _mm256_sub_ps(most, least),
        _mm256_mul_ps(_mm256_set1_ps(0.5), _mm256_sub_ps(inside, least)),
    );
    let mut out = RiseLanes::default();
    let (mut best_i, mut weak_i, mut lit_i, mut sat_i) =
        ([0i32; 8], [0i32; 8], [0i32; 8], [0i32; 8]);
    // SAFETY: every array written is eight 4-byte lanes, 32 bytes.
    unsafe {
        _mm256_storeu_si256(best_i.as_mut_ptr().cast::<__m256i>(), best);
        _mm256_storeu_si256(
            weak_i.as_mut_ptr().cast::<__m256i>(),
            _mm256_castps_si256(weak),
        );
        _mm256_storeu_si256(
            lit_i.as_mut_ptr().cast::<__m256i>(),
            _mm256_castps_si256(lit_outside),
        );
        _mm256_storeu_si256(sat_i.as_mut_ptr().cast::<__m256i>(), saturated);
        _mm256_storeu_ps(out.rise.as_mut_ptr(), best_d);
        _mm256_storeu_ps(out.offset.as_mut_ptr(), offset);
    }
    for l in 0..RISE_LANES {
        let k = best_i[l];
        out.best[l] = k as u8;
        out.status[l] = if sat_i[l] != 0 {
            2
        } else if weak_i[l] != 0 || k == 0 || k + 1 >= PROFILE_LEN as i32 - 1 || lit_i[l] != 0 {
            0
        } else {
            1
        };
    }
    out
}

/// [`ln_f32`] on eight lanes, op for op.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn ln_ps(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::{
        _CMP_GT_OQ, _mm256_add_ps, _mm256_and_si256, _mm256_blendv_ps, _mm256_castps_si256,
        _mm256_castsi256_ps, _mm256_cmp_ps, _mm256_cvtepi32_ps, _mm256_div_ps, _mm256_mul_ps,
        _mm256_or_si256, _mm256_set1_epi32, _mm256_set1_ps, _mm256_srli_epi32, _mm256_sub_epi32,
        _mm256_sub_ps,
    };
    let bits = _mm256_castps_si256(x);
    let e = _mm256_sub_epi32(
        _mm256_and_si256(_mm256_srli_epi32::<23>(bits), _mm256_set1_epi32(0xff)),
        _mm256_set1_epi32(127),
    );
    let m = _mm256_castsi256_ps(_mm256_or_si256(
        _mm256_and_si256(bits, _mm256_set1_epi32(0x007f_ffff)),
        _mm256_set1_epi32(0x3f80_0000),
    ));
    let big = _mm256_cmp_ps::<_CMP_GT_OQ>(m, _mm256_set1_ps(std::f32::consts::SQRT_2));
    let m = _mm256_blendv_ps(m, _mm256_mul_ps(m, _mm256_set1_ps(0.5)), big);
    // A true comparison is all ones, -1: subtracting it counts one more.
    let e = _mm256_sub_epi32(e, _mm256_castps_si256(big));
    let one = _mm256_set1_ps(1.0);
    let s = _mm256_div_ps(_mm256_sub_ps(m, one), _mm256_add_ps(m, one));
    let z = _mm256_mul_ps(s, s);
    let c = |v: f32| _mm256_set1_ps(v);
    let p = _mm256_add_ps(c(0.285_714_3), _mm256_mul_ps(z, c(0.222_222_22)));
    let p = _mm256_add_ps(c(0.4), _mm256_mul_ps(z, p));
    let p = _mm256_add_ps(c(0.666_666_7), _mm256_mul_ps(z, p));
    let p = _mm256_add_ps(c(2.0), _mm256_mul_ps(z, p));
    let ef = _mm256_cvtepi32_ps(e);
    _mm256_add_ps(
        _mm256_mul_ps(ef, c(LN2_HI)),
        _mm256_add_ps(_mm256_mul_ps(s, p), _mm256_mul_ps(ef, c(LN2_LO))),
    )
}

/// [`peak_offset`] on eight lanes, op for op (both branches computed, the
/// lane's chosen).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn peak_offset_ps(
    a: std::arch::x86_64::__m256,
    b: std::arch::x86_64::__m256,
    c: std::arch::x86_64::__m256,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::{
        _CMP_GT_OQ, _CMP_LT_OQ, _mm256_add_ps, _mm256_and_ps, _mm256_blendv_ps, _mm256_cmp_ps,
        _mm256_div_ps, _mm256_max_ps, _mm256_min_ps, _mm256_mul_ps, _mm256_set1_ps,
        _mm256_setzero_ps, _mm256_sub_ps,
    };
    let zero = _mm256_setzero_ps();
    let half = _mm256_set1_ps(0.5);
    let positive = _mm256_and_ps(
        _mm256_cmp_ps::<_CMP_GT_OQ>(a, zero),
        _mm256_cmp_ps::<_CMP_GT_OQ>(c, zero),
    );
    let den_g = ln_ps(_mm256_div_ps(_mm256_mul_ps(a, c), _mm256_mul_ps(b, b)));
    let off_g = _mm256_div_ps(_mm256_mul_ps(half, ln_ps(_mm256_div_ps(a, c))), den_g);
    let off_g = _mm256_blendv_ps(zero, off_g, _mm256_cmp_ps::<_CMP_LT_OQ>(den_g, zero));
    let den_p = _mm256_add_ps(_mm256_sub_ps(a, _mm256_mul_ps(_mm256_set1_ps(2.0), b)), c);
    let off_p = _mm256_div_ps(_mm256_mul_ps(half, _mm256_sub_ps(a, c)), den_p);
    let off_p = _mm256_blendv_ps(zero, off_p, _mm256_cmp_ps::<_CMP_LT_OQ>(den_p, zero));
    let off = _mm256_blendv_ps(off_p, off_g, positive);
    _mm256_min_ps(_mm256_max_ps(off, _mm256_set1_ps(-0.5)), half)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The next byte of a linear congruential sequence.
    fn next_byte(seed: &mut u64) -> u8 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 56) as u8
    }

    #[test]
    fn bits_above_each_matches_a_plain_comparison() {
        let mut seed = 0x1234_5678_9abc_def1u64;
        for len in [1usize, 5, 63, 64, 65, 128, 320, 321] {
            let mut next = || next_byte(&mut seed);
            let row: Vec<u8> = (0..len).map(|_| next()).collect();
            let mut thr: Vec<u8> = (0..len).map(|_| next()).collect();
            thr[0] = u8::MAX;
            let mut want = vec![0u64; len.div_ceil(64)];
            for (x, (&d, &t)) in row.iter().zip(&thr).enumerate() {
                want[x / 64] |= u64::from(d > t) << (x % 64);
            }
            let mut got = vec![!0u64; len.div_ceil(64)];
            bits_above_each(&row, &thr, &mut got);
            assert_eq!(got, want, "length {len}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_pooling_matches_the_plain_one() {
        let Some(avx2) = Avx2::detect() else {
            eprintln!("no AVX2 here: the pooling kernel is not run");
            return;
        };
        let mut seed = 0x0fed_cba9_8765_4321u64;
        for w in [1usize, 2, 3, 63, 64, 65, 127, 128, 129, 640, 641] {
            let mut next = || next_byte(&mut seed);
            let mut rows: Vec<Vec<u8>> = (0..4).map(|_| (0..w).map(|_| next()).collect()).collect();
            // The extremes: all saturated against nothing.
            if w == 129 {
                rows[0].fill(255);
                rows[1].fill(0);
                rows[2].fill(255);
                rows[3].fill(0);
            }
            let (a0, b0, a1, b1) = (&rows[0], &rows[1], &rows[2], &rows[3]);
            let bins = w.div_ceil(2);
            // Columns already holding a row, so that the fold shows.
            let (mut mn, mut mx, mut sm) = (vec![0u8; bins], vec![0u8; bins], vec![0u16; bins]);
            for i in 0..bins {
                (mn[i], mx[i], sm[i]) = (next(), next(), u16::from(next()));
            }
            let (mut mn2, mut mx2, mut sm2) = (mn.clone(), mx.clone(), sm.clone());
            let mut want = vec![0u8; bins];
            let mut cols = BinColumns {
                min: &mut mn,
                max: &mut mx,
                sum: &mut sm,
            };
            let want_top = pool_tail(a0, b0, a1, b1, &mut want, &mut cols, 0);
            for (i, &v) in want.iter().enumerate() {
                let cols = [2 * i, (2 * i + 1).min(w - 1)];
                let sum: u32 = cols
                    .iter()
                    .map(|&c| {
                        u32::from(a0[c].saturating_sub(b0[c]))
                            + u32::from(a1[c].saturating_sub(b1[c]))
                    })
                    .sum();
                assert_eq!(u32::from(v), (sum + 2) / 4, "width {w}, bin {i}");
                assert_eq!(mn[i], mn2[i].min(v), "width {w}, bin {i}");
                assert_eq!(mx[i], mx2[i].max(v), "width {w}, bin {i}");
                assert_eq!(sm[i], sm2[i] + u16::from(v), "width {w}, bin {i}");
            }
            let top = a0.iter().chain(a1.iter()).fold(0u8, |m, &v| m.max(v));
            assert_eq!(want_top, top);
            let mut got = vec![0u8; bins];
            let mut cols = BinColumns {
                min: &mut mn2,
                max: &mut mx2,
                sum: &mut sm2,
            };
            assert_eq!(
                avx2.pool_rows(a0, b0, a1, b1, &mut got, &mut cols),
                top,
                "width {w}"
            );
            assert_eq!(got, want, "width {w}");
            assert_eq!((mn2, mx2, sm2), (mn, mx, sm), "width {w}");
        }
    }

    fn plain(row: &[u8], thr: &[u8]) -> Vec<u64> {
        let mut bits = vec![0u64; row.len().div_ceil(64)];
        for (x, &d) in row.iter().enumerate() {
            bits[x / 64] |= u64::from(d > thr[x / TILE]) << (x % 64);
        }
        bits
    }

    #[test]
    fn the_logarithm_is_accurate_and_its_lanes_agree() {
        let mut seed = 7u64;
        let mut worst = 0f64;
        for i in 0..20_000 {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            // Over 1e-20 .. 1e20, and around 1 where the series is tested
            // hardest.
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let x = if i % 2 == 0 {
                10f64.powf(-20.0 + 40.0 * u) as f32
            } else {
                (0.5 + u) as f32
            };
            let got = ln_f32(x);
            // Against the exact value, in units of the larger of 1 and
            // the result (f32 rounds a result of 40 to 4e-6).
            let exact = f64::from(x).ln();
            worst = worst.max((f64::from(got) - exact).abs() / exact.abs().max(1.0));
            #[cfg(target_arch = "x86_64")]
            if let Some(avx2) = Avx2::detect() {
                let lanes = avx2.ln_lanes([x; 8]);
                assert!(lanes.iter().all(|l| l.to_bits() == got.to_bits()), "{x}");
                // And the peak offsets, over every branch.
                let (a, b, c) = (x - 1.0, 1.0 + x * 0.5, 1.0 - x * 0.25);
                let want = peak_offset(a, b, c);
                let got = avx2.peak_offset_lanes([a; 8], [b; 8], [c; 8]);
                assert!(
                    got.iter().all(|l| l.to_bits() == want.to_bits()),
                    "{a} {b} {c}"
                );
            }
        }
        assert!(worst < 2e-7, "{worst}");
    }

    #[test]
    fn rows_give_the_bits_of_the_plain_comparison() {
        for width in [0usize, 1, 7, 8, 63, 64, 65, 130, 640, 641] {
            let row: Vec<u8> = (0..width).map(|x| ((x * 89 + x / 3) % 256) as u8).collect();
            let thr: Vec<u8> = (0..width.div_ceil(TILE))
                .map(|i| [0u8, 254, 255, 127, 128, 37, 200, 1][i % 8])
                .collect();
            let want = plain(&row, &thr);
            let mut bits = vec![0xdead_beefu64; width.div_ceil(64)];
            bits_above(&row, &thr, &mut bits);
            assert_eq!(bits, want, "width {width}");
            // The portable version, whatever this machine runs.
            let mut words = vec![0u64; width.div_ceil(64)];
            let whole = bits_above_words(&row, &thr, &mut words);
            assert_eq!(whole, width / 64);
            assert_eq!(words[..whole], want[..whole], "width {width}");
            // The SSE2 version, which AVX2 machines do not run otherwise.
            #[cfg(target_arch = "x86_64")]
            {
                let mut words = vec![0u64; width.div_ceil(64)];
                assert_eq!(bits_above_sse2(&row, &thr, &mut words), whole);
                assert_eq!(words[..whole], want[..whole], "width {width}");
            }
        }
    }

    #[test]
    fn every_byte_against_every_threshold() {
        // All 256 values in a row of 256 pixels (each tile a shuffled run),
        // against each threshold in turn.
        let row: Vec<u8> = (0..=255u8).map(|v| v.wrapping_mul(167)).collect();
        for t in 0..=u8::MAX {
            let thr = vec![t; 32];
            let mut bits = vec![0u64; 4];
            bits_above(&row, &thr, &mut bits);
            assert_eq!(bits, plain(&row, &thr), "threshold {t}");
            #[cfg(target_arch = "x86_64")]
            {
                let mut words = vec![0u64; 4];
                bits_above_sse2(&row, &thr, &mut words);
                assert_eq!(words, plain(&row, &thr), "SSE2, threshold {t}");
            }
        }
    }

    #[test]
    fn tile_reductions_match_plain_folds() {
        for width in [0usize, 7, 8, 15, 16, 24, 640, 643] {
            let mins: Vec<u8> = (0..width).map(|x| ((x * 131 + 7) % 256) as u8).collect();
            let maxs: Vec<u8> = (0..width).map(|x| ((x * 71 + 3) % 256) as u8).collect();
            let sums: Vec<u16> = (0..width).map(|x| ((x * 977) % 2041) as u16).collect();
            let tiles = width / TILE;
            let (mut a, mut b, mut c) = (vec![9u8; tiles], vec![9u8; tiles], vec![9u16; tiles]);
            assert_eq!(
                reduce_tiles(&mins, &maxs, &sums, &mut a, &mut b, &mut c),
                tiles
            );
            // The portable version gives the same, whatever this machine runs.
            let (mut pa, mut pb, mut pc) = (vec![7u8; tiles], vec![7u8; tiles], vec![7u16; tiles]);
            reduce_tiles_plain(&mins, &maxs, &sums, &mut pa, &mut pb, &mut pc, tiles);
            assert_eq!((&pa, &pb, &pc), (&a, &b, &c));
            for i in 0..tiles {
                let r = i * TILE..(i + 1) * TILE;
                assert_eq!(a[i], *mins[r.clone()].iter().min().unwrap_or(&0));
                assert_eq!(b[i], *maxs[r.clone()].iter().max().unwrap_or(&0));
                assert_eq!(c[i], sums[r].iter().sum::<u16>());
            }
        }
        // The extremes of the sums.
        let sums = vec![8 * 255u16; 16];
        let mut c = vec![0u16; 2];
        reduce_tiles(&[0; 16], &[0; 16], &sums, &mut [0; 2], &mut [0; 2], &mut c);
        assert_eq!(c, vec![64 * 255; 2]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_smoothing_kernels_match_plain_loops() {
        let Some(avx2) = Avx2::detect() else {
            eprintln!("no AVX2 here: the smoothing kernels are not run");
            return;
        };
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut byte = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let r = (seed >> 40) as u8;
            // A fair share of the extremes.
            match r % 8 {
                0 => 255,
                1 => 0,
                _ => r,
            }
        };
        for width in [1usize, 2, 7, 8, 31, 32, 33, 63, 65, 641] {
            let lp = padded_len(width);
            // Ten padded difference rows, each checked against the plain
            // difference; the bytes past the row start as garbage.
            let mut rows = vec![vec![0x5au8; lp]; TILE + 2];
            let mut plain = vec![vec![0u8; width]; TILE + 2];
            for (row, want) in rows.iter_mut().zip(plain.iter_mut()) {
                let on: Vec<u8> = (0..width).map(|_| byte()).collect();
                let off: Vec<u8> = (0..width).map(|_| byte()).collect();
                let top = avx2.difference_row(&on, &off, row);
                assert_eq!(top, *on.iter().max().unwrap(), "width {width}");
                for (x, w) in want.iter_mut().enumerate() {
                    *w = on[x].saturating_sub(off[x]);
                }
                assert_eq!(row[1..=width], want[..], "width {width}");
                assert_eq!((row[0], row[width + 1]), (want[0], want[width - 1]));
            }
            for n in 1..=TILE {
                let refs: Vec<&[u8]> = rows[..n + 2].iter().map(|r| &r[..]).collect();
                let tiles = width.div_ceil(TILE);
                let mut out = vec![0u8; n * width];
                let (mut mn, mut mx, mut sm) =
                    (vec![7u8; tiles], vec![7u8; tiles], vec![7u16; tiles]);
                avx2.smooth_tile_row(&refs, width, &mut out, &mut mn, &mut mx, &mut sm);
                // The plain 3 x 3 box, the row's ends repeated.
                let at = |r: usize, x: isize| {
                    u32::from(plain[r][x.clamp(0, width as isize - 1) as usize])
                };
                for r in 0..n {
                    for x in 0..width {
                        let sum: u32 = (r..r + 3)
                            .flat_map(|rr| (-1..=1).map(move |dx| (rr, x as isize + dx)))
                            .map(|(rr, xx)| at(rr, xx))
                            .sum();
                        assert_eq!(
                            u32::from(out[r * width + x]),
                            (sum * 7282) >> 16,
                            "width {width}, {n} rows, ({x}, {r})"
                        );
                    }
                }
                for t in 0..tiles {
                    let px: Vec<u8> = (0..n)
                        .flat_map(|r| {
                            let c = t * TILE..((t + 1) * TILE).min(width);
                            out[r * width..(r + 1) * width][c].to_vec()
                        })
                        .collect();
                    let case = format!("width {width}, {n} rows, tile {t}");
                    assert_eq!(mn[t], *px.iter().min().unwrap(), "{case}");
                    assert_eq!(mx[t], *px.iter().max().unwrap(), "{case}");
                    assert_eq!(
                        u32::from(sm[t]),
                        px.iter().map(|&v| u32::from(v)).sum::<u32>(),
                        "{case}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_word_version_agrees_with_the_comparison() {
        for t in 0..=u8::MAX {
            for v in 0..=u8::MAX {
                for lane in 0..8 {
                    // The other lanes hold values that would borrow or carry
                    // into this one if the lanes were not kept apart.
                    let mut bytes = [0u8, 255, 127, 128, 1, 254, 0, 255];
                    bytes[lane] = v;
                    let got = bytes_above(u64::from_le_bytes(bytes), t);
                    let want = bytes
                        .iter()
                        .enumerate()
                        .fold(0u64, |m, (k, &b)| m | (u64::from(b > t) << k));
                    assert_eq!(gather_high_bits(got), want, "lane {lane}: {v} > {t}");
                    assert_eq!(got & !0x8080_8080_8080_8080, 0);
                }
            }
        }
    }
}

//! The SSE2 kernels (the x86-64 baseline, so always there): a row's
//! foreground bits against per-tile thresholds, 16 pixels a compare and a
//! movemask, and a tile row's column extrema and sums folded into one value
//! per tile, two tiles a 16-byte vector by three shifts. Every load reads a
//! 16-byte slice of exactly 16 bytes.

use super::TILE;

/// Whole 64-pixel words of [`super::bits_above`] with SSE2; returns how many.
pub(super) fn bits_above_sse2(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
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

/// The first `2 * pairs` tiles of [`super::reduce_tiles`] with SSE2: a 16-byte
/// vector holds two tiles' columns; three shifts within each 64-bit half
/// fold its eight bytes into its lowest; eight 16-bit sums fold by a
/// multiply-add with ones and two shuffles. Returns the tiles done.
pub(super) fn reduce_tile_pairs_sse2(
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

//! The portable kernels: what the SIMD ones compute, in plain Rust, for
//! CPUs without them (the word-at-a-time foreground bits, the tile folds,
//! the last bins of a pooled row), and the scalar f32 logarithm and peak
//! offset that the AVX2 edge profiles reproduce lane for lane, bit for bit.

use super::{BinColumns, TILE};

/// Whole 64-pixel words of [`super::bits_above`], a tile (8 bytes) at a time,
/// portably; returns how many.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
pub(super) fn bits_above_words(row: &[u8], thr: &[u8], bits: &mut [u64]) -> usize {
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
pub(super) fn bytes_above(x: u64, t: u8) -> u64 {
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
pub(super) fn gather_high_bits(v: u64) -> u64 {
    ((v >> 7).wrapping_mul(0x0102_0408_1020_4080)) >> 56
}

/// The first `whole` tiles of [`super::reduce_tiles`] by plain folds, portably.
pub(super) fn reduce_tiles_plain(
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

/// Bins of columns `from..` of [`Avx2::pool_rows`](super::Avx2::pool_rows) (and of the portable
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

/// `ln 2` split so that `e * LN2_HI` is exact for exponents up to 2^9.
pub(in crate::detect::simd) const LN2_HI: f32 = 0.693_145_75;
pub(in crate::detect::simd) const LN2_LO: f32 = 1.428_606_8e-6;

/// The natural logarithm of a positive normal `x`, to about 2e-7 of the
/// larger of 1 and the result: `x = m 2^e` with `m` in `[sqrt 1/2, sqrt
/// 2)`, and `ln m = 2 atanh s` with `s = (m - 1) / (m + 1)`, by its series
/// to `s^9`. Written op for op like the lanes of its vector twin (used by
/// [`Avx2::profile_rises`](super::Avx2::profile_rises)), so both give the same bits (no FMA either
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

//! The edge stage's AVX2 kernels: eight scanline profiles at once
//! ([`Avx2::profile_rises`]: the pixels gathered, two 4-byte words a lane
//! along a row, else one a sample; through the gamma table; the steepest
//! rise, its checks and its sub-pixel peak), and the scanline origins four
//! at a time ([`Avx2::scan_origins`]). The f32 logarithm and peak offset
//! here ([`ln_ps`], [`peak_offset_ps`]) are written op for op like their
//! scalar twins ([`ln_f32`](crate::detect::simd::scalar::ln_f32), [`peak_offset`](crate::detect::simd::peak_offset)),
//! with no FMA on either side, so both give the same bits and the scalar
//! fallback of the edge stage finds the same points.
//!
//! The gathers read 4-byte words whose every position
//! [`ProfileStarts`]' check (`fits`, through [`profile_fits`]) puts inside
//! the frame's buffer first, three bytes to spare.

use super::Avx2;
use crate::detect::simd::scalar::{LN2_HI, LN2_LO};

/// Samples of an edge profile the vector scan reads: a search window of
/// three pixels either side of the predicted edge (the detector's default),
/// `2 * 3 + 2` samples.
pub const PROFILE_LEN: usize = 8;

/// Scanlines one call of [`Avx2::profile_rises`] reads, one a lane.
pub const RISE_LANES: usize = 8;

/// What [`Avx2::profile_rises`] found on each scanline.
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
    /// [`peak_offset`](crate::detect::simd::peak_offset) of the rises before, at and after it.
    pub offset: [f32; RISE_LANES],
}

/// The buffer positions of one batch of profiles for
/// [`Avx2::profile_rises`]: sample `j` of lane `l` is pixel
/// `on_start[l] + j * on_walk` of the LED-on buffer and `off_start[l] + j *
/// off_walk` of the LED-off one.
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
#[inline(always)]
pub fn profile_fits(start: i64, walk: i64, len: usize) -> bool {
    let end = start + (PROFILE_LEN as i64 - 1) * walk;
    start.min(end) >= 0 && start.max(end) + 3 < len as i64
}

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

#[cfg(test)]
impl Avx2 {
    /// [`ln_f32`](crate::detect::simd::scalar::ln_f32) of eight lanes by the vector code.
    pub(in crate::detect::simd) fn ln_lanes(self, x: [f32; 8]) -> [f32; 8] {
        use std::arch::x86_64::{_mm256_loadu_ps, _mm256_storeu_ps};
        let mut out = [0f32; 8];
        // SAFETY: `self` proves AVX2; the arrays are 32 bytes.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), ln_ps(_mm256_loadu_ps(x.as_ptr()))) };
        out
    }

    /// [`peak_offset`](crate::detect::simd::peak_offset) of eight lanes by the vector code.
    pub(in crate::detect::simd) fn peak_offset_lanes(
        self,
        a: [f32; 8],
        b: [f32; 8],
        c: [f32; 8],
    ) -> [f32; 8] {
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
#[target_feature(enable = "avx2")]
unsafe fn scan_origins_avx2(
    horizontal: bool,
    px: &[f64],
    py: &[f64],
    t: [f64; 2],
    ox: &mut [i64],
    oy: &mut [i64],
) {
    use crate::detect::linear::round_i64;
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

/// [`ln_f32`](crate::detect::simd::scalar::ln_f32) on eight lanes, op for op.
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

/// [`peak_offset`](crate::detect::simd::peak_offset) on eight lanes, op for op (both branches computed, the
/// lane's chosen).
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

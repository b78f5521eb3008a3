//! The one place with explicit SIMD, by instruction set behind this
//! dispatcher: [`scalar`] (portable, every machine), [`sse2`] (the x86-64
//! baseline) and [`avx2`] (x86-64 CPUs that have it, found at run time).
//! The rest of the detector calls only the safe functions and types
//! re-exported here.
//!
//! What is here: a row of the difference image turned into foreground
//! bits against per-tile thresholds ([`bits_above`]) or per-pixel ones
//! ([`bits_above_each`]), a tile row's column extrema and sums folded into
//! one value per tile ([`reduce_tiles`]), and (AVX2 only) the
//! half-resolution pooling, the 3 x 3 box-smoothed difference with its tile
//! extrema and sums, and the edge stage's profiles eight scanlines at a
//! time ([`Avx2::profile_rises`]: gathered pixels, the gamma table, the
//! steepest rise and its checks) with the scanline origins four at a time
//! ([`Avx2::scan_origins`]).
//!
//! Why by hand: compilers cannot turn a byte comparison into a bit mask
//! well on their own (there is no portable movemask), nor fold eight
//! neighbouring lanes, and the detector does both for every pixel of every
//! frame. On x86-64 16 pixels take a max, a compare and a movemask, or 32
//! where the CPU has AVX2, and a vector's two tiles fold by three shifts;
//! elsewhere the portable versions give the same results. All are compiled
//! and tested on every machine against plain comparisons and folds (the
//! x86-64 ones on x86-64), and the AVX2 kernels against the plain passes
//! they stand in for, bit for bit (`tests.rs`).
//!
//! # Dispatch
//!
//! - [`bits_above`] and [`bits_above_each`] check the CPU
//!   (`is_x86_feature_detected!("avx2")`) on each call and take the AVX2
//!   kernel, else SSE2 (x86-64) or the portable words; the pixels after
//!   the last whole 64 are compared plainly.
//! - [`reduce_tiles`] folds tile pairs with SSE2 on x86-64, the rest (all
//!   of them elsewhere) by plain folds.
//! - The AVX2-only kernels are methods of [`Avx2`], a token only
//!   [`Avx2::detect`] makes (after the CPU check): the callers
//!   (`threshold/`, `edges/`) take the kernel when they hold one and
//!   their plain pass otherwise.
//!
//! # The kernels and the stages that use them
//!
//! - `threshold/` (`full.rs`, `half.rs`): on - off and per-tile extrema and
//!   means in one pass.
//!   Where the CPU has AVX2 the smoothed difference is [`avx2`]'s
//!   hand-written kernels, a tile row at a time over a ring of padded
//!   raw-difference rows ([`Avx2::difference_row`],
//!   [`Avx2::smooth_tile_row`]: bit-exact against the plain pass); the
//!   half-resolution pooling is [`Avx2::pool_rows`] (32 bins a step, folded
//!   into the tile row's column extrema and sums, [`BinColumns`], as they
//!   are written; [`pool_tail`] does the last bins); the plain pass,
//!   compiled a second time for AVX2, does the unsmoothed difference and
//!   CPUs without AVX2. Foreground bits are [`bits_above`] (full
//!   resolution, per-tile thresholds) and [`bits_above_each`] (half
//!   resolution, per-bin thresholds).
//! - `edges/scanlines.rs`: a side's scanlines eight at a time
//!   ([`Avx2::profile_rises`], [`Avx2::scan_origins`]); the scalar path (no
//!   AVX2, or a window leaving the image) uses [`ln_f32`](scalar::ln_f32) and
//!   [`peak_offset`], the f32 logarithm and peak offset whose scalar and
//!   vector twins agree bit for bit, so the scalar fallback finds the same
//!   points.
//!
//! # Every `unsafe` in the crate
//!
//! `unsafe_code` is denied for the workspace; these are the only places
//! that allow it, each with why it is sound. Two reasons recur: an
//! intrinsic's unaligned load or store stays inside a slice (its length
//! checked, or the slice exactly as long as the vector), and an AVX2
//! function is called only after the CPU check (by
//! `is_x86_feature_detected!` just before, or by holding an [`Avx2`],
//! which only that check makes).
//!
//! In this module (`detect/simd/`):
//! - `mod.rs` [`bits_above`], [`bits_above_each`]: call the AVX2 kernels
//!   right after `is_x86_feature_detected!("avx2")`, with the slice
//!   lengths asserted first.
//! - `sse2.rs` (the whole module allows it) `bits_above_sse2`,
//!   `reduce_tile_pairs_sse2`: SSE2 is the x86-64 baseline; every 16-byte
//!   load reads a slice of exactly 16 bytes (`chunks_exact(16)`, or a
//!   16-byte range of a slice whose length is asserted by
//!   [`reduce_tiles`]).
//! - `avx2.rs` (the whole module allows it): the token's methods
//!   [`Avx2::difference_row`], [`Avx2::pool_rows`] and
//!   [`Avx2::smooth_tile_row`] assert the sizes their kernels rely on, and
//!   the token proves AVX2; the kernels `bits_above_avx2`,
//!   `bits_above_each_avx2` (64-byte blocks of the row, and of `thr` no
//!   shorter than it), `pool_rows_avx2`, `difference_row_avx2`,
//!   `smooth_tile_row_avx2` and `smooth_strip` (loads and stores within
//!   the padded rows of [`padded_len`] and the output ranges checked by
//!   the methods) are `unsafe fn`s whose contracts those checks meet.
//! - `avx2/profiles.rs`: [`Avx2::scan_origins`] (lengths asserted) and
//!   [`Avx2::profile_rises`] (every lane's profile checked inside both
//!   buffers, three bytes to spare, by `ProfileStarts::fits`) call the
//!   kernels `scan_origins_avx2`, `profile_rises_avx2` and
//!   `gather_profile_bytes`, whose gathers read 4-byte words at those
//!   checked positions; the test-only `Avx2::ln_lanes` and
//!   `Avx2::peak_offset_lanes` load and store 32-byte arrays.
//!
//! Outside this module, four calls into an AVX2-compiled copy of a plain
//! body (`#[target_feature(enable = "avx2")]` on a safe function, so only
//! the call is `unsafe`), each right after [`Avx2::detect`] returned a
//! token. The bodies are written to be inlined, so their plain lane loops
//! vectorize four f64 lanes a step instead of baseline SSE2's two, with
//! the same operations in the same order, hence the same results:
//! - `threshold/half.rs` `ThresholdScratch::difference_half_any` (into
//!   `difference_half_avx2`, the half-resolution pass) and
//!   `threshold/full.rs` `ThresholdScratch::difference_any` (into
//!   `difference_avx2`, the unsmoothed full-resolution pass);
//! - `edges/mod.rs` `EdgeScratch::scan_side` (into `scan_side_avx2`, a
//!   side's scanlines);
//! - `decode/mod.rs` `GridSampler::pixels_of` (into `pixels_of_avx2`, the
//!   decode's marker-to-pixel mapping).

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // the AVX2 token's kernels; see the module docs
mod avx2;
mod scalar;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)] // the SSE2 intrinsics; see the module docs
mod sse2;

#[cfg(test)]
mod tests;

#[cfg(target_arch = "x86_64")]
pub use avx2::{Avx2, PROFILE_LEN, ProfileStarts, RISE_LANES, padded_len, profile_fits};
pub use scalar::{peak_offset, pool_tail};

/// Tile edge the thresholds are given per, in pixels.
const TILE: usize = 8;

/// Bit `x % 64` of `bits[x / 64]` is set when `row[x] > thr[x / TILE]`.
/// `bits` must hold `row.len().div_ceil(64)` words and `thr`
/// `row.len().div_ceil(TILE)` thresholds; a threshold of 255 sets nothing.
#[allow(unsafe_code)] // the AVX2 kernel, after the CPU check
pub fn bits_above(row: &[u8], thr: &[u8], bits: &mut [u64]) {
    assert!(bits.len() >= row.len().div_ceil(64) && thr.len() >= row.len().div_ceil(TILE));
    #[cfg(target_arch = "x86_64")]
    let done = if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { avx2::bits_above_avx2(row, thr, bits) }
    } else {
        sse2::bits_above_sse2(row, thr, bits)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = scalar::bits_above_words(row, thr, bits);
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
    let done =
        sse2::reduce_tile_pairs_sse2(mins, maxs, sums, tile_min, tile_max, tile_sum, whole / 2);
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    // The tiles left (all of them off x86-64): plain folds.
    let c = done * TILE..whole * TILE;
    scalar::reduce_tiles_plain(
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

/// Bit `x % 64` of `bits[x / 64]` is set when `row[x] > thr[x]`: one
/// threshold per pixel (the half-resolution pass, whose tiles are too
/// narrow for [`bits_above`]). `thr` and `bits` must be as long as `row`
/// and `row.len().div_ceil(64)`.
#[allow(unsafe_code)] // the AVX2 kernel, after the CPU check
pub fn bits_above_each(row: &[u8], thr: &[u8], bits: &mut [u64]) {
    assert!(thr.len() >= row.len() && bits.len() >= row.len().div_ceil(64));
    #[cfg(target_arch = "x86_64")]
    let done = if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above; the sizes are
        // checked above that.
        unsafe { avx2::bits_above_each_avx2(row, thr, bits) }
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

//! Robust statistics of a read's samples: medians by selection (a rank
//! count for the short arrays a read has), finite values, median
//! deviations.

/// The upper median (the element at `len / 2` in sorted order), by
/// selection; may reorder `v`.
pub(super) fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    if v.len() <= RANK_SELECT_MAX {
        if let Some(m) = rank_select(v, mid) {
            return m;
        }
    }
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Most values [`rank_select`] takes (a read's gaps up to a 5 x 5 grid, its
/// frame and band samples).
pub(super) const RANK_SELECT_MAX: usize = 64;

/// An integer that orders as `x` does under `f32::total_cmp` (the same
/// key that comparison computes), so equal keys are equal bits.
#[inline]
pub(super) fn total_order_key(x: f32) -> i32 {
    let bits = x.to_bits() as i32;
    bits ^ (((bits >> 31) as u32) >> 1) as i32
}

/// The element of `v` (at most [`RANK_SELECT_MAX`] long) at index `k` of
/// its `total_cmp` order: the value with at most `k` values below it and
/// more than `k` at or below it, which is unique. Counting a value's rank
/// is a handful of vector compares over so few values. The values are
/// tried in order, but only those strictly between the nearest tried ones
/// found below and above the answer (the others cannot be it): for the
/// median of 33 distinct values in random order, 5.9 counts on average
/// instead of 17.1, and the answer the same whichever are tried. `None`
/// only if `v` is too long or `k` out of range.
pub(super) fn rank_select(v: &[f32], k: usize) -> Option<f32> {
    let mut keys = [0i32; RANK_SELECT_MAX];
    let keys = keys.get_mut(..v.len())?;
    for (key, &x) in keys.iter_mut().zip(v) {
        *key = total_order_key(x);
    }
    let keys = &*keys;
    // The answer's key lies strictly between `lo` and `hi`.
    let (mut lo, mut hi) = (i64::MIN, i64::MAX);
    for (at, &candidate) in keys.iter().enumerate() {
        let c = i64::from(candidate);
        if c <= lo || c >= hi {
            continue;
        }
        let (mut below, mut at_or_below) = (0u32, 0u32);
        for &other in keys {
            below += u32::from(other < candidate);
            at_or_below += u32::from(other <= candidate);
        }
        if k < below as usize {
            hi = c;
        } else if k >= at_or_below as usize {
            lo = c;
        } else {
            return Some(v[at]);
        }
    }
    None
}

/// The finite values of `v`, in order, copied to the front of `out`.
pub(super) fn finite_into<'o>(v: &[f32], out: &'o mut [f32]) -> &'o mut [f32] {
    let mut len = 0;
    for &x in v.iter().filter(|x| x.is_finite()) {
        out[len] = x;
        len += 1;
    }
    &mut out[..len]
}

/// The median absolute deviation of `v` from `level` (unscaled), through
/// the scratch `dev` (at least as long as `v`).
pub(super) fn median_deviation(v: &[f32], level: f32, dev: &mut [f32]) -> f32 {
    let dev = &mut dev[..v.len()];
    for (d, &x) in dev.iter_mut().zip(v) {
        *d = (x - level).abs();
    }
    median(dev)
}

//! Rounding of the figures written to files and sent on the wire: each
//! carries the digits it is worth and no more (finer ones are noise, and
//! seventeen digits everywhere would triple the text to write and read).

/// Decimals of a position or a length in metres: the micrometre.
pub const METRE_DECIMALS: i32 = 6;
/// Decimals of a quaternion component on the wire (about 1e-7 degrees).
pub const QUATERNION_DECIMALS: i32 = 9;
/// Decimals of a quaternion component in a `retroloc locate` line
/// (docs/FORMATS.md §6; about 1e-6 degrees, well below any error).
pub const LINE_QUATERNION_DECIMALS: i32 = 8;
/// Decimals of a pixel figure (corners, reprojection RMS): the thousandth.
pub const PIXEL_DECIMALS: i32 = 3;
/// Significant digits of a covariance entry (its own uncertainty is far
/// larger).
pub const COVARIANCE_DIGITS: i32 = 4;

/// `v` rounded to `decimals` decimals (pixels to the thousandth, metres to
/// the micrometre, quaternion components to 1e-9, …).
pub fn round_decimals(v: f64, decimals: i32) -> f64 {
    // 10^decimals is exact in binary; its reciprocal would not be.
    let scale = 10f64.powi(decimals);
    (v * scale).round() / scale
}

/// `v` rounded to `digits` significant digits (a covariance entry, whose
/// magnitude varies over many decades). Zero and non-finite values are
/// returned as they are.
pub fn round_significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = digits - 1 - v.abs().log10().floor() as i32;
    // Only exact powers of ten (10^e for e >= 0) scale, so that the
    // result prints with the digits kept and no more.
    let r = if e >= 0 {
        let scale = 10f64.powi(e);
        (v * scale).round() / scale
    } else {
        let scale = 10f64.powi(-e);
        (v / scale).round() * scale
    };
    if r.is_finite() { r } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_rounded_to_what_they_are_worth() {
        let text = |v: f64| serde_json::to_string(&v).unwrap_or_default();
        assert_eq!(text(round_significant(2.123_456_789e-8, 4)), "2.123e-8");
        assert_eq!(text(round_significant(-0.000_123_456, 4)), "-0.0001235");
        assert_eq!(text(round_significant(0.0, 4)), "0.0");
        assert_eq!(text(round_significant(1234.5678, 4)), "1235.0");
        assert_eq!(text(round_significant(123_456.0, 4)), "123500.0");
        assert_eq!(text(round_decimals(0.600_203_123_456, 6)), "0.600203");
        assert_eq!(text(round_decimals(-1.511_835_5, 6)), "-1.511836");
        assert_eq!(text(round_decimals(0.999_738_512_345, 9)), "0.999738512");
        // Not numbers stay what they are.
        assert!(round_significant(f64::NAN, 4).is_nan());
        assert_eq!(round_significant(f64::INFINITY, 4), f64::INFINITY);
    }
}

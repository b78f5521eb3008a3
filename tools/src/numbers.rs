//! Numbers as they go into drawings and labels: millimetres rounded so that
//! floating-point noise (`160.00000000000003`) never reaches a file.

/// Millimetres in a metre.
pub const MM_PER_M: f64 = 1000.0;

/// Rounds a length in millimetres to 0.1 µm, far below any printer's or
/// cutter's resolution, and turns `-0` into `0`.
pub fn round_mm(v_mm: f64) -> f64 {
    let r = (v_mm * 1e4).round() / 1e4;
    if r == 0.0 { 0.0 } else { r }
}

/// A metre length in millimetres, rounded as [`round_mm`].
pub fn mm_from_m(v_m: f64) -> f64 {
    round_mm(v_m * MM_PER_M)
}

/// A length for a label: at most three decimals, no trailing zeros
/// (`"160"`, `"12.5"`).
pub fn fmt_mm(v_mm: f64) -> String {
    let r = (v_mm * 1e3).round() / 1e3;
    format!("{}", if r == 0.0 { 0.0 } else { r })
}

/// A number with `decimals` fixed decimals, never `-0.000`.
pub fn fmt_fixed(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
        _ => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_hides_float_noise() {
        assert_eq!(mm_from_m(0.16), 160.0);
        assert_eq!(mm_from_m(0.035 / 2.0), 17.5);
        assert_eq!(round_mm(-0.000_01), 0.0);
        assert_eq!(fmt_mm(160.0), "160");
        assert_eq!(fmt_mm(12.5), "12.5");
        assert_eq!(fmt_mm(0.1 + 0.2), "0.3");
        assert_eq!(fmt_mm(-0.0001), "0");
        assert_eq!(fmt_fixed(-0.0001, 3), "0.000");
        assert_eq!(fmt_fixed(-0.52, 3), "-0.520");
        assert_eq!(fmt_fixed(2.7, 3), "2.700");
    }
}

//! The thin pair's compact form: one byte a pixel instead of two, the
//! linear-light difference `lin(on) - lin(off)` quantized on a square-root
//! scale.
//!
//! Every stage after the segmentation reads a pair only as that difference
//! and as whether the LED-on pixel is saturated
//! ([`LinearDiff`](crate::detect::linear::LinearDiff)), so one value a pixel
//! carries all they need. Its noise is the sensor's shot noise, whose
//! spread grows as the square root of the light, so steps of a square-root
//! scale are a constant fraction of it: [`DiffQuantizer::step`] sets that
//! fraction, [`DiffQuantizer::floor`] keeps the steps near zero (where the
//! read noise and the ambient light's own shot noise set the spread) from
//! shrinking to nothing. The server turns each code back into a pair of
//! 8-bit values whose linear difference is the code's
//! ([`ReconstructionTable`]), so that its stages run unchanged.
//!
//! Ambient light adds shot noise of its own: where the LED-off frame is
//! bright (a lamp's glow, a sun patch) the difference's spread at a given
//! `d` is larger, and steps of the same size would spend bits on it. An
//! *ambient level* for each block of [`AMBIENT_BLOCK_PX`] pixels raises
//! the floor there by twice the ambient light ([`ambient_of`]), which
//! keeps the steps the same fraction of the spread as in the dark: the
//! spread of `lin(on) - lin(off)` grows as `sqrt(|d| + 2 ambient + read
//! noise)`.

/// The code of a pixel saturated in the LED-on frame.
pub const SATURATED_CODE: u8 = 255;

/// Side of the square blocks that share an ambient level, pixels.
pub const AMBIENT_BLOCK_PX: usize = 16;

/// The largest ambient level ([`ambient_of`]: 128 of linear light).
pub const MAX_AMBIENT_LEVEL: u8 = 8;

/// The ambient light of `level`, linear light on the 0-255 scale: 0 for
/// level 0, else `2^(level - 1)` (levels above [`MAX_AMBIENT_LEVEL`] are
/// taken as it).
pub fn ambient_of(level: u8) -> f32 {
    match level.min(MAX_AMBIENT_LEVEL) {
        0 => 0.0,
        l => f32::from(1u16 << (l - 1)),
    }
}

/// The highest level whose ambient light is at most `light` (linear).
pub fn ambient_level(light: f32) -> u8 {
    (1..=MAX_AMBIENT_LEVEL)
        .rev()
        .find(|&l| ambient_of(l) <= light)
        .unwrap_or(0)
}

/// The code of a zero difference; codes below it are negative differences.
const ZERO_CODE: i32 = 127;

/// Steps either side of zero.
const MAX_STEPS: i32 = 127;

/// The quantizer of [`ThinPixels::Difference`](super::ThinPixels): code
/// `127 + k` for the difference `d` with `k = sign(d) min(127,
/// round((sqrt(|d| + floor) - sqrt(floor)) / (step / 100)))` (halves
/// away from zero), `255` for a pixel whose LED-on byte is 255; linear
/// light on the 0-255 scale of the frames' gamma.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DiffQuantizer {
    /// The step on the square-root scale, in hundredths: at a difference
    /// `d` one step is about `2 step sqrt(|d| + floor) / 100` of linear
    /// light. At least [`DiffQuantizer::MIN_STEP`], so that 127 steps
    /// reach a difference of 255.
    pub step: u8,
    /// The scale's floor, linear light.
    pub floor: u8,
}

impl Default for DiffQuantizer {
    fn default() -> Self {
        DiffQuantizer { step: 13, floor: 8 }
    }
}

impl DiffQuantizer {
    /// The least step (hundredths) with which 127 steps reach 255 from
    /// zero whatever the floor.
    pub const MIN_STEP: u8 = 13;

    /// Why this quantizer cannot be used, if it cannot: a step under
    /// [`Self::MIN_STEP`] would clip bright differences.
    pub fn check(&self) -> Result<(), String> {
        if self.step < Self::MIN_STEP {
            return Err(format!(
                "difference step {} is under {}: 127 steps would not reach a difference of 255",
                self.step,
                Self::MIN_STEP
            ));
        }
        Ok(())
    }

    fn step_f32(&self) -> f32 {
        f32::from(self.step) / 100.0
    }

    /// The code of linear difference `d` (not saturated), in the dark.
    pub fn code(&self, d: f32) -> u8 {
        self.code_at(d, 0)
    }

    /// The linear difference of `code`, or `None` for a saturated pixel,
    /// in the dark.
    pub fn value(&self, code: u8) -> Option<f32> {
        self.value_at(code, 0)
    }

    /// The scale's floor at ambient `level`: the floor plus twice the
    /// ambient light.
    fn floor_at(&self, level: u8) -> f32 {
        f32::from(self.floor) + 2.0 * ambient_of(level)
    }

    /// The code of linear difference `d` (not saturated) where the
    /// ambient level is `level`.
    pub fn code_at(&self, d: f32, level: u8) -> u8 {
        let f = self.floor_at(level);
        let t = ((d.abs() + f).sqrt() - f.sqrt()) / self.step_f32();
        let k = (t + 0.5).min(MAX_STEPS as f32) as i32;
        let k = if d < 0.0 { -k } else { k };
        (ZERO_CODE + k) as u8
    }

    /// The linear difference of `code` where the ambient level is
    /// `level`, or `None` for a saturated pixel.
    pub fn value_at(&self, code: u8, level: u8) -> Option<f32> {
        if code == SATURATED_CODE {
            return None;
        }
        let k = i32::from(code) - ZERO_CODE;
        if k == 0 {
            return Some(0.0);
        }
        let f = self.floor_at(level);
        let r = self.step_f32() * k.unsigned_abs() as f32 + f.sqrt();
        let d = (r * r - f).min(255.0);
        Some(if k < 0 { -d } else { d })
    }
}

/// Every `(on, off)` byte pair's code under one quantizer and gamma table:
/// the wearable's encoder reads it once a pixel.
#[derive(Debug, Clone)]
pub(in crate::detect) struct CodeTable {
    key: (DiffQuantizer, u8, [u32; 2]),
    codes: Vec<u8>,
}

/// What identifies a gamma table for the caches: two of its entries.
fn lut_key(lut: &[f32; 256]) -> [u32; 2] {
    [lut[64].to_bits(), lut[200].to_bits()]
}

impl CodeTable {
    /// The table of `quantizer` at ambient `level` over `lut`.
    pub(in crate::detect) fn new(quantizer: DiffQuantizer, level: u8, lut: &[f32; 256]) -> Self {
        let mut codes = vec![0u8; 256 * 256];
        for on in 0..256usize {
            for off in 0..256usize {
                codes[on << 8 | off] = if on == 255 {
                    SATURATED_CODE
                } else {
                    quantizer.code_at(lut[on] - lut[off], level)
                };
            }
        }
        CodeTable {
            key: (quantizer, level, lut_key(lut)),
            codes,
        }
    }

    /// Whether this is the table of `quantizer` at `level` over `lut`.
    pub(in crate::detect) fn is_for(
        &self,
        quantizer: DiffQuantizer,
        level: u8,
        lut: &[f32; 256],
    ) -> bool {
        self.key == (quantizer, level, lut_key(lut))
    }

    /// Whether this is a table of `quantizer` over `lut`, at any level.
    pub(in crate::detect) fn is_of(&self, quantizer: DiffQuantizer, lut: &[f32; 256]) -> bool {
        (self.key.0, self.key.2) == (quantizer, lut_key(lut))
    }

    /// The code of a pixel pair.
    #[inline]
    pub(in crate::detect) fn code(&self, on: u8, off: u8) -> u8 {
        self.codes[usize::from(on) << 8 | usize::from(off)]
    }
}

/// Each code's pair of 8-bit values (LED-on below 255 unless saturated)
/// whose linear difference lies nearest the code's value: the server's
/// frames hold those, so that its stages read the code's difference.
#[derive(Debug, Clone)]
pub struct ReconstructionTable {
    key: (DiffQuantizer, u8, [u32; 2]),
    pairs: [(u8, u8); 256],
}

impl ReconstructionTable {
    /// The table of `quantizer` at ambient `level` over `lut`.
    pub fn new(quantizer: DiffQuantizer, level: u8, lut: &[f32; 256]) -> Self {
        let mut pairs = [(0u8, 0u8); 256];
        for (code, pair) in pairs.iter_mut().enumerate() {
            *pair = match quantizer.value_at(code as u8, level) {
                None => (u8::MAX, 0),
                Some(v) => nearest_pair(v, lut),
            };
        }
        ReconstructionTable {
            key: (quantizer, level, lut_key(lut)),
            pairs,
        }
    }

    /// Whether this is the table of `quantizer` at `level` over `lut`.
    pub fn is_for(&self, quantizer: DiffQuantizer, level: u8, lut: &[f32; 256]) -> bool {
        self.key == (quantizer, level, lut_key(lut))
    }

    /// The LED-on and LED-off values of `code`.
    #[inline]
    pub fn pair(&self, code: u8) -> (u8, u8) {
        self.pairs[usize::from(code)]
    }
}

/// The `(on, off)`, `on` below 255, whose `lut[on] - lut[off]` lies
/// nearest `v` (ties to the darker pair: zero is `(0, 0)`). As `on` rises
/// so does the `off` nearest `lut[on] - v` (`lut` increases), so one pass
/// over both finds it.
fn nearest_pair(v: f32, lut: &[f32; 256]) -> (u8, u8) {
    let mut best = (0u8, 0u8);
    let mut best_err = f32::INFINITY;
    let mut off = 0usize;
    for on in 0..255usize {
        let target = lut[on] - v;
        while off < 255 && lut[off + 1] < target {
            off += 1;
        }
        for o in [off, (off + 1).min(255)] {
            let err = (lut[on] - lut[o] - v).abs();
            if err < best_err {
                best_err = err;
                best = (on as u8, o as u8);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::linear::linear_lut;

    #[test]
    fn codes_round_trip_within_half_a_step() {
        let q = DiffQuantizer::default();
        assert!(q.check().is_ok());
        assert_eq!(q.code(0.0), 127);
        assert_eq!(q.value(127), Some(0.0));
        for i in -2550..=2550 {
            let d = i as f32 / 10.0;
            let code = q.code(d);
            assert_ne!(code, SATURATED_CODE, "{d}");
            let back = q.value(code).unwrap();
            // Half a step of the square-root scale, in linear light.
            let f = f32::from(q.floor);
            let half = q.step_f32() * (d.abs() + f).sqrt() + q.step_f32() * q.step_f32();
            assert!((back - d).abs() <= half, "{d} -> {code} -> {back}");
            assert_eq!(back < 0.0, d < 0.0 && code < 127, "{d}");
        }
        // Symmetric about zero.
        assert_eq!(
            i32::from(q.code(255.0)) - 127,
            127 - i32::from(q.code(-255.0))
        );
    }

    #[test]
    fn ambient_levels_keep_the_steps_a_fraction_of_the_spread() {
        assert_eq!(ambient_level(0.0), 0);
        assert_eq!(ambient_level(0.99), 0);
        assert_eq!(ambient_level(1.0), 1);
        assert_eq!(ambient_level(100.0), 7);
        assert_eq!(ambient_level(255.0), MAX_AMBIENT_LEVEL);
        for level in 0..=MAX_AMBIENT_LEVEL {
            assert_eq!(ambient_level(ambient_of(level)), level);
        }
        let q = DiffQuantizer::default();
        for level in 0..=MAX_AMBIENT_LEVEL {
            let c = f32::from(q.floor) + 2.0 * ambient_of(level);
            for i in -2550..=2550 {
                let d = i as f32 / 10.0;
                let code = q.code_at(d, level);
                assert_ne!(code, SATURATED_CODE);
                let back = q.value_at(code, level).unwrap();
                // Half a step of the scale at the level's floor.
                let half = q.step_f32() * (d.abs() + c).sqrt() + q.step_f32() * q.step_f32();
                assert!((back - d).abs() <= half, "level {level}: {d} -> {back}");
            }
        }
        // Brighter ambient, coarser steps: fewer codes for the same range.
        assert!(q.code_at(40.0, 8) < q.code_at(40.0, 0));
        assert_eq!(q.code_at(0.0, 8), 127);
    }

    #[test]
    fn a_step_too_small_to_reach_full_scale_is_refused() {
        let q = DiffQuantizer { step: 12, floor: 0 };
        assert!(q.check().unwrap_err().contains("under 13"));
        // And the least allowed reaches it.
        let q = DiffQuantizer { step: 13, floor: 0 };
        assert!(q.value(254).unwrap() >= 255.0 - 1e-3);
    }

    #[test]
    fn the_servers_pairs_hold_each_codes_difference() {
        let q = DiffQuantizer::default();
        for gamma in [1.0, 2.2] {
            let lut = linear_lut(gamma);
            let table = ReconstructionTable::new(q, 0, &lut);
            assert!(table.is_for(q, 0, &lut) && !table.is_for(q, 1, &lut));
            assert_eq!(table.pair(127), (0, 0));
            assert_eq!(table.pair(SATURATED_CODE), (255, 0));
            for code in 0..255u8 {
                let (on, off) = table.pair(code);
                assert!(on < 255, "{code}");
                // The LED-on frame below saturation bounds the difference.
                let v = q.value(code).unwrap().clamp(-lut[255], lut[254]);
                let got = lut[usize::from(on)] - lut[usize::from(off)];
                // Far finer than a step at 2.2; at gamma 1 the byte grid
                // (1 linear unit) limits it.
                let tol = if gamma == 1.0 { 0.5 } else { 0.1 };
                assert!(
                    (got - v).abs() <= tol,
                    "gamma {gamma} code {code}: {got} for {v}"
                );
            }
            let codes = CodeTable::new(q, 0, &lut);
            assert_eq!(codes.code(255, 3), SATURATED_CODE);
            assert_eq!(codes.code(40, 40), 127);
            assert!(codes.code(200, 20) > 127 && codes.code(20, 200) < 127);
        }
    }
}

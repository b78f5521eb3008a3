//! The linear-light difference of a frame pair, read on demand.
//!
//! Cameras gamma-encode their output, so an edge taken at half the encoded
//! gray level sits a fraction of a pixel outside the true edge. Every
//! sub-pixel measurement therefore reads `lin(on) - lin(off)` through a
//! lookup table that undoes the encoding, only where it is needed.

use super::frame::GrayFrame;

/// `x.floor() as i64` without a library call (x86-64 without SSE4.1 has no
/// rounding instruction); exact for |x| < 2^52, 0 for NaN like the cast.
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    // Branch-free: the comparison's outcome is data (a scanline's sub-pixel
    // phase), which a branch would mispredict half the time.
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

/// `x.round() as i64` (halves away from zero) without a library call;
/// exact for |x| < 2^52, 0 for NaN like the cast.
#[inline]
pub fn round_i64(x: f64) -> i64 {
    let t = x as i64;
    let r = x - t as f64;
    t + i64::from(r >= 0.5) - i64::from(r <= -0.5)
}

/// The 2 x 2 pixels of `f` from `(x0, y0)` to `(x0 + 1, y0 + 1)`, in the
/// order top-left, top-right, bottom-left, bottom-right; both must lie in
/// the frame. One slice of the buffer spans the four, so one bounds check
/// covers them (four `row` slices took four, each with its own overflow
/// test).
#[inline]
fn square(f: &GrayFrame<'_>, x0: usize, y0: usize) -> [u8; 4] {
    let stride = f.stride();
    let start = y0 * stride + x0;
    let span = &f.data()[start..start + stride + 2];
    [span[0], span[1], span[stride], span[stride + 1]]
}

/// Gamma lookup plus the two frames: the linear difference at any pixel.
#[derive(Debug, Clone, Copy)]
pub struct LinearDiff<'a> {
    on: GrayFrame<'a>,
    off: GrayFrame<'a>,
    lut: &'a [f32; 256],
}

/// The table that turns an encoded 8-bit value into linear light on a 0-255
/// scale, for a display-style gamma (2.2 for most cameras, 1 for linear).
pub fn linear_lut(gamma: f32) -> [f32; 256] {
    let mut t = [0f32; 256];
    for (i, v) in t.iter_mut().enumerate() {
        *v = 255.0 * (i as f32 / 255.0).powf(gamma);
    }
    t
}

impl<'a> LinearDiff<'a> {
    /// The difference of `on` and `off` through `lut`.
    pub fn new(on: GrayFrame<'a>, off: GrayFrame<'a>, lut: &'a [f32; 256]) -> Self {
        LinearDiff { on, off, lut }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.on.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.on.height()
    }

    /// Linear difference at an integer pixel, or `None` outside the image or
    /// where the LED-on frame is saturated (its value would be a lie).
    #[inline]
    pub fn at(&self, x: i64, y: i64) -> Option<f32> {
        if x < 0 || y < 0 || x as usize >= self.width() || y as usize >= self.height() {
            return None;
        }
        let (x, y) = (x as usize, y as usize);
        let a = self.on.at(x, y);
        if a == u8::MAX {
            return None;
        }
        Some(self.lut[a as usize] - self.lut[self.off.at(x, y) as usize])
    }

    /// Whether an integer pixel position lies inside the image.
    #[inline]
    pub fn contains(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && (x as usize) < self.width() && (y as usize) < self.height()
    }

    /// Pixels `x0..x0 + n` of row `y` of both frames, if they lie inside
    /// the image.
    #[inline]
    pub fn rows(&self, x0: i64, y: i64, n: usize) -> Option<(&'a [u8], &'a [u8])> {
        let w = self.width();
        if x0 < 0 || y < 0 || n > w || x0 as usize > w - n || y as usize >= self.height() {
            return None;
        }
        let (x0, y) = (x0 as usize, y as usize);
        Some((&self.on.row(y)[x0..x0 + n], &self.off.row(y)[x0..x0 + n]))
    }

    /// The LED-on and the LED-off frame.
    #[inline]
    pub fn frames(&self) -> (GrayFrame<'a>, GrayFrame<'a>) {
        (self.on, self.off)
    }

    /// The gamma table.
    #[inline]
    pub fn lut(&self) -> &'a [f32; 256] {
        self.lut
    }

    /// Bilinear sample at a sub-pixel position (pixel centres are integers),
    /// or `None` if a pixel of the 2 x 2 neighbourhood lies outside the
    /// image or is saturated in the LED-on frame.
    #[inline(always)]
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        let (xi, yi) = (floor_i64(x), floor_i64(y));
        let (ax, ay) = ((x - xi as f64) as f32, (y - yi as f64) as f32);
        // One bounds check for the whole neighbourhood (frames are never
        // empty, so `width - 1` does not wrap).
        if xi < 0 || yi < 0 || xi as usize >= self.width() - 1 || yi as usize >= self.height() - 1 {
            return None;
        }
        let (x0, y0) = (xi as usize, yi as usize);
        let [a00, a10, a01, a11] = square(&self.on, x0, y0);
        if any_saturated([a00, a10, a01, a11]) {
            return None;
        }
        let [b00, b10, b01, b11] = square(&self.off, x0, y0);
        Some(blend(
            self.lut,
            [a00, a10, a01, a11],
            [b00, b10, b01, b11],
            ax,
            ay,
        ))
    }

    /// [`Self::sample`] at every `(x[i], y[i])` into `out[i]` (`x` and `y`
    /// at least as long as `out`), bit for bit: the frames' fields are read
    /// once, not once a point, and a point inside the image skips the
    /// floor's correction (for `x >= 0`, `floor(x)` is the truncation) and
    /// the integer bounds test (`0 <= x < width - 1` is `0 <= floor(x) <
    /// width - 1`). A NaN coordinate, which `sample` reads at pixel 0, takes
    /// `sample` itself.
    pub fn sample_lanes(&self, x: &[f64], y: &[f64], out: &mut [Option<f32>]) {
        let n = out.len();
        let (x, y) = (&x[..n], &y[..n]);
        let stride = self.on.stride();
        // `span`: the bytes from a square's top-left pixel to its
        // bottom-right one, at least 2, so its four indices need no check.
        // Frames of unequal strides take `sample` point by point.
        let Some(span) = stride
            .checked_add(2)
            .filter(|_| stride == self.off.stride())
        else {
            for i in 0..n {
                out[i] = self.sample(x[i], y[i]);
            }
            return;
        };
        // Both frames trimmed to one length, so one range check covers
        // both.
        let len = self.on.data().len().min(self.off.data().len());
        let (on, off) = (&self.on.data()[..len], &self.off.data()[..len]);
        let (w1, h1) = ((self.width() - 1) as f64, (self.height() - 1) as f64);
        let lut = self.lut;
        for i in 0..n {
            let (x, y) = (x[i], y[i]);
            if !(x >= 0.0 && x < w1 && y >= 0.0 && y < h1) {
                // Outside (`sample` gives `None` there too), or NaN.
                out[i] = if x.is_nan() || y.is_nan() {
                    self.sample(x, y)
                } else {
                    None
                };
                continue;
            }
            // In range, so the casts neither saturate nor round towards
            // zero differently from the floor.
            let (x0, y0) = (x as i64, y as i64);
            let (ax, ay) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
            // Inside the frame (its buffer holds `stride * (height - 1) +
            // width` bytes), so this never fails.
            let top = y0 as usize * stride + x0 as usize;
            let (Some(a), Some(b)) = (on.get(top..top + span), off.get(top..top + span)) else {
                out[i] = self.sample(x, y);
                continue;
            };
            let a = [a[0], a[1], a[span - 2], a[span - 1]];
            if any_saturated(a) {
                out[i] = None;
                continue;
            }
            let b = [b[0], b[1], b[span - 2], b[span - 1]];
            out[i] = Some(blend(lut, a, b, ax, ay));
        }
    }
}

/// Whether any of four pixels is saturated: their maximum is 255 exactly
/// when one of them is (`contains` on a byte array calls `memchr`, about
/// fifteen instructions for four bytes).
#[inline(always)]
fn any_saturated(p: [u8; 4]) -> bool {
    p[0].max(p[1]).max(p[2]).max(p[3]) == u8::MAX
}

/// The bilinear blend of [`LinearDiff::sample`]: the linear differences of
/// the 2 x 2 pixels `a` (on) and `b` (off), top-left, top-right,
/// bottom-left, bottom-right, weighted by the fractions `ax`, `ay`.
#[inline(always)]
fn blend(l: &[f32; 256], a: [u8; 4], b: [u8; 4], ax: f32, ay: f32) -> f32 {
    let [a00, a10, a01, a11] = a;
    let [b00, b10, b01, b11] = b;
    let v00 = l[a00 as usize] - l[b00 as usize];
    let v10 = l[a10 as usize] - l[b10 as usize];
    let v01 = l[a01 as usize] - l[b01 as usize];
    let v11 = l[a11 as usize] - l[b11 as usize];
    let top = v00 + (v10 - v00) * ax;
    let bottom = v01 + (v11 - v01) * ax;
    top + (bottom - top) * ay
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_matches_the_library() {
        for x in [
            -3.5,
            -2.5000001,
            -2.5,
            -2.4999999,
            -1.0,
            -0.5,
            -0.49,
            -0.0,
            0.0,
            0.3,
            0.5,
            0.7,
            1.5,
            2.5,
            479.49999,
            479.5,
            1e15 + 0.5,
        ] {
            assert_eq!(round_i64(x), x.round() as i64, "round {x}");
            assert_eq!(floor_i64(x), x.floor() as i64, "floor {x}");
        }
        assert_eq!((round_i64(f64::NAN), floor_i64(f64::NAN)), (0, 0));
    }

    #[test]
    fn lanes_sample_the_bits_of_sample() {
        let mut state = 0x2545_f491u32;
        let mut next = move || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        let lut = linear_lut(2.2);
        // Packed frames, a padded stride, and the two frames' strides
        // differing; saturated pixels in the LED-on frame.
        for (w, h, on_stride, off_stride) in [(13, 9, 13, 13), (13, 9, 16, 16), (13, 9, 13, 20)] {
            let on: Vec<u8> = (0..on_stride * h)
                .map(|_| {
                    let r = next();
                    if r % 23 == 0 {
                        u8::MAX
                    } else {
                        (r % 256) as u8
                    }
                })
                .collect();
            let off: Vec<u8> = (0..off_stride * h).map(|_| (next() % 256) as u8).collect();
            let on = GrayFrame::new(&on, w, h, on_stride).unwrap();
            let off = GrayFrame::new(&off, w, h, off_stride).unwrap();
            let img = LinearDiff::new(on, off, &lut);
            let specials = [
                f64::NAN,
                f64::INFINITY,
                -0.0,
                0.0,
                -1e-300,
                -0.5,
                -1.0,
                1e300,
                // Not below: `floor_i64` (so `sample`) overflows under
                // -2^63 in a debug build.
                -1e15,
                (w - 1) as f64,
                (w - 1) as f64 - 1e-12,
                (h - 1) as f64,
                (h - 1) as f64 - 1e-12,
                (w - 2) as f64,
            ];
            let coord = |r: u32| {
                if r % 5 == 0 {
                    specials[(r / 5) as usize % specials.len()]
                } else {
                    f64::from(r % 1_000_000) / 1_000_000.0 * (w + 3) as f64 - 2.0
                }
            };
            let n = 3000;
            let x: Vec<f64> = (0..n).map(|_| coord(next())).collect();
            let y: Vec<f64> = (0..n).map(|_| coord(next())).collect();
            let mut out = vec![None; n];
            img.sample_lanes(&x, &y, &mut out);
            let bits = |v: Option<f32>| v.map(f32::to_bits);
            for i in 0..n {
                assert_eq!(
                    bits(out[i]),
                    bits(img.sample(x[i], y[i])),
                    "({}, {})",
                    x[i],
                    y[i]
                );
            }
            assert!(out.iter().filter(|v| v.is_some()).count() > n / 4);
        }
    }
}

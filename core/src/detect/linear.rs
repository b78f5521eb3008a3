//! The linear-light difference of a frame pair, read on demand.
//!
//! Cameras gamma-encode their output, so an edge taken at half the encoded
//! gray level sits a fraction of a pixel outside the true edge. Every
//! sub-pixel measurement therefore reads `lin(on) - lin(off)` through a
//! lookup table that undoes the encoding, only where it is needed.

use super::frame::GrayFrame;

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

    /// Bilinear sample at a sub-pixel position (pixel centres are integers).
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = ((x - x0) as f32, (y - y0) as f32);
        let (xi, yi) = (x0 as i64, y0 as i64);
        let v00 = self.at(xi, yi)?;
        let v10 = self.at(xi + 1, yi)?;
        let v01 = self.at(xi, yi + 1)?;
        let v11 = self.at(xi + 1, yi + 1)?;
        let top = v00 + (v10 - v00) * ax;
        let bottom = v01 + (v11 - v01) * ax;
        Some(top + (bottom - top) * ay)
    }
}

//! A borrowed 8-bit grayscale frame with a row stride, validated once.

use crate::error::{Error, Result};

/// A borrowed 8-bit grayscale image: `height` rows of `width` pixels, row
/// `y` starting at `y * stride` in `data`.
#[derive(Debug, Clone, Copy)]
pub struct GrayFrame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> GrayFrame<'a> {
    /// A view of `data`; fails if the buffer is too short for the size and
    /// stride, or the stride is shorter than a row.
    pub fn new(data: &'a [u8], width: usize, height: usize, stride: usize) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidFrame(format!("empty frame {width}x{height}")));
        }
        if width > u16::MAX as usize || height > u16::MAX as usize {
            return Err(Error::InvalidFrame(format!(
                "frame {width}x{height} is larger than 65535 pixels a side"
            )));
        }
        if stride < width {
            return Err(Error::InvalidFrame(format!(
                "stride {stride} is shorter than the width {width}"
            )));
        }
        let needed = stride * (height - 1) + width;
        if data.len() < needed {
            return Err(Error::InvalidFrame(format!(
                "{} bytes cannot hold a {width}x{height} frame with stride {stride} ({needed} needed)",
                data.len()
            )));
        }
        Ok(GrayFrame {
            data,
            width,
            height,
            stride,
        })
    }

    /// A tightly packed frame (`stride == width`).
    pub fn packed(data: &'a [u8], width: usize, height: usize) -> Result<Self> {
        Self::new(data, width, height, width)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row `y` (exactly `width` bytes). `y` must be below the height.
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        let start = y * self.stride;
        &self.data[start..start + self.width]
    }

    /// The pixel at `(x, y)`; both must be inside the frame.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.stride + x]
    }

    /// The whole buffer, row `y` starting at `y * stride()`.
    #[inline]
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Bytes from the start of one row to the start of the next.
    #[inline]
    pub fn stride(&self) -> usize {
        self.stride
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked() {
        let buf = vec![0u8; 100];
        assert!(GrayFrame::new(&buf, 10, 10, 10).is_ok());
        assert!(GrayFrame::new(&buf, 10, 10, 9).is_err());
        assert!(GrayFrame::new(&buf, 10, 11, 10).is_err());
        assert!(GrayFrame::new(&buf, 0, 10, 10).is_err());
        // A stride longer than the row only needs the last row to be whole.
        let f = GrayFrame::new(&buf, 8, 9, 11).unwrap();
        assert_eq!(f.row(8).len(), 8);
    }
}

//! The one frame decoder: PNG or binary PGM bytes to 8-bit gray, for frame
//! folders (docs/FORMATS.md §5) and pair messages alike; and the encoder a
//! wearable compresses its frames with ([`encode_png`]).
//!
//! The rule for what a frame may be: **8-bit gray** is taken as it is;
//! **16-bit gray** is reduced to 8 bits (`v / 257`, rounded: full scale to
//! full scale), since the detector works on 8-bit frames and a 16-bit
//! sensor's extra bits are below its noise; **colour** (RGB, with or
//! without alpha) and gray with alpha are refused, naming the colour type.
//! A marker camera is an IR camera with one channel: a colour frame means a
//! misconfigured camera (a demosaiced Bayer sensor, the wrong pixel format),
//! and converting it silently would weight its channels by a visible-light
//! luma formula and hide the fault.

use std::fmt;

/// A decoded frame: 8-bit gray, row-major, packed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height` bytes.
    pub pixels: Vec<u8>,
}

/// Why bytes are not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Not a PNG or binary PGM the decoder can read.
    #[error("is not a PNG or PGM image: {0}")]
    NotImage(String),
    /// A colour image, or gray with alpha.
    #[error("is {0}, not 8- or 16-bit grayscale")]
    NotGray(String),
    /// Not of the size expected.
    #[error("is {got_w}x{got_h} but {want_w}x{want_h} was expected")]
    WrongSize {
        /// Its width.
        got_w: u32,
        /// Its height.
        got_h: u32,
        /// The expected width.
        want_w: u32,
        /// The expected height.
        want_h: u32,
    },
}

/// A frame that could not be PNG-encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("PNG encoding: {0}")]
pub struct EncodeError(String);

/// Encodes an 8-bit gray frame as PNG into `out` (cleared first), with
/// fast settings (the Sub filter, fast deflate: a few milliseconds a VGA
/// frame, about a third of the raw size for a difference-friendly IR
/// frame).
pub fn encode_png(
    pixels: &[u8],
    width: u32,
    height: u32,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    out.clear();
    // The encoder asserts the length (a panic): check it first.
    let expected = u64::from(width) * u64::from(height);
    if pixels.len() as u64 != expected {
        return Err(EncodeError(format!(
            "{} bytes are not a {width}x{height} gray frame ({expected} bytes)",
            pixels.len()
        )));
    }
    PngEncoder::new_with_quality(&mut *out, CompressionType::Fast, FilterType::Sub)
        .write_image(pixels, width, height, image::ExtendedColorType::L8)
        .map_err(|e| EncodeError(e.to_string()))
}

/// The colour type's name as a user reads it (`RGB 8-bit`).
struct ColorName(image::ColorType);

impl fmt::Display for ColorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use image::ColorType as C;
        let name = match self.0 {
            C::L8 => "gray 8-bit",
            C::L16 => "gray 16-bit",
            C::La8 => "gray with alpha 8-bit",
            C::La16 => "gray with alpha 16-bit",
            C::Rgb8 => "RGB 8-bit",
            C::Rgb16 => "RGB 16-bit",
            C::Rgba8 => "RGBA 8-bit",
            C::Rgba16 => "RGBA 16-bit",
            C::Rgb32F => "RGB float",
            C::Rgba32F => "RGBA float",
            _ => "an unknown colour type",
        };
        f.write_str(name)
    }
}

/// Decodes PNG or binary PGM bytes to an 8-bit gray frame.
///
/// With `expected` (width, height) the size in the file's header is checked
/// before any pixel is decoded, and the decoder may allocate no more than
/// such a frame needs, so a small file that declares a huge image costs
/// nothing: what a server needs of bytes from the network.
pub fn decode_gray(bytes: &[u8], expected: Option<(u32, u32)>) -> Result<GrayImage, FrameError> {
    let not_image = |e: image::ImageError| FrameError::NotImage(e.to_string());
    let open = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| not_image(image::ImageError::IoError(e)))
    };
    let mut reader = open()?;
    if let Some((want_w, want_h)) = expected {
        let (got_w, got_h) = open()?.into_dimensions().map_err(not_image)?;
        if (got_w, got_h) != (want_w, want_h) {
            return Err(FrameError::WrongSize {
                got_w,
                got_h,
                want_w,
                want_h,
            });
        }
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(want_w);
        limits.max_image_height = Some(want_h);
        // Up to 8 bytes a pixel (16-bit RGBA), and the decoder's buffers.
        limits.max_alloc = Some(u64::from(want_w) * u64::from(want_h) * 8 + (1 << 20));
        reader.limits(limits);
    }
    let img = reader.decode().map_err(not_image)?;
    let (width, height) = (img.width(), img.height());
    let pixels = match img {
        image::DynamicImage::ImageLuma8(g) => g.into_raw(),
        image::DynamicImage::ImageLuma16(_) => img.to_luma8().into_raw(),
        other => return Err(FrameError::NotGray(ColorName(other.color()).to_string())),
    };
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(img: image::DynamicImage) -> Vec<u8> {
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        png
    }

    #[test]
    fn gray_frames_decode_16_bit_is_reduced_and_colour_refused() {
        let g8 = image::GrayImage::from_raw(3, 1, vec![0, 128, 255]).unwrap();
        let f = decode_gray(&encode(g8.into()), Some((3, 1))).unwrap();
        assert_eq!(f.pixels, vec![0, 128, 255]);
        let g16 =
            image::ImageBuffer::<image::Luma<u16>, _>::from_raw(3, 1, vec![0u16, 257 * 128, 65535])
                .unwrap();
        let f = decode_gray(&encode(image::DynamicImage::ImageLuma16(g16)), None).unwrap();
        assert_eq!(f.pixels, vec![0, 128, 255]);
        let rgb = image::RgbImage::new(3, 1);
        let e = decode_gray(&encode(rgb.into()), None).unwrap_err();
        assert_eq!(e.to_string(), "is RGB 8-bit, not 8- or 16-bit grayscale");
        assert!(decode_gray(b"P5 2 2 255 abcd", Some((2, 2))).is_ok());
        let e = decode_gray(b"\x89PNG\r\n\x1a\njunk", Some((2, 2))).unwrap_err();
        assert!(
            e.to_string().starts_with("is not a PNG or PGM image"),
            "{e}"
        );
    }

    #[test]
    fn encoded_frames_decode_to_the_same_pixels() {
        let pixels: Vec<u8> = (0..48u32).map(|i| (i * 5) as u8).collect();
        let mut png = vec![1, 2, 3];
        encode_png(&pixels, 8, 6, &mut png).unwrap();
        assert_eq!(decode_gray(&png, Some((8, 6))).unwrap().pixels, pixels);
        assert!(encode_png(&pixels, 9, 6, &mut png).is_err());
    }

    #[test]
    fn a_frame_of_another_size_is_refused_before_decoding() {
        // A 16000 x 16000 black PNG is about a megabyte but 256 MB decoded.
        let big = encode(image::GrayImage::new(16000, 16000).into());
        assert!(big.len() < 2 << 20, "{}", big.len());
        let e = decode_gray(&big, Some((640, 480))).unwrap_err();
        assert_eq!(e.to_string(), "is 16000x16000 but 640x480 was expected");
    }
}

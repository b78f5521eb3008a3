//! Frame pairs on the wire: the binary layout of a pair message (sessions
//! and `POST .../locate/pair`) and the decoding of PNG / PGM frames.
//!
//! Layout (all integers little-endian):
//!
//! | offset | size | field |
//! |-------:|-----:|-------|
//! | 0  | 4 | magic `RLP1` |
//! | 4  | 8 | `capture_ms` (u64; 0 = when received) |
//! | 12 | 8 | `seq` (u64, echoed in the fix) |
//! | 20 | 2 | `width` (u16) |
//! | 22 | 2 | `height` (u16) |
//! | 24 | 1 | encoding: 0 raw 8-bit gray, 1 PNG or binary PGM |
//! | 25 | 3 | reserved, 0 |
//! | 28 | … | raw: LED-on then LED-off, `width * height` bytes each, row-major; encoded: `u32` length then the file, LED-on then LED-off |

/// Magic of a pair message.
pub const MAGIC: &[u8; 4] = b"RLP1";
/// Size of the header.
pub const HEADER_BYTES: usize = 28;

/// How the frames of a pair message are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// 8-bit gray, row-major, stride = width.
    Raw,
    /// A PNG or binary PGM file each.
    Encoded,
}

/// A pair message, checked but not decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct PairMessage {
    /// Capture time, ms since the epoch (0: unknown).
    pub capture_ms: u64,
    /// Client sequence number.
    pub seq: u64,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Encoding of the two frames.
    pub encoding: Encoding,
    /// The LED-on frame's bytes.
    pub on: Vec<u8>,
    /// The LED-off frame's bytes.
    pub off: Vec<u8>,
}

/// A decoded pair: two 8-bit gray frames of one size.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayPair {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// LED-on frame.
    pub on: Vec<u8>,
    /// LED-off frame.
    pub off: Vec<u8>,
}

/// A malformed pair message or frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct FrameError(pub String);

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Splits a length-prefixed file off the front of `rest`.
fn take_file<'a>(rest: &'a [u8], which: &str) -> Result<(&'a [u8], &'a [u8]), FrameError> {
    if rest.len() < 4 {
        return Err(FrameError(format!("pair: {which} frame length missing")));
    }
    let n = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
    let body = &rest[4..];
    if body.len() < n {
        return Err(FrameError(format!(
            "pair: {which} frame says {n} bytes but {} remain",
            body.len()
        )));
    }
    Ok(body.split_at(n))
}

impl PairMessage {
    /// Checks the header and the lengths (cheap; no decoding).
    pub fn parse(bytes: &[u8]) -> Result<Self, FrameError> {
        if bytes.len() < HEADER_BYTES || &bytes[..4] != MAGIC {
            return Err(FrameError(format!(
                "pair: not a frame-pair message (needs the {HEADER_BYTES}-byte header starting with \"RLP1\")"
            )));
        }
        let (width, height) = (u16_at(bytes, 20) as u32, u16_at(bytes, 22) as u32);
        if width == 0 || height == 0 {
            return Err(FrameError(format!(
                "pair: frame size {width}x{height} is empty"
            )));
        }
        let rest = &bytes[HEADER_BYTES..];
        let (encoding, on, off) = match bytes[24] {
            0 => {
                let n = (width * height) as usize;
                if rest.len() != 2 * n {
                    return Err(FrameError(format!(
                        "pair: two raw {width}x{height} frames are {} bytes, got {}",
                        2 * n,
                        rest.len()
                    )));
                }
                let (on, off) = rest.split_at(n);
                (Encoding::Raw, on, off)
            }
            1 => {
                let (on, rest) = take_file(rest, "LED-on")?;
                let (off, rest) = take_file(rest, "LED-off")?;
                if !rest.is_empty() {
                    return Err(FrameError(format!(
                        "pair: {} bytes after the LED-off frame",
                        rest.len()
                    )));
                }
                (Encoding::Encoded, on, off)
            }
            e => {
                return Err(FrameError(format!(
                    "pair: unknown encoding {e} (0 raw, 1 PNG/PGM)"
                )));
            }
        };
        Ok(PairMessage {
            capture_ms: u64_at(bytes, 4),
            seq: u64_at(bytes, 12),
            width,
            height,
            encoding,
            on: on.to_vec(),
            off: off.to_vec(),
        })
    }

    /// Encodes a message (clients, tests).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(HEADER_BYTES + self.on.len() + self.off.len() + 8);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&self.capture_ms.to_le_bytes());
        b.extend_from_slice(&self.seq.to_le_bytes());
        b.extend_from_slice(&(self.width as u16).to_le_bytes());
        b.extend_from_slice(&(self.height as u16).to_le_bytes());
        b.push(match self.encoding {
            Encoding::Raw => 0,
            Encoding::Encoded => 1,
        });
        b.extend_from_slice(&[0, 0, 0]);
        for f in [&self.on, &self.off] {
            if self.encoding == Encoding::Encoded {
                b.extend_from_slice(&(f.len() as u32).to_le_bytes());
            }
            b.extend_from_slice(f);
        }
        b
    }

    /// Decodes the frames (CPU work: run it in the pool).
    pub fn decode(self) -> Result<GrayPair, FrameError> {
        let (on, off) = match self.encoding {
            Encoding::Raw => (self.on, self.off),
            Encoding::Encoded => (
                decode_frame(&self.on, "LED-on", self.width, self.height)?,
                decode_frame(&self.off, "LED-off", self.width, self.height)?,
            ),
        };
        Ok(GrayPair {
            width: self.width,
            height: self.height,
            on,
            off,
        })
    }
}

/// Decodes a PNG or binary PGM file to 8-bit gray of the expected size.
/// The size in the file's header is checked before any pixel is decoded,
/// and the decoder may allocate no more than such a frame needs, so a
/// small file that declares a huge image costs nothing.
pub fn decode_frame(
    bytes: &[u8],
    which: &str,
    width: u32,
    height: u32,
) -> Result<Vec<u8>, FrameError> {
    let not_image = |e: image::ImageError| {
        FrameError(format!(
            "pair: {which} frame is not a PNG or PGM image: {e}"
        ))
    };
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| not_image(image::ImageError::IoError(e)))
    };
    let (w, h) = reader()?.into_dimensions().map_err(not_image)?;
    if (w, h) != (width, height) {
        return Err(FrameError(format!(
            "pair: {which} frame is {w}x{h} but {width}x{height} was expected"
        )));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    // Up to 8 bytes a pixel (16-bit RGBA), and the decoder's buffers.
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (1 << 20));
    let mut reader = reader()?;
    reader.limits(limits);
    let img = reader.decode().map_err(not_image)?;
    Ok(img.into_luma8().into_raw())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_round_trip_and_faults() {
        let m = PairMessage {
            capture_ms: 5,
            seq: 7,
            width: 3,
            height: 2,
            encoding: Encoding::Raw,
            on: vec![1; 6],
            off: vec![2; 6],
        };
        let b = m.to_bytes();
        assert_eq!(PairMessage::parse(&b).unwrap(), m);
        assert!(
            PairMessage::parse(&b[..b.len() - 1])
                .unwrap_err()
                .0
                .contains("raw 3x2")
        );
        assert!(PairMessage::parse(b"junk").unwrap_err().0.contains("RLP1"));
    }

    fn png(width: u32, height: u32) -> Vec<u8> {
        let img = image::GrayImage::new(width, height);
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        png
    }

    #[test]
    fn a_frame_of_another_size_is_refused_before_decoding() {
        // A 16000 x 16000 black PNG is about a megabyte but 256 MB decoded.
        let big = png(16000, 16000);
        assert!(big.len() < 2 << 20, "{}", big.len());
        let e = decode_frame(&big, "LED-on", 640, 480).unwrap_err();
        assert_eq!(
            e.0,
            "pair: LED-on frame is 16000x16000 but 640x480 was expected"
        );
        assert!(decode_frame(b"P5 2 2 255 abcd", "LED-off", 2, 2).is_ok());
        let e = decode_frame(b"\x89PNG\r\n\x1a\njunk", "LED-off", 2, 2).unwrap_err();
        assert!(e.0.starts_with("pair: LED-off frame is not a PNG"), "{e}");
    }

    #[test]
    fn png_frames_decode() {
        let img = image::GrayImage::from_raw(3, 2, vec![0, 50, 100, 150, 200, 250]).unwrap();
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let m = PairMessage {
            capture_ms: 0,
            seq: 0,
            width: 3,
            height: 2,
            encoding: Encoding::Encoded,
            on: png.clone(),
            off: png,
        };
        let pair = PairMessage::parse(&m.to_bytes()).unwrap().decode().unwrap();
        assert_eq!(pair.on, vec![0, 50, 100, 150, 200, 250]);
    }
}

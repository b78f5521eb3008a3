//! The binary frame-pair message, of sessions (binary frames) and of
//! `POST /v1/buildings/{building}/locate/pair`.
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
//! | 24 | 1 | encoding: 0 raw 8-bit gray, 1 PNG or binary PGM, 2 thin |
//! | 25 | 3 | reserved, 0 |
//! | 28 | … | raw: LED-on then LED-off, `width * height` bytes each, row-major; encoded: `u32` length then the file, LED-on then LED-off; thin: [`super::thin`]'s layout |

use std::fmt;

use retroloc_core::detect::ThinPair;

use super::thin::{ThinError, decode_thin};
use crate::frame::{FrameError, decode_gray};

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
    /// The wearable's candidates and the pixels around them
    /// ([`super::thin`]).
    Thin,
}

impl Encoding {
    /// The encoding byte.
    pub fn byte(self) -> u8 {
        match self {
            Encoding::Raw => 0,
            Encoding::Encoded => 1,
            Encoding::Thin => 2,
        }
    }
}

/// One of the two frames of a pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    /// The frame taken with the LEDs on.
    On,
    /// The frame taken with the LEDs off.
    Off,
}

impl fmt::Display for Which {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Which::On => "LED-on",
            Which::Off => "LED-off",
        })
    }
}

/// A malformed pair message, or a frame in it that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PairError {
    /// Too short, or without the magic.
    #[error(
        "pair: not a frame-pair message (needs the {HEADER_BYTES}-byte header starting with \"RLP1\")"
    )]
    NotPair,
    /// A zero width or height.
    #[error("pair: frame size {width}x{height} is empty")]
    Empty {
        /// The width given.
        width: u32,
        /// The height given.
        height: u32,
    },
    /// Raw frames of the wrong length.
    #[error("pair: two raw {width}x{height} frames are {expected} bytes, got {got}")]
    RawLength {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// `2 * width * height`.
        expected: usize,
        /// The bytes after the header.
        got: usize,
    },
    /// An encoded frame without its length.
    #[error("pair: {0} frame length missing")]
    LengthMissing(Which),
    /// An encoded frame longer than the rest of the message.
    #[error("pair: {which} frame says {says} bytes but {remain} remain")]
    Truncated {
        /// The frame.
        which: Which,
        /// Its length as given.
        says: usize,
        /// The bytes left.
        remain: usize,
    },
    /// Bytes after the LED-off frame.
    #[error("pair: {0} bytes after the LED-off frame")]
    Trailing(usize),
    /// An encoding byte other than 0, 1 and 2.
    #[error("pair: unknown encoding {0} (0 raw, 1 PNG/PGM, 2 thin)")]
    UnknownEncoding(u8),
    /// A thin pair that does not decode.
    #[error("pair: thin: {0}")]
    Thin(#[from] ThinError),
    /// A frame that does not decode (docs/FORMATS.md §5's rule).
    #[error("pair: {which} frame {source}")]
    Frame {
        /// The frame.
        which: Which,
        /// Why.
        source: FrameError,
    },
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
    /// The frames, as encoded.
    pub frames: PairFrames,
}

/// The frames of a pair message, as they came.
#[derive(Debug, Clone, PartialEq)]
pub enum PairFrames {
    /// Both frames raw ([`Encoding::Raw`]) or as files
    /// ([`Encoding::Encoded`]).
    Frames {
        /// [`Encoding::Raw`] or [`Encoding::Encoded`].
        encoding: Encoding,
        /// The LED-on frame's bytes.
        on: Vec<u8>,
        /// The LED-off frame's bytes.
        off: Vec<u8>,
    },
    /// A thin pair's bytes after the header ([`super::thin`]).
    Thin(Vec<u8>),
}

impl PairFrames {
    /// Both frames raw.
    pub fn raw(on: Vec<u8>, off: Vec<u8>) -> Self {
        PairFrames::Frames {
            encoding: Encoding::Raw,
            on,
            off,
        }
    }

    /// Both frames as PNG or PGM files.
    pub fn files(on: Vec<u8>, off: Vec<u8>) -> Self {
        PairFrames::Frames {
            encoding: Encoding::Encoded,
            on,
            off,
        }
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        match self {
            PairFrames::Frames { encoding, .. } => *encoding,
            PairFrames::Thin(_) => Encoding::Thin,
        }
    }
}

/// A decoded pair message's frames.
#[derive(Debug, Clone, PartialEq)]
pub enum DecodedPair {
    /// Both whole frames.
    Gray(GrayPair),
    /// A thin pair.
    Thin(ThinPair),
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

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Splits a length-prefixed file off the front of `rest`.
fn take_file(rest: &[u8], which: Which) -> Result<(&[u8], &[u8]), PairError> {
    if rest.len() < 4 {
        return Err(PairError::LengthMissing(which));
    }
    let n = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
    let body = &rest[4..];
    if body.len() < n {
        return Err(PairError::Truncated {
            which,
            says: n,
            remain: body.len(),
        });
    }
    Ok(body.split_at(n))
}

impl PairMessage {
    /// Checks the header and the lengths (cheap; no decoding).
    pub fn parse(bytes: &[u8]) -> Result<Self, PairError> {
        if bytes.len() < HEADER_BYTES || &bytes[..4] != MAGIC {
            return Err(PairError::NotPair);
        }
        let (width, height) = (u16_at(bytes, 20) as u32, u16_at(bytes, 22) as u32);
        if width == 0 || height == 0 {
            return Err(PairError::Empty { width, height });
        }
        let rest = &bytes[HEADER_BYTES..];
        let (encoding, on, off) = match bytes[24] {
            0 => {
                let n = (width * height) as usize;
                if rest.len() != 2 * n {
                    return Err(PairError::RawLength {
                        width,
                        height,
                        expected: 2 * n,
                        got: rest.len(),
                    });
                }
                let (on, off) = rest.split_at(n);
                (Encoding::Raw, on, off)
            }
            1 => {
                let (on, rest) = take_file(rest, Which::On)?;
                let (off, rest) = take_file(rest, Which::Off)?;
                if !rest.is_empty() {
                    return Err(PairError::Trailing(rest.len()));
                }
                (Encoding::Encoded, on, off)
            }
            2 => (Encoding::Thin, rest, &[][..]),
            e => return Err(PairError::UnknownEncoding(e)),
        };
        let frames = match encoding {
            Encoding::Thin => PairFrames::Thin(on.to_vec()),
            _ => PairFrames::Frames {
                encoding,
                on: on.to_vec(),
                off: off.to_vec(),
            },
        };
        Ok(PairMessage {
            capture_ms: u64_at(bytes, 4),
            seq: u64_at(bytes, 12),
            width,
            height,
            frames,
        })
    }

    /// The message of a thin pair ([`super::thin::encode_thin`]).
    pub fn thin(capture_ms: u64, seq: u64, thin: &ThinPair) -> Result<Self, PairError> {
        Ok(PairMessage {
            capture_ms,
            seq,
            width: u32::from(thin.width),
            height: u32::from(thin.height),
            frames: PairFrames::Thin(super::thin::encode_thin(thin)?),
        })
    }

    /// Encodes a message (clients, tests).
    pub fn to_bytes(&self) -> Vec<u8> {
        let body = match &self.frames {
            PairFrames::Frames { on, off, .. } => on.len() + off.len() + 8,
            PairFrames::Thin(t) => t.len(),
        };
        let mut b = Vec::with_capacity(HEADER_BYTES + body);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&self.capture_ms.to_le_bytes());
        b.extend_from_slice(&self.seq.to_le_bytes());
        b.extend_from_slice(&(self.width as u16).to_le_bytes());
        b.extend_from_slice(&(self.height as u16).to_le_bytes());
        b.push(self.frames.encoding().byte());
        b.extend_from_slice(&[0, 0, 0]);
        match &self.frames {
            PairFrames::Frames { encoding, on, off } => {
                for f in [on, off] {
                    if *encoding == Encoding::Encoded {
                        b.extend_from_slice(&(f.len() as u32).to_le_bytes());
                    }
                    b.extend_from_slice(f);
                }
            }
            PairFrames::Thin(t) => b.extend_from_slice(t),
        }
        b
    }

    /// Decodes the frames (CPU work: a server runs it in its pool). Each
    /// encoded frame must be of the header's size, checked before it is
    /// decoded; a thin pair's body is decompressed into no more than a
    /// pair of the header's size can need.
    pub fn decode(self) -> Result<DecodedPair, PairError> {
        let size = Some((self.width, self.height));
        let decode = |bytes: &[u8], which| {
            decode_gray(bytes, size)
                .map(|f| f.pixels)
                .map_err(|source| PairError::Frame { which, source })
        };
        let (on, off) = match self.frames {
            PairFrames::Frames {
                encoding: Encoding::Encoded,
                on,
                off,
            } => (decode(&on, Which::On)?, decode(&off, Which::Off)?),
            PairFrames::Frames { on, off, .. } => (on, off),
            PairFrames::Thin(bytes) => {
                return Ok(DecodedPair::Thin(decode_thin(
                    self.width,
                    self.height,
                    &bytes,
                )?));
            }
        };
        Ok(DecodedPair::Gray(GrayPair {
            width: self.width,
            height: self.height,
            on,
            off,
        }))
    }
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
            frames: PairFrames::raw(vec![1; 6], vec![2; 6]),
        };
        let b = m.to_bytes();
        assert_eq!(PairMessage::parse(&b).unwrap(), m);
        assert_eq!(
            PairMessage::parse(&b[..b.len() - 1])
                .unwrap_err()
                .to_string(),
            "pair: two raw 3x2 frames are 12 bytes, got 11"
        );
        assert!(
            PairMessage::parse(b"junk")
                .unwrap_err()
                .to_string()
                .contains("RLP1")
        );
    }

    #[test]
    fn encoded_frames_round_trip_decode_and_name_the_frame() {
        let img = image::GrayImage::from_raw(3, 2, vec![0, 50, 100, 150, 200, 250]).unwrap();
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let m = PairMessage {
            capture_ms: 0,
            seq: 0,
            width: 3,
            height: 2,
            frames: PairFrames::files(png.clone(), png.clone()),
        };
        let parsed = PairMessage::parse(&m.to_bytes()).unwrap();
        assert_eq!(parsed, m);
        match parsed.decode().unwrap() {
            DecodedPair::Gray(g) => assert_eq!(g.on, vec![0, 50, 100, 150, 200, 250]),
            other => panic!("{other:?}"),
        }
        let wrong = PairMessage {
            width: 4,
            ..m.clone()
        };
        assert_eq!(
            wrong.decode().unwrap_err().to_string(),
            "pair: LED-on frame is 3x2 but 4x2 was expected"
        );
        let junk = PairMessage {
            frames: PairFrames::files(png, b"\x89PNG\r\n\x1a\njunk".to_vec()),
            ..m
        };
        assert!(
            junk.decode()
                .unwrap_err()
                .to_string()
                .starts_with("pair: LED-off frame is not a PNG or PGM image"),
        );
    }
}

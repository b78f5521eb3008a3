//! The pure parts of Video4Linux capture, compiled in every build so they
//! are tested without a camera or the `v4l` feature: which pixel format to
//! ask for, turning the driver's bytes into 8-bit gray, the driver's frame
//! counter and timestamps, and what an OS error on a device means for a
//! person.

use std::fmt;
use std::io;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// A pixel format the camera can deliver and the client can turn into 8-bit
/// gray.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit gray (`GREY`, also offered as `Y8  ` or `Y800`), copied as is.
    Gray8([u8; 4]),
    /// Gray in 16-bit little-endian words with `bits` significant (low)
    /// bits: `Y10 ` (10), `Y12 ` (12), `Y16 ` (16). Kept are the top 8 of
    /// the significant bits (for `Y16 `, the high byte).
    Gray16 {
        /// The fourcc the driver offered.
        fourcc: [u8; 4],
        /// Significant bits per word, 9 to 16.
        bits: u8,
    },
    /// Packed 4:2:2 `YUYV` (Y0 U Y1 V): the luma is every even byte.
    Yuyv,
    /// Packed 4:2:2 `UYVY` (U Y0 V Y1): the luma is every odd byte.
    Uyvy,
}

/// The fourccs the client can use, best first: 8-bit gray needs no
/// conversion and the least bandwidth; deeper gray comes from real
/// monochrome sensors; packed YUV is what most colour webcams offer.
pub const PREFERRED_FOURCCS: [[u8; 4]; 8] = [
    *b"GREY", *b"Y8  ", *b"Y800", *b"Y16 ", *b"Y12 ", *b"Y10 ", *b"YUYV", *b"UYVY",
];

impl PixelFormat {
    /// The format of a fourcc, if the client can use it.
    pub fn from_fourcc(fourcc: [u8; 4]) -> Option<Self> {
        match &fourcc {
            b"GREY" | b"Y8  " | b"Y800" => Some(Self::Gray8(fourcc)),
            b"Y16 " => Some(Self::Gray16 { fourcc, bits: 16 }),
            b"Y12 " => Some(Self::Gray16 { fourcc, bits: 12 }),
            b"Y10 " => Some(Self::Gray16 { fourcc, bits: 10 }),
            b"YUYV" => Some(Self::Yuyv),
            b"UYVY" => Some(Self::Uyvy),
            _ => None,
        }
    }

    /// The fourcc to ask the driver for.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Gray8(f) | Self::Gray16 { fourcc: f, .. } => f,
            Self::Yuyv => *b"YUYV",
            Self::Uyvy => *b"UYVY",
        }
    }

    /// Bytes per pixel in the driver's buffer.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Gray8(_) => 1,
            Self::Gray16 { .. } | Self::Yuyv | Self::Uyvy => 2,
        }
    }

    /// Converts one driver buffer of `width x height` pixels, `stride`
    /// bytes a row (0: packed rows), into 8-bit gray in `dst`
    /// (`width * height` bytes, row-major, stride = width).
    pub fn to_gray8(
        self,
        src: &[u8],
        stride: usize,
        width: usize,
        height: usize,
        dst: &mut [u8],
    ) -> Result<(), ConvertError> {
        let row_bytes = width * self.bytes_per_pixel();
        let stride = if stride == 0 { row_bytes } else { stride };
        check_sizes(src.len(), stride, row_bytes, height, dst.len(), width)?;
        if width == 0 {
            return Ok(());
        }
        let rows = src.chunks(stride).zip(dst.chunks_exact_mut(width));
        match self {
            Self::Gray8(_) => {
                for (s, d) in rows {
                    d.copy_from_slice(&s[..row_bytes]);
                }
            }
            Self::Gray16 { bits, .. } => {
                for (s, d) in rows {
                    gray16le_row_to_gray8(&s[..row_bytes], bits, d);
                }
            }
            Self::Yuyv => {
                for (s, d) in rows {
                    packed422_row_luma(&s[..row_bytes], 0, d);
                }
            }
            Self::Uyvy => {
                for (s, d) in rows {
                    packed422_row_luma(&s[..row_bytes], 1, d);
                }
            }
        }
        Ok(())
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(fourcc_text(self.fourcc()).trim_end())
    }
}

/// Picks the best usable format among the fourccs a driver offers (in any
/// order), following [`PREFERRED_FOURCCS`].
pub fn choose_format(offered: &[[u8; 4]]) -> Option<PixelFormat> {
    PREFERRED_FOURCCS
        .iter()
        .find(|want| offered.contains(want))
        .and_then(|&f| PixelFormat::from_fourcc(f))
}

/// A fourcc for a person: its four characters, or its hex value when they
/// are not printable ASCII.
pub fn fourcc_text(fourcc: [u8; 4]) -> String {
    if fourcc.iter().all(|b| b.is_ascii_graphic() || *b == b' ') {
        fourcc.iter().map(|&b| char::from(b)).collect()
    } else {
        format!("0x{:08x}", u32::from_le_bytes(fourcc))
    }
}

/// Why a driver buffer could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The buffer holds fewer bytes than the format and size need.
    #[error("short frame: {got} bytes, {need} needed")]
    Short {
        /// Bytes the driver filled.
        got: usize,
        /// Bytes the size and format need.
        need: usize,
    },
    /// The stride is smaller than a row of pixels.
    #[error("stride {stride} is smaller than a row ({row} bytes)")]
    Stride {
        /// Bytes per row the driver reported.
        stride: usize,
        /// Bytes one row of pixels needs.
        row: usize,
    },
    /// The destination does not hold `width * height` bytes.
    #[error("destination holds {got} bytes, {need} needed")]
    Destination {
        /// Destination length.
        got: usize,
        /// `width * height`.
        need: usize,
    },
}

fn check_sizes(
    src_len: usize,
    stride: usize,
    row_bytes: usize,
    height: usize,
    dst_len: usize,
    width: usize,
) -> Result<(), ConvertError> {
    if stride < row_bytes {
        return Err(ConvertError::Stride {
            stride,
            row: row_bytes,
        });
    }
    let need = if height == 0 {
        0
    } else {
        (height - 1) * stride + row_bytes
    };
    if src_len < need {
        return Err(ConvertError::Short { got: src_len, need });
    }
    if dst_len != width * height {
        return Err(ConvertError::Destination {
            got: dst_len,
            need: width * height,
        });
    }
    Ok(())
}

/// One row of 16-bit little-endian gray words with `bits` significant bits
/// to 8 bits: the top 8 significant bits, saturated (a word above the
/// nominal range reads 255).
pub fn gray16le_row_to_gray8(src: &[u8], bits: u8, dst: &mut [u8]) {
    let shift = u32::from(bits.clamp(8, 16) - 8);
    for (d, w) in dst.iter_mut().zip(src.chunks_exact(2)) {
        let v = u16::from_le_bytes([w[0], w[1]]) >> shift;
        *d = u8::try_from(v).unwrap_or(u8::MAX);
    }
}

/// The luma of one row of packed 4:2:2 pixels: every second byte from
/// `offset` (0 for YUYV, 1 for UYVY).
pub fn packed422_row_luma(src: &[u8], offset: usize, dst: &mut [u8]) {
    for (d, s) in dst.iter_mut().zip(src.iter().skip(offset).step_by(2)) {
        *d = *s;
    }
}

/// Extends the driver's 32-bit frame counter to 64 bits: the counter after
/// `last` that ends in `raw` (a wrap of the 32-bit counter carries on
/// counting). The first frame (`last` = `None`) keeps the driver's value.
pub fn extend_sequence(last: Option<u64>, raw: u32) -> u64 {
    match last {
        None => u64::from(raw),
        // Truncation intended: the low 32 bits of the last counter.
        #[allow(clippy::cast_possible_truncation)]
        Some(last) => last + u64::from(raw.wrapping_sub(last as u32)),
    }
}

/// The camera's monotonic clock and the wall clock read at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockPair {
    /// `CLOCK_MONOTONIC`, microseconds (the clock of the driver's
    /// timestamps).
    pub monotonic_us: u64,
    /// Wall-clock time, microseconds since the Unix epoch.
    pub wall_us: u64,
}

impl ClockPair {
    /// Reads both clocks now. `None` when the monotonic clock cannot be
    /// read on this platform (see [`monotonic_now_us`]).
    pub fn now() -> Option<Self> {
        let before = monotonic_now_us()?;
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, duration_us);
        let after = monotonic_now_us()?;
        Some(Self {
            monotonic_us: before + (after.saturating_sub(before)) / 2,
            wall_us: wall,
        })
    }
}

/// Now on `CLOCK_MONOTONIC`, the clock of Video4Linux buffer timestamps,
/// in microseconds; `None` where it cannot be read (not Linux).
pub fn monotonic_now_us() -> Option<u64> {
    #[cfg(target_os = "linux")]
    {
        use nix::time::{ClockId, clock_gettime};
        let t = clock_gettime(ClockId::CLOCK_MONOTONIC).ok()?;
        let (sec, nsec) = (
            u64::try_from(t.tv_sec()).ok()?,
            u64::try_from(t.tv_nsec()).ok()?,
        );
        Some(sec * 1_000_000 + nsec / 1_000)
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

/// Where a driver's buffer timestamp comes from (`V4L2_BUF_FLAG_TIMESTAMP_*`
/// and `V4L2_BUF_FLAG_TSTAMP_SRC_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimestampSource {
    /// The timestamp is on `CLOCK_MONOTONIC` (otherwise it is unknown or
    /// copied from elsewhere, and not used).
    pub monotonic: bool,
    /// The timestamp marks the end of the frame (its last byte), not the
    /// start of the exposure.
    pub end_of_frame: bool,
}

/// The times of one frame: `(timestamp_us, capture_ms)` as in
/// [`super::Frame`].
///
/// `driver_us` is the driver's buffer timestamp; `now` the clocks read just
/// after the buffer was dequeued (`None`: monotonic clock unavailable);
/// `interval` the frame interval. The start of the exposure is:
/// - the driver's timestamp, when it is monotonic and marks the start of
///   the exposure;
/// - the driver's timestamp minus one frame interval (the sensor's read-out
///   time at full rate), when it marks the end of the frame;
/// - otherwise the arrival time minus one frame interval.
///
/// `capture_ms` is that instant on the wall clock (a timestamp later than
/// `now` is taken as `now`).
pub fn frame_times(
    driver_us: u64,
    source: TimestampSource,
    interval: Duration,
    now: Option<ClockPair>,
) -> (u64, u64) {
    let interval_us = duration_us(interval);
    // The driver's stamp moved to the start of the exposure, if usable.
    let driver_start = (source.monotonic && driver_us > 0).then(|| {
        if source.end_of_frame {
            driver_us.saturating_sub(interval_us)
        } else {
            driver_us
        }
    });
    match now {
        Some(now) => {
            let start = driver_start.map_or(now.monotonic_us.saturating_sub(interval_us), |s| {
                s.min(now.monotonic_us)
            });
            let age_us = now.monotonic_us - start;
            (start, now.wall_us.saturating_sub(age_us) / 1_000)
        }
        None => {
            // No monotonic clock to relate the stamps to: the wall clock at
            // arrival minus one interval is all there is for `capture_ms`
            // (and for `timestamp_us` too, without a usable driver stamp).
            let wall_us = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, duration_us)
                .saturating_sub(interval_us);
            (driver_start.unwrap_or(wall_us), wall_us / 1_000)
        }
    }
}

fn duration_us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// What an OS error on opening or using a device means for a person, with
/// the hint that usually fixes it.
pub fn describe_device_error(err: &io::Error) -> String {
    // Linux errno values (Video4Linux and serial ports are Linux devices
    // here): ENODEV 19, ENXIO 6, ENOTTY 25, EINVAL 22.
    let hint = match (err.kind(), err.raw_os_error()) {
        (io::ErrorKind::NotFound, _) => Some("no such device"),
        (io::ErrorKind::PermissionDenied, _) => {
            Some("permission denied (is the user in the `video` group?)")
        }
        (io::ErrorKind::ResourceBusy, _) => Some("device busy (another program is using it)"),
        (_, Some(19 | 6)) => Some("device gone (unplugged?)"),
        (_, Some(25)) => Some("not a Video4Linux device"),
        _ => None,
    };
    match hint {
        Some(h) => format!("{h}: {err}"),
        None => err.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefers_gray_then_deep_gray_then_yuv() {
        let f = |list: &[&[u8; 4]]| choose_format(&list.iter().map(|f| **f).collect::<Vec<_>>());
        assert_eq!(
            f(&[b"MJPG", b"YUYV", b"GREY"]),
            Some(PixelFormat::Gray8(*b"GREY"))
        );
        assert_eq!(
            f(&[b"YUYV", b"Y16 "]),
            Some(PixelFormat::Gray16 {
                fourcc: *b"Y16 ",
                bits: 16
            })
        );
        assert_eq!(
            f(&[b"Y10 ", b"Y12 "]),
            Some(PixelFormat::Gray16 {
                fourcc: *b"Y12 ",
                bits: 12
            })
        );
        assert_eq!(f(&[b"UYVY", b"YUYV"]), Some(PixelFormat::Yuyv));
        assert_eq!(f(&[b"UYVY", b"MJPG"]), Some(PixelFormat::Uyvy));
        assert_eq!(f(&[b"Y8  "]), Some(PixelFormat::Gray8(*b"Y8  ")));
        assert_eq!(f(&[b"MJPG", b"H264"]), None);
        assert_eq!(f(&[]), None);
    }

    #[test]
    fn fourcc_round_trip_and_text() {
        for f in PREFERRED_FOURCCS {
            let p = PixelFormat::from_fourcc(f).unwrap();
            assert_eq!(p.fourcc(), f);
        }
        assert_eq!(PixelFormat::Yuyv.to_string(), "YUYV");
        assert_eq!(
            PixelFormat::from_fourcc(*b"Y16 ").unwrap().to_string(),
            "Y16"
        );
        assert_eq!(fourcc_text(*b"MJPG"), "MJPG");
        assert_eq!(fourcc_text([1, 2, 3, 4]), "0x04030201");
    }

    #[test]
    fn yuyv_and_uyvy_take_the_luma() {
        // 2 x 2 pixels, stride 6 (2 padding bytes a row).
        let yuyv = [10, 128, 20, 129, 0xEE, 0xEE, 30, 128, 40, 129, 0xEE, 0xEE];
        let mut out = [0u8; 4];
        PixelFormat::Yuyv
            .to_gray8(&yuyv, 6, 2, 2, &mut out)
            .unwrap();
        assert_eq!(out, [10, 20, 30, 40]);
        let uyvy = [128, 11, 129, 21, 128, 31, 129, 41];
        PixelFormat::Uyvy
            .to_gray8(&uyvy, 0, 2, 2, &mut out)
            .unwrap();
        assert_eq!(out, [11, 21, 31, 41]);
    }

    #[test]
    fn y16_keeps_the_high_byte_and_y10_the_top_bits() {
        let words: [u16; 4] = [0x0000, 0x12FF, 0xFF00, 0xABCD];
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        let mut out = [0u8; 4];
        PixelFormat::from_fourcc(*b"Y16 ")
            .unwrap()
            .to_gray8(&bytes, 0, 4, 1, &mut out)
            .unwrap();
        assert_eq!(out, [0x00, 0x12, 0xFF, 0xAB]);
        // Y10: 0..=1023 → 0..=255; out-of-range words saturate.
        let words: [u16; 4] = [0, 4, 1023, 0xFFFF];
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        PixelFormat::from_fourcc(*b"Y10 ")
            .unwrap()
            .to_gray8(&bytes, 0, 4, 1, &mut out)
            .unwrap();
        assert_eq!(out, [0, 1, 255, 255]);
    }

    #[test]
    fn gray8_copies_rows_past_the_padding() {
        let src = [1, 2, 3, 9, 4, 5, 6]; // stride 4, last row unpadded
        let mut out = [0u8; 6];
        PixelFormat::Gray8(*b"GREY")
            .to_gray8(&src, 4, 3, 2, &mut out)
            .unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn short_buffers_and_bad_strides_are_refused() {
        let mut out = [0u8; 6];
        let g = PixelFormat::Gray8(*b"GREY");
        assert_eq!(
            g.to_gray8(&[0; 6], 4, 3, 2, &mut out),
            Err(ConvertError::Short { got: 6, need: 7 })
        );
        assert_eq!(
            g.to_gray8(&[0; 8], 2, 3, 2, &mut out),
            Err(ConvertError::Stride { stride: 2, row: 3 })
        );
        assert_eq!(
            g.to_gray8(&[0; 8], 0, 3, 2, &mut [0u8; 5]),
            Err(ConvertError::Destination { got: 5, need: 6 })
        );
        assert_eq!(
            PixelFormat::Yuyv.to_gray8(&[0; 11], 0, 3, 2, &mut out),
            Err(ConvertError::Short { got: 11, need: 12 })
        );
    }

    #[test]
    fn sequence_extends_across_the_32_bit_wrap() {
        assert_eq!(extend_sequence(None, 7), 7);
        assert_eq!(extend_sequence(Some(7), 8), 8);
        assert_eq!(extend_sequence(Some(7), 10), 10);
        assert_eq!(extend_sequence(Some(0xFFFF_FFFE), 1), 0x1_0000_0001);
        assert_eq!(extend_sequence(Some(0x1_0000_0001), 2), 0x1_0000_0002);
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn monotonic_clock_reads_and_advances() {
        let a = monotonic_now_us().expect("CLOCK_MONOTONIC reads on Linux");
        std::thread::sleep(Duration::from_millis(20));
        let b = monotonic_now_us().unwrap();
        assert!((19_000..1_000_000).contains(&(b - a)), "{a} → {b}");
        let pair = ClockPair::now().unwrap();
        assert!(pair.monotonic_us >= b);
        // The wall clock is after 2020.
        assert!(pair.wall_us > 1_577_836_800_000_000);
    }

    #[test]
    fn frame_times_map_the_driver_clock_to_the_wall_clock() {
        let now = Some(ClockPair {
            monotonic_us: 1_000_000_000,
            wall_us: 1_700_000_000_000_000,
        });
        let soe = TimestampSource {
            monotonic: true,
            end_of_frame: false,
        };
        let iv = Duration::from_micros(33_333);
        // Exposure started 50 ms before the clocks were read.
        assert_eq!(
            frame_times(999_950_000, soe, iv, now),
            (999_950_000, 1_699_999_999_950)
        );
        // End-of-frame stamps move back by one interval.
        let eof = TimestampSource {
            end_of_frame: true,
            ..soe
        };
        assert_eq!(
            frame_times(999_950_000, eof, iv, now),
            (999_916_667, 1_699_999_999_916)
        );
        // A stamp from the future is taken as now.
        assert_eq!(
            frame_times(1_000_500_000, soe, iv, now),
            (1_000_000_000, 1_700_000_000_000)
        );
        // No usable driver stamp: arrival minus one interval.
        let copy = TimestampSource {
            monotonic: false,
            end_of_frame: false,
        };
        assert_eq!(
            frame_times(123, copy, iv, now),
            (999_966_667, 1_699_999_999_966)
        );
        assert_eq!(
            frame_times(0, soe, iv, now),
            (999_966_667, 1_699_999_999_966)
        );
    }

    #[test]
    fn device_errors_say_what_to_do() {
        let e = |code| describe_device_error(&io::Error::from_raw_os_error(code));
        assert!(e(2).starts_with("no such device"), "{}", e(2));
        assert!(e(13).contains("video"), "{}", e(13));
        assert!(e(16).starts_with("device busy"), "{}", e(16));
        assert!(e(19).starts_with("device gone"), "{}", e(19));
        assert!(e(25).starts_with("not a Video4Linux device"), "{}", e(25));
    }
}

//! A Video4Linux camera ([`V4lCamera`]): opens `/dev/videoN`, picks a gray
//! format (see [`super::formats`]), sets size and rate, streams with mmap
//! buffers and keeps the driver's frame counter and timestamps.
//!
//! Compiled only with the `v4l` cargo feature (building the `v4l` crate
//! needs libclang).

use std::fmt;
use std::io;
use std::path::PathBuf;
use std::time::Duration;

use v4l::buffer::{Flags as BufFlags, Type};
use v4l::capability::Flags as CapFlags;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::parameters::Capabilities as ParamCaps;
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, FourCC};

use super::formats::{
    ClockPair, PREFERRED_FOURCCS, PixelFormat, TimestampSource, choose_format,
    describe_device_error, extend_sequence, fourcc_text, frame_times,
};
use super::{Camera, Frame, HwError};

/// What to ask the camera for. The driver grants the nearest it can; see
/// [`V4lCamera::granted`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct V4lOptions {
    /// The device node, e.g. `/dev/video0`.
    pub device: PathBuf,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Frames per second.
    pub fps: u32,
    /// Number of mmap buffers (at least 2).
    pub buffers: u32,
}

impl Default for V4lOptions {
    /// `/dev/video0`, 640 × 480 at 30 frames/s, 4 buffers.
    fn default() -> Self {
        Self {
            device: PathBuf::from("/dev/video0"),
            width: 640,
            height: 480,
            fps: 30,
            buffers: 4,
        }
    }
}

/// What the driver actually granted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct V4lGranted {
    /// Driver name (`uvcvideo`, …).
    pub driver: String,
    /// The camera's name as the driver reports it.
    pub card: String,
    /// The pixel format streamed.
    pub format: PixelFormat,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Bytes per row in the driver's buffers.
    pub stride: u32,
    /// Time between frames.
    pub interval: Duration,
    /// Whether the driver accepted a frame rate (otherwise `interval` is
    /// the requested one, not a promise).
    pub rate_set: bool,
}

impl fmt::Display for V4lGranted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let fps = 1.0 / self.interval.as_secs_f64().max(1e-9);
        write!(
            f,
            "{} ({}): {} {}x{} at {fps:.2} frames/s",
            self.card, self.driver, self.format, self.width, self.height
        )?;
        if !self.rate_set {
            f.write_str(" (rate not settable, nominal)")?;
        }
        Ok(())
    }
}

/// Consecutive unusable buffers (flagged bad by the driver, or short)
/// after which [`Camera::next_frame`] reports an error instead of waiting
/// on.
const MAX_BAD_FRAMES: u32 = 30;

/// A Video4Linux capture device streaming gray frames.
pub struct V4lCamera {
    // Declared before `device`, so the buffers are released first.
    stream: Stream<'static>,
    device: Device,
    name: String,
    granted: V4lGranted,
    last_sequence: Option<u64>,
}

impl V4lCamera {
    /// Opens the device, chooses the format, sets size and rate and maps
    /// the buffers. Streaming starts with the first [`Camera::next_frame`].
    ///
    /// Errors name the device: missing, busy, no permission, not a capture
    /// node, or no usable pixel format.
    pub fn open(options: &V4lOptions) -> Result<Self, HwError> {
        let name = options.device.display().to_string();
        let open_err = |e: io::Error| HwError::Open {
            device: name.clone(),
            message: describe_device_error(&e),
        };
        let unsupported = |message: String| HwError::Unsupported {
            device: name.clone(),
            message,
        };

        let device = Device::with_path(&options.device).map_err(open_err)?;
        let caps = device.query_caps().map_err(open_err)?;
        let flags = caps.capabilities;
        if !flags.contains(CapFlags::VIDEO_CAPTURE) {
            let what = if flags.contains(CapFlags::META_CAPTURE) {
                "is a metadata node, not a video capture node (cameras often have two: try the other /dev/video)"
            } else if flags.contains(CapFlags::VIDEO_CAPTURE_MPLANE) {
                "is a multi-planar capture device, which is not supported"
            } else {
                "is not a video capture device"
            };
            return Err(unsupported(format!("{} {what}", caps.card)));
        }
        if !flags.contains(CapFlags::STREAMING) {
            return Err(unsupported(format!(
                "{} does not support streaming I/O",
                caps.card
            )));
        }

        let offered: Vec<[u8; 4]> = device
            .enum_formats()
            .map_err(open_err)?
            .iter()
            .map(|d| d.fourcc.repr)
            .collect();
        let Some(format) = choose_format(&offered) else {
            let list = |fs: &[[u8; 4]]| {
                fs.iter()
                    .map(|f| fourcc_text(*f).trim_end().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let offers = if offered.is_empty() {
                "none".to_string()
            } else {
                list(&offered)
            };
            return Err(unsupported(format!(
                "no usable pixel format: the camera offers {offers}; retroloc needs one of {}",
                list(&PREFERRED_FOURCCS)
            )));
        };

        let wanted = Format::new(options.width, options.height, FourCC::new(&format.fourcc()));
        let set = device.set_format(&wanted).map_err(open_err)?;
        if set.fourcc.repr != format.fourcc() {
            return Err(unsupported(format!(
                "asked for {format}, the driver set {}",
                fourcc_text(set.fourcc.repr).trim_end()
            )));
        }
        if set.width == 0 || set.height == 0 {
            return Err(unsupported(format!(
                "the driver granted an empty frame size {}x{}",
                set.width, set.height
            )));
        }

        let requested = Duration::from_secs_f64(1.0 / f64::from(options.fps.max(1)));
        let (interval, rate_set) =
            match device.set_params(&Parameters::with_fps(options.fps.max(1))) {
                Ok(p) if p.capabilities.contains(ParamCaps::TIME_PER_FRAME) => {
                    match fraction_seconds(p.interval.numerator, p.interval.denominator) {
                        Some(d) => (d, true),
                        None => (requested, false),
                    }
                }
                _ => (requested, false),
            };

        let mut stream = Stream::with_buffers(&device, Type::VideoCapture, options.buffers.max(2))
            .map_err(open_err)?;
        // Long enough for a camera's slow first frame, short enough that a
        // stalled camera is reported.
        stream.set_timeout(Duration::from_secs(2) + interval * 4);

        let granted = V4lGranted {
            driver: caps.driver,
            card: caps.card,
            format,
            width: set.width,
            height: set.height,
            stride: set.stride,
            interval,
            rate_set,
        };
        Ok(Self {
            stream,
            device,
            name,
            granted,
            last_sequence: None,
        })
    }

    /// What the driver granted: format, size, stride, rate.
    pub fn granted(&self) -> &V4lGranted {
        &self.granted
    }

    /// The underlying `v4l` device, for its controls (exposure, gain).
    pub fn v4l_device(&self) -> &Device {
        &self.device
    }

    /// The device path, as given.
    pub fn device_name(&self) -> &str {
        &self.name
    }
}

/// `numerator / denominator` seconds, if that is a sensible frame interval.
fn fraction_seconds(numerator: u32, denominator: u32) -> Option<Duration> {
    (numerator > 0 && denominator > 0)
        .then(|| Duration::from_secs_f64(f64::from(numerator) / f64::from(denominator)))
}

impl Camera for V4lCamera {
    fn size(&self) -> (u32, u32) {
        (self.granted.width, self.granted.height)
    }

    fn frame_interval(&self) -> Duration {
        self.granted.interval
    }

    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), HwError> {
        let g = &self.granted;
        frame.resize(g.width, g.height);
        let mut bad = 0u32;
        loop {
            let (buf, meta) = match CaptureStream::next(&mut self.stream) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                    return Err(HwError::Io {
                        device: self.name.clone(),
                        message: "no frame within the timeout (camera stalled?)".into(),
                    });
                }
                Err(e) => {
                    return Err(HwError::Io {
                        device: self.name.clone(),
                        message: describe_device_error(&e),
                    });
                }
            };
            let now = ClockPair::now();
            let used = match meta.bytesused as usize {
                0 => buf.len(),
                n => n.min(buf.len()),
            };
            let flags = u32::from(meta.flags);
            let converted = if flags & u32::from(BufFlags::ERROR) != 0 {
                Err("the driver flagged the frame as corrupted".to_string())
            } else {
                g.format
                    .to_gray8(
                        &buf[..used],
                        g.stride as usize,
                        g.width as usize,
                        g.height as usize,
                        &mut frame.data,
                    )
                    .map_err(|e| e.to_string())
            };
            if let Err(why) = converted {
                // A lost frame: the sequence gap tells the capture loop.
                bad += 1;
                if bad >= MAX_BAD_FRAMES {
                    return Err(HwError::Io {
                        device: self.name.clone(),
                        message: format!("{bad} unusable frames in a row, last: {why}"),
                    });
                }
                continue;
            }

            let source = TimestampSource {
                monotonic: flags & u32::from(BufFlags::TIMESTAMP_MASK)
                    == u32::from(BufFlags::TIMESTAMP_MONOTONIC),
                end_of_frame: flags & u32::from(BufFlags::TSTAMP_SRC_MASK)
                    == u32::from(BufFlags::TSTAMP_SRC_EOF),
            };
            let ts = &meta.timestamp;
            let driver_us = u64::try_from(ts.sec)
                .ok()
                .zip(u64::try_from(ts.usec).ok())
                .map_or(0, |(s, u)| s * 1_000_000 + u);
            let (timestamp_us, capture_ms) = frame_times(driver_us, source, g.interval, now);
            let sequence = extend_sequence(self.last_sequence, meta.sequence);
            self.last_sequence = Some(sequence);
            frame.sequence = sequence;
            frame.timestamp_us = timestamp_us;
            frame.capture_ms = capture_ms;
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open_error(path: &str) -> String {
        let options = V4lOptions {
            device: PathBuf::from(path),
            ..V4lOptions::default()
        };
        match V4lCamera::open(&options) {
            Ok(_) => panic!("{path} opened as a camera"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_missing_device_is_named() {
        let e = open_error("/dev/videoDOESNOTEXIST");
        assert!(
            e.contains("/dev/videoDOESNOTEXIST") && e.contains("no such device"),
            "{e}"
        );
    }

    #[test]
    fn a_device_that_is_no_camera_is_named() {
        let e = open_error("/dev/null");
        assert!(
            e.contains("/dev/null") && e.contains("not a Video4Linux device"),
            "{e}"
        );
    }

    #[test]
    fn granted_reads_for_a_person() {
        let g = V4lGranted {
            driver: "uvcvideo".into(),
            card: "IR cam".into(),
            format: PixelFormat::Yuyv,
            width: 640,
            height: 480,
            stride: 1280,
            interval: Duration::from_micros(33_333),
            rate_set: true,
        };
        assert_eq!(
            g.to_string(),
            "IR cam (uvcvideo): YUYV 640x480 at 30.00 frames/s"
        );
        assert_eq!(
            fraction_seconds(1, 30),
            Some(Duration::from_secs_f64(1.0 / 30.0))
        );
        assert_eq!(fraction_seconds(0, 30), None);
    }
}

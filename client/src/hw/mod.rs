//! The wearable's hardware behind two small traits: a [`Camera`] that
//! delivers 8-bit gray frames with the driver's timing, and an [`Led`]
//! that switches the infrared LEDs beside the lens. The capture loop
//! (`crate::capture`) only sees these traits, so it runs the same on a
//! Video4Linux camera with a serial-port LED driver as on the simulator.

use std::time::Duration;

pub mod formats;
pub mod serial;
#[cfg(feature = "v4l")]
pub mod v4l;

pub use serial::{LedCommand, LedMode, SerialLed, SerialLedOptions};
#[cfg(feature = "v4l")]
pub use v4l::{V4lCamera, V4lGranted, V4lOptions};

/// One captured frame: 8-bit gray (luma), row-major, stride = width.
///
/// Frames are filled in place by [`Camera::next_frame`], so a capture loop
/// that keeps a few of them allocates nothing per frame.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Frame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height` bytes.
    pub data: Vec<u8>,
    /// The driver's frame counter: consecutive frames differ by 1, a gap
    /// means frames the driver lost.
    pub sequence: u64,
    /// Start of the exposure on the camera's monotonic clock (the driver's
    /// timestamp), microseconds.
    pub timestamp_us: u64,
    /// Start of the exposure in wall-clock time, milliseconds since the
    /// Unix epoch (what the server's fixes carry as `capture_ms`).
    pub capture_ms: u64,
}

impl Frame {
    /// Resizes the frame for `width x height` pixels, keeping its buffer.
    pub fn resize(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.data.resize(width as usize * height as usize, 0);
    }
}

/// A camera that streams gray frames.
pub trait Camera: Send {
    /// Frame size in pixels, `(width, height)`.
    fn size(&self) -> (u32, u32);

    /// Nominal time between frames.
    fn frame_interval(&self) -> Duration;

    /// Waits for the next frame and writes it into `frame` (resizing its
    /// buffer if needed).
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), HwError>;
}

/// The infrared LEDs beside the lens.
pub trait Led: Send {
    /// Switches the LEDs on or off. Returns once the command has left the
    /// host (the light itself follows with the hardware's latency, which
    /// the capture loop calibrates).
    fn set(&mut self, on: bool) -> Result<(), HwError>;
}

/// A fault of the camera or the LED driver, naming the device.
#[derive(Debug, thiserror::Error)]
pub enum HwError {
    /// The device could not be opened (missing, busy, no permission).
    #[error("cannot open {device}: {message}")]
    Open {
        /// Device path or name.
        device: String,
        /// What went wrong, for a person.
        message: String,
    },
    /// The device does not offer what is needed (format, size, rate, line).
    #[error("{device}: {message}")]
    Unsupported {
        /// Device path or name.
        device: String,
        /// What is missing.
        message: String,
    },
    /// An I/O fault while streaming or switching.
    #[error("{device}: {message}")]
    Io {
        /// Device path or name.
        device: String,
        /// What went wrong.
        message: String,
    },
    /// The stream has ended (a simulated camera at the end of its run).
    #[error("{device}: end of stream")]
    EndOfStream {
        /// Device path or name.
        device: String,
    },
}

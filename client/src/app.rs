//! The wearable application: its command line ([`WearableArgs`]) and main
//! loop on hardware ([`run`]): calibrate the LED timing, capture and pair,
//! stream the newest observation to the server's session, print the fixes.
//! `retroloc run --sim` (in `retroloc-tools`) runs the same session on a
//! simulated camera with the printing helpers here.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use retroloc_core::CameraModel;
use retroloc_core::camera::DEFAULT_GAMMA;
use retroloc_core::map::BuildingMap;
use retroloc_proto::CameraFile;
use retroloc_proto::files::{FileError, read_camera, read_map};
use retroloc_proto::wire::FixOut;

use crate::capture::{CalibrateError, CalibrateOptions, CaptureLoop, LedTiming, calibrate};
use crate::hw::{Camera, HwError, Led, LedCommand, LedMode, SerialLed, SerialLedOptions};
use crate::stream::local::{LocalTarget, run_local};
use crate::stream::print::human_fix;
use crate::stream::wearable::{CaptureReport, RunError, run_wearable};
use crate::stream::{ObservationBuilder, SendMode, SessionConfig, SessionEvent, SessionSummary};

/// Why the wearable stopped, for one line on stderr.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// The async runtime could not start.
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
    /// No camera calibration was given.
    #[error("--camera is needed on hardware (the camera's calibration file)")]
    NoCalibration,
    /// A file could not be read.
    #[error(transparent)]
    File(#[from] FileError),
    /// The camera or the LED driver failed.
    #[error(transparent)]
    Hardware(#[from] HwError),
    /// The camera delivers frames of another size than its calibration's.
    #[error(
        "the camera delivers {width}x{height} frames but the calibration is for {calibrated_width}x{calibrated_height}"
    )]
    CameraSize {
        /// Delivered width.
        width: u32,
        /// Delivered height.
        height: u32,
        /// The calibration's width.
        calibrated_width: u32,
        /// The calibration's height.
        calibrated_height: u32,
    },
    /// This build cannot open a camera.
    #[error(
        "{device}: this build has no camera support; build with `--features v4l` (needs libclang: apt-get install libclang-dev), or use `retroloc run --sim SCENE`"
    )]
    NoCameraSupport {
        /// The device asked for.
        device: String,
    },
    /// The LED timing could not be measured.
    #[error(transparent)]
    Calibrate(#[from] CalibrateError),
    /// `--local` without `--map`.
    #[error("--local needs --map (the building's map.json)")]
    LocalNeedsMap,
    /// `--settle` is neither `auto` nor a number.
    #[error("--settle {0:?}: give `auto` or a number of frames")]
    Settle(String),
    /// The capture or the session failed.
    #[error(transparent)]
    Run(#[from] RunError),
}

/// What the wearable's functions answer.
pub type Result<T, E = AppError> = std::result::Result<T, E>;

/// The wearable's command line (`retroloc-wearable`, and `retroloc run`
/// without `--sim`).
#[derive(Debug, clap::Args)]
pub struct WearableArgs {
    /// The server (`http://host:port`, `ws://host:port`); several replicas
    /// of one service comma-separated (or the flag repeated): when one
    /// goes away the wearable goes on with the next.
    #[arg(
        long,
        env = "RETROLOC_SERVER",
        value_delimiter = ',',
        default_value = "http://127.0.0.1:8700"
    )]
    pub server: Vec<String>,
    /// A `submit` token of the building (not needed with `--local`).
    #[arg(
        long,
        env = "RETROLOC_TOKEN",
        hide_env_values = true,
        required_unless_present = "local"
    )]
    pub token: Option<String>,
    /// The building's ID (with `--local`, the map's).
    #[arg(long, required_unless_present = "local")]
    pub building: Option<String>,
    /// The wearer's user name.
    #[arg(long, default_value = "wearer")]
    pub user: String,
    /// What to send: detections (the wearable runs the detector), frame
    /// pairs (thin: the wearable segments and sends its candidates with the
    /// pixels around them, a third of a PNG pair; the server does the
    /// rest), compact-pairs (the same with one byte a pixel of their
    /// difference, half that again), or png-pairs (both frames
    /// PNG-compressed; the server does it all).
    #[arg(long, value_enum, default_value = "detections")]
    pub mode: SendMode,
    /// Print every fix as a JSON line (as the server sent it).
    #[arg(long)]
    pub json: bool,
    /// Ask the server to keep a recording of what the session reads, pair
    /// by pair (a survey walk: `retroloc survey` measures the markers from
    /// it). Its ID is printed on connecting; an admin downloads it from
    /// `GET /v1/buildings/{building}/recordings/{id}`.
    #[arg(long, conflicts_with = "local")]
    pub record: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The camera calibration (camera.json or an OpenCV file); required on
    /// hardware (with `retroloc run --sim`, the scene's camera).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// The building's map.json: the detector then reports only its IDs
    /// (detections mode); required with `--local`.
    #[arg(long, required_if_eq("local", "true"))]
    pub map: Option<PathBuf>,
    /// Locate on the wearable itself with the tracked locator and the map,
    /// without a server: print the fixes as a session would get them.
    #[arg(long)]
    pub local: bool,
    /// LED timing: `auto` measures it at start (and again if the sync is
    /// lost), or the number of settle frames to discard after each switch.
    #[arg(long, default_value = "auto")]
    pub settle: String,
    /// With a fixed `--settle`: frames from a command to the first frame
    /// fully in the new state.
    #[arg(long, default_value_t = 1)]
    pub delay: u32,

    /// The camera device (V4L2; needs the `v4l` build feature).
    #[arg(long, default_value = "/dev/video0")]
    pub device: PathBuf,
    /// Camera frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// The serial port of the LED driver.
    #[arg(long, default_value = "/dev/ttyUSB0")]
    pub serial: String,
    /// How the serial port switches the LEDs: the DTR line, the RTS line,
    /// or command strings (`--led-on`, `--led-off`).
    #[arg(long, default_value = "dtr")]
    pub led_mode: LedMode,
    /// Command mode: bytes that switch the LEDs on (escapes `\r`, `\n`,
    /// `\xNN`).
    #[arg(long)]
    pub led_on: Option<LedCommand>,
    /// Command mode: bytes that switch the LEDs off.
    #[arg(long)]
    pub led_off: Option<LedCommand>,
    /// Serial baud rate (command mode).
    #[arg(long, default_value_t = 9600)]
    pub baud: u32,
    /// The line or command logic is inverted (line low = LEDs on).
    #[arg(long)]
    pub led_invert: bool,
}

/// A multi-threaded runtime whose Ctrl-C sets the returned flag.
pub fn runtime_with_stop() -> Result<(tokio::runtime::Runtime, Arc<AtomicBool>)> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(AppError::Runtime)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        runtime.spawn(async move {
            let _ = tokio::signal::ctrl_c().await;
            stop.store(true, Ordering::Relaxed);
        });
    }
    Ok((runtime, stop))
}

/// Runs the wearable on its hardware until Ctrl-C or `--seconds`.
pub fn run(args: &WearableArgs, out: &mut dyn Write) -> Result<()> {
    let (runtime, stop) = runtime_with_stop()?;
    let duration = args.seconds.map(Duration::from_secs_f64);
    runtime.block_on(run_hardware(args, stop, duration, out))
}

/// The session settings of the command line, with this camera.
pub fn session_config(args: &WearableArgs, camera: &CameraModel) -> SessionConfig {
    SessionConfig {
        servers: args.server.clone(),
        token: args.token.clone().unwrap_or_default(),
        building: args.building.clone().unwrap_or_default(),
        user: args.user.clone(),
        camera: Some(CameraFile::from_model(camera)),
        record: args.record,
    }
}

/// Prints a fix: its JSON line, or a line for a person with `extra` after it.
pub fn print_fix(out: &mut dyn Write, json: bool, fix: &FixOut, extra: &str) {
    let line = if json {
        fix.to_json()
    } else {
        format!("{}{extra}", human_fix(fix))
    };
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// Prints a session event other than a fix on stderr.
pub fn print_event(event: &SessionEvent) {
    match event {
        SessionEvent::Connected {
            session,
            map_version,
            recording,
        } => eprintln!(
            "connected: session {session}, map version {}{}",
            map_version.map_or_else(|| "none".into(), |v| v.to_string()),
            recording
                .as_ref()
                .map_or_else(String::new, |r| format!(", recording {r}"))
        ),
        SessionEvent::Map { version } => eprintln!("the building's map is now version {version}"),
        SessionEvent::Disconnected {
            reason,
            retry_in,
            next,
        } => {
            eprintln!(
                "disconnected: {reason}; retrying {next} in {:.1} s",
                retry_in.as_secs_f64()
            );
        }
        SessionEvent::Fix { .. } => {}
    }
}

/// Prints the capture's and the session's counts on stderr.
pub fn print_summary(report: &CaptureReport, session: &SessionSummary) {
    let s = &report.stats;
    eprintln!(
        "{} frames ({} lost, {} settle frames discarded, {} pairs refused as mislit), {} pairs in {:.1} s = {:.1} pairs/s; {} sent, {} fixes, {} connection(s), {} recalibration(s)",
        s.frames,
        s.lost,
        s.settle_discarded,
        s.mislabeled,
        s.pairs,
        report.elapsed.as_secs_f64(),
        report.pair_rate(),
        session.sent,
        session.fixes,
        session.connections,
        report.recalibrations
    );
}

async fn run_hardware(
    args: &WearableArgs,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    let camera_path = args.camera.as_ref().ok_or(AppError::NoCalibration)?;
    let camera_model = read_camera(camera_path)?;
    let map = args.map.as_deref().map(read_map).transpose()?;
    let led = open_led(args)?;
    let camera = open_camera(args, &camera_model)?;
    stream_devices(
        args,
        camera,
        led,
        &camera_model,
        map.as_ref(),
        stop,
        duration,
        out,
    )
    .await
}

fn open_led(args: &WearableArgs) -> Result<SerialLed> {
    let mut options = SerialLedOptions::new(args.serial.clone(), args.led_mode);
    options.baud = args.baud;
    options.invert = args.led_invert;
    if let Some(on) = &args.led_on {
        options.on = on.clone();
    }
    if let Some(off) = &args.led_off {
        options.off = off.clone();
    }
    Ok(SerialLed::open(&options)?)
}

#[cfg(feature = "v4l")]
fn open_camera(args: &WearableArgs, model: &CameraModel) -> Result<crate::hw::V4lCamera> {
    use crate::hw::{V4lCamera, V4lOptions};
    let options = V4lOptions {
        device: args.device.clone(),
        width: model.width,
        height: model.height,
        fps: args.fps.round().clamp(1.0, 1000.0) as u32,
        ..V4lOptions::default()
    };
    let camera = V4lCamera::open(&options)?;
    eprintln!("camera: {}", camera.granted());
    let (w, h) = camera.size();
    if (w, h) != (model.width, model.height) {
        return Err(AppError::CameraSize {
            width: w,
            height: h,
            calibrated_width: model.width,
            calibrated_height: model.height,
        });
    }
    Ok(camera)
}

#[cfg(not(feature = "v4l"))]
fn open_camera(args: &WearableArgs, _model: &CameraModel) -> Result<NoCamera> {
    Err(AppError::NoCameraSupport {
        device: args.device.display().to_string(),
    })
}

/// The camera of a build without the `v4l` feature: never opened.
#[cfg(not(feature = "v4l"))]
struct NoCamera;

#[cfg(not(feature = "v4l"))]
impl Camera for NoCamera {
    fn size(&self) -> (u32, u32) {
        (0, 0)
    }
    fn frame_interval(&self) -> Duration {
        Duration::ZERO
    }
    fn next_frame(&mut self, _frame: &mut crate::hw::Frame) -> Result<(), crate::hw::HwError> {
        Err(crate::hw::HwError::EndOfStream {
            device: "none".into(),
        })
    }
}

#[allow(clippy::too_many_arguments)]
async fn stream_devices<C: Camera + 'static, L: Led + 'static>(
    args: &WearableArgs,
    mut camera: C,
    mut led: L,
    camera_model: &CameraModel,
    map: Option<&BuildingMap>,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    // Brightness is measured in linear light, through the camera's gamma.
    let options = CalibrateOptions {
        gamma: camera_model.gamma.unwrap_or(DEFAULT_GAMMA),
        ..CalibrateOptions::default()
    };
    let (timing, calibration) = if args.settle == "auto" {
        eprintln!("calibrating the LED timing...");
        let c = calibrate(&mut camera, &mut led, &options, None, None)?;
        eprintln!(
            "LED timing: delay {} frame(s), {} settle frame(s), brightness jump {:.4}",
            c.timing.delay_frames, c.timing.settle_frames, c.jump
        );
        (c.timing, Some(c))
    } else {
        let settle: u32 = args
            .settle
            .parse()
            .map_err(|_| AppError::Settle(args.settle.clone()))?;
        (
            LedTiming {
                delay_frames: args.delay.max(1),
                settle_frames: settle,
            },
            None,
        )
    };
    let mut capture_loop = CaptureLoop::new(camera, led, timing, calibration.as_ref());
    let recalibrate: crate::stream::wearable::Recalibrate<C, L> =
        Box::new(move |camera: &mut C, led: &mut L| calibrate(camera, led, &options, None, None));
    let json = args.json;
    if args.local {
        let map = map.ok_or(AppError::LocalNeedsMap)?;
        let target = LocalTarget {
            user: &args.user,
            map,
            camera: camera_model,
        };
        let mut fixes = 0u64;
        let report = run_local(
            &mut capture_loop,
            target,
            &stop,
            duration,
            Some(recalibrate),
            |fix| {
                fixes += u64::from(fix.position_m.is_some());
                print_fix(out, json, fix, "");
            },
        )
        .map_err(RunError::from)?;
        print_summary(
            &report,
            &SessionSummary {
                sent: report.stats.pairs,
                fixes,
                ..SessionSummary::default()
            },
        );
        return Ok(());
    }
    let builder = ObservationBuilder::new(args.mode, camera_model, map);
    let session = session_config(args, camera_model);
    let (report, summary) = run_wearable(
        capture_loop,
        builder,
        &session,
        stop,
        duration,
        Some(recalibrate),
        |_| {},
        |event| match &event {
            SessionEvent::Fix { fix, latency } => print_fix(
                out,
                json,
                fix,
                &format!("  {:.0} ms", latency.as_secs_f64() * 1e3),
            ),
            other => print_event(other),
        },
    )
    .await?;
    print_summary(&report, &summary);
    Ok(())
}

//! `retroloc run`: the wearable. Captures frames, switches the LEDs in step
//! (calibrating their timing first), pairs the frames, and streams the
//! newest observation to the server's session, printing fixes as they come
//! back. On hardware (a V4L2 camera and a serial-port LED driver) or on the
//! simulator (`--sim SCENE`).

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use retroloc_client::capture::sim_rig::{Pacing, RigTiming, render_walk};
use retroloc_client::capture::{CalibrateOptions, CaptureLoop, LedTiming, calibrate};
use retroloc_client::files::{read_camera, read_map};
use retroloc_client::hw::{Camera, Led, LedCommand, LedMode, SerialLed, SerialLedOptions};
use retroloc_client::sim_wearable::{Accuracy, SimWearable};
use retroloc_client::stream::print::human_fix;
use retroloc_client::stream::wearable::{CaptureReport, run_wearable};
use retroloc_client::stream::{
    ObservationBuilder, SendMode, SessionConfig, SessionEvent, SessionSummary,
};
use retroloc_core::CameraModel;
use retroloc_core::camera::DEFAULT_GAMMA;
use retroloc_core::map::BuildingMap;
use retroloc_proto::CameraFile;
use retroloc_server::wire::FixOut;
use retroloc_sim::Scene;

use super::progress::progress_bar;

/// Arguments of `retroloc run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The server (`http://host:port`, `ws://host:port`).
    #[arg(long, env = "RETROLOC_SERVER", default_value = "http://127.0.0.1:8700")]
    server: String,
    /// A `submit` token of the building.
    #[arg(long, env = "RETROLOC_TOKEN", hide_env_values = true)]
    token: String,
    /// The building's ID.
    #[arg(long)]
    building: String,
    /// The wearer's user name.
    #[arg(long, default_value = "wearer")]
    user: String,
    /// What to send: detections (the wearable runs the detector) or
    /// PNG-compressed frame pairs (the server does).
    #[arg(long, value_enum, default_value = "detections")]
    mode: SendMode,
    /// Print every fix as a JSON line (as the server sent it).
    #[arg(long)]
    json: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// The camera calibration (camera.json or an OpenCV file); required on
    /// hardware, the scene's camera with `--sim`.
    #[arg(long)]
    camera: Option<PathBuf>,
    /// The building's map.json: the detector then reports only its IDs
    /// (detections mode).
    #[arg(long)]
    map: Option<PathBuf>,
    /// LED timing: `auto` measures it at start (and again if the sync is
    /// lost), or the number of settle frames to discard after each switch.
    #[arg(long, default_value = "auto")]
    settle: String,
    /// With a fixed `--settle`: frames from a command to the first frame
    /// fully in the new state.
    #[arg(long, default_value_t = 1)]
    delay: u32,

    /// Render this scene's walk and stream it through a simulated camera
    /// and LED instead of hardware (paper, two-floor, hostile, or a scene
    /// file).
    #[arg(long, value_name = "SCENE")]
    sim: Option<String>,
    /// With `--sim`: poses of the walk rendered (the walk goes back and
    /// forth over them).
    #[arg(long, default_value_t = 60)]
    sim_poses: usize,
    /// With `--sim`: the simulated LED's latency, milliseconds.
    #[arg(long, default_value_t = 4.0)]
    sim_led_latency_ms: f64,

    /// The camera device (V4L2; needs the `v4l` build feature).
    #[arg(long, default_value = "/dev/video0")]
    device: PathBuf,
    /// Camera frames per second.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// The serial port of the LED driver.
    #[arg(long, default_value = "/dev/ttyUSB0")]
    serial: String,
    /// How the serial port switches the LEDs: the DTR line, the RTS line,
    /// or command strings (`--led-on`, `--led-off`).
    #[arg(long, default_value = "dtr")]
    led_mode: LedMode,
    /// Command mode: bytes that switch the LEDs on (escapes `\r`, `\n`,
    /// `\xNN`).
    #[arg(long)]
    led_on: Option<LedCommand>,
    /// Command mode: bytes that switch the LEDs off.
    #[arg(long)]
    led_off: Option<LedCommand>,
    /// Serial baud rate (command mode).
    #[arg(long, default_value_t = 9600)]
    baud: u32,
    /// The line or command logic is inverted (line low = LEDs on).
    #[arg(long)]
    led_invert: bool,
}

/// Runs the wearable.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        runtime.spawn(async move {
            let _ = tokio::signal::ctrl_c().await;
            stop.store(true, Ordering::Relaxed);
        });
    }
    let duration = args.seconds.map(Duration::from_secs_f64);
    match &args.sim {
        Some(scene) => runtime.block_on(run_sim(args, scene, stop, duration, out)),
        None => runtime.block_on(run_hardware(args, stop, duration, out)),
    }
}

fn session_config(args: &Args, camera: &CameraModel) -> SessionConfig {
    SessionConfig {
        server: args.server.clone(),
        token: args.token.clone(),
        building: args.building.clone(),
        user: args.user.clone(),
        camera: Some(CameraFile::from_model(camera)),
    }
}

fn print_fix(out: &mut dyn Write, json: bool, fix: &FixOut, extra: &str) {
    let line = if json {
        serde_json::to_string(fix).unwrap_or_default()
    } else {
        format!("{}{extra}", human_fix(fix))
    };
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn print_event(event: &SessionEvent) {
    match event {
        SessionEvent::Connected {
            session,
            map_version,
        } => eprintln!(
            "connected: session {session}, map version {}",
            map_version.map_or_else(|| "none".into(), |v| v.to_string())
        ),
        SessionEvent::Map { version } => eprintln!("the building's map is now version {version}"),
        SessionEvent::Disconnected { reason, retry_in } => {
            eprintln!(
                "disconnected: {reason}; retrying in {:.1} s",
                retry_in.as_secs_f64()
            );
        }
        SessionEvent::Fix { .. } => {}
    }
}

fn print_summary(report: &CaptureReport, session: &SessionSummary) {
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

async fn run_sim(
    args: &Args,
    scene_name: &str,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    let mut scene = Scene::load(scene_name)?;
    if let Some(path) = &args.camera {
        scene.camera = read_camera(path)?;
    }
    let scene = Arc::new(scene);
    let poses = args.sim_poses.clamp(1, 5000);
    let bar = progress_bar(
        poses as u64,
        "rendering the walk {bar:40} {pos}/{len} poses",
    );
    let render_scene = Arc::clone(&scene);
    let bar_inner = bar.clone();
    let layers = tokio::task::spawn_blocking(move || {
        render_walk(&render_scene, poses, 1, |_| bar_inner.inc(1))
    })
    .await??;
    bar.finish_and_clear();
    let wearable = SimWearable {
        scene: Arc::clone(&scene),
        poses: Arc::new(layers),
        timing: RigTiming {
            fps: args.fps,
            led_latency: Duration::from_secs_f64(args.sim_led_latency_ms.max(0.0) / 1e3),
            ..RigTiming::default()
        },
        pacing: Pacing::RealTime,
        seed: 1,
        mode: args.mode,
    };
    let session = session_config(args, &scene.camera);
    let json = args.json;
    let result = wearable
        .run(
            &session,
            stop,
            duration,
            |f| {
                let extra = f.position_error_m.map_or_else(String::new, |e| {
                    format!("  (true error {:.2} mm)", e * 1000.0)
                });
                print_fix(out, json, &f.fix, &extra);
            },
            print_event,
        )
        .await?;
    let t = result.calibration.timing;
    eprintln!(
        "LED timing: delay {} frame(s), {} settle frame(s){}",
        t.delay_frames,
        t.settle_frames,
        result
            .calibration
            .latency_us
            .map_or_else(String::new, |(lo, hi)| format!(
                ", latency {:.1}–{:.1} ms",
                lo / 1e3,
                hi / 1e3
            ))
    );
    print_summary(&result.capture, &result.session);
    let acc = Accuracy::of(&result.fixes);
    eprintln!(
        "against the truth: position error mean {:.2} mm, max {:.2} mm; orientation mean {:.3}°, max {:.3}°; latency p50 {:.1} ms, p99 {:.1} ms",
        acc.position_mean_m * 1e3,
        acc.position_max_m * 1e3,
        acc.rotation_mean_deg,
        acc.rotation_max_deg,
        acc.latency_p50.as_secs_f64() * 1e3,
        acc.latency_p99.as_secs_f64() * 1e3
    );
    Ok(())
}

async fn run_hardware(
    args: &Args,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    let camera_path = args
        .camera
        .as_ref()
        .context("--camera is needed on hardware (the camera's calibration file)")?;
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

fn open_led(args: &Args) -> Result<SerialLed> {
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
fn open_camera(args: &Args, model: &CameraModel) -> Result<retroloc_client::hw::V4lCamera> {
    use retroloc_client::hw::{V4lCamera, V4lOptions};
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
    anyhow::ensure!(
        (w, h) == (model.width, model.height),
        "the camera delivers {w}x{h} frames but the calibration is for {}x{}",
        model.width,
        model.height
    );
    Ok(camera)
}

#[cfg(not(feature = "v4l"))]
fn open_camera(args: &Args, _model: &CameraModel) -> Result<NoCamera> {
    anyhow::bail!(
        "{}: this build has no camera support; build with `--features v4l` (needs libclang: apt-get install libclang-dev), or use --sim SCENE",
        args.device.display()
    )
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
    fn next_frame(
        &mut self,
        _frame: &mut retroloc_client::hw::Frame,
    ) -> Result<(), retroloc_client::hw::HwError> {
        Err(retroloc_client::hw::HwError::EndOfStream {
            device: "none".into(),
        })
    }
}

#[allow(clippy::too_many_arguments)]
async fn stream_devices<C: Camera + 'static, L: Led + 'static>(
    args: &Args,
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
        let settle: u32 = args.settle.parse().with_context(|| {
            format!(
                "--settle {:?}: give `auto` or a number of frames",
                args.settle
            )
        })?;
        (
            LedTiming {
                delay_frames: args.delay.max(1),
                settle_frames: settle,
            },
            None,
        )
    };
    let capture_loop = CaptureLoop::new(camera, led, timing, calibration.as_ref());
    let builder = ObservationBuilder::new(args.mode, camera_model, map);
    let recalibrate: retroloc_client::stream::wearable::Recalibrate<C, L> =
        Box::new(move |camera: &mut C, led: &mut L| calibrate(camera, led, &options, None, None));
    let session = session_config(args, camera_model);
    let json = args.json;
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

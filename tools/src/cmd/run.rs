//! `retroloc run`: the wearable. On hardware it is `retroloc-wearable`
//! ([`retroloc_client::app`]); with `--sim SCENE` it renders the scene's walk
//! and streams it through a simulated camera and LED that behave like the
//! hardware, scoring every fix against the truth.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Result;
use retroloc_client::app::{self, WearableArgs, print_event, print_fix, print_summary};
use retroloc_proto::files::read_camera;
use retroloc_sim::Scene;
use retroloc_tools::sim_rig::{Pacing, RigTiming, render_walk};
use retroloc_tools::sim_wearable::{Accuracy, SimWearable};

use super::progress::progress_bar;

/// Arguments of `retroloc run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    wearable: WearableArgs,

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
    /// Stream this folder's frame pairs (<stem>_on.png / <stem>_off.png,
    /// in stem order) instead of a camera's, at `--fps`/2 pairs a second,
    /// each after the one before it has gone (none lost): a walk captured
    /// before, replayed into a server (with `--record`, for `retroloc
    /// survey`). The camera is `--camera`, else the folder's camera.json.
    #[arg(long, value_name = "DIR", conflicts_with = "sim")]
    pairs: Option<std::path::PathBuf>,
}

/// Runs the wearable: on hardware, on the simulator with `--sim`, or
/// replaying a folder with `--pairs`.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    if let Some(dir) = &args.pairs {
        let (runtime, stop, duration) = runtime_of(&args.wearable)?;
        return runtime.block_on(super::replay::run_pairs(
            &args.wearable,
            dir,
            stop,
            duration,
            out,
        ));
    }
    let Some(scene) = &args.sim else {
        return Ok(app::run(&args.wearable, out)?);
    };
    let (runtime, stop, duration) = runtime_of(&args.wearable)?;
    runtime.block_on(run_sim(args, scene, stop, duration, out))
}

/// The runtime a simulated or replayed wearable runs on, the flag its
/// Ctrl-C sets, and how long it runs (`--seconds`).
fn runtime_of(
    wearable: &WearableArgs,
) -> Result<(tokio::runtime::Runtime, Arc<AtomicBool>, Option<Duration>)> {
    let (runtime, stop) = app::runtime_with_stop()?;
    Ok((runtime, stop, wearable.seconds.map(Duration::from_secs_f64)))
}

async fn run_sim(
    args: &Args,
    scene_name: &str,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    let mut scene = Scene::load(scene_name)?;
    if let Some(path) = &args.wearable.camera {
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
            fps: args.wearable.fps,
            led_latency: Duration::from_secs_f64(args.sim_led_latency_ms.max(0.0) / 1e3),
            ..RigTiming::default()
        },
        pacing: Pacing::RealTime,
        seed: 1,
        mode: args.wearable.mode,
    };
    let session = app::session_config(&args.wearable, &scene.camera);
    let json = args.wearable.json;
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

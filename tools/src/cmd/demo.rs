//! `retroloc demo`: the whole system on one machine. A localization server
//! in-process on a loopback port, the paper building pushed to it, a few
//! simulated wearables (camera, LED sync, pairing, streaming) walking
//! under its ceiling, live fixes, and an accuracy summary against the
//! simulator's ground truth beside the reference system's figures.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use futures_util::future::join_all;
use retroloc_client::stream::print::human_fix;
use retroloc_client::stream::{SendMode, SessionConfig};
use retroloc_proto::CameraFile;
use retroloc_sim::Scene;
use retroloc_sim::trajectory::Trajectory;
use retroloc_tools::demo::LocalServer;
use retroloc_tools::sim_rig::{Pacing, RigTiming, poses_for_pass, render_walk};
use retroloc_tools::sim_wearable::{Accuracy, ScoredFix, SimRunResult, SimWearable};

use super::progress::progress_bar;

/// Arguments of `retroloc demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Simulated wearables.
    #[arg(long, default_value_t = 3)]
    wearables: usize,
    /// Seconds the wearables stream.
    #[arg(long, default_value_t = 6.0)]
    seconds: f64,
    /// Camera frames per second (with the LEDs alternating every frame,
    /// about as many pairs per second).
    #[arg(long, default_value_t = 15.0)]
    fps: f64,
    /// What the wearables send.
    #[arg(long, value_enum, default_value = "detections")]
    mode: SendMode,
    /// Keep streaming (the walks go back and forth) and the server up until
    /// Ctrl-C.
    #[arg(long)]
    keep_running: bool,
    /// Print every fix as a JSON line (as the server sent it) instead of a
    /// status line per wearable and second.
    #[arg(long)]
    json: bool,
    /// Address for the server (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:0")]
    listen: SocketAddr,
}

/// The reference system's figures (the research prototype).
const REFERENCE: [(&str, &str); 3] = [
    ("pairs per second", "15"),
    ("position error mean / max", "6 cm / 20 cm"),
    ("orientation error mean / max", "3.3° / 10°"),
];

/// Runs the demo.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    anyhow::ensure!(
        (1..=16).contains(&args.wearables),
        "--wearables must be 1 to 16"
    );
    anyhow::ensure!(
        args.seconds > 0.0 && args.fps > 0.0 && args.fps <= 60.0,
        "--seconds must be positive and --fps in (0, 60]"
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(demo(args, out))
}

/// Wearer names.
const USERS: [&str; 8] = [
    "alice", "bob", "carol", "dave", "erin", "frank", "grace", "heidi",
];

fn user(i: usize) -> String {
    match USERS.get(i) {
        Some(u) => (*u).to_string(),
        None => format!("wearer{i}"),
    }
}

/// The paper scene with wearable `i`'s own walk: along the corridor at
/// its own offset and direction, end to end over `poses` poses.
fn walk_for(base: &Scene, i: usize, poses: usize) -> Scene {
    let mut scene = base.clone();
    if let Trajectory::Walk(walk) = &mut scene.trajectory {
        let lanes = [0.60, 0.35, 0.85, 0.50, 0.70];
        let x = lanes[i % lanes.len()];
        let (y0, y1) = (walk.from_m[1], walk.to_m[1]);
        let (from, to) = if i % 2 == 0 { (y0, y1) } else { (y1, y0) };
        walk.from_m = [x, from, walk.from_m[2]];
        walk.to_m = [x, to, walk.to_m[2]];
        walk.heading_deg += if i % 2 == 0 { 0.0 } else { 180.0 } + 15.0 * i as f64;
        walk.frames = poses.max(2);
    }
    scene
}

async fn demo(args: &Args, out: &mut dyn Write) -> Result<()> {
    let base = Scene::builtin("paper").context("the paper scene is built in")?;
    let server = LocalServer::start(args.listen, &base).await?;
    let url = server.http_url();
    writeln!(
        out,
        "retroloc demo: server on {url} (building {:?}, store in a temporary directory)",
        server.building
    )?;

    // Render each wearable's walk once; the live camera then exposes it
    // frame by frame with the LED state of the moment.
    let poses_per_walk = poses_for_pass(args.seconds * args.fps).clamp(2, 2000);
    let bar = progress_bar(
        (args.wearables * poses_per_walk) as u64,
        "rendering the walks {bar:40} {pos}/{len} poses",
    );
    let mut wearables = Vec::new();
    let timing = RigTiming {
        fps: args.fps,
        ..RigTiming::default()
    };
    for i in 0..args.wearables {
        let scene = Arc::new(walk_for(&base, i, poses_per_walk));
        let render_scene = Arc::clone(&scene);
        let bar_inner = bar.clone();
        let poses = tokio::task::spawn_blocking(move || {
            render_walk(&render_scene, poses_per_walk, 1 + i as u64, |_| {
                bar_inner.inc(1)
            })
        })
        .await??;
        wearables.push(SimWearable {
            scene,
            poses: Arc::new(poses),
            timing: timing.clone(),
            pacing: Pacing::RealTime,
            seed: 100 + i as u64,
            mode: args.mode,
        });
    }
    bar.finish_and_clear();

    let stop = Arc::new(AtomicBool::new(false));
    if args.keep_running {
        let stop = Arc::clone(&stop);
        tokio::spawn(async move {
            let _ = tokio::signal::ctrl_c().await;
            stop.store(true, Ordering::Relaxed);
        });
    }
    let duration = (!args.keep_running).then(|| Duration::from_secs_f64(args.seconds));
    writeln!(
        out,
        "{} wearables walking at {} frames/s, sending {}{}",
        args.wearables,
        args.fps,
        match args.mode {
            SendMode::Detections => "detections",
            SendMode::PngPairs => "PNG frame pairs",
            SendMode::Pairs => "thin frame pairs",
            SendMode::CompactPairs => "compact thin frame pairs",
        },
        if args.keep_running {
            " (Ctrl-C to stop)"
        } else {
            ""
        }
    )?;
    print_urls(out, &server)?;
    out.flush()?;

    // Live output: the newest fix of each wearable once a second, or every
    // fix as JSON.
    let latest: Arc<Mutex<Vec<Option<ScoredFix>>>> =
        Arc::new(Mutex::new(vec![None; args.wearables]));
    let json_lines: Arc<Mutex<Vec<String>>> = Arc::default();
    let camera = CameraFile::from_model(&base.camera);
    let runs = wearables.iter().enumerate().map(|(i, w)| {
        let session = SessionConfig {
            servers: vec![url.clone()],
            token: server.submit_token.clone(),
            building: server.building.clone(),
            user: user(i),
            camera: Some(camera.clone()),
            record: false,
        };
        let latest = Arc::clone(&latest);
        let json_lines = Arc::clone(&json_lines);
        let json = args.json;
        let stop = Arc::clone(&stop);
        async move {
            w.run(
                &session,
                stop,
                duration,
                |f| {
                    if json {
                        if let Ok(line) = serde_json::to_string(&f.fix) {
                            json_lines
                                .lock()
                                .unwrap_or_else(PoisonError::into_inner)
                                .push(line);
                        }
                    }
                    latest.lock().unwrap_or_else(PoisonError::into_inner)[i] = Some(f.clone());
                },
                |_| {},
            )
            .await
        }
    });
    let started = Instant::now();
    let all = join_all(runs);
    tokio::pin!(all);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.tick().await;
    let results = loop {
        tokio::select! {
            results = &mut all => break results,
            _ = tick.tick() => {
                if args.json {
                    let lines = std::mem::take(&mut *json_lines.lock().unwrap_or_else(PoisonError::into_inner));
                    for line in lines {
                        writeln!(out, "{line}")?;
                    }
                } else {
                    writeln!(out, "-- {:.0} s", started.elapsed().as_secs_f64())?;
                    for f in latest.lock().unwrap_or_else(PoisonError::into_inner).iter().flatten() {
                        let err = f
                            .position_error_m
                            .map_or_else(String::new, |e| format!("  (true error {:.2} mm)", e * 1000.0));
                        writeln!(out, "  {}{err}", human_fix(&f.fix))?;
                    }
                }
                out.flush()?;
            }
        }
    };
    for line in std::mem::take(&mut *json_lines.lock().unwrap_or_else(PoisonError::into_inner)) {
        writeln!(out, "{line}")?;
    }
    let mut finished = Vec::new();
    for (i, r) in results.into_iter().enumerate() {
        finished.push(r.with_context(|| format!("wearable {}", user(i)))?);
    }
    summary(out, &finished)?;
    print_urls(out, &server)?;
    server.stop().await?;
    Ok(())
}

fn print_urls(out: &mut dyn Write, server: &LocalServer) -> Result<()> {
    let url = server.http_url();
    let b = &server.building;
    let t = &server.read_token;
    writeln!(out, "open while it runs:")?;
    // The token travels in the fragment, which the browser never sends;
    // the page keeps it in the tab and takes it out of the address.
    writeln!(out, "  live map        {url}/?building={b}#token={t}")?;
    writeln!(
        out,
        "  current fixes   {url}/v1/buildings/{b}/fixes?token={t}"
    )?;
    writeln!(
        out,
        "  live feed (SSE) {url}/v1/buildings/{b}/events?token={t}"
    )?;
    writeln!(out, "  metrics         {url}/metrics")?;
    writeln!(out, "  API             {url}/openapi.json")?;
    Ok(())
}

fn summary(out: &mut dyn Write, runs: &[SimRunResult]) -> Result<()> {
    let fixes: Vec<&ScoredFix> = runs.iter().flat_map(|r| &r.fixes).collect();
    let acc = Accuracy::of(fixes.iter().copied());
    let pairs: u64 = runs.iter().map(|r| r.capture.stats.pairs).sum();
    let frames: u64 = runs.iter().map(|r| r.capture.stats.frames).sum();
    let lost: u64 = runs.iter().map(|r| r.capture.stats.lost).sum();
    let rate: f64 =
        runs.iter().map(|r| r.capture.pair_rate()).sum::<f64>() / runs.len().max(1) as f64;
    writeln!(out)?;
    writeln!(
        out,
        "summary: {} wearables, {frames} frames ({lost} lost), {pairs} pairs, {} fixes ({} with a position)",
        runs.len(),
        acc.fixes,
        acc.located
    )?;
    for (i, r) in runs.iter().enumerate() {
        let t = r.calibration.timing;
        let latency = r
            .calibration
            .latency_us
            .map_or_else(String::new, |(lo, hi)| {
                format!(", LED latency {:.1}–{:.1} ms", lo / 1e3, hi / 1e3)
            });
        writeln!(
            out,
            "  {:<8} calibrated: delay {} frame(s), {} settle frame(s){latency}; {:.1} pairs/s captured, {:.1}/s answered",
            user(i),
            t.delay_frames,
            t.settle_frames,
            r.capture.pair_rate(),
            r.fixes.len() as f64 / r.capture.elapsed.as_secs_f64().max(1e-9)
        )?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "{:<30} {:>22} {:>22}",
        "", "retroloc (this run)", "reference system"
    )?;
    let ours = [
        format!("{rate:.1}"),
        format!(
            "{:.2} mm / {:.2} mm",
            acc.position_mean_m * 1000.0,
            acc.position_max_m * 1000.0
        ),
        format!(
            "{:.3}° / {:.3}°",
            acc.rotation_mean_deg, acc.rotation_max_deg
        ),
    ];
    for ((label, reference), ours) in REFERENCE.iter().zip(ours) {
        writeln!(out, "{label:<30} {ours:>22} {reference:>22}")?;
    }
    writeln!(
        out,
        "{:<30} {:>22} {:>22}",
        "right floor",
        format!("{:.1} %", acc.right_floor * 100.0),
        "-"
    )?;
    writeln!(
        out,
        "{:<30} {:>22} {:>22}",
        "answer latency p50 / p99",
        format!(
            "{:.1} ms / {:.1} ms",
            acc.latency_p50.as_secs_f64() * 1e3,
            acc.latency_p99.as_secs_f64() * 1e3
        ),
        "-"
    )?;
    writeln!(
        out,
        "(errors against the simulator's ground truth: the true map and camera; docs/ACCURACY.md has the figures with map and calibration error)"
    )?;
    Ok(())
}

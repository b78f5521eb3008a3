//! `retroloc run --pairs DIR`: the wearable streaming a folder of recorded
//! frame pairs instead of a camera's, in stem order, at the camera's pair
//! rate, none lost: each pair waits until the one before it has gone (a
//! survey walk captured offline, replayed into a server that records it).

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use retroloc_client::app::{WearableArgs, print_event, print_fix, session_config};
use retroloc_client::capture::PairRef;
use retroloc_client::hw::Frame;
use retroloc_client::stream::{ObservationBuilder, Outbox, SessionEvent, session};
use retroloc_proto::files::{read_camera, read_map};
use retroloc_tools::pairs::{list_pairs, load_pair};
use tokio::sync::mpsc;

/// Streams the pairs of `dir` to the server as the wearable of `args`.
pub async fn run_pairs(
    args: &WearableArgs,
    dir: &Path,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    out: &mut dyn Write,
) -> Result<()> {
    let camera_path = args
        .camera
        .clone()
        .unwrap_or_else(|| dir.join("camera.json"));
    let camera = read_camera(&camera_path)?;
    let map = args.map.as_deref().map(read_map).transpose()?;
    let pairs = list_pairs(dir).map_err(|e| anyhow!("{e}"))?;
    if pairs.is_empty() {
        bail!(
            "{}: no frame pairs (<stem>_on.png / <stem>_off.png)",
            dir.display()
        );
    }
    let total = pairs.len();
    let interval = Duration::from_secs_f64(2.0 / args.fps.max(0.1));
    let session = session_config(args, &camera);
    let outbox = Arc::new(Outbox::default());
    let (events_tx, mut events_rx) = mpsc::unbounded_channel();
    let producer = {
        let (outbox, stop) = (Arc::clone(&outbox), Arc::clone(&stop));
        let (mode, camera) = (args.mode, camera.clone());
        tokio::task::spawn_blocking(move || -> Result<usize> {
            let mut builder = ObservationBuilder::new(mode, &camera, map.as_ref());
            let started = Instant::now();
            let mut sent = 0;
            for (i, p) in pairs.iter().enumerate() {
                let pair = load_pair(p, Some((camera.width, camera.height)))
                    .map_err(|e| anyhow!("{e}"))?;
                let capture_ms = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_millis() as u64);
                let frame = |data: Vec<u8>, sequence: u64| Frame {
                    width: pair.width,
                    height: pair.height,
                    data,
                    sequence,
                    timestamp_us: started.elapsed().as_micros() as u64,
                    capture_ms,
                };
                let on = frame(pair.on, 2 * i as u64);
                let off = frame(pair.off, 2 * i as u64 + 1);
                let outgoing = builder
                    .build(&PairRef { on: &on, off: &off })
                    .map_err(|e| anyhow!("{}: {e}", p.on.display()))?;
                // At the pair rate, and never over a pair not sent yet.
                let due = started + interval * i as u32;
                while (Instant::now() < due || !outbox.is_empty()) && !stop.load(Ordering::Relaxed)
                {
                    std::thread::sleep(Duration::from_millis(1));
                }
                if stop.load(Ordering::Relaxed) || duration.is_some_and(|d| started.elapsed() >= d)
                {
                    break;
                }
                outbox.put(outgoing);
                sent += 1;
            }
            outbox.close();
            Ok(sent)
        })
    };
    let streaming = {
        let outbox = Arc::clone(&outbox);
        tokio::spawn(async move { session::run(&session, &outbox, &events_tx).await })
    };
    let mut fixes = 0u64;
    while let Some(event) = events_rx.recv().await {
        match &event {
            SessionEvent::Fix { fix, .. } => {
                fixes += 1;
                print_fix(out, args.json, fix, "");
            }
            other => print_event(other),
        }
    }
    let summary = streaming
        .await
        .map_err(|e| anyhow!("the session task failed: {e}"))??;
    let sent = producer
        .await
        .map_err(|e| anyhow!("the replay thread failed: {e}"))??;
    eprintln!(
        "replayed {sent} of {} pairs of {}: {} sent, {fixes} fixes, {} connection(s)",
        total,
        dir.display(),
        summary.sent,
        summary.connections
    );
    Ok(())
}

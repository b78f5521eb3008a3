//! Load generator: K WebSocket wearables sending detections at R Hz to a
//! server (an in-process one by default), reporting fixes per second,
//! latency percentiles, errors and drops.
//!
//!     cargo run --release -p retroloc-server --example loadgen -- 1000 15 10
//!     cargo run --release -p retroloc-server --example loadgen -- 1000 15 10 ws://host:8700 TOKEN
//!
//! Arguments: wearables, rate (Hz), seconds, then optionally the URL of a
//! running server and a `submit` token of building `paper-lab` (whose map
//! must be the sim's paper map). The detections are those of one rendered
//! paper pair, detected once. With `LOADGEN_SOLVE_COST=1` it only times
//! one answer on one core (detections mode and frame-pair mode).

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use futures_util::{SinkExt, StreamExt};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_proto::{CameraFile, DetectionRecord, MapFile};
use retroloc_server::store::{MapStore, Role, SqliteStore, TokenRecord, now_ms};
use retroloc_server::{AppState, Config};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

const BUILDING: &str = "paper-lab";

#[derive(Default)]
struct Tally {
    latencies_us: Vec<u64>,
    sent: u64,
    fixes: u64,
    errors: u64,
    dropped: u64,
}

/// Time of one answer on one core: detections mode, and frame-pair mode
/// (detector included).
fn solve_cost(scene: &retroloc_sim::Scene, dets: &[DetectionRecord]) -> Result<()> {
    use retroloc_server::engine::{Engine, LiveMap, Observation, ObservationData};
    use retroloc_server::frames::{Encoding, PairMessage};
    let live = LiveMap {
        building: BUILDING.into(),
        version: 1,
        map: Arc::new(scene.map.clone()),
    };
    let mut engine = Engine::new(true);
    let n = 2000;
    let t0 = Instant::now();
    for i in 0..n {
        let obs = Observation {
            seq: None,
            capture_ms: 1_000_000 + 67 * i,
            data: ObservationData::Detections(dets.to_vec()),
        };
        engine.process(&live, &scene.camera, obs)?;
    }
    let per = t0.elapsed().as_secs_f64() / n as f64;
    println!(
        "detections mode: {:.1} us per solve on one core ({:.0} solves/s/core)",
        per * 1e6,
        1.0 / per
    );
    let p = scene.render_pair(0, 1)?;
    let n = 30;
    let t0 = Instant::now();
    for i in 0..n {
        let obs = Observation {
            seq: None,
            capture_ms: 1_000_000 + 67 * i,
            data: ObservationData::Pair(PairMessage {
                capture_ms: 0,
                seq: 0,
                width: p.width,
                height: p.height,
                encoding: Encoding::Raw,
                on: p.on.clone(),
                off: p.off.clone(),
            }),
        };
        engine.process(&live, &scene.camera, obs)?;
    }
    let per = t0.elapsed().as_secs_f64() / n as f64;
    println!(
        "frame-pair mode (raw VGA): {:.2} ms per pair on one core ({:.0} pairs/s/core)",
        per * 1e3,
        1.0 / per
    );
    Ok(())
}

fn detections(scene: &retroloc_sim::Scene) -> Result<Vec<DetectionRecord>> {
    let p = scene.render_pair(0, 1)?;
    let mut d = Detector::new(DetectorConfig::default());
    d.set_camera(Some(&scene.camera));
    d.set_map(&scene.map);
    let (w, h) = (p.width as usize, p.height as usize);
    let out = d.detect(
        &GrayFrame::packed(&p.on, w, h)?,
        &GrayFrame::packed(&p.off, w, h)?,
    )?;
    Ok(out
        .detections
        .iter()
        .map(|d| DetectionRecord {
            id: d.id,
            grid: d.grid,
            corners_px: d.corners_px.map(|p| [p.x, p.y]),
            score: d.score,
            corner_sigma_px: Some(d.corner_sigma_px),
        })
        .collect())
}

/// Starts a server in this process; returns its URL and a submit token.
async fn local_server(scene: &retroloc_sim::Scene) -> Result<(String, String)> {
    let store = Arc::new(SqliteStore::in_memory()?);
    store
        .create_building(BUILDING.into(), "Paper".into())
        .await?;
    store
        .push_map(
            BUILDING.into(),
            serde_json::to_string(&MapFile::from_map(&scene.map))?,
        )
        .await?;
    let secret = "loadgen-submit".to_string();
    store
        .create_token(TokenRecord {
            id: "tok_loadgen".into(),
            hash: retroloc_server::auth::hash_token(&secret),
            building: BUILDING.into(),
            role: Role::Submit,
            label: "loadgen".into(),
            created_ms: now_ms(),
        })
        .await?;
    let mut config = Config::local(std::env::temp_dir());
    config.max_messages_per_s = 1000.0;
    let state = AppState::new(config, store);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    tokio::spawn(retroloc_server::serve(
        listener,
        state,
        std::future::pending(),
    ));
    Ok((format!("ws://{addr}"), secret))
}

/// What every wearable shares.
struct Plan {
    url: String,
    token: String,
    camera: Value,
    detections: Value,
    period: Duration,
    until: Instant,
}

async fn wearable(plan: Arc<Plan>, user: usize, offset: Duration) -> Result<Tally> {
    let config = tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
        .read_buffer_size(16 << 10);
    let url = format!("{}/v1/session?token={}", plan.url, plan.token);
    let (mut ws, _) =
        tokio_tungstenite::connect_async_with_config(url, Some(config), false).await?;
    ws.send(Message::Text(
        json!({"type": "hello", "building": BUILDING, "user": format!("w{user}"), "camera": plan.camera})
            .to_string()
            .into(),
    ))
    .await?;
    let Some(Ok(Message::Text(_welcome))) = ws.next().await else {
        bail!("no welcome");
    };
    let mut tally = Tally::default();
    let mut sent_at = std::collections::HashMap::new();
    tokio::time::sleep(offset).await;
    let mut tick = tokio::time::interval(plan.period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut seq = 0u64;
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if Instant::now() >= plan.until {
                    break;
                }
                seq += 1;
                let msg = json!({"type": "detections", "seq": seq, "capture_ms": now_ms(), "detections": plan.detections});
                sent_at.insert(seq, Instant::now());
                tally.sent += 1;
                ws.send(Message::Text(msg.to_string().into())).await?;
            }
            m = ws.next() => match m {
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(&t)?;
                    if v["type"] == "fix" {
                        if let Some(t0) = v["seq"].as_u64().and_then(|s| sent_at.remove(&s)) {
                            tally.latencies_us.push(t0.elapsed().as_micros() as u64);
                        }
                        tally.fixes += 1;
                        if v["position_m"].is_null() {
                            tally.errors += 1;
                        }
                        tally.dropped = v["observations_dropped"].as_u64().unwrap_or(0);
                    } else if v["type"] == "error" {
                        tally.errors += 1;
                    }
                }
                Some(Ok(_)) => {}
                _ => {
                    tally.errors += 1;
                    break;
                }
            }
        }
    }
    // Collect the answers still in flight.
    let drain = Instant::now() + Duration::from_secs(2);
    while !sent_at.is_empty() && Instant::now() < drain {
        match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let v: Value = serde_json::from_str(&t)?;
                if let Some(t0) = v["seq"].as_u64().and_then(|s| sent_at.remove(&s)) {
                    tally.latencies_us.push(t0.elapsed().as_micros() as u64);
                    tally.fixes += 1;
                }
                tally.dropped = v["observations_dropped"].as_u64().unwrap_or(tally.dropped);
            }
            Ok(Some(Ok(_))) => {}
            _ => break,
        }
    }
    let _ = ws.close(None).await;
    Ok(tally)
}

#[tokio::main]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, default: f64| -> Result<f64> {
        args.get(i).map_or(Ok(default), |s| {
            s.parse()
                .with_context(|| format!("argument {}: {s}", i + 1))
        })
    };
    let (k, rate, seconds) = (num(0, 100.0)? as usize, num(1, 15.0)?, num(2, 10.0)?);
    let scene = retroloc_sim::Scene::builtin("paper").context("paper scene")?;
    let dets = Arc::new(detections(&scene)?);
    let camera = serde_json::to_value(CameraFile::from_model(&scene.camera))?;
    if std::env::var_os("LOADGEN_SOLVE_COST").is_some() {
        return solve_cost(&scene, &dets);
    }
    let (url, token) = match (args.get(3), args.get(4)) {
        (Some(u), Some(t)) => (u.clone(), t.clone()),
        _ => local_server(&scene).await?,
    };
    println!(
        "{k} wearables at {rate} Hz for {seconds} s, {} detections each, against {url}",
        dets.len()
    );
    let period = Duration::from_secs_f64(1.0 / rate);
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(seconds) + Duration::from_secs(1);
    let plan = Arc::new(Plan {
        url,
        token,
        camera,
        detections: serde_json::to_value(&*dets)?,
        period,
        until,
    });
    let tasks: Vec<_> = (0..k)
        .map(|i| {
            let offset = period.mul_f64(i as f64 / k as f64) + Duration::from_secs(1);
            tokio::spawn(wearable(Arc::clone(&plan), i, offset))
        })
        .collect();
    let mut all = Tally::default();
    let mut failed = 0;
    for t in tasks {
        match t.await? {
            Ok(t) => {
                all.latencies_us.extend(t.latencies_us);
                all.sent += t.sent;
                all.fixes += t.fixes;
                all.errors += t.errors;
                all.dropped += t.dropped;
            }
            Err(e) => {
                failed += 1;
                eprintln!("wearable failed: {e:#}");
            }
        }
    }
    all.latencies_us.sort_unstable();
    let pct = |p: f64| {
        all.latencies_us
            .get(
                ((all.latencies_us.len() as f64 * p) as usize)
                    .min(all.latencies_us.len().saturating_sub(1)),
            )
            .map_or(0.0, |&us| us as f64 / 1000.0)
    };
    println!(
        "sent {} answered {} ({:.0} fixes/s) errors {} dropped {} failed connections {failed}",
        all.sent,
        all.fixes,
        all.fixes as f64 / seconds,
        all.errors,
        all.dropped
    );
    println!(
        "latency ms: p50 {:.2} p99 {:.2} max {:.2}",
        pct(0.5),
        pct(0.99),
        all.latencies_us
            .last()
            .map_or(0.0, |&us| us as f64 / 1000.0)
    );
    Ok(())
}

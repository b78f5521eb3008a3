//! Two `retroloc-server` processes on one private PostgreSQL and NATS: a
//! wearable streams to A at 15 Hz while a service follows B's feed; a map
//! pushed on B reaches the wearable's session on A; A is killed with
//! SIGKILL in the middle of a stream of map pushes; the wearable goes on
//! against B, and every map version A acknowledged is in the store, whole.
//!
//! `RETROLOC_FAILOVER_TRIES=N` repeats the kill N times (default 2) and
//! prints the gap: observations sent between the kill and the first fix
//! from B, median and max.

use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use retroloc_client::stream::{
    Outbox, Outgoing, OutgoingMessage, SessionConfig, SessionEvent, session,
};
use retroloc_proto::wire::{ClientMessage, Detections, Role};
use serde_json::Value;
use tokio::sync::mpsc;

use crate::durability::start_with;
use crate::services::{Nats, Postgres};
use crate::support::*;

/// The observation period of a 15 Hz wearable.
const PERIOD: Duration = Duration::from_millis(67);

/// The pace of the map pushes through the replica that is killed.
const PUSH_EVERY: Duration = Duration::from_millis(20);

struct Replica {
    child: Child,
    addr: std::net::SocketAddr,
    _dir: tempfile::TempDir,
}

fn replica(pg: &Postgres, nats: &Nats) -> Replica {
    let dir = tempfile::tempdir().unwrap();
    let (pg_url, nats_url) = (pg.url(), nats.url());
    let (child, addr) = start_with(
        dir.path(),
        &[
            ("RETROLOC_DATABASE_URL", &pg_url),
            ("RETROLOC_NATS_URL", &nats_url),
        ],
    );
    Replica {
        child,
        addr,
        _dir: dir,
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn wait_ready(addr: std::net::SocketAddr) {
    let start = Instant::now();
    while http(addr, "GET", "/readyz", None, "").await.0 != 200 {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "{addr} never ready"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn admin_json(addr: std::net::SocketAddr, method: &str, path: &str, body: &str) -> Value {
    let (status, text) = http(addr, method, path, Some(ADMIN), body).await;
    assert!(
        (200..300).contains(&status),
        "{method} {path}: {status} {text}"
    );
    serde_json::from_str(&text).unwrap_or(Value::Null)
}

/// The paper map, made distinct by `n` trailing spaces so that each
/// version's body can be recognised.
fn map_body(n: usize) -> String {
    format!("{}{}", map_json(), " ".repeat(n))
}

/// The detections of the first pairs of the paper walk, rendered and
/// detected once (before any replica is killed, so that the producer
/// never holds a thread).
fn walk() -> &'static [Vec<retroloc_proto::DetectionRecord>] {
    static WALK: std::sync::OnceLock<Vec<Vec<retroloc_proto::DetectionRecord>>> =
        std::sync::OnceLock::new();
    WALK.get_or_init(|| (0..8).map(|i| detect(&pair(i))).collect())
}

/// A 15 Hz producer of observations; `sent` holds the last seq it put.
fn produce(outbox: Arc<Outbox>, sent: Arc<AtomicU64>, stop: Arc<AtomicBool>) {
    let walk = walk();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(PERIOD);
        let mut seq = 0u64;
        while !stop.load(Ordering::SeqCst) {
            tick.tick().await;
            let text = ClientMessage::Detections(Detections {
                seq: Some(seq),
                capture_ms: Some(seq * 67),
                detections: walk[(seq % 8) as usize].clone(),
            })
            .to_text();
            outbox.put(Outgoing {
                seq,
                capture_ms: seq * 67,
                frame_sequence: seq,
                on_sequence: seq,
                message: OutgoingMessage::Text(text),
            });
            sent.store(seq, Ordering::SeqCst);
            seq += 1;
        }
        outbox.close();
    });
}

/// The wearable's events with the moment each arrived.
fn timestamped(
    mut events: mpsc::UnboundedReceiver<SessionEvent>,
) -> mpsc::UnboundedReceiver<(Instant, SessionEvent)> {
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        while let Some(e) = events.recv().await {
            if tx.send((Instant::now(), e)).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits for the wearable's next event matching `want`.
async fn wait_event(
    rx: &mut mpsc::UnboundedReceiver<(Instant, SessionEvent)>,
    what: &str,
    mut want: impl FnMut(&(Instant, SessionEvent)) -> bool,
) -> (Instant, SessionEvent) {
    loop {
        let event = tokio::time::timeout(Duration::from_secs(20), rx.recv())
            .await
            .unwrap_or_else(|_| panic!("no {what} within 20 s"))
            .unwrap_or_else(|| panic!("session ended before {what}"));
        if want(&event) {
            return event;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_wearable_fails_over_and_acknowledged_maps_survive_kill_9() {
    let test = "failover::kill_9";
    let Some(pg) = Postgres::start(test) else {
        return;
    };
    let Some(nats) = Nats::start(test) else {
        return;
    };
    let tries: usize = std::env::var("RETROLOC_FAILOVER_TRIES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let b = replica(&pg, &nats);
    wait_ready(b.addr).await;
    admin_json(b.addr, "POST", "/v1/buildings", &create_building(BUILDING)).await;
    admin_json(
        b.addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        &map_body(0),
    )
    .await;
    let submit = admin_json(
        b.addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        &create_token(Role::Submit),
    )
    .await["token"]
        .as_str()
        .unwrap()
        .to_string();
    let read = admin_json(
        b.addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        &create_token(Role::Read),
    )
    .await["token"]
        .as_str()
        .unwrap()
        .to_string();
    let mut feed_b = ws(
        b.addr,
        &format!("/v1/buildings/{BUILDING}/feed?token={read}"),
        "unused",
    )
    .await;

    let mut acknowledged: Vec<(u64, String)> = Vec::new();
    let mut gaps = Vec::new();
    let mut gap_times = Vec::new();
    for attempt in 0..tries {
        let mut a = replica(&pg, &nats);
        wait_ready(a.addr).await;
        // The wearable tries A first, then B.
        let config = SessionConfig {
            servers: vec![format!("http://{}", a.addr), format!("http://{}", b.addr)],
            token: submit.clone(),
            building: BUILDING.into(),
            user: format!("wearer{attempt}"),
            camera: Some(camera()),
            record: false,
        };
        let outbox = Arc::new(Outbox::default());
        let (sent, stop) = (
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicBool::new(false)),
        );
        let (tx, events) = mpsc::unbounded_channel();
        let mut rx = timestamped(events);
        let wearable = {
            let outbox = Arc::clone(&outbox);
            tokio::spawn(async move { session::run(&config, &outbox, &tx).await })
        };
        produce(Arc::clone(&outbox), Arc::clone(&sent), Arc::clone(&stop));
        wait_event(
            &mut rx,
            "a fix from A",
            |(_, e)| matches!(e, SessionEvent::Fix { fix, .. } if fix.position_m.is_some()),
        )
        .await;
        // The service on B sees the wearable's fixes made on A.
        let user = format!("wearer{attempt}");
        loop {
            let seen = next_of(&mut feed_b, "fix").await;
            if seen["user"] == user.as_str() {
                break;
            }
        }
        // A map pushed on B reaches the session on A.
        let v = admin_json(
            b.addr,
            "PUT",
            &format!("/v1/buildings/{BUILDING}/map"),
            &map_body(acknowledged.len() + 1),
        )
        .await["version"]
            .as_u64()
            .unwrap();
        acknowledged.push((v, map_body(acknowledged.len() + 1)));
        wait_event(
            &mut rx,
            "the map pushed on B",
            |(_, e)| matches!(e, SessionEvent::Map { version } if *version == v),
        )
        .await;

        // Map pushes through A, and A killed among them.
        let pusher = {
            let addr = a.addr;
            let first = acknowledged.len() + 1;
            tokio::spawn(async move {
                let mut acks = Vec::new();
                for n in first.. {
                    let body = map_body(n);
                    let path = format!("/v1/buildings/{BUILDING}/map");
                    let Ok(Ok((status, text))) = tokio::time::timeout(
                        Duration::from_secs(2),
                        tokio::spawn(async move {
                            let (s, t) = http_or_error(addr, "PUT", &path, &body).await?;
                            Ok::<_, std::io::Error>((s, t))
                        }),
                    )
                    .await
                    .map(|j| j.unwrap()) else {
                        break;
                    };
                    if status != 201 {
                        break;
                    }
                    let v: Value = serde_json::from_str(&text).unwrap();
                    acks.push((v["version"].as_u64().unwrap(), map_body(n)));
                    tokio::time::sleep(PUSH_EVERY).await;
                }
                acks
            })
        };
        tokio::time::sleep(Duration::from_millis(300)).await;
        a.child.kill().unwrap();
        let killed = Instant::now();
        let killed_at = sent.load(Ordering::SeqCst);
        a.child.wait().unwrap();
        acknowledged.extend(pusher.await.unwrap());
        // The wearable goes on against B.
        let event = wait_event(&mut rx, "a fix from B", |(_, e)| {
            matches!(e, SessionEvent::Fix { fix, .. } if fix.position_m.is_some() && fix.seq.unwrap_or(0) > killed_at)
        })
        .await;
        let (at, SessionEvent::Fix { fix, .. }) = event else {
            unreachable!()
        };
        gaps.push(fix.seq.unwrap_or(0) - killed_at);
        gap_times.push(at.saturating_duration_since(killed));
        stop.store(true, Ordering::SeqCst);
        let summary = wearable.await.unwrap().unwrap();
        assert!(summary.welcomes >= 2, "{summary:?}");
    }

    // Every acknowledged version is in the store, whole.
    let versions = admin_json(b.addr, "GET", &format!("/v1/buildings/{BUILDING}/maps"), "").await;
    let listed: Vec<u64> = versions
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["version"].as_u64().unwrap())
        .collect();
    for (v, body) in &acknowledged {
        assert!(
            listed.contains(v),
            "acknowledged version {v} lost: {listed:?}"
        );
        let (status, text) = http(
            b.addr,
            "GET",
            &format!("/v1/buildings/{BUILDING}/maps/{v}"),
            Some(ADMIN),
            "",
        )
        .await;
        assert_eq!(status, 200);
        assert_eq!(&text, body, "version {v} is not what was pushed");
    }
    // None half-written: a version whose answer the kill cut off is
    // there whole or not at all.
    let base = map_json();
    for v in listed
        .iter()
        .filter(|v| !acknowledged.iter().any(|(a, _)| a == *v))
    {
        let (status, text) = http(
            b.addr,
            "GET",
            &format!("/v1/buildings/{BUILDING}/maps/{v}"),
            Some(ADMIN),
            "",
        )
        .await;
        assert_eq!(status, 200);
        assert_eq!(text.trim_end(), base, "version {v} is not a whole push");
    }
    let mut sorted = listed.clone();
    sorted.dedup();
    assert_eq!(sorted, (1..=listed.len() as u64).collect::<Vec<_>>());
    gaps.sort_unstable();
    gap_times.sort_unstable();
    eprintln!(
        "fail-over over {tries} kills: observations sent between the kill and B's first fix: \
         median {}, max {} (time from the kill to B's first fix: median {:?}, max {:?}); \
         {} map versions acknowledged, all present and whole",
        gaps[gaps.len() / 2],
        gaps[gaps.len() - 1],
        gap_times[gap_times.len() / 2],
        gap_times[gap_times.len() - 1],
        acknowledged.len()
    );
}

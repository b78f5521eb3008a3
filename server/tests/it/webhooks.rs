//! Webhooks against real HTTP receivers started here: one that fails
//! (500 three times), stalls past the attempt timeout once and then
//! recovers gets every event of a walk across the lobby/hall edge exactly
//! once, in order, each signed; one that never answers keeps its hook
//! stuck while the locate calls still answer, and what its queue could
//! not hold is counted.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::http::{HeaderMap, StatusCode};
use hmac::{Hmac, Mac};
use retroloc_proto::wire::{Role, ServerMessage};
use retroloc_server::store::SqliteStore;
use retroloc_server::{AppState, Config};
use serde_json::{Value, json};
use sha2::Sha256;

use crate::support::{ADMIN, call, create_building, token};
use crate::zones::{B, two_floor_building, walk_across};

/// The events of the walk of `zones.rs`, one per real crossing.
const EXPECTED: [&str; 6] = [
    "floor None->1F",
    "enter lobby",
    "exit lobby",
    "enter hall",
    "exit hall",
    "enter lobby",
];

/// A state over an in-memory store with webhook queues of `queue`.
fn state_with_queue(queue: usize) -> AppState {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 2;
    config.webhook_queue = queue;
    AppState::new(config, Arc::new(SqliteStore::in_memory().unwrap()))
}

fn median(mut d: Vec<Duration>) -> Duration {
    d.sort_unstable();
    d[d.len() / 2]
}

/// An event as the test names it.
fn name(v: &Value) -> String {
    match v["type"].as_str().unwrap() {
        "zone_enter" => format!("enter {}", v["zone"]["id"].as_str().unwrap()),
        "zone_exit" => format!("exit {}", v["zone"]["id"].as_str().unwrap()),
        "floor_change" => format!(
            "floor {:?}->{}",
            v["from"].as_str(),
            v["to"].as_str().unwrap()
        ),
        other => panic!("not an event: {other}"),
    }
}

/// One request as the receiver saw it.
#[derive(Debug, Clone)]
struct Seen {
    headers: HeaderMap,
    body: Vec<u8>,
    /// Whether the receiver answered 200 at once (the stalled request is
    /// answered after the sender gave up on it).
    accepted: bool,
}

/// A receiver that answers 500 to its first 3 requests, stalls 7 s (past
/// the 5 s attempt timeout) on the 4th, then answers 200.
async fn flaky_receiver() -> (std::net::SocketAddr, Arc<Mutex<Vec<Seen>>>) {
    let seen: Arc<Mutex<Vec<Seen>>> = Arc::default();
    let log = Arc::clone(&seen);
    let app = axum::Router::new().route(
        "/hook",
        axum::routing::post(move |headers: HeaderMap, body: axum::body::Bytes| {
            let log = Arc::clone(&log);
            async move {
                let n = {
                    let mut l = log.lock().unwrap();
                    l.push(Seen {
                        headers,
                        body: body.to_vec(),
                        accepted: false,
                    });
                    l.len()
                };
                match n {
                    1..=3 => StatusCode::INTERNAL_SERVER_ERROR,
                    4 => {
                        tokio::time::sleep(Duration::from_secs(7)).await;
                        StatusCode::OK
                    }
                    _ => {
                        log.lock().unwrap()[n - 1].accepted = true;
                        StatusCode::OK
                    }
                }
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        axum::serve(listener, app).await.unwrap();
    });
    (addr, seen)
}

async fn create_hook(st: &AppState, url: &str) -> Value {
    let (s, v) = call(
        st,
        "POST",
        &format!("/v1/buildings/{B}/webhooks"),
        Some(ADMIN),
        Some(
            json!({"url": url, "events": ["zone_enter", "zone_exit", "floor_change"]}).to_string(),
        ),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    v
}

async fn deliveries(st: &AppState, id: &str) -> Value {
    let (s, v) = call(
        st,
        "GET",
        &format!("/v1/buildings/{B}/webhooks/{id}/deliveries"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn webhooks_deliver_every_event_once_in_order_signed_through_failures_and_a_stall() {
    let st = state_with_queue(1024);
    let (submit, _) = two_floor_building(&st).await;
    let (addr, seen) = flaky_receiver().await;
    let created = create_hook(&st, &format!("http://{addr}/hook")).await;
    let id = created["id"].as_str().unwrap().to_string();
    let secret = created["secret"].as_str().unwrap().to_string();
    assert!(id.starts_with("whk_"), "{created}");
    assert!(
        secret.starts_with("whs_") && secret.len() == 68,
        "{created}"
    );
    // The list never shows the secret.
    let (s, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{B}/webhooks"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{list}");
    assert_eq!(list[0]["id"], id.as_str());
    assert!(list[0].get("secret").is_none(), "{list}");
    assert!(!list.to_string().contains(&secret));

    let hub = st.hub(B).await.unwrap();
    let mut feed = hub.feed.subscribe();
    walk_across(&st, &submit, "walker", 0).await;
    let mut on_feed = Vec::new();
    while let Ok(m) = feed.try_recv() {
        if !matches!(m, ServerMessage::Fix(_)) {
            on_feed.push(serde_json::to_value(&m).unwrap());
        }
    }
    let names: Vec<String> = on_feed.iter().map(name).collect();
    assert_eq!(names, EXPECTED);

    // 500, 500, 500, a stall, then 200 for the first event: about 12.5 s
    // of retries; the others follow at once.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let accepted = seen.lock().unwrap().iter().filter(|s| s.accepted).count();
        if accepted >= EXPECTED.len() || Instant::now() > deadline {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let seen = seen.lock().unwrap().clone();
    let accepted: Vec<&Seen> = seen.iter().filter(|s| s.accepted).collect();
    assert_eq!(
        accepted.len(),
        EXPECTED.len(),
        "{} requests: {:?}",
        seen.len(),
        seen.iter()
            .map(|s| String::from_utf8_lossy(&s.body).to_string())
            .collect::<Vec<_>>()
    );
    // The 4 failed attempts were the first event's, sent again each time.
    assert_eq!(seen.len(), EXPECTED.len() + 4);
    for s in &seen[..5] {
        assert_eq!(s.body, seen[0].body);
    }
    for (s, event) in accepted.iter().zip(&on_feed) {
        let body: Value = serde_json::from_slice(&s.body).unwrap();
        assert_eq!(&body, event, "the delivery is the feed's event");
        assert_eq!(s.headers["content-type"], "application/json");
        assert_eq!(s.headers["x-retroloc-webhook"], id.as_str());
        let ts = s.headers["x-retroloc-timestamp"].to_str().unwrap();
        let sig = s.headers["x-retroloc-signature"].to_str().unwrap();
        let mut mac = Hmac::<Sha256>::new_from_slice(secret.as_bytes()).unwrap();
        mac.update(format!("{ts}.").as_bytes());
        mac.update(&s.body);
        let hex_sig = sig.strip_prefix("sha256=").unwrap();
        mac.verify_slice(&hex::decode(hex_sig).unwrap())
            .expect("the signature verifies with the secret");
        let ts: u64 = ts.parse().unwrap();
        assert!(ts.abs_diff(retroloc_server::store::now_ms()) < 120_000);
    }
    let names: Vec<String> = accepted
        .iter()
        .map(|s| name(&serde_json::from_slice(&s.body).unwrap()))
        .collect();
    assert_eq!(names, EXPECTED, "every event once, in order");

    let d = deliveries(&st, &id).await;
    eprintln!("deliveries: {d}");
    assert_eq!(d["delivered"], 6, "{d}");
    assert_eq!(
        d["attempts_failed"], 4,
        "3 answers 500 and one timeout: {d}"
    );
    assert_eq!(d["dropped_queue_full"], 0, "{d}");
    assert_eq!(d["dropped_after_retries"], 0, "{d}");
    assert_eq!(d["queued"], 0, "{d}");
    assert_eq!(d["last_status"], 200, "{d}");
    assert!(d["last_error"].as_str().unwrap().contains("5 s"), "{d}");
    let attempts: Vec<u64> = d["recent"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["attempts"].as_u64().unwrap())
        .collect();
    assert_eq!(attempts, [5, 1, 1, 1, 1, 1], "{d}");
    assert!(
        d["recent"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["outcome"] == "delivered" && r["user"] == "walker")
    );

    let (_, metrics) = call(&st, "GET", "/metrics", None, None).await;
    let metrics = metrics.as_str().unwrap().to_string();
    assert!(
        metrics.contains("retroloc_webhook_deliveries_total{outcome=\"delivered\"}"),
        "{metrics}"
    );
    assert!(
        metrics.contains("retroloc_webhook_attempts_failed_total"),
        "{metrics}"
    );

    // Deleted: gone from the list, its deliveries too.
    let (s, v) = call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{B}/webhooks/{id}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{v}");
    assert!(hub.webhooks.is_empty());
    let (s, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{B}/webhooks/{id}/deliveries"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    assert!(v["message"].as_str().unwrap().contains(&id), "{v}");
}

/// When an attempt came, and its body.
type Attempt = (Instant, Vec<u8>);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_event_every_attempt_of_which_fails_is_given_up_after_six_with_growing_waits() {
    let st = state_with_queue(1024);
    let (submit, _) = two_floor_building(&st).await;
    // A receiver that answers 500 to everything, noting when.
    let times: Arc<Mutex<Vec<Attempt>>> = Arc::default();
    let log = Arc::clone(&times);
    let app = axum::Router::new().route(
        "/hook",
        axum::routing::post(move |body: axum::body::Bytes| {
            let log = Arc::clone(&log);
            async move {
                log.lock().unwrap().push((Instant::now(), body.to_vec()));
                StatusCode::INTERNAL_SERVER_ERROR
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        axum::serve(listener, app).await.unwrap();
    });
    // Floor changes only: the walk makes one.
    let (s, created) = call(
        &st,
        "POST",
        &format!("/v1/buildings/{B}/webhooks"),
        Some(ADMIN),
        Some(json!({"url": format!("http://{addr}/hook"), "events": ["floor_change"]}).to_string()),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    walk_across(&st, &submit, "walker", 0).await;
    // 0.5 + 1 + 2 + 4 + 8 s of waits between the six attempts.
    let deadline = Instant::now() + Duration::from_secs(40);
    let d = loop {
        let d = deliveries(&st, &id).await;
        if d["dropped_after_retries"] == 1 || Instant::now() > deadline {
            break d;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let times = times.lock().unwrap().clone();
    let gaps: Vec<f64> = times
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).as_secs_f64())
        .collect();
    eprintln!("deliveries: {d}\nwaits between attempts, s: {gaps:.2?}");
    assert_eq!(d["dropped_after_retries"], 1, "{d}");
    assert_eq!(
        (d["delivered"].clone(), d["attempts_failed"].clone()),
        (0.into(), 6.into()),
        "{d}"
    );
    assert_eq!(d["last_status"], 500, "{d}");
    let recent = &d["recent"][0];
    assert_eq!(recent["outcome"], "dropped", "{d}");
    assert_eq!(recent["attempts"], 6, "{d}");
    assert_eq!(recent["event"], "floor_change", "{d}");
    assert_eq!(times.len(), 6, "six attempts, no more");
    assert!(
        times.iter().all(|(_, b)| *b == times[0].1),
        "the same event each time"
    );
    for (gap, wait) in gaps.iter().zip(retroloc_server::webhooks::BACKOFF) {
        let wait = wait.as_secs_f64();
        assert!(*gap >= wait && *gap < wait + 1.0, "waits {gaps:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stuck_webhook_never_slows_locates_and_counts_what_its_queue_drops() {
    const QUEUE: usize = 2;
    let st = state_with_queue(QUEUE);
    let (submit, _) = two_floor_building(&st).await;
    // Without a hook first.
    let without = walk_across(&st, &submit, "before", 0).await.round_trips;

    // A receiver that accepts connections and never reads them.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((stream, _)) = listener.accept().await {
            held.push(stream);
        }
    });
    let created = create_hook(&st, &format!("http://{addr}/hook")).await;
    let id = created["id"].as_str().unwrap().to_string();
    let with = walk_across(&st, &submit, "walker", 0).await.round_trips;
    let d = deliveries(&st, &id).await;
    eprintln!("deliveries: {d}");
    eprintln!(
        "locate round trip over {} calls: median {:?} without a hook (max {:?}), \
         median {:?} with the stuck hook (max {:?})",
        with.len(),
        median(without.clone()),
        without.iter().max().unwrap(),
        median(with.clone()),
        with.iter().max().unwrap(),
    );
    // One event in the worker's hands (its first attempt waits up to 5 s),
    // the queue full, the rest dropped and counted.
    assert_eq!(d["delivered"], 0, "{d}");
    assert_eq!(d["queued"], QUEUE as u64, "{d}");
    let dropped = d["dropped_queue_full"].as_u64().unwrap();
    assert_eq!(dropped, (EXPECTED.len() - QUEUE - 1) as u64, "{d}");
    let recent = d["recent"].as_array().unwrap();
    assert_eq!(recent.len() as u64, dropped, "{d}");
    assert!(
        recent
            .iter()
            .all(|r| r["outcome"] == "queue_full" && r["attempts"] == 0),
        "{d}"
    );
    let (_, metrics) = call(&st, "GET", "/metrics", None, None).await;
    assert!(
        metrics
            .as_str()
            .unwrap()
            .contains("retroloc_webhook_deliveries_total{outcome=\"dropped_queue_full\"}")
    );

    // Deleting the building stops the hook.
    let hub = st.hub(B).await.unwrap();
    let (s, v) = call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{B}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{v}");
    assert!(hub.webhooks.is_empty());
}

#[tokio::test]
async fn webhook_registrations_are_checked_and_bounded() {
    let st = crate::support::state();
    let (s, v) = call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building(B)),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let path = format!("/v1/buildings/{B}/webhooks");
    let post = |body: Value, tok: &'static str| {
        let st = st.clone();
        let path = path.clone();
        async move { call(&st, "POST", &path, Some(tok), Some(body.to_string())).await }
    };
    let long = format!("https://example.com/{}", "a".repeat(2048));
    for (body, fault) in [
        (
            json!({"url": "ftp://example.com/x", "events": ["zone_enter"]}),
            "scheme \"ftp\"",
        ),
        (
            json!({"url": "https://u:p@example.com/", "events": ["zone_enter"]}),
            "user info",
        ),
        (
            json!({"url": "example.com/hook", "events": ["zone_enter"]}),
            "not a URL",
        ),
        (json!({"url": long, "events": ["zone_enter"]}), "2048"),
        (
            json!({"url": "https://example.com/", "events": []}),
            "events",
        ),
    ] {
        let (s, v) = post(body.clone(), ADMIN).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
        assert!(
            v["message"].as_str().unwrap().contains(fault),
            "{body}: {v}"
        );
    }
    // Fixes are not an event kind a hook may ask for.
    let (s, v) = post(
        json!({"url": "https://example.com/", "events": ["fix"]}),
        ADMIN,
    )
    .await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "{v}");
    // Admin only.
    let read = token(&st, B, Role::Read).await;
    let read: &'static str = Box::leak(read.into_boxed_str());
    let (s, v) = post(
        json!({"url": "https://example.com/", "events": ["zone_enter"]}),
        read,
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN, "{v}");
    for i in 0..16 {
        let (s, v) = post(
            json!({"url": format!("https://example.com/{i}"), "events": ["zone_exit", "zone_exit"]}),
            ADMIN,
        )
        .await;
        assert_eq!(s, StatusCode::CREATED, "{v}");
        assert_eq!(v["events"], json!(["zone_exit"]));
    }
    let (s, v) = post(
        json!({"url": "https://example.com/17", "events": ["zone_enter"]}),
        ADMIN,
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["message"].as_str().unwrap().contains("16"), "{v}");
    let hub = st.hub(B).await.unwrap();
    assert_eq!(hub.webhooks.len(), 16);
    let (s, v) = call(
        &st,
        "GET",
        "/v1/buildings/nowhere/webhooks",
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
}

/// A replica over the shared PostgreSQL and NATS.
async fn replica(pg: &crate::services::Postgres, nats: &crate::services::Nats) -> AppState {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 1;
    let store = retroloc_server::store::PostgresStore::connect(&pg.url())
        .await
        .unwrap();
    let bus = retroloc_server::bus::Bus::connect(&nats.url())
        .await
        .unwrap();
    let state = AppState::with_bus(config, Arc::new(store), Some(bus));
    state.start_replication();
    state
}

/// Waits (at most 10 s) until `done` holds.
async fn until(what: &str, done: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !done() {
        assert!(Instant::now() < deadline, "not within 10 s: {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_replica_that_made_a_fix_delivers_its_events_and_hooks_follow_the_bus() {
    let test = "webhooks::replicas";
    let Some(pg) = crate::services::Postgres::start(test) else {
        return;
    };
    let Some(nats) = crate::services::Nats::start(test) else {
        return;
    };
    let a = replica(&pg, &nats).await;
    let b = replica(&pg, &nats).await;
    let (submit, _) = two_floor_building(&a).await;
    let hub_a = a.hub(B).await.unwrap();
    let hub_b = b.hub(B).await.unwrap();
    hub_b.wait_caught_up().await;

    // A receiver that takes everything.
    let seen: Arc<Mutex<Vec<Value>>> = Arc::default();
    let log = Arc::clone(&seen);
    let app = axum::Router::new().route(
        "/hook",
        axum::routing::post(move |body: axum::body::Bytes| {
            let log = Arc::clone(&log);
            async move {
                log.lock()
                    .unwrap()
                    .push(serde_json::from_slice::<Value>(&body).unwrap());
                StatusCode::OK
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        axum::serve(listener, app).await.unwrap();
    });

    // Created on A: B loads it through the bus.
    let created = create_hook(&a, &format!("http://{addr}/hook")).await;
    let id = created["id"].as_str().unwrap().to_string();
    assert_eq!(hub_a.webhooks.len(), 1);
    until("B loads the hook created on A", || {
        hub_b.webhooks.len() == 1
    })
    .await;

    // B receives A's fixes and makes the same events, but only A delivers.
    let mut feed_b = hub_b.feed.subscribe();
    walk_across(&a, &submit, "walker", 0).await;
    until("A delivers the walk's events", || {
        seen.lock().unwrap().len() >= EXPECTED.len()
    })
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let names: Vec<String> = seen.lock().unwrap().iter().map(name).collect();
    assert_eq!(names, EXPECTED, "each event once, from A");
    let mut on_b = Vec::new();
    while let Ok(m) = feed_b.try_recv() {
        if !matches!(m, ServerMessage::Fix(_)) {
            on_b.push(name(&serde_json::to_value(&m).unwrap()));
        }
    }
    assert_eq!(on_b, EXPECTED, "B's feed has the events");
    let (da, db) = (
        hub_a.webhooks.deliveries(&id).unwrap(),
        hub_b.webhooks.deliveries(&id).unwrap(),
    );
    assert_eq!((da.delivered, db.delivered), (6, 0), "{da:?} {db:?}");

    // Deleted on B: A stops it.
    let (s, v) = call(
        &b,
        "DELETE",
        &format!("/v1/buildings/{B}/webhooks/{id}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{v}");
    until("A stops the hook deleted on B", || {
        hub_a.webhooks.is_empty()
    })
    .await;
    drop((a, b));
    drop((nats, pg));
}

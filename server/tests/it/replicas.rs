//! Two replicas in this process on one private PostgreSQL and one private
//! NATS (each replica with its own store pool and NATS connection, as two
//! processes would have): fixes, map pushes, revocations and deletions made
//! through one reach the other, and so do the counts of the markers the
//! fixes used; readiness follows NATS and PostgreSQL.
//! Skipped with a visible line without the binaries ([`crate::services`]).

use std::sync::Arc;
use std::time::{Duration, Instant};

use retroloc_proto::wire::{ClientMessage, Detections};
use retroloc_server::bus::Bus;
use retroloc_server::store::PostgresStore;
use retroloc_server::{AppState, Config};
use serde_json::Value;

use crate::services::{Nats, Postgres};
use crate::support::*;

/// The shared services and two replicas serving on loopback.
struct Cluster {
    // Dropped last: the replicas go first.
    a: Replica,
    b: Replica,
    nats: Nats,
    pg: Postgres,
}

struct Replica {
    state: AppState,
    srv: Server,
}

async fn replica(pg: &Postgres, nats: &Nats) -> Replica {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 1;
    let store = PostgresStore::connect(&pg.url()).await.unwrap();
    let bus = Bus::connect(&nats.url()).await.unwrap();
    let state = AppState::with_bus(config, Arc::new(store), Some(bus));
    state.start_replication();
    let srv = serve(&state).await;
    wait_ready(srv.addr, Duration::from_secs(10)).await;
    Replica { state, srv }
}

async fn cluster(test: &str) -> Option<Cluster> {
    let pg = Postgres::start(test)?;
    let nats = Nats::start(test)?;
    let a = replica(&pg, &nats).await;
    let b = replica(&pg, &nats).await;
    Some(Cluster { a, b, nats, pg })
}

async fn ready(addr: std::net::SocketAddr) -> (u16, String) {
    http(addr, "GET", "/readyz", None, "").await
}

/// Waits until `/readyz` answers 200; returns how long it took.
async fn wait_ready(addr: std::net::SocketAddr, limit: Duration) -> Duration {
    let start = Instant::now();
    loop {
        let (status, body) = ready(addr).await;
        if status == 200 {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < limit,
            "not ready after {limit:?}: {status} {body}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn observation(i: usize, seq: u64) -> ClientMessage {
    ClientMessage::Detections(Detections {
        seq: Some(seq),
        capture_ms: Some(1_000_000 + 67 * i as u64),
        detections: detect(&pair(i)),
    })
}

fn feed_path(read: &str) -> String {
    format!("/v1/buildings/{BUILDING}/feed?token={read}")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fixes_made_on_one_replica_reach_the_feed_and_table_of_the_other() {
    let Some(c) = cluster("replicas::fixes_cross").await else {
        return;
    };
    let t = setup(&c.a.state).await;
    // B loads the building (its feed) before the fixes are made.
    let mut feed_b = ws(c.b.srv.addr, &feed_path(&t.read), "unused").await;
    let mut s = session(c.a.srv.addr, &t.submit, "alice").await;
    for i in 0..3 {
        send(&mut s, &observation(i, i as u64)).await;
        let made = next_of(&mut s, "fix").await;
        let seen = next_of(&mut feed_b, "fix").await;
        assert_eq!(
            (seen["user"].as_str(), seen["seq"].as_u64()),
            (Some("alice"), Some(i as u64))
        );
        assert_eq!(seen["position_m"], made["position_m"]);
    }
    let (status, body) = http(
        c.b.srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes/alice"),
        Some(&t.read),
        "",
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let fix: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(fix["seq"], 2);
    // B made the zone events of A's fixes too: alice is in the corridor.
    let on_b = corridor(c.b.srv.addr, &t.read).await;
    assert_eq!(on_b["occupants"][0]["user"], "alice", "{on_b}");
    // A third replica that loads the building only now gets the current
    // fixes from the others.
    let late = replica(&c.pg, &c.nats).await;
    let (status, body) = http(
        late.srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&t.read),
        "",
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let all: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(all["fixes"][0]["user"], "alice", "{all}");
    assert_eq!(all["fixes"][0]["seq"], 2, "{all}");
    // ...and learns where its users are from them.
    let on_late = corridor(late.srv.addr, &t.read).await;
    assert_eq!(on_late["occupants"][0]["user"], "alice", "{on_late}");
}

/// Who a replica says is in the paper building's corridor.
async fn corridor(addr: std::net::SocketAddr, read: &str) -> Value {
    let path = format!("/v1/buildings/{BUILDING}/zones/corridor/occupants");
    let (status, body) = http(addr, "GET", &path, Some(read), "").await;
    assert_eq!(status, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

/// A replica's map warnings: what its fixes used and what they did not.
async fn seen_on(addr: std::net::SocketAddr, read: &str) -> (Value, Value, Value) {
    let (status, body) = http(
        addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/map/warnings"),
        Some(read),
        "",
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let w: Value = serde_json::from_str(&body).unwrap();
    (
        w["fixes_counted"].clone(),
        w["seen"].clone(),
        w["unseen"].clone(),
    )
}

/// Waits until `addr` answers the same warnings as `expected`.
async fn until_seen_alike(
    addr: std::net::SocketAddr,
    read: &str,
    expected: &(Value, Value, Value),
) {
    let start = Instant::now();
    loop {
        let got = seen_on(addr, read).await;
        if got == *expected {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "{addr} after 5 s: {got:?}\nexpected {expected:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_replica_counts_the_markers_that_the_fixes_of_all_used() {
    let Some(c) = cluster("replicas::seen").await else {
        return;
    };
    let t = setup(&c.a.state).await;
    // B loads the building (and starts counting) before the fixes.
    let before = seen_on(c.b.srv.addr, &t.read).await;
    assert_eq!(before.0, 0);
    let mut s = session(c.a.srv.addr, &t.submit, "dave").await;
    for i in 0..3 {
        send(&mut s, &observation(i, i as u64)).await;
        next_of(&mut s, "fix").await;
    }
    let on_a = seen_on(c.a.srv.addr, &t.read).await;
    assert_eq!(on_a.0, 3, "{on_a:?}");
    until_seen_alike(c.b.srv.addr, &t.read, &on_a).await;
    // A replica that loads the building only now takes the others' counts.
    let late = replica(&c.pg, &c.nats).await;
    until_seen_alike(late.srv.addr, &t.read, &on_a).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_map_pushed_through_one_replica_reaches_the_sessions_of_the_other_within_1_s() {
    let Some(c) = cluster("replicas::map_push").await else {
        return;
    };
    let t = setup(&c.a.state).await;
    let mut s = session(c.a.srv.addr, &t.submit, "bob").await;
    send(&mut s, &observation(0, 0)).await;
    assert_eq!(next_of(&mut s, "fix").await["map_version"], 1);
    let pushed = Instant::now();
    let (status, body) = http(
        c.b.srv.addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        &map_json(),
    )
    .await;
    assert_eq!(status, 201, "{body}");
    let m = next_of(&mut s, "map").await;
    let took = pushed.elapsed();
    assert_eq!(m["version"], 2);
    assert!(took < Duration::from_secs(1), "the map took {took:?}");
    send(&mut s, &observation(1, 1)).await;
    assert_eq!(next_of(&mut s, "fix").await["map_version"], 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn revoking_or_deleting_on_one_replica_closes_connections_on_the_other_within_1_s() {
    let Some(c) = cluster("replicas::revoke_delete").await else {
        return;
    };
    let t = setup(&c.a.state).await;
    // Revocation: the session on B closes, the token is refused on B.
    let mut s = session(c.b.srv.addr, &t.submit, "carol").await;
    let (status, body) = http(
        c.a.srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let tokens: Value = serde_json::from_str(&body).unwrap();
    let submit_id = tokens
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["role"] == "submit")
        .unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let revoked = Instant::now();
    let (status, _) = http(
        c.a.srv.addr,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}/tokens/{submit_id}"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(status, 204);
    let (code, reason, _) = closed(&mut s).await;
    let took = revoked.elapsed();
    assert_eq!((code, reason.as_str()), (1008, "token revoked"));
    assert!(took < Duration::from_secs(1), "closed after {took:?}");
    let (status, _) = http(
        c.b.srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&t.submit),
        "",
    )
    .await;
    assert_eq!(status, 401);
    // Deletion: the feed on B closes.
    let mut feed = ws(c.b.srv.addr, &feed_path(&t.read), "unused").await;
    let deleted = Instant::now();
    let (status, _) = http(
        c.a.srv.addr,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(status, 204);
    let (code, reason, _) = closed(&mut feed).await;
    let took = deleted.elapsed();
    assert_eq!((code, reason.as_str()), (1008, "building deleted"));
    assert!(took < Duration::from_secs(1), "closed after {took:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_without_nats_or_postgres_is_not_ready_keeps_its_sessions_and_recovers() {
    let Some(mut c) = cluster("replicas::readiness").await else {
        return;
    };
    let t = setup(&c.a.state).await;
    let mut s = session(c.b.srv.addr, &t.submit, "dave").await;
    send(&mut s, &observation(0, 0)).await;
    next_of(&mut s, "fix").await;

    c.nats.pause();
    let start = Instant::now();
    loop {
        let (status, body) = ready(c.b.srv.addr).await;
        if status == 503 {
            assert!(body.contains("nats unavailable"), "{body}");
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "still ready without NATS"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for i in 1..4 {
        send(&mut s, &observation(i, i as u64)).await;
        assert!(next_of(&mut s, "fix").await["position_m"].is_array());
    }
    // A map pushed and a token revoked on A while B cannot hear it.
    let (status, body) = http(
        c.a.srv.addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        &map_json(),
    )
    .await;
    assert_eq!(status, 201, "{body}");
    let reader = token(&c.a.state, BUILDING, retroloc_proto::wire::Role::Read).await;
    let mut doomed = ws(c.b.srv.addr, &feed_path(&reader), "unused").await;
    let (_, body) = http(
        c.a.srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        Some(ADMIN),
        "",
    )
    .await;
    let tokens: Value = serde_json::from_str(&body).unwrap();
    let newest = tokens.as_array().unwrap().last().unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let (status, _) = http(
        c.a.srv.addr,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}/tokens/{newest}"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(status, 204);
    c.nats.resume();
    wait_ready(c.b.srv.addr, Duration::from_secs(15)).await;
    // Reconciliation at the reconnection makes both good.
    assert_eq!(next_of(&mut s, "map").await["version"], 2);
    let (code, reason, _) = closed(&mut doomed).await;
    assert_eq!((code, reason.as_str()), (1008, "token revoked"));

    c.pg.pause();
    let (status, body) = ready(c.b.srv.addr).await;
    assert_eq!(status, 503, "{body}");
    assert!(body.contains("store unavailable"), "{body}");
    for i in 4..7 {
        send(&mut s, &observation(i, i as u64)).await;
        assert!(next_of(&mut s, "fix").await["position_m"].is_array());
    }
    c.pg.resume();
    wait_ready(c.b.srv.addr, Duration::from_secs(15)).await;
    // After both came back, fixes flow from B to A again.
    let mut feed_a = ws(c.a.srv.addr, &feed_path(&t.read), "unused").await;
    send(&mut s, &observation(7, 7)).await;
    next_of(&mut s, "fix").await;
    let seen = next_of(&mut feed_a, "fix").await;
    assert_eq!(seen["seq"], 7);
}

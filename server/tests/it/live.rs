//! A real server on 127.0.0.1:0: wearables stream a sim walk over
//! WebSocket (detections and frame pairs), services follow the live feed,
//! a map is pushed mid-stream, bad messages close only their session, and
//! shutdown closes every socket with a close frame.

use futures_util::SinkExt;
use retroloc_proto::wire::{ClientMessage, Detections, Role};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

use crate::support::*;

fn detections(i: usize, seq: u64) -> Detections {
    Detections {
        seq: Some(seq),
        capture_ms: Some(1_000_000 + 67 * i as u64),
        detections: detect(&pair(i)),
    }
}

fn detections_msg(i: usize, seq: u64) -> ClientMessage {
    ClientMessage::Detections(detections(i, seq))
}

#[track_caller]
fn check_fix(fix: &Value, i: usize) {
    let p = pair(i);
    let pos: [f64; 3] = serde_json::from_value(fix["position_m"].clone())
        .unwrap_or_else(|_| panic!("no fix: {fix}"));
    let err = distance(pos, p.truth.position_m);
    assert!(
        err < 0.05,
        "pair {i}: {err:.3} m off ({pos:?} vs {:?})",
        p.truth.position_m
    );
    assert_eq!(fix["floor"]["id"], p.truth.floor);
}

/// The tracked motion of the fix of pair `i` against the walk's truth
/// over the pairs before it (67 ms apart).
#[track_caller]
fn check_motion(fix: &Value, i: usize) {
    let m = &fix["motion"];
    let (a, b) = (pair(0).truth.position_m, pair(i).truth.position_m);
    let dt = 0.067 * i as f64;
    let (vx, vy) = ((b[0] - a[0]) / dt, (b[1] - a[1]) / dt);
    let truth_speed = vx.hypot(vy);
    let speed = m["speed_m_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("no motion: {fix}"));
    assert!(
        (speed - truth_speed).abs() < 0.5 * truth_speed,
        "speed {speed:.3} m/s against the walk's {truth_speed:.3}: {m}"
    );
    assert!(m["speed_sigma_m_s"].as_f64().unwrap() > 0.0);
    let course = m["course_deg"]
        .as_f64()
        .unwrap_or_else(|| panic!("moving, so a course: {m}"));
    let truth_course = vy.atan2(vx).to_degrees();
    let off = (course - truth_course + 540.0) % 360.0 - 180.0;
    assert!(
        off.abs() < 20.0,
        "course {course:.1}° against {truth_course:.1}°: {m}"
    );
    // The heading is the pose's own image x axis.
    let q: [f64; 4] = serde_json::from_value(fix["rotation_wxyz"].clone()).unwrap();
    let [w, x, y, z] = q;
    let yaw = (2.0 * (x * y + w * z))
        .atan2(1.0 - 2.0 * (y * y + z * z))
        .to_degrees();
    let heading = m["heading_deg"].as_f64().unwrap();
    assert!(
        (heading - yaw).abs() < 0.01,
        "heading {heading} against the pose's {yaw}"
    );
    eprintln!(
        "motion after {} fixes: speed {speed:.3} ± {} m/s (walk {truth_speed:.3}), course {course:.1} ± {}° (walk {truth_course:.1}°)",
        i + 1,
        m["speed_sigma_m_s"],
        m["course_sigma_deg"]
    );
}

#[tokio::test]
async fn stream_detections_follow_feed_and_map_push() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut feed = ws(
        srv.addr,
        &format!("/v1/buildings/{BUILDING}/feed?token={}", a.read),
        "unused",
    )
    .await;
    let mut s = session(srv.addr, &a.submit, "alice").await;
    for i in 0..4 {
        send(&mut s, &detections_msg(i, i as u64)).await;
        let fix = next_of(&mut s, "fix").await;
        assert_eq!(fix["seq"], i as u64);
        assert_eq!(fix["map_version"], 1);
        check_fix(&fix, i);
        if i == 3 {
            check_motion(&fix, 3);
        }
        let seen = next_of(&mut feed, "fix").await;
        assert_eq!(
            (seen["user"].clone(), seen["seq"].clone()),
            (json!("alice"), json!(i))
        );
    }
    // A new map version reaches the live session without reconnecting.
    let (status, _) = http(
        srv.addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        &map_json(),
    )
    .await;
    assert_eq!(status, 201);
    let m = next_of(&mut s, "map").await;
    assert_eq!(m["version"], 2);
    send(&mut s, &detections_msg(4, 4)).await;
    let fix = next_of(&mut s, "fix").await;
    assert_eq!(fix["map_version"], 2);
    check_fix(&fix, 4);
    // Services read the current fix over HTTP.
    let (status, body) = http(
        srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&a.read),
        "",
    )
    .await;
    assert_eq!(status, 200);
    let all: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(all["fixes"][0]["user"], "alice");
    assert_eq!(all["fixes"][0]["seq"], 4);
}

#[tokio::test]
async fn stream_frame_pairs() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut s = session(srv.addr, &a.submit, "bob").await;
    // Raw pairs, then thin ones on the same session.
    for (i, thin) in [(0, false), (1, false), (2, true), (3, true)] {
        let p = pair(i);
        let bytes = pair_message(&p, 100 + i as u64, 1_000_000 + 67 * i as u64, thin);
        if thin {
            assert!(
                bytes.len() < p.on.len() / 2,
                "a thin pair of {} bytes",
                bytes.len()
            );
        }
        s.send(Message::Binary(bytes.into())).await.unwrap();
        let fix = next_of(&mut s, "fix").await;
        assert_eq!(fix["seq"], 100 + i as u64);
        check_fix(&fix, i);
    }
}

#[tokio::test]
async fn newest_observation_wins_and_drops_are_counted() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut s = session(srv.addr, &a.submit, "carol").await;
    let msg = detections(0, 0);
    for seq in 0..20u64 {
        let m = ClientMessage::Detections(Detections {
            seq: Some(seq),
            ..msg.clone()
        });
        send(&mut s, &m).await;
    }
    let mut answered = 0;
    loop {
        let fix = next_of(&mut s, "fix").await;
        answered += 1;
        if fix["seq"] == 19 {
            assert_eq!(
                answered + fix["observations_dropped"].as_u64().unwrap(),
                20,
                "{fix}"
            );
            break;
        }
    }
}

#[tokio::test]
async fn bad_messages_close_only_their_session() {
    let st = state();
    let a = setup(&st).await;
    call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building("other")),
    )
    .await;
    let other_submit = token(&st, "other", Role::Submit).await;
    let srv = serve(&st).await;
    let mut good = session(srv.addr, &a.submit, "good").await;

    let mut bad = session(srv.addr, &a.submit, "text").await;
    bad.send(Message::Text("garbage".into())).await.unwrap();
    let (code, reason, seen) = closed(&mut bad).await;
    assert_eq!(code, 1007);
    assert!(reason.starts_with("message"), "{reason}");
    assert_eq!(seen.last().unwrap()["type"], "error");

    let mut bad = session(srv.addr, &a.submit, "binary").await;
    bad.send(Message::Binary(vec![1, 2, 3].into()))
        .await
        .unwrap();
    let (code, reason, _) = closed(&mut bad).await;
    assert_eq!(code, 1007);
    assert!(reason.contains("RLP1"), "{reason}");

    let mut bad = session(srv.addr, &a.submit, "fields").await;
    send_text(
        &mut bad,
        r#"{"type": "detections", "detections": [{"id": 3, "grid": 4, "corners_px": [[0, 0]], "score": 1}]}"#,
    )
    .await;
    let (code, reason, _) = closed(&mut bad).await;
    assert_eq!(code, 1007);
    assert!(reason.contains("detections[0].corners_px"), "{reason}");

    let mut bad = ws(srv.addr, "/v1/session", &a.submit).await;
    send(&mut bad, &detections_msg(0, 0)).await;
    let (code, reason, _) = closed(&mut bad).await;
    assert_eq!(
        (code, reason.as_str()),
        (1002, "expected a hello message first")
    );

    let mut bad = ws(srv.addr, "/v1/session", &other_submit).await;
    send(&mut bad, &hello("x")).await;
    let (code, reason, _) = closed(&mut bad).await;
    assert_eq!(code, 1008);
    assert!(reason.contains("another building"), "{reason}");

    let mut bad = ws(srv.addr, "/v1/session", &a.read).await;
    send(&mut bad, &hello("x")).await;
    let (code, reason, _) = closed(&mut bad).await;
    assert_eq!(code, 1008);
    assert!(reason.contains("\"submit\" token"), "{reason}");

    // The good session never noticed.
    send(&mut good, &detections_msg(0, 1)).await;
    check_fix(&next_of(&mut good, "fix").await, 0);
}

#[tokio::test]
async fn rate_cap_closes_the_flooding_connection() {
    let mut config = retroloc_server::Config::local(std::env::temp_dir());
    config.admin_token = Some(ADMIN.into());
    config.max_messages_per_s = 5.0;
    let st = retroloc_server::AppState::new(
        config,
        std::sync::Arc::new(retroloc_server::store::SqliteStore::in_memory().unwrap()),
    );
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut s = session(srv.addr, &a.submit, "flood").await;
    let m = ClientMessage::Detections(Detections {
        seq: None,
        capture_ms: None,
        detections: vec![],
    })
    .to_text();
    for _ in 0..30 {
        if s.send(Message::Text(m.clone().into())).await.is_err() {
            break;
        }
    }
    let (code, reason, _) = closed(&mut s).await;
    assert_eq!(code, 1008);
    assert!(reason.contains("rate limit"), "{reason}");
}

#[tokio::test]
async fn shutdown_closes_sessions_and_feeds() {
    let st = state();
    let a = setup(&st).await;
    let mut srv = serve(&st).await;
    let mut s = session(srv.addr, &a.submit, "dave").await;
    let mut feed = ws(srv.addr, &format!("/v1/buildings/{BUILDING}/feed"), &a.read).await;
    if let Some(stop) = srv.stop.take() {
        stop.send(()).unwrap();
    }
    assert_eq!(closed(&mut s).await.0, 1001);
    assert_eq!(closed(&mut feed).await.0, 1001);
    tokio::time::timeout(std::time::Duration::from_secs(10), srv.task)
        .await
        .unwrap()
        .unwrap();
}

#[tokio::test]
async fn server_sent_events_carry_fixes() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut tcp = tokio::net::TcpStream::connect(srv.addr).await.unwrap();
    let req = format!(
        "GET /v1/buildings/{BUILDING}/events?token={} HTTP/1.1\r\nHost: x\r\n\r\n",
        a.read
    );
    tcp.write_all(req.as_bytes()).await.unwrap();
    let mut seen = String::new();
    let mut buf = [0u8; 4096];
    while !seen.contains("text/event-stream") {
        let n = tcp.read(&mut buf).await.unwrap();
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    let mut s = session(srv.addr, &a.submit, "sse-user").await;
    send(&mut s, &detections_msg(0, 9)).await;
    next_of(&mut s, "fix").await;
    while !seen.contains("event: fix") {
        let n = tokio::time::timeout(std::time::Duration::from_secs(10), tcp.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0, "stream ended: {seen}");
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(seen.contains("\"user\":\"sse-user\""), "{seen}");
}

#[tokio::test]
async fn deleting_the_building_closes_its_sessions() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let mut s = session(srv.addr, &a.submit, "frank").await;
    let (status, _) = http(
        srv.addr,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(status, 204);
    let (code, reason, _) = closed(&mut s).await;
    assert_eq!((code, reason.as_str()), (1008, "building deleted"));
    // Its tokens went with it.
    let (status, _) = http(
        srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&a.read),
        "",
    )
    .await;
    assert_eq!(status, 401);
}

/// `?building=` (for load balancers) must name the token's building.
#[tokio::test]
async fn a_session_url_naming_another_building_is_refused() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let (status, body) = http(
        srv.addr,
        "GET",
        &format!("/v1/session?building=elsewhere&token={}", a.submit),
        None,
        "",
    )
    .await;
    assert_eq!(status, 403, "{body}");
    assert!(body.contains("another building"), "{body}");
    let mut s = ws(
        srv.addr,
        &format!("/v1/session?building={BUILDING}"),
        &a.submit,
    )
    .await;
    send(&mut s, &hello("frank")).await;
    next_of(&mut s, "welcome").await;
}

//! Session recordings: a session whose hello asks for one keeps, pair by
//! pair, what it read (every marker of the map's types for a frame pair,
//! in the map or not; a wearable's detections as they came), for an admin
//! to list, download as §8 lines and delete.

use std::collections::BTreeSet;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use futures_util::SinkExt;
use retroloc_proto::DetectionsLine;
use retroloc_proto::wire::{ClientMessage, Detections, Hello, RecordingList};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tower::ServiceExt;

use crate::support::*;

/// The paper map with only its first `keep` markers: a start map that
/// holds the anchors and little else.
fn map_with(keep: usize) -> (String, BTreeSet<u64>) {
    let mut map: Value = serde_json::from_str(&map_json()).unwrap();
    let mut kept = BTreeSet::new();
    for floor in map["floors"].as_array_mut().unwrap() {
        let markers = floor["markers"].as_array_mut().unwrap();
        markers.truncate(keep.saturating_sub(kept.len()));
        kept.extend(markers.iter().map(|m| m["id"].as_u64().unwrap()));
    }
    (map.to_string(), kept)
}

/// A download: its status, headers and text.
async fn download(
    state: &retroloc_server::AppState,
    path: &str,
    token: &str,
) -> (StatusCode, axum::http::HeaderMap, String) {
    let req = Request::builder()
        .uri(path)
        .header("authorization", format!("Bearer {token}"))
        .body(Body::empty())
        .unwrap();
    let res = retroloc_server::app(state.clone())
        .oneshot(req)
        .await
        .unwrap();
    let (status, headers) = (res.status(), res.headers().clone());
    let bytes = axum::body::to_bytes(res.into_body(), usize::MAX)
        .await
        .unwrap();
    (status, headers, String::from_utf8(bytes.to_vec()).unwrap())
}

/// The building's recordings, once every one has ended (the writer stores
/// the last lines after the session closes).
async fn ended_recordings(state: &retroloc_server::AppState, want: usize) -> RecordingList {
    for _ in 0..200 {
        let (s, v) = call(
            state,
            "GET",
            &format!("/v1/buildings/{BUILDING}/recordings"),
            Some(ADMIN),
            None,
        )
        .await;
        assert_eq!(s, StatusCode::OK, "{v}");
        let list: RecordingList = serde_json::from_value(v).unwrap();
        if list.recordings.len() == want && list.recordings.iter().all(|r| r.ended) {
            return list;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("the recordings did not end within 5 s");
}

/// A session that asks for no recording sends a pair, gets its fix and
/// leaves.
async fn passer_by_gets_a_fix(addr: std::net::SocketAddr, token: &str) {
    let mut plain = session(addr, token, "passer-by").await;
    plain
        .send(Message::Binary(pair_message(&pair(1), 1, 1, false).into()))
        .await
        .unwrap();
    next_of(&mut plain, "fix").await;
    plain.send(Message::Close(None)).await.unwrap();
}

fn recording_hello(user: &str) -> ClientMessage {
    let ClientMessage::Hello(h) = hello(user) else {
        unreachable!("hello() is a hello")
    };
    ClientMessage::Hello(Hello { record: true, ..h })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_session_keeps_every_marker_each_pair_showed() {
    let st = state();
    let tokens = setup(&st).await;
    // The building's map holds four markers; the walk sees many more.
    let (start, kept) = map_with(4);
    let (s, v) = call(
        &st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(start),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let srv = serve(&st).await;

    let mut ws = ws(srv.addr, "/v1/session", &tokens.submit).await;
    send(&mut ws, &recording_hello("surveyor")).await;
    let welcome = next_of(&mut ws, "welcome").await;
    let id = welcome["recording"]
        .as_str()
        .unwrap_or_else(|| panic!("no recording in {welcome}"))
        .to_string();
    assert!(id.starts_with("rec_"), "{id}");
    let pairs = [0usize, 3, 6];
    for (k, &i) in pairs.iter().enumerate() {
        let msg = pair_message(&pair(i), 10 + k as u64, 5_000 + k as u64, k == 2);
        ws.send(Message::Binary(msg.into())).await.unwrap();
        next_of(&mut ws, "fix").await;
    }
    ws.send(Message::Close(None)).await.unwrap();

    // A session without `record` keeps nothing.
    passer_by_gets_a_fix(srv.addr, &tokens.submit).await;

    let list = ended_recordings(&st, 1).await;
    let info = &list.recordings[0];
    assert_eq!(
        (
            info.id.as_str(),
            info.user.as_str(),
            info.observations,
            info.truncated
        ),
        (id.as_str(), "surveyor", 3, false)
    );
    assert_eq!(info.session, welcome["session"].as_str().unwrap());

    let path = format!("/v1/buildings/{BUILDING}/recordings/{id}");
    let (s, headers, text) = download(&st, &path, ADMIN).await;
    assert_eq!(s, StatusCode::OK, "{text}");
    assert_eq!(headers["content-type"], "application/x-ndjson");
    assert_eq!(headers["x-recording-observations"], "3");
    assert_eq!(headers["x-recording-ended"], "true");
    assert_eq!(info.bytes, text.len() as u64);
    let lines: Vec<DetectionsLine> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    let mut beyond_the_map = 0;
    for (k, (line, &i)) in lines.iter().zip(&pairs).enumerate() {
        assert_eq!(line.frame, format!("{:06}", 10 + k));
        assert_eq!(line.capture_ms, Some(5_000 + k as u64));
        // What a detector with the whole map reads, the recording holds,
        // at the same corners (raw pairs and thin alike).
        let recorded: std::collections::BTreeMap<u64, [[f64; 2]; 4]> = line
            .detections
            .iter()
            .map(|d| (d.id, d.corners_px))
            .collect();
        let whole = detect(&pair(i));
        assert!(whole.len() >= 4, "pair {i} shows {} markers", whole.len());
        for d in &whole {
            let corners = recorded
                .get(&d.id)
                .unwrap_or_else(|| panic!("pair {i}: marker {} not recorded", d.id));
            for (a, b) in corners.iter().zip(&d.corners_px) {
                assert!(
                    (a[0] - b[0]).abs() < 2e-3 && (a[1] - b[1]).abs() < 2e-3,
                    "pair {i}, marker {}: {a:?} against {b:?}",
                    d.id
                );
            }
        }
        beyond_the_map += recorded.keys().filter(|id| !kept.contains(id)).count();
    }
    assert!(
        beyond_the_map > 0,
        "the recording holds only the map's markers"
    );

    // Admin only; deleted, it is gone.
    let (s, _, _) = download(&st, &path, &tokens.read).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, _) = download(&st, &path, &tokens.submit).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, v) = call(&st, "DELETE", &path, Some(ADMIN), None).await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{v}");
    let (s, _, text) = download(&st, &path, ADMIN).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{text}");
    assert!(text.contains(&id), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_detections_session_keeps_the_detections_it_was_sent() {
    let st = state();
    let tokens = setup(&st).await;
    let srv = serve(&st).await;
    let mut ws = ws(srv.addr, "/v1/session", &tokens.submit).await;
    send(&mut ws, &recording_hello("walker")).await;
    next_of(&mut ws, "welcome").await;
    let mut sent = Vec::new();
    for (seq, i) in [(1u64, 0usize), (2, 2)] {
        let d = Detections {
            seq: Some(seq),
            capture_ms: Some(7_000 + seq),
            detections: detect(&pair(i)),
        };
        sent.push(d.detections.clone());
        send(&mut ws, &ClientMessage::Detections(d)).await;
        next_of(&mut ws, "fix").await;
    }
    // A malformed message ends the session; what came before is kept.
    send_text(&mut ws, "{\"type\": \"detections\"}").await;
    let (code, _, _) = closed(&mut ws).await;
    assert_eq!(code, 1007);
    let list = ended_recordings(&st, 1).await;
    let path = format!(
        "/v1/buildings/{BUILDING}/recordings/{}",
        list.recordings[0].id
    );
    let (s, _, text) = download(&st, &path, ADMIN).await;
    assert_eq!(s, StatusCode::OK, "{text}");
    let lines: Vec<DetectionsLine> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    // As sent, to the last digits JSON keeps.
    for (line, want) in lines.iter().zip(&sent) {
        assert_eq!(line.detections.len(), want.len());
        for (got, want) in line.detections.iter().zip(want) {
            assert_eq!(
                (got.id, got.grid, got.guided),
                (want.id, want.grid, want.guided)
            );
            let close = got
                .corners_px
                .iter()
                .flatten()
                .zip(want.corners_px.iter().flatten())
                .all(|(a, b)| (a - b).abs() < 1e-9);
            assert!(close, "{got:?} against {want:?}");
        }
    }
    assert_eq!(lines[1].frame, "000002");
}

#[tokio::test]
async fn recordings_of_an_unknown_building_or_id_are_not_found() {
    let st = state();
    setup(&st).await;
    let (s, v) = call(
        &st,
        "GET",
        "/v1/buildings/nowhere/recordings",
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    let (s, v) = call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}/recordings/rec_000000000000"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    assert!(
        v["message"].as_str().unwrap().contains("rec_000000000000"),
        "{v}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_building_full_of_recordings_refuses_one_more_and_nothing_else() {
    use retroloc_proto::wire::{MAX_RECORDINGS_PER_BUILDING, RecordingInfo};
    let st = state();
    let tokens = setup(&st).await;
    for k in 0..MAX_RECORDINGS_PER_BUILDING {
        st.store()
            .create_recording(RecordingInfo {
                id: format!("rec_{k:012}"),
                building: BUILDING.into(),
                user: "u".into(),
                session: format!("s_{k}"),
                started_ms: k as u64,
                updated_ms: k as u64,
                ended: true,
                truncated: false,
                observations: 0,
                bytes: 0,
            })
            .await
            .unwrap();
    }
    let srv = serve(&st).await;
    let mut ws = ws(srv.addr, "/v1/session", &tokens.submit).await;
    send(&mut ws, &recording_hello("surveyor")).await;
    let (code, reason, _) = closed(&mut ws).await;
    assert_eq!(code, 1008, "{reason}");
    assert!(reason.contains("keeps 64 recordings"), "{reason}");
    // A session that records nothing is not refused.
    passer_by_gets_a_fix(srv.addr, &tokens.submit).await;
}

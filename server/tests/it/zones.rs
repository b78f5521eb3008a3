//! Zone and floor events: a simulated walker in the two-floor building
//! crosses the boundary between the lobby and the hall (x = 2.7 m) back and
//! forth, swaying a few centimetres either side of it between crossings;
//! its fixes (stateless locate with `user`) give exactly one event per real
//! crossing on the feed, none while it sways, and the occupants of each
//! zone follow.

use std::time::{Duration, Instant};

use axum::http::StatusCode;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use retroloc_core::pose::testing::{Rng, observe};
use retroloc_proto::wire::{LocateRequest, Role, ServerMessage};
use retroloc_proto::{CameraFile, DetectionRecord, MapFile};
use retroloc_sim::Scene;
use serde_json::Value;

use crate::support::{ADMIN, call, create_building, to_json, token};

/// The building of the walks.
pub const B: &str = "two-floor";

/// The positions of the walk on 1F: lobby, up to the edge, sway, across
/// into the hall, sway on the hall's side, and back into the lobby.
fn walk() -> Vec<(f64, f64)> {
    let mut xs = vec![1.5, 1.9, 2.3, 2.6];
    for i in 0..30 {
        xs.push(2.7 + if i % 2 == 0 { 0.04 } else { -0.04 });
    }
    xs.extend([3.0, 3.3, 3.6]);
    for i in 0..30 {
        xs.push(2.7 + if i % 3 == 0 { -0.03 } else { 0.05 });
    }
    xs.extend([2.3, 1.9, 1.5]);
    xs.into_iter()
        .enumerate()
        .map(|(i, x)| (x, 1.2 + 0.005 * i as f64))
        .collect()
}

#[tokio::test]
async fn a_walk_across_a_zone_edge_gives_one_event_per_crossing_and_no_flap() {
    let st = crate::support::state();
    let (submit, read) = two_floor_building(&st).await;
    let hub = st.hub(B).await.unwrap();
    let mut feed = hub.feed.subscribe();
    walk_across(&st, &submit, "walker", 0).await;
    let mut events = Vec::new();
    while let Ok(m) = feed.try_recv() {
        match m {
            ServerMessage::Fix(_) => {}
            ServerMessage::ZoneEnter(e) => events.push(format!("enter {}", e.zone.id)),
            ServerMessage::ZoneExit(e) => events.push(format!("exit {}", e.zone.id)),
            ServerMessage::FloorChange(e) => events.push(format!("floor {:?}->{}", e.from, e.to)),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(
        events,
        [
            "floor None->1F",
            "enter lobby",
            "exit lobby",
            "enter hall",
            "exit hall",
            "enter lobby",
        ],
        "one event per crossing, none while swaying on the edge"
    );
    // The walker ends in the lobby.
    let occupants = |zone: &'static str| {
        let st = st.clone();
        let read = read.clone();
        async move {
            let (s, v) = call(
                &st,
                "GET",
                &format!("/v1/buildings/{B}/zones/{zone}/occupants"),
                Some(&read),
                None,
            )
            .await;
            assert_eq!(s, StatusCode::OK, "{v}");
            v
        }
    };
    let lobby: Value = occupants("lobby").await;
    assert_eq!(lobby["occupants"][0]["user"], "walker", "{lobby}");
    assert_eq!(lobby["occupants"][0]["floor"], "1F");
    assert!(
        occupants("hall").await["occupants"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let (s, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{B}/zones/attic/occupants"),
        Some(&read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    assert!(v.to_string().contains("attic"));
}

/// The two-floor building on `st` with its map: a submit and a read token.
pub async fn two_floor_building(st: &retroloc_server::AppState) -> (String, String) {
    let scene = Scene::builtin(B).unwrap();
    two_floor_building_with(st, &MapFile::from_map(&scene.map)).await
}

/// The two-floor building on `st` with `map` (the two-floor map, changed):
/// a submit and a read token.
pub async fn two_floor_building_with(
    st: &retroloc_server::AppState,
    map: &MapFile,
) -> (String, String) {
    let (s, v) = call(
        st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building(B)),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let path = format!("/v1/buildings/{B}/map");
    let (s, v) = call(st, "PUT", &path, Some(ADMIN), Some(to_json(map))).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    (
        token(st, B, Role::Submit).await,
        token(st, B, Role::Read).await,
    )
}

/// What [`walk_across`] did.
pub struct Walked {
    /// The capture time of its last fix (ms).
    pub last_capture_ms: u64,
    /// The round trip of each locate call.
    pub round_trips: Vec<Duration>,
}

/// `user` walks [`walk`]'s positions (stateless locates, camera 1.5 m above
/// 1F looking straight up), captured at 1000 + `n0`, 1000 + `n0` + 1, … ms.
/// Every call must answer 200.
pub async fn walk_across(
    st: &retroloc_server::AppState,
    submit: &str,
    user: &str,
    n0: u64,
) -> Walked {
    let scene = Scene::builtin(B).unwrap();
    let camera = CameraFile::from_model(&scene.camera);
    let mut rng = Rng::new(3);
    let mut round_trips = Vec::new();
    let mut n = n0;
    for (x, y) in walk() {
        let pose = Isometry3::from_parts(
            Translation3::new(x, y, 1.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let detections: Vec<DetectionRecord> =
            observe(&scene.map, &scene.camera, 0, &pose, 0.1, 0.1, &mut rng)
                .iter()
                .map(DetectionRecord::from_detection)
                .collect();
        assert!(detections.len() >= 2, "the walk sees markers at ({x}, {y})");
        let body = to_json(&LocateRequest {
            camera: Some(camera.clone()),
            detections,
            capture_ms: Some(1_000 + n),
            user: Some(user.into()),
        });
        let path = format!("/v1/buildings/{B}/locate");
        let t = Instant::now();
        let (s, v) = call(st, "POST", &path, Some(submit), Some(body)).await;
        round_trips.push(t.elapsed());
        assert_eq!(s, StatusCode::OK, "{v}");
        n += 1;
    }
    Walked {
        last_capture_ms: 1_000 + n - 1,
        round_trips,
    }
}

//! Map health in sim: the paper and hostile scenes rendered with one
//! marker moved by 5 cm (or taken away) in the world but not in the server's map; a walker
//! sends the rendered pairs (`locate/pair?user=`), and the server flags the
//! marker moved (missing) within a bounded number of observations, drops
//! it from the solves meanwhile, and flags no other.

use axum::http::StatusCode;
use retroloc_core::BuildingMap;
use retroloc_core::health::HealthRules;
use retroloc_proto::wire::{FixOut, MarkerStatus, ServerMessage};
use retroloc_sim::Scene;
use serde_json::Value;

use retroloc_proto::{CameraFile, MapFile};

use crate::support::{BUILDING, SEED, call, pair_message, scene, setup, state};

/// Pairs of the walk sent.
const FRAMES: usize = 40;

/// Pairs of the untouched walks: [`FRAMES`], or `RETROLOC_HEALTH_FRAMES`
/// (a longer clean walk for the false-flag figure, e.g. 400).
fn clean_frames() -> usize {
    std::env::var("RETROLOC_HEALTH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(FRAMES)
}

/// The marker of `scene` that the first [`FRAMES`] pairs of its walk show
/// most often.
fn most_seen(scene: &Scene) -> u64 {
    let mut counts = std::collections::HashMap::<u64, usize>::new();
    for i in 0..FRAMES {
        for m in &scene.render_pair(i, SEED).unwrap().truth.markers {
            *counts.entry(m.id).or_default() += 1;
        }
    }
    counts
        .into_iter()
        .max_by_key(|&(id, n)| (n, std::cmp::Reverse(id)))
        .expect("the walk shows markers")
        .0
}

/// `scene` with its world's map changed by `change`.
fn world(scene: &Scene, change: impl FnOnce(&mut BuildingMap)) -> Scene {
    let mut world = scene.clone();
    change(&mut world.map);
    world
}

/// What one walk did: each pair's fix, and the feed's health events with
/// the number of fixes before each.
struct Walk {
    fixes: Vec<FixOut>,
    events: Vec<(usize, u64, MarkerStatus)>,
    health: Value,
}

/// `world` rendered and sent along its walk to a server holding the map
/// and camera of `scene` (the walk's first [`FRAMES`] pairs).
async fn walk_in(scene: &Scene, world: &Scene) -> Walk {
    walk_frames(scene, world, FRAMES).await
}

/// [`walk_in`] for the walk's first `frames` pairs.
async fn walk_frames(scene: &Scene, world: &Scene, frames: usize) -> Walk {
    let st = state();
    let a = setup(&st).await;
    for (route, body) in [
        ("map", {
            let mut map = MapFile::from_map(&scene.map);
            map.building = BUILDING.into();
            serde_json::to_string(&map).unwrap()
        }),
        (
            "camera",
            serde_json::to_string(&CameraFile::from_model(&scene.camera)).unwrap(),
        ),
    ] {
        let (s, v) = call(
            &st,
            "PUT",
            &format!("/v1/buildings/{BUILDING}/{route}"),
            Some(crate::support::ADMIN),
            Some(body),
        )
        .await;
        assert!(s.is_success(), "{route}: {v}");
    }
    let hub = st.hub(BUILDING).await.unwrap();
    let mut feed = hub.feed.subscribe();
    let mut fixes = Vec::new();
    let mut events = Vec::new();
    for i in 0..frames {
        let pair = world.render_pair(i, SEED).unwrap();
        let req =
            axum::http::Request::post(format!("/v1/buildings/{BUILDING}/locate/pair?user=walker"))
                .header("authorization", format!("Bearer {}", a.submit))
                .body(axum::body::Body::from(pair_message(
                    &pair,
                    i as u64,
                    1_000 + 66 * i as u64,
                    false,
                )))
                .unwrap();
        let res = tower::ServiceExt::oneshot(retroloc_server::app(st.clone()), req)
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        let body = axum::body::to_bytes(res.into_body(), usize::MAX)
            .await
            .unwrap();
        fixes.push(serde_json::from_slice::<FixOut>(&body).unwrap());
        while let Ok(m) = feed.try_recv() {
            if let ServerMessage::MarkerHealth(e) = m {
                events.push((fixes.len(), e.marker, e.status));
            }
        }
    }
    let (s, health) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/map/health"),
        Some(&a.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{health}");
    Walk {
        fixes,
        events,
        health,
    }
}

/// The health report's entry of `id`.
fn entry(health: &Value, id: u64) -> &Value {
    health["markers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["id"] == id)
        .expect("every marker of the map is reported")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_marker_moved_by_5_cm_is_flagged_and_dropped_from_the_solves() {
    for name in ["paper", "hostile"] {
        let scene = Scene::builtin(name).unwrap();
        let target = most_seen(&scene);
        let moved = world(&scene, |map| {
            let m = map.markers.iter_mut().find(|m| m.id == target).unwrap();
            m.floor_from_marker.translation.vector.x += 0.05;
        });
        let w = walk_in(&scene, &moved).await;
        let rules = HealthRules::default();
        // Every fix that detected the marker dropped it.
        let mut detections = 0;
        let mut flagged_after = None;
        for (k, fix) in w.fixes.iter().enumerate() {
            assert!(fix.position_m.is_some(), "pair {k}: {:?}", fix.reason);
            assert!(
                !fix.markers.contains(&target),
                "pair {k}: the moved marker {target} was used"
            );
            if fix.dropped.iter().any(|d| d.id == target) {
                assert!(
                    fix.dropped.iter().any(|d| d.id == target && d.is_outlier()),
                    "{:?}",
                    fix.dropped
                );
                detections += 1;
            }
            if flagged_after.is_none()
                && w.events
                    .iter()
                    .any(|&(n, id, s)| n == k + 1 && id == target && s == MarkerStatus::Moved)
            {
                flagged_after = Some(detections);
            }
        }
        eprintln!(
            "{name}: marker {target} moved 5 cm: detected (and dropped) in {detections} of {FRAMES} pairs, flagged moved at its detection {flagged_after:?}; events {:?}",
            w.events
        );
        assert_eq!(
            flagged_after,
            Some(rules.min_detections),
            "flagged at the least detections"
        );
        assert_eq!(entry(&w.health, target)["status"], "moved", "{}", w.health);
        assert_eq!(
            w.health["moved"], 1,
            "no other marker flagged: {}",
            w.health
        );
        assert_eq!(w.health["missing"], 0, "{}", w.health);
        assert_eq!(w.health["markers"][0]["id"], target, "flagged ones first");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_marker_taken_off_the_ceiling_is_flagged_missing() {
    for name in ["paper", "hostile"] {
        let scene = Scene::builtin(name).unwrap();
        let target = most_seen(&scene);
        let gone = world(&scene, |map| {
            let markers: Vec<_> = map
                .markers
                .iter()
                .filter(|m| m.id != target)
                .cloned()
                .collect();
            *map = BuildingMap::new(
                map.building.clone(),
                map.name.clone(),
                map.marker_types.clone(),
                map.floors.clone(),
                markers,
            );
        });
        let w = walk_in(&scene, &gone).await;
        let rules = HealthRules::default();
        let mut unseen = 0;
        let mut flagged_after = None;
        for (k, fix) in w.fixes.iter().enumerate() {
            assert!(fix.position_m.is_some(), "pair {k}: {:?}", fix.reason);
            assert!(!fix.markers.contains(&target));
            if fix.unseen.contains(&target) {
                unseen += 1;
            }
            if flagged_after.is_none()
                && w.events
                    .iter()
                    .any(|&(n, id, s)| n == k + 1 && id == target && s == MarkerStatus::Missing)
            {
                flagged_after = Some(unseen);
            }
        }
        eprintln!(
            "{name}: marker {target} taken away: expected and unseen in {unseen} of {FRAMES} pairs, flagged missing after {flagged_after:?}; events {:?}",
            w.events
        );
        assert_eq!(flagged_after, Some(rules.missing_after));
        assert_eq!(entry(&w.health, target)["status"], "missing");
        assert_eq!(
            w.health["missing"], 1,
            "no other marker flagged: {}",
            w.health
        );
        assert_eq!(w.health["moved"], 0, "{}", w.health);
    }
}

#[tokio::test]
async fn the_untouched_world_flags_nothing() {
    let frames = clean_frames();
    let w = walk_frames(scene(), scene(), frames).await;
    eprintln!("paper: {frames} pairs, events {:?}", w.events);
    assert!(w.events.is_empty(), "{:?}", w.events);
    assert_eq!(
        (w.health["moved"].clone(), w.health["missing"].clone()),
        (0.into(), 0.into())
    );
    assert_eq!(w.health["fixes"], frames);
    let used: u64 = w.health["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["used"].as_u64().unwrap())
        .sum();
    assert!(used > 2 * frames as u64, "{}", w.health);
}

#[tokio::test]
async fn hostile_light_and_two_floors_flag_nothing_on_an_untouched_world() {
    let frames = clean_frames();
    for name in ["hostile", "two-floor"] {
        let scene = Scene::builtin(name).unwrap();
        let w = walk_frames(&scene, &scene, frames).await;
        let located = w.fixes.iter().filter(|f| f.position_m.is_some()).count();
        eprintln!(
            "{name}: {located} of {frames} located, events {:?}",
            w.events
        );
        assert!(w.events.is_empty(), "{name}: {:?}", w.events);
    }
}

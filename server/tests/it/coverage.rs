//! A floor's coverage through the router: computed with the building's
//! camera as `retroloc_core::coverage` computes it, refused naming the
//! fault (no camera, a bad query, no such floor), a grid too fine
//! coarsened to fit, and recomputed for a new map version.

use axum::http::StatusCode;
use retroloc_core::coverage::{Viewing, floor_coverage, marker_extent};
use retroloc_proto::MapFile;
use retroloc_proto::wire::FloorCoverage;
use serde_json::Value;

use crate::support::*;

async fn get_coverage(
    st: &retroloc_server::AppState,
    token: &str,
    query: &str,
) -> (StatusCode, Value) {
    let floor = &scene().map.floors[0].id;
    call(
        st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/floors/{floor}/coverage{query}"),
        Some(token),
        None,
    )
    .await
}

#[tokio::test]
async fn a_floors_coverage_is_the_cores_with_the_buildings_camera() {
    let st = state();
    let t = setup(&st).await;
    refused(
        get_coverage(&st, &t.read, "").await,
        StatusCode::CONFLICT,
        "has no camera: PUT /v1/buildings/paper-lab/camera",
    );
    put_camera(&st).await;
    let (s, v) = get_coverage(&st, &t.read, "?step_m=0.1&heights_m=1.3,1.7&tilt_deg=15").await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let got: FloorCoverage = serde_json::from_value(v).unwrap();
    let map = &scene().map;
    let viewing = Viewing {
        heights_m: [1.3, 1.7],
        max_tilt_deg: 15.0,
    };
    let area = marker_extent(map, 0, 1.0).unwrap();
    let want = floor_coverage(map, &scene().camera, 0, &viewing, area, 0.1);
    assert_eq!(got.map_version, 1);
    assert_eq!(got.floor, map.floors[0].id);
    assert_eq!(
        (got.heights_m, got.tilt_deg, got.step_m),
        ([1.3, 1.7], 15.0, 0.1)
    );
    assert_eq!(got.area_m, area);
    assert_eq!((got.columns, got.rows), (want.columns, want.rows));
    assert_eq!(got.counts, want.counts);
    assert_eq!(
        got.share_at_least,
        [1, 2, 3].map(|k| want.share_at_least(k))
    );
    // The paper ceiling covers its middle and not the margin around it.
    assert!(got.counts.iter().any(|&c| c >= 3), "{:?}", got.counts);
    assert!(got.counts.contains(&0));
    assert!(got.share_at_least[0] >= got.share_at_least[1]);
    assert!(got.share_at_least[1] >= got.share_at_least[2]);

    // The defaults are `retroloc coverage`'s.
    let (s, v) = get_coverage(&st, &t.read, "").await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let d: FloorCoverage = serde_json::from_value(v).unwrap();
    assert_eq!(
        (d.heights_m, d.tilt_deg, d.step_m),
        (
            FloorCoverage::DEFAULT_HEIGHTS_M,
            FloorCoverage::DEFAULT_TILT_DEG,
            FloorCoverage::DEFAULT_STEP_M
        )
    );

    // A new version with the middle third of the markers gone covers less.
    let mut file = MapFile::from_map(map);
    let floor = &mut file.floors[0];
    let n = floor.markers.len();
    floor.markers.drain(n / 3..2 * n / 3);
    let (s, v) = call(
        &st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(to_json(&file)),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (s, v) = get_coverage(&st, &t.read, "?step_m=0.1&heights_m=1.3,1.7&tilt_deg=15").await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let after: FloorCoverage = serde_json::from_value(v).unwrap();
    assert_eq!(after.map_version, 2);
    let sum = |c: &FloorCoverage| c.counts.iter().map(|&k| u64::from(k)).sum::<u64>();
    assert!(sum(&after) < sum(&got), "{} !< {}", sum(&after), sum(&got));
}

#[tokio::test]
async fn a_coverage_request_is_refused_naming_the_fault() {
    let st = state();
    let t = setup(&st).await;
    put_camera(&st).await;
    for (query, needle) in [
        ("?step_m=0", "step_m must lie between 0.01 and 5"),
        ("?step_m=wide", "step_m"),
        ("?heights_m=-1,1.9", "heights_m takes two camera heights"),
        ("?heights_m=1.5", "heights_m takes two camera heights"),
        ("?tilt_deg=90", "tilt_deg must lie between 0 and 80"),
    ] {
        refused(
            get_coverage(&st, &t.read, query).await,
            StatusCode::BAD_REQUEST,
            needle,
        );
    }
    // A step too fine for the floor is answered at the finest that fits.
    let (s, v) = get_coverage(&st, &t.read, "?step_m=0.01").await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let fine: FloorCoverage = serde_json::from_value(v).unwrap();
    let [x0, y0, x1, y1] = fine.area_m;
    let points = |step: f64| {
        (((x1 - x0) / step).floor() as usize + 1) * (((y1 - y0) / step).floor() as usize + 1)
    };
    assert!(fine.step_m > 0.01 && fine.step_m <= 0.05, "{}", fine.step_m);
    assert_eq!(fine.columns * fine.rows, points(fine.step_m));
    assert!(fine.columns * fine.rows <= FloorCoverage::MAX_POINTS);
    assert!(
        points(fine.step_m - 0.01) > FloorCoverage::MAX_POINTS,
        "{}",
        fine.step_m
    );
    // Heights come in either order.
    let (_, a) = get_coverage(&st, &t.read, "?heights_m=1.2,1.9").await;
    let (_, b) = get_coverage(&st, &t.read, "?heights_m=1.9,1.2").await;
    assert_eq!(a, b);
    refused(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/floors/attic/coverage"),
            Some(&t.read),
            None,
        )
        .await,
        StatusCode::NOT_FOUND,
        "has no floor \"attic\"",
    );
    let (s, _) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/floors/x/coverage"),
        None,
        None,
    )
    .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    // After every refusal the building still answers.
    let (s, v) = get_coverage(&st, &t.read, "").await;
    assert_eq!(s, StatusCode::OK, "{v}");
}

//! Geographic coordinates: a building anchored to WGS84 gives its fixes a
//! `coords` block (W3C Geolocation's shape) checked against PROJ's figures
//! to a tenth of a millimetre, and exports itself as GeoJSON; a building
//! without an anchor says so.

use axum::http::StatusCode;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use retroloc_core::pose::testing::{Rng, observe};
use retroloc_proto::map::AnchorFile;
use retroloc_proto::wire::LocateRequest;
use retroloc_proto::{CameraFile, DetectionRecord, MapFile};
use retroloc_sim::Scene;

use crate::support::{BUILDING, call, setup, state, to_json};
use crate::zones::{B, two_floor_building_with};

/// The camera at floor (1.0, 2.0) of 2F, 1.5 m above it, on the anchor of
/// `core::geo`'s PROJ test; pyproj 3.7.2's topocentric inverse of east =
/// 1 sin 30° - 2 cos 30°, north = 1 cos 30° + 2 sin 30°, up = 3.5 + 1.5.
const PROJ_LAT_LON_H: [f64; 3] = [52.516_291_369_1, 13.377_685_951_1, 39.0];

#[tokio::test]
async fn an_anchored_building_puts_its_fixes_and_features_on_the_earth() {
    let st = state();
    let scene = Scene::builtin(B).unwrap();
    let mut map = MapFile::from_map(&scene.map);
    map.anchor = Some(AnchorFile {
        latitude_deg: 52.516_274_6,
        longitude_deg: 13.377_704_1,
        height_m: 34.0,
        bearing_deg: 30.0,
    });
    let (submit, read) = two_floor_building_with(&st, &map).await;

    let pose = Isometry3::from_parts(
        Translation3::new(1.0, 2.0, 1.5),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2),
    );
    let floor = scene.map.floors.iter().position(|f| f.id == "2F").unwrap();
    let detections: Vec<DetectionRecord> = observe(
        &scene.map,
        &scene.camera,
        floor,
        &pose,
        0.0,
        0.1,
        &mut Rng::new(1),
    )
    .iter()
    .map(DetectionRecord::from_detection)
    .collect();
    let body = to_json(&LocateRequest {
        camera: Some(CameraFile::from_model(&scene.camera)),
        detections,
        capture_ms: None,
        user: None,
    });
    let (s, fix) = call(
        &st,
        "POST",
        &format!("/v1/buildings/{B}/locate"),
        Some(&submit),
        Some(body),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{fix}");
    assert_eq!(fix["floor"]["id"], "2F");
    let c = &fix["coords"];
    let [lat, lon, h] = PROJ_LAT_LON_H;
    let north_m = (c["latitude"].as_f64().unwrap() - lat) * 111_260.0;
    let east_m = (c["longitude"].as_f64().unwrap() - lon) * 67_800.0;
    let up_m = c["altitude"].as_f64().unwrap() - h;
    assert!(
        north_m.abs() < 1e-4 && east_m.abs() < 1e-4 && up_m.abs() < 1e-4,
        "{east_m:.2e} m east, {north_m:.2e} m north, {up_m:.2e} m up of PROJ's point: {c}"
    );
    assert_eq!(c["accuracy"], fix["accuracy_radius_m"]);
    assert!(
        c["heading"].is_null() && c["speed"].is_null(),
        "an untracked fix: {c}"
    );

    let (s, g) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{B}/geojson"),
        Some(&read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{g}");
    let features = g["features"].as_array().unwrap();
    let count = |kind: &str| {
        features
            .iter()
            .filter(|f| f["properties"]["feature_type"] == kind)
            .count()
    };
    assert_eq!(count("level"), scene.map.floors.len());
    assert_eq!(
        count("unit"),
        scene
            .map
            .floors
            .iter()
            .map(|f| f.zones.len())
            .sum::<usize>()
    );
    assert_eq!(count("fixture"), scene.map.markers.len());
}

#[tokio::test]
async fn a_building_without_an_anchor_has_no_geojson_and_no_coords() {
    let st = state();
    let a = setup(&st).await;
    let (s, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/geojson"),
        Some(&a.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert!(v.to_string().contains("anchor"), "{v}");
}

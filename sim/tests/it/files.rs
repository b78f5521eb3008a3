//! Scene files load and round-trip, faults name their field, and a run on
//! disk follows FORMATS.md §3, §4, §5 and §7.

use retroloc_proto::{CameraFile, GroundTruth, parse_map};
use retroloc_sim::{RunOptions, Scene, SimError, write_run};

#[test]
fn builtin_scenes_round_trip_through_their_file_form() {
    for name in Scene::builtin_names() {
        let scene = Scene::builtin(name).unwrap();
        assert!(scene.default_frames() > 0);
        let text = serde_json::to_string_pretty(&scene.to_file()).unwrap();
        let again = Scene::parse(&text, "roundtrip.json").unwrap();
        assert_maps_match(&again.map, &scene.map);
        assert_eq!(again.camera, scene.camera);
        assert_eq!(again.conditions, scene.conditions);
        assert_eq!(again.trajectory, scene.trajectory);
        assert_eq!(again.ceilings_m, scene.ceilings_m);
    }
    let paper = Scene::builtin("paper").unwrap();
    assert_eq!(paper.default_frames(), 100);
    assert_eq!(paper.map.markers.len(), 33);
    let two = Scene::builtin("two-floor").unwrap();
    for floor in 0..2 {
        assert_eq!(
            two.map
                .markers
                .iter()
                .filter(|m| m.floor_index == floor)
                .count(),
            70
        );
    }
    // IDs differ in at least 3 cells in every rotation.
    let ids: Vec<u64> = two.map.markers.iter().map(|m| m.id).collect();
    let closest = retroloc_core::ids::closest_pair(4, &ids).unwrap().unwrap();
    assert!(closest.distance >= 3);
    assert!(Scene::builtin("nope").is_none());
}

/// Maps equal up to the last bit of a float (serde_json's default float
/// parsing is not always correctly rounded).
#[track_caller]
fn assert_maps_match(a: &retroloc_core::BuildingMap, b: &retroloc_core::BuildingMap) {
    assert_eq!(
        (&a.building, &a.name, &a.marker_types, &a.floors),
        (&b.building, &b.name, &b.marker_types, &b.floors)
    );
    assert_eq!(a.markers.len(), b.markers.len());
    for (x, y) in a.markers.iter().zip(&b.markers) {
        assert_eq!(
            (x.id, x.type_index, x.floor_index, x.cells),
            (y.id, y.type_index, y.floor_index, y.cells)
        );
        let d = x.floor_from_marker.inverse() * y.floor_from_marker;
        assert!(
            d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-9,
            "marker {}",
            x.id
        );
    }
}

/// Truths equal up to float parsing.
#[track_caller]
fn assert_truths_match(a: &GroundTruth, b: &GroundTruth) {
    assert_eq!(
        (&a.floor, &a.occluded, &a.in_view),
        (&b.floor, &b.occluded, &b.in_view)
    );
    let close = |x: &[f64], y: &[f64]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-9)
    };
    assert!(close(&a.position_m, &b.position_m) && close(&a.rotation_wxyz, &b.rotation_wxyz));
    assert_eq!(a.markers.len(), b.markers.len());
    for (x, y) in a.markers.iter().zip(&b.markers) {
        assert_eq!(x.id, y.id);
        assert!(close(
            x.corners_px.as_flattened(),
            y.corners_px.as_flattened()
        ));
    }
}

#[track_caller]
fn check_fault(edit: impl Fn(&mut serde_json::Value), expected: &str) {
    let mut v = serde_json::to_value(Scene::builtin("paper").unwrap().to_file()).unwrap();
    edit(&mut v);
    let err = Scene::parse(&v.to_string(), "my.json")
        .unwrap_err()
        .to_string();
    assert!(err.starts_with(expected), "{err}\n  expected: {expected}");
}

#[test]
fn faults_name_the_file_and_the_field() {
    check_fault(
        |v| v["map"]["floors"][0]["markers"][2]["type"] = "tiny".into(),
        r#"my.json: map.floors[0].markers[2].type: unknown marker type "tiny""#,
    );
    check_fault(
        |v| v["trajectory"]["floor"] = "9F".into(),
        r#"my.json: trajectory.floor: unknown floor "9F""#,
    );
    check_fault(
        |v| v["conditions"]["sensor"]["gamma"] = (-1.0).into(),
        "my.json: conditions.sensor.gamma:",
    );
    check_fault(
        |v| v["conditions"]["sensor"]["gama"] = 2.0.into(),
        "my.json: conditions.sensor.gama: unknown field",
    );
    check_fault(
        |v| v["camera"]["fx"] = (-3.0).into(),
        "my.json: camera: invalid camera: fx must be positive",
    );
    check_fault(
        |v| v["trajectory"]["kind"] = "fly".into(),
        "my.json: trajectory.kind: unknown variant `fly`",
    );
    check_fault(
        |v| v["conditions"]["motion"]["travel_m"] = serde_json::json!([0.2, 0.1]),
        "my.json: conditions.motion.travel_m: must be [min, max]",
    );
    let e = Scene::load("/nonexistent/scene.json").unwrap_err();
    assert!(matches!(e, SimError::UnknownScene { .. }));
    assert!(e.to_string().contains("paper, two-floor, hostile"), "{e}");
}

#[test]
fn a_scene_file_loads_from_disk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.json");
    let text = serde_json::json!({
        "name": "tiny",
        "map": {"building": "tiny", "marker_types": {
                    "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01}},
                "floors": [{"id": "G", "ordinal": 0, "elevation_m": 0.0, "markers": [
                    {"id": 5, "type": "small", "position_m": [0.0, 0.0, 2.5],
                     "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}]}]},
        "trajectory": {"kind": "walk", "floor": "G", "from_m": [0.0, -0.3, 1.4],
                       "to_m": [0.0, 0.3, 1.4], "frames": 5},
        "conditions": {"ambient": {"level": 0.05}}
    });
    std::fs::write(&path, text.to_string()).unwrap();
    let scene = Scene::load(path.to_str().unwrap()).unwrap();
    assert_eq!(scene.default_frames(), 5);
    assert_eq!(scene.ceilings_m, vec![2.5]);
    assert_eq!(scene.camera, retroloc_core::CameraModel::reference());
    assert_eq!(scene.conditions.ambient.level, 0.05);
    assert_eq!(scene.conditions.supersampling, 4);
    let pair = scene.render_pair(2, 0).unwrap();
    assert_eq!(pair.truth.markers.len(), 1);
    assert_eq!(pair.truth.floor, "G");
}

#[test]
fn a_run_on_disk_follows_the_formats() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::builtin("paper").unwrap();
    let opts = RunOptions {
        frames: Some(3),
        seed: 7,
        map_error_mm: 5.0,
        focal_error_pct: 1.0,
    };
    let mut calls = Vec::new();
    let summary = write_run(&scene, dir.path(), &opts, &mut |done, total| {
        calls.push((done, total))
    })
    .unwrap();
    assert_eq!(summary.pairs, 3);
    assert_eq!(calls.first(), Some(&(0, 3)));
    assert_eq!(calls.last(), Some(&(3, 3)));
    // map.json: valid, same markers, moved by about 5 mm.
    let map = parse_map(&std::fs::read_to_string(dir.path().join("map.json")).unwrap()).unwrap();
    assert_eq!(map.markers.len(), scene.map.markers.len());
    let mut sq = 0.0;
    for (a, b) in map.markers.iter().zip(&scene.map.markers) {
        assert_eq!(a.id, b.id);
        sq += (a.floor_from_marker.translation.vector - b.floor_from_marker.translation.vector)
            .norm_squared();
    }
    let per_axis_mm = (sq / (3.0 * map.markers.len() as f64)).sqrt() * 1000.0;
    assert!((3.0..7.5).contains(&per_axis_mm), "{per_axis_mm} mm");
    // camera.json: valid, focal off by 1 %.
    let cam = CameraFile::parse(&std::fs::read_to_string(dir.path().join("camera.json")).unwrap())
        .unwrap();
    assert!(
        ((cam.fx / 382.0 - 1.0).abs() - 0.01).abs() < 1e-9,
        "fx {}",
        cam.fx
    );
    // Pairs and truth.
    let mut visible = 0;
    for i in 0..3 {
        for side in ["on", "off"] {
            let img = image::open(dir.path().join(format!("{i:06}_{side}.png"))).unwrap();
            assert_eq!(img.color(), image::ColorType::L8);
            assert_eq!((img.width(), img.height()), (640, 480));
        }
        let truth: GroundTruth = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(format!("{i:06}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(truth.floor, "1F");
        visible += truth.markers.len();
        // The pixels on disk are the rendered ones.
        let pair = scene.render_pair(i, 7).unwrap();
        let on = image::open(dir.path().join(format!("{i:06}_on.png")))
            .unwrap()
            .into_luma8();
        assert!(on.as_raw() == &pair.on);
        assert_truths_match(&truth, &pair.truth);
    }
    assert_eq!(summary.visible_markers, visible);
    // No perturbation: exact copies.
    let exact = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        frames: Some(1),
        ..RunOptions::default()
    };
    write_run(&scene, exact.path(), &opts, &mut |_, _| {}).unwrap();
    let map = parse_map(&std::fs::read_to_string(exact.path().join("map.json")).unwrap()).unwrap();
    assert_maps_match(&map, &scene.map);
    let cam =
        CameraFile::parse(&std::fs::read_to_string(exact.path().join("camera.json")).unwrap())
            .unwrap();
    assert_eq!(cam, scene.camera);
}

#[test]
fn a_sensor_that_is_not_gamma_2_2_states_its_gamma_in_the_camera_file() {
    let opts = RunOptions {
        frames: Some(1),
        ..RunOptions::default()
    };
    let camera_text = |scene: &Scene| {
        let dir = tempfile::tempdir().unwrap();
        write_run(scene, dir.path(), &opts, &mut |_, _| {}).unwrap();
        std::fs::read_to_string(dir.path().join("camera.json")).unwrap()
    };
    let mut scene = Scene::builtin("paper").unwrap();
    // The usual sensor: the file is FORMATS.md §3's, no extension.
    assert!(!camera_text(&scene).contains("gamma"));
    scene.conditions.sensor.gamma = 1.0;
    let cam = CameraFile::parse(&camera_text(&scene)).unwrap();
    assert_eq!(cam.gamma, Some(1.0));
    // A scene with a gamma no camera file could state is refused.
    let mut file = scene.to_file();
    file.conditions.sensor.gamma = 9.0;
    let err = Scene::from_file(&file, "test").unwrap_err();
    assert!(err.to_string().contains("sensor.gamma"), "{err}");
}

//! The JSON Schemas of `proto::schemas` against real files: every built-in
//! scene's map and camera, the detections of a rendered pair and the
//! examples of docs/FORMATS.md are valid; files that break a structural
//! rule are invalid for the schema and refused by the parser alike, so the
//! schema says no more and no less than the parser on what it covers.

use boon::{Compiler, SchemaIndex, Schemas};
use retroloc_proto::{CameraFile, DetectionRecord, MapFile, schemas};
use retroloc_sim::Scene;
use retroloc_tests::{detect, detector_for};
use serde_json::{Value, json};

/// The four schemas compiled, by title.
struct Checker {
    schemas: Schemas,
    index: Vec<(&'static str, SchemaIndex)>,
}

impl Checker {
    fn new() -> Checker {
        let mut compiler = Compiler::new();
        let mut out = Schemas::new();
        let mut index = Vec::new();
        for (title, text) in schemas::ALL {
            let value: Value = serde_json::from_str(text).expect("a schema is JSON");
            let loc = format!("https://retroloc.invalid/{title}.json");
            compiler.add_resource(&loc, value).expect("a schema URL");
            index.push((
                title,
                compiler.compile(&loc, &mut out).expect("a schema compiles"),
            ));
        }
        Checker {
            schemas: out,
            index,
        }
    }

    /// Whether `v` is valid for schema `title` (the fault, if not).
    fn check(&self, title: &str, v: &Value) -> Result<(), String> {
        let (_, i) = self
            .index
            .iter()
            .find(|(t, _)| *t == title)
            .expect("a schema title");
        self.schemas.validate(v, *i).map_err(|e| format!("{e:#}"))
    }

    fn valid(&self, title: &str, v: &Value) {
        if let Err(e) = self.check(title, v) {
            panic!("{title} refuses {v}: {e}");
        }
    }
}

#[test]
fn every_built_in_scenes_map_and_camera_are_valid() {
    let c = Checker::new();
    for name in Scene::builtin_names() {
        let scene = Scene::builtin(name).expect("a built-in scene");
        let map = serde_json::to_value(MapFile::from_map(&scene.map)).expect("serialises");
        c.valid("MapFile", &map);
        let camera =
            serde_json::to_value(CameraFile::from_model(&scene.camera)).expect("serialises");
        c.valid("CameraFile", &camera);
    }
}

#[test]
fn the_detections_of_a_rendered_pair_are_valid() {
    let c = Checker::new();
    let scene = Scene::builtin("two-floor").expect("the two-floor scene");
    let mut detector = detector_for(&scene);
    let pair = scene.render_pair(0, 1).expect("a render");
    let out = detect(&mut detector, &pair).expect("detections");
    assert!(!out.detections.is_empty());
    for d in &out.detections {
        let record = serde_json::to_value(DetectionRecord::from_detection(d)).expect("serialises");
        c.valid("DetectionRecord", &record);
    }
}

#[test]
fn the_examples_of_formats_md_are_valid() {
    let c = Checker::new();
    c.valid(
        "CameraFile",
        &json!({"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5,
                "dist": [-0.28, 0.09, 0.0, 0.0, -0.012]}),
    );
    c.valid(
        "MapFile",
        &json!({
          "building": "demo-hall", "name": "Demo hall",
          "marker_types": {
            "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
            "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02}
          },
          "floors": [{"id": "1F", "name": "First floor", "ordinal": 0, "elevation_m": 0.0,
            "markers": [{"id": 17, "type": "small", "position_m": [0.52, 0.30, 2.70],
                         "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}],
            "zones": [{"id": "r204", "name": "Room 204", "polygon_m": [[0, 0], [4, 0], [4, 3], [0, 3]]}]}],
          "anchor": {"latitude_deg": 52.5162746, "longitude_deg": 13.3777041, "height_m": 34.0, "bearing_deg": 30.0}
        }),
    );
    let matrix = |rows, cols, data: Vec<f64>| json!({"type_id": "opencv-matrix", "rows": rows, "cols": cols, "dt": "d", "data": data});
    let calibration = json!({
        "image_width": 640, "image_height": 480,
        "camera_matrix": matrix(3, 3, vec![382., 0., 319.5, 0., 382., 239.5, 0., 0., 1.]),
        "distortion_coefficients": matrix(1, 5, vec![-0.28, 0.09, 0., 0., -0.012]),
        "avg_reprojection_error": 0.2
    });
    c.valid("OpenCvCalibration", &calibration);
    let text = calibration.to_string();
    assert!(retroloc_proto::camera::parse_any_camera(&text).is_ok());
}

/// The two-floor map with `change` applied to its JSON.
fn broken_map(change: impl FnOnce(&mut Value)) -> Value {
    let scene = Scene::builtin("two-floor").expect("the two-floor scene");
    let mut map = serde_json::to_value(MapFile::from_map(&scene.map)).expect("serialises");
    change(&mut map);
    map
}

#[test]
fn structural_faults_are_refused_by_the_schema_and_the_parser_alike() {
    let c = Checker::new();
    let maps = [
        broken_map(|m| m["building"] = json!("Demo Hall")),
        broken_map(|m| m["floors"] = json!([])),
        broken_map(|m| m["floors"][0]["markers"][0]["position_m"] = json!([1.0, 2.0])),
        broken_map(|m| m["floors"][0]["markers"][0]["id"] = json!(-3)),
        broken_map(|m| m["floors"][0]["markers"][0]["id"] = json!(3.5)),
        broken_map(|m| {
            let t = m["marker_types"]
                .as_object_mut()
                .expect("a marker type")
                .values_mut()
                .next()
                .expect("a marker type");
            t["grid"] = json!(9);
        }),
        broken_map(|m| {
            let t = m["marker_types"]
                .as_object_mut()
                .expect("a marker type")
                .values_mut()
                .next()
                .expect("a marker type");
            t["cell_mm"] = json!(10);
        }),
        broken_map(|m| m["floors"][0]["ordinal"] = json!(2_147_483_648u64)),
        broken_map(|m| {
            m["anchor"] = json!({"latitude_deg": 91.0, "longitude_deg": 0.0});
        }),
    ];
    for map in maps {
        assert!(c.check("MapFile", &map).is_err(), "the schema takes {map}");
        let parsed = serde_json::from_value::<MapFile>(map.clone())
            .map_err(|e| e.to_string())
            .and_then(|m| m.compile().map(|_| ()).map_err(|e| e.to_string()));
        assert!(parsed.is_err(), "the parser takes {map}");
    }
    let camera =
        json!({"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5});
    let cameras = [
        json!({"width": 0, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5}),
        json!({"width": 640, "height": 480, "fx": -1.0, "fy": 382.0, "cx": 319.5, "cy": 239.5}),
        json!({"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5, "dsit": []}),
        json!({"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5, "gamma": 9.0}),
        json!({"width": 640.5, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5}),
    ];
    c.valid("CameraFile", &camera);
    assert!(CameraFile::parse(&camera.to_string()).is_ok());
    for bad in cameras {
        assert!(
            c.check("CameraFile", &bad).is_err(),
            "the schema takes {bad}"
        );
        assert!(
            CameraFile::parse(&bad.to_string()).is_err(),
            "the parser takes {bad}"
        );
    }
    // A whole number written as a float is an integer for both.
    let whole =
        json!({"width": 640.0, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5});
    c.valid("CameraFile", &whole);
    assert!(CameraFile::parse(&whole.to_string()).is_ok());
}

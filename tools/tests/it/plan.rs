//! `retroloc plan` and `retroloc coverage`: a plan for a 4 × 3 m floor
//! reaches its coverage target with far-apart IDs and a valid map, the same
//! coverage reads back from the written map, a wider target fails saying
//! why, and bad flags are refused naming them.

use retroloc_core::CameraModel;
use retroloc_proto::CameraFile;
use serde_json::Value;

use crate::support::{retroloc_fails, retroloc_ok};

fn camera(dir: &std::path::Path) -> String {
    let path = dir.join("camera.json");
    let text = serde_json::to_string(&CameraFile::from_model(&CameraModel::reference())).unwrap();
    std::fs::write(&path, text).unwrap();
    path.to_string_lossy().into_owned()
}

/// `retroloc plan` for a 4 × 3 m floor under a 2.7 m ceiling, writing
/// map.json, with the camera file `cam`, then `extra`.
fn plan_args<'a>(cam: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "plan",
        "--width-m",
        "4",
        "--depth-m",
        "3",
        "--ceiling-m",
        "2.7",
        "--camera",
        cam,
        "-o",
        "map.json",
    ];
    v.extend(extra);
    v
}

const VIEW: [&str; 6] = [
    "--tilt-deg",
    "10",
    "--step-m",
    "0.2",
    "--heights-m",
    "1.3,1.8",
];

#[test]
fn a_plan_reaches_its_target_and_its_map_reads_back_the_same_coverage() {
    let dir = tempfile::tempdir().unwrap();
    let cam = camera(dir.path());
    let mut args = plan_args(
        &cam,
        &[
            "--marker",
            "large",
            "--target-pct",
            "90",
            "--heatmap",
            "plan.png",
            "--json",
        ],
    );
    args.extend(VIEW);
    let plan: Value = serde_json::from_str(retroloc_ok(dir.path(), &args).trim()).unwrap();
    eprintln!("{plan}");
    let floor = &plan["floor"];
    assert!(floor["at_least_2_pct"].as_f64().unwrap() >= 90.0, "{plan}");
    let spacing = plan["spacing_m"].as_f64().unwrap();
    assert!((0.25..4.0).contains(&spacing), "{plan}");
    let map = retroloc_proto::files::read_map(&dir.path().join("map.json")).unwrap();
    assert_eq!(map.markers.len() as u64, floor["markers"].as_u64().unwrap());
    let ids: Vec<u64> = map.markers.iter().map(|m| m.id).collect();
    let closest = retroloc_core::ids::closest_pair(4, &ids).unwrap().unwrap();
    assert!(closest.distance >= 3, "{closest:?}");
    let png = image::open(dir.path().join("plan.png")).unwrap();
    assert_eq!(png.width() % 8, 0);

    // `coverage` of the written map over the floor gives the plan's report;
    // over its markers' extent grown by 1 m (beyond the walls) less.
    let mut args = vec![
        "coverage", "map.json", "--camera", &cam, "--json", "--area-m", "0,0,4,3",
    ];
    args.extend(VIEW);
    let cov: Value = serde_json::from_str(retroloc_ok(dir.path(), &args).trim()).unwrap();
    assert_eq!(&cov["floors"][0], floor, "{cov}");
    let mut args = vec!["coverage", "map.json", "--camera", &cam, "--json"];
    args.extend(VIEW);
    let wide: Value = serde_json::from_str(retroloc_ok(dir.path(), &args).trim()).unwrap();
    let share = |v: &Value| v["at_least_2_pct"].as_f64().unwrap();
    assert!(share(&wide["floors"][0]) < share(floor), "{wide}");
}

#[test]
fn an_unreachable_target_and_bad_flags_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let cam = camera(dir.path());
    let with = |extra: &[&'static str]| plan_args(&cam, extra);
    // Small markers seen from 1.8 m below a 2.7 m ceiling at 40°: no spacing.
    retroloc_fails(
        dir.path(),
        &with(&[
            "--tilt-deg",
            "40",
            "--heights-m",
            "1.0,1.8",
            "--step-m",
            "0.25",
        ]),
        &["no spacing", "95 %", "--marker large"],
    );
    retroloc_fails(
        dir.path(),
        &with(&["--marker", "tiny"]),
        &["--marker", "tiny"],
    );
    retroloc_fails(
        dir.path(),
        &with(&["--heights-m", "1.9,1.2"]),
        &["--heights-m"],
    );
    retroloc_fails(dir.path(), &with(&["--tilt-deg", "95"]), &["--tilt-deg"]);
    let mut low = plan_args(&cam, &[]);
    low[6] = "1.5";
    retroloc_fails(dir.path(), &low, &["--ceiling-m"]);
    retroloc_fails(
        dir.path(),
        &["coverage", "missing.json", "--camera", &cam],
        &["missing.json"],
    );
    retroloc_fails(
        dir.path(),
        &[
            "coverage", "map.json", "--camera", &cam, "--area-m", "3,0,1,2",
        ],
        &["--area-m"],
    );
}

#[test]
fn a_plan_for_an_l_shaped_outline_puts_markers_only_over_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    let cam = camera(dir.path());
    // A 6 x 4 m floor less its 3 x 2 m top-right corner, with a 1 m
    // courtyard cut out, as a GeoJSON feature in metres.
    let outline = r#"{"type": "Feature", "properties": {"name": "L"}, "geometry": {
        "type": "Polygon", "coordinates": [
        [[0, 0], [6, 0], [6, 2], [3, 2], [3, 4], [0, 4], [0, 0]],
        [[1, 1], [2, 1], [2, 2], [1, 2], [1, 1]]]}}"#;
    std::fs::write(dir.path().join("floor.geojson"), outline).unwrap();
    let mut args = vec![
        "plan",
        "--outline",
        "floor.geojson",
        "--ceiling-m",
        "2.7",
        "--camera",
        &cam,
        "-o",
        "map.json",
        "--marker",
        "large",
        "--target-pct",
        "90",
        "--heatmap",
        "plan.png",
        "--json",
    ];
    args.extend(VIEW);
    let plan: Value = serde_json::from_str(retroloc_ok(dir.path(), &args).trim()).unwrap();
    let floor = &plan["floor"];
    assert!(floor["at_least_2_pct"].as_f64().unwrap() >= 90.0, "{plan}");
    assert_eq!(floor["area_m2"], 17.0, "{plan}");
    let map = retroloc_proto::files::read_map(&dir.path().join("map.json")).unwrap();
    for m in &map.markers {
        let t = m.floor_from_marker.translation.vector;
        let in_cut = t.x > 3.0 && t.y > 2.0;
        let in_courtyard = (1.0..2.0).contains(&t.x) && (1.0..2.0).contains(&t.y);
        assert!(
            !in_cut && !in_courtyard,
            "marker {} at {t:?} is off the floor",
            m.id
        );
    }
    // `coverage` of the written map over the same outline reads back the
    // plan's report; a floor the map does not have is refused.
    let mut cov = vec![
        "coverage",
        "map.json",
        "--camera",
        &cam,
        "--json",
        "--outline",
        "floor.geojson",
    ];
    cov.extend(VIEW);
    let back: Value = serde_json::from_str(retroloc_ok(dir.path(), &cov).trim()).unwrap();
    assert_eq!(&back["floors"][0], floor, "{back}");
    cov[6] = "9F=floor.geojson";
    retroloc_fails(dir.path(), &cov, &["--outline", "no floor \"9F\""]);
    // Off the floor is grey in the heat map: its top-right pixel.
    let png = image::open(dir.path().join("plan.png")).unwrap().to_rgb8();
    assert_eq!(png.get_pixel(png.width() - 1, 0).0, [225, 225, 225]);

    std::fs::write(
        dir.path().join("bad.geojson"),
        r#"{"type": "Point", "coordinates": [0, 0]}"#,
    )
    .unwrap();
    let mut bad = args.clone();
    bad[2] = "bad.geojson";
    retroloc_fails(dir.path(), &bad, &["bad.geojson", "not a polygon"]);
    let mut both = args.clone();
    both.extend(["--width-m", "4"]);
    retroloc_fails(dir.path(), &both, &["--width-m", "--outline"]);
}

#[test]
fn a_plan_of_both_sizes_alternates_them_like_a_chequerboard() {
    let dir = tempfile::tempdir().unwrap();
    let cam = camera(dir.path());
    let mut args = plan_args(
        &cam,
        &["--marker", "small,large", "--target-pct", "80", "--json"],
    );
    args.extend(VIEW);
    let plan: Value = serde_json::from_str(retroloc_ok(dir.path(), &args).trim()).unwrap();
    assert!(
        plan["floor"]["at_least_2_pct"].as_f64().unwrap() >= 80.0,
        "{plan}"
    );
    let spacing = plan["spacing_m"].as_f64().unwrap();
    let map = retroloc_proto::files::read_map(&dir.path().join("map.json")).unwrap();
    let mut names: Vec<&str> = map.marker_types.iter().map(|t| t.name.as_str()).collect();
    names.sort_unstable();
    assert_eq!(names, ["large", "small"]);
    assert!(
        map.markers.iter().any(|m| m.type_index == 0)
            && map.markers.iter().any(|m| m.type_index == 1)
    );
    // Neighbours along the grid are of the other size.
    for a in &map.markers {
        for b in &map.markers {
            let d = (a.floor_from_marker.translation.vector
                - b.floor_from_marker.translation.vector)
                .norm();
            if (d - spacing).abs() < 1e-6 {
                assert_ne!(
                    a.type_index, b.type_index,
                    "{} and {} side by side",
                    a.id, b.id
                );
            }
        }
    }
    retroloc_fails(
        dir.path(),
        &plan_args(&cam, &["--marker", "small,small"]),
        &["--marker", "twice"],
    );
}

//! `retroloc survey` on the start of the survey scene's walk: the markers
//! it passes under measured from three anchors, written as a map with
//! their uncertainties, scored against the scene's truth.

use crate::support::{retroloc_fails, retroloc_ok};

/// Writes `start.json`: the walk's map with only the markers `keep`.
fn write_start(dir: &std::path::Path, keep: &[u64]) {
    let text = std::fs::read_to_string(dir.join("walk/map.json")).unwrap();
    let mut map: serde_json::Value = serde_json::from_str(&text).unwrap();
    for floor in map["floors"].as_array_mut().unwrap() {
        floor["markers"]
            .as_array_mut()
            .unwrap()
            .retain(|m| keep.contains(&m["id"].as_u64().unwrap()));
    }
    std::fs::write(dir.join("start.json"), map.to_string()).unwrap();
}

/// `retroloc survey` of `walk/` from `start.json` into `out`, then `extra`.
fn survey_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "survey",
        "walk",
        "--camera",
        "walk/camera.json",
        "--map",
        "start.json",
        "-o",
        out,
    ];
    v.extend(extra);
    v
}

#[test]
fn a_walk_under_the_ceiling_measures_its_markers_from_three_anchors() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_ok(dir.path(), &["sim", "survey", "walk", "--frames", "70"]);
    write_start(dir.path(), &[0, 3, 53]);
    let args = survey_args(
        "surveyed.json",
        &[
            "--anchors",
            "0,3,53",
            "--truth",
            "walk/map.json",
            "--json",
            "--ceiling-plane",
            "1",
        ],
    );
    let report: serde_json::Value = serde_json::from_str(&retroloc_ok(dir.path(), &args)).unwrap();
    assert_eq!(report["pairs"], 70, "{report}");
    let markers = report["markers"].as_u64().unwrap();
    assert!(markers >= 15, "{report}");
    let truth = &report["truth"];
    assert_eq!(truth["wrong_type"], 0, "{truth}");
    let (mean, max) = (
        truth["position_mean_mm"].as_f64().unwrap(),
        truth["position_max_mm"].as_f64().unwrap(),
    );
    assert!(mean < 1.5 && max < 4.0, "{truth}");
    assert!(truth["rotation_max_deg"].as_f64().unwrap() < 0.5, "{truth}");
    assert!(
        report["duplicates"].as_array().unwrap().is_empty(),
        "{report}"
    );

    // The written map: every surveyed marker but the anchors carries its
    // uncertainty, and it is a map the other commands read.
    let text = std::fs::read_to_string(dir.path().join("surveyed.json")).unwrap();
    let map: serde_json::Value = serde_json::from_str(&text).unwrap();
    let written: Vec<&serde_json::Value> = map["floors"][0]["markers"]
        .as_array()
        .unwrap()
        .iter()
        .collect();
    assert_eq!(written.len() as u64, markers, "{map}");
    for m in &written {
        let anchor = [0, 3, 53].contains(&m["id"].as_u64().unwrap());
        assert_eq!(m.get("uncertainty").is_none(), anchor, "{m}");
        if let Some(u) = m.get("uncertainty") {
            let sigmas = u["position_sigma_m"].as_array().unwrap();
            assert!(
                sigmas
                    .iter()
                    .all(|s| s.as_f64().unwrap() > 0.0 && s.as_f64().unwrap() < 0.01),
                "{m}"
            );
            assert!(u["frames"].as_u64().unwrap() >= 3, "{m}");
        }
    }
    retroloc_ok(
        dir.path(),
        &["ids", "--check", "surveyed.json", "--min-distance", "2"],
    );
}

#[test]
fn a_survey_refuses_anchors_the_start_map_does_not_hold() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_ok(dir.path(), &["sim", "survey", "walk", "--frames", "2"]);
    write_start(dir.path(), &[0, 3, 53]);
    let args = survey_args("out.json", &["--anchors", "0,3,54"]);
    retroloc_fails(dir.path(), &args, &["anchor 54", "not in the start map"]);
    let args = survey_args("out.json", &["--anchors", "0,3"]);
    retroloc_fails(dir.path(), &args, &["three anchors", "got 2"]);
    assert!(!dir.path().join("out.json").exists());
}

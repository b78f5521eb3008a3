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
    survey_args_of("walk", out, extra)
}

/// Anchors 0, 3 and 53, scored against the walk's truth as JSON, with the
/// ceiling-plane prior.
const SCORED_WITH_PLANE: [&str; 7] = [
    "--anchors",
    "0,3,53",
    "--truth",
    "walk/map.json",
    "--json",
    "--ceiling-plane",
    "1",
];

/// [`survey_args`] of the walk `walk` (a folder or a file of lines).
fn survey_args_of<'a>(walk: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "survey",
        walk,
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
    let args = survey_args("surveyed.json", &SCORED_WITH_PLANE);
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

/// A walk streamed to a server as a wearable does (`retroloc run --pairs
/// --record`), its recording downloaded as the server keeps it, and
/// surveyed: the same markers as from the folder, within the survey's
/// targets.
#[test]
fn a_walk_streamed_with_record_is_surveyed_from_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_ok(dir.path(), &["sim", "survey", "walk", "--frames", "70"]);
    write_start(dir.path(), &[0, 3, 53]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let scene = retroloc_sim::Scene::builtin("survey").unwrap();
    let server = runtime
        .block_on(retroloc_tools::demo::LocalServer::start(
            "127.0.0.1:0".parse().unwrap(),
            &scene,
        ))
        .unwrap();
    let url = server.http_url();
    retroloc_ok(
        dir.path(),
        &[
            "run",
            "--pairs",
            "walk",
            "--server",
            &url,
            "--token",
            &server.submit_token,
            "--building",
            &server.building,
            "--user",
            "surveyor",
            "--mode",
            "pairs",
            "--record",
            "--fps",
            "200",
        ],
    );
    let store = server.state().store();
    let mut ended = None;
    for _ in 0..200 {
        let list = runtime
            .block_on(store.recordings(server.building.clone()))
            .unwrap();
        if let [r] = &list[..] {
            if r.ended {
                ended = Some(r.clone());
                break;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    let info = ended.expect("one recording, ended, within 5 s");
    assert_eq!((info.user.as_str(), info.observations), ("surveyor", 70));
    let (_, lines) = runtime
        .block_on(store.recording(server.building.clone(), info.id.clone()))
        .unwrap();
    std::fs::write(dir.path().join("walk.ndjson"), lines).unwrap();

    let survey_of = |walk: &str| -> serde_json::Value {
        let mut extra = SCORED_WITH_PLANE.to_vec();
        extra.push("--corners-only");
        let args = survey_args_of(walk, "out.json", &extra);
        serde_json::from_str(&retroloc_ok(dir.path(), &args)).unwrap()
    };
    let (folder, recorded) = (survey_of("walk"), survey_of("walk.ndjson"));
    assert_eq!(recorded["pairs"], 70, "{recorded}");
    // Corners alone either way (a recording has no cells): the same
    // markers. The folder is read twice, the second time with the
    // surveyed map (thin frames from their bars, soft reads of faint
    // markers); the recording holds the live detector's corners, read
    // once. So the folder's survey is no worse, and the recording's is a
    // survey all the same (within the survey's targets of 1 mm mean and
    // 3 mm max).
    let ids = |r: &serde_json::Value| -> Vec<u64> {
        r["marker_list"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["id"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(ids(&recorded), ids(&folder));
    for (key, bound) in [("position_mean_mm", 1.0), ("position_max_mm", 3.0)] {
        let (a, b) = (
            recorded["truth"][key].as_f64().unwrap(),
            folder["truth"][key].as_f64().unwrap(),
        );
        assert!(
            a < bound && b <= a + 0.05,
            "{key}: {a} from the recording, {b} from the folder"
        );
    }
}

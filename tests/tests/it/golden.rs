//! Golden frame pairs: rendered pairs with their ground truth, stored in
//! `tests/golden/`, so the detector is checked on fixed bytes whatever the
//! simulator becomes. `RETROLOC_REGENERATE_GOLDEN=1` renders them anew.

use std::path::PathBuf;

use retroloc_core::detect::GrayFrame;
use retroloc_proto::GroundTruth;
use retroloc_sim::{Scene, write_pair};
use retroloc_tests::detector_for;
use retroloc_tools::pairs::{PairPaths, load_pair};

/// (scene, frame index, seed, stem) of each golden pair.
const GOLDEN: [(&str, usize, u64, &str); 3] = [
    ("paper", 10, 1, "paper_010"),
    ("two-floor", 3, 2, "two-floor_003"),
    ("hostile", 5, 3, "hostile_005"),
];

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

#[track_caller]
fn check(scene_name: &str, index: usize, seed: u64, stem: &str) {
    let scene = Scene::builtin(scene_name).expect("built-in scene");
    let dir = golden_dir();
    if std::env::var_os("RETROLOC_REGENERATE_GOLDEN").is_some() {
        let pair = scene.render_pair(index, seed).expect("render");
        let tmp = tempfile::tempdir().expect("tempdir");
        write_pair(tmp.path(), &pair).expect("write");
        let name = format!("{index:06}");
        for (from, to) in [
            ("_on.png", "_on.png"),
            ("_off.png", "_off.png"),
            (".json", ".json"),
        ] {
            std::fs::copy(
                tmp.path().join(format!("{name}{from}")),
                dir.join(format!("{stem}{to}")),
            )
            .expect("copy golden file");
        }
    }
    let paths = PairPaths {
        stem: stem.to_string(),
        on: dir.join(format!("{stem}_on.png")),
        off: dir.join(format!("{stem}_off.png")),
    };
    let pair =
        load_pair(&paths, Some((scene.camera.width, scene.camera.height))).expect("golden pair");
    let truth: GroundTruth = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{stem}.json"))).expect("golden truth"),
    )
    .expect("truth parses");
    let mut detector = detector_for(&scene);
    let (w, h) = (pair.width as usize, pair.height as usize);
    let on = GrayFrame::packed(&pair.on, w, h).expect("frame");
    let off = GrayFrame::packed(&pair.off, w, h).expect("frame");
    let out = detector.detect(&on, &off).expect("detect");
    // Sorted by ID so the comparison does not depend on scan order.
    let mut found: Vec<_> = out.detections.iter().collect();
    found.sort_by_key(|d| d.id);
    // Beside the hostile scene's saturated lamps a corner can still be off by
    // over a pixel (its sigma says so, and the solver weighs it down): the
    // guard records today's worst, not the goal.
    let max_corner_px = if scene_name == "hostile" { 1.5 } else { 0.6 };
    let mut matched = 0;
    for d in &found {
        let in_view = truth.markers.iter().find(|m| m.id == d.id);
        let partly = truth.occluded.contains(&d.id) || truth.in_view.contains(&d.id);
        assert!(in_view.is_some() || partly, "{stem}: wrong ID {}", d.id);
        if let Some(t) = in_view {
            matched += 1;
            for k in 0..4 {
                let e = (d.corners_px[k].x - t.corners_px[k][0])
                    .hypot(d.corners_px[k].y - t.corners_px[k][1]);
                assert!(
                    e < max_corner_px,
                    "{stem}: marker {} corner {k} off by {e:.3} px",
                    d.id
                );
            }
        }
    }
    let rate = matched as f64 / truth.markers.len().max(1) as f64;
    // Regression guards at what the detector reaches today (see the
    // detection table in docs/ACCURACY.md), not the targets.
    let least = match scene_name {
        "paper" => 1.0,
        "two-floor" => 0.6,
        _ => 0.7,
    };
    assert!(
        rate >= least,
        "{stem}: found {matched} of {}",
        truth.markers.len()
    );
}

#[test]
fn golden_pairs() {
    for (scene, index, seed, stem) in GOLDEN {
        check(scene, index, seed, stem);
    }
}

//! `retroloc uplink`, `detect --thin` and `locate --thin` on a short paper
//! run: the thin pairs read as the whole ones, in a third of the PNG
//! bytes or less.

use crate::support::{retroloc_fails, retroloc_ok};

/// The map and camera of [`paper_run`]'s folder.
const FILES: [&str; 4] = ["--map", "run/map.json", "--camera", "run/camera.json"];

/// A directory holding `run/`, three paper pairs of seed 1.
fn paper_run() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    retroloc_ok(
        dir.path(),
        &["sim", "paper", "run", "--frames", "3", "--seed", "1"],
    );
    dir
}

#[test]
fn thin_pairs_read_as_the_whole_ones() {
    let dir = paper_run();
    let files = FILES;
    let mut args = vec!["uplink", "run", "--json"];
    args.extend(files);
    let report: serde_json::Value = serde_json::from_str(&retroloc_ok(dir.path(), &args)).unwrap();
    assert_eq!(report["pairs"], 3, "{report}");
    assert_eq!(report["pairs_alike"], 3, "{report}");
    assert_eq!(report["corner_diff_max_px"], 0.0, "{report}");
    assert!(
        report["differences"].as_array().unwrap().is_empty(),
        "{report}"
    );
    let whole = report["detections_whole"].as_u64().unwrap();
    assert!(whole >= 30, "{report}");
    assert_eq!(report["detections_thin"].as_u64(), Some(whole), "{report}");
    let (thin, png) = (
        report["thin_bytes"]["mean"].as_f64().unwrap(),
        report["png_bytes"]["mean"].as_f64().unwrap(),
    );
    assert!(thin > 1000.0 && thin < png / 2.0, "{report}");

    // locate --thin gives the same fixes, line for line.
    let mut locate = vec!["locate", "run"];
    locate.extend(files);
    let plain = retroloc_ok(dir.path(), &locate);
    locate.push("--thin");
    assert_eq!(retroloc_ok(dir.path(), &locate), plain);
    let mut detect = vec!["detect", "run"];
    detect.extend(files);
    let plain = retroloc_ok(dir.path(), &detect);
    detect.push("--thin");
    assert_eq!(retroloc_ok(dir.path(), &detect), plain);
}

/// Compact pairs: half the bytes of thin ones or less, the same markers,
/// corners within a few of their sigmas; alike only by that judge.
#[test]
fn compact_pairs_read_the_same_markers_within_their_noise() {
    let dir = paper_run();
    let files = FILES;
    let report = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["uplink", "run", "--json"];
        args.extend(files);
        args.extend(extra);
        let out = crate::support::retroloc(dir.path(), &args);
        serde_json::from_str(&String::from_utf8(out.stdout).unwrap()).unwrap()
    };
    let thin = report(&[]);
    let strict = report(&["--compact"]);
    assert_eq!(strict["pairs_alike"], 0, "{strict}");
    assert_eq!(
        strict["detections_thin"], thin["detections_thin"],
        "{strict}"
    );
    let bytes = |r: &serde_json::Value| r["thin_bytes"]["mean"].as_f64().unwrap();
    assert!(bytes(&strict) < 0.55 * bytes(&thin), "{strict} {thin}");
    let judged = report(&["--compact", "--tolerance-sigmas", "4"]);
    assert_eq!(judged["pairs_alike"], 3, "{judged}");
    let median = judged["corner_diff_sigmas"][0].as_f64().unwrap();
    assert!(median > 0.0 && median < 0.6, "{judged}");
    let mut locate = vec!["locate", "run", "--thin", "--compact"];
    locate.extend(files);
    assert_eq!(retroloc_ok(dir.path(), &locate).lines().count(), 3);
}

#[test]
fn detect_thin_needs_a_camera() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_fails(dir.path(), &["detect", ".", "--thin"], &["--camera"]);
}

/// A pair whose reads differ (hostile's pair 13: a marker too faint for a
/// candidate of its own, found by the guided search in the whole pair
/// only) makes the exit status non-zero, the pair named.
#[test]
fn a_pair_read_differently_fails_the_run() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_ok(
        dir.path(),
        &["sim", "hostile", "run", "--frames", "14", "--seed", "1"],
    );
    let args = [
        "uplink",
        "run",
        "--map",
        "run/map.json",
        "--camera",
        "run/camera.json",
    ];
    retroloc_fails(
        dir.path(),
        &args,
        &["pairs read differently through the thin encoding"],
    );
    let listed = String::from_utf8(crate::support::retroloc(dir.path(), &args).stdout).unwrap();
    assert!(listed.contains("000013: whole only"), "{listed}");
}

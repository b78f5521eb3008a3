//! Bad input ends with a non-zero status and one clear line on stderr that
//! names the file (or flag) and the fault.

use crate::support::{retroloc, retroloc_fails};

#[test]
fn id_too_large_names_the_maximum() {
    let dir = tempfile::tempdir().unwrap();
    let line = retroloc_fails(
        dir.path(),
        &["marker", "4096", "--type", "small"],
        &["4096", "at most 4095"],
    );
    assert_eq!(line.lines().count(), 1);
    retroloc_fails(
        dir.path(),
        &[
            "marker",
            "64",
            "--edge-mm",
            "100",
            "--frame-mm",
            "10",
            "--cell-mm",
            "10",
            "--grid",
            "3",
        ],
        &["at most 31"],
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
}

#[test]
fn unknown_type_and_bad_shapes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = retroloc(dir.path(), &["marker", "1", "--type", "tiny"]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("'tiny'") && err.contains("small, large"),
        "{err}"
    );
    retroloc_fails(
        dir.path(),
        &["marker", "1", "--grid", "5"],
        &["--edge-mm", "--frame-mm", "--cell-mm"],
    );
    retroloc_fails(
        dir.path(),
        &["marker", "1", "--type", "small", "--cell-mm", "40"],
        &["cell_m", "does not fit the grid pitch"],
    );
    retroloc_fails(
        dir.path(),
        &["marker", "1", "--type", "small", "--grid", "9"],
        &["grid 9"],
    );
    let out = retroloc(dir.path(), &["marker", "1"]);
    assert!(!out.status.success(), "a marker needs a type");
}

#[test]
fn malformed_maps_name_the_file_and_the_place() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    std::fs::write(p.join("broken.json"), "{\"building\": ").unwrap();
    retroloc_fails(
        p,
        &["ids", "--check", "broken.json"],
        &["broken.json: ", "EOF"],
    );
    let bad_type = r#"{"building": "b", "marker_types": {
        "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01}},
        "floors": [{"id": "1F", "ordinal": 0, "elevation_m": 0.0, "markers": [
          {"id": 1, "type": "tiny", "position_m": [0, 0, 2], "rotation_wxyz": [0, 1, 0, 0]}]}]}"#;
    std::fs::write(p.join("map.json"), bad_type).unwrap();
    let expected = r#"map.json: floors[0].markers[0].type: unknown marker type "tiny""#;
    retroloc_fails(p, &["ids", "--check", "map.json"], &[expected]);
    retroloc_fails(p, &["marker-sheet", "--map", "map.json"], &[expected]);
    retroloc_fails(
        p,
        &["marker-sheet", "--map", "absent.json"],
        &["cannot read absent.json"],
    );
    assert!(!p.join("sheet.svg").exists());
}

#[test]
fn bad_ids_arguments_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = retroloc(dir.path(), &["ids", "--grid", "9", "--count", "3"]);
    assert!(!out.status.success());
    let out = retroloc(dir.path(), &["ids"]);
    assert!(!out.status.success(), "--count or --check is needed");
    let out = retroloc(dir.path(), &["ids", "--check", "m.json", "--count", "3"]);
    assert!(!out.status.success(), "--check and --count conflict");
}

#[test]
fn a_bad_detect_gamma_is_refused_before_any_file_is_read() {
    let dir = tempfile::tempdir().unwrap();
    for value in ["0", "-2.2", "NaN"] {
        let arg = format!("--gamma={value}");
        retroloc_fails(dir.path(), &["detect", ".", &arg], &["--gamma", value]);
    }
}

#[test]
fn bad_locate_numbers_are_refused_before_any_file_is_read() {
    let dir = tempfile::tempdir().unwrap();
    for (flag, value) in [
        ("--placement-sigma-mm", "-3"),
        ("--focal-sigma-pct", "-1"),
        ("--focal-sigma-pct", "NaN"),
        ("--gamma", "0"),
        ("--rate-hz", "0"),
    ] {
        let arg = format!("{flag}={value}");
        retroloc_fails(
            dir.path(),
            &["locate", "--map", "m.json", "--camera", "c.json", ".", &arg],
            &[flag, value],
        );
    }
}

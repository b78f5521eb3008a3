//! The `retroloc-wearable` command line: what it requires, and that its
//! faults end as one line naming them.

use std::process::Command;

fn wearable(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_retroloc-wearable"))
        .args(args)
        .env_remove("RETROLOC_TOKEN")
        .output()
        .expect("run retroloc-wearable");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_session_needs_a_building_and_a_token_and_local_needs_a_map() {
    let (ok, err) = wearable(&["--camera", "camera.json"]);
    assert!(!ok);
    assert!(
        err.contains("--token") && err.contains("--building"),
        "{err}"
    );
    let (ok, err) = wearable(&["--local", "--camera", "camera.json"]);
    assert!(!ok);
    assert!(err.contains("--map"), "{err}");
}

#[test]
fn local_mode_reads_its_files_before_any_device() {
    let dir = tempfile::tempdir().unwrap();
    let camera = dir.path().join("camera.json");
    std::fs::write(
        &camera,
        r#"{"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5}"#,
    )
    .unwrap();
    let map = dir.path().join("map.json");
    let camera = camera.to_str().unwrap();
    let (ok, err) = wearable(&[
        "--local",
        "--camera",
        camera,
        "--map",
        map.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        err.starts_with("error: cannot read ") && err.contains("map.json"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

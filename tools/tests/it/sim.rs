//! `retroloc sim`: a short run of a built-in scene writes pairs, truth, map
//! and camera; bad scenes and options fail with one clear line.

use crate::support::{retroloc, retroloc_fails, retroloc_ok};

#[test]
fn a_short_run_writes_pairs_and_truth() {
    let dir = tempfile::tempdir().unwrap();
    let list = retroloc_ok(dir.path(), &["sim", "--list"]);
    let first = list.lines().next().expect("a built-in scene");
    let out = retroloc_ok(
        dir.path(),
        &["sim", first, "run", "--frames", "2", "--seed", "3"],
    );
    assert_eq!(out.lines().count(), 1, "one summary line: {out}");
    assert!(out.contains("2 pairs written to run"), "{out}");
    let run = dir.path().join("run");
    for f in [
        "map.json",
        "camera.json",
        "000000_on.png",
        "000000_off.png",
        "000001.json",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("000000.json")).unwrap()).unwrap();
    assert!(
        truth["floor"].is_string() && truth["position_m"].is_array(),
        "{truth}"
    );
    // What the run wrote is a valid map for the other subcommands.
    retroloc_ok(dir.path(), &["ids", "--check", "run/map.json"]);
}

#[test]
fn unknown_scenes_and_bad_options_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    retroloc_fails(
        dir.path(),
        &["sim", "no-such-scene", "out"],
        &["no-such-scene", "built-in scenes"],
    );
    retroloc_fails(
        dir.path(),
        &["sim", "paper", "out", "--frames", "0"],
        &["--frames"],
    );
    std::fs::write(dir.path().join("scene.json"), "{").unwrap();
    retroloc_fails(dir.path(), &["sim", "scene.json", "out"], &["scene.json"]);
    assert!(!dir.path().join("out").exists());
}

#[test]
fn print_scene_gives_a_scene_file_that_renders_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let text = retroloc_ok(dir.path(), &["sim", "hostile", "--print-scene"]);
    let printed = retroloc_sim::Scene::parse(&text, "printed.json").expect("a scene file");
    let builtin = retroloc_sim::Scene::builtin("hostile").unwrap();
    assert_eq!(printed.trajectory, builtin.trajectory);
    assert_eq!(printed.conditions, builtin.conditions);
    assert_eq!(printed.camera, builtin.camera);
    // Edited and rendered like any scene file.
    let mut file: serde_json::Value = serde_json::from_str(&text).unwrap();
    file["trajectory"]["surge_m"] = 0.03.into();
    std::fs::write(dir.path().join("mine.json"), file.to_string()).unwrap();
    let out = retroloc_ok(dir.path(), &["sim", "mine.json", "run", "--frames", "1"]);
    assert!(out.contains("1 pairs written to run"), "{out}");
    let bare = retroloc(dir.path(), &["sim", "--print-scene"]);
    assert!(!bare.status.success() && bare.stdout.is_empty());
    assert!(String::from_utf8_lossy(&bare.stderr).contains("<SCENE>"));
}

#[test]
fn the_brisk_scene_file_in_the_repository_loads() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../sim/scenes/hostile-brisk.json"
    );
    let scene = retroloc_sim::Scene::load(path).expect("sim/scenes/hostile-brisk.json");
    assert_eq!(scene.name, "hostile-brisk");
    let (a, b) = (scene.pose(0, 1).unwrap(), scene.pose(1, 1).unwrap());
    let speed = (b.floor_from_camera.translation.vector - a.floor_from_camera.translation.vector)
        .norm()
        * 15.0;
    assert!((1.0..2.0).contains(&speed), "{speed} m/s");
}

//! Localization end to end on simulator renders: detector, solver and
//! tracker against the exact ground truth of each built-in scene, and the
//! `retroloc locate` command on a folder written by `retroloc_sim`.
//!
//! Bounds are a little looser than the figures measured on these very
//! pairs (docs/ACCURACY.md has the full runs), so they guard regressions
//! without being flaky.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::Isometry3;
use retroloc_core::pose::{Fix, NoFix, Solver, SolverConfig};
use retroloc_core::smooth::{MeasuredPosition, SmootherConfig, TrackedPair, smooth_recording};
use retroloc_core::track::{TrackState, Tracker, TrackerConfig};
use retroloc_proto::LocateLine;
use retroloc_sim::{RenderedPair, RunOptions, Scene, write_run};
use retroloc_tests::{detect, detector_for};

/// Errors of one pose against the truth: position (m) and rotation (deg).
fn errors(pose: &Isometry3<f64>, pair: &RenderedPair) -> (f64, f64) {
    let truth = &pair.pose_on.floor_from_camera;
    (
        (pose.translation.vector - truth.translation.vector).norm(),
        pose.rotation.angle_to(&truth.rotation).to_degrees(),
    )
}

/// Worst errors, fixes and pairs with a whole marker over some pairs.
#[derive(Debug, Default)]
struct Tally {
    with_marker: usize,
    fixes: usize,
    sum_pos_m: f64,
    max_pos_m: f64,
    max_rot_deg: f64,
}

impl Tally {
    fn add(&mut self, pair: &RenderedPair, fix: &Result<Fix, NoFix>, scene: &Scene) {
        self.with_marker += usize::from(!pair.truth.markers.is_empty());
        let Ok(fix) = fix else {
            return;
        };
        self.fixes += 1;
        assert_eq!(
            fix.floor_index, pair.pose_on.floor_index,
            "frame {}: wrong floor",
            pair.index
        );
        let visible: Vec<u64> = pair.truth.markers.iter().map(|m| m.id).collect();
        for id in &fix.markers {
            assert!(
                visible.contains(id)
                    || pair.truth.occluded.contains(id)
                    || pair.truth.in_view.contains(id),
                "frame {}: marker {id} of {} is not in view",
                pair.index,
                scene.name
            );
        }
        let (pos, rot) = errors(&fix.floor_from_camera, pair);
        self.sum_pos_m += pos;
        self.max_pos_m = self.max_pos_m.max(pos);
        self.max_rot_deg = self.max_rot_deg.max(rot);
    }

    fn mean_pos_m(&self) -> f64 {
        self.sum_pos_m / self.fixes.max(1) as f64
    }
}

/// Each pair on its own.
fn alone(scene_name: &str, frames: &[usize], seed: u64) -> Tally {
    let scene = Scene::builtin(scene_name).expect("built-in scene");
    let mut detector = detector_for(&scene);
    let mut solver = Solver::new(SolverConfig::default());
    let mut tally = Tally::default();
    for &i in frames {
        let pair = scene.render_pair(i, seed).expect("render");
        let dets = detect(&mut detector, &pair)
            .expect("detect")
            .detections
            .clone();
        let fix = solver.solve(&scene.map, &scene.camera, &dets, None);
        tally.add(&pair, &fix, &scene);
    }
    eprintln!("{scene_name} alone: {tally:?}");
    tally
}

#[test]
fn paper_pairs_alone_are_sub_millimetre() {
    let t = alone("paper", &[0, 23, 46, 69], 1);
    assert_eq!(t.fixes, t.with_marker, "{t:?}");
    // Measured: mean 0.24 mm, max 0.50 mm, 0.023 deg.
    assert!(t.mean_pos_m() < 0.0006 && t.max_pos_m < 0.0015, "{t:?}");
    assert!(t.max_rot_deg < 0.08, "{t:?}");
}

#[test]
fn two_floor_fixes_are_on_the_right_floor() {
    let t = alone("two-floor", &[0, 1, 2, 3, 4], 2);
    assert!(t.fixes + 1 >= t.with_marker, "{t:?}");
    // Measured: mean 0.59 mm, max 0.79 mm, 0.037 deg.
    assert!(t.mean_pos_m() < 0.0015 && t.max_pos_m < 0.003, "{t:?}");
    assert!(t.max_rot_deg < 0.12, "{t:?}");
}

/// One pair of a tracked walk.
struct TrackedStep {
    t_s: f64,
    pair: RenderedPair,
    fix: Result<Fix, NoFix>,
    state: Option<TrackState>,
}

/// The pairs `frames` of a scene at 15 Hz as one user's stream: each
/// solved with the track's prediction as its prior, then given to the
/// track.
fn tracked_walk(scene: &Scene, frames: std::ops::Range<usize>, seed: u64) -> Vec<TrackedStep> {
    let mut detector = detector_for(scene);
    let mut solver = Solver::new(SolverConfig::default());
    let mut tracker = Tracker::new(TrackerConfig::default());
    frames
        .map(|i| {
            let pair = scene.render_pair(i, seed).expect("render");
            let dets = detect(&mut detector, &pair)
                .expect("detect")
                .detections
                .clone();
            let t_s = i as f64 / 15.0;
            let prior = tracker.predict(t_s);
            let fix = solver.solve(&scene.map, &scene.camera, &dets, prior.as_ref());
            let state = tracker.update(t_s, fix.as_ref().ok());
            TrackedStep {
                t_s,
                pair,
                fix,
                state,
            }
        })
        .collect()
}

/// A stream of unrelated views with one to four markers each (the
/// two-floor scene with a sixth of its markers, docs/SIM.md): wherever a
/// pair's own fix is good, the track reports it there, on its floor, and
/// does not coast on the place or the floor of the pair before.
#[test]
fn a_track_of_unrelated_sparse_views_follows_each_good_fix() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/scenes/two-floor-sparse.json");
    let scene = Scene::load(path.to_str().unwrap()).expect("sparse scene");
    let walk = tracked_walk(&scene, 0..24, 3);
    let (mut good, mut jumps) = (0, 0);
    for step in &walk {
        let Ok(fix) = &step.fix else { continue };
        let truth_floor = step.pair.pose_on.floor_index;
        let (pos, _) = errors(&fix.floor_from_camera, &step.pair);
        if fix.floor_index != truth_floor || pos > 0.1 {
            continue;
        }
        good += 1;
        let state = step.state.as_ref().expect("a track from the first fix on");
        let (tracked, _) = errors(&state.floor_from_camera, &step.pair);
        assert_eq!(
            state.floor_index, truth_floor,
            "t {}: {:?}",
            step.t_s, state.fix_use
        );
        assert!(
            tracked < 0.1,
            "t {}: tracked {tracked} m off, {:?}",
            step.t_s,
            state.fix_use
        );
        jumps += usize::from(state.fix_use == retroloc_core::track::FixUse::Started);
    }
    // Nearly every view has a good fix, and most of them jump.
    assert!(good >= 20 && jumps >= 10, "good {good}, jumps {jumps}");
}

#[test]
fn hostile_pairs_tracked_use_no_wrong_marker() {
    let scene = Scene::builtin("hostile").expect("built-in scene");
    let (mut raw, mut tracked) = (Tally::default(), 0.0f64);
    for step in tracked_walk(&scene, 30..35, 3) {
        raw.add(&step.pair, &step.fix, &scene);
        if let Some(s) = &step.state {
            tracked = tracked.max(errors(&s.floor_from_camera, &step.pair).0);
        }
    }
    eprintln!("hostile tracked: raw {raw:?}, tracked max {tracked} m");
    assert!(raw.fixes + 1 >= raw.with_marker, "{raw:?}");
    // Measured: mean 0.48 mm, max 0.74 mm raw and tracked, 0.032 deg.
    assert!(
        raw.mean_pos_m() < 0.0015 && raw.max_pos_m < 0.003,
        "{raw:?}"
    );
    assert!(raw.max_rot_deg < 0.12, "{raw:?}");
    assert!(tracked < 0.003, "tracked max {tracked} m");
}

#[test]
fn hostile_walk_smoothed_beats_its_fixes() {
    let scene = Scene::builtin("hostile").expect("built-in scene");
    let walk = tracked_walk(&scene, 0..20, 5);
    let measured: Vec<Option<MeasuredPosition>> = walk
        .iter()
        .map(|s| s.fix.as_ref().ok().map(MeasuredPosition::of_fix))
        .collect();
    let pairs: Vec<TrackedPair<'_>> = walk
        .iter()
        .zip(&measured)
        .map(|(s, m)| TrackedPair {
            t_s: s.t_s,
            state: s.state.as_ref(),
            fix: m.as_ref(),
        })
        .collect();
    let out = smooth_recording(&pairs, &SmootherConfig::default()).expect("smooth");
    let (mut raw, mut smoothed) = (Tally::default(), Tally::default());
    for (step, p) in walk.iter().zip(&out.pairs) {
        raw.add(&step.pair, &step.fix, &scene);
        let mut moved = step.fix.clone();
        if let (Ok(f), Some(p)) = (&mut moved, p) {
            f.floor_from_camera.translation.vector = p.position.position_m;
        }
        smoothed.add(&step.pair, &moved, &scene);
    }
    eprintln!(
        "hostile smoothed: jerk {:?} from {} fixes; raw {raw:?}; smoothed {smoothed:?}",
        out.jerk_psd, out.likelihood_fixes
    );
    // Measured: 20 fixes, mean 0.33 -> 0.24 mm, max 0.66 -> 0.32 mm.
    assert_eq!(smoothed.fixes, raw.fixes);
    assert!(out.likelihood_fixes + 3 >= raw.fixes, "one stretch");
    assert!(
        smoothed.mean_pos_m() < raw.mean_pos_m() && smoothed.max_pos_m < raw.max_pos_m,
        "raw {raw:?}, smoothed {smoothed:?}"
    );
}

/// The `retroloc` binary of this build profile, built if needed (it is not
/// a dependency of this package, so cargo does not build it for us).
fn retroloc_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    // target/<profile>/deps/it-<hash> -> target/<profile>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf();
    let target_dir = profile_dir.parent().expect("target root").to_path_buf();
    let status = Command::new(env!("CARGO"))
        .args([
            "build",
            "--quiet",
            "-p",
            "retroloc-tools",
            "--bin",
            "retroloc",
        ])
        .env("CARGO_TARGET_DIR", &target_dir)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .status()
        .expect("run cargo build");
    assert!(status.success(), "cargo build of retroloc failed");
    profile_dir.join(format!("retroloc{}", std::env::consts::EXE_SUFFIX))
}

#[test]
fn locate_command_prints_one_line_per_pair_and_names_a_bad_map() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = Scene::builtin("paper").expect("built-in scene");
    let opts = RunOptions {
        frames: Some(3),
        ..RunOptions::default()
    };
    write_run(&scene, dir.path(), &opts, &mut |_, _| {}).expect("write run");
    let bin = retroloc_bin();
    let (map, camera) = (dir.path().join("map.json"), dir.path().join("camera.json"));
    for mode in [None, Some("--track"), Some("--smooth")] {
        let mut cmd = Command::new(&bin);
        cmd.arg("locate")
            .arg("--map")
            .arg(&map)
            .arg("--camera")
            .arg(&camera);
        cmd.arg(dir.path()).arg("--eval");
        cmd.args(mode);
        let out = cmd.output().expect("run retroloc");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        assert!(stderr.contains("3 pairs, 3 fixes"), "{stderr}");
        assert!(stderr.contains("right floor 100.00 %"), "{stderr}");
        if mode == Some("--smooth") {
            // Three fixes are too few to choose a jerk density from.
            assert!(
                stderr.contains("3 smoothed (no stretch of four fixes"),
                "{stderr}"
            );
        }
        let lines: Vec<LocateLine> = String::from_utf8(out.stdout)
            .expect("utf-8")
            .lines()
            .map(|l| serde_json::from_str(l).expect("a LocateLine"))
            .collect();
        let stems: Vec<&str> = lines.iter().map(|l| l.frame.as_str()).collect();
        assert_eq!(stems, ["000000", "000001", "000002"]);
        for l in &lines {
            assert_eq!(l.floor.as_deref(), Some("1F"), "{l:?}");
            assert!(!l.markers.is_empty() && l.rms_px.is_some(), "{l:?}");
            let q = l.rotation_wxyz.expect("rotation");
            assert!(q[0] >= 0.0, "{q:?}");
        }
    }
    // A broken map: non-zero status and one line naming the file.
    std::fs::write(&map, "{\"building\": ").expect("write");
    let out = Command::new(&bin)
        .arg("locate")
        .arg("--map")
        .arg(&map)
        .arg("--camera")
        .arg(&camera)
        .arg(dir.path())
        .output()
        .expect("run retroloc");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains(&map.display().to_string()),
        "{stderr}"
    );
}

/// The figure after `key` in an `--eval` summary line.
fn eval_figure(stderr: &str, key: &str) -> f64 {
    let at = stderr
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} in {stderr}"))
        + key.len();
    stderr[at..]
        .split_whitespace()
        .next()
        .and_then(|v| v.trim_end_matches(',').parse().ok())
        .unwrap_or_else(|| panic!("a number after {key:?} in {stderr}"))
}

#[test]
fn detect_command_uses_the_camera_and_its_gamma() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = Scene::builtin("paper").expect("built-in scene");
    let opts = RunOptions {
        frames: Some(2),
        ..RunOptions::default()
    };
    write_run(&scene, dir.path(), &opts, &mut |_, _| {}).expect("write run");
    let bin = retroloc_bin();
    let run = |extra: &[&str]| {
        let out = Command::new(&bin)
            .arg("detect")
            .arg(dir.path())
            .arg("--camera")
            .arg(dir.path().join("camera.json"))
            .arg("--map")
            .arg(dir.path().join("map.json"))
            .arg("--eval")
            .args(extra)
            .output()
            .expect("run retroloc");
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{stderr}");
        assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 2);
        stderr
    };
    // Edges fitted through the lens model: corners to a few hundredths of
    // a pixel (without the camera they are tenths off on this lens).
    let plain = run(&[]);
    assert!(plain.contains(", 0 wrong IDs"), "{plain}");
    assert!(eval_figure(&plain, "corner error median") < 0.08, "{plain}");
    assert!(eval_figure(&plain, "bias outwards").abs() < 0.05, "{plain}");
    // --gamma 1.0 on gamma-2.2 frames: steepest rises on encoded levels,
    // outwards; the thin frames' bar centres hardly move.
    let linear = run(&["--gamma", "1.0"]);
    assert!(eval_figure(&linear, "bias outwards") > 0.1, "{linear}");
    let centred = run(&["--gamma", "1.0", "--bar-centres"]);
    assert!(eval_figure(&centred, "bias outwards") < 0.05, "{centred}");
}

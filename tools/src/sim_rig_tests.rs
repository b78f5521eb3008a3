//! The capture loop on the simulated rig: calibration finds the simulated
//! LED latency, and pairing delivers a pair per usable frame.

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use retroloc_sim::{PoseLayers, Scene};

use crate::sim_rig::{Pacing, RigTiming, SimRig, calibrate_rig, render_walk};
use retroloc_client::capture::*;

fn scene() -> Arc<Scene> {
    static SCENE: OnceLock<Arc<Scene>> = OnceLock::new();
    SCENE
        .get_or_init(|| Arc::new(Scene::builtin("paper").expect("paper scene")))
        .clone()
}

fn poses() -> Arc<Vec<PoseLayers>> {
    static POSES: OnceLock<Arc<Vec<PoseLayers>>> = OnceLock::new();
    POSES
        .get_or_init(|| Arc::new(render_walk(&scene(), 3, 1, |_| {}).expect("render")))
        .clone()
}

fn rig(latency_ms: f64) -> (crate::sim_rig::SimCamera, crate::sim_rig::SimLed) {
    let timing = RigTiming {
        led_latency: Duration::from_secs_f64(latency_ms / 1e3),
        ..RigTiming::default()
    };
    SimRig::new(scene(), poses(), timing, Pacing::Virtual, 7).start()
}

fn calibrated(latency_ms: f64) -> Calibration {
    let (mut camera, mut led) = rig(latency_ms);
    let c = calibrate_rig(&mut camera, &mut led).expect("calibration");
    eprintln!("latency {latency_ms} ms: {c:?}");
    c
}

fn assert_latency_within(c: &Calibration, latency_ms: f64) {
    let (lo, hi) = c.latency_us.expect("latency measured");
    let us = latency_ms * 1e3;
    assert!(lo <= us && us <= hi, "{us} us not in [{lo}, {hi}]");
}

/// Default rig (8 ms exposure, 10 ms readout): a 4 ms LED switches in the
/// gap before the next exposure, so every frame is usable.
#[test]
fn calibration_finds_a_fast_led() {
    let c = calibrated(4.0);
    assert_eq!(c.timing, LedTiming::FAST, "{c:?}");
    assert!(c.jump > 0.01, "{c:?}");
    assert_latency_within(&c, 4.0);
}

/// A 20 ms LED switches in the middle of the next exposure: that frame is
/// partly lit, the one after it full, so delay 2 and one settle frame; the
/// partly lit frame pins the latency to a fraction of a millisecond.
#[test]
fn calibration_finds_a_slow_led_and_its_straddled_frame() {
    let c = calibrated(20.0);
    assert_eq!(
        c.timing,
        LedTiming {
            delay_frames: 2,
            settle_frames: 1
        },
        "{c:?}"
    );
    assert_latency_within(&c, 20.0);
    let (lo, hi) = c.latency_us.expect("latency");
    assert!(
        hi - lo < 2000.0,
        "a partly lit frame gives the latency closely: {c:?}"
    );
}

/// A 40 ms LED switches after the next exposure has ended: delay 2, no
/// frame partly lit.
#[test]
fn calibration_finds_a_very_slow_led() {
    let c = calibrated(40.0);
    assert_eq!(
        c.timing,
        LedTiming {
            delay_frames: 2,
            settle_frames: 0
        },
        "{c:?}"
    );
    assert_latency_within(&c, 40.0);
}

/// With every frame usable, every frame after the first two completes a
/// pair, and the LED-on frame of each pair is the bright one.
#[test]
fn fast_led_gives_a_pair_per_frame() {
    let c = calibrated(4.0);
    let (camera, led) = rig(4.0);
    let mut capture = CaptureLoop::new(camera, led, c.timing, Some(&c));
    let mut newest = Vec::new();
    for _ in 0..40 {
        let pair = capture.next_pair().expect("pair");
        newest.push(pair.sequence());
        assert_ne!(pair.on.sequence, pair.off.sequence);
    }
    let stats = capture.stats().clone();
    assert_eq!(stats.pairs, 40);
    assert_eq!(stats.mislabeled, 0, "{stats:?}");
    assert_eq!(stats.lost, 0);
    // Frame 0 is before any command, frame 1 has no partner yet.
    assert_eq!(stats.frames, 42, "{stats:?}");
    assert_eq!(newest, (2..42).collect::<Vec<u64>>());
}

/// With one settle frame, the LEDs hold each state for two frames: one
/// pair per two frames, the straddled frames discarded and never paired.
#[test]
fn slow_led_discards_the_straddled_frames() {
    let c = calibrated(20.0);
    let (camera, led) = rig(20.0);
    let mut capture = CaptureLoop::new(camera, led, c.timing, Some(&c));
    for _ in 0..20 {
        capture.next_pair().expect("pair");
    }
    let stats = capture.stats().clone();
    assert_eq!(stats.mislabeled, 0, "{stats:?}");
    assert!(stats.settle_discarded >= 20, "{stats:?}");
    assert!(stats.frames <= 2 * 20 + 4, "{stats:?}");
}

/// Running a slow LED as if it were fast pairs straddled frames: the
/// brightness check refuses those whose labels are wrong.
#[test]
fn a_wrong_timing_is_caught_by_the_brightness_check() {
    let c = calibrated(40.0);
    let (camera, led) = rig(40.0);
    let mut capture = CaptureLoop::new(camera, led, LedTiming::FAST, Some(&c));
    // With a 40 ms latency, frames see the LED of two frames back: a
    // delay-1 labelling is wrong on every frame, and the loop says so.
    let err = capture.next_pair().expect_err("no pair is lit as labelled");
    assert!(matches!(err, CaptureError::LostSync(_)), "{err}");
    let stats = capture.stats().clone();
    assert_eq!(stats.pairs, 0, "{stats:?}");
    assert!(stats.mislabeled >= 15, "{stats:?}");
}

/// The wearable's local mode on the simulated rig: the tracked locator
/// gives a tracked fix for the pairs of the walk, numbered in order, with
/// no server.
#[test]
fn local_mode_locates_the_walk_on_the_wearable() {
    use retroloc_client::stream::local::{LocalTarget, run_local};
    use std::sync::atomic::{AtomicBool, Ordering};
    let c = calibrated(4.0);
    let (camera, led) = rig(4.0);
    let mut capture = CaptureLoop::new(camera, led, c.timing, Some(&c));
    let scene = scene();
    let target = LocalTarget {
        user: "wearer",
        map: &scene.map,
        camera: &scene.camera,
    };
    let stop = AtomicBool::new(false);
    let mut fixes = Vec::new();
    let report = run_local(&mut capture, target, &stop, None, None, |fix| {
        fixes.push(fix.clone());
        if fixes.len() == 30 {
            stop.store(true, Ordering::Relaxed);
        }
    })
    .expect("local run");
    assert_eq!(report.stats.pairs, 30, "{report:?}");
    assert_eq!(report.build_errors, 0);
    let seqs: Vec<u64> = fixes.iter().filter_map(|f| f.seq).collect();
    assert_eq!(seqs, (1..=30).collect::<Vec<u64>>());
    let located: Vec<_> = fixes.iter().filter(|f| f.position_m.is_some()).collect();
    assert!(located.len() >= 27, "{} of 30 located", located.len());
    for f in located {
        assert!(f.tracked && f.building == scene.map.building, "{f:?}");
        assert_eq!(f.user.as_deref(), Some("wearer"));
        let p = f.position_m.expect("position");
        // The paper walk is under the ceiling, 1.4 to 1.7 m up.
        assert!((1.0..2.0).contains(&p[2]), "{p:?}");
    }
}

//! The detector on simulator renders: detection rate, wrong IDs and corner
//! accuracy against ground truth, for each built-in scene.

use retroloc_core::BuildingMap;
use retroloc_core::detect::{Detector, DetectorConfig};
use retroloc_sim::Scene;
use retroloc_tests::{detect, detector_for, locate_in_scene};
use retroloc_tools::evaluate::{DetectionScore, ScoreSummary};

fn score(scene_name: &str, frames: usize, seed: u64) -> ScoreSummary {
    let scene = Scene::builtin(scene_name).expect("built-in scene");
    let mut detector = detector_for(&scene);
    let mut score = DetectionScore::default();
    for i in 0..frames {
        let pair = scene
            .render_pair(i * 7 % scene.default_frames(), seed)
            .expect("render");
        let out = detect(&mut detector, &pair).expect("detect");
        let us = out.times.total().as_secs_f64() * 1e6;
        score.add(&pair.truth, &out.detections, us);
    }
    let s = score.summary();
    eprintln!("{scene_name}: {s:?}");
    s
}

#[test]
fn paper_scene() {
    let s = score("paper", 12, 1);
    assert!(s.visible > 20, "{s:?}");
    assert_eq!(s.wrong_ids, 0);
    assert!(s.detected_pct >= 99.0, "{s:?}");
    assert!(s.corner_median_px <= 0.08, "{s:?}");
}

#[test]
fn two_floor_scene() {
    let s = score("two-floor", 12, 2);
    assert_eq!(s.wrong_ids, 0);
    // 83.5 % on 2026-12-13 (was 78 % before the background-relative
    // threshold and the averaged edge scanlines).
    assert!(s.detected_pct >= 80.0, "{s:?}");
}

/// The two-floor scene read alone and with the map-guided search, on the
/// same pairs: (read, guided) summaries.
fn two_floor_guided(frames: usize, seed: u64) -> (ScoreSummary, ScoreSummary) {
    use retroloc_core::detect::GrayFrame;
    use retroloc_core::pose::{Solver, SolverConfig};
    let scene = Scene::builtin("two-floor").expect("built-in scene");
    let mut detector = detector_for(&scene);
    let mut solver = Solver::new(SolverConfig::default());
    let (mut alone, mut guided) = (DetectionScore::default(), DetectionScore::default());
    for i in 0..frames {
        let pair = scene
            .render_pair(i * 7 % scene.default_frames(), seed)
            .expect("render");
        let (w, h) = (pair.width as usize, pair.height as usize);
        let on = GrayFrame::packed(&pair.on, w, h).expect("LED-on frame");
        let off = GrayFrame::packed(&pair.off, w, h).expect("LED-off frame");
        for (score, search) in [(&mut alone, false), (&mut guided, true)] {
            let out = locate_in_scene(&mut detector, &mut solver, &scene, &on, &off, search)
                .expect("locate");
            score.add(&pair.truth, &out.detections, 0.0);
        }
    }
    (alone.summary(), guided.summary())
}

#[test]
fn the_guided_search_finds_the_markers_that_do_not_read() {
    let (alone, guided) = two_floor_guided(12, 2);
    eprintln!("alone {alone:?}\nguided {guided:?}");
    assert_eq!(alone.guided, 0);
    assert_eq!(guided.wrong_ids, 0);
    assert_eq!(guided.partial, 0);
    assert_eq!(guided.found, alone.found + guided.guided);
    // 96.4 % with the search on 100 frames of seed 1 (82.3 % alone).
    assert!(
        guided.detected_pct >= alone.detected_pct + 8.0,
        "{alone:?} {guided:?}"
    );
    // Guided corners are those of faint markers, but still sub-pixel.
    assert!(guided.corner_p95_px <= 0.6, "{guided:?}");
}

#[test]
fn hostile_scene() {
    let s = score("hostile", 12, 3);
    assert_eq!(s.wrong_ids, 0);
    // 96.0 % on 2026-12-13: markers beside and under saturated lamps are
    // read since the saturation margin, the mended cut corner and the
    // decode that skips a few unreadable frame and gap samples.
    assert!(s.detected_pct >= 93.0, "{s:?}");
}

/// The outward corner bias of the paper scene rendered by a linear sensor
/// (gamma 1), with the detector told `camera_gamma` through the camera,
/// with or without the thin frames' sides placed from their bars.
fn linear_sensor_bias(camera_gamma: Option<f64>, bar_centres: bool) -> ScoreSummary {
    let mut scene = Scene::builtin("paper").expect("built-in scene");
    scene.conditions.sensor.gamma = 1.0;
    let config = if bar_centres {
        DetectorConfig::default().survey_grade()
    } else {
        DetectorConfig::default()
    };
    let camera = match camera_gamma {
        Some(g) => scene.camera.clone().with_gamma(g).expect("valid gamma"),
        None => scene.camera.clone(),
    };
    let mut detector = Detector::new(config);
    detector.set_camera(Some(&camera));
    detector.set_map(&scene.map);
    let mut score = DetectionScore::default();
    for i in 0..3 {
        let pair = scene.render_pair(i * 11, 4).expect("render");
        let out = detect(&mut detector, &pair).expect("detect");
        score.add(&pair.truth, &out.detections, 0.0);
    }
    score.summary()
}

#[test]
fn the_camera_files_gamma_linearizes_the_edges() {
    // Told the sensor is linear, the corners sit on the edges.
    let told = linear_sensor_bias(Some(1.0), false);
    assert!(told.found > 10, "{told:?}");
    assert!(told.corner_bias_px.abs() < 0.05, "{told:?}");
    // Assuming 2.2 on linear frames undoes a gamma that is not there: the
    // steepest rises are taken too far in.
    let assumed = linear_sensor_bias(None, false);
    assert!(
        assumed.corner_bias_px < told.corner_bias_px - 0.05,
        "{assumed:?} vs {told:?}"
    );
    // A thin frame placed from its bar's centre barely feels the wrong
    // gamma: the bar's half-level crossings move alike.
    let centred = linear_sensor_bias(None, true);
    assert!(centred.found > 10, "{centred:?}");
    assert!(
        centred.corner_bias_px.abs() < 0.05
            && centred.corner_bias_px.abs() < assumed.corner_bias_px.abs() / 2.0,
        "{centred:?} vs {assumed:?}"
    );
}

/// A survey's detector: the map's markers in their own types (their
/// sides from their bars), any other ID still read.
#[test]
fn known_shapes_centre_the_maps_markers_and_read_any_other() {
    let scene = Scene::builtin("hostile").expect("built-in scene");
    let pair = scene.render_pair(10, 1).expect("render");
    let run = |set: &dyn Fn(&mut Detector)| {
        let mut d = Detector::new(DetectorConfig::default().survey_grade());
        d.set_camera(Some(&scene.camera));
        set(&mut d);
        detect(&mut d, &pair).expect("detect").detections.clone()
    };
    let mapped = run(&|d| d.set_map(&scene.map));
    let plain = run(&|_| {});
    assert!(mapped.len() > 5, "{mapped:?}");
    // The map without the first marker read: its type is no longer known.
    let left_out = mapped[0].id;
    let mut partial = scene.map.clone();
    partial.markers.retain(|m| m.id != left_out);
    let partial = BuildingMap::new(
        partial.building,
        partial.name,
        partial.marker_types,
        partial.floors,
        partial.markers,
    );
    let known = run(&|d| d.set_known_shapes(&partial));
    let find = |list: &[retroloc_core::Detection], id: u64| {
        list.iter()
            .find(|x| x.id == id)
            .map(|x| x.corners_px)
            .unwrap_or_else(|| panic!("marker {id} not read"))
    };
    // The left-out marker reads all the same, its sides at the steepest
    // rise, as without a map.
    assert_eq!(find(&known, left_out), find(&plain, left_out));
    // The others' thin frames are placed from their bars: off the steepest
    // rise, and without its outward bias (the mean error of the corners
    // along the line from the true centre through the true corner).
    let outward = |corners: [nalgebra::Point2<f64>; 4], id: u64| -> f64 {
        let truth = pair
            .truth
            .markers
            .iter()
            .find(|m| m.id == id)
            .expect("in the truth");
        let t = truth.corners_px.map(|c| nalgebra::Vector2::new(c[0], c[1]));
        let centre = t.iter().sum::<nalgebra::Vector2<f64>>() / 4.0;
        corners
            .iter()
            .zip(t)
            .map(|(c, t)| (c.coords - t).dot(&(t - centre).normalize()))
            .sum::<f64>()
    };
    let (mut moved, mut bias_known, mut bias_plain, mut n) = (0, 0.0, 0.0, 0.0);
    let in_view = |id: u64| pair.truth.markers.iter().any(|m| m.id == id);
    for m in mapped.iter().filter(|m| m.id != left_out && in_view(m.id)) {
        let (k, p) = (find(&known, m.id), find(&plain, m.id));
        moved += usize::from(k != p);
        bias_known += outward(k, m.id);
        bias_plain += outward(p, m.id);
        n += 4.0;
    }
    let (bias_known, bias_plain) = (bias_known / n, bias_plain / n);
    assert!(moved > 3, "{moved} markers placed from their bars");
    assert!(
        bias_plain > 0.03 && bias_known.abs() < bias_plain / 2.0,
        "outward bias {bias_known} px from the bars, {bias_plain} px at the steepest rise"
    );
}

#[test]
fn a_corner_under_a_lamp_rim_is_put_where_its_sides_meet() {
    // Hostile frame 90, seed 1: a lamp's rim covers one corner of marker
    // 458. The quad from the cut ring misses the corner, yet enough of
    // both sides' scanlines find an edge for a first fit, its lines
    // pulled towards the cut (4.3 px off). The sides extended to where
    // they meet give the sharper fit, which is kept.
    let scene = Scene::builtin("hostile").expect("built-in scene");
    let mut detector = detector_for(&scene);
    let pair = scene.render_pair(90, 1).expect("render");
    let truth = pair
        .truth
        .markers
        .iter()
        .find(|m| m.id == 458)
        .expect("marker 458 in view");
    let out = detect(&mut detector, &pair).expect("detect");
    let found = out
        .detections
        .iter()
        .find(|d| d.id == 458)
        .expect("marker 458 detected");
    for (c, t) in found.corners_px.iter().zip(&truth.corners_px) {
        let err = ((c.x - t[0]).powi(2) + (c.y - t[1]).powi(2)).sqrt();
        assert!(err < 1.0, "corner {c:?} is {err:.2} px from {t:?}");
    }
}

//! The rendered image agrees with the ground truth: edges where the corners
//! say, sizes as the focal length says, the orientation cell where
//! FORMATS.md §2 puts it.

use nalgebra::Point3;
use retroloc_sim::Scene;

use crate::support::{linear, measure_edges, noise_free, project, single_marker_scene, stats};

#[track_caller]
fn check_edges(scene: &Scene, index: usize, tolerance_px: f64) {
    let pair = scene.render_pair(index, 3).unwrap();
    let samples = measure_edges(scene, &pair);
    assert!(samples.len() > 200, "only {} edge samples", samples.len());
    let (mean, rms, max, n) = stats(samples.iter().map(|s| s.area_error_px));
    let (cmean, crms, cmax, _) = stats(samples.iter().map(|s| s.crossing_error_px));
    eprintln!(
        "{} frame {index}: {n} rows across edges; coverage edge error mean {mean:+.4} rms {rms:.4} max {max:.4} px; \
         half-level crossing mean {cmean:+.4} rms {crms:.4} max {cmax:.4} px",
        scene.name
    );
    // Per edge (one side of one marker): the mean error is far below a pixel.
    let mut edges: Vec<(u64, usize)> = samples.iter().map(|s| (s.id, s.edge)).collect();
    edges.dedup();
    for (id, edge) in edges {
        let (m, _, _, k) = stats(
            samples
                .iter()
                .filter(|s| s.id == id && s.edge == edge)
                .map(|s| s.area_error_px),
        );
        if k >= 10 {
            assert!(
                m.abs() < tolerance_px,
                "marker {id} edge {edge}: mean error {m:+.4} px over {k} lines"
            );
        }
    }
    assert!(mean.abs() < 0.01, "mean {mean}");
    assert!(rms < 0.05, "rms {rms}");
    assert!(
        cmean.abs() < 0.05 && crms < 0.08,
        "crossing mean {cmean} rms {crms}"
    );
}

#[test]
fn corners_sit_on_the_rendered_outer_edges_paper() {
    let scene = noise_free(Scene::builtin("paper").unwrap());
    check_edges(&scene, 0, 0.05);
    check_edges(&scene, 37, 0.05);
}

#[test]
fn corners_sit_on_the_rendered_outer_edges_tilted_and_turned() {
    // Random tilts up to 25 degrees and markers at arbitrary yaw.
    let scene = noise_free(Scene::builtin("two-floor").unwrap());
    check_edges(&scene, 2, 0.05);
}

/// Position of a marker's outer edge along image row `v` by the coverage
/// integral, near `guess_u`, with the frame on the side `dir` (+1: right):
/// from a pixel fully outside to the first one fully in the frame.
fn edge_on_row(
    pair: &retroloc_sim::RenderedPair,
    gamma: f64,
    v: i64,
    guess_u: f64,
    dir: i64,
) -> f64 {
    let px = |u: i64| linear(pair, &pair.on, gamma, u, v);
    let out_u = (guess_u - dir as f64 * 1.5).round() as i64;
    let in_u = (guess_u + dir as f64).round() as i64;
    let (background, plateau) = (px(out_u), px(in_u));
    let mut covered = 0.0;
    let mut k = out_u;
    loop {
        covered += (px(k) - background) / (plateau - background);
        if k == in_u {
            break;
        }
        k += dir;
    }
    if dir > 0 {
        in_u as f64 + 0.5 - covered
    } else {
        in_u as f64 - 0.5 + covered
    }
}

#[test]
fn a_marker_straight_on_has_the_size_of_the_pinhole_model() {
    // Large marker (0.28 m) 1.2 m above a distortion-free camera: 0.28 * 382
    // / 1.2 = 89.133 px from outer edge to outer edge.
    let scene = single_marker_scene("large", 0.0, 1.5, None);
    let pair = scene.render_pair(0, 1).unwrap();
    let gamma = scene.conditions.sensor.gamma;
    let expected = 0.28 * 382.0 / 1.2;
    let mut sizes = Vec::new();
    // Rows through the middle of the marker, between the rows of cells.
    for v in 236..=243 {
        let l = edge_on_row(&pair, gamma, v, 319.5 - expected / 2.0, 1);
        let r = edge_on_row(&pair, gamma, v, 319.5 + expected / 2.0, -1);
        sizes.push(r - l);
    }
    let (mean, _, _, _) = stats(sizes.iter().copied());
    let worst = sizes
        .iter()
        .fold(0.0f64, |m, s| m.max((s - expected).abs()));
    eprintln!(
        "straight-on size: {mean:.4} px (expected {expected:.4}), worst row {worst:.4} px off"
    );
    assert!((mean - expected).abs() < 0.03, "{mean} vs {expected}");
    assert!(worst < 0.1);
    // The truth corners say the same.
    let c = pair.truth.markers[0].corners_px;
    assert!((c[1][0] - c[0][0] - expected).abs() < 1e-9);
    assert!((c[2][1] - c[1][1] - expected).abs() < 1e-9);
}

#[test]
fn a_marker_straight_on_through_the_real_lens_matches_the_model() {
    // Small marker 1.2 m above the reference camera: the barrel distortion
    // shrinks it slightly; the size follows the exact model.
    let scene = single_marker_scene("small", 0.0, 1.5, Some(vec![-0.28, 0.09, 0.0, 0.0, -0.012]));
    let pair = scene.render_pair(0, 1).unwrap();
    let gamma = scene.conditions.sensor.gamma;
    let cam = &scene.camera;
    let h = 0.08;
    let left = cam
        .project(&nalgebra::Vector3::new(-h, 0.0, 1.2))
        .unwrap()
        .x;
    let right = cam.project(&nalgebra::Vector3::new(h, 0.0, 1.2)).unwrap().x;
    let pinhole = 0.16 * 382.0 / 1.2;
    let mut sizes = Vec::new();
    for v in 237..=242 {
        let l = edge_on_row(&pair, gamma, v, left, 1);
        let r = edge_on_row(&pair, gamma, v, right, -1);
        sizes.push(r - l);
    }
    let (measured, _, _, _) = stats(sizes.iter().copied());
    eprintln!(
        "small marker at 1.2 m: measured {measured:.4} px, model {:.4} px, pinhole {pinhole:.4} px",
        right - left
    );
    assert!((measured - (right - left)).abs() < 0.05);
    assert!(right - left < pinhole);
}

#[test]
fn the_orientation_cell_is_where_formats_puts_it() {
    for (name, index) in [
        ("paper", 0),
        ("paper", 60),
        ("two-floor", 5),
        ("two-floor", 6),
    ] {
        let scene = noise_free(Scene::builtin(name).unwrap());
        let pair = scene.render_pair(index, 9).unwrap();
        let gamma = scene.conditions.sensor.gamma;
        let pose = pair.pose_on.floor_from_camera;
        let mut checked = 0;
        for tm in &pair.truth.markers {
            let m = scene.map.marker(tm.id).unwrap();
            let shape = *scene.map.shape(m);
            let n = shape.grid - 1;
            let signal = |row: u32, col: u32| {
                let [x, y] = shape.cell_centre_m(row, col);
                let p = m.floor_from_marker * Point3::new(x, y, 0.0);
                let px = project(&scene.camera, &pose, &p).unwrap();
                let (u, v) = (px.x.round() as i64, px.y.round() as i64);
                linear(&pair, &pair.on, gamma, u, v) - linear(&pair, &pair.off, gamma, u, v)
            };
            // Cell size in pixels: skip cells too small to hold a full pixel.
            let [x0, y0] = shape.cell_square_m(0, 0)[0];
            let [x1, y1] = shape.cell_square_m(0, 0)[2];
            let p0 = project(
                &scene.camera,
                &pose,
                &(m.floor_from_marker * Point3::new(x0, y0, 0.0)),
            )
            .unwrap();
            let p1 = project(
                &scene.camera,
                &pose,
                &(m.floor_from_marker * Point3::new(x1, y1, 0.0)),
            )
            .unwrap();
            if (p1 - p0).norm() / std::f64::consts::SQRT_2 < 2.5 {
                continue;
            }
            // The frame's middle on the top edge, for the level.
            let mid = m.floor_from_marker
                * Point3::new(0.0, shape.edge_m / 2.0 - shape.frame_m / 2.0, 0.0);
            let mp = project(&scene.camera, &pose, &mid).unwrap();
            let frame = linear(
                &pair,
                &pair.on,
                gamma,
                mp.x.round() as i64,
                mp.y.round() as i64,
            ) - linear(
                &pair,
                &pair.off,
                gamma,
                mp.x.round() as i64,
                mp.y.round() as i64,
            );
            let set = signal(0, 0);
            assert!(
                set > 0.6 * frame,
                "{name}/{index} marker {}: cell (0,0) {set} vs frame {frame}",
                tm.id
            );
            for (r, c) in [(0, n), (n, 0), (n, n)] {
                let blank = signal(r, c);
                assert!(
                    blank < 0.1 * frame,
                    "{name}/{index} marker {}: cell ({r},{c}) {blank}",
                    tm.id
                );
            }
            checked += 1;
        }
        assert!(
            checked >= 3,
            "{name}/{index}: only {checked} markers checked"
        );
    }
}

#[test]
fn brightness_is_clear_but_not_saturated_at_1_2_m() {
    let scene = Scene::builtin("paper").unwrap();
    let pair = scene.render_pair(0, 1).unwrap();
    let single = single_marker_scene("large", 0.0, 1.5, Some(vec![-0.28, 0.09, 0.0, 0.0, -0.012]));
    let p = single.render_pair(0, 1).unwrap();
    // The left frame bar at the image centre row.
    let u = (319.5 - 0.135 * 382.0 / 1.2 * 0.996f64).round() as usize;
    let i = 240 * 640 + u;
    let diff = i32::from(p.on[i]) - i32::from(p.off[i]);
    eprintln!(
        "frame at the centre: on {} off {} difference {diff}",
        p.on[i], p.off[i]
    );
    assert!((150..=225).contains(&diff), "{diff}");
    assert!(p.on[i] < 250);
    // Noisy paper frame: nothing saturates, the difference image is clean.
    assert!(pair.on.iter().all(|&v| v < 255));
}

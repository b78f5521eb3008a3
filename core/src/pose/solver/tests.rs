//! The solver on synthetic scenes: exactness, flips, outliers, floors,
//! and the honesty of its uncertainty.

use super::*;
use crate::pose::testing::{
    self, Rng, camera_pose, observe, paper_map, position_error_m, rotation_angle, with_marker_moved,
};
use nalgebra::{UnitQuaternion, Vector3};

fn solver() -> Solver {
    Solver::new(SolverConfig::default())
}

/// A camera 1.2 m below the ceiling, a few degrees from vertical.
fn random_pose(rng: &mut Rng) -> Isometry3<f64> {
    camera_pose(
        [
            0.1 + 0.85 * rng.uniform(),
            0.1 + 1.0 * rng.uniform(),
            1.45 + 0.1 * rng.uniform(),
        ],
        [
            4.0 * rng.gaussian(),
            4.0 * rng.gaussian(),
            360.0 * rng.uniform(),
        ],
    )
}

#[test]
fn noise_free_joint_solve_is_exact() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(1);
    let truth = camera_pose([0.5, 0.6, 1.5], [3.0, -2.0, 30.0]);
    let dets = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
    assert!(dets.len() >= 6, "{}", dets.len());
    let fix = solver().solve(&map, &camera, &dets, None).unwrap();
    assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-9);
    assert!(rotation_angle(&fix.floor_from_camera.rotation, &truth.rotation) < 1e-9);
    assert_eq!(fix.markers.len(), dets.len());
    assert!(fix.dropped.is_empty());
    assert!(fix.rms_px < 1e-6);
}

/// Mean and max position (m) and rotation (rad) errors over random
/// poses under the paper ceiling.
fn joint_errors(noise_px: f64, seed: u64) -> [f64; 4] {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(seed);
    let mut solver = solver();
    let (mut sum_pos, mut max_pos, mut sum_rot, mut max_rot, mut n) = (0.0, 0.0f64, 0.0, 0.0f64, 0);
    while n < 100 {
        let truth = random_pose(&mut rng);
        let dets = observe(&map, &camera, 0, &truth, noise_px, noise_px, &mut rng);
        if dets.len() < 2 {
            continue;
        }
        let fix = solver.solve(&map, &camera, &dets, None).unwrap();
        assert!(fix.dropped.is_empty(), "{:?}", fix.dropped);
        assert_eq!(fix.ambiguity, Ambiguity::Unique);
        let e_pos = position_error_m(&fix.floor_from_camera, &truth);
        let e_rot = rotation_angle(&fix.floor_from_camera.rotation, &truth.rotation);
        (sum_pos, sum_rot, n) = (sum_pos + e_pos, sum_rot + e_rot, n + 1);
        max_pos = max_pos.max(e_pos);
        max_rot = max_rot.max(e_rot);
    }
    [
        sum_pos / f64::from(n),
        max_pos,
        sum_rot / f64::from(n),
        max_rot,
    ]
}

#[test]
fn joint_solve_on_the_paper_layout_is_sub_millimetre() {
    let [mean_pos, max_pos, mean_rot, max_rot] = joint_errors(0.05, 2);
    eprintln!(
        "0.05 px: position mean {mean_pos:.2e} max {max_pos:.2e} m, rotation mean {:.4} max {:.4} deg",
        mean_rot.to_degrees(),
        max_rot.to_degrees()
    );
    assert!(mean_pos < 0.4e-3 && max_pos < 1e-3, "{mean_pos} {max_pos}");
    assert!(mean_rot.to_degrees() < 0.01 && max_rot.to_degrees() < 0.03);
    let [mean_pos, max_pos, mean_rot, max_rot] = joint_errors(0.2, 3);
    eprintln!(
        "0.2 px: position mean {mean_pos:.2e} max {max_pos:.2e} m, rotation mean {:.4} max {:.4} deg",
        mean_rot.to_degrees(),
        max_rot.to_degrees()
    );
    assert!(mean_pos < 1.5e-3 && max_pos < 4e-3, "{mean_pos} {max_pos}");
    assert!(mean_rot.to_degrees() < 0.05 && max_rot.to_degrees() < 0.12);
}

/// The map with only the marker `id`.
fn single_marker_map(id: u64) -> BuildingMap {
    let map = paper_map();
    let markers = map.markers.iter().filter(|m| m.id == id).cloned().collect();
    BuildingMap::new(
        map.building,
        map.name,
        map.marker_types,
        map.floors,
        markers,
    )
}

#[test]
fn single_marker_flip_stays_on_the_reflective_side_and_the_prior_chooses() {
    let camera = CameraModel::reference();
    let id = testing::paper_ids()[4]; // small marker at (0.52, 0.3)
    let map = single_marker_map(id);
    let pm = map.marker(id).unwrap().clone();
    let c = pm.floor_from_marker.translation.vector;
    let reflective = |p: &Isometry3<f64>| {
        (pm.floor_from_marker.inverse() * Point3::from(p.translation.vector)).z > 0.0
    };
    let mut rng = Rng::new(5);
    let mut solver = solver();
    let (mut ambiguous, mut trials) = (0, 0);
    // Straight on and oblique, sharp and noisy: the valley of one marker.
    for (off_m, noise_px) in [
        (0.0, 0.2),
        (0.0, 1.0),
        (0.3, 1.0),
        (0.6, 1.0),
        (0.9, 1.0),
        (0.45, 0.5),
    ] {
        for _ in 0..40 {
            let yaw = 360.0 * rng.uniform();
            let truth = camera_pose(
                [c.x + off_m, c.y, 1.5],
                [5.0 * rng.gaussian(), 5.0 * rng.gaussian(), yaw],
            );
            let dets = observe(&map, &camera, 0, &truth, noise_px, noise_px, &mut rng);
            if dets.is_empty() {
                continue;
            }
            trials += 1;
            let fix = solver.solve(&map, &camera, &dets, None).unwrap();
            assert!(
                reflective(&fix.floor_from_camera),
                "camera behind the marker"
            );
            if let Some(alt) = &fix.alternative {
                assert!(
                    reflective(&alt.floor_from_camera),
                    "alternative behind the marker"
                );
            }
            if matches!(fix.ambiguity, Ambiguity::Unresolved) {
                ambiguous += 1;
            }
            // A prior near the truth (2 cm, 1 degree) takes the true side.
            let prior = Isometry3::from_parts(
                Translation3::from(truth.translation.vector + Vector3::new(0.02, -0.01, 0.0)),
                UnitQuaternion::from_euler_angles(0.017, 0.0, 0.0) * truth.rotation,
            );
            let fix = solver.solve(&map, &camera, &dets, Some(&prior)).unwrap();
            assert_ne!(fix.ambiguity, Ambiguity::Unresolved);
            if let Some(alt) = &fix.alternative {
                let err = position_error_m(&fix.floor_from_camera, &truth);
                // (Straight on under 1 px noise both are far off: only the
                // oblique flips are a clear two-way choice.)
                let alt_err = position_error_m(&alt.floor_from_camera, &truth);
                assert!(
                    off_m == 0.0 || err < alt_err,
                    "prior ignored: {err} vs {alt_err}"
                );
            }
        }
    }
    assert!(
        ambiguous > 3,
        "the scenes should leave some ambiguities: {ambiguous}/{trials}"
    );
}

#[test]
fn flip_is_resolved_by_the_other_markers() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(6);
    for _ in 0..30 {
        let truth = random_pose(&mut rng);
        let dets = observe(&map, &camera, 0, &truth, 0.2, 0.2, &mut rng);
        if dets.len() < 3 {
            continue;
        }
        let fix = solver().solve(&map, &camera, &dets, None).unwrap();
        assert!(fix.alternative.is_none());
        assert!(position_error_m(&fix.floor_from_camera, &truth) < 5e-3);
    }
}

#[test]
fn a_moved_marker_is_dropped_and_named() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(8);
    let truth = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
    let visible = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
    for moved in [visible[0].id, visible[visible.len() / 2].id] {
        for offset in [Vector3::new(0.2, 0.0, 0.0), Vector3::new(0.0, -0.03, 0.0)] {
            // The building as it is now; the solver has the old map.
            let real = with_marker_moved(&map, moved, offset);
            let dets = observe(&real, &camera, 0, &truth, 0.1, 0.1, &mut rng);
            let fix = solver().solve(&map, &camera, &dets, None).unwrap();
            assert!(!fix.markers.contains(&moved), "{moved} used");
            let d = fix.dropped.iter().find(|d| d.id == moved).unwrap();
            assert!(
                matches!(d.reason, DropReason::Outlier { .. }),
                "{:?}",
                d.reason
            );
            assert_eq!(fix.dropped.len(), 1, "{:?}", fix.dropped);
            assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
        }
    }
}

#[test]
fn a_wrong_id_is_dropped() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(9);
    let truth = camera_pose([0.3, 0.3, 1.5], [1.0, 2.0, -20.0]);
    let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
    let visible: Vec<u64> = dets.iter().map(|d| d.id).collect();
    let wrong = *testing::paper_ids()
        .iter()
        .rev()
        .find(|id| !visible.contains(id))
        .unwrap();
    dets[1].id = wrong;
    dets[1].cells = map.marker(wrong).unwrap().cells;
    dets.push(Detection {
        id: 4000,
        ..dets[0].clone()
    });
    let fix = solver().solve(&map, &camera, &dets, None).unwrap();
    assert!(!fix.markers.contains(&wrong));
    assert!(fix.dropped.iter().any(|d| d.id == wrong));
    assert!(
        fix.dropped
            .iter()
            .any(|d| d.id == 4000 && d.reason == DropReason::NotInMap)
    );
    assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
}

#[test]
fn two_markers_that_disagree_are_inconsistent_without_a_prior() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(10);
    let truth = camera_pose([0.26, 0.15, 1.5], [1.0, 2.0, 0.0]);
    let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
    let pair = [dets[0].clone(), dets[1].clone()];
    let real = with_marker_moved(&map, pair[1].id, Vector3::new(0.0, 0.25, 0.0));
    let pair_moved = observe(&real, &camera, 0, &truth, 0.1, 0.1, &mut rng)
        .into_iter()
        .filter(|d| d.id == pair[0].id || d.id == pair[1].id)
        .collect::<Vec<_>>();
    let err = solver()
        .solve(&map, &camera, &pair_moved, None)
        .unwrap_err();
    assert!(matches!(err, NoFix::Inconsistent { .. }), "{err:?}");
    // The tracker's prediction settles it.
    let fix = solver()
        .solve(&map, &camera, &pair_moved, Some(&truth))
        .unwrap();
    assert_eq!(fix.markers, vec![pair[0].id]);
    assert!(position_error_m(&fix.floor_from_camera, &truth) < 0.1);
}

#[test]
fn two_floors_are_a_conflict_unless_the_other_is_an_outlier() {
    let (map, camera) = (testing::two_floor_map(), CameraModel::reference());
    let mut rng = Rng::new(11);
    let truth = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
    let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
    assert!(dets.len() >= 6);
    let relabel = |d: &Detection| {
        let id = d.id + 2000;
        Detection {
            id,
            cells: map.marker(id).unwrap().cells,
            ..d.clone()
        }
    };
    // Half the markers read as the other floor's: a conflict naming both.
    let mut mixed = dets.clone();
    for d in mixed.iter_mut().skip(dets.len() / 2) {
        *d = relabel(d);
    }
    let err = solver().solve(&map, &camera, &mixed, None).unwrap_err();
    let NoFix::FloorConflict { floors } = &err else {
        panic!("{err:?}");
    };
    assert_eq!(floors.len(), 2);
    assert_eq!(
        floors.iter().map(|f| f.markers.len()).sum::<usize>(),
        dets.len()
    );
    assert!(
        err.to_string().contains("1F") && err.to_string().contains("2F"),
        "{err}"
    );
    // One stray marker of 2F among many of 1F: dropped, fix on 1F.
    let mut stray = dets.clone();
    stray[2] = relabel(&stray[2]);
    let fix = solver().solve(&map, &camera, &stray, None).unwrap();
    assert_eq!(fix.floor_index, 0);
    assert!(matches!(
        fix.dropped[0].reason,
        DropReason::OtherFloor { floor_index: 1, .. }
    ));
    assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
    // Seen from floor 2 (same place, 3.5 m up), its own markers: 2F.
    let truth2 = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
    let dets2 = observe(&map, &camera, 1, &truth2, 0.1, 0.1, &mut rng);
    let fix = solver().solve(&map, &camera, &dets2, None).unwrap();
    assert_eq!(fix.floor_index, 1);
}

#[track_caller]
fn check_coverage(noise_px: f64, reported_sigma_px: f64, seed: u64) -> f64 {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(seed);
    let mut solver = solver();
    let (mut inside, mut n) = (0, 0);
    while n < 200 {
        let truth = random_pose(&mut rng);
        let dets = observe(
            &map,
            &camera,
            0,
            &truth,
            noise_px,
            reported_sigma_px,
            &mut rng,
        );
        if dets.is_empty() {
            continue;
        }
        let fix = solver.solve(&map, &camera, &dets, None).unwrap();
        let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
        n += 1;
        if d.xy().norm() <= fix.accuracy_radius_m {
            inside += 1;
        }
    }
    let frac = f64::from(inside) / f64::from(n);
    assert!((0.85..=0.995).contains(&frac), "coverage {frac}");
    frac
}

#[test]
fn accuracy_radius_is_honest() {
    check_coverage(0.15, 0.15, 21);
    // Sigmas reported three times too small: the residuals inflate them.
    check_coverage(0.15, 0.05, 22);
}

/// Coverage of the radius when the world's markers sit off the map by
/// `survey_m` per axis and the camera's true focal length is off the
/// camera file's by `focal_rel` (a fresh draw of both each trial), with
/// the solver told `declared`.
fn systematic_coverage(survey_m: f64, focal_rel: f64, declared: SolverConfig, seed: u64) -> f64 {
    systematic_coverage_on(paper_map(), survey_m, focal_rel, declared, seed)
}

/// As [`systematic_coverage`], with `survey` as the map the solver holds.
fn systematic_coverage_on(
    survey: crate::map::BuildingMap,
    survey_m: f64,
    focal_rel: f64,
    declared: SolverConfig,
    seed: u64,
) -> f64 {
    let camera = CameraModel::reference();
    let mut rng = Rng::new(seed);
    let mut solver = Solver::new(declared);
    let (mut inside, mut n) = (0, 0);
    while n < 200 {
        // The markers where they really are; the map says `survey`.
        let mut world = survey.clone();
        for m in &survey.markers {
            let offset = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * survey_m;
            world = with_marker_moved(&world, m.id, offset);
        }
        // The lens as it really is; the camera file says `camera`.
        let mut real = camera.clone();
        let scale = 1.0 + focal_rel * rng.gaussian();
        real.fx *= scale;
        real.fy *= scale;
        let truth = random_pose(&mut rng);
        let dets = observe(&world, &real, 0, &truth, 0.1, 0.1, &mut rng);
        if dets.is_empty() {
            continue;
        }
        let Ok(fix) = solver.solve(&survey, &camera, &dets, None) else {
            continue;
        };
        let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
        n += 1;
        if d.xy().norm() <= fix.accuracy_radius_m {
            inside += 1;
        }
    }
    f64::from(inside) / f64::from(n)
}

#[test]
fn placement_error_enters_the_radius_when_declared() {
    let told = |placement_sigma_m| SolverConfig {
        placement_sigma_m,
        ..SolverConfig::default()
    };
    let declared = systematic_coverage(0.003, 0.0, told(0.003), 31);
    assert!((0.88..=0.995).contains(&declared), "coverage {declared}");
    // Undeclared, the markers' mean residuals still show the survey
    // error (it moves each marker's points together).
    let undeclared = systematic_coverage(0.003, 0.0, told(0.0), 31);
    assert!(
        (0.85..=0.995).contains(&undeclared),
        "coverage {undeclared}"
    );
    // Without that estimate the radius knows only the pixel noise.
    let blind = SolverConfig {
        marker_shift_from_residuals: false,
        ..SolverConfig::default()
    };
    let blind = systematic_coverage(0.003, 0.0, blind, 31);
    assert!(blind < 0.6, "coverage {blind}");
}

#[test]
fn a_surveyed_maps_own_uncertainty_enters_the_radius() {
    // The map carries each marker's surveyed sigma (3 mm per axis), the
    // solver is told nothing else and does not estimate shifts: the
    // radius still covers as when the error is declared.
    let mut surveyed = paper_map();
    for m in &mut surveyed.markers {
        m.uncertainty = Some(crate::map::MarkerUncertainty {
            position_sigma_m: [0.003; 3],
            rotation_sigma_rad: 0.001,
            frames: 30,
        });
    }
    let blind = SolverConfig {
        marker_shift_from_residuals: false,
        ..SolverConfig::default()
    };
    let covered = systematic_coverage_on(surveyed, 0.003, 0.0, blind.clone(), 31);
    assert!((0.88..=0.995).contains(&covered), "coverage {covered}");
    let unaware = systematic_coverage_on(paper_map(), 0.003, 0.0, blind, 31);
    assert!(unaware < 0.6, "coverage {unaware}");
}

#[test]
fn marker_shifts_in_the_image_enter_the_radius() {
    // Each marker's points shifted together by 0.15 px per axis (blur
    // or edge bias that varies across the field), beside 0.1 px of
    // independent noise per point that the sigmas state.
    let coverage = |config: SolverConfig, seed| {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(seed);
        let mut solver = Solver::new(config);
        let (mut inside, mut n, mut shift_px) = (0, 0, 0.0);
        while n < 200 {
            let truth = random_pose(&mut rng);
            let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
            if dets.len() < MIN_SHIFT_MARKERS {
                continue;
            }
            for d in &mut dets {
                let shift = Vector2::new(rng.gaussian(), rng.gaussian()) * 0.15;
                for c in &mut d.corners_px {
                    *c += shift;
                }
                for c in &mut d.cells_px {
                    c.centre_px += shift;
                }
            }
            let fix = solver.solve(&map, &camera, &dets, None).unwrap();
            let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
            n += 1;
            inside += usize::from(d.xy().norm() <= fix.accuracy_radius_m);
            shift_px += fix.marker_shift_px / 200.0;
        }
        (inside as f64 / n as f64, shift_px)
    };
    let (honest, shift_px) = coverage(SolverConfig::default(), 41);
    assert!((0.88..=0.995).contains(&honest), "coverage {honest}");
    assert!(
        (0.1..0.2).contains(&shift_px),
        "estimated shift {shift_px} px"
    );
    let blind = SolverConfig {
        marker_shift_from_residuals: false,
        ..SolverConfig::default()
    };
    let (blind, _) = coverage(blind, 41);
    assert!(blind < 0.8, "coverage {blind}");
}

#[test]
fn focal_error_enters_the_radius_when_declared() {
    let told = |focal_sigma_rel| SolverConfig {
        focal_sigma_rel,
        ..SolverConfig::default()
    };
    // The focal error moves the fix mostly along one axis, so the
    // circle of the major axis covers more than 95 % of it.
    let declared = systematic_coverage(0.0, 0.01, told(0.01), 32);
    assert!((0.9..=0.999).contains(&declared), "coverage {declared}");
    let blind = |focal_sigma_rel| SolverConfig {
        focal_sigma_rel,
        marker_shift_from_residuals: false,
        ..SolverConfig::default()
    };
    let undeclared = systematic_coverage(0.0, 0.01, blind(0.0), 32);
    assert!(undeclared < 0.6, "coverage {undeclared}");
    // Both at once, both declared.
    let both = SolverConfig {
        placement_sigma_m: 0.003,
        focal_sigma_rel: 0.01,
        ..SolverConfig::default()
    };
    let declared = systematic_coverage(0.003, 0.01, both, 33);
    assert!((0.88..=0.995).contains(&declared), "coverage {declared}");
}

#[test]
fn zones_contain_the_position() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(12);
    for (x, zone) in [(0.3, "west"), (0.8, "east")] {
        let truth = camera_pose([x, 0.6, 1.5], [0.0, 0.0, 0.0]);
        let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
        let fix = solver().solve(&map, &camera, &dets, None).unwrap();
        assert_eq!(fix.zones, vec![zone.to_string()]);
    }
}

#[test]
fn nothing_to_solve() {
    let (map, camera) = (paper_map(), CameraModel::reference());
    assert_eq!(
        solver().solve(&map, &camera, &[], None),
        Err(NoFix::NoDetections)
    );
    let mut rng = Rng::new(13);
    let truth = camera_pose([0.5, 0.6, 1.5], [0.0, 0.0, 0.0]);
    let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
    for d in &mut dets {
        d.id = 4095;
    }
    let err = solver().solve(&map, &camera, &dets, None).unwrap_err();
    let NoFix::NoKnownMarkers { dropped } = err else {
        panic!("{err:?}");
    };
    assert_eq!(dropped.len(), dets.len());
}

#[test]
fn floor_from_camera_follows_formats() {
    // Camera straight below a marker, looking up, image x along floor x:
    // identity rotation, position the camera centre.
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(14);
    let truth = Isometry3::translation(0.52, 0.6, 1.5);
    let dets = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
    let fix = solver().solve(&map, &camera, &dets, None).unwrap();
    let q = crate::map::wxyz_from_rotation(&fix.floor_from_camera.rotation);
    assert!((q[0] - 1.0).abs() < 1e-9, "{q:?}");
    let p = fix.position_m();
    assert!(
        (p[0] - 0.52).abs() < 1e-9 && (p[2] - 1.5).abs() < 1e-9,
        "{p:?}"
    );
}

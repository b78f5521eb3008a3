//! The pose solve for one marker and for six markers of the paper scene
//! (targets: at most 20 µs and 100 µs median in release), the tracker's
//! update, and the smoothing of a 400-pair recording (`locate --smooth`).
//!
//! Run: `cargo bench -p retroloc-core --bench pose`.

// criterion_group! generates an undocumented function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2};
use retroloc_core::CameraModel;
use retroloc_core::pose::testing::{Rng, camera_pose, observe, paper_map};
use retroloc_core::pose::{PlanePoint, Solver, SolverConfig, WarmStart, ippe};
use retroloc_core::smooth::{MeasuredPosition, Sample, SmootherConfig, smooth};
use retroloc_core::track::{Tracker, TrackerConfig};

fn bench_solve(c: &mut Criterion) {
    let (map, camera) = (paper_map(), CameraModel::reference());
    let mut rng = Rng::new(1);
    let truth = camera_pose([0.5, 0.6, 1.5], [3.0, -2.0, 30.0]);
    let all = observe(&map, &camera, 0, &truth, 0.2, 0.2, &mut rng);
    assert!(all.len() >= 6, "the scene shows {} markers", all.len());
    let mut solver = Solver::new(SolverConfig::default());

    for n in [1usize, 6] {
        let dets = &all[..n];
        assert!(solver.solve(&map, &camera, dets, None).is_ok());
        c.bench_function(
            &format!("solve_{n}_marker{}", if n == 1 { "" } else { "s" }),
            |b| b.iter(|| solver.solve(&map, &camera, black_box(dets), None)),
        );
    }
    let prior = truth;
    c.bench_function("solve_6_markers_with_prior", |b| {
        b.iter(|| solver.solve(&map, &camera, black_box(&all[..6]), Some(&prior)))
    });
    // What a server session does for each observation: every visible
    // marker, started from the tracker's prediction (here 2 mm and 0.1
    // degrees off the truth).
    let predicted = Isometry3::from_parts(
        Translation3::new(0.002, -0.001, 0.001),
        UnitQuaternion::from_euler_angles(0.001, -0.001, 0.0015),
    ) * truth;
    let warm = WarmStart {
        floor_index: 0,
        floor_from_camera: predicted,
    };
    assert!(
        solver
            .solve_warm(&map, &camera, &all, Some(&predicted), Some(&warm))
            .is_ok()
    );
    c.bench_function(&format!("solve_{}_markers_warm", all.len()), |b| {
        b.iter(|| {
            solver.solve_warm(
                &map,
                &camera,
                black_box(&all),
                Some(&predicted),
                Some(&warm),
            )
        })
    });
    let Ok(fix) = solver.solve(&map, &camera, &all[..6], None) else {
        return;
    };
    let mut tracker = Tracker::new(TrackerConfig::default());
    let mut t = 0.0;
    c.bench_function("tracker_update", |b| {
        b.iter(|| {
            t += 1.0 / 15.0;
            tracker.update(t, Some(black_box(&fix)))
        })
    });
}

/// IPPE of one marker's four corners: the solver runs it for every
/// detection.
fn bench_ippe(c: &mut Criterion) {
    let camera_from_plane = Isometry3::from_parts(
        Translation3::new(0.3, -0.2, 1.4),
        UnitQuaternion::from_euler_angles(0.2, -0.1, 0.7),
    );
    let points: Vec<PlanePoint> = [(-0.08, 0.08), (0.08, 0.08), (0.08, -0.08), (-0.08, -0.08)]
        .iter()
        .map(|&(x, y)| {
            let p = camera_from_plane * Point3::new(x, y, 0.0);
            PlanePoint {
                plane_xy: Vector2::new(x, y),
                image_n: Vector2::new(p.x / p.z, p.y / p.z),
            }
        })
        .collect();
    c.bench_function("ippe_square", |b| b.iter(|| ippe(black_box(&points))));
}

/// The whole smoothing of 400 pairs (27 s at 15 Hz) of a walk with fixes
/// of 0.3 mm: the density search, the manoeuvre rounds and the final pass.
fn bench_smooth(c: &mut Criterion) {
    let mut rng = Rng::new(3);
    let segment: Vec<Sample> = (0..400)
        .map(|i| {
            let t_s = f64::from(i) / 15.0;
            let truth = nalgebra::Vector3::new(
                0.015 * (2.0 * t_s).sin(),
                0.42 * t_s,
                1.5 + 0.012 * (4.4 * t_s).cos(),
            );
            let noise = nalgebra::Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian());
            Sample {
                t_s,
                fix: Some(MeasuredPosition {
                    position_m: truth + noise * 3e-4,
                    covariance: nalgebra::Matrix3::identity() * 9e-8,
                }),
            }
        })
        .collect();
    let segments = [segment];
    let config = SmootherConfig::default();
    c.bench_function("smooth_400_pairs", |b| {
        b.iter(|| smooth(black_box(&segments), &config))
    });
}

criterion_group!(benches, bench_solve, bench_ippe, bench_smooth);
criterion_main!(benches);

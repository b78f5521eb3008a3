//! The pose solve for one marker and for six markers of the paper scene
//! (targets: at most 20 µs and 100 µs median in release).
//!
//! Run: `cargo bench -p retroloc-core --bench pose`.

// criterion_group! generates an undocumented function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use retroloc_core::CameraModel;
use retroloc_core::pose::testing::{Rng, camera_pose, observe, paper_map};
use retroloc_core::pose::{Solver, SolverConfig};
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

criterion_group!(benches, bench_solve);
criterion_main!(benches);

//! `locate`: `retroloc locate` end to end on rendered paper-scene pairs —
//! detection and pose solve of each pair alone (frames rendered once,
//! outside the timed loop; file decoding not included), per pair; the
//! throughput in pairs per second is the inverse of the median. Beside it,
//! the solve alone on the same pairs' detections. And on two-floor pairs,
//! `locate_pair` with and without the map-guided search (the cost of
//! finding the faint markers that do not read).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_main};
use retroloc_core::detect::GrayFrame;
use retroloc_core::pose::{Solver, SolverConfig};
use retroloc_sim::{RenderedPair, Scene};
use retroloc_tests::{detector_for, locate_in_scene};

/// A built-in scene and five of its pairs (seed 1), rendered once.
fn scene_pairs(name: &str) -> Option<(Scene, Vec<RenderedPair>)> {
    let scene = Scene::builtin(name)?;
    let pairs = [5usize, 25, 45, 65, 85]
        .iter()
        .filter_map(|&i| scene.render_pair(i, 1).ok())
        .collect();
    Some((scene, pairs))
}

/// The pairs' frames, borrowed.
fn frames_of(pairs: &[RenderedPair]) -> Vec<(GrayFrame<'_>, GrayFrame<'_>)> {
    pairs
        .iter()
        .filter_map(|p| {
            let (w, h) = (p.width as usize, p.height as usize);
            Some((
                GrayFrame::packed(&p.on, w, h).ok()?,
                GrayFrame::packed(&p.off, w, h).ok()?,
            ))
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let Some((scene, pairs)) = scene_pairs("paper") else {
        return;
    };
    let frames = frames_of(&pairs);
    let mut detector = detector_for(&scene);
    let mut solver = Solver::new(SolverConfig::default());
    let mut locate = |on: &GrayFrame<'_>, off: &GrayFrame<'_>| -> usize {
        let Ok(out) = detector.detect(on, off) else {
            return 0;
        };
        solver
            .solve(&scene.map, &scene.camera, &out.detections, None)
            .map_or(0, |f| f.markers.len())
    };
    let used: Vec<usize> = frames.iter().map(|(on, off)| locate(on, off)).collect();
    eprintln!("locate: markers used per pair {used:?}");
    let mut g = c.benchmark_group("locate");
    g.throughput(Throughput::Elements(1));
    g.bench_function("paper_pair_detect_solve", |b| {
        let mut k = 0usize;
        b.iter(|| {
            let (on, off) = &frames[k % frames.len()];
            k += 1;
            locate(black_box(on), black_box(off))
        })
    });
    // The solve's share: the same pairs' detections, solved again.
    let detections: Vec<_> = frames
        .iter()
        .filter_map(|(on, off)| Some(detector.detect(on, off).ok()?.detections.clone()))
        .collect();
    g.bench_function("paper_pair_solve_only", |b| {
        let mut k = 0usize;
        b.iter(|| {
            let dets = &detections[k % detections.len()];
            k += 1;
            solver
                .solve(&scene.map, &scene.camera, black_box(dets), None)
                .map_or(0, |f| f.markers.len())
        })
    });
    g.finish();
}

/// Two-floor pairs through `locate_pair`, the guided search off and on.
fn bench_guided(c: &mut Criterion) {
    let Some((scene, pairs)) = scene_pairs("two-floor") else {
        return;
    };
    let frames = frames_of(&pairs);
    let mut detector = detector_for(&scene);
    let mut solver = Solver::new(SolverConfig::default());
    let mut run = |on: &GrayFrame<'_>, off: &GrayFrame<'_>, guided: bool| -> usize {
        locate_in_scene(&mut detector, &mut solver, &scene, on, off, guided)
            .map_or(0, |o| o.detections.len())
    };
    let alone: Vec<usize> = frames.iter().map(|(on, off)| run(on, off, false)).collect();
    let guided: Vec<usize> = frames.iter().map(|(on, off)| run(on, off, true)).collect();
    eprintln!("locate: two-floor detections per pair, read {alone:?}, with the search {guided:?}");
    let mut g = c.benchmark_group("locate");
    g.throughput(Throughput::Elements(1));
    for (name, on_off) in [
        ("two_floor_pair_read_only", false),
        ("two_floor_pair_guided", true),
    ] {
        g.bench_function(name, |b| {
            let mut k = 0usize;
            b.iter(|| {
                let (on, off) = &frames[k % frames.len()];
                k += 1;
                run(black_box(on), black_box(off), on_off)
            })
        });
    }
    g.finish();
}

/// The benchmark group (what `criterion_group!` writes, documented).
fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    bench_guided(&mut c);
}

criterion_main!(benches);

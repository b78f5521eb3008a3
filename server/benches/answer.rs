//! One wearable observation through the server, component by component,
//! on the walk `retroloc loadgen` sends (the `paper` scene's trajectory,
//! the map's marker corners projected at each frame's pose with 0.1 px
//! noise, about 15 markers a frame, thousandths of a pixel on the wire):
//!
//! - `answer/parse_detections`: the session's parse of one detections
//!   message (`ClientMessage::parse`);
//! - `answer/engine_walk`: a session's engine on the next observation of
//!   the walk (to solver detections, tracked solve, the fix's wire form),
//!   what `retroloc loadgen --solve-cost` times;
//! - `answer/serialize_fix`: the fix message's JSON text.
//!
//! Run: `cargo bench -p retroloc-server --bench answer`. Instructions a
//! call: `valgrind --tool=callgrind` on the bench binary with
//! `--bench answer/engine_walk --profile-time 2`, divided by the calls
//! (docs/PERFORMANCE.md).

// criterion_group! generates an undocumented function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use retroloc_core::pose::testing::{Rng, observe};
use retroloc_proto::DetectionRecord;
use retroloc_proto::wire::{ClientMessage, Detections, ServerMessage};
use retroloc_server::engine::{Engine, LiveMap, Observation, ObservationData};

// The server's allocator (every observation allocates its detections, its
// fix and their text).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The walk's detections, frame by frame, as a wearable sends them.
fn walk(scene: &retroloc_sim::Scene) -> Vec<Vec<DetectionRecord>> {
    let mut rng = Rng::new(7);
    (0..scene.default_frames().max(1))
        .filter_map(|i| {
            let pose = scene.pose(i, 1).ok()?;
            let dets = observe(
                &scene.map,
                &scene.camera,
                pose.floor_index,
                &pose.floor_from_camera,
                0.1,
                0.1,
                &mut rng,
            );
            let records: Vec<DetectionRecord> =
                dets.iter().map(DetectionRecord::from_detection).collect();
            (!records.is_empty()).then_some(records)
        })
        .collect()
}

/// Frame `n` of a ping pong over `len` frames (the walk never jumps).
fn ping_pong(n: usize, len: usize) -> usize {
    let cycle = (2 * len).saturating_sub(2).max(1);
    let k = n % cycle;
    if k < len { k } else { cycle - k }
}

fn bench_answer(c: &mut Criterion) {
    let Some(scene) = retroloc_sim::Scene::builtin("paper") else {
        panic!("no paper scene");
    };
    let frames = walk(&scene);
    assert!(!frames.is_empty(), "the walk sees no marker");
    let texts: Vec<String> = frames
        .iter()
        .enumerate()
        .map(|(i, d)| {
            ClientMessage::Detections(Detections {
                seq: Some(i as u64),
                capture_ms: Some(1_765_630_002_000 + 67 * i as u64),
                detections: d.clone(),
            })
            .to_text()
        })
        .collect();
    let mut k = 0;
    c.bench_function("answer/parse_detections", |b| {
        b.iter(|| {
            k = (k + 1) % texts.len();
            ClientMessage::parse(black_box(&texts[k]))
        })
    });

    let live = LiveMap {
        building: "paper-lab".into(),
        version: 1,
        map: Arc::new(scene.map.clone()),
    };
    let mut engine = Engine::new(true);
    let mut n = 0usize;
    let mut next = |engine: &mut Engine| {
        let obs = Observation {
            seq: Some(n as u64),
            capture_ms: 1_000_000 + 67 * n as u64,
            data: ObservationData::Detections(frames[ping_pong(n, frames.len())].clone()),
        };
        n += 1;
        engine.process(&live, &scene.camera, obs)
    };
    let Ok(fix) = next(&mut engine) else {
        panic!("the first observation is refused");
    };
    c.bench_function("answer/engine_walk", |b| {
        b.iter(|| next(&mut engine).is_ok())
    });

    let message = ServerMessage::Fix(Arc::new(fix));
    c.bench_function("answer/serialize_fix", |b| {
        b.iter(|| serde_json::to_string(black_box(&message)).map(|s| s.len()))
    });
}

criterion_group!(benches, bench_answer);
criterion_main!(benches);

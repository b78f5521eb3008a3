//! Rendering speed: one 640 x 480 frame pair of the `paper` scene at 4 x 4
//! supersampling (noise, blur, truth included; the camera's ray table is
//! built once beforehand, as in a run), one live-camera frame exposed from
//! a pose's light layers, and the ray table itself.

// criterion_group! generates an undocumented function.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use retroloc_sim::{RayTable, Scene};

fn render(c: &mut Criterion) {
    let Some(scene) = Scene::builtin("paper") else {
        return;
    };
    let table = RayTable::shared(&scene.camera, scene.conditions.supersampling);
    let mut index = 0;
    c.bench_function("paper pair 640x480 4x4", |b| {
        b.iter(|| {
            index = (index + 1) % 100;
            scene.render_pair_with(&table, index, 1)
        })
    });
    // The live camera: one frame exposed from a pose's light layers.
    if let Ok(layers) = scene.render_layers_with(&table, 0, 1) {
        let mut scratch = retroloc_sim::ExposeScratch::default();
        let mut out = Vec::new();
        let mut seed = 0;
        c.bench_function("live frame 640x480 from layers", |b| {
            b.iter(|| {
                seed += 1;
                let light = retroloc_sim::LiveLight::steady(1.0);
                layers.expose_into(
                    &scene.conditions.sensor,
                    &light,
                    seed,
                    &mut scratch,
                    &mut out,
                );
            })
        });
    }
    let mut group = c.benchmark_group("ray table");
    group.sample_size(10);
    group.bench_function("reference camera 640x480 4x4", |b| {
        b.iter(|| RayTable::build(&scene.camera, 4))
    });
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);

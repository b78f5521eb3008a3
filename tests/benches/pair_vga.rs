//! `pair_vga`: the detector on a 640 x 480 paper-scene pair with its
//! markers, beside the floor of one plain read of both frames (a sum over
//! every pixel, at the speed memory gives: [`plain_read_sum`]), on one
//! core. `read_floor_widening` is the floor the benchmark set until the
//! thirteenth session, the same sum as an iterator of widening adds, which
//! arithmetic bounds, not memory; it stays so older ratios can be related.
//!
//! The thin encoding beside them: `thin_encode`, the wearable's cost (its
//! segmentation of the pair and the message written, Zstandard included),
//! `thin_segment` the segmentation alone, and `thin_detect`, the server's
//! (the message decoded, its pixels placed, its candidates detected).

#![allow(missing_docs)] // criterion_group! defines an undocumented function

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame, ThinConfig, ThinFrames};
use retroloc_proto::wire::{DecodedPair, PairMessage};
use retroloc_sim::Scene;
use retroloc_tests::{detector_for, plain_read_sum};

fn bench(c: &mut Criterion) {
    let Some(scene) = Scene::builtin("paper") else {
        return;
    };
    let Ok(pair) = scene.render_pair(10, 1) else {
        return;
    };
    let (w, h) = (pair.width as usize, pair.height as usize);
    let mut detector = detector_for(&scene);
    let (Ok(on), Ok(off)) = (
        GrayFrame::packed(&pair.on, w, h),
        GrayFrame::packed(&pair.off, w, h),
    ) else {
        return;
    };
    let found = detector
        .detect(&on, &off)
        .map(|o| o.detections.len())
        .unwrap_or(0);
    eprintln!(
        "pair_vga: {found} of {} visible markers detected",
        pair.truth.markers.len()
    );
    let mut g = c.benchmark_group("pair_vga");
    g.bench_function("detect", |b| {
        b.iter(|| {
            detector
                .detect(black_box(&on), black_box(&off))
                .map(|o| o.detections.len())
        })
    });
    // A thin wearable's encoder: the camera, no map.
    let mut encoder = Detector::new(DetectorConfig::default());
    encoder.set_camera(Some(&scene.camera));
    let mut frames = ThinFrames::default();
    for (form, suffix, config) in [
        ("thin", "", ThinConfig::default()),
        ("compact", "_compact", ThinConfig::compact()),
    ] {
        g.bench_function(format!("thin_encode{suffix}"), |b| {
            b.iter(|| thin_message(&mut encoder, black_box(&on), black_box(&off), &config))
        });
        let message = thin_message(&mut encoder, &on, &off, &config).unwrap_or_default();
        let mut detect_thin = || {
            let Ok(DecodedPair::Thin(t)) =
                PairMessage::parse(&message).and_then(PairMessage::decode)
            else {
                return None;
            };
            detector
                .detect_thin(&t, &mut frames)
                .ok()
                .map(|o| o.detections.len())
        };
        eprintln!(
            "pair_vga: the {form} message is {} bytes; {:?} markers detected from it",
            message.len(),
            detect_thin()
        );
        g.bench_function(format!("thin_detect{suffix}"), |b| b.iter(&mut detect_thin));
    }
    let config = ThinConfig::default();
    g.bench_function("thin_segment", |b| {
        b.iter(|| {
            encoder
                .thin_pair(black_box(&on), black_box(&off), &config)
                .map(|t| t.spans.len())
        })
    });
    g.bench_function("read_floor", |b| {
        b.iter(|| plain_read_sum(black_box(&pair.on)) + plain_read_sum(black_box(&pair.off)))
    });
    g.bench_function("read_floor_widening", |b| {
        b.iter(|| {
            let (a, z) = (black_box(&pair.on), black_box(&pair.off));
            let s: u64 = a.iter().map(|&v| u64::from(v)).sum::<u64>()
                + z.iter().map(|&v| u64::from(v)).sum::<u64>();
            s
        })
    });
    g.finish();
    // Stage times: the mean over many calls (one call's are noisy).
    let calls = 500u32;
    let mut sum = [std::time::Duration::ZERO; 6];
    for _ in 0..calls {
        if let Ok(out) = detector.detect(&on, &off) {
            let t = out.times;
            let each = [
                t.difference,
                t.threshold,
                t.components,
                t.quads,
                t.edges,
                t.decode,
            ];
            for (s, e) in sum.iter_mut().zip(each) {
                *s += e;
            }
        }
    }
    let [d, t, c, q, e, k] = sum.map(|s| s.as_secs_f64() * 1e6 / f64::from(calls));
    eprintln!(
        "pair_vga stages (mean of {calls} calls, us): difference {d:.0}, threshold {t:.0}, \
         components {c:.0}, quads {q:.0}, edges {e:.0}, decode {k:.0}"
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);

/// A thin wearable's frame-pair message of `on` and `off` under `config`.
fn thin_message(
    encoder: &mut Detector,
    on: &GrayFrame<'_>,
    off: &GrayFrame<'_>,
    config: &ThinConfig,
) -> Option<Vec<u8>> {
    let thin = encoder.thin_pair(on, off, config).ok()?;
    Some(PairMessage::thin(0, 0, &thin).ok()?.to_bytes())
}

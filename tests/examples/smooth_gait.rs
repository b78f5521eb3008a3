//! What `locate --smooth` would gain on a wearer who moves less smoothly
//! than the simulator's walk: takes the errors of a folder's fixes against
//! their truth (the output of `retroloc locate DIR`, each pair alone), puts
//! them on a brisker gait, smooths that, and prints the position errors
//! before and after (3-D, mm).
//!
//! `cargo run --release -p retroloc-tests --example smooth_gait -- DIR LINES.jsonl [RATE_HZ]`
//!
//! The fixes' sigma is taken from their `accuracy_m` (the 95 % horizontal
//! radius over 2.4477, on all three axes): the lines carry no covariance.
//! The gaits are the walk's own truth (as a check: the folder's fixes as
//! they are), and walks at 1.0 and 1.4 m/s with a fore-aft surge, a sway
//! and a bob at step frequency, as a brisk wearer's head moves.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use retroloc_core::smooth::{MeasuredPosition, Sample, SmootherConfig, smooth};
use retroloc_proto::LocateLine;
use retroloc_proto::files::read_truth;

/// A walk along y at `speed` m/s, steps at `step_hz`: fore-aft surge of
/// `surge_m`, lateral sway of `sway_m` (once a gait cycle) and vertical bob
/// of `bob_m` (once a step).
fn gait(t: f64, speed: f64, step_hz: f64, surge_m: f64, sway_m: f64, bob_m: f64) -> Vector3<f64> {
    let w = 2.0 * std::f64::consts::PI * step_hz;
    Vector3::new(
        sway_m * (0.5 * w * t).sin(),
        speed * t + surge_m * (w * t).sin(),
        1.5 + bob_m * (w * t).cos(),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(dir), Some(lines)) = (args.get(1), args.get(2)) else {
        eprintln!("usage: smooth_gait DIR LINES.jsonl [RATE_HZ]");
        std::process::exit(2);
    };
    let rate_hz: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(15.0);
    let text = std::fs::read_to_string(lines).expect("read the lines");
    // Per fixed pair: time, error against the truth, sigma.
    let mut fixes: Vec<(f64, Vector3<f64>, Vector3<f64>, f64)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line: LocateLine = serde_json::from_str(line).expect("a locate line");
        let (Some(p), Some(r)) = (line.position_m, line.accuracy_m) else {
            continue;
        };
        let truth = read_truth(Path::new(dir), &line.frame).expect("the truth beside the pair");
        let truth = Vector3::from(truth.position_m);
        let t_s = line.frame.parse::<f64>().unwrap_or(i as f64) / rate_hz;
        fixes.push((t_s, Vector3::from(p) - truth, truth, r / 2.4477));
    }
    type Path3 = Box<dyn Fn(f64, Vector3<f64>) -> Vector3<f64>>;
    let gaits: [(&str, Path3); 3] = [
        ("the walk's own truth", Box::new(|_, truth| truth)),
        (
            "1.0 m/s, 1.8 steps/s, surge 2 cm, sway 3 cm, bob 2 cm",
            Box::new(|t, _| gait(t, 1.0, 1.8, 0.02, 0.03, 0.02)),
        ),
        (
            "1.4 m/s, 2.0 steps/s, surge 3 cm, sway 3 cm, bob 3 cm",
            Box::new(|t, _| gait(t, 1.4, 2.0, 0.03, 0.03, 0.03)),
        ),
    ];
    for (name, path) in &gaits {
        let segment: Vec<Sample> = fixes
            .iter()
            .map(|&(t_s, error, truth, sigma)| Sample {
                t_s,
                fix: Some(MeasuredPosition {
                    position_m: path(t_s, truth) + error,
                    covariance: Matrix3::identity() * sigma * sigma,
                }),
            })
            .collect();
        let out =
            smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).expect("smooth");
        let (mut raw, mut smoothed) = (Vec::new(), Vec::new());
        for (&(t_s, error, truth, _), s) in fixes.iter().zip(&out.segments[0]) {
            raw.push(error.norm() * 1e3);
            if let Some(s) = s {
                smoothed.push((s.position_m - path(t_s, truth)).norm() * 1e3);
            }
        }
        let stats = |v: &[f64]| {
            let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
            let max = v.iter().copied().fold(0.0, f64::max);
            format!("mean {mean:.3} max {max:.3} mm")
        };
        println!(
            "{name}: {} fixes {}; smoothed {} (jerk density {:.1e} {:.1e} {:.1e} m²/s⁵, {} manoeuvres)",
            raw.len(),
            stats(&raw),
            stats(&smoothed),
            out.jerk_psd[0],
            out.jerk_psd[1],
            out.jerk_psd[2],
            out.manoeuvres
        );
    }
}

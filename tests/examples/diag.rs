//! Diagnostics: runs the detector in debug mode on rendered pairs and prints
//! each missed marker with the stage that lost it, then a tally by stage.
//!
//! `cargo run --release -p retroloc-tests --example diag -- SCENE FRAMES [SEED]`
//! renders frames of a built-in scene;
//! `cargo run --release -p retroloc-tests --example diag -- DIR [FRAMES]`
//! reads a folder written by `retroloc sim` (its `camera.json`, `map.json`,
//! pairs and truth).
//!
//! Environment: MIN_CONTRAST, MIN_VALUE, FRACTION, MIN_MARGIN, PSF, SAT_MARGIN, TAPS, MIN_SEP,
//! SOFT_CONTRAST, SOFT (0/1) override
//! the configuration; DIAG_PNG writes the amplified difference, the LED-on
//! frame and the foreground of each pair to /tmp; QUIET prints the tally
//! only.

use std::collections::BTreeMap;
use std::path::Path;

use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame, RejectReason, Rejection};
use retroloc_proto::GroundTruth;
use retroloc_sim::Scene;

/// One pair to diagnose.
struct Pair {
    name: String,
    width: usize,
    height: usize,
    on: Vec<u8>,
    off: Vec<u8>,
    truth: GroundTruth,
}

/// The stage a rejection reason belongs to, and its rank (later stages
/// rank higher: the candidate that got furthest explains the miss best).
fn stage(r: &RejectReason) -> (u8, String) {
    match r {
        RejectReason::NotARing { .. } => (1, "quad: not a ring".into()),
        RejectReason::NoQuad => (1, "quad: no quad".into()),
        RejectReason::PoorQuad { .. } => (1, "quad: poor quad".into()),
        RejectReason::Saturated => (1, "quad: saturated".into()),
        RejectReason::Edge(e) => (2, format!("edge: {e:?}")),
        RejectReason::TouchesBorder => (2, "edge: touches border".into()),
        RejectReason::Decode(d) => (3, format!("decode: {d:?}")),
        RejectReason::UnknownId(_) => (4, "decode: unknown id".into()),
        RejectReason::Guided { why, .. } => (5, format!("guided: {why:?}")),
    }
}

fn overlap(r: &Rejection, c: &[[f64; 2]; 4]) -> f64 {
    let (tx0, tx1) = (
        c.iter().map(|p| p[0]).fold(f64::MAX, f64::min),
        c.iter().map(|p| p[0]).fold(f64::MIN, f64::max),
    );
    let (ty0, ty1) = (
        c.iter().map(|p| p[1]).fold(f64::MAX, f64::min),
        c.iter().map(|p| p[1]).fold(f64::MIN, f64::max),
    );
    let [x0, y0, x1, y1] = r.bbox.map(f64::from);
    let ix = (tx1.min(x1 + 0.5) - tx0.max(x0 - 0.5)).max(0.0);
    let iy = (ty1.min(y1 + 0.5) - ty0.max(y0 - 0.5)).max(0.0);
    let a = (tx1 - tx0) * (ty1 - ty0);
    ix * iy / a.max(1.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let first = args.get(1).map_or("paper", String::as_str);
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let mut config = DetectorConfig {
        debug: true,
        ..DetectorConfig::default()
    };
    if let Some(v) = env("MIN_CONTRAST") {
        config.segment.min_contrast = v as u8;
    }
    if let Some(v) = env("MIN_VALUE") {
        config.segment.min_value = v as u8;
    }
    if let Some(v) = env("FRACTION") {
        config.segment.threshold_fraction = v;
    }
    if let Some(v) = env("MIN_MARGIN") {
        config.decode.min_margin = v;
    }
    if let Some(v) = env("PSF") {
        config.decode.psf_sigma_px = v;
    }
    if let Some(v) = env("WINDOW") {
        config.edges.window_px = v;
    }
    if let Some(v) = env("PASSES") {
        config.edges.passes = v as usize;
    }
    if let Some(v) = env("FRAC_EDGE") {
        config.edges.min_fraction = v;
    }
    if let Some(v) = env("SMOOTH") {
        config.segment.smooth = v > 0.0;
    }
    if let Some(v) = env("PLANE") {
        config.decode.frame_plane = v > 0.0;
    }
    if let Some(v) = env("GAP") {
        config.segment.join_gap_px = v as u16;
    }
    if let Some(v) = env("TAPS") {
        config.edges.along_half_taps = v as usize;
    }
    if let Some(v) = env("RELAXED_EDGE") {
        config.edges.relaxed_fraction = v;
    }
    if let Some(v) = env("MIN_SEP") {
        config.decode.min_separation = v;
    }
    if let Some(v) = env("SOFT_CONTRAST") {
        config.decode.soft_min_contrast = v;
    }
    if let Some(v) = env("SOFT") {
        config.decode.soft = v > 0.0;
    }
    if let Some(v) = env("SAT_MARGIN") {
        config.segment.saturation_margin_px = v as u8;
    }
    let quiet = std::env::var_os("QUIET").is_some();
    let mut detector = Detector::new(config);
    let mut pairs: Box<dyn Iterator<Item = Result<Pair, Box<dyn std::error::Error>>>>;
    let dir = Path::new(first);
    let (cx0, cy0);
    if dir.is_dir() {
        let frames: usize = args.get(2).map_or(Ok(usize::MAX), |s| s.parse())?;
        let camera = retroloc_proto::files::read_camera(&dir.join("camera.json"))?;
        let map = retroloc_proto::files::read_map(&dir.join("map.json"))?;
        (cx0, cy0) = (camera.cx, camera.cy);
        detector.set_camera(Some(&camera));
        detector.set_map(&map);
        let list = retroloc_tools::pairs::list_pairs(dir)?;
        let dir = dir.to_path_buf();
        pairs = Box::new(list.into_iter().take(frames).map(move |p| {
            let l = retroloc_tools::pairs::load_pair(&p, None)?;
            let truth = retroloc_proto::files::read_truth(&dir, &p.stem)?;
            Ok(Pair {
                name: p.stem.clone(),
                width: l.width as usize,
                height: l.height as usize,
                on: l.on,
                off: l.off,
                truth,
            })
        }));
    } else {
        let frames: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
        let seed: u64 = args.get(3).map_or(Ok(1), |s| s.parse())?;
        let scene = Scene::builtin(first).ok_or("unknown scene")?;
        (cx0, cy0) = (scene.camera.cx, scene.camera.cy);
        detector.set_camera(Some(&scene.camera));
        detector.set_map(&scene.map);
        pairs = Box::new((0..frames).map(move |i| {
            let index = i * 7 % scene.default_frames();
            let p = scene.render_pair(index, seed)?;
            Ok(Pair {
                name: format!("{index}"),
                width: p.width as usize,
                height: p.height as usize,
                on: p.on,
                off: p.off,
                truth: p.truth,
            })
        }));
    }
    let (mut visible, mut found, mut wrong) = (0, 0, 0);
    let mut tally: BTreeMap<String, usize> = BTreeMap::new();
    let mut by_size: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
    let mut total_us = Vec::new();
    let mut corner_err = Vec::new();
    for pair in pairs.by_ref() {
        let pair = pair?;
        let (w, h) = (pair.width, pair.height);
        let name = &pair.name;
        if std::env::var_os("DIAG_PNG").is_some() {
            let amp: Vec<u8> = pair
                .on
                .iter()
                .zip(&pair.off)
                .map(|(a, b)| a.saturating_sub(*b).saturating_mul(4))
                .collect();
            image::GrayImage::from_raw(w as u32, h as u32, amp)
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}.png"))?;
            image::GrayImage::from_raw(w as u32, h as u32, pair.on.clone())
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}_on.png"))?;
            detector.detect(
                &GrayFrame::packed(&pair.on, w, h)?,
                &GrayFrame::packed(&pair.off, w, h)?,
            )?;
            let mut fg = vec![0u8; w * h];
            for (y, x0, x1) in detector.foreground_runs() {
                for x in x0..=x1 {
                    fg[y as usize * w + x as usize] = 255;
                }
            }
            image::GrayImage::from_raw(w as u32, h as u32, fg)
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}_fg.png"))?;
        }
        let out = detector.detect(
            &GrayFrame::packed(&pair.on, w, h)?,
            &GrayFrame::packed(&pair.off, w, h)?,
        )?;
        total_us.push(out.times.total().as_secs_f64() * 1e6);
        let truth = &pair.truth;
        visible += truth.markers.len();
        for d in &out.detections {
            let known = truth.markers.iter().any(|m| m.id == d.id)
                || truth.occluded.contains(&d.id)
                || truth.in_view.contains(&d.id);
            if !known {
                wrong += 1;
                println!("{name}: WRONG ID {} at {:?}", d.id, d.corners_px[0]);
            }
        }
        if !quiet {
            println!(
                "frame {name}: {} visible, {} detected, {:?}, {:?}",
                truth.markers.len(),
                out.detections.len(),
                out.times.total(),
                out.times,
            );
        }
        for m in &truth.markers {
            let c = m.corners_px;
            let min_edge = (0..4)
                .map(|k| {
                    let (a, b) = (c[k], c[(k + 1) % 4]);
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(f64::MAX, f64::min);
            let bucket = (min_edge / 10.0) as u32 * 10;
            let e = by_size.entry(bucket).or_default();
            e.0 += 1;
            if let Some(d) = out.detections.iter().find(|d| d.id == m.id) {
                found += 1;
                e.1 += 1;
                for (p, t) in d.corners_px.iter().zip(&c) {
                    corner_err.push((p.x - t[0]).hypot(p.y - t[1]));
                }
                continue;
            }
            let (cx, cy) = (
                c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            );
            let near: Vec<&Rejection> = out
                .rejected
                .iter()
                .filter(|r| overlap(r, &c) > 0.3)
                .collect();
            let best = near
                .iter()
                .map(|r| (stage(&r.reason), r))
                .max_by_key(|((rank, _), r)| (*rank, (overlap(r, &c) * 100.0) as i64));
            let why = best.map_or_else(
                || "threshold: no candidate".to_string(),
                |((_, s), _)| s.clone(),
            );
            let class = match min_edge {
                e if e < 20.0 => "<20px",
                e if e < 40.0 => "20-40px",
                _ => ">=40px",
            };
            *tally.entry(format!("{class:>7} {why}")).or_default() += 1;
            if quiet {
                continue;
            }
            let (x0, x1) = (
                c.iter().map(|p| p[0]).fold(f64::MAX, f64::min).max(0.0) as usize,
                c.iter().map(|p| p[0]).fold(0.0, f64::max) as usize,
            );
            let (y0, y1) = (
                c.iter().map(|p| p[1]).fold(f64::MAX, f64::min).max(0.0) as usize,
                c.iter().map(|p| p[1]).fold(0.0, f64::max) as usize,
            );
            let (mut maxd, mut maxon) = (0u8, 0u8);
            for y in y0..=y1.min(h - 1) {
                for x in x0..=x1.min(w - 1) {
                    maxd = maxd.max(pair.on[y * w + x].saturating_sub(pair.off[y * w + x]));
                    maxon = maxon.max(pair.on[y * w + x]);
                }
            }
            let reasons: Vec<String> = near
                .iter()
                .map(|r| {
                    let q = r.quad_px.map(|q| q.map(|p| [p.x.round(), p.y.round()]));
                    format!("{} {:?} quad {:?}", r.reason, r.bbox, q)
                })
                .collect();
            println!(
                "  missed {} at ({cx:.0}, {cy:.0}) r {:.0} edge {min_edge:.0}px, max diff {maxd}, \
                 max on {maxon}: {why}; {reasons:?}",
                m.id,
                (cx - cx0).hypot(cy - cy0),
            );
        }
        if quiet {
            continue;
        }
        for d in &out.detections {
            if let Some(t) = truth.markers.iter().find(|m| m.id == d.id) {
                let e: Vec<String> = (0..4)
                    .map(|k| {
                        format!(
                            "{:.3}",
                            (d.corners_px[k].x - t.corners_px[k][0])
                                .hypot(d.corners_px[k].y - t.corners_px[k][1])
                        )
                    })
                    .collect();
                println!(
                    "  found {} err {:?} sigma {:?}",
                    d.id,
                    e,
                    d.corner_sigma_px.map(|s| (s * 1000.0).round() / 1000.0)
                );
            } else {
                println!("  found {} not fully visible", d.id);
            }
        }
    }
    println!("misses by stage:");
    for (k, v) in &tally {
        println!("  {v:5}  {k}");
    }
    println!("found by shortest edge (px): bucket found/visible");
    for (k, (v, f)) in &by_size {
        println!("  {k:3}-{:3}: {f}/{v}", k + 10);
    }
    total_us.sort_by(f64::total_cmp);
    corner_err.sort_by(f64::total_cmp);
    let q = |v: &[f64], f: f64| {
        v.get(((v.len() as f64 - 1.0) * f).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    println!(
        "corner error median {:.3} px, p95 {:.3} px, max {:.3} px",
        q(&corner_err, 0.5),
        q(&corner_err, 0.95),
        q(&corner_err, 1.0)
    );
    println!(
        "TOTAL found {found} of {visible} ({:.2} %), {wrong} wrong IDs, median {:.0} us",
        100.0 * found as f64 / visible.max(1) as f64,
        total_us.get(total_us.len() / 2).copied().unwrap_or(0.0)
    );
    Ok(())
}

//! Diagnostics: renders frames of a built-in scene, runs the detector in
//! debug mode, and prints each missed marker with the rejections near it.
//!
//! `cargo run --release -p retroloc-tests --example diag -- SCENE FRAMES [SEED]`

use retroloc_core::detect::DetectorConfig;
use retroloc_sim::Scene;
use retroloc_tests::detect;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("paper", String::as_str);
    let frames: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
    let seed: u64 = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let scene = Scene::builtin(name).ok_or("unknown scene")?;
    let mut config = DetectorConfig {
        debug: true,
        ..DetectorConfig::default()
    };
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(v) = env("MIN_CONTRAST") {
        config.min_contrast = v as u8;
    }
    if let Some(v) = env("MIN_VALUE") {
        config.min_value = v as u8;
    }
    if let Some(v) = env("FRACTION") {
        config.threshold_fraction = v;
    }
    if let Some(v) = env("MIN_MARGIN") {
        config.min_margin = v;
    }
    if let Some(v) = env("PSF") {
        config.psf_sigma_px = v;
    }
    let mut detector = retroloc_core::detect::Detector::new(config);
    detector.set_camera(Some(&scene.camera));
    detector.set_map(&scene.map);
    let (mut visible, mut found) = (0, 0);
    for i in 0..frames {
        let index = i * 7 % scene.default_frames();
        let pair = scene.render_pair(index, seed)?;
        if std::env::var_os("DIAG_PNG").is_some() {
            let amp: Vec<u8> = pair
                .on
                .iter()
                .zip(&pair.off)
                .map(|(a, b)| a.saturating_sub(*b).saturating_mul(4))
                .collect();
            image::GrayImage::from_raw(pair.width, pair.height, amp)
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}_{index}.png"))?;
            image::GrayImage::from_raw(pair.width, pair.height, pair.on.clone())
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}_{index}_on.png"))?;
        }
        if std::env::var_os("DIAG_PNG").is_some() {
            // Run once for the foreground picture (the result borrows the
            // detector), then again below for the report.
            detect(&mut detector, &pair)?;
            let mut fg = vec![0u8; (pair.width * pair.height) as usize];
            for (y, x0, x1) in detector.foreground_runs() {
                for x in x0..=x1 {
                    fg[y as usize * pair.width as usize + x as usize] = 255;
                }
            }
            image::GrayImage::from_raw(pair.width, pair.height, fg)
                .ok_or("size")?
                .save(format!("/tmp/diag_{name}_{index}_fg.png"))?;
        }
        let out = detector.detect(
            &retroloc_core::detect::GrayFrame::packed(
                &pair.on,
                pair.width as usize,
                pair.height as usize,
            )?,
            &retroloc_core::detect::GrayFrame::packed(
                &pair.off,
                pair.width as usize,
                pair.height as usize,
            )?,
        )?;
        visible += pair.truth.markers.len();
        found += pair
            .truth
            .markers
            .iter()
            .filter(|m| out.detections.iter().any(|d| d.id == m.id))
            .count();
        println!(
            "frame {index}: {} visible, {} detected, {:?} total, {:?}",
            pair.truth.markers.len(),
            out.detections.len(),
            out.times.total(),
            out.times
        );
        for m in &pair.truth.markers {
            if out.detections.iter().any(|d| d.id == m.id) {
                continue;
            }
            let c = m.corners_px;
            let (cx, cy) = (
                c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            );
            let near: Vec<String> = out
                .rejected
                .iter()
                .filter(|r| {
                    let [x0, y0, x1, y1] = r.bbox.map(f64::from);
                    cx >= x0 - 5.0 && cx <= x1 + 5.0 && cy >= y0 - 5.0 && cy <= y1 + 5.0
                })
                .map(|r| format!("{} bbox {:?}", r.reason, r.bbox))
                .collect();
            let (x0, x1) = (
                c.iter().map(|p| p[0]).fold(f64::MAX, f64::min) as usize,
                c.iter().map(|p| p[0]).fold(0.0, f64::max) as usize,
            );
            let (y0, y1) = (
                c.iter().map(|p| p[1]).fold(f64::MAX, f64::min) as usize,
                c.iter().map(|p| p[1]).fold(0.0, f64::max) as usize,
            );
            let w = pair.width as usize;
            let mut maxd = 0u8;
            let mut maxon = 0u8;
            for y in y0..=y1.min(pair.height as usize - 1) {
                for x in x0..=x1.min(w - 1) {
                    maxd = maxd.max(pair.on[y * w + x].saturating_sub(pair.off[y * w + x]));
                    maxon = maxon.max(pair.on[y * w + x]);
                }
            }
            println!("  max diff {maxd}, max on {maxon}");
            println!(
                "  missed {} at ({cx:.0}, {cy:.0}) size {:.0}px: {near:?}",
                m.id,
                (c[1][0] - c[0][0]).hypot(c[1][1] - c[0][1])
            );
        }
        for d in &out.detections {
            if let Some(t) = pair.truth.markers.iter().find(|m| m.id == d.id) {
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
    println!(
        "TOTAL found {found} of {visible} ({:.2} %)",
        100.0 * found as f64 / visible.max(1) as f64
    );
    Ok(())
}

//! How much signal each visible marker offers, against what the detector
//! finds: an oracle's view of the recall figures.
//!
//! `cargo run --release -p retroloc-tests --example snr -- SCENE FRAMES [SEED]`
//! renders each frame of a built-in scene twice, as the scene says and with
//! the sensor's noise off (same pose, same light), runs the detector on the
//! noisy pair, and for every marker the truth lists measures, through the
//! true corners:
//!
//! - `A`: the mean level of its set cells minus that of its blank cells,
//!   sampled at the cell centres of the noise-free difference (blur and
//!   fall-off included);
//! - `sigma`: the standard deviation of the noise (noisy minus noise-free
//!   difference) over its bounding box;
//! - `s`: its cell side in pixels (square root of the quad's area / cells);
//! - `d = A * s / sigma`: the signal-to-noise ratio of one cell read by an
//!   oracle that knows the marker's exact place and integrates over the
//!   whole cell. Below about 2 a single cell is read wrongly more than one
//!   time in six even by that oracle.
//!
//! It prints found / visible per bin of `d` (read alone, and with the
//! map-guided search) and of the cell side, and the markers the read
//! missed by their presence SNR (a matched filter with the marker's exact
//! noise-free image, background-levelled, within 2 px of its quad); with
//! `SNR_LIST` set, each missed marker with its `d` first.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_core::pose::{Solver, SolverConfig};
use retroloc_sim::Scene;
use retroloc_tests::locate_in_scene;

/// The homography taking `from[k]` to `to[k]`, k = 0..4.
fn homography(from: &[[f64; 2]; 4], to: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (from[k], to[k]);
        let r = 2 * k;
        a.set_row(
            r,
            &SMatrix::<f64, 1, 8>::from_row_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]),
        );
        a.set_row(
            r + 1,
            &SMatrix::<f64, 1, 8>::from_row_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]),
        );
        b[r] = u;
        b[r + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    Some(Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// Bilinear sample of a signed image.
fn sample(img: &[f64], w: usize, h: usize, x: f64, y: f64) -> Option<f64> {
    let (x, y) = (x - 0.5, y - 0.5);
    if x < 0.0 || y < 0.0 || x >= (w - 1) as f64 || y >= (h - 1) as f64 {
        return None;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xx: usize, yy: usize| img[yy * w + xx];
    Some(
        at(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + at(x0 + 1, y0) * fx * (1.0 - fy)
            + at(x0, y0 + 1) * (1.0 - fx) * fy
            + at(x0 + 1, y0 + 1) * fx * fy,
    )
}

fn signed_diff(on: &[u8], off: &[u8]) -> Vec<f64> {
    on.iter()
        .zip(off)
        .map(|(&a, &b)| f64::from(a) - f64::from(b))
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("two-floor", String::as_str);
    let frames: usize = args.get(2).map_or(Ok(100), |s| s.parse())?;
    let seed: u64 = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let scene = Scene::builtin(name).ok_or("unknown scene")?;
    let mut clean = scene.clone();
    clean.conditions.sensor.noise = false;
    let mut detector = Detector::new(DetectorConfig::default());
    detector.set_camera(Some(&scene.camera));
    detector.set_map(&scene.map);
    // Bins: d in steps of 1 (last open), cell side in steps of 0.5 px.
    let mut by_d: BTreeMap<u32, (usize, usize, usize)> = BTreeMap::new();
    let mut solver = Solver::new(SolverConfig::default());
    let mut guided_found = 0usize;
    let mut by_side: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
    let mut by_presence: BTreeMap<u32, (usize, usize, usize)> = BTreeMap::new();
    let (mut visible, mut found) = (0usize, 0usize);
    for index in 0..frames {
        let noisy = scene.render_pair(index, seed)?;
        let quiet = clean.render_pair(index, seed)?;
        let (w, h) = (noisy.width as usize, noisy.height as usize);
        let (on, off) = (
            GrayFrame::packed(&noisy.on, w, h)?,
            GrayFrame::packed(&noisy.off, w, h)?,
        );
        // Read alone, then with the map-guided search.
        let mut run = |guided: bool| -> Result<Vec<u64>, retroloc_core::Error> {
            let out = locate_in_scene(&mut detector, &mut solver, &scene, &on, &off, guided)?;
            Ok(out.detections.iter().map(|d| d.id).collect())
        };
        let detected = run(false)?;
        let with_search = run(true)?;
        let dn = signed_diff(&noisy.on, &noisy.off);
        let dc = signed_diff(&quiet.on, &quiet.off);
        for m in &noisy.truth.markers {
            let Some(placed) = scene.map.markers.iter().find(|p| p.id == m.id) else {
                continue;
            };
            let shape = scene.map.shape(placed);
            let Some(hm) = homography(&shape.corners_m(), &m.corners_px) else {
                continue;
            };
            let grid = &placed.cells;
            let (mut set, mut blank) = (Vec::new(), Vec::new());
            for row in 0..shape.grid {
                for col in 0..shape.grid {
                    let [x, y] = shape.cell_centre_m(row, col);
                    let p = hm * Vector3::new(x, y, 1.0);
                    let Some(v) = sample(&dc, w, h, p.x / p.z, p.y / p.z) else {
                        continue;
                    };
                    if grid.get(row, col) {
                        set.push(v);
                    } else {
                        blank.push(v);
                    }
                }
            }
            if set.is_empty() || blank.is_empty() {
                continue;
            }
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let contrast = mean(&set) - mean(&blank);
            let xs = m.corners_px.map(|c| c[0]);
            let ys = m.corners_px.map(|c| c[1]);
            let (x0, x1) = (
                xs.iter().copied().fold(f64::MAX, f64::min).max(0.0) as usize,
                (xs.iter().copied().fold(f64::MIN, f64::max) as usize).min(w - 1),
            );
            let (y0, y1) = (
                ys.iter().copied().fold(f64::MAX, f64::min).max(0.0) as usize,
                (ys.iter().copied().fold(f64::MIN, f64::max) as usize).min(h - 1),
            );
            let mut noise = Vec::new();
            for y in y0..=y1 {
                for x in x0..=x1 {
                    noise.push(dn[y * w + x] - dc[y * w + x]);
                }
            }
            let nm = mean(&noise);
            let sigma =
                (noise.iter().map(|v| (v - nm).powi(2)).sum::<f64>() / noise.len() as f64).sqrt();
            let c = &m.corners_px;
            let c4 = m.corners_px;
            let orient = {
                let a2 = (c[1][0] - c[0][0]) * (c[2][1] - c[0][1])
                    - (c[1][1] - c[0][1]) * (c[2][0] - c[0][0]);
                if a2 >= 0.0 { -1.0 } else { 1.0 }
            };
            let area = 0.5
                * ((c[0][0] * c[1][1] - c[1][0] * c[0][1])
                    + (c[1][0] * c[2][1] - c[2][0] * c[1][1])
                    + (c[2][0] * c[3][1] - c[3][0] * c[2][1])
                    + (c[3][0] * c[0][1] - c[0][0] * c[3][1]))
                    .abs();
            let side = area.sqrt() * shape.cell_m / shape.edge_m;
            let d = contrast * side / sigma.max(1e-9);
            let hit = detected.contains(&m.id);
            // Presence SNR: a matched filter that knows the marker's exact
            // image (noise-free difference within 2 px of its quad).
            let inside = |x: f64, y: f64, grow: f64| {
                (0..4).all(|k| {
                    let (a, b) = (c4[k], c4[(k + 1) % 4]);
                    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                    let len = (ex * ex + ey * ey).sqrt().max(1e-9);
                    ((x - a[0]) * ey - (y - a[1]) * ex) / len * orient >= -grow
                })
            };
            // The ceiling's own LED-lit level around the marker (2-6 px out).
            let mut around = Vec::new();
            let (bx0, by0) = (x0.saturating_sub(6), y0.saturating_sub(6));
            let (bx1, by1) = ((x1 + 6).min(w - 1), (y1 + 6).min(h - 1));
            for y in by0..=by1 {
                for x in bx0..=bx1 {
                    let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                    if inside(fx, fy, 6.0) && !inside(fx, fy, 2.0) {
                        around.push(dc[y * w + x]);
                    }
                }
            }
            around.sort_by(f64::total_cmp);
            let bg = around.get(around.len() / 2).copied().unwrap_or(0.0);
            let mut energy = 0.0f64;
            for y in by0..=by1 {
                for x in bx0..=bx1 {
                    if inside(x as f64 + 0.5, y as f64 + 0.5, 2.0) {
                        energy += (dc[y * w + x] - bg).powi(2);
                    }
                }
            }
            let presence = energy.sqrt() / sigma.max(1e-9);
            let others = detected.iter().filter(|&&i| i != m.id).count();
            let searched = with_search.contains(&m.id);
            guided_found += usize::from(searched);
            if !hit {
                let e = by_presence
                    .entry((presence / 5.0).min(8.0) as u32)
                    .or_default();
                e.0 += usize::from(others >= 1);
                e.1 += usize::from(searched);
                e.2 += 1;
            }
            if !hit && std::env::var_os("SNR_LIST").is_some() {
                println!(
                    "missed frame {index} id {} d {d:.2} cell {side:.2} px",
                    m.id
                );
            }
            visible += 1;
            found += usize::from(hit);
            let e = by_d.entry(d.clamp(0.0, 12.0) as u32).or_default();
            e.0 += usize::from(hit);
            e.1 += usize::from(searched);
            e.2 += 1;
            let e = by_side.entry((side * 2.0).min(12.0) as u32).or_default();
            e.0 += usize::from(hit);
            e.1 += 1;
        }
    }
    println!(
        "{name}, {frames} frames, seed {seed}: read {found}, with the guided search {guided_found}, of {visible}"
    );
    println!(
        "oracle cell SNR d = A * s / sigma: read / with the search / visible (cumulative visible)"
    );
    let mut cum = 0;
    for (k, (f, g, v)) in &by_d {
        cum += v;
        let label = if *k >= 12 {
            ">=12".to_string()
        } else {
            format!("{k:>2}-{:<2}", k + 1)
        };
        println!("  d {label}: {f:>5} / {g:>5} / {v:<5} ({cum})");
    }
    println!(
        "markers the read missed, by presence SNR (bins of 5): another marker read / found by the search / missed"
    );
    for (k, (o, g, v)) in &by_presence {
        println!("  {:>3}-{:<3}: {o:>5} / {g:>5} / {v}", k * 5, k * 5 + 5);
    }
    println!("cell side (px): found / visible");
    for (k, (f, v)) in &by_side {
        println!(
            "  {:>4.1}-{:<4.1}: {f:>5} / {v}",
            *k as f64 / 2.0,
            (*k + 1) as f64 / 2.0
        );
    }
    Ok(())
}

//! Cell-centre errors against the truth: renders pairs of a built-in scene,
//! detects them, and compares every measured set-cell centre with the
//! projection of the cell's true centre (the LED-on frame's pose), beside
//! its reported sigma. Corners likewise, for scale.
//!
//! `cargo run --release -p retroloc-tests --example cells -- SCENE FRAMES [SEED]`
//!
//! Also prints what the errors do not follow: the sub-pixel phase of the
//! centre (the window is centred on the rounded pixel), the pull of the lit
//! neighbours (set cells, and the frame beyond the grid unless `NOFRAME` is
//! set), and the projected cell's area centroid against its projected
//! centre (perspective and lens). Used to set
//! `DecodeConfig::cell_model_sigma_px`.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use retroloc_core::detect::GrayFrame;
use retroloc_sim::Scene;
use retroloc_tests::detector_for;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("paper", String::as_str);
    let frames: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let seed: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let scene = Scene::builtin(name).expect("built-in scene");
    let mut detector = detector_for(&scene);
    let (mut cell_err, mut cell_z, mut corner_err) = (Vec::new(), Vec::new(), Vec::new());
    let mut by_size: Vec<(f64, f64, f64)> = Vec::new();
    let mut phase: Vec<(f64, f64)> = Vec::new();
    let mut persp: Vec<(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>)> = Vec::new();
    let mut pulls: Vec<(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>)> = Vec::new();
    let frame_counts = std::env::var_os("NOFRAME").is_none();
    for i in 0..frames {
        let pair = scene.render_pair(i, seed).expect("render");
        let (w, h) = (pair.width as usize, pair.height as usize);
        let on = GrayFrame::packed(&pair.on, w, h).expect("frame");
        let off = GrayFrame::packed(&pair.off, w, h).expect("frame");
        let t = &pair.truth;
        let q = t.rotation_wxyz;
        let floor_from_camera = Isometry3::from_parts(
            Translation3::new(t.position_m[0], t.position_m[1], t.position_m[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        );
        let camera_from_floor = floor_from_camera.inverse();
        let out = detector.detect(&on, &off).expect("detect");
        for d in &out.detections {
            let Some(pm) = scene.map.marker(d.id) else {
                continue;
            };
            let shape = scene.map.shape(pm);
            let Some(tm) = t.markers.iter().find(|m| m.id == d.id) else {
                continue;
            };
            let side = (0..4)
                .map(|k| {
                    let (a, b) = (tm.corners_px[k], tm.corners_px[(k + 1) % 4]);
                    (a[0] - b[0]).hypot(a[1] - b[1])
                })
                .fold(f64::MAX, f64::min);
            for k in 0..4 {
                let e = (d.corners_px[k].x - tm.corners_px[k][0])
                    .hypot(d.corners_px[k].y - tm.corners_px[k][1]);
                corner_err.push(e);
            }
            for c in &d.cells_px {
                let [x, y] = shape.cell_centre_m(c.row, c.col);
                let p = camera_from_floor * (pm.floor_from_marker * Point3::new(x, y, 0.0));
                let Some(px) = scene.camera.project(&p.coords) else {
                    continue;
                };
                let e = (c.centre_px - px).norm();
                cell_err.push(e);
                cell_z.push(e / c.sigma_px);
                by_size.push((side, e, c.sigma_px));
                let ev = c.centre_px - px;
                // Pull of the lit neighbours (set cells; the frame beyond the
                // grid): the sum of unit directions towards them.
                let n = shape.grid as i64;
                let mut pull = nalgebra::Vector2::zeros();
                for (dr, dc) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (rr, cc) = (i64::from(c.row) + dr, i64::from(c.col) + dc);
                    let lit = if rr < 0 || cc < 0 || rr >= n || cc >= n {
                        frame_counts
                    } else {
                        pm.cells.get(rr as u32, cc as u32)
                    };
                    if lit {
                        let step = [shape.pitch_m() * dc as f64, shape.pitch_m() * dr as f64];
                        let q = camera_from_floor
                            * (pm.floor_from_marker * Point3::new(x + step[0], y + step[1], 0.0));
                        if let Some(qp) = scene.camera.project(&q.coords) {
                            pull += (qp - px).normalize();
                        }
                    }
                }
                pulls.push((pull, ev));
                // Area centroid of the projected cell (a finely sampled
                // polygon through the lens) against the projected centre.
                let hc = shape.cell_m / 2.0;
                let steps = 8;
                let mut poly = Vec::new();
                for (ax, ay, bx, by) in [
                    (-hc, -hc, hc, -hc),
                    (hc, -hc, hc, hc),
                    (hc, hc, -hc, hc),
                    (-hc, hc, -hc, -hc),
                ] {
                    for k in 0..steps {
                        let t = k as f64 / steps as f64;
                        let (u, v) = (ax + (bx - ax) * t, ay + (by - ay) * t);
                        let q = camera_from_floor
                            * (pm.floor_from_marker * Point3::new(x + u, y + v, 0.0));
                        if let Some(qp) = scene.camera.project(&q.coords) {
                            poly.push(qp);
                        }
                    }
                }
                let (mut a2, mut cxs, mut cys) = (0.0, 0.0, 0.0);
                for k in 0..poly.len() {
                    let (p0, p1) = (poly[k], poly[(k + 1) % poly.len()]);
                    let cr = p0.x * p1.y - p1.x * p0.y;
                    a2 += cr;
                    cxs += (p0.x + p1.x) * cr;
                    cys += (p0.y + p1.y) * cr;
                }
                let ac = nalgebra::Vector2::new(cxs / (3.0 * a2), cys / (3.0 * a2));
                let off = ac - px.coords;
                persp.push((off, ev));
                phase.push((px.x - px.x.round(), ev.x));
                phase.push((px.y - px.y.round(), ev.y));
            }
        }
    }
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p) as usize]
    };
    println!(
        "{name}: {} cells: error median {:.3} px, p95 {:.3}; error/sigma median {:.2} (2-D Gaussian 1.18), p95 {:.2} (2.45)",
        cell_err.len(),
        q(&mut cell_err, 0.5),
        q(&mut cell_err, 0.95),
        q(&mut cell_z, 0.5),
        q(&mut cell_z, 0.95)
    );
    println!(
        "{name}: {} corners: error median {:.3} px, p95 {:.3}",
        corner_err.len(),
        q(&mut corner_err, 0.5),
        q(&mut corner_err, 0.95)
    );
    // Pixel locking: the error along an axis against the true centre's
    // sub-pixel phase (the window is centred on the rounded pixel).
    let (sxx, sxy) = phase
        .iter()
        .fold((0.0, 0.0), |(a, b), &(f, e)| (a + f * f, b + f * e));
    println!(
        "  error against sub-pixel phase: slope {:.3} px per px",
        sxy / sxx
    );
    let (spp, spe) = pulls.iter().fold((0.0, 0.0), |(a, b), (p, e)| {
        (a + p.norm_squared(), b + p.dot(e))
    });
    let resid: Vec<f64> = pulls
        .iter()
        .map(|(p, e)| (e - p * (spe / spp)).norm())
        .collect();
    let mut resid = resid;
    println!(
        "  error along the lit neighbours' pull: {:.4} px per neighbour; cell error median after removing it {:.3} px",
        spe / spp,
        q(&mut resid, 0.5)
    );
    let (spp, spe) = persp.iter().fold((0.0, 0.0), |(a, b), (p, e)| {
        (a + p.norm_squared(), b + p.dot(e))
    });
    let mut offs: Vec<f64> = persp.iter().map(|(p, _)| p.norm()).collect();
    let mut left: Vec<f64> = persp.iter().map(|(p, e)| (e - p).norm()).collect();
    println!(
        "  area centroid - projected centre: median {:.4} px; error along it {:.3} per unit; error median with it removed {:.3} px",
        q(&mut offs, 0.5),
        spe / spp,
        q(&mut left, 0.5)
    );
    by_size.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = by_size.len();
    for k in 0..4 {
        let part = &by_size[k * n / 4..(k + 1) * n / 4];
        let mut e: Vec<f64> = part.iter().map(|v| v.1).collect();
        let mut s: Vec<f64> = part.iter().map(|v| v.2).collect();
        println!(
            "  shortest side {:.0}-{:.0} px: cell error median {:.3} px, sigma median {:.3} px",
            part[0].0,
            part[part.len() - 1].0,
            q(&mut e, 0.5),
            q(&mut s, 0.5)
        );
    }
}

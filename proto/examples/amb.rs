use retroloc_core::detect::{
    Detector, DetectorConfig, DiffQuantizer, GrayFrame, ThinConfig, ThinPixels,
};
use retroloc_proto::files::read_camera;
use retroloc_proto::frame::decode_gray;
use std::path::Path;

fn ent(h: &std::collections::HashMap<u32, u64>) -> f64 {
    let n: u64 = h.values().sum();
    h.values()
        .map(|&c| {
            let p = c as f64 / n as f64;
            -(c as f64) * p.log2()
        })
        .sum()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = Path::new(&args[1]);
    let step: u8 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(13);
    let floor: u8 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(8);
    let cam = read_camera(&dir.join("camera.json")).unwrap();
    let mut det = Detector::new(DetectorConfig::default());
    det.set_camera(Some(&cam));
    let cfg = ThinConfig {
        difference: Some(DiffQuantizer { step, floor }),
        ..ThinConfig::default()
    };
    let (mut tot_runs, mut tot_spans, mut tot_res, mut tot_px, mut n) =
        (0usize, 0usize, 0usize, 0usize, 0);
    let (mut h0, mut hc) = (0f64, 0f64);
    let mut quant_ratio = 0f64;
    let (mut tot_all, mut tot_rs, mut tot_res19) = (0usize, 0usize, 0usize);
    let mut zero_frac = 0f64;
    for i in 0..100 {
        let on = std::fs::read(dir.join(format!("{i:06}_on.png")));
        let Ok(on) = on else { break };
        let off = std::fs::read(dir.join(format!("{i:06}_off.png"))).unwrap();
        let on = decode_gray(&on, None).unwrap();
        let off = decode_gray(&off, None).unwrap();
        let (w, h) = (on.width as usize, on.height as usize);
        let a = GrayFrame::new(&on.pixels, w, h, w).unwrap();
        let b = GrayFrame::new(&off.pixels, w, h, w).unwrap();
        let t = det.thin_pair(&a, &b, &cfg).unwrap();
        let mut runs = Vec::new();
        for c in &t.candidates {
            for r in &c.runs {
                for v in [r.y, r.x0, r.x1] {
                    runs.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        let mut spans = Vec::new();
        for s in &t.spans {
            for v in [s.y, s.x0, s.len] {
                spans.extend_from_slice(&v.to_le_bytes());
            }
        }
        let ThinPixels::Difference { codes: codes0, .. } = &t.pixels else {
            panic!()
        };
        let amb: bool = std::env::var("AMB").is_ok();
        let bs: usize = std::env::var("BS")
            .ok()
            .map(|v| v.parse().unwrap())
            .unwrap_or(8);
        let gamma = 2.2f32;
        let lut: Vec<f32> = (0..256)
            .map(|v| 255.0 * (v as f32 / 255.0).powf(gamma))
            .collect();
        let (bw, bh) = (w.div_ceil(bs), h.div_ceil(bs));
        let mut bmin = vec![255.0f32; bw * bh];
        for y in 0..h {
            for x in 0..w {
                let v = lut[off.pixels[y * w + x] as usize];
                let b = &mut bmin[(y / bs) * bw + x / bs];
                if v < *b {
                    *b = v;
                }
            }
        }
        let mut codes_v = Vec::with_capacity(codes0.len());
        let s_ = step as f32 / 100.0;
        let mut sq_err = 0f64;
        let mut sq_ref = 0f64;
        for sp in &t.spans {
            let y = sp.y as usize;
            for x in sp.x0 as usize..sp.end() {
                let (a, b) = (on.pixels[y * w + x], off.pixels[y * w + x]);
                if a == 255 {
                    codes_v.push(255u8);
                    continue;
                }
                let d = lut[a as usize] - lut[b as usize];
                let c = floor as f32
                    + if amb {
                        2.0 * bmin[(y / bs) * bw + x / bs].floor()
                    } else {
                        0.0
                    };
                let tt = ((d.abs() + c).sqrt() - c.sqrt()) / s_;
                let k = (tt + 0.5).min(127.0) as i32;
                let k = if d < 0.0 { -k } else { k };
                let r = s_ * k.unsigned_abs() as f32 + c.sqrt();
                let back = (r * r - c).min(255.0) * if k < 0 { -1.0 } else { 1.0 };
                let back = if k == 0 { 0.0 } else { back };
                // local noise model: var = (lin_on + lin_off)/5.9 + 2*1.53^2  (hostile-views sensor)
                let var = (lut[a as usize] + lut[b as usize]) as f64 / 5.9 + 2.0 * 1.53f64.powi(2);
                sq_err += ((d - back) as f64).powi(2) / var;
                sq_ref += 1.0;
                codes_v.push((127 + k) as u8);
            }
        }
        quant_ratio += sq_err / sq_ref;
        let codes = &codes_v;
        let ThinPixels::Difference { .. } = &t.pixels else {
            panic!()
        };
        // plane
        let mut plane = vec![127u8; w * h];
        let mut at = 0;
        for s in &t.spans {
            let o = s.y as usize * w + s.x0 as usize;
            plane[o..o + s.len as usize].copy_from_slice(&codes[at..at + s.len as usize]);
            at += s.len as usize;
        }
        let mut res = Vec::new();
        let mut hist0 = std::collections::HashMap::new();
        let mut histc = std::collections::HashMap::new();
        for s in &t.spans {
            let y = s.y as usize;
            for x in s.x0 as usize..s.end() {
                let get = |xx: isize, yy: isize| -> i32 {
                    if xx < 0 || yy < 0 || xx >= w as isize {
                        127
                    } else {
                        plane[yy as usize * w + xx as usize] as i32
                    }
                };
                let (xa, ya) = (x as isize, y as isize);
                let (aa, bb, cc) = (get(xa - 1, ya), get(xa, ya - 1), get(xa - 1, ya - 1));
                let d = get(xa + 1, ya - 1);
                let p = if cc >= aa.max(bb) {
                    aa.min(bb)
                } else if cc <= aa.min(bb) {
                    aa.max(bb)
                } else {
                    aa + bb - cc
                };
                let v = plane[y * w + x] as i32;
                let r = (v - p) as u8;
                res.push(r);
                *hist0.entry(r as u32).or_insert(0u64) += 1;
                // context: activity
                let act = (d - bb).abs() + (bb - cc).abs() + (cc - aa).abs();
                let lvl = (aa + bb) / 2;
                let ca = match act {
                    0..=1 => 0,
                    2..=3 => 1,
                    4..=7 => 2,
                    8..=15 => 3,
                    16..=31 => 4,
                    _ => 5,
                };
                let cl = (lvl / 32) as u32;
                let sat = u32::from(v == 255 || aa == 255 || bb == 255);
                *histc
                    .entry((ca << 16) | (cl << 8) | (sat << 12) | r as u32)
                    .or_insert(0u64) += 1;
                if r == 0 {
                    zero_frac += 1.0;
                }
            }
        }
        // conditional entropy = H(ctx, r) - H(ctx)
        let mut hctx = std::collections::HashMap::new();
        for (&k, &c) in &histc {
            *hctx.entry(k >> 8).or_insert(0u64) += c;
        }
        h0 += ent(&hist0) / 8.0;
        hc += (ent(&histc) - ent(&hctx)) / 8.0;
        let mut all = runs.clone();
        all.extend_from_slice(&spans);
        all.extend_from_slice(&res);
        tot_all += zstd::bulk::compress(&all, 1).unwrap().len();
        let mut rs = runs.clone();
        rs.extend_from_slice(&spans);
        tot_rs += zstd::bulk::compress(&rs, 1).unwrap().len();
        tot_res19 += zstd::bulk::compress(&res, 19).unwrap().len();
        let mut all = runs.clone();
        all.extend_from_slice(&spans);
        all.extend_from_slice(&res);
        tot_all += zstd::bulk::compress(&all, 1).unwrap().len();
        let mut rs = runs.clone();
        rs.extend_from_slice(&spans);
        tot_rs += zstd::bulk::compress(&rs, 1).unwrap().len();
        tot_res19 += zstd::bulk::compress(&res, 19).unwrap().len();
        tot_runs += zstd::bulk::compress(&runs, 1).unwrap().len();
        tot_spans += zstd::bulk::compress(&spans, 1).unwrap().len();
        tot_res += zstd::bulk::compress(&res, 1).unwrap().len();
        tot_px += codes.len();
        n += 1;
    }
    let n = n as f64;
    println!(
        "all_z {:.0} runs+spans_z {:.0} res_z19 {:.0}",
        tot_all as f64 / n,
        tot_rs as f64 / n,
        tot_res19 as f64 / n
    );
    println!(
        "pairs {n} px {:.0} runs_z {:.0} spans_z {:.0} res_z {:.0} res_H0 {:.0} res_Hctx {:.0} bits/px z {:.2} H0 {:.2} Hc {:.2} zero {:.2}",
        tot_px as f64 / n,
        tot_runs as f64 / n,
        tot_spans as f64 / n,
        tot_res as f64 / n,
        h0 / n,
        hc / n,
        tot_res as f64 * 8.0 / tot_px as f64,
        h0 * 8.0 / tot_px as f64,
        hc * 8.0 / tot_px as f64,
        zero_frac / tot_px as f64
    );
}

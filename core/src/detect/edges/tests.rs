//! The scanlines, the line fit and the side retries against known edges.

use super::scanlines::scan_origin;
use super::*;
use crate::detect::simd::peak_offset;

#[test]
fn a_side_is_moved_onto_the_line_of_its_points() {
    // The side was predicted along y = 10 from x = 10 to 40 (a quad
    // that cut a corner); its points lie on y = 13 over the right part.
    let lens = Lens::pinhole();
    let mut s = EdgeScratch::default();
    let point = |x: f64, y: f64| EdgePoint {
        ideal: Vector2::new(x, y),
        weight: 1.0,
    };
    for k in 0..12 {
        let jitter = 0.05 * f64::from(k % 3) - 0.05;
        s.points
            .push(point(22.0 + 1.5 * f64::from(k), 13.0 + jitter));
    }
    let (a, b) = (Vector2::new(10.0, 10.0), Vector2::new(40.0, 10.0));
    let (a2, b2) = s.recentred(a, b, &lens).unwrap();
    assert!((a2 - Vector2::new(10.0, 13.0)).norm() < 0.1, "{a2:?}");
    assert!((b2 - Vector2::new(40.0, 13.0)).norm() < 0.1, "{b2:?}");
    // Points running across the side (a cell's edge, a neighbour) do
    // not move it.
    s.points.clear();
    for k in 0..12 {
        s.points.push(point(25.0, 4.0 + f64::from(k)));
    }
    assert!(s.recentred(a, b, &lens).is_none());
    // Nor do points far from it.
    s.points.clear();
    for k in 0..12 {
        s.points.push(point(12.0 + 2.0 * f64::from(k), 25.0));
    }
    assert!(s.recentred(a, b, &lens).is_none());
}

/// Random frames with saturated pixels, flat and sloped patches and
/// steps, for comparing the scan paths.
#[cfg(target_arch = "x86_64")]
fn test_frames(w: usize, h: usize, stride: usize, seed: &mut u64) -> (Vec<u8>, Vec<u8>) {
    let mut next = || {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 33) as u32
    };
    let (mut on, mut off) = (vec![0u8; stride * h], vec![0u8; stride * h]);
    for y in 0..h {
        for x in 0..w {
            // Bright squares on a dark ground, noise, the odd lamp.
            let lit = (x / 7 + y / 5) % 3 == 0;
            let base = if lit { 150 } else { 20 };
            let r = next();
            on[y * stride + x] = if r % 97 == 0 {
                255
            } else {
                (base + r % 40) as u8
            };
            off[y * stride + x] = (10 + (r >> 8) % 30) as u8;
        }
    }
    (on, off)
}

/// Lanes `a` and `b` (the same pixel positions) read by the vector and
/// by the one-by-one path, from the same origins: their counts and
/// statuses.
#[cfg(target_arch = "x86_64")]
fn both_paths<const HORIZONTAL: bool>(
    avx2: Avx2,
    a: &mut ScanLanes,
    b: &mut ScanLanes,
    samples: usize,
    t_px: Vector2<f64>,
    img: &LinearDiff<'_>,
    params: &EdgeParams,
) -> ((usize, [u8; BATCH]), (usize, [u8; BATCH])) {
    for s in 0..samples {
        let p = Point2::new(a.near.px[0][s], a.near.px[1][s]);
        (a.origin[0][s], a.origin[1][s]) = scan_origin::<HORIZONTAL>(p, t_px);
    }
    b.origin = a.origin;
    let (mut st_a, mut st_b) = ([0u8; BATCH], [0u8; BATCH]);
    let fa = a.read_scanlines_avx2::<HORIZONTAL>(avx2, samples, t_px, 3, img, params, &mut st_a);
    let fb = b.read_scanlines_one_by_one::<HORIZONTAL>(samples, t_px, 3, 0, img, params, &mut st_b);
    ((fa, st_a), (fb, st_b))
}

#[test]
fn vector_scanlines_find_the_points_of_the_scalar_ones() {
    #[cfg(target_arch = "x86_64")]
    {
        let Some(_) = Avx2::detect() else {
            return;
        };
        let lut = super::super::linear::linear_lut(2.2);
        let params = EdgeParams {
            window_px: 3.0,
            corner_margin_px: 1.5,
            min_inlier_fraction: 0.6,
            min_step: 2.0,
            passes: 1,
            max_samples: 32,
            along_half_taps: 1,
        };
        let mut seed = 99u64;
        let mut points = 0;
        for (w, h, stride) in [(64usize, 48usize, 64usize), (37, 29, 41), (20, 9, 20)] {
            let (on, off) = test_frames(w, h, stride, &mut seed);
            let on_f = super::super::frame::GrayFrame::new(&on, w, h, stride).unwrap();
            let off_f = super::super::frame::GrayFrame::new(&off, w, h, stride).unwrap();
            let img = LinearDiff::new(on_f, off_f, &lut);
            for trial in 0..300 {
                let angle = f64::from(trial) * 0.37;
                let t_px = Vector2::new(angle.cos(), angle.sin());
                let samples = 1 + trial as usize % BATCH;
                let mut a = ScanLanes::default();
                for s in 0..samples {
                    // Origins inside, near and beyond the border.
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                    let u = (seed >> 40) as f64 / f64::from(1u32 << 24);
                    let v = (seed >> 16 & 0xff_ffff) as f64 / f64::from(1u32 << 24);
                    a.near.px[0][s] = -6.0 + u * (w as f64 + 12.0);
                    a.near.px[1][s] = -6.0 + v * (h as f64 + 12.0);
                }
                let mut b = ScanLanes::default();
                b.near.px = a.near.px;
                let horizontal = t_px.x.abs() >= t_px.y.abs();
                let avx2 = Avx2::detect().unwrap();
                let ((fa, st_a), (fb, st_b)) = if horizontal {
                    both_paths::<true>(avx2, &mut a, &mut b, samples, t_px, &img, &params)
                } else {
                    both_paths::<false>(avx2, &mut a, &mut b, samples, t_px, &img, &params)
                };
                assert_eq!(fa, fb, "{w}x{h} trial {trial}");
                assert_eq!(st_a, st_b, "{w}x{h} trial {trial}");
                for i in 0..fa {
                    assert_eq!(a.found_scanline[i], b.found_scanline[i]);
                    assert_eq!(a.found_px[0][i].to_bits(), b.found_px[0][i].to_bits());
                    assert_eq!(a.found_px[1][i].to_bits(), b.found_px[1][i].to_bits());
                    assert_eq!(a.found_weight[i].to_bits(), b.found_weight[i].to_bits());
                }
                points += fa;
            }
        }
        // The frames hold edges: the comparison saw points.
        assert!(points > 500, "{points}");
    }
}

#[test]
fn the_line_fit_matches_two_passes_over_the_points() {
    // A side of 40 px at 400 px per unit, its points 0.05 px off the
    // line at random, weights uneven; against the centroid, scatter and
    // sums of squares taken the plain way.
    let mut seed = 5u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for angle in [0.0f64, 0.3, 1.2, 2.9] {
        let (t, nrm) = (
            Vector2::new(angle.cos(), angle.sin()),
            Vector2::new(-angle.sin(), angle.cos()),
        );
        let origin = Vector2::new(0.37, -0.21);
        let points: Vec<EdgePoint> = (0..32)
            .map(|k| EdgePoint {
                ideal: origin + t * (f64::from(k) * 0.1 / 32.0) + nrm * (rnd() * 0.1 / 400.0),
                weight: 10.0 + 20.0 * (rnd() + 0.5),
            })
            .collect();
        let line = fit_line(&points, nrm).unwrap();
        let w: f64 = points.iter().map(|p| p.weight).sum();
        let c = points
            .iter()
            .map(|p| p.ideal * p.weight)
            .sum::<Vector2<f64>>()
            / w;
        let dir = Vector2::new(line.n.y, -line.n.x);
        let ss: f64 = points
            .iter()
            .map(|p| (p.ideal - c).dot(&line.n).powi(2))
            .sum();
        let spread2: f64 = points.iter().map(|p| (p.ideal - c).dot(&dir).powi(2)).sum();
        assert!((line.centroid - c).norm() < 1e-15, "{angle}");
        assert!(
            line.n.dot(&t).abs() < 1e-3 && line.n.dot(&nrm) > 0.0,
            "{angle}"
        );
        assert!((line.d - line.n.dot(&c)).abs() < 1e-15);
        assert!(
            (line.sigma - (ss / 30.0).sqrt()).abs() < 1e-6 * line.sigma,
            "{angle}"
        );
        assert!((line.spread2 - spread2).abs() < 1e-9 * spread2, "{angle}");
        // The direction is the scatter's major axis: no other direction
        // has a smaller weighted sum of squares across it.
        let across = |n: Vector2<f64>| -> f64 {
            points
                .iter()
                .map(|p| p.weight * (p.ideal - c).dot(&n).powi(2))
                .sum()
        };
        for tilt in [-1e-3, 1e-3] {
            let m = Vector2::new(
                line.n.x * f64::cos(tilt) - line.n.y * f64::sin(tilt),
                line.n.x * f64::sin(tilt) + line.n.y * f64::cos(tilt),
            );
            assert!(across(m) >= across(line.n), "{angle} {tilt}");
        }
    }
    assert!(fit_line(&[], Vector2::new(0.0, 1.0)).is_none());
}

#[test]
fn vector_origins_are_the_scalar_ones() {
    #[cfg(target_arch = "x86_64")]
    if let Some(avx2) = Avx2::detect() {
        let mut seed = 17u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for trial in 0..400 {
            let angle = rnd() * std::f64::consts::TAU;
            let t = Vector2::new(angle.cos(), angle.sin());
            let n = trial % 37;
            let (mut px, mut py) = (vec![0.0; n], vec![0.0; n]);
            for i in 0..n {
                // Halves exactly, either sign, far values, NaN.
                let pick = |u: f64, v: f64| match (u * 10.0) as u32 {
                    0 => (v * 100.0).round() + 0.5,
                    1 => -(v * 100.0).round() - 0.5,
                    2 => 3e9 * (v - 0.5),
                    3 if v < 0.1 => f64::NAN,
                    _ => -20.0 + v * 700.0,
                };
                px[i] = pick(rnd(), rnd());
                py[i] = pick(rnd(), rnd());
            }
            for horizontal in [true, false] {
                let (mut ox, mut oy) = (vec![0i64; n], vec![0i64; n]);
                avx2.scan_origins(horizontal, &px, &py, [t.x, t.y], &mut ox, &mut oy);
                for i in 0..n {
                    let p = Point2::new(px[i], py[i]);
                    let want = if horizontal {
                        scan_origin::<true>(p, t)
                    } else {
                        scan_origin::<false>(p, t)
                    };
                    assert_eq!((ox[i], oy[i]), want, "{p:?} {t:?} {horizontal}");
                }
            }
        }
    }
}

#[test]
fn gaussian_peak_offset_is_exact_for_gaussians() {
    // Exact but for f32 rounding, at any height and width.
    for true_off in [-0.4, -0.13, 0.0, 0.21, 0.45] {
        for (height, width) in [(1.0, 0.6), (200.0, 0.45), (0.01, 1.5)] {
            let g = |x: f64| {
                (height * (-(x - true_off).powi(2) / (2.0 * f64::powi(width, 2))).exp()) as f32
            };
            let est = f64::from(peak_offset(g(-1.0), g(0.0), g(1.0)));
            assert!(
                (est - true_off).abs() < 2e-6,
                "{true_off} {height} {width}: {est}"
            );
        }
    }
    // A parabola where a sample is not positive; no peak, no offset.
    assert!((peak_offset(-1.0, 4.0, 2.0) - 0.5 * -3.0 / -7.0).abs() < 1e-7);
    assert_eq!(peak_offset(1.0, 1.0, 1.0), 0.0);
    assert_eq!(peak_offset(1.0, 0.5, 1.0), 0.0);
}

#[test]
fn outlier_limit_is_that_of_the_median() {
    // Residual sets whose median lies below, inside and above the
    // clamp, odd and even counts, with ties: the limit must be the one
    // from the median found by a plain selection.
    let mut s = EdgeScratch::default();
    let mut seed = 12345u64;
    for n in 2..=40 {
        for scale in [0.01, 0.05, 0.1, 0.2, 0.5, 2.0] {
            s.residuals.clear();
            for _ in 0..n {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                s.residuals.push((u * 8.0).round() / 8.0 * scale);
            }
            let mut sorted = s.residuals.clone();
            let (_, &mut m, _) = sorted.select_nth_unstable_by(n / 2, f64::total_cmp);
            let want = (3.0 * (m * 1.4826)).clamp(0.25, 1.0);
            assert_eq!(s.outlier_limit().to_bits(), want.to_bits(), "{n} {scale}");
        }
    }
}

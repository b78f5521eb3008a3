//! The homography, the reads and the centroids against known markers.

use super::centroid::*;
use super::stats::*;
use super::*;

#[test]
fn the_square_homography_takes_the_corners_and_the_centre_where_they_belong() {
    // A projective map takes the square's corners to the quad's and
    // its centre to where the quad's diagonals cross.
    let quads = [
        [(100.0, 90.0), (300.0, 110.0), (290.0, 320.0), (95.0, 300.0)],
        [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)],
        [(10.0, 10.0), (60.0, 12.0), (58.0, 40.0), (12.0, 38.0)],
        [(-0.3, 0.1), (0.2, -0.25), (0.35, 0.3), (-0.2, 0.28)],
    ];
    for q in quads {
        let c = q.map(|(x, y)| Vector2::new(x, y));
        let h = SquareHomography::from_corners(&c).unwrap();
        let scale = (c[2] - c[0]).norm();
        for (k, (s, t)) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
            .into_iter()
            .enumerate()
        {
            assert!(
                (h.map(s, t) - c[k]).norm() < 1e-12 * scale,
                "{q:?} corner {k}"
            );
        }
        // Diagonals c0 + u (c2 - c0) and c1 + v (c3 - c1).
        let (a, b) = (c[2] - c[0], c[3] - c[1]);
        let r = c[1] - c[0];
        let u = (r.x * b.y - r.y * b.x) / (a.x * b.y - a.y * b.x);
        let cross = c[0] + a * u;
        assert!((h.map(0.5, 0.5) - cross).norm() < 1e-12 * scale, "{q:?}");
    }
    // Three corners in a line: no homography.
    let flat = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)].map(|(x, y)| Vector2::new(x, y));
    assert!(SquareHomography::from_corners(&flat).is_none());
}

#[test]
fn erf_matches_known_values() {
    for (x, e) in [
        (0.0, 0.0),
        (0.5, 0.520_499_878),
        (1.0, 0.842_700_793),
        (-2.0, -0.995_322_265),
    ] {
        assert!((erf(x) - e).abs() < 2e-7, "{x}");
    }
    assert!(bar_peak(10.0, 0.7) > 0.999 && bar_peak(1.0, 0.7) < 0.6);
}

/// The frame's 24 sample places (half-edge units) of `read`.
fn frame_places() -> [(f64, f64); 24] {
    let mid = 0.9;
    let mut at = [(0.0, 0.0); 24];
    for k in 0..6usize {
        let u = -mid + 2.0 * mid * (k as f64 + 0.5) / 6.0;
        for (j, p) in [(u, mid), (mid, -u), (-u, -mid), (-mid, u)]
            .into_iter()
            .enumerate()
        {
            at[4 * k + j] = p;
        }
    }
    at
}

#[test]
fn the_frame_plane_follows_a_tilt_and_ignores_noise() {
    let at = frame_places();
    // Falling from 100 on the left to 40 on the right, one bright
    // outlier (a cell's glow).
    let mut v = [0f32; 24];
    for (i, &(x, y)) in at.iter().enumerate() {
        v[i] = (70.0 - 30.0 * x + 5.0 * y) as f32;
    }
    v[3] += 60.0;
    let mut sorted = v;
    let level = median(&mut sorted);
    let p = FramePlane::fit(&v, &at, level);
    assert!((p.b + 30.0).abs() < 2.0 && (p.c - 5.0).abs() < 2.0, "{p:?}");
    assert!((p.at(-1.0, 0.0) - 100.0).abs() < 4.0, "{p:?}");
    // Noise alone (alternating +-3): no tilt survives the shrinking.
    let mut w = [0f32; 24];
    for (i, x) in w.iter_mut().enumerate() {
        *x = 50.0 + if i % 3 == 0 { 3.0 } else { -1.5 };
    }
    let q = FramePlane::fit(&w, &at, 50.0);
    assert!(q.b.abs() < 1.0 && q.c.abs() < 1.0, "{q:?}");
    assert_eq!(q.a, 50.0);
}

#[test]
fn rank_selection_finds_every_rank_of_a_full_sort() {
    let mut state = 777u32;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        state >> 8
    };
    let specials = [
        0.0,
        -0.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        -f32::NAN,
    ];
    for len in 1..=RANK_SELECT_MAX {
        for round in 0..6 {
            let v: Vec<f32> = (0..len)
                .map(|_| {
                    let r = next();
                    if round % 3 == 0 && r % 4 == 0 {
                        specials[(r / 4) as usize % specials.len()]
                    } else if round % 2 == 0 {
                        (r % 7) as f32 - 3.0
                    } else {
                        (r % 100_000) as f32 * 0.37 - 1e4
                    }
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f32::total_cmp);
            for (k, want) in sorted.iter().enumerate() {
                let got = rank_select(&v, k).map(f32::to_bits);
                assert_eq!(got, Some(want.to_bits()), "{v:?} rank {k}");
            }
            assert_eq!(rank_select(&v, len), None);
        }
    }
}

/// The plane's normal equations as nalgebra's `q q^T` and `q v` sums,
/// the way [`FramePlane::solve`] summed them before it summed the
/// elements itself.
fn solve_by_outer_products(
    v: &[f32; 24],
    at: &[(f64, f64); 24],
    keep: impl Fn(usize) -> bool,
) -> Option<FramePlane> {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    for i in (0..24).filter(|&i| keep(i)) {
        let q = nalgebra::Vector3::new(1.0, at[i].0, at[i].1);
        m += q * q.transpose();
        r += q * f64::from(v[i]);
    }
    let x = m.lu().solve(&r)?;
    Some(FramePlane {
        a: x[0] as f32,
        b: x[1] as f32,
        c: x[2] as f32,
    })
}

#[test]
fn the_plane_solve_sums_the_bits_of_the_outer_products() {
    let mut state = 4242u32;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        state >> 8
    };
    let base = frame_places();
    let bits = |p: Option<FramePlane>| p.map(|p| [p.a, p.b, p.c].map(f32::to_bits));
    for round in 0..2000 {
        let mut at = base;
        let mut v = [0f32; 24];
        for i in 0..24 {
            let jitter = |r: u32| (f64::from(r % 20_001) - 10_000.0) * 1e-6;
            at[i] = (at[i].0 + jitter(next()), at[i].1 + jitter(next()));
            v[i] = (next() % 100_000) as f32 * 0.0031 + 20.0;
            if round % 5 == 0 && next() % 6 == 0 {
                v[i] = f32::NAN;
            }
        }
        let mask = (next() % (1 << 24)) | if round % 3 == 0 { 0xff_ffff } else { 0 };
        let keep = |i: usize| v[i].is_finite() && (mask >> i) & 1 == 1;
        assert_eq!(
            bits(FramePlane::solve(&v, &at, keep)),
            bits(solve_by_outer_products(&v, &at, keep)),
            "round {round}"
        );
    }
    // Too few samples for a plane: the same either way, and no sample
    // at all is singular.
    let v = [1f32; 24];
    for count in 0..4 {
        let keep = |i: usize| i < count;
        assert_eq!(
            bits(FramePlane::solve(&v, &base, keep)),
            bits(solve_by_outer_products(&v, &base, keep)),
            "{count} samples"
        );
    }
    assert!(FramePlane::solve(&v, &base, |_| false).is_none());
}

#[test]
fn packed_column_sums_unpack_to_the_direct_sums() {
    let mut state = 99u32;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        state >> 8
    };
    for hw in 0..=MAX_HW {
        let columns = (MAX_HW - hw) as usize..(MAX_HW + hw + 1) as usize;
        for round in 0..50 {
            // Every pixel above the floor (the largest sums), or some.
            let (mut packed, mut n, mut s1x, mut s2x) = (0i64, 0, 0, 0);
            for _ in -hw..=hw {
                let mut row = 0i64;
                let mut rn = 0;
                for (k, &column) in columns.clone().zip(&COLUMN_PACKED[columns.clone()]) {
                    let dx = k as i64 - MAX_HW;
                    assert_eq!(COLUMN_DX[k], dx as f64);
                    if round == 0 || next() % 3 == 0 {
                        row += column;
                        (rn, s1x, s2x) = (rn + 1, s1x + dx, s2x + dx * dx);
                    }
                }
                assert_eq!(row >> COUNT_SHIFT, rn);
                n += rn;
                packed += row;
            }
            assert_eq!(packed >> COUNT_SHIFT, n, "hw {hw}");
            assert_eq!((packed & FIELD) - DX_OFFSET * n, s1x, "hw {hw}");
            assert_eq!((packed >> DX2_SHIFT) & FIELD, s2x, "hw {hw}");
        }
    }
}

#[test]
fn the_median_is_the_element_a_full_sort_puts_in_the_middle() {
    // Ties, both zeros, infinities and a NaN, odd and even lengths,
    // and lengths either side of the rank selection's limit.
    let mut state = 12345u32;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        state >> 8
    };
    let specials = [0.0, -0.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1.5];
    for len in 1..=80usize {
        for round in 0..20 {
            let v: Vec<f32> = (0..len)
                .map(|_| {
                    let r = next();
                    if round % 4 == 0 && r % 5 == 0 {
                        specials[(r / 5) as usize % specials.len()]
                    } else {
                        (r % 9) as f32 - 4.0 + if round % 2 == 0 { 0.25 } else { 0.0 }
                    }
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f32::total_cmp);
            let mut scratch = v.clone();
            let m = median(&mut scratch);
            assert_eq!(m.to_bits(), sorted[len / 2].to_bits(), "{v:?}");
        }
    }
}

#[test]
fn grid_points_map_to_the_bits_of_pixel_of() {
    use crate::camera::{CameraModel, Distortion};
    use crate::detect::frame::GrayFrame;
    let rational =
        Distortion::from_opencv(&[-0.1, 0.02, 0.001, -0.0008, 0.0, 0.05, 0.001, 0.0]).unwrap();
    let rational = CameraModel::new(640, 480, [400.0, 401.0, 320.2, 241.1], rational).unwrap();
    let pixels = vec![0u8; 640 * 480];
    let frame = GrayFrame::packed(&pixels, 640, 480).unwrap();
    let lut = super::super::linear::linear_lut(2.2);
    let img = LinearDiff::new(frame, frame, &lut);
    let shape = MarkerType::LARGE;
    for lens in [
        Lens::pinhole(),
        Lens::for_camera(&CameraModel::reference()),
        Lens::for_camera(&rational),
    ] {
        // A quad seen obliquely, in ideal coordinates of the lens.
        let corners =
            [(100.0, 90.0), (300.0, 110.0), (290.0, 320.0), (95.0, 300.0)].map(|(x, y)| {
                lens.to_ideal(Point2::new(x, y))
                    .unwrap_or(Vector2::new(x, y))
            });
        let h = SquareHomography::from_corners(&corners).unwrap();
        let sampler = GridSampler {
            h,
            shape: &shape,
            img: &img,
            lens: &lens,
            light_gradient: false,
        };
        let e = shape.edge_m;
        // More than one batch of lanes, the last one partial.
        let count = 2 * LANES + 5;
        let (xm, ym): (Vec<f64>, Vec<f64>) = (0..count)
            .map(|i| {
                let f = i as f64 / count as f64;
                (e * (f - 0.5) * 1.3, e * (0.37 - f * 0.9))
            })
            .unzip();
        let (mut px, mut py) = (vec![0f64; count], vec![0f64; count]);
        sampler.pixels_of(&xm, &ym, &mut px, &mut py);
        for i in 0..count {
            let want = sampler.pixel_of(xm[i], ym[i]);
            assert_eq!(
                (px[i].to_bits(), py[i].to_bits()),
                (want.x.to_bits(), want.y.to_bits()),
                "point {i}"
            );
        }
    }
}

#[test]
fn homography_maps_corners() {
    let c = [
        Vector2::new(10.0, 12.0),
        Vector2::new(50.0, 8.0),
        Vector2::new(55.0, 60.0),
        Vector2::new(7.0, 52.0),
    ];
    let h = SquareHomography::from_corners(&c).unwrap();
    for (k, (s, t)) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
        .iter()
        .enumerate()
    {
        assert!((h.map(*s, *t) - c[k]).norm() < 1e-9);
    }
}

//! The passes against plain loops and known images.

use super::*;

#[test]
fn identical_frames_give_no_runs() {
    let img: Vec<u8> = (0..64 * 48).map(|i| (i * 7 % 251) as u8).collect();
    let f = GrayFrame::packed(&img, 64, 48).unwrap();
    let mut s = ThresholdScratch::default();
    s.difference(&f, &f, true);
    s.binarize(
        &f,
        ThresholdParams {
            min_contrast: 16,
            min_value: 8,
            fraction_256: 128,
            saturation_margin: 2,
        },
    );
    assert!(s.diff.iter().all(|&d| d == 0));
    assert!(s.runs.is_empty());
}

/// 48 x 24 frames: a bright bar (rows 10..13, columns 5..30) whose
/// right end meets a saturated block (rows 6..18, columns 30..40) on a
/// dim ground, and the LED-off frame (the ground alone).
fn bar_and_block() -> (usize, usize, Vec<u8>, Vec<u8>) {
    let (w, h) = (48, 24);
    let off = vec![10u8; w * h];
    let mut on = off.clone();
    for y in 10..13 {
        for x in 5..30 {
            on[y * w + x] = 200;
        }
    }
    for y in 6..18 {
        for x in 30..40 {
            on[y * w + x] = 255;
        }
    }
    (w, h, on, off)
}

#[test]
fn pixels_next_to_saturation_are_not_foreground() {
    // A bright bar whose right end meets a saturated block (a lamp whose
    // LED-off image moved away, so the difference is high there too).
    let (w, h, on, off) = bar_and_block();
    let (fon, foff) = (
        GrayFrame::packed(&on, w, h).unwrap(),
        GrayFrame::packed(&off, w, h).unwrap(),
    );
    let mut s = ThresholdScratch::default();
    assert_eq!(s.difference(&fon, &foff, false), 120);
    let params = |margin| ThresholdParams {
        min_contrast: 16,
        min_value: 8,
        fraction_256: 128,
        saturation_margin: margin,
    };
    s.binarize(&fon, params(2));
    // The bar stops two pixels short of the block; nothing saturated
    // and nothing within two pixels of it (rows 4..20) is kept.
    assert_eq!(
        s.runs,
        (10..13)
            .map(|y| Run { y, x0: 5, x1: 27 })
            .collect::<Vec<_>>()
    );
    // Without a margin only the saturated pixels themselves go.
    s.binarize(&fon, params(0));
    assert_eq!(
        s.runs,
        (10..13)
            .map(|y| Run { y, x0: 5, x1: 29 })
            .collect::<Vec<_>>()
    );
}

#[test]
fn tile_extrema_and_means_match_a_plain_fold() {
    // Widths and heights that are and are not whole tiles; both the
    // smoothed and the raw difference.
    for (w, h) in [(64usize, 48usize), (61, 37), (7, 9), (8, 8), (130, 17)] {
        let on: Vec<u8> = (0..w * h).map(|i| ((i * 37 + i / 7) % 256) as u8).collect();
        let off: Vec<u8> = (0..w * h).map(|i| ((i * 11) % 97) as u8).collect();
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        for smooth in [false, true] {
            let mut s = ThresholdScratch::default();
            s.difference(&fon, &foff, smooth);
            for ty in 0..s.tiles_y {
                for tx in 0..s.tiles_x {
                    let ys = ty * TILE..((ty + 1) * TILE).min(h);
                    let xs = tx * TILE..((tx + 1) * TILE).min(w);
                    let px: Vec<u8> = ys
                        .flat_map(|y| xs.clone().map(move |x| (y, x)))
                        .map(|(y, x)| s.diff[y * w + x])
                        .collect();
                    let t = ty * s.tiles_x + tx;
                    let total: u32 = px.iter().map(|&v| u32::from(v)).sum();
                    assert_eq!(s.tile_min[t], *px.iter().min().unwrap(), "{w}x{h} {t}");
                    assert_eq!(s.tile_max[t], *px.iter().max().unwrap(), "{w}x{h} {t}");
                    assert_eq!(
                        u32::from(s.tile_mean[t]),
                        total.div_ceil(px.len() as u32).min(255),
                        "{w}x{h} {t}"
                    );
                }
            }
        }
    }
}

#[test]
fn the_half_pass_bins_tiles_and_saturation_match_a_plain_fold() {
    for (w, h) in [
        (64usize, 48usize),
        (61, 37),
        (7, 9),
        (8, 8),
        (130, 17),
        (1, 1),
    ] {
        let on: Vec<u8> = (0..w * h)
            .map(|i| {
                if i % 29 == 3 {
                    255
                } else {
                    ((i * 37 + i / 7) % 256) as u8
                }
            })
            .collect();
        let off: Vec<u8> = (0..w * h).map(|i| ((i * 11) % 97) as u8).collect();
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        let mut s = ThresholdScratch::default();
        for margin in [1u8, 0, 2] {
            let m = usize::from(margin);
            let sat = s.difference_half(&fon, &foff, margin);
            assert_eq!(sat, on.iter().filter(|&&v| v == 255).count(), "{w}x{h}");
            // Within the margin (Chebyshev) of a saturated pixel.
            let near = |x: usize, y: usize| {
                (y.saturating_sub(m)..=(y + m).min(h - 1)).any(|sy| {
                    (x.saturating_sub(m)..=(x + m).min(w - 1)).any(|sx| on[sy * w + sx] == 255)
                })
            };
            let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
            assert_eq!(s.size, (w2, h2));
            // The bins as pooled, before the masked pixels are left out.
            let mut pooled = vec![0u8; w2 * h2];
            assert_eq!((s.tiles_x, s.tiles_y), (w.div_ceil(TILE), h.div_ceil(TILE)));
            for y2 in 0..h2 {
                for x2 in 0..w2 {
                    let px = |x: usize, y: usize| (x.min(w - 1), y.min(h - 1));
                    let bin = [
                        px(2 * x2, 2 * y2),
                        px(2 * x2 + 1, 2 * y2),
                        px(2 * x2, 2 * y2 + 1),
                        px(2 * x2 + 1, 2 * y2 + 1),
                    ];
                    let d = |&(x, y): &(usize, usize)| {
                        u32::from(on[y * w + x].saturating_sub(off[y * w + x]))
                    };
                    let sum: u32 = bin.iter().map(d).sum();
                    pooled[y2 * w2 + x2] = ((sum + 2) / 4) as u8;
                    // A partly masked bin: the mean of its other pixels (a
                    // clamped pixel counted as often as it appears).
                    let outside: Vec<u32> =
                        bin.iter().filter(|&&(x, y)| !near(x, y)).map(d).collect();
                    let n = outside.len() as u32;
                    let expected = if n == 0 || n == 4 {
                        (sum + 2) / 4
                    } else {
                        (outside.iter().sum::<u32>() + n / 2) / n
                    };
                    assert_eq!(
                        u32::from(s.diff[y2 * w2 + x2]),
                        expected,
                        "{w}x{h} margin {m} bin {x2},{y2}"
                    );
                    let saturated = bin.iter().all(|&(x, y)| near(x, y));
                    assert_eq!(
                        s.saturated_at(&fon, x2, y2),
                        saturated,
                        "{w}x{h} margin {m} bin {x2},{y2}"
                    );
                }
            }
            for ty in 0..s.tiles_y {
                for tx in 0..s.tiles_x {
                    let ys = ty * HALF_TILE..((ty + 1) * HALF_TILE).min(h2);
                    let xs = tx * HALF_TILE..((tx + 1) * HALF_TILE).min(w2);
                    let px: Vec<u8> = ys
                        .flat_map(|y| xs.clone().map(move |x| (y, x)))
                        .map(|(y, x)| pooled[y * w2 + x])
                        .collect();
                    let t = ty * s.tiles_x + tx;
                    let total: u32 = px.iter().map(|&v| u32::from(v)).sum();
                    assert_eq!(s.tile_min[t], *px.iter().min().unwrap(), "{w}x{h} {t}");
                    assert_eq!(s.tile_max[t], *px.iter().max().unwrap(), "{w}x{h} {t}");
                    assert_eq!(
                        u32::from(s.tile_mean[t]),
                        total.div_ceil(px.len() as u32),
                        "{w}x{h} {t}"
                    );
                    // A saturated pixel in the tile, or a masked bin.
                    let pixel = (ty * TILE..((ty + 1) * TILE).min(h)).any(|y| {
                        (tx * TILE..((tx + 1) * TILE).min(w)).any(|x| on[y * w + x] == 255)
                    });
                    let bin = (ty * HALF_TILE..((ty + 1) * HALF_TILE).min(h2)).any(|y2| {
                        (tx * HALF_TILE..((tx + 1) * HALF_TILE).min(w2))
                            .any(|x2| s.saturated_at(&fon, x2, y2))
                    });
                    let any_sat = pixel || bin;
                    assert_eq!(s.tile_saturated[t], any_sat, "{w}x{h} margin {m} {t}");
                }
            }
        }
    }
}

#[test]
fn half_resolution_saturation_margin_is_in_pixels() {
    // The bar and block of `pixels_next_to_saturation_are_not_foreground`
    // at half resolution. Only bin row 5 (rows 10 and 11) is all bar:
    // bin row 6 holds one bar row and bin 2 one bar column, so their
    // mean, 95, is half the bar's and not above the threshold (95,
    // halfway up). The bar is bins 3..=14 (columns 6..30), the block
    // (columns 30..40) bins 15..=19.
    let (w, h, on, off) = bar_and_block();
    let (fon, foff) = (
        GrayFrame::packed(&on, w, h).unwrap(),
        GrayFrame::packed(&off, w, h).unwrap(),
    );
    let mut s = ThresholdScratch::default();
    let params = ThresholdParams {
        min_contrast: 16,
        min_value: 8,
        fraction_256: 128,
        saturation_margin: 0,
    };
    // The margin is in pixels: a bin goes only when all its pixels lie
    // within it, and a bin partly within it is the mean of the others.
    // One pixel (the default) reaches column 29, so bin 14 (columns 28
    // and 29) reads column 28 alone and stays; two take bin 14 whole;
    // three leave column 26 to bin 13, four take it.
    for (margin, last) in [(1u8, 14u16), (0, 14), (2, 13), (3, 13), (4, 12)] {
        assert_eq!(s.difference_half(&fon, &foff, margin), 120);
        s.binarize_half(params);
        assert_eq!(
            s.runs,
            vec![Run {
                y: 5,
                x0: 3,
                x1: last
            }],
            "margin {margin}"
        );
    }
    // Variant 2's bins are maxima of the smoothed difference, and bin
    // 14's would carry the block through pixel 29's 3 x 3 box: a bin
    // with any pixel in the margin goes whole there.
    assert_eq!(s.difference_half_max(&fon, &foff, 1), 120);
    s.binarize_half(params);
    assert!(!s.runs.is_empty());
    assert!(s.runs.iter().all(|r| r.x1 <= 13), "{:?}", s.runs);
}

/// Random LED-on and LED-off frames of `w` x `h` with row stride
/// `stride`: mostly dim, some bright, about one LED-on pixel in 16
/// saturated, some LED-off pixels brighter than their LED-on ones.
#[cfg(target_arch = "x86_64")]
fn random_pair(w: usize, h: usize, stride: usize, seed: &mut u64) -> (Vec<u8>, Vec<u8>) {
    let len = stride * (h - 1) + w;
    let mut next = || {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 33) as u32
    };
    let mut on = vec![0u8; len];
    let mut off = vec![0u8; len];
    for (a, b) in on.iter_mut().zip(off.iter_mut()) {
        let r = next();
        *a = match r % 16 {
            0 => 255,
            1..=3 => (r >> 8) as u8 | 0x80,
            _ => (r >> 8) as u8 & 0x3f,
        };
        *b = (r >> 16) as u8 & 0x7f;
    }
    (on, off)
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_avx2_smoothing_matches_the_plain_pass() {
    if !std::is_x86_feature_detected!("avx2") {
        eprintln!("no AVX2 here: the smoothing kernels are not run");
        return;
    }
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    // One scratch for every size, so that left-over state would show.
    let mut fast = ThresholdScratch::default();
    for w in [1usize, 7, 8, 9, 31, 32, 33, 40, 65, 96, 641, 647] {
        for h in [1usize, 2, 3, 8, 9, 16, 17] {
            for pad in [0usize, 5] {
                let stride = w + pad;
                let (on, off) = random_pair(w, h, stride, &mut seed);
                let (fon, foff) = (
                    GrayFrame::new(&on, w, h, stride).unwrap(),
                    GrayFrame::new(&off, w, h, stride).unwrap(),
                );
                let mut plain = ThresholdScratch::default();
                let want = plain.difference_pass(&fon, &foff, true);
                let got = fast.difference(&fon, &foff, true);
                let case = format!("{w}x{h} stride {stride}");
                assert!(want > 0 || w * h < 100, "{case}: no saturated pixels");
                assert_eq!(got, want, "{case}: saturated count");
                assert_eq!((fast.tiles_x, fast.tiles_y), (plain.tiles_x, plain.tiles_y));
                assert_eq!(fast.diff, plain.diff, "{case}: smoothed image");
                assert_eq!(fast.tile_min, plain.tile_min, "{case}: tile minima");
                assert_eq!(fast.tile_max, plain.tile_max, "{case}: tile maxima");
                assert_eq!(fast.tile_mean, plain.tile_mean, "{case}: tile means");
                assert_eq!(
                    fast.tile_saturated, plain.tile_saturated,
                    "{case}: saturated tiles"
                );
            }
        }
    }
    // The extremes: all saturated (the largest sums), and all zero.
    for v in [255u8, 0] {
        let (w, h) = (37, 11);
        let (on, off) = (vec![v; w * h], vec![0u8; w * h]);
        let (fon, foff) = (
            GrayFrame::packed(&on, w, h).unwrap(),
            GrayFrame::packed(&off, w, h).unwrap(),
        );
        let mut plain = ThresholdScratch::default();
        assert_eq!(
            fast.difference(&fon, &foff, true),
            plain.difference_pass(&fon, &foff, true)
        );
        assert_eq!(fast.diff, plain.diff);
        assert!(fast.diff.iter().all(|&d| d == v));
        assert_eq!(
            (&fast.tile_min, &fast.tile_max, &fast.tile_mean),
            (&plain.tile_min, &plain.tile_max, &plain.tile_mean)
        );
    }
}

#[test]
fn runs_are_the_stretches_of_set_bits() {
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    for width in [1usize, 2, 63, 64, 65, 127, 128, 129, 640, 641] {
        for density in [1u64, 4, 8, 12, 15] {
            let mut bits = vec![0u64; width.div_ceil(64)];
            let mut set = vec![false; width];
            for (x, s) in set.iter_mut().enumerate() {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *s = (seed >> 60) < density;
                bits[x / 64] |= u64::from(*s) << (x % 64);
            }
            let mut want = Vec::new();
            let mut x = 0;
            while x < width {
                if set[x] {
                    let x0 = x;
                    while x < width && set[x] {
                        x += 1;
                    }
                    want.push(Run {
                        y: 3,
                        x0: x0 as u16,
                        x1: (x - 1) as u16,
                    });
                } else {
                    x += 1;
                }
            }
            let mut got = Vec::new();
            push_runs(3, width, &bits, &mut got);
            assert_eq!(got, want, "width {width}, density {density}");
        }
    }
    // All set, all clear.
    let mut got = Vec::new();
    push_runs(0, 130, &[u64::MAX; 3], &mut got);
    assert_eq!(
        got,
        vec![Run {
            y: 0,
            x0: 0,
            x1: 129
        }]
    );
    got.clear();
    push_runs(0, 130, &[0; 3], &mut got);
    assert!(got.is_empty());
}

#[test]
fn a_bright_bar_becomes_runs() {
    let (w, h) = (40, 24);
    let off = vec![10u8; w * h];
    let mut on = off.clone();
    for y in 10..13 {
        for x in 5..30 {
            on[y * w + x] = 200;
        }
    }
    let (fon, foff) = (
        GrayFrame::packed(&on, w, h).unwrap(),
        GrayFrame::packed(&off, w, h).unwrap(),
    );
    let mut s = ThresholdScratch::default();
    assert_eq!(s.difference(&fon, &foff, false), 0);
    s.binarize(
        &fon,
        ThresholdParams {
            min_contrast: 16,
            min_value: 8,
            fraction_256: 128,
            saturation_margin: 2,
        },
    );
    assert_eq!(
        s.runs,
        (10..13)
            .map(|y| Run { y, x0: 5, x1: 29 })
            .collect::<Vec<_>>()
    );
}

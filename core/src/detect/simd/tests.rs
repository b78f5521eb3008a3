//! The kernels against plain comparisons and folds, and each other.

use super::scalar::{bits_above_words, bytes_above, gather_high_bits, ln_f32, reduce_tiles_plain};
#[cfg(target_arch = "x86_64")]
use super::sse2::bits_above_sse2;
use super::*;

/// The next byte of a linear congruential sequence.
fn next_byte(seed: &mut u64) -> u8 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 56) as u8
}

#[test]
fn bits_above_each_matches_a_plain_comparison() {
    let mut seed = 0x1234_5678_9abc_def1u64;
    for len in [1usize, 5, 63, 64, 65, 128, 320, 321] {
        let mut next = || next_byte(&mut seed);
        let row: Vec<u8> = (0..len).map(|_| next()).collect();
        let mut thr: Vec<u8> = (0..len).map(|_| next()).collect();
        thr[0] = u8::MAX;
        let mut want = vec![0u64; len.div_ceil(64)];
        for (x, (&d, &t)) in row.iter().zip(&thr).enumerate() {
            want[x / 64] |= u64::from(d > t) << (x % 64);
        }
        let mut got = vec![!0u64; len.div_ceil(64)];
        bits_above_each(&row, &thr, &mut got);
        assert_eq!(got, want, "length {len}");
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_avx2_pooling_matches_the_plain_one() {
    let Some(avx2) = Avx2::detect() else {
        eprintln!("no AVX2 here: the pooling kernel is not run");
        return;
    };
    let mut seed = 0x0fed_cba9_8765_4321u64;
    for w in [1usize, 2, 3, 63, 64, 65, 127, 128, 129, 640, 641] {
        let mut next = || next_byte(&mut seed);
        let mut rows: Vec<Vec<u8>> = (0..4).map(|_| (0..w).map(|_| next()).collect()).collect();
        // The extremes: all saturated against nothing.
        if w == 129 {
            rows[0].fill(255);
            rows[1].fill(0);
            rows[2].fill(255);
            rows[3].fill(0);
        }
        let (a0, b0, a1, b1) = (&rows[0], &rows[1], &rows[2], &rows[3]);
        let bins = w.div_ceil(2);
        // Columns already holding a row, so that the fold shows.
        let (mut mn, mut mx, mut sm) = (vec![0u8; bins], vec![0u8; bins], vec![0u16; bins]);
        for i in 0..bins {
            (mn[i], mx[i], sm[i]) = (next(), next(), u16::from(next()));
        }
        let (mut mn2, mut mx2, mut sm2) = (mn.clone(), mx.clone(), sm.clone());
        let mut want = vec![0u8; bins];
        let mut cols = BinColumns {
            min: &mut mn,
            max: &mut mx,
            sum: &mut sm,
        };
        let want_top = pool_tail(a0, b0, a1, b1, &mut want, &mut cols, 0);
        for (i, &v) in want.iter().enumerate() {
            let cols = [2 * i, (2 * i + 1).min(w - 1)];
            let sum: u32 = cols
                .iter()
                .map(|&c| {
                    u32::from(a0[c].saturating_sub(b0[c])) + u32::from(a1[c].saturating_sub(b1[c]))
                })
                .sum();
            assert_eq!(u32::from(v), (sum + 2) / 4, "width {w}, bin {i}");
            assert_eq!(mn[i], mn2[i].min(v), "width {w}, bin {i}");
            assert_eq!(mx[i], mx2[i].max(v), "width {w}, bin {i}");
            assert_eq!(sm[i], sm2[i] + u16::from(v), "width {w}, bin {i}");
        }
        let top = a0.iter().chain(a1.iter()).fold(0u8, |m, &v| m.max(v));
        assert_eq!(want_top, top);
        let mut got = vec![0u8; bins];
        let mut cols = BinColumns {
            min: &mut mn2,
            max: &mut mx2,
            sum: &mut sm2,
        };
        assert_eq!(
            avx2.pool_rows(a0, b0, a1, b1, &mut got, &mut cols),
            top,
            "width {w}"
        );
        assert_eq!(got, want, "width {w}");
        assert_eq!((mn2, mx2, sm2), (mn, mx, sm), "width {w}");
    }
}

fn plain(row: &[u8], thr: &[u8]) -> Vec<u64> {
    let mut bits = vec![0u64; row.len().div_ceil(64)];
    for (x, &d) in row.iter().enumerate() {
        bits[x / 64] |= u64::from(d > thr[x / TILE]) << (x % 64);
    }
    bits
}

#[test]
fn the_logarithm_is_accurate_and_its_lanes_agree() {
    let mut seed = 7u64;
    let mut worst = 0f64;
    for i in 0..20_000 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        // Over 1e-20 .. 1e20, and around 1 where the series is tested
        // hardest.
        let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
        let x = if i % 2 == 0 {
            10f64.powf(-20.0 + 40.0 * u) as f32
        } else {
            (0.5 + u) as f32
        };
        let got = ln_f32(x);
        // Against the exact value, in units of the larger of 1 and
        // the result (f32 rounds a result of 40 to 4e-6).
        let exact = f64::from(x).ln();
        worst = worst.max((f64::from(got) - exact).abs() / exact.abs().max(1.0));
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect() {
            let lanes = avx2.ln_lanes([x; 8]);
            assert!(lanes.iter().all(|l| l.to_bits() == got.to_bits()), "{x}");
            // And the peak offsets, over every branch.
            let (a, b, c) = (x - 1.0, 1.0 + x * 0.5, 1.0 - x * 0.25);
            let want = peak_offset(a, b, c);
            let got = avx2.peak_offset_lanes([a; 8], [b; 8], [c; 8]);
            assert!(
                got.iter().all(|l| l.to_bits() == want.to_bits()),
                "{a} {b} {c}"
            );
        }
    }
    assert!(worst < 2e-7, "{worst}");
}

#[test]
fn rows_give_the_bits_of_the_plain_comparison() {
    for width in [0usize, 1, 7, 8, 63, 64, 65, 130, 640, 641] {
        let row: Vec<u8> = (0..width).map(|x| ((x * 89 + x / 3) % 256) as u8).collect();
        let thr: Vec<u8> = (0..width.div_ceil(TILE))
            .map(|i| [0u8, 254, 255, 127, 128, 37, 200, 1][i % 8])
            .collect();
        let want = plain(&row, &thr);
        let mut bits = vec![0xdead_beefu64; width.div_ceil(64)];
        bits_above(&row, &thr, &mut bits);
        assert_eq!(bits, want, "width {width}");
        // The portable version, whatever this machine runs.
        let mut words = vec![0u64; width.div_ceil(64)];
        let whole = bits_above_words(&row, &thr, &mut words);
        assert_eq!(whole, width / 64);
        assert_eq!(words[..whole], want[..whole], "width {width}");
        // The SSE2 version, which AVX2 machines do not run otherwise.
        #[cfg(target_arch = "x86_64")]
        {
            let mut words = vec![0u64; width.div_ceil(64)];
            assert_eq!(bits_above_sse2(&row, &thr, &mut words), whole);
            assert_eq!(words[..whole], want[..whole], "width {width}");
        }
    }
}

#[test]
fn every_byte_against_every_threshold() {
    // All 256 values in a row of 256 pixels (each tile a shuffled run),
    // against each threshold in turn.
    let row: Vec<u8> = (0..=255u8).map(|v| v.wrapping_mul(167)).collect();
    for t in 0..=u8::MAX {
        let thr = vec![t; 32];
        let mut bits = vec![0u64; 4];
        bits_above(&row, &thr, &mut bits);
        assert_eq!(bits, plain(&row, &thr), "threshold {t}");
        #[cfg(target_arch = "x86_64")]
        {
            let mut words = vec![0u64; 4];
            bits_above_sse2(&row, &thr, &mut words);
            assert_eq!(words, plain(&row, &thr), "SSE2, threshold {t}");
        }
    }
}

#[test]
fn tile_reductions_match_plain_folds() {
    for width in [0usize, 7, 8, 15, 16, 24, 640, 643] {
        let mins: Vec<u8> = (0..width).map(|x| ((x * 131 + 7) % 256) as u8).collect();
        let maxs: Vec<u8> = (0..width).map(|x| ((x * 71 + 3) % 256) as u8).collect();
        let sums: Vec<u16> = (0..width).map(|x| ((x * 977) % 2041) as u16).collect();
        let tiles = width / TILE;
        let (mut a, mut b, mut c) = (vec![9u8; tiles], vec![9u8; tiles], vec![9u16; tiles]);
        assert_eq!(
            reduce_tiles(&mins, &maxs, &sums, &mut a, &mut b, &mut c),
            tiles
        );
        // The portable version gives the same, whatever this machine runs.
        let (mut pa, mut pb, mut pc) = (vec![7u8; tiles], vec![7u8; tiles], vec![7u16; tiles]);
        reduce_tiles_plain(&mins, &maxs, &sums, &mut pa, &mut pb, &mut pc, tiles);
        assert_eq!((&pa, &pb, &pc), (&a, &b, &c));
        for i in 0..tiles {
            let r = i * TILE..(i + 1) * TILE;
            assert_eq!(a[i], *mins[r.clone()].iter().min().unwrap_or(&0));
            assert_eq!(b[i], *maxs[r.clone()].iter().max().unwrap_or(&0));
            assert_eq!(c[i], sums[r].iter().sum::<u16>());
        }
    }
    // The extremes of the sums.
    let sums = vec![8 * 255u16; 16];
    let mut c = vec![0u16; 2];
    reduce_tiles(&[0; 16], &[0; 16], &sums, &mut [0; 2], &mut [0; 2], &mut c);
    assert_eq!(c, vec![64 * 255; 2]);
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_smoothing_kernels_match_plain_loops() {
    let Some(avx2) = Avx2::detect() else {
        eprintln!("no AVX2 here: the smoothing kernels are not run");
        return;
    };
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut byte = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let r = (seed >> 40) as u8;
        // A fair share of the extremes.
        match r % 8 {
            0 => 255,
            1 => 0,
            _ => r,
        }
    };
    for width in [1usize, 2, 7, 8, 31, 32, 33, 63, 65, 641] {
        let lp = padded_len(width);
        // Ten padded difference rows, each checked against the plain
        // difference; the bytes past the row start as garbage.
        let mut rows = vec![vec![0x5au8; lp]; TILE + 2];
        let mut plain = vec![vec![0u8; width]; TILE + 2];
        for (row, want) in rows.iter_mut().zip(plain.iter_mut()) {
            let on: Vec<u8> = (0..width).map(|_| byte()).collect();
            let off: Vec<u8> = (0..width).map(|_| byte()).collect();
            let top = avx2.difference_row(&on, &off, row);
            assert_eq!(top, *on.iter().max().unwrap(), "width {width}");
            for (x, w) in want.iter_mut().enumerate() {
                *w = on[x].saturating_sub(off[x]);
            }
            assert_eq!(row[1..=width], want[..], "width {width}");
            assert_eq!((row[0], row[width + 1]), (want[0], want[width - 1]));
        }
        for n in 1..=TILE {
            let refs: Vec<&[u8]> = rows[..n + 2].iter().map(|r| &r[..]).collect();
            let tiles = width.div_ceil(TILE);
            let mut out = vec![0u8; n * width];
            let (mut mn, mut mx, mut sm) = (vec![7u8; tiles], vec![7u8; tiles], vec![7u16; tiles]);
            avx2.smooth_tile_row(&refs, width, &mut out, &mut mn, &mut mx, &mut sm);
            // The plain 3 x 3 box, the row's ends repeated.
            let at =
                |r: usize, x: isize| u32::from(plain[r][x.clamp(0, width as isize - 1) as usize]);
            for r in 0..n {
                for x in 0..width {
                    let sum: u32 = (r..r + 3)
                        .flat_map(|rr| (-1..=1).map(move |dx| (rr, x as isize + dx)))
                        .map(|(rr, xx)| at(rr, xx))
                        .sum();
                    assert_eq!(
                        u32::from(out[r * width + x]),
                        (sum * 7282) >> 16,
                        "width {width}, {n} rows, ({x}, {r})"
                    );
                }
            }
            for t in 0..tiles {
                let px: Vec<u8> = (0..n)
                    .flat_map(|r| {
                        let c = t * TILE..((t + 1) * TILE).min(width);
                        out[r * width..(r + 1) * width][c].to_vec()
                    })
                    .collect();
                let case = format!("width {width}, {n} rows, tile {t}");
                assert_eq!(mn[t], *px.iter().min().unwrap(), "{case}");
                assert_eq!(mx[t], *px.iter().max().unwrap(), "{case}");
                assert_eq!(
                    u32::from(sm[t]),
                    px.iter().map(|&v| u32::from(v)).sum::<u32>(),
                    "{case}"
                );
            }
        }
    }
}

#[test]
fn the_word_version_agrees_with_the_comparison() {
    for t in 0..=u8::MAX {
        for v in 0..=u8::MAX {
            for lane in 0..8 {
                // The other lanes hold values that would borrow or carry
                // into this one if the lanes were not kept apart.
                let mut bytes = [0u8, 255, 127, 128, 1, 254, 0, 255];
                bytes[lane] = v;
                let got = bytes_above(u64::from_le_bytes(bytes), t);
                let want = bytes
                    .iter()
                    .enumerate()
                    .fold(0u64, |m, (k, &b)| m | (u64::from(b > t) << k));
                assert_eq!(gather_high_bits(got), want, "lane {lane}: {v} > {t}");
                assert_eq!(got & !0x8080_8080_8080_8080, 0);
            }
        }
    }
}

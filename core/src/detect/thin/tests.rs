//! The thin pair against the whole pair on the detector tests' renders:
//! losslessly the same detections, bit for bit; compact (the quantized
//! difference) the same markers, corners within their own noise; and no
//! read outside the spans.

use nalgebra::{Point2, Vector2};

use super::super::tests::{Shot, debug_config, far_tilted_shot, paint_lamp, render, small_map};
use super::*;
use crate::detect::{DetectOutput, Detector, DetectorConfig, GrayFrame};
use crate::map::BuildingMap;
use crate::marker::MarkerType;

/// A detector with `config` and `map`.
fn detector(config: &DetectorConfig, map: Option<&BuildingMap>) -> Detector {
    let mut d = Detector::new(config.clone());
    if let Some(map) = map {
        d.set_map(map);
    }
    d
}

/// The whole pair's output, the thin pair, and the thin pair's output (its
/// frames poisoned outside the spans when `poison`).
fn both_ways(
    shot: &Shot,
    config: &DetectorConfig,
    map: Option<&BuildingMap>,
    poison: bool,
    thin_config: &ThinConfig,
) -> (DetectOutput, ThinPair, DetectOutput) {
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    let off = GrayFrame::packed(&shot.off, shot.w, shot.h).unwrap();
    let full = detector(config, map).detect(&on, &off).unwrap().clone();
    let thin = detector(config, map)
        .thin_pair(&on, &off, thin_config)
        .unwrap();
    let mut frames = ThinFrames::default();
    let mut d = detector(config, map);
    let from_thin = if poison {
        frames.place(&thin, &d.lut).unwrap();
        frames.poison_outside(7);
        d.detect_placed(&thin, &frames).unwrap().clone()
    } else {
        d.detect_thin(&thin, &mut frames).unwrap().clone()
    };
    (full, thin, from_thin)
}

/// The shots of the detector's tests whose stages the thin pair must
/// carry: a plain marker, a lamp beside a corner and on one (the retry of
/// a cut corner), a faint marker far off axis with a map (the relaxed
/// retry and the soft read).
fn shots() -> Vec<(&'static str, Shot, Option<BuildingMap>)> {
    let plain = render(
        &MarkerType::LARGE,
        1234,
        0.3,
        0.2,
        1.0,
        (0.05, -0.02),
        1.0,
        3,
    );
    let mut beside = render(&MarkerType::LARGE, 1234, 0.05, 0.1, 1.0, (0.0, 0.0), 1.0, 5);
    let c = beside.corners[2];
    paint_lamp(&mut beside, c + Vector2::new(7.0, 7.0), 9.0, 2.0);
    let mut on_corner = render(&MarkerType::LARGE, 1234, 0.05, 0.1, 1.0, (0.0, 0.0), 1.0, 5);
    let c = on_corner.corners[2];
    paint_lamp(&mut on_corner, c, 6.0, 2.0);
    let far = far_tilted_shot(77);
    vec![
        ("plain", plain, None),
        ("lamp beside a corner", beside, None),
        ("lamp on a corner", on_corner, None),
        (
            "far and faint, with a map",
            far,
            Some(small_map(&[77, 78, 1000])),
        ),
    ]
}

#[test]
fn the_thin_pair_finds_what_the_whole_pair_finds_at_both_resolutions() {
    for segmentation in [
        crate::detect::Segmentation::HalfMean,
        crate::detect::Segmentation::HalfMax,
        crate::detect::Segmentation::Full,
    ] {
        let mut config = debug_config();
        config.segment.segmentation = segmentation;
        for (name, shot, map) in shots() {
            let lossless = ThinConfig::default();
            let (full, thin, from_thin) = both_ways(&shot, &config, map.as_ref(), false, &lossless);
            assert!(!full.detections.is_empty(), "{name}: {:?}", full.rejected);
            assert_eq!(
                full.detections, from_thin.detections,
                "{name} {segmentation:?}"
            );
            assert_eq!(full.saturated_px, from_thin.saturated_px, "{name}");
            // Fewer than half the pair's pixels, on renders whose one marker
            // fills much of a small frame.
            assert!(
                thin.pixels_sent() < shot.w * shot.h,
                "{name}: {} pixels sent",
                thin.pixels_sent()
            );
        }
    }
}

/// The largest distance between a corner of `a`'s detections and the
/// same corner of `b`'s, which must be of the same markers: in pixels, and
/// in the sigmas `a` gives its corners.
fn corners_apart(name: &str, a: &DetectOutput, b: &DetectOutput) -> (f64, f64) {
    assert_eq!(a.detections.len(), b.detections.len(), "{name}");
    let (mut px, mut sigmas) = (0.0f64, 0.0f64);
    for (x, y) in a.detections.iter().zip(&b.detections) {
        assert_eq!((x.id, x.grid), (y.id, y.grid), "{name}");
        for ((p, q), s) in x
            .corners_px
            .iter()
            .zip(&y.corners_px)
            .zip(&x.corner_sigma_px)
        {
            px = px.max((p - q).norm());
            sigmas = sigmas.max((p - q).norm() / s);
        }
    }
    (px, sigmas)
}

#[test]
fn the_compact_pair_reads_the_same_markers_within_their_own_noise() {
    let uniform = ThinConfig {
        ambient_levels: false,
        ..ThinConfig::compact()
    };
    for (name, shot, map) in shots() {
        let config = debug_config();
        for (form, thin_config, sharp_px) in [
            ("uniform", uniform, 0.01),
            ("ambient levels", ThinConfig::compact(), 0.02),
        ] {
            let (full, thin, from_thin) =
                both_ways(&shot, &config, map.as_ref(), false, &thin_config);
            let ThinPixels::Difference { ambient, .. } = &thin.pixels else {
                panic!("{name}: not compact");
            };
            assert_eq!(ambient.is_empty(), !thin_config.ambient_levels, "{name}");
            if !ambient.is_empty() {
                assert_eq!(ambient.len(), thin.ambient_blocks(), "{name}");
            }
            // The sharp markers' corners (sigmas 0.02-0.03 px) within a
            // hundredth of a pixel (two where a lamp's light coarsens the
            // steps with the noise); the far, faint one's (0.2-0.4 px)
            // within one and a half sigmas.
            let (px, sigmas) = corners_apart(name, &full, &from_thin);
            assert!(
                sigmas < 1.5,
                "{name}, {form}: corners {sigmas:.2} sigmas apart"
            );
            if map.is_none() {
                assert!(px < sharp_px, "{name}, {form}: corners {px:.4} px apart");
            }
            let (_, frames, _) =
                both_ways(&shot, &config, map.as_ref(), false, &ThinConfig::default());
            assert_eq!(2 * thin.pixels_sent(), frames.pixels_sent(), "{name}");
        }
    }
}

#[test]
fn ambient_levels_follow_the_lamps_light() {
    let (name, shot, map) = shots()
        .into_iter()
        .find(|(name, _, _)| name.contains("lamp"))
        .expect("a shot with a lamp");
    let (_, thin, _) = both_ways(
        &shot,
        &debug_config(),
        map.as_ref(),
        false,
        &ThinConfig::compact(),
    );
    let ThinPixels::Difference { ambient, .. } = &thin.pixels else {
        panic!("{name}: not compact");
    };
    // Each block's least LED-off byte among the pixels sent in it.
    let cols = shot.w.div_ceil(AMBIENT_BLOCK_PX);
    let mut least = vec![None::<u8>; ambient.len()];
    for sp in &thin.spans {
        for x in sp.x0 as usize..sp.end() {
            let b = sp.y as usize / AMBIENT_BLOCK_PX * cols + x / AMBIENT_BLOCK_PX;
            let v = shot.off[sp.y as usize * shot.w + x];
            least[b] = Some(least[b].map_or(v, |l| l.min(v)));
        }
    }
    let mut sent: Vec<(u8, u8)> = least
        .iter()
        .zip(ambient)
        .filter_map(|(l, &level)| l.map(|l| (l, level)))
        .collect();
    sent.sort();
    // A block's level rises with its darkest pixel sent, from 0 where the
    // ceiling is dark to above it under the lamp's glow.
    assert!(
        sent.windows(2).all(|w| w[0].1 <= w[1].1),
        "{name}: {sent:?}"
    );
    assert!(sent.iter().all(|&(l, level)| l > 0 || level == 0), "{name}");
    let levels: Vec<u8> = sent.iter().map(|s| s.1).collect();
    assert!(levels.first() < levels.last(), "{name}: {sent:?}");
    // Blocks with nothing sent stay at 0.
    let unsent = least.iter().zip(ambient).filter(|(l, _)| l.is_none());
    assert!(unsent.into_iter().all(|(_, &level)| level == 0));
}

#[test]
fn every_pixel_takes_its_blocks_level_through_any_number_of_tables() {
    // 150 x 20: ten blocks a row, the last 6 px wide, two rows of blocks;
    // spans across block edges.
    let (w, h) = (150u16, 20u16);
    let spans = vec![
        ThinSpan {
            y: 3,
            x0: 5,
            len: 140,
        },
        ThinSpan {
            y: 3,
            x0: 147,
            len: 3,
        },
        ThinSpan {
            y: 18,
            x0: 0,
            len: 150,
        },
    ];
    let total: usize = spans.iter().map(|s| usize::from(s.len)).sum();
    let codes: Vec<u8> = (0..total).map(|i| (i * 37 % 256) as u8).collect();
    let ambient: Vec<u8> = (0..20).map(|b| (b * 5 % 9) as u8).collect();
    let lut = crate::detect::linear::linear_lut(2.2);
    let mut frames = ThinFrames::default();
    // Three quantizers in turn, twice: 27 tables through a cache of 18.
    for step in [13u8, 20, 30, 13, 20, 30] {
        let quantizer = DiffQuantizer { step, floor: 8 };
        let thin = ThinPair {
            width: w,
            height: h,
            half_resolution: true,
            saturated_px: 0,
            candidates: vec![],
            spans: spans.clone(),
            pixels: ThinPixels::Difference {
                quantizer,
                codes: codes.clone(),
                ambient: ambient.clone(),
            },
        };
        frames.place(&thin, &lut).unwrap();
        let (on, off) = (frames.on().unwrap(), frames.off().unwrap());
        let mut k = 0;
        for s in &spans {
            for x in s.x0 as usize..s.end() {
                let y = usize::from(s.y);
                let level = ambient[y / AMBIENT_BLOCK_PX * 10 + x / AMBIENT_BLOCK_PX];
                let want = ReconstructionTable::new(quantizer, level, &lut).pair(codes[k]);
                assert_eq!(
                    (on.row(y)[x], off.row(y)[x]),
                    want,
                    "step {step} ({x}, {y})"
                );
                k += 1;
            }
        }
    }
    // Levels that do not fit are refused by name, before any pixel.
    let mut bad = ThinPair {
        width: w,
        height: h,
        half_resolution: true,
        saturated_px: 0,
        candidates: vec![],
        spans,
        pixels: ThinPixels::Difference {
            quantizer: DiffQuantizer::default(),
            codes,
            ambient: vec![0; 19],
        },
    };
    let err = frames.place(&bad, &lut).unwrap_err().to_string();
    assert!(
        err.contains("20 blocks of 16 pixels but 19 ambient levels"),
        "{err}"
    );
    if let ThinPixels::Difference { ambient, .. } = &mut bad.pixels {
        *ambient = vec![9; 20];
    }
    let err = frames.place(&bad, &lut).unwrap_err().to_string();
    assert!(err.contains("ambient level 9 is over 8"), "{err}");
}

#[test]
fn nothing_outside_the_spans_is_read() {
    for thin_config in [ThinConfig::default(), ThinConfig::compact()] {
        for (name, shot, map) in shots() {
            let config = debug_config();
            let (_, _, clean) = both_ways(&shot, &config, map.as_ref(), false, &thin_config);
            let (_, _, poisoned) = both_ways(&shot, &config, map.as_ref(), true, &thin_config);
            assert_eq!(clean.detections, poisoned.detections, "{name}");
        }
    }
}

#[test]
fn an_empty_pair_sends_nothing() {
    let blank = vec![40u8; 320 * 240];
    let f = GrayFrame::packed(&blank, 320, 240).unwrap();
    let thin = Detector::new(DetectorConfig::default())
        .thin_pair(&f, &f, &ThinConfig::default())
        .unwrap();
    assert!(
        thin.candidates.is_empty() && thin.spans.is_empty(),
        "{thin:?}"
    );
}

#[test]
fn hostile_thin_pairs_are_refused_naming_the_fault() {
    let shot = render(&MarkerType::LARGE, 1234, 0.3, 0.2, 1.0, (0.0, 0.0), 1.0, 3);
    let config = DetectorConfig::default();
    let (_, good, _) = both_ways(&shot, &config, None, false, &ThinConfig::default());
    let (_, coded, _) = both_ways(&shot, &config, None, false, &ThinConfig::compact());
    let refused = |thin: &ThinPair| {
        let mut frames = ThinFrames::default();
        Detector::new(DetectorConfig::default())
            .detect_thin(thin, &mut frames)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let mut out_of_order = good.clone();
    out_of_order.candidates[0].runs.reverse();
    assert!(refused(&out_of_order).contains("candidate 0: run 1 is out of row and column order"));
    let mut outside = good.clone();
    outside.candidates[0].runs[0].x1 = 5000;
    assert!(refused(&outside).contains("does not lie inside the 160x120 segmentation"));
    let mut wide = good.clone();
    wide.spans[0].x0 = 315;
    wide.spans[0].len = 50;
    assert!(refused(&wide).contains("span 0 (row"), "{}", refused(&wide));
    let mut twice = good.clone();
    twice.spans[1] = twice.spans[0];
    assert!(refused(&twice).contains("span 1 is out of row and column order"));
    let mut short = good.clone();
    if let ThinPixels::Frames { on, .. } = &mut short.pixels {
        on.pop();
    }
    assert!(refused(&short).contains("LED-on"));
    let mut short = coded.clone();
    if let ThinPixels::Difference { codes, .. } = &mut short.pixels {
        codes.pop();
    }
    assert!(refused(&short).contains("difference codes came"));
    let mut coarse = coded;
    if let ThinPixels::Difference { quantizer, .. } = &mut coarse.pixels {
        quantizer.step = 5;
    }
    assert!(refused(&coarse).contains("difference step 5 is under 13"));
    let mut many = good.clone();
    many.candidates = vec![good.candidates[0].clone(); MAX_THIN_CANDIDATES + 1];
    assert!(refused(&many).contains("1025 candidates, more than the 1024"));
    let mut empty = good;
    empty.candidates[0].runs.clear();
    assert!(refused(&empty).contains("candidate 0: no runs"));
}

#[test]
fn a_pair_covers_what_its_spans_hold() {
    let span = |y, x0, len| ThinSpan { y, x0, len };
    let thin = ThinPair {
        width: 40,
        height: 30,
        half_resolution: true,
        saturated_px: 0,
        candidates: vec![],
        spans: vec![
            span(20, 10, 5),
            span(21, 2, 3),
            span(21, 8, 9),
            span(22, 10, 5),
        ],
        pixels: ThinPixels::Frames {
            on: vec![0; 22],
            off: vec![0; 22],
        },
    };
    assert!(thin.covers([10, 20, 14, 22]));
    assert!(
        !thin.covers([9, 20, 14, 22]),
        "column 9 of row 20 was not sent"
    );
    assert!(!thin.covers([10, 20, 14, 23]), "row 23 was not sent");
    assert!(!thin.covers([10, 19, 14, 21]));
    assert!(thin.covers([2, 21, 4, 21]) && !thin.covers([2, 21, 8, 21]));
    let _ = Point2::new(0.0, 0.0);
}

//! Detector tests on a small analytic renderer (pinhole, supersampled,
//! blurred, gamma-encoded), independent of `retroloc-sim` so that core's
//! tests stand alone. The full-physics checks run on sim renders in
//! `tests/`.

use nalgebra::{Matrix3, Point2, Rotation3, Vector3};
use proptest::prelude::*;

use super::*;
use crate::detection::Detection;
use crate::marker::MarkerType;

pub(super) struct Shot {
    pub on: Vec<u8>,
    pub off: Vec<u8>,
    pub w: usize,
    pub h: usize,
    pub corners: [Point2<f64>; 4],
}

/// Renders one marker seen by a pinhole camera (f px, centre of image) at
/// distance `z_m`, turned `yaw` about the optical axis and tilted `tilt`
/// about x, shifted by (dx, dy) metres.
#[allow(clippy::too_many_arguments)] // a test renderer: every knob is a view parameter
pub(super) fn render(
    shape: &MarkerType,
    id: u64,
    yaw: f64,
    tilt: f64,
    z_m: f64,
    shift: (f64, f64),
    noise: f64,
    seed: u64,
) -> Shot {
    let (w, h) = (320usize, 240usize);
    let f = 382.0;
    let k = Matrix3::new(
        f,
        0.0,
        (w as f64 - 1.0) / 2.0,
        0.0,
        f,
        (h as f64 - 1.0) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    // Marker frame M -> camera: face the camera (M z towards camera = -C z).
    let face = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt)
        * face;
    let t = Vector3::new(shift.0, shift.1, z_m);
    // Homography from (x, y) of M to pixels.
    let m = r.matrix();
    let hm = k * Matrix3::from_columns(&[m.column(0).into_owned(), m.column(1).into_owned(), t]);
    let hinv = hm.try_inverse().unwrap();
    let cells = shape.encode(id).unwrap();
    let ss = 4;
    let mut lin = vec![0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut cov = 0.0;
            for sy in 0..ss {
                for sx in 0..ss {
                    let u = x as f64 - 0.5 + (sx as f64 + 0.5) / ss as f64;
                    let v = y as f64 - 0.5 + (sy as f64 + 0.5) / ss as f64;
                    let p = hinv * Vector3::new(u, v, 1.0);
                    if shape.is_reflective(&cells, p.x / p.z, p.y / p.z) {
                        cov += 1.0;
                    }
                }
            }
            lin[y * w + x] = cov / (ss * ss) as f64;
        }
    }
    // Blur: Gaussian sigma 0.5 px, 5-tap separable.
    let g: Vec<f64> = (-2..=2)
        .map(|i: i32| (-(i * i) as f64 / (2.0 * 0.25)).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let blur = |src: &[f64], horizontal: bool| {
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (i, gi) in g.iter().enumerate() {
                    let o = i as i64 - 2;
                    let (xx, yy) = if horizontal {
                        (x as i64 + o, y as i64)
                    } else {
                        (x as i64, y as i64 + o)
                    };
                    let xx = xx.clamp(0, w as i64 - 1) as usize;
                    let yy = yy.clamp(0, h as i64 - 1) as usize;
                    acc += gi * src[yy * w + xx];
                }
                out[y * w + x] = acc / gs;
            }
        }
        out
    };
    let lin = blur(&blur(&lin, true), false);
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut gauss = || {
        // Sum of uniforms: a cheap, deterministic near-Gaussian.
        let mut s = 0.0;
        for _ in 0..4 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        }
        s * (3.0f64).sqrt()
    };
    let encode = |l: f64| (255.0 * (l / 255.0).clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8;
    let ambient = 20.0;
    let mut on = vec![0u8; w * h];
    let mut off = vec![0u8; w * h];
    for i in 0..w * h {
        on[i] = encode(ambient + 180.0 * lin[i] + noise * gauss());
        off[i] = encode(ambient + noise * gauss());
    }
    let corners = shape.corners_m().map(|[x, y]| {
        let p = hm * Vector3::new(x, y, 1.0);
        Point2::new(p.x / p.z, p.y / p.z)
    });
    Shot {
        on,
        off,
        w,
        h,
        corners,
    }
}

fn detect(shot: &Shot, config: DetectorConfig) -> Vec<Detection> {
    detect_output(shot, config, None).detections
}

/// The whole output of a detector with `config` (and `map`) on a shot.
fn detect_output(shot: &Shot, config: DetectorConfig, map: Option<&BuildingMap>) -> DetectOutput {
    let mut d = Detector::new(config);
    if let Some(map) = map {
        d.set_map(map);
    }
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    let off = GrayFrame::packed(&shot.off, shot.w, shot.h).unwrap();
    d.detect(&on, &off).unwrap().clone()
}

/// A detector in debug mode: every dropped candidate carries its reason.
pub(super) fn debug_config() -> DetectorConfig {
    DetectorConfig {
        debug: true,
        ..DetectorConfig::default()
    }
}

/// The shot's one marker, `id`, found with every corner within 0.5 px.
#[track_caller]
fn assert_found_alone(out: &DetectOutput, shot: &Shot, id: u64) {
    assert_eq!(out.detections.len(), 1, "{:?}", out.rejected);
    let det = &out.detections[0];
    assert_eq!(det.id, id);
    for k in 0..4 {
        let e = (det.corners_px[k] - shot.corners[k]).norm();
        assert!(e < 0.5, "corner {k} off by {e}");
    }
}

#[test]
fn identical_frames_yield_nothing() {
    let shot = render(&MarkerType::SMALL, 17, 0.3, 0.1, 1.0, (0.0, 0.0), 2.0, 1);
    let mut d = Detector::new(DetectorConfig::default());
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    assert!(d.detect(&on, &on).unwrap().detections.is_empty());
}

#[test]
fn finds_a_marker_with_subpixel_corners() {
    let shot = render(&MarkerType::SMALL, 17, 0.3, 0.2, 1.2, (0.02, -0.01), 0.0, 1);
    let dets = detect(&shot, DetectorConfig::default());
    assert_eq!(dets.len(), 1, "{dets:?}");
    let d = &dets[0];
    assert_eq!(d.id, 17);
    for k in 0..4 {
        let e = (d.corners_px[k] - shot.corners[k]).norm();
        eprintln!(
            "corner {k} error {e:.4} px, sigma {:.4}",
            d.corner_sigma_px[k]
        );
        assert!(
            e < 0.05,
            "corner {k} off by {e}: {} vs {}",
            d.corners_px[k],
            shot.corners[k]
        );
    }
    assert!(d.score > 0.5, "{}", d.score);
}

#[test]
fn wrong_sized_frames_are_an_error() {
    let a = vec![0u8; 100];
    let b = vec![0u8; 90];
    let mut d = Detector::new(DetectorConfig::default());
    let on = GrayFrame::packed(&a, 10, 10).unwrap();
    let off = GrayFrame::packed(&b, 10, 9).unwrap();
    assert!(d.detect(&on, &off).is_err());
    d.set_camera(Some(&CameraModel::reference()));
    assert!(d.detect(&on, &on).is_err());
}

#[test]
fn a_map_restricts_the_ids() {
    let shot = render(&MarkerType::SMALL, 17, 0.0, 0.0, 1.0, (0.0, 0.0), 1.0, 3);
    let out = detect_output(&shot, debug_config(), Some(&small_map(&[18])));
    assert!(out.detections.is_empty());
    assert!(
        out.rejected
            .iter()
            .any(|r| r.reason == RejectReason::UnknownId(17)),
        "{:?}",
        out.rejected
    );
}

#[test]
fn cut_by_the_border_is_dropped() {
    let shot = render(&MarkerType::LARGE, 99, 0.1, 0.0, 1.0, (0.35, 0.0), 1.0, 4);
    assert!(detect(&shot, DetectorConfig::default()).is_empty());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]
    /// A marker rendered at any rotation decodes to its ID, with its corners
    /// in FORMATS.md order.
    #[test]
    fn any_rotation_decodes(id in 0u64..4096, yaw in -std::f64::consts::PI..std::f64::consts::PI, tilt in -0.4f64..0.4, large in any::<bool>(), seed in 0u64..1000) {
        let shape = if large { MarkerType::LARGE } else { MarkerType::SMALL };
        let z = if large { 1.4 } else { 1.0 };
        let shot = render(&shape, id, yaw, tilt, z, (0.0, 0.0), 1.5, seed);
        let dets = detect(&shot, DetectorConfig::default());
        prop_assert_eq!(dets.len(), 1);
        prop_assert_eq!(dets[0].id, id);
        for k in 0..4 {
            prop_assert!((dets[0].corners_px[k] - shot.corners[k]).norm() < 0.25);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]
    /// Any bytes, any size and stride: the detector answers, never panics,
    /// and reports nothing for a pair of identical frames.
    #[test]
    fn arbitrary_frames_never_panic(
        w in 1usize..96, h in 1usize..72, pad in 0usize..5,
        seed in any::<u64>(), bright in any::<bool>(),
    ) {
        let stride = w + pad;
        let mut state = seed | 1;
        let mut next = || { state ^= state << 13; state ^= state >> 7; state ^= state << 17; state };
        let on: Vec<u8> = (0..stride * h).map(|_| if bright { 255 - (next() % 7) as u8 } else { next() as u8 }).collect();
        let off: Vec<u8> = (0..stride * h).map(|_| (next() % 40) as u8).collect();
        let (fon, foff) = (GrayFrame::new(&on, w, h, stride).unwrap(), GrayFrame::new(&off, w, h, stride).unwrap());
        let mut d = Detector::new(DetectorConfig { debug: true, ..DetectorConfig::default() });
        prop_assert!(d.detect(&fon, &foff).is_ok());
        prop_assert!(d.detect(&fon, &fon).unwrap().detections.is_empty());
    }
}

/// Paints a saturated disc (a halogen lamp) with a bright rim on both
/// frames, the LED-off frame's `shift` pixels across (the camera moved
/// between the exposures), so the difference holds the lamp's motion
/// residue, saturated pixels of the LED-on frame among it.
pub(super) fn paint_lamp(shot: &mut Shot, centre: Point2<f64>, radius: f64, shift: f64) {
    let paint = |frame: &mut Vec<u8>, c: Point2<f64>, w: usize, h: usize| {
        for y in 0..h {
            for x in 0..w {
                let r = (Point2::new(x as f64, y as f64) - c).norm();
                let i = y * w + x;
                if r <= radius {
                    frame[i] = 255;
                } else if r <= radius + 1.5 {
                    frame[i] = frame[i].max(200);
                }
            }
        }
    };
    let (w, h) = (shot.w, shot.h);
    paint(&mut shot.on, centre, w, h);
    paint(
        &mut shot.off,
        centre + nalgebra::Vector2::new(shift, 0.0),
        w,
        h,
    );
}

#[test]
fn a_lamp_over_a_corner_leaves_the_marker_readable() {
    // A lamp just beyond the bottom-right corner, its rim on the frame:
    // without the saturation margin the two are one candidate holding
    // saturated pixels (dropped), and the scanlines of the corner's sides
    // that cross the lamp must not count as an occluder.
    let mut shot = render(&MarkerType::LARGE, 1234, 0.05, 0.1, 1.0, (0.0, 0.0), 1.0, 5);
    let c = shot.corners[2];
    let centroid = shot
        .corners
        .iter()
        .fold(Vector3::zeros(), |s, p| s + Vector3::new(p.x, p.y, 0.0))
        / 4.0;
    let out_dir = (c - Point2::new(centroid.x, centroid.y)).normalize();
    paint_lamp(&mut shot, c + out_dir * 9.5, 9.0, 2.0);
    let out = detect_output(&shot, debug_config(), None);
    assert_found_alone(&out, &shot, 1234);
    assert!(
        out.rejected
            .iter()
            .all(|r| r.reason != RejectReason::Saturated),
        "{:?}",
        out.rejected
    );
}

#[test]
fn a_lamp_on_a_corner_hides_it_but_not_the_marker() {
    // The lamp sits on the bottom-right corner: the ring's outline loses
    // the corner (the quad must be mended from the two sides through it),
    // a few frame and gap samples are unreadable, every cell is readable.
    let mut shot = render(&MarkerType::LARGE, 1234, 0.05, 0.1, 1.0, (0.0, 0.0), 1.0, 5);
    let c = shot.corners[2];
    paint_lamp(&mut shot, c, 6.0, 2.0);
    assert_found_alone(&detect_output(&shot, debug_config(), None), &shot, 1234);
}

#[test]
fn a_glow_over_the_cells_is_not_read_as_blank() {
    // Something lit in front of the marker (a hand returning the LEDs'
    // light) covers most of its inside but not its frame: the hidden cells
    // would read blank.
    let shape = MarkerType::LARGE;
    let id = 0b1111_1111_1111;
    let mut shot = render(&shape, id, 0.0, 0.0, 1.0, (0.0, 0.0), 1.0, 6);
    let [tl, tr, br, bl] = shot.corners;
    let inset = |p: Point2<f64>, q: Point2<f64>| p + (q - p) * 0.12;
    let quad = [inset(tl, br), inset(tr, bl), inset(br, tl), inset(bl, tr)];
    let (x0, x1) = (quad[0].x.max(quad[3].x), quad[1].x.min(quad[2].x));
    let (y0, y1) = (quad[0].y.max(quad[1].y), quad[2].y.min(quad[3].y));
    for y in 0..shot.h {
        for x in 0..shot.w {
            let (xf, yf) = (x as f64, y as f64);
            // The right three quarters of the inside, top to bottom.
            if xf >= x0 + 0.25 * (x1 - x0) && xf <= x1 && yf >= y0 && yf <= y1 {
                let i = y * shot.w + x;
                shot.on[i] = 150;
            }
        }
    }
    // Without the check this reads as the orientation cell alone (ID 0) or
    // a few cells: whatever is found must be the marker's own ID.
    let dets = detect(&shot, DetectorConfig::default());
    assert!(dets.iter().all(|d| d.id == id), "{dets:?}");
}

/// A map of one small-marker floor holding `ids`.
pub(super) fn small_map(ids: &[u64]) -> BuildingMap {
    BuildingMap::new(
        "b".into(),
        "B".into(),
        vec![crate::map::NamedMarkerType {
            name: "small".into(),
            shape: MarkerType::SMALL,
        }],
        vec![crate::map::Floor {
            id: "1F".into(),
            name: String::new(),
            ordinal: 0,
            elevation_m: 0.0,
            zones: vec![],
        }],
        ids.iter()
            .map(|&id| crate::map::PlacedMarker {
                id,
                type_index: 0,
                floor_index: 0,
                floor_from_marker: nalgebra::Isometry3::identity(),
                cells: MarkerType::SMALL.encode(id).unwrap(),
                uncertainty: None,
            })
            .collect(),
    )
}

/// A small marker far away, steeply tilted and faint: cells of about a
/// pixel, a thin frame a few gray levels above the noise.
pub(super) fn far_tilted_shot(id: u64) -> Shot {
    let mut shot = render(&MarkerType::SMALL, id, 0.4, 0.9, 2.0, (0.0, 0.0), 1.0, 11);
    dim(&mut shot, 0.1, 3.0, 5);
    shot
}

/// What the detector with `map` reports on [`far_tilted_shot`].
fn far_tilted(map: &BuildingMap, id: u64) -> DetectOutput {
    detect_output(&far_tilted_shot(id), debug_config(), Some(map))
}

#[test]
fn a_thin_marker_far_off_axis_is_read_softly() {
    let id = 0b1010_0110_1001;
    // At full resolution, cell by cell it does not read (and without a map
    // there is nothing to read softly against). (With the half-resolution
    // segmentation the first quad differs and the hard read succeeds, so
    // the soft read would not be reached: the test pins the old one.)
    let full = |mut c: DetectorConfig| {
        c.segment.segmentation = super::Segmentation::Full;
        c
    };
    assert!(detect(&far_tilted_shot(id), full(DetectorConfig::default())).is_empty());
    let map = small_map(&[id, 5, 900, 3000]);
    let out = detect_output(&far_tilted_shot(id), full(debug_config()), Some(&map));
    assert_eq!(
        out.detections.iter().map(|d| d.id).collect::<Vec<_>>(),
        vec![id],
        "{:?}",
        out.rejected
    );
    // At half resolution it is found, with a map or without, and never
    // as another ID.
    let half = detect(&far_tilted_shot(id), DetectorConfig::default());
    assert!(half.iter().all(|d| d.id == id), "{half:?}");
    let out = far_tilted(&map, id);
    assert_eq!(
        out.detections.iter().map(|d| d.id).collect::<Vec<_>>(),
        vec![id]
    );
}

#[test]
fn a_near_miss_id_is_not_read_softly() {
    // The map holds IDs one and two cells from the marker's, not its own:
    // the soft read must not settle on either.
    let id = 0b1010_0110_1001;
    let out = far_tilted(&small_map(&[id ^ 0b1000, id ^ 0b0100_0001_0000]), id);
    assert!(out.detections.is_empty(), "{:?}", out.detections);
}

/// Dims the marker of a shot to `gain` of its light (in linear light) and
/// adds noise of `noise` gray levels to the LED-on frame.
fn dim(shot: &mut Shot, gain: f64, noise: f64, seed: u64) {
    let lin = |v: u8| 255.0 * (f64::from(v) / 255.0).powf(2.2);
    let encode = |l: f64| (255.0 * (l / 255.0).clamp(0.0, 1.0).powf(1.0 / 2.2)).round() as u8;
    let mut state = seed
        .wrapping_mul(2862933555777941757)
        .wrapping_add(3037000493);
    for (a, &b) in shot.on.iter_mut().zip(&shot.off) {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        let l = lin(b) + gain * (lin(*a) - lin(b)).max(0.0);
        *a = encode(l + noise * u * 12f64.sqrt());
    }
}

#[test]
fn an_occluded_marker_is_not_read_softly_as_a_sparse_id() {
    // A dim, glowing disc over all cells but the orientation cell: the map
    // holds ID 0 (the orientation cell alone), which the soft read must not
    // settle on.
    let shape = MarkerType::SMALL;
    let id = 0b1010_0110_1001;
    let mut shot = render(&shape, id, 0.2, 0.3, 1.0, (0.0, 0.0), 1.0, 9);
    let [tl, tr, br, bl] = shot.corners;
    let centre = Point2::from((tl.coords + tr.coords + br.coords + bl.coords) / 4.0);
    let radius = 0.33 * (br - tl).norm();
    for y in 0..shot.h {
        for x in 0..shot.w {
            let p = Point2::new(x as f64, y as f64);
            if (p - centre).norm() < radius {
                let i = y * shot.w + x;
                shot.on[i] = shot.off[i].saturating_add(12);
            }
        }
    }
    let out = detect_output(&shot, DetectorConfig::default(), Some(&small_map(&[id, 0])));
    assert!(
        out.detections.iter().all(|d| d.id == id),
        "{:?}",
        out.detections
    );
}

/// A prediction of the shot's one marker, `id`, with each corner moved by
/// `err` pixels (alternating directions).
fn predicted(shot: &Shot, shape: &MarkerType, id: u64, err: f64) -> Prediction {
    let offsets = [(1.0, -0.6), (-0.7, -1.0), (-1.0, 0.5), (0.6, 1.0)];
    let mut corners_px = shot.corners;
    for (c, (dx, dy)) in corners_px.iter_mut().zip(offsets) {
        c.x += err * dx;
        c.y += err * dy;
    }
    Prediction {
        id,
        shape: *shape,
        cells: shape.encode(id).unwrap(),
        corners_px,
    }
}

/// `find_predicted` on a shot, with the detector's rejections.
fn find(shot: &Shot, pred: &Prediction) -> (Vec<Detection>, Vec<Rejection>) {
    let mut d = Detector::new(debug_config());
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    let off = GrayFrame::packed(&shot.off, shot.w, shot.h).unwrap();
    d.detect(&on, &off).unwrap();
    let found = d
        .find_predicted(&on, &off, std::slice::from_ref(pred))
        .unwrap();
    let rejected = d
        .last_output()
        .rejected
        .iter()
        .filter(|r| matches!(r.reason, RejectReason::Guided { .. }))
        .cloned()
        .collect();
    (found, rejected)
}

/// A small marker so far and faint that neither a cell-by-cell nor a soft
/// read finds it: cells of about a pixel, a few gray levels.
fn faint_far_shot(id: u64, seed: u64) -> Shot {
    let mut shot = render(&MarkerType::SMALL, id, 0.4, 0.6, 3.2, (0.0, 0.0), 1.0, seed);
    dim(&mut shot, 0.08, 2.5, seed + 1);
    shot
}

#[test]
fn a_faint_marker_is_measured_where_a_fix_predicts_it() {
    let id = 0b1010_0110_1001;
    let shape = MarkerType::SMALL;
    let shot = faint_far_shot(id, 21);
    let map = small_map(&[id, 5, 900, 3000]);
    let out = detect_output(&shot, debug_config(), Some(&map));
    assert!(out.detections.is_empty(), "{:?}", out.detections);
    let (found, rejected) = find(&shot, &predicted(&shot, &shape, id, 0.6));
    assert_eq!(found.len(), 1, "{rejected:?}");
    let det = &found[0];
    assert!(det.guided);
    assert_eq!(det.id, id);
    for k in 0..4 {
        // The prediction was 0.7 px off; the fit is within three of its
        // own sigmas, which are those of a faint marker.
        let (e, sigma) = (
            (det.corners_px[k] - shot.corners[k]).norm(),
            det.corner_sigma_px[k],
        );
        assert!(
            e < 3.0 * sigma && e < 0.5,
            "corner {k} off by {e:.3} px, sigma {sigma:.3}"
        );
        assert!(sigma > 0.05 && sigma < 0.4, "{:?}", det.corner_sigma_px);
    }
}

#[test]
fn a_prediction_where_nothing_is_finds_nothing() {
    let id = 0b1010_0110_1001;
    let shape = MarkerType::SMALL;
    let mut shot = faint_far_shot(id, 22);
    let pred = predicted(&shot, &shape, id, 0.0);
    shot.on = shot.off.clone();
    let (found, rejected) = find(&shot, &pred);
    assert!(found.is_empty(), "{found:?}");
    assert_eq!(rejected.len(), 1);
}

#[test]
fn a_half_hidden_predicted_marker_is_dropped() {
    let id = 0b1010_0110_1001;
    let shape = MarkerType::SMALL;
    let mut shot = render(&shape, id, 0.4, 0.6, 2.5, (0.0, 0.0), 1.0, 23);
    let pred = predicted(&shot, &shape, id, 0.3);
    // A dark occluder over the right half.
    let [tl, tr, br, bl] = shot.corners;
    let mid = 0.25 * (tl.x + tr.x + br.x + bl.x);
    for y in 0..shot.h {
        for x in 0..shot.w {
            if x as f64 > mid {
                let i = y * shot.w + x;
                shot.on[i] = shot.off[i];
            }
        }
    }
    let (found, rejected) = find(&shot, &pred);
    assert!(found.is_empty(), "{found:?}");
    assert_eq!(rejected.len(), 1);
}

#[test]
fn a_lamp_beside_a_turned_predicted_marker_does_not_hide_it_but_one_over_it_does() {
    // Turned 45°, the marker leaves the corners of its box empty: a
    // saturated lamp there holds none of its light and must not refuse it.
    let id = 0b1010_0110_1001;
    let shape = MarkerType::SMALL;
    let mut shot = render(
        &shape,
        id,
        std::f64::consts::FRAC_PI_4,
        0.6,
        3.2,
        (0.0, 0.0),
        1.0,
        31,
    );
    dim(&mut shot, 0.08, 2.5, 32);
    let pred = predicted(&shot, &shape, id, 0.5);
    let (lo_x, lo_y) = shot
        .corners
        .iter()
        .fold((f64::MAX, f64::MAX), |(x, y), c| (x.min(c.x), y.min(c.y)));
    let lamp = |shot: &mut Shot, cx: f64, cy: f64| {
        for y in cy as usize - 1..=cy as usize + 1 {
            for x in cx as usize - 1..=cx as usize + 1 {
                shot.on[y * shot.w + x] = u8::MAX;
            }
        }
    };
    let mut beside = Shot {
        on: shot.on.clone(),
        off: shot.off.clone(),
        ..shot
    };
    lamp(&mut beside, lo_x, lo_y);
    let (found, rejected) = find(&beside, &pred);
    assert_eq!(found.len(), 1, "{rejected:?}");
    assert!(found[0].guided && found[0].id == id);
    let centre = shot
        .corners
        .iter()
        .fold(Point2::origin(), |s, c| s + c.coords / 4.0);
    let mut over = shot;
    lamp(&mut over, centre.x, centre.y);
    let (found, rejected) = find(&over, &pred);
    assert!(found.is_empty(), "{found:?}");
    assert!(
        rejected
            .iter()
            .any(|r| r.reason.to_string().contains("saturated")),
        "{rejected:?}"
    );
}

#[test]
fn the_guided_search_fits_at_most_its_bound() {
    let id = 0b1010_0110_1001;
    let shape = MarkerType::SMALL;
    let shot = faint_far_shot(id, 21);
    let pred = predicted(&shot, &shape, id, 0.6);
    let mut config = debug_config();
    config.guided.max_markers = 0;
    let mut d = Detector::new(config);
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    let off = GrayFrame::packed(&shot.off, shot.w, shot.h).unwrap();
    d.detect(&on, &off).unwrap();
    let found = d.find_predicted(&on, &off, &[pred.clone(), pred]).unwrap();
    assert!(found.is_empty());
    assert!(
        d.last_output()
            .rejected
            .iter()
            .all(|r| !matches!(r.reason, RejectReason::Guided { .. }))
    );
}

/// A small marker far away, brighter than [`faint_far_shot`]: its cells
/// still too small to read one by one at a distance, but bright enough for
/// the guided fit to tell its pattern.
fn dim_far_shot(id: u64, gain: f64, seed: u64) -> Shot {
    let mut shot = render(&MarkerType::SMALL, id, 0.4, 0.6, 3.2, (0.0, 0.0), 1.0, seed);
    dim(&mut shot, gain, 2.5, seed + 1);
    shot
}

#[test]
fn the_guided_fit_refuses_another_id_or_turn_where_the_signal_tells() {
    let id = 0b1010_0110_1001;
    let other_id = 0b0101_1001_0110;
    let shape = MarkerType::SMALL;
    for gain in [0.15, 0.25] {
        let shot = dim_far_shot(id, gain, 31);
        let right = predicted(&shot, &shape, id, 0.3);
        let (found, rejected) = find(&shot, &right);
        assert_eq!(found.len(), 1, "gain {gain}: {rejected:?}");
        let other = Prediction {
            id: other_id,
            cells: shape.encode(other_id).unwrap(),
            ..right.clone()
        };
        let (found, _) = find(&shot, &other);
        assert!(found.is_empty(), "gain {gain}: another ID accepted");
        let mut turned = right.clone();
        turned.corners_px.rotate_left(1);
        let (found, _) = find(&shot, &turned);
        assert!(found.is_empty(), "gain {gain}: a turned marker accepted");
    }
}

#[test]
fn lit_cells_where_the_map_has_none_fail_the_pattern_test() {
    // The marker in the image has every data cell set; the map says a
    // sparse ID is there: its blank cells are lit.
    let shape = MarkerType::SMALL;
    // Bright enough for the cells to count, too faint for the clutter test
    // (blank cells lit, but few pixels 4 sigmas off).
    let shot = dim_far_shot(4095, 0.15, 41);
    let sparse = Prediction {
        id: 1,
        cells: shape.encode(1).unwrap(),
        ..predicted(&shot, &shape, 4095, 0.3)
    };
    let (found, rejected) = find(&shot, &sparse);
    assert!(found.is_empty(), "{found:?}");
    assert!(
        matches!(
            rejected[0].reason,
            RejectReason::Guided {
                why: GuidedFailure::WrongPattern { .. },
                ..
            }
        ),
        "{rejected:?}"
    );
}

/// The shape the detector reads first for the shot's one candidate, as
/// an index into its configured shapes.
fn first_shape_read(shot: &Shot, config: DetectorConfig) -> usize {
    let mut d = Detector::new(config);
    let on = GrayFrame::packed(&shot.on, shot.w, shot.h).unwrap();
    let off = GrayFrame::packed(&shot.off, shot.w, shot.h).unwrap();
    d.detect(&on, &off).unwrap();
    let comps = d.components.components.clone();
    let [comp] = &comps[..] else {
        panic!("{} candidates", comps.len());
    };
    let (quad, thickness) = d.quad_of(comp, &on, true).unwrap();
    let lut = d.lut;
    let img = LinearDiff::new(on, off, &lut);
    let params = d.edge_params();
    let fit = d
        .edges
        .refine(&quad, thickness, &img, &d.lens, &params)
        .unwrap();
    let mut order = [0usize; read::MAX_SHAPES];
    d.decode_stage().0.shape_order(&fit, thickness, &mut order);
    order[0]
}

#[test]
fn the_shape_whose_frame_explains_the_ring_is_read_first() {
    // The thresholded ring looks wider than its frame (blur): a large
    // marker's thin frame must not pass for a small marker's.
    let config = DetectorConfig::default;
    let index = |s: &MarkerType| config().shapes.iter().position(|t| t == s).unwrap();
    for (shape, z) in [
        (MarkerType::LARGE, 1.2),
        (MarkerType::LARGE, 2.0),
        (MarkerType::SMALL, 0.8),
        (MarkerType::SMALL, 1.3),
    ] {
        for (yaw, seed) in [(0.2, 1), (1.1, 2)] {
            let shot = render(&shape, 40, yaw, 0.2, z, (0.0, 0.0), 1.0, seed);
            assert_eq!(
                first_shape_read(&shot, config()),
                index(&shape),
                "{shape:?} at {z} m, yaw {yaw}"
            );
        }
    }
}

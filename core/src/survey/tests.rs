use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::*;
use crate::map::{Floor, rotation_from_wxyz};
use crate::pose::testing::{Rng, camera_pose, observe};

const CEILING_M: f64 = 2.7;

/// A ceiling of `nx` x `ny` markers every 0.6 m, small and large
/// alternating (both grid 4: their size tells them apart), each off its
/// grid point by up to 4 cm and at any yaw.
fn ceiling(nx: usize, ny: usize, rng: &mut Rng) -> BuildingMap {
    let types = crate::pose::testing::marker_types();
    let down = rotation_from_wxyz([0.0, 1.0, 0.0, 0.0]);
    let mut markers = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let k = j * nx + i;
            let type_index = (i + j) % 2;
            let id = 100 + 37 * k as u64;
            let yaw =
                UnitQuaternion::from_euler_angles(0.0, 0.0, rng.uniform() * std::f64::consts::TAU);
            let jitter = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, 0.0) * 0.08;
            markers.push(PlacedMarker {
                id,
                type_index,
                floor_index: 0,
                floor_from_marker: Isometry3::from_parts(
                    Translation3::from(
                        Vector3::new(i as f64 * 0.6, j as f64 * 0.6, CEILING_M) + jitter,
                    ),
                    yaw * down,
                ),
                cells: types[type_index].shape.encode(id).expect("the ID fits"),
                uncertainty: None,
            });
        }
    }
    BuildingMap::new(
        "hall".into(),
        "Hall".into(),
        types,
        vec![Floor {
            id: "1F".into(),
            name: "1F".into(),
            ordinal: 0,
            elevation_m: 0.0,
            zones: Vec::new(),
        }],
        markers,
    )
}

/// A serpentine walk under the whole ceiling, a pair every 8 cm, the head
/// tilted by up to 10 degrees.
fn walk(
    truth: &BuildingMap,
    camera: &CameraModel,
    rng: &mut Rng,
    noise_px: f64,
) -> Vec<SurveyFrame> {
    let (max_x, max_y) = truth.markers.iter().fold((0.0f64, 0.0f64), |(x, y), m| {
        let t = m.floor_from_marker.translation.vector;
        (x.max(t.x), y.max(t.y))
    });
    let mut frames = Vec::new();
    let mut y = 0.0;
    let mut forward = true;
    while y <= max_y + 1e-9 {
        let mut x = 0.0;
        while x <= max_x + 1e-9 {
            let px = if forward { x } else { max_x - x };
            let tilt = [rng.uniform() * 20.0 - 10.0, rng.uniform() * 20.0 - 10.0];
            let pose = camera_pose([px, y, 1.5], [tilt[0], tilt[1], rng.uniform() * 360.0]);
            frames.push(SurveyFrame {
                stem: format!("{:06}", frames.len()),
                detections: observe(truth, camera, 0, &pose, noise_px, noise_px, rng),
            });
            x += 0.08;
        }
        y += 0.6;
        forward = !forward;
    }
    frames
}

/// The start map: the truth's types and floors and the three anchors.
fn start_of(truth: &BuildingMap, anchors: &[u64]) -> BuildingMap {
    BuildingMap::new(
        truth.building.clone(),
        truth.name.clone(),
        truth.marker_types.clone(),
        truth.floors.clone(),
        truth
            .markers
            .iter()
            .filter(|m| anchors.contains(&m.id))
            .cloned()
            .collect(),
    )
}

fn errors(survey: &Survey, truth: &BuildingMap) -> (f64, f64, f64) {
    let (mut sum, mut max, mut rot_max) = (0.0, 0.0f64, 0.0f64);
    for m in &survey.markers {
        let t = truth.marker(m.marker.id).expect("a true marker");
        let d = (m.marker.floor_from_marker.translation.vector
            - t.floor_from_marker.translation.vector)
            .norm();
        sum += d;
        max = max.max(d);
        rot_max = rot_max.max(
            m.marker
                .floor_from_marker
                .rotation
                .angle_to(&t.floor_from_marker.rotation),
        );
    }
    (sum / survey.markers.len() as f64, max, rot_max)
}

#[test]
fn a_walk_surveys_every_marker_from_three_anchors() {
    let mut rng = Rng::new(7);
    let truth = ceiling(8, 5, &mut rng);
    let camera = CameraModel::reference();
    let frames = walk(&truth, &camera, &mut rng, 0.05);
    let anchors = [
        truth.markers[0].id,
        truth.markers[1].id,
        truth.markers[8].id,
    ];
    let start = start_of(&truth, &anchors);
    // These cells carry no bias, so they add to what the corners say: at
    // the detector's sigmas the survey is closer than with the corners
    // alone, which hold it within the targets still.
    let corners = SurveyConfig {
        cell_sigma_factor: None,
        ..SurveyConfig::default()
    };
    let corners_only =
        survey(&start, &camera, &frames, &anchors, &corners).expect("a survey from the corners");
    let (mean, max, rot_max) = errors(&corners_only, &truth);
    assert!(
        mean < 1e-3 && max < 3e-3 && rot_max.to_degrees() < 0.1,
        "corners only: mean {mean} m, max {max} m, {} deg",
        rot_max.to_degrees()
    );
    let config = SurveyConfig {
        cell_sigma_factor: Some(1.0),
        ..SurveyConfig::default()
    };
    let survey = survey(&start, &camera, &frames, &anchors, &config).expect("a survey");
    assert!(errors(&survey, &truth).0 < mean, "the cells add nothing");
    assert_eq!(
        survey.markers.len(),
        truth.markers.len(),
        "every marker placed"
    );
    for m in &survey.markers {
        let t = truth.marker(m.marker.id).unwrap();
        assert_eq!(
            m.marker.type_index, t.type_index,
            "marker {} took the wrong size",
            t.id
        );
    }
    let (mean, max, rot_max) = errors(&survey, &truth);
    assert!(mean < 0.5e-3, "mean error {mean} m");
    assert!(max < 2e-3, "max error {max} m");
    assert!(
        rot_max.to_degrees() < 0.1,
        "rotation error {} deg",
        rot_max.to_degrees()
    );
    // The uncertainty is of the size of the errors (a sigma within a
    // factor of a few of the error spread).
    let sigma_mean: f64 = survey
        .markers
        .iter()
        .filter(|m| !m.anchor)
        .map(|m| {
            m.position_sigma_m()
                .iter()
                .map(|s| s * s)
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / (survey.markers.len() - 3) as f64;
    assert!(
        sigma_mean > mean / 5.0 && sigma_mean < mean * 5.0,
        "sigma {sigma_mean} against error {mean}"
    );
    assert!(survey.duplicates.is_empty());
    assert!(survey.unplaced.is_empty());
}

/// Moves every corner of `frames` outwards from its marker's image centre
/// by `centre + growth * (r / half diagonal)^2` pixels: the detector's edge
/// bias, which grows towards the image's edge.
fn with_corner_bias(frames: &mut [SurveyFrame], camera: &CameraModel, centre: f64, growth: f64) {
    let half = 0.5 * f64::from(camera.width).hypot(f64::from(camera.height));
    for d in frames.iter_mut().flat_map(|f| f.detections.iter_mut()) {
        let mid = d
            .corners_px
            .iter()
            .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
            / 4.0;
        for p in &mut d.corners_px {
            let r2 = ((p.x - camera.cx).powi(2) + (p.y - camera.cy).powi(2)) / (half * half);
            let out = (p.coords - mid).normalize();
            *p += out * (centre + growth * r2);
        }
    }
}

#[test]
fn a_corner_bias_is_estimated_and_a_flat_ceiling_held_flat() {
    let mut rng = Rng::new(11);
    let truth = ceiling(12, 5, &mut rng);
    let camera = CameraModel::reference();
    let mut frames = walk(&truth, &camera, &mut rng, 0.05);
    with_corner_bias(&mut frames, &camera, 0.01, 0.08);
    // Anchors in one corner: the far end depends on everything between.
    let anchors = [
        truth.markers[0].id,
        truth.markers[1].id,
        truth.markers[12].id,
    ];
    let start = start_of(&truth, &anchors);
    let plain = SurveyConfig {
        estimate_corner_bias: false,
        ..SurveyConfig::default()
    };
    let unmodelled = survey(&start, &camera, &frames, &anchors, &plain).expect("a survey");
    let (unmodelled_mean, ..) = errors(&unmodelled, &truth);
    let survey =
        survey(&start, &camera, &frames, &anchors, &SurveyConfig::default()).expect("a survey");
    let (mean, max, _) = errors(&survey, &truth);
    assert_eq!(
        survey.corner_bias_px.len(),
        2,
        "{:?}",
        survey.corner_bias_px
    );
    for b in &survey.corner_bias_px {
        let [c, r2, r4] = b.expect("the type's bias estimated");
        // The estimated profile follows the injected one across the image.
        for rho2 in [0.0, 0.25, 0.5, 0.75] {
            let (got, want) = (c + rho2 * (r2 + r4 * rho2), 0.01 + 0.08 * rho2);
            assert!(
                (got - want).abs() < 0.01,
                "bias {got} px at rho^2 {rho2}, injected {want}"
            );
        }
    }
    assert!(
        mean < unmodelled_mean / 2.0,
        "mean {mean} m, unmodelled {unmodelled_mean} m"
    );
    assert!(max < 2e-3, "max error {max} m");
    // The ceiling prior holds every marker at the anchors' height.
    let flat = SurveyConfig {
        ceiling_plane: Some(CeilingPrior {
            sigma_m: 1e-3,
            sigma_rad: 0.5f64.to_radians(),
        }),
        ..SurveyConfig::default()
    };
    let held = super::survey(&start, &camera, &frames, &anchors, &flat).expect("a survey");
    let dz = held
        .markers
        .iter()
        .map(|m| (m.marker.floor_from_marker.translation.z - CEILING_M).abs())
        .fold(0.0, f64::max);
    assert!(dz < 1e-3, "height off the plane {dz} m");
    let (held_mean, ..) = errors(&held, &truth);
    assert!(held_mean <= mean * 1.2, "held {held_mean} m, free {mean} m");
}

#[test]
fn a_moved_marker_of_the_start_map_is_re_estimated_and_listed() {
    let mut rng = Rng::new(8);
    let truth = ceiling(6, 4, &mut rng);
    let camera = CameraModel::reference();
    let frames = walk(&truth, &camera, &mut rng, 0.05);
    let anchors = [
        truth.markers[0].id,
        truth.markers[1].id,
        truth.markers[6].id,
    ];
    // The current map holds every marker; one of them has since moved 5 cm.
    let moved = truth.markers[14].id;
    let current =
        crate::pose::testing::with_marker_moved(&truth, moved, Vector3::new(0.05, 0.0, 0.0));
    let config = SurveyConfig::default();
    let survey = survey(&current, &camera, &frames, &anchors, &config).expect("a survey");
    let listed = survey.moved(&config);
    assert_eq!(listed.len(), 1, "{listed:?}");
    assert_eq!(listed[0].0, moved);
    assert!((listed[0].1 - 0.05).abs() < 2e-3, "{listed:?}");
    let (_, max, _) = errors(&survey, &truth);
    assert!(max < 2e-3, "max error {max} m");
}

#[test]
fn an_id_in_two_places_is_reported() {
    let mut rng = Rng::new(9);
    let truth = ceiling(6, 4, &mut rng);
    // A second copy of marker 5's ID, 2 m away: two stickers printed alike.
    let mut copy = truth.markers[5].clone();
    copy.floor_from_marker.translation.vector += Vector3::new(0.3, 1.5, 0.0);
    let copy_id = copy.id;
    let camera = CameraModel::reference();
    let mut with_copy = truth.clone();
    with_copy.markers.push(copy);
    let frames = walk(&with_copy, &camera, &mut rng, 0.05);
    let anchors = [
        truth.markers[0].id,
        truth.markers[1].id,
        truth.markers[6].id,
    ];
    let start = start_of(&truth, &anchors);
    let survey =
        survey(&start, &camera, &frames, &anchors, &SurveyConfig::default()).expect("a survey");
    assert_eq!(survey.duplicates.len(), 1, "{:?}", survey.duplicates);
    assert_eq!(survey.duplicates[0].id, copy_id);
}

#[test]
fn anchors_must_be_three_and_known() {
    let mut rng = Rng::new(1);
    let truth = ceiling(3, 3, &mut rng);
    let camera = CameraModel::reference();
    let ids: Vec<u64> = truth.markers.iter().map(|m| m.id).collect();
    let start = start_of(&truth, &ids[..3]);
    let config = SurveyConfig::default();
    assert_eq!(
        survey(&start, &camera, &[], &ids[..2], &config),
        Err(SurveyError::TooFewAnchors(2))
    );
    assert_eq!(
        survey(&start, &camera, &[], &[ids[0], ids[1], ids[5]], &config),
        Err(SurveyError::AnchorNotInMap(ids[5]))
    );
    assert_eq!(
        survey(&start, &camera, &[], &ids[..3], &config),
        Err(SurveyError::NoAnchoredFrame)
    );
}

//! The truth lists exactly the markers fully inside the image, with the
//! pose conventions of FORMATS.md §1 and §6.

use nalgebra::{Point2, Point3, Vector3};
use retroloc_core::map::rotation_from_wxyz;
use retroloc_sim::Scene;

use crate::support::{linear, single_marker_scene};

#[test]
fn truth_lists_exactly_the_markers_fully_inside_the_image() {
    for (name, indices) in [
        ("paper", [0usize, 25, 50, 99]),
        ("two-floor", [0, 1, 2, 3]),
        ("hostile", [2, 3, 4, 5]),
    ] {
        let scene = Scene::builtin(name).unwrap();
        for index in indices {
            let pose = scene.pose(index, 5).unwrap();
            let camera_from_floor = pose.floor_from_camera.inverse();
            let eye = Point3::from(pose.floor_from_camera.translation.vector);
            let expected: Vec<u64> = scene
                .map
                .markers
                .iter()
                .filter(|m| m.floor_index == pose.floor_index)
                .filter(|m| {
                    let n = m.floor_from_marker.rotation * Vector3::z();
                    n.dot(&(eye - Point3::from(m.floor_from_marker.translation.vector))) > 0.0
                })
                .filter(|m| {
                    scene.map.corners_floor(m).iter().all(|c| {
                        let p = camera_from_floor * c;
                        p.z > 0.0
                            && scene.camera.project(&p.coords).is_some_and(|px| {
                                px.x >= -0.5 && px.y >= -0.5 && px.x < 639.5 && px.y < 479.5
                            })
                    })
                })
                .map(|m| m.id)
                .collect();
            let truth = retroloc_sim::truth::markers_in_view(&scene, &pose);
            let listed: Vec<u64> = truth.full.iter().map(|v| v.id).collect();
            assert_eq!(listed, expected, "{name} frame {index}");
            assert!(!listed.is_empty(), "{name} frame {index}: nothing in view");
            // Partly visible ones are neither.
            for id in &truth.partial {
                assert!(!listed.contains(id));
            }
            // Markers of other floors never appear.
            for id in &listed {
                assert_eq!(scene.map.marker(*id).unwrap().floor_index, pose.floor_index);
            }
        }
    }
}

#[test]
fn occluded_markers_leave_the_truth_and_lose_light() {
    let scene = Scene::builtin("hostile").unwrap();
    let mut occluded_seen = 0;
    for index in 0..12 {
        let pair = scene.render_pair(index, 11).unwrap();
        let t = &pair.truth;
        for id in &t.occluded {
            assert!(t.markers.iter().all(|m| m.id != *id));
            occluded_seen += 1;
        }
        assert!(
            t.off_position_m.is_some(),
            "hostile frames move between exposures"
        );
        let moved = pair
            .pose_on
            .floor_from_camera
            .rotation
            .angle_to(&pair.pose_off.floor_from_camera.rotation);
        let px = moved * scene.camera.fx;
        assert!((0.99..=3.01).contains(&px), "motion {px} px");
    }
    assert!(
        occluded_seen >= 3,
        "only {occluded_seen} occluded markers in 12 hostile frames"
    );
}

/// The hostile-views scene's head turns 1–2° and travels 1–2 cm between
/// the two exposures.
#[test]
fn the_hostile_views_head_turns_and_travels_between_the_exposures() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/hostile-views.json");
    let scene = Scene::load(path).unwrap();
    for index in 0..4 {
        let pair = scene.render_pair(index, 5).unwrap();
        let (on, off) = (
            &pair.pose_on.floor_from_camera,
            &pair.pose_off.floor_from_camera,
        );
        let px = on.rotation.angle_to(&off.rotation) * scene.camera.fx;
        assert!((6.69..=13.41).contains(&px), "turn {px} px");
        // The travel is across the optical axis, after the turn.
        let step = (off.translation.vector - on.translation.vector).norm();
        assert!((0.0099..=0.0201).contains(&step), "travel {step} m");
        assert!(pair.truth.off_position_m.is_some());
    }
}

#[test]
fn camera_pose_follows_formats() {
    // Identity = looking up, image x along floor x, image y along floor y:
    // a marker at +x of the camera is right of the centre, at +y below it.
    let scene = single_marker_scene("small", 0.0, 1.5, None);
    let pair = scene.render_pair(0, 1).unwrap();
    assert_eq!(pair.truth.rotation_wxyz, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(pair.truth.position_m, [0.0, 0.0, 1.5]);
    let c = pair.truth.markers[0].corners_px;
    // Top-left corner (-e/2, +e/2) of a downward marker is floor (-0.08, -0.08).
    let expected = |x: f64, y: f64| Point2::new(319.5 + 382.0 * x / 1.2, 239.5 + 382.0 * y / 1.2);
    let tl = expected(-0.08, -0.08);
    assert!(
        (c[0][0] - tl.x).abs() < 1e-9 && (c[0][1] - tl.y).abs() < 1e-9,
        "{c:?}"
    );
    let br = expected(0.08, 0.08);
    assert!((c[2][0] - br.x).abs() < 1e-9 && (c[2][1] - br.y).abs() < 1e-9);
    // The camera's z axis points up.
    let r = rotation_from_wxyz(pair.truth.rotation_wxyz);
    assert!(((r * Vector3::z()).z - 1.0).abs() < 1e-12);
    // The paper camera walks up the y axis, 1.2 m under the ceiling.
    let paper = Scene::builtin("paper").unwrap();
    let first = paper.pose(0, 0).unwrap().floor_from_camera;
    let last = paper.pose(99, 0).unwrap().floor_from_camera;
    assert!((first.translation.y - 0.20).abs() < 1e-9 && (last.translation.y - 3.00).abs() < 1e-9);
    for i in 0..100 {
        let p = paper.pose(i, 0).unwrap().floor_from_camera;
        assert!((p.translation.z - 1.5).abs() < 0.02 && (p.translation.x - 0.6).abs() < 0.02);
        let up = p.rotation * Vector3::z();
        assert!(
            up.z > (8.0f64).to_radians().cos(),
            "frame {i} tilts too far"
        );
    }
}

#[test]
fn the_off_frame_has_no_markers_and_the_on_frame_does() {
    let scene = single_marker_scene("large", 0.0, 1.5, None);
    let pair = scene.render_pair(0, 1).unwrap();
    let gamma = scene.conditions.sensor.gamma;
    // Left frame bar, centre row.
    let u = (319.5 - 0.135 * 382.0 / 1.2f64).round() as i64;
    let on = linear(&pair, &pair.on, gamma, u, 240);
    let off = linear(&pair, &pair.off, gamma, u, 240);
    let beside = linear(&pair, &pair.off, gamma, u - 6, 240);
    assert!(on - off > 0.4, "{on} {off}");
    assert!(
        (off - beside).abs() < 0.005,
        "the film is invisible without the LEDs"
    );
}

//! The survey scenes: a person walks a serpentine path under a whole floor
//! (`survey`: 20 × 12 m, 416 markers of both sizes at any yaw, placed off
//! their grid by up to 10 cm), the walk a `retroloc survey` would be fed,
//! with ground truth for every marker (the scene's map) and every camera
//! pose (each pair's truth); `survey-hostile` is the same walk under sun,
//! saturating lamps, flicker and occlusion; `survey-check` is an
//! independent walk under the same ceiling (random poses over the whole
//! floor), to locate with a surveyed map against the true one.

use std::collections::BTreeMap;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retroloc_core::ids::choose_far_apart;
use retroloc_core::map::wxyz_from_rotation;
use retroloc_proto::MapFile;
use retroloc_proto::figures::round_decimals;
use retroloc_proto::map::{FloorFile, MarkerFile};

use crate::conditions::{Ambient, Conditions, Lamp, Motion, SunPatch};
use crate::scene::{SceneFile, ceiling_rotation_wxyz};
use crate::scenes::hostile_conditions;
use crate::trajectory::{Area, PoseKey, PoseList, RandomPoses, Trajectory};

/// The floor, metres along x and y.
pub const FLOOR_M: [f64; 2] = [20.0, 12.0];
/// Ceiling height, metres.
pub const CEILING_M: f64 = 2.8;
/// Marker grid pitch, metres (26 × 16 markers).
const PITCH_M: f64 = 0.8;
/// Distance between the serpentine's lanes, metres.
const LANE_M: f64 = 0.8;
/// Distance walked between two frames, metres (1.2 m/s at 15 pairs/s).
const STEP_M: f64 = 0.08;

/// The ceiling: markers every [`PITCH_M`], large and small alternating,
/// each off its grid point by up to 5 cm either way and turned by any yaw;
/// IDs two cells apart in every rotation (grid 4 holds 234 at three).
fn ceiling(rng: &mut ChaCha8Rng) -> Vec<MarkerFile> {
    let (nx, ny) = (
        (FLOOR_M[0] / PITCH_M) as usize + 1,
        (FLOOR_M[1] / PITCH_M) as usize + 1,
    );
    let ids = choose_far_apart(4, nx * ny, 2, u64::MAX).unwrap_or_default();
    let mut markers = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let Some(&id) = ids.get(markers.len()) else {
                continue;
            };
            let mut jitter = || (rng.random::<f64>() - 0.5) * 0.1;
            let (x, y) = (i as f64 * PITCH_M + jitter(), j as f64 * PITCH_M + jitter());
            let yaw = rng.random::<f64>() * std::f64::consts::TAU;
            markers.push(MarkerFile {
                id,
                marker_type: if (i + j) % 2 == 0 { "large" } else { "small" }.to_string(),
                position_m: [x, y, CEILING_M].map(|v| round_decimals(v, 6)),
                rotation_wxyz: ceiling_rotation_wxyz(yaw).map(|v| round_decimals(v, 9)),
                uncertainty: None,
            });
        }
    }
    markers
}

/// The serpentine walk: lanes along x every [`LANE_M`], turning at the
/// walls, a frame every [`STEP_M`], the head at 1.6 m swaying, bobbing and
/// tilting a few degrees, looking where it goes.
fn serpentine(rng: &mut ChaCha8Rng) -> Vec<PoseKey> {
    let lanes = (FLOOR_M[1] / LANE_M) as usize + 1;
    let (x0, x1) = (0.2, FLOOR_M[0] - 0.2);
    let mut poses = Vec::new();
    let mut walked = 0.0f64;
    for lane in 0..lanes {
        let y = (lane as f64 * LANE_M).clamp(0.2, FLOOR_M[1] - 0.2);
        let forward = lane % 2 == 0;
        let steps = ((x1 - x0) / STEP_M) as usize;
        for s in 0..=steps {
            let along = s as f64 * STEP_M;
            let x = if forward { x0 + along } else { x1 - along };
            walked += STEP_M;
            // The gait: a cycle every 1.2 m, sway once, bob twice a cycle.
            let phase = walked / 1.2 * std::f64::consts::TAU;
            let sway = 0.02 * phase.sin();
            let bob = 0.015 * (2.0 * phase).sin();
            let heading = if forward { 0.0 } else { std::f64::consts::PI };
            let tilt = |rng: &mut ChaCha8Rng| (rng.random::<f64>() - 0.5) * 8f64.to_radians();
            let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading + tilt(rng))
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt(rng))
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt(rng));
            // Written as the file form keeps them: micrometres, and 1e-9 of
            // a quaternion (so the scene reads back from its file exactly).
            poses.push(PoseKey {
                floor: "1F".to_string(),
                position_m: [x, y + sway, 1.6 + bob].map(|v| round_decimals(v, 6)),
                rotation_wxyz: wxyz_from_rotation(&q).map(|v| round_decimals(v, 9)),
            });
        }
    }
    poses
}

/// The survey floor in office light, or `hostile`.
pub fn survey(hostile: bool) -> SceneFile {
    // A fixed stream, so the built-in scene is the same in every run.
    let mut rng = ChaCha8Rng::seed_from_u64(0x0501_27E1);
    let markers = ceiling(&mut rng);
    let poses = serpentine(&mut rng);
    let lamp = |x, y, level| Lamp {
        floor: None,
        centre_m: [x, y],
        radius_m: 0.15,
        level,
        rim_m: 0.02,
    };
    // Lamps between the markers, every 4 m.
    let lamps: Vec<Lamp> = (0..5)
        .flat_map(|i| (0..3).map(move |j| (2.0 + 4.0 * f64::from(i), 2.0 + 4.0 * f64::from(j))))
        .map(|(x, y)| lamp(x + 0.4, y + 0.4, if hostile { 5.0 } else { 0.4 }))
        .collect();
    let conditions = if hostile {
        hostile_conditions(
            Ambient {
                level: 0.08,
                flicker: 0.15,
                sun: vec![
                    SunPatch {
                        floor: None,
                        centre_m: [18.0, 6.0],
                        radius_m: 2.5,
                        level: 0.55,
                    },
                    SunPatch {
                        floor: None,
                        centre_m: [5.0, 11.0],
                        radius_m: 1.5,
                        level: 0.3,
                    },
                ],
                lamps,
                lamp_flicker: 0.35,
            },
            0.3,
        )
    } else {
        Conditions {
            ambient: Ambient {
                level: 0.04,
                flicker: 0.05,
                sun: Vec::new(),
                lamps,
                lamp_flicker: 0.1,
            },
            motion: Motion {
                min_px: 0.0,
                max_px: 1.0,
                ..Motion::default()
            },
            ..Conditions::default()
        }
    };
    let name = if hostile { "survey-hostile" } else { "survey" };
    SceneFile {
        name: name.to_string(),
        map: MapFile {
            building: "survey-floor".to_string(),
            name: "A floor to survey".to_string(),
            marker_types: super::scenes::marker_types(),
            floors: vec![FloorFile {
                id: "1F".to_string(),
                name: "Open-plan floor".to_string(),
                ordinal: 0,
                elevation_m: 0.0,
                markers,
                zones: Vec::new(),
            }],
            anchor: None,
        },
        camera: Some(retroloc_proto::CameraFile::from_model(
            &retroloc_core::CameraModel::reference(),
        )),
        ceilings_m: BTreeMap::from([("1F".to_string(), CEILING_M)]),
        trajectory: Trajectory::Poses(PoseList { poses }),
        conditions,
    }
}

/// The survey floor in office light seen from random poses anywhere on it
/// (400 by default, height 1.4–1.8 m, tilt up to 15°): a walk independent
/// of the survey's.
pub fn survey_check() -> SceneFile {
    let mut scene = survey(false);
    scene.name = "survey-check".to_string();
    scene.trajectory = Trajectory::Random(RandomPoses {
        areas: vec![Area {
            floor: "1F".to_string(),
            x_m: [0.5, FLOOR_M[0] - 0.5],
            y_m: [0.5, FLOOR_M[1] - 0.5],
        }],
        height_m: [1.4, 1.8],
        max_tilt_deg: 15.0,
        frames: 400,
    });
    scene
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;
    use nalgebra::{Isometry3, Translation3};
    use retroloc_core::health::expected_unseen;
    use retroloc_core::map::rotation_from_wxyz;
    use std::collections::HashMap;

    #[test]
    fn the_walk_passes_under_every_one_of_several_hundred_markers_of_both_sizes() {
        let scene = Scene::from_file(&survey(false), "survey").unwrap();
        let map = &scene.map;
        assert!(map.markers.len() >= 400, "{}", map.markers.len());
        let large = map.markers.iter().filter(|m| m.type_index == 0).count();
        assert!(large > 150 && map.markers.len() - large > 150);
        let Trajectory::Poses(list) = &scene.trajectory else {
            panic!("a pose list");
        };
        assert!(list.poses.len() > 2500, "{}", list.poses.len());
        let mut seen: HashMap<u64, usize> = HashMap::new();
        for p in &list.poses {
            let [x, y, z] = p.position_m;
            let pose = Isometry3::from_parts(
                Translation3::new(x, y, z),
                rotation_from_wxyz(p.rotation_wxyz),
            );
            for id in expected_unseen(map, &scene.camera, 0, &pose, &[]) {
                *seen.entry(id).or_default() += 1;
            }
        }
        let mut counts: Vec<(usize, u64, [f64; 3], usize)> = map
            .markers
            .iter()
            .map(|m| {
                let t = m.floor_from_marker.translation.vector;
                (
                    seen.get(&m.id).copied().unwrap_or(0),
                    m.id,
                    [t.x, t.y, t.z],
                    m.type_index,
                )
            })
            .collect();
        counts.sort_by_key(|c| c.0);
        eprintln!("least read: {:?}", &counts[..8]);
        let fewest = counts.first().map(|c| c.0);
        assert!(
            fewest >= Some(5),
            "a marker read from {fewest:?} poses only"
        );
    }

    #[test]
    fn a_hostile_pair_renders_with_its_truth() {
        let scene = Scene::from_file(&survey(true), "survey-hostile").unwrap();
        let Trajectory::Poses(list) = &scene.trajectory else {
            panic!("a pose list");
        };
        // The first pose under the lamp at (6.4, 6.4).
        let under = list
            .poses
            .iter()
            .position(|p| {
                (p.position_m[0] - 6.4).abs() < 0.1 && (p.position_m[1] - 6.4).abs() < 0.3
            })
            .expect("the walk passes under the lamp");
        let pair = scene.render_pair(under, 1).unwrap();
        assert!(pair.truth.markers.len() >= 2, "{:?}", pair.truth.in_view);
        assert!(pair.on.contains(&255), "a lamp saturates");
    }
}

//! The built-in scenes: `paper` (the reference experiment), `two-floor`
//! (random poses in a two-storey building), `hostile` (the paper's
//! ceiling under sun, saturating lamps, flicker, motion and occlusion) and
//! the survey walks of [`crate::survey`].

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retroloc_core::ids::choose_far_apart;
use retroloc_proto::map::{FloorFile, MarkerFile, MarkerTypeFile, ZoneFile};
use retroloc_proto::{CameraFile, MapFile};

use crate::conditions::{Ambient, Conditions, Lamp, Motion, Occlusion, Sensor, SunPatch};
use crate::scene::{Scene, SceneFile, ceiling_rotation_wxyz};
use crate::trajectory::{Area, RandomPoses, Trajectory, Walk};

/// Names of the built-in scenes.
pub const NAMES: &[&str] = &[
    "paper",
    "two-floor",
    "hostile",
    "survey",
    "survey-hostile",
    "survey-check",
];

/// A built-in scene by name.
pub fn builtin(name: &str) -> Option<Scene> {
    let file = builtin_file(name)?;
    Scene::from_file(&file, &format!("builtin:{name}")).ok()
}

/// The file form of a built-in scene by name.
pub fn builtin_file(name: &str) -> Option<SceneFile> {
    match name {
        "paper" => Some(paper()),
        "two-floor" => Some(two_floor()),
        "hostile" => Some(hostile()),
        "survey" => Some(crate::survey::survey(false)),
        "survey-hostile" => Some(crate::survey::survey(true)),
        "survey-check" => Some(crate::survey::survey_check()),
        _ => None,
    }
}

pub(crate) fn marker_types() -> BTreeMap<String, MarkerTypeFile> {
    let t = |edge_m, cell_m| MarkerTypeFile {
        edge_m,
        frame_m: 0.01,
        grid: 4,
        cell_m,
    };
    BTreeMap::from([
        ("small".to_string(), t(0.16, 0.01)),
        ("large".to_string(), t(0.28, 0.02)),
    ])
}

/// IDs far apart (distance 3 in every rotation), `count` of them.
fn far_ids(count: usize) -> Vec<u64> {
    choose_far_apart(4, count, 3, u64::MAX).unwrap_or_default()
}

/// The reference experiment's ceiling: columns x = 0, 0.52, 1.04 m, rows
/// y = 0 to 3.00 m every 0.30 m, at z = 2.70 m, facing down, large and
/// small alternating like a chequerboard.
fn paper_map(building: &str, name: &str) -> MapFile {
    let columns = [0.0, 0.52, 1.04];
    let rows = 11;
    let ids = far_ids(columns.len() * rows);
    let mut markers = Vec::new();
    for r in 0..rows {
        for (c, &x) in columns.iter().enumerate() {
            let Some(&id) = ids.get(markers.len()) else {
                continue;
            };
            markers.push(MarkerFile {
                id,
                marker_type: if (r + c) % 2 == 0 { "large" } else { "small" }.to_string(),
                position_m: [x, 0.30 * r as f64, 2.70],
                rotation_wxyz: [0.0, 1.0, 0.0, 0.0],
                uncertainty: None,
            });
        }
    }
    MapFile {
        building: building.to_string(),
        name: name.to_string(),
        marker_types: marker_types(),
        floors: vec![FloorFile {
            id: "1F".to_string(),
            name: "First floor".to_string(),
            ordinal: 0,
            elevation_m: 0.0,
            markers,
            zones: vec![ZoneFile {
                id: "corridor".to_string(),
                name: "Corridor".to_string(),
                polygon_m: vec![[-0.5, -0.5], [1.6, -0.5], [1.6, 3.5], [-0.5, 3.5]],
            }],
        }],
        anchor: None,
    }
}

/// The paper's walk: 1.20 m below the ceiling, from (0.60, 0.20) to
/// (0.60, 3.00), with the given head motion.
fn paper_walk(sway_m: f64, bob_m: f64, tilt_deg: f64, yaw_deg: f64) -> Trajectory {
    Trajectory::Walk(Walk {
        floor: "1F".to_string(),
        from_m: [0.60, 0.20, 1.50],
        to_m: [0.60, 3.00, 1.50],
        frames: 100,
        heading_deg: 0.0,
        stride_m: 1.2,
        sway_m,
        bob_m,
        surge_m: 0.0,
        tilt_deg,
        yaw_deg,
    })
}

fn reference_camera() -> Option<CameraFile> {
    Some(CameraFile::from_model(
        &retroloc_core::CameraModel::reference(),
    ))
}

fn paper() -> SceneFile {
    SceneFile {
        name: "paper".to_string(),
        map: paper_map("paper-lab", "Reference experiment"),
        camera: reference_camera(),
        ceilings_m: BTreeMap::from([("1F".to_string(), 2.70)]),
        trajectory: paper_walk(0.015, 0.012, 3.0, 4.0),
        conditions: Conditions {
            ambient: Ambient {
                level: 0.03,
                flicker: 0.02,
                // Daylight from a window beyond x = 2 m.
                sun: vec![SunPatch {
                    floor: None,
                    centre_m: [2.6, 1.5],
                    radius_m: 1.2,
                    level: 0.05,
                }],
                lamps: Vec::new(),
                lamp_flicker: 0.0,
            },
            // A walking wearer turns a little between the two exposures.
            motion: Motion {
                min_px: 0.0,
                max_px: 0.5,
                ..Motion::default()
            },
            ..Conditions::default()
        },
    }
}

/// Hostile light's sensor and motion under `ambient`: a noisier sensor
/// (1500 e full scale, 14 e read noise, blur 0.7 px), 1–3 px of motion
/// between the exposures, and up to two occluders in `occluded_share` of
/// the frames.
pub(crate) fn hostile_conditions(ambient: Ambient, occluded_share: f64) -> Conditions {
    Conditions {
        ambient,
        sensor: Sensor {
            full_well_e: 1500.0,
            read_noise_e: 14.0,
            blur_sigma_px: 0.7,
            ..Sensor::default()
        },
        motion: Motion {
            min_px: 1.0,
            max_px: 3.0,
            ..Motion::default()
        },
        occlusion: Occlusion {
            probability: occluded_share,
            max_count: 2,
            ..Occlusion::default()
        },
        ..Conditions::default()
    }
}

fn hostile() -> SceneFile {
    let lamp = |x, y, radius_m, level| Lamp {
        floor: None,
        centre_m: [x, y],
        radius_m,
        level,
        rim_m: 0.02,
    };
    SceneFile {
        name: "hostile".to_string(),
        map: paper_map("hostile-lab", "Reference ceiling, hostile light"),
        camera: reference_camera(),
        ceilings_m: BTreeMap::from([("1F".to_string(), 2.70)]),
        trajectory: paper_walk(0.03, 0.02, 6.0, 10.0),
        conditions: hostile_conditions(
            Ambient {
                level: 0.08,
                flicker: 0.15,
                sun: vec![
                    SunPatch {
                        floor: None,
                        centre_m: [1.3, 1.0],
                        radius_m: 0.5,
                        level: 0.55,
                    },
                    SunPatch {
                        floor: None,
                        centre_m: [-0.3, 2.4],
                        radius_m: 0.8,
                        level: 0.25,
                    },
                ],
                // Halogen lamps (strong in the infrared) between the markers:
                // they saturate both frames.
                lamps: vec![
                    lamp(0.26, 0.75, 0.12, 5.0),
                    lamp(0.78, 1.65, 0.10, 4.0),
                    lamp(0.26, 2.55, 0.15, 6.0),
                    lamp(1.30, 2.10, 0.12, 3.0),
                ],
                lamp_flicker: 0.35,
            },
            0.5,
        ),
    }
}

fn two_floor() -> SceneFile {
    let (columns, rows) = (10usize, 7usize);
    let per_floor = columns * rows;
    let ids = far_ids(2 * per_floor);
    // A fixed stream, so the built-in scene is the same in every run.
    let mut rng = ChaCha8Rng::seed_from_u64(0x2F10_0125);
    let floors_spec = [
        ("1F", "Ground floor", 0, 0.0, 2.8),
        ("2F", "First floor", 1, 3.5, 2.9),
    ];
    let mut floors = Vec::new();
    let mut ceilings_m = BTreeMap::new();
    let mut next_id = ids.iter();
    for (fi, (id, name, ordinal, elevation_m, ceiling_m)) in floors_spec.into_iter().enumerate() {
        let mut markers = Vec::new();
        for r in 0..rows {
            for c in 0..columns {
                let Some(&marker_id) = next_id.next() else {
                    continue;
                };
                // A third of the markers are turned by an arbitrary yaw.
                let yaw = if rng.random::<f64>() < 1.0 / 3.0 {
                    rng.random::<f64>() * std::f64::consts::TAU
                } else {
                    0.0
                };
                let jitter = |rng: &mut ChaCha8Rng| (rng.random::<f64>() - 0.5) * 0.1;
                let x = 0.6 * c as f64 + jitter(&mut rng);
                let y = 0.6 * r as f64 + jitter(&mut rng);
                markers.push(MarkerFile {
                    id: marker_id,
                    marker_type: if (r + c + fi) % 2 == 0 {
                        "large"
                    } else {
                        "small"
                    }
                    .to_string(),
                    position_m: [x, y, ceiling_m],
                    rotation_wxyz: ceiling_rotation_wxyz(yaw),
                    uncertainty: None,
                });
            }
        }
        let zone = |zid: &str, zname: &str, x0: f64, x1: f64| ZoneFile {
            id: zid.to_string(),
            name: zname.to_string(),
            polygon_m: vec![[x0, -0.3], [x1, -0.3], [x1, 3.9], [x0, 3.9]],
        };
        let zones = if fi == 0 {
            vec![
                zone("lobby", "Lobby", -0.3, 2.7),
                zone("hall", "Hall", 2.7, 5.7),
            ]
        } else {
            vec![
                zone("r201", "Room 201", -0.3, 2.7),
                zone("r202", "Room 202", 2.7, 5.7),
            ]
        };
        floors.push(FloorFile {
            id: id.to_string(),
            name: name.to_string(),
            ordinal,
            elevation_m,
            markers,
            zones,
        });
        ceilings_m.insert(id.to_string(), ceiling_m);
    }
    let area = |floor: &str| Area {
        floor: floor.to_string(),
        x_m: [0.3, 5.1],
        y_m: [0.3, 3.3],
    };
    let lamp = |floor: &str, x, y| Lamp {
        floor: Some(floor.to_string()),
        centre_m: [x, y],
        radius_m: 0.2,
        level: 0.4,
        rim_m: 0.03,
    };
    SceneFile {
        name: "two-floor".to_string(),
        map: MapFile {
            building: "two-floor".to_string(),
            name: "Two-storey office".to_string(),
            marker_types: marker_types(),
            floors,
            anchor: None,
        },
        camera: reference_camera(),
        ceilings_m,
        trajectory: Trajectory::Random(RandomPoses {
            areas: vec![area("1F"), area("2F")],
            height_m: [1.3, 1.8],
            max_tilt_deg: 25.0,
            frames: 100,
        }),
        conditions: Conditions {
            ambient: Ambient {
                level: 0.04,
                flicker: 0.05,
                sun: vec![SunPatch {
                    floor: Some("1F".to_string()),
                    centre_m: [6.0, 1.8],
                    radius_m: 1.5,
                    level: 0.15,
                }],
                // LED office lamps: little infrared, no saturation.
                lamps: vec![
                    lamp("1F", 1.5, 0.9),
                    lamp("1F", 3.9, 2.7),
                    lamp("2F", 0.9, 2.1),
                    lamp("2F", 3.3, 0.9),
                ],
                lamp_flicker: 0.1,
            },
            motion: Motion {
                min_px: 0.0,
                max_px: 1.0,
                ..Motion::default()
            },
            ..Conditions::default()
        },
    }
}

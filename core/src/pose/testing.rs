//! Synthetic scenes for the pose tests and benchmarks: the paper's ceiling
//! layout, camera poses, noisy detections projected through the camera
//! model, fixes without a solve (`synthetic_fix`), and a small
//! deterministic random source (core has no `rand`).
//!
//! Not for production use: observations here are exact projections plus
//! Gaussian noise, with no detector in the loop.

use nalgebra::{Isometry3, Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
use crate::detection::{CellObservation, Detection};
use crate::map::{BuildingMap, Floor, NamedMarkerType, PlacedMarker, Zone, rotation_from_wxyz};
use crate::marker::MarkerType;
use crate::pose::{Ambiguity, Fix};

/// SplitMix64 with Box–Muller normals: deterministic, seedable, no deps.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// A fix at `floor_from_camera` on floor 0 from one marker (ID 1), with
/// isotropic position and rotation sigmas: for the tracker's and the
/// smoother's tests, which need fixes but not a solve.
pub fn synthetic_fix(floor_from_camera: Isometry3<f64>, sigma_m: f64, sigma_rad: f64) -> Fix {
    let mut covariance = Matrix6::zeros();
    for i in 0..3 {
        covariance[(i, i)] = sigma_m * sigma_m;
        covariance[(i + 3, i + 3)] = sigma_rad * sigma_rad;
    }
    Fix {
        floor_index: 0,
        floor_from_camera,
        covariance,
        accuracy_radius_m: 2.45 * sigma_m,
        markers: vec![1],
        marker_rms_px: vec![0.1],
        dropped: vec![],
        rms_px: 0.1,
        corner_rms_px: 0.1,
        points: 4,
        sigma_scale: 1.0,
        marker_shift_px: 0.0,
        zones: vec![],
        ambiguity: Ambiguity::Unique,
        alternative: None,
    }
}

/// Angle between two rotations, radians.
pub fn rotation_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// Height of the paper scene's ceiling markers, metres.
pub const CEILING_Z_M: f64 = 2.70;

/// The marker IDs of [`paper_map`], row-major (rows along y, columns x).
pub fn paper_ids() -> Vec<u64> {
    (0..15u64).map(|k| 17 + 83 * k).collect()
}

/// The paper's ceiling: markers at z = 2.70 facing down
/// (`rotation_wxyz = [0, 1, 0, 0]`), columns x = 0, 0.52, 1.04, rows every
/// 0.3 m from y = 0 to 1.2, small and large types alternating; one floor
/// "1F" with two zones split at x = 0.5.
pub fn paper_map() -> BuildingMap {
    let floors = vec![paper_floor("1F", 0, 0.0)];
    let markers = paper_markers(0, 0);
    BuildingMap::new(
        "paper".into(),
        "Paper scene".into(),
        marker_types(),
        floors,
        markers,
    )
}

/// Two floors with the paper layout: "1F" at elevation 0 and "2F" at
/// elevation 3.5 m, whose IDs are those of 1F plus 2000.
pub fn two_floor_map() -> BuildingMap {
    let floors = vec![paper_floor("1F", 0, 0.0), paper_floor("2F", 1, 3.5)];
    let mut markers = paper_markers(0, 0);
    markers.extend(paper_markers(1, 2000));
    BuildingMap::new(
        "two".into(),
        "Two floors".into(),
        marker_types(),
        floors,
        markers,
    )
}

/// The same map with marker `id` moved by `offset_m` in its floor's frame
/// (the map still says where it was).
pub fn with_marker_moved(map: &BuildingMap, id: u64, offset_m: Vector3<f64>) -> BuildingMap {
    let markers = map
        .markers
        .iter()
        .map(|m| {
            let mut m = m.clone();
            if m.id == id {
                m.floor_from_marker.translation.vector += offset_m;
            }
            m
        })
        .collect();
    with_markers(map, markers)
}

/// The same map (building, types, floors) with these markers instead.
pub fn with_markers(map: &BuildingMap, markers: Vec<PlacedMarker>) -> BuildingMap {
    BuildingMap::new(
        map.building.clone(),
        map.name.clone(),
        map.marker_types.clone(),
        map.floors.clone(),
        markers,
    )
}

/// The `small` and `large` types, in that order.
pub fn marker_types() -> Vec<NamedMarkerType> {
    vec![
        NamedMarkerType {
            name: "small".into(),
            shape: MarkerType::SMALL,
        },
        NamedMarkerType {
            name: "large".into(),
            shape: MarkerType::LARGE,
        },
    ]
}

fn paper_floor(id: &str, ordinal: i32, elevation_m: f64) -> Floor {
    let zone = |id: &str, x0: f64, x1: f64| Zone {
        id: id.into(),
        name: id.to_uppercase(),
        polygon_m: vec![[x0, -1.0], [x1, -1.0], [x1, 2.5], [x0, 2.5]],
    };
    Floor {
        id: id.into(),
        name: format!("Floor {id}"),
        ordinal,
        elevation_m,
        zones: vec![zone("west", -1.0, 0.5), zone("east", 0.5, 2.0)],
    }
}

fn paper_markers(floor_index: usize, id_offset: u64) -> Vec<PlacedMarker> {
    let down = rotation_from_wxyz([0.0, 1.0, 0.0, 0.0]);
    let ids = paper_ids();
    let mut out = Vec::new();
    for row in 0..5 {
        for col in 0..3 {
            let k = row * 3 + col;
            let type_index = k % 2;
            let id = ids[k] + id_offset;
            let shape = if type_index == 0 {
                MarkerType::SMALL
            } else {
                MarkerType::LARGE
            };
            let Ok(cells) = shape.encode(id) else {
                continue;
            };
            out.push(PlacedMarker {
                id,
                type_index,
                floor_index,
                floor_from_marker: Isometry3::from_parts(
                    Translation3::new(0.52 * col as f64, 0.3 * row as f64, CEILING_Z_M),
                    down,
                ),
                cells,
                uncertainty: None,
            });
        }
    }
    out
}

/// A `floor_from_camera` pose: the camera at `position_m`, turned from
/// looking straight up (image x along floor x) by roll, pitch, yaw in
/// degrees (about floor x, y, z).
pub fn camera_pose(position_m: [f64; 3], roll_pitch_yaw_deg: [f64; 3]) -> Isometry3<f64> {
    let [r, p, y] = roll_pitch_yaw_deg.map(f64::to_radians);
    Isometry3::from_parts(
        Translation3::new(position_m[0], position_m[1], position_m[2]),
        UnitQuaternion::from_euler_angles(r, p, y),
    )
}

/// The detections a camera at `floor_from_camera` makes of the markers of
/// floor `floor_index`: every marker on whose reflective side it is and
/// whose four corners project inside the image, corners and set cell
/// centres with Gaussian noise of `noise_px`, reporting `sigma_px`.
pub fn observe(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    floor_from_camera: &Isometry3<f64>,
    noise_px: f64,
    sigma_px: f64,
    rng: &mut Rng,
) -> Vec<Detection> {
    let camera_from_floor = floor_from_camera.inverse();
    let mut out = Vec::new();
    for m in map.markers.iter().filter(|m| m.floor_index == floor_index) {
        let shape = map.shape(m);
        let camera_from_marker = camera_from_floor * m.floor_from_marker;
        let centre_m = camera_from_marker.inverse() * Point3::origin();
        if centre_m.z <= 0.0 {
            continue;
        }
        let px_of = |xy: [f64; 2]| {
            let pc = camera_from_marker * Point3::new(xy[0], xy[1], 0.0);
            camera.project(&pc.coords).filter(|px| camera.contains(*px))
        };
        let corners: Option<Vec<Point2<f64>>> = shape.corners_m().into_iter().map(px_of).collect();
        let Some(corners) = corners else {
            continue;
        };
        let mut noisy = |p: Point2<f64>| {
            Point2::new(
                p.x + noise_px * rng.gaussian(),
                p.y + noise_px * rng.gaussian(),
            )
        };
        let corners_px = [
            noisy(corners[0]),
            noisy(corners[1]),
            noisy(corners[2]),
            noisy(corners[3]),
        ];
        let mut cells_px = Vec::new();
        for row in 0..shape.grid {
            for col in 0..shape.grid {
                if !m.cells.get(row, col) {
                    continue;
                }
                if let Some(px) = px_of(shape.cell_centre_m(row, col)) {
                    cells_px.push(CellObservation {
                        row,
                        col,
                        centre_px: noisy(px),
                        sigma_px,
                    });
                }
            }
        }
        out.push(Detection {
            id: m.id,
            grid: shape.grid,
            cells: m.cells,
            corners_px,
            corner_sigma_px: [sigma_px; 4],
            cells_px,
            score: 1.0,
            guided: false,
        });
    }
    out
}

/// Position error of a `floor_from_camera` pose against the truth, metres.
pub fn position_error_m(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> f64 {
    (est.translation.vector - truth.translation.vector).norm()
}

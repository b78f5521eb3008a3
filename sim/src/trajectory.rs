//! Where the camera is at each frame: a wearer's walk with head motion, random
//! poses over floor areas, or an explicit list of poses.
//!
//! Poses are `floor_from_camera` isometries (FORMATS.md §1: they map camera
//! vectors into the floor frame); the identity is a camera looking straight
//! up with image `x` along floor `x`.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use retroloc_core::map::rotation_from_wxyz;
use serde::{Deserialize, Serialize};

/// The camera's pose at one exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Index of the camera's floor in the map's floors.
    pub floor_index: usize,
    /// Pose of the camera frame C in that floor's frame F.
    pub floor_from_camera: Isometry3<f64>,
}

/// How the camera moves over the frames of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Trajectory {
    /// A wearer walking a straight line, back and forth, with head motion.
    Walk(Walk),
    /// Independent random poses over areas of the floors.
    Random(RandomPoses),
    /// An explicit list of poses, one per frame (repeated cyclically).
    Poses(PoseList),
}

/// A straight walk from `from_m` to `to_m` in `frames` frames, then back
/// (frame indices beyond the end walk back and forth), with a wearer's head
/// motion: lateral sway and vertical bob at the gait's rhythm, a few degrees
/// of tilt, and a slow look around.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Walk {
    /// Floor id.
    pub floor: String,
    /// Camera position at the first frame, floor frame, metres.
    pub from_m: [f64; 3],
    /// Camera position at frame `frames - 1`, metres.
    pub to_m: [f64; 3],
    /// Frames from start to end. Default 100.
    #[serde(default = "default_frames")]
    pub frames: usize,
    /// Heading of image `x` from floor `x`, about the vertical, degrees.
    /// Default 0.
    #[serde(default)]
    pub heading_deg: f64,
    /// Length of one gait cycle (two steps), metres. Default 1.2.
    #[serde(default = "default_stride")]
    pub stride_m: f64,
    /// Amplitude of the lateral sway (once per cycle), metres. Default 0.015.
    #[serde(default = "default_sway")]
    pub sway_m: f64,
    /// Amplitude of the vertical bob (once per step), metres. Default 0.012.
    #[serde(default = "default_bob")]
    pub bob_m: f64,
    /// Amplitude of the fore-aft surge (once per step: the head slows and
    /// speeds up with each step), metres. Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub surge_m: f64,
    /// Amplitude of the head's roll and pitch, degrees. Default 3.
    #[serde(default = "default_tilt")]
    pub tilt_deg: f64,
    /// Amplitude of the slow look around (yaw), degrees. Default 4.
    #[serde(default = "default_yaw")]
    pub yaw_deg: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}
fn default_frames() -> usize {
    100
}
fn default_stride() -> f64 {
    1.2
}
fn default_sway() -> f64 {
    0.015
}
fn default_bob() -> f64 {
    0.012
}
fn default_tilt() -> f64 {
    3.0
}
fn default_yaw() -> f64 {
    4.0
}
fn default_height() -> [f64; 2] {
    [1.3, 1.8]
}
fn default_max_tilt() -> f64 {
    25.0
}

/// An axis-aligned area of a floor where random poses may stand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Area {
    /// Floor id.
    pub floor: String,
    /// Range of `x`, metres.
    pub x_m: [f64; 2],
    /// Range of `y`, metres.
    pub y_m: [f64; 2],
}

/// Random camera poses: an area (and so a floor) chosen uniformly, a
/// position uniform in it, a height uniform in `height_m`, any heading, and
/// the optical axis uniformly distributed within `max_tilt_deg` of the
/// vertical. Each frame's pose depends on the run's seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomPoses {
    /// Areas to stand in; one is chosen per frame with equal chance.
    pub areas: Vec<Area>,
    /// Range of the camera height above the floor, metres. Default [1.3, 1.8].
    #[serde(default = "default_height")]
    pub height_m: [f64; 2],
    /// Largest tilt of the optical axis from the vertical, degrees. Default 25.
    #[serde(default = "default_max_tilt")]
    pub max_tilt_deg: f64,
    /// Default number of frames of a run. Default 100.
    #[serde(default = "default_frames")]
    pub frames: usize,
}

/// One explicit pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseKey {
    /// Floor id.
    pub floor: String,
    /// Camera position, floor frame, metres.
    pub position_m: [f64; 3],
    /// Camera rotation `[w, x, y, z]` (`[1, 0, 0, 0]`: looking up, image x
    /// along floor x).
    pub rotation_wxyz: [f64; 4],
}

/// Explicit poses, frame `i` at `poses[i % len]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseList {
    /// The poses in frame order.
    pub poses: Vec<PoseKey>,
}

impl Trajectory {
    /// The number of frames a run renders by default.
    pub fn default_frames(&self) -> usize {
        match self {
            Trajectory::Walk(w) => w.frames,
            Trajectory::Random(r) => r.frames,
            Trajectory::Poses(p) => p.poses.len(),
        }
    }

    /// Checks the trajectory against the floors of its map; the error is
    /// `(field, message)` relative to the trajectory.
    pub fn validate(&self, floor_ids: &[&str]) -> Result<(), (String, String)> {
        let floor = |field: String, id: &str| {
            if floor_ids.contains(&id) {
                Ok(())
            } else {
                Err((field, format!("unknown floor {id:?}")))
            }
        };
        let finite = |field: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err((field.to_string(), "must be finite numbers".to_string()))
            }
        };
        match self {
            Trajectory::Walk(w) => {
                floor("floor".into(), &w.floor)?;
                finite("from_m", &w.from_m)?;
                finite("to_m", &w.to_m)?;
                finite(
                    "heading_deg",
                    &[
                        w.heading_deg,
                        w.sway_m,
                        w.bob_m,
                        w.surge_m,
                        w.tilt_deg,
                        w.yaw_deg,
                    ],
                )?;
                if w.frames == 0 {
                    return Err(("frames".into(), "must be at least 1".into()));
                }
                if !(w.stride_m.is_finite() && w.stride_m > 0.0) {
                    return Err(("stride_m".into(), "must be positive".into()));
                }
            }
            Trajectory::Random(r) => {
                if r.areas.is_empty() {
                    return Err(("areas".into(), "needs at least one area".into()));
                }
                for (i, a) in r.areas.iter().enumerate() {
                    floor(format!("areas[{i}].floor"), &a.floor)?;
                    for (name, range) in [("x_m", a.x_m), ("y_m", a.y_m)] {
                        if !(range[0].is_finite() && range[1].is_finite() && range[0] <= range[1]) {
                            return Err((
                                format!("areas[{i}].{name}"),
                                "must be a finite [min, max] range".into(),
                            ));
                        }
                    }
                }
                let [lo, hi] = r.height_m;
                if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                    return Err((
                        "height_m".into(),
                        "must be a finite [min, max] range".into(),
                    ));
                }
                if !(0.0..=89.0).contains(&r.max_tilt_deg) {
                    return Err(("max_tilt_deg".into(), "must be within 0 to 89".into()));
                }
                if r.frames == 0 {
                    return Err(("frames".into(), "must be at least 1".into()));
                }
            }
            Trajectory::Poses(p) => {
                if p.poses.is_empty() {
                    return Err(("poses".into(), "needs at least one pose".into()));
                }
                for (i, k) in p.poses.iter().enumerate() {
                    floor(format!("poses[{i}].floor"), &k.floor)?;
                    finite(&format!("poses[{i}].position_m"), &k.position_m)?;
                    finite(&format!("poses[{i}].rotation_wxyz"), &k.rotation_wxyz)?;
                    let norm = k.rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if (norm - 1.0).abs() > 1e-3 {
                        return Err((
                            format!("poses[{i}].rotation_wxyz"),
                            format!("not a unit quaternion (norm {norm:.6})"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The camera pose of frame `index` at the LED-on exposure. `rng` is the
    /// frame's own random stream (used by random poses only); `floor_index`
    /// resolves a floor id (validated beforehand).
    pub fn pose(
        &self,
        index: usize,
        rng: &mut impl Rng,
        floor_index: impl Fn(&str) -> Option<usize>,
    ) -> Option<CameraPose> {
        match self {
            Trajectory::Walk(w) => Some(CameraPose {
                floor_index: floor_index(&w.floor)?,
                floor_from_camera: w.pose(index),
            }),
            Trajectory::Random(r) => r.pose(rng, floor_index),
            Trajectory::Poses(p) => {
                let k = p.poses.get(index % p.poses.len().max(1))?;
                let [x, y, z] = k.position_m;
                Some(CameraPose {
                    floor_index: floor_index(&k.floor)?,
                    floor_from_camera: Isometry3::from_parts(
                        Translation3::new(x, y, z),
                        rotation_from_wxyz(k.rotation_wxyz),
                    ),
                })
            }
        }
    }
}

impl Walk {
    /// The pose of frame `index`.
    pub fn pose(&self, index: usize) -> Isometry3<f64> {
        let from = Vector3::from(self.from_m);
        let to = Vector3::from(self.to_m);
        let n = self.frames.max(1);
        // Back and forth: 0, 1, .., n-1, n-2, .., 1, 0, 1, ..
        let along = if n == 1 {
            0.0
        } else {
            let period = 2 * (n - 1);
            let k = index % period;
            let k = if k < n { k } else { period - k };
            k as f64 / (n - 1) as f64
        };
        let path = to - from;
        let length = path.norm();
        let step_m = if n > 1 { length / (n - 1) as f64 } else { 0.0 };
        // The gait keeps its rhythm through the turns: its phase follows the
        // distance walked in total.
        let walked_m = index as f64 * step_m;
        let phase = 2.0 * PI * walked_m / self.stride_m;
        let horizontal = Vector3::new(path.x, path.y, 0.0);
        let forward = if horizontal.norm() > 1e-9 {
            horizontal.normalize()
        } else {
            Vector3::y()
        };
        let lateral = Vector3::z().cross(&forward);
        let mut position = from
            + along * path
            + lateral * (self.sway_m * phase.sin())
            + Vector3::z() * (self.bob_m * (2.0 * phase).cos());
        if self.surge_m != 0.0 {
            // Along the path (on the way back too: an oscillation about the
            // steady walk, once a step).
            position += forward * (self.surge_m * (2.0 * phase).sin());
        }
        let roll = self.tilt_deg.to_radians() * (phase + 0.3).sin();
        let pitch = self.tilt_deg.to_radians()
            * (0.5 * (2.0 * phase + 1.0).sin() + 0.5 * (0.37 * phase + 0.2).sin());
        let yaw = self.yaw_deg.to_radians() * (0.23 * phase + 0.5).sin();
        let tilt = UnitQuaternion::from_axis_angle(&Unit::new_normalize(forward), roll)
            * UnitQuaternion::from_axis_angle(&Unit::new_normalize(lateral), pitch);
        let heading = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            self.heading_deg.to_radians() + yaw,
        );
        Isometry3::from_parts(Translation3::from(position), tilt * heading)
    }
}

impl RandomPoses {
    fn pose(
        &self,
        rng: &mut impl Rng,
        floor_index: impl Fn(&str) -> Option<usize>,
    ) -> Option<CameraPose> {
        let area = self
            .areas
            .get(rng.random_range(0..self.areas.len().max(1)))?;
        let pick = |rng: &mut dyn rand::RngCore, [lo, hi]: [f64; 2]| {
            lo + (hi - lo) * rand::Rng::random::<f64>(rng)
        };
        let x = pick(rng, area.x_m);
        let y = pick(rng, area.y_m);
        let z = pick(rng, self.height_m);
        let heading = rng.random::<f64>() * 2.0 * PI;
        // Uniform over the spherical cap within max_tilt of the vertical.
        let cos_max = self.max_tilt_deg.to_radians().cos();
        let cos_tilt = 1.0 - rng.random::<f64>() * (1.0 - cos_max);
        let tilt = cos_tilt.clamp(-1.0, 1.0).acos();
        let azimuth = rng.random::<f64>() * 2.0 * PI;
        let axis = Unit::new_normalize(Vector3::new(azimuth.cos(), azimuth.sin(), 0.0));
        let rotation = UnitQuaternion::from_axis_angle(&axis, tilt)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        Some(CameraPose {
            floor_index: floor_index(&area.floor)?,
            floor_from_camera: Isometry3::from_parts(Translation3::new(x, y, z), rotation),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walk(surge_m: f64) -> Walk {
        Walk {
            floor: "1F".into(),
            from_m: [0.6, 0.2, 1.5],
            to_m: [0.6, 3.0, 1.5],
            frames: 31,
            heading_deg: 0.0,
            stride_m: 1.4,
            sway_m: 0.03,
            bob_m: 0.03,
            surge_m,
            tilt_deg: 6.0,
            yaw_deg: 10.0,
        }
    }

    #[test]
    fn the_surge_moves_the_head_along_the_path_only() {
        let (steady, surging) = (walk(0.0), walk(0.03));
        let mut largest: f64 = 0.0;
        for i in 0..100 {
            let d = surging.pose(i).translation.vector - steady.pose(i).translation.vector;
            assert!(d.x.abs() < 1e-12 && d.z.abs() < 1e-12, "frame {i}: {d:?}");
            assert!(d.y.abs() <= 0.03 + 1e-12, "frame {i}: {d:?}");
            assert_eq!(surging.pose(i).rotation, steady.pose(i).rotation);
            largest = largest.max(d.y.abs());
        }
        assert!(largest > 0.025, "{largest}");
    }

    #[test]
    fn a_walk_without_surge_reads_and_writes_as_before() {
        let text = r#"{"floor": "1F", "from_m": [0, 0, 1.5], "to_m": [0, 1, 1.5]}"#;
        let w: Walk = serde_json::from_str(text).unwrap();
        assert_eq!(w.surge_m, 0.0);
        assert!(!serde_json::to_string(&w).unwrap().contains("surge"));
        let with: Walk = serde_json::from_str(&text.replace('}', r#", "surge_m": 0.02}"#)).unwrap();
        assert_eq!(with.surge_m, 0.02);
    }
}

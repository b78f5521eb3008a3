//! One frame pair: the frame's randomness (pose, flicker, motion, occluders),
//! the two exposures rendered and passed through the sensor, and the truth.

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retroloc_core::map::wxyz_from_rotation;

use crate::error::SimError;
use crate::light::{AmbientField, LedReturn};
use crate::occluder::Occluder;
use crate::rays::{RayTable, splitmix64};
use crate::render::{CameraMarker, CameraOccluder, Exposure};
use crate::scene::Scene;
use crate::sensor;
use crate::trajectory::CameraPose;
use crate::truth;

/// A rendered LED-on / LED-off pair with its ground truth.
#[derive(Debug, Clone)]
pub struct RenderedPair {
    /// Frame index in the trajectory.
    pub index: usize,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// LED-on frame, 8-bit, row-major, stride = width.
    pub on: Vec<u8>,
    /// LED-off frame, 8-bit, row-major, stride = width.
    pub off: Vec<u8>,
    /// Ground truth (FORMATS.md §7).
    pub truth: retroloc_proto::GroundTruth,
    /// Camera at the LED-on exposure.
    pub pose_on: CameraPose,
    /// Camera at the LED-off exposure (equal to `pose_on` without motion).
    pub pose_off: CameraPose,
    /// The frame's occluders.
    pub occluders: Vec<Occluder>,
}

/// Random streams of a frame (all from the frame's own seed).
const STREAM_POSE: u64 = 0;
const STREAM_CONDITIONS: u64 = 1;
const STREAM_NOISE_ON: u64 = 1 << 32;
const STREAM_NOISE_OFF: u64 = 2 << 32;

/// The 32-byte seed of frame `index` of a run seeded with `seed`.
pub(crate) fn frame_seed(seed: u64, index: usize) -> [u8; 32] {
    let mut s = splitmix64(seed ^ 0x7E77_0C5E_ED5E_ED00) ^ splitmix64(index as u64 ^ 0xF4A3_E000);
    let mut out = [0u8; 32];
    for chunk in out.chunks_mut(8) {
        s = splitmix64(s);
        chunk.copy_from_slice(&s.to_le_bytes());
    }
    out
}

impl Scene {
    /// Renders frame `index` of the trajectory: deterministic in (scene,
    /// index, seed), whatever the number of threads.
    pub fn render_pair(&self, index: usize, seed: u64) -> Result<RenderedPair, SimError> {
        let table = RayTable::shared(&self.camera, self.conditions.supersampling);
        self.render_pair_with(&table, index, seed)
    }

    /// The camera pose of frame `index` at the LED-on exposure.
    pub fn pose(&self, index: usize, seed: u64) -> Result<CameraPose, SimError> {
        let mut rng = ChaCha8Rng::from_seed(frame_seed(seed, index));
        rng.set_stream(STREAM_POSE);
        self.trajectory
            .pose(index, &mut rng, |id| self.floor_index(id))
            .ok_or_else(|| SimError::Render {
                index,
                message: "the trajectory names a floor the map does not have".into(),
            })
    }

    /// [`Scene::render_pair`] with an explicit ray table (which must be the
    /// scene camera's).
    pub fn render_pair_with(
        &self,
        table: &RayTable,
        index: usize,
        seed: u64,
    ) -> Result<RenderedPair, SimError> {
        let c = &self.conditions;
        let fail = |message: &str| SimError::Render {
            index,
            message: message.to_string(),
        };
        if table.width != self.camera.width || table.height != self.camera.height {
            return Err(fail("the ray table is not of the scene's camera"));
        }
        let seed_bytes = frame_seed(seed, index);
        let pose_on = self.pose(index, seed)?;
        let t = pose_on.floor_from_camera.translation.vector;
        if !(t.iter().all(|v| v.is_finite()) && pose_on.floor_from_camera.rotation.w.is_finite()) {
            return Err(fail("the camera pose is not finite"));
        }
        let mut rng = ChaCha8Rng::from_seed(seed_bytes);
        rng.set_stream(STREAM_CONDITIONS);

        // Flicker: each exposure at its own phase of the mains cycle.
        let phase_on = rng.random::<f64>() * TAU;
        let phase_off = rng.random::<f64>() * TAU;
        let factor = |amplitude: f64, phase: f64| 1.0 + amplitude * phase.sin();

        // Motion between the exposures: a turn about an axis across the
        // optical axis that moves the image centre by `shift_px`.
        let shift_px = c.motion.min_px + (c.motion.max_px - c.motion.min_px) * rng.random::<f64>();
        let direction = rng.random::<f64>() * TAU;
        let pose_off = if shift_px > 0.0 {
            let axis = Unit::new_normalize(Vector3::new(direction.cos(), direction.sin(), 0.0));
            let turn = UnitQuaternion::from_axis_angle(&axis, shift_px / self.camera.fx);
            CameraPose {
                floor_index: pose_on.floor_index,
                floor_from_camera: pose_on.floor_from_camera
                    * Isometry3::from_parts(nalgebra::Translation3::identity(), turn),
            }
        } else {
            pose_on
        };
        // Travel between the exposures, across the optical axis (drawn only
        // when asked for, so that scenes without it render as before).
        let [travel_lo, travel_hi] = c.motion.travel_m;
        let pose_off = if travel_hi > 0.0 {
            let d = travel_lo + (travel_hi - travel_lo) * rng.random::<f64>();
            let heading = rng.random::<f64>() * TAU;
            let step = nalgebra::Translation3::new(d * heading.cos(), d * heading.sin(), 0.0);
            CameraPose {
                floor_index: pose_off.floor_index,
                floor_from_camera: pose_off.floor_from_camera
                    * Isometry3::from_parts(step, UnitQuaternion::identity()),
            }
        } else {
            pose_off
        };

        // Truth candidates, then occluders in front of some of them.
        let in_view = truth::markers_in_view(self, &pose_on);
        let targets: Vec<_> = in_view.full.iter().map(|v| v.corners_floor).collect();
        let occluders =
            Occluder::place(&c.occlusion, &pose_on.floor_from_camera, &targets, &mut rng);
        let truth_on = truth::ground_truth(self, &pose_on, &pose_off, &in_view, &occluders);

        let factors = |phase: f64| {
            (
                factor(c.ambient.flicker, phase),
                factor(c.ambient.lamp_flicker, phase),
            )
        };
        let exposure = |pose: &CameraPose, led: bool, phase: f64| {
            let (level_factor, lamp_factor) = factors(phase);
            let light = ExposureLight {
                led,
                level_factor,
                lamp_factor,
            };
            self.exposure(table, pose, &light, &occluders)
        };
        let on_exposure = exposure(&pose_on, true, phase_on);
        let off_exposure = exposure(&pose_off, false, phase_off);
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let develop = |e: &Exposure, stream: u64| {
            let mut linear = e.render_linear();
            sensor::blur(&mut linear, w, h, c.sensor.blur_sigma_px);
            sensor::expose(&linear, w, &c.sensor, seed_bytes, stream)
        };
        let (on, off) = rayon::join(
            || develop(&on_exposure, STREAM_NOISE_ON),
            || develop(&off_exposure, STREAM_NOISE_OFF),
        );
        Ok(RenderedPair {
            index,
            width: self.camera.width,
            height: self.camera.height,
            on,
            off,
            truth: truth_on,
            pose_on,
            pose_off,
            occluders,
        })
    }
}

/// The light of one exposure: LEDs on or off, and the flicker factors of
/// the uniform ambient level and of the lamps.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ExposureLight {
    /// LEDs on.
    pub led: bool,
    /// Factor on the uniform ambient level (flicker; 0 removes it).
    pub level_factor: f64,
    /// Factor on the lamps (flicker; 0 removes them).
    pub lamp_factor: f64,
}

impl Scene {
    /// The exposure of the camera at `pose` under `light`, with the frame's
    /// occluders.
    pub(crate) fn exposure<'a>(
        &'a self,
        table: &'a RayTable,
        pose: &CameraPose,
        light: &ExposureLight,
        occluders: &[Occluder],
    ) -> Exposure<'a> {
        let c = &self.conditions;
        let floor = &self.map.floors[pose.floor_index];
        let camera_from_floor = pose.floor_from_camera.inverse();
        let markers = if light.led {
            self.map
                .markers
                .iter()
                .filter(|m| m.floor_index == pose.floor_index)
                .filter_map(|m| {
                    CameraMarker::new(&self.camera, &camera_from_floor, m, *self.map.shape(m))
                })
                .collect()
        } else {
            Vec::new()
        };
        Exposure {
            table,
            camera: &self.camera,
            floor_from_camera: pose.floor_from_camera,
            ceiling_z_m: self.ceilings_m[pose.floor_index],
            ambient: AmbientField::new(
                &c.ambient,
                &floor.id,
                light.level_factor,
                light.lamp_factor,
            ),
            led: light.led.then(|| LedReturn::new(&c.led)),
            markers,
            occluders: occluders
                .iter()
                .filter_map(|o| CameraOccluder::new(&self.camera, &camera_from_floor, o))
                .collect(),
            vignetting_power: c.sensor.vignetting_power,
            occluder_ambient: c.occlusion.ambient_ratio * c.ambient.level * light.level_factor,
            occluder_led_ratio: c.occlusion.led_ratio,
        }
    }
}

/// `[w, x, y, z]` of a pose's rotation.
pub(crate) fn pose_wxyz(pose: &CameraPose) -> [f64; 4] {
    wxyz_from_rotation(&pose.floor_from_camera.rotation)
}

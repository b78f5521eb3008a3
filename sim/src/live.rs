//! Frames for a simulated live camera: the light of one camera pose split
//! into layers that add linearly, so that any exposure of that pose — LEDs
//! on, off, or on for only part of the exposure (a frame that straddles a
//! switch), at any flicker phase — is one weighted sum plus fresh sensor
//! noise, without rendering again.
//!
//! The layers of a pose are the daylight (sun patches: no flicker), the
//! uniform ambient level and the lamps (each scaled by its flicker factor),
//! and the LEDs' own light (retro-reflection, diffuse ceiling, occluders
//! lit by the LEDs), all linear and blurred by the lens. Light adds
//! linearly and the blur is linear, so the sum is exactly what
//! [`Scene::render_pair`] would render for that light; only the noise is
//! drawn afresh for every frame. Layers are stored as 16-bit fixed point
//! (steps of 1/16384 of full scale, far below the sensor's noise; values
//! above 4 times full scale, which saturate anyway, are clipped).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retroloc_proto::GroundTruth;

use crate::conditions::Sensor;
use crate::error::SimError;
use crate::frame::{ExposureLight, frame_seed};
use crate::occluder::Occluder;
use crate::rays::RayTable;
use crate::scene::Scene;
use crate::sensor;
use crate::trajectory::CameraPose;
use crate::truth;

/// Fixed-point steps per unit of full scale of the stored layers.
const LAYER_SCALE: f32 = 16384.0;

/// Random stream of the live frames' noise (apart from the pairs' streams).
const STREAM_LIVE_NOISE: u64 = 7 << 32;
/// Random stream of the pose's occluders (the pairs' conditions stream).
const STREAM_CONDITIONS: u64 = 1;

/// The light of one exposure of a [`PoseLayers`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveLight {
    /// Share of the exposure during which the LEDs were on, 0..=1.
    pub led_fraction: f64,
    /// Flicker factor of the uniform ambient level (1 = nominal).
    pub level_factor: f64,
    /// Flicker factor of the lamps (1 = nominal).
    pub lamp_factor: f64,
}

impl LiveLight {
    /// Nominal ambient light, LEDs on for `led_fraction` of the exposure.
    pub fn steady(led_fraction: f64) -> Self {
        LiveLight {
            led_fraction,
            level_factor: 1.0,
            lamp_factor: 1.0,
        }
    }

    /// LEDs on for `led_fraction` of the exposure, ambient light at a random
    /// phase of the mains flicker (the scene's flicker amplitudes).
    pub fn with_flicker(scene: &Scene, led_fraction: f64, rng: &mut impl Rng) -> Self {
        let a = &scene.conditions.ambient;
        let phase = rng.random::<f64>() * std::f64::consts::TAU;
        LiveLight {
            led_fraction,
            level_factor: 1.0 + a.flicker * phase.sin(),
            lamp_factor: 1.0 + a.lamp_flicker * phase.sin(),
        }
    }
}

/// The light layers of one camera pose, with its truth.
#[derive(Debug, Clone)]
pub struct PoseLayers {
    /// Trajectory index of the pose.
    pub index: usize,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The camera pose.
    pub pose: CameraPose,
    /// Ground truth of an exposure at this pose (FORMATS.md §7).
    pub truth: GroundTruth,
    // Each layer is `width * height` values, or empty when all zero.
    sun: Vec<u16>,
    uniform: Vec<u16>,
    lamps: Vec<u16>,
    led: Vec<u16>,
}

/// Reusable buffers of [`PoseLayers::expose_into`].
#[derive(Debug, Default)]
pub struct ExposeScratch {
    linear: Vec<f32>,
}

impl Scene {
    /// Renders the layers of trajectory pose `index` (occluders as in
    /// [`Scene::render_pair`] of the same index and seed).
    pub fn render_layers(&self, index: usize, seed: u64) -> Result<PoseLayers, SimError> {
        let table = RayTable::shared(&self.camera, self.conditions.supersampling);
        self.render_layers_with(&table, index, seed)
    }

    /// [`Scene::render_layers`] with an explicit ray table (the scene
    /// camera's).
    pub fn render_layers_with(
        &self,
        table: &RayTable,
        index: usize,
        seed: u64,
    ) -> Result<PoseLayers, SimError> {
        if table.width != self.camera.width || table.height != self.camera.height {
            return Err(SimError::Render {
                index,
                message: "the ray table is not of the scene's camera".into(),
            });
        }
        let pose = self.pose(index, seed)?;
        let mut rng = ChaCha8Rng::from_seed(frame_seed(seed, index));
        rng.set_stream(STREAM_CONDITIONS);
        let in_view = truth::markers_in_view(self, &pose);
        let targets: Vec<_> = in_view.full.iter().map(|v| v.corners_floor).collect();
        let occluders = Occluder::place(
            &self.conditions.occlusion,
            &pose.floor_from_camera,
            &targets,
            &mut rng,
        );
        let truth = truth::ground_truth(self, &pose, &pose, &in_view, &occluders);

        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let blur = self.conditions.sensor.blur_sigma_px;
        let render = |led: bool, level_factor: f64, lamp_factor: f64| {
            let light = ExposureLight {
                led,
                level_factor,
                lamp_factor,
            };
            let mut linear = self
                .exposure(table, &pose, &light, &occluders)
                .render_linear();
            sensor::blur(&mut linear, w, h, blur);
            linear
        };
        // A scene without sun patches or lamps has no such layer: skip its
        // render (an empty layer adds nothing).
        let ambient = &self.conditions.ambient;
        let zeros = || vec![0f32; w * h];
        let sun = if ambient.sun.is_empty() {
            zeros()
        } else {
            render(false, 0.0, 0.0)
        };
        let with_level = render(false, 1.0, 0.0);
        let with_lamps = if ambient.lamps.is_empty() {
            sun.clone()
        } else {
            render(false, 0.0, 1.0)
        };
        let all_on = render(true, 1.0, 1.0);
        let encode = |f: &dyn Fn(usize) -> f32| -> Vec<u16> {
            let layer: Vec<u16> = (0..w * h)
                .map(|i| {
                    (f(i).max(0.0) * LAYER_SCALE)
                        .round()
                        .min(f32::from(u16::MAX)) as u16
                })
                .collect();
            if layer.iter().all(|&v| v == 0) {
                Vec::new()
            } else {
                layer
            }
        };
        Ok(PoseLayers {
            index,
            width: self.camera.width,
            height: self.camera.height,
            pose,
            truth,
            uniform: encode(&|i| with_level[i] - sun[i]),
            lamps: encode(&|i| with_lamps[i] - sun[i]),
            led: encode(&|i| all_on[i] - with_level[i] - with_lamps[i] + sun[i]),
            sun: encode(&|i| sun[i]),
        })
    }
}

impl PoseLayers {
    /// One exposure of this pose under `light`, through the scene's sensor
    /// with noise drawn from `noise_seed` (use a different seed for every
    /// frame), into `out` (resized to `width * height`).
    pub fn expose_into(
        &self,
        sensor: &Sensor,
        light: &LiveLight,
        noise_seed: u64,
        scratch: &mut ExposeScratch,
        out: &mut Vec<u8>,
    ) {
        let n = self.width as usize * self.height as usize;
        let inv = 1.0 / LAYER_SCALE;
        let (led, level, lamp) = (
            light.led_fraction.clamp(0.0, 1.0) as f32 * inv,
            light.level_factor.max(0.0) as f32 * inv,
            light.lamp_factor.max(0.0) as f32 * inv,
        );
        scratch.linear.clear();
        scratch.linear.resize(n, 0.0);
        // An empty layer is all zeros.
        let mut add = |layer: &[u16], weight: f32| {
            if layer.len() == n && weight != 0.0 {
                for (l, &v) in scratch.linear.iter_mut().zip(layer) {
                    *l += f32::from(v) * weight;
                }
            }
        };
        add(&self.sun, inv);
        add(&self.uniform, level);
        add(&self.lamps, lamp);
        add(&self.led, led);
        out.resize(n, 0);
        sensor::expose_into(
            &scratch.linear,
            self.width as usize,
            sensor,
            frame_seed(noise_seed, self.index),
            STREAM_LIVE_NOISE,
            out,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without noise, an exposure with the LEDs fully on or off matches the
    /// pair renderer's frame of the same pose to within one gray level
    /// (fixed-point rounding of the layers), and half the LED light lies
    /// between the two.
    #[test]
    fn layers_add_up_to_the_pair_renderer() {
        let mut scene = Scene::builtin("paper").expect("builtin scene");
        scene.conditions = scene.conditions.noise_free();
        let pair = scene.render_pair(3, 5).expect("pair");
        let layers = scene.render_layers(3, 5).expect("layers");
        assert_eq!(layers.truth.markers.len(), pair.truth.markers.len());
        let sensor = scene.conditions.sensor.clone();
        let mut scratch = ExposeScratch::default();
        let (mut on, mut off, mut half) = (Vec::new(), Vec::new(), Vec::new());
        layers.expose_into(&sensor, &LiveLight::steady(1.0), 1, &mut scratch, &mut on);
        layers.expose_into(&sensor, &LiveLight::steady(0.0), 1, &mut scratch, &mut off);
        layers.expose_into(&sensor, &LiveLight::steady(0.5), 1, &mut scratch, &mut half);
        let max_diff = |a: &[u8], b: &[u8]| {
            a.iter()
                .zip(b)
                .map(|(&x, &y)| (i16::from(x) - i16::from(y)).abs())
                .max()
                .unwrap_or(0)
        };
        assert!(
            max_diff(&on, &pair.on) <= 1,
            "on: {}",
            max_diff(&on, &pair.on)
        );
        assert!(
            max_diff(&off, &pair.off) <= 1,
            "off: {}",
            max_diff(&off, &pair.off)
        );
        let bright = on.iter().zip(&off).filter(|(a, b)| **a > **b + 40).count();
        assert!(bright > 1000, "the LED-on frame shows the markers");
        for ((&h, &a), &b) in half.iter().zip(&on).zip(&off) {
            assert!(h <= a.max(b) && h >= a.min(b));
        }
        let half_bright = half
            .iter()
            .zip(&off)
            .filter(|(a, b)| **a > **b + 40)
            .count();
        assert!(half_bright > 0 && half_bright < bright);
    }

    /// Different noise seeds give different frames; the same seed the same.
    #[test]
    fn noise_is_fresh_per_seed_and_deterministic() {
        let scene = Scene::builtin("paper").expect("builtin scene");
        let layers = scene.render_layers(0, 1).expect("layers");
        let sensor = &scene.conditions.sensor;
        let mut scratch = ExposeScratch::default();
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        layers.expose_into(sensor, &LiveLight::steady(1.0), 1, &mut scratch, &mut a);
        layers.expose_into(sensor, &LiveLight::steady(1.0), 2, &mut scratch, &mut b);
        layers.expose_into(sensor, &LiveLight::steady(1.0), 1, &mut scratch, &mut c);
        assert_eq!(a, c);
        assert_ne!(a, b);
    }
}

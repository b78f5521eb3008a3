//! The physical conditions of a scene: LED strength, ambient light (uniform
//! level, sun patches, lamps, flicker), sensor, motion between the two
//! exposures and occlusion. Plain serde data with documented defaults.
//!
//! Brightness is in *linear signal units*: 1.0 is the sensor's full scale
//! (it clips there), measured at the image centre. Vignetting then scales
//! every contribution by the lens' relative illumination away from the centre.

use serde::{Deserialize, Serialize};

/// Everything about light, sensor and disturbances of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Conditions {
    /// Sub-samples per pixel side (4 = 4 x 4 = 16 rays a pixel). More is
    /// smoother edge coverage and proportionally slower. Default 4.
    pub supersampling: u32,
    /// The infrared LEDs beside the lens and what they light.
    pub led: Led,
    /// Light that is there with the LEDs off.
    pub ambient: Ambient,
    /// Lens and sensor.
    pub sensor: Sensor,
    /// Camera motion between the LED-on and the LED-off exposure.
    pub motion: Motion,
    /// Opaque objects between the camera and the markers.
    pub occlusion: Occlusion,
}

impl Default for Conditions {
    fn default() -> Self {
        Conditions {
            supersampling: 4,
            led: Led::default(),
            ambient: Ambient::default(),
            sensor: Sensor::default(),
            motion: Motion::default(),
            occlusion: Occlusion::default(),
        }
    }
}

impl Conditions {
    /// The same conditions without any randomness or blur: no sensor noise,
    /// no defocus, no flicker, no motion, no occlusion. Geometry, light
    /// fall-off, vignetting, gamma and 8-bit quantisation stay. For tests
    /// that measure the geometry of the rendered image.
    pub fn noise_free(&self) -> Conditions {
        let mut c = self.clone();
        c.sensor.noise = false;
        c.sensor.blur_sigma_px = 0.0;
        c.ambient.flicker = 0.0;
        c.ambient.lamp_flicker = 0.0;
        c.motion = Motion::default();
        c.occlusion = Occlusion::default();
        c
    }
}

/// The LED ring beside the lens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Led {
    /// Signal of retro-reflective film seen straight on, on the optical
    /// axis, at 1 m (it falls with the square of the distance: 0.88 at 1 m
    /// is about 0.61 at the paper's 1.2 m). Default 0.88.
    pub retro_at_1m: f64,
    /// Retro-reflection falls as `cos(entrance angle)^power` (entrance angle
    /// = between the ray and the film's normal); prismatic film keeps about
    /// half its return at 40 degrees. Default 1.5.
    pub retro_falloff_power: f64,
    /// The LEDs' radiant intensity falls as `cos(angle off axis)^power`
    /// (1 = a Lambertian emitter, wide beam). Default 1.0.
    pub beam_power: f64,
    /// Signal of the diffuse (Lambertian) ceiling lit by the LEDs, straight
    /// on, at 1 m: a white ceiling returns a small fraction of what the film
    /// returns. Default 0.02.
    pub ceiling_at_1m: f64,
}

impl Default for Led {
    fn default() -> Self {
        Led {
            retro_at_1m: 0.88,
            retro_falloff_power: 1.5,
            beam_power: 1.0,
            ceiling_at_1m: 0.02,
        }
    }
}

/// Ambient light: what the LED-off frame shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ambient {
    /// Uniform ambient signal of the ceiling. Default 0.03 (a dim room in
    /// the infrared).
    pub level: f64,
    /// Relative flicker of the uniform level: each exposure sees
    /// `level * (1 + flicker * sin(phase))` with its own random phase, so the
    /// two frames of a pair differ. Default 0.0.
    pub flicker: f64,
    /// Sunlit patches on the ceiling (soft Gaussian spots). Default none.
    pub sun: Vec<SunPatch>,
    /// Ceiling lamps (bright discs; above 1.0 they saturate). Default none.
    pub lamps: Vec<Lamp>,
    /// Relative flicker of the lamps (mains lamps: 0.1 to 0.4). Default 0.0.
    pub lamp_flicker: f64,
}

impl Default for Ambient {
    fn default() -> Self {
        Ambient {
            level: 0.03,
            flicker: 0.0,
            sun: Vec::new(),
            lamps: Vec::new(),
            lamp_flicker: 0.0,
        }
    }
}

/// A sunlit patch on the ceiling: `level * exp(-r^2 / (2 radius^2))` at
/// distance `r` from its centre (a soft gradient, not flickering).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SunPatch {
    /// Floor the patch is on; absent: every floor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<String>,
    /// Centre in the floor's x, y, metres.
    pub centre_m: [f64; 2],
    /// Standard deviation of the spot, metres.
    pub radius_m: f64,
    /// Added signal at the centre.
    pub level: f64,
}

/// A round ceiling lamp: a disc of uniform brightness with a soft rim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lamp {
    /// Floor the lamp is on; absent: every floor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<String>,
    /// Centre in the floor's x, y, metres (on the ceiling plane).
    pub centre_m: [f64; 2],
    /// Radius of the lit disc, metres.
    pub radius_m: f64,
    /// Signal of the disc; values above 1 saturate the sensor.
    pub level: f64,
    /// Width of the rim over which the disc fades out, metres. Default 0.02.
    #[serde(default = "default_lamp_rim")]
    pub rim_m: f64,
}

fn default_lamp_rim() -> f64 {
    0.02
}

/// Lens and sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensor {
    /// Photo-electrons at full scale; shot noise is the square root of the
    /// electron count, so fewer electrons is noisier. Default 4000.
    pub full_well_e: f64,
    /// Read noise, electrons (standard deviation). Default 6.
    pub read_noise_e: f64,
    /// Whether shot and read noise are applied. Default true.
    pub noise: bool,
    /// Defocus blur: standard deviation of the Gaussian point spread, pixels
    /// (0 = none). Default 0.5.
    pub blur_sigma_px: f64,
    /// Encoding gamma: the stored value is `255 * signal^(1/gamma)`. Default 2.2.
    pub gamma: f64,
    /// Natural vignetting: relative illumination is `cos(field angle)^power`
    /// times the lens' pixel-solid-angle ratio (barrel distortion
    /// concentrates light at the edge). Default 4 (the cos^4 law).
    pub vignetting_power: f64,
}

impl Default for Sensor {
    fn default() -> Self {
        Sensor {
            full_well_e: 4000.0,
            read_noise_e: 6.0,
            noise: true,
            blur_sigma_px: 0.5,
            gamma: 2.2,
            vignetting_power: 4.0,
        }
    }
}

/// Camera motion between the two exposures of a pair: the LED-off exposure
/// is turned by a small rotation about a random axis across the optical
/// axis, moving the image centre by `min_px..max_px` pixels, and moved by
/// `travel_m` metres in a random direction across the optical axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Motion {
    /// Smallest shift at the image centre, pixels. Default 0.
    pub min_px: f64,
    /// Largest shift at the image centre, pixels. Default 0 (no motion).
    pub max_px: f64,
    /// Smallest and largest travel of the camera centre, metres. Default
    /// [0, 0] (none; a scene without it renders as before).
    pub travel_m: [f64; 2],
}

/// Opaque blobs and bars between the camera and a marker (a hand, a cable,
/// a hat brim), placed at random in front of fully visible markers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Occlusion {
    /// Probability that a frame has an occluder. Default 0.
    pub probability: f64,
    /// Largest number of occluders in a frame (each placed with
    /// `probability`, the first one included). Default 1.
    pub max_count: u32,
    /// Size of the occluder as seen from the camera, as a fraction of the
    /// marker's edge: blob radius or bar width. Default [0.2, 0.45].
    pub size_fraction: [f64; 2],
    /// Where on the way from the camera to the marker the occluder floats,
    /// as a fraction of that distance. Default [0.25, 0.75].
    pub distance_fraction: [f64; 2],
    /// Ambient signal of the occluder's underside relative to the ceiling's
    /// uniform level. Default 0.5.
    pub ambient_ratio: f64,
    /// Diffuse LED return of the occluder relative to the ceiling's
    /// (`Led::ceiling_at_1m`); it is close to the LEDs, so it glows in the
    /// LED-on frame. Default 1.5.
    pub led_ratio: f64,
}

impl Default for Occlusion {
    fn default() -> Self {
        Occlusion {
            probability: 0.0,
            max_count: 1,
            size_fraction: [0.2, 0.45],
            distance_fraction: [0.25, 0.75],
            ambient_ratio: 0.5,
            led_ratio: 1.5,
        }
    }
}

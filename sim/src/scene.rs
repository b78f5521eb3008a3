//! A scene: the true building map and camera, the ceiling heights, the
//! camera's trajectory and the conditions; its JSON file form and loading.

use std::collections::BTreeMap;
use std::path::Path;

use retroloc_core::map::rotation_from_wxyz;
use retroloc_core::{BuildingMap, CameraModel};
use retroloc_proto::{CameraFile, MapFile};
use serde::{Deserialize, Serialize};

use crate::conditions::Conditions;
use crate::error::SimError;
use crate::scenes;
use crate::trajectory::Trajectory;

/// Ceiling height used for a floor without markers and without an explicit
/// height, metres.
pub const DEFAULT_CEILING_M: f64 = 2.7;

/// Everything needed to render a run: what is true in the world.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The scene's name.
    pub name: String,
    /// The TRUE marker poses (renders use these; `write_run` may write a
    /// perturbed copy).
    pub map: BuildingMap,
    /// The TRUE camera.
    pub camera: CameraModel,
    /// Height of each floor's ceiling plane in its floor frame, metres,
    /// indexed like `map.floors`.
    pub ceilings_m: Vec<f64>,
    /// Where the camera is at each frame.
    pub trajectory: Trajectory,
    /// Light, sensor and disturbances.
    pub conditions: Conditions,
}

/// The scene file (JSON): see docs/SIM.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// The scene's name.
    pub name: String,
    /// The building map, FORMATS.md §4 (the true marker poses).
    pub map: MapFile,
    /// The camera, FORMATS.md §3; absent: `CameraModel::reference()`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraFile>,
    /// Ceiling height per floor id, floor frame, metres; a floor not listed
    /// uses its highest marker's height (or 2.7 m without markers).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub ceilings_m: BTreeMap<String, f64>,
    /// The camera's trajectory.
    pub trajectory: Trajectory,
    /// Light, sensor and disturbances; absent fields take their defaults.
    #[serde(default)]
    pub conditions: Conditions,
}

impl Scene {
    /// A built-in scene by name (see [`Scene::builtin_names`]).
    pub fn builtin(name: &str) -> Option<Scene> {
        scenes::builtin(name)
    }

    /// The names of the built-in scenes.
    pub fn builtin_names() -> &'static [&'static str] {
        scenes::NAMES
    }

    /// A built-in scene by name, or else a scene file read from a path.
    pub fn load(name_or_path: &str) -> Result<Scene, SimError> {
        if let Some(s) = Scene::builtin(name_or_path) {
            return Ok(s);
        }
        let path = Path::new(name_or_path);
        if !path.is_file() {
            return Err(SimError::UnknownScene {
                name: name_or_path.to_string(),
                builtins: Scene::builtin_names().join(", "),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Scene::parse(&text, name_or_path)
    }

    /// Parses and validates scene JSON; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Scene, SimError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let file: SceneFile = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            SimError::scene(
                source,
                if field == "." { "scene".into() } else { field },
                e.inner().to_string(),
            )
        })?;
        Scene::from_file(&file, source)
    }

    /// Validates and compiles the file form; `source` names it in errors.
    pub fn from_file(file: &SceneFile, source: &str) -> Result<Scene, SimError> {
        let map = file
            .map
            .compile()
            .map_err(|e| SimError::scene(source, format!("map.{}", e.path), e.message))?;
        let camera = match &file.camera {
            Some(c) => c
                .to_model()
                .map_err(|e| SimError::scene(source, "camera", e.to_string()))?,
            None => CameraModel::reference(),
        };
        for id in file.ceilings_m.keys() {
            if !map.floors.iter().any(|f| &f.id == id) {
                return Err(SimError::scene(
                    source,
                    format!("ceilings_m.{id}"),
                    format!("unknown floor {id:?}"),
                ));
            }
        }
        let ceilings_m = map
            .floors
            .iter()
            .enumerate()
            .map(|(fi, f)| {
                file.ceilings_m.get(&f.id).copied().unwrap_or_else(|| {
                    map.markers
                        .iter()
                        .filter(|m| m.floor_index == fi)
                        .map(|m| m.floor_from_marker.translation.vector.z)
                        .fold(None, |a: Option<f64>, z| Some(a.map_or(z, |a| a.max(z))))
                        .unwrap_or(DEFAULT_CEILING_M)
                })
            })
            .collect::<Vec<f64>>();
        for (f, z) in map.floors.iter().zip(&ceilings_m) {
            if !z.is_finite() {
                return Err(SimError::scene(
                    source,
                    format!("ceilings_m.{}", f.id),
                    "must be finite",
                ));
            }
        }
        let floor_ids: Vec<&str> = map.floors.iter().map(|f| f.id.as_str()).collect();
        file.trajectory
            .validate(&floor_ids)
            .map_err(|(field, message)| {
                SimError::scene(source, format!("trajectory.{field}"), message)
            })?;
        validate_conditions(&file.conditions, &floor_ids).map_err(|(field, message)| {
            SimError::scene(source, format!("conditions.{field}"), message)
        })?;
        Ok(Scene {
            name: file.name.clone(),
            map,
            camera,
            ceilings_m,
            trajectory: file.trajectory.clone(),
            conditions: file.conditions.clone(),
        })
    }

    /// The file form of the scene (loads back to the same scene).
    pub fn to_file(&self) -> SceneFile {
        let ceilings_m = self
            .map
            .floors
            .iter()
            .zip(&self.ceilings_m)
            .map(|(f, z)| (f.id.clone(), *z))
            .collect();
        SceneFile {
            name: self.name.clone(),
            map: MapFile::from_map(&self.map),
            camera: Some(CameraFile::from_model(&self.camera)),
            ceilings_m,
            trajectory: self.trajectory.clone(),
            conditions: self.conditions.clone(),
        }
    }

    /// The number of frames a run renders by default (100 for `paper`).
    pub fn default_frames(&self) -> usize {
        self.trajectory.default_frames()
    }

    /// The index of a floor by id.
    pub fn floor_index(&self, id: &str) -> Option<usize> {
        self.map.floors.iter().position(|f| f.id == id)
    }
}

/// Checks the numbers of the conditions; the error is `(field, message)`.
fn validate_conditions(c: &Conditions, floor_ids: &[&str]) -> Result<(), (String, String)> {
    let err = |f: &str, m: &str| Err((f.to_string(), m.to_string()));
    if !(1..=16).contains(&c.supersampling) {
        return err("supersampling", "must be within 1 to 16");
    }
    let non_negative = [
        ("led.retro_at_1m", c.led.retro_at_1m),
        ("led.retro_falloff_power", c.led.retro_falloff_power),
        ("led.beam_power", c.led.beam_power),
        ("led.ceiling_at_1m", c.led.ceiling_at_1m),
        ("ambient.level", c.ambient.level),
        ("ambient.flicker", c.ambient.flicker),
        ("ambient.lamp_flicker", c.ambient.lamp_flicker),
        ("sensor.read_noise_e", c.sensor.read_noise_e),
        ("sensor.blur_sigma_px", c.sensor.blur_sigma_px),
        ("sensor.vignetting_power", c.sensor.vignetting_power),
        ("motion.min_px", c.motion.min_px),
        ("motion.max_px", c.motion.max_px),
        ("occlusion.probability", c.occlusion.probability),
        ("occlusion.ambient_ratio", c.occlusion.ambient_ratio),
        ("occlusion.led_ratio", c.occlusion.led_ratio),
    ];
    for (f, v) in non_negative {
        if !(v.is_finite() && v >= 0.0) {
            return err(f, "must be a finite number >= 0");
        }
    }
    if c.ambient.flicker > 1.0 || c.ambient.lamp_flicker > 1.0 {
        return err("ambient.flicker", "flicker amplitudes must be at most 1");
    }
    if c.sensor.blur_sigma_px > 5.0 {
        return err("sensor.blur_sigma_px", "must be at most 5");
    }
    if !(c.sensor.full_well_e.is_finite() && c.sensor.full_well_e >= 1.0) {
        return err("sensor.full_well_e", "must be at least 1");
    }
    if !retroloc_core::camera::is_valid_gamma(c.sensor.gamma) {
        let range = retroloc_core::camera::GAMMA_RANGE;
        return err(
            "sensor.gamma",
            &format!("must lie between {} and {}", range.start(), range.end()),
        );
    }
    if c.motion.min_px > c.motion.max_px {
        return err("motion.min_px", "must not exceed motion.max_px");
    }
    let [lo, hi] = c.motion.travel_m;
    if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 1.0) {
        return err(
            "motion.travel_m",
            "must be [min, max] with 0 <= min <= max <= 1 metre",
        );
    }
    if c.occlusion.probability > 1.0 {
        return err("occlusion.probability", "must be at most 1");
    }
    for (name, [lo, hi]) in [
        ("occlusion.size_fraction", c.occlusion.size_fraction),
        ("occlusion.distance_fraction", c.occlusion.distance_fraction),
    ] {
        if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi && hi < 10.0) {
            return err(name, "must be a positive [min, max] range");
        }
    }
    if c.occlusion.distance_fraction[1] >= 1.0 {
        return err(
            "occlusion.distance_fraction",
            "must stay below 1 (in front of the marker)",
        );
    }
    for (i, s) in c.ambient.sun.iter().enumerate() {
        let f = format!("ambient.sun[{i}]");
        if let Some(id) = &s.floor
            && !floor_ids.contains(&id.as_str())
        {
            return Err((format!("{f}.floor"), format!("unknown floor {id:?}")));
        }
        let ok = s.centre_m.iter().all(|v| v.is_finite())
            && s.radius_m.is_finite()
            && s.radius_m > 0.0
            && s.level.is_finite()
            && s.level >= 0.0;
        if !ok {
            return Err((
                f,
                "needs a finite centre, a positive radius and a level >= 0".into(),
            ));
        }
    }
    for (i, l) in c.ambient.lamps.iter().enumerate() {
        let f = format!("ambient.lamps[{i}]");
        if let Some(id) = &l.floor
            && !floor_ids.contains(&id.as_str())
        {
            return Err((format!("{f}.floor"), format!("unknown floor {id:?}")));
        }
        let ok = l.centre_m.iter().all(|v| v.is_finite())
            && l.radius_m.is_finite()
            && l.radius_m > 0.0
            && l.level.is_finite()
            && l.level >= 0.0
            && l.rim_m.is_finite()
            && l.rim_m >= 0.0;
        if !ok {
            return Err((
                f,
                "needs a finite centre, a positive radius, a level >= 0 and a rim >= 0".into(),
            ));
        }
    }
    Ok(())
}

/// The rotation of a marker facing straight down, turned by `yaw_rad` about
/// the vertical (`[0, 1, 0, 0]` for no turn), as `[w, x, y, z]`.
pub fn ceiling_rotation_wxyz(yaw_rad: f64) -> [f64; 4] {
    let q = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw_rad)
        * rotation_from_wxyz([0.0, 1.0, 0.0, 0.0]);
    retroloc_core::map::wxyz_from_rotation(&q)
}

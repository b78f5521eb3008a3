//! Light reaching the camera, in linear signal units (1.0 = full scale at the
//! image centre): the ambient field on the ceiling (uniform level, sun
//! patches, lamps, each with its flicker) and the LEDs' returns from
//! retro-reflective film and from diffuse surfaces.

use crate::conditions::{Ambient, Led};

/// The ambient light of one exposure on one floor, with the exposure's
/// flicker factors applied.
#[derive(Debug, Clone)]
pub struct AmbientField {
    /// Uniform level.
    pub level: f64,
    /// Sun patches: centre x, y, `1 / (2 sigma^2)`, level.
    sun: Vec<[f64; 4]>,
    /// Lamps: centre x, y, radius, rim, level.
    lamps: Vec<[f64; 5]>,
}

impl AmbientField {
    /// The field of `ambient` on floor `floor_id`, with `level_factor` on the
    /// uniform level and `lamp_factor` on the lamps (flicker).
    pub fn new(ambient: &Ambient, floor_id: &str, level_factor: f64, lamp_factor: f64) -> Self {
        let on_floor = |f: &Option<String>| f.as_deref().is_none_or(|id| id == floor_id);
        AmbientField {
            level: ambient.level * level_factor,
            sun: ambient
                .sun
                .iter()
                .filter(|s| on_floor(&s.floor))
                .map(|s| {
                    let r = s.radius_m.max(1e-6);
                    [s.centre_m[0], s.centre_m[1], 0.5 / (r * r), s.level]
                })
                .collect(),
            lamps: ambient
                .lamps
                .iter()
                .filter(|l| on_floor(&l.floor))
                .map(|l| {
                    [
                        l.centre_m[0],
                        l.centre_m[1],
                        l.radius_m,
                        l.rim_m.max(0.0),
                        l.level * lamp_factor,
                    ]
                })
                .collect(),
        }
    }

    /// Ambient signal of the ceiling point `(x, y)` seen through a pixel
    /// whose footprint on the ceiling is `footprint_m` wide (lamp rims are
    /// softened to at least that width, so they are anti-aliased).
    pub fn ceiling(&self, x: f64, y: f64, footprint_m: f64) -> f64 {
        let mut s = self.level;
        for &[cx, cy, k, level] in &self.sun {
            let r2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
            s += level * (-k * r2).exp();
        }
        for &[cx, cy, radius, rim, level] in &self.lamps {
            let dx = x - cx;
            let dy = y - cy;
            let w = rim.max(footprint_m).max(1e-9);
            let outer = radius + 0.5 * w;
            if dx * dx + dy * dy >= outer * outer {
                continue;
            }
            let r = (dx * dx + dy * dy).sqrt();
            let t = ((radius - r) / w + 0.5).clamp(0.0, 1.0);
            s += level * t * t * (3.0 - 2.0 * t);
        }
        s
    }

    /// Ambient signal of something that sees no ceiling (walls, the
    /// horizon): the uniform level.
    pub fn background(&self) -> f64 {
        self.level
    }
}

/// The LEDs' returns as seen by the camera.
#[derive(Debug, Clone, Copy)]
pub struct LedReturn {
    retro_at_1m: f64,
    retro_falloff_power: f64,
    beam_power: f64,
    ceiling_at_1m: f64,
}

impl LedReturn {
    /// From the scene's LED settings.
    pub fn new(led: &Led) -> Self {
        LedReturn {
            retro_at_1m: led.retro_at_1m,
            retro_falloff_power: led.retro_falloff_power,
            beam_power: led.beam_power,
            ceiling_at_1m: led.ceiling_at_1m,
        }
    }

    fn beam(&self, cos_axis: f64) -> f64 {
        if self.beam_power == 1.0 {
            cos_axis.max(0.0)
        } else {
            cos_axis.max(0.0).powf(self.beam_power)
        }
    }

    /// Signal of retro-reflective film at `distance_m`, seen at entrance
    /// angle `acos(cos_entrance)` from its normal and `acos(cos_axis)` off
    /// the optical axis (before vignetting).
    pub fn retro(&self, distance_m: f64, cos_entrance: f64, cos_axis: f64) -> f64 {
        let c = cos_entrance.max(0.0);
        let falloff = if self.retro_falloff_power == 1.5 {
            c * c.sqrt()
        } else {
            c.powf(self.retro_falloff_power)
        };
        self.retro_at_1m * falloff * self.beam(cos_axis) / (distance_m * distance_m).max(1e-6)
    }

    /// Signal of a Lambertian surface (the ceiling's albedo times `ratio`)
    /// lit by the LEDs at `distance_m`, incidence `acos(cos_incidence)`.
    pub fn diffuse(&self, ratio: f64, distance_m: f64, cos_incidence: f64, cos_axis: f64) -> f64 {
        ratio * self.ceiling_at_1m * cos_incidence.max(0.0) * self.beam(cos_axis)
            / (distance_m * distance_m).max(1e-6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conditions::Lamp;

    #[test]
    fn retro_falls_with_distance_squared() {
        let led = LedReturn::new(&Led::default());
        let a = led.retro(1.0, 1.0, 1.0);
        let b = led.retro(2.0, 1.0, 1.0);
        assert!((a / b - 4.0).abs() < 1e-12);
        assert!((a - 0.88).abs() < 1e-12);
        assert!(led.retro(1.0, 0.5, 1.0) < a);
    }

    #[test]
    fn lamp_is_bright_inside_and_absent_outside() {
        let ambient = Ambient {
            lamps: vec![Lamp {
                floor: None,
                centre_m: [1.0, 1.0],
                radius_m: 0.2,
                level: 3.0,
                rim_m: 0.02,
            }],
            ..Ambient::default()
        };
        let f = AmbientField::new(&ambient, "1F", 1.0, 1.0);
        assert!((f.ceiling(1.0, 1.0, 0.003) - 3.03).abs() < 1e-9);
        assert!((f.ceiling(1.5, 1.0, 0.003) - 0.03).abs() < 1e-9);
        let rim = f.ceiling(1.2, 1.0, 0.003);
        assert!((rim - 1.53).abs() < 1e-9, "{rim}");
    }
}

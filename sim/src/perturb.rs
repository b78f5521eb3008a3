//! Map and calibration error: the perturbed `map.json` and `camera.json` a
//! real building would have, while frames are rendered with the truth.

use nalgebra::Vector3;
use rand::Rng;
use rand_distr::StandardNormal;
use retroloc_core::camera::Distortion;
use retroloc_core::{BuildingMap, CameraModel};

/// The map with every coordinate of every marker position moved by an
/// independent Gaussian offset of standard deviation `sigma_mm`
/// millimetres (orientations kept). `sigma_mm = 0` returns an exact copy.
pub fn perturb_map(map: &BuildingMap, sigma_mm: f64, rng: &mut impl Rng) -> BuildingMap {
    let mut out = map.clone();
    if sigma_mm <= 0.0 {
        return out;
    }
    let sigma_m = sigma_mm / 1000.0;
    for m in &mut out.markers {
        let mut g = || sigma_m * rng.sample::<f64, _>(StandardNormal);
        let offset = Vector3::new(g(), g(), g());
        m.floor_from_marker.translation.vector += offset;
    }
    out
}

/// The camera with calibration error of `pct` percent (0 = exact copy):
/// `fx` and `fy` scaled by `1 ± pct/100` (one random sign, plus an aspect
/// error of a tenth of that), the principal point moved by Gaussian offsets
/// of `pct` pixels (1 % -> 1 px), and the radial distortion terms each
/// scaled by `1 + N(0, pct/100)`.
pub fn perturb_camera(
    camera: &CameraModel,
    pct: f64,
    rng: &mut impl Rng,
) -> retroloc_core::Result<CameraModel> {
    if pct <= 0.0 {
        return Ok(camera.clone());
    }
    let e = pct / 100.0;
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let mut g = || rng.sample::<f64, _>(StandardNormal);
    let fx = camera.fx * (1.0 + sign * e);
    let fy = camera.fy * (1.0 + sign * e + 0.1 * e * g());
    let cx = camera.cx + pct * g();
    let cy = camera.cy + pct * g();
    let d = camera.dist;
    let dist = Distortion {
        k1: d.k1 * (1.0 + e * g()),
        k2: d.k2 * (1.0 + e * g()),
        k3: d.k3 * (1.0 + e * g()),
        ..d
    };
    CameraModel::new(camera.width, camera.height, [fx, fy, cx, cy], dist)
}

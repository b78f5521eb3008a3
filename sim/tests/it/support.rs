//! Helpers: small scenes from JSON, noise-free renders, linear pixel values
//! and edge measurement on rendered frames.

use nalgebra::{Isometry3, Point2, Point3};
use retroloc_core::CameraModel;
use retroloc_sim::{RenderedPair, Scene};
use serde_json::json;

/// A scene with one marker of `marker_type` at the origin of the ceiling
/// (z = 2.70, facing down, turned by `yaw_deg`) and a camera straight below
/// at `camera_z` looking up; `dist` is the camera's distortion (`None`: none).
pub fn single_marker_scene(
    marker_type: &str,
    yaw_deg: f64,
    camera_z: f64,
    dist: Option<Vec<f64>>,
) -> Scene {
    let rot = retroloc_sim::scene::ceiling_rotation_wxyz(yaw_deg.to_radians());
    let mut camera = json!({"width": 640, "height": 480, "fx": 382.0, "fy": 382.0,
                            "cx": 319.5, "cy": 239.5});
    if let Some(d) = dist {
        camera["dist"] = json!(d);
    }
    let scene = json!({
        "name": "single",
        "map": {
            "building": "single",
            "marker_types": {
                "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
                "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02}
            },
            "floors": [{"id": "1F", "ordinal": 0, "elevation_m": 0.0, "markers": [
                {"id": 1234, "type": marker_type, "position_m": [0.0, 0.0, 2.70], "rotation_wxyz": rot}
            ]}]
        },
        "camera": camera,
        "trajectory": {"kind": "poses", "poses": [
            {"floor": "1F", "position_m": [0.0, 0.0, camera_z], "rotation_wxyz": [1.0, 0.0, 0.0, 0.0]}
        ]},
    });
    let scene = Scene::parse(&scene.to_string(), "single.json").unwrap();
    noise_free(scene)
}

/// The scene with noise, blur, flicker, motion and occlusion off.
pub fn noise_free(mut scene: Scene) -> Scene {
    scene.conditions = scene.conditions.noise_free();
    scene
}

/// Linear signal of pixel `(u, v)` (gamma undone).
pub fn linear(pair: &RenderedPair, frame: &[u8], gamma: f64, u: i64, v: i64) -> f64 {
    let (w, h) = (i64::from(pair.width), i64::from(pair.height));
    let (u, v) = (u.clamp(0, w - 1), v.clamp(0, h - 1));
    retroloc_sim::sensor::decode(frame[(v * w + u) as usize], gamma)
}

/// Projects a floor point with the pair's LED-on pose and the scene camera.
pub fn project(
    camera: &CameraModel,
    floor_from_camera: &Isometry3<f64>,
    p: &Point3<f64>,
) -> Option<Point2<f64>> {
    camera.project(&(floor_from_camera.inverse() * p).coords)
}

/// One measured row (or column) across an outer edge of a marker.
#[derive(Debug, Clone, Copy)]
pub struct EdgeSample {
    /// Marker ID.
    pub id: u64,
    /// Edge index (0 top, 1 right, 2 bottom, 3 left in §2 corner order).
    pub edge: usize,
    /// Edge position by the coverage integral, minus the projected edge, px.
    pub area_error_px: f64,
    /// Edge position by linear interpolation of the half level between
    /// pixel centres, minus the projected edge, px (biased by the box filter
    /// up to about +-0.09 px depending on the sub-pixel phase).
    pub crossing_error_px: f64,
}

/// Measures every outer edge of every truth marker of a noise-free pair: for
/// each pixel row (for near-vertical edges) or column (near-horizontal)
/// crossing the edge at least `margin_px` from its corners, the exact
/// position of the projected edge is compared with the edge found in the
/// image between a fully-outside pixel and a fully-inside frame pixel.
pub fn measure_edges(scene: &Scene, pair: &RenderedPair) -> Vec<EdgeSample> {
    let gamma = scene.conditions.sensor.gamma;
    let pose = pair.pose_on.floor_from_camera;
    let cam = &scene.camera;
    let mut out = Vec::new();
    for tm in &pair.truth.markers {
        let m = scene.map.marker(tm.id).unwrap();
        let shape = *scene.map.shape(m);
        let corners = scene.map.corners_floor(m);
        let centre3 = Point3::from(m.floor_from_marker.translation.vector);
        let centre = project(cam, &pose, &centre3).unwrap();
        for edge in 0..4 {
            let (a, b) = (corners[edge], corners[(edge + 1) % 4]);
            let pa = project(cam, &pose, &a).unwrap();
            let pb = project(cam, &pose, &b).unwrap();
            // Scan across the edge: along rows if it runs more vertically.
            let along_rows = (pb.y - pa.y).abs() > (pb.x - pa.x).abs();
            let (major, minor) = if along_rows { (1, 0) } else { (0, 1) };
            let (lo, hi) = (pa[major].min(pb[major]), pa[major].max(pb[major]));
            let margin_px = 3.0 + shape.frame_m / shape.edge_m * (hi - lo) * 2.0;
            let first = (lo + margin_px).ceil() as i64;
            let last = (hi - margin_px).floor() as i64;
            for line in first..=last {
                // The edge point on this line, by bisection along the edge.
                let at = |s: f64| project(cam, &pose, &(a + (b - a) * s)).unwrap();
                let (mut s0, mut s1) = (0.0, 1.0);
                let increasing = pb[major] > pa[major];
                for _ in 0..60 {
                    let mid = 0.5 * (s0 + s1);
                    if (at(mid)[major] < line as f64) == increasing {
                        s0 = mid;
                    } else {
                        s1 = mid;
                    }
                }
                let s = 0.5 * (s0 + s1);
                let p = at(s);
                let e = p[minor];
                let dir = if centre[minor] > e { 1.0 } else { -1.0 };
                // Slope of the edge against the scan line, and the frame's
                // width on this line (from the inner edge's projection).
                let t = at(s + 1e-4) - at(s - 1e-4);
                let slope = (t[minor] / t[major]).abs();
                let inward = (centre3 - (a + (b - a) * s)).normalize();
                let edge_dir = (b - a).normalize();
                let inward = (inward - edge_dir * inward.dot(&edge_dir)).normalize();
                let inner =
                    project(cam, &pose, &(a + (b - a) * s + inward * shape.frame_m)).unwrap();
                let width_px = (inner - p).norm() * (1.0 + slope * slope).sqrt();
                if width_px < 2.4 + slope {
                    continue;
                }
                let pixel = |k: i64| -> f64 {
                    let (u, v) = if along_rows { (k, line) } else { (line, k) };
                    linear(pair, &pair.on, gamma, u, v)
                };
                let out_k = (e - dir * 1.5).round() as i64;
                let in_k = (e + dir * (1.0 + 0.5 * slope)).round() as i64;
                let (i_out, i_in) = (pixel(out_k), pixel(in_k));
                if i_in - i_out < 0.05 {
                    continue;
                }
                let step = dir as i64;
                let mut covered = 0.0;
                let mut k = out_k;
                let mut crossing = None;
                let mut prev = (out_k, 0.0);
                loop {
                    let c = (pixel(k) - i_out) / (i_in - i_out);
                    covered += c;
                    if crossing.is_none() && c >= 0.5 && k != out_k {
                        let (pk, pc) = prev;
                        let f = (0.5 - pc) / (c - pc);
                        crossing = Some(pk as f64 + f * step as f64);
                    }
                    prev = (k, c);
                    if k == in_k {
                        break;
                    }
                    k += step;
                }
                let area_edge = if dir > 0.0 {
                    in_k as f64 + 0.5 - covered
                } else {
                    in_k as f64 - 0.5 + covered
                };
                let Some(crossing) = crossing else { continue };
                out.push(EdgeSample {
                    id: tm.id,
                    edge,
                    area_error_px: area_edge - e,
                    crossing_error_px: crossing - e,
                });
            }
        }
    }
    out
}

/// Mean, RMS and largest magnitude of a list of errors.
pub fn stats(errors: impl Iterator<Item = f64>) -> (f64, f64, f64, usize) {
    let v: Vec<f64> = errors.collect();
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let rms = (v.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let max = v.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    (mean, rms, max, v.len())
}

//! Inverse-mapping renderer of one exposure into a linear signal image:
//! every sub-sample ray of the camera's [`RayTable`] is intersected with the
//! occluders and the markers of the camera's floor, the marker pattern is
//! looked up analytically, and the pixel is the mean of its sub-samples
//! times the lens' relative illumination.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use retroloc_core::map::PlacedMarker;
use retroloc_core::{CameraModel, CellGrid, MarkerType};

use crate::light::{AmbientField, LedReturn};
use crate::occluder::{Occluder, OccluderShape};
use crate::rays::RayTable;

/// Inclusive pixel bounds `(u0, u1, v0, v1)` of an item in the image.
type Bounds = (usize, usize, usize, usize);

/// A marker transformed into the camera frame of one exposure.
#[derive(Debug, Clone)]
pub(crate) struct CameraMarker {
    ex: Vector3<f64>,
    ey: Vector3<f64>,
    normal: Vector3<f64>,
    ex_o: f64,
    ey_o: f64,
    normal_o: f64,
    shape: MarkerType,
    cells: CellGrid,
    bounds: Bounds,
}

/// An occluder transformed into the camera frame of one exposure.
#[derive(Debug, Clone)]
pub(crate) struct CameraOccluder {
    occluder: Occluder,
    eu: Vector3<f64>,
    ev: Vector3<f64>,
    normal: Vector3<f64>,
    eu_c: f64,
    ev_c: f64,
    normal_c: f64,
    bounds: Bounds,
}

/// What the camera sees at one exposure.
pub(crate) struct Exposure<'a> {
    /// The camera's rays.
    pub table: &'a RayTable,
    /// The true camera.
    pub camera: &'a CameraModel,
    /// Pose of the camera in its floor's frame.
    pub floor_from_camera: Isometry3<f64>,
    /// Height of the floor's ceiling plane, floor frame, metres.
    pub ceiling_z_m: f64,
    /// The exposure's ambient light.
    pub ambient: AmbientField,
    /// The LEDs' returns, `None` for the LED-off exposure.
    pub led: Option<LedReturn>,
    /// Markers of the camera's floor, facing the camera, in view.
    pub markers: Vec<CameraMarker>,
    /// Occluders in view.
    pub occluders: Vec<CameraOccluder>,
    /// Vignetting power (see [`crate::conditions::Sensor`]).
    pub vignetting_power: f64,
    /// Ambient signal of an occluder's underside.
    pub occluder_ambient: f64,
    /// Diffuse LED return of an occluder relative to the ceiling.
    pub occluder_led_ratio: f64,
}

/// Outline samples per marker edge used to bound its image (the lens bends
/// edges, so the corners alone do not bound it).
const OUTLINE_PER_EDGE: usize = 8;
/// Margin added around bounds, pixels.
const BOUNDS_MARGIN_PX: f64 = 2.0;

/// The image bounds of points of the camera frame: `None` if none of them
/// projects or the box misses the image, the whole image if only some
/// project (the item crosses the edge of the lens' field).
fn bounds_of(camera: &CameraModel, points_camera: &[Vector3<f64>]) -> Option<Bounds> {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let whole = (0, camera.width as usize - 1, 0, camera.height as usize - 1);
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut projected = 0;
    for p in points_camera {
        if let Some(px) = camera.project(p) {
            projected += 1;
            lo = [lo[0].min(px.x), lo[1].min(px.y)];
            hi = [hi[0].max(px.x), hi[1].max(px.y)];
        }
    }
    if projected == 0 {
        return None;
    }
    if projected < points_camera.len() {
        return Some(whole);
    }
    let (u0, v0) = (lo[0] - BOUNDS_MARGIN_PX, lo[1] - BOUNDS_MARGIN_PX);
    let (u1, v1) = (hi[0] + BOUNDS_MARGIN_PX, hi[1] + BOUNDS_MARGIN_PX);
    if u1 < -0.5 || v1 < -0.5 || u0 > w - 0.5 || v0 > h - 0.5 {
        return None;
    }
    let clamp = |x: f64, max: f64| x.round().clamp(0.0, max) as usize;
    Some((
        clamp(u0, w - 1.0),
        clamp(u1, w - 1.0),
        clamp(v0, h - 1.0),
        clamp(v1, h - 1.0),
    ))
}

impl CameraMarker {
    /// The marker seen from `camera_from_floor`, or `None` if it faces away
    /// or is out of view.
    pub(crate) fn new(
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        marker: &PlacedMarker,
        shape: MarkerType,
    ) -> Option<CameraMarker> {
        let camera_from_marker = camera_from_floor * marker.floor_from_marker;
        let r = camera_from_marker.rotation;
        let o = camera_from_marker.translation.vector;
        let (ex, ey, normal) = (r * Vector3::x(), r * Vector3::y(), r * Vector3::z());
        let normal_o = normal.dot(&o);
        // The camera must be on the reflective side: normal . (0 - o) > 0.
        if normal_o >= 0.0 {
            return None;
        }
        let h = shape.edge_m / 2.0;
        let corners = [[-h, h], [h, h], [h, -h], [-h, -h]];
        let mut outline = Vec::with_capacity(4 * OUTLINE_PER_EDGE);
        for i in 0..4 {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            for k in 0..OUTLINE_PER_EDGE {
                let t = k as f64 / OUTLINE_PER_EDGE as f64;
                let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
                outline.push(camera_from_marker * Point3::new(x, y, 0.0));
            }
        }
        let outline: Vec<Vector3<f64>> = outline.into_iter().map(|p| p.coords).collect();
        let bounds = bounds_of(camera, &outline)?;
        Some(CameraMarker {
            ex,
            ey,
            normal,
            ex_o: ex.dot(&o),
            ey_o: ey.dot(&o),
            normal_o,
            shape,
            cells: marker.cells,
            bounds,
        })
    }

    /// Depth (`Z` in the camera frame) at which the ray `(x, y, 1)` meets the
    /// marker's plane from the front, with the point in marker coordinates.
    #[inline]
    fn hit(&self, x: f64, y: f64) -> Option<(f64, f64, f64)> {
        let nd = self.normal.x * x + self.normal.y * y + self.normal.z;
        if nd >= 0.0 {
            return None;
        }
        let t = self.normal_o / nd;
        let mx = t * (self.ex.x * x + self.ex.y * y + self.ex.z) - self.ex_o;
        let my = t * (self.ey.x * x + self.ey.y * y + self.ey.z) - self.ey_o;
        Some((t, mx, my))
    }
}

impl CameraOccluder {
    /// The occluder seen from `camera_from_floor`, or `None` out of view.
    pub(crate) fn new(
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        occluder: &Occluder,
    ) -> Option<CameraOccluder> {
        let c = (camera_from_floor * occluder.centre_floor).coords;
        let eu = camera_from_floor.rotation * occluder.axis_u_floor.into_inner();
        let ev = camera_from_floor.rotation * occluder.axis_v_floor.into_inner();
        let normal = eu.cross(&ev);
        let outline: Vec<Vector3<f64>> = occluder
            .outline_floor(32)
            .iter()
            .map(|p| (camera_from_floor * p).coords)
            .collect();
        let bounds = bounds_of(camera, &outline)?;
        Some(CameraOccluder {
            occluder: *occluder,
            eu,
            ev,
            normal,
            eu_c: eu.dot(&c),
            ev_c: ev.dot(&c),
            normal_c: normal.dot(&c),
            bounds,
        })
    }

    /// Depth at which the ray `(x, y, 1)` meets the occluder, if it does.
    #[inline]
    fn hit(&self, x: f64, y: f64) -> Option<f64> {
        let nd = self.normal.x * x + self.normal.y * y + self.normal.z;
        if nd.abs() < 1e-12 {
            return None;
        }
        let t = self.normal_c / nd;
        if t <= 0.0 {
            return None;
        }
        let a = t * (self.eu.x * x + self.eu.y * y + self.eu.z) - self.eu_c;
        let b = t * (self.ev.x * x + self.ev.y * y + self.ev.z) - self.ev_c;
        let o = &self.occluder;
        let (p, q) = (a / o.half_u_m, b / o.half_v_m);
        let inside = match o.shape {
            OccluderShape::Ellipse => p * p + q * q <= 1.0,
            OccluderShape::Rectangle => p.abs() <= 1.0 && q.abs() <= 1.0,
        };
        inside.then_some(t)
    }

    /// Depth and cosine of incidence of the ray `(x, y, 1)` on the
    /// occluder's plane (for its diffuse LED return), hit or not.
    fn plane(&self, x: f64, y: f64) -> (f64, f64) {
        let nd = self.normal.x * x + self.normal.y * y + self.normal.z;
        let len = (x * x + y * y + 1.0).sqrt();
        let t = if nd.abs() > 1e-12 {
            (self.normal_c / nd).abs()
        } else {
            1.0
        };
        (t * len, nd.abs() / len)
    }
}

fn in_bounds(b: &Bounds, u: usize) -> bool {
    u >= b.0 && u <= b.1
}

impl Exposure<'_> {
    /// Renders the linear signal image, row-major, `width * height`.
    pub(crate) fn render_linear(&self) -> Vec<f32> {
        let (w, h) = (self.table.width as usize, self.table.height as usize);
        let mut image = vec![0f32; w * h];
        image
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(v, row)| self.render_row(v, row));
        image
    }

    /// Ambient plus diffuse LED light of the ceiling (or the background)
    /// along the ray `(x, y, 1)`.
    fn background(&self, x: f64, y: f64) -> f64 {
        let d_floor = self.floor_from_camera.rotation * Vector3::new(x, y, 1.0);
        let eye = self.floor_from_camera.translation.vector;
        let height_m = self.ceiling_z_m - eye.z;
        if d_floor.z <= 1e-9 || height_m <= 0.0 {
            return self.ambient.background();
        }
        let t = height_m / d_floor.z;
        let len = d_floor.norm();
        let distance_m = t * len;
        let footprint_m = distance_m / self.camera.fx.min(self.camera.fy);
        let mut s = self
            .ambient
            .ceiling(eye.x + t * d_floor.x, eye.y + t * d_floor.y, footprint_m);
        if let Some(led) = &self.led {
            s += led.diffuse(1.0, distance_m, d_floor.z / len, 1.0 / len);
        }
        s
    }

    fn render_row(&self, v: usize, row: &mut [f32]) {
        let markers: Vec<&CameraMarker> = self
            .markers
            .iter()
            .filter(|m| v >= m.bounds.2 && v <= m.bounds.3)
            .collect();
        let occluders: Vec<&CameraOccluder> = self
            .occluders
            .iter()
            .filter(|o| v >= o.bounds.2 && v <= o.bounds.3)
            .collect();
        let mut retro = Vec::with_capacity(markers.len());
        let mut occluder_signal = Vec::with_capacity(occluders.len());
        for (u, out) in row.iter_mut().enumerate() {
            let [cx, cy] = self.table.centre(u, v);
            if !cx.is_finite() {
                *out = 0.0;
                continue;
            }
            let (cx, cy) = (f64::from(cx), f64::from(cy));
            let background = self.background(cx, cy);
            let illumination = self.table.illumination(u, v, self.vignetting_power);
            let active_markers = markers.iter().any(|m| in_bounds(&m.bounds, u));
            let active_occluders = occluders.iter().any(|o| in_bounds(&o.bounds, u));
            if !(active_markers || active_occluders) {
                *out = (background * illumination) as f32;
                continue;
            }
            let len = (cx * cx + cy * cy + 1.0).sqrt();
            // Per-pixel light of each item, at the pixel centre's ray.
            retro.clear();
            if let Some(led) = &self.led {
                for m in &markers {
                    let value = if in_bounds(&m.bounds, u) {
                        match m.hit(cx, cy) {
                            Some((t, _, _)) => {
                                let cos_entrance =
                                    -(m.normal.x * cx + m.normal.y * cy + m.normal.z) / len;
                                led.retro(t * len, cos_entrance, 1.0 / len)
                            }
                            None => 0.0,
                        }
                    } else {
                        0.0
                    };
                    retro.push(value);
                }
            }
            occluder_signal.clear();
            for o in &occluders {
                let mut s = self.occluder_ambient;
                if let Some(led) = &self.led {
                    let (distance_m, cos_incidence) = o.plane(cx, cy);
                    s += led.diffuse(
                        self.occluder_led_ratio,
                        distance_m,
                        cos_incidence,
                        1.0 / len,
                    );
                }
                occluder_signal.push(s);
            }
            let samples = self.table.pixel_samples(u, v);
            let mut sum = 0.0;
            for &[sx, sy] in samples {
                if !sx.is_finite() {
                    sum += background;
                    continue;
                }
                let (sx, sy) = (f64::from(sx), f64::from(sy));
                let mut depth = f64::INFINITY;
                let mut value = background;
                for (i, o) in occluders.iter().enumerate() {
                    if !in_bounds(&o.bounds, u) {
                        continue;
                    }
                    if let Some(t) = o.hit(sx, sy)
                        && t < depth
                    {
                        depth = t;
                        value = occluder_signal[i];
                    }
                }
                if self.led.is_some() {
                    for (i, m) in markers.iter().enumerate() {
                        if !in_bounds(&m.bounds, u) {
                            continue;
                        }
                        let Some((t, mx, my)) = m.hit(sx, sy) else {
                            continue;
                        };
                        if t < depth && m.shape.is_reflective(&m.cells, mx, my) {
                            depth = t;
                            value = background + retro[i];
                        }
                    }
                }
                sum += value;
            }
            *out = (sum / samples.len() as f64 * illumination) as f32;
        }
    }
}

//! Pixel <-> ideal (undistorted) coordinates for the detector.
//!
//! With a camera model, "ideal" is the normalized pinhole plane, where the
//! marker's straight edges are straight; without one, ideal is the pixel
//! plane itself. Undistortion starts from a per-pixel table and finishes
//! with one Newton step on the exact model, so it is both fast and exact.

use nalgebra::{Matrix2, Point2, Vector2};

use crate::camera::CameraModel;

/// How the detector maps pixels to the plane where edges are straight.
#[derive(Debug, Clone)]
pub struct Lens {
    camera: Option<CameraModel>,
    /// Ideal coordinates of every pixel centre, x then y, row-major.
    table: Vec<[f32; 2]>,
    width: usize,
    height: usize,
}

/// `j^-1 e` for a 2 x 2 Jacobian, or `None` where it is singular.
#[inline]
fn solve2(j: &Matrix2<f64>, e: Vector2<f64>) -> Option<Vector2<f64>> {
    let det = j.m11 * j.m22 - j.m12 * j.m21;
    if det.abs() < 1e-12 {
        return None;
    }
    Some(Vector2::new(j.m22 * e.x - j.m12 * e.y, j.m11 * e.y - j.m21 * e.x) / det)
}

/// One Newton step of `distort(p) = target` (normalized coordinates) from
/// `p`; `None` where the distortion's Jacobian is singular.
#[inline]
fn newton_step(cam: &CameraModel, p: Vector2<f64>, target: Vector2<f64>) -> Option<Vector2<f64>> {
    let (d, j) = cam.dist.distort_with_jacobian(p);
    Some(p - solve2(&j, d - target)?)
}

impl Lens {
    /// The identity lens: ideal coordinates are pixels.
    pub fn pinhole() -> Self {
        Lens {
            camera: None,
            table: Vec::new(),
            width: 0,
            height: 0,
        }
    }

    /// A lens for a calibrated camera (builds the undistortion table).
    pub fn for_camera(camera: &CameraModel) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut table = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let p = camera
                    .undistort_pixel(Point2::new(x as f64, y as f64))
                    .unwrap_or_else(|| camera.pixel_to_normalized(Point2::new(x as f64, y as f64)));
                table.push([p.x as f32, p.y as f32]);
            }
        }
        Lens {
            camera: Some(camera.clone()),
            table,
            width: w,
            height: h,
        }
    }

    /// The camera, if any.
    pub fn camera(&self) -> Option<&CameraModel> {
        self.camera.as_ref()
    }

    /// Pixels per ideal unit near the image centre (the focal length, or 1).
    pub fn scale(&self) -> f64 {
        self.camera.as_ref().map_or(1.0, |c| (c.fx * c.fy).sqrt())
    }

    /// Ideal coordinates of a pixel position.
    pub fn to_ideal(&self, px: Point2<f64>) -> Option<Vector2<f64>> {
        let Some(cam) = &self.camera else {
            return Some(px.coords);
        };
        // Bilinear start from the table, then one Newton step on the model.
        let fx = px.x.clamp(0.0, (self.width - 1) as f64);
        let fy = px.y.clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let t = |x: usize, y: usize| {
            let v = self.table[y * self.width + x];
            Vector2::new(f64::from(v[0]), f64::from(v[1]))
        };
        let top = t(x0, y0) * (1.0 - ax) + t(x1, y0) * ax;
        let bottom = t(x0, y1) * (1.0 - ax) + t(x1, y1) * ax;
        let mut p = top * (1.0 - ay) + bottom * ay;
        // The table is good to ~1e-4; Newton converges quadratically, so one
        // step reaches ~1e-8 and a second makes it exact to rounding.
        let target = cam.pixel_to_normalized(px);
        for _ in 0..2 {
            p = newton_step(cam, p, target)?;
        }
        Some(p)
    }

    /// Ideal coordinates of a pixel position `px` near a point whose ideal
    /// coordinates `near` and pixel position `near_px` are known, with the
    /// distortion's Jacobian `jac` there (from [`Self::to_pixel_jacobian`]):
    /// the linear step from it is good to ~1e-5 within a few pixels, so one
    /// Newton step on the exact model reaches ~1e-9 (a few micro-pixels),
    /// without the table's scattered reads. Farther than 8 px, or where the
    /// Jacobian is singular, it falls back to [`Self::to_ideal`].
    #[inline]
    pub fn to_ideal_near(
        &self,
        px: Point2<f64>,
        near: Vector2<f64>,
        near_px: Point2<f64>,
        jac: &Matrix2<f64>,
    ) -> Option<Vector2<f64>> {
        let Some(cam) = &self.camera else {
            return Some(px.coords);
        };
        let dp = px - near_px;
        let step = if dp.norm_squared() > 64.0 {
            None
        } else {
            solve2(jac, Vector2::new(dp.x / cam.fx, dp.y / cam.fy))
        };
        let Some(step) = step else {
            return self.to_ideal(px);
        };
        newton_step(cam, near + step, cam.pixel_to_normalized(px))
    }

    /// Pixel position of ideal coordinates and the distortion's Jacobian
    /// there (normalized units; the identity without a camera), for
    /// [`Self::to_ideal_near`].
    #[inline]
    pub fn to_pixel_jacobian(&self, ideal: Vector2<f64>) -> (Point2<f64>, Matrix2<f64>) {
        match &self.camera {
            Some(cam) => {
                let (d, j) = cam.dist.distort_with_jacobian(ideal);
                (cam.normalized_to_pixel(d), j)
            }
            None => (Point2::from(ideal), Matrix2::identity()),
        }
    }

    /// Pixel position of ideal coordinates (inlined: the decode stage maps
    /// about a hundred points a quad through it).
    #[inline]
    pub fn to_pixel(&self, ideal: Vector2<f64>) -> Point2<f64> {
        match &self.camera {
            Some(cam) => cam.normalized_to_pixel(cam.dist.distort(ideal)),
            None => Point2::from(ideal),
        }
    }

    /// Pixels per ideal unit at an ideal point (the local magnification).
    pub fn local_scale(&self, ideal: Vector2<f64>) -> f64 {
        match &self.camera {
            Some(cam) => {
                let (_, j) = cam.dist.distort_with_jacobian(ideal);
                (j.determinant().abs() * cam.fx * cam.fy).sqrt()
            }
            None => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_lens_matches_exact_undistortion() {
        let cam = CameraModel::reference();
        let lens = Lens::for_camera(&cam);
        for (u, v) in [
            (0.3, 0.2),
            (100.7, 50.1),
            (639.0, 479.0),
            (320.0, 240.0),
            (610.4, 20.9),
        ] {
            let p = Point2::new(u, v);
            let a = lens.to_ideal(p).unwrap();
            let b = cam.undistort_pixel(p).unwrap();
            assert!(
                (a - b).norm() * 382.0 < 1e-6,
                "{u},{v}: {}",
                (a - b).norm() * 382.0
            );
            assert!((lens.to_pixel(a) - p).norm() < 1e-6);
            // From a point up to 5 px away, through its Jacobian.
            for (dx, dy) in [(3.0, -4.0), (-0.7, 0.2), (0.0, 5.0)] {
                let q = Point2::new(u + dx, v + dy);
                let Some(qi) = lens.to_ideal(q) else { continue };
                let (qp, j) = lens.to_pixel_jacobian(qi);
                let c = lens.to_ideal_near(p, qi, qp, &j).unwrap();
                assert!((c - b).norm() * 382.0 < 1e-5, "{u},{v} from {dx},{dy}");
            }
        }
    }
}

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

/// Most points a [`NearBatch`] holds (a side's scanlines).
pub const BATCH: usize = 64;

/// A batch of points known in ideal and pixel coordinates, with the
/// distortion's Jacobian at each: [`Lens::to_pixel_jacobian`] and
/// [`Lens::to_ideal_near`] for many points at once. One lane a point, in
/// structure-of-arrays form, so that the lens arithmetic runs in branch-free
/// loops that vectorize; each lane does the scalar functions' operations in
/// their order, so the results are bit-identical to theirs.
#[derive(Debug, Clone)]
pub struct NearBatch {
    /// Ideal coordinates, x then y.
    pub ideal: [[f64; BATCH]; 2],
    /// Pixel positions, x then y (from [`Lens::to_pixel_jacobian_batch`]).
    pub px: [[f64; BATCH]; 2],
    /// The Jacobian's entries m11, m12 (= m21), m22.
    jac: [[f64; BATCH]; 3],
    /// Scratch of [`Lens::to_ideal_near_batch`]: the Newton step's start,
    /// its target, the distortion there and its Jacobian.
    start: [[f64; BATCH]; 2],
    target: [[f64; BATCH]; 2],
    start_dist: [[f64; BATCH]; 2],
    start_jac: [[f64; BATCH]; 3],
    /// Per lane: bit 0 set if it falls back to [`Lens::to_ideal`], bit 1
    /// if the Newton step's Jacobian is singular.
    outcome: [u8; BATCH],
}

impl Default for NearBatch {
    fn default() -> Self {
        let lanes = [0.0; BATCH];
        NearBatch {
            ideal: [lanes; 2],
            px: [lanes; 2],
            jac: [lanes; 3],
            start: [lanes; 2],
            target: [lanes; 2],
            start_dist: [lanes; 2],
            start_jac: [lanes; 3],
            outcome: [0; BATCH],
        }
    }
}

impl NearBatch {
    /// Copies lane `from` (ideal, pixel, Jacobian) to lane `to`, to pack the
    /// lanes still wanted at the front.
    #[inline]
    pub fn move_lane(&mut self, from: usize, to: usize) {
        if from == to {
            return;
        }
        for a in self
            .ideal
            .iter_mut()
            .chain(&mut self.px)
            .chain(&mut self.jac)
        {
            a[to] = a[from];
        }
    }
}

/// `j^-1 e` for a 2 x 2 Jacobian, or `None` where it is singular. One
/// division (the determinant's reciprocal), as the batch's lanes take it:
/// the edge stage maps a point a scanline through this twice.
#[inline]
fn solve2(j: &Matrix2<f64>, e: Vector2<f64>) -> Option<Vector2<f64>> {
    let det = j.m11 * j.m22 - j.m12 * j.m21;
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    Some(Vector2::new(
        (j.m22 * e.x - j.m12 * e.y) * inv,
        (j.m11 * e.y - j.m21 * e.x) * inv,
    ))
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
        // Reciprocals of the focal lengths, as the batch takes them.
        let (ifx, ify) = (1.0 / cam.fx, 1.0 / cam.fy);
        let step = if dp.norm_squared() > 64.0 {
            None
        } else {
            solve2(jac, Vector2::new(dp.x * ifx, dp.y * ify))
        };
        let Some(step) = step else {
            return self.to_ideal(px);
        };
        let target = Vector2::new((px.x - cam.cx) * ifx, (px.y - cam.cy) * ify);
        newton_step(cam, near + step, target)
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

    /// [`Self::to_pixel_jacobian`] of the first `n` lanes of `batch`: from
    /// their ideal coordinates, their pixel positions and Jacobians. Always
    /// inlined, so it is compiled for the caller's instruction set.
    #[inline(always)]
    pub fn to_pixel_jacobian_batch(&self, batch: &mut NearBatch, n: usize) {
        let n = n.min(BATCH);
        let [x, y] = &batch.ideal;
        let [px, py] = &mut batch.px;
        let [m11, m12, m22] = &mut batch.jac;
        let Some(cam) = &self.camera else {
            px[..n].copy_from_slice(&x[..n]);
            py[..n].copy_from_slice(&y[..n]);
            m11[..n].fill(1.0);
            m12[..n].fill(0.0);
            m22[..n].fill(1.0);
            return;
        };
        cam.dist.distort_with_jacobian_lanes(
            &x[..n],
            &y[..n],
            [&mut px[..], &mut py[..]],
            [&mut m11[..], &mut m12[..], &mut m22[..]],
        );
        cam.normalized_to_pixel_lanes(&mut px[..n], &mut py[..n]);
    }

    /// [`Self::to_ideal_near`] of pixel positions `px_x[i]`, `px_y[i]` from
    /// lanes `i` of `batch` (filled by [`Self::to_pixel_jacobian_batch`]):
    /// `found(i, ideal)` for each lane that maps, in lane order. The lanes
    /// that take [`Self::to_ideal`] instead (far from theirs, or at a
    /// singular Jacobian) are mapped by it one by one. Always inlined, so
    /// it is compiled for the caller's instruction set.
    #[inline(always)]
    pub fn to_ideal_near_batch(
        &self,
        batch: &mut NearBatch,
        px_x: &[f64],
        px_y: &[f64],
        mut found: impl FnMut(usize, Vector2<f64>),
    ) {
        let n = px_x.len().min(BATCH);
        let (px_x, px_y) = (&px_x[..n], &px_y[..n]);
        let Some(cam) = &self.camera else {
            for i in 0..n {
                found(i, Vector2::new(px_x[i], px_y[i]));
            }
            return;
        };
        // The linear step from the lane's point through its Jacobian
        // (solve2 written out), and the Newton step's target.
        let NearBatch {
            ideal: [x, y],
            px: [nx, ny],
            jac: [m11, m12, m22],
            start: [sx, sy],
            target: [tx, ty],
            start_dist: [dx, dy],
            start_jac: [j11, j12, j22],
            outcome,
        } = batch;
        // One division a lane: the reciprocals of the focal lengths are
        // taken once, and the determinant's once a lane.
        let (ifx, ify) = (1.0 / cam.fx, 1.0 / cam.fy);
        for i in 0..n {
            let (dpx, dpy) = (px_x[i] - nx[i], px_y[i] - ny[i]);
            let far = dpx * dpx + dpy * dpy > 64.0;
            let (ex, ey) = (dpx * ifx, dpy * ify);
            let det = m11[i] * m22[i] - m12[i] * m12[i];
            let singular = det.abs() < 1e-12;
            let inv = 1.0 / det;
            sx[i] = x[i] + (m22[i] * ex - m12[i] * ey) * inv;
            sy[i] = y[i] + (m11[i] * ey - m12[i] * ex) * inv;
            tx[i] = (px_x[i] - cam.cx) * ifx;
            ty[i] = (px_y[i] - cam.cy) * ify;
            outcome[i] = u8::from(far | singular);
        }
        cam.dist.distort_with_jacobian_lanes(
            &sx[..n],
            &sy[..n],
            [&mut dx[..], &mut dy[..]],
            [&mut j11[..], &mut j12[..], &mut j22[..]],
        );
        // newton_step, lane-wise: the start less the Jacobian's solve of
        // the error, into the start.
        for i in 0..n {
            let (ex, ey) = (dx[i] - tx[i], dy[i] - ty[i]);
            let det = j11[i] * j22[i] - j12[i] * j12[i];
            let singular = det.abs() < 1e-12;
            let inv = 1.0 / det;
            sx[i] -= (j22[i] * ex - j12[i] * ey) * inv;
            sy[i] -= (j11[i] * ey - j12[i] * ex) * inv;
            outcome[i] |= 2 * u8::from(singular);
        }
        // (No Option in between: built on the stack from two halves and
        // read back whole, it stalled the store forwarding.)
        for i in 0..n {
            if outcome[i] == 0 {
                found(i, Vector2::new(sx[i], sy[i]));
            } else if outcome[i] & 1 == 1 {
                if let Some(ideal) = self.to_ideal(Point2::new(px_x[i], px_y[i])) {
                    found(i, ideal);
                }
            }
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

    /// [`Self::to_pixel`] of every lane `i` of `x`, `y` (all slices of one
    /// length) into `px[i]`, `py[i]`, bit-identical, in loops that
    /// vectorize. Always inlined, so it is compiled for the caller's
    /// instruction set.
    #[inline(always)]
    pub fn to_pixel_lanes(&self, x: &[f64], y: &[f64], px: &mut [f64], py: &mut [f64]) {
        let n = x.len();
        let (y, px, py) = (&y[..n], &mut px[..n], &mut py[..n]);
        let Some(cam) = &self.camera else {
            px.copy_from_slice(x);
            py.copy_from_slice(y);
            return;
        };
        cam.dist.distort_lanes(x, y, px, py);
        cam.normalized_to_pixel_lanes(px, py);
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

    #[test]
    fn batch_is_bit_identical_to_the_scalar_functions() {
        let rational = crate::camera::Distortion::from_opencv(&[
            -0.1, 0.02, 0.001, -0.0008, 0.0, 0.05, 0.001, 0.0,
        ])
        .unwrap();
        let rational = CameraModel::new(640, 480, [400.0, 401.0, 320.2, 241.1], rational).unwrap();
        for lens in [
            Lens::pinhole(),
            Lens::for_camera(&CameraModel::reference()),
            Lens::for_camera(&rational),
        ] {
            // Points over the image, each read back from a pixel a few
            // pixels away, some beyond the 8 px of the linear step.
            let mut batch = NearBatch::default();
            let (mut px, mut py) = (Vec::new(), Vec::new());
            for i in 0..BATCH {
                let p = Point2::new(5.0 + 9.7 * i as f64, 3.0 + 7.3 * i as f64);
                let q = lens.to_ideal(p).unwrap();
                (batch.ideal[0][i], batch.ideal[1][i]) = (q.x, q.y);
                let off = if i % 7 == 3 {
                    9.0
                } else {
                    0.37 * (i % 5) as f64
                };
                px.push(p.x + off);
                py.push(p.y - 0.5 * off);
            }
            lens.to_pixel_jacobian_batch(&mut batch, BATCH);
            let mut mapped = Vec::new();
            lens.to_ideal_near_batch(&mut batch, &px, &py, |i, q| mapped.push((i, q)));
            let mut want = Vec::new();
            for i in 0..BATCH {
                let q = Vector2::new(batch.ideal[0][i], batch.ideal[1][i]);
                let (p, j) = lens.to_pixel_jacobian(q);
                assert_eq!(p.x.to_bits(), batch.px[0][i].to_bits());
                assert_eq!(p.y.to_bits(), batch.px[1][i].to_bits());
                if let Some(c) = lens.to_ideal_near(Point2::new(px[i], py[i]), q, p, &j) {
                    want.push((i, c));
                }
            }
            let bits = |v: &[(usize, Vector2<f64>)]| {
                v.iter()
                    .map(|(i, q)| (*i, q.x.to_bits(), q.y.to_bits()))
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&mapped), bits(&want));
        }
    }
}

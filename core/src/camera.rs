//! The OpenCV pinhole + distortion camera model (FORMATS.md §3): projection,
//! exact iterative undistortion, and rays through pixels.
//!
//! Distortion is OpenCV's `[k1, k2, p1, p2, k3]`, optionally with the
//! rational terms `k4, k5, k6`. The model is only one-to-one inside a radius
//! where the radial mapping keeps growing; beyond it real lenses show nothing
//! and the polynomial folds back, so points there are refused.

use nalgebra::{Matrix2, Point2, Vector2, Vector3};

use crate::error::{Error, Result};

/// OpenCV distortion coefficients; absent terms are zero.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial r^2 term.
    pub k1: f64,
    /// Radial r^4 term.
    pub k2: f64,
    /// First tangential term.
    pub p1: f64,
    /// Second tangential term.
    pub p2: f64,
    /// Radial r^6 term.
    pub k3: f64,
    /// Rational denominator r^2 term.
    pub k4: f64,
    /// Rational denominator r^4 term.
    pub k5: f64,
    /// Rational denominator r^6 term.
    pub k6: f64,
}

impl Distortion {
    /// From OpenCV's coefficient list (0 to 8 terms; a shorter list means the
    /// missing terms are 0). Longer lists are accepted only if the extra
    /// (thin-prism, tilt) terms are all zero, since they are not modelled.
    pub fn from_opencv(coeffs: &[f64]) -> Result<Self> {
        if coeffs.iter().any(|c| !c.is_finite()) {
            return Err(Error::InvalidCamera(
                "distortion coefficients must be finite".into(),
            ));
        }
        if coeffs.len() > 8 && coeffs[8..].iter().any(|&c| c != 0.0) {
            return Err(Error::InvalidCamera(format!(
                "{} distortion terms given; only [k1, k2, p1, p2, k3, k4, k5, k6] are modelled",
                coeffs.len()
            )));
        }
        let c = |i: usize| coeffs.get(i).copied().unwrap_or(0.0);
        Ok(Distortion {
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
            k4: c(5),
            k5: c(6),
            k6: c(7),
        })
    }

    /// The coefficients in OpenCV order, the rational terms only if used.
    pub fn to_opencv(&self) -> Vec<f64> {
        let mut v = vec![self.k1, self.k2, self.p1, self.p2, self.k3];
        if self.is_rational() {
            v.extend([self.k4, self.k5, self.k6]);
        }
        v
    }

    /// Whether the rational denominator is in use.
    #[inline]
    pub fn is_rational(&self) -> bool {
        self.k4 != 0.0 || self.k5 != 0.0 || self.k6 != 0.0
    }

    /// Radial factor and its derivative with respect to r^2.
    #[inline]
    fn radial(&self, r2: f64) -> (f64, f64) {
        if self.is_rational() {
            self.radial_of::<true>(r2)
        } else {
            self.radial_of::<false>(r2)
        }
    }

    /// [`Self::radial`] for the model chosen at compile time, so that a loop
    /// over many points holds no branch on it.
    #[inline(always)]
    fn radial_of<const RATIONAL: bool>(&self, r2: f64) -> (f64, f64) {
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let num = 1.0 + self.k1 * r2 + self.k2 * r4 + self.k3 * r6;
        let dnum = self.k1 + 2.0 * self.k2 * r2 + 3.0 * self.k3 * r4;
        if !RATIONAL {
            // The common polynomial model: no divisions (this runs for
            // every point of every projection and undistortion).
            return (num, dnum);
        }
        let den = 1.0 + self.k4 * r2 + self.k5 * r4 + self.k6 * r6;
        let dden = self.k4 + 2.0 * self.k5 * r2 + 3.0 * self.k6 * r4;
        (num / den, (dnum * den - num * dden) / (den * den))
    }

    /// Distorts an ideal normalized point `(x, y) = (X/Z, Y/Z)`.
    #[inline]
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let (k, _) = self.radial(r2);
        let [dx, dy] = self.distorted(x, y, r2, k);
        Vector2::new(dx, dy)
    }

    /// The distorted point of `(x, y)` (with `r2 = x^2 + y^2`) from its
    /// radial factor `k`: the one copy of the formula every distortion
    /// function uses.
    #[inline(always)]
    fn distorted(&self, x: f64, y: f64, r2: f64, k: f64) -> [f64; 2] {
        [
            x * k + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * k + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        ]
    }

    /// The distorted point and the Jacobian of [`Self::distort`] at `p`
    /// (always inlined: the detector's edge stage calls it twice a
    /// scanline, and the call's spills cost about as much as its work).
    #[inline(always)]
    pub fn distort_with_jacobian(&self, p: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let [dx, dy, j11, j12, j22] = self.distort_parts(p.x, p.y, |r2| self.radial(r2));
        // The Jacobian is symmetric: both off-diagonal entries are the same
        // expression.
        (Vector2::new(dx, dy), Matrix2::new(j11, j12, j12, j22))
    }

    /// [`Self::distort_with_jacobian`] of every lane `i` of `x`, `y` (the
    /// ideal points; all slices of one length): the distorted point into
    /// `d[0][i]`, `d[1][i]`, the Jacobian's entries m11, m12 (= m21), m22
    /// into `j[0][i]`, `j[1][i]`, `j[2][i]`. Each lane runs the scalar
    /// function's operations in its order (bit-identical results); the
    /// loop has no branch, so it vectorizes. Always inlined, so it is
    /// compiled for the caller's instruction set.
    #[inline(always)]
    pub fn distort_with_jacobian_lanes(
        &self,
        x: &[f64],
        y: &[f64],
        d: [&mut [f64]; 2],
        j: [&mut [f64]; 3],
    ) {
        if self.is_rational() {
            self.distort_lanes_of::<true>(x, y, d, j);
        } else {
            self.distort_lanes_of::<false>(x, y, d, j);
        }
    }

    /// [`Self::distort`] of every lane `i` of `x`, `y` (all slices of one
    /// length) into `dx[i]`, `dy[i]`, each lane with the scalar function's
    /// operations in its order (bit-identical); branch-free, so the loop
    /// vectorizes. Always inlined, so it is compiled for the caller's
    /// instruction set.
    #[inline(always)]
    pub fn distort_lanes(&self, x: &[f64], y: &[f64], dx: &mut [f64], dy: &mut [f64]) {
        if self.is_rational() {
            self.distort_point_lanes_of::<true>(x, y, dx, dy);
        } else {
            self.distort_point_lanes_of::<false>(x, y, dx, dy);
        }
    }

    /// [`Self::distort_lanes`] for one model.
    #[inline(always)]
    fn distort_point_lanes_of<const RATIONAL: bool>(
        &self,
        x: &[f64],
        y: &[f64],
        dx: &mut [f64],
        dy: &mut [f64],
    ) {
        let n = x.len();
        let (y, dx, dy) = (&y[..n], &mut dx[..n], &mut dy[..n]);
        for i in 0..n {
            let (x, y) = (x[i], y[i]);
            let r2 = x * x + y * y;
            let (k, _) = self.radial_of::<RATIONAL>(r2);
            [dx[i], dy[i]] = self.distorted(x, y, r2, k);
        }
    }

    /// [`Self::distort_with_jacobian_lanes`] for one model.
    #[inline(always)]
    fn distort_lanes_of<const RATIONAL: bool>(
        &self,
        x: &[f64],
        y: &[f64],
        [dx, dy]: [&mut [f64]; 2],
        [j11, j12, j22]: [&mut [f64]; 3],
    ) {
        // One length for all, so the loop's bounds checks fold away.
        let n = x.len();
        let (y, dx, dy) = (&y[..n], &mut dx[..n], &mut dy[..n]);
        let (j11, j12, j22) = (&mut j11[..n], &mut j12[..n], &mut j22[..n]);
        for i in 0..n {
            let [a, b, c, e, f] =
                self.distort_parts(x[i], y[i], |r2| self.radial_of::<RATIONAL>(r2));
            (dx[i], dy[i], j11[i], j12[i], j22[i]) = (a, b, c, e, f);
        }
    }

    /// The arithmetic of [`Self::distort_with_jacobian`] at `(x, y)`, with
    /// the radial factor from `radial`: `[x', y', m11, m12, m22]`.
    #[inline(always)]
    fn distort_parts(&self, x: f64, y: f64, radial: impl Fn(f64) -> (f64, f64)) -> [f64; 5] {
        let r2 = x * x + y * y;
        let (k, dk) = radial(r2);
        let [dx, dy] = self.distorted(x, y, r2, k);
        [
            dx,
            dy,
            k + 2.0 * x * x * dk + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            2.0 * x * y * dk + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            k + 2.0 * y * y * dk + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        ]
    }

    /// The largest ideal radius (r = |(x, y)|, up to `limit`) below which the
    /// radial mapping `r -> r k(r^2)` still grows.
    fn monotone_radius(&self, limit: f64) -> f64 {
        let steps = 20_000;
        let mut prev = 0.0;
        for i in 1..=steps {
            let r = limit * f64::from(i) / f64::from(steps);
            let (k, _) = self.radial(r * r);
            let rd = r * k;
            if rd <= prev || !rd.is_finite() {
                return limit * f64::from(i - 1) / f64::from(steps);
            }
            prev = rd;
        }
        limit
    }
}

/// The encoding gamma assumed for a camera whose file states none: most
/// cameras encode their 8-bit output with about 2.2.
pub const DEFAULT_GAMMA: f64 = 2.2;

/// The encoding gammas a camera may state: no camera encodes outside them.
pub const GAMMA_RANGE: std::ops::RangeInclusive<f64> = 0.2..=5.0;

/// Whether `gamma` is one a camera may state (finite, in [`GAMMA_RANGE`]).
pub fn is_valid_gamma(gamma: f64) -> bool {
    gamma.is_finite() && GAMMA_RANGE.contains(&gamma)
}

/// A calibrated camera: image size, intrinsics and distortion.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels (pixel centres are integers).
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Lens distortion.
    pub dist: Distortion,
    /// The encoding gamma of the camera's 8-bit output (2.2 for most
    /// cameras, 1.0 for a linear sensor) when the camera file states it;
    /// `None` leaves it to the detector's configuration (default 2.2). Set
    /// it with [`CameraModel::with_gamma`].
    pub gamma: Option<f64>,
    /// Ideal (undistorted) normalized radius beyond which the model is not
    /// one-to-one; points outside are refused.
    max_radius: f64,
}

/// Convergence threshold of the undistortion, in normalized units
/// (1e-11 is below 1e-8 px for any real focal length).
const UNDISTORT_TOLERANCE: f64 = 1e-11;

impl CameraModel {
    /// A validated camera model.
    pub fn new(
        width: u32,
        height: u32,
        [fx, fy, cx, cy]: [f64; 4],
        dist: Distortion,
    ) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidCamera(format!(
                "image size {width}x{height} is empty"
            )));
        }
        for (name, v) in [("fx", fx), ("fy", fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidCamera(format!(
                    "{name} must be positive, got {v}"
                )));
            }
        }
        for (name, v) in [("cx", cx), ("cy", cy)] {
            if !v.is_finite() {
                return Err(Error::InvalidCamera(format!("{name} must be finite")));
            }
        }
        // 10 in normalized units is 84 degrees off axis: far beyond any lens
        // this model describes well.
        let max_radius = dist.monotone_radius(10.0);
        if max_radius <= 0.0 {
            return Err(Error::InvalidCamera(
                "distortion folds back at the image centre".into(),
            ));
        }
        let cam = CameraModel {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            dist,
            gamma: None,
            max_radius,
        };
        Ok(cam)
    }

    /// The same camera with its output's encoding gamma stated; refused
    /// outside [`GAMMA_RANGE`].
    pub fn with_gamma(mut self, gamma: f64) -> Result<Self> {
        if !is_valid_gamma(gamma) {
            return Err(Error::InvalidCamera(format!(
                "gamma must lie between {} and {}, got {gamma}",
                GAMMA_RANGE.start(),
                GAMMA_RANGE.end()
            )));
        }
        self.gamma = Some(gamma);
        Ok(self)
    }

    /// The reference wearable camera of FORMATS.md §3: 640 x 480, f = 382 px
    /// (92.6 degrees diagonal as a pinhole), real barrel distortion.
    pub fn reference() -> Self {
        let dist = Distortion {
            k1: -0.28,
            k2: 0.09,
            k3: -0.012,
            ..Distortion::default()
        };
        // The numbers are valid by construction; fall back to a plain pinhole
        // rather than panic if that ever changes.
        CameraModel::new(640, 480, [382.0, 382.0, 319.5, 239.5], dist).unwrap_or(CameraModel {
            width: 640,
            height: 480,
            fx: 382.0,
            fy: 382.0,
            cx: 319.5,
            cy: 239.5,
            dist: Distortion::default(),
            gamma: None,
            max_radius: 10.0,
        })
    }

    /// The ideal normalized radius beyond which points are refused.
    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    /// Pixel of a distorted normalized point.
    pub fn normalized_to_pixel(&self, d: Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy)
    }

    /// [`Self::normalized_to_pixel`] of every lane `i` of `x`, `y` (slices
    /// of one length), in place.
    #[inline(always)]
    pub fn normalized_to_pixel_lanes(&self, x: &mut [f64], y: &mut [f64]) {
        for (px, py) in x.iter_mut().zip(y.iter_mut()) {
            (*px, *py) = (self.fx * *px + self.cx, self.fy * *py + self.cy);
        }
    }

    /// Distorted normalized point of a pixel.
    pub fn pixel_to_normalized(&self, px: Point2<f64>) -> Vector2<f64> {
        Vector2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy)
    }

    /// Projects a point of the camera frame C to pixels; `None` behind the
    /// camera or outside the lens model's valid field.
    pub fn project(&self, p_camera: &Vector3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= 0.0 {
            return None;
        }
        let n = Vector2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        if n.norm_squared() > self.max_radius * self.max_radius {
            return None;
        }
        Some(self.normalized_to_pixel(self.dist.distort(n)))
    }

    /// The ideal normalized point `(X/Z, Y/Z)` whose distorted image is the
    /// distorted normalized point `d`, by Newton's method on the exact
    /// model; `None` where the model cannot be inverted.
    pub fn undistort_normalized(&self, d: Vector2<f64>) -> Option<Vector2<f64>> {
        // Start from a radial-only guess refined by two fixed-point steps
        // (cheap: no Jacobian; they save about one Newton step in the
        // corners of the reference lens), then Newton on the full model.
        let mut p = d;
        for _ in 0..3 {
            let (k, _) = self.dist.radial(p.norm_squared());
            if k > 0.1 {
                p = d / k;
            }
        }
        for _ in 0..50 {
            let r2 = p.norm_squared();
            if r2 > self.max_radius * self.max_radius {
                // Pull back inside the valid field and keep iterating.
                p *= 0.98 * self.max_radius / r2.sqrt();
            }
            let (f, j) = self.dist.distort_with_jacobian(p);
            let e = f - d;
            if e.norm_squared() < UNDISTORT_TOLERANCE * UNDISTORT_TOLERANCE {
                return (p.norm() <= self.max_radius).then_some(p);
            }
            // The 2 x 2 Newton step by Cramer's rule (this runs for every
            // detected point of every observation the server solves).
            let det = j[(0, 0)] * j[(1, 1)] - j[(0, 1)] * j[(1, 0)];
            if !det.is_normal() {
                return None;
            }
            p.x -= (j[(1, 1)] * e.x - j[(0, 1)] * e.y) / det;
            p.y -= (j[(0, 0)] * e.y - j[(1, 0)] * e.x) / det;
            if !p.x.is_finite() || !p.y.is_finite() {
                return None;
            }
            // Newton converges quadratically: from an error below 1e-8, with
            // the model well conditioned here (the lens is near 1:1 away
            // from its fold), the step just taken leaves about 1e-16, far
            // below the tolerance, so the check would only cost one more
            // evaluation.
            if e.norm_squared() < 1e-16 && det > 0.05 {
                return (p.norm() <= self.max_radius).then_some(p);
            }
        }
        let (f, _) = self.dist.distort_with_jacobian(p);
        ((f - d).norm() < 1e-9 && p.norm() <= self.max_radius).then_some(p)
    }

    /// Ideal normalized point of a pixel of the distorted image.
    pub fn undistort_pixel(&self, px: Point2<f64>) -> Option<Vector2<f64>> {
        self.undistort_normalized(self.pixel_to_normalized(px))
    }

    /// Unit ray in C through a pixel.
    pub fn ray(&self, px: Point2<f64>) -> Option<Vector3<f64>> {
        self.undistort_pixel(px)
            .map(|n| Vector3::new(n.x, n.y, 1.0).normalize())
    }

    /// Whether a pixel position lies inside the image (pixel centres are
    /// integers, so the image spans -0.5 .. size - 0.5).
    pub fn contains(&self, px: Point2<f64>) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < f64::from(self.width) - 0.5
            && px.y < f64::from(self.height) - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rational() -> CameraModel {
        let d =
            Distortion::from_opencv(&[-0.1, 0.02, 0.001, -0.0008, 0.0, 0.05, 0.001, 0.0]).unwrap();
        CameraModel::new(640, 480, [400.0, 401.0, 320.2, 241.1], d).unwrap()
    }

    #[test]
    fn reference_camera_is_valid_and_covers_the_image() {
        let c = CameraModel::reference();
        assert!(c.dist.k1 < 0.0);
        // Every image corner must be undistortable.
        for (u, v) in [(-0.5, -0.5), (639.5, -0.5), (639.5, 479.5), (-0.5, 479.5)] {
            assert!(c.undistort_pixel(Point2::new(u, v)).is_some(), "{u},{v}");
        }
        // The pinhole diagonal is 92.6 degrees.
        let diag = 2.0 * (400.0f64 / 382.0).atan().to_degrees();
        assert!((diag - 92.6).abs() < 0.05);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let c = rational();
        let p = Vector2::new(0.31, -0.42);
        let (_, j) = c.dist.distort_with_jacobian(p);
        let h = 1e-7;
        for axis in 0..2 {
            let mut dp = Vector2::zeros();
            dp[axis] = h;
            let num = (c.dist.distort(p + dp) - c.dist.distort(p - dp)) / (2.0 * h);
            assert!((num - j.column(axis)).norm() < 1e-6, "axis {axis}");
        }
    }

    #[test]
    fn undistortion_is_exact_over_the_whole_image() {
        for c in [CameraModel::reference(), rational()] {
            let mut worst = 0.0f64;
            for v in (0..=96).map(|i| -0.5 + f64::from(i) * 5.0) {
                for u in (0..=128).map(|i| -0.5 + f64::from(i) * 5.0) {
                    let n = c.undistort_pixel(Point2::new(u, v)).unwrap();
                    let back = c.project(&Vector3::new(n.x, n.y, 1.0)).unwrap();
                    worst = worst.max((back.x - u).abs()).max((back.y - v).abs());
                }
            }
            assert!(worst < 1e-8, "worst {worst:e} px");
        }
    }

    #[test]
    fn bad_cameras_are_refused() {
        let d = Distortion::default();
        assert!(CameraModel::new(0, 480, [1.0, 1.0, 0.0, 0.0], d).is_err());
        assert!(CameraModel::new(640, 480, [-1.0, 1.0, 0.0, 0.0], d).is_err());
        assert!(CameraModel::new(640, 480, [1.0, 1.0, f64::NAN, 0.0], d).is_err());
        assert!(Distortion::from_opencv(&[0.0; 9]).is_ok());
        assert!(Distortion::from_opencv(&[0., 0., 0., 0., 0., 0., 0., 0., 0.1]).is_err());
        assert!(Distortion::from_opencv(&[f64::INFINITY]).is_err());
    }

    proptest! {
        /// Project then undistort returns the point, to 1e-6 px, over the
        /// whole image of the reference camera.
        #[test]
        fn undistort_inverts_projection_reference(u in -0.5f64..639.5, v in -0.5f64..479.5) {
            let c = CameraModel::reference();
            let n = c.undistort_pixel(Point2::new(u, v)).unwrap();
            let back = c.project(&Vector3::new(n.x, n.y, 1.0)).unwrap();
            prop_assert!((back.x - u).abs() < 1e-6 && (back.y - v).abs() < 1e-6,
                "({u}, {v}) -> {back}");
        }

        #[test]
        fn undistort_inverts_projection_rational(u in -0.5f64..639.5, v in -0.5f64..479.5) {
            let c = rational();
            let n = c.undistort_pixel(Point2::new(u, v)).unwrap();
            let back = c.project(&Vector3::new(n.x, n.y, 1.0)).unwrap();
            prop_assert!((back - Point2::new(u, v)).norm() < 1e-6);
        }
    }
}

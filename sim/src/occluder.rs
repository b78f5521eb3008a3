//! Opaque occluders between the camera and the ceiling (blobs and bars):
//! their geometry, where a frame puts them, and which markers they cover.

use nalgebra::{Isometry3, Point3, Unit, Vector2, Vector3};
use rand::Rng;

use crate::conditions::Occlusion;

/// The outline of an occluder in its own plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OccluderShape {
    /// An ellipse with semi-axes `half_u_m`, `half_v_m` (a blob: a hand, a
    /// hat brim).
    Ellipse,
    /// A rectangle with half-sides `half_u_m`, `half_v_m` (a bar: a cable,
    /// a pipe, a sign's edge).
    Rectangle,
}

/// A flat opaque object, fixed in the floor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Occluder {
    /// Its shape.
    pub shape: OccluderShape,
    /// Centre, floor frame, metres.
    pub centre_floor: Point3<f64>,
    /// First in-plane axis, floor frame (unit).
    pub axis_u_floor: Unit<Vector3<f64>>,
    /// Second in-plane axis, floor frame (unit, normal to the first).
    pub axis_v_floor: Unit<Vector3<f64>>,
    /// Half extent along the first axis, metres.
    pub half_u_m: f64,
    /// Half extent along the second axis, metres.
    pub half_v_m: f64,
}

impl Occluder {
    /// Whether the in-plane point `(a, b)` (metres along the axes from the
    /// centre) lies on the occluder.
    pub fn contains(&self, a: f64, b: f64) -> bool {
        let (x, y) = (a / self.half_u_m, b / self.half_v_m);
        match self.shape {
            OccluderShape::Ellipse => x * x + y * y <= 1.0,
            OccluderShape::Rectangle => x.abs() <= 1.0 && y.abs() <= 1.0,
        }
    }

    /// Points on its outline, floor frame.
    pub fn outline_floor(&self, count: usize) -> Vec<Point3<f64>> {
        let (u, v) = (
            self.axis_u_floor.into_inner(),
            self.axis_v_floor.into_inner(),
        );
        (0..count)
            .map(|i| {
                let t = i as f64 / count as f64;
                let (a, b) = match self.shape {
                    OccluderShape::Ellipse => {
                        let phi = t * std::f64::consts::TAU;
                        (phi.cos(), phi.sin())
                    }
                    OccluderShape::Rectangle => square_point(t),
                };
                self.centre_floor + u * (a * self.half_u_m) + v * (b * self.half_v_m)
            })
            .collect()
    }

    /// Whether the occluder covers any part of the planar convex polygon
    /// `corners_floor` as seen from the camera centre `eye_floor`. Only the
    /// part of the polygon beyond the occluder's plane can be hidden by it:
    /// the polygon is cut to that part (a tilted view may put the near
    /// side of a marker in front of the plane and its far side behind),
    /// whose corners are then projected centrally into the plane.
    pub fn covers(&self, eye_floor: &Point3<f64>, corners_floor: &[Point3<f64>]) -> bool {
        let (u, v) = (
            self.axis_u_floor.into_inner(),
            self.axis_v_floor.into_inner(),
        );
        let mut normal = u.cross(&v);
        let mut plane = normal.dot(&(self.centre_floor - eye_floor));
        if plane < 0.0 {
            (normal, plane) = (-normal, -plane);
        }
        if plane <= 1e-12 {
            return false;
        }
        // The polygon's part beyond the plane (depth along the normal
        // from the eye at least the plane's).
        let depth = |c: &Point3<f64>| normal.dot(&(c - eye_floor));
        let mut beyond: Vec<Point3<f64>> = Vec::with_capacity(corners_floor.len() + 2);
        for (i, a) in corners_floor.iter().enumerate() {
            let b = &corners_floor[(i + 1) % corners_floor.len()];
            let (da, db) = (depth(a), depth(b));
            if da >= plane {
                beyond.push(*a);
            }
            if (da >= plane) != (db >= plane) {
                let f = (plane - da) / (db - da);
                beyond.push(a + (b - a) * f);
            }
        }
        if beyond.is_empty() {
            return false;
        }
        // Central projection of each of its corners into the occluder's
        // plane, in the occluder's (a, b) coordinates scaled to the unit
        // shape.
        let poly: Vec<Vector2<f64>> = beyond
            .iter()
            .map(|c| {
                let ray = c - eye_floor;
                let t = plane / normal.dot(&ray).max(plane);
                let p = eye_floor + ray * t - self.centre_floor;
                Vector2::new(u.dot(&p) / self.half_u_m, v.dot(&p) / self.half_v_m)
            })
            .collect();
        match self.shape {
            OccluderShape::Ellipse => polygon_meets_unit_disc(&poly),
            OccluderShape::Rectangle => polygon_meets_unit_square(&poly),
        }
    }

    /// Places occluders for one frame: each (up to `max_count`) with
    /// probability `probability`, in front of a marker drawn from
    /// `targets` (their corners, floor frame), seen from `floor_from_camera`.
    pub fn place(
        config: &Occlusion,
        floor_from_camera: &Isometry3<f64>,
        targets: &[[Point3<f64>; 4]],
        rng: &mut impl Rng,
    ) -> Vec<Occluder> {
        let mut out = Vec::new();
        if targets.is_empty() || config.probability <= 0.0 {
            return out;
        }
        let eye = Point3::from(floor_from_camera.translation.vector);
        let uniform = |rng: &mut dyn rand::RngCore, [lo, hi]: [f64; 2]| {
            lo + (hi - lo) * Rng::random::<f64>(rng)
        };
        for _ in 0..config.max_count {
            if rng.random::<f64>() >= config.probability {
                break;
            }
            let corners = &targets[rng.random_range(0..targets.len())];
            let edge_m = (corners[1] - corners[0]).norm();
            // A point of the marker's square, uniformly.
            let (a, b) = (rng.random::<f64>(), rng.random::<f64>());
            let aim = corners[0] + (corners[1] - corners[0]) * a + (corners[3] - corners[0]) * b;
            let fraction = uniform(rng, config.distance_fraction).clamp(0.05, 0.95);
            let size = uniform(rng, config.size_fraction).max(0.01);
            let centre = eye + (aim - eye) * fraction;
            let axis = Unit::new_normalize(aim - eye);
            // Any direction across the line of sight.
            let helper = if axis.z.abs() < 0.9 {
                Vector3::z()
            } else {
                Vector3::x()
            };
            let e1 = axis.cross(&helper).normalize();
            let e2 = axis.cross(&e1);
            let turn = rng.random::<f64>() * std::f64::consts::TAU;
            let u = e1 * turn.cos() + e2 * turn.sin();
            let v = axis.cross(&u);
            let scale = edge_m * fraction;
            let (shape, half_u_m, half_v_m) = if rng.random::<bool>() {
                (
                    OccluderShape::Ellipse,
                    size * scale,
                    size * scale * uniform(rng, [0.6, 1.0]),
                )
            } else {
                (
                    OccluderShape::Rectangle,
                    uniform(rng, [0.6, 1.5]) * scale,
                    0.5 * size * scale,
                )
            };
            out.push(Occluder {
                shape,
                centre_floor: centre,
                axis_u_floor: Unit::new_normalize(u),
                axis_v_floor: Unit::new_normalize(v),
                half_u_m,
                half_v_m,
            });
        }
        out
    }
}

/// A point on the unit square's outline, `t` in 0..1 once around.
fn square_point(t: f64) -> (f64, f64) {
    let s = 8.0 * t; // perimeter 8
    match s {
        s if s < 2.0 => (-1.0 + s, -1.0),
        s if s < 4.0 => (1.0, -1.0 + (s - 2.0)),
        s if s < 6.0 => (1.0 - (s - 4.0), 1.0),
        s => (-1.0, 1.0 - (s - 6.0)),
    }
}

/// Whether a convex polygon meets the closed unit disc.
fn polygon_meets_unit_disc(poly: &[Vector2<f64>]) -> bool {
    if point_in_convex(poly, &Vector2::zeros()) {
        return true;
    }
    (0..poly.len()).any(|i| {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        let ab = b - a;
        let t = if ab.norm_squared() > 0.0 {
            (-a.dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a + ab * t).norm_squared() <= 1.0
    })
}

/// Whether a convex polygon meets the square `[-1, 1]^2` (separating axes).
fn polygon_meets_unit_square(poly: &[Vector2<f64>]) -> bool {
    let square = [
        Vector2::new(-1.0, -1.0),
        Vector2::new(1.0, -1.0),
        Vector2::new(1.0, 1.0),
        Vector2::new(-1.0, 1.0),
    ];
    let separated = |axis: Vector2<f64>| {
        let range = |pts: &[Vector2<f64>]| {
            pts.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    let d = p.dot(&axis);
                    (lo.min(d), hi.max(d))
                })
        };
        let (a0, a1) = range(poly);
        let (b0, b1) = range(&square);
        a1 < b0 || b1 < a0
    };
    let mut axes = vec![Vector2::x(), Vector2::y()];
    for i in 0..poly.len() {
        let e = poly[(i + 1) % poly.len()] - poly[i];
        axes.push(Vector2::new(-e.y, e.x));
    }
    !axes.into_iter().any(separated)
}

/// Whether `p` is inside (or on) a convex polygon of either winding.
fn point_in_convex(poly: &[Vector2<f64>], p: &Vector2<f64>) -> bool {
    let mut sign = 0.0f64;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        let cross = (b - a).perp(&(p - a));
        if cross != 0.0 {
            if sign != 0.0 && cross.signum() != sign {
                return false;
            }
            sign = cross.signum();
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(r: f64) -> Occluder {
        Occluder {
            shape: OccluderShape::Ellipse,
            centre_floor: Point3::new(0.0, 0.0, 2.0),
            axis_u_floor: Vector3::x_axis(),
            axis_v_floor: Vector3::y_axis(),
            half_u_m: r,
            half_v_m: r,
        }
    }

    fn square(cx: f64, h: f64, z: f64) -> [Point3<f64>; 4] {
        [
            Point3::new(cx - h, h, z),
            Point3::new(cx + h, h, z),
            Point3::new(cx + h, -h, z),
            Point3::new(cx - h, -h, z),
        ]
    }

    #[test]
    fn a_tilted_occluder_covers_the_part_of_a_marker_beyond_its_plane() {
        // The plane through (0, 0, 2) with normal (-1, 0, 1): a marker at
        // z = 2.05 lies beyond it where x < 0.05, in front of it elsewhere.
        let tilted = Occluder {
            axis_u_floor: Unit::new_normalize(Vector3::new(1.0, 0.0, 1.0)),
            ..blob(0.05)
        };
        let eye = Point3::origin();
        // Its corners at x = 0.3 lie in front of the plane; its middle,
        // seen through the disc's centre, lies beyond it: covered.
        assert!(tilted.covers(&eye, &square(0.0, 0.3, 2.05)));
        // Wholly in front of the plane: the disc cannot hide it.
        assert!(!tilted.covers(&eye, &square(0.4, 0.15, 2.05)));
        // Wholly beyond it and away from the disc.
        assert!(!tilted.covers(&eye, &square(-1.0, 0.1, 2.05)));
    }

    #[test]
    fn cover_is_seen_from_the_eye() {
        let eye = Point3::origin();
        let o = blob(0.05);
        // Right above: covered. The blob at z = 2 seen from the origin spans
        // |x| < 0.1 at z = 4.
        assert!(o.covers(&eye, &square(0.0, 0.1, 4.0)));
        assert!(o.covers(&eye, &square(0.18, 0.1, 4.0)));
        assert!(!o.covers(&eye, &square(0.22, 0.1, 4.0)));
        // Behind the eye's side of the occluder: no cover.
        assert!(!o.covers(&eye, &square(0.0, 0.1, 1.0)));
        let mut bar = blob(0.05);
        bar.shape = OccluderShape::Rectangle;
        assert!(bar.covers(&eye, &square(0.19, 0.1, 4.0)));
        assert!(!bar.covers(&eye, &square(0.21, 0.1, 4.0)));
    }
}

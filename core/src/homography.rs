//! The projective map of the unit square onto a quadrilateral, in closed
//! form: what the decode's marker homography and IPPE's plane-to-image
//! homography both start from.

use nalgebra::{Matrix3, Vector2};

/// The projective map taking the unit square's corners (0,0), (1,0),
/// (1,1), (0,1) to `q[0]` .. `q[3]` in order (Heckbert 1989,
/// "Fundamentals of texture mapping", square-to-quad: the two projective
/// terms from one 2 x 2 solve, the rest from the corners), scaled so that
/// its last entry is 1; `None` if corners 1, 2 and 3 are collinear
/// (relative to the quad's size).
pub(crate) fn square_to_quad(q: &[Vector2<f64>; 4]) -> Option<Matrix3<f64>> {
    let [p0, p1, p2, p3] = *q;
    let s = p0 - p1 + p2 - p3;
    let d1 = p1 - p2;
    let d2 = p3 - p2;
    let det = d1.x * d2.y - d2.x * d1.y;
    // Relative to the quad's size: collinear corners make it vanish.
    let scale = (p1 - p0).norm_squared().max((p3 - p0).norm_squared());
    if det.is_nan() || det.abs() <= 1e-12 * scale {
        return None;
    }
    let g = (s.x * d2.y - d2.x * s.y) / det;
    let h = (d1.x * s.y - s.x * d1.y) / det;
    Some(Matrix3::new(
        p1.x - p0.x + g * p1.x,
        p3.x - p0.x + h * p3.x,
        p0.x,
        p1.y - p0.y + g * p1.y,
        p3.y - p0.y + h * p3.y,
        p0.y,
        g,
        h,
        1.0,
    ))
}

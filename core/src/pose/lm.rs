//! Levenberg–Marquardt refinement of a `camera_from_floor` pose on the
//! weighted pixel reprojection error through the lens model, with a
//! left-multiplied SE(3) update (see `project` for the parameterization).

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use super::project::{Frame, ObsPoint, project_with_jacobian};
use crate::camera::CameraModel;

/// Steps smaller than this (metres + radians) end the iteration: the next
/// Gauss–Newton step would be some 1e-14.
const STEP_TOLERANCE: f64 = 1e-7;
/// A relative cost decrease smaller than this ends the iteration.
const COST_TOLERANCE: f64 = 1e-10;

/// The refined pose and what the covariance needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LmResult {
    /// The refined pose.
    pub camera_from_floor: Isometry3<f64>,
    /// Weighted squared residual sum at the pose.
    pub chi2: f64,
    /// `J^T W J` at the pose, in the `[dt, w]` left perturbation.
    pub hessian: Matrix6<f64>,
}

/// Weighted normal equations at a pose: `(chi2, J^T W J, J^T W r)`.
fn normal_equations(
    camera: &CameraModel,
    pose: &Isometry3<f64>,
    points: &[ObsPoint],
) -> Option<(f64, Matrix6<f64>, Vector6<f64>)> {
    let frame = Frame::new(pose);
    // Upper triangle of J^T W J, packed row by row; plain arrays keep the
    // inner loop tight.
    let mut upper = [0.0f64; 21];
    let mut g = [0.0f64; 6];
    let mut chi2 = 0.0;
    for p in points {
        let pc = frame.in_camera(&p.p_floor);
        let (px, j) = project_with_jacobian(camera, &pc)?;
        let w = p.weight;
        let (rx, ry) = ((px.x - p.px.x) * w, (px.y - p.px.y) * w);
        let mut a = [0.0f64; 6];
        let mut b = [0.0f64; 6];
        for c in 0..6 {
            a[c] = j[0][c] * w;
            b[c] = j[1][c] * w;
        }
        let mut k = 0;
        for r in 0..6 {
            for c in r..6 {
                upper[k] += a[r] * a[c] + b[r] * b[c];
                k += 1;
            }
            g[r] += a[r] * rx + b[r] * ry;
        }
        chi2 += rx * rx + ry * ry;
    }
    let mut h = Matrix6::zeros();
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            h[(r, c)] = upper[k];
            h[(c, r)] = upper[k];
            k += 1;
        }
    }
    Some((chi2, h, Vector6::from(g)))
}

/// The pose moved by the left perturbation `xi = [dt, w]`.
pub(crate) fn apply(pose: &Isometry3<f64>, xi: &Vector6<f64>) -> Isometry3<f64> {
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    let dt = Vector3::new(xi[0], xi[1], xi[2]);
    let dq = UnitQuaternion::from_scaled_axis(w);
    Isometry3::from_parts(
        Translation3::from(dq * pose.translation.vector + dt),
        dq * pose.rotation,
    )
}

/// Refines `start` on `points` (at least three, for six unknowns), for at
/// most `max_iterations` accepted or rejected steps. `None` if no point set
/// projects at the start or the normal equations are singular there.
pub(crate) fn refine(
    camera: &CameraModel,
    start: &Isometry3<f64>,
    points: &[ObsPoint],
    max_iterations: usize,
) -> Option<LmResult> {
    if points.len() < 3 {
        return None;
    }
    let mut pose = *start;
    let (mut chi2, mut h, mut g) = normal_equations(camera, &pose, points)?;
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let mut a = h;
        for i in 0..6 {
            a[(i, i)] += lambda * h[(i, i)].max(1e-12);
        }
        let Some(step) = a.cholesky().map(|c| c.solve(&(-g))) else {
            lambda *= 10.0;
            continue;
        };
        // The decrease the local model promises, `-(2 g.s + s'Hs)` (always
        // positive for the damped step): when even that is below the
        // tolerance, the pose has converged and the step need not be tried
        // (it would change the cost by less than the tolerance allows).
        let predicted = -(2.0 * g.dot(&step) + step.dot(&(h * step)));
        if predicted <= COST_TOLERANCE * chi2 {
            break;
        }
        let candidate = apply(&pose, &step);
        match normal_equations(camera, &candidate, points) {
            Some((c2, h2, g2)) if c2 <= chi2 => {
                let decrease = chi2 - c2;
                pose = candidate;
                (chi2, h, g) = (c2, h2, g2);
                lambda = (lambda * 0.1).max(1e-12);
                if step.norm() < STEP_TOLERANCE || decrease <= COST_TOLERANCE * chi2 {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e12 {
                    break;
                }
            }
        }
    }
    h.cholesky()?;
    Some(LmResult {
        camera_from_floor: pose,
        chi2,
        hessian: h,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::testing::rotation_angle;
    use nalgebra::{Point2, Point3};

    #[test]
    fn converges_from_a_rough_start() {
        let camera = CameraModel::reference();
        let truth = Isometry3::from_parts(
            Translation3::new(-0.3, 0.1, 1.3),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.6),
        );
        let mut points = Vec::new();
        for x in [-0.4, 0.0, 0.35] {
            for y in [-0.3, 0.25] {
                let p = Vector3::new(x, y, 0.05 * x);
                let pc = truth * Point3::from(p);
                let px = super::super::project::project(&camera, &pc.coords).unwrap();
                points.push(ObsPoint {
                    p_floor: p,
                    px: Point2::new(px.x, px.y),
                    weight: 10.0,
                });
            }
        }
        let start = apply(&truth, &Vector6::new(0.03, -0.02, 0.05, 0.03, -0.02, 0.04));
        let r = refine(&camera, &start, &points, 50).unwrap();
        assert!(r.chi2 < 1e-16, "{}", r.chi2);
        assert!(rotation_angle(&r.camera_from_floor.rotation, &truth.rotation) < 1e-9);
        assert!((r.camera_from_floor.translation.vector - truth.translation.vector).norm() < 1e-9);
    }
}

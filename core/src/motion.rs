//! How a tracked user moves: speed and course (the direction of travel)
//! from the track's velocity, and heading (where the camera's image `x`
//! axis points) from its orientation, each with its one-sigma uncertainty
//! from the track's covariances (first order).

use nalgebra::{Matrix2, Vector2};

use crate::track::TrackState;

/// Below this many sigmas of its own uncertainty a speed gives no course.
const COURSE_MIN_SIGMAS: f64 = 2.0;

/// Speed, course and heading of a tracked state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// Horizontal speed, m/s.
    pub speed_mps: f64,
    /// Its one-sigma uncertainty, m/s.
    pub speed_sigma_mps: f64,
    /// Direction of travel, radians counter-clockwise from the floor's `x`
    /// axis; `None` while the speed is within two sigmas
    /// of zero (standing still has no direction).
    pub course_rad: Option<f64>,
    /// Its one-sigma uncertainty, radians.
    pub course_sigma_rad: Option<f64>,
    /// Heading of the camera's image `x` axis in the floor, radians
    /// counter-clockwise from the floor's `x` axis.
    pub heading_rad: f64,
    /// Its one-sigma uncertainty (the rotation covariance about the
    /// floor's vertical), radians.
    pub heading_sigma_rad: f64,
}

impl Motion {
    /// The motion of `state`.
    pub fn of(state: &TrackState) -> Motion {
        let v = Vector2::new(state.velocity_mps.x, state.velocity_mps.y);
        let cov: Matrix2<f64> = state
            .velocity_covariance
            .fixed_view::<2, 2>(0, 0)
            .into_owned();
        let speed = v.norm();
        let (speed_sigma, course, course_sigma) = if speed > 0.0 {
            let along = v / speed;
            let across = Vector2::new(-along.y, along.x);
            let speed_var = (along.transpose() * cov * along)[(0, 0)].max(0.0);
            let across_var = (across.transpose() * cov * across)[(0, 0)].max(0.0);
            let moving = speed > COURSE_MIN_SIGMAS * across_var.sqrt().max(speed_var.sqrt());
            (
                speed_var.sqrt(),
                moving.then(|| v.y.atan2(v.x)),
                moving.then(|| across_var.sqrt().atan2(speed)),
            )
        } else {
            ((0.5 * cov.trace()).max(0.0).sqrt(), None, None)
        };
        let r = state.floor_from_camera.rotation.to_rotation_matrix();
        let m = r.matrix();
        Motion {
            speed_mps: speed,
            speed_sigma_mps: speed_sigma,
            course_rad: course,
            course_sigma_rad: course_sigma,
            heading_rad: m[(1, 0)].atan2(m[(0, 0)]),
            heading_sigma_rad: state.rotation_covariance[(2, 2)].max(0.0).sqrt(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::{FixUse, TrackState};
    use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

    fn state(v: Vector3<f64>, v_sigma: f64, yaw: f64, yaw_sigma: f64) -> TrackState {
        TrackState {
            t_s: 0.0,
            floor_index: 0,
            floor_from_camera: Isometry3::from_parts(
                Translation3::new(1.0, 2.0, 1.5),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            velocity_mps: v,
            position_covariance: Matrix3::identity() * 1e-6,
            velocity_covariance: Matrix3::identity() * v_sigma * v_sigma,
            rotation_covariance: Matrix3::identity() * yaw_sigma * yaw_sigma,
            accuracy_radius_m: 0.01,
            stale: false,
            since_fix_s: 0.0,
            fix_use: FixUse::Started,
            consecutive_rejections: 0,
            rejected_total: 0,
        }
    }

    #[test]
    fn a_walker_has_a_speed_a_course_and_a_heading() {
        let m = Motion::of(&state(Vector3::new(0.0, 1.2, 0.05), 0.03, 0.4, 0.01));
        assert!((m.speed_mps - 1.2).abs() < 1e-12, "horizontal speed only");
        assert!((m.speed_sigma_mps - 0.03).abs() < 1e-12);
        let course = m.course_rad.unwrap();
        assert!(
            (course - std::f64::consts::FRAC_PI_2).abs() < 1e-12,
            "along +y"
        );
        assert!((m.course_sigma_rad.unwrap() - (0.03f64).atan2(1.2)).abs() < 1e-12);
        assert!((m.heading_rad - 0.4).abs() < 1e-12);
        assert!((m.heading_sigma_rad - 0.01).abs() < 1e-12);
    }

    #[test]
    fn standing_still_has_no_course() {
        let m = Motion::of(&state(Vector3::new(0.01, -0.01, 0.0), 0.05, -2.0, 0.02));
        assert!(m.course_rad.is_none() && m.course_sigma_rad.is_none());
        assert!(m.speed_mps < 0.02);
        let m = Motion::of(&state(Vector3::zeros(), 0.05, 0.0, 0.02));
        assert!(m.course_rad.is_none());
        assert!((m.speed_sigma_mps - 0.05).abs() < 1e-12);
    }
}

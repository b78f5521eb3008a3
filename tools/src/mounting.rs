//! How a marker is mounted, in words an installer can follow: the surface it
//! goes on and how far it is turned, read from its pose in the floor frame.

use std::fmt;

use nalgebra::{UnitQuaternion, Vector3};

/// Angles smaller than this are not worth printing, degrees.
const NEGLIGIBLE_DEG: f64 = 0.05;

/// The surface a marker faces from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// Face down (the marker's z points down more than sideways).
    Ceiling,
    /// Face up.
    Floor,
    /// Face sideways, towards this heading: degrees from the floor's x axis
    /// towards its y axis.
    Wall {
        /// Heading of the marker's face normal, degrees.
        facing_deg: f64,
    },
}

/// A marker's mounting, from its rotation in the floor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounting {
    /// Which surface it faces from.
    pub surface: Surface,
    /// On a ceiling or floor: the yaw, the heading of the marker's x axis
    /// (towards its right edge), degrees from the floor's x towards y. On a
    /// wall: the turn of the marker in its plane, counter-clockwise as seen
    /// from the front, from upright (its y axis up).
    pub turn_deg: f64,
    /// Angle of the face from the nearest of straight down, straight up or
    /// vertical, degrees.
    pub tilt_deg: f64,
}

/// An angle in degrees brought into (-180, 180].
fn wrap_deg(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

impl Mounting {
    /// The mounting of a marker whose frame M is turned by
    /// `floor_from_marker` in its floor's frame F.
    pub fn from_rotation(floor_from_marker: &UnitQuaternion<f64>) -> Self {
        let normal = floor_from_marker * Vector3::z();
        let x_axis = floor_from_marker * Vector3::x();
        let y_axis = floor_from_marker * Vector3::y();
        let horizontal_deg = |v: &Vector3<f64>| v.y.atan2(v.x).to_degrees();
        let vertical_deg = normal.z.abs().clamp(0.0, 1.0).acos().to_degrees();
        if normal.z.abs() >= std::f64::consts::FRAC_1_SQRT_2 {
            let surface = if normal.z < 0.0 {
                Surface::Ceiling
            } else {
                Surface::Floor
            };
            Mounting {
                surface,
                turn_deg: wrap_deg(horizontal_deg(&x_axis)),
                tilt_deg: vertical_deg,
            }
        } else {
            let up = Vector3::z();
            let right = up.cross(&normal).normalize();
            Mounting {
                surface: Surface::Wall {
                    facing_deg: wrap_deg(horizontal_deg(&normal)),
                },
                turn_deg: wrap_deg((-y_axis.dot(&right)).atan2(y_axis.dot(&up)).to_degrees()),
                tilt_deg: 90.0 - vertical_deg,
            }
        }
    }
}

impl fmt::Display for Mounting {
    /// `ceiling, face down, yaw 90.0°`; zero angles are left out.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let turn = wrap_deg(self.turn_deg);
        let turned = turn.abs() >= NEGLIGIBLE_DEG;
        match self.surface {
            Surface::Ceiling | Surface::Floor => {
                let (place, face) = if self.surface == Surface::Ceiling {
                    ("ceiling", "down")
                } else {
                    ("floor", "up")
                };
                write!(f, "{place}, face {face}")?;
                if turned {
                    write!(f, ", yaw {turn:.1}°")?;
                }
            }
            Surface::Wall { facing_deg } => {
                write!(f, "wall, facing {facing_deg:.1}°")?;
                if turned {
                    write!(f, ", turned {turn:.1}°")?;
                }
            }
        }
        if self.tilt_deg >= NEGLIGIBLE_DEG {
            write!(f, ", tilted {:.1}°", self.tilt_deg)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    use nalgebra::Quaternion;

    #[track_caller]
    fn check(q: UnitQuaternion<f64>, expected: &str) {
        assert_eq!(Mounting::from_rotation(&q).to_string(), expected);
    }

    #[test]
    fn ceiling_floor_and_wall_read_as_an_installer_would() {
        let down = UnitQuaternion::from_quaternion(Quaternion::new(0.0, 1.0, 0.0, 0.0));
        check(down, "ceiling, face down");
        check(UnitQuaternion::identity(), "floor, face up");
        let yaw90 = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
        check(yaw90 * down, "ceiling, face down, yaw 90.0°");
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 5f64.to_radians());
        check(tilt * down, "ceiling, face down, tilted 5.0°");
        // Upright on a wall facing +y: M's z along F's y, M's y along F's z
        // (so M's x along F's -x).
        let wall = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.0 * FRAC_PI_2)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        check(wall, "wall, facing 90.0°");
        // Turned a quarter counter-clockwise as seen from the front.
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
        check(wall * turn, "wall, facing 90.0°, turned 90.0°");
    }
}

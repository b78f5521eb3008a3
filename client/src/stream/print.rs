//! Fixes as a person reads them, one line each.

use nalgebra::Vector3;
use retroloc_core::map::rotation_from_wxyz;
use retroloc_proto::wire::FixOut;

/// Heading of the camera's image x axis from the floor's x axis, degrees.
pub fn yaw_deg(rotation_wxyz: [f64; 4]) -> f64 {
    let ex = rotation_from_wxyz(rotation_wxyz) * Vector3::x();
    ex.y.atan2(ex.x).to_degrees()
}

/// One line for a fix: user, seq, floor, position, heading, accuracy
/// radius, zones; or the reason there is none.
pub fn human_fix(fix: &FixOut) -> String {
    let user = fix.user.as_deref().unwrap_or("-");
    let seq = fix.seq.map_or_else(|| "-".to_string(), |s| s.to_string());
    match (fix.position_m, fix.rotation_wxyz, fix.floor.as_ref()) {
        (Some(p), Some(r), Some(floor)) => {
            let zones: Vec<&str> = fix.zones.iter().map(|z| z.id.as_str()).collect();
            let radius = fix.accuracy_radius_m.map_or_else(String::new, |r| {
                if r < 0.01 {
                    format!("  ±{:.1} mm", r * 1000.0)
                } else {
                    format!("  ±{:.1} cm", r * 100.0)
                }
            });
            format!(
                "{user:<8} #{seq:<5} {floor:<4} x {:7.3}  y {:7.3}  z {:6.3} m  heading {:6.1}°{radius}{zones}{stale}",
                p[0],
                p[1],
                p[2],
                yaw_deg(r),
                floor = floor.id,
                zones = if zones.is_empty() {
                    String::new()
                } else {
                    format!("  [{}]", zones.join(", "))
                },
                stale = if fix.stale { "  (stale)" } else { "" },
            )
        }
        _ => format!(
            "{user:<8} #{seq:<5} no fix: {}",
            fix.reason.as_deref().unwrap_or("no markers")
        ),
    }
}

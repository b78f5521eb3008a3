//! Coverage of a floor by a map's markers: at each point of a grid over the
//! floor, how many markers a wearer's camera reads there at the worst of
//! the heights and tilts it may take ([`Viewing`]), a marker counting as
//! read when [`crate::health::expected_unseen`] expects it (facing the
//! camera, wholly in the image, cells of 2.5 px or more). A fix needs one
//! marker; two or three make it robust to one occluded or misread.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
use crate::health::expected_unseen;
use crate::map::BuildingMap;

/// The camera poses a wearer takes at one place of the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viewing {
    /// Lowest and highest camera height above the floor, metres.
    pub heights_m: [f64; 2],
    /// Largest tilt of the camera's axis from straight up, degrees; the
    /// worst case is looked for in 8 directions of tilt, each with the
    /// image turned 0° and 45°.
    pub max_tilt_deg: f64,
}

impl Viewing {
    /// Every pose of the viewing at floor point (`x`, `y`) of a floor at
    /// `elevation_m`: both heights, upright and tilted, two turns.
    fn poses(&self, x: f64, y: f64, elevation_m: f64) -> Vec<Isometry3<f64>> {
        let tilt = self.max_tilt_deg.to_radians();
        let mut out = Vec::with_capacity(36);
        for h in self.heights_m {
            let at = Translation3::new(x, y, elevation_m + h);
            for turn in [0.0, std::f64::consts::FRAC_PI_4] {
                let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn);
                out.push(Isometry3::from_parts(at, yaw));
                if tilt > 0.0 {
                    for k in 0..8 {
                        let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                        let axis = Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0));
                        let lean = UnitQuaternion::from_axis_angle(&axis, tilt);
                        out.push(Isometry3::from_parts(at, lean * yaw));
                    }
                }
            }
        }
        out
    }
}

/// The markers read at one point, at the worst pose of `viewing`.
pub fn worst_count(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    viewing: &Viewing,
    x: f64,
    y: f64,
) -> usize {
    let elevation = map.floors.get(floor_index).map_or(0.0, |f| f.elevation_m);
    viewing
        .poses(x, y, elevation)
        .iter()
        .map(|pose| expected_unseen(map, camera, floor_index, pose, &[]).len())
        .min()
        .unwrap_or(0)
}

/// A floor's coverage over a grid of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// The area covered, `[x0, y0, x1, y1]` in the floor frame, metres.
    pub area_m: [f64; 4],
    /// Grid step, metres.
    pub step_m: f64,
    /// Grid points along x and y.
    pub columns: usize,
    /// Grid points along y.
    pub rows: usize,
    /// The worst count at each point, row by row from `y0` (capped at
    /// 255).
    pub counts: Vec<u8>,
}

impl Coverage {
    /// The share (0 to 1) of the points where at least `k` markers read.
    pub fn share_at_least(&self, k: usize) -> f64 {
        let n = self.counts.iter().filter(|&&c| usize::from(c) >= k).count();
        n as f64 / self.counts.len().max(1) as f64
    }
}

/// The coverage of floor `floor_index` over `area_m` (`[x0, y0, x1, y1]`)
/// at grid step `step_m`.
pub fn floor_coverage(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    viewing: &Viewing,
    area_m: [f64; 4],
    step_m: f64,
) -> Coverage {
    let [x0, y0, x1, y1] = area_m;
    let step = step_m.max(1e-3);
    let columns = (((x1 - x0) / step).floor().max(0.0) as usize) + 1;
    let rows = (((y1 - y0) / step).floor().max(0.0) as usize) + 1;
    let mut counts = Vec::with_capacity(columns * rows);
    for r in 0..rows {
        for c in 0..columns {
            let (x, y) = (x0 + c as f64 * step, y0 + r as f64 * step);
            let n = worst_count(map, camera, floor_index, viewing, x, y);
            counts.push(n.min(255) as u8);
        }
    }
    Coverage {
        area_m,
        step_m: step,
        columns,
        rows,
        counts,
    }
}

/// The smallest rectangle that holds every marker of a floor, grown by
/// `margin_m` (the area a map's own coverage is looked at over).
pub fn marker_extent(map: &BuildingMap, floor_index: usize, margin_m: f64) -> Option<[f64; 4]> {
    let mut area: Option<[f64; 4]> = None;
    for m in map.markers.iter().filter(|m| m.floor_index == floor_index) {
        let t = m.floor_from_marker.translation.vector;
        let a = area.get_or_insert([t.x, t.y, t.x, t.y]);
        *a = [a[0].min(t.x), a[1].min(t.y), a[2].max(t.x), a[3].max(t.y)];
    }
    area.map(|[x0, y0, x1, y1]| [x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m])
}

#[cfg(test)]
mod tests {
    use super::*;

    const VIEWING: Viewing = Viewing {
        heights_m: [1.3, 1.7],
        max_tilt_deg: 15.0,
    };

    #[test]
    fn under_the_paper_ceiling_the_middle_sees_more_than_the_edge_and_tilt_costs_markers() {
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let middle = worst_count(&map, &camera, 0, &VIEWING, 0.52, 0.6);
        let far = worst_count(&map, &camera, 0, &VIEWING, 6.0, 6.0);
        assert!(middle >= 3, "{middle}");
        assert_eq!(far, 0);
        let upright = Viewing {
            max_tilt_deg: 0.0,
            ..VIEWING
        };
        assert!(worst_count(&map, &camera, 0, &upright, 0.52, 0.6) >= middle);
    }

    #[test]
    fn the_grid_counts_each_point_and_shares_fall_with_the_count_asked() {
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let area = marker_extent(&map, 0, 0.5).unwrap();
        let c = floor_coverage(&map, &camera, 0, &VIEWING, area, 0.25);
        assert_eq!(c.counts.len(), c.columns * c.rows);
        let (one, two, three) = (
            c.share_at_least(1),
            c.share_at_least(2),
            c.share_at_least(3),
        );
        assert!(one >= two && two >= three, "{one} {two} {three}");
        assert!(one > 0.5, "{one}");
        assert_eq!(c.share_at_least(0), 1.0);
    }
}

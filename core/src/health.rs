//! Map health: whether each marker is still where the map says.
//!
//! Every fix says three things about the map's markers: which it used and
//! how well each fitted (`Fix::marker_rms_px`), which it dropped as
//! outliers (their residuals far above their sigmas against the other
//! markers' pose), and, through [`expected_unseen`], which it predicts
//! readable that the pair did not show. A [`MarkerHealth`] follows one
//! marker through those observations and [`MarkerHealth::status`] flags it:
//!
//! - **moved** (displaced, bent, turned) when, of its last
//!   [`HealthRules::window`] detections, at least
//!   [`HealthRules::min_detections`] are in and at least
//!   [`HealthRules::moved_share`] of them were dropped as outliers, or the
//!   fixes that used it fitted it worse than [`HealthRules::moved_rms_px`]
//!   on average;
//! - **missing** (fallen off, covered) when [`HealthRules::missing_after`]
//!   fixes in a row predicted it readable and no detection of it came.
//!
//! A marker detected again (missing) or fitting again (moved) returns to
//! `ok` by the same rules, so a flag follows the marker, not its history.

use nalgebra::{Isometry3, Point3};

use crate::camera::CameraModel;
use crate::map::{BuildingMap, PlacedMarker};

/// Least width of a marker's cells in the image, pixels, for a fix to
/// expect it read: below it the detector reads only some.
pub const READABLE_CELL_PX: f64 = 2.5;

/// Least distance of a predicted marker's corners from the image border,
/// pixels, for a fix to expect it read (the detector needs its border).
pub const READABLE_MARGIN_PX: f64 = 8.0;

/// The markers of floor `floor_index` that a camera at `floor_from_camera`
/// should read: facing it, wholly inside the image by
/// [`READABLE_MARGIN_PX`], with cells of at least [`READABLE_CELL_PX`];
/// those of them not in `detected`, in map order.
pub fn expected_unseen(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    floor_from_camera: &Isometry3<f64>,
    detected: &[u64],
) -> Vec<u64> {
    let camera_from_floor = floor_from_camera.inverse();
    let eye = floor_from_camera * Point3::origin();
    map.markers
        .iter()
        .filter(|m| m.floor_index == floor_index && !detected.contains(&m.id))
        .filter(|m| is_readable(map, camera, m, &camera_from_floor, &eye))
        .map(|m| m.id)
        .collect()
}

/// Whether a camera at `camera_from_floor` (its centre at `eye`, in the
/// floor's frame) should read `marker`: facing it, wholly inside the image
/// by [`READABLE_MARGIN_PX`], with cells of at least [`READABLE_CELL_PX`].
pub(crate) fn is_readable(
    map: &BuildingMap,
    camera: &CameraModel,
    marker: &PlacedMarker,
    camera_from_floor: &Isometry3<f64>,
    eye: &Point3<f64>,
) -> bool {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let m = READABLE_MARGIN_PX;
    // Its reflective side (z > 0) towards the camera.
    if (marker.floor_from_marker.inverse() * eye).z <= 0.0 {
        return false;
    }
    let corners = map.corners_floor(marker).map(|p| camera_from_floor * p);
    // A cheap cone first: in front, and not far outside the pinhole
    // image (the lens's distortion moves points by less than that).
    let in_cone = corners.iter().all(|p| {
        p.z > 0.0 && {
            let (u, v) = (
                camera.fx * p.x / p.z + camera.cx,
                camera.fy * p.y / p.z + camera.cy,
            );
            (-w..2.0 * w).contains(&u) && (-h..2.0 * h).contains(&v)
        }
    });
    if !in_cone {
        return false;
    }
    let mut px = [nalgebra::Point2::origin(); 4];
    for (k, p) in corners.iter().enumerate() {
        match camera.project(&p.coords) {
            Some(q) if q.x >= m && q.y >= m && q.x <= w - 1.0 - m && q.y <= h - 1.0 - m => {
                px[k] = q;
            }
            _ => return false,
        }
    }
    let shortest_side = (0..4)
        .map(|k| (px[(k + 1) % 4] - px[k]).norm())
        .fold(f64::INFINITY, f64::min);
    let shape = map.shape(marker);
    shortest_side * shape.cell_m / shape.edge_m >= READABLE_CELL_PX
}

/// When a marker is flagged ([the module's rules](self)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthRules {
    /// Its last detections looked at for the moved rule.
    pub window: usize,
    /// Least detections in the window before it can be flagged moved.
    pub min_detections: usize,
    /// Share of the window's detections dropped as outliers that flags it
    /// moved.
    pub moved_share: f64,
    /// Mean RMS of its points in the window's uses, pixels, that flags it
    /// moved (a healthy marker fits to a few tenths of a pixel).
    pub moved_rms_px: f64,
    /// Fixes in a row that predict it readable without a detection of it
    /// that flag it missing.
    pub missing_after: u32,
}

impl Default for HealthRules {
    fn default() -> Self {
        HealthRules {
            window: 8,
            min_detections: 4,
            moved_share: 0.5,
            moved_rms_px: 2.0,
            missing_after: 10,
        }
    }
}

/// A marker's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// As the map says, as far as the fixes tell.
    Ok,
    /// Detected, but not where the map puts it.
    Moved,
    /// Not detected where the fixes put it.
    Missing,
}

impl Health {
    /// The state as written on the wire (`moved`).
    pub fn as_str(self) -> &'static str {
        match self {
            Health::Ok => "ok",
            Health::Moved => "moved",
            Health::Missing => "missing",
        }
    }
}

/// One detection of a marker, as a fix judged it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Judged {
    /// Used, with the RMS of its points.
    Used(f64),
    /// Dropped as an outlier.
    Outlier,
}

/// What the fixes said of one marker, and its state.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerHealth {
    /// Its last detections, oldest first (at most the rules' window).
    recent: std::collections::VecDeque<Judged>,
    /// Fixes that used it.
    pub used: u64,
    /// Detections of it dropped as outliers.
    pub outliers: u64,
    /// Fixes that predicted it readable without a detection of it.
    pub unseen: u64,
    /// Of those, the ones since its last detection.
    pub unseen_streak: u32,
    /// Sum of its RMS over the fixes that used it, pixels.
    rms_sum_px: f64,
    /// Its state after the last observation.
    pub status: Health,
}

impl Default for MarkerHealth {
    fn default() -> Self {
        MarkerHealth {
            recent: std::collections::VecDeque::new(),
            used: 0,
            outliers: 0,
            unseen: 0,
            unseen_streak: 0,
            rms_sum_px: 0.0,
            status: Health::Ok,
        }
    }
}

impl MarkerHealth {
    /// A fix used it, its points fitting to `rms_px`.
    pub fn used(&mut self, rms_px: f64, rules: &HealthRules) -> Option<Health> {
        self.used += 1;
        self.rms_sum_px += rms_px;
        self.detected(Judged::Used(rms_px), rules)
    }

    /// A fix dropped it as an outlier.
    pub fn outlier(&mut self, rules: &HealthRules) -> Option<Health> {
        self.outliers += 1;
        self.detected(Judged::Outlier, rules)
    }

    /// A fix predicted it readable and the pair did not show it.
    pub fn unseen(&mut self, rules: &HealthRules) -> Option<Health> {
        self.unseen += 1;
        self.unseen_streak = self.unseen_streak.saturating_add(1);
        self.settle(rules)
    }

    /// Mean RMS of its points over the fixes that used it, pixels.
    pub fn mean_rms_px(&self) -> Option<f64> {
        (self.used > 0).then(|| self.rms_sum_px / self.used as f64)
    }

    fn detected(&mut self, judged: Judged, rules: &HealthRules) -> Option<Health> {
        self.unseen_streak = 0;
        self.recent.push_back(judged);
        while self.recent.len() > rules.window.max(1) {
            self.recent.pop_front();
        }
        self.settle(rules)
    }

    /// The state by the rules; the new state if it changed.
    fn settle(&mut self, rules: &HealthRules) -> Option<Health> {
        let status = self.judge(rules);
        (status != self.status).then(|| {
            self.status = status;
            status
        })
    }

    fn judge(&self, rules: &HealthRules) -> Health {
        if self.unseen_streak >= rules.missing_after {
            return Health::Missing;
        }
        let n = self.recent.len();
        if n >= rules.min_detections {
            let outliers = self
                .recent
                .iter()
                .filter(|j| **j == Judged::Outlier)
                .count();
            let uses: Vec<f64> = self
                .recent
                .iter()
                .filter_map(|j| match j {
                    Judged::Used(rms) => Some(*rms),
                    Judged::Outlier => None,
                })
                .collect();
            let mean_rms = uses.iter().sum::<f64>() / uses.len().max(1) as f64;
            if outliers as f64 >= rules.moved_share * n as f64
                || (!uses.is_empty() && mean_rms >= rules.moved_rms_px)
            {
                return Health::Moved;
            }
        }
        Health::Ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn a_marker_dropped_as_outlier_is_moved_after_the_least_detections() {
        let rules = HealthRules::default();
        let mut h = MarkerHealth::default();
        assert_eq!(h.used(0.2, &rules), None);
        for k in 0..3 {
            let change = h.outlier(&rules);
            // 1 use and 3 outliers of 4: flagged at the fourth detection.
            assert_eq!(change, (k == 2).then_some(Health::Moved), "{k}");
        }
        // Fitting again: back to ok once the outliers are under half.
        let mut back = None;
        for _ in 0..8 {
            back = back.or(h.used(0.2, &rules));
        }
        assert_eq!(back, Some(Health::Ok));
        assert_eq!((h.used, h.outliers), (9, 3));
    }

    #[test]
    fn a_marker_that_fits_badly_is_moved_and_one_that_fits_well_is_not() {
        let rules = HealthRules::default();
        let mut bad = MarkerHealth::default();
        let mut good = MarkerHealth::default();
        for _ in 0..rules.min_detections {
            bad.used(3.0, &rules);
            good.used(0.3, &rules);
        }
        assert_eq!((bad.status, good.status), (Health::Moved, Health::Ok));
    }

    #[test]
    fn a_marker_unseen_where_expected_is_missing_until_seen() {
        let rules = HealthRules::default();
        let mut h = MarkerHealth::default();
        for k in 1..=rules.missing_after {
            let change = h.unseen(&rules);
            assert_eq!(
                change,
                (k == rules.missing_after).then_some(Health::Missing)
            );
        }
        assert_eq!(h.used(0.2, &rules), Some(Health::Ok));
        assert_eq!(h.unseen_streak, 0);
    }

    #[test]
    fn a_camera_under_the_paper_ceiling_expects_the_markers_it_sees_whole() {
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let pose = Isometry3::from_parts(
            Translation3::new(0.52, 0.6, 1.4),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let all = expected_unseen(&map, &camera, 0, &pose, &[]);
        assert!(all.len() >= 3, "{all:?}");
        // Those detected are not expected unseen; the others stay.
        let seen = [all[0], all[1]];
        let rest = expected_unseen(&map, &camera, 0, &pose, &seen);
        assert_eq!(rest, all[2..]);
        // Looking down (the ceiling behind the camera), none.
        let down = pose * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        assert!(expected_unseen(&map, &camera, 0, &down, &[]).is_empty());
    }
}

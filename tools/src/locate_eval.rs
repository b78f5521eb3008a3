//! Fixes of `retroloc locate` scored against the ground truth of rendered
//! pairs (FORMATS.md §6 against §7): how many pairs got a fix, the floor,
//! the position and orientation errors, wrong markers, and how honest the
//! accuracy radius is.

use retroloc_core::map::rotation_from_wxyz;
use retroloc_proto::{GroundTruth, LocateLine};
use serde::Serialize;

use crate::evaluate::quantile;

/// Running totals over the pairs of a folder.
#[derive(Debug, Clone, Default)]
pub struct LocateScore {
    /// Pairs scored.
    pub pairs: usize,
    /// Pairs whose truth lists at least one whole marker.
    pub with_marker: usize,
    /// Lines with a position (fixes, coasted lines included).
    pub fixes: usize,
    /// Of those, on pairs that show a whole marker.
    pub fixes_with_marker: usize,
    /// Lines whose position is the track's, carried without a fix of the
    /// pair (`--track`).
    pub coasted: usize,
    /// Fixes on the truth's floor.
    pub right_floor: usize,
    /// Position error of each fix on the right floor, metres.
    pub position_errors_m: Vec<f64>,
    /// Orientation error of each fix on the right floor, radians (the angle
    /// of `R_fix^T R_true`).
    pub rotation_errors_rad: Vec<f64>,
    /// Marker IDs used in fixes that are not in view at all (misreads).
    pub wrong_markers: usize,
    /// Marker IDs used that are in view but not whole (partly occluded or
    /// at the border): right IDs, not in the truth's `markers`.
    pub partial_markers: usize,
    /// Fixes on the right floor that carry an accuracy radius.
    pub with_radius: usize,
    /// Of those, fixes whose true horizontal position lies inside it.
    pub inside_radius: usize,
}

/// The summary of a [`LocateScore`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocateSummary {
    /// Pairs scored.
    pub pairs: usize,
    /// Pairs that show a whole marker.
    pub with_marker: usize,
    /// Lines with a position.
    pub fixes: usize,
    /// Fixes on pairs that show a whole marker.
    pub fixes_with_marker: usize,
    /// `fixes_with_marker / with_marker`, percent.
    pub fix_pct: f64,
    /// Lines carried by the track alone.
    pub coasted: usize,
    /// `right_floor / fixes`, percent.
    pub right_floor_pct: f64,
    /// Position error mean, centimetres.
    pub position_mean_cm: f64,
    /// Position error median, centimetres.
    pub position_median_cm: f64,
    /// Position error 95th percentile, centimetres.
    pub position_p95_cm: f64,
    /// Largest position error, centimetres.
    pub position_max_cm: f64,
    /// Orientation error mean, degrees.
    pub rotation_mean_deg: f64,
    /// Largest orientation error, degrees.
    pub rotation_max_deg: f64,
    /// Misread marker IDs used in fixes.
    pub wrong_markers: usize,
    /// Partly visible markers used in fixes.
    pub partial_markers: usize,
    /// Fraction of fixes whose true horizontal position lies inside their
    /// accuracy radius, percent.
    pub radius_coverage_pct: f64,
}

impl LocateScore {
    /// Adds one pair: its truth and the line printed for it.
    pub fn add(&mut self, truth: &GroundTruth, line: &LocateLine) {
        self.pairs += 1;
        let shows_marker = !truth.markers.is_empty();
        self.with_marker += usize::from(shows_marker);
        let (Some(p), Some(q)) = (line.position_m, line.rotation_wxyz) else {
            return;
        };
        self.fixes += 1;
        self.fixes_with_marker += usize::from(shows_marker);
        self.coasted += usize::from(line.coasted);
        for id in &line.markers {
            if truth.markers.iter().any(|m| m.id == *id) {
                continue;
            }
            if truth.occluded.contains(id) || truth.in_view.contains(id) {
                self.partial_markers += 1;
            } else {
                self.wrong_markers += 1;
            }
        }
        if line.floor.as_deref() != Some(truth.floor.as_str()) {
            return;
        }
        self.right_floor += 1;
        let d = [
            p[0] - truth.position_m[0],
            p[1] - truth.position_m[1],
            p[2] - truth.position_m[2],
        ];
        self.position_errors_m
            .push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
        let r_fix = rotation_from_wxyz(q);
        let r_true = rotation_from_wxyz(truth.rotation_wxyz);
        self.rotation_errors_rad.push(r_fix.angle_to(&r_true));
        if let Some(radius) = line.accuracy_m {
            self.with_radius += 1;
            if (d[0] * d[0] + d[1] * d[1]).sqrt() <= radius {
                self.inside_radius += 1;
            }
        }
    }

    /// The totals as a summary.
    pub fn summary(&self) -> LocateSummary {
        let mut pos = self.position_errors_m.clone();
        pos.sort_by(f64::total_cmp);
        let rot = &self.rotation_errors_rad;
        let mean = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let pct = |a: usize, b: usize| {
            if b == 0 {
                100.0
            } else {
                100.0 * a as f64 / b as f64
            }
        };
        LocateSummary {
            pairs: self.pairs,
            with_marker: self.with_marker,
            fixes: self.fixes,
            fixes_with_marker: self.fixes_with_marker,
            fix_pct: pct(self.fixes_with_marker, self.with_marker),
            coasted: self.coasted,
            right_floor_pct: pct(self.right_floor, self.fixes),
            position_mean_cm: 100.0 * mean(&pos),
            position_median_cm: 100.0 * quantile(&pos, 0.5),
            position_p95_cm: 100.0 * quantile(&pos, 0.95),
            position_max_cm: 100.0 * pos.last().copied().unwrap_or(0.0),
            rotation_mean_deg: mean(rot).to_degrees(),
            rotation_max_deg: rot.iter().copied().fold(0.0, f64::max).to_degrees(),
            wrong_markers: self.wrong_markers,
            partial_markers: self.partial_markers,
            radius_coverage_pct: pct(self.inside_radius, self.with_radius),
        }
    }
}

impl std::fmt::Display for LocateSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "eval: {}/{} pairs with a whole marker fixed ({:.2} %), {} fixes ({} coasted) of {} pairs; \
             right floor {:.2} %; position error mean {:.3} cm, median {:.3} cm, p95 {:.3} cm, max {:.3} cm; \
             orientation error mean {:.3} deg, max {:.3} deg; {} wrong markers ({} partly visible used); \
             true position inside accuracy radius {:.1} %",
            self.fixes_with_marker,
            self.with_marker,
            self.fix_pct,
            self.fixes,
            self.coasted,
            self.pairs,
            self.right_floor_pct,
            self.position_mean_cm,
            self.position_median_cm,
            self.position_p95_cm,
            self.position_max_cm,
            self.rotation_mean_deg,
            self.rotation_max_deg,
            self.wrong_markers,
            self.partial_markers,
            self.radius_coverage_pct,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use retroloc_proto::TruthMarker;

    fn truth(floor: &str, markers: &[u64]) -> GroundTruth {
        GroundTruth {
            floor: floor.into(),
            position_m: [1.0, 2.0, 1.5],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            markers: markers
                .iter()
                .map(|&id| TruthMarker {
                    id,
                    corners_px: [[0.0; 2]; 4],
                })
                .collect(),
            off_position_m: None,
            off_rotation_wxyz: None,
            occluded: vec![9],
            in_view: vec![],
        }
    }

    fn line(
        floor: Option<&str>,
        dx: f64,
        yaw_deg: f64,
        markers: &[u64],
        radius: f64,
    ) -> LocateLine {
        let h = yaw_deg.to_radians() / 2.0;
        LocateLine {
            frame: "000000".into(),
            floor: floor.map(str::to_owned),
            position_m: floor.map(|_| [1.0 + dx, 2.0, 1.5]),
            rotation_wxyz: floor.map(|_| [h.cos(), 0.0, 0.0, h.sin()]),
            markers: markers.to_vec(),
            rms_px: None,
            reason: None,
            accuracy_m: floor.map(|_| radius),
            zones: vec![],
            dropped: vec![],
            coasted: false,
            stale: false,
        }
    }

    #[track_caller]
    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn scores_errors_floors_markers_and_radius() {
        let mut s = LocateScore::default();
        s.add(
            &truth("1F", &[5, 6]),
            &line(Some("1F"), 0.01, 2.0, &[5, 6], 0.02),
        );
        s.add(
            &truth("1F", &[5]),
            &line(Some("1F"), 0.03, 0.0, &[5, 7, 9], 0.02),
        );
        s.add(&truth("1F", &[5]), &line(Some("2F"), 0.0, 0.0, &[5], 0.02));
        s.add(&truth("1F", &[5]), &line(None, 0.0, 0.0, &[], 0.0));
        s.add(&truth("1F", &[]), &line(None, 0.0, 0.0, &[], 0.0));
        let sum = s.summary();
        assert_eq!((sum.pairs, sum.with_marker, sum.fixes), (5, 4, 3));
        close(sum.fix_pct, 75.0);
        close(sum.right_floor_pct, 200.0 / 3.0);
        close(sum.position_mean_cm, 2.0);
        close(sum.position_max_cm, 3.0);
        close(sum.rotation_max_deg, 2.0);
        close(sum.rotation_mean_deg, 1.0);
        assert_eq!((sum.wrong_markers, sum.partial_markers), (1, 1));
        close(sum.radius_coverage_pct, 50.0);
        assert!(sum.to_string().contains("3/4 pairs"), "{sum}");
    }

    #[test]
    fn nothing_scored_is_not_a_fault() {
        let sum = LocateScore::default().summary();
        assert_eq!(sum.fixes, 0);
        close(sum.position_max_cm, 0.0);
    }
}

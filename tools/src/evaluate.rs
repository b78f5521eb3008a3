//! Detections scored against the ground truth of rendered pairs
//! (FORMATS.md §7): how many visible markers were found, how many IDs were
//! wrong, and how far the corners are from the truth.

use retroloc_core::Detection;
use retroloc_proto::GroundTruth;
use serde::Serialize;

/// Running totals over the pairs of a folder.
#[derive(Debug, Clone, Default)]
pub struct DetectionScore {
    /// Pairs scored.
    pub pairs: usize,
    /// Fully visible markers in the truth.
    pub visible: usize,
    /// Of those, detected with the right ID.
    pub found: usize,
    /// Of those found, how many by the map-guided search.
    pub guided: usize,
    /// Detections whose ID is not in view at all (a misread).
    pub wrong_ids: usize,
    /// Detections of markers in view but not fully visible (occluded or at
    /// the border): right ID, not counted as found.
    pub partial: usize,
    /// Every corner error of found markers, pixels.
    pub corner_errors_px: Vec<f64>,
    /// Every corner error of found markers along the outward direction
    /// (from the true marker centre through the true corner), pixels:
    /// positive where the detected quad is too large. Its mean is the
    /// corner bias that an edge taken on gamma-encoded levels shows.
    pub corner_outward_px: Vec<f64>,
    /// Detector time of each pair, microseconds.
    pub times_us: Vec<f64>,
}

/// The summary of a score.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ScoreSummary {
    /// Pairs scored.
    pub pairs: usize,
    /// Fully visible markers.
    pub visible: usize,
    /// Found with the right ID.
    pub found: usize,
    /// Of those, found by the map-guided search.
    pub guided: usize,
    /// `found / visible`, percent.
    pub detected_pct: f64,
    /// Misread IDs.
    pub wrong_ids: usize,
    /// Right IDs of partly visible markers.
    pub partial: usize,
    /// Median corner error, pixels.
    pub corner_median_px: f64,
    /// 95th percentile corner error, pixels.
    pub corner_p95_px: f64,
    /// Largest corner error, pixels.
    pub corner_max_px: f64,
    /// Mean outward corner error, pixels (the corners' bias: positive
    /// outwards, negative inwards).
    pub corner_bias_px: f64,
    /// Standard error of that mean, pixels.
    pub corner_bias_se_px: f64,
    /// Median detector time per pair, microseconds (debug builds are slow).
    pub time_median_us: f64,
}

/// The `q` quantile (0..1) of sorted values (nearest rank), 0 when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The mean of `values` and its standard error (0, 0 when empty; the error
/// is 0 for a single value).
fn mean_and_standard_error(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

impl DetectionScore {
    /// Adds one pair.
    pub fn add(&mut self, truth: &GroundTruth, detections: &[Detection], time_us: f64) {
        self.pairs += 1;
        self.visible += truth.markers.len();
        self.times_us.push(time_us);
        for d in detections {
            if let Some(t) = truth.markers.iter().find(|m| m.id == d.id) {
                self.found += 1;
                self.guided += usize::from(d.guided);
                let centre = t
                    .corners_px
                    .iter()
                    .fold([0.0, 0.0], |a, c| [a[0] + c[0] / 4.0, a[1] + c[1] / 4.0]);
                for (c, tc) in d.corners_px.iter().zip(&t.corners_px) {
                    let (ex, ey) = (c.x - tc[0], c.y - tc[1]);
                    self.corner_errors_px.push((ex * ex + ey * ey).sqrt());
                    let (ox, oy) = (tc[0] - centre[0], tc[1] - centre[1]);
                    let norm = (ox * ox + oy * oy).sqrt();
                    if norm > 0.0 {
                        self.corner_outward_px.push((ex * ox + ey * oy) / norm);
                    }
                }
            } else if truth.occluded.contains(&d.id) || truth.in_view.contains(&d.id) {
                self.partial += 1;
            } else {
                self.wrong_ids += 1;
            }
        }
    }

    /// The totals as a summary.
    pub fn summary(&self) -> ScoreSummary {
        let mut e = self.corner_errors_px.clone();
        e.sort_by(f64::total_cmp);
        let mut t = self.times_us.clone();
        t.sort_by(f64::total_cmp);
        let (bias, bias_se) = mean_and_standard_error(&self.corner_outward_px);
        ScoreSummary {
            pairs: self.pairs,
            visible: self.visible,
            found: self.found,
            guided: self.guided,
            detected_pct: if self.visible == 0 {
                100.0
            } else {
                100.0 * self.found as f64 / self.visible as f64
            },
            wrong_ids: self.wrong_ids,
            partial: self.partial,
            corner_median_px: quantile(&e, 0.5),
            corner_p95_px: quantile(&e, 0.95),
            corner_max_px: e.last().copied().unwrap_or(0.0),
            corner_bias_px: bias,
            corner_bias_se_px: bias_se,
            time_median_us: quantile(&t, 0.5),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;
    use retroloc_core::CellGrid;
    use retroloc_proto::TruthMarker;

    fn det(id: u64, dx: f64) -> Detection {
        Detection {
            id,
            grid: 4,
            cells: CellGrid::encode(4, id).unwrap(),
            corners_px: [
                Point2::new(10.0 + dx, 10.0),
                Point2::new(20.0 + dx, 10.0),
                Point2::new(20.0 + dx, 20.0),
                Point2::new(10.0 + dx, 20.0),
            ],
            corner_sigma_px: [0.1; 4],
            cells_px: vec![],
            score: 0.9,
            guided: false,
        }
    }

    #[test]
    fn counts_found_wrong_and_partial() {
        let truth = GroundTruth {
            floor: "1F".into(),
            position_m: [0.0; 3],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            markers: vec![TruthMarker {
                id: 5,
                corners_px: [[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]],
            }],
            off_position_m: None,
            off_rotation_wxyz: None,
            occluded: vec![6],
            in_view: vec![],
        };
        let mut s = DetectionScore::default();
        s.add(&truth, &[det(5, 0.1), det(6, 0.0), det(7, 0.0)], 100.0);
        let sum = s.summary();
        assert_eq!(
            (sum.visible, sum.found, sum.partial, sum.wrong_ids),
            (1, 1, 1, 1)
        );
        assert!((sum.corner_median_px - 0.1).abs() < 1e-9);
        assert_eq!(sum.detected_pct, 100.0);
    }

    #[test]
    fn corner_bias_is_signed_outwards() {
        let truth = |id| GroundTruth {
            floor: "1F".into(),
            position_m: [0.0; 3],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            markers: vec![TruthMarker {
                id,
                corners_px: [[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]],
            }],
            off_position_m: None,
            off_rotation_wxyz: None,
            occluded: vec![],
            in_view: vec![],
        };
        // Every corner 0.1 px out along both axes: 0.1 * sqrt(2) outwards.
        let grown = |id, a: f64| {
            let mut d = det(id, 0.0);
            d.corners_px = [
                Point2::new(10.0 - a, 10.0 - a),
                Point2::new(20.0 + a, 10.0 - a),
                Point2::new(20.0 + a, 20.0 + a),
                Point2::new(10.0 - a, 20.0 + a),
            ];
            d
        };
        let mut s = DetectionScore::default();
        s.add(&truth(5), &[grown(5, 0.1)], 1.0);
        let sum = s.summary();
        assert!(
            (sum.corner_bias_px - 0.1 * 2f64.sqrt()).abs() < 1e-9,
            "{sum:?}"
        );
        assert!(sum.corner_bias_se_px < 1e-9);
        // A shift moves two corners out and two in: no bias.
        let mut s = DetectionScore::default();
        s.add(&truth(5), &[det(5, 0.3)], 1.0);
        assert!(s.summary().corner_bias_px.abs() < 1e-9);
        // Shrunk: negative.
        let mut s = DetectionScore::default();
        s.add(&truth(5), &[grown(5, -0.05)], 1.0);
        assert!(s.summary().corner_bias_px < 0.0);
    }
}

//! Detections scored against the ground truth of rendered pairs
//! (FORMATS.md §7): how many visible markers were found, how many IDs were
//! wrong, and how far the corners are from the truth.

use std::collections::{BTreeMap, HashMap};

use retroloc_core::{BuildingMap, Detection};
use retroloc_proto::{GroundTruth, TruthMarker};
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
    /// Each map marker's cell size as a fraction of its edge (from
    /// [`DetectionScore::with_map`]): the markers whose cells image at
    /// [`LARGE_CELL_PX`] or more are counted apart.
    pub cell_fraction: HashMap<u64, f64>,
    /// Fully visible markers whose cells image at `LARGE_CELL_PX` or more.
    pub visible_large_cells: usize,
    /// Of those, detected with the right ID.
    pub found_large_cells: usize,
    /// Each map marker's frame as a fraction of its edge (from
    /// [`DetectionScore::with_map`]).
    pub frame_fraction: HashMap<u64, f64>,
    /// The outward corner errors of markers read (not guided), by the
    /// width their frame images at in half pixels (rounded): the edge
    /// stage's bias grows as the blur spans the frame.
    pub outward_by_frame: BTreeMap<u32, Vec<f64>>,
}

/// The outward corner bias of the read markers whose frames image at one
/// width.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FrameWidthBias {
    /// The frame's width, pixels (to the half pixel).
    pub frame_px: f64,
    /// Markers counted.
    pub markers: usize,
    /// Their corners' mean outward error, pixels.
    pub bias_px: f64,
}

/// Cells this large (pixels, the mean side of the marker's image times its
/// cell's share of the edge) are counted apart: smaller ones blur into
/// each other at the sensor's blur.
pub const LARGE_CELL_PX: f64 = 2.0;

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
    /// Fully visible markers with cells of `LARGE_CELL_PX` or more (0
    /// without a map).
    pub visible_large_cells: usize,
    /// Of those, found with the right ID.
    pub found_large_cells: usize,
    /// The read markers' corner bias by the width of their frame (empty
    /// without a map).
    pub bias_by_frame: Vec<FrameWidthBias>,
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

/// The mean side of a quad, pixels.
fn mean_side(c: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|k| {
            let (a, b) = (c[k], c[(k + 1) % 4]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}

/// Whether detection `d` lies on true marker `t`: its centre within half
/// the marker's side of the marker's.
fn is_at(t: &TruthMarker, d: &Detection) -> bool {
    let a = centre(&t.corners_px);
    let b = centre(&d.corners_px.map(|p| [p.x, p.y]));
    (a[0] - b[0]).hypot(a[1] - b[1]) <= 0.5 * mean_side(&t.corners_px)
}

/// The centre of a quad.
fn centre(c: &[[f64; 2]; 4]) -> [f64; 2] {
    c.iter()
        .fold([0.0, 0.0], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0])
}

impl DetectionScore {
    /// A score that also counts the markers with cells of
    /// [`LARGE_CELL_PX`] or more, from `map`'s marker types.
    pub fn with_map(map: &BuildingMap) -> Self {
        let fractions = |of: fn(&retroloc_core::MarkerType) -> f64| {
            map.markers
                .iter()
                .map(|m| {
                    let shape = map.shape(m);
                    (m.id, of(shape) / shape.edge_m)
                })
                .collect()
        };
        DetectionScore {
            cell_fraction: fractions(|s| s.cell_m),
            frame_fraction: fractions(|s| s.frame_m),
            ..DetectionScore::default()
        }
    }

    /// Adds one pair. A detection with the ID of a marker in view but
    /// centred more than half that marker's side away from it is a
    /// misread (another marker read as this one), not a find.
    pub fn add(&mut self, truth: &GroundTruth, detections: &[Detection], time_us: f64) {
        self.pairs += 1;
        self.visible += truth.markers.len();
        self.times_us.push(time_us);
        for t in &truth.markers {
            let Some(fraction) = self.cell_fraction.get(&t.id) else {
                continue;
            };
            if mean_side(&t.corners_px) * fraction >= LARGE_CELL_PX {
                self.visible_large_cells += 1;
                let found = detections.iter().any(|d| d.id == t.id && is_at(t, d));
                self.found_large_cells += usize::from(found);
            }
        }
        for d in detections {
            match truth.markers.iter().find(|m| m.id == d.id) {
                Some(t) if is_at(t, d) => self.add_found(t, d),
                // Its ID is in view, but it sits on another marker.
                Some(_) => self.wrong_ids += 1,
                None if truth.occluded.contains(&d.id) || truth.in_view.contains(&d.id) => {
                    self.partial += 1;
                }
                None => self.wrong_ids += 1,
            }
        }
    }

    /// Counts `d`, found on true marker `t`, and its corner errors.
    fn add_found(&mut self, t: &TruthMarker, d: &Detection) {
        self.found += 1;
        self.guided += usize::from(d.guided);
        let centre = centre(&t.corners_px);
        let mut outward = 0.0;
        for (c, tc) in d.corners_px.iter().zip(&t.corners_px) {
            let (ex, ey) = (c.x - tc[0], c.y - tc[1]);
            self.corner_errors_px.push((ex * ex + ey * ey).sqrt());
            let (ox, oy) = (tc[0] - centre[0], tc[1] - centre[1]);
            let norm = (ox * ox + oy * oy).sqrt();
            if norm > 0.0 {
                self.corner_outward_px.push((ex * ox + ey * oy) / norm);
                outward += (ex * ox + ey * oy) / norm / 4.0;
            }
        }
        if let (false, Some(fraction)) = (d.guided, self.frame_fraction.get(&t.id)) {
            let half_px = (2.0 * mean_side(&t.corners_px) * fraction).round() as u32;
            self.outward_by_frame
                .entry(half_px)
                .or_default()
                .push(outward);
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
            visible_large_cells: self.visible_large_cells,
            found_large_cells: self.found_large_cells,
            bias_by_frame: self
                .outward_by_frame
                .iter()
                .map(|(&half_px, v)| FrameWidthBias {
                    frame_px: f64::from(half_px) / 2.0,
                    markers: v.len(),
                    bias_px: mean_and_standard_error(v).0,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;
    use retroloc_core::CellGrid;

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
    fn a_marker_read_as_another_in_view_is_a_wrong_id_and_large_cells_count_apart() {
        let square = |x: f64, side: f64| {
            [
                [x, 10.0],
                [x + side, 10.0],
                [x + side, 10.0 + side],
                [x, 10.0 + side],
            ]
        };
        let truth = GroundTruth {
            floor: "1F".into(),
            position_m: [0.0; 3],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            markers: vec![
                TruthMarker {
                    id: 5,
                    corners_px: square(10.0, 10.0),
                },
                TruthMarker {
                    id: 6,
                    corners_px: square(100.0, 40.0),
                },
            ],
            off_position_m: None,
            off_rotation_wxyz: None,
            occluded: vec![],
            in_view: vec![],
        };
        // Cells a tenth of the edge: marker 5's image 1 px, marker 6's 4 px.
        let mut s = DetectionScore {
            cell_fraction: [(5, 0.1), (6, 0.1)].into_iter().collect(),
            ..DetectionScore::default()
        };
        // Marker 5 read right; another marker at marker 5's place read as 6.
        s.add(&truth, &[det(5, 0.0), det(6, 0.0)], 100.0);
        let sum = s.summary();
        assert_eq!((sum.found, sum.wrong_ids), (1, 1));
        assert_eq!((sum.visible_large_cells, sum.found_large_cells), (1, 0));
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
        // By the frame's width: a tenth of the 10 px edge is 1 px, a
        // quarter 2.5 px; guided finds are not the edge stage's.
        let mut s = DetectionScore {
            frame_fraction: [(5, 0.1), (6, 0.25), (7, 0.1)].into_iter().collect(),
            ..DetectionScore::default()
        };
        s.add(&truth(5), &[grown(5, 0.1)], 1.0);
        s.add(&truth(5), &[grown(5, 0.3)], 1.0);
        s.add(&truth(6), &[grown(6, -0.05)], 1.0);
        let mut guided = grown(7, 1.0);
        guided.guided = true;
        s.add(&truth(7), &[guided], 1.0);
        let bins = s.summary().bias_by_frame;
        assert_eq!(bins.len(), 2, "{bins:?}");
        assert_eq!((bins[0].frame_px, bins[0].markers), (1.0, 2));
        assert!((bins[0].bias_px - 0.2 * 2f64.sqrt()).abs() < 1e-9);
        assert_eq!((bins[1].frame_px, bins[1].markers), (2.5, 1));
        assert!((bins[1].bias_px + 0.05 * 2f64.sqrt()).abs() < 1e-9);
    }
}

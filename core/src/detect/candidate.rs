//! One candidate (a connected component of the segmentation) through the
//! per-candidate stages: `quads` (ring test, hull, largest quad), `edges`
//! (the sub-pixel fit and its two retries) and `decode`; and
//! [`Detector::reject`], the one place a candidate is dropped with its
//! reason.

use std::time::Instant;

use nalgebra::Point2;

use super::components::Component;
use super::edges::{EdgeFailure, EdgeFit, EdgeParams};
use super::linear::LinearDiff;
use super::quad::{self, QuadScratch};
use super::{Detector, GrayFrame, RejectReason, Rejection, StageTimes};

impl Detector {
    /// One component through the quad, edge and decode stages: its
    /// detection added to the output, or the candidate rejected. Each
    /// stage's time is added to `times`. `thin` is a thin pair's candidate
    /// (docs of `thin/`): its saturation was tested on the wearable, which
    /// also says whether a lamp lies near it (`near_saturation`).
    pub(super) fn candidate(
        &mut self,
        comp: &Component,
        on: &GrayFrame<'_>,
        img: &LinearDiff<'_>,
        times: &mut StageTimes,
        thin: Option<ThinFlags>,
    ) {
        let (w, h) = self.full_size;
        // One clock read a stage boundary: each stage ends where the next
        // begins.
        let t = Instant::now();
        let quad = self.quad_of(comp, on, thin.is_none());
        let edges_from = Instant::now();
        times.quads += edges_from - t;
        let (quad, thickness) = match quad {
            Ok(q) => q,
            Err(reason) => return self.reject(self.full_bbox(comp.bbox), None, reason),
        };
        let near_saturation = match thin {
            Some(t) => t.near_saturation,
            None => self.near_saturation(comp.bbox),
        };
        let fit = self.edge_fit(&quad, thickness, img, near_saturation);
        let decode_from = Instant::now();
        times.edges += decode_from - edges_from;
        let fit = match fit {
            Ok(f) if !f.corners_px.iter().all(|p| inside(p, w, h)) => {
                let reason = RejectReason::TouchesBorder;
                return self.reject(self.full_bbox(comp.bbox), Some(f.corners_px), reason);
            }
            Ok(f) => f,
            Err(e) => {
                let reason = RejectReason::Edge(e);
                return self.reject(self.full_bbox(comp.bbox), Some(quad), reason);
            }
        };
        let (reader, scratch) = self.decode_stage();
        let result = reader.decode(scratch, &fit, thickness, img);
        times.decode += decode_from.elapsed();
        match result {
            Ok(d) => self.output.detections.push(d),
            Err(reason) => self.reject(self.full_bbox(comp.bbox), Some(fit.corners_px), reason),
        }
    }

    /// Drops a candidate: the one place this happens. In debug mode it is
    /// kept in [`super::DetectOutput::rejected`] with its bounding box (in
    /// full-resolution pixels), its quad if it got that far, and why;
    /// otherwise it is forgotten.
    pub(super) fn reject(
        &mut self,
        bbox: [u16; 4],
        quad_px: Option<[Point2<f64>; 4]>,
        reason: RejectReason,
    ) {
        if self.config.debug {
            self.output.rejected.push(Rejection {
                bbox,
                quad_px,
                reason,
            });
        }
    }

    /// Ring test, hull and largest quad of one component; also the frame's
    /// apparent thickness in pixels. With `check_saturation`, a component
    /// holding a saturated pixel of the LED-on frame `on` is rejected.
    pub(super) fn quad_of(
        &mut self,
        comp: &Component,
        on: &GrayFrame<'_>,
        check_saturation: bool,
    ) -> std::result::Result<([Point2<f64>; 4], f64), RejectReason> {
        let [x0, y0, x1, y1] = comp.bbox;
        // A candidate at the border may be a marker cut by it: it must then
        // pass every edge and decode check, and its corners must lie inside
        // the image (checked after the edge fit).
        let QuadScratch { hull, outline } = &mut self.quad;
        quad::hull(comp, &self.threshold.runs, hull, outline);
        // At half resolution, bin x spans pixels 2x and 2x + 1, so its
        // centre is pixel 2x + 0.5 and its boundary x - 0.5 pixel 2x - 0.5:
        // the hull, and all from it, in full-resolution pixels.
        // A last bin of an odd width or height holds one pixel column or
        // row: the hull stops at the frame's edge.
        let bin_px = if !self.threshold.half_resolution() {
            1.0
        } else {
            let (w, h) = self.full_size;
            let (right, bottom) = (w as f64 - 0.5, h as f64 - 0.5);
            for p in &mut self.quad.outline {
                *p = Point2::new((2.0 * p.x + 0.5).min(right), (2.0 * p.y + 0.5).min(bottom));
            }
            4.0
        };
        let pixels = f64::from(comp.pixels) * bin_px;
        let Some((q, area)) = quad::quad_corners(&self.quad.outline) else {
            return Err(RejectReason::NoQuad);
        };
        let hull_area = polygon_area(&self.quad.outline);
        let fill = pixels / hull_area.max(1.0);
        if fill > self.config.candidate.max_fill {
            return Err(RejectReason::NotARing { fill });
        }
        let coverage = area / hull_area.max(1.0);
        if coverage < self.config.candidate.min_quad_coverage {
            return Err(RejectReason::PoorQuad { coverage });
        }
        // Saturation anywhere on the ring makes its edges unreliable.
        let tiles = &self.threshold;
        let tile = tiles.tile;
        let tx0 = usize::from(x0) / tile;
        let tx1 = usize::from(x1) / tile;
        let ty0 = usize::from(y0) / tile;
        let ty1 = usize::from(y1) / tile;
        let any_sat_tile = check_saturation
            && (ty0..=ty1)
                .any(|j| (tx0..=tx1).any(|i| tiles.tile_saturated[j * tiles.tiles_x + i]));
        if any_sat_tile {
            let runs = &self.threshold.runs;
            let sat = comp.runs.iter().any(|&r| {
                let r = runs[r as usize];
                (r.x0..=r.x1).any(|x| tiles.saturated_at(on, usize::from(x), usize::from(r.y)))
            });
            if sat {
                return Err(RejectReason::Saturated);
            }
        }
        let q = quad::order_quad(q);
        let perimeter: f64 = (0..4).map(|k| (q[(k + 1) % 4] - q[k]).norm()).sum();
        let thickness = (pixels / perimeter.max(1.0)).clamp(1.0, 20.0);
        Ok((q, thickness))
    }

    /// The sub-pixel edge fit of a quad, with its two retries
    /// ([`Self::retry_uncut_corner`] when `near_saturation`,
    /// [`Self::retry_relaxed`] with a map) where the first fit calls for
    /// them.
    fn edge_fit(
        &mut self,
        quad: &[Point2<f64>; 4],
        thickness: f64,
        img: &LinearDiff<'_>,
        near_saturation: bool,
    ) -> Result<EdgeFit, EdgeFailure> {
        let params = self.edge_params();
        let mut fit = self.edges.refine(quad, thickness, img, &self.lens, &params);
        let may_retry = matches!(fit, Ok(_) | Err(EdgeFailure::TooFewPoints { .. }));
        if may_retry && near_saturation {
            if let Some(f) = self.retry_uncut_corner(quad, thickness, img, &params, &fit) {
                fit = Ok(f);
            }
        }
        if matches!(fit, Err(EdgeFailure::TooFewPoints { .. }))
            && self.valid_ids.is_some()
            && self.config.edges.relaxed_fraction < self.config.edges.min_fraction
        {
            if let Some(f) = self.retry_relaxed(quad, thickness, img, &params) {
                fit = Ok(f);
            }
        }
        fit
    }

    /// The edge retry for a corner cut off by a lamp. A lamp over a corner
    /// cuts it off the ring (its pixels are no foreground): the quad then
    /// misses the hidden corner, and the two sides through it fail, or
    /// (when enough of their scanlines still find the edge) fit lines
    /// pulled towards the cut. Tries once more with the corner where those
    /// sides, extended, meet (from the hull the quad stage left in
    /// [`QuadScratch::outline`]); the fit, if the first failed or is less
    /// sharp at its worst corner.
    fn retry_uncut_corner(
        &mut self,
        quad: &[Point2<f64>; 4],
        thickness: f64,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        first: &Result<EdgeFit, EdgeFailure>,
    ) -> Option<EdgeFit> {
        let q = quad::uncut_corner(quad, &self.quad.outline, 2.5)?;
        let q = quad::order_quad(q);
        let f = self
            .edges
            .refine(&q, thickness, img, &self.lens, params)
            .ok()?;
        let worst = |f: &EdgeFit| f.sigma_px.iter().fold(0.0f64, |m, &s| m.max(s));
        let sharper = match first {
            Ok(first) => worst(&f) < worst(first),
            Err(_) => true,
        };
        sharper.then_some(f)
    }

    /// The edge retry for faint sides. A faint side far off axis loses
    /// scanlines to the noise: with a map (every read then checked against
    /// its IDs), once more needing only
    /// [`super::EdgeConfig::relaxed_fraction`] of them; the fit,
    /// if its corners stay within 3 px of the quad's and their sigmas
    /// within 0.5 px.
    fn retry_relaxed(
        &mut self,
        quad: &[Point2<f64>; 4],
        thickness: f64,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
    ) -> Option<EdgeFit> {
        let relaxed = EdgeParams {
            min_inlier_fraction: self.config.edges.relaxed_fraction,
            ..*params
        };
        let f = self
            .edges
            .refine(quad, thickness, img, &self.lens, &relaxed)
            .ok()?;
        let near = f
            .corners_px
            .iter()
            .zip(quad)
            .all(|(a, b)| (a - b).norm() <= 3.0);
        (near && f.sigma_px.iter().all(|&s| s <= 0.5)).then_some(f)
    }

    /// The edge stage's parameters from the configuration.
    pub(super) fn edge_params(&self) -> EdgeParams {
        let c = &self.config;
        EdgeParams {
            window_px: c.edges.window_px,
            corner_margin_px: 1.5,
            min_inlier_fraction: c.edges.min_fraction,
            min_step: 2.0,
            passes: c.edges.passes,
            max_samples: c.edges.samples,
            along_half_taps: c.edges.along_half_taps,
        }
    }
    /// Whether a tile within one tile of the bounding box holds saturated
    /// pixels of the LED-on frame.
    pub(super) fn near_saturation(&self, bbox: [u16; 4]) -> bool {
        let t = &self.threshold;
        let [x0, y0, x1, y1] = bbox.map(|v| usize::from(v) / t.tile);
        let (tx1, ty1) = ((x1 + 1).min(t.tiles_x - 1), (y1 + 1).min(t.tiles_y - 1));
        (y0.saturating_sub(1)..=ty1)
            .any(|j| (x0.saturating_sub(1)..=tx1).any(|i| t.tile_saturated[j * t.tiles_x + i]))
    }
}

/// What the wearable tells of a thin pair's candidate.
#[derive(Debug, Clone, Copy)]
pub(super) struct ThinFlags {
    /// A tile within one tile of its box holds saturated pixels.
    pub near_saturation: bool,
}

/// Whether a pixel position lies inside a `w` x `h` image (pixel centres
/// are integers, so the image spans -0.5 .. size - 0.5).
fn inside(p: &Point2<f64>, w: usize, h: usize) -> bool {
    p.x >= -0.5 && p.y >= -0.5 && p.x < w as f64 - 0.5 && p.y < h as f64 - 0.5
}

/// Area of a simple polygon (the shoelace formula).
fn polygon_area(p: &[Point2<f64>]) -> f64 {
    let n = p.len();
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (p[i], p[(i + 1) % n]);
        s += a.x * b.y - b.x * a.y;
    }
    s.abs() * 0.5
}

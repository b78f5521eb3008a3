//! Sub-pixel corners: edge points of the frame's outer edge found on pixel
//! scanlines of the linear difference, lines fitted to them in ideal
//! (undistorted) coordinates, corners as the lines' intersections.
//!
//! On each scanline across an edge the outer edge is the steepest rise of
//! the linear profile going inwards. For a symmetric blur the inflection of a
//! blurred step lies exactly on the edge, whatever the blur; the thin frame's
//! inner edge (a fall) is too far away to pull it measurably. The peak of the
//! discrete derivative is located by a Gaussian (log-parabola) fit.
//!
//! This file fits the sides and corners (with the side retries); reading
//! the scanlines themselves, eight at a time with AVX2 or one by one, is
//! `scanlines.rs`'s.

use nalgebra::{Matrix2, Point2, Vector2};

mod scanlines;
#[cfg(test)]
mod tests;

use super::lens::{BATCH, Lens, NearBatch};
use super::linear::LinearDiff;
#[cfg(target_arch = "x86_64")]
use super::simd::Avx2;

/// A line `n . p = d` in ideal coordinates, `n` a unit normal pointing into
/// the marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// Unit normal, pointing inwards.
    pub n: Vector2<f64>,
    /// Offset.
    pub d: f64,
    /// Centroid of the fitted points.
    pub centroid: Vector2<f64>,
    /// One-sigma residual of a point, ideal units.
    pub sigma: f64,
    /// Number of inlier points.
    pub count: usize,
    /// Sum of squared positions of the points along the line about the
    /// centroid (how well the direction is pinned).
    pub spread2: f64,
}

/// Parameters of the edge stage.
#[derive(Debug, Clone, Copy)]
pub struct EdgeParams {
    /// Half-width of the search window across the predicted edge, pixels.
    pub window_px: f64,
    /// Pixels skipped next to each corner, beyond the frame's thickness.
    pub corner_margin_px: f64,
    /// Least fraction of scanlines of a side that must give an inlier point.
    pub min_inlier_fraction: f64,
    /// Least rise of the linear profile between two pixels, linear gray.
    pub min_step: f32,
    /// Search passes (1 or 2): a second pass re-centres the search on the
    /// first fit.
    pub passes: usize,
    /// Most scanlines a side.
    pub max_samples: usize,
    /// Pixels averaged on each side of a scanline, along the edge, when a
    /// side fails with the scanline alone (0: no second try).
    pub along_half_taps: usize,
}

/// The refined quadrilateral.
#[derive(Debug, Clone)]
pub struct EdgeFit {
    /// Corners in pixels, same order as the input quad.
    pub corners_px: [Point2<f64>; 4],
    /// Corners in ideal coordinates.
    pub corners_ideal: [Vector2<f64>; 4],
    /// One-sigma corner uncertainty, pixels.
    pub sigma_px: [f64; 4],
}

/// Why the edge stage gave up on a quad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeFailure {
    /// A corner could not be mapped to ideal coordinates.
    OutsideLens,
    /// Too few edge points on a side (occluded, cut, or not an edge).
    TooFewPoints {
        /// The side, 0 = top.
        side: usize,
    },
    /// Two fitted sides are (nearly) parallel.
    Degenerate,
}

/// One edge point: position in pixels and strength.
#[derive(Debug, Clone, Copy)]
struct EdgePoint {
    ideal: Vector2<f64>,
    weight: f64,
}

/// Reusable buffers of the edge stage.
#[derive(Debug, Default)]
pub struct EdgeScratch {
    points: Vec<EdgePoint>,
    residuals: Vec<f64>,
    /// The residuals' bit patterns, reordered to find their median.
    sorted: Vec<u64>,
    /// A side's scanlines in lanes: [`ScanLanes`].
    lanes: Box<ScanLanes>,
}

/// A side's scanlines, one lane each, in the three phases of
/// [`EdgeScratch::scan_side`].
#[derive(Debug)]
struct ScanLanes {
    /// The points on the straight side (ideal), their pixels and the
    /// distortion's Jacobian there; after the pixel reads, the lanes that
    /// found an edge point packed at the front.
    near: NearBatch,
    /// Each scanline's origin pixel (x, y).
    origin: [[i64; BATCH]; 2],
    /// The packed lanes' edge points in pixels (x, y), their strength and
    /// their scanline.
    found_px: [[f64; BATCH]; 2],
    found_weight: [f64; BATCH],
    found_scanline: [u8; BATCH],
}

impl Default for ScanLanes {
    fn default() -> Self {
        ScanLanes {
            near: NearBatch::default(),
            origin: [[0; BATCH]; 2],
            found_px: [[0.0; BATCH]; 2],
            found_weight: [0.0; BATCH],
            found_scanline: [0; BATCH],
        }
    }
}

/// Weighted total-least-squares line through points, normal oriented like
/// `inward`. One pass gathers the weighted and the plain moments, about the
/// first point (the points lie within a side's length of it, so the
/// central moments lose nothing to cancellation that matters: the
/// residuals across the line are some 1e-4 of the side, the moments exact
/// to some 1e-16 of it); the centroid, the scatter and the two sums of
/// squares (along and across the line) follow from them.
fn fit_line(points: &[EdgePoint], inward: Vector2<f64>) -> Option<Line> {
    let first = points.first()?.ideal;
    // Weighted: sum w, w d, w d d^T; plain: sum d, d d^T; d = p - first.
    let (mut w, mut wx, mut wy, mut wxx, mut wxy, mut wyy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.ideal.x - first.x, p.ideal.y - first.y);
        let (pw, pwx, pwy) = (p.weight, p.weight * dx, p.weight * dy);
        w += pw;
        wx += pwx;
        wy += pwy;
        wxx += pwx * dx;
        wxy += pwx * dy;
        wyy += pwy * dy;
        sx += dx;
        sy += dy;
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if points.len() < 2 || w <= 0.0 {
        return None;
    }
    let (cx, cy) = (wx / w, wy / w);
    // The weighted scatter about the centroid.
    let (mxx, mxy, myy) = (wxx - wx * cx, wxy - wx * cy, wyy - wy * cy);
    // Closed-form eigen-decomposition of the symmetric 2 x 2 scatter.
    let half_trace = 0.5 * (mxx + myy);
    let disc = (0.25 * (mxx - myy).powi(2) + mxy * mxy).sqrt();
    let l_max = half_trace + disc;
    // Direction: eigenvector of the largest eigenvalue.
    let dir = if mxy.abs() > 1e-300 {
        Vector2::new(l_max - myy, mxy).normalize()
    } else if mxx >= myy {
        Vector2::new(1.0, 0.0)
    } else {
        Vector2::new(0.0, 1.0)
    };
    let mut n = Vector2::new(-dir.y, dir.x);
    if n.dot(&inward) < 0.0 {
        n = -n;
    }
    // The plain scatter about the (weighted) centroid, and from it the
    // sums of squares along the line and across it.
    let k = points.len() as f64;
    let uxx = sxx - 2.0 * cx * sx + k * cx * cx;
    let uxy = sxy - cx * sy - cy * sx + k * cx * cy;
    let uyy = syy - 2.0 * cy * sy + k * cy * cy;
    let squares_along =
        |v: Vector2<f64>| (v.x * v.x * uxx + 2.0 * v.x * v.y * uxy + v.y * v.y * uyy).max(0.0);
    let (spread2, ss) = (squares_along(dir), squares_along(n));
    let c = Vector2::new(first.x + cx, first.y + cy);
    let dof = (k - 2.0).max(1.0);
    Some(Line {
        n,
        d: n.dot(&c),
        centroid: c,
        sigma: (ss / dof).sqrt(),
        count: points.len(),
        spread2,
    })
}

fn intersect(a: &Line, b: &Line) -> Option<Vector2<f64>> {
    let m = Matrix2::new(a.n.x, a.n.y, b.n.x, b.n.y);
    let det = m.determinant();
    if det.abs() < 1e-6 {
        return None;
    }
    m.try_inverse().map(|inv| inv * Vector2::new(a.d, b.d))
}

/// Variance of a line's offset at point `p` (ideal units squared).
fn offset_variance(l: &Line, p: Vector2<f64>) -> f64 {
    let dir = Vector2::new(-l.n.y, l.n.x);
    let t = (p - l.centroid).dot(&dir);
    let n = l.count as f64;
    let s2 = l.sigma.max(1e-9).powi(2);
    s2 * (1.0 / n + t * t / l.spread2.max(1e-18))
}

impl EdgeScratch {
    /// Refines a clockwise-on-screen quad whose corners lie near the frame's
    /// outer corners. `thickness_px` is the frame's apparent width.
    pub fn refine(
        &mut self,
        quad_px: &[Point2<f64>; 4],
        thickness_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
    ) -> Result<EdgeFit, EdgeFailure> {
        let mut ideal = [Vector2::zeros(); 4];
        for (k, q) in quad_px.iter().enumerate() {
            ideal[k] = lens.to_ideal(*q).ok_or(EdgeFailure::OutsideLens)?;
        }
        let mut lines = [None; 4];
        // Passes: the first searches around the initial quad; further ones
        // (if configured) in a narrower window around the previous fit.
        for pass in 0..params.passes.max(1) {
            let window = if pass == 0 {
                params.window_px
            } else {
                (params.window_px * 0.5).max(1.5)
            };
            let mut new_lines = [None; 4];
            for side in 0..4 {
                let (a, b) = (ideal[side], ideal[(side + 1) % 4]);
                // A faint side is tried again with scanlines averaged
                // along the edge; a side that reads alone keeps its
                // sharper points.
                let mut line =
                    self.fit_side_or_averaged(side, a, b, thickness_px, window, img, lens, params);
                // A quad from a ring the threshold broke may cut a corner
                // off, so part of the side lies outside the search window:
                // the points found fix the line, and the side is searched
                // again along it.
                if matches!(line, Err(EdgeFailure::TooFewPoints { .. })) && self.points.len() >= 6 {
                    if let Some((a2, b2)) = self.recentred(a, b, lens) {
                        line = self.fit_side_or_averaged(
                            side,
                            a2,
                            b2,
                            thickness_px,
                            window,
                            img,
                            lens,
                            params,
                        );
                    }
                }
                let line = line?;
                new_lines[side] = Some(line);
            }
            let [Some(l0), Some(l1), Some(l2), Some(l3)] = new_lines else {
                return Err(EdgeFailure::Degenerate);
            };
            let l = [l0, l1, l2, l3];
            for k in 0..4 {
                ideal[k] = intersect(&l[(k + 3) % 4], &l[k]).ok_or(EdgeFailure::Degenerate)?;
            }
            lines = new_lines;
        }
        let [Some(l0), Some(l1), Some(l2), Some(l3)] = lines else {
            return Err(EdgeFailure::Degenerate);
        };
        let lines = [l0, l1, l2, l3];
        let mut sigma_px = [0.0; 4];
        let mut corners_px = [Point2::origin(); 4];
        for k in 0..4 {
            let (la, lb) = (&lines[(k + 3) % 4], &lines[k]);
            let sin = (la.n.x * lb.n.y - la.n.y * lb.n.x).abs().max(0.2);
            let var = offset_variance(la, ideal[k]) + offset_variance(lb, ideal[k]);
            sigma_px[k] = (var.sqrt() / sin * lens.local_scale(ideal[k])).max(0.01);
            corners_px[k] = lens.to_pixel(ideal[k]);
        }
        Ok(EdgeFit {
            corners_px,
            corners_ideal: ideal,
            sigma_px,
        })
    }

    /// [`Self::fit_side`] of the side from ideal `a` to ideal `b`, reading
    /// each scanline alone, and if too few of them find the edge, once more
    /// with `params.along_half_taps` samples averaged along it each side.
    #[allow(clippy::too_many_arguments)]
    fn fit_side_or_averaged(
        &mut self,
        side: usize,
        a: Vector2<f64>,
        b: Vector2<f64>,
        thickness_px: f64,
        window_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
    ) -> Result<Line, EdgeFailure> {
        let mut line = Err(EdgeFailure::TooFewPoints { side });
        for t in [0, params.along_half_taps] {
            line = self.fit_side(side, a, b, thickness_px, window_px, img, lens, params, t);
            if !matches!(line, Err(EdgeFailure::TooFewPoints { .. })) || params.along_half_taps == 0
            {
                break;
            }
        }
        line
    }

    /// Scans and fits one side, from ideal `a` to ideal `b`. Not inlined
    /// (as when it had two call sites): inlined into
    /// [`Self::fit_side_or_averaged`], its scalar scan's bulk costs that
    /// loop about 500 instructions a side (callgrind, `pair_vga`).
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn fit_side(
        &mut self,
        side: usize,
        a: Vector2<f64>,
        b: Vector2<f64>,
        thickness_px: f64,
        window_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
        half_taps: usize,
    ) -> Result<Line, EdgeFailure> {
        let scan = self.scan_side(a, b, thickness_px, window_px, img, lens, params, half_taps);
        let Some(t) = scan.along_px.filter(|_| scan.points >= 4) else {
            return Err(EdgeFailure::TooFewPoints { side });
        };
        let (attempted, inward_px) = (scan.attempted, Vector2::new(-t.y, t.x));
        let line = self.fit_robust(inward_px, lens, a, b)?;
        let fraction = line.count as f64 / attempted.max(1) as f64;
        if fraction < params.min_inlier_fraction || line.count < 4 {
            return Err(EdgeFailure::TooFewPoints { side });
        }
        Ok(line)
    }

    /// Collects edge points of the side from ideal `a` to ideal `b`, by
    /// [`Self::scan_side_body`] compiled for AVX2 where the CPU has it (its
    /// lens arithmetic then takes four lanes a step, not two: the same
    /// operations in the same order, so the same points).
    #[allow(clippy::too_many_arguments)]
    fn scan_side(
        &mut self,
        a: Vector2<f64>,
        b: Vector2<f64>,
        thickness_px: f64,
        window_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
        half_taps: usize,
    ) -> SideScan {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect() {
            // SAFETY: the CPU has AVX2: `avx2` exists.
            #[allow(unsafe_code)]
            return unsafe {
                self.scan_side_avx2(
                    avx2,
                    a,
                    b,
                    thickness_px,
                    window_px,
                    img,
                    lens,
                    params,
                    half_taps,
                )
            };
        }
        self.scan_side_body(a, b, thickness_px, window_px, img, lens, params, half_taps)
    }

    /// [`Self::scan_side_body`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    fn scan_side_avx2(
        &mut self,
        _avx2: Avx2,
        a: Vector2<f64>,
        b: Vector2<f64>,
        thickness_px: f64,
        window_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
        half_taps: usize,
    ) -> SideScan {
        self.scan_side_body(a, b, thickness_px, window_px, img, lens, params, half_taps)
    }

    /// [`Self::scan_side`]'s work, inlined into it so that its loops are
    /// compiled for the instruction set chosen there.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn scan_side_body(
        &mut self,
        a: Vector2<f64>,
        b: Vector2<f64>,
        thickness_px: f64,
        window_px: f64,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &EdgeParams,
        half_taps: usize,
    ) -> SideScan {
        self.points.clear();
        let (pa, pb) = (lens.to_pixel(a), lens.to_pixel(b));
        let len_px = (pb - pa).norm();
        let margin = thickness_px + params.corner_margin_px;
        let mut scan = SideScan {
            attempted: 0,
            points: 0,
            along_px: None,
        };
        if len_px < 2.0 * margin + 3.0 {
            return scan;
        }
        // One scanline per pixel of length, at most `max_samples` a side.
        let samples = ((len_px - 2.0 * margin) as usize).clamp(3, params.max_samples.max(3));
        let t_px = (pb - pa) / len_px;
        let horizontal = t_px.x.abs() >= t_px.y.abs();
        let r = window_px.ceil() as i64;
        // Per scanline: 0 no edge point, 1 a point, 2 the profile holds
        // saturated pixels (a lamp beside the frame: nothing to read, but
        // not a sign of an occluder).
        let mut status = [0u8; BATCH];
        let samples = samples.min(status.len());
        let lanes = &mut *self.lanes;
        // Follow the straight ideal line, so the curved image of the edge
        // is tracked through the distortion: the scanlines' points on it,
        // their pixels and Jacobians, lane by lane.
        // Scanline s at the fraction (margin + (s + 1/2) spacing) / length
        // of the side, without a division a scanline.
        let [qx, qy] = &mut lanes.near.ideal;
        let (spacing, per_px) = ((len_px - 2.0 * margin) / samples as f64, 1.0 / len_px);
        for s in 0..samples {
            let f = (margin + spacing * (s as f64 + 0.5)) * per_px;
            (qx[s], qy[s]) = (a.x + (b.x - a.x) * f, a.y + (b.y - a.y) * f);
        }
        lens.to_pixel_jacobian_batch(&mut lanes.near, samples);
        let found = if horizontal {
            lanes.read_scanlines::<true>(samples, t_px, r, half_taps, img, params, &mut status)
        } else {
            lanes.read_scanlines::<false>(samples, t_px, r, half_taps, img, params, &mut status)
        };
        // The points lie a few pixels from their scanline's `p`:
        // undistorted from its `q` through the Jacobian there.
        let ScanLanes {
            near,
            found_px: [fx, fy],
            found_weight,
            found_scanline,
            ..
        } = lanes;
        let points = &mut self.points;
        lens.to_ideal_near_batch(near, &fx[..found], &fy[..found], |i, ideal| {
            points.push(EdgePoint {
                ideal,
                weight: found_weight[i],
            });
            status[usize::from(found_scanline[i])] = 1;
        });
        let status = &status[..samples];
        let (attempted, covered) = side_coverage(status);
        scan.attempted = attempted;
        if covered {
            scan.points = self.points.len();
            scan.along_px = Some(t_px);
        }
        scan
    }

    /// The side from ideal `a` to `b` moved onto the line through the last
    /// scan's points (`a` and `b` projected onto it), if that line runs
    /// roughly along the side (within 20 degrees) and stays within a few
    /// pixels of it.
    fn recentred(
        &mut self,
        a: Vector2<f64>,
        b: Vector2<f64>,
        lens: &Lens,
    ) -> Option<(Vector2<f64>, Vector2<f64>)> {
        let (pa, pb) = (lens.to_pixel(a), lens.to_pixel(b));
        let t = (pb - pa).normalize();
        let line = self.fit_robust(Vector2::new(-t.y, t.x), lens, a, b).ok()?;
        if line.count < 5 {
            return None;
        }
        let dir = Vector2::new(-line.n.y, line.n.x);
        let side = (b - a).normalize();
        if dir.dot(&side).abs() < 20f64.to_radians().cos() {
            return None;
        }
        let project = |p: Vector2<f64>| p - line.n * (line.n.dot(&p) - line.d);
        let (a2, b2) = (project(a), project(b));
        let scale = lens.local_scale(line.centroid);
        let moved = ((a2 - a).norm().max((b2 - b).norm())) * scale;
        (moved <= 8.0).then_some((a2, b2))
    }

    /// The outlier limit of the residuals, px: three robust sigmas (1.4826
    /// times their median), clamped to 0.25 .. 1. Where the clamp decides,
    /// a count tells without finding the median: the limiting function is
    /// monotone, so if more than half the residuals give the lower bound,
    /// so does the median (and likewise the upper); otherwise the median
    /// is found by selection, on the bit patterns: for values without a
    /// sign bit (the residuals are magnitudes) their order as integers is
    /// [`f64::total_cmp`]'s, and integers compare faster.
    fn outlier_limit(&mut self) -> f64 {
        let limit_of = |median: f64| (3.0 * (median * 1.4826)).clamp(0.25, 1.0);
        let n = self.residuals.len();
        let mid = n / 2;
        let (mut low, mut high, mut odd) = (0, 0, 0);
        for &r in &self.residuals {
            let g = 3.0 * (r * 1.4826);
            low += usize::from(g <= 0.25);
            high += usize::from(g >= 1.0);
            odd += usize::from(r.is_nan() || r.is_sign_negative());
        }
        if odd == 0 && low > mid {
            return 0.25;
        }
        if odd == 0 && high >= n - mid {
            return 1.0;
        }
        if odd > 0 {
            let mut sorted = self.residuals.clone();
            let (_, &mut median, _) = sorted.select_nth_unstable_by(mid, f64::total_cmp);
            return limit_of(median);
        }
        self.sorted.clear();
        self.sorted
            .extend(self.residuals.iter().map(|r| r.to_bits()));
        let (_, &mut median, _) = self.sorted.select_nth_unstable(mid);
        limit_of(f64::from_bits(median))
    }

    /// Fits the side's points, drops outliers (beyond 3 robust sigmas,
    /// within 0.25 to 1 px), and fits again.
    fn fit_robust(
        &mut self,
        inward_px: Vector2<f64>,
        lens: &Lens,
        a: Vector2<f64>,
        b: Vector2<f64>,
    ) -> Result<Line, EdgeFailure> {
        // Inward normal in ideal coordinates: perpendicular to a->b, on the
        // side that maps to `inward_px`.
        let t = (b - a).normalize();
        let mut inward = Vector2::new(-t.y, t.x);
        let mid = (a + b) * 0.5;
        let probe = lens.to_pixel(mid + inward * 1e-4) - lens.to_pixel(mid);
        if probe.dot(&inward_px) < 0.0 {
            inward = -inward;
        }
        let first = fit_line(&self.points, inward).ok_or(EdgeFailure::Degenerate)?;
        let scale = lens.local_scale(first.centroid);
        self.residuals.clear();
        self.residuals.extend(
            self.points
                .iter()
                .map(|p| (first.n.dot(&p.ideal) - first.d).abs() * scale),
        );
        let limit = self.outlier_limit();
        // Nothing to drop (the common case on a clean edge): the second
        // fit would see the same points in the same order, so it would be
        // this one, bit for bit.
        if self.residuals.iter().all(|&r| r <= limit) {
            return Ok(first);
        }
        let mut k = 0;
        let residuals = &self.residuals;
        self.points.retain(|_| {
            let keep = residuals[k] <= limit;
            k += 1;
            keep
        });
        fit_line(&self.points, inward).ok_or(EdgeFailure::Degenerate)
    }
}

/// What the scan of one side gave.
struct SideScan {
    /// Scanlines attempted (those through saturated pixels not counted).
    attempted: usize,
    /// Edge points kept (0 if they do not cover the side).
    points: usize,
    /// The unit direction of the side on screen, from its first corner to
    /// its second, where points were kept.
    along_px: Option<Vector2<f64>>,
}

/// Of a side's scanline statuses (0 no edge point, 1 a point, 2
/// saturated): how many count as attempted (the saturated ones do not),
/// and whether its points cover it. A side whose points stop well short of
/// a corner (hidden by an occluder or the border) would put that corner at
/// the end of a long extrapolation: refused. Scanlines that crossed
/// saturated pixels do not count against the side, but its points must
/// then still cover half of it.
#[inline(always)]
fn side_coverage(status: &[u8]) -> (usize, bool) {
    let samples = status.len();
    let saturated = status.iter().filter(|&&v| v == 2).count();
    let attempted = samples - saturated;
    let reach = (samples as f64 * 0.34).ceil() as usize;
    let (Some(first), Some(last)) = (
        status.iter().position(|&v| v == 1),
        status.iter().rposition(|&v| v == 1),
    ) else {
        return (attempted, false);
    };
    let unread = |range: &[u8]| range.iter().filter(|&&v| v == 0).count();
    let (before, after) = (unread(&status[..first]), unread(&status[last + 1..]));
    let explained = first + (samples - 1 - last) > before + after;
    let span_ok = !explained || 2 * (last + 1 - first) >= samples;
    (attempted, before <= reach && after <= reach && span_ok)
}

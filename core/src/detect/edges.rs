//! Sub-pixel corners: edge points of the frame's outer edge found on pixel
//! scanlines of the linear difference, lines fitted to them in ideal
//! (undistorted) coordinates, corners as the lines' intersections.
//!
//! On each scanline across an edge the outer edge is the steepest rise of
//! the linear profile going inwards. For a symmetric blur the inflection of a
//! blurred step lies exactly on the edge, whatever the blur; the thin frame's
//! inner edge (a fall) is too far away to pull it measurably. The peak of the
//! discrete derivative is located by a Gaussian (log-parabola) fit.

use nalgebra::{Matrix2, Point2, Vector2};

use super::lens::{BATCH, Lens, NearBatch};
use super::linear::{LinearDiff, round_i64};
use super::simd::peak_offset;
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx2, PROFILE_LEN, ProfileStarts, RISE_LANES, profile_fits};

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

    /// Scans and fits one side, from ideal `a` to ideal `b`.
    #[allow(clippy::too_many_arguments)]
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

impl ScanLanes {
    /// Reads the first `samples` scanlines (the side running along `t_px`,
    /// more along x than y if `HORIZONTAL`), their pixels and Jacobians in
    /// `near`: marks those through saturated pixels in `status`, packs
    /// those that found an edge point at the front of `near` and the
    /// `found_*` lanes, and returns how many did.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn read_scanlines<const HORIZONTAL: bool>(
        &mut self,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        half_taps: usize,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let samples = samples.min(BATCH);
        // The origins first, lane by lane, so that no scanline's reads wait
        // on its own rounding and division.
        let [px, py] = &self.near.px;
        let [ox, oy] = &mut self.origin;
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect() {
            let (px, py) = (&px[..samples], &py[..samples]);
            avx2.scan_origins(HORIZONTAL, px, py, [t_px.x, t_px.y], ox, oy);
            if half_taps == 0 && 2 * r + 2 == PROFILE_LEN as i64 {
                return self.read_scanlines_avx2::<HORIZONTAL>(
                    avx2, samples, t_px, r, img, params, status,
                );
            }
            return self.read_scanlines_one_by_one::<HORIZONTAL>(
                samples, t_px, r, half_taps, img, params, status,
            );
        }
        for s in 0..samples {
            (ox[s], oy[s]) = scan_origin::<HORIZONTAL>(Point2::new(px[s], py[s]), t_px);
        }
        self.read_scanlines_one_by_one::<HORIZONTAL>(
            samples, t_px, r, half_taps, img, params, status,
        )
    }

    /// [`Self::read_scanlines`] one scanline at a time, from the origins.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn read_scanlines_one_by_one<const HORIZONTAL: bool>(
        &mut self,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        half_taps: usize,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let mut found = 0;
        for s in 0..samples {
            let origin = (self.origin[0][s], self.origin[1][s]);
            let scan = scan_one::<HORIZONTAL>(origin, t_px, r, half_taps, img, params);
            self.keep(s, scan, &mut found, status);
        }
        found
    }

    /// Files scanline `s`'s outcome: an edge point is packed into lane
    /// `found` (which then moves on), saturation marked in `status`.
    #[inline(always)]
    fn keep(&mut self, s: usize, scan: Scan, found: &mut usize, status: &mut [u8; BATCH]) {
        match scan {
            Scan::Point(pt, weight) => {
                let f = *found;
                self.near.move_lane(s, f);
                (self.found_px[0][f], self.found_px[1][f]) = (pt.x, pt.y);
                self.found_weight[f] = weight;
                self.found_scanline[f] = s as u8;
                *found += 1;
            }
            Scan::Saturated => status[s] = 2,
            Scan::Nothing => {}
        }
    }

    /// [`Self::read_scanlines`] for single-pixel profiles of
    /// [`PROFILE_LEN`] samples, eight scanlines at a time with AVX2
    /// ([`Avx2::profile_rises`]: the same operations as [`scan_one`], so
    /// the same points); a scanline whose window leaves the image is read
    /// by [`scan_one`] alone.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)] // lanes index several arrays
    #[inline(always)]
    fn read_scanlines_avx2<const HORIZONTAL: bool>(
        &mut self,
        avx2: Avx2,
        samples: usize,
        t_px: Vector2<f64>,
        r: i64,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
        status: &mut [u8; BATCH],
    ) -> usize {
        let (on, off) = img.frames();
        let (on_data, off_data) = (on.data(), off.data());
        // The gathers index the buffers with 32-bit offsets.
        if on_data.len() >= i32::MAX as usize || off_data.len() >= i32::MAX as usize {
            return self
                .read_scanlines_one_by_one::<HORIZONTAL>(samples, t_px, r, 0, img, params, status);
        }
        let (on_s, off_s) = (on.stride() as i64, off.stride() as i64);
        let step = scan_step::<HORIZONTAL>(t_px);
        let (walk_on, walk_off) = (step.0 + step.1 * on_s, step.0 + step.1 * off_s);
        // A lane's first pixel in a buffer, if every 4-byte word the
        // gathers read from its samples lies inside it.
        let start_in = |x0: i64, y0: i64, stride: i64, walk: i64, len: usize| {
            let a = x0 + y0 * stride + (-r - 1) * walk;
            profile_fits(a, walk, len).then_some(a as i32)
        };
        let mut found = 0;
        for c in (0..samples).step_by(RISE_LANES) {
            let lanes = (samples - c).min(RISE_LANES);
            let mut starts = ProfileStarts {
                on_walk: walk_on as i32,
                off_walk: walk_off as i32,
                ..ProfileStarts::default()
            };
            let mut vector = [false; RISE_LANES];
            let mut first = None;
            for l in 0..lanes {
                let (x0, y0) = (self.origin[0][c + l], self.origin[1][c + l]);
                if !window_inside::<HORIZONTAL>((x0, y0), step, r, 0, img) {
                    continue;
                }
                let (Some(a), Some(b)) = (
                    start_in(x0, y0, on_s, walk_on, on_data.len()),
                    start_in(x0, y0, off_s, walk_off, off_data.len()),
                ) else {
                    continue;
                };
                (starts.on_start[l], starts.off_start[l], vector[l]) = (a, b, true);
                first.get_or_insert(l);
            }
            // Lanes read one by one borrow a vector lane's positions (their
            // results are not used).
            let rises = first.map(|f| {
                for l in 0..RISE_LANES {
                    if !vector[l] {
                        (starts.on_start[l], starts.off_start[l]) =
                            (starts.on_start[f], starts.off_start[f]);
                    }
                }
                avx2.profile_rises(on_data, off_data, &starts, img.lut(), params.min_step)
            });
            for l in 0..lanes {
                let s = c + l;
                let origin = (self.origin[0][s], self.origin[1][s]);
                let scan = match &rises {
                    Some(rises) if vector[l] => match rises.status[l] {
                        2 => Scan::Saturated,
                        1 => rise_point(
                            usize::from(rises.best[l]),
                            rises.rise[l],
                            rises.offset[l],
                            r,
                            origin,
                            step,
                        ),
                        _ => Scan::Nothing,
                    },
                    _ => scan_one::<HORIZONTAL>(origin, t_px, r, 0, img, params),
                };
                self.keep(s, scan, &mut found, status);
            }
        }
        found
    }
}

/// What one scanline gave.
enum Scan {
    /// The steepest inward rise: its position in pixels and its size.
    Point(Point2<f64>, f64),
    /// The profile holds saturated pixels (a lie: nothing measured).
    Saturated,
    /// No edge (too weak, lit outside, or cut by the border).
    Nothing,
}

/// The pixel a scanline through pixel position `p` across an edge running
/// along `t_px` starts from (see [`scan_one`]): on the integer column (row)
/// nearest `p`, the predicted crossing moved along the edge direction.
#[inline(always)]
fn scan_origin<const HORIZONTAL: bool>(p: Point2<f64>, t_px: Vector2<f64>) -> (i64, i64) {
    // The nearest column (row) is already an integer: rounding it again
    // as a float would give it back.
    if HORIZONTAL {
        let x0 = round_i64(p.x);
        let x = x0 as f64;
        (x0, round_i64(p.y + (x - p.x) * t_px.y / t_px.x))
    } else {
        let y0 = round_i64(p.y);
        let y = y0 as f64;
        (round_i64(p.x + (y - p.y) * t_px.x / t_px.y), y0)
    }
}

/// The pixel step of a scanline across an edge running along `t_px`,
/// inwards (the corners run clockwise on screen, so the inward normal is
/// `(-t.y, t.x)`): down or up a column if `HORIZONTAL`, else along a row.
#[inline(always)]
fn scan_step<const HORIZONTAL: bool>(t_px: Vector2<f64>) -> (i64, i64) {
    let inward = Vector2::new(-t_px.y, t_px.x);
    if HORIZONTAL {
        (0, if inward.y >= 0.0 { 1 } else { -1 })
    } else {
        (if inward.x >= 0.0 { 1 } else { -1 }, 0)
    }
}

/// Whether the whole window of a scanline from `(x0, y0)` lies inside the
/// image: its samples at offsets `-r - 1 ..= r` along `step`, each with
/// `half` pixels either side across the scan.
#[inline(always)]
fn window_inside<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
    r: i64,
    half: i64,
    img: &LinearDiff<'_>,
) -> bool {
    let (x_lo, x_hi, y_lo, y_hi) = if HORIZONTAL {
        let (a, b) = (y0 + step_y * (-r - 1), y0 + step_y * r);
        (x0 - half, x0 + half, a.min(b), a.max(b))
    } else {
        let (a, b) = (x0 + step_x * (-r - 1), x0 + step_x * r);
        (a.min(b), a.max(b), y0 - half, y0 + half)
    };
    img.contains(x_lo, y_lo) && img.contains(x_hi, y_hi)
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

/// One scanline from pixel `(x0, y0)` (from [`scan_origin`]) across an edge
/// running along `t_px`, down a column if `HORIZONTAL` (the edge runs more
/// along x than y), else along a row: the position of the steepest inward
/// rise and its size. (A side's scanlines all run one way: one copy for
/// each, so neither computes the other's geometry.)
fn scan_one<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    t_px: Vector2<f64>,
    r: i64,
    half_taps: usize,
    img: &LinearDiff<'_>,
    params: &EdgeParams,
) -> Scan {
    let horizontal = HORIZONTAL;
    let (step_x, step_y) = scan_step::<HORIZONTAL>(t_px);
    let n = (2 * r + 1) as usize;
    let mut vals = [0f32; 16];
    if n + 1 > vals.len() {
        return Scan::Nothing;
    }
    // Each profile sample averages `2 half + 1` pixels along the edge (the
    // row of a column scan, the column of a row scan): for a straight edge
    // that is a symmetric blur of the profile across it, so the steepest
    // rise stays on the edge, and the noise falls by the root of the taps.
    let half = half_taps as i64;
    // The whole window inside the image (the common case): read it without
    // per-pixel bounds checks, the same values in the same order as below.
    if window_inside::<HORIZONTAL>((x0, y0), (step_x, step_y), r, half, img) {
        if !read_window(
            img,
            x0,
            y0,
            step_x,
            step_y,
            r,
            half,
            horizontal,
            &mut vals[..=n],
        ) {
            return Scan::Saturated;
        }
        return locate_rise(&vals, 0, n, r, x0, y0, step_x, step_y, params);
    }
    scan_one_at_border::<HORIZONTAL>((x0, y0), (step_x, step_y), r, half, img, params, vals)
}

/// [`scan_one`] where its window leaves the image: the profile may be cut
/// by the image border at either end, so the stretch around the predicted
/// edge is kept, each pixel read with its bounds checked. `vals` has room
/// for the whole window.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn scan_one_at_border<const HORIZONTAL: bool>(
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
    r: i64,
    half: i64,
    img: &LinearDiff<'_>,
    params: &EdgeParams,
    mut vals: [f32; 16],
) -> Scan {
    let n = (2 * r + 1) as usize;
    let centre = (r + 1) as usize;
    let (mut lo, mut hi) = (centre, centre);
    let (px, py) = if HORIZONTAL { (1i64, 0i64) } else { (0, 1) };
    let scale = 1.0 / (2 * half + 1) as f32;
    let read = |x: i64, y: i64| -> Option<f32> {
        if half == 0 {
            return img.at(x, y);
        }
        let mut s = 0.0;
        for j in -half..=half {
            s += img.at(x + px * j, y + py * j)?;
        }
        Some(s * scale)
    };
    let inside = |x: i64, y: i64| {
        img.contains(x - px * half, y - py * half) && img.contains(x + px * half, y + py * half)
    };
    vals[centre] = match read(x0, y0) {
        Some(v) => v,
        None if inside(x0, y0) => return Scan::Saturated,
        None => return Scan::Nothing,
    };
    while lo > 0 {
        let off = (lo - 1) as i64 - r - 1;
        let (x, y) = (x0 + step_x * off, y0 + step_y * off);
        match read(x, y) {
            Some(v) => {
                lo -= 1;
                vals[lo] = v;
            }
            // Saturated pixels inside the image make the profile a lie.
            None if inside(x, y) => return Scan::Saturated,
            None => break,
        }
    }
    while hi < n {
        let off = (hi + 1) as i64 - r - 1;
        let (x, y) = (x0 + step_x * off, y0 + step_y * off);
        match read(x, y) {
            Some(v) => {
                hi += 1;
                vals[hi] = v;
            }
            None if inside(x, y) => return Scan::Saturated,
            None => break,
        }
    }
    locate_rise(&vals, lo, hi, r, x0, y0, step_x, step_y, params)
}

/// Reads the profile samples `vals[i]` at offsets `i - r - 1` along the scan
/// from `(x0, y0)`, each the mean of `2 half + 1` pixels across it (summed
/// in the order of the checked reads); all pixels must lie in the image.
/// False if one of the LED-on pixels is saturated.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn read_window(
    img: &LinearDiff<'_>,
    x0: i64,
    y0: i64,
    step_x: i64,
    step_y: i64,
    r: i64,
    half: i64,
    horizontal: bool,
    vals: &mut [f32],
) -> bool {
    let (on, off) = img.frames();
    let (on_data, off_data) = (on.data(), off.data());
    let (on_s, off_s) = (on.stride() as i64, off.stride() as i64);
    let lut = img.lut();
    // Offsets of the pixels of one sample across the scan, and of the
    // samples along it, in each buffer.
    let (tap_on, tap_off) = if horizontal { (1, 1) } else { (on_s, off_s) };
    let (walk_on, walk_off) = (step_x + step_y * on_s, step_x + step_y * off_s);
    let start = -r - 1;
    let mut i_on = x0 + y0 * on_s + start * walk_on;
    let mut i_off = x0 + y0 * off_s + start * walk_off;
    let scale = 1.0 / (2 * half + 1) as f32;
    let mut saturated = false;
    for v in vals.iter_mut() {
        if half == 0 {
            let a = on_data[i_on as usize];
            saturated |= a == u8::MAX;
            *v = lut[a as usize] - lut[off_data[i_off as usize] as usize];
        } else {
            let mut s = 0.0;
            for j in -half..=half {
                let a = on_data[(i_on + tap_on * j) as usize];
                saturated |= a == u8::MAX;
                s += lut[a as usize] - lut[off_data[(i_off + tap_off * j) as usize] as usize];
            }
            *v = s * scale;
        }
        i_on += walk_on;
        i_off += walk_off;
    }
    !saturated
}

/// The steepest inward rise of the profile `vals[lo..=hi]` (sample `i` at
/// offset `i - r - 1` from `(x0, y0)` along the scan), as [`scan_one`]
/// returns it.
#[allow(clippy::too_many_arguments)]
#[inline]
fn locate_rise(
    vals: &[f32; 16],
    lo: usize,
    hi: usize,
    r: i64,
    x0: i64,
    y0: i64,
    step_x: i64,
    step_y: i64,
    params: &EdgeParams,
) -> Scan {
    if hi - lo < 4 {
        return Scan::Nothing;
    }
    // Differences between neighbours, d[k] sits between vals[k] and vals[k+1].
    let mut best = lo;
    let mut best_d = f32::MIN;
    for k in lo..hi {
        let d = vals[k + 1] - vals[k];
        if d > best_d {
            best_d = d;
            best = k;
        }
    }
    if best_d < params.min_step || best == lo || best + 1 >= hi {
        return Scan::Nothing;
    }
    // The outer edge rises from the dark: where the outside is lit too (a
    // lamp's flicker or motion residue), the rise is not the frame's edge.
    let (outside, outside_max) = vals[lo..best]
        .iter()
        .fold((f32::MAX, f32::MIN), |(min, max), &v| {
            (min.min(v), max.max(v))
        });
    let inside = vals[best + 1];
    if outside_max - outside > 0.5 * (inside - outside) {
        return Scan::Nothing;
    }
    let (before, after) = (vals[best] - vals[best - 1], vals[best + 2] - vals[best + 1]);
    let offset = peak_offset(before, best_d, after);
    rise_point(best, best_d, offset, r, (x0, y0), (step_x, step_y))
}

/// The edge point of a profile's steepest rise `rise` from sample `best`
/// to `best + 1` (sample `i` at offset `i - r - 1` along the scan from
/// `origin`), the derivative's peak `offset` samples from the rise's
/// middle ([`peak_offset`]).
#[inline]
fn rise_point(
    best: usize,
    rise: f32,
    offset: f32,
    r: i64,
    (x0, y0): (i64, i64),
    (step_x, step_y): (i64, i64),
) -> Scan {
    // Position along the scan of the rise: between samples best and best+1.
    let along = (best as i64 - r - 1) as f64 + 0.5 + f64::from(offset);
    let pt = Point2::new(
        x0 as f64 + step_x as f64 * along,
        y0 as f64 + step_y as f64 * along,
    );
    Scan::Point(pt, f64::from(rise))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_side_is_moved_onto_the_line_of_its_points() {
        // The side was predicted along y = 10 from x = 10 to 40 (a quad
        // that cut a corner); its points lie on y = 13 over the right part.
        let lens = Lens::pinhole();
        let mut s = EdgeScratch::default();
        let point = |x: f64, y: f64| EdgePoint {
            ideal: Vector2::new(x, y),
            weight: 1.0,
        };
        for k in 0..12 {
            let jitter = 0.05 * f64::from(k % 3) - 0.05;
            s.points
                .push(point(22.0 + 1.5 * f64::from(k), 13.0 + jitter));
        }
        let (a, b) = (Vector2::new(10.0, 10.0), Vector2::new(40.0, 10.0));
        let (a2, b2) = s.recentred(a, b, &lens).unwrap();
        assert!((a2 - Vector2::new(10.0, 13.0)).norm() < 0.1, "{a2:?}");
        assert!((b2 - Vector2::new(40.0, 13.0)).norm() < 0.1, "{b2:?}");
        // Points running across the side (a cell's edge, a neighbour) do
        // not move it.
        s.points.clear();
        for k in 0..12 {
            s.points.push(point(25.0, 4.0 + f64::from(k)));
        }
        assert!(s.recentred(a, b, &lens).is_none());
        // Nor do points far from it.
        s.points.clear();
        for k in 0..12 {
            s.points.push(point(12.0 + 2.0 * f64::from(k), 25.0));
        }
        assert!(s.recentred(a, b, &lens).is_none());
    }

    /// Random frames with saturated pixels, flat and sloped patches and
    /// steps, for comparing the scan paths.
    #[cfg(target_arch = "x86_64")]
    fn test_frames(w: usize, h: usize, stride: usize, seed: &mut u64) -> (Vec<u8>, Vec<u8>) {
        let mut next = || {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (*seed >> 33) as u32
        };
        let (mut on, mut off) = (vec![0u8; stride * h], vec![0u8; stride * h]);
        for y in 0..h {
            for x in 0..w {
                // Bright squares on a dark ground, noise, the odd lamp.
                let lit = (x / 7 + y / 5) % 3 == 0;
                let base = if lit { 150 } else { 20 };
                let r = next();
                on[y * stride + x] = if r % 97 == 0 {
                    255
                } else {
                    (base + r % 40) as u8
                };
                off[y * stride + x] = (10 + (r >> 8) % 30) as u8;
            }
        }
        (on, off)
    }

    /// Lanes `a` and `b` (the same pixel positions) read by the vector and
    /// by the one-by-one path, from the same origins: their counts and
    /// statuses.
    #[cfg(target_arch = "x86_64")]
    fn both_paths<const HORIZONTAL: bool>(
        avx2: Avx2,
        a: &mut ScanLanes,
        b: &mut ScanLanes,
        samples: usize,
        t_px: Vector2<f64>,
        img: &LinearDiff<'_>,
        params: &EdgeParams,
    ) -> ((usize, [u8; BATCH]), (usize, [u8; BATCH])) {
        for s in 0..samples {
            let p = Point2::new(a.near.px[0][s], a.near.px[1][s]);
            (a.origin[0][s], a.origin[1][s]) = scan_origin::<HORIZONTAL>(p, t_px);
        }
        b.origin = a.origin;
        let (mut st_a, mut st_b) = ([0u8; BATCH], [0u8; BATCH]);
        let fa =
            a.read_scanlines_avx2::<HORIZONTAL>(avx2, samples, t_px, 3, img, params, &mut st_a);
        let fb =
            b.read_scanlines_one_by_one::<HORIZONTAL>(samples, t_px, 3, 0, img, params, &mut st_b);
        ((fa, st_a), (fb, st_b))
    }

    #[test]
    fn vector_scanlines_find_the_points_of_the_scalar_ones() {
        #[cfg(target_arch = "x86_64")]
        {
            let Some(_) = Avx2::detect() else {
                return;
            };
            let lut = super::super::linear::linear_lut(2.2);
            let params = EdgeParams {
                window_px: 3.0,
                corner_margin_px: 1.5,
                min_inlier_fraction: 0.6,
                min_step: 2.0,
                passes: 1,
                max_samples: 32,
                along_half_taps: 1,
            };
            let mut seed = 99u64;
            let mut points = 0;
            for (w, h, stride) in [(64usize, 48usize, 64usize), (37, 29, 41), (20, 9, 20)] {
                let (on, off) = test_frames(w, h, stride, &mut seed);
                let on_f = super::super::frame::GrayFrame::new(&on, w, h, stride).unwrap();
                let off_f = super::super::frame::GrayFrame::new(&off, w, h, stride).unwrap();
                let img = LinearDiff::new(on_f, off_f, &lut);
                for trial in 0..300 {
                    let angle = f64::from(trial) * 0.37;
                    let t_px = Vector2::new(angle.cos(), angle.sin());
                    let samples = 1 + trial as usize % BATCH;
                    let mut a = ScanLanes::default();
                    for s in 0..samples {
                        // Origins inside, near and beyond the border.
                        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                        let u = (seed >> 40) as f64 / f64::from(1u32 << 24);
                        let v = (seed >> 16 & 0xff_ffff) as f64 / f64::from(1u32 << 24);
                        a.near.px[0][s] = -6.0 + u * (w as f64 + 12.0);
                        a.near.px[1][s] = -6.0 + v * (h as f64 + 12.0);
                    }
                    let mut b = ScanLanes::default();
                    b.near.px = a.near.px;
                    let horizontal = t_px.x.abs() >= t_px.y.abs();
                    let avx2 = Avx2::detect().unwrap();
                    let ((fa, st_a), (fb, st_b)) = if horizontal {
                        both_paths::<true>(avx2, &mut a, &mut b, samples, t_px, &img, &params)
                    } else {
                        both_paths::<false>(avx2, &mut a, &mut b, samples, t_px, &img, &params)
                    };
                    assert_eq!(fa, fb, "{w}x{h} trial {trial}");
                    assert_eq!(st_a, st_b, "{w}x{h} trial {trial}");
                    for i in 0..fa {
                        assert_eq!(a.found_scanline[i], b.found_scanline[i]);
                        assert_eq!(a.found_px[0][i].to_bits(), b.found_px[0][i].to_bits());
                        assert_eq!(a.found_px[1][i].to_bits(), b.found_px[1][i].to_bits());
                        assert_eq!(a.found_weight[i].to_bits(), b.found_weight[i].to_bits());
                    }
                    points += fa;
                }
            }
            // The frames hold edges: the comparison saw points.
            assert!(points > 500, "{points}");
        }
    }

    #[test]
    fn the_line_fit_matches_two_passes_over_the_points() {
        // A side of 40 px at 400 px per unit, its points 0.05 px off the
        // line at random, weights uneven; against the centroid, scatter and
        // sums of squares taken the plain way.
        let mut seed = 5u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for angle in [0.0f64, 0.3, 1.2, 2.9] {
            let (t, nrm) = (
                Vector2::new(angle.cos(), angle.sin()),
                Vector2::new(-angle.sin(), angle.cos()),
            );
            let origin = Vector2::new(0.37, -0.21);
            let points: Vec<EdgePoint> = (0..32)
                .map(|k| EdgePoint {
                    ideal: origin + t * (f64::from(k) * 0.1 / 32.0) + nrm * (rnd() * 0.1 / 400.0),
                    weight: 10.0 + 20.0 * (rnd() + 0.5),
                })
                .collect();
            let line = fit_line(&points, nrm).unwrap();
            let w: f64 = points.iter().map(|p| p.weight).sum();
            let c = points
                .iter()
                .map(|p| p.ideal * p.weight)
                .sum::<Vector2<f64>>()
                / w;
            let dir = Vector2::new(line.n.y, -line.n.x);
            let ss: f64 = points
                .iter()
                .map(|p| (p.ideal - c).dot(&line.n).powi(2))
                .sum();
            let spread2: f64 = points.iter().map(|p| (p.ideal - c).dot(&dir).powi(2)).sum();
            assert!((line.centroid - c).norm() < 1e-15, "{angle}");
            assert!(
                line.n.dot(&t).abs() < 1e-3 && line.n.dot(&nrm) > 0.0,
                "{angle}"
            );
            assert!((line.d - line.n.dot(&c)).abs() < 1e-15);
            assert!(
                (line.sigma - (ss / 30.0).sqrt()).abs() < 1e-6 * line.sigma,
                "{angle}"
            );
            assert!((line.spread2 - spread2).abs() < 1e-9 * spread2, "{angle}");
            // The direction is the scatter's major axis: no other direction
            // has a smaller weighted sum of squares across it.
            let across = |n: Vector2<f64>| -> f64 {
                points
                    .iter()
                    .map(|p| p.weight * (p.ideal - c).dot(&n).powi(2))
                    .sum()
            };
            for tilt in [-1e-3, 1e-3] {
                let m = Vector2::new(
                    line.n.x * f64::cos(tilt) - line.n.y * f64::sin(tilt),
                    line.n.x * f64::sin(tilt) + line.n.y * f64::cos(tilt),
                );
                assert!(across(m) >= across(line.n), "{angle} {tilt}");
            }
        }
        assert!(fit_line(&[], Vector2::new(0.0, 1.0)).is_none());
    }

    #[test]
    fn vector_origins_are_the_scalar_ones() {
        #[cfg(target_arch = "x86_64")]
        if let Some(avx2) = Avx2::detect() {
            let mut seed = 17u64;
            let mut rnd = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (seed >> 11) as f64 / (1u64 << 53) as f64
            };
            for trial in 0..400 {
                let angle = rnd() * std::f64::consts::TAU;
                let t = Vector2::new(angle.cos(), angle.sin());
                let n = trial % 37;
                let (mut px, mut py) = (vec![0.0; n], vec![0.0; n]);
                for i in 0..n {
                    // Halves exactly, either sign, far values, NaN.
                    let pick = |u: f64, v: f64| match (u * 10.0) as u32 {
                        0 => (v * 100.0).round() + 0.5,
                        1 => -(v * 100.0).round() - 0.5,
                        2 => 3e9 * (v - 0.5),
                        3 if v < 0.1 => f64::NAN,
                        _ => -20.0 + v * 700.0,
                    };
                    px[i] = pick(rnd(), rnd());
                    py[i] = pick(rnd(), rnd());
                }
                for horizontal in [true, false] {
                    let (mut ox, mut oy) = (vec![0i64; n], vec![0i64; n]);
                    avx2.scan_origins(horizontal, &px, &py, [t.x, t.y], &mut ox, &mut oy);
                    for i in 0..n {
                        let p = Point2::new(px[i], py[i]);
                        let want = if horizontal {
                            scan_origin::<true>(p, t)
                        } else {
                            scan_origin::<false>(p, t)
                        };
                        assert_eq!((ox[i], oy[i]), want, "{p:?} {t:?} {horizontal}");
                    }
                }
            }
        }
    }

    #[test]
    fn gaussian_peak_offset_is_exact_for_gaussians() {
        // Exact but for f32 rounding, at any height and width.
        for true_off in [-0.4, -0.13, 0.0, 0.21, 0.45] {
            for (height, width) in [(1.0, 0.6), (200.0, 0.45), (0.01, 1.5)] {
                let g = |x: f64| {
                    (height * (-(x - true_off).powi(2) / (2.0 * f64::powi(width, 2))).exp()) as f32
                };
                let est = f64::from(peak_offset(g(-1.0), g(0.0), g(1.0)));
                assert!(
                    (est - true_off).abs() < 2e-6,
                    "{true_off} {height} {width}: {est}"
                );
            }
        }
        // A parabola where a sample is not positive; no peak, no offset.
        assert!((peak_offset(-1.0, 4.0, 2.0) - 0.5 * -3.0 / -7.0).abs() < 1e-7);
        assert_eq!(peak_offset(1.0, 1.0, 1.0), 0.0);
        assert_eq!(peak_offset(1.0, 0.5, 1.0), 0.0);
    }

    #[test]
    fn outlier_limit_is_that_of_the_median() {
        // Residual sets whose median lies below, inside and above the
        // clamp, odd and even counts, with ties: the limit must be the one
        // from the median found by a plain selection.
        let mut s = EdgeScratch::default();
        let mut seed = 12345u64;
        for n in 2..=40 {
            for scale in [0.01, 0.05, 0.1, 0.2, 0.5, 2.0] {
                s.residuals.clear();
                for _ in 0..n {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                    s.residuals.push((u * 8.0).round() / 8.0 * scale);
                }
                let mut sorted = s.residuals.clone();
                let (_, &mut m, _) = sorted.select_nth_unstable_by(n / 2, f64::total_cmp);
                let want = (3.0 * (m * 1.4826)).clamp(0.25, 1.0);
                assert_eq!(s.outlier_limit().to_bits(), want.to_bits(), "{n} {scale}");
            }
        }
    }
}

//! The guided fit's rendering: the marker's pattern (frame and set cells,
//! edges ramped over a sub-sample) sampled at the region's fine grid
//! through the inverse homography, blurred by the optics' Gaussian, and
//! its change as each corner coordinate moves.

use nalgebra::Vector2;

use super::*;

/// The marker's pattern in fractions of its edge (s right, t down from the
/// upright top-left corner): 1 on the frame and the set cells, 0 elsewhere,
/// with edges ramped over one sub-sample so that the rendered image moves
/// smoothly, not in sub-sample steps, as the corners move.
#[derive(Clone, Copy)]
pub(super) struct Pattern {
    /// Whether the frame is lit in this rendering (the parts are rendered
    /// alone for the pattern test).
    lit_frame: bool,
    frame: f64,
    /// Pitch and half cell, fractions.
    pitch: f64,
    half_cell: f64,
    n: u32,
    pub(super) bits: u64,
    /// Sub-samples per unit of s and of t.
    ks: f64,
    kt: f64,
}

/// Coverage of a sub-sample whose centre lies `x` sub-samples inside an
/// edge.
#[inline]
fn ramp(x: f64) -> f64 {
    (x + 0.5).clamp(0.0, 1.0)
}

impl Pattern {
    pub(super) fn new(shape: &MarkerType, cells: &CellGrid, ks: f64, kt: f64) -> Pattern {
        let n = shape.grid;
        let mut bits = 0u64;
        for r in 0..n {
            for c in 0..n {
                if cells.get(r, c) {
                    bits |= 1 << (r * n + c);
                }
            }
        }
        Pattern {
            lit_frame: true,
            frame: shape.frame_m / shape.edge_m,
            pitch: shape.pitch_m() / shape.edge_m,
            half_cell: shape.cell_m / shape.edge_m / 2.0,
            n,
            bits,
            ks,
            kt,
        }
    }

    #[inline]
    pub(super) fn at(&self, s: f64, t: f64) -> f32 {
        let (ks, kt) = (self.ks, self.kt);
        let outer = ramp(s.min(1.0 - s) * ks) * ramp(t.min(1.0 - t) * kt);
        if outer <= 0.0 {
            return 0.0;
        }
        let f = self.frame;
        let inner = ramp((s - f).min(1.0 - f - s) * ks) * ramp((t - f).min(1.0 - f - t) * kt);
        let mut v = if self.lit_frame { outer - inner } else { 0.0 };
        if inner > 0.0 {
            let u = ((s - f) / self.pitch).max(0.0);
            let w = ((t - f) / self.pitch).max(0.0);
            let col = (u as u32).min(self.n - 1);
            let row = (w as u32).min(self.n - 1);
            if self.bits >> (row * self.n + col) & 1 == 1 {
                let du = (u - f64::from(col) - 0.5) * self.pitch;
                let dv = (w - f64::from(row) - 0.5) * self.pitch;
                v += inner
                    * ramp((self.half_cell - du.abs()) * ks)
                    * ramp((self.half_cell - dv.abs()) * kt);
            }
        }
        v as f32
    }
}

impl Pattern {
    /// The same marker with only the frame (`lit_frame`) and the cells
    /// `bits` lit.
    pub(super) fn part(&self, lit_frame: bool, bits: u64) -> Pattern {
        Pattern {
            lit_frame,
            bits,
            ..*self
        }
    }

    /// Every cell of the grid, as bits.
    pub(super) fn all_cells(&self) -> u64 {
        let cells = self.n * self.n;
        if cells >= 64 {
            u64::MAX
        } else {
            (1u64 << cells) - 1
        }
    }
}

/// Gaussian taps at pixel resolution, summing to 1: the optics' blur
/// after the pixel's own box (which the sub-samples average), so that both
/// together have `sigma_px`.
pub(super) fn kernel(sigma_px: f64, reach: usize) -> Vec<f32> {
    let r = reach as i64;
    let sigma = (sigma_px * sigma_px - 1.0 / 12.0).max(0.09).sqrt();
    let g: Vec<f64> = (-r..=r)
        .map(|k| {
            let x = k as f64;
            (-0.5 * x * x / (sigma * sigma)).exp()
        })
        .collect();
    let sum: f64 = g.iter().sum();
    g.iter().map(|v| (v / sum) as f32).collect()
}

impl GuidedScratch {
    /// The template's change per ideal unit as each corner coordinate of
    /// `corners` moves by `eps`, into `moved`; `model` and `frac` must hold
    /// the rendering at `corners`, and are left so.
    pub(super) fn render_moves(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        corners: &[Vector2<f64>; 4],
        eps: f64,
        kg: &[f32],
    ) -> Result<(), GuidedFailure> {
        let n_px = region.w * region.h;
        // The rendering at `corners` waits in `kept_model` (free between
        // the rounds' trials); `frac` is not touched.
        std::mem::swap(&mut self.model, &mut self.kept_model);
        self.moved.resize(NG * n_px, 0.0);
        for p in 0..NG {
            let mut c2 = *corners;
            if p % 2 == 0 {
                c2[p / 2].x += eps;
            } else {
                c2[p / 2].y += eps;
            }
            let inv = match fraction_map(&c2) {
                Ok(inv) => inv,
                Err(e) => {
                    std::mem::swap(&mut self.model, &mut self.kept_model);
                    return Err(e);
                }
            };
            self.render_pattern(region, pattern, &inv, kg);
            let col = &mut self.moved[p * n_px..(p + 1) * n_px];
            for ((m, &v), &b) in col.iter_mut().zip(&self.model).zip(&self.kept_model) {
                *m = (v - b) / eps as f32;
            }
        }
        std::mem::swap(&mut self.model, &mut self.kept_model);
        Ok(())
    }

    /// Ideal coordinates of the fine grid's pixel centres and the data;
    /// fails on saturated pixels within `grow_px` of the predicted
    /// marker (`corners_px`, a convex quad). Saturated pixels farther out
    /// (in the corners of the region of a turned marker) hold no light of
    /// the marker at any corner move the fit allows: they are read as an
    /// empty difference (0), which the background term absorbs.
    pub(super) fn load(
        &mut self,
        img: &LinearDiff<'_>,
        lens: &Lens,
        region: &Region,
        corners_px: &[Point2<f64>; 4],
        grow_px: f64,
    ) -> Result<(), GuidedFailure> {
        let (ew, eh) = (region.ext_w(), region.ext_h());
        let r = region.reach as i64;
        self.ideal.clear();
        for j in 0..eh as i64 {
            // Along a row each pixel starts from an anchor a few pixels back
            // (its Jacobian, then one Newton step: exact to ~1e-9), a new
            // anchor every 4 pixels.
            let mut anchor = None;
            for i in 0..ew as i64 {
                let p = Point2::new((region.x0 - r + i) as f64, (region.y0 - r + j) as f64);
                let q = match &anchor {
                    Some((near, near_px, jac)) if i % 4 != 0 => {
                        lens.to_ideal_near(p, *near, *near_px, jac)
                    }
                    _ => lens.to_ideal(p),
                }
                .ok_or(GuidedFailure::OutOfImage)?;
                if i % 4 == 0 {
                    let (near_px, jac) = lens.to_pixel_jacobian(q);
                    anchor = Some((q, near_px, jac));
                }
                self.ideal.push(q);
            }
        }
        self.data.clear();
        let lut = img.lut();
        for j in 0..region.h as i64 {
            let (on, off) = img
                .rows(region.x0, region.y0 + j, region.w)
                .ok_or(GuidedFailure::OutOfImage)?;
            if on.contains(&u8::MAX) {
                let y = (region.y0 + j) as f64;
                for (i, (&a, &b)) in on.iter().zip(off).enumerate() {
                    if a < u8::MAX {
                        self.data.push(lut[a as usize] - lut[b as usize]);
                        continue;
                    }
                    let x = (region.x0 + i as i64) as f64;
                    if near_quad(corners_px, Point2::new(x, y), grow_px) {
                        return Err(GuidedFailure::Saturated);
                    }
                    self.data.push(0.0);
                }
                continue;
            }
            self.data.extend(
                on.iter()
                    .zip(off)
                    .map(|(&a, &b)| lut[a as usize] - lut[b as usize]),
            );
        }
        Ok(())
    }

    /// Renders the blurred pattern at the region's pixels for the
    /// homography `inv` (ideal -> marker fractions): each pixel's coverage
    /// from `SUPER x SUPER` sub-samples (the lens and the homography are
    /// affine within a pixel, so only pixel centres are mapped), then the
    /// optics' Gaussian at pixel resolution.
    pub(super) fn render(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        inv: &SquareHomography,
        kg: &[f32],
    ) {
        self.render_pattern(region, pattern, inv, kg);
        // Marker fractions of the region's pixel centres (for the
        // brightness plane and the checks).
        let ew = region.ext_w();
        self.frac.clear();
        let r = region.reach;
        for y in 0..region.h {
            for x in 0..region.w {
                self.frac.push(self.st[(y + r) * ew + x + r]);
            }
        }
    }

    /// [`GuidedScratch::render`] into `model` alone (`frac` is left as it
    /// was).
    pub(super) fn render_pattern(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        inv: &SquareHomography,
        kg: &[f32],
    ) {
        self.cover_fine_grid(region, pattern, inv);
        self.blur_fine_grid(region, kg);
    }

    /// Each pixel of the region's fine grid (`fine`), the mean of its
    /// `SUPER` x `SUPER` sub-samples of the pattern (their marker
    /// fractions from the pixel's and its neighbours' through `inv`);
    /// beyond a pixel's reach of the marker nothing is lit.
    fn cover_fine_grid(&mut self, region: &Region, pattern: &Pattern, inv: &SquareHomography) {
        let (ew, eh) = (region.ext_w(), region.ext_h());
        self.st.clear();
        self.st.extend(self.ideal.iter().map(|&q| inv.map_frac(q)));
        self.fine.clear();
        self.fine.resize(ew * eh, 0.0);
        // Beyond a pixel's reach of the marker nothing is lit.
        let (ms, mt) = (
            2.0 * SUPER as f64 / pattern.ks,
            2.0 * SUPER as f64 / pattern.kt,
        );
        for j in 0..eh {
            for i in 0..ew {
                let (s0, t0) = self.st[j * ew + i];
                if s0 < -ms || t0 < -mt || s0 > 1.0 + ms || t0 > 1.0 + mt {
                    continue;
                }
                let (sx, tx) = if i + 1 < ew {
                    let (a, b) = self.st[j * ew + i + 1];
                    (a - s0, b - t0)
                } else {
                    let (a, b) = self.st[j * ew + i - 1];
                    (s0 - a, t0 - b)
                };
                let (sy, ty) = if j + 1 < eh {
                    let (a, b) = self.st[(j + 1) * ew + i];
                    (a - s0, b - t0)
                } else {
                    let (a, b) = self.st[(j - 1) * ew + i];
                    (s0 - a, t0 - b)
                };
                let mut cover = 0f32;
                for b in 0..SUPER {
                    let fy = (b as f64 + 0.5) / SUPER as f64 - 0.5;
                    for a in 0..SUPER {
                        let fx = (a as f64 + 0.5) / SUPER as f64 - 0.5;
                        cover += pattern.at(s0 + sx * fx + sy * fy, t0 + tx * fx + ty * fy);
                    }
                }
                self.fine[j * ew + i] = cover / (SUPER * SUPER) as f32;
            }
        }
    }

    /// The fine grid blurred by the taps `kg` into `model`, at the
    /// region's pixels.
    fn blur_fine_grid(&mut self, region: &Region, kg: &[f32]) {
        let (ew, eh) = (region.ext_w(), region.ext_h());
        // Rows: blur along x at the region's columns, for every row of the
        // extent; then columns at the region's rows. Each output adds its
        // taps in order (tap by tap over a whole row, which vectorizes);
        // a row of the extent with no light blurs to zeros.
        let rad = kg.len() / 2;
        let (w, h) = (region.w, region.h);
        self.rows.clear();
        self.rows.resize(eh * w, 0.0);
        for (row, out) in self
            .fine
            .chunks_exact(ew)
            .zip(self.rows.chunks_exact_mut(w))
        {
            if row.iter().all(|&v| v == 0.0) {
                continue;
            }
            let row = &row[region.reach - rad..];
            for (t, &k) in kg.iter().enumerate() {
                for (o, &v) in out.iter_mut().zip(&row[t..t + w]) {
                    *o += v * k;
                }
            }
        }
        self.model.clear();
        self.model.resize(h * w, 0.0);
        for (y, out) in self.model.chunks_exact_mut(w).enumerate() {
            let top = y + region.reach - rad;
            for (t, &k) in kg.iter().enumerate() {
                let src = &self.rows[(top + t) * w..(top + t + 1) * w];
                for (o, &v) in out.iter_mut().zip(src) {
                    *o += v * k;
                }
            }
        }
    }

    /// Swaps the rendering (`model`, `frac`) with the one kept aside.
    pub(super) fn swap_kept(&mut self) {
        std::mem::swap(&mut self.model, &mut self.kept_model);
        std::mem::swap(&mut self.frac, &mut self.kept_frac);
    }
}

/// Whether `p` lies within `d` of the convex quad `q` (inside it, or
/// outside each of its sides' lines by at most `d`: the quad grown by `d`
/// with mitred corners, a little more than the rounded offset).
fn near_quad(q: &[Point2<f64>; 4], p: Point2<f64>, d: f64) -> bool {
    let orient = crate::detect::quad::signed_area(q).signum();
    (0..4).all(|k| {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        let e = b - a;
        let len = e.norm().max(1e-12);
        // Positive outside: left of a -> b for a clockwise-on-screen quad.
        let outside = -orient * (e.x * (p.y - a.y) - e.y * (p.x - a.x)) / len;
        outside <= d
    })
}

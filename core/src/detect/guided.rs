//! Markers looked for where a fix says they must be: the whole marker's
//! known pattern (frame and set cells), blurred by the optics, fitted to the
//! linear difference around its predicted place.
//!
//! A marker far off axis whose cells are a pixel wide offers too little per
//! cell to be read, and its thin ring breaks in the threshold; but the map
//! knows its ID and cells, and a fix from the markers that did read knows
//! where it is to a fraction of a pixel. Its whole image is then a known
//! signal, and a matched fit measures it at an SNR many times a cell's.
//! Levenberg–Marquardt fits the four corners (8 parameters, the template's
//! response to each corner's move rendered), a brightness plane over the
//! marker and the background. A fit is accepted only when:
//!
//! - the marker stands at least `min_sigmas` standard errors out of the
//!   noise;
//! - no light shows inside it where it has none (a lit cable, a brim);
//! - each sixteenth of it is as bright as the fit, within 15 % and four of
//!   its standard errors (a dark occluder over a part);
//! - the residual where it is lit is the noise's;
//! - no corner moved far from the prediction, and all lie in the image.
//!
//! This is what OpenCV's `refineDetectedMarkers` does for a board, with a
//! fit of the whole pattern instead of a second thresholding.

use nalgebra::{Point2, SMatrix, SVector, Vector2};

use super::decode::SquareHomography;
use super::lens::Lens;
use super::linear::{LinearDiff, floor_i64};
use crate::marker::{CellGrid, MarkerType};

/// A map marker where a fix predicts it.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Marker ID.
    pub id: u64,
    /// Its shape.
    pub shape: MarkerType,
    /// Its cells, upright.
    pub cells: CellGrid,
    /// Predicted outer corners, FORMATS.md §2 order, distorted pixels.
    pub corners_px: [Point2<f64>; 4],
}

/// Acceptance limits of the guided fit.
#[derive(Debug, Clone, Copy)]
pub struct GuidedParams {
    /// Least brightness of the fitted pattern over its standard error.
    pub min_sigmas: f64,
    /// Farthest a fitted corner may lie from its prediction, pixels.
    pub max_shift_px: f64,
    /// Largest mean squared residual over the marker, in noise variances.
    pub max_chi2: f64,
    /// Largest predicted side, pixels (larger markers read the usual way).
    pub max_side_px: f64,
    /// Standard deviation of the optics' blur plus the pixel aperture.
    pub psf_sigma_px: f64,
}

/// Why a predicted marker was not accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GuidedFailure {
    /// The marker (with its blur) is not wholly inside the image or the
    /// lens model.
    OutOfImage,
    /// Saturated pixels of the LED-on frame lie over it.
    Saturated,
    /// Predicted larger than `max_side_px`.
    TooLarge,
    /// The fit did not converge.
    NoConvergence,
    /// The pattern hardly stands out of the noise.
    Faint {
        /// Brightness over its standard error.
        sigmas: f64,
    },
    /// A corner moved farther than allowed from its prediction.
    Moved {
        /// Largest corner move, pixels.
        px: f64,
    },
    /// The residual is more than noise: something else is there.
    PoorFit {
        /// Mean squared residual over the marker, noise variances.
        chi2: f64,
    },
    /// Light where the marker has none, inside it: something in front of
    /// it (a glowing cable, a brim).
    Clutter {
        /// Fraction of its dark pixels more than four sigmas off.
        fraction: f64,
    },
    /// Its set cells are not as bright as its frame, or its blank cells
    /// are lit: another ID, another turn, or no marker at all.
    WrongPattern {
        /// Set cells' brightness over the frame's.
        set: f64,
        /// Blank cells' brightness over the frame's.
        blank: f64,
    },
    /// A part of the marker is not as bright as the rest (occluded).
    Uneven {
        /// That part's brightness over the fit's.
        ratio: f64,
    },
}

impl std::fmt::Display for GuidedFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GuidedFailure::OutOfImage => write!(f, "predicted marker not wholly in the image"),
            GuidedFailure::Saturated => write!(f, "predicted marker under saturated pixels"),
            GuidedFailure::TooLarge => write!(f, "predicted marker too large for a guided fit"),
            GuidedFailure::NoConvergence => write!(f, "guided fit did not converge"),
            GuidedFailure::Faint { sigmas } => {
                write!(
                    f,
                    "predicted marker only {sigmas:.1} sigmas above the noise"
                )
            }
            GuidedFailure::Moved { px } => {
                write!(
                    f,
                    "guided fit moved a corner {px:.2} px from the prediction"
                )
            }
            GuidedFailure::PoorFit { chi2 } => {
                write!(f, "guided fit residual {chi2:.1} noise variances")
            }
            GuidedFailure::Clutter { fraction } => write!(
                f,
                "{:.0} % of the predicted marker's dark pixels are lit",
                fraction * 100.0
            ),
            GuidedFailure::WrongPattern { set, blank } => write!(
                f,
                "predicted cells do not match: set cells at {set:.2}, blank cells at {blank:.2} of the frame"
            ),
            GuidedFailure::Uneven { ratio } => {
                write!(
                    f,
                    "a part of the predicted marker at {ratio:.2} of its brightness"
                )
            }
        }
    }
}

/// The fit's residuals: noise, misfit where lit, clutter where dark.
struct Residuals {
    /// Noise sigma (MAD of the residual where the pattern is dark).
    noise: f64,
    /// Mean squared residual where the pattern is lit, noise variances.
    chi2: f64,
    /// Fraction of the dark pixels inside the marker more than four sigmas
    /// off (0 when fewer than three).
    clutter: f64,
}

/// What a guided fit measured.
#[derive(Debug, Clone, Copy)]
pub struct GuidedFit {
    /// Fitted corners, §2 order, distorted pixels.
    pub corners_px: [Point2<f64>; 4],
    /// One-sigma uncertainty of each corner, pixels.
    pub sigma_px: [f64; 4],
    /// Brightness over its standard error.
    pub sigmas: f64,
}

/// Sub-samples per pixel and axis of the rendered pattern.
const SUPER: usize = 2;

/// Parameters: 8 corner coordinates (ideal), then brightness plane (3) and
/// background.
const NP: usize = 12;
/// The geometric ones.
const NG: usize = 8;
/// Most Gauss–Newton rounds.
const MAX_ITERATIONS: usize = 10;
/// Most fraction of the dark pixels inside the marker that may lie more
/// than four noise sigmas off (noise alone: a few in 10^5).
const MAX_CLUTTER: f64 = 0.02;
/// A fit whose proposed step is under this (pixels) and lowers nothing has
/// settled, whatever the age of its response.
const SETTLED_PX: f64 = 0.02;
/// The corners' total move (pixels) after which the template's response
/// to them is rendered again.
const JACOBIAN_MOVE_PX: f64 = 1.0;
/// Most relative deviation of a block's brightness from the fit (beyond
/// four of its standard errors).
const MAX_BLOCK_DEVIATION: f64 = 0.15;
/// Most deviation of the set cells' brightness from the frame's, and of the
/// blank cells' from zero, as a fraction of the frame's (beyond four of
/// their standard errors).
const MAX_PART_DEVIATION: f64 = 0.35;
/// Blocks a side for the test of an evenly bright marker.
const BLOCKS: usize = 4;
/// A round moving no corner more than this (pixels) ends the fit.
const CONVERGED_PX: f64 = 5e-3;

/// The marker's pattern in fractions of its edge (s right, t down from the
/// upright top-left corner): 1 on the frame and the set cells, 0 elsewhere,
/// with edges ramped over one sub-sample so that the rendered image moves
/// smoothly, not in sub-sample steps, as the corners move.
#[derive(Clone, Copy)]
struct Pattern {
    /// Whether the frame is lit in this rendering (the parts are rendered
    /// alone for the pattern test).
    lit_frame: bool,
    frame: f64,
    /// Pitch and half cell, fractions.
    pitch: f64,
    half_cell: f64,
    n: u32,
    bits: u64,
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
    fn new(shape: &MarkerType, cells: &CellGrid, ks: f64, kt: f64) -> Pattern {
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
    fn at(&self, s: f64, t: f64) -> f32 {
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
    fn part(&self, lit_frame: bool, bits: u64) -> Pattern {
        Pattern {
            lit_frame,
            bits,
            ..*self
        }
    }

    /// Every cell of the grid, as bits.
    fn all_cells(&self) -> u64 {
        let cells = self.n * self.n;
        if cells >= 64 {
            u64::MAX
        } else {
            (1u64 << cells) - 1
        }
    }
}

/// Buffers of the guided fit, reused across markers and calls.
#[derive(Debug, Default)]
pub struct GuidedScratch {
    /// Ideal coordinates of the pixel centres of the fine grid's extent.
    ideal: Vec<Vector2<f64>>,
    /// Marker fractions of those pixel centres.
    st: Vec<(f64, f64)>,
    /// Each extent pixel's coverage by the pattern.
    fine: Vec<f32>,
    /// Row pass: blurred along x, at the output columns.
    rows: Vec<f32>,
    /// Linear difference at the region's pixels.
    data: Vec<f32>,
    /// Rendered template at the region's pixels.
    model: Vec<f32>,
    /// The template rendered with each corner coordinate moved, then its
    /// change per ideal unit: `NG` columns of the region's size.
    moved: Vec<f32>,
    /// Marker fractions of each region pixel.
    frac: Vec<(f64, f64)>,
    /// `model` and `frac` at the fit's current corners while trial steps
    /// render.
    kept_model: Vec<f32>,
    /// See `kept_model`.
    kept_frac: Vec<(f64, f64)>,
}

/// The fit's region: pixels `x0..=x1`, `y0..=y1`; the fine grid extends
/// `reach` pixels beyond on every side.
#[derive(Debug, Clone, Copy)]
struct Region {
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
    reach: usize,
}

impl Region {
    fn ext_w(&self) -> usize {
        self.w + 2 * self.reach
    }
    fn ext_h(&self) -> usize {
        self.h + 2 * self.reach
    }
}

/// The mapping from ideal coordinates to the fractions of the marker whose
/// corners are `corners` (the inverse of its square's homography).
fn fraction_map(corners: &[Vector2<f64>; 4]) -> Result<SquareHomography, GuidedFailure> {
    SquareHomography::from_corners(corners)
        .and_then(|h| h.inverse())
        .ok_or(GuidedFailure::NoConvergence)
}

/// Gaussian taps at pixel resolution, summing to 1: the optics' blur
/// after the pixel's own box (which the sub-samples average), so that both
/// together have `sigma_px`.
fn kernel(sigma_px: f64, reach: usize) -> Vec<f32> {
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

/// The fit's region from the predicted corners `c`: their box grown by the
/// allowed move and three sigmas of blur, cut to the image; or why there is
/// nothing to fit.
fn fit_region(
    c: &[Point2<f64>; 4],
    img: &LinearDiff<'_>,
    params: &GuidedParams,
) -> Result<Region, GuidedFailure> {
    let side = (0..4)
        .map(|k| (c[(k + 1) % 4] - c[k]).norm())
        .fold(0.0, f64::max);
    // Corners far outside the image (or not numbers) are nothing to fit,
    // and would overflow the region's arithmetic.
    let (iw, ih) = (img.width() as f64, img.height() as f64);
    if !c
        .iter()
        .all(|p| p.x > -iw && p.y > -ih && p.x < 2.0 * iw && p.y < 2.0 * ih)
    {
        return Err(GuidedFailure::OutOfImage);
    }
    if side.is_nan() || side > params.max_side_px {
        return Err(GuidedFailure::TooLarge);
    }
    let blur = params.psf_sigma_px.max(0.3);
    // Pixels that can hold the marker's light: its box grown by the
    // allowed move and three sigmas of blur.
    let grow = params.max_shift_px + 3.0 * blur + 1.0;
    let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in c {
        lo_x = lo_x.min(p.x);
        lo_y = lo_y.min(p.y);
        hi_x = hi_x.max(p.x);
        hi_y = hi_y.max(p.y);
    }
    let reach = (3.0 * blur).ceil() as usize + 1;
    let region = Region {
        x0: floor_i64(lo_x - grow),
        y0: floor_i64(lo_y - grow),
        w: (floor_i64(hi_x + grow) - floor_i64(lo_x - grow) + 1) as usize,
        h: (floor_i64(hi_y + grow) - floor_i64(lo_y - grow) + 1) as usize,
        reach,
    };
    // Only pixels of the image are data; light beyond its border is
    // simply not seen (the corners themselves must lie inside).
    let (iw, ih) = (img.width() as i64, img.height() as i64);
    let x1 = (region.x0 + region.w as i64 - 1).min(iw - 1);
    let y1 = (region.y0 + region.h as i64 - 1).min(ih - 1);
    let region = Region {
        x0: region.x0.max(0),
        y0: region.y0.max(0),
        ..region
    };
    if x1 < region.x0 + 2 || y1 < region.y0 + 2 {
        return Err(GuidedFailure::OutOfImage);
    }
    Ok(Region {
        w: (x1 - region.x0 + 1) as usize,
        h: (y1 - region.y0 + 1) as usize,
        ..region
    })
}

/// Pixels per ideal unit near the marker whose ideal corners are
/// `corners`, for steps and sigmas: the root of the lens's area scale at
/// their centre, d pixel / d ideal there by central differences (the lens
/// is smooth; the step is a few thousandths of the marker).
fn pixels_per_ideal(lens: &Lens, corners: &[Vector2<f64>; 4]) -> f64 {
    let centre = (corners[0] + corners[1] + corners[2] + corners[3]) / 4.0;
    let eps = 1e-3 * (corners[2] - corners[0]).norm().max(1e-9);
    let dx = Vector2::new(eps, 0.0);
    let dy = Vector2::new(0.0, eps);
    let cx = (lens.to_pixel(centre + dx) - lens.to_pixel(centre - dx)) / (2.0 * eps);
    let cy = (lens.to_pixel(centre + dy) - lens.to_pixel(centre - dy)) / (2.0 * eps);
    let lens_j = nalgebra::Matrix2::new(cx.x, cy.x, cx.y, cy.y);
    (lens_j.determinant().abs()).sqrt().max(1e-9)
}

/// The fitted corners in pixels with their sigmas (from the covariance's
/// corner blocks, at least 0.02 px), if all lie in the image.
fn corners_in_pixels(
    corners: &[Vector2<f64>; 4],
    cov: &SMatrix<f64, NP, NP>,
    px_per_ideal: f64,
    img: &LinearDiff<'_>,
    lens: &Lens,
) -> Result<([Point2<f64>; 4], [f64; 4]), GuidedFailure> {
    let mut corners_px = [Point2::origin(); 4];
    let mut sigma_px = [0.0; 4];
    for k in 0..4 {
        corners_px[k] = lens.to_pixel(corners[k]);
        let var = 0.5 * (cov[(2 * k, 2 * k)] + cov[(2 * k + 1, 2 * k + 1)]);
        sigma_px[k] = (var.sqrt() * px_per_ideal).max(0.02);
    }
    let (iw, ih) = (img.width() as f64, img.height() as f64);
    if !corners_px
        .iter()
        .all(|p| p.x >= 0.0 && p.y >= 0.0 && p.x <= iw - 1.0 && p.y <= ih - 1.0)
    {
        return Err(GuidedFailure::OutOfImage);
    }
    Ok((corners_px, sigma_px))
}

/// What one marker's fit renders with, fixed over its iterations.
struct FitSetup {
    /// The fit's pixels.
    region: Region,
    /// The marker's pattern.
    pattern: Pattern,
    /// The optics' blur taps ([`kernel`]).
    kg: Vec<f32>,
    /// Corner move for the rendered derivatives, ideal units (a twentieth
    /// of a pixel).
    eps: f64,
    /// Pixels per ideal unit near the marker ([`pixels_per_ideal`]).
    px_per_ideal: f64,
}

/// Where the fit converged: the corners (ideal), the linear parameters
/// there, and the last normal matrix (for the covariance).
struct Converged {
    corners: [Vector2<f64>; 4],
    lin: [f64; 4],
    normal: SMatrix<f64, NP, NP>,
}

/// The step a round of the fit took: the corners, linear parameters and
/// residual there, and its largest corner move in pixels.
type Step = ([Vector2<f64>; 4], [f64; 4], f64, f64);

impl GuidedScratch {
    /// Fits `pred` to the image; the measured corners or why not.
    pub fn fit(
        &mut self,
        pred: &Prediction,
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &GuidedParams,
    ) -> Result<GuidedFit, GuidedFailure> {
        let c = &pred.corners_px;
        let region = fit_region(c, img, params)?;
        self.load(img, lens, &region)?;
        let mut corners = [Vector2::zeros(); 4];
        for (k, p) in c.iter().enumerate() {
            corners[k] = lens.to_ideal(*p).ok_or(GuidedFailure::OutOfImage)?;
        }
        let predicted = corners;
        let px_per_ideal = pixels_per_ideal(lens, &corners);
        let ks = 0.5 * ((c[1] - c[0]).norm() + (c[2] - c[3]).norm()) * SUPER as f64;
        let kt = 0.5 * ((c[3] - c[0]).norm() + (c[2] - c[1]).norm()) * SUPER as f64;
        let blur = params.psf_sigma_px.max(0.3);
        let setup = FitSetup {
            region,
            pattern: Pattern::new(&pred.shape, &pred.cells, ks, kt),
            kg: kernel(blur, region.reach),
            // Corner moves for the rendered derivatives: a twentieth of a
            // pixel.
            eps: 0.05 / px_per_ideal,
            px_per_ideal,
        };
        self.render(
            &setup.region,
            &setup.pattern,
            &fraction_map(&corners)?,
            &setup.kg,
        );
        let lin = self.fit_linear().ok_or(GuidedFailure::NoConvergence)?;
        self.check_presence(&lin, params)?;
        let fit = self.converge(&setup, corners, lin)?;
        self.accept(&setup, &fit, &predicted, img, lens, params)
    }

    /// A marker that is not there (hidden, or the fix wrong) is told from
    /// the first rendering: its brightness over a lower bound of its
    /// standard error, before any fitting.
    fn check_presence(&self, lin: &[f64; 4], params: &GuidedParams) -> Result<(), GuidedFailure> {
        let energy: f64 = self.model.iter().map(|&b| f64::from(b).powi(2)).sum();
        let noise = self.noise_and_chi2(lin).noise;
        let sigmas = lin[0] * energy.sqrt() / noise;
        if sigmas.is_nan() || sigmas < 0.5 * params.min_sigmas {
            return Err(GuidedFailure::Faint { sigmas });
        }
        Ok(())
    }

    /// Levenberg–Marquardt over the four corners from `corners`, the
    /// rendering at them in `model` and `frac` and `lin` its linear fit.
    /// The template's response to each corner's move is rendered at the
    /// start, and again only after the corners moved a pixel in all (it
    /// changes little over so short a move).
    fn converge(
        &mut self,
        setup: &FitSetup,
        mut corners: [Vector2<f64>; 4],
        mut lin: [f64; 4],
    ) -> Result<Converged, GuidedFailure> {
        let mut rss = self.rss(&lin);
        let mut lambda = 1e-3;
        let mut converged = false;
        let mut normal = SMatrix::<f64, NP, NP>::zeros();
        let mut since_jacobian = f64::INFINITY;
        for _ in 0..MAX_ITERATIONS {
            if since_jacobian > JACOBIAN_MOVE_PX {
                let FitSetup {
                    region,
                    pattern,
                    kg,
                    eps,
                    ..
                } = setup;
                self.render_moves(region, pattern, &corners, *eps, kg)?;
                since_jacobian = 0.0;
            }
            let (n, rhs) = self.normal_equations(&lin);
            normal = n;
            // The rendering at `corners` is kept aside while the trials
            // render.
            self.swap_kept();
            let (taken, least_step) =
                self.try_steps(setup, &normal, &rhs, &corners, rss, &mut lambda)?;
            let Some((trial, trial_lin, trial_rss, most)) = taken else {
                // The trials left `model` elsewhere: back to the geometry
                // kept.
                self.swap_kept();
                if since_jacobian > 0.0 && least_step > SETTLED_PX {
                    // An old response may point the wrong way: once more
                    // with a fresh one.
                    since_jacobian = f64::INFINITY;
                    continue;
                }
                // No step lowers the residual: at its minimum.
                converged = true;
                break;
            };
            let gain = (rss - trial_rss) / rss.max(1e-12);
            since_jacobian += most;
            corners = trial;
            lin = trial_lin;
            rss = trial_rss;
            if most < CONVERGED_PX || gain < 1e-7 {
                converged = true;
                break;
            }
        }
        if !converged {
            return Err(GuidedFailure::NoConvergence);
        }
        Ok(Converged {
            corners,
            lin,
            normal,
        })
    }

    /// One round's damped steps from `corners`: a step is taken only if it
    /// lowers the residual below `rss` (the rendered pattern is only
    /// piecewise smooth), the damping `lambda` raised after each refusal
    /// and lowered after the step taken. Returns the step taken, if any,
    /// and the least largest corner move tried, pixels.
    fn try_steps(
        &mut self,
        setup: &FitSetup,
        normal: &SMatrix<f64, NP, NP>,
        rhs: &SVector<f64, NP>,
        corners: &[Vector2<f64>; 4],
        rss: f64,
        lambda: &mut f64,
    ) -> Result<(Option<Step>, f64), GuidedFailure> {
        let px_per_ideal = setup.px_per_ideal;
        let mut taken = None;
        let mut least_step = f64::INFINITY;
        for _ in 0..6 {
            let mut damped = *normal;
            for i in 0..NP {
                damped[(i, i)] *= 1.0 + *lambda;
            }
            let step = damped.lu().solve(rhs).ok_or(GuidedFailure::NoConvergence)?;
            let mut trial = *corners;
            let mut most = 0.0f64;
            for k in 0..4 {
                let d = Vector2::new(step[2 * k], step[2 * k + 1]);
                // At most half a pixel a step.
                let len = d.norm() * px_per_ideal;
                let d = if len > 0.5 { d * (0.5 / len) } else { d };
                trial[k] += d;
                most = most.max(d.norm() * px_per_ideal);
            }
            least_step = least_step.min(most);
            self.render(
                &setup.region,
                &setup.pattern,
                &fraction_map(&trial)?,
                &setup.kg,
            );
            let trial_lin = self.fit_linear().ok_or(GuidedFailure::NoConvergence)?;
            let trial_rss = self.rss(&trial_lin);
            if trial_rss < rss {
                taken = Some((trial, trial_lin, trial_rss, most));
                *lambda = (*lambda / 3.0).max(1e-6);
                break;
            }
            *lambda *= 4.0;
            if most < CONVERGED_PX {
                break;
            }
        }
        Ok((taken, least_step))
    }

    /// The checks on a converged fit (shift from the prediction, residual,
    /// clutter, brightness over its standard error, evenness, the parts)
    /// and its corners in pixels with their sigmas.
    fn accept(
        &mut self,
        setup: &FitSetup,
        fit: &Converged,
        predicted: &[Vector2<f64>; 4],
        img: &LinearDiff<'_>,
        lens: &Lens,
        params: &GuidedParams,
    ) -> Result<GuidedFit, GuidedFailure> {
        let Converged {
            corners,
            lin,
            normal,
        } = fit;
        let px_per_ideal = setup.px_per_ideal;
        let moved = (0..4)
            .map(|k| (corners[k] - predicted[k]).norm() * px_per_ideal)
            .fold(0.0, f64::max);
        if moved.is_nan() || moved > params.max_shift_px {
            return Err(GuidedFailure::Moved { px: moved });
        }
        // Noise from the pixels the pattern does not reach (robust), the
        // fit's residual over those it does.
        let Residuals {
            noise,
            chi2,
            clutter,
        } = self.noise_and_chi2(lin);
        if chi2.is_nan() || chi2 > params.max_chi2 {
            return Err(GuidedFailure::PoorFit { chi2 });
        }
        if clutter > MAX_CLUTTER {
            return Err(GuidedFailure::Clutter { fraction: clutter });
        }
        // The noise is measured where the pattern is dark; where it is lit
        // the residual may be larger (shot noise, a blur that is not quite
        // the model's): the covariance takes the larger of the two.
        let cov = normal
            .try_inverse()
            .ok_or(GuidedFailure::NoConvergence)?
            .scale(noise * noise * chi2.max(1.0));
        // A covariance that is not positive on its diagonal is no measure.
        if !(0..NP).all(|i| cov[(i, i)].is_finite() && cov[(i, i)] > 0.0) {
            return Err(GuidedFailure::NoConvergence);
        }
        let sigma_a = cov[(8, 8)].sqrt();
        let sigmas = lin[0] / sigma_a.max(1e-12);
        if sigmas.is_nan() || sigmas < params.min_sigmas {
            return Err(GuidedFailure::Faint { sigmas });
        }
        if let Some(ratio) = self.uneven_block(lin, noise) {
            return Err(GuidedFailure::Uneven { ratio });
        }
        let inv = fraction_map(corners)?;
        let FitSetup {
            region,
            pattern,
            kg,
            ..
        } = setup;
        self.check_parts(region, pattern, &inv, kg, lin, noise * chi2.max(1.0).sqrt())?;
        let (corners_px, sigma_px) = corners_in_pixels(corners, &cov, px_per_ideal, img, lens)?;
        Ok(GuidedFit {
            corners_px,
            sigma_px,
            sigmas,
        })
    }

    /// The template's change per ideal unit as each corner coordinate of
    /// `corners` moves by `eps`, into `moved`; `model` and `frac` must hold
    /// the rendering at `corners`, and are left so.
    fn render_moves(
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
    /// fails on saturated pixels.
    fn load(
        &mut self,
        img: &LinearDiff<'_>,
        lens: &Lens,
        region: &Region,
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
                return Err(GuidedFailure::Saturated);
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
    fn render(&mut self, region: &Region, pattern: &Pattern, inv: &SquareHomography, kg: &[f32]) {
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
    fn render_pattern(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        inv: &SquareHomography,
        kg: &[f32],
    ) {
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
    fn swap_kept(&mut self) {
        std::mem::swap(&mut self.model, &mut self.kept_model);
        std::mem::swap(&mut self.frac, &mut self.kept_frac);
    }

    /// Brightness plane and background by linear least squares for the
    /// rendered geometry: `[a0, a_s, a_t, background]`.
    fn fit_linear(&self) -> Option<[f64; 4]> {
        // The upper triangle (row a, column c >= a), mirrored, as in
        // `normal_equations`: each entry the same sum in the same order as
        // the outer products' `m += q q^T`.
        let mut upper = [[0.0f64; 4]; 4];
        let mut r = SVector::<f64, 4>::zeros();
        for ((&b, &(s, t)), &y) in self.model.iter().zip(&self.frac).zip(&self.data) {
            let b = f64::from(b);
            let q = [b, b * (s - 0.5), b * (t - 0.5), 1.0];
            for (a, row) in upper.iter_mut().enumerate() {
                for (e, &qc) in row[a..].iter_mut().zip(&q[a..]) {
                    *e += q[a] * qc;
                }
            }
            r += SVector::<f64, 4>::from(q) * f64::from(y);
        }
        let m = SMatrix::<f64, 4, 4>::from_fn(|a, c| upper[a.min(c)][a.max(c)]);
        let x = m.lu().solve(&r)?;
        Some([x[0], x[1], x[2], x[3]])
    }

    /// Gauss–Newton normal equations of all parameters at the rendered
    /// geometry and linear parameters `lin`: the corners through the
    /// rendered changes in `moved`, scaled by the local brightness.
    fn normal_equations(&self, lin: &[f64; 4]) -> (SMatrix<f64, NP, NP>, SVector<f64, NP>) {
        // The upper triangle only (row a, column b >= a), mirrored at the
        // end: each entry is the same sum, in the same order, as a full
        // outer product's.
        let mut upper = [[0.0f64; NP]; NP];
        let mut rhs = SVector::<f64, NP>::zeros();
        let n_px = self.model.len();
        for i in 0..n_px {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let res = f64::from(self.data[i]) - (lin[3] + amp * b);
            let mut q = SVector::<f64, NP>::zeros();
            let mut lit = b.abs() > 1e-5;
            for p in 0..NG {
                let d = f64::from(self.moved[p * n_px + i]);
                lit |= d != 0.0;
                q[p] = amp * d;
            }
            if !lit {
                // Beyond the blurred pattern: only the background.
                upper[11][11] += 1.0;
                rhs[11] += res;
                continue;
            }
            q[8] = b;
            q[9] = b * (s - 0.5);
            q[10] = b * (t - 0.5);
            q[11] = 1.0;
            for (a, row) in upper.iter_mut().enumerate() {
                for (e, &qb) in row[a..].iter_mut().zip(&q.as_slice()[a..]) {
                    *e += qb * q[a];
                }
            }
            rhs.axpy(res, &q, 1.0);
        }
        let n = SMatrix::<f64, NP, NP>::from_fn(|a, b| upper[a.min(b)][a.max(b)]);
        (n, rhs)
    }

    /// The pattern test: at the fitted corners the frame, the set cells and
    /// the blank cells are rendered alone and their brightness fitted
    /// together (the fit's brightness plane and background kept). The set
    /// cells must be as bright as the frame and the blank ones dark, each
    /// within `MAX_PART_DEVIATION` of the frame's brightness and four of
    /// its standard errors: a lit square, another ID or another turn fail
    /// it wherever the signal allows (a faint marker's cells are too small
    /// a part of its light to tell: there the test cannot fail).
    fn check_parts(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        inv: &SquareHomography,
        kg: &[f32],
        lin: &[f64; 4],
        noise: f64,
    ) -> Result<(), GuidedFailure> {
        let set = pattern.bits;
        let blank = pattern.all_cells() & !set;
        let parts = [
            pattern.part(true, 0),
            pattern.part(false, set),
            pattern.part(false, blank),
        ];
        let mut models: [Vec<f32>; 3] = Default::default();
        // The geometry is the same for every part, so `frac` stays valid.
        for (m, part) in models.iter_mut().zip(&parts) {
            self.render_pattern(region, part, inv, kg);
            std::mem::swap(m, &mut self.model);
        }
        let mut n = nalgebra::Matrix3::<f64>::zeros();
        let mut r = nalgebra::Vector3::<f64>::zeros();
        let [frame_m, set_m, blank_m] = &models;
        for (i, (&(s, t), &y)) in self.frac.iter().zip(&self.data).enumerate() {
            // The fitted plane's gain, relative to its mean.
            let gain = (lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5)) / lin[0];
            let q = nalgebra::Vector3::new(
                gain * f64::from(frame_m[i]),
                gain * f64::from(set_m[i]),
                gain * f64::from(blank_m[i]),
            );
            n += q * q.transpose();
            r += q * (f64::from(y) - lin[3]);
        }
        let Some(inv_n) = n.try_inverse() else {
            return Err(GuidedFailure::NoConvergence);
        };
        let a = inv_n * r;
        let se = |k: usize| noise * inv_n[(k, k)].max(0.0).sqrt();
        let frame = a[0];
        let set_ok = set == 0 || (a[1] - frame).abs() <= MAX_PART_DEVIATION * frame + 4.0 * se(1);
        let blank_ok = blank == 0 || a[2] <= MAX_PART_DEVIATION * frame + 4.0 * se(2);
        if frame > 0.0 && set_ok && blank_ok {
            Ok(())
        } else {
            Err(GuidedFailure::WrongPattern {
                set: a[1] / frame,
                blank: a[2] / frame,
            })
        }
    }

    /// Residual sum of squares of the rendered geometry with `lin`.
    fn rss(&self, lin: &[f64; 4]) -> f64 {
        self.model
            .iter()
            .zip(&self.frac)
            .zip(&self.data)
            .map(|((&b, &(s, t)), &y)| {
                let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
                (f64::from(y) - (lin[3] + amp * f64::from(b))).powi(2)
            })
            .sum()
    }

    /// The noise (MAD of the residual where the pattern is dark) and the
    /// mean squared residual where it is lit, in noise variances.
    fn noise_and_chi2(&self, lin: &[f64; 4]) -> Residuals {
        let mut dark = Vec::new();
        let mut inner = Vec::new();
        let (mut lit_rss, mut lit_n) = (0.0, 0usize);
        for i in 0..self.model.len() {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let res = f64::from(self.data[i]) - (lin[3] + amp * b);
            if b < 0.02 {
                dark.push(res);
                if (0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) {
                    inner.push(res);
                }
            } else if b > 0.1 {
                lit_rss += res * res;
                lit_n += 1;
            }
        }
        let (noise, centre) = if dark.len() >= 8 {
            let mid = dark.len() / 2;
            let med = *dark.select_nth_unstable_by(mid, f64::total_cmp).1;
            let mut dev: Vec<f64> = dark.iter().map(|r| (r - med).abs()).collect();
            let m = *dev.select_nth_unstable_by(mid, f64::total_cmp).1;
            ((m * 1.4826).max(0.05), med)
        } else {
            (0.05, 0.0)
        };
        let chi2 = if lit_n > 0 {
            lit_rss / lit_n as f64 / (noise * noise)
        } else {
            f64::INFINITY
        };
        let bright = inner
            .iter()
            .filter(|&&r| (r - centre).abs() > 4.0 * noise)
            .count();
        let clutter = if bright >= 3 {
            bright as f64 / inner.len() as f64
        } else {
            0.0
        };
        Residuals {
            noise,
            chi2,
            clutter,
        }
    }

    /// The brightness of each of the marker's `BLOCKS x BLOCKS` blocks (in
    /// marker fractions) over the fit's; the first that is darker or
    /// brighter than the fit by more than `MAX_BLOCK_DEVIATION` and four of
    /// its standard errors (a hidden part). A block's standard error is
    /// about 4 / `sigmas`, so a wholly hidden block is caught only above
    /// about 16 sigmas: a fainter marker's blocks are too noisy to tell.
    fn uneven_block(&self, lin: &[f64; 4], noise: f64) -> Option<f64> {
        const B: usize = BLOCKS;
        let mut num = [0.0f64; B * B];
        let mut den = [0.0f64; B * B];
        for i in 0..self.model.len() {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            if b < 0.02 {
                continue;
            }
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let m = amp * b;
            let block = |f: f64| ((f * B as f64).max(0.0) as usize).min(B - 1);
            let q = block(s) + B * block(t);
            num[q] += (f64::from(self.data[i]) - lin[3]) * m;
            den[q] += m * m;
        }
        (0..B * B).find_map(|q| {
            // A block of blank cells expects no light: nothing to compare.
            if den[q] <= 0.0 {
                return None;
            }
            let ratio = num[q] / den[q];
            let se = noise / den[q].sqrt();
            ((ratio - 1.0).abs() > MAX_BLOCK_DEVIATION.max(4.0 * se)).then_some(ratio)
        })
    }
}

impl super::Detector {
    /// Looks for each predicted marker where it is predicted (see the
    /// module docs; at most `guided_max_markers` of them, nearest the
    /// image centre first): the ones found, as detections marked `guided`, with
    /// their map ID and cells, fitted corners and corner sigmas, and the
    /// fit's brightness over its standard error (scaled to 0..1, 1 at
    /// twice the least) as the score. Fails only on frames of different
    /// sizes. In debug mode every prediction not found is added to
    /// [`super::DetectOutput::rejected`] of the last [`super::Detector::detect`]
    /// with its reason.
    pub fn find_predicted(
        &mut self,
        on: &super::GrayFrame<'_>,
        off: &super::GrayFrame<'_>,
        predictions: &[Prediction],
    ) -> crate::error::Result<Vec<crate::detection::Detection>> {
        let (w, h) = super::pair_size(on, off)?;
        let lut = self.lut;
        let img = LinearDiff::new(*on, *off, &lut);
        let params = GuidedParams {
            min_sigmas: self.config.guided_min_sigmas,
            max_shift_px: self.config.guided_max_shift_px,
            max_chi2: self.config.guided_max_chi2,
            max_side_px: self.config.guided_max_side_px,
            psf_sigma_px: self.config.psf_sigma_px,
        };
        // Nearest the image centre first (where the lens is best and the
        // markers largest), at most `guided_max_markers`.
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let off_centre = |p: &Prediction| {
            let m = p
                .corners_px
                .iter()
                .fold(Vector2::zeros(), |a, c| a + c.coords)
                / 4.0;
            (m.x - cx).powi(2) + (m.y - cy).powi(2)
        };
        let mut order: Vec<&Prediction> = predictions.iter().collect();
        order.sort_by(|a, b| off_centre(a).total_cmp(&off_centre(b)));
        order.truncate(self.config.guided_max_markers);
        let mut found = Vec::new();
        for pred in order {
            match self.guided.fit(pred, &img, &self.lens, &params) {
                Ok(fit) => found.push(crate::detection::Detection {
                    id: pred.id,
                    grid: pred.shape.grid,
                    cells: pred.cells,
                    corners_px: fit.corners_px,
                    corner_sigma_px: fit.sigma_px,
                    cells_px: Vec::new(),
                    score: (fit.sigmas / (2.0 * params.min_sigmas.max(1.0))).min(1.0),
                    guided: true,
                }),
                Err(why) => {
                    let c = &pred.corners_px;
                    let px = |v: f64| v.clamp(0.0, f64::from(u16::MAX)) as u16;
                    let (xs, ys) = (c.map(|p| p.x), c.map(|p| p.y));
                    let lo = |v: [f64; 4]| px(v.into_iter().fold(f64::MAX, f64::min));
                    let hi = |v: [f64; 4]| px(v.into_iter().fold(f64::MIN, f64::max));
                    let bbox = [lo(xs), lo(ys), hi(xs), hi(ys)];
                    let reason = super::RejectReason::Guided { id: pred.id, why };
                    self.reject(bbox, Some(*c), reason);
                }
            }
        }
        Ok(found)
    }
}

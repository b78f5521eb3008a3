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
//!
//! This file holds the fit (region, Levenberg–Marquardt, acceptance) and
//! [`super::Detector::find_predicted`]; rendering the pattern and its
//! response to the corners' moves is `render.rs`'s, the linear fit, the
//! normal equations and the residual checks `residuals.rs`'s.

mod render;
mod residuals;

use nalgebra::{Point2, SMatrix, SVector, Vector2};

use super::decode::SquareHomography;
use super::lens::Lens;
use super::linear::{LinearDiff, floor_i64};
use crate::marker::{CellGrid, MarkerType};
use render::{Pattern, kernel};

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
    let grow = light_reach_px(params);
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

/// How far from its predicted outline a marker's light can reach, pixels:
/// the allowed corner move and three sigmas of blur, and a pixel.
fn light_reach_px(params: &GuidedParams) -> f64 {
    params.max_shift_px + 3.0 * params.psf_sigma_px.max(0.3) + 1.0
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
        self.load(img, lens, &region, c, light_reach_px(params))?;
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
}

impl super::Detector {
    /// Looks for each predicted marker where it is predicted (see the
    /// module docs; at most `guided.max_markers` of them, nearest the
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
            min_sigmas: self.config.guided.min_sigmas,
            max_shift_px: self.config.guided.max_shift_px,
            max_chi2: self.config.guided.max_chi2,
            max_side_px: self.config.guided.max_side_px,
            psf_sigma_px: self.config.decode.psf_sigma_px,
        };
        // Nearest the image centre first (where the lens is best and the
        // markers largest), at most `guided.max_markers`.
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
        order.truncate(self.config.guided.max_markers);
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

//! Reading a refined quad: the homography from the marker square to ideal
//! coordinates, cell sampling against the marker's own frame brightness,
//! the checks of the gaps between cells, the ID and its margin, and the
//! measured centres of the set cells.

use nalgebra::{Matrix3, Point2, SMatrix, SVector, Vector2, Vector3};

use super::lens::Lens;
use super::linear::LinearDiff;
use crate::marker::{CellGrid, MarkerType};

/// A plane homography from marker fractions `(s, t)` (s right, t down, the
/// quad's corner 0 at (0, 0), corner 1 at (1, 0), corner 2 at (1, 1)) to
/// ideal image coordinates.
#[derive(Debug, Clone, Copy)]
pub struct SquareHomography(Matrix3<f64>);

impl SquareHomography {
    /// The homography taking the unit square's corners to `corners`.
    pub fn from_corners(corners: &[Vector2<f64>; 4]) -> Option<Self> {
        let src = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)];
        let mut a = SMatrix::<f64, 8, 8>::zeros();
        let mut b = SVector::<f64, 8>::zeros();
        for (i, (&(s, t), c)) in src.iter().zip(corners).enumerate() {
            let (x, y) = (c.x, c.y);
            let r = 2 * i;
            a.row_mut(r)
                .copy_from_slice(&[s, t, 1.0, 0.0, 0.0, 0.0, -s * x, -t * x]);
            a.row_mut(r + 1)
                .copy_from_slice(&[0.0, 0.0, 0.0, s, t, 1.0, -s * y, -t * y]);
            b[r] = x;
            b[r + 1] = y;
        }
        let h = a.lu().solve(&b)?;
        Some(SquareHomography(Matrix3::new(
            h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
        )))
    }

    /// Ideal coordinates of marker fractions `(s, t)`.
    pub fn map(&self, s: f64, t: f64) -> Vector2<f64> {
        let v = self.0 * Vector3::new(s, t, 1.0);
        Vector2::new(v.x / v.z, v.y / v.z)
    }
}

/// Parameters of the decode stage.
#[derive(Debug, Clone, Copy)]
pub struct DecodeParams {
    /// Least (frame - background) contrast, linear gray levels.
    pub min_contrast: f32,
    /// Least decision margin (0..1) for the grid to be accepted.
    pub min_margin: f64,
    /// Standard deviation of the optics' blur plus the pixel aperture,
    /// pixels: small cells and thin frames lose peak brightness to it, and
    /// the expected level of a set cell is scaled accordingly.
    pub psf_sigma_px: f64,
}

/// The error function (Abramowitz and Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// Peak of a bar `width_px` wide after a Gaussian blur, relative to an
/// unblurred bar.
fn bar_peak(width_px: f64, sigma_px: f64) -> f64 {
    erf(width_px / (2.0 * std::f64::consts::SQRT_2 * sigma_px))
}

/// Why a quad did not decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeFailure {
    /// A sample fell outside the image or on saturated pixels.
    OutOfImage,
    /// The frame is hardly brighter than the gaps.
    LowContrast,
    /// A gap between cells, or the band outside the frame, is bright.
    GapNotDark,
    /// The corner cells break the rule.
    CornerRule,
    /// A cell is too close to the threshold to be sure.
    LowMargin,
}

/// A decoded grid with its evidence.
#[derive(Debug, Clone)]
pub struct GridRead {
    /// The grid as sampled (corner 0 of the quad top-left).
    pub sampled: CellGrid,
    /// Frame brightness, linear.
    pub frame_level: f32,
    /// Gap brightness, linear.
    pub gap_level: f32,
    /// Noise estimate from the gaps, linear.
    pub noise: f32,
    /// Decision margin 0..1.
    pub margin: f64,
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

/// Sampling positions and levels of one quad against one marker shape.
pub struct GridSampler<'a> {
    /// Homography of the quad.
    pub h: SquareHomography,
    /// The shape being tried.
    pub shape: &'a MarkerType,
    /// Image access.
    pub img: &'a LinearDiff<'a>,
    /// Pixel mapping.
    pub lens: &'a Lens,
}

impl GridSampler<'_> {
    fn frac_of(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let e = self.shape.edge_m;
        ((x_m + e / 2.0) / e, (e / 2.0 - y_m) / e)
    }

    /// Pixel position of a marker-frame point (metres in M).
    pub fn pixel_of(&self, x_m: f64, y_m: f64) -> Point2<f64> {
        let (s, t) = self.frac_of(x_m, y_m);
        self.lens.to_pixel(self.h.map(s, t))
    }

    fn sample_m(&self, x_m: f64, y_m: f64) -> Option<f32> {
        let p = self.pixel_of(x_m, y_m);
        self.img.sample(p.x, p.y)
    }

    /// Reads the grid: frame level from the frame's midline, gap level from
    /// between the cells, each cell against their midpoint.
    pub fn read(&self, params: &DecodeParams) -> Result<GridRead, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        let e = s.edge_m;
        let half = e / 2.0;
        // Frame midline, 6 points a side away from the corners.
        let mid = half - s.frame_m / 2.0;
        let mut frame = Vec::with_capacity(24);
        for k in 0..6 {
            let u = -mid + 2.0 * mid * (f64::from(k) + 0.5) / 6.0;
            for (x, y) in [(u, mid), (mid, -u), (-u, -mid), (-mid, u)] {
                frame.push(self.sample_m(x, y).ok_or(DecodeFailure::OutOfImage)?);
            }
        }
        let frame_level = median(&mut frame);
        // Gaps: midpoints between horizontally, vertically and diagonally
        // adjacent cell centres.
        let p = s.pitch_m();
        let mut gaps = Vec::with_capacity(3 * (n * n) as usize);
        for r in 0..n {
            for c in 0..n {
                let [x, y] = s.cell_centre_m(r, c);
                if c + 1 < n {
                    gaps.push(
                        self.sample_m(x + p / 2.0, y)
                            .ok_or(DecodeFailure::OutOfImage)?,
                    );
                }
                if r + 1 < n {
                    gaps.push(
                        self.sample_m(x, y - p / 2.0)
                            .ok_or(DecodeFailure::OutOfImage)?,
                    );
                }
                if r + 1 < n && c + 1 < n {
                    gaps.push(
                        self.sample_m(x + p / 2.0, y - p / 2.0)
                            .ok_or(DecodeFailure::OutOfImage)?,
                    );
                }
            }
        }
        // The band just outside the frame must be dark too.
        let out = half + s.frame_m * 0.9;
        let mut outside = Vec::with_capacity(16);
        for k in 0..4 {
            let u = -half + e * (f64::from(k) + 0.5) / 4.0;
            for (x, y) in [(u, out), (out, -u), (-u, -out), (-out, u)] {
                if let Some(v) = self.sample_m(x, y) {
                    outside.push(v);
                }
            }
        }
        let mut sorted = gaps.clone();
        let gap_level = median(&mut sorted);
        let mut dev: Vec<f32> = gaps.iter().map(|g| (g - gap_level).abs()).collect();
        let noise = (median(&mut dev) * 1.4826).max(0.5);
        let contrast = frame_level - gap_level;
        if contrast < params.min_contrast {
            return Err(DecodeFailure::LowContrast);
        }
        // A set cell's expected level: the frame's, scaled by how much more
        // (or less) of its peak the blur takes from a square of the cell's
        // apparent size than from a bar of the frame's apparent width.
        let [cx, cy] = s.cell_centre_m(n / 2, n / 2);
        let centre = self.pixel_of(cx, cy);
        let size_px = |dx: f64, dy: f64| (self.pixel_of(cx + dx, cy + dy) - centre).norm();
        let cell_px = size_px(s.cell_m, 0.0).min(size_px(0.0, s.cell_m));
        let frame_px = (self.pixel_of(half, 0.0) - self.pixel_of(half - s.frame_m, 0.0))
            .norm()
            .min((self.pixel_of(0.0, half) - self.pixel_of(0.0, half - s.frame_m)).norm());
        let sigma = params.psf_sigma_px;
        let ratio = (bar_peak(cell_px, sigma).powi(2) / bar_peak(frame_px, sigma)).clamp(0.2, 1.5);
        let cell_contrast = contrast * ratio as f32;
        let threshold = gap_level + 0.5 * cell_contrast;
        let half_contrast = 0.5 * f64::from(cell_contrast);
        let mut margin: f64 = 1.0;
        for &g in gaps.iter().chain(&outside) {
            if g >= threshold {
                return Err(DecodeFailure::GapNotDark);
            }
            margin = margin.min(f64::from(threshold - g) / half_contrast);
        }
        let mut sampled = CellGrid::blank(n).map_err(|_| DecodeFailure::CornerRule)?;
        for r in 0..n {
            for c in 0..n {
                let [x, y] = s.cell_centre_m(r, c);
                let v = self.sample_m(x, y).ok_or(DecodeFailure::OutOfImage)?;
                sampled.set(r, c, v > threshold);
                margin = margin.min(f64::from((v - threshold).abs()) / half_contrast);
            }
        }
        let margin = margin.clamp(0.0, 1.0);
        if margin < params.min_margin {
            return Err(DecodeFailure::LowMargin);
        }
        Ok(GridRead {
            sampled,
            frame_level,
            gap_level,
            noise,
            margin,
        })
    }

    /// The brightness-weighted centre of a cell's image around its
    /// predicted position, with a one-sigma uncertainty; `None` if the blob
    /// is not where it should be.
    pub fn cell_centroid(&self, r: u32, c: u32, read: &GridRead) -> Option<(Point2<f64>, f64)> {
        let [x, y] = self.shape.cell_centre_m(r, c);
        let centre = self.pixel_of(x, y);
        // The window holds the cell's blurred image (half its size plus two
        // pixels of blur) and stays clear of its neighbours (within 0.8 of
        // half the pitch).
        let (p, half_cell) = (self.shape.pitch_m(), self.shape.cell_m / 2.0);
        let span = |dx: f64, dy: f64| (self.pixel_of(x + dx, y + dy) - centre).norm();
        let reach = span(p / 2.0, 0.0).min(span(0.0, p / 2.0));
        let cell = span(half_cell, 0.0).max(span(0.0, half_cell));
        let hw = (cell + 2.0).min(reach * 0.8).floor().clamp(1.0, 12.0) as i64;
        let floor = read.gap_level + 0.25 * (read.frame_level - read.gap_level);
        let (cx, cy) = (centre.x.round() as i64, centre.y.round() as i64);
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        let mut pixels = Vec::with_capacity(((2 * hw + 1) * (2 * hw + 1)) as usize);
        for yy in cy - hw..=cy + hw {
            for xx in cx - hw..=cx + hw {
                let v = self.img.at(xx, yy)?;
                let w = f64::from(v - floor).max(0.0);
                if w > 0.0 {
                    sw += w;
                    sx += w * xx as f64;
                    sy += w * yy as f64;
                    pixels.push((xx as f64, yy as f64));
                }
            }
        }
        if sw <= 0.0 {
            return None;
        }
        let m = Point2::new(sx / sw, sy / sw);
        if (m - centre).norm() > 0.75 {
            return None;
        }
        // Centroid noise: each pixel's noise moves it by (position - mean)/sum.
        let spread2: f64 = pixels
            .iter()
            .map(|&(px, py)| (px - m.x).powi(2) + (py - m.y).powi(2))
            .sum();
        let sigma = (f64::from(read.noise) * (spread2 / 2.0).sqrt() / sw).max(0.03);
        Some((m, sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_known_values() {
        for (x, e) in [
            (0.0, 0.0),
            (0.5, 0.520_499_878),
            (1.0, 0.842_700_793),
            (-2.0, -0.995_322_265),
        ] {
            assert!((erf(x) - e).abs() < 2e-7, "{x}");
        }
        assert!(bar_peak(10.0, 0.7) > 0.999 && bar_peak(1.0, 0.7) < 0.6);
    }

    #[test]
    fn homography_maps_corners() {
        let c = [
            Vector2::new(10.0, 12.0),
            Vector2::new(50.0, 8.0),
            Vector2::new(55.0, 60.0),
            Vector2::new(7.0, 52.0),
        ];
        let h = SquareHomography::from_corners(&c).unwrap();
        for (k, (s, t)) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
            .iter()
            .enumerate()
        {
            assert!((h.map(*s, *t) - c[k]).norm() < 1e-9);
        }
    }
}

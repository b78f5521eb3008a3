//! The soft read ([`GridSampler::read_soft`]): a grid too faint to read
//! cell by cell, read against the map's IDs of its shape ([`IdBook`]) by
//! least squares over the cells' footprint means.

use super::stats::{median, median_deviation};
use super::{BAND, DecodeFailure, FramePlane, FrameSamples, GridRead, GridSampler, band_points};
use crate::marker::CellGrid;

/// The map's IDs of one shape, each as the bit masks (`r * N + c`) of the
/// grid it would be sampled as in each of the four turns: `masks[k]` is the
/// sampled grid whose reading needs `k` clockwise quarter turns.
#[derive(Debug, Clone, Default)]
pub struct IdBook {
    /// `(id, masks)` per ID.
    pub entries: Vec<(u64, [u64; 4])>,
}

impl IdBook {
    /// Adds an ID of an `n x n` grid (ignored if out of range).
    pub fn push(&mut self, n: u32, id: u64) {
        let Ok(canonical) = CellGrid::encode(n, id) else {
            return;
        };
        // sampled.rotated_cw(k) == canonical  <=>  sampled == canonical
        // turned by 4 - k.
        let masks = [0u8, 1, 2, 3].map(|k| canonical.rotated_cw((4 - k) % 4).bits());
        self.entries.push((id, masks));
    }
}

/// Parameters of the soft read.
#[derive(Debug, Clone, Copy)]
pub struct SoftParams {
    /// Least gain in squared residual (in noise variances) of the best
    /// (ID, turn) over the runner-up.
    pub min_separation: f64,
    /// Least set-minus-blank level of the best hypothesis, in noise sigmas.
    pub min_contrast_sigmas: f64,
}

/// The outcome of a soft read.
#[derive(Debug, Clone)]
pub struct SoftRead {
    /// The evidence, `sampled` being the chosen ID's grid as sampled.
    pub read: GridRead,
    /// The chosen ID and turn.
    pub decoded: crate::marker::Decoded,
    /// Squared-residual gain over the runner-up, in noise variances.
    pub separation: f64,
}

impl GridSampler<'_> {
    /// Mean of the linear difference over the square of half-side `half_m`
    /// (marker metres) around a marker point, 4 x 4 bilinear samples: it
    /// follows a cell's footprint however the marker is tilted. Over so
    /// small a square the mapping through the homography and the lens is
    /// affine, so three points are mapped and the samples placed from them.
    fn area_mean(&self, x_m: f64, y_m: f64, half_m: f64) -> Option<f32> {
        let c = self.pixel_of(x_m, y_m);
        let ex = self.pixel_of(x_m + half_m, y_m) - c;
        let ey = self.pixel_of(x_m, y_m + half_m) - c;
        let mut sum = 0f32;
        for j in 0..4 {
            let fy = (f64::from(j) + 0.5) / 2.0 - 1.0;
            for i in 0..4 {
                let fx = (f64::from(i) + 0.5) / 2.0 - 1.0;
                let p = c + ex * fx + ey * fy;
                sum += self.img.sample(p.x, p.y)?;
            }
        }
        Some(sum / 16.0)
    }

    /// Soft read for cells too small to threshold one by one: each cell's
    /// level averaged over its footprint and levelled by the frame's plane,
    /// then the (ID, turn) among `book` whose two-level pattern fits the
    /// levels best (least squares, the set and blank levels fitted per
    /// hypothesis). Accepted only if it beats every other hypothesis by
    /// `min_separation` noise variances, its set cells stand out of its
    /// blank ones, every cell lies on its side of the midway level, the
    /// cells fit two levels, the blank ones are as dark as the ceiling
    /// around, and the ID has at least three set cells. Since the map's IDs differ in
    /// at least three cells (two for turns of one ID), a wrong pick needs
    /// several cells to be misread at once.
    pub fn read_soft(&self, params: &SoftParams, book: &IdBook) -> Result<SoftRead, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        if n * n > 64 || book.entries.is_empty() {
            return Err(DecodeFailure::Ambiguous);
        }
        let e = s.edge_m;
        let half = e / 2.0;
        let FrameSamples {
            levels: frame,
            at: frame_at,
            level: frame_level,
        } = self.frame_midline()?;
        if frame_level <= 0.0 {
            return Err(DecodeFailure::LowContrast);
        }
        let plane = FramePlane::fit(&frame, &frame_at, frame_level);
        let gain = |x: f64, y: f64| (plane.at(x / half, y / half) / plane.a).clamp(0.5, 2.0);
        // The footprint: the cell itself, kept clear of its neighbours'
        // blur.
        let area = (s.cell_m / 2.0).max(0.3 * s.pitch_m().min(2.0 * s.cell_m));
        let mut v = [0f32; 64];
        let cells = (n * n) as usize;
        for r in 0..n {
            for c in 0..n {
                let [x, y] = s.cell_centre_m(r, c);
                let a = self
                    .area_mean(x, y, area)
                    .ok_or(DecodeFailure::OutOfImage)?;
                v[(r * n + c) as usize] = a / gain(x, y);
            }
        }
        let v = &v[..cells];
        let ((rss, id, k, mask), second) = best_two(v, book);
        if !rss.is_finite() {
            return Err(DecodeFailure::LowContrast);
        }
        let (mu1, mu0) = two_levels(v, mask)?;
        // Noise of a footprint mean: the fit's own residual, but never below
        // what the same footprint reads between the cells.
        let gap_sigma = self.soft_gap_sigma(area, &gain)?;
        let dof = (cells as f64 - 2.0).max(1.0);
        let sigma = (rss / dof).sqrt().max(gap_sigma).max(0.05);
        if (mu1 - mu0) / sigma < params.min_contrast_sigmas {
            return Err(DecodeFailure::LowContrast);
        }
        let (around, out_sigma) = self.soft_ceiling(half + s.frame_m * 0.9 + area, area, &gain)?;
        // The blank cells of a marker are as dark as the ceiling around
        // it; a glowing occluder in front of it lifts them, hiding cells.
        // Allowed: a tenth of the frame's contrast (as the cell-by-cell
        // read allows), plus the noise of the two levels.
        if mu0 - around > 0.1 * (f64::from(frame_level) - around) + out_sigma {
            return Err(DecodeFailure::GapNotDark);
        }
        // A marker's cells take two levels, up to the noise and some
        // unevenness; a speckled occluder or a stray blob fits no two-level
        // pattern, whichever ID it resembles most.
        let unevenness = 0.2 * (mu1 - mu0);
        if rss / dof > (3.0 * out_sigma).powi(2) + unevenness * unevenness {
            return Err(DecodeFailure::Ambiguous);
        }
        let separation = (second - rss) / (sigma * sigma);
        if separation < params.min_separation {
            return Err(DecodeFailure::Ambiguous);
        }
        let sampled = CellGrid::from_bits(n, mask).map_err(|_| DecodeFailure::CornerRule)?;
        Ok(SoftRead {
            read: GridRead {
                sampled,
                frame_level,
                gap_level: mu0 as f32,
                noise: sigma as f32,
                margin: (separation / (4.0 * params.min_separation)).min(1.0),
                frame_plane: [frame_level, 0.0, 0.0],
            },
            decoded: crate::marker::Decoded { id, rotation: k },
            separation,
        })
    }

    /// The noise of a footprint mean between the cells (diagonal
    /// midpoints, farthest from every cell), levelled by `gain`: the
    /// scaled median deviation of those means.
    fn soft_gap_sigma(
        &self,
        area: f64,
        gain: &impl Fn(f64, f64) -> f32,
    ) -> Result<f64, DecodeFailure> {
        let s = self.shape;
        let n = s.grid;
        let p = s.pitch_m();
        let (mut gaps, mut len) = ([0f32; 64], 0);
        for r in 0..n - 1 {
            for c in 0..n - 1 {
                let [x, y] = s.cell_centre_m(r, c);
                let (gx, gy) = (x + p / 2.0, y - p / 2.0);
                if let Some(g) = self.area_mean(gx, gy, area) {
                    gaps[len] = g / gain(gx, gy);
                    len += 1;
                }
            }
        }
        if len < 2 {
            return Err(DecodeFailure::OutOfImage);
        }
        let gaps = &mut gaps[..len];
        let gap_level = median(gaps);
        let mut dev = [0f32; 64];
        Ok(f64::from(median_deviation(gaps, gap_level, &mut dev)) * 1.4826)
    }

    /// The ceiling around the marker, read with the same footprint on the
    /// band at `out_m` beyond the frame's blur: its level, and the noise of
    /// a footprint mean where nothing is in front of the marker.
    fn soft_ceiling(
        &self,
        out_m: f64,
        area: f64,
        gain: &impl Fn(f64, f64) -> f32,
    ) -> Result<(f64, f64), DecodeFailure> {
        let (mut outside, mut len) = ([0f32; BAND], 0);
        for (x, y) in band_points(self.shape.edge_m, out_m) {
            if let Some(o) = self.area_mean(x, y, area) {
                outside[len] = o / gain(x, y);
                len += 1;
            }
        }
        if len < 12 {
            return Err(DecodeFailure::OutOfImage);
        }
        let outside = &mut outside[..len];
        let around = median(outside);
        let mut dev = [0f32; 64];
        Ok((
            f64::from(around),
            (f64::from(median_deviation(outside, around, &mut dev)) * 1.4826).max(0.05),
        ))
    }
}

/// The best and the runner-up (ID, turn) of `book` for the cell levels
/// `v` by residual sum of squares of a two-level fit (the set and blank
/// levels fitted per hypothesis): `(rss, id, turn, mask)` of the best, and
/// the runner-up's rss (infinite where none fits).
fn best_two(v: &[f32], book: &IdBook) -> ((f64, u64, u8, u64), f64) {
    let cells = v.len();
    let total: f64 = v.iter().map(|&x| f64::from(x)).sum();
    let total2: f64 = v.iter().map(|&x| f64::from(x).powi(2)).sum();
    let (mut best, mut second) = ((f64::INFINITY, 0u64, 0u8, 0u64), f64::INFINITY);
    for &(id, masks) in &book.entries {
        for (k, &m) in masks.iter().enumerate() {
            let (mut s1, mut n1) = (0f64, 0u32);
            let mut bits = m;
            while bits != 0 {
                let i = bits.trailing_zeros() as usize;
                s1 += f64::from(v[i]);
                n1 += 1;
                bits &= bits - 1;
            }
            let n0 = cells as u32 - n1;
            // At least three set cells, so the set level rests on more
            // than one or two of them: a marker whose cells are hidden
            // (an occluder darkens them) leans towards IDs of few set
            // cells, and those must read cell by cell.
            if n1 < 3 || n0 == 0 {
                continue;
            }
            let s0 = total - s1;
            if s1 / f64::from(n1) <= s0 / f64::from(n0) {
                continue;
            }
            let rss = total2 - s1 * s1 / f64::from(n1) - s0 * s0 / f64::from(n0);
            if rss < best.0 {
                second = best.0;
                best = (rss, id, k as u8, m);
            } else if rss < second {
                second = rss;
            }
        }
    }
    (best, second)
}

/// The set and blank levels `(mu1, mu0)` of the cell levels `v` under the
/// hypothesis `mask`. Every cell must lie on its hypothesis' side of the
/// midway level: the soft read only settles cells too faint for a fixed
/// margin, it never overrules a cell. So a marker the map lacks, one cell
/// from a map ID, still does not read as that ID.
fn two_levels(v: &[f32], mask: u64) -> Result<(f64, f64), DecodeFailure> {
    let cells = v.len();
    let n1 = mask.count_ones();
    let n0 = cells as u32 - n1;
    let (mut s1, mut s0) = (0f64, 0f64);
    for (i, &x) in v.iter().enumerate() {
        if mask >> i & 1 == 1 {
            s1 += f64::from(x);
        } else {
            s0 += f64::from(x);
        }
    }
    let (mu1, mu0) = (s1 / f64::from(n1), s0 / f64::from(n0));
    let midway = 0.5 * (mu0 + mu1);
    let against = v
        .iter()
        .enumerate()
        .any(|(i, &x)| (mask >> i & 1 == 1) != (f64::from(x) > midway));
    if against {
        return Err(DecodeFailure::Ambiguous);
    }
    Ok((mu1, mu0))
}

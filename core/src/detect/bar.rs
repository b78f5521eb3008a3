//! A thin frame's sides placed from its two edges: the centre of the bar
//! that each side of the frame images as, moved outwards by half the
//! frame's known width.
//!
//! The edge stage puts a side at the steepest rise of the profile across
//! it. For a frame many blur sigmas wide that is the edge itself; for a
//! frame one or two pixels wide it is not: the profile is a blurred bar,
//! the fall of its inner edge pulls the steepest rise outwards, and the
//! pull grows with the blur over the width (0.36 px at a 2 px frame under
//! a blur of σ 1.2 px). Once the marker is read its shape is known, and so
//! is the frame's width at the quad's size; the bar's half-level crossings
//! lie symmetrically about its centre whatever the blur, so their midpoint,
//! less half that width, is the edge, with no model of the blur at all.
//!
//! Each side's profile is the mean of profiles across the frame at points
//! along the side that face the gaps between the cells (so that no set
//! cell's blurred edge leans on the bar's inner side, whatever the ID, and
//! away from the corners, where the other sides' bars cross), sampled along
//! the direction that crosses the frame (the marker's own inward direction,
//! through the homography and the lens), in steps of a quarter pixel. A
//! side whose profile is too faint, runs into saturated pixels or the image
//! border, or shows no clean fall keeps the edge stage's line.

use nalgebra::{Point2, Vector2};

use super::decode::SquareHomography;
use super::lens::Lens;
use super::linear::LinearDiff;
use crate::marker::MarkerType;

/// Frames at least this wide (pixels) keep the edge stage's sides: the
/// inner edge is too far off to pull the steepest rise (under 0.01 px at
/// the blurs of real lenses).
pub const MAX_FRAME_PX: f64 = 4.0;

/// Points a gap between two cells whose profiles are averaged, spread over
/// the middle half of the gap.
const PER_GAP: usize = 4;
/// Most points a side (a grid of at most 8 cells a row).
const MAX_POSITIONS: usize = 7 * PER_GAP;
/// Profile step, pixels.
const STEP_PX: f64 = 0.25;
/// How far the profile reaches beyond each edge of the frame, pixels: past
/// the half-level crossings, which lie about the edges.
const REACH_PX: f64 = 2.5;
/// The background is the mean of the profile this far (pixels) outside
/// the frame's outer edge and beyond. (Where the blur still lifts it, the
/// half level is a little higher; both crossings move alike.)
const BACKGROUND_FROM_PX: f64 = 1.75;
/// Least share of a side's points with a whole profile for it to be
/// placed.
const MIN_SHARE: f64 = 0.6;
/// Least height of the mean profile over its background, in its noise.
const MIN_SIGMAS: f64 = 8.0;
/// Samples of the longest profile.
const MAX_SAMPLES: usize = 2 * ((MAX_FRAME_PX / 2.0 + REACH_PX) / STEP_PX) as usize + 1;

/// The point of side `side` (corner `side` to corner `side + 1`) at
/// `along` of its length and `depth` into the marker, as marker fractions
/// of the quad's homography.
fn side_point(side: usize, along: f64, depth: f64) -> (f64, f64) {
    match side {
        0 => (along, depth),
        1 => (1.0 - depth, along),
        2 => (1.0 - along, 1.0 - depth),
        _ => (depth, 1.0 - along),
    }
}

/// The intersection of the lines `n . p = d` and `m . p = e`.
fn intersect(n: Vector2<f64>, d: f64, m: Vector2<f64>, e: f64) -> Option<Vector2<f64>> {
    let det = n.x * m.y - n.y * m.x;
    if det.abs() < 1e-12 {
        return None;
    }
    Some(Vector2::new(
        (d * m.y - n.y * e) / det,
        (n.x * e - d * m.x) / det,
    ))
}

/// The points along a side (fractions of its length) that face the gaps
/// between the cells of `shape`, into `out`; how many.
fn gap_positions(shape: &MarkerType, out: &mut [f64; MAX_POSITIONS]) -> usize {
    let (frame, pitch) = (shape.frame_m / shape.edge_m, shape.pitch_m() / shape.edge_m);
    let half_gap = 0.5 * (shape.pitch_m() - shape.cell_m) / shape.edge_m;
    let mut n = 0;
    for gap in 1..shape.grid.min(8) {
        let centre = frame + f64::from(gap) * pitch;
        for i in 0..PER_GAP {
            // The middle half of the gap.
            out[n] = centre + half_gap * ((i as f64 + 0.5) / PER_GAP as f64 - 0.5);
            n += 1;
        }
    }
    n
}

/// The quad `corners` (ideal, the homography `h`'s) of a marker of
/// `shape` with each side whose frame images under [`MAX_FRAME_PX`]
/// placed from the centre of its bar (module docs); `None` when no side
/// moved.
pub fn centred_corners(
    corners: &[Vector2<f64>; 4],
    h: &SquareHomography,
    shape: &MarkerType,
    img: &LinearDiff<'_>,
    lens: &Lens,
) -> Option<[Vector2<f64>; 4]> {
    let mut along = [0.0; MAX_POSITIONS];
    let positions = gap_positions(shape, &mut along);
    let along = &along[..positions];
    let frame_fraction = shape.frame_m / shape.edge_m;
    let mut normals = [Vector2::zeros(); 4];
    let mut offsets = [0.0; 4];
    let mut moved = false;
    let centre = corners.iter().sum::<Vector2<f64>>() / 4.0;
    for side in 0..4 {
        let (a, b) = (corners[side], corners[(side + 1) % 4]);
        let t = b - a;
        let mut n = Vector2::new(-t.y, t.x).try_normalize(1e-12)?;
        if n.dot(&(centre - a)) < 0.0 {
            n = -n;
        }
        normals[side] = n;
        offsets[side] = n.dot(&a);
        if let Some(shift) = side_shift(side, n, h, frame_fraction, along, img, lens) {
            offsets[side] += shift;
            moved = true;
        }
    }
    if !moved {
        return None;
    }
    let mut out = [Vector2::zeros(); 4];
    for k in 0..4 {
        let p = (k + 3) % 4;
        out[k] = intersect(normals[p], offsets[p], normals[k], offsets[k])?;
    }
    Some(out)
}

/// How far (ideal units, along the inward normal `n`) side `side` moves to
/// the centre of its bar less half the frame's width, from its profiles at
/// `along` (fractions of the side), if it can be measured.
fn side_shift(
    side: usize,
    n: Vector2<f64>,
    h: &SquareHomography,
    frame_fraction: f64,
    along: &[f64],
    img: &LinearDiff<'_>,
    lens: &Lens,
) -> Option<f64> {
    let at = |(s, t): (f64, f64)| h.map(s, t);
    // The frame's width and direction across it at the side's middle.
    let outer = at(side_point(side, 0.5, 0.0));
    let inner = at(side_point(side, 0.5, frame_fraction));
    let width_px = (lens.to_pixel(inner) - lens.to_pixel(outer)).norm();
    if !(width_px > 0.5 && width_px < MAX_FRAME_PX) {
        return None;
    }
    let half = (width_px / 2.0 + REACH_PX) / STEP_PX;
    let len = (2 * half.floor() as usize + 1).min(MAX_SAMPLES);
    let mid = len / 2;
    // Every position's samples in one batch (`sample_lanes`, bit for bit
    // `sample`, with the frames' fields read once).
    let mut xs = Vec::with_capacity(along.len() * len);
    let mut ys = Vec::with_capacity(along.len() * len);
    for &f in along {
        let o = lens.to_pixel(at(side_point(side, f, 0.0)));
        let q = lens.to_pixel(at(side_point(side, f, frame_fraction)));
        let Some(d) = (q - o).try_normalize(1e-9) else {
            continue;
        };
        let c = Point2::from((o.coords + q.coords) / 2.0);
        for j in 0..len {
            let p = c + d * ((j as f64 - mid as f64) * STEP_PX);
            xs.push(p.x);
            ys.push(p.y);
        }
    }
    let mut samples = vec![None; xs.len()];
    img.sample_lanes(&xs, &ys, &mut samples);
    let mut sum = [0f64; MAX_SAMPLES];
    let mut used = 0usize;
    for row in samples.chunks_exact(len) {
        if row.iter().all(Option::is_some) {
            for (s, v) in sum.iter_mut().zip(row) {
                *s += f64::from(v.unwrap_or_default());
            }
            used += 1;
        }
    }
    if used == 0 || (used as f64) < MIN_SHARE * along.len() as f64 {
        return None;
    }
    let mean = &mut sum[..len];
    for s in mean.iter_mut() {
        *s /= used as f64;
    }
    let centre_px = bar_centre(mean, mid, width_px)?;
    // Pixels along the crossing direction to ideal units along the normal.
    Some(centre_px * (inner - outer).dot(&n) / width_px)
}

/// The offset (pixels, positive inwards) of the centre of the bar in the
/// mean `profile` (sample `mid` at the predicted centre, a bar
/// `width_px` wide, samples [`STEP_PX`] apart) from `mid`: the midpoint of
/// its half-level crossings over the background outside it. `None` for a
/// profile under [`MIN_SIGMAS`] of the background's spread, or without
/// both crossings.
pub(crate) fn bar_centre(profile: &[f64], mid: usize, width_px: f64) -> Option<f64> {
    let u = |j: usize| (j as f64 - mid as f64) * STEP_PX;
    let background: Vec<f64> = (0..mid)
        .filter(|&j| u(j) <= -(width_px / 2.0 + BACKGROUND_FROM_PX))
        .map(|j| profile[j])
        .collect();
    if background.len() < 3 {
        return None;
    }
    let b = background.iter().sum::<f64>() / background.len() as f64;
    // The noise of the mean profile from its second differences over the
    // background (free of the slope that the blur's tail leaves there): a
    // sample's noise is theirs over the root of 6.
    let second: f64 = background
        .windows(3)
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).powi(2))
        .sum::<f64>()
        / (background.len() - 2) as f64;
    let spread = (second / 6.0).sqrt();
    // The bar's top, within the frame's width of the predicted centre.
    let (top_j, top) = (0..profile.len())
        .filter(|&j| u(j).abs() <= width_px / 2.0 + 0.5)
        .map(|j| (j, profile[j]))
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    if top - b < MIN_SIGMAS * spread.max(1e-6) {
        return None;
    }
    let level = b + 0.5 * (top - b);
    let crossing = |j: usize, k: usize| {
        let (p, q) = (profile[j], profile[k]);
        u(j) + (level - p) / (q - p) * (u(k) - u(j))
    };
    let rise = (0..top_j)
        .rev()
        .find(|&j| profile[j] < level)
        .map(|j| crossing(j, j + 1))?;
    let fall = (top_j + 1..profile.len())
        .find(|&j| profile[j] < level)
        .map(|j| crossing(j - 1, j))?;
    Some(0.5 * (rise + fall))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error function (Abramowitz and Stegun 7.1.26, to 1.5e-7).
    fn erf(x: f64) -> f64 {
        let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
        let y = 1.0
            - t * (0.254_829_592
                + t * (-0.284_496_736
                    + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))))
                * (-x * x).exp();
        y.copysign(x)
    }

    /// A bar `width` wide centred at `centre` under a Gaussian blur
    /// `sigma`, over a background, sampled as [`bar_centre`] reads it.
    fn profile(width: f64, sigma: f64, centre: f64) -> (Vec<f64>, usize) {
        let half = ((width / 2.0 + REACH_PX) / STEP_PX).floor() as usize;
        let len = 2 * half + 1;
        let s = sigma * std::f64::consts::SQRT_2;
        let p = (0..len)
            .map(|j| {
                let u = (j as f64 - half as f64) * STEP_PX - centre;
                0.03 + 0.25 * (erf((u + width / 2.0) / s) - erf((u - width / 2.0) / s))
            })
            .collect();
        (p, half)
    }

    #[test]
    fn the_bars_centre_is_found_whatever_the_blur() {
        for width in [1.0, 1.5, 2.0, 3.0, 3.9] {
            for sigma in [0.5, 0.8, 1.2, 1.6] {
                for centre in [-0.45, 0.0, 0.3] {
                    let (p, mid) = profile(width, sigma, centre);
                    let got = bar_centre(&p, mid, width).unwrap();
                    assert!(
                        (got - centre).abs() < 0.01,
                        "width {width} sigma {sigma} centre {centre}: {got}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_flat_or_faint_profile_places_nothing() {
        let flat = vec![0.1; 33];
        assert_eq!(bar_centre(&flat, 16, 2.0), None);
        // A bar barely over a noisy background.
        let (mut p, mid) = profile(2.0, 1.0, 0.0);
        for (j, v) in p.iter_mut().enumerate() {
            *v = 0.03 + (*v - 0.03) * 0.02 + if j % 2 == 0 { 0.01 } else { -0.01 };
        }
        assert_eq!(bar_centre(&p, mid, 2.0), None);
    }
}

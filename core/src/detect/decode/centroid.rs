//! The set cells' measured centres ([`GridSampler::cell_centroid`]): a
//! brightness-weighted centroid over a window around each cell's predicted
//! position, with its noise, the window's integer sums packed into one
//! add a pixel.

use nalgebra::{Matrix2, Point2, Vector2};

use super::{GridRead, GridSampler, ReadPoints};
use crate::detect::linear::round_i64;

impl GridSampler<'_> {
    /// The brightness-weighted centre of a cell's image around its
    /// predicted position, with the one-sigma uncertainty per axis that its
    /// pixels' noise gives (the caller adds the centroid's model error);
    /// `None` if the blob is not where it should be. `points`: the positions the hard read
    /// mapped (`None` after a soft read: they are mapped here).
    pub fn cell_centroid(
        &self,
        r: u32,
        c: u32,
        read: &GridRead,
        points: Option<&ReadPoints>,
    ) -> Option<(Point2<f64>, f64)> {
        let [x, y] = self.shape.cell_centre_m(r, c);
        let n = self.shape.grid;
        let i = (r * n + c) as usize;
        let centre = match points {
            Some(pts) => pts.centres_px[i],
            None => self.pixel_of(x, y),
        };
        // The window holds the cell's blurred image (half its size plus two
        // pixels of blur) and stays clear of its neighbours (within 0.8 of
        // half the pitch).
        let (p, half_cell) = (self.shape.pitch_m(), self.shape.cell_m / 2.0);
        let span = |dx: f64, dy: f64| (self.pixel_of(x + dx, y + dy) - centre).norm();
        // The gap to the right is the read's own sample point (`y + 0.0`
        // is `y`, up to the sign of a zero, which the fraction loses).
        let right = match points {
            Some(pts) if c + 1 < n => (pts.right_gaps_px[i] - centre).norm(),
            _ => span(p / 2.0, 0.0),
        };
        let reach = right.min(span(0.0, p / 2.0));
        let cell = span(half_cell, 0.0).max(span(0.0, half_cell));
        let hw = (cell + 2.0)
            .min(reach * 0.8)
            .floor()
            .clamp(1.0, MAX_HW as f64) as i64;
        let floor = read.gap_level + 0.25 * (read.frame_level - read.gap_level);
        let (cx, cy) = (round_i64(centre.x), round_i64(centre.y));
        let WindowSums {
            sw,
            sx,
            sy,
            sxx,
            sxy,
            syy,
            packed,
            s1y,
            s2y,
            sdxdy,
        } = self.window_sums(cx, cy, hw, floor)?;
        let n = packed >> COUNT_SHIFT;
        let s1x = (packed & FIELD) - DX_OFFSET * n;
        let s2 = ((packed >> DX2_SHIFT) & FIELD) + s2y;
        if sw <= 0.0 {
            return None;
        }
        let (mx, my) = (sx / sw, sy / sw);
        let m = Point2::new(cx as f64 + mx, cy as f64 + my);
        if (m - centre).norm() > 0.75 {
            return None;
        }
        // The light's gradient across the cell pulls its centroid toward
        // the brighter side by the weights' covariance times the gradient
        // of the log of the light: taken back out.
        let m = if self.light_gradient {
            // A pixel's light is its weight plus the floor: the moments of
            // the light over the pixels above the floor, about the
            // centroid, per unit of weight.
            let f = f64::from(floor);
            let dx2_sum = ((packed >> DX2_SHIFT) & FIELD) as f64;
            let light = |weighted: f64, pixels: f64| weighted + f * pixels;
            let (lx, ly, l1) = (
                light(sx, s1x as f64),
                light(sy, s1y as f64),
                light(sw, n as f64),
            );
            let cross = light(sxy, sdxdy as f64) - mx * ly - my * lx + mx * my * l1;
            let moments = Matrix2::new(
                light(sxx, dx2_sum) - 2.0 * mx * lx + mx * mx * l1,
                cross,
                cross,
                light(syy, s2y as f64) - 2.0 * my * ly + my * my * l1,
            ) / sw;
            m - moments * self.light_gradient_px(read, x, y).unwrap_or_default()
        } else {
            m
        };
        // Centroid noise: each pixel's noise moves it by (position - mean)/sum.
        let (n, s1x, s1y, s2) = (n as f64, s1x as f64, s1y as f64, s2 as f64);
        let spread2 = (s2 - 2.0 * (mx * s1x + my * s1y) + n * (mx * mx + my * my)).max(0.0);
        let noise = f64::from(read.noise) * (spread2 / 2.0).sqrt() / sw;
        Some((m, noise))
    }

    /// The gradient of the log of the light (per pixel, image axes) at the
    /// cell centred at marker point `(x, y)` (metres): the frame plane's
    /// slope over its contrast there, carried from the marker's axes to the
    /// image's by the local Jacobian.
    fn light_gradient_px(&self, read: &GridRead, x: f64, y: f64) -> Option<Vector2<f64>> {
        let half = self.shape.edge_m / 2.0;
        let [a, b, c] = read.frame_plane.map(f64::from);
        let level = a + b * x / half + c * y / half - f64::from(read.gap_level);
        if level.is_nan() || level <= 0.0 {
            return None;
        }
        // Per metre of the marker's axes.
        let g = Vector2::new(b / half, c / half) / level;
        let step = 0.1 * self.shape.cell_m;
        let base = self.pixel_of(x, y);
        let jx = (self.pixel_of(x + step, y) - base) / step;
        let jy = (self.pixel_of(x, y + step) - base) / step;
        let j = Matrix2::new(jx.x, jy.x, jx.y, jy.y);
        // d ln g / d pixel = J^-T (d ln g / d metre).
        j.transpose().try_inverse().map(|jt| jt * g)
    }

    /// The sums of [`Self::cell_centroid`] over the window of half-width
    /// `hw` around pixel `(cx, cy)`, over the pixels above `floor`; `None`
    /// unless the whole window lies inside the image, unsaturated.
    #[inline(always)]
    fn window_sums(&self, cx: i64, cy: i64, hw: i64, floor: f32) -> Option<WindowSums> {
        // Sums over the pixels above the floor, positions relative to the
        // window's centre: weights and weighted positions (f64), and the
        // count and the sums of positions and squared positions of the
        // pixels themselves (for the spread about the mean, without keeping
        // them). Those are integers: summed as such, they are the very
        // values the f64 sums held (every partial sum below 2^53 is exact).
        let (mut sw, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        let (mut sxx, mut sxy, mut syy) = (0.0f64, 0.0f64, 0.0f64);
        // The pixel sums of `dx` and `dx^2` go into one packed integer
        // (see `COLUMN_PACKED`), the count per row with them.
        let (mut packed, mut s1y, mut s2y, mut sdxdy) = (0i64, 0i64, 0i64, 0i64);
        let lut = self.img.lut();
        let side = (2 * hw + 1) as usize;
        // The window's columns in the tables (hw is 0 to 12).
        let columns = (MAX_HW - hw) as usize..(MAX_HW + hw + 1) as usize;
        let (column_dx, column_packed) = (&COLUMN_DX[columns.clone()], &COLUMN_PACKED[columns]);
        for dy in -hw..=hw {
            // The whole window must lie inside the image, unsaturated: a
            // saturated pixel is noted on the way through the row rather
            // than searched for before it.
            let (on, off) = self.img.rows(cx - hw, cy + dy, side)?;
            let mut saturated = false;
            let (mut rw, mut rx, mut rxx) = (0.0f64, 0.0f64, 0.0f64);
            let mut row = 0i64;
            for (((&a, &b), &dxf), &column) in on.iter().zip(off).zip(column_dx).zip(column_packed)
            {
                saturated |= a == u8::MAX;
                let v = lut[a as usize] - lut[b as usize];
                let w = f64::from(v - floor).max(0.0);
                // Without a branch (whether a pixel clears the floor is
                // data, mispredicted at the blob's edges): a pixel below
                // adds a zero weight, which leaves the f64 sums as they
                // were (they never hold -0), and nothing to the counts.
                let above = -i64::from(w > 0.0);
                rw += w;
                rx += w * dxf;
                rxx += w * dxf * dxf;
                row += column & above;
            }
            if saturated {
                return None;
            }
            sw += rw;
            sx += rx;
            sy += rw * dy as f64;
            sxx += rxx;
            sxy += rx * dy as f64;
            syy += rw * (dy * dy) as f64;
            let rn = row >> COUNT_SHIFT;
            packed += row;
            s1y += rn * dy;
            s2y += rn * dy * dy;
            sdxdy += ((row & FIELD) - DX_OFFSET * rn) * dy;
        }
        Some(WindowSums {
            sw,
            sx,
            sy,
            sxx,
            sxy,
            syy,
            packed,
            s1y,
            s2y,
            sdxdy,
        })
    }
}

/// The window sums of [`GridSampler::cell_centroid`]: weights and
/// weighted positions (f64), and the count and the sums of positions and
/// squared positions of the pixels above the floor, relative to the
/// window's centre (integers: the `x` ones packed, see [`COLUMN_PACKED`]).
struct WindowSums {
    sw: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    syy: f64,
    packed: i64,
    s1y: i64,
    s2y: i64,
    sdxdy: i64,
}

/// Widest half window of [`GridSampler::cell_centroid`], pixels.
pub(super) const MAX_HW: i64 = 12;

/// `dx as f64` for the window column `k` (`dx = k - MAX_HW`), exact.
pub(super) const COLUMN_DX: [f64; (2 * MAX_HW + 1) as usize] = {
    let mut t = [0.0; (2 * MAX_HW + 1) as usize];
    let mut k = 0;
    while k < t.len() {
        t[k] = (k as i64 - MAX_HW) as f64;
        k += 1;
    }
    t
};

/// Where the fields of [`COLUMN_PACKED`] start: `dx + DX_OFFSET` at bit 0,
/// `dx^2` at [`DX2_SHIFT`], 1 at [`COUNT_SHIFT`], each [`FIELD`] wide.
pub(super) const DX2_SHIFT: u32 = 21;
pub(super) const COUNT_SHIFT: u32 = 42;
pub(super) const FIELD: i64 = (1 << 21) - 1;
/// Makes every `dx` field positive.
pub(super) const DX_OFFSET: i64 = 16;

/// For the window column `k` (`dx = k - MAX_HW`): 1, `dx^2` and `dx +
/// DX_OFFSET` packed, so one integer add per pixel sums the count and the
/// pixels' `dx` and `dx^2`. The fields never carry into each other: over
/// a whole window (at most 25 x 25 pixels) the count stays below 626, the
/// `dx^2` sum below 25 * 1300 and the offset `dx` sum below 625 * 28, all
/// under 2^21; the count field ends at bit 52. Integer sums, so exact.
pub(super) const COLUMN_PACKED: [i64; (2 * MAX_HW + 1) as usize] = {
    let mut t = [0; (2 * MAX_HW + 1) as usize];
    let mut k = 0;
    while k < t.len() {
        let dx = k as i64 - MAX_HW;
        t[k] = (1 << COUNT_SHIFT) | ((dx * dx) << DX2_SHIFT) | (dx + DX_OFFSET);
        k += 1;
    }
    t
};

//! The wearable's half: [`Detector::thin_pair`], the segmentation and the
//! quad stage's tests over the whole pair, and the pixels around the quads
//! of what passes them.

use nalgebra::Point2;

use super::{
    AMBIENT_BLOCK_PX, CodeTable, DiffQuantizer, MAX_AMBIENT_LEVEL, MAX_THIN_CANDIDATES,
    ThinCandidate, ThinConfig, ThinPair, ThinPixels, ThinSpan, ambient_blocks, ambient_level,
};
use crate::detect::linear::floor_i64;
use crate::detect::quad;
use crate::detect::{Detector, GrayFrame, Segmentation};
use crate::error::{Error, Result};

impl Detector {
    /// The thin form of a frame pair (`detect`'s segmentation and quad
    /// tests, no sub-pixel work): the candidates that pass the ring, hull
    /// and saturation tests, and the pixels of both frames within
    /// [`ThinConfig::margin_px`] of their quads. [`Detector::detect_thin`]
    /// on the result finds what [`Detector::detect`] finds on the pair.
    /// Fails only if the frames (or the camera) disagree on the size.
    pub fn thin_pair(
        &mut self,
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        config: &ThinConfig,
    ) -> Result<ThinPair> {
        let (w, h) = super::super::pair_size(on, off)?;
        self.check_camera_size(w, h)?;
        self.full_size = (w, h);
        let saturated_px = self.difference_stage(on, off);
        self.threshold_stage(on);
        self.components_stage();

        let components = std::mem::take(&mut self.components.components);
        let mut candidates = Vec::new();
        let mut rows = std::mem::take(&mut self.thin_rows);
        rows.reset(w, h);
        for comp in &components {
            if candidates.len() == MAX_THIN_CANDIDATES {
                break;
            }
            let Ok((q, _)) = self.quad_of(comp, on, true) else {
                continue;
            };
            let near_saturation = self.near_saturation(comp.bbox);
            let margin = self.thin_margin(&q, config);
            rows.add_polygon(&q, margin);
            // Each side searched again along the line through the edge
            // points it found, past the quad's corners (a quad from a ring
            // the threshold broke cuts corners off): its band beyond each
            // end (the rest of it lies within the grown quad).
            for k in 0..4 {
                let (a, b) = (q[k], q[(k + 1) % 4]);
                for (from, to) in [(a, b), (b, a)] {
                    let band = band_past(from, to, config.side_reach, margin);
                    rows.add_polygon(&band, 0);
                }
            }
            // The edge stage's retry near a lamp fits the quad with a cut
            // corner put back (`Detector::retry_uncut_corner`).
            if near_saturation {
                if let Some(uncut) = quad::uncut_corner(&q, &self.quad.outline, 2.5) {
                    rows.add_polygon(&uncut, margin);
                }
            }
            let runs = comp
                .runs
                .iter()
                .map(|&r| self.threshold.runs[r as usize])
                .collect();
            candidates.push(ThinCandidate {
                runs,
                near_saturation,
            });
        }
        self.components.components = components;
        let spans = rows.spans();
        self.thin_rows = rows;
        let pixels = self.span_pixels(&spans, on, off, config)?;
        Ok(ThinPair {
            width: w as u16,
            height: h as u16,
            half_resolution: self.config.segment.segmentation != Segmentation::Full,
            saturated_px: u32::try_from(saturated_px).unwrap_or(u32::MAX),
            candidates,
            spans,
            pixels,
        })
    }

    /// The pixels of `spans`: of both frames, or coded under
    /// `config.difference` (with ambient levels if `config` says so).
    fn span_pixels(
        &mut self,
        spans: &[ThinSpan],
        on: &GrayFrame<'_>,
        off: &GrayFrame<'_>,
        config: &ThinConfig,
    ) -> Result<ThinPixels> {
        let total: usize = spans.iter().map(|s| usize::from(s.len)).sum();
        let rows = spans.iter().map(|s| {
            let (y, x0) = (usize::from(s.y), usize::from(s.x0));
            (s, &on.row(y)[x0..s.end()], &off.row(y)[x0..s.end()])
        });
        let Some(quantizer) = config.difference else {
            let (mut on_px, mut off_px) = (Vec::with_capacity(total), Vec::with_capacity(total));
            for (_, a, b) in rows {
                on_px.extend_from_slice(a);
                off_px.extend_from_slice(b);
            }
            return Ok(ThinPixels::Frames {
                on: on_px,
                off: off_px,
            });
        };
        quantizer.check().map_err(Error::InvalidSettings)?;
        let cols = on.width().div_ceil(AMBIENT_BLOCK_PX);
        let ambient = if config.ambient_levels {
            self.ambient_levels(spans, off, ambient_blocks(on.width(), on.height()), cols)
        } else {
            Vec::new()
        };
        // Tables of another quantizer or gamma go: at most one a level
        // stays. Then each level's table in use, built or found once a pair.
        let lut = self.lut;
        self.thin_codes.retain(|t| t.is_of(quantizer, &lut));
        let mut at_level = [usize::MAX; MAX_AMBIENT_LEVEL as usize + 1];
        for level in std::iter::once(0).chain(ambient.iter().copied()) {
            if at_level[usize::from(level)] == usize::MAX {
                at_level[usize::from(level)] = self.code_table(quantizer, level);
            }
        }
        let tables = &self.thin_codes;
        let mut codes = Vec::with_capacity(total);
        for (s, a, b) in rows {
            for (block, at, n) in s.block_pieces(cols) {
                let level = ambient.get(block).copied().unwrap_or(0);
                let table = &tables[at_level[usize::from(level)]];
                let pixels = a[at..at + n].iter().zip(&b[at..at + n]);
                codes.extend(pixels.map(|(&a, &b)| table.code(a, b)));
            }
        }
        Ok(ThinPixels::Difference {
            quantizer,
            codes,
            ambient,
        })
    }

    /// Each block's ambient level: of the least LED-off light among its
    /// pixels in `spans` (level 0 where it has none).
    fn ambient_levels(
        &self,
        spans: &[ThinSpan],
        off: &GrayFrame<'_>,
        blocks: usize,
        cols: usize,
    ) -> Vec<u8> {
        let mut least: Vec<Option<u8>> = vec![None; blocks];
        for s in spans {
            let pixels = &off.row(usize::from(s.y))[usize::from(s.x0)..s.end()];
            for (block, at, n) in s.block_pieces(cols) {
                let m = pixels[at..at + n].iter().copied().min().unwrap_or(u8::MAX);
                least[block] = Some(least[block].map_or(m, |l| l.min(m)));
            }
        }
        least
            .iter()
            .map(|v| v.map_or(0, |v| ambient_level(self.lut[usize::from(v)])))
            .collect()
    }

    /// The index in `thin_codes` of the encoder's code table of
    /// `quantizer` at ambient `level` (built once and kept: one a level in
    /// use).
    fn code_table(&mut self, quantizer: DiffQuantizer, level: u8) -> usize {
        let lut = &self.lut;
        match self
            .thin_codes
            .iter()
            .position(|t| t.is_for(quantizer, level, lut))
        {
            Some(k) => k,
            None => {
                self.thin_codes.push(CodeTable::new(quantizer, level, lut));
                self.thin_codes.len() - 1
            }
        }
    }

    /// Pixels sent around quad `q`: `config.margin_px`, or where the
    /// decode's band outside the frame (0.9 frame widths beyond the edge,
    /// `decode::GridSampler::sample_band`) lies farther out on a marker of
    /// `q`'s size, that and the bilinear sample's pixel.
    fn thin_margin(&self, q: &[Point2<f64>; 4], config: &ThinConfig) -> u16 {
        let frame = self
            .config
            .shapes
            .iter()
            .map(|s| s.frame_m / s.edge_m)
            .fold(0.0f64, f64::max);
        let side = (0..4)
            .map(|k| (q[(k + 1) % 4] - q[k]).norm())
            .fold(0.0f64, f64::max);
        let band = (0.9 * frame * side + 2.5).ceil();
        config.margin_px.max(band.min(f64::from(u16::MAX)) as u16)
    }

    /// Fails if a camera is set and its size is not `w` x `h`.
    pub(in crate::detect) fn check_camera_size(&self, w: usize, h: usize) -> Result<()> {
        if let Some(cam) = self.lens.camera() {
            if (cam.width as usize, cam.height as usize) != (w, h) {
                return Err(Error::InvalidFrame(format!(
                    "frame is {w}x{h} but the camera is {}x{}",
                    cam.width, cam.height
                )));
            }
        }
        Ok(())
    }
}

/// The band `half_width` pixels either side of the side from `to` to
/// `from`, continued past `from` by `reach` of the side's length.
fn band_past(from: Point2<f64>, to: Point2<f64>, reach: f64, half_width: u16) -> [Point2<f64>; 4] {
    let d = from - to;
    let len = d.norm().max(1e-9);
    let u = d / len;
    let n = nalgebra::Vector2::new(-u.y, u.x) * f64::from(half_width);
    let end = from + u * (reach * len);
    [from + n, end + n, end - n, from - n]
}

/// The pixels to send, as column intervals per row of a `width` x
/// `height` frame.
#[derive(Debug, Default)]
pub(in crate::detect) struct RowSpans {
    width: usize,
    height: usize,
    /// Per row: inclusive column intervals, in any order, maybe
    /// overlapping (kept across pairs, emptied, so that they do not
    /// allocate again).
    rows: Vec<Vec<(usize, usize)>>,
    /// One polygon's least and greatest x on each of its rows.
    extent: Vec<(f64, f64)>,
}

impl RowSpans {
    #[cfg(test)]
    fn new(width: usize, height: usize) -> Self {
        let mut r = RowSpans::default();
        r.reset(width, height);
        r
    }

    /// Empties the rows for a `width` x `height` frame.
    fn reset(&mut self, width: usize, height: usize) {
        for row in &mut self.rows {
            row.clear();
        }
        self.rows.resize_with(height, Vec::new);
        (self.width, self.height) = (width, height);
    }

    /// Every pixel within `margin` (in x and in y) of the convex polygon
    /// `q` (pixel centres at integers), cut to the frame: the polygon grown
    /// by the square of side `2 margin` (the hull of its corners moved to
    /// the square's four corners), each row the pixels whose squares it
    /// touches.
    fn add_polygon(&mut self, q: &[Point2<f64>; 4], margin: u16) {
        let m = f64::from(margin);
        let mut points = [Point2::origin(); 16];
        for (k, p) in q.iter().enumerate() {
            for (j, (dx, dy)) in [(-m, -m), (m, -m), (m, m), (-m, m)].into_iter().enumerate() {
                points[4 * k + j] = Point2::new(p.x + dx, p.y + dy);
            }
        }
        let mut hull = [Point2::origin(); 17];
        let n = convex_hull(&mut points, &mut hull);
        let hull = &hull[..n];
        let (h, w) = (self.height as i64, self.width as i64);
        let y_lo = hull.iter().map(|p| p.y).fold(f64::MAX, f64::min);
        let y_hi = hull.iter().map(|p| p.y).fold(f64::MIN, f64::max);
        if !(y_lo.is_finite() && y_hi.is_finite()) {
            return;
        }
        let first = floor_i64(y_lo + 0.5).max(0);
        let last = ceil_i64(y_hi - 0.5).min(h - 1);
        if first > last {
            return;
        }
        // Each row's least and greatest x of the polygon within its strip
        // (`y +- 0.5`), which lie on its edges: each edge clipped to each
        // strip it crosses.
        let extent = &mut self.extent;
        extent.clear();
        extent.resize((last - first + 1) as usize, (f64::MAX, f64::MIN));
        for k in 0..n {
            let (a, b) = (hull[k], hull[(k + 1) % n]);
            let (top, bottom) = if a.y <= b.y { (a, b) } else { (b, a) };
            let r0 = floor_i64(top.y + 0.5).max(first);
            let r1 = ceil_i64(bottom.y - 0.5).min(last);
            let dy = bottom.y - top.y;
            let x_at = |y: f64| top.x + (y - top.y) / dy * (bottom.x - top.x);
            for r in r0..=r1 {
                let y0 = (r as f64 - 0.5).max(top.y);
                let y1 = (r as f64 + 0.5).min(bottom.y);
                if y0 > y1 {
                    continue;
                }
                let (xa, xb) = if dy == 0.0 {
                    (top.x, bottom.x)
                } else {
                    (x_at(y0), x_at(y1))
                };
                let e = &mut extent[(r - first) as usize];
                *e = (e.0.min(xa.min(xb)), e.1.max(xa.max(xb)));
            }
        }
        for (i, &(lo, hi)) in extent.iter().enumerate() {
            if lo > hi {
                continue;
            }
            let x0 = floor_i64(lo + 0.5).max(0);
            let x1 = ceil_i64(hi - 0.5).min(w - 1);
            if x0 <= x1 {
                self.rows[first as usize + i].push((x0 as usize, x1 as usize));
            }
        }
    }

    /// The rows' intervals merged, in row and column order.
    fn spans(&mut self) -> Vec<ThinSpan> {
        let mut out = Vec::new();
        for (y, row) in self.rows.iter_mut().enumerate() {
            row.sort_unstable();
            let mut cur: Option<(usize, usize)> = None;
            for &(a, b) in row.iter() {
                cur = match cur {
                    Some((c0, c1)) if a <= c1 + 1 => Some((c0, c1.max(b))),
                    Some(done) => {
                        push_span(&mut out, y, done);
                        Some((a, b))
                    }
                    None => Some((a, b)),
                };
            }
            if let Some(done) = cur {
                push_span(&mut out, y, done);
            }
        }
        out
    }
}

/// `x.ceil() as i64` without a library call (see [`floor_i64`]).
fn ceil_i64(x: f64) -> i64 {
    -floor_i64(-x)
}

/// The convex hull of `points` (sorted in place) into `hull`; returns its
/// vertex count (Andrew's monotone chain).
fn convex_hull(points: &mut [Point2<f64>], hull: &mut [Point2<f64>]) -> usize {
    points.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: Point2<f64>, a: Point2<f64>, b: Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut n = 0;
    for pass in 0..2 {
        let start = n;
        let ordered: &mut dyn Iterator<Item = &Point2<f64>> = if pass == 0 {
            &mut points.iter()
        } else {
            &mut points.iter().rev()
        };
        for &p in ordered {
            while n >= start + 2 && cross(hull[n - 2], hull[n - 1], p) <= 0.0 {
                n -= 1;
            }
            hull[n] = p;
            n += 1;
        }
        // The last point of each chain starts the other.
        n -= 1;
    }
    n
}

/// Appends the inclusive interval `(x0, x1)` of row `y` as spans of at
/// most `u16::MAX` pixels.
fn push_span(out: &mut Vec<ThinSpan>, y: usize, (x0, x1): (usize, usize)) {
    let mut x = x0;
    while x <= x1 {
        let len = (x1 + 1 - x).min(usize::from(u16::MAX));
        out.push(ThinSpan {
            y: y as u16,
            x0: x as u16,
            len: len as u16,
        });
        x += len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spans_of(q: [(f64, f64); 4], margin: u16, w: usize, h: usize) -> Vec<ThinSpan> {
        let mut rows = RowSpans::new(w, h);
        rows.add_polygon(&q.map(|(x, y)| Point2::new(x, y)), margin);
        rows.spans()
    }

    #[test]
    fn a_square_grows_by_the_margin_within_the_frame() {
        let s = spans_of(
            [(10.0, 10.0), (20.0, 10.0), (20.0, 20.0), (10.0, 20.0)],
            2,
            40,
            40,
        );
        // Rows 8 ..= 22, each columns 8 ..= 22.
        assert_eq!(s.first().map(|s| s.y), Some(8));
        assert_eq!(s.last().map(|s| s.y), Some(22));
        assert!(s.iter().all(|s| s.x0 == 8 && s.len == 15), "{s:?}");
        let cut = spans_of([(1.0, 1.0), (5.0, 1.0), (5.0, 5.0), (1.0, 5.0)], 3, 8, 8);
        assert!(
            cut.iter().all(|s| s.x0 == 0 && s.end() == 8) && cut.len() == 8,
            "{cut:?}"
        );
    }

    #[test]
    fn a_turned_square_sends_less_than_its_box() {
        let d = 20.0;
        let s = spans_of(
            [
                (50.0, 30.0),
                (50.0 + d, 50.0),
                (50.0, 70.0),
                (50.0 - d, 50.0),
            ],
            2,
            100,
            100,
        );
        let sent: usize = s.iter().map(|s| usize::from(s.len)).sum();
        let boxed = (2 * 20 + 7) * (2 * 20 + 7);
        assert!(sent < boxed * 3 / 4, "{sent} of {boxed}");
        // Its centre row spans the whole diagonal.
        let mid = s.iter().find(|s| s.y == 50).unwrap();
        assert!(mid.x0 <= 28 && mid.end() >= 73, "{mid:?}");
    }

    #[test]
    fn overlapping_polygons_merge_into_one_span_a_row() {
        let mut rows = RowSpans::new(100, 100);
        let sq = |x: f64| [(x, 10.0), (x + 10.0, 10.0), (x + 10.0, 20.0), (x, 20.0)];
        rows.add_polygon(&sq(10.0).map(|(x, y)| Point2::new(x, y)), 2);
        rows.add_polygon(&sq(22.0).map(|(x, y)| Point2::new(x, y)), 2);
        let s = rows.spans();
        assert!(s.iter().all(|s| s.x0 == 8 && s.end() == 35), "{s:?}");
    }
}

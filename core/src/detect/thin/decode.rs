//! The server's half: [`ThinFrames`], a thin pair's spans placed in
//! frames that are dark elsewhere, and [`Detector::detect_thin`], its
//! candidates through the quad, edge and decode stages.

use std::time::Instant;

use super::{
    AMBIENT_BLOCK_PX, DiffQuantizer, MAX_AMBIENT_LEVEL, MAX_THIN_CANDIDATES, ReconstructionTable,
    ThinPair, ThinPixels, ThinSpan,
};
use crate::detect::candidate::ThinFlags;
use crate::detect::components::Component;
use crate::detect::linear::LinearDiff;
use crate::detect::threshold::{HALF_TILE, Run, TILE};
use crate::detect::{DetectOutput, Detector, GrayFrame, StageTimes};
use crate::error::{Error, Result};

/// Reconstruction tables a [`ThinFrames`] keeps: every ambient level of
/// two quantizers.
const RECONSTRUCTION_TABLES: usize = 2 * (MAX_AMBIENT_LEVEL as usize + 1);

/// Two frames holding a thin pair's pixels, 0 elsewhere: what the edge
/// and decode stages and the map-guided search read. Reused across pairs
/// of one size, so that only the last pair's spans are cleared.
#[derive(Debug, Default)]
pub struct ThinFrames {
    on: Vec<u8>,
    off: Vec<u8>,
    width: usize,
    height: usize,
    /// The spans written by the last pair placed.
    written: Vec<ThinSpan>,
    /// The pixel pairs of the last few quantizers' and ambient levels'
    /// codes, each with the count of pairs placed when it was last used: a
    /// worker serving sessions of several cameras or quantizers builds each
    /// table once, not at every pair, and replaces the least recently used.
    pairs: Vec<(ReconstructionTable, u64)>,
    /// Compact pairs placed.
    placed: u64,
}

impl ThinFrames {
    /// Places the pixels of `thin`, clearing those of the last pair (a
    /// difference's codes as the pair of values whose difference through
    /// `lut` is theirs). Fails, naming the fault, if the spans are not in
    /// row and column order apart from each other inside the frame, the
    /// pixels are not theirs, or the quantizer cannot be.
    pub(in crate::detect) fn place(&mut self, thin: &ThinPair, lut: &[f32; 256]) -> Result<()> {
        let (w, h) = (usize::from(thin.width), usize::from(thin.height));
        if w == 0 || h == 0 {
            return Err(Error::InvalidFrame(format!("empty frame {w}x{h}")));
        }
        if (w, h) != (self.width, self.height) {
            self.on.clear();
            self.off.clear();
            self.on.resize(w * h, 0);
            self.off.resize(w * h, 0);
            self.width = w;
            self.height = h;
            self.written.clear();
        }
        for s in self.written.drain(..) {
            let at = usize::from(s.y) * w + usize::from(s.x0);
            self.on[at..at + usize::from(s.len)].fill(0);
            self.off[at..at + usize::from(s.len)].fill(0);
        }
        let mut last: Option<ThinSpan> = None;
        let mut total = 0;
        for (i, s) in thin.spans.iter().enumerate() {
            let (y, x0, n) = (usize::from(s.y), usize::from(s.x0), usize::from(s.len));
            if n == 0 || y >= h || s.end() > w {
                return Err(Error::InvalidFrame(format!(
                    "span {i} (row {y}, {n} pixels from column {x0}) does not lie inside the {w}x{h} frame"
                )));
            }
            if let Some(p) = last {
                if s.y < p.y || (s.y == p.y && x0 <= p.end()) {
                    return Err(Error::InvalidFrame(format!(
                        "span {i} is out of row and column order, or touches the one before"
                    )));
                }
            }
            last = Some(*s);
            total += n;
        }
        match &thin.pixels {
            ThinPixels::Frames { on, off } => {
                if on.len() != total || off.len() != total {
                    return Err(Error::InvalidFrame(format!(
                        "the spans hold {total} pixels but {} LED-on and {} LED-off bytes came",
                        on.len(),
                        off.len()
                    )));
                }
                let mut from = 0;
                for s in &thin.spans {
                    let (n, at) = (usize::from(s.len), usize::from(s.y) * w + usize::from(s.x0));
                    self.on[at..at + n].copy_from_slice(&on[from..from + n]);
                    self.off[at..at + n].copy_from_slice(&off[from..from + n]);
                    from += n;
                }
            }
            ThinPixels::Difference {
                quantizer,
                codes,
                ambient,
            } => {
                if codes.len() != total {
                    return Err(Error::InvalidFrame(format!(
                        "the spans hold {total} pixels but {} difference codes came",
                        codes.len()
                    )));
                }
                quantizer.check().map_err(Error::InvalidFrame)?;
                if !ambient.is_empty() && ambient.len() != thin.ambient_blocks() {
                    return Err(Error::InvalidFrame(format!(
                        "a {w}x{h} frame has {} blocks of {AMBIENT_BLOCK_PX} pixels but {} ambient levels came",
                        thin.ambient_blocks(),
                        ambient.len()
                    )));
                }
                if let Some(b) = ambient.iter().position(|&l| l > MAX_AMBIENT_LEVEL) {
                    return Err(Error::InvalidFrame(format!(
                        "block {b}'s ambient level {} is over {MAX_AMBIENT_LEVEL}",
                        ambient[b]
                    )));
                }
                self.place_codes(&thin.spans, *quantizer, codes, ambient, lut);
            }
        }
        self.written.extend_from_slice(&thin.spans);
        Ok(())
    }

    /// Writes each of `codes` (the spans' pixels in order) as its pixel
    /// pair under `quantizer` at its block's `ambient` level (0 without
    /// levels) and `lut`; an empty pair builds no table.
    fn place_codes(
        &mut self,
        spans: &[ThinSpan],
        quantizer: DiffQuantizer,
        codes: &[u8],
        ambient: &[u8],
        lut: &[f32; 256],
    ) {
        if codes.is_empty() {
            return;
        }
        let w = self.width;
        let cols = w.div_ceil(AMBIENT_BLOCK_PX);
        self.placed += 1;
        // The table of each level in use, found or built once a pair.
        let mut tables: [Option<usize>; MAX_AMBIENT_LEVEL as usize + 1] = Default::default();
        let mut from = 0;
        for s in spans {
            let row_at = usize::from(s.y) * w + usize::from(s.x0);
            for (block, x, m) in s.block_pieces(cols) {
                let level = ambient.get(block).copied().unwrap_or(0);
                let k = match tables[usize::from(level)] {
                    Some(k) => k,
                    None => {
                        let k = self.table_index(quantizer, level, lut, &tables);
                        tables[usize::from(level)] = Some(k);
                        k
                    }
                };
                let table = &self.pairs[k].0;
                let at = row_at + x;
                let pixels = self.on[at..at + m]
                    .iter_mut()
                    .zip(&mut self.off[at..at + m])
                    .zip(&codes[from + x..from + x + m]);
                for ((on, off), &code) in pixels {
                    (*on, *off) = table.pair(code);
                }
            }
            from += usize::from(s.len);
        }
    }

    /// The index in `self.pairs` of the table of `quantizer` at `level`
    /// over `lut`, built if it is not there (replacing the least recently
    /// used not in `in_use`, the indices this pair holds). A pair builds at
    /// most one table a level, nine in all.
    fn table_index(
        &mut self,
        quantizer: DiffQuantizer,
        level: u8,
        lut: &[f32; 256],
        in_use: &[Option<usize>],
    ) -> usize {
        let now = self.placed;
        if let Some(k) = self
            .pairs
            .iter()
            .position(|(t, _)| t.is_for(quantizer, level, lut))
        {
            self.pairs[k].1 = now;
            return k;
        }
        let table = (ReconstructionTable::new(quantizer, level, lut), now);
        if self.pairs.len() < RECONSTRUCTION_TABLES {
            self.pairs.push(table);
            return self.pairs.len() - 1;
        }
        // At most nine are in use, of more kept.
        let k = (0..self.pairs.len())
            .filter(|k| !in_use.contains(&Some(*k)))
            .min_by_key(|&k| self.pairs[k].1)
            .unwrap_or(0);
        self.pairs[k] = table;
        k
    }

    /// The LED-on frame.
    pub fn on(&self) -> Result<GrayFrame<'_>> {
        GrayFrame::packed(&self.on, self.width, self.height)
    }

    /// The LED-off frame.
    pub fn off(&self) -> Result<GrayFrame<'_>> {
        GrayFrame::packed(&self.off, self.width, self.height)
    }
}

impl Detector {
    /// Detects the markers of a thin pair: its pixels placed in `frames`
    /// (which then hold them for the map-guided search), its candidates
    /// through the quad, edge and decode stages, as [`Detector::detect`]
    /// takes the components of the whole pair. Fails, naming the fault, if
    /// the pair is not of the camera's size, holds too many candidates, its
    /// spans are malformed, or a candidate's runs are not in order inside
    /// the segmentation's image.
    pub fn detect_thin(
        &mut self,
        thin: &ThinPair,
        frames: &mut ThinFrames,
    ) -> Result<&DetectOutput> {
        self.check_camera_size(usize::from(thin.width), usize::from(thin.height))?;
        if thin.candidates.len() > MAX_THIN_CANDIDATES {
            return Err(Error::InvalidFrame(format!(
                "{} candidates, more than the {MAX_THIN_CANDIDATES} a thin pair may hold",
                thin.candidates.len()
            )));
        }
        frames.place(thin, &self.lut)?;
        self.detect_placed(thin, frames)
    }

    /// [`Self::detect_thin`] once `frames` holds the pair's pixels.
    pub(super) fn detect_placed(
        &mut self,
        thin: &ThinPair,
        frames: &ThinFrames,
    ) -> Result<&DetectOutput> {
        let (w, h) = (usize::from(thin.width), usize::from(thin.height));
        let (on, off) = (frames.on()?, frames.off()?);
        let mut times = StageTimes::default();
        self.output.detections.clear();
        self.output.rejected.clear();
        self.output.saturated_px = thin.saturated_px as usize;
        self.full_size = (w, h);

        let t = Instant::now();
        let size = if thin.half_resolution {
            (w.div_ceil(2), h.div_ceil(2))
        } else {
            (w, h)
        };
        self.threshold.tile = if thin.half_resolution {
            HALF_TILE
        } else {
            TILE
        };
        self.threshold.size = size;
        self.threshold.runs.clear();
        let mut components = Vec::with_capacity(thin.candidates.len());
        for (i, cand) in thin.candidates.iter().enumerate() {
            let first = self.threshold.runs.len() as u32;
            let comp = component(&cand.runs, size, first)
                .map_err(|why| Error::InvalidFrame(format!("candidate {i}: {why}")))?;
            self.threshold.runs.extend_from_slice(&cand.runs);
            components.push((comp, cand.near_saturation));
        }
        times.components = t.elapsed();

        let lut = self.lut;
        let img = LinearDiff::new(on, off, &lut);
        for (comp, near_saturation) in &components {
            let flags = ThinFlags {
                near_saturation: *near_saturation,
            };
            self.candidate(comp, &on, &img, &mut times, Some(flags));
        }
        self.output.times = times;
        Ok(&self.output)
    }
}

/// The component of a candidate's runs, their indices starting at `first`;
/// or why they are not runs of one component of a `size` image (empty, out
/// of the image, or out of row and column order).
fn component(
    runs: &[Run],
    (w, h): (usize, usize),
    first: u32,
) -> std::result::Result<Component, String> {
    if runs.is_empty() {
        return Err("no runs".into());
    }
    let mut bbox = [u16::MAX, u16::MAX, 0, 0];
    let mut pixels = 0u32;
    let mut last: Option<Run> = None;
    for (k, r) in runs.iter().enumerate() {
        if r.x0 > r.x1 || usize::from(r.x1) >= w || usize::from(r.y) >= h {
            return Err(format!(
                "run {k} (row {}, columns {}..={}) does not lie inside the {w}x{h} segmentation",
                r.y, r.x0, r.x1
            ));
        }
        if let Some(p) = last {
            if r.y < p.y || (r.y == p.y && r.x0 <= p.x1) {
                return Err(format!("run {k} is out of row and column order"));
            }
        }
        last = Some(*r);
        bbox = [
            bbox[0].min(r.x0),
            bbox[1].min(r.y),
            bbox[2].max(r.x1),
            bbox[3].max(r.y),
        ];
        pixels += u32::from(r.x1 - r.x0) + 1;
    }
    Ok(Component {
        pixels,
        bbox,
        runs: (first..first + runs.len() as u32).collect(),
    })
}

#[cfg(test)]
impl ThinFrames {
    /// Fills every pixel outside the last spans with noise: a read there
    /// then changes what the stages find.
    pub(super) fn poison_outside(&mut self, seed: u64) {
        let mut inside = vec![false; self.width * self.height];
        for s in &self.written {
            let at = usize::from(s.y) * self.width + usize::from(s.x0);
            inside[at..at + usize::from(s.len)].fill(true);
        }
        let mut s = seed | 1;
        for (i, inside) in inside.iter().enumerate() {
            if !inside {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                self.on[i] = (s >> 8) as u8;
                self.off[i] = (s >> 24) as u8;
            }
        }
    }
}

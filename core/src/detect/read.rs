//! The decode stage's driver ([`Reader::decode`]): a refined quad read
//! against each candidate shape, the likeliest first; read softly against
//! the map's IDs when no shape reads cell by cell; and the chosen read's
//! set-cell centres measured. The grid reads themselves are `decode.rs`'s.

use std::collections::HashMap;

use super::bar;
use super::decode::{
    DecodeFailure, DecodeParams, GridRead, GridSampler, IdBook, ReadPoints, ReadScratch,
    SoftParams, SoftRead, SquareHomography,
};
use super::edges::{EdgeFailure, EdgeFit};
use super::linear::LinearDiff;
use super::{DetectorConfig, Lens, RejectReason};
use crate::detection::{CellObservation, Detection};
use crate::marker::Decoded;

/// Most shapes ordered by [`Reader::shape_order`]; any beyond are tried
/// last, in the configuration's order.
pub(super) const MAX_SHAPES: usize = 8;

/// The decode stage's scratch, reused across quads: the grid read's
/// arrays, and the pixel positions of the current read and of the best one
/// so far (two slots, swapped when the best changes).
#[derive(Default)]
pub(super) struct DecodeScratch {
    read: ReadScratch,
    points: [ReadPoints; 2],
}

/// What the decode stage reads besides the quad and the frames: the
/// configuration, the lens and the map's IDs, borrowed from the
/// [`super::Detector`] beside its [`DecodeScratch`].
pub(super) struct Reader<'a> {
    /// The detector's configuration.
    pub config: &'a DetectorConfig,
    /// Pixel <-> ideal coordinates.
    pub lens: &'a Lens,
    /// ID -> shape index, when a map restricts the IDs.
    pub valid_ids: Option<&'a HashMap<u64, usize>>,
    /// ID -> shape index of the markers whose type a map gives (the
    /// restricting map's, or those of `Detector::set_known_shapes`).
    pub known_shapes: Option<&'a HashMap<u64, usize>>,
    /// The map's IDs per shape, for soft reads.
    pub books: &'a [IdBook],
}

/// The outcome of the hard reads of one quad ([`Reader::read_shapes`]).
struct HardReads {
    /// The best read: its shape, read, decoded ID and the scratch slot
    /// holding its points.
    best: Option<(usize, GridRead, Decoded, usize)>,
    /// Why the last shape that failed did.
    last_err: RejectReason,
    /// Whether a shape read cleanly an ID the map lacks.
    confident_unknown: bool,
}

impl Reader<'_> {
    /// Decodes a refined quad against the candidate shapes, the one whose
    /// frame width best explains the quad's first; with a map, a read
    /// whose ID the map gives the shape just read ends the search (the
    /// other shapes could only rank by margin beside it). Without a hard
    /// read, with a map and [`DecodeConfig::soft`](super::DecodeConfig::soft), a soft read.
    pub fn decode(
        &self,
        scratch: &mut DecodeScratch,
        fit: &EdgeFit,
        thickness_px: f64,
        img: &LinearDiff<'_>,
    ) -> Result<Detection, RejectReason> {
        let h = SquareHomography::from_corners(&fit.corners_ideal)
            .ok_or(RejectReason::Edge(EdgeFailure::Degenerate))?;
        let hard = self.read_shapes(h, fit, thickness_px, img, scratch);
        let (si, read, decoded, best_slot) = match hard.best {
            Some((si, read, decoded, slot)) => (si, read, decoded, Some(slot)),
            // A soft read leaves no points: the slot is None.
            None if self.config.decode.soft
                && !hard.confident_unknown
                && !self.books.is_empty() =>
            {
                let (si, read, decoded) = self.decode_soft(h, img).map_err(|e| match e {
                    // Nothing read better than the hard read's failure.
                    RejectReason::Decode(DecodeFailure::Ambiguous) => e,
                    _ => hard.last_err.clone(),
                })?;
                (si, read, decoded, None)
            }
            None => return Err(hard.last_err),
        };
        let read_points = best_slot.map(|i| &scratch.points[i]);
        Ok(self.detection(h, img, fit, si, &read, decoded, read_points))
    }

    /// The hard (cell by cell) reads of a quad, shape by shape in
    /// [`Self::shape_order`], the best kept: with a map, a read of the
    /// map's own shape for its ID first, then the larger margin.
    fn read_shapes(
        &self,
        h: SquareHomography,
        fit: &EdgeFit,
        thickness_px: f64,
        img: &LinearDiff<'_>,
        scratch: &mut DecodeScratch,
    ) -> HardReads {
        let params = DecodeParams {
            min_contrast: 4.0,
            min_margin: self.config.decode.min_margin,
            psf_sigma_px: self.config.decode.psf_sigma_px,
            frame_plane: self.config.decode.frame_plane,
        };
        let mut last_err = RejectReason::Decode(DecodeFailure::CornerRule);
        // A clean read of an ID the map lacks is some other marker: it is
        // not read softly into the nearest map ID.
        let mut confident_unknown = false;
        let mut best: Option<((bool, f64), usize, GridRead, Decoded)> = None;
        // The shape whose frame width best explains the quad's is read
        // first; a read whose ID the map gives that very shape settles it.
        let mut order = [0usize; MAX_SHAPES];
        let DecodeScratch {
            read: scratch,
            points,
        } = scratch;
        let (mut slot, mut best_slot) = (0usize, None);
        let shapes = self.shape_order(fit, thickness_px, &mut order);
        let rest = MAX_SHAPES..self.config.shapes.len().max(MAX_SHAPES);
        for si in order[..shapes].iter().copied().chain(rest) {
            let shape = &self.config.shapes[si];
            let sampler = GridSampler {
                h,
                shape,
                img,
                lens: self.lens,
                light_gradient: false,
            };
            let read = match sampler.read(&params, &mut points[slot], scratch) {
                Ok(r) => r,
                Err(e) => {
                    last_err = RejectReason::Decode(e);
                    continue;
                }
            };
            let Some(decoded) = read.sampled.decode() else {
                last_err = RejectReason::Decode(DecodeFailure::CornerRule);
                continue;
            };
            // With a map, the ID must be in it. Its type in the map should be
            // the shape read; the two types' cells sit at nearly the same
            // fractions of the edge, so a read with the other shape still
            // counts, ranked below a read with the map's own shape.
            let Some(shape_matches) = self.map_shape_is(decoded.id, si) else {
                last_err = RejectReason::UnknownId(decoded.id);
                confident_unknown = true;
                continue;
            };
            let rank = (shape_matches, read.margin);
            if best
                .as_ref()
                .is_none_or(|(r, ..)| (rank.0 && !r.0) || (rank.0 == r.0 && rank.1 > r.1))
            {
                best = Some((rank, si, read, decoded));
                best_slot = Some(slot);
                slot = 1 - slot;
            }
            if rank.0 && self.valid_ids.is_some() {
                break;
            }
        }
        HardReads {
            best: best
                .zip(best_slot)
                .map(|((_, si, read, decoded), s)| (si, read, decoded, s)),
            last_err,
            confident_unknown,
        }
    }

    /// Whether the map gives `id` the shape `si` (always, without a map);
    /// `None` if the map lacks the ID.
    fn map_shape_is(&self, id: u64, si: usize) -> Option<bool> {
        match self.valid_ids {
            Some(valid) => valid.get(&id).map(|&s| s == si),
            None => Some(true),
        }
    }

    /// The detection of a quad read as shape `si`: corners and cells
    /// turned upright, and the set cells' centres, measured for the chosen
    /// reading only (from the read's points, when a hard read left them).
    #[allow(clippy::too_many_arguments)]
    fn detection(
        &self,
        h: SquareHomography,
        img: &LinearDiff<'_>,
        fit: &EdgeFit,
        si: usize,
        read: &GridRead,
        decoded: Decoded,
        read_points: Option<&ReadPoints>,
    ) -> Detection {
        let shape = &self.config.shapes[si];
        let sampler = GridSampler {
            h,
            shape,
            img,
            lens: self.lens,
            light_gradient: self.config.decode.cell_light_gradient,
        };
        let k = decoded.rotation;
        let n = shape.grid;
        // A thin frame's sides from the centres of its bars, now that its
        // width is known.
        // Only a shape the map confirms gives the frame's width: without a
        // map the two shapes of one grid read alike.
        let confirmed = self
            .known_shapes
            .is_some_and(|known| known.get(&decoded.id) == Some(&si));
        let centred = if self.config.edges.bar_centres && confirmed {
            bar::centred_corners(&fit.corners_ideal, &h, shape, img, self.lens)
        } else {
            None
        };
        let quad_px = match centred {
            Some(ideal) => ideal.map(|q| self.lens.to_pixel(q)),
            None => fit.corners_px,
        };
        // Corner i of the upright marker is quad corner (i - k) mod 4.
        let corner = |i: usize| (i + 4 - usize::from(k)) % 4;
        let corners_px = [0, 1, 2, 3].map(|i| quad_px[corner(i)]);
        let corner_sigma_px = [0, 1, 2, 3].map(|i| fit.sigma_px[corner(i)]);
        let mut cells_px = Vec::with_capacity(read.sampled.bits().count_ones() as usize);
        for r in 0..n {
            for c in 0..n {
                if !read.sampled.get(r, c) {
                    continue;
                }
                if let Some((centre_px, noise_px)) = sampler.cell_centroid(r, c, read, read_points)
                {
                    let sigma_px = noise_px.hypot(self.config.decode.cell_model_sigma_px);
                    // Sampled (r, c) turned clockwise k times.
                    let (mut ur, mut uc) = (r, c);
                    for _ in 0..k {
                        (ur, uc) = (uc, n - 1 - ur);
                    }
                    cells_px.push(CellObservation {
                        row: ur,
                        col: uc,
                        centre_px,
                        sigma_px,
                    });
                }
            }
        }
        Detection {
            id: decoded.id,
            grid: n,
            cells: read.sampled.rotated_cw(k),
            corners_px,
            corner_sigma_px,
            cells_px,
            score: read.margin,
            guided: false,
        }
    }

    /// The configured shapes' indices into `order`, nearest first in the
    /// width of the frame: the quad's apparent frame thickness against each
    /// shape's frame at the quad's mean side (`frame_m / edge_m` of it),
    /// widened by [`DecodeConfig::ring_broadening_px`](super::DecodeConfig::ring_broadening_px). Returns how many
    /// were written.
    pub fn shape_order(
        &self,
        fit: &EdgeFit,
        thickness_px: f64,
        order: &mut [usize; MAX_SHAPES],
    ) -> usize {
        let n = self.config.shapes.len().min(MAX_SHAPES);
        let c = &fit.corners_px;
        let side = (0..4).map(|k| (c[(k + 1) % 4] - c[k]).norm()).sum::<f64>() / 4.0;
        let mut key = [0f64; MAX_SHAPES];
        for (k, shape) in self.config.shapes.iter().take(n).enumerate() {
            order[k] = k;
            let expected =
                shape.frame_m / shape.edge_m * side + self.config.decode.ring_broadening_px;
            key[k] = (thickness_px - expected).abs();
        }
        order[..n].sort_by(|&a, &b| key[a].total_cmp(&key[b]));
        n
    }

    /// Soft read of a quad against each shape's map IDs; the one clear
    /// reading, or why there is none.
    fn decode_soft(
        &self,
        h: SquareHomography,
        img: &LinearDiff<'_>,
    ) -> Result<(usize, GridRead, Decoded), RejectReason> {
        let params = SoftParams {
            min_separation: self.config.decode.min_separation,
            min_contrast_sigmas: self.config.decode.soft_min_contrast,
        };
        let mut err = RejectReason::Decode(DecodeFailure::Ambiguous);
        let mut found: Option<(usize, SoftRead)> = None;
        for (si, shape) in self.config.shapes.iter().enumerate() {
            let Some(book) = self.books.get(si) else {
                continue;
            };
            let sampler = GridSampler {
                h,
                shape,
                img,
                lens: self.lens,
                light_gradient: false,
            };
            match sampler.read_soft(&params, book) {
                Ok(r) => match &found {
                    // Two shapes reading two different IDs: neither is sure.
                    Some((_, f)) if f.decoded.id != r.decoded.id => {
                        return Err(RejectReason::Decode(DecodeFailure::Ambiguous));
                    }
                    Some((_, f)) if f.separation >= r.separation => {}
                    _ => found = Some((si, r)),
                },
                Err(e) => err = RejectReason::Decode(e),
            }
        }
        let (si, r) = found.ok_or(err)?;
        Ok((si, r.read, r.decoded))
    }
}

//! One marker drawn for cutting or printing on retro-reflective film: the
//! frame and set cells at true size, crop marks and a label kept clear of it.
//!
//! A [`Tile`] is the marker plus its extras; it draws itself as one SVG group
//! whose origin is the marker's centre (SVG y points down, so the marker's
//! row 0 is at the top), in millimetres.

use retroloc_core::CellGrid;
use retroloc_core::map::NamedMarkerType;
use svg::Document;
use svg::node::element::path::Data;
use svg::node::element::{Group, Path, Rectangle, Title};

use crate::error::ToolError;
use crate::numbers::{fmt_mm, mm_from_m, round_mm};
use crate::svg_text::TextLine;

/// Width of one character of the label font, in ems, a little above the
/// 0.602 of common monospace fonts. Labels use a monospace
/// font, so that this estimate of their width holds.
pub const CHAR_WIDTH_EM: f64 = 0.62;
/// Height of one label line, in ems.
pub const LINE_HEIGHT_EM: f64 = 1.25;
/// Distance from the top of a label line to its baseline, in ems.
pub const BASELINE_EM: f64 = 1.0;
/// The least room (gap plus crop mark) the cutting guides may shrink to
/// when the paper is tight, millimetres.
pub const MIN_GUIDE_ROOM_MM: f64 = 3.0;
/// Margin around the tile in a single-marker document, millimetres.
pub const DOCUMENT_PAD_MM: f64 = 2.0;

/// Colour of everything drawn: the marker parts are what is cut or printed.
const INK: &str = "#000";
/// Label font: monospace, so that [`CHAR_WIDTH_EM`] holds.
const FONT_FAMILY: &str = "DejaVu Sans Mono, Menlo, Consolas, monospace";

/// How the guides and the label are drawn around a marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileStyle {
    /// Gap between the marker's edge line and the start of each crop mark,
    /// millimetres (2). Keeps the marks clear of the cut.
    pub guide_gap_mm: f64,
    /// Length of each crop mark, millimetres (5).
    pub guide_len_mm: f64,
    /// Stroke width of the crop marks, millimetres (0.15): thin enough to
    /// cut on, thick enough to print.
    pub guide_stroke_mm: f64,
    /// Gap between the guides and the label, millimetres (1.5).
    pub label_gap_mm: f64,
    /// Font size of the label's first line (ID and type), millimetres (4).
    pub title_font_mm: f64,
    /// Font size of the label's other lines, millimetres (2.8).
    pub detail_font_mm: f64,
}

impl Default for TileStyle {
    fn default() -> Self {
        TileStyle {
            guide_gap_mm: 2.0,
            guide_len_mm: 5.0,
            guide_stroke_mm: 0.15,
            label_gap_mm: 1.5,
            title_font_mm: 4.0,
            detail_font_mm: 2.8,
        }
    }
}

/// A marker with its crop marks and label, ready to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    id: u64,
    marker: NamedMarkerType,
    cells: CellGrid,
    lines: Vec<String>,
    data: Vec<(String, String)>,
    style: TileStyle,
}

impl Tile {
    /// A tile for marker `id` of type `marker`, labelled with `lines` (the
    /// first one is drawn larger and bold). Fails if the type is not a
    /// buildable marker or the ID does not fit its grid.
    pub fn new(
        id: u64,
        marker: NamedMarkerType,
        lines: Vec<String>,
        style: TileStyle,
    ) -> Result<Self, ToolError> {
        marker.shape.validate()?;
        let cells = marker.shape.encode(id)?;
        Ok(Tile {
            id,
            marker,
            cells,
            lines,
            data: Vec::new(),
            style,
        })
    }

    /// The label every tile starts with: ID, type name and size.
    pub fn title_line(id: u64, marker: &NamedMarkerType) -> String {
        format!(
            "ID {id} · {} · {} mm",
            marker.name,
            fmt_mm(mm_from_m(marker.shape.edge_m))
        )
    }

    /// The geometry of a marker type in words, millimetres.
    pub fn geometry_line(marker: &NamedMarkerType) -> String {
        let s = &marker.shape;
        format!(
            "edge {} mm · frame {} mm · grid {n}x{n} · cell {} mm",
            fmt_mm(mm_from_m(s.edge_m)),
            fmt_mm(mm_from_m(s.frame_m)),
            fmt_mm(mm_from_m(s.cell_m)),
            n = s.grid
        )
    }

    /// Adds a `data-<name>` attribute to the tile's group, for tools that
    /// read the sheet back.
    pub fn with_data(mut self, name: &str, value: impl Into<String>) -> Self {
        self.data.push((format!("data-{name}"), value.into()));
        self
    }

    /// The marker's ID.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// The marker's named type.
    pub fn marker(&self) -> &NamedMarkerType {
        &self.marker
    }

    /// The marker's cell grid.
    pub fn cells(&self) -> &CellGrid {
        &self.cells
    }

    /// Outer edge of the marker, millimetres.
    pub fn edge_mm(&self) -> f64 {
        mm_from_m(self.marker.shape.edge_m)
    }

    /// Half the side of the square that holds the marker and its crop marks,
    /// millimetres.
    fn guide_half_extent_mm(&self) -> f64 {
        self.edge_mm() / 2.0 + self.style.guide_gap_mm + self.style.guide_len_mm
    }

    fn font_mm(&self, line: usize) -> f64 {
        if line == 0 {
            self.style.title_font_mm
        } else {
            self.style.detail_font_mm
        }
    }

    /// Estimated width of the widest label line, millimetres.
    pub fn label_width_mm(&self) -> f64 {
        self.lines
            .iter()
            .enumerate()
            .map(|(i, l)| l.chars().count() as f64 * CHAR_WIDTH_EM * self.font_mm(i))
            .fold(0.0, f64::max)
    }

    fn label_height_mm(&self) -> f64 {
        (0..self.lines.len())
            .map(|i| LINE_HEIGHT_EM * self.font_mm(i))
            .sum()
    }

    /// Width of the tile: marker, guides and label, millimetres.
    pub fn width_mm(&self) -> f64 {
        (2.0 * self.guide_half_extent_mm()).max(self.label_width_mm())
    }

    /// Height of the tile: marker, guides and label below, millimetres.
    pub fn height_mm(&self) -> f64 {
        2.0 * self.guide_half_extent_mm() + self.style.label_gap_mm + self.label_height_mm()
    }

    /// Where the marker's centre lies from the tile's top-left corner,
    /// millimetres `(right, down)`.
    pub fn centre_mm(&self) -> (f64, f64) {
        (self.width_mm() / 2.0, self.guide_half_extent_mm())
    }

    /// This tile shrunk to be at most `max_width_mm` wide: the crop marks
    /// shrink (down to [`MIN_GUIDE_ROOM_MM`]) and the label's font scales.
    /// `None` if the marker and its least guides do not fit.
    pub fn fitted_to_width(mut self, max_width_mm: f64) -> Option<Self> {
        let room_mm = (max_width_mm - self.edge_mm()) / 2.0;
        if room_mm < MIN_GUIDE_ROOM_MM {
            return None;
        }
        let full_mm = self.style.guide_gap_mm + self.style.guide_len_mm;
        if room_mm < full_mm {
            let s = room_mm / full_mm;
            self.style.guide_gap_mm *= s;
            self.style.guide_len_mm *= s;
        }
        let label_mm = self.label_width_mm();
        if label_mm > max_width_mm {
            let s = max_width_mm / label_mm;
            self.style.title_font_mm *= s;
            self.style.detail_font_mm *= s;
        }
        Some(self)
    }

    /// The tile as an SVG group with its top-left corner at
    /// `(left_mm, top_mm)` of the page.
    pub fn to_svg(&self, left_mm: f64, top_mm: f64) -> Group {
        let (cx, cy) = self.centre_mm();
        let mut g = Group::new()
            .set("class", "marker-tile")
            .set("id", format!("marker-{}", self.id))
            .set("data-id", self.id)
            .set("data-type", self.marker.name.as_str())
            .set(
                "transform",
                format!(
                    "translate({} {})",
                    round_mm(left_mm + cx),
                    round_mm(top_mm + cy)
                ),
            );
        for (name, value) in &self.data {
            g = g.set(name.as_str(), value.as_str());
        }
        g.add(self.marker_group())
            .add(self.crop_marks())
            .add(self.label())
    }

    /// Frame and cells, in the marker's own millimetres (y down).
    fn marker_group(&self) -> Group {
        let s = &self.marker.shape;
        let to_svg = |[x, y]: [f64; 2]| (mm_from_m(x), mm_from_m(-y));
        let ring = |corners: [[f64; 2]; 4], d: Data| {
            let [a, b, c, e] = corners.map(to_svg);
            d.move_to(a).line_to(b).line_to(c).line_to(e).close()
        };
        let frame = Path::new()
            .set("class", "frame")
            .set("fill", INK)
            .set("fill-rule", "evenodd")
            .set(
                "d",
                ring(s.inner_corners_m(), ring(s.corners_m(), Data::new())),
            );
        let mut g = Group::new()
            .set("class", "marker")
            .set("data-edge-mm", fmt_mm(mm_from_m(s.edge_m)))
            .set("data-frame-mm", fmt_mm(mm_from_m(s.frame_m)))
            .set("data-cell-mm", fmt_mm(mm_from_m(s.cell_m)))
            .set("data-grid", s.grid)
            .add(frame);
        let cell_mm = mm_from_m(s.cell_m);
        for row in 0..s.grid {
            for col in 0..s.grid {
                if !self.cells.get(row, col) {
                    continue;
                }
                let (x, y) = to_svg(s.cell_centre_m(row, col));
                g = g.add(
                    Rectangle::new()
                        .set("class", "cell")
                        .set("data-row", row)
                        .set("data-col", col)
                        .set("x", round_mm(x - cell_mm / 2.0))
                        .set("y", round_mm(y - cell_mm / 2.0))
                        .set("width", cell_mm)
                        .set("height", cell_mm)
                        .set("fill", INK),
                );
            }
        }
        g
    }

    /// Two short marks at each corner on the lines of the marker's edges,
    /// starting a gap away from the marker.
    fn crop_marks(&self) -> Path {
        let h = self.edge_mm() / 2.0;
        let near = h + self.style.guide_gap_mm;
        let far = near + self.style.guide_len_mm;
        let mut d = Data::new();
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let p = |x: f64, y: f64| (round_mm(sx * x), round_mm(sy * y));
            d = d
                .move_to(p(near, h))
                .line_to(p(far, h))
                .move_to(p(h, near))
                .line_to(p(h, far));
        }
        Path::new()
            .set("class", "crop-marks")
            .set("fill", "none")
            .set("stroke", INK)
            .set("stroke-width", self.style.guide_stroke_mm)
            .set("d", d)
    }

    /// The label lines, centred under the guides.
    fn label(&self) -> Group {
        let mut g = Group::new()
            .set("class", "label")
            .set("font-family", FONT_FAMILY)
            .set("text-anchor", "middle")
            .set("fill", INK);
        let mut top_mm = self.guide_half_extent_mm() + self.style.label_gap_mm;
        for (i, line) in self.lines.iter().enumerate() {
            let font_mm = self.font_mm(i);
            let mut t = TextLine::new(line)
                .set("x", 0)
                .set("y", round_mm(top_mm + BASELINE_EM * font_mm))
                .set("font-size", round_mm(font_mm));
            if i == 0 {
                t = t.set("font-weight", "bold");
            }
            g = g.add(t.into_element());
            top_mm += LINE_HEIGHT_EM * font_mm;
        }
        g
    }
}

/// A document holding one tile at true size: `width` and `height` in `mm`
/// and a viewBox in millimetres.
pub fn tile_document(tile: &Tile) -> Document {
    let w = round_mm(tile.width_mm() + 2.0 * DOCUMENT_PAD_MM);
    let h = round_mm(tile.height_mm() + 2.0 * DOCUMENT_PAD_MM);
    Document::new()
        .set("width", format!("{w}mm"))
        .set("height", format!("{h}mm"))
        .set("viewBox", (0, 0, w, h))
        .add(Title::new(format!(
            "retroloc marker {} ({})",
            tile.id, tile.marker.name
        )))
        .add(tile.to_svg(DOCUMENT_PAD_MM, DOCUMENT_PAD_MM))
}

#[cfg(test)]
mod tests {
    use super::*;
    use retroloc_core::MarkerType;

    fn small(id: u64) -> Tile {
        let m = NamedMarkerType {
            name: "small".into(),
            shape: MarkerType::SMALL,
        };
        let lines = vec![Tile::title_line(id, &m), Tile::geometry_line(&m)];
        Tile::new(id, m, lines, TileStyle::default()).unwrap()
    }

    #[test]
    fn tile_size_holds_marker_guides_and_label() {
        let t = small(17);
        assert_eq!(t.edge_mm(), 160.0);
        assert_eq!(t.width_mm(), 174.0);
        assert_eq!(t.centre_mm(), (87.0, 87.0));
        assert!(t.height_mm() > 174.0 + 1.5 + 1.25 * (4.0 + 2.8) - 1e-9);
        assert_eq!(Tile::title_line(17, t.marker()), "ID 17 · small · 160 mm");
        assert_eq!(
            Tile::geometry_line(t.marker()),
            "edge 160 mm · frame 10 mm · grid 4x4 · cell 10 mm"
        );
    }

    #[test]
    fn fitting_shrinks_guides_then_refuses() {
        let t = small(1).fitted_to_width(168.0).unwrap();
        assert!((t.width_mm() - 168.0).abs() < 1e-9);
        assert!(small(1).fitted_to_width(165.0).is_none());
        assert_eq!(small(1).fitted_to_width(500.0).unwrap(), small(1));
    }

    #[test]
    fn id_too_large_is_refused() {
        let m = NamedMarkerType {
            name: "small".into(),
            shape: MarkerType::SMALL,
        };
        let e = Tile::new(4096, m, vec![], TileStyle::default()).unwrap_err();
        assert!(e.to_string().contains("at most 4095"), "{e}");
    }
}

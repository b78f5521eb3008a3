//! Printable pages of a map's markers: each marker at true size, labelled
//! with its ID, type, floor and place, packed in rows on A4 or A3 paper.
//!
//! Packing is next-fit by decreasing height ("shelves"): tiles never
//! overlap and never cross the printer margin; a marker too big for the
//! printable area is an error.

use retroloc_core::BuildingMap;
use retroloc_core::map::PlacedMarker;
use svg::Document;
use svg::node::element::path::Data;
use svg::node::element::{Group, Path, Title};

use crate::error::ToolError;
use crate::mounting::Mounting;
use crate::numbers::{fmt_fixed, fmt_mm, round_mm};
use crate::svg_text::TextLine;
use crate::tile::{BASELINE_EM, CHAR_WIDTH_EM, LINE_HEIGHT_EM, MIN_GUIDE_ROOM_MM, Tile, TileStyle};

/// Comparisons of lengths allow this much rounding, millimetres.
const EPS_MM: f64 = 1e-6;
/// Length of the scale bar printed on every page, to check the print scale.
pub const SCALE_BAR_MM: f64 = 50.0;
/// Height of the page header (title, notes, scale bar), millimetres.
pub const HEADER_HEIGHT_MM: f64 = 12.0;

/// A paper size, portrait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Paper {
    /// ISO A4, 210 x 297 mm.
    A4,
    /// ISO A3, 297 x 420 mm.
    A3,
}

impl Paper {
    /// Width and height, millimetres.
    pub fn size_mm(self) -> (f64, f64) {
        match self {
            Paper::A4 => (210.0, 297.0),
            Paper::A3 => (297.0, 420.0),
        }
    }

    /// The paper's name as given on the command line (`"a4"`).
    pub fn name(self) -> &'static str {
        match self {
            Paper::A4 => "a4",
            Paper::A3 => "a3",
        }
    }
}

/// How the pages are laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SheetOptions {
    /// The paper.
    pub paper: Paper,
    /// Printer margin on every side, millimetres (5): nothing is drawn there.
    pub margin_mm: f64,
    /// Space between neighbouring tiles, millimetres (4).
    pub spacing_mm: f64,
    /// Guides and labels of each marker.
    pub style: TileStyle,
}

impl SheetOptions {
    /// Default layout on `paper`.
    pub fn new(paper: Paper) -> Self {
        SheetOptions {
            paper,
            margin_mm: 5.0,
            spacing_mm: 4.0,
            style: TileStyle::default(),
        }
    }
}

/// A rectangle of a page, millimetres from its top-left corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Area {
    /// Left edge.
    pub left_mm: f64,
    /// Top edge.
    pub top_mm: f64,
    /// Width.
    pub width_mm: f64,
    /// Height.
    pub height_mm: f64,
}

/// Where one packed item goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slot {
    /// Index of the item in the packed list.
    pub index: usize,
    /// Page number, from 0.
    pub page: usize,
    /// Left edge of the item on its page, millimetres.
    pub left_mm: f64,
    /// Top edge of the item on its page, millimetres.
    pub top_mm: f64,
}

/// Packs items of `sizes_mm` (width, height) in rows, in the given order,
/// within `area` of as many pages as needed, `spacing_mm` apart. Every item
/// must fit the area on its own; one that does not is placed at the area's
/// corner of a page of its own.
pub fn shelf_pack(sizes_mm: &[(f64, f64)], area: Area, spacing_mm: f64) -> Vec<Slot> {
    let right = area.left_mm + area.width_mm + EPS_MM;
    let bottom = area.top_mm + area.height_mm + EPS_MM;
    let (mut page, mut x, mut y, mut row_h) = (0, area.left_mm, area.top_mm, 0.0_f64);
    let mut placed_on_page = false;
    let mut slots = Vec::with_capacity(sizes_mm.len());
    for (index, &(w, h)) in sizes_mm.iter().enumerate() {
        if placed_on_page && x + w > right {
            x = area.left_mm;
            y += row_h + spacing_mm;
            row_h = 0.0;
        }
        if placed_on_page && y + h > bottom {
            page += 1;
            x = area.left_mm;
            y = area.top_mm;
            row_h = 0.0;
        }
        slots.push(Slot {
            index,
            page,
            left_mm: x,
            top_mm: y,
        });
        placed_on_page = true;
        x += w + spacing_mm;
        row_h = row_h.max(h);
    }
    slots
}

/// The label lines of a placed marker: ID and type; floor; position in the
/// floor frame; mounting.
fn placement_lines(map: &BuildingMap, m: &PlacedMarker) -> Vec<String> {
    let named = &map.marker_types[m.type_index];
    let floor = map.floor(m);
    let floor_line = if floor.name.is_empty() {
        format!("floor {}", floor.id)
    } else {
        format!("floor {} · {}", floor.id, floor.name)
    };
    let t = m.floor_from_marker.translation.vector;
    vec![
        Tile::title_line(m.id, named),
        floor_line,
        format!(
            "x {} y {} z {} m",
            fmt_fixed(t.x, 3),
            fmt_fixed(t.y, 3),
            fmt_fixed(t.z, 3)
        ),
        Mounting::from_rotation(&m.floor_from_marker.rotation).to_string(),
    ]
}

/// The printable area of a page: inside the margin, below the header.
pub fn tile_area(opts: &SheetOptions) -> Result<Area, ToolError> {
    let (w, h) = opts.paper.size_mm();
    let area = Area {
        left_mm: opts.margin_mm,
        top_mm: opts.margin_mm + HEADER_HEIGHT_MM,
        width_mm: w - 2.0 * opts.margin_mm,
        height_mm: h - 2.0 * opts.margin_mm - HEADER_HEIGHT_MM,
    };
    if !(opts.margin_mm.is_finite() && opts.margin_mm >= 0.0)
        || area.width_mm < SCALE_BAR_MM
        || area.height_mm <= 0.0
    {
        return Err(ToolError::BadMargin {
            margin_mm: opts.margin_mm,
            paper: opts.paper.name().into(),
        });
    }
    Ok(area)
}

/// The tiles of every marker of `map`, fitted to the printable area, in
/// packing order (tallest first, then by floor and ID).
pub fn map_tiles(map: &BuildingMap, opts: &SheetOptions) -> Result<Vec<Tile>, ToolError> {
    let area = tile_area(opts)?;
    let mut tiles = Vec::with_capacity(map.markers.len());
    for m in &map.markers {
        let named = map.marker_types[m.type_index].clone();
        let tile = Tile::new(m.id, named, placement_lines(map, m), opts.style)?
            .with_data("floor", map.floor(m).id.as_str());
        let edge_mm = tile.edge_mm();
        let too_big = |need_h_mm: f64| ToolError::TooBig {
            id: m.id,
            type_name: tile.marker().name.clone(),
            edge_mm,
            paper: opts.paper.name().into(),
            need_w_mm: edge_mm + 2.0 * MIN_GUIDE_ROOM_MM,
            need_h_mm,
            usable_w_mm: area.width_mm,
            usable_h_mm: area.height_mm,
        };
        let Some(fitted) = tile.clone().fitted_to_width(area.width_mm) else {
            return Err(too_big(tile.height_mm()));
        };
        if fitted.height_mm() > area.height_mm + EPS_MM {
            return Err(too_big(fitted.height_mm()));
        }
        tiles.push((m.floor_index, fitted));
    }
    if tiles.is_empty() {
        return Err(ToolError::NoMarkers);
    }
    tiles.sort_by(|(fa, a), (fb, b)| {
        round_mm(b.height_mm())
            .total_cmp(&round_mm(a.height_mm()))
            .then(fa.cmp(fb))
            .then(a.id().cmp(&b.id()))
    });
    Ok(tiles.into_iter().map(|(_, t)| t).collect())
}

/// The page header: title, how to read the labels, and a scale bar.
fn header(map: &BuildingMap, opts: &SheetOptions, page: usize, pages: usize) -> Group {
    let (w, _) = opts.paper.size_mm();
    let left = opts.margin_mm;
    let right = w - opts.margin_mm;
    let top = opts.margin_mm;
    let name = if map.name.is_empty() {
        map.building.clone()
    } else {
        format!("{} · {}", map.building, map.name)
    };
    let lines = [
        (
            format!(
                "{name} · markers, page {} of {pages} · {}",
                page + 1,
                opts.paper.name().to_uppercase()
            ),
            3.2,
        ),
        (
            "Print at actual size (100 %); the bar must measure 50 mm. Cut on the crop-mark lines."
                .to_string(),
            2.2,
        ),
        (
            "x y z: marker centre in the floor frame, metres. Yaw: heading of the marker's x axis (towards its right edge), from floor x towards y."
                .to_string(),
            2.2,
        ),
    ];
    // The text must leave room for the scale bar on the right.
    let room_mm = right - left - SCALE_BAR_MM - 5.0;
    let widest_mm = lines
        .iter()
        .map(|(l, f)| l.chars().count() as f64 * CHAR_WIDTH_EM * f)
        .fold(0.0, f64::max);
    let scale = if widest_mm > room_mm {
        room_mm / widest_mm
    } else {
        1.0
    };
    let mut g = Group::new()
        .set("class", "page-header")
        .set(
            "font-family",
            "DejaVu Sans Mono, Menlo, Consolas, monospace",
        )
        .set("fill", "#000");
    let mut y = top;
    for (i, (line, font)) in lines.iter().enumerate() {
        let font = font * scale;
        let mut t = TextLine::new(line)
            .set("x", round_mm(left))
            .set("y", round_mm(y + BASELINE_EM * font))
            .set("font-size", round_mm(font));
        if i == 0 {
            t = t.set("font-weight", "bold");
        }
        g = g.add(t.into_element());
        y += LINE_HEIGHT_EM * font;
    }
    let bar_y = top + 7.0;
    let bar_left = right - SCALE_BAR_MM;
    let bar = Data::new()
        .move_to((bar_left, bar_y))
        .line_to((right, bar_y))
        .move_to((bar_left, bar_y - 2.0))
        .line_to((bar_left, bar_y))
        .move_to((right, bar_y - 2.0))
        .line_to((right, bar_y));
    g.add(
        Path::new()
            .set("class", "scale-bar")
            .set("fill", "none")
            .set("stroke", "#000")
            .set("stroke-width", 0.3)
            .set("d", bar),
    )
    .add(
        TextLine::new(&format!("{} mm", fmt_mm(SCALE_BAR_MM)))
            .set("x", round_mm(bar_left + SCALE_BAR_MM / 2.0))
            .set("y", round_mm(bar_y - 1.0))
            .set("font-size", 2.5)
            .set("text-anchor", "middle")
            .into_element(),
    )
}

/// The pages of a map's markers, as SVG documents of true paper size.
pub fn sheet_pages(map: &BuildingMap, opts: &SheetOptions) -> Result<Vec<Document>, ToolError> {
    let area = tile_area(opts)?;
    let tiles = map_tiles(map, opts)?;
    let sizes: Vec<(f64, f64)> = tiles
        .iter()
        .map(|t| (t.width_mm(), t.height_mm()))
        .collect();
    let slots = shelf_pack(&sizes, area, opts.spacing_mm);
    let pages = slots.last().map_or(0, |s| s.page + 1);
    let (w, h) = opts.paper.size_mm();
    let mut per_page: Vec<Vec<Group>> = vec![Vec::new(); pages];
    for slot in slots {
        if let (Some(groups), Some(tile)) = (per_page.get_mut(slot.page), tiles.get(slot.index)) {
            groups.push(tile.to_svg(slot.left_mm, slot.top_mm));
        }
    }
    let docs = per_page
        .into_iter()
        .enumerate()
        .map(|(page, groups)| {
            let doc = Document::new()
                .set("width", format!("{w}mm"))
                .set("height", format!("{h}mm"))
                .set("viewBox", (0, 0, w, h))
                .set("data-paper", opts.paper.name())
                .set("data-margin-mm", fmt_mm(opts.margin_mm))
                .add(Title::new(format!(
                    "retroloc markers of {}, page {} of {pages}",
                    map.building,
                    page + 1
                )))
                .add(header(map, opts, page, pages));
            groups.into_iter().fold(doc, |d, g| d.add(g))
        })
        .collect();
    Ok(docs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn overlaps(a: (Slot, (f64, f64)), b: (Slot, (f64, f64))) -> bool {
        let (sa, (wa, ha)) = a;
        let (sb, (wb, hb)) = b;
        sa.page == sb.page
            && sa.left_mm < sb.left_mm + wb
            && sb.left_mm < sa.left_mm + wa
            && sa.top_mm < sb.top_mm + hb
            && sb.top_mm < sa.top_mm + ha
    }

    #[test]
    fn shelves_never_overlap_nor_leave_the_area() {
        let area = Area {
            left_mm: 5.0,
            top_mm: 17.0,
            width_mm: 200.0,
            height_mm: 275.0,
        };
        let sizes: Vec<(f64, f64)> = (0..40)
            .map(|i| {
                (
                    20.0 + f64::from(i % 7) * 25.0,
                    30.0 + f64::from(i % 5) * 40.0,
                )
            })
            .collect();
        let slots = shelf_pack(&sizes, area, 4.0);
        assert_eq!(slots.len(), sizes.len());
        for (i, s) in slots.iter().enumerate() {
            let (w, h) = sizes[i];
            assert!(s.left_mm >= area.left_mm && s.top_mm >= area.top_mm);
            assert!(s.left_mm + w <= area.left_mm + area.width_mm + EPS_MM);
            assert!(s.top_mm + h <= area.top_mm + area.height_mm + EPS_MM);
            for (j, t) in slots.iter().enumerate().take(i) {
                assert!(!overlaps((*s, sizes[i]), (*t, sizes[j])), "{i} and {j}");
            }
        }
        assert!(
            slots.last().unwrap().page >= 1,
            "40 items need several pages"
        );
    }

    #[test]
    fn margins_that_leave_nothing_are_refused() {
        let mut opts = SheetOptions::new(Paper::A4);
        opts.margin_mm = 100.0;
        assert!(matches!(tile_area(&opts), Err(ToolError::BadMargin { .. })));
        opts.margin_mm = -1.0;
        assert!(tile_area(&opts).is_err());
    }
}

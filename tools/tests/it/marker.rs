//! `retroloc marker`: the SVG measured against FORMATS.md §2 — true size,
//! frame, cell squares and centres, cells of the ID, labels and crop marks
//! outside the marker.

use std::collections::BTreeSet;

use retroloc_core::CellGrid;

use crate::support::{
    Bbox, TOL_MM, by_class, num, page_size_mm, retroloc_ok, subpaths, text_bbox, translate,
};

/// A marker type in millimetres, as FORMATS.md §2 gives it.
#[derive(Debug, Clone, Copy)]
struct Shape {
    edge_mm: f64,
    frame_mm: f64,
    grid: u32,
    cell_mm: f64,
}

const SMALL: Shape = Shape {
    edge_mm: 160.0,
    frame_mm: 10.0,
    grid: 4,
    cell_mm: 10.0,
};
const LARGE: Shape = Shape {
    edge_mm: 280.0,
    frame_mm: 10.0,
    grid: 4,
    cell_mm: 20.0,
};

/// Centre of cell (r, c) in the marker frame M (y up), millimetres, by the
/// formula of FORMATS.md §2.
fn cell_centre_mm(s: Shape, r: u32, c: u32) -> (f64, f64) {
    let p = (s.edge_mm - 2.0 * s.frame_mm) / f64::from(s.grid);
    let x = -s.edge_mm / 2.0 + s.frame_mm + (f64::from(c) + 0.5) * p;
    let y = s.edge_mm / 2.0 - s.frame_mm - (f64::from(r) + 0.5) * p;
    (x, y)
}

#[track_caller]
fn assert_square_ring(points: &[(f64, f64)], half_mm: f64) {
    assert_eq!(points.len(), 4, "{points:?}");
    let mut corners: Vec<(i64, i64)> = points
        .iter()
        .map(|&(x, y)| {
            assert!(
                (x.abs() - half_mm).abs() < TOL_MM && (y.abs() - half_mm).abs() < TOL_MM,
                "corner {x},{y} is not at ±{half_mm}"
            );
            (x.signum() as i64, y.signum() as i64)
        })
        .collect();
    corners.sort_unstable();
    corners.dedup();
    assert_eq!(corners.len(), 4, "not four distinct corners: {points:?}");
}

/// Runs `retroloc marker` with `args` and checks the drawing of marker `id`
/// of shape `s` whose type is named `type_name`; returns the SVG text.
#[track_caller]
fn check_marker(args: &[&str], id: u64, s: Shape, type_name: &str, file: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let stdout = retroloc_ok(dir.path(), args);
    assert_eq!(stdout.trim(), file, "the file written is printed");
    let text = std::fs::read_to_string(dir.path().join(file)).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    let (w_mm, h_mm) = page_size_mm(root);
    let page = Bbox {
        left: 0.0,
        top: 0.0,
        right: w_mm,
        bottom: h_mm,
    };

    let tiles: Vec<_> = by_class(root, "marker-tile").collect();
    assert_eq!(tiles.len(), 1);
    let tile = tiles[0];
    assert_eq!(tile.attribute("data-id"), Some(id.to_string().as_str()));
    let origin = translate(tile);
    let half = s.edge_mm / 2.0;
    let marker_box = Bbox {
        left: -half,
        top: -half,
        right: half,
        bottom: half,
    };
    assert!(
        marker_box.shifted(origin).inside(&page),
        "marker leaves the page"
    );

    // The frame: an even-odd ring, outer edge `edge`, hole `edge - 2 frame`.
    let frames: Vec<_> = by_class(tile, "frame").collect();
    assert_eq!(frames.len(), 1);
    let frame = frames[0];
    assert_eq!(frame.attribute("fill-rule"), Some("evenodd"));
    let rings = subpaths(frame.attribute("d").unwrap());
    assert_eq!(rings.len(), 2, "outer and inner square");
    assert_square_ring(&rings[0], half);
    assert_square_ring(&rings[1], half - s.frame_mm);

    // The cells: squares of cell_mm at the FORMATS.md centres, y flipped.
    let mut seen = BTreeSet::new();
    for cell in by_class(tile, "cell") {
        assert_eq!(cell.tag_name().name(), "rect");
        let (w, h) = (num(cell, "width"), num(cell, "height"));
        assert!((w - s.cell_mm).abs() < TOL_MM && (h - s.cell_mm).abs() < TOL_MM);
        let cx = num(cell, "x") + w / 2.0;
        let cy_m = -(num(cell, "y") + h / 2.0);
        let found = (0..s.grid)
            .flat_map(|r| (0..s.grid).map(move |c| (r, c)))
            .find(|&(r, c)| {
                let (x, y) = cell_centre_mm(s, r, c);
                (x - cx).abs() < TOL_MM && (y - cy_m).abs() < TOL_MM
            });
        let Some(rc) = found else {
            panic!("cell at ({cx}, {cy_m}) mm is at no grid point");
        };
        assert!(seen.insert(rc), "cell {rc:?} drawn twice");
    }
    let cells = CellGrid::encode(s.grid, id).unwrap();
    let expected: BTreeSet<(u32, u32)> = (0..s.grid)
        .flat_map(|r| (0..s.grid).map(move |c| (r, c)))
        .filter(|&(r, c)| cells.get(r, c))
        .collect();
    assert_eq!(seen, expected, "set cells of id {id}");
    assert!(seen.contains(&(0, 0)), "the orientation cell is top-left");

    // Labels: ID and type, outside the marker, on the page.
    let label = by_class(tile, "label").next().expect("a label");
    let anchor = label.attribute("text-anchor");
    let texts: Vec<_> = label
        .children()
        .filter(|n| n.has_tag_name("text"))
        .collect();
    assert!(!texts.is_empty());
    let all: String = texts
        .iter()
        .filter_map(|t| t.text())
        .collect::<Vec<_>>()
        .join("\n");
    assert!(all.contains(&format!("ID {id}")), "{all}");
    assert!(all.contains(type_name), "{all}");
    for t in &texts {
        let b = text_bbox(*t, anchor);
        assert!(
            !b.overlaps(&marker_box),
            "label {:?} over the marker",
            t.text()
        );
        assert!(
            b.shifted(origin).inside(&page),
            "label {:?} off the page",
            t.text()
        );
    }

    // Crop marks: on the lines of the edges, outside the marker, not touching it.
    let marks = by_class(tile, "crop-marks").next().expect("crop marks");
    let stroke = num(marks, "stroke-width");
    let segments = subpaths(marks.attribute("d").unwrap());
    assert_eq!(segments.len(), 8, "two marks per corner");
    for seg in &segments {
        assert_eq!(seg.len(), 2);
        let (a, b) = (seg[0], seg[1]);
        let on_vertical_edge = (a.0 - b.0).abs() < TOL_MM && (a.0.abs() - half).abs() < TOL_MM;
        let on_horizontal_edge = (a.1 - b.1).abs() < TOL_MM && (a.1.abs() - half).abs() < TOL_MM;
        assert!(
            on_vertical_edge || on_horizontal_edge,
            "mark {seg:?} is not on an edge line"
        );
        let outside = |(x, y): (f64, f64)| x.abs().max(y.abs()) > half + stroke;
        assert!(outside(a) && outside(b), "mark {seg:?} touches the marker");
        let mark_box = Bbox::of_points([a, b]);
        assert!(mark_box.shifted(origin).inside(&page));
    }
    text
}

#[test]
fn small_marker_17_measures_as_formats_says() {
    let svg = check_marker(
        &["marker", "17", "--type", "small"],
        17,
        SMALL,
        "small",
        "marker-17-small.svg",
    );
    // 17 = 0b0000_0001_0001: cells (0,0), (2,1), (3,2).
    assert_eq!(svg.matches("class=\"cell\"").count(), 3);
}

#[test]
fn large_marker_measures_as_formats_says() {
    check_marker(
        &["marker", "4095", "--type", "large"],
        4095,
        LARGE,
        "large",
        "marker-4095-large.svg",
    );
    check_marker(
        &["marker", "0", "--type", "large", "-o", "zero.svg"],
        0,
        LARGE,
        "large",
        "zero.svg",
    );
}

#[test]
fn custom_grid_5_types_measure_as_given() {
    let custom = Shape {
        edge_mm: 200.0,
        frame_mm: 12.0,
        grid: 5,
        cell_mm: 12.0,
    };
    check_marker(
        &[
            "marker",
            "300",
            "--edge-mm",
            "200",
            "--frame-mm",
            "12",
            "--cell-mm",
            "12",
            "--grid",
            "5",
        ],
        300,
        custom,
        "custom",
        "marker-300-custom.svg",
    );
    // Starting from a standard type and overriding its grid.
    let small5 = Shape { grid: 5, ..SMALL };
    check_marker(
        &["marker", "2097151", "--type", "small", "--grid", "5"],
        (1 << 21) - 1,
        small5,
        "custom",
        "marker-2097151-custom.svg",
    );
}

#[test]
fn dash_writes_the_svg_to_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let out = retroloc_ok(dir.path(), &["marker", "5", "--type", "small", "-o", "-"]);
    let doc = roxmltree::Document::parse(&out).unwrap();
    let (w_mm, _) = page_size_mm(doc.root_element());
    assert!(w_mm > 160.0);
    let tile = by_class(doc.root_element(), "marker-tile").next().unwrap();
    assert_eq!(tile.attribute("data-id"), Some("5"));
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no file written"
    );
}

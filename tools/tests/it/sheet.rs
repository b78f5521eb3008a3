//! `retroloc marker-sheet`: every marker of a map once, labelled with ID,
//! type, floor and place, inside the printer margins, never overlapping.

use std::collections::BTreeMap;
use std::path::Path;

use crate::support::{
    Bbox, by_class, num, page_size_mm, retroloc_fails, retroloc_ok, subpaths, text_bbox, translate,
};

/// What a label must say about one marker of the test map.
struct Expected {
    type_name: &'static str,
    edge_mm: f64,
    floor: &'static str,
    place: String,
    mounting: &'static str,
}

/// The test map: two floors, three types (one of grid 5), turned and wall
/// markers; and what each label must say.
fn test_map() -> (String, BTreeMap<u64, Expected>) {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    // (id, type, floor index, position, rotation, mounting words)
    type Row = (u64, &'static str, usize, [f64; 3], [f64; 4], &'static str);
    let markers: Vec<Row> = vec![
        (
            17,
            "small",
            0,
            [0.52, 0.30, 2.70],
            [0.0, 1.0, 0.0, 0.0],
            "ceiling, face down",
        ),
        (
            42,
            "small",
            0,
            [1.5, -0.25, 2.7],
            [0.0, s, s, 0.0],
            "ceiling, face down, yaw 90.0°",
        ),
        (
            99,
            "small",
            0,
            [3.0, 1.0, 2.7],
            [0.0, 1.0, 0.0, 0.0],
            "ceiling, face down",
        ),
        (
            300,
            "large",
            0,
            [4.0, 2.0, 3.1],
            [0.0, 1.0, 0.0, 0.0],
            "ceiling, face down",
        ),
        (
            1000,
            "five",
            1,
            [1.0, 2.0, 2.5],
            [0.0, 1.0, 0.0, 0.0],
            "ceiling, face down",
        ),
        (
            777,
            "small",
            1,
            [0.0, -1.25, 1.5],
            [0.0, 0.0, s, s],
            "wall, facing 90.0°",
        ),
        (
            2000,
            "small",
            1,
            [2.0, 2.0, 2.4],
            [0.0, 1.0, 0.0, 0.0],
            "ceiling, face down",
        ),
    ];
    let floors = [("1F", "First floor"), ("2F", "")];
    let mut expected = BTreeMap::new();
    let mut floor_markers = [Vec::new(), Vec::new()];
    for (id, t, fi, p, q, mounting) in markers {
        floor_markers[fi].push(serde_json::json!({
            "id": id, "type": t, "position_m": p, "rotation_wxyz": q}));
        let edge_mm = match t {
            "small" => 160.0,
            "large" => 280.0,
            _ => 120.0,
        };
        expected.insert(
            id,
            Expected {
                type_name: t,
                edge_mm,
                floor: floors[fi].0,
                place: format!("x {:.3} y {:.3} z {:.3} m", p[0], p[1], p[2]),
                mounting,
            },
        );
    }
    let map = serde_json::json!({
        "building": "sheet-test",
        "name": "Sheet test",
        "marker_types": {
            "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
            "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02},
            "five": {"edge_m": 0.12, "frame_m": 0.008, "grid": 5, "cell_m": 0.008}
        },
        "floors": [
            {"id": "1F", "name": "First floor", "ordinal": 0, "elevation_m": 0.0,
             "markers": floor_markers[0]},
            {"id": "2F", "ordinal": 1, "elevation_m": 3.5, "markers": floor_markers[1]}
        ]
    });
    (map.to_string(), expected)
}

/// Reads every page, checks it, and returns per marker ID the label text
/// found for it.
fn check_pages(
    dir: &Path,
    files: &[&str],
    paper_mm: (f64, f64),
    margin_mm: f64,
) -> BTreeMap<u64, String> {
    let mut labels: BTreeMap<u64, String> = BTreeMap::new();
    for file in files {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        let doc = roxmltree::Document::parse(&text).unwrap();
        let root = doc.root_element();
        assert_eq!(
            page_size_mm(root),
            paper_mm,
            "{file} is not of true paper size"
        );
        let printable = Bbox {
            left: margin_mm,
            top: margin_mm,
            right: paper_mm.0 - margin_mm,
            bottom: paper_mm.1 - margin_mm,
        };
        let header = by_class(root, "page-header").next().expect("a page header");
        for t in header.children().filter(|n| n.has_tag_name("text")) {
            assert!(
                text_bbox(t, None).inside(&printable),
                "{file}: header text off the margins"
            );
        }
        let mut boxes: Vec<(u64, Bbox)> = Vec::new();
        for tile in by_class(root, "marker-tile") {
            let id: u64 = tile.attribute("data-id").unwrap().parse().unwrap();
            let origin = translate(tile);
            let marker = tile
                .descendants()
                .find(|n| n.attribute("class") == Some("marker"))
                .unwrap();
            let half = num(marker, "data-edge-mm") / 2.0;
            let frame = by_class(tile, "frame").next().unwrap();
            let outer = &subpaths(frame.attribute("d").unwrap())[0];
            let mut b = Bbox::of_points(outer.iter().copied());
            assert!(
                (b.right - b.left - 2.0 * half).abs() < 1e-3,
                "frame of {id}"
            );
            let marks = by_class(tile, "crop-marks").next().unwrap();
            for seg in subpaths(marks.attribute("d").unwrap()) {
                b = b.union(Bbox::of_points(seg));
            }
            let label = by_class(tile, "label").next().unwrap();
            let anchor = label.attribute("text-anchor");
            let mut words = Vec::new();
            let marker_box = Bbox {
                left: -half,
                top: -half,
                right: half,
                bottom: half,
            };
            for t in label.children().filter(|n| n.has_tag_name("text")) {
                let tb = text_bbox(t, anchor);
                assert!(!tb.overlaps(&marker_box), "label of {id} over its marker");
                b = b.union(tb);
                words.push(t.text().unwrap_or("").trim().to_string());
            }
            let b = b.shifted(origin);
            assert!(
                b.inside(&printable),
                "{file}: marker {id} crosses the margin: {b:?}"
            );
            for (other, ob) in &boxes {
                assert!(!b.overlaps(ob), "{file}: markers {id} and {other} overlap");
            }
            boxes.push((id, b));
            assert!(
                labels.insert(id, words.join("\n")).is_none(),
                "marker {id} twice"
            );
        }
    }
    labels
}

#[test]
fn every_marker_once_labelled_inside_the_margins() {
    let dir = tempfile::tempdir().unwrap();
    let (map, expected) = test_map();
    std::fs::write(dir.path().join("map.json"), map).unwrap();
    let out = retroloc_ok(
        dir.path(),
        &[
            "marker-sheet",
            "--map",
            "map.json",
            "--paper",
            "a3",
            "-o",
            "sheet.svg",
        ],
    );
    let files: Vec<&str> = out.lines().collect();
    assert!(
        files.len() >= 2,
        "seven markers of up to 28 cm need several A3 pages"
    );
    for (i, f) in files.iter().enumerate() {
        assert_eq!(*f, format!("sheet-{}.svg", i + 1));
    }
    assert!(!dir.path().join("sheet.svg").exists());
    let labels = check_pages(dir.path(), &files, (297.0, 420.0), 5.0);
    assert_eq!(
        labels.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>()
    );
    for (id, e) in &expected {
        let label = &labels[id];
        let title = format!("ID {id} · {} · {} mm", e.type_name, e.edge_mm);
        for needle in [
            title.as_str(),
            &format!("floor {}", e.floor),
            &e.place,
            e.mounting,
        ] {
            assert!(
                label.contains(needle),
                "label of {id} lacks {needle:?}:\n{label}"
            );
        }
    }
    assert!(labels[&17].contains("floor 1F · First floor"));
}

#[test]
fn one_page_goes_to_the_output_itself_and_margins_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let (map, _) = test_map();
    let mut v: serde_json::Value = serde_json::from_str(&map).unwrap();
    // Only the small grid-5 marker of 12 cm.
    v["floors"][0]["markers"] = serde_json::json!([]);
    v["floors"][1]["markers"] = serde_json::json!([v["floors"][1]["markers"][0].clone()]);
    std::fs::write(dir.path().join("map.json"), v.to_string()).unwrap();
    let out = retroloc_ok(
        dir.path(),
        &[
            "marker-sheet",
            "--map",
            "map.json",
            "--margin-mm",
            "12",
            "-o",
            "one.svg",
        ],
    );
    assert_eq!(out, "one.svg\n");
    let labels = check_pages(dir.path(), &["one.svg"], (210.0, 297.0), 12.0);
    assert_eq!(labels.len(), 1);
    assert!(labels[&1000].contains("ID 1000 · five · 120 mm"));
}

#[test]
fn a_large_marker_does_not_fit_a4() {
    let dir = tempfile::tempdir().unwrap();
    let (map, _) = test_map();
    std::fs::write(dir.path().join("map.json"), map).unwrap();
    retroloc_fails(
        dir.path(),
        &["marker-sheet", "--map", "map.json", "--paper", "a4"],
        &["map.json", "marker 300", "large", "does not fit a4"],
    );
}

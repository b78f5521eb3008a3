//! `retroloc ids`: chosen sets checked by brute force over every pair and
//! rotation, the shortfall of grid 4 at distance 3, and `--check` of a map.

use retroloc_core::CellGrid;

use crate::support::{retroloc, retroloc_ok};

/// The cells of `id` as rows of booleans.
fn cells(grid: u32, id: u64) -> Vec<Vec<bool>> {
    let g = CellGrid::encode(grid, id).unwrap();
    (0..grid)
        .map(|r| (0..grid).map(|c| g.get(r, c)).collect())
        .collect()
}

/// The picture turned a quarter clockwise: the top-left cell goes top-right.
fn turned(a: &[Vec<bool>]) -> Vec<Vec<bool>> {
    let n = a.len();
    (0..n)
        .map(|r| (0..n).map(|c| a[n - 1 - c][r]).collect())
        .collect()
}

/// Fewest differing cells between `a` and `b` in any of b's rotations.
fn distance(a: &[Vec<bool>], b: &[Vec<bool>]) -> usize {
    let mut b = b.to_vec();
    let mut best = usize::MAX;
    for _ in 0..4 {
        let d = a
            .iter()
            .flatten()
            .zip(b.iter().flatten())
            .filter(|(x, y)| x != y)
            .count();
        best = best.min(d);
        b = turned(&b);
    }
    best
}

#[track_caller]
fn check_far_apart(grid: u32, ids: &[u64], min_distance: usize) {
    let mut sorted = ids.to_vec();
    sorted.dedup();
    assert_eq!(sorted.len(), ids.len(), "IDs repeat");
    let grids: Vec<_> = ids.iter().map(|&id| cells(grid, id)).collect();
    for i in 0..grids.len() {
        for j in 0..i {
            let d = distance(&grids[i], &grids[j]);
            assert!(
                d >= min_distance,
                "IDs {} and {} are {d} apart",
                ids[i],
                ids[j]
            );
        }
    }
}

fn parse_lines(out: &str) -> Vec<u64> {
    out.lines().map(|l| l.parse().unwrap()).collect()
}

#[test]
fn chosen_ids_are_far_apart_by_brute_force() {
    let dir = tempfile::tempdir().unwrap();
    for (grid, count, d) in [(4, 200, 3), (4, 15, 5), (5, 150, 4), (3, 4, 2)] {
        let out = retroloc_ok(
            dir.path(),
            &[
                "ids",
                "--grid",
                &grid.to_string(),
                "--count",
                &count.to_string(),
                "--min-distance",
                &d.to_string(),
            ],
        );
        let ids = parse_lines(&out);
        assert_eq!(ids.len(), count, "grid {grid} distance {d}");
        check_far_apart(grid, &ids, d);
    }
}

#[test]
fn json_output_carries_the_set() {
    let dir = tempfile::tempdir().unwrap();
    let out = retroloc_ok(dir.path(), &["ids", "--count", "50", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["grid"], 4);
    assert_eq!(v["min_distance"], 3);
    assert_eq!(v["count"], 50);
    let ids: Vec<u64> = serde_json::from_value(v["ids"].clone()).unwrap();
    assert_eq!(ids.len(), 50);
    check_far_apart(4, &ids, 3);
}

#[test]
fn grid_4_cannot_hold_300_at_distance_3() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "ids",
        "--grid",
        "4",
        "--count",
        "300",
        "--min-distance",
        "3",
    ];
    let out = retroloc(dir.path(), &args);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "nothing printed on failure");
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    for needle in [
        "found only",
        "256",
        "--count",
        "--min-distance 2",
        "--grid 5",
        "--best-effort",
    ] {
        assert!(err.contains(needle), "{needle:?} missing from: {err}");
    }

    let mut best = args.to_vec();
    best.push("--best-effort");
    let out = retroloc(dir.path(), &best);
    assert!(out.status.success());
    let ids = parse_lines(&String::from_utf8(out.stdout).unwrap());
    assert!(
        ids.len() < 300 && ids.len() <= 256 && ids.len() >= 200,
        "{}",
        ids.len()
    );
    check_far_apart(4, &ids, 3);
    let warn = String::from_utf8(out.stderr).unwrap();
    assert!(warn.starts_with("warning: found only"), "{warn}");
    assert!(warn.contains(&ids.len().to_string()), "{warn}");
}

/// A map with two floors; `ids` are on the first, grid-5 marker 9 on the second.
fn map_with(ids: &[u64]) -> String {
    let markers: Vec<serde_json::Value> = ids
        .iter()
        .enumerate()
        .map(|(i, &id)| {
            serde_json::json!({"id": id, "type": "small",
                "position_m": [i as f64, 0.0, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]})
        })
        .collect();
    serde_json::json!({
        "building": "test",
        "marker_types": {
            "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
            "five": {"edge_m": 0.2, "frame_m": 0.01, "grid": 5, "cell_m": 0.01}
        },
        "floors": [
            {"id": "1F", "ordinal": 0, "elevation_m": 0.0, "markers": markers},
            {"id": "2F", "ordinal": 1, "elevation_m": 3.0, "markers": [
                {"id": 9, "type": "five", "position_m": [0, 0, 2.7],
                 "rotation_wxyz": [0, 1, 0, 0]}]}
        ]
    })
    .to_string()
}

#[test]
fn check_reports_the_closest_pair_and_warns() {
    let dir = tempfile::tempdir().unwrap();
    // 17 and 16 differ in one cell, (3, 2); 4095 is far from both.
    std::fs::write(dir.path().join("map.json"), map_with(&[4095, 17, 16])).unwrap();
    let out = retroloc(dir.path(), &["ids", "--check", "map.json"]);
    assert!(out.status.success(), "a warning is not a failure");
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout,
        "grid 4: 3 markers, minimum distance 1 (IDs 16 and 17)\ngrid 5: 1 marker, no pairs\n"
    );
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.starts_with("warning: map.json: grid 4: IDs 16 and 17"),
        "{stderr}"
    );

    let json = retroloc_ok(dir.path(), &["ids", "--check", "map.json", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v[0]["grid"], 4);
    assert_eq!(v[0]["markers"], 3);
    assert_eq!(v[0]["min_distance"], 1);
    assert_eq!(v[0]["closest_pair"], serde_json::json!([16, 17]));
    assert_eq!(v[1]["min_distance"], serde_json::Value::Null);
}

#[test]
fn check_of_chosen_ids_is_quiet() {
    let dir = tempfile::tempdir().unwrap();
    let ids = parse_lines(&retroloc_ok(dir.path(), &["ids", "--count", "40"]));
    std::fs::write(dir.path().join("map.json"), map_with(&ids)).unwrap();
    let out = retroloc(dir.path(), &["ids", "--check", "map.json"]);
    assert!(out.status.success());
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        stdout.starts_with("grid 4: 40 markers, minimum distance 3 "),
        "{stdout}"
    );
}

//! What changed between two versions of a building's map (the server's
//! `GET /v1/buildings/{building}/maps/{from}/diff/{to}`, docs/PROTOCOL.md):
//! markers added, removed, moved, given another type or another floor;
//! floors, zones and marker types added, removed or changed. A pure
//! function of two [`MapFile`]s.
//!
//! Markers are matched by ID (unique in a building), floors by ID, zones by
//! floor and ID, marker types by name. A marker *moved* when its
//! `position_m` (as written, in its floor's frame; floors share `x`, `y`)
//! changed by more than [`MOVE_THRESHOLD_M`] or its rotation by more than
//! [`ROTATION_THRESHOLD_DEG`]: below that, the numbers differ by what a
//! survey tool's rounding leaves, not by a marker that was moved.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

use crate::map::{FloorFile, MapFile, MarkerFile, ZoneFile};

/// A marker whose position changed by less than this (metres) did not
/// move: 0.1 mm.
pub const MOVE_THRESHOLD_M: f64 = 1e-4;

/// A marker whose rotation changed by less than this (degrees) did not
/// turn: 0.01°.
pub const ROTATION_THRESHOLD_DEG: f64 = 0.01;

/// A marker as the diff names it (added or removed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DiffMarker {
    /// Marker ID.
    pub id: u64,
    /// Its floor's ID.
    pub floor: String,
    /// Its marker type's name.
    #[serde(rename = "type")]
    pub marker_type: String,
    /// Position of M's origin in F, metres.
    pub position_m: [f64; 3],
    /// Rotation of M in F, `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
}

/// A marker that moved or turned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerMoved {
    /// Marker ID.
    pub id: u64,
    /// Its floor's ID in the newer version.
    pub floor: String,
    /// Its position in the older version, metres.
    pub from_m: [f64; 3],
    /// Its position in the newer version, metres.
    pub to_m: [f64; 3],
    /// How far it moved, metres (to the micrometre).
    pub distance_m: f64,
    /// How far it turned, degrees: the angle of the rotation from the old
    /// orientation to the new (to 1e-6°).
    pub rotation_deg: f64,
}

/// A marker that changed from one value to another (its type, its floor).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MarkerChanged {
    /// Marker ID.
    pub id: u64,
    /// The older value (a marker type's name, a floor's ID).
    pub from: String,
    /// The newer value.
    pub to: String,
}

/// A floor as the diff names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DiffFloor {
    /// Floor ID.
    pub id: String,
    /// Human name.
    pub name: String,
    /// IMDF ordinal.
    pub ordinal: i32,
    /// Elevation of the floor frame's origin, metres.
    pub elevation_m: f64,
}

/// A floor whose name, ordinal or elevation changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FloorChanged {
    /// Floor ID.
    pub id: String,
    /// The floor in the older version.
    pub from: DiffFloor,
    /// The floor in the newer version.
    pub to: DiffFloor,
}

/// A zone as the diff names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DiffZone {
    /// Its floor's ID.
    pub floor: String,
    /// Zone ID (unique within its floor).
    pub id: String,
    /// Human name.
    pub name: String,
    /// Polygon vertices in the floor's x, y, metres.
    pub polygon_m: Vec<[f64; 2]>,
}

/// A zone whose name or polygon changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ZoneChanged {
    /// Its floor's ID.
    pub floor: String,
    /// Zone ID.
    pub id: String,
    /// The zone in the older version.
    pub from: DiffZone,
    /// The zone in the newer version.
    pub to: DiffZone,
}

/// What changed from one map to another. Every list is empty when nothing
/// of its kind changed; markers are in ID order, floors and zones in the
/// order of the map that holds them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MapDiff {
    /// Markers only in the newer version.
    pub markers_added: Vec<DiffMarker>,
    /// Markers only in the older version.
    pub markers_removed: Vec<DiffMarker>,
    /// Markers of both that moved more than 0.1 mm or turned more than
    /// 0.01°.
    pub markers_moved: Vec<MarkerMoved>,
    /// Markers of both whose marker type changed (by name).
    pub markers_type_changed: Vec<MarkerChanged>,
    /// Markers of both that are on another floor.
    pub markers_floor_changed: Vec<MarkerChanged>,
    /// Markers of both with none of those changes.
    pub markers_unchanged: usize,
    /// Floors only in the newer version.
    pub floors_added: Vec<DiffFloor>,
    /// Floors only in the older version.
    pub floors_removed: Vec<DiffFloor>,
    /// Floors of both whose name, ordinal or elevation changed.
    pub floors_changed: Vec<FloorChanged>,
    /// Zones only in the newer version (by floor and zone ID; the zones of
    /// an added floor too).
    pub zones_added: Vec<DiffZone>,
    /// Zones only in the older version (the zones of a removed floor too).
    pub zones_removed: Vec<DiffZone>,
    /// Zones of both whose name or polygon changed.
    pub zones_changed: Vec<ZoneChanged>,
    /// Marker types only in the newer version, by name.
    pub marker_types_added: Vec<String>,
    /// Marker types only in the older version.
    pub marker_types_removed: Vec<String>,
    /// Marker types of both whose shape (edge, frame, grid, cell) changed:
    /// every marker of such a type looks different to the detector.
    pub marker_types_changed: Vec<String>,
}

impl MapDiff {
    /// Whether the two maps hold the same markers, floors, zones and
    /// marker types (up to the thresholds).
    pub fn is_empty(&self) -> bool {
        self.markers_added.is_empty()
            && self.markers_removed.is_empty()
            && self.markers_moved.is_empty()
            && self.markers_type_changed.is_empty()
            && self.markers_floor_changed.is_empty()
            && self.floors_added.is_empty()
            && self.floors_removed.is_empty()
            && self.floors_changed.is_empty()
            && self.zones_added.is_empty()
            && self.zones_removed.is_empty()
            && self.zones_changed.is_empty()
            && self.marker_types_added.is_empty()
            && self.marker_types_removed.is_empty()
            && self.marker_types_changed.is_empty()
    }
}

/// `v` to the nearest `1 / per_unit` (dividing by an exact power of ten
/// gives the double nearest the decimal).
fn round(v: f64, per_unit: f64) -> f64 {
    (v * per_unit).round() / per_unit
}

fn diff_marker(floor: &str, m: &MarkerFile) -> DiffMarker {
    DiffMarker {
        id: m.id,
        floor: floor.to_string(),
        marker_type: m.marker_type.clone(),
        position_m: m.position_m,
        rotation_wxyz: m.rotation_wxyz,
    }
}

fn diff_floor(f: &FloorFile) -> DiffFloor {
    DiffFloor {
        id: f.id.clone(),
        name: f.name.clone(),
        ordinal: f.ordinal,
        elevation_m: f.elevation_m,
    }
}

fn diff_zone(floor: &str, z: &ZoneFile) -> DiffZone {
    DiffZone {
        floor: floor.to_string(),
        id: z.id.clone(),
        name: z.name.clone(),
        polygon_m: z.polygon_m.clone(),
    }
}

/// The angle between two orientations, degrees: `2 atan2(|v|, |w|)` of the
/// rotation from `a` to `b` (`conj(a) b`, both normalised), which keeps
/// its precision for small angles where `acos` of a dot product loses it.
pub fn rotation_angle_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let unit = |q: [f64; 4]| {
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if n > 0.0 { q.map(|v| v / n) } else { q }
    };
    let ([aw, ax, ay, az], [bw, bx, by, bz]) = (unit(a), unit(b));
    // conj(a) * b
    let w = aw * bw + ax * bx + ay * by + az * bz;
    let x = aw * bx - ax * bw - ay * bz + az * by;
    let y = aw * by + ax * bz - ay * bw - az * bx;
    let z = aw * bz - ax * by + ay * bx - az * bw;
    let v = (x * x + y * y + z * z).sqrt();
    (2.0 * v.atan2(w.abs())).to_degrees()
}

/// Every marker of a map by ID, with its floor's ID.
fn markers_by_id(map: &MapFile) -> BTreeMap<u64, (&str, &MarkerFile)> {
    map.floors
        .iter()
        .flat_map(|f| f.markers.iter().map(move |m| (m.id, (f.id.as_str(), m))))
        .collect()
}

/// What changed from `from` to `to`.
pub fn diff_maps(from: &MapFile, to: &MapFile) -> MapDiff {
    let mut d = MapDiff::default();
    let (old, new) = (markers_by_id(from), markers_by_id(to));
    for (id, (floor, m)) in &new {
        let Some((old_floor, o)) = old.get(id) else {
            d.markers_added.push(diff_marker(floor, m));
            continue;
        };
        let mut changed = false;
        let p = (0..3).map(|i| (m.position_m[i] - o.position_m[i]).powi(2));
        let distance_m = p.sum::<f64>().sqrt();
        let rotation_deg = rotation_angle_deg(o.rotation_wxyz, m.rotation_wxyz);
        if distance_m > MOVE_THRESHOLD_M || rotation_deg > ROTATION_THRESHOLD_DEG {
            d.markers_moved.push(MarkerMoved {
                id: *id,
                floor: floor.to_string(),
                from_m: o.position_m,
                to_m: m.position_m,
                distance_m: round(distance_m, 1e6),
                rotation_deg: round(rotation_deg, 1e6),
            });
            changed = true;
        }
        if o.marker_type != m.marker_type {
            d.markers_type_changed.push(MarkerChanged {
                id: *id,
                from: o.marker_type.clone(),
                to: m.marker_type.clone(),
            });
            changed = true;
        }
        if old_floor != floor {
            d.markers_floor_changed.push(MarkerChanged {
                id: *id,
                from: old_floor.to_string(),
                to: floor.to_string(),
            });
            changed = true;
        }
        if !changed {
            d.markers_unchanged += 1;
        }
    }
    d.markers_removed = old
        .iter()
        .filter(|(id, _)| !new.contains_key(id))
        .map(|(_, (floor, m))| diff_marker(floor, m))
        .collect();

    let old_floors: HashMap<&str, &FloorFile> =
        from.floors.iter().map(|f| (f.id.as_str(), f)).collect();
    let new_floors: HashMap<&str, &FloorFile> =
        to.floors.iter().map(|f| (f.id.as_str(), f)).collect();
    for f in &to.floors {
        match old_floors.get(f.id.as_str()) {
            None => d.floors_added.push(diff_floor(f)),
            Some(o) => {
                let (a, b) = (diff_floor(o), diff_floor(f));
                if a != b {
                    d.floors_changed.push(FloorChanged {
                        id: f.id.clone(),
                        from: a,
                        to: b,
                    });
                }
            }
        }
    }
    d.floors_removed = from
        .floors
        .iter()
        .filter(|f| !new_floors.contains_key(f.id.as_str()))
        .map(diff_floor)
        .collect();

    let zones_of = |map: &MapFile| -> HashMap<(String, String), DiffZone> {
        map.floors
            .iter()
            .flat_map(|f| f.zones.iter().map(move |z| diff_zone(&f.id, z)))
            .map(|z| ((z.floor.clone(), z.id.clone()), z))
            .collect()
    };
    let (old_zones, new_zones) = (zones_of(from), zones_of(to));
    for f in &to.floors {
        for z in &f.zones {
            let b = diff_zone(&f.id, z);
            match old_zones.get(&(f.id.clone(), z.id.clone())) {
                None => d.zones_added.push(b),
                Some(a) if *a != b => d.zones_changed.push(ZoneChanged {
                    floor: f.id.clone(),
                    id: z.id.clone(),
                    from: a.clone(),
                    to: b,
                }),
                Some(_) => {}
            }
        }
    }
    for f in &from.floors {
        for z in &f.zones {
            if !new_zones.contains_key(&(f.id.clone(), z.id.clone())) {
                d.zones_removed.push(diff_zone(&f.id, z));
            }
        }
    }

    for (name, t) in &to.marker_types {
        match from.marker_types.get(name) {
            None => d.marker_types_added.push(name.clone()),
            Some(o) if o != t => d.marker_types_changed.push(name.clone()),
            Some(_) => {}
        }
    }
    d.marker_types_removed = from
        .marker_types
        .keys()
        .filter(|name| !to.marker_types.contains_key(*name))
        .cloned()
        .collect();
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: &str = r#"{
  "building": "demo-hall",
  "marker_types": {
    "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
    "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02}
  },
  "floors": [
    {"id": "1F", "ordinal": 0, "elevation_m": 0.0,
     "markers": [
       {"id": 17, "type": "small", "position_m": [0.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]},
       {"id": 42, "type": "small", "position_m": [1.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]},
       {"id": 45, "type": "small", "position_m": [2.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}
     ],
     "zones": [{"id": "r1", "polygon_m": [[0, 0], [4, 0], [4, 3]]},
               {"id": "r2", "polygon_m": [[0, 0], [1, 0], [1, 1]]}]},
    {"id": "2F", "ordinal": 1, "elevation_m": 3.0,
     "markers": [
       {"id": 99, "type": "large", "position_m": [0.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}
     ]}
  ]
}"#;

    fn map() -> MapFile {
        let m: MapFile = serde_json::from_str(MAP).unwrap();
        m.compile().unwrap();
        m
    }

    fn marker(m: &mut MapFile, id: u64) -> &mut MarkerFile {
        m.floors
            .iter_mut()
            .flat_map(|f| f.markers.iter_mut())
            .find(|mk| mk.id == id)
            .unwrap()
    }

    #[test]
    fn the_same_map_has_no_changes() {
        let d = diff_maps(&map(), &map());
        assert!(d.is_empty(), "{d:?}");
        assert_eq!(d.markers_unchanged, 4);
    }

    #[test]
    fn moves_above_the_thresholds_are_reported_with_their_size() {
        let (a, mut b) = (map(), map());
        marker(&mut b, 17).position_m[0] += 0.05;
        // Below 0.1 mm and 0.01°: the same marker.
        marker(&mut b, 42).position_m[1] += 0.00005;
        let turn = |deg: f64| {
            // Half a turn about x, then `deg` about z (the floor's up).
            let h = (deg.to_radians() / 2.0).sin_cos();
            [0.0, h.1, h.0, 0.0]
        };
        marker(&mut b, 42).rotation_wxyz = turn(0.005);
        marker(&mut b, 45).rotation_wxyz = turn(2.0);
        let d = diff_maps(&a, &b);
        assert_eq!(d.markers_moved.len(), 2, "{:?}", d.markers_moved);
        let m17 = &d.markers_moved[0];
        assert_eq!((m17.id, m17.floor.as_str()), (17, "1F"));
        assert_eq!((m17.distance_m, m17.rotation_deg), (0.05, 0.0));
        assert_eq!((m17.from_m[0], m17.to_m[0]), (0.5, 0.55));
        let m45 = &d.markers_moved[1];
        assert_eq!(m45.id, 45);
        assert!((m45.rotation_deg - 2.0).abs() < 1e-6, "{m45:?}");
        assert_eq!(m45.distance_m, 0.0);
        assert_eq!(d.markers_unchanged, 2);
    }

    #[test]
    fn small_rotations_keep_their_precision() {
        let q = [0.0, 1.0, 0.0, 0.0];
        let h = (0.02f64.to_radians() / 2.0).sin_cos();
        let angle = rotation_angle_deg(q, [0.0, h.1, h.0, 0.0]);
        assert!((angle - 0.02).abs() < 1e-9, "{angle}");
        // q and -q are the same orientation.
        assert!(rotation_angle_deg(q, [0.0, -1.0, 0.0, 0.0]) < 1e-9);
        // A quarter turn.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((rotation_angle_deg([1.0, 0.0, 0.0, 0.0], [s, 0.0, 0.0, s]) - 90.0).abs() < 1e-9);
    }

    #[test]
    fn additions_removals_types_and_floors_are_named() {
        let (a, mut b) = (map(), map());
        // 45 goes, 7 comes, 42 becomes large, 99 moves to the first floor.
        b.floors[0].markers.retain(|m| m.id != 45);
        b.floors[0].markers.push(MarkerFile {
            id: 7,
            marker_type: "small".into(),
            position_m: [3.0, 3.0, 2.7],
            rotation_wxyz: [0.0, 1.0, 0.0, 0.0],
            uncertainty: None,
        });
        marker(&mut b, 42).marker_type = "large".into();
        let m99 = b.floors[1].markers.remove(0);
        b.floors[0].markers.push(m99);
        let d = diff_maps(&a, &b);
        assert_eq!(
            d.markers_added
                .iter()
                .map(|m| (m.id, m.floor.as_str()))
                .collect::<Vec<_>>(),
            [(7, "1F")]
        );
        assert_eq!(
            d.markers_removed.iter().map(|m| m.id).collect::<Vec<_>>(),
            [45]
        );
        assert_eq!(
            d.markers_type_changed,
            [MarkerChanged {
                id: 42,
                from: "small".into(),
                to: "large".into()
            }]
        );
        assert_eq!(
            d.markers_floor_changed,
            [MarkerChanged {
                id: 99,
                from: "2F".into(),
                to: "1F".into()
            }]
        );
        // Same position as written, on another floor: not a move.
        assert!(d.markers_moved.is_empty());
        assert_eq!(d.markers_unchanged, 1);
    }

    #[test]
    fn floors_zones_and_marker_types_are_compared() {
        let (a, mut b) = (map(), map());
        b.floors[1].elevation_m = 3.2;
        b.floors.push(FloorFile {
            id: "3F".into(),
            name: "Third".into(),
            ordinal: 2,
            elevation_m: 6.0,
            markers: vec![],
            zones: vec![ZoneFile {
                id: "attic".into(),
                name: String::new(),
                polygon_m: vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
            }],
        });
        b.floors[0].zones[0].polygon_m[2] = [4.0, 4.0];
        b.floors[0].zones.remove(1);
        b.marker_types.get_mut("large").unwrap().cell_m = 0.021;
        b.marker_types.remove("small");
        b.marker_types.insert(
            "tiny".into(),
            crate::map::MarkerTypeFile {
                edge_m: 0.1,
                frame_m: 0.01,
                grid: 4,
                cell_m: 0.01,
            },
        );
        let d = diff_maps(&a, &b);
        assert_eq!(
            d.floors_added.iter().map(|f| &f.id).collect::<Vec<_>>(),
            ["3F"]
        );
        assert!(d.floors_removed.is_empty());
        assert_eq!(d.floors_changed.len(), 1);
        assert_eq!(
            (
                d.floors_changed[0].from.elevation_m,
                d.floors_changed[0].to.elevation_m
            ),
            (3.0, 3.2)
        );
        assert_eq!(
            d.zones_added
                .iter()
                .map(|z| (z.floor.as_str(), z.id.as_str()))
                .collect::<Vec<_>>(),
            [("3F", "attic")]
        );
        assert_eq!(
            d.zones_removed
                .iter()
                .map(|z| (z.floor.as_str(), z.id.as_str()))
                .collect::<Vec<_>>(),
            [("1F", "r2")]
        );
        assert_eq!(d.zones_changed.len(), 1);
        assert_eq!(d.zones_changed[0].to.polygon_m[2], [4.0, 4.0]);
        assert_eq!(d.marker_types_added, ["tiny"]);
        assert_eq!(d.marker_types_removed, ["small"]);
        assert_eq!(d.marker_types_changed, ["large"]);
        // The reverse diff swaps additions and removals.
        let r = diff_maps(&b, &a);
        assert_eq!(
            r.floors_removed.iter().map(|f| &f.id).collect::<Vec<_>>(),
            ["3F"]
        );
        assert_eq!(r.zones_removed.len(), 1);
        assert_eq!(r.zones_added.len(), 1);
    }

    #[test]
    fn the_diff_is_written_with_the_documented_field_names() {
        let (a, mut b) = (map(), map());
        marker(&mut b, 17).position_m[0] += 0.05;
        let v = serde_json::to_value(diff_maps(&a, &b)).unwrap();
        assert_eq!(v["markers_moved"][0]["id"], 17);
        assert_eq!(v["markers_moved"][0]["distance_m"], 0.05);
        assert_eq!(v["markers_unchanged"], 3);
        let back: MapDiff = serde_json::from_value(v).unwrap();
        assert_eq!(back, diff_maps(&a, &b));
    }
}

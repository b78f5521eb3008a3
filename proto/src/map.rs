//! `map.json` (FORMATS.md §4): the file form, its whole validation with
//! errors that name the offending place, and compilation to
//! [`retroloc_core::BuildingMap`].

use std::collections::{BTreeMap, HashMap, HashSet};

use nalgebra::{Isometry3, Translation3};
use retroloc_core::geo::GeoAnchor;
use retroloc_core::map::{
    BuildingMap, Floor, MarkerUncertainty, NamedMarkerType, PlacedMarker, Zone, rotation_from_wxyz,
    wxyz_from_rotation,
};
use retroloc_core::{CellGrid, MarkerType};
use serde::{Deserialize, Serialize};

/// A marker type as written in the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerTypeFile {
    /// Outer edge, metres.
    pub edge_m: f64,
    /// Frame width, metres.
    pub frame_m: f64,
    /// Grid size N.
    #[serde(deserialize_with = "crate::whole::de")]
    pub grid: u32,
    /// Cell edge, metres.
    pub cell_m: f64,
}

/// A zone as written in the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneFile {
    /// Identifier.
    pub id: String,
    /// Human name.
    #[serde(default)]
    pub name: String,
    /// Polygon vertices in the floor's x, y, metres.
    pub polygon_m: Vec<[f64; 2]>,
}

/// A marker as written in the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerFile {
    /// Marker ID.
    #[serde(deserialize_with = "crate::whole::de")]
    pub id: u64,
    /// Name of its marker type.
    #[serde(rename = "type")]
    pub marker_type: String,
    /// Position of M's origin in F, metres.
    pub position_m: [f64; 3],
    /// Rotation of M in F, `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
    /// Extension: how well a survey measured the pose (`retroloc survey`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<UncertaintyFile>,
}

/// How well a survey measured a marker's pose (an extension of the map).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UncertaintyFile {
    /// One sigma of the position along the floor's x, y and z, metres.
    pub position_sigma_m: [f64; 3],
    /// One sigma of the rotation about its worst axis, degrees.
    pub rotation_sigma_deg: f64,
    /// Frame pairs whose reads of it the survey used.
    #[serde(deserialize_with = "crate::whole::de")]
    pub frames: u64,
}

/// A floor as written in the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FloorFile {
    /// Identifier.
    pub id: String,
    /// Human name.
    #[serde(default)]
    pub name: String,
    /// IMDF ordinal.
    #[serde(deserialize_with = "crate::whole::de")]
    pub ordinal: i32,
    /// Elevation of the floor frame's origin, metres.
    pub elevation_m: f64,
    /// The floor's markers.
    #[serde(default)]
    pub markers: Vec<MarkerFile>,
    /// The floor's zones.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub zones: Vec<ZoneFile>,
}

/// The whole map file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapFile {
    /// Building identifier, `[a-z0-9][a-z0-9_-]{0,63}`.
    pub building: String,
    /// Human name.
    #[serde(default)]
    pub name: String,
    /// Marker types by name (kept in name order).
    pub marker_types: BTreeMap<String, MarkerTypeFile>,
    /// Floors.
    pub floors: Vec<FloorFile>,
    /// Extension: where the floor frame sits on the Earth (FORMATS.md §4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<AnchorFile>,
}

/// The WGS84 anchor of a building's floor frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorFile {
    /// Latitude of the origin, degrees north (-90 to 90).
    pub latitude_deg: f64,
    /// Longitude of the origin, degrees east (-180 to 180).
    pub longitude_deg: f64,
    /// Ellipsoidal (WGS84) height of the origin, metres.
    #[serde(default)]
    pub height_m: f64,
    /// Bearing of the frame's `x` axis, degrees clockwise from true north.
    #[serde(default)]
    pub bearing_deg: f64,
}

impl AnchorFile {
    /// The anchor, or the field that breaks its rules.
    fn compile(&self) -> Result<GeoAnchor, MapError> {
        let checks = [
            ("latitude_deg", self.latitude_deg, 90.0),
            ("longitude_deg", self.longitude_deg, 180.0),
            ("height_m", self.height_m, 100_000.0),
            ("bearing_deg", self.bearing_deg, 360.0),
        ];
        for (field, value, limit) in checks {
            if !(value.is_finite() && value.abs() <= limit) {
                return fail(
                    format!("anchor.{field}"),
                    format!("must be a number from -{limit} to {limit}, not {value}"),
                );
            }
        }
        Ok(GeoAnchor {
            latitude_deg: self.latitude_deg,
            longitude_deg: self.longitude_deg,
            height_m: self.height_m,
            bearing_deg: self.bearing_deg,
        })
    }
}

/// A map refused whole: where, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}: {message}")]
pub struct MapError {
    /// The offending place, as `floors[0].markers[3].type`.
    pub path: String,
    /// What is wrong there.
    pub message: String,
}

fn fail<T>(path: impl Into<String>, message: impl Into<String>) -> Result<T, MapError> {
    Err(MapError {
        path: path.into(),
        message: message.into(),
    })
}

/// Parses, validates and compiles a map file.
pub fn parse_map(text: &str) -> Result<BuildingMap, MapError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let file: MapFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        MapError {
            path: if path == "." { "map".into() } else { path },
            message: e.inner().to_string(),
        }
    })?;
    file.compile()
}

/// Whether a building identifier matches `[a-z0-9][a-z0-9_-]{0,63}`.
pub fn is_valid_building_id(id: &str) -> bool {
    let b = id.as_bytes();
    let ok = |c: u8| c.is_ascii_lowercase() || c.is_ascii_digit();
    !b.is_empty()
        && b.len() <= 64
        && ok(b[0])
        && b[1..].iter().all(|&c| ok(c) || c == b'_' || c == b'-')
}

fn check_finite(path: &str, values: &[f64]) -> Result<(), MapError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        fail(path, "must be finite numbers")
    }
}

/// The farthest a coordinate of a building may be from its origin,
/// metres (a campus is a few kilometres; beyond this, arithmetic on the
/// coordinates loses the millimetres a fix is made of).
pub const MAX_COORDINATE_M: f64 = 100_000.0;

/// The most vertices a zone's polygon may have (its check is quadratic).
pub const MAX_POLYGON_VERTICES: usize = 4096;

fn check_coordinates(path: &str, values: &[f64]) -> Result<(), MapError> {
    check_finite(path, values)?;
    if values.iter().any(|v| v.abs() > MAX_COORDINATE_M) {
        return fail(
            path,
            format!("must be within {MAX_COORDINATE_M} m of the building's origin"),
        );
    }
    Ok(())
}

/// A marker's surveyed uncertainty: sigmas finite, not negative, and
/// below 100 m (beyond that the survey did not measure it).
fn check_uncertainty(path: &str, u: &UncertaintyFile) -> Result<MarkerUncertainty, MapError> {
    let sigmas = [
        u.position_sigma_m[0],
        u.position_sigma_m[1],
        u.position_sigma_m[2],
    ];
    check_finite(&format!("{path}.position_sigma_m"), &sigmas)?;
    if sigmas.iter().any(|&s| !(0.0..=100.0).contains(&s)) {
        return fail(
            format!("{path}.position_sigma_m"),
            "sigmas must lie between 0 and 100 m",
        );
    }
    if !(u.rotation_sigma_deg.is_finite() && (0.0..=180.0).contains(&u.rotation_sigma_deg)) {
        return fail(
            format!("{path}.rotation_sigma_deg"),
            "must lie between 0 and 180 degrees",
        );
    }
    Ok(MarkerUncertainty {
        position_sigma_m: u.position_sigma_m,
        rotation_sigma_rad: u.rotation_sigma_deg.to_radians(),
        frames: u.frames,
    })
}

/// Whether segments ab and cd properly cross or touch.
fn segments_intersect(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let orient = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    };
    let (d1, d2) = (orient(c, d, a), orient(c, d, b));
    let (d3, d4) = (orient(a, b, c), orient(a, b, d));
    ((d1 > 0.0) != (d2 > 0.0) && d1 != 0.0 && d2 != 0.0)
        && ((d3 > 0.0) != (d4 > 0.0) && d3 != 0.0 && d4 != 0.0)
}

fn validate_polygon(path: &str, poly: &[[f64; 2]]) -> Result<(), MapError> {
    if poly.len() < 3 {
        return fail(
            path,
            format!("a polygon needs at least 3 vertices, got {}", poly.len()),
        );
    }
    if poly.len() > MAX_POLYGON_VERTICES {
        return fail(
            path,
            format!(
                "a polygon may have at most {MAX_POLYGON_VERTICES} vertices, got {}",
                poly.len()
            ),
        );
    }
    for (i, p) in poly.iter().enumerate() {
        check_coordinates(&format!("{path}[{i}]"), p)?;
    }
    let n = poly.len();
    for i in 0..n {
        for j in i + 1..n {
            // Skip adjacent edges (they share a vertex).
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            if segments_intersect(poly[i], poly[(i + 1) % n], poly[j], poly[(j + 1) % n]) {
                return fail(
                    path,
                    format!("not a simple polygon: edge {i} crosses edge {j}"),
                );
            }
        }
    }
    Ok(())
}

impl MapFile {
    /// Validates every rule of FORMATS.md §4 and compiles the lookup.
    pub fn compile(&self) -> Result<BuildingMap, MapError> {
        if !is_valid_building_id(&self.building) {
            return fail(
                "building",
                format!(
                    "{:?} is not a valid identifier ([a-z0-9][a-z0-9_-]{{0,63}})",
                    self.building
                ),
            );
        }
        let mut marker_types = Vec::new();
        let mut type_index = HashMap::new();
        for (name, t) in &self.marker_types {
            let shape = MarkerType::new(t.edge_m, t.frame_m, t.grid, t.cell_m)
                .or_else(|e| fail(format!("marker_types.{name}"), e.to_string()))?;
            type_index.insert(name.as_str(), marker_types.len());
            marker_types.push(NamedMarkerType {
                name: name.clone(),
                shape,
            });
        }
        if self.floors.is_empty() {
            return fail("floors", "a building needs at least one floor");
        }
        let mut floors = Vec::new();
        let mut markers = Vec::new();
        let mut floor_ids = HashSet::new();
        let mut marker_ids: HashMap<u64, String> = HashMap::new();
        for (fi, f) in self.floors.iter().enumerate() {
            let fp = format!("floors[{fi}]");
            if f.id.is_empty() {
                return fail(format!("{fp}.id"), "must not be empty");
            }
            if !floor_ids.insert(f.id.as_str()) {
                return fail(format!("{fp}.id"), format!("duplicate floor id {:?}", f.id));
            }
            check_coordinates(&format!("{fp}.elevation_m"), &[f.elevation_m])?;
            let mut zones = Vec::new();
            let mut zone_ids = HashSet::new();
            for (zi, z) in f.zones.iter().enumerate() {
                let zp = format!("{fp}.zones[{zi}]");
                if !zone_ids.insert(z.id.as_str()) {
                    return fail(format!("{zp}.id"), format!("duplicate zone id {:?}", z.id));
                }
                validate_polygon(&format!("{zp}.polygon_m"), &z.polygon_m)?;
                zones.push(Zone {
                    id: z.id.clone(),
                    name: z.name.clone(),
                    polygon_m: z.polygon_m.clone(),
                });
            }
            for (mi, m) in f.markers.iter().enumerate() {
                let mp = format!("{fp}.markers[{mi}]");
                let Some(&ti) = type_index.get(m.marker_type.as_str()) else {
                    return fail(
                        format!("{mp}.type"),
                        format!("unknown marker type {:?}", m.marker_type),
                    );
                };
                let shape = marker_types[ti].shape;
                let cells = CellGrid::encode(shape.grid, m.id)
                    .or_else(|e| fail(format!("{mp}.id"), e.to_string()))?;
                if let Some(prev) = marker_ids.insert(m.id, mp.clone()) {
                    return fail(
                        format!("{mp}.id"),
                        format!("duplicate marker id {} (also at {prev})", m.id),
                    );
                }
                check_coordinates(&format!("{mp}.position_m"), &m.position_m)?;
                check_finite(&format!("{mp}.rotation_wxyz"), &m.rotation_wxyz)?;
                let norm = m.rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
                if (norm - 1.0).abs() > 1e-3 {
                    return fail(
                        format!("{mp}.rotation_wxyz"),
                        format!("not a unit quaternion (norm {norm:.6})"),
                    );
                }
                let [x, y, z] = m.position_m;
                markers.push(PlacedMarker {
                    id: m.id,
                    type_index: ti,
                    floor_index: fi,
                    floor_from_marker: Isometry3::from_parts(
                        Translation3::new(x, y, z),
                        rotation_from_wxyz(m.rotation_wxyz),
                    ),
                    cells,
                    uncertainty: m
                        .uncertainty
                        .as_ref()
                        .map(|u| check_uncertainty(&format!("{mp}.uncertainty"), u))
                        .transpose()?,
                });
            }
            floors.push(Floor {
                id: f.id.clone(),
                name: f.name.clone(),
                ordinal: f.ordinal,
                elevation_m: f.elevation_m,
                zones,
            });
        }
        let anchor = self.anchor.as_ref().map(AnchorFile::compile).transpose()?;
        let mut map = BuildingMap::new(
            self.building.clone(),
            self.name.clone(),
            marker_types,
            floors,
            markers,
        );
        map.anchor = anchor;
        Ok(map)
    }

    /// The file form of a compiled map (the inverse of [`MapFile::compile`]).
    pub fn from_map(map: &BuildingMap) -> Self {
        let marker_types = map
            .marker_types
            .iter()
            .map(|t| {
                (
                    t.name.clone(),
                    MarkerTypeFile {
                        edge_m: t.shape.edge_m,
                        frame_m: t.shape.frame_m,
                        grid: t.shape.grid,
                        cell_m: t.shape.cell_m,
                    },
                )
            })
            .collect();
        let floors = map
            .floors
            .iter()
            .enumerate()
            .map(|(fi, f)| FloorFile {
                id: f.id.clone(),
                name: f.name.clone(),
                ordinal: f.ordinal,
                elevation_m: f.elevation_m,
                markers: map
                    .markers
                    .iter()
                    .filter(|m| m.floor_index == fi)
                    .map(|m| {
                        let t = m.floor_from_marker.translation.vector;
                        MarkerFile {
                            id: m.id,
                            marker_type: map.marker_types[m.type_index].name.clone(),
                            position_m: [t.x, t.y, t.z],
                            rotation_wxyz: wxyz_from_rotation(&m.floor_from_marker.rotation),
                            uncertainty: m.uncertainty.map(|u| UncertaintyFile {
                                position_sigma_m: u.position_sigma_m,
                                rotation_sigma_deg: u.rotation_sigma_rad.to_degrees(),
                                frames: u.frames,
                            }),
                        }
                    })
                    .collect(),
                zones: f
                    .zones
                    .iter()
                    .map(|z| ZoneFile {
                        id: z.id.clone(),
                        name: z.name.clone(),
                        polygon_m: z.polygon_m.clone(),
                    })
                    .collect(),
            })
            .collect();
        MapFile {
            building: map.building.clone(),
            name: map.name.clone(),
            marker_types,
            floors,
            anchor: map.anchor.map(|a| AnchorFile {
                latitude_deg: a.latitude_deg,
                longitude_deg: a.longitude_deg,
                height_m: a.height_m,
                bearing_deg: a.bearing_deg,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{
  "building": "demo-hall",
  "name": "Demo hall",
  "marker_types": {
    "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
    "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02}
  },
  "floors": [
    {"id": "1F", "name": "First floor", "ordinal": 0, "elevation_m": 0.0,
     "markers": [
       {"id": 17, "type": "small",
        "position_m": [0.52, 0.30, 2.70],
        "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}
     ],
     "zones": [{"id": "r204", "name": "Room 204",
        "polygon_m": [[0, 0], [4, 0], [4, 3], [0, 3]]}]}
  ]
}"#;

    #[track_caller]
    fn check_error(edit: impl Fn(&mut serde_json::Value), expected: &str) {
        let mut v: serde_json::Value = serde_json::from_str(EXAMPLE).unwrap();
        edit(&mut v);
        let err = parse_map(&v.to_string()).unwrap_err().to_string();
        // Parse errors may add serde's " at line L column C".
        assert!(err.starts_with(expected), "{err}\n  expected: {expected}");
    }

    #[test]
    fn formats_example_compiles_and_round_trips() {
        let map = parse_map(EXAMPLE).unwrap();
        let m = map.marker(17).unwrap();
        assert_eq!(map.shape(m), &MarkerType::SMALL);
        assert_eq!(map.floor(m).id, "1F");
        assert!(map.floors[0].zones[0].contains(1.0, 1.0));
        let c = map.corners_floor(m);
        // Facing down: M's top-left (-e/2, +e/2) maps to floor (x - e/2, y - e/2).
        assert!((c[0].x - 0.44).abs() < 1e-12 && (c[0].y - 0.22).abs() < 1e-12);
        let again = MapFile::from_map(&map).compile().unwrap();
        assert_eq!(again, map);
    }

    #[test]
    fn a_surveyed_markers_uncertainty_reads_and_writes_back() {
        let mut v: serde_json::Value = serde_json::from_str(EXAMPLE).unwrap();
        v["floors"][0]["markers"][0]["uncertainty"] = serde_json::json!({
            "position_sigma_m": [0.0004, 0.0003, 0.0009], "rotation_sigma_deg": 0.03, "frames": 41});
        let map = parse_map(&v.to_string()).unwrap();
        let u = map.marker(17).unwrap().uncertainty.unwrap();
        assert_eq!(u.position_sigma_m, [0.0004, 0.0003, 0.0009]);
        assert!((u.rotation_sigma_rad.to_degrees() - 0.03).abs() < 1e-12);
        assert_eq!(u.frames, 41);
        let again = MapFile::from_map(&map).compile().unwrap();
        assert_eq!(again, map);
        check_error(
            |v| {
                v["floors"][0]["markers"][0]["uncertainty"] = serde_json::json!({
                    "position_sigma_m": [0.001, -1.0, 0.0], "rotation_sigma_deg": 0.1, "frames": 3})
            },
            "floors[0].markers[0].uncertainty.position_sigma_m: sigmas must lie between 0 and 100 m",
        );
    }

    #[test]
    fn errors_name_the_place() {
        check_error(
            |v| v["floors"][0]["markers"][0]["type"] = "tiny".into(),
            r#"floors[0].markers[0].type: unknown marker type "tiny""#,
        );
        check_error(
            |v| v["building"] = "Demo Hall".into(),
            r#"building: "Demo Hall" is not a valid identifier ([a-z0-9][a-z0-9_-]{0,63})"#,
        );
        check_error(
            |v| v["floors"][0]["markers"][0]["id"] = 5000.into(),
            "floors[0].markers[0].id: id 5000 does not fit a 4x4 grid (at most 4095)",
        );
        check_error(
            |v| v["floors"][0]["markers"][0]["rotation_wxyz"] = serde_json::json!([0, 2, 0, 0]),
            "floors[0].markers[0].rotation_wxyz: not a unit quaternion (norm 2.000000)",
        );
        check_error(
            |v| {
                let m = v["floors"][0]["markers"][0].clone();
                v["floors"][0]["markers"].as_array_mut().unwrap().push(m);
            },
            "floors[0].markers[1].id: duplicate marker id 17 (also at floors[0].markers[0])",
        );
        check_error(
            |v| v["marker_types"]["small"]["frame_m"] = 0.1.into(),
            "marker_types.small: invalid marker type: frame_m 0.1 leaves no room inside an edge of 0.16",
        );
        check_error(
            |v| {
                v["floors"][0]["zones"][0]["polygon_m"] =
                    serde_json::json!([[0, 0], [4, 3], [4, 0], [0, 3]])
            },
            "floors[0].zones[0].polygon_m: not a simple polygon: edge 0 crosses edge 2",
        );
        check_error(
            |v| v["floors"][0]["markers"][0]["position_m"] = serde_json::json!([0, 1]),
            "floors[0].markers[0].position_m: invalid length 2, expected an array of length 3",
        );
        check_error(
            |v| v["floors"] = serde_json::json!([]),
            "floors: a building needs at least one floor",
        );
    }

    #[test]
    fn absurd_coordinates_and_huge_polygons_are_refused() {
        check_error(
            |v| v["floors"][0]["markers"][0]["position_m"] = serde_json::json!([1e300, 0, 2.7]),
            "floors[0].markers[0].position_m: must be within 100000 m of the building's origin",
        );
        check_error(
            |v| v["floors"][0]["elevation_m"] = 1e308.into(),
            "floors[0].elevation_m: must be within 100000 m",
        );
        check_error(
            |v| {
                v["floors"][0]["zones"][0]["polygon_m"] =
                    serde_json::json!([[0, 0], [2e5, 0], [0, 1]])
            },
            "floors[0].zones[0].polygon_m[1]: must be within",
        );
        let circle: Vec<[f64; 2]> = (0..5000)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 5000.0;
                [a.cos(), a.sin()]
            })
            .collect();
        check_error(
            |v| v["floors"][0]["zones"][0]["polygon_m"] = serde_json::json!(circle),
            "floors[0].zones[0].polygon_m: a polygon may have at most 4096 vertices, got 5000",
        );
    }

    #[test]
    fn garbage_is_refused_with_a_place() {
        let e = parse_map("{").unwrap_err();
        assert!(e.message.contains("EOF"), "{e}");
        let e = parse_map("[]").unwrap_err();
        assert_eq!(e.path, "map");
    }
}

//! A building as GeoJSON (RFC 7946), for maps and GIS: each floor a
//! `level` (its IMDF `ordinal`), each zone a `unit`, each marker a
//! `fixture`, placed on the Earth by the map's anchor (FORMATS.md §4).
//! Positions are `[longitude, latitude]` in WGS84 degrees; every ring is
//! closed and its exterior turns counter-clockwise, as RFC 7946 asks.

use nalgebra::Point3;
use retroloc_core::BuildingMap;
use retroloc_core::geo::GeoAnchor;
use serde_json::{Value, json};

use crate::figures::round_decimals;

/// Decimals of a GeoJSON degree (1e-9: about 0.1 mm).
const DEGREE_DECIMALS: i32 = 9;
/// A level's outline reaches this far past its zones and markers, metres.
const LEVEL_MARGIN_M: f64 = 0.5;

/// The building as a GeoJSON `FeatureCollection`, or `None` when its map
/// has no anchor.
pub fn building_geojson(map: &BuildingMap) -> Option<Value> {
    let anchor = map.anchor?;
    let mut features = Vec::new();
    for (fi, floor) in map.floors.iter().enumerate() {
        let markers: Vec<_> = map.markers.iter().filter(|m| m.floor_index == fi).collect();
        // The floor's outline: the box around its zones and markers.
        let points = floor
            .zones
            .iter()
            .flat_map(|z| z.polygon_m.iter().copied())
            .chain(markers.iter().map(|m| {
                let t = m.floor_from_marker.translation.vector;
                [t.x, t.y]
            }));
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for [x, y] in points {
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
        }
        if lo[0].is_finite() {
            let (a, b) = (
                [lo[0] - LEVEL_MARGIN_M, lo[1] - LEVEL_MARGIN_M],
                [hi[0] + LEVEL_MARGIN_M, hi[1] + LEVEL_MARGIN_M],
            );
            let ring = [a, [b[0], a[1]], b, [a[0], b[1]]];
            features.push(feature(
                &format!("level-{}", floor.id),
                polygon(&anchor, &ring, floor.elevation_m),
                json!({"feature_type": "level", "level_id": floor.id, "name": floor.name,
                       "ordinal": floor.ordinal, "elevation_m": floor.elevation_m}),
            ));
        }
        for zone in &floor.zones {
            features.push(feature(
                &format!("unit-{}-{}", floor.id, zone.id),
                polygon(&anchor, &zone.polygon_m, floor.elevation_m),
                json!({"feature_type": "unit", "level_id": floor.id, "zone_id": zone.id,
                       "name": zone.name}),
            ));
        }
        for m in markers {
            let shape = map.shape(m);
            let corners: Vec<[f64; 2]> = shape
                .corners_m()
                .iter()
                .map(|&[x, y]| {
                    let p = m.floor_from_marker * Point3::new(x, y, 0.0);
                    [p.x, p.y]
                })
                .collect();
            let t = m.floor_from_marker.translation.vector;
            features.push(feature(
                &format!("fixture-{}", m.id),
                polygon(&anchor, &corners, floor.elevation_m + t.z),
                json!({"feature_type": "fixture", "level_id": floor.id, "marker_id": m.id,
                       "marker_type": map.marker_types[m.type_index].name,
                       "height_m": t.z}),
            ));
        }
    }
    Some(json!({
        "type": "FeatureCollection",
        "name": map.name,
        "building": map.building,
        "features": features,
    }))
}

fn feature(id: &str, geometry: Value, properties: Value) -> Value {
    json!({"type": "Feature", "id": id, "geometry": geometry, "properties": properties})
}

/// A polygon of floor points at `up_m` above the anchor, closed and
/// counter-clockwise.
fn polygon(anchor: &GeoAnchor, ring: &[[f64; 2]], up_m: f64) -> Value {
    let area2: f64 = ring
        .iter()
        .zip(ring.iter().cycle().skip(1))
        .map(|(a, b)| a[0] * b[1] - b[0] * a[1])
        .sum();
    // The floor frame maps to east-north by a rotation, which keeps the
    // turning sense: counter-clockwise in the floor is so on the Earth.
    let mut points: Vec<[f64; 2]> = ring.to_vec();
    if area2 < 0.0 {
        points.reverse();
    }
    let mut coordinates: Vec<Value> = points
        .iter()
        .map(|&[x, y]| {
            let g = anchor.geodetic(x, y, up_m);
            json!([
                round_decimals(g.longitude_deg, DEGREE_DECIMALS),
                round_decimals(g.latitude_deg, DEGREE_DECIMALS)
            ])
        })
        .collect();
    if let Some(first) = coordinates.first().cloned() {
        coordinates.push(first);
    }
    json!({"type": "Polygon", "coordinates": [coordinates]})
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: &str = r#"{"building": "hall", "name": "Hall",
        "marker_types": {"small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01}},
        "anchor": {"latitude_deg": 52.5162746, "longitude_deg": 13.3777041, "height_m": 34.0, "bearing_deg": 30.0},
        "floors": [{"id": "1F", "ordinal": 0, "elevation_m": 0.0,
            "zones": [{"id": "r1", "name": "Room 1", "polygon_m": [[0, 0], [0, 3], [4, 3], [4, 0]]}],
            "markers": [{"id": 17, "type": "small", "position_m": [1.0, 1.0, 2.7], "rotation_wxyz": [0, 1, 0, 0]}]}]}"#;

    #[test]
    fn floors_zones_and_markers_become_closed_counter_clockwise_features() {
        let map = crate::parse_map(MAP).unwrap();
        let g = building_geojson(&map).unwrap();
        assert_eq!(g["type"], "FeatureCollection");
        let features = g["features"].as_array().unwrap();
        let kinds: Vec<&str> = features
            .iter()
            .map(|f| f["properties"]["feature_type"].as_str().unwrap())
            .collect();
        assert_eq!(kinds, ["level", "unit", "fixture"]);
        for f in features {
            let ring = f["geometry"]["coordinates"][0].as_array().unwrap();
            assert_eq!(ring.first(), ring.last(), "closed");
            let pts: Vec<[f64; 2]> = ring
                .iter()
                .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
                .collect();
            let area2: f64 = pts
                .windows(2)
                .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
                .sum();
            assert!(area2 > 0.0, "{} turns counter-clockwise", f["id"]);
        }
        // The zone's corner (0, 0) is the anchor itself: [longitude, latitude].
        let unit = &features[1]["geometry"]["coordinates"][0];
        assert!(
            unit.as_array()
                .unwrap()
                .iter()
                .any(|p| *p == json!([13.3777041, 52.5162746]))
        );
    }

    #[test]
    fn a_map_without_an_anchor_has_no_geojson() {
        let text = MAP.replace(
            r#""anchor": {"latitude_deg": 52.5162746, "longitude_deg": 13.3777041, "height_m": 34.0, "bearing_deg": 30.0},"#,
            "",
        );
        assert!(building_geojson(&crate::parse_map(&text).unwrap()).is_none());
    }

    #[test]
    fn an_anchor_out_of_range_is_refused_by_name() {
        let text = MAP.replace("52.5162746", "95.0");
        let e = crate::parse_map(&text).unwrap_err();
        assert_eq!(e.path, "anchor.latitude_deg", "{e}");
    }
}

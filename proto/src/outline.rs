//! A floor's outline as GeoJSON in metres (`retroloc plan --outline`): a
//! `Polygon` or `MultiPolygon` geometry, a `Feature` holding one, or a
//! `FeatureCollection` of them, its coordinates `[x, y]` in the floor's
//! frame (metres, not degrees: the building's own plan, before any anchor
//! places it on the Earth). Holes (a polygon's later rings) are off the
//! floor. Errors name the place of the fault.

use retroloc_core::coverage::Outline;
use serde_json::Value;

/// Most vertices of one outline, all rings together.
const MAX_VERTICES: usize = 100_000;
/// Largest coordinate, metres (as a map's, FORMATS.md §4).
const MAX_COORDINATE_M: f64 = 100_000.0;

/// Why an outline was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OutlineError {
    /// Not JSON.
    #[error("not JSON: {0}")]
    Json(String),
    /// Something at `place` is not what GeoJSON puts there.
    #[error("{place}: {what}")]
    Invalid {
        /// Where, as `features[0].geometry.coordinates[0][3]`.
        place: String,
        /// What is wrong.
        what: String,
    },
}

fn invalid(place: &str, what: impl Into<String>) -> OutlineError {
    OutlineError::Invalid {
        place: if place.is_empty() {
            "(top)".into()
        } else {
            place.to_string()
        },
        what: what.into(),
    }
}

/// Parses an outline.
pub fn parse_outline(text: &str) -> Result<Outline, OutlineError> {
    let value: Value = serde_json::from_str(text).map_err(|e| OutlineError::Json(e.to_string()))?;
    let mut rings = Vec::new();
    collect(&value, "", &mut rings)?;
    if rings.is_empty() {
        return Err(invalid("", "no polygon in it"));
    }
    if rings.iter().map(Vec::len).sum::<usize>() > MAX_VERTICES {
        return Err(invalid("", format!("more than {MAX_VERTICES} vertices")));
    }
    let outline = Outline { rings };
    let area = outline.area_m2();
    if area.is_nan() || area <= 0.0 {
        return Err(invalid("", "the outline encloses no area"));
    }
    Ok(outline)
}

/// Adds the rings of the GeoJSON object at `place`.
fn collect(value: &Value, place: &str, rings: &mut Vec<Vec<[f64; 2]>>) -> Result<(), OutlineError> {
    let kind = value
        .get("type")
        .and_then(Value::as_str)
        .ok_or_else(|| invalid(place, "no \"type\" (a GeoJSON object has one)"))?;
    let at = |field: &str| {
        if place.is_empty() {
            field.to_string()
        } else {
            format!("{place}.{field}")
        }
    };
    let member = |field: &str| {
        value
            .get(field)
            .ok_or_else(|| invalid(&at(field), "missing"))
    };
    match kind {
        "FeatureCollection" => {
            let features = member("features")?
                .as_array()
                .ok_or_else(|| invalid(&at("features"), "not an array"))?;
            for (i, f) in features.iter().enumerate() {
                collect(f, &format!("{}[{i}]", at("features")), rings)?;
            }
        }
        "Feature" => {
            let geometry = member("geometry")?;
            if !geometry.is_null() {
                collect(geometry, &at("geometry"), rings)?;
            }
        }
        "Polygon" => polygon(member("coordinates")?, &at("coordinates"), rings)?,
        "MultiPolygon" => {
            let polygons = member("coordinates")?
                .as_array()
                .ok_or_else(|| invalid(&at("coordinates"), "not an array of polygons"))?;
            for (i, p) in polygons.iter().enumerate() {
                polygon(p, &format!("{}[{i}]", at("coordinates")), rings)?;
            }
        }
        other => {
            return Err(invalid(
                &at("type"),
                format!(
                    "{other:?} is not a polygon (Polygon, MultiPolygon, Feature or FeatureCollection)"
                ),
            ));
        }
    }
    Ok(())
}

/// Adds a polygon's rings (exterior, then holes).
fn polygon(value: &Value, place: &str, rings: &mut Vec<Vec<[f64; 2]>>) -> Result<(), OutlineError> {
    let list = value
        .as_array()
        .filter(|l| !l.is_empty())
        .ok_or_else(|| invalid(place, "not an array of rings"))?;
    for (r, ring) in list.iter().enumerate() {
        let at = format!("{place}[{r}]");
        let points = ring
            .as_array()
            .ok_or_else(|| invalid(&at, "not an array of positions"))?;
        let mut out = Vec::with_capacity(points.len());
        for (k, p) in points.iter().enumerate() {
            let xy = p
                .as_array()
                .filter(|a| a.len() >= 2)
                .and_then(|a| Some([a[0].as_f64()?, a[1].as_f64()?]))
                .ok_or_else(|| invalid(&format!("{at}[{k}]"), "not an [x, y] position"))?;
            if !xy
                .iter()
                .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE_M)
            {
                return Err(invalid(
                    &format!("{at}[{k}]"),
                    format!(
                        "a coordinate beyond {MAX_COORDINATE_M} m (the outline is in metres, not degrees)"
                    ),
                ));
            }
            out.push(xy);
        }
        // GeoJSON closes a ring by repeating its first position.
        if out.len() > 1 && out.first() == out.last() {
            out.pop();
        }
        if out.len() < 3 {
            return Err(invalid(
                &at,
                "a ring needs at least three distinct positions",
            ));
        }
        rings.push(out);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_feature_collection_of_a_polygon_with_a_hole_reads_as_its_rings() {
        let text = r#"{"type": "FeatureCollection", "features": [{"type": "Feature",
            "properties": {"name": "hall"}, "geometry": {"type": "Polygon", "coordinates": [
            [[0, 0], [10, 0], [10, 6], [0, 6], [0, 0]],
            [[4, 2], [6, 2], [6, 4], [4, 4], [4, 2]]]}}]}"#;
        let o = parse_outline(text).unwrap();
        assert_eq!(o.rings.len(), 2);
        assert_eq!(o.rings[0].len(), 4, "the closing position is dropped");
        assert!((o.area_m2() - 56.0).abs() < 1e-9);
        assert!(o.contains(1.0, 1.0) && !o.contains(5.0, 3.0));
        let bare = r#"{"type": "Polygon", "coordinates": [[[0, 0], [3, 0], [0, 3]]]}"#;
        assert_eq!(parse_outline(bare).unwrap().rings.len(), 1);
    }

    #[test]
    fn faults_are_named_by_their_place() {
        let cases = [
            ("[1, 2", "not JSON"),
            (
                r#"{"type": "Point", "coordinates": [0, 0]}"#,
                "type: \"Point\" is not a polygon",
            ),
            (r#"{"type": "Polygon"}"#, "coordinates: missing"),
            (
                r#"{"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], "x"]]}}"#,
                "geometry.coordinates[0][2]: not an [x, y] position",
            ),
            (
                r#"{"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [0, 0]]]}"#,
                "at least three",
            ),
            (
                r#"{"type": "Polygon", "coordinates": [[[13.37, 52.51], [13.38, 52.51], [1e7, 52.52]]]}"#,
                "metres, not degrees",
            ),
            (
                r#"{"type": "Polygon", "coordinates": [[[0, 0], [1, 1], [2, 2]]]}"#,
                "no area",
            ),
            (
                r#"{"type": "FeatureCollection", "features": []}"#,
                "no polygon",
            ),
        ];
        for (text, needle) in cases {
            let e = parse_outline(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}

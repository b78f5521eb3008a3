//! A building's marker map compiled for lookup: id -> marker, its type, its
//! pose in its floor's frame, and its floor. Shared by the detector (which
//! IDs exist, which grid sizes), the solver and the simulator.
//!
//! Built from the validated file form in `retroloc-proto`; this module holds
//! only plain data and the geometry that follows from it.

use std::collections::HashMap;

use crate::geo::GeoAnchor;

use nalgebra::{Isometry3, Point3, UnitQuaternion};

use crate::marker::{CellGrid, MarkerType};

/// A named marker type of a building.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedMarkerType {
    /// The type's name in the map (`"small"`).
    pub name: String,
    /// Its geometry.
    pub shape: MarkerType,
}

/// A zone of a floor: a simple polygon in the floor's x, y.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// Identifier (`"r204"`).
    pub id: String,
    /// Human name (`"Room 204"`).
    pub name: String,
    /// Vertices in metres, in order, not closed.
    pub polygon_m: Vec<[f64; 2]>,
}

impl Zone {
    /// Whether the point lies inside the polygon (even-odd rule).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        ring_contains(&self.polygon_m, x, y)
    }
}

/// Whether `(x, y)` lies inside the ring of vertices `ring` (in order, not
/// closed), by the even-odd rule.
pub fn ring_contains(ring: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    let mut j = ring.len().wrapping_sub(1);
    for i in 0..ring.len() {
        let ([xi, yi], [xj, yj]) = (ring[i], ring[j]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// One floor of a building.
#[derive(Debug, Clone, PartialEq)]
pub struct Floor {
    /// Identifier (`"1F"`).
    pub id: String,
    /// Human name.
    pub name: String,
    /// IMDF ordinal: 0 ground, negative below.
    pub ordinal: i32,
    /// Height of the floor frame's origin in the building, metres.
    pub elevation_m: f64,
    /// Zones of the floor.
    pub zones: Vec<Zone>,
}

/// One marker placed in a building.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMarker {
    /// Marker ID.
    pub id: u64,
    /// Index into [`BuildingMap::marker_types`].
    pub type_index: usize,
    /// Index into [`BuildingMap::floors`].
    pub floor_index: usize,
    /// Pose of the marker frame M in the floor frame F.
    pub floor_from_marker: Isometry3<f64>,
    /// The marker's cell grid.
    pub cells: CellGrid,
    /// How well its pose is known, when a survey measured it (`None`: the
    /// map says nothing, as for a tape-measured marker or an anchor).
    pub uncertainty: Option<MarkerUncertainty>,
}

/// How well a surveyed marker's pose is known (`retroloc survey`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerUncertainty {
    /// One sigma of its position along the floor's x, y and z, metres.
    pub position_sigma_m: [f64; 3],
    /// One sigma of its rotation about its worst axis, radians.
    pub rotation_sigma_rad: f64,
    /// Frame pairs the survey measured it in.
    pub frames: u64,
}

/// A validated building map, compiled for lookup by ID.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildingMap {
    /// Building identifier.
    pub building: String,
    /// Human name.
    pub name: String,
    /// Marker types, in the map's order.
    pub marker_types: Vec<NamedMarkerType>,
    /// Floors, in the map's order.
    pub floors: Vec<Floor>,
    /// Every marker of the building.
    pub markers: Vec<PlacedMarker>,
    /// Where the floor frame sits on the Earth, if the map says.
    pub anchor: Option<GeoAnchor>,
    by_id: HashMap<u64, usize>,
}

impl BuildingMap {
    /// Builds the lookup. The caller (the map parser) has validated that IDs
    /// are unique and indices in range; a later duplicate replaces an earlier
    /// one in the lookup.
    pub fn new(
        building: String,
        name: String,
        marker_types: Vec<NamedMarkerType>,
        floors: Vec<Floor>,
        markers: Vec<PlacedMarker>,
    ) -> Self {
        let by_id = markers.iter().enumerate().map(|(i, m)| (m.id, i)).collect();
        BuildingMap {
            building,
            name,
            marker_types,
            floors,
            markers,
            anchor: None,
            by_id,
        }
    }

    /// The marker with this ID.
    pub fn marker(&self, id: u64) -> Option<&PlacedMarker> {
        self.by_id.get(&id).map(|&i| &self.markers[i])
    }

    /// The shape of a placed marker.
    pub fn shape(&self, m: &PlacedMarker) -> &MarkerType {
        &self.marker_types[m.type_index].shape
    }

    /// The floor of a placed marker.
    pub fn floor(&self, m: &PlacedMarker) -> &Floor {
        &self.floors[m.floor_index]
    }

    /// The distinct marker shapes in use (what the detector must look for).
    pub fn shapes(&self) -> Vec<MarkerType> {
        let mut v: Vec<MarkerType> = Vec::new();
        for t in &self.marker_types {
            if !v.contains(&t.shape) {
                v.push(t.shape);
            }
        }
        v
    }

    /// The corners of a marker in its floor's frame, FORMATS.md §2 order.
    pub fn corners_floor(&self, m: &PlacedMarker) -> [Point3<f64>; 4] {
        self.shape(m)
            .corners_m()
            .map(|[x, y]| m.floor_from_marker * Point3::new(x, y, 0.0))
    }
}

/// A rotation from a `[w, x, y, z]` quaternion, normalized.
pub fn rotation_from_wxyz(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// The `[w, x, y, z]` of a rotation, with `w >= 0` so equal rotations print
/// alike.
pub fn wxyz_from_rotation(r: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = r.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zone_contains_by_even_odd() {
        let z = Zone {
            id: "r".into(),
            name: "R".into(),
            polygon_m: vec![[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [2.0, 1.0], [0.0, 3.0]],
        };
        assert!(z.contains(1.0, 0.5));
        assert!(!z.contains(2.0, 2.0)); // in the notch
        assert!(!z.contains(5.0, 1.0));
    }

    #[test]
    fn ceiling_marker_faces_down() {
        let r = rotation_from_wxyz([0.0, 1.0, 0.0, 0.0]);
        let n = r * nalgebra::Vector3::z();
        assert!((n.z + 1.0).abs() < 1e-12);
        assert_eq!(wxyz_from_rotation(&r), [0.0, 1.0, 0.0, 0.0]);
    }
}

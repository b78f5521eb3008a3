//! Coverage of a floor by a map's markers: at each point of a grid over the
//! floor, how many markers a wearer's camera reads there at the worst of
//! the heights and tilts it may take ([`Viewing`]), a marker counting as
//! read when [`crate::health::expected_unseen`] expects it (facing the
//! camera, wholly in the image, cells of 2.5 px or more). A fix needs one
//! marker; two or three make it robust to one occluded or misread.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
#[cfg(doc)]
use crate::health::expected_unseen;
use crate::health::is_readable;
use crate::map::{BuildingMap, PlacedMarker};

/// The camera poses a wearer takes at one place of the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viewing {
    /// Lowest and highest camera height above the floor, metres.
    pub heights_m: [f64; 2],
    /// Largest tilt of the camera's axis from straight up, degrees; the
    /// worst case is looked for in 8 directions of tilt, each with the
    /// image turned 0° and 45°.
    pub max_tilt_deg: f64,
}

impl Viewing {
    /// Every pose of the viewing at floor point (`x`, `y`), in the floor's
    /// frame (its markers' frame, whatever the floor's elevation in the
    /// building): both heights, upright and tilted, two turns.
    fn poses(&self, x: f64, y: f64) -> Vec<Isometry3<f64>> {
        let tilt = self.max_tilt_deg.to_radians();
        let mut out = Vec::with_capacity(36);
        for h in self.heights_m {
            let at = Translation3::new(x, y, h);
            for turn in [0.0, std::f64::consts::FRAC_PI_4] {
                let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn);
                out.push(Isometry3::from_parts(at, yaw));
                if tilt > 0.0 {
                    for k in 0..8 {
                        let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                        let axis = Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0));
                        let lean = UnitQuaternion::from_axis_angle(&axis, tilt);
                        out.push(Isometry3::from_parts(at, lean * yaw));
                    }
                }
            }
        }
        out
    }
}

/// The markers read at one point, at the worst pose of `viewing`.
pub fn worst_count(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    viewing: &Viewing,
    x: f64,
    y: f64,
) -> usize {
    FloorMarkers::new(map, camera, floor_index).worst_count(viewing, x, y)
}

/// A floor's markers with what two cheap tests need, computed once for a
/// grid: the side they face, and their centre, tested against the cone of
/// the lens's field of view. A marker that passes both is tested as
/// [`expected_unseen`] tests it, so the counts are the same, only sooner.
struct FloorMarkers<'a> {
    map: &'a BuildingMap,
    camera: &'a CameraModel,
    /// Each marker of the floor.
    markers: Vec<FloorMarker<'a>>,
    /// The cosine of the largest angle from the optical axis at which a
    /// point can image inside the frame, when the lens has one below 89°.
    cos_field: Option<f64>,
}

/// A marker with its origin, the normal of its reflective side and its
/// centre, in the floor's frame.
struct FloorMarker<'a> {
    marker: &'a PlacedMarker,
    origin: Point3<f64>,
    normal: Vector3<f64>,
    centre: Point3<f64>,
}

impl<'a> FloorMarkers<'a> {
    fn new(map: &'a BuildingMap, camera: &'a CameraModel, floor_index: usize) -> Self {
        let markers = map
            .markers
            .iter()
            .filter(|m| m.floor_index == floor_index)
            .map(|m| {
                let origin = Point3::from(m.floor_from_marker.translation.vector);
                let normal = m.floor_from_marker.rotation * Vector3::z();
                let corners = map.corners_floor(m);
                let centre =
                    Point3::from(corners.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 4.0);
                FloorMarker {
                    marker: m,
                    origin,
                    normal,
                    centre,
                }
            })
            .collect();
        FloorMarkers {
            map,
            camera,
            markers,
            cos_field: cos_field_of_view(camera),
        }
    }

    /// The markers read from `floor_from_camera`.
    fn count(&self, floor_from_camera: &Isometry3<f64>) -> usize {
        let camera_from_floor = floor_from_camera.inverse();
        let eye = floor_from_camera * Point3::origin();
        let axis = floor_from_camera.rotation * Vector3::z();
        self.markers
            .iter()
            .filter(|m| m.normal.dot(&(eye - m.origin)) > 0.0)
            .filter(|m| {
                // Every corner read lies within the field's cone, and the
                // cone is convex: so does their centre.
                let d = m.centre - eye;
                self.cos_field.is_none_or(|k| axis.dot(&d) >= k * d.norm())
            })
            .filter(|m| is_readable(self.map, self.camera, m.marker, &camera_from_floor, &eye))
            .count()
    }

    /// The markers read at floor point (`x`, `y`) at the worst pose of
    /// `viewing`.
    fn worst_count(&self, viewing: &Viewing, x: f64, y: f64) -> usize {
        viewing
            .poses(x, y)
            .iter()
            .map(|pose| self.count(pose))
            .min()
            .unwrap_or(0)
    }
}

/// The cosine of the largest angle from the optical axis of a ray through
/// the image (its border sampled every 4 px, undistorted, with 5 % to
/// spare on the ideal radius), or `None` when it reaches 89° or a border
/// pixel does not undistort (then no marker is left out by the cone).
fn cos_field_of_view(camera: &CameraModel) -> Option<f64> {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let mut border = Vec::new();
    let steps =
        |len: f64| (0..=(len / 4.0).ceil() as usize).map(move |k| (k as f64 * 4.0).min(len));
    for u in steps(w) {
        border.push((u, -0.5));
        border.push((u, h - 0.5));
    }
    for v in steps(h) {
        border.push((-0.5, v));
        border.push((w - 0.5, v));
    }
    let mut widest: f64 = 0.0;
    for (u, v) in border {
        let n = camera.undistort_pixel(nalgebra::Point2::new(u, v))?;
        widest = widest.max(n.norm());
    }
    let angle = (1.05 * widest).atan();
    (angle < 89f64.to_radians()).then(|| angle.cos())
}

/// A floor's coverage over a grid of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// The area covered, `[x0, y0, x1, y1]` in the floor frame, metres.
    pub area_m: [f64; 4],
    /// Grid step, metres.
    pub step_m: f64,
    /// Grid points along x and y.
    pub columns: usize,
    /// Grid points along y.
    pub rows: usize,
    /// The worst count at each point, row by row from `y0` (capped at
    /// 255).
    pub counts: Vec<u8>,
    /// Whether each point is on the floor (inside its outline; every
    /// point when the floor is the whole area), in the order of `counts`.
    pub on_floor: Vec<bool>,
}

/// A floor's outline: rings of vertices in metres (the exterior and any
/// holes, each in order, not closed); a point is on the floor when an odd
/// number of rings hold it.
#[derive(Debug, Clone, PartialEq)]
pub struct Outline {
    /// The rings.
    pub rings: Vec<Vec<[f64; 2]>>,
}

impl Outline {
    /// Whether `(x, y)` lies on the floor (even-odd over every ring).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.rings.iter().fold(false, |inside, ring| {
            inside != crate::map::ring_contains(ring, x, y)
        })
    }

    /// The smallest rectangle `[x0, y0, x1, y1]` that holds every ring.
    pub fn extent(&self) -> [f64; 4] {
        self.rings.iter().flatten().fold(
            [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ],
            |[x0, y0, x1, y1], &[x, y]| [x0.min(x), y0.min(y), x1.max(x), y1.max(y)],
        )
    }

    /// The floor's area, square metres (exterior less holes).
    pub fn area_m2(&self) -> f64 {
        let ring_area = |ring: &Vec<[f64; 2]>| {
            let mut twice = 0.0;
            for k in 0..ring.len() {
                let ([ax, ay], [bx, by]) = (ring[k], ring[(k + 1) % ring.len()]);
                twice += ax * by - bx * ay;
            }
            (0.5 * twice).abs()
        };
        let mut areas: Vec<f64> = self.rings.iter().map(ring_area).collect();
        areas.sort_by(|a, b| b.total_cmp(a));
        areas.first().copied().unwrap_or(0.0) - areas.iter().skip(1).sum::<f64>()
    }
}

impl Coverage {
    /// The share (0 to 1) of the points where at least `k` markers read.
    pub fn share_at_least(&self, k: usize) -> f64 {
        let on = self.points_on_floor();
        let n = self
            .counts
            .iter()
            .zip(&self.on_floor)
            .filter(|&(&c, &on)| on && usize::from(c) >= k)
            .count();
        n as f64 / on.max(1) as f64
    }

    /// The grid points on the floor.
    pub fn points_on_floor(&self) -> usize {
        self.on_floor.iter().filter(|&&on| on).count()
    }
}

/// The grid points along x and y over `area_m` (`[x0, y0, x1, y1]`) at
/// `step_m`, as [`floor_coverage`] lays them out.
pub fn grid_size(area_m: [f64; 4], step_m: f64) -> (usize, usize) {
    let [x0, y0, x1, y1] = area_m;
    let along = |len: f64| ((len / step_m).floor().max(0.0) as usize) + 1;
    (along(x1 - x0), along(y1 - y0))
}

/// The coverage of floor `floor_index` over `area_m` (`[x0, y0, x1, y1]`)
/// at grid step `step_m`.
pub fn floor_coverage(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    viewing: &Viewing,
    area_m: [f64; 4],
    step_m: f64,
) -> Coverage {
    floor_coverage_within(map, camera, floor_index, viewing, area_m, step_m, None)
}

/// As [`floor_coverage`], counting only the points inside `outline` (the
/// others are neither counted nor measured).
pub fn floor_coverage_within(
    map: &BuildingMap,
    camera: &CameraModel,
    floor_index: usize,
    viewing: &Viewing,
    area_m: [f64; 4],
    step_m: f64,
    outline: Option<&Outline>,
) -> Coverage {
    let [x0, y0, ..] = area_m;
    let step = step_m.max(1e-3);
    let (columns, rows) = grid_size(area_m, step);
    let markers = FloorMarkers::new(map, camera, floor_index);
    let mut counts = Vec::with_capacity(columns * rows);
    let mut on_floor = Vec::with_capacity(columns * rows);
    for r in 0..rows {
        for c in 0..columns {
            let (x, y) = (x0 + c as f64 * step, y0 + r as f64 * step);
            let on = outline.is_none_or(|o| o.contains(x, y));
            let n = if on {
                markers.worst_count(viewing, x, y)
            } else {
                0
            };
            counts.push(n.min(255) as u8);
            on_floor.push(on);
        }
    }
    Coverage {
        area_m,
        step_m: step,
        columns,
        rows,
        counts,
        on_floor,
    }
}

/// The smallest rectangle that holds every marker of a floor, grown by
/// `margin_m` (the area a map's own coverage is looked at over).
pub fn marker_extent(map: &BuildingMap, floor_index: usize, margin_m: f64) -> Option<[f64; 4]> {
    let mut area: Option<[f64; 4]> = None;
    for m in map.markers.iter().filter(|m| m.floor_index == floor_index) {
        let t = m.floor_from_marker.translation.vector;
        let a = area.get_or_insert([t.x, t.y, t.x, t.y]);
        *a = [a[0].min(t.x), a[1].min(t.y), a[2].max(t.x), a[3].max(t.y)];
    }
    area.map(|[x0, y0, x1, y1]| [x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::health::expected_unseen;

    const VIEWING: Viewing = Viewing {
        heights_m: [1.3, 1.7],
        max_tilt_deg: 15.0,
    };

    #[test]
    fn under_the_paper_ceiling_the_middle_sees_more_than_the_edge_and_tilt_costs_markers() {
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let middle = worst_count(&map, &camera, 0, &VIEWING, 0.52, 0.6);
        let far = worst_count(&map, &camera, 0, &VIEWING, 6.0, 6.0);
        assert!(middle >= 3, "{middle}");
        assert_eq!(far, 0);
        let upright = Viewing {
            max_tilt_deg: 0.0,
            ..VIEWING
        };
        assert!(worst_count(&map, &camera, 0, &upright, 0.52, 0.6) >= middle);
    }

    #[test]
    fn the_cheap_tests_leave_out_no_marker_that_expected_unseen_counts() {
        // The paper layout with every marker turned and tilted (up to 40°),
        // seen from every pose of a tilted viewing over a grid.
        let paper = crate::pose::testing::paper_map();
        let mut markers = paper.markers.clone();
        for (k, m) in markers.iter_mut().enumerate() {
            let a = k as f64 * 2.399;
            let lean = UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
                (k % 5) as f64 * 10f64.to_radians(),
            );
            let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
            m.floor_from_marker.rotation = lean * m.floor_from_marker.rotation * yaw;
        }
        let map = crate::pose::testing::with_markers(&paper, markers);
        let camera = CameraModel::reference();
        let fast = FloorMarkers::new(&map, &camera, 0);
        assert!(
            fast.cos_field.is_some(),
            "the reference lens's field is a cone"
        );
        let viewing = Viewing {
            heights_m: [1.2, 1.9],
            max_tilt_deg: 30.0,
        };
        let (mut poses, mut seen) = (0, 0);
        for i in 0..12 {
            for j in 0..12 {
                let (x, y) = (-1.0 + 0.25 * f64::from(i), -1.0 + 0.3 * f64::from(j));
                for pose in viewing.poses(x, y) {
                    let want = expected_unseen(&map, &camera, 0, &pose, &[]).len();
                    assert_eq!(fast.count(&pose), want, "at {x}, {y}: {pose}");
                    poses += 1;
                    seen += want;
                }
            }
        }
        assert!(seen > poses, "{seen} markers over {poses} poses");
    }

    #[test]
    fn a_floor_above_the_ground_is_seen_from_its_own_floor() {
        // 2F (elevation 3.5 m) has 1F's layout: its markers' heights are
        // in its own frame, so each point reads what 1F's reads.
        let map = crate::pose::testing::two_floor_map();
        let camera = CameraModel::reference();
        let area = marker_extent(&map, 0, 0.5).unwrap();
        let ground = floor_coverage(&map, &camera, 0, &VIEWING, area, 0.25);
        let upper = floor_coverage(&map, &camera, 1, &VIEWING, area, 0.25);
        assert!(
            ground.share_at_least(1) > 0.5,
            "{}",
            ground.share_at_least(1)
        );
        assert_eq!(upper.counts, ground.counts);
    }

    #[test]
    fn an_outline_with_a_hole_counts_only_the_floor_inside_it() {
        // An L-shaped floor (a 4 x 4 m square less its 2 x 2 m top-right
        // quarter) with a 1 x 1 m courtyard cut out of it.
        let outline = Outline {
            rings: vec![
                vec![
                    [0.0, 0.0],
                    [4.0, 0.0],
                    [4.0, 2.0],
                    [2.0, 2.0],
                    [2.0, 4.0],
                    [0.0, 4.0],
                ],
                vec![[0.5, 0.5], [1.5, 0.5], [1.5, 1.5], [0.5, 1.5]],
            ],
        };
        assert!(outline.contains(3.0, 1.0) && outline.contains(1.0, 3.0));
        assert!(!outline.contains(3.0, 3.0), "the missing quarter");
        assert!(!outline.contains(1.0, 1.0), "the courtyard");
        assert!((outline.area_m2() - 11.0).abs() < 1e-12);
        assert_eq!(outline.extent(), [0.0, 0.0, 4.0, 4.0]);
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let c = floor_coverage_within(
            &map,
            &camera,
            0,
            &VIEWING,
            [0.0, 0.0, 4.0, 4.0],
            0.5,
            Some(&outline),
        );
        let on = c.points_on_floor();
        // 81 grid points, of which the missing quarter and the courtyard's
        // inside are off the floor.
        assert!(on > 40 && on < 70, "{on}");
        assert!(
            c.counts
                .iter()
                .zip(&c.on_floor)
                .all(|(&n, &on)| on || n == 0)
        );
        let whole = floor_coverage(&map, &camera, 0, &VIEWING, [0.0, 0.0, 4.0, 4.0], 0.5);
        assert_eq!(whole.points_on_floor(), 81);
    }

    #[test]
    fn the_grid_counts_each_point_and_shares_fall_with_the_count_asked() {
        let map = crate::pose::testing::paper_map();
        let camera = CameraModel::reference();
        let area = marker_extent(&map, 0, 0.5).unwrap();
        let c = floor_coverage(&map, &camera, 0, &VIEWING, area, 0.25);
        assert_eq!(c.counts.len(), c.columns * c.rows);
        let (one, two, three) = (
            c.share_at_least(1),
            c.share_at_least(2),
            c.share_at_least(3),
        );
        assert!(one >= two && two >= three, "{one} {two} {three}");
        assert!(one > 0.5, "{one}");
        assert_eq!(c.share_at_least(0), 1.0);
    }
}

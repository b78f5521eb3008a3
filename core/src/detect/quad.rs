//! From a ring component to a first quadrilateral: the convex hull of its
//! row extents, and four corners picked from the hull's vertices.
//! Its corners are within a pixel or so of the frame's outer corners; the
//! edge stage refines them.

use nalgebra::Point2;

use super::components::Component;
use super::threshold::Run;

fn cross(o: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

/// The quad stage's scratch, reused across candidates: the hull's working
/// points, and the hull itself (in full-resolution pixels once the stage
/// has scaled it: the edge stage's corner retry reads it again).
#[derive(Debug, Default)]
pub struct QuadScratch {
    /// The working points of [`hull`].
    pub hull: HullScratch,
    /// The last candidate's convex hull.
    pub outline: Vec<Point2<f64>>,
}

/// Scratch of [`hull`]: its points in doubled integer coordinates (the
/// pixel-boundary points are half-integers, so doubled they are exact
/// integers and every cross product is exact in `i64`).
#[derive(Debug, Default)]
pub struct HullScratch {
    /// Each level's leftmost and rightmost point, in (y, x) order.
    pub levels: Vec<[i32; 2]>,
    /// The chain under construction.
    stack: Vec<[i32; 2]>,
}

/// A point in doubled coordinates as pixel coordinates.
fn halved(p: [i32; 2]) -> Point2<f64> {
    Point2::new(f64::from(p[0]) * 0.5, f64::from(p[1]) * 0.5)
}

fn cross2(o: [i32; 2], a: [i32; 2], b: [i32; 2]) -> i64 {
    let d = |p: [i32; 2], q: [i32; 2]| (i64::from(p[0] - q[0]), i64::from(p[1] - q[1]));
    let ((ax, ay), (bx, by)) = (d(a, o), d(b, o));
    ax * by - ay * bx
}

/// Convex hull (Andrew's monotone chain) of the outer pixel corners of a
/// component, from each row's leftmost and rightmost run ends. The runs come
/// in row order, so the points come sorted by (y, x) and no sort is needed.
pub fn hull(c: &Component, runs: &[Run], scratch: &mut HullScratch, out: &mut Vec<Point2<f64>>) {
    let pts = &mut scratch.levels;
    pts.clear();
    // Each row's ends give two points on the pixel boundary above it and
    // two below; rows come in order, so these levels never decrease. Only
    // the leftmost and rightmost point of a level can be a hull vertex
    // (points between them are collinear with them), so each level keeps
    // just those two: the points come out sorted by (y, x), without a sort.
    // Coordinates are doubled: pixel x's left boundary x - 0.5 is 2x - 1.
    let push = |pts: &mut Vec<[i32; 2]>, y: i32, l: i32, h: i32| match pts.last_chunk_mut::<2>() {
        Some([left, right]) if right[1] == y => {
            left[0] = left[0].min(l);
            right[0] = right[0].max(h);
        }
        _ => {
            pts.push([l, y]);
            pts.push([h, y]);
        }
    };
    let mut ids = c.runs.iter().map(|&i| runs[i as usize]).peekable();
    while let Some(first) = ids.next() {
        let (y, mut lo, mut hi) = (first.y, first.x0, first.x1);
        while let Some(r) = ids.next_if(|r| r.y == y) {
            lo = lo.min(r.x0);
            hi = hi.max(r.x1);
        }
        let (y2, l, h) = (
            2 * i32::from(y),
            2 * i32::from(lo) - 1,
            2 * i32::from(hi) + 1,
        );
        push(pts, y2 - 1, l, h);
        push(pts, y2 + 1, l, h);
    }
    out.clear();
    if pts.len() < 3 {
        out.extend(pts.iter().map(|&p| halved(p)));
        return;
    }
    // Points come in pairs, (left, right) per level. The first chain runs
    // down the right side, the second up the left: a middle level's left
    // point lies left of its right point, so it is never a vertex of the
    // right chain (and likewise), and each chain skips the other side's
    // points. Every cross product is exact, so the hull, its start and its
    // order are those of the chain over all points.
    let stack = &mut scratch.stack;
    stack.clear();
    // `pts.len()` is even, so `last` is odd: the right points of the
    // middle levels are the odd indices 3..last - 1, the left ones the
    // even indices 2..last - 1. Both chains visit only their own side.
    let last = pts.len() - 1;
    let add = |stack: &mut Vec<[i32; 2]>, bottom: usize, p: [i32; 2]| {
        while let [.., o, a] = stack[..] {
            if stack.len() < bottom || cross2(o, a, p) > 0 {
                break;
            }
            stack.pop();
        }
        stack.push(p);
    };
    add(stack, 2, pts[0]);
    add(stack, 2, pts[1]);
    for &p in pts[(last - 1).min(3)..last - 1].iter().step_by(2) {
        add(stack, 2, p);
    }
    add(stack, 2, pts[last - 1]);
    add(stack, 2, pts[last]);
    let lower = stack.len() + 1;
    add(stack, lower, pts[last - 1]);
    for &p in pts[2..last - 1].iter().step_by(2).rev() {
        add(stack, lower, p);
    }
    add(stack, lower, pts[1]);
    add(stack, lower, pts[0]);
    stack.pop();
    out.extend(stack.iter().map(|&p| halved(p)));
}

fn tri_area(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    cross(a, b, c).abs() * 0.5
}

/// Four corners of a convex, roughly quadrilateral polygon `h`, in O(n):
/// the vertex farthest from the centroid, the vertex farthest from that one
/// (the opposite corner), and on each side of their diagonal the vertex
/// farthest from it. Returns the corners (in hull order) and the quad's area.
pub fn quad_corners(h: &[Point2<f64>]) -> Option<([Point2<f64>; 4], f64)> {
    let n = h.len();
    if n < 4 {
        return None;
    }
    let c = h
        .iter()
        .fold(nalgebra::Vector2::zeros(), |s, p| s + p.coords)
        / n as f64;
    let far = |from: nalgebra::Vector2<f64>| {
        (0..n).max_by(|&a, &b| {
            (h[a].coords - from)
                .norm_squared()
                .total_cmp(&(h[b].coords - from).norm_squared())
        })
    };
    let i0 = far(c)?;
    let i2 = far(h[i0].coords)?;
    if i0 == i2 {
        return None;
    }
    let (a, b) = (h[i0], h[i2]);
    // Signed distance from the diagonal; the two sides of the hull between
    // i0 and i2 hold one corner each.
    let side = |p: Point2<f64>| cross(a, b, p);
    let walk = |from: usize, to: usize| {
        let mut best = (from, 0.0f64);
        let mut k = (from + 1) % n;
        while k != to {
            let d = side(h[k]).abs();
            if d > best.1 {
                best = (k, d);
            }
            k = (k + 1) % n;
        }
        best
    };
    let (i1, d1) = walk(i0, i2);
    let (i3, d3) = walk(i2, i0);
    if d1 <= 0.0 || d3 <= 0.0 {
        return None;
    }
    let q = [h[i0], h[i1], h[i2], h[i3]];
    let area = (tri_area(q[0], q[1], q[2]) + tri_area(q[0], q[2], q[3])).abs();
    Some((q, area))
}

fn line_intersection(
    p1: Point2<f64>,
    p2: Point2<f64>,
    p3: Point2<f64>,
    p4: Point2<f64>,
) -> Option<Point2<f64>> {
    let (d1, d2) = (p2 - p1, p4 - p3);
    let den = d1.x * d2.y - d1.y * d2.x;
    if den.abs() < 1e-9 * d1.norm() * d2.norm() {
        return None;
    }
    let t = ((p3.x - p1.x) * d2.y - (p3.y - p1.y) * d2.x) / den;
    Some(p1 + d1 * t)
}

/// A quad with one corner hidden (a saturated lamp over it, masked out of
/// the foreground) has a hull of five corners, the fifth where the cut
/// ends, and the largest quad of four of them misses the hidden corner.
/// Finds the hull vertex farthest outside the quad; if it is well outside
/// (more than `min_px`), the hidden corner is where the two sides through
/// the cut meet, extended. `q` in hull order. `None` if nothing is cut.
pub fn uncut_corner(
    q: &[Point2<f64>; 4],
    hull: &[Point2<f64>],
    min_px: f64,
) -> Option<[Point2<f64>; 4]> {
    let area = signed_area(q);
    if area.abs() < 1.0 {
        return None;
    }
    let orient = area.signum();
    // Outward distance of p from side k (positive outside).
    let outside = |k: usize, p: Point2<f64>| {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        -orient * cross(a, b, p) / (b - a).norm().max(1e-9)
    };
    let mut best: Option<(usize, Point2<f64>, f64)> = None;
    for &p in hull {
        for k in 0..4 {
            let d = outside(k, p);
            if d > best.map_or(min_px, |b| b.2) {
                best = Some((k, p, d));
            }
        }
    }
    let (k, m, _) = best?;
    let (a, b) = (q[k], q[(k + 1) % 4]);
    let len = (b - a).norm();
    let t = (m - a).dot(&(b - a)) / (len * len);
    let mut out = *q;
    let (replaced, corner) = if t < 0.5 {
        // The cut is at a = q[k]: the side before a, extended, meets the
        // line from m to b.
        (k, line_intersection(q[(k + 3) % 4], a, m, b)?)
    } else {
        ((k + 1) % 4, line_intersection(a, m, b, q[(k + 2) % 4])?)
    };
    // The corner must move outwards, and not far.
    let centre = q
        .iter()
        .fold(nalgebra::Vector2::zeros(), |s, p| s + p.coords)
        / 4.0;
    let old = q[replaced];
    if (corner.coords - centre).norm() <= (old.coords - centre).norm()
        || (corner - old).norm() > 0.6 * len
    {
        return None;
    }
    out[replaced] = corner;
    Some(out)
}

/// Shoelace area in image coordinates (u right, v down): positive when the
/// corners run clockwise on screen, as a marker's TL, TR, BR, BL do.
pub fn signed_area(q: &[Point2<f64>; 4]) -> f64 {
    let mut s = 0.0;
    for i in 0..4 {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        s += a.x * b.y - b.x * a.y;
    }
    s * 0.5
}

/// The corners reordered to run clockwise on screen.
pub fn order_quad(mut q: [Point2<f64>; 4]) -> [Point2<f64>; 4] {
    if signed_area(&q) < 0.0 {
        q.swap(1, 3);
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_of_an_octagon_like_hull() {
        // A square with its corners slightly cut.
        let h: Vec<Point2<f64>> = [
            (0.0, 1.0),
            (1.0, 0.0),
            (9.0, 0.0),
            (10.0, 1.0),
            (10.0, 9.0),
            (9.0, 10.0),
            (1.0, 10.0),
            (0.0, 9.0),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let (q, area) = quad_corners(&h).unwrap();
        // Any quad of one vertex per cut corner covers 82 of the 98.
        assert!((area - 82.0).abs() < 1e-9, "{area} {q:?}");
    }

    #[test]
    fn a_cut_corner_is_restored() {
        // A 20 x 20 square whose corner (20, 20) is cut off from (20, 14) to
        // (14, 20).
        let h: Vec<Point2<f64>> = [
            (0.0, 0.0),
            (20.0, 0.0),
            (20.0, 14.0),
            (14.0, 20.0),
            (0.0, 20.0),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let (q, _) = quad_corners(&h).unwrap();
        let fixed = uncut_corner(&q, &h, 2.0).unwrap();
        let want = Point2::new(20.0, 20.0);
        assert!(
            fixed.iter().any(|p| (p - want).norm() < 1e-9),
            "{q:?} -> {fixed:?}"
        );
        // A whole square has nothing to restore.
        let sq: Vec<Point2<f64>> = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
            .iter()
            .map(|&(x, y)| Point2::new(x, y))
            .collect();
        let (q, _) = quad_corners(&sq).unwrap();
        assert!(uncut_corner(&q, &sq, 2.0).is_none());
    }

    /// Andrew's monotone chain over every point, as `hull` ran before it
    /// skipped each chain's far side.
    fn chain_over_all(pts: &[Point2<f64>]) -> Vec<Point2<f64>> {
        let mut out: Vec<Point2<f64>> = Vec::new();
        if pts.len() < 3 {
            return pts.to_vec();
        }
        for &p in pts {
            while out.len() >= 2 && cross(out[out.len() - 2], out[out.len() - 1], p) <= 0.0 {
                out.pop();
            }
            out.push(p);
        }
        let lower = out.len() + 1;
        for &p in pts.iter().rev().skip(1) {
            while out.len() >= lower && cross(out[out.len() - 2], out[out.len() - 1], p) <= 0.0 {
                out.pop();
            }
            out.push(p);
        }
        out.pop();
        out
    }

    #[test]
    fn the_hull_is_the_chain_over_all_row_ends() {
        // Random blobs (several runs a row, rows of any width, some rows
        // missing), their hull against the chain over every row end.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = |m: u64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % m
        };
        for _ in 0..500 {
            let rows = 1 + next(40) as u16;
            let mut runs = Vec::new();
            for y in 0..rows {
                if next(8) == 0 {
                    continue;
                }
                let mut x = next(30) as u16;
                for _ in 0..1 + next(3) {
                    let len = next(25) as u16;
                    runs.push(Run {
                        y,
                        x0: x,
                        x1: x + len,
                    });
                    x += len + 2 + next(10) as u16;
                }
            }
            if runs.is_empty() {
                continue;
            }
            let c = Component {
                pixels: 0,
                bbox: [0, 0, 0, 0],
                runs: (0..runs.len() as u32).collect(),
            };
            let (mut scratch, mut out) = (HullScratch::default(), Vec::new());
            hull(&c, &runs, &mut scratch, &mut out);
            let pts: Vec<Point2<f64>> = scratch.levels.iter().map(|&p| halved(p)).collect();
            assert_eq!(out, chain_over_all(&pts), "{runs:?}");
        }
    }

    #[test]
    fn order_is_clockwise_on_screen() {
        let q = [
            Point2::new(0.0, 0.0),
            Point2::new(0.0, 1.0),
            Point2::new(1.0, 1.0),
            Point2::new(1.0, 0.0),
        ];
        assert!(signed_area(&order_quad(q)) > 0.0);
    }
}

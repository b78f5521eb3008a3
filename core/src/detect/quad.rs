//! From a ring component to a first quadrilateral: the convex hull of its
//! run ends, and the largest-area quadrilateral on the hull's vertices.
//! Its corners are within a pixel or so of the frame's outer corners; the
//! edge stage refines them.

use nalgebra::Point2;

use super::components::Component;
use super::threshold::Run;

fn cross(o: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

/// Convex hull (Andrew's monotone chain) of the outer pixel corners of a
/// component's runs, counter-clockwise in a y-up sense (positive shoelace
/// area in image coordinates means clockwise on screen; see [`order_quad`]).
pub fn hull(c: &Component, runs: &[Run], pts: &mut Vec<Point2<f64>>, out: &mut Vec<Point2<f64>>) {
    pts.clear();
    for &i in &c.runs {
        let r = runs[i as usize];
        let y = f64::from(r.y);
        pts.push(Point2::new(f64::from(r.x0) - 0.5, y - 0.5));
        pts.push(Point2::new(f64::from(r.x0) - 0.5, y + 0.5));
        pts.push(Point2::new(f64::from(r.x1) + 0.5, y - 0.5));
        pts.push(Point2::new(f64::from(r.x1) + 0.5, y + 0.5));
    }
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    out.clear();
    if pts.len() < 3 {
        out.extend_from_slice(pts);
        return;
    }
    for &p in pts.iter() {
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
}

fn tri_area(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    cross(a, b, c).abs() * 0.5
}

/// The largest-area quadrilateral whose corners are vertices of the convex
/// polygon `h`, and its area. O(n^2) with rotating pointers.
pub fn max_area_quad(h: &[Point2<f64>]) -> Option<([Point2<f64>; 4], f64)> {
    let n = h.len();
    if n < 4 {
        return None;
    }
    let at = |i: usize| h[i % n];
    let mut best = 0.0;
    let mut best_q = [h[0]; 4];
    for i in 0..n {
        let mut j = i + 1;
        let mut l = i + 3;
        for k in i + 2..i + n - 1 {
            // Best j in (i, k): maximises the triangle i-j-k.
            if j <= i || j >= k {
                j = i + 1;
            }
            while j + 1 < k && tri_area(at(i), at(j + 1), at(k)) >= tri_area(at(i), at(j), at(k)) {
                j += 1;
            }
            if l <= k {
                l = k + 1;
            }
            while l + 1 < i + n
                && tri_area(at(k), at(l + 1), at(i)) >= tri_area(at(k), at(l), at(i))
            {
                l += 1;
            }
            if l >= i + n {
                continue;
            }
            let area = tri_area(at(i), at(j), at(k)) + tri_area(at(k), at(l), at(i));
            if area > best {
                best = area;
                best_q = [at(i), at(j), at(k), at(l)];
            }
        }
    }
    (best > 0.0).then_some((best_q, best))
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
    fn max_area_quad_of_an_octagon_like_hull() {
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
        let (_, area) = max_area_quad(&h).unwrap();
        // The best quad on these vertices: e.g. (0,1),(9,0),(10,9),(1,10) = 82.
        assert!((area - 82.0).abs() < 1e-9, "{area}");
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

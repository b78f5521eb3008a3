//! The bundle adjustment: sparse Levenberg–Marquardt over the cameras and
//! the free markers, cameras eliminated by the Schur complement, the
//! markers' reduced system solved by sparse Cholesky (nalgebra-sparse).
//!
//! Perturbations act on the left: a camera's `camera_from_floor` takes
//! `p_c' = exp(w) p_c + dt` (the solver's convention, `pose::project`), a
//! marker's `floor_from_marker` takes `p_f' = exp(w) p_f + dt` in the
//! floor frame.

use std::collections::HashMap;

use nalgebra::{
    DMatrix, Isometry3, Matrix2x6, Matrix3, Matrix6, Point2, Point3, Translation3, UnitQuaternion,
    Vector2, Vector3, Vector6,
};
use nalgebra_sparse::factorization::CscCholesky;
use nalgebra_sparse::{CooMatrix, CscMatrix};

use super::init::Placed;
use super::{CeilingPrior, SurveyConfig, SurveyError, SurveyFrame};
use crate::camera::CameraModel;
use crate::map::BuildingMap;
use crate::pose::project::project_with_jacobian;

/// Marker types whose corner bias is estimated (the first of the map's):
/// two unknowns each, the bias at the image centre and its growth with the
/// square of the distance from it.
pub(super) const BIAS_TYPES: usize = 2;
/// Unknowns of one type's corner bias: at the image centre, and its
/// growth with the squared and the fourth power of the distance from it.
const BIAS_TERMS: usize = 3;

/// Added to every diagonal entry of the normal equations: far below what
/// one point gives (about 1e7 per metre squared), it keeps a pose that
/// nothing constrains solvable (and its covariance huge).
const FLOOR: f64 = 1e-6;

/// Rounds of outlier dropping at most.
const MAX_ROUNDS: usize = 3;
/// The adjustment has converged when an iteration lowers the cost by less
/// than this share.
const CONVERGED: f64 = 1e-10;

/// What the adjustment gives back, by marker of [`Placed::markers`].
pub(super) struct Adjusted {
    pub poses: Vec<Isometry3<f64>>,
    pub frames: Vec<usize>,
    pub rms_sigmas: Vec<f64>,
    pub covariances: Vec<Matrix6<f64>>,
    pub cameras: usize,
    pub points: usize,
    pub points_dropped: usize,
    pub iterations: usize,
    pub rms_px: f64,
    pub variance_factor: f64,
    /// By marker type (the first [`BIAS_TYPES`]): the corners' estimated
    /// outward bias, pixels, at the image centre and its growth to the
    /// diagonal's end, if its corners were in the adjustment.
    pub corner_bias_px: Vec<Option<[f64; 3]>>,
}

/// One measured point.
#[derive(Debug, Clone, Copy)]
struct Point {
    /// The point in its marker's frame.
    local: Vector3<f64>,
    px: Point2<f64>,
    /// `1 / sigma`.
    weight: f64,
    /// For a corner, the unit vector from its marker's image centre out
    /// through it (a corner bias moves it along this); zero for a cell.
    outward: Vector2<f64>,
    /// Its squared distance from the principal point, in units of half
    /// the image's diagonal (the bias grows with it: thinner, dimmer,
    /// more foreshortened frames near the edge).
    radial2: f64,
}

impl Point {
    /// The bias's shift of this point, pixels, under the type's biases
    /// `(at the centre, growth)`.
    fn shift(&self, bias: [f64; BIAS_TERMS]) -> Vector2<f64> {
        self.outward * (bias[0] + self.radial2 * (bias[1] + bias[2] * self.radial2))
    }
}

/// The points of one marker in one camera.
#[derive(Debug, Clone)]
struct Observation {
    camera: usize,
    marker: usize,
    /// The marker's type, if its corner bias is modelled (the first
    /// [`BIAS_TYPES`] types).
    slot: Option<usize>,
    points: Vec<Point>,
}

/// The problem's state: the poses being adjusted.
#[derive(Debug, Clone)]
struct Poses {
    cameras: Vec<Isometry3<f64>>,
    markers: Vec<Isometry3<f64>>,
    /// The corners' outward bias by type, pixels: at `2 t` the bias at the
    /// image centre, at `2 t + 1` its growth to the diagonal's end.
    bias: Vector6<f64>,
}

/// The left perturbation `[dt, w]` applied to a pose.
fn perturbed(pose: &Isometry3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5]));
    let t = rot * pose.translation.vector + Vector3::new(delta[0], delta[1], delta[2]);
    Isometry3::from_parts(Translation3::from(t), rot * pose.rotation)
}

/// The skew matrix of `v` (`[v]x u = v x u`).
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The Huber loss of an error of `e` sigmas and its IRLS weight.
fn huber(e: f64, k: f64) -> (f64, f64) {
    if e <= k {
        (0.5 * e * e, 1.0)
    } else {
        (k * e - 0.5 * k * k, k / e)
    }
}

/// A point's error in sigmas (scaled residual), `None` if it does not
/// project.
fn residual(
    camera: &CameraModel,
    cam: &Isometry3<f64>,
    marker: &Isometry3<f64>,
    p: &Point,
    bias: [f64; BIAS_TERMS],
) -> Option<Vector2<f64>> {
    let pc = cam * (marker * Point3::from(p.local));
    let px = camera.project(&pc.coords)?;
    Some((px + p.shift(bias) - p.px) * p.weight)
}

/// The corner bias of an observation's type, `(at the centre, growth)`.
fn bias_of(poses: &Poses, slot: Option<usize>) -> [f64; BIAS_TERMS] {
    slot.map_or([0.0; BIAS_TERMS], |t| {
        std::array::from_fn(|i| poses.bias[BIAS_TERMS * t + i])
    })
}

/// The ceiling prior's residuals of a marker at `pose` (in sigmas): its
/// height above the plane, and its normal's tilt from straight down (two
/// components; none for a marker that does not face down), with their
/// Jacobians in the marker's perturbation `[dt, w]`.
fn ceiling_residuals(
    prior: &CeilingPrior,
    plane_z: f64,
    pose: &Isometry3<f64>,
) -> Vec<(f64, Vector6<f64>)> {
    let t = pose.translation.vector;
    let mut out = vec![(
        (t.z - plane_z) / prior.sigma_m,
        Vector6::new(0.0, 0.0, 1.0, t.y, -t.x, 0.0) / prior.sigma_m,
    )];
    let n = pose.rotation * Vector3::z();
    if n.z < 0.0 {
        // d n = w x n = -[n]x w.
        let j = -skew(&n);
        for row in 0..2 {
            out.push((
                n[row] / prior.sigma_rad,
                Vector6::new(0.0, 0.0, 0.0, j[(row, 0)], j[(row, 1)], j[(row, 2)])
                    / prior.sigma_rad,
            ));
        }
    }
    out
}

/// The linearized problem at one state.
struct Linear {
    /// By camera: `J_c^T J_c` and `J_c^T r`.
    u: Vec<Matrix6<f64>>,
    gc: Vec<Vector6<f64>>,
    /// By free marker: `J_m^T J_m` and `J_m^T r`.
    v: Vec<Matrix6<f64>>,
    gm: Vec<Vector6<f64>>,
    /// By observation of a free marker: `J_c^T J_m`.
    w: Vec<Option<Matrix6<f64>>>,
    /// By camera: `J_c^T J_b` (the corner biases, columns by slot).
    wb: Vec<Matrix6<f64>>,
    /// By free marker: `J_m^T J_b`.
    vb: Vec<Matrix6<f64>>,
    /// `J_b^T J_b` and `J_b^T r`.
    bb: Matrix6<f64>,
    gb: Vector6<f64>,
}

struct Problem<'a> {
    camera: &'a CameraModel,
    observations: Vec<Observation>,
    /// By marker: its index among the free markers, `None` for an anchor.
    free: Vec<Option<usize>>,
    free_count: usize,
    /// Observation indices of each camera.
    by_camera: Vec<Vec<usize>>,
    huber_k: f64,
    /// The bias unknowns estimated (those of a type with corners in the
    /// problem, when biases are estimated at all), as in [`Poses::bias`].
    bias_free: [bool; 6],
    /// The ceiling prior, with each marker's plane height (by marker).
    ceiling: Option<(CeilingPrior, Vec<f64>)>,
}

impl Problem<'_> {
    /// The total robust cost.
    fn cost(&self, poses: &Poses) -> f64 {
        let mut cost = 0.0;
        for o in &self.observations {
            let (c, m) = (&poses.cameras[o.camera], &poses.markers[o.marker]);
            let b = bias_of(poses, o.slot);
            for p in &o.points {
                if let Some(r) = residual(self.camera, c, m, p, b) {
                    cost += huber(r.norm(), self.huber_k).0;
                }
            }
        }
        if let Some((prior, plane_z)) = &self.ceiling {
            for (k, pose) in poses.markers.iter().enumerate() {
                if self.free[k].is_some() {
                    for (r, _) in ceiling_residuals(prior, plane_z[k], pose) {
                        cost += 0.5 * r * r;
                    }
                }
            }
        }
        cost
    }

    /// Whether the corner biases are unknowns.
    fn has_bias(&self) -> bool {
        self.bias_free.iter().any(|&b| b)
    }

    fn linearize(&self, poses: &Poses) -> Linear {
        let nc = poses.cameras.len();
        let mut lin = Linear {
            u: vec![Matrix6::zeros(); nc],
            gc: vec![Vector6::zeros(); nc],
            v: vec![Matrix6::zeros(); self.free_count],
            gm: vec![Vector6::zeros(); self.free_count],
            w: Vec::with_capacity(self.observations.len()),
            wb: vec![Matrix6::zeros(); nc],
            vb: vec![Matrix6::zeros(); self.free_count],
            bb: Matrix6::zeros(),
            gb: Vector6::zeros(),
        };
        for o in &self.observations {
            let cam = &poses.cameras[o.camera];
            let marker = &poses.markers[o.marker];
            let r_c = cam.rotation.to_rotation_matrix().into_inner();
            let free = self.free[o.marker];
            let bias = bias_of(poses, o.slot);
            let slot = o.slot.filter(|&t| self.bias_free[BIAS_TERMS * t]);
            let mut w = Matrix6::zeros();
            for p in &o.points {
                let pf = marker * Point3::from(p.local);
                let pc = cam * pf;
                let Some((px, j)) = project_with_jacobian(self.camera, &pc.coords) else {
                    continue;
                };
                let r = (px + p.shift(bias) - p.px) * p.weight;
                let (_, omega) = huber(r.norm(), self.huber_k);
                let jc = Matrix2x6::from_row_slice(&[
                    j[0][0], j[0][1], j[0][2], j[0][3], j[0][4], j[0][5], j[1][0], j[1][1],
                    j[1][2], j[1][3], j[1][4], j[1][5],
                ]) * p.weight;
                lin.u[o.camera] += jc.transpose() * jc * omega;
                lin.gc[o.camera] += jc.transpose() * r * omega;
                // The bias's columns: the corner's outward direction, and
                // that times its squared distance from the centre.
                let jb = slot.map(|t| {
                    let mut jb = Matrix2x6::zeros();
                    let mut power = 1.0;
                    for i in 0..BIAS_TERMS {
                        jb.set_column(BIAS_TERMS * t + i, &(p.outward * (p.weight * power)));
                        power *= p.radial2;
                    }
                    jb
                });
                if let Some(jb) = &jb {
                    lin.wb[o.camera] += jc.transpose() * jb * omega;
                    lin.bb += jb.transpose() * jb * omega;
                    lin.gb += jb.transpose() * r * omega;
                }
                if let Some(f) = free {
                    // d p_c / d [dt, w] of the marker: R_c [I, -[p_f]x].
                    let a = jc.fixed_view::<2, 3>(0, 0) * r_c;
                    let mut jm = Matrix2x6::zeros();
                    jm.fixed_view_mut::<2, 3>(0, 0).copy_from(&a);
                    jm.fixed_view_mut::<2, 3>(0, 3)
                        .copy_from(&(-a * skew(&pf.coords)));
                    lin.v[f] += jm.transpose() * jm * omega;
                    lin.gm[f] += jm.transpose() * r * omega;
                    w += jc.transpose() * jm * omega;
                    if let Some(jb) = &jb {
                        lin.vb[f] += jm.transpose() * jb * omega;
                    }
                }
            }
            lin.w.push(free.map(|_| w));
        }
        if let Some((prior, plane_z)) = &self.ceiling {
            for (k, pose) in poses.markers.iter().enumerate() {
                let Some(f) = self.free[k] else { continue };
                for (r, j) in ceiling_residuals(prior, plane_z[k], pose) {
                    lin.v[f] += j * j.transpose();
                    lin.gm[f] += j * r;
                }
            }
        }
        lin
    }

    /// The damped reduced system `S` and its right-hand side, with each
    /// camera's damped inverse.
    #[allow(clippy::type_complexity)]
    fn reduced(
        &self,
        lin: &Linear,
        lambda: f64,
    ) -> Option<(CscMatrix<f64>, DMatrix<f64>, Vec<Matrix6<f64>>)> {
        let n = self.free_count;
        // The corner biases are one more block, after the markers'.
        let bias = self.has_bias();
        let blocks_n = n + usize::from(bias);
        let damp = |m: &Matrix6<f64>| {
            let mut d = *m;
            for i in 0..6 {
                d[(i, i)] += lambda * m[(i, i)] + FLOOR;
            }
            d
        };
        let mut blocks: HashMap<(usize, usize), Matrix6<f64>> = HashMap::new();
        let mut rhs = DMatrix::zeros(6 * blocks_n, 1);
        for (f, v) in lin.v.iter().enumerate() {
            blocks.insert((f, f), damp(v));
            rhs.fixed_view_mut::<6, 1>(6 * f, 0)
                .copy_from(&(-lin.gm[f]));
            if bias {
                blocks.insert((f, n), lin.vb[f]);
                blocks.insert((n, f), lin.vb[f].transpose());
            }
        }
        if bias {
            let mut bb = damp(&lin.bb);
            for (s, &free) in self.bias_free.iter().enumerate() {
                if !free {
                    // A slot with nothing to estimate stays where it is.
                    bb[(s, s)] = 1.0;
                }
            }
            blocks.insert((n, n), bb);
            rhs.fixed_view_mut::<6, 1>(6 * n, 0).copy_from(&(-lin.gb));
        }
        let mut inverses = Vec::with_capacity(lin.u.len());
        for (c, u) in lin.u.iter().enumerate() {
            let inv = damp(u).cholesky()?.inverse();
            // Y_j = W_cj^T U^-1 for the camera's free markers.
            let mut ys: Vec<(usize, Matrix6<f64>, &Matrix6<f64>)> = self.by_camera[c]
                .iter()
                .filter_map(|&k| {
                    let f = self.free[self.observations[k].marker]?;
                    let w = lin.w[k].as_ref()?;
                    Some((f, w.transpose() * inv, w))
                })
                .collect();
            if bias {
                ys.push((n, lin.wb[c].transpose() * inv, &lin.wb[c]));
            }
            for (fa, ya, _) in &ys {
                let mut r = rhs.fixed_view_mut::<6, 1>(6 * fa, 0);
                r += ya * lin.gc[c];
                for (fb, _, wb) in &ys {
                    *blocks.entry((*fa, *fb)).or_insert_with(Matrix6::zeros) -= ya * *wb;
                }
            }
            inverses.push(inv);
        }
        let mut coo = CooMatrix::new(6 * blocks_n, 6 * blocks_n);
        for ((a, b), m) in &blocks {
            coo.push_matrix(6 * a, 6 * b, m);
        }
        Some((CscMatrix::from(&coo), rhs, inverses))
    }

    /// One damped step from `poses`, or `None` if the system is singular.
    fn step(&self, poses: &Poses, lin: &Linear, lambda: f64) -> Option<Poses> {
        let (s, rhs, inverses) = self.reduced(lin, lambda)?;
        let chol = CscCholesky::factor(&s).ok()?;
        let dm = chol.solve(&rhs);
        if dm.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut next = poses.clone();
        let n = self.free_count;
        let db: Vector6<f64> = if self.has_bias() {
            dm.fixed_view::<6, 1>(6 * n, 0).into_owned()
        } else {
            Vector6::zeros()
        };
        for (s, &free) in self.bias_free.iter().enumerate() {
            if free {
                next.bias[s] += db[s];
            }
        }
        for (k, m) in next.markers.iter_mut().enumerate() {
            if let Some(f) = self.free[k] {
                let d: Vector6<f64> = dm.fixed_view::<6, 1>(6 * f, 0).into_owned();
                *m = perturbed(m, &d);
            }
        }
        for (c, cam) in next.cameras.iter_mut().enumerate() {
            let mut b = -lin.gc[c] - lin.wb[c] * db;
            for &k in &self.by_camera[c] {
                if let (Some(f), Some(w)) = (self.free[self.observations[k].marker], &lin.w[k]) {
                    b -= w * dm.fixed_view::<6, 1>(6 * f, 0);
                }
            }
            *cam = perturbed(cam, &(inverses[c] * b));
        }
        Some(next)
    }

    /// Levenberg–Marquardt from `poses`; the iterations it took.
    fn minimize(&self, poses: &mut Poses, max_iterations: usize) -> Result<usize, SurveyError> {
        let mut lambda = 1e-4;
        let mut cost = self.cost(poses);
        let mut iterations = 0;
        while iterations < max_iterations {
            iterations += 1;
            let lin = self.linearize(poses);
            let mut accepted = false;
            for _ in 0..12 {
                if let Some(next) = self.step(poses, &lin, lambda) {
                    let next_cost = self.cost(&next);
                    if next_cost <= cost {
                        let gain = (cost - next_cost) / cost.max(f64::MIN_POSITIVE);
                        *poses = next;
                        cost = next_cost;
                        lambda = (lambda / 3.0).max(1e-9);
                        accepted = true;
                        if gain < CONVERGED {
                            return Ok(iterations);
                        }
                        break;
                    }
                }
                lambda *= 8.0;
            }
            if !accepted {
                // No damping lowers the cost: at the minimum.
                return Ok(iterations);
            }
        }
        Ok(iterations)
    }

    /// Drops the points beyond `limit` sigmas; how many.
    fn drop_outliers(&mut self, poses: &Poses, limit: f64) -> usize {
        let mut dropped = 0;
        for o in &mut self.observations {
            let (c, m) = (&poses.cameras[o.camera], &poses.markers[o.marker]);
            let b = bias_of(poses, o.slot);
            let before = o.points.len();
            o.points
                .retain(|p| residual(self.camera, c, m, p, b).is_some_and(|r| r.norm() <= limit));
            dropped += before - o.points.len();
        }
        dropped
    }

    /// Each free marker's covariance (unscaled), from the inverse of the
    /// undamped reduced system.
    fn covariances(&self, poses: &Poses) -> Result<Vec<Matrix6<f64>>, SurveyError> {
        let lin = self.linearize(poses);
        // Undamped, but for a floor far below any constraint a point gives
        // (a marker whose every point was dropped keeps a finite, huge
        // covariance rather than a singular system).
        let (s, _, _) = self
            .reduced(&lin, 0.0)
            .ok_or_else(|| SurveyError::Adjustment("a camera's system is singular".into()))?;
        // Where the markers' poses nearly cancel the cameras' (a marker
        // that few points hold), rounding can leave the system a hair from
        // positive definite: a floor on the diagonal, raised until it
        // factors, keeps those markers' covariances finite and huge (they
        // are reported as too weakly constrained) and leaves the others'.
        // The floor is relative to the system's largest diagonal entry,
        // from 1e-12 up to 1e-6 of it: a camera that saw one marker by its
        // corners alone leaves its block nearly singular, and an absolute
        // floor is lost beside entries of 1e9.
        let largest = s
            .triplet_iter()
            .filter(|(r, c, _)| r == c)
            .map(|(_, _, v)| v.abs())
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        let mut floor = 0.0;
        let chol = loop {
            let mut floored = s.clone();
            if floor > 0.0 {
                for (row, col, v) in floored.triplet_iter_mut() {
                    if row == col {
                        *v += floor;
                    }
                }
            }
            match CscCholesky::factor(&floored) {
                Ok(chol) => break chol,
                Err(e) if floor >= 1e-6 * largest => {
                    return Err(SurveyError::Adjustment(format!(
                        "the markers' system is singular ({e:?})"
                    )));
                }
                Err(_) => {
                    floor = if floor == 0.0 {
                        1e-12 * largest
                    } else {
                        floor * 10.0
                    }
                }
            }
        };
        let n = self.free_count;
        let size = s.nrows();
        let mut out = vec![Matrix6::zeros(); n];
        // Columns of S^-1 in chunks, keeping the diagonal blocks.
        const CHUNK: usize = 16;
        for first in (0..n).step_by(CHUNK) {
            let count = CHUNK.min(n - first);
            let mut e = DMatrix::zeros(size, 6 * count);
            for j in 0..6 * count {
                e[(6 * first + j, j)] = 1.0;
            }
            let x = chol.solve(&e);
            for k in 0..count {
                out[first + k] = x.fixed_view::<6, 6>(6 * (first + k), 6 * k).into_owned();
            }
        }
        Ok(out)
    }
}

/// The points of a detection, in its marker's frame, with their weights:
/// its corners, and its cells' centres if `config` takes them (their
/// sigmas scaled by its factor).
fn points_of(
    camera: &CameraModel,
    map: &BuildingMap,
    placed: &crate::map::PlacedMarker,
    d: &crate::detection::Detection,
    config: &SurveyConfig,
) -> Vec<Point> {
    let min_sigma_px = config.min_sigma_px;
    let half_diagonal = 0.5 * f64::from(camera.width).hypot(f64::from(camera.height));
    let radial2 = |px: &Point2<f64>| {
        ((px.x - camera.cx).powi(2) + (px.y - camera.cy).powi(2)) / (half_diagonal * half_diagonal)
    };
    let shape = map.shape(placed);
    let weight = |s: f64| {
        1.0 / if s.is_finite() && s > 0.0 {
            s.max(min_sigma_px)
        } else {
            0.5
        }
    };
    let centre = d
        .corners_px
        .iter()
        .fold(Vector2::zeros(), |a, p| a + p.coords)
        / 4.0;
    let mut out: Vec<Point> = shape
        .corners_m()
        .iter()
        .zip(&d.corners_px)
        .zip(&d.corner_sigma_px)
        .map(|((xy, px), s)| Point {
            local: Vector3::new(xy[0], xy[1], 0.0),
            px: *px,
            weight: weight(*s),
            outward: (px.coords - centre)
                .try_normalize(1e-9)
                .unwrap_or_else(Vector2::zeros),
            radial2: radial2(px),
        })
        .collect();
    let (cells, factor) = match config.cell_sigma_factor {
        Some(f) if f.is_finite() && f > 0.0 => (&d.cells_px[..], f),
        _ => (&[][..], 1.0),
    };
    for c in cells {
        if placed.cells.get(c.row, c.col) {
            let [x, y] = shape.cell_centre_m(c.row, c.col);
            out.push(Point {
                local: Vector3::new(x, y, 0.0),
                px: c.centre_px,
                weight: weight(c.sigma_px) / factor,
                outward: Vector2::zeros(),
                radial2: 0.0,
            });
        }
    }
    out
}

/// Adjusts the placement.
pub(super) fn adjust(
    start: &BuildingMap,
    camera: &CameraModel,
    frames: &[SurveyFrame],
    placed: &Placed,
    config: &SurveyConfig,
) -> Result<Adjusted, SurveyError> {
    let index: HashMap<u64, usize> = placed
        .markers
        .iter()
        .enumerate()
        .map(|(k, e)| (e.marker.id, k))
        .collect();
    // The free markers in an order along the floor's longer extent (by
    // floor first), so the reduced system's band stays narrow.
    let mut order: Vec<usize> = (0..placed.markers.len())
        .filter(|&k| !placed.markers[k].anchor)
        .collect();
    let along = |k: usize| {
        placed.markers[k]
            .marker
            .floor_from_marker
            .translation
            .vector
    };
    let (lo, hi) = order.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), &k| (lo.inf(&along(k)), hi.sup(&along(k))),
    );
    let axis = usize::from((hi.y - lo.y) > (hi.x - lo.x));
    order.sort_by(|&a, &b| {
        let (ma, mb) = (&placed.markers[a].marker, &placed.markers[b].marker);
        ma.floor_index
            .cmp(&mb.floor_index)
            .then(along(a)[axis].total_cmp(&along(b)[axis]))
    });
    let mut free = vec![None; placed.markers.len()];
    for (f, &k) in order.iter().enumerate() {
        free[k] = Some(f);
    }

    let mut cameras = Vec::new();
    let mut observations = Vec::new();
    for (fi, frame) in frames.iter().enumerate() {
        let Some(pc) = placed.cameras[fi] else {
            continue;
        };
        let mut obs = Vec::new();
        for d in &frame.detections {
            let Some(&k) = index.get(&d.id) else {
                continue;
            };
            let m = &placed.markers[k].marker;
            if placed.excluded.contains(&(fi, d.id))
                || m.floor_index != pc.floor_index
                || start.shape(m).grid != d.grid
            {
                continue;
            }
            let points = points_of(camera, start, m, d, config);
            obs.push((k, points));
        }
        if obs.is_empty() {
            continue;
        }
        let c = cameras.len();
        cameras.push(pc.camera_from_floor);
        for (k, points) in obs {
            let slot = Some(placed.markers[k].marker.type_index).filter(|&t| t < BIAS_TYPES);
            observations.push(Observation {
                camera: c,
                marker: k,
                slot,
                points,
            });
        }
    }
    let mut by_camera = vec![Vec::new(); cameras.len()];
    for (i, o) in observations.iter().enumerate() {
        by_camera[o.camera].push(i);
    }
    let mut bias_free = [false; 6];
    if config.estimate_corner_bias {
        for o in &observations {
            if let Some(t) = o.slot {
                for i in 0..BIAS_TERMS {
                    bias_free[BIAS_TERMS * t + i] = true;
                }
            }
        }
    }
    let ceiling = config
        .ceiling_plane
        .map(|prior| (prior, plane_heights(placed)));
    let mut problem = Problem {
        camera,
        observations,
        free,
        free_count: order.len(),
        by_camera,
        huber_k: config.huber_sigmas,
        bias_free,
        ceiling,
    };
    let mut poses = Poses {
        cameras,
        markers: placed
            .markers
            .iter()
            .map(|e| e.marker.floor_from_marker)
            .collect(),
        bias: Vector6::zeros(),
    };
    let mut iterations = 0;
    let mut points_dropped = 0;
    for _ in 0..MAX_ROUNDS {
        iterations += problem.minimize(&mut poses, config.max_iterations)?;
        let dropped = problem.drop_outliers(&poses, config.outlier_sigmas);
        points_dropped += dropped;
        if dropped == 0 {
            break;
        }
    }

    // Figures at the end.
    let n_markers = placed.markers.len();
    let mut sq_sigmas = vec![0.0; n_markers];
    let mut count = vec![0usize; n_markers];
    let mut frames_of = vec![0usize; n_markers];
    let (mut sq_px, mut weighted_sq, mut points) = (0.0, 0.0, 0usize);
    for o in &problem.observations {
        let (c, m) = (&poses.cameras[o.camera], &poses.markers[o.marker]);
        let b = bias_of(&poses, o.slot);
        let mut any = false;
        for p in &o.points {
            if let Some(r) = residual(camera, c, m, p, b) {
                let e2 = r.norm_squared();
                sq_sigmas[o.marker] += e2;
                count[o.marker] += 1;
                sq_px += e2 / (p.weight * p.weight);
                let (_, omega) = huber(e2.sqrt(), problem.huber_k);
                weighted_sq += omega * e2;
                points += 1;
                any = true;
            }
        }
        frames_of[o.marker] += usize::from(any);
    }
    let unknowns = 6 * (poses.cameras.len() + problem.free_count)
        + problem.bias_free.iter().filter(|&&b| b).count();
    let dof = (2 * points).saturating_sub(unknowns).max(1);
    let variance_factor = weighted_sq / dof as f64;
    let free_covariances = if problem.free_count > 0 {
        problem.covariances(&poses)?
    } else {
        Vec::new()
    };
    let covariances = (0..n_markers)
        .map(|k| {
            problem.free[k].map_or_else(Matrix6::zeros, |f| {
                position_and_rotation(&poses.markers[k], &free_covariances[f]) * variance_factor
            })
        })
        .collect();
    let rms_sigmas = (0..n_markers)
        .map(|k| (sq_sigmas[k] / count[k].max(1) as f64).sqrt())
        .collect();
    let corner_bias_px = (0..start.marker_types.len().min(BIAS_TYPES))
        .map(|t| problem.bias_free[BIAS_TERMS * t].then(|| bias_of(&poses, Some(t))))
        .collect();
    Ok(Adjusted {
        poses: poses.markers,
        frames: frames_of,
        rms_sigmas,
        covariances,
        cameras: poses.cameras.len(),
        points,
        points_dropped,
        iterations,
        rms_px: (sq_px / points.max(1) as f64).sqrt(),
        variance_factor,
        corner_bias_px,
    })
}

/// A marker's covariance in its perturbation `[dt, w]` (which turns the
/// marker about the floor's origin) as the covariance of its position and
/// rotation: the position moves by `dt + w x t = dt - [t]x w`.
fn position_and_rotation(pose: &Isometry3<f64>, perturbation: &Matrix6<f64>) -> Matrix6<f64> {
    let mut jacobian = Matrix6::identity();
    jacobian
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-skew(&pose.translation.vector)));
    jacobian * perturbation * jacobian.transpose()
}

/// Each marker's ceiling height for the ceiling prior: the mean height of
/// its floor's anchors (a floor without anchors: the median of its
/// markers' first placements).
fn plane_heights(placed: &Placed) -> Vec<f64> {
    let mut by_floor: HashMap<usize, Vec<f64>> = HashMap::new();
    for e in placed.markers.iter().filter(|e| e.anchor) {
        by_floor
            .entry(e.marker.floor_index)
            .or_default()
            .push(e.marker.floor_from_marker.translation.z);
    }
    let mut heights: HashMap<usize, f64> = by_floor
        .into_iter()
        .map(|(f, z)| (f, z.iter().sum::<f64>() / z.len() as f64))
        .collect();
    let mut rest: HashMap<usize, Vec<f64>> = HashMap::new();
    for e in &placed.markers {
        if !heights.contains_key(&e.marker.floor_index) {
            rest.entry(e.marker.floor_index)
                .or_default()
                .push(e.marker.floor_from_marker.translation.z);
        }
    }
    for (f, mut z) in rest {
        z.sort_by(f64::total_cmp);
        heights.insert(f, z[z.len() / 2]);
    }
    placed
        .markers
        .iter()
        .map(|e| heights[&e.marker.floor_index])
        .collect()
}

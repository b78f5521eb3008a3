//! The pose solver: from the detections of one frame pair, the camera's
//! pose in a floor frame, its floor, zones and uncertainty.
//!
//! 1. Each detection of a map marker gives its points (four corners and the
//!    set cell centres) in the floor frame and two IPPE hypotheses.
//! 2. The floor with the clear majority of markers is solved; markers of
//!    other floors must be outliers against it, else the pair is a
//!    conflict.
//! 3. Consensus: the hypothesis that best explains all markers (truncated
//!    cost) starts a joint Levenberg–Marquardt solve on the markers it
//!    explains; then markers whose residuals fail a chi-square test are
//!    dropped one at a time, consistent ones added back, and re-solved.
//! 4. Ambiguity: the best other local solution is refined as well; the data
//!    decides if it can, else the prior pose, else both are reported.
//! 5. Covariance from `J^T W J`, accuracy radius, zones.
//!
//! Steps 3 and 4 (the search for the pose among the hypotheses) are
//! `search.rs`'s; the rest is here.

mod search;
#[cfg(test)]
mod tests;

use nalgebra::{Isometry3, Matrix6, Point3, SMatrix, Translation3, Vector2, Vector6};

use super::consensus::{MarkerStats, OutlierTest, Verdict, robust_scale2};
use super::covariance::{
    MIN_SHIFT_MARKERS, MarkerResiduals, floor_covariance, horizontal_radius_m, sigma_scale2,
    variance_components,
};
use super::fix::{Ambiguity, DropReason, DroppedMarker, Fix, FloorCount, NoFix, PoseCandidate};
use super::ippe::{PlanarPose, PlanePoint, ippe};
use super::lm::{LmResult, refine};
use super::project::{
    Frame, ObsPoint, project, project_with_jacobian, residuals, residuals_with_corners,
};
use crate::camera::CameraModel;
use crate::detection::Detection;
use crate::map::BuildingMap;

/// The solver's tunables. Every default is documented on its field.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverConfig {
    /// Floor on any point's sigma, pixels (default 0.02). A detector that
    /// claims better is not believed; lower lets the best-measured points
    /// dominate the solve, higher evens the weights out.
    pub min_sigma_px: f64,
    /// Sigma used for a point whose reported sigma is not a positive number,
    /// pixels (default 0.5).
    pub fallback_sigma_px: f64,
    /// Whether the centres of the set cells join the corners in the solve
    /// (default true). They add points (more accuracy) at the cost of time.
    pub use_cell_centres: bool,
    /// Most Levenberg–Marquardt iterations per refinement (default 30). The
    /// solve usually converges in 3 to 6.
    pub max_iterations: usize,
    /// A marker whose corners reproject within this RMS under another
    /// marker's hypothesis counts towards that hypothesis' consensus,
    /// pixels (default 15). It only has to separate gross outliers (a wrong
    /// ID, a moved marker: tens of pixels) from the error of a single-marker
    /// pose; the chi-square test decides after the joint solve.
    pub consensus_rms_px: f64,
    /// Probability that the outlier test keeps a consistent marker, the
    /// chi-square quantile of its residuals (default 0.999). Higher keeps
    /// more slightly-wrong markers; lower drops more good ones.
    pub outlier_confidence: f64,
    /// A marker whose RMS error is below this is never dropped, pixels
    /// (default 2.5): protects against sigmas far too small for a map's
    /// placement error and a camera's calibration error. With 3 mm
    /// placement and 1 % focal error, good markers leave 1–3 px at 1.2 m
    /// (docs/ACCURACY.md); at 1.0 px a third of them were dropped and some
    /// pairs split into "inconsistent" groups. A marker moved by more than
    /// about 1 cm (or a wrong ID) is still caught; lower catches smaller
    /// moves on an exact map.
    pub outlier_min_rms_px: f64,
    /// Chi-square difference (at the scaled sigmas) below which two local
    /// solutions are a real ambiguity that the data cannot settle
    /// (default 9, i.e. a likelihood ratio of about 90).
    pub ambiguity_chi2: f64,
    /// How far, in metres, the prior pose's position may be off
    /// (one sigma, default 0.05); smaller trusts the prior more.
    pub prior_sigma_m: f64,
    /// How far the prior pose's rotation may be off, radians (one sigma,
    /// default 0.05).
    pub prior_sigma_rad: f64,
    /// The floor with most markers is taken only if it has at least this
    /// many times the markers of all other floors together, and they are
    /// all outliers against its pose (default 2.0).
    pub floor_majority_ratio: f64,
    /// One-sigma error of each marker's surveyed position in the map, per
    /// axis, metres (default 0: the map is taken as exact). A marker placed
    /// off moves all its points together, which the pixel residuals cannot
    /// show; with this set, the fix's covariance and accuracy radius
    /// include it (a 3 mm survey, for instance: docs/ACCURACY.md).
    pub placement_sigma_m: f64,
    /// One-sigma relative error of the camera file's focal length (both
    /// `fx` and `fy` scaled together; default 0: the calibration is taken
    /// as exact). A focal length off by 1 % scales every ray's angle from
    /// the axis, which moves the fix by a centimetre or two at ceiling
    /// distance while leaving residuals of a pixel or so; with this set,
    /// the fix's covariance and accuracy radius include it.
    pub focal_sigma_rel: f64,
    /// The accuracy radius is this many sigmas of the x-y position's major
    /// axis (default 2.4477: sqrt of the 95 % chi-square quantile in two
    /// dimensions, so at least 95 % of true positions fall inside).
    pub radius_sigma_factor: f64,
    /// Whether the covariance includes each marker's common image shift as
    /// the fix's own residuals estimate it (default true; needs at least
    /// four markers). Errors shared by all points of one marker (blur and
    /// edge bias that vary across the field, a print or mount slightly
    /// off) do not average down over its points, so a covariance from
    /// independent point sigmas alone is too small: on the two-floor scene
    /// 86 % of true positions fell inside the 95 % radius without it.
    pub marker_shift_from_residuals: bool,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            min_sigma_px: 0.02,
            fallback_sigma_px: 0.5,
            use_cell_centres: true,
            max_iterations: 30,
            consensus_rms_px: 15.0,
            outlier_confidence: 0.999,
            outlier_min_rms_px: 2.5,
            ambiguity_chi2: 9.0,
            prior_sigma_m: 0.05,
            prior_sigma_rad: 0.05,
            floor_majority_ratio: 2.0,
            radius_sigma_factor: 2.4477,
            placement_sigma_m: 0.0,
            focal_sigma_rel: 0.0,
            marker_shift_from_residuals: true,
        }
    }
}

/// A pose to start the joint solve from: a session tracker's prediction
/// for the time of the frame pair, on the tracker's floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmStart {
    /// The floor of the pose, index into `BuildingMap::floors`.
    pub floor_index: usize,
    /// The predicted `floor_from_camera`.
    pub floor_from_camera: Isometry3<f64>,
}

/// The systematic part of a fix's covariance, from
/// [`Solver::systematic_spread`].
#[derive(Debug, Default)]
struct Systematic {
    /// `S` for [`floor_covariance`], `None` when nothing applies.
    spread: Option<Matrix6<f64>>,
    /// The point sigmas' scale squared from the scatter within markers,
    /// when the shifts were estimated.
    scale2: Option<f64>,
    /// The markers' common image shift, one sigma per axis, pixels.
    shift_px: f64,
}

/// One usable detection.
#[derive(Debug, Clone)]
struct MarkerObs {
    /// Marker ID.
    id: u64,
    /// Its floor.
    floor_index: usize,
    /// Its points: `points[start..start + len]`, the four corners first.
    start: usize,
    len: usize,
    /// Inverse of the map's `floor_from_marker`.
    marker_from_floor: Isometry3<f64>,
    /// Its IPPE hypotheses as `camera_from_floor`, where valid.
    hypotheses: [Option<Isometry3<f64>>; 2],
    /// One sigma of its placement per floor axis as the map states it
    /// (zeros when it does not), metres.
    placement_sigma_m: [f64; 3],
}

/// The outcome of the consensus on a set of markers.
#[derive(Debug, Clone)]
struct Consensus {
    lm: LmResult,
    inliers: Vec<usize>,
    outliers: Vec<(usize, DropReason)>,
    /// The members' figures at the outlier loop's last pose (`lm`'s,
    /// unless the final verdicts changed the inliers).
    fits: Option<FitsAt>,
}

/// The solve's pose, the other local solution (with its RMS, pixels) and
/// how the ambiguity between them was settled.
#[derive(Debug, Clone)]
struct Solution {
    lm: LmResult,
    alternative: Option<(LmResult, f64)>,
    ambiguity: Ambiguity,
}

/// Markers' figures at one pose, kept so that the flip check and the
/// fix's RMS do not project the same points again at the same pose.
#[derive(Debug, Clone)]
struct FitsAt {
    /// The `camera_from_floor` pose they were computed at.
    pose: Isometry3<f64>,
    /// Marker `i`'s figures at `by_marker[i]`, if it was among them.
    by_marker: Vec<Option<MarkerStats>>,
}

impl FitsAt {
    /// The figures `stats` of markers (by index, out of `markers`) at `pose`.
    fn new(pose: Isometry3<f64>, markers: usize, stats: &[(usize, MarkerStats)]) -> Self {
        let mut by_marker = vec![None; markers];
        for &(i, s) in stats {
            by_marker[i] = Some(s);
        }
        FitsAt { pose, by_marker }
    }

    /// Marker `i`'s figures, if they were computed at exactly `pose` (the
    /// same bits: a projection at it gives the same numbers).
    fn get(&self, pose: &Isometry3<f64>, i: usize) -> Option<&MarkerStats> {
        let bits = |p: &Isometry3<f64>| {
            let (t, q) = (p.translation.vector, p.rotation.coords);
            [t.x, t.y, t.z, q.x, q.y, q.z, q.w].map(f64::to_bits)
        };
        if bits(&self.pose) != bits(pose) {
            return None;
        }
        self.by_marker.get(i)?.as_ref()
    }
}

/// Both IPPE poses of a marker's square from its corners alone (in the
/// marker's plane, metres; and in pixels, undistorted here).
fn square_poses(
    camera: &CameraModel,
    corners_m: &[[f64; 2]; 4],
    corners_px: &[nalgebra::Point2<f64>; 4],
) -> Result<[PlanarPose; 2], DropReason> {
    let mut plane = [PlanePoint {
        plane_xy: Vector2::zeros(),
        image_n: Vector2::zeros(),
    }; 4];
    for (k, xy) in corners_m.iter().enumerate() {
        plane[k] = PlanePoint {
            plane_xy: Vector2::new(xy[0], xy[1]),
            image_n: camera
                .undistort_pixel(corners_px[k])
                .ok_or(DropReason::OutsideLens)?,
        };
    }
    ippe(&plane).ok_or(DropReason::Degenerate)
}

/// The pose solver. Owns its scratch space: create once, call
/// [`Solver::solve`] for every frame pair.
#[derive(Debug, Clone, Default)]
pub struct Solver {
    config: SolverConfig,
    points: Vec<ObsPoint>,
    markers: Vec<MarkerObs>,
    work: Vec<ObsPoint>,
}

impl Solver {
    /// A solver with this configuration.
    pub fn new(config: SolverConfig) -> Self {
        Solver {
            config,
            ..Solver::default()
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SolverConfig {
        &self.config
    }

    /// The camera's fix from the detections of one frame pair.
    ///
    /// `prior` is a predicted `floor_from_camera` in the frame of the floor
    /// being solved (the tracker's floor); it settles pose ambiguities the
    /// data cannot. Detections of IDs the map does not hold are ignored and
    /// reported in [`Fix::dropped`].
    pub fn solve(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        detections: &[Detection],
        prior: Option<&Isometry3<f64>>,
    ) -> Result<Fix, NoFix> {
        self.solve_warm(map, camera, detections, prior, None)
    }

    /// [`Solver::solve`], started from a tracked pose where it explains the
    /// data: when `warm` lies on the floor being solved and every marker of
    /// that floor reprojects within `consensus_rms_px` of its detection at
    /// it, the joint solve starts there with all of them, and the search of
    /// the best single-marker hypothesis (quadratic in the markers) is
    /// skipped. The outlier loop, the ambiguity check, the covariance and
    /// every refusal are those of `solve`; where `warm` does not explain
    /// every marker (a moved marker, a wrong ID, a jump), the solve is
    /// exactly `solve`'s.
    pub fn solve_warm(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        detections: &[Detection],
        prior: Option<&Isometry3<f64>>,
        warm: Option<&WarmStart>,
    ) -> Result<Fix, NoFix> {
        if detections.is_empty() {
            return Err(NoFix::NoDetections);
        }
        let mut dropped = self.add_detections(map, camera, detections);
        if self.markers.is_empty() {
            return Err(NoFix::NoKnownMarkers { dropped });
        }
        let floors = self.floors_by_size();
        let (floor_index, members) = (floors[0].0, floors[0].1.clone());
        let others: usize = floors[1..].iter().map(|(_, v)| v.len()).sum();
        if (members.len() as f64) < self.config.floor_majority_ratio * others as f64 {
            return Err(self.floor_conflict(map, &floors));
        }

        let warm = warm
            .filter(|w| w.floor_index == floor_index)
            .map(|w| w.floor_from_camera.inverse());
        let chosen = self.choose_group(camera, &members, prior, warm.as_ref(), &dropped)?;
        let (lm, alternative, ambiguity) = self.settle_ambiguity(
            camera,
            chosen.lm,
            &chosen.inliers,
            prior,
            chosen.fits.as_ref(),
        );
        for (i, reason) in &chosen.outliers {
            dropped.push(DroppedMarker {
                id: self.markers[*i].id,
                reason: reason.clone(),
            });
        }

        self.drop_other_floors(map, camera, &floors, &lm, &chosen.inliers, &mut dropped)?;
        let solution = Solution {
            lm,
            alternative,
            ambiguity,
        };
        self.assemble(map, camera, floor_index, &chosen, solution, dropped)
    }

    /// Starts a solve: the points and hypotheses of every usable detection;
    /// the unusable ones, with why.
    fn add_detections(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        detections: &[Detection],
    ) -> Vec<DroppedMarker> {
        self.points.clear();
        self.markers.clear();
        let mut dropped = Vec::new();
        for det in detections {
            if let Err(reason) = self.add_detection(map, camera, det) {
                dropped.push(DroppedMarker { id: det.id, reason });
            }
        }
        dropped
    }

    /// The markers' floors, each with its markers, most markers first.
    fn floors_by_size(&self) -> Vec<(usize, Vec<usize>)> {
        let mut floors: Vec<(usize, Vec<usize>)> = Vec::new();
        for (i, m) in self.markers.iter().enumerate() {
            match floors.iter_mut().find(|(f, _)| *f == m.floor_index) {
                Some((_, v)) => v.push(i),
                None => floors.push((m.floor_index, vec![i])),
            }
        }
        floors.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
        floors
    }

    /// The refusal of a solve whose markers disagree on the floor.
    fn floor_conflict(&self, map: &BuildingMap, floors: &[(usize, Vec<usize>)]) -> NoFix {
        NoFix::FloorConflict {
            floors: floors
                .iter()
                .map(|(f, v)| FloorCount {
                    floor_index: *f,
                    floor_id: map.floors.get(*f).map(|x| x.id.clone()).unwrap_or_default(),
                    markers: v.iter().map(|&i| self.markers[i].id).collect(),
                })
                .collect(),
        }
    }

    /// Markers of other floors than the first of `floors` (the solved one)
    /// must be outliers against the pose `lm` solved on `inliers`: each is
    /// dropped, or the solve refused as a floor conflict if one fits.
    fn drop_other_floors(
        &self,
        map: &BuildingMap,
        camera: &CameraModel,
        floors: &[(usize, Vec<usize>)],
        lm: &LmResult,
        inliers: &[usize],
        dropped: &mut Vec<DroppedMarker>,
    ) -> Result<(), NoFix> {
        let floor_index = floors[0].0;
        let elevation = |f: usize| map.floors.get(f).map_or(0.0, |x| x.elevation_m);
        for (other_floor, list) in &floors[1..] {
            let shift =
                Translation3::new(0.0, 0.0, elevation(*other_floor) - elevation(floor_index));
            let pose = lm.camera_from_floor * shift;
            for &i in list {
                let s = self.stats(camera, &pose, i);
                let scale2 = sigma_scale2(lm.chi2, self.point_count(inliers) * 2);
                if self.outlier_test().verdict(&s, scale2) == Verdict::Inlier {
                    return Err(self.floor_conflict(map, floors));
                }
                dropped.push(DroppedMarker {
                    id: self.markers[i].id,
                    reason: DropReason::OtherFloor {
                        floor_index: *other_floor,
                        rms_px: s.rms_px(),
                    },
                });
            }
        }
        Ok(())
    }

    /// Adds a detection's points and hypotheses, or says why it is unusable.
    fn add_detection(
        &mut self,
        map: &BuildingMap,
        camera: &CameraModel,
        det: &Detection,
    ) -> Result<(), DropReason> {
        let pm = map.marker(det.id).ok_or(DropReason::NotInMap)?;
        let shape = map.shape(pm);
        if det.grid != shape.grid {
            return Err(DropReason::GridMismatch {
                detected: det.grid,
                map: shape.grid,
            });
        }
        let sigma = |s: f64| {
            if s.is_finite() && s > 0.0 {
                s.max(self.config.min_sigma_px)
            } else {
                self.config.fallback_sigma_px
            }
        };
        // The hypotheses come from the four corners alone (IPPE of a
        // square, as OpenCV's IPPE_SQUARE): they only start the joint
        // solve, which uses every point; the cells' pixels need no
        // undistortion then.
        let corners_m = shape.corners_m();
        let sols = square_poses(camera, &corners_m, &det.corners_px)?;
        let start = self.points.len();
        let mut push = |xy: [f64; 2], px, s| {
            let p_floor = pm.floor_from_marker * Point3::new(xy[0], xy[1], 0.0);
            self.points.push(ObsPoint {
                p_floor: p_floor.coords,
                px,
                weight: 1.0 / s,
            });
        };
        for (k, xy) in corners_m.iter().enumerate() {
            push(*xy, det.corners_px[k], sigma(det.corner_sigma_px[k]));
        }
        if self.config.use_cell_centres {
            // Only the cells the map's marker sets. Their ideal images lie
            // inside the corners' (a projected square is convex, and so is
            // the lens' valid field), so the corners' check covers them.
            for c in &det.cells_px {
                if pm.cells.get(c.row, c.col) {
                    push(
                        shape.cell_centre_m(c.row, c.col),
                        c.centre_px,
                        sigma(c.sigma_px),
                    );
                }
            }
        }
        let len = self.points.len() - start;
        let marker_from_floor = pm.floor_from_marker.inverse();
        let hypotheses = sols.map(|s| {
            // The camera must be on the reflective side (marker z > 0).
            let centre_m = s.camera_from_plane.inverse() * Point3::origin();
            (centre_m.z > 0.0 && s.rms_n.is_finite())
                .then_some(s.camera_from_plane * marker_from_floor)
        });
        if hypotheses.iter().all(Option::is_none) {
            self.points.truncate(start);
            return Err(DropReason::WrongSide);
        }
        self.markers.push(MarkerObs {
            id: det.id,
            floor_index: pm.floor_index,
            start,
            len,
            marker_from_floor,
            hypotheses,
            placement_sigma_m: pm.uncertainty.map_or([0.0; 3], |u| u.position_sigma_m),
        });
        Ok(())
    }

    fn outlier_test(&self) -> OutlierTest {
        OutlierTest::new(
            self.config.outlier_confidence,
            self.config.outlier_min_rms_px,
        )
    }

    fn point_count(&self, set: &[usize]) -> usize {
        set.iter().map(|&i| self.markers[i].len).sum()
    }

    /// How each of `members` fits a pose, and the robust sigma scale of
    /// those among them that are `inliers`.
    fn stats_and_scale(
        &self,
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        members: &[usize],
        inliers: &[usize],
    ) -> (Vec<(usize, MarkerStats)>, f64) {
        let stats: Vec<(usize, MarkerStats)> = members
            .iter()
            .map(|&j| (j, self.stats(camera, camera_from_floor, j)))
            .collect();
        let scale2 = robust_scale2(
            stats
                .iter()
                .filter(|(j, _)| inliers.contains(j))
                .map(|(_, s)| s.ratio()),
        );
        (stats, scale2)
    }

    /// How marker `i` fits a `camera_from_floor` pose.
    fn stats(
        &self,
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        i: usize,
    ) -> MarkerStats {
        let m = &self.markers[i];
        let frame = Frame::new(camera_from_floor);
        let (sums, corner_sq_px) =
            residuals_with_corners(camera, &frame, &self.points[m.start..m.start + m.len]);
        let (chi2, sq_px) = sums.unwrap_or((f64::INFINITY, f64::INFINITY));
        let centre_f = camera_from_floor.inverse() * Point3::origin();
        let centre_m = m.marker_from_floor * centre_f;
        MarkerStats {
            chi2,
            sq_px,
            corner_sq_px,
            points: m.len,
            wrong_side: centre_m.z <= 0.0,
        }
    }

    /// Plain squared pixel errors of marker `i`'s corners under a pose,
    /// infinite if one does not project.
    fn corner_sq_px(&self, camera: &CameraModel, frame: &Frame, i: usize) -> f64 {
        let m = &self.markers[i];
        let mut sum = 0.0;
        for p in &self.points[m.start..m.start + 4] {
            match project(camera, &frame.in_camera(&p.p_floor)) {
                Some(px) => sum += (px - p.px).norm_squared(),
                None => return f64::INFINITY,
            }
        }
        sum
    }

    /// Joint refinement on a set of markers.
    fn refine_on(
        &mut self,
        camera: &CameraModel,
        start: &Isometry3<f64>,
        set: &[usize],
    ) -> Option<LmResult> {
        self.work.clear();
        for &i in set {
            let m = &self.markers[i];
            self.work
                .extend_from_slice(&self.points[m.start..m.start + m.len]);
        }
        refine(camera, start, &self.work, self.config.max_iterations)
    }

    /// The spread `S` of the systematic errors, at a pose, for
    /// [`floor_covariance`]. Per marker of `set`: its survey error (`B =
    /// sum_i J_i^T W_i A_i`, with `A_i = d px_i / d p_floor = J_i[:, dt]
    /// R_cf`, three axes of `placement_sigma_m`) and its common image shift
    /// (`C = sum_i J_i^T W_i`, since `d px_i / d shift = I`, two axes of the
    /// sigma [`variance_components`] finds in the markers' residuals); for
    /// the whole solve the focal scale (`g = sum_i J_i^T W_i (px_i - c)`,
    /// since `d px / d ln f = px - c`).
    fn systematic_spread(
        &self,
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        set: &[usize],
    ) -> Systematic {
        let (declared, focal) = (self.config.placement_sigma_m, self.config.focal_sigma_rel);
        let shift = self.config.marker_shift_from_residuals && set.len() >= MIN_SHIFT_MARKERS;
        let surveyed = set
            .iter()
            .any(|&i| self.markers[i].placement_sigma_m.iter().any(|&s| s > 0.0));
        if declared <= 0.0 && focal <= 0.0 && !shift && !surveyed {
            return Systematic::default();
        }
        let frame = Frame::new(camera_from_floor);
        let r_cf = camera_from_floor.rotation.to_rotation_matrix().into_inner();
        let mut spread = Matrix6::zeros();
        let mut focal_pull = Vector6::zeros();
        // sum_m C_m C_m^T, to be scaled by the shift's variance once all the
        // markers' residuals have given it.
        let mut shift_spread = Matrix6::zeros();
        let mut residuals = Vec::with_capacity(set.len());
        for &i in set {
            let m = &self.markers[i];
            // Per floor axis: the declared survey error and the map's own
            // sigma of this marker, whichever sources there are.
            let axis_var = m.placement_sigma_m.map(|s| declared * declared + s * s);
            let placement_var = axis_var.iter().sum::<f64>() / 3.0;
            let placement = placement_var.sqrt();
            let mut b = SMatrix::<f64, 6, 3>::zeros();
            let mut c = SMatrix::<f64, 6, 2>::zeros();
            let mut r = MarkerResiduals {
                mean: Vector2::zeros(),
                w2_sum: 0.0,
                chi2: 0.0,
                points: 0,
                declared_var: 0.0,
            };
            for p in &self.points[m.start..m.start + m.len] {
                let Some((px, j)) = project_with_jacobian(camera, &frame.in_camera(&p.p_floor))
                else {
                    continue;
                };
                let jm = SMatrix::<f64, 2, 6>::from_fn(|r, c| j[r][c]);
                let w2 = p.weight * p.weight;
                let j_dt = jm.fixed_view::<2, 3>(0, 0);
                // A source of zero sigma adds exact zeros to the spread:
                // its pull is not summed (the session's default has
                // neither a survey nor a focal error).
                if placement != 0.0 {
                    b += jm.transpose() * j_dt * r_cf * w2;
                }
                c += jm.transpose() * w2;
                let from_centre = Vector2::new(px.x - camera.cx, px.y - camera.cy);
                if focal != 0.0 {
                    focal_pull += jm.transpose() * from_centre * w2;
                }
                let e = p.px - px;
                r.mean += e * w2;
                r.w2_sum += w2;
                r.chi2 += e.norm_squared() * w2;
                r.points += 1;
                // Per axis: the survey error moves this point by `J_dt R_cf
                // e` (|.|_F^2 = |J_dt|_F^2), the focal error by `(px - c)
                // e_f`.
                r.declared_var += (j_dt.norm_squared() * placement * placement
                    + from_centre.norm_squared() * focal * focal)
                    / 2.0;
            }
            if placement != 0.0 {
                let var = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::from(axis_var));
                spread += b * var * b.transpose();
            }
            if r.points > 0 {
                r.mean /= r.w2_sum;
                r.declared_var /= r.points as f64;
                residuals.push(r);
                shift_spread += c * c.transpose();
            }
        }
        if focal != 0.0 {
            spread += focal_pull * focal_pull.transpose() * (focal * focal);
        }
        let components = shift.then(|| variance_components(&residuals)).flatten();
        let (scale2, shift_var) = components.map_or((None, 0.0), |(s, v)| (Some(s), v));
        spread += shift_spread * shift_var;
        Systematic {
            spread: Some(spread),
            scale2,
            shift_px: shift_var.sqrt(),
        }
    }

    /// Marker `i`'s plain squared pixel error sums at a pose, all its
    /// points and its corners alone: from `fits` when they were computed
    /// at that pose.
    fn square_sums(
        &self,
        camera: &CameraModel,
        frame: &Frame,
        camera_from_floor: &Isometry3<f64>,
        fits: Option<&FitsAt>,
        i: usize,
    ) -> (f64, f64) {
        if let Some(f) = fits.and_then(|f| f.get(camera_from_floor, i)) {
            return (f.sq_px, f.corner_sq_px);
        }
        let m = &self.markers[i];
        let (_, sq) = residuals(camera, frame, &self.points[m.start..m.start + m.len])
            .unwrap_or((f64::INFINITY, f64::INFINITY));
        (sq, self.corner_sq_px(camera, frame, i))
    }

    /// The fix from the chosen solution of the consensus `chosen` (its
    /// inliers, and their figures if known at some pose).
    fn assemble(
        &self,
        map: &BuildingMap,
        camera: &CameraModel,
        floor_index: usize,
        chosen: &Consensus,
        solution: Solution,
        dropped: Vec<DroppedMarker>,
    ) -> Result<Fix, NoFix> {
        let (inliers, fits) = (&chosen.inliers[..], chosen.fits.as_ref());
        let Solution {
            lm,
            alternative,
            ambiguity,
        } = solution;
        let floor_from_camera = lm.camera_from_floor.inverse();
        let frame = Frame::new(&lm.camera_from_floor);
        let (mut sq_all, mut sq_corners, mut n_all) = (0.0, 0.0, 0usize);
        let mut per_marker = Vec::with_capacity(inliers.len());
        for &i in inliers {
            let (sq, corners) = self.square_sums(camera, &frame, &lm.camera_from_floor, fits, i);
            sq_all += sq;
            sq_corners += corners;
            n_all += self.markers[i].len;
            per_marker.push((i, (sq / self.markers[i].len.max(1) as f64).sqrt()));
        }
        per_marker.sort_unstable_by_key(|&(i, _)| i);
        let systematic = self.systematic_spread(camera, &lm.camera_from_floor, inliers);
        // With the shifts estimated, the point sigmas scale by the points'
        // scatter about their marker's mean alone, so that what the shifts
        // explain is not counted twice.
        let scale2 = systematic
            .scale2
            .unwrap_or_else(|| sigma_scale2(lm.chi2, 2 * n_all));
        let marker_shift_px = systematic.shift_px;
        let covariance = floor_covariance(
            &lm.hessian,
            &floor_from_camera,
            scale2,
            systematic.spread.as_ref(),
        )
        .ok_or(NoFix::SolveFailed {
            reason: "singular information matrix",
        })?;
        let accuracy_radius_m = horizontal_radius_m(&covariance, self.config.radius_sigma_factor);
        let t = floor_from_camera.translation.vector;
        let zones = map
            .floors
            .get(floor_index)
            .map(|f| {
                f.zones
                    .iter()
                    .filter(|z| z.contains(t.x, t.y))
                    .map(|z| z.id.clone())
                    .collect()
            })
            .unwrap_or_default();
        Ok(Fix {
            floor_index,
            floor_from_camera,
            covariance,
            accuracy_radius_m,
            markers: per_marker
                .iter()
                .map(|&(i, _)| self.markers[i].id)
                .collect(),
            marker_rms_px: per_marker.iter().map(|&(_, rms)| rms).collect(),
            dropped,
            rms_px: (sq_all / n_all.max(1) as f64).sqrt(),
            corner_rms_px: (sq_corners / (4 * inliers.len()).max(1) as f64).sqrt(),
            points: n_all,
            sigma_scale: scale2.sqrt(),
            marker_shift_px,
            zones,
            ambiguity,
            alternative: alternative.map(|(a, rms_px)| PoseCandidate {
                floor_from_camera: a.camera_from_floor.inverse(),
                rms_px,
                chi2: a.chi2,
            }),
        })
    }
}

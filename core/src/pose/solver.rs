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

use nalgebra::{Isometry3, Matrix6, Point3, SMatrix, Translation3, Vector2, Vector6};

use super::consensus::{MarkerStats, OutlierTest, Verdict, chi2_quantile, robust_scale2};
use super::covariance::{
    MIN_SHIFT_MARKERS, MarkerResiduals, floor_covariance, horizontal_radius_m, sigma_scale2,
    variance_components,
};
use super::fix::{Ambiguity, DropReason, DroppedMarker, Fix, FloorCount, NoFix, PoseCandidate};
use super::ippe::{PlanarPose, PlanePoint, ippe};
use super::lm::{LmResult, refine};
use super::project::{Frame, ObsPoint, project, project_with_jacobian, residuals};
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
}

/// The outcome of the consensus on a set of markers.
#[derive(Debug, Clone)]
struct Consensus {
    lm: LmResult,
    inliers: Vec<usize>,
    outliers: Vec<(usize, DropReason)>,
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

/// One round of the outlier loop: the worst failing inlier dropped, every
/// passing outsider added back.
fn next_inliers(verdicts: &[(usize, MarkerStats, Verdict)], inliers: &[usize]) -> Vec<usize> {
    let worst = verdicts
        .iter()
        .filter(|(j, _, _)| inliers.contains(j))
        .filter_map(|(j, _, v)| match v {
            Verdict::Inlier => None,
            Verdict::WrongSide => Some((*j, f64::INFINITY)),
            Verdict::Outlier { excess, .. } => Some((*j, *excess)),
        })
        .max_by(|a, b| a.1.total_cmp(&b.1));
    let mut next: Vec<usize> = verdicts
        .iter()
        .filter(|(j, _, v)| inliers.contains(j) || *v == Verdict::Inlier)
        .map(|(j, _, _)| *j)
        .collect();
    if let Some((w, _)) = worst {
        next.retain(|&j| j != w);
    }
    next
}

/// The final verdicts against the final pose: inliers stay unless the
/// camera is behind them; the others are outliers with their figures.
/// Returns the markers kept and the outliers.
fn final_verdicts(
    test: &OutlierTest,
    stats: &[(usize, MarkerStats)],
    scale2: f64,
    inliers: &[usize],
) -> (Vec<usize>, Vec<(usize, DropReason)>) {
    let mut outliers = Vec::new();
    let mut kept = Vec::new();
    for &(j, s) in stats {
        match test.verdict(&s, scale2) {
            Verdict::WrongSide => outliers.push((j, DropReason::WrongSide)),
            _ if inliers.contains(&j) => kept.push(j),
            v => {
                let threshold = match v {
                    Verdict::Outlier { threshold, .. } => threshold,
                    _ => chi2_quantile(s.dof(), test.confidence) * scale2,
                };
                outliers.push((
                    j,
                    DropReason::Outlier {
                        rms_px: s.rms_px(),
                        chi2: s.chi2,
                        threshold,
                    },
                ));
            }
        }
    }
    (kept, outliers)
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
        let (lm, alternative, ambiguity) =
            self.settle_ambiguity(camera, chosen.lm, &chosen.inliers, prior);
        for (i, reason) in &chosen.outliers {
            dropped.push(DroppedMarker {
                id: self.markers[*i].id,
                reason: reason.clone(),
            });
        }

        self.drop_other_floors(map, camera, &floors, &lm, &chosen.inliers, &mut dropped)?;
        self.assemble(
            map,
            camera,
            floor_index,
            &chosen.inliers,
            lm,
            alternative,
            ambiguity,
            dropped,
        )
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
        });
        Ok(())
    }

    fn outlier_test(&self) -> OutlierTest {
        OutlierTest {
            confidence: self.config.outlier_confidence,
            min_rms_px: self.config.outlier_min_rms_px,
        }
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
        let (chi2, sq_px) = residuals(camera, &frame, &self.points[m.start..m.start + m.len])
            .unwrap_or((f64::INFINITY, f64::INFINITY));
        let centre_f = camera_from_floor.inverse() * Point3::origin();
        let centre_m = m.marker_from_floor * centre_f;
        MarkerStats {
            chi2,
            sq_px,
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

    /// Consensus on `members`, and, when no majority emerges, the prior's
    /// choice between the two groups.
    fn choose_group(
        &mut self,
        camera: &CameraModel,
        members: &[usize],
        prior: Option<&Isometry3<f64>>,
        warm: Option<&Isometry3<f64>>,
        dropped: &[DroppedMarker],
    ) -> Result<Consensus, NoFix> {
        let first = self.consensus(camera, members, warm)?;
        if first.outliers.len() < first.inliers.len() {
            return Ok(first);
        }
        // No majority: the rejected markers may be a group of their own.
        let rest: Vec<usize> = first.outliers.iter().map(|(i, _)| *i).collect();
        let second = self.consensus(camera, &rest, None).ok();
        let ids = |v: &[usize]| v.iter().map(|&i| self.markers[i].id).collect::<Vec<_>>();
        let mut groups = vec![ids(&first.inliers)];
        if let Some(s) = &second {
            groups.push(ids(&s.inliers));
        }
        let inconsistent = NoFix::Inconsistent {
            groups,
            dropped: dropped.to_vec(),
        };
        let Some(prior) = prior else {
            return Err(inconsistent);
        };
        // The prior chooses, if one group is near it (3 sigma in both).
        let near = |c: &Consensus| {
            let d2 = self.prior_d2(&c.lm.camera_from_floor, prior);
            (d2 <= 2.0 * 9.0).then_some(d2)
        };
        let d_first = near(&first);
        let d_second = second.as_ref().and_then(near);
        match (d_first, d_second) {
            (Some(a), Some(b)) if b < a => Ok(self.prefer_second(camera, second, first)),
            (Some(_), _) => Ok(first),
            (None, Some(_)) => Ok(self.prefer_second(camera, second, first)),
            (None, None) => Err(inconsistent),
        }
    }

    /// The second group's consensus with the first group's inliers added to
    /// its outliers, with their figures against the second group's pose.
    fn prefer_second(
        &self,
        camera: &CameraModel,
        second: Option<Consensus>,
        first: Consensus,
    ) -> Consensus {
        let Some(mut s) = second else {
            return first;
        };
        let scale2 = sigma_scale2(s.lm.chi2, 2 * self.point_count(&s.inliers));
        let test = self.outlier_test();
        for &i in &first.inliers {
            let st = self.stats(camera, &s.lm.camera_from_floor, i);
            s.outliers.push((
                i,
                DropReason::Outlier {
                    rms_px: st.rms_px(),
                    chi2: st.chi2,
                    threshold: chi2_quantile(st.dof(), test.confidence) * scale2,
                },
            ));
        }
        s.outliers.sort_by_key(|(i, _)| *i);
        s
    }

    /// Squared normalized distance of a `camera_from_floor` pose from the
    /// prior `floor_from_camera`.
    fn prior_d2(&self, camera_from_floor: &Isometry3<f64>, prior: &Isometry3<f64>) -> f64 {
        let pose = camera_from_floor.inverse();
        let dp =
            (pose.translation.vector - prior.translation.vector).norm() / self.config.prior_sigma_m;
        let dr = pose.rotation.angle_to(&prior.rotation) / self.config.prior_sigma_rad;
        dp * dp + dr * dr
    }

    /// Sum of [`Solver::corner_sq_px`] over `set`, each term mapped by
    /// `term`; the sum stops growing once it exceeds `limit` (the partial
    /// sum, already above `limit`, is returned), since the callers only
    /// compare it with `limit`.
    fn corner_cost_until(
        &self,
        camera: &CameraModel,
        frame: &Frame,
        set: &[usize],
        limit: f64,
        term: impl Fn(f64) -> f64,
    ) -> f64 {
        let mut cost = 0.0;
        for &j in set {
            cost += term(self.corner_sq_px(camera, frame, j));
            if cost > limit {
                break;
            }
        }
        cost
    }

    /// Hypothesis selection, joint solve and the outlier loop on `members`;
    /// the joint solve starts at `warm` (a `camera_from_floor`) with every
    /// member if it explains them all.
    fn consensus(
        &mut self,
        camera: &CameraModel,
        members: &[usize],
        warm: Option<&Isometry3<f64>>,
    ) -> Result<Consensus, NoFix> {
        let t2 = self.config.consensus_rms_px.powi(2);
        if let Some(w) = warm {
            let frame = Frame::new(w);
            let explains_all = members
                .iter()
                .all(|&j| self.corner_sq_px(camera, &frame, j) / 4.0 <= t2);
            if explains_all {
                if let Some(lm) = self.refine_on(camera, w, members) {
                    return self.outlier_loop(camera, members, members.to_vec(), lm);
                }
            }
        }
        // Best hypothesis by truncated (MSAC) corner cost over all members
        // (a hypothesis stops being scored once it is worse than the best).
        let mut best: Option<(f64, Isometry3<f64>, usize)> = None;
        for &owner in members {
            for h in self.markers[owner].hypotheses.iter().flatten() {
                let frame = Frame::new(h);
                let limit = best.as_ref().map_or(f64::INFINITY, |b| b.0);
                let cost =
                    self.corner_cost_until(camera, &frame, members, limit, |sq| (sq / 4.0).min(t2));
                if cost < limit {
                    best = Some((cost, *h, owner));
                }
            }
        }
        let Some((_, start, owner)) = best else {
            return Err(NoFix::SolveFailed {
                reason: "no valid single-marker hypothesis",
            });
        };
        let frame = Frame::new(&start);
        let mut inliers: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&j| j == owner || self.corner_sq_px(camera, &frame, j) / 4.0 <= t2)
            .collect();
        let lm = match self.refine_on(camera, &start, &inliers) {
            Some(lm) => lm,
            None => {
                inliers = vec![owner];
                self.refine_on(camera, &start, &inliers)
                    .ok_or(NoFix::SolveFailed {
                        reason: "joint refinement diverged",
                    })?
            }
        };
        self.outlier_loop(camera, members, inliers, lm)
    }

    /// The outlier loop from a first joint solve on `inliers`: drop the
    /// worst failing inlier, add back passing outsiders, re-solve; then the
    /// final verdicts.
    fn outlier_loop(
        &mut self,
        camera: &CameraModel,
        members: &[usize],
        mut inliers: Vec<usize>,
        mut lm: LmResult,
    ) -> Result<Consensus, NoFix> {
        let test = self.outlier_test();
        // The figures at the final pose and inliers, when the loop ends on
        // them (the usual case: nothing to drop or add).
        let mut last = None;
        for _ in 0..members.len() + 2 {
            let (stats, scale2) =
                self.stats_and_scale(camera, &lm.camera_from_floor, members, &inliers);
            let verdicts: Vec<(usize, MarkerStats, Verdict)> = stats
                .iter()
                .map(|(j, s)| (*j, *s, test.verdict(s, scale2)))
                .collect();
            let next = next_inliers(&verdicts, &inliers);
            if next == inliers || next.is_empty() {
                last = Some((stats, scale2));
                break;
            }
            inliers = next;
            match self.refine_on(camera, &lm.camera_from_floor, &inliers) {
                Some(r) => lm = r,
                None => break,
            }
        }
        // Final verdicts against the final pose: inliers stay unless the
        // camera is behind them; the others are outliers with their figures.
        let (stats, scale2) = match last {
            Some(figures) => figures,
            None => self.stats_and_scale(camera, &lm.camera_from_floor, members, &inliers),
        };
        let (kept, outliers) = final_verdicts(&test, &stats, scale2, &inliers);
        if kept.is_empty() {
            return Err(NoFix::SolveFailed {
                reason: "the camera is behind every marker at the solution",
            });
        }
        if kept != inliers {
            lm =
                self.refine_on(camera, &lm.camera_from_floor, &kept)
                    .ok_or(NoFix::SolveFailed {
                        reason: "joint refinement diverged",
                    })?;
        }
        Ok(Consensus {
            lm,
            inliers: kept,
            outliers,
        })
    }

    /// Refines the best other local solution and settles the ambiguity by
    /// the data, the prior, or not at all.
    fn settle_ambiguity(
        &mut self,
        camera: &CameraModel,
        best: LmResult,
        inliers: &[usize],
        prior: Option<&Isometry3<f64>>,
    ) -> (LmResult, Option<(LmResult, f64)>, Ambiguity) {
        let best_pose = best.camera_from_floor.inverse();
        let Some(alt_start) = self.flip_partner(camera, &best, inliers) else {
            return (best, None, Ambiguity::Unique);
        };
        let Some(other) = self.refine_on(camera, &alt_start, inliers) else {
            return (best, None, Ambiguity::Unique);
        };
        let other_pose = other.camera_from_floor.inverse();
        let same = other_pose.rotation.angle_to(&best_pose.rotation) < 1e-4
            && (other_pose.translation.vector - best_pose.translation.vector).norm() < 1e-4;
        let valid = inliers
            .iter()
            .all(|&j| !self.stats(camera, &other.camera_from_floor, j).wrong_side);
        if same || !valid {
            return (best, None, Ambiguity::Unique);
        }
        let residual_count = self.point_count(inliers) * 2;
        let (lo, hi) = if other.chi2 < best.chi2 {
            (other, best)
        } else {
            (best, other)
        };
        let scale2 = sigma_scale2(lo.chi2, residual_count);
        let data_gap = (hi.chi2 - lo.chi2) / scale2;
        let decisive = data_gap >= self.config.ambiguity_chi2;
        let (chosen, rest, how) = match prior {
            None if decisive => (lo, hi, Ambiguity::ByData),
            None => (lo, hi, Ambiguity::Unresolved),
            Some(p) => {
                let score_lo = lo.chi2 / scale2 + self.prior_d2(&lo.camera_from_floor, p);
                let score_hi = hi.chi2 / scale2 + self.prior_d2(&hi.camera_from_floor, p);
                if score_hi < score_lo {
                    (hi, lo, Ambiguity::ByPrior)
                } else if decisive {
                    (lo, hi, Ambiguity::ByData)
                } else {
                    (lo, hi, Ambiguity::ByPrior)
                }
            }
        };
        let rms = self.rms_px(camera, &rest.camera_from_floor, inliers);
        (chosen, Some((rest, rms)), how)
    }

    /// The start of the other local solution: the flip partner (its
    /// hypothesis farther from the best pose, if distinct from it) of the
    /// marker whose partner explains the inliers' corners best, within a
    /// gate of four times the best pose's cost plus 2 px per corner.
    fn flip_partner(
        &self,
        camera: &CameraModel,
        best: &LmResult,
        inliers: &[usize],
    ) -> Option<Isometry3<f64>> {
        let best_pose = best.camera_from_floor.inverse();
        let best_frame = Frame::new(&best.camera_from_floor);
        let corner_cost = |s: &Solver, frame: &Frame| -> f64 {
            inliers
                .iter()
                .map(|&j| s.corner_sq_px(camera, frame, j))
                .sum()
        };
        let best_cost = corner_cost(self, &best_frame);
        let gate = 4.0 * best_cost + 4.0 * inliers.len() as f64 * 4.0; // 2 px per corner
        let mut alt: Option<(f64, Isometry3<f64>)> = None;
        for &i in inliers {
            let hs = self.markers[i].hypotheses;
            let angle = |h: &Option<Isometry3<f64>>| {
                h.map_or(-1.0, |h| {
                    h.rotation.angle_to(&best.camera_from_floor.rotation)
                })
            };
            let partner = if angle(&hs[0]) > angle(&hs[1]) {
                hs[0]
            } else {
                hs[1]
            };
            let Some(h) = partner else {
                continue;
            };
            let pose = h.inverse();
            let distinct = pose.rotation.angle_to(&best_pose.rotation) > 0.5f64.to_radians()
                || (pose.translation.vector - best_pose.translation.vector).norm() > 0.01;
            if !distinct {
                continue;
            }
            let limit = alt.as_ref().map_or(gate, |a| a.0.min(gate));
            let cost = self.corner_cost_until(camera, &Frame::new(&h), inliers, limit, |sq| sq);
            if cost <= gate && alt.as_ref().is_none_or(|a| cost < a.0) {
                alt = Some((cost, h));
            }
        }
        alt.map(|(_, h)| h)
    }

    /// The root mean square of the inliers' pixel residuals at a pose.
    fn rms_px(
        &self,
        camera: &CameraModel,
        camera_from_floor: &Isometry3<f64>,
        inliers: &[usize],
    ) -> f64 {
        let frame = Frame::new(camera_from_floor);
        let sq: f64 = inliers
            .iter()
            .map(|&j| {
                let m = &self.markers[j];
                residuals(camera, &frame, &self.points[m.start..m.start + m.len])
                    .map_or(f64::INFINITY, |r| r.1)
            })
            .sum();
        (sq / self.point_count(inliers).max(1) as f64).sqrt()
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
        let (placement, focal) = (self.config.placement_sigma_m, self.config.focal_sigma_rel);
        let shift = self.config.marker_shift_from_residuals && set.len() >= MIN_SHIFT_MARKERS;
        if placement <= 0.0 && focal <= 0.0 && !shift {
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
                b += jm.transpose() * j_dt * r_cf * w2;
                c += jm.transpose() * w2;
                let from_centre = Vector2::new(px.x - camera.cx, px.y - camera.cy);
                focal_pull += jm.transpose() * from_centre * w2;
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
            spread += b * b.transpose() * (placement * placement);
            if r.points > 0 {
                r.mean /= r.w2_sum;
                r.declared_var /= r.points as f64;
                residuals.push(r);
                shift_spread += c * c.transpose();
            }
        }
        spread += focal_pull * focal_pull.transpose() * (focal * focal);
        let components = shift.then(|| variance_components(&residuals)).flatten();
        let (scale2, shift_var) = components.map_or((None, 0.0), |(s, v)| (Some(s), v));
        spread += shift_spread * shift_var;
        Systematic {
            spread: Some(spread),
            scale2,
            shift_px: shift_var.sqrt(),
        }
    }

    /// The fix from the chosen solution.
    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        map: &BuildingMap,
        camera: &CameraModel,
        floor_index: usize,
        inliers: &[usize],
        lm: LmResult,
        alternative: Option<(LmResult, f64)>,
        ambiguity: Ambiguity,
        dropped: Vec<DroppedMarker>,
    ) -> Result<Fix, NoFix> {
        let floor_from_camera = lm.camera_from_floor.inverse();
        let frame = Frame::new(&lm.camera_from_floor);
        let (mut sq_all, mut sq_corners, mut n_all) = (0.0, 0.0, 0usize);
        for &i in inliers {
            let m = &self.markers[i];
            let (_, sq) = residuals(camera, &frame, &self.points[m.start..m.start + m.len])
                .unwrap_or((f64::INFINITY, f64::INFINITY));
            sq_all += sq;
            sq_corners += self.corner_sq_px(camera, &frame, i);
            n_all += m.len;
        }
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
        let mut markers: Vec<usize> = inliers.to_vec();
        markers.sort_unstable();
        Ok(Fix {
            floor_index,
            floor_from_camera,
            covariance,
            accuracy_radius_m,
            markers: markers.iter().map(|&i| self.markers[i].id).collect(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::testing::{
        self, Rng, camera_pose, observe, paper_map, position_error_m, rotation_angle,
        with_marker_moved,
    };
    use nalgebra::{UnitQuaternion, Vector3};

    fn solver() -> Solver {
        Solver::new(SolverConfig::default())
    }

    /// A camera 1.2 m below the ceiling, a few degrees from vertical.
    fn random_pose(rng: &mut Rng) -> Isometry3<f64> {
        camera_pose(
            [
                0.1 + 0.85 * rng.uniform(),
                0.1 + 1.0 * rng.uniform(),
                1.45 + 0.1 * rng.uniform(),
            ],
            [
                4.0 * rng.gaussian(),
                4.0 * rng.gaussian(),
                360.0 * rng.uniform(),
            ],
        )
    }

    #[test]
    fn noise_free_joint_solve_is_exact() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(1);
        let truth = camera_pose([0.5, 0.6, 1.5], [3.0, -2.0, 30.0]);
        let dets = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
        assert!(dets.len() >= 6, "{}", dets.len());
        let fix = solver().solve(&map, &camera, &dets, None).unwrap();
        assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-9);
        assert!(rotation_angle(&fix.floor_from_camera.rotation, &truth.rotation) < 1e-9);
        assert_eq!(fix.markers.len(), dets.len());
        assert!(fix.dropped.is_empty());
        assert!(fix.rms_px < 1e-6);
    }

    /// Mean and max position (m) and rotation (rad) errors over random
    /// poses under the paper ceiling.
    fn joint_errors(noise_px: f64, seed: u64) -> [f64; 4] {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(seed);
        let mut solver = solver();
        let (mut sum_pos, mut max_pos, mut sum_rot, mut max_rot, mut n) =
            (0.0, 0.0f64, 0.0, 0.0f64, 0);
        while n < 100 {
            let truth = random_pose(&mut rng);
            let dets = observe(&map, &camera, 0, &truth, noise_px, noise_px, &mut rng);
            if dets.len() < 2 {
                continue;
            }
            let fix = solver.solve(&map, &camera, &dets, None).unwrap();
            assert!(fix.dropped.is_empty(), "{:?}", fix.dropped);
            assert_eq!(fix.ambiguity, Ambiguity::Unique);
            let e_pos = position_error_m(&fix.floor_from_camera, &truth);
            let e_rot = rotation_angle(&fix.floor_from_camera.rotation, &truth.rotation);
            (sum_pos, sum_rot, n) = (sum_pos + e_pos, sum_rot + e_rot, n + 1);
            max_pos = max_pos.max(e_pos);
            max_rot = max_rot.max(e_rot);
        }
        [
            sum_pos / f64::from(n),
            max_pos,
            sum_rot / f64::from(n),
            max_rot,
        ]
    }

    #[test]
    fn joint_solve_on_the_paper_layout_is_sub_millimetre() {
        let [mean_pos, max_pos, mean_rot, max_rot] = joint_errors(0.05, 2);
        eprintln!(
            "0.05 px: position mean {mean_pos:.2e} max {max_pos:.2e} m, rotation mean {:.4} max {:.4} deg",
            mean_rot.to_degrees(),
            max_rot.to_degrees()
        );
        assert!(mean_pos < 0.4e-3 && max_pos < 1e-3, "{mean_pos} {max_pos}");
        assert!(mean_rot.to_degrees() < 0.01 && max_rot.to_degrees() < 0.03);
        let [mean_pos, max_pos, mean_rot, max_rot] = joint_errors(0.2, 3);
        eprintln!(
            "0.2 px: position mean {mean_pos:.2e} max {max_pos:.2e} m, rotation mean {:.4} max {:.4} deg",
            mean_rot.to_degrees(),
            max_rot.to_degrees()
        );
        assert!(mean_pos < 1.5e-3 && max_pos < 4e-3, "{mean_pos} {max_pos}");
        assert!(mean_rot.to_degrees() < 0.05 && max_rot.to_degrees() < 0.12);
    }

    /// The map with only the marker `id`.
    fn single_marker_map(id: u64) -> BuildingMap {
        let map = paper_map();
        let markers = map.markers.iter().filter(|m| m.id == id).cloned().collect();
        BuildingMap::new(
            map.building,
            map.name,
            map.marker_types,
            map.floors,
            markers,
        )
    }

    #[test]
    fn single_marker_flip_stays_on_the_reflective_side_and_the_prior_chooses() {
        let camera = CameraModel::reference();
        let id = testing::paper_ids()[4]; // small marker at (0.52, 0.3)
        let map = single_marker_map(id);
        let pm = map.marker(id).unwrap().clone();
        let c = pm.floor_from_marker.translation.vector;
        let reflective = |p: &Isometry3<f64>| {
            (pm.floor_from_marker.inverse() * Point3::from(p.translation.vector)).z > 0.0
        };
        let mut rng = Rng::new(5);
        let mut solver = solver();
        let (mut ambiguous, mut trials) = (0, 0);
        // Straight on and oblique, sharp and noisy: the valley of one marker.
        for (off_m, noise_px) in [
            (0.0, 0.2),
            (0.0, 1.0),
            (0.3, 1.0),
            (0.6, 1.0),
            (0.9, 1.0),
            (0.45, 0.5),
        ] {
            for _ in 0..40 {
                let yaw = 360.0 * rng.uniform();
                let truth = camera_pose(
                    [c.x + off_m, c.y, 1.5],
                    [5.0 * rng.gaussian(), 5.0 * rng.gaussian(), yaw],
                );
                let dets = observe(&map, &camera, 0, &truth, noise_px, noise_px, &mut rng);
                if dets.is_empty() {
                    continue;
                }
                trials += 1;
                let fix = solver.solve(&map, &camera, &dets, None).unwrap();
                assert!(
                    reflective(&fix.floor_from_camera),
                    "camera behind the marker"
                );
                if let Some(alt) = &fix.alternative {
                    assert!(
                        reflective(&alt.floor_from_camera),
                        "alternative behind the marker"
                    );
                }
                if matches!(fix.ambiguity, Ambiguity::Unresolved) {
                    ambiguous += 1;
                }
                // A prior near the truth (2 cm, 1 degree) takes the true side.
                let prior = Isometry3::from_parts(
                    Translation3::from(truth.translation.vector + Vector3::new(0.02, -0.01, 0.0)),
                    UnitQuaternion::from_euler_angles(0.017, 0.0, 0.0) * truth.rotation,
                );
                let fix = solver.solve(&map, &camera, &dets, Some(&prior)).unwrap();
                assert_ne!(fix.ambiguity, Ambiguity::Unresolved);
                if let Some(alt) = &fix.alternative {
                    let err = position_error_m(&fix.floor_from_camera, &truth);
                    // (Straight on under 1 px noise both are far off: only the
                    // oblique flips are a clear two-way choice.)
                    let alt_err = position_error_m(&alt.floor_from_camera, &truth);
                    assert!(
                        off_m == 0.0 || err < alt_err,
                        "prior ignored: {err} vs {alt_err}"
                    );
                }
            }
        }
        assert!(
            ambiguous > 3,
            "the scenes should leave some ambiguities: {ambiguous}/{trials}"
        );
    }

    #[test]
    fn flip_is_resolved_by_the_other_markers() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(6);
        for _ in 0..30 {
            let truth = random_pose(&mut rng);
            let dets = observe(&map, &camera, 0, &truth, 0.2, 0.2, &mut rng);
            if dets.len() < 3 {
                continue;
            }
            let fix = solver().solve(&map, &camera, &dets, None).unwrap();
            assert!(fix.alternative.is_none());
            assert!(position_error_m(&fix.floor_from_camera, &truth) < 5e-3);
        }
    }

    #[test]
    fn a_moved_marker_is_dropped_and_named() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(8);
        let truth = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
        let visible = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
        for moved in [visible[0].id, visible[visible.len() / 2].id] {
            for offset in [Vector3::new(0.2, 0.0, 0.0), Vector3::new(0.0, -0.03, 0.0)] {
                // The building as it is now; the solver has the old map.
                let real = with_marker_moved(&map, moved, offset);
                let dets = observe(&real, &camera, 0, &truth, 0.1, 0.1, &mut rng);
                let fix = solver().solve(&map, &camera, &dets, None).unwrap();
                assert!(!fix.markers.contains(&moved), "{moved} used");
                let d = fix.dropped.iter().find(|d| d.id == moved).unwrap();
                assert!(
                    matches!(d.reason, DropReason::Outlier { .. }),
                    "{:?}",
                    d.reason
                );
                assert_eq!(fix.dropped.len(), 1, "{:?}", fix.dropped);
                assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
            }
        }
    }

    #[test]
    fn a_wrong_id_is_dropped() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(9);
        let truth = camera_pose([0.3, 0.3, 1.5], [1.0, 2.0, -20.0]);
        let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
        let visible: Vec<u64> = dets.iter().map(|d| d.id).collect();
        let wrong = *testing::paper_ids()
            .iter()
            .rev()
            .find(|id| !visible.contains(id))
            .unwrap();
        dets[1].id = wrong;
        dets[1].cells = map.marker(wrong).unwrap().cells;
        dets.push(Detection {
            id: 4000,
            ..dets[0].clone()
        });
        let fix = solver().solve(&map, &camera, &dets, None).unwrap();
        assert!(!fix.markers.contains(&wrong));
        assert!(fix.dropped.iter().any(|d| d.id == wrong));
        assert!(
            fix.dropped
                .iter()
                .any(|d| d.id == 4000 && d.reason == DropReason::NotInMap)
        );
        assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
    }

    #[test]
    fn two_markers_that_disagree_are_inconsistent_without_a_prior() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(10);
        let truth = camera_pose([0.26, 0.15, 1.5], [1.0, 2.0, 0.0]);
        let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
        let pair = [dets[0].clone(), dets[1].clone()];
        let real = with_marker_moved(&map, pair[1].id, Vector3::new(0.0, 0.25, 0.0));
        let pair_moved = observe(&real, &camera, 0, &truth, 0.1, 0.1, &mut rng)
            .into_iter()
            .filter(|d| d.id == pair[0].id || d.id == pair[1].id)
            .collect::<Vec<_>>();
        let err = solver()
            .solve(&map, &camera, &pair_moved, None)
            .unwrap_err();
        assert!(matches!(err, NoFix::Inconsistent { .. }), "{err:?}");
        // The tracker's prediction settles it.
        let fix = solver()
            .solve(&map, &camera, &pair_moved, Some(&truth))
            .unwrap();
        assert_eq!(fix.markers, vec![pair[0].id]);
        assert!(position_error_m(&fix.floor_from_camera, &truth) < 0.1);
    }

    #[test]
    fn two_floors_are_a_conflict_unless_the_other_is_an_outlier() {
        let (map, camera) = (testing::two_floor_map(), CameraModel::reference());
        let mut rng = Rng::new(11);
        let truth = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
        let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
        assert!(dets.len() >= 6);
        let relabel = |d: &Detection| {
            let id = d.id + 2000;
            Detection {
                id,
                cells: map.marker(id).unwrap().cells,
                ..d.clone()
            }
        };
        // Half the markers read as the other floor's: a conflict naming both.
        let mut mixed = dets.clone();
        for d in mixed.iter_mut().skip(dets.len() / 2) {
            *d = relabel(d);
        }
        let err = solver().solve(&map, &camera, &mixed, None).unwrap_err();
        let NoFix::FloorConflict { floors } = &err else {
            panic!("{err:?}");
        };
        assert_eq!(floors.len(), 2);
        assert_eq!(
            floors.iter().map(|f| f.markers.len()).sum::<usize>(),
            dets.len()
        );
        assert!(
            err.to_string().contains("1F") && err.to_string().contains("2F"),
            "{err}"
        );
        // One stray marker of 2F among many of 1F: dropped, fix on 1F.
        let mut stray = dets.clone();
        stray[2] = relabel(&stray[2]);
        let fix = solver().solve(&map, &camera, &stray, None).unwrap();
        assert_eq!(fix.floor_index, 0);
        assert!(matches!(
            fix.dropped[0].reason,
            DropReason::OtherFloor { floor_index: 1, .. }
        ));
        assert!(position_error_m(&fix.floor_from_camera, &truth) < 1e-3);
        // Seen from floor 2 (same place, 3.5 m up), its own markers: 2F.
        let truth2 = camera_pose([0.5, 0.6, 1.5], [2.0, -3.0, 10.0]);
        let dets2 = observe(&map, &camera, 1, &truth2, 0.1, 0.1, &mut rng);
        let fix = solver().solve(&map, &camera, &dets2, None).unwrap();
        assert_eq!(fix.floor_index, 1);
    }

    #[track_caller]
    fn check_coverage(noise_px: f64, reported_sigma_px: f64, seed: u64) -> f64 {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(seed);
        let mut solver = solver();
        let (mut inside, mut n) = (0, 0);
        while n < 200 {
            let truth = random_pose(&mut rng);
            let dets = observe(
                &map,
                &camera,
                0,
                &truth,
                noise_px,
                reported_sigma_px,
                &mut rng,
            );
            if dets.is_empty() {
                continue;
            }
            let fix = solver.solve(&map, &camera, &dets, None).unwrap();
            let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
            n += 1;
            if d.xy().norm() <= fix.accuracy_radius_m {
                inside += 1;
            }
        }
        let frac = f64::from(inside) / f64::from(n);
        assert!((0.85..=0.995).contains(&frac), "coverage {frac}");
        frac
    }

    #[test]
    fn accuracy_radius_is_honest() {
        check_coverage(0.15, 0.15, 21);
        // Sigmas reported three times too small: the residuals inflate them.
        check_coverage(0.15, 0.05, 22);
    }

    /// Coverage of the radius when the world's markers sit off the map by
    /// `survey_m` per axis and the camera's true focal length is off the
    /// camera file's by `focal_rel` (a fresh draw of both each trial), with
    /// the solver told `declared`.
    fn systematic_coverage(
        survey_m: f64,
        focal_rel: f64,
        declared: SolverConfig,
        seed: u64,
    ) -> f64 {
        let (survey, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(seed);
        let mut solver = Solver::new(declared);
        let (mut inside, mut n) = (0, 0);
        while n < 200 {
            // The markers where they really are; the map says `survey`.
            let mut world = survey.clone();
            for m in &survey.markers {
                let offset =
                    Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * survey_m;
                world = with_marker_moved(&world, m.id, offset);
            }
            // The lens as it really is; the camera file says `camera`.
            let mut real = camera.clone();
            let scale = 1.0 + focal_rel * rng.gaussian();
            real.fx *= scale;
            real.fy *= scale;
            let truth = random_pose(&mut rng);
            let dets = observe(&world, &real, 0, &truth, 0.1, 0.1, &mut rng);
            if dets.is_empty() {
                continue;
            }
            let Ok(fix) = solver.solve(&survey, &camera, &dets, None) else {
                continue;
            };
            let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
            n += 1;
            if d.xy().norm() <= fix.accuracy_radius_m {
                inside += 1;
            }
        }
        f64::from(inside) / f64::from(n)
    }

    #[test]
    fn placement_error_enters_the_radius_when_declared() {
        let told = |placement_sigma_m| SolverConfig {
            placement_sigma_m,
            ..SolverConfig::default()
        };
        let declared = systematic_coverage(0.003, 0.0, told(0.003), 31);
        assert!((0.88..=0.995).contains(&declared), "coverage {declared}");
        // Undeclared, the markers' mean residuals still show the survey
        // error (it moves each marker's points together).
        let undeclared = systematic_coverage(0.003, 0.0, told(0.0), 31);
        assert!(
            (0.85..=0.995).contains(&undeclared),
            "coverage {undeclared}"
        );
        // Without that estimate the radius knows only the pixel noise.
        let blind = SolverConfig {
            marker_shift_from_residuals: false,
            ..SolverConfig::default()
        };
        let blind = systematic_coverage(0.003, 0.0, blind, 31);
        assert!(blind < 0.6, "coverage {blind}");
    }

    #[test]
    fn marker_shifts_in_the_image_enter_the_radius() {
        // Each marker's points shifted together by 0.15 px per axis (blur
        // or edge bias that varies across the field), beside 0.1 px of
        // independent noise per point that the sigmas state.
        let coverage = |config: SolverConfig, seed| {
            let (map, camera) = (paper_map(), CameraModel::reference());
            let mut rng = Rng::new(seed);
            let mut solver = Solver::new(config);
            let (mut inside, mut n, mut shift_px) = (0, 0, 0.0);
            while n < 200 {
                let truth = random_pose(&mut rng);
                let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
                if dets.len() < MIN_SHIFT_MARKERS {
                    continue;
                }
                for d in &mut dets {
                    let shift = Vector2::new(rng.gaussian(), rng.gaussian()) * 0.15;
                    for c in &mut d.corners_px {
                        *c += shift;
                    }
                    for c in &mut d.cells_px {
                        c.centre_px += shift;
                    }
                }
                let fix = solver.solve(&map, &camera, &dets, None).unwrap();
                let d = fix.floor_from_camera.translation.vector - truth.translation.vector;
                n += 1;
                inside += usize::from(d.xy().norm() <= fix.accuracy_radius_m);
                shift_px += fix.marker_shift_px / 200.0;
            }
            (inside as f64 / n as f64, shift_px)
        };
        let (honest, shift_px) = coverage(SolverConfig::default(), 41);
        assert!((0.88..=0.995).contains(&honest), "coverage {honest}");
        assert!(
            (0.1..0.2).contains(&shift_px),
            "estimated shift {shift_px} px"
        );
        let blind = SolverConfig {
            marker_shift_from_residuals: false,
            ..SolverConfig::default()
        };
        let (blind, _) = coverage(blind, 41);
        assert!(blind < 0.8, "coverage {blind}");
    }

    #[test]
    fn focal_error_enters_the_radius_when_declared() {
        let told = |focal_sigma_rel| SolverConfig {
            focal_sigma_rel,
            ..SolverConfig::default()
        };
        // The focal error moves the fix mostly along one axis, so the
        // circle of the major axis covers more than 95 % of it.
        let declared = systematic_coverage(0.0, 0.01, told(0.01), 32);
        assert!((0.9..=0.999).contains(&declared), "coverage {declared}");
        let blind = |focal_sigma_rel| SolverConfig {
            focal_sigma_rel,
            marker_shift_from_residuals: false,
            ..SolverConfig::default()
        };
        let undeclared = systematic_coverage(0.0, 0.01, blind(0.0), 32);
        assert!(undeclared < 0.6, "coverage {undeclared}");
        // Both at once, both declared.
        let both = SolverConfig {
            placement_sigma_m: 0.003,
            focal_sigma_rel: 0.01,
            ..SolverConfig::default()
        };
        let declared = systematic_coverage(0.003, 0.01, both, 33);
        assert!((0.88..=0.995).contains(&declared), "coverage {declared}");
    }

    #[test]
    fn zones_contain_the_position() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(12);
        for (x, zone) in [(0.3, "west"), (0.8, "east")] {
            let truth = camera_pose([x, 0.6, 1.5], [0.0, 0.0, 0.0]);
            let dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
            let fix = solver().solve(&map, &camera, &dets, None).unwrap();
            assert_eq!(fix.zones, vec![zone.to_string()]);
        }
    }

    #[test]
    fn nothing_to_solve() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        assert_eq!(
            solver().solve(&map, &camera, &[], None),
            Err(NoFix::NoDetections)
        );
        let mut rng = Rng::new(13);
        let truth = camera_pose([0.5, 0.6, 1.5], [0.0, 0.0, 0.0]);
        let mut dets = observe(&map, &camera, 0, &truth, 0.1, 0.1, &mut rng);
        for d in &mut dets {
            d.id = 4095;
        }
        let err = solver().solve(&map, &camera, &dets, None).unwrap_err();
        let NoFix::NoKnownMarkers { dropped } = err else {
            panic!("{err:?}");
        };
        assert_eq!(dropped.len(), dets.len());
    }

    #[test]
    fn floor_from_camera_follows_formats() {
        // Camera straight below a marker, looking up, image x along floor x:
        // identity rotation, position the camera centre.
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut rng = Rng::new(14);
        let truth = Isometry3::translation(0.52, 0.6, 1.5);
        let dets = observe(&map, &camera, 0, &truth, 0.0, 0.1, &mut rng);
        let fix = solver().solve(&map, &camera, &dets, None).unwrap();
        let q = crate::map::wxyz_from_rotation(&fix.floor_from_camera.rotation);
        assert!((q[0] - 1.0).abs() < 1e-9, "{q:?}");
        let p = fix.position_m();
        assert!(
            (p[0] - 0.52).abs() < 1e-9 && (p[2] - 1.5).abs() < 1e-9,
            "{p:?}"
        );
    }
}

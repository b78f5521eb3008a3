//! Per-user tracking: a constant-velocity Kalman filter on position and a
//! small error-state filter on orientation, fed with the solver's fixes and
//! their covariances; it gates outliers, coasts through missed pairs, goes
//! stale when no fix arrives for a while, and predicts the pose that the
//! solver takes as its prior.
//!
//! Position state `[p, v]` in the floor frame, with white acceleration of
//! spectral density `acceleration_psd` (m²/s³) per axis. Orientation is a
//! random walk of spectral density `angular_psd` (rad²/s): with fixes as
//! sharp as the solver's, both filters follow the measurements closely and
//! do not lag a walking head; with poor fixes they smooth.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::pose::{Ambiguity, Fix};

/// The tracker's tunables.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Spectral density of the white acceleration driving the position,
    /// m²/s³ per axis (default 2: covers a walking head's bob and sway of
    /// 2–4 m/s² at step frequency). Lower smooths more but lags turns and
    /// stops, and gates out honest fixes after sudden moves.
    pub acceleration_psd: f64,
    /// Spectral density of the orientation random walk, rad²/s (default
    /// 0.5: about 10° per step at 15 Hz, so head turns are not lagged;
    /// only fixes worse than that are smoothed).
    pub angular_psd: f64,
    /// Mahalanobis gate on the position innovation, chi-square with three
    /// degrees of freedom (default 16.27: the 0.999 quantile). A fix beyond
    /// it is rejected and the track coasts.
    pub gate_chi2: f64,
    /// Consecutive rejected fixes after which the track restarts from the
    /// newest fix (default 4): the track, not the fixes, was wrong.
    pub restart_after_rejections: u32,
    /// A rejected fix that rests on at least this many markers restarts the
    /// track at once (default 1: every fix the track cannot explain). The
    /// pair in hand wins: the solver has already refused the markers that
    /// disagree, and a fix the track's prediction cannot reach (another
    /// floor after the stairs or a lift, a jump after the camera was
    /// covered, a stream of unrelated views) means the track, not the fix,
    /// is wrong; holding the track would report the wrong place, or the
    /// wrong floor, for `restart_after_rejections` pairs. A wrong ID is the
    /// decoder's to refuse, against the map's other IDs, not the track's.
    /// A larger value gates fixes on fewer markers (a service that prefers
    /// to coast through a single marker's read); `usize::MAX` turns this
    /// off.
    pub restart_min_markers: usize,
    /// Seconds without an accepted fix after which the track is stale
    /// (default 1.0): the velocity is dropped and the position held, its
    /// uncertainty growing at `stale_speed_mps`.
    pub stale_after_s: f64,
    /// Speed (one sigma) at which a stale track's uncertainty grows, m/s
    /// (default 1.5, a brisk walk).
    pub stale_speed_mps: f64,
    /// Seconds without an accepted fix after which the track is forgotten
    /// and `update` returns `None` (default 30).
    pub forget_after_s: f64,
    /// Velocity sigma of a new track, m/s (default 1.5).
    pub initial_speed_sigma_mps: f64,
    /// Smallest position sigma taken from a fix, metres (default 1e-4): keeps
    /// the filter well conditioned with very sharp fixes.
    pub min_position_sigma_m: f64,
    /// Smallest rotation sigma taken from a fix, radians (default 1e-4).
    pub min_rotation_sigma_rad: f64,
    /// The accuracy radius is this many sigmas of the horizontal major
    /// axis (default 2.4477, the 95 % circle).
    pub radius_sigma_factor: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            acceleration_psd: 2.0,
            angular_psd: 0.5,
            gate_chi2: 16.27,
            restart_after_rejections: 4,
            restart_min_markers: 1,
            stale_after_s: 1.0,
            stale_speed_mps: 1.5,
            forget_after_s: 30.0,
            initial_speed_sigma_mps: 1.5,
            min_position_sigma_m: 1e-4,
            min_rotation_sigma_rad: 1e-4,
            radius_sigma_factor: 2.4477,
        }
    }
}

/// What became of the fix given to [`Tracker::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FixUse {
    /// No fix was given: the track coasted.
    Coasted,
    /// The fix started (or restarted) the track.
    Started,
    /// The fix was fused.
    Accepted {
        /// Squared Mahalanobis distance of its position innovation.
        mahalanobis2: f64,
    },
    /// The fix was rejected by the gate (or was on another floor); the
    /// track coasted.
    Rejected {
        /// Squared Mahalanobis distance of its position innovation
        /// (infinite for a fix on another floor).
        mahalanobis2: f64,
    },
}

/// The tracked state after an update.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackState {
    /// Time of the state, seconds.
    pub t_s: f64,
    /// The track's floor, index into `BuildingMap::floors`.
    pub floor_index: usize,
    /// The tracked camera pose in the floor frame.
    pub floor_from_camera: Isometry3<f64>,
    /// Velocity of the camera centre in the floor frame, m/s.
    pub velocity_mps: Vector3<f64>,
    /// Covariance of the position, m².
    pub position_covariance: Matrix3<f64>,
    /// Covariance of the velocity, (m/s)².
    pub velocity_covariance: Matrix3<f64>,
    /// Covariance of the orientation (left rotation vector in F), rad².
    pub rotation_covariance: Matrix3<f64>,
    /// 95 % horizontal radius of the position, metres.
    pub accuracy_radius_m: f64,
    /// No fix accepted for more than `stale_after_s`: position held,
    /// uncertainty growing.
    pub stale: bool,
    /// Seconds since the last accepted fix.
    pub since_fix_s: f64,
    /// What became of this update's fix.
    pub fix_use: FixUse,
    /// Fixes rejected in a row.
    pub consecutive_rejections: u32,
    /// Fixes rejected since the track started.
    pub rejected_total: u64,
}

#[derive(Debug, Clone)]
struct State {
    t_s: f64,
    floor_index: usize,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    rotation: UnitQuaternion<f64>,
    p_rot: Matrix3<f64>,
    last_fix_s: f64,
    stale: bool,
    consecutive_rejections: u32,
    rejected_total: u64,
}

/// One user's tracker.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    state: Option<State>,
}

impl Tracker {
    /// A tracker with no track yet.
    pub fn new(config: TrackerConfig) -> Self {
        Tracker {
            config,
            state: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Forgets the track.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// The track's floor, if there is a track.
    pub fn floor_index(&self) -> Option<usize> {
        self.state.as_ref().map(|s| s.floor_index)
    }

    /// The predicted `floor_from_camera` at `t_s` (the solver's prior), on
    /// the track's floor; `None` without a track.
    pub fn predict(&self, t_s: f64) -> Option<Isometry3<f64>> {
        let s = self.state.as_ref()?;
        let mut s = s.clone();
        self.propagate(&mut s, t_s);
        Some(pose_of(&s))
    }

    /// Advances the track to `t_s` and fuses `fix` if it passes the gate.
    /// Returns the state, or `None` while there is no track (before the
    /// first fix, or after `forget_after_s` without one).
    pub fn update(&mut self, t_s: f64, fix: Option<&Fix>) -> Option<TrackState> {
        let mut fix_use = FixUse::Coasted;
        match (self.state.take(), fix) {
            (None, None) => return None,
            (None, Some(f)) => {
                self.state = Some(self.start(t_s, f));
                fix_use = FixUse::Started;
            }
            (Some(mut s), f) => {
                self.propagate(&mut s, t_s);
                if let Some(f) = f {
                    fix_use = self.fuse(&mut s, f);
                    if let (FixUse::Rejected { .. }, true) = (fix_use, s.stale) {
                        // A stale track has nothing to hold against a fix
                        // (the user took the stairs, or came back into
                        // view elsewhere): restart at it.
                        let total = s.rejected_total;
                        s = self.start(t_s, f);
                        s.rejected_total = total;
                        fix_use = FixUse::Started;
                    } else if let FixUse::Rejected { .. } = fix_use {
                        s.consecutive_rejections += 1;
                        s.rejected_total += 1;
                        if s.consecutive_rejections >= self.config.restart_after_rejections
                            || f.markers.len() >= self.config.restart_min_markers
                        {
                            let total = s.rejected_total;
                            s = self.start_at(t_s, f, data_choice(f));
                            s.rejected_total = total;
                            fix_use = FixUse::Started;
                        }
                    } else {
                        s.consecutive_rejections = 0;
                    }
                }
                if t_s - s.last_fix_s > self.config.forget_after_s {
                    return None;
                }
                self.state = Some(s);
            }
        }
        let s = self.state.as_ref()?;
        let p_pos: Matrix3<f64> = s.p.fixed_view::<3, 3>(0, 0).into_owned();
        Some(TrackState {
            t_s: s.t_s,
            floor_index: s.floor_index,
            floor_from_camera: pose_of(s),
            velocity_mps: s.x.fixed_rows::<3>(3).into_owned(),
            position_covariance: p_pos,
            velocity_covariance: s.p.fixed_view::<3, 3>(3, 3).into_owned(),
            rotation_covariance: s.p_rot,
            accuracy_radius_m: horizontal_radius(&p_pos, self.config.radius_sigma_factor),
            stale: s.stale,
            since_fix_s: s.t_s - s.last_fix_s,
            fix_use,
            consecutive_rejections: s.consecutive_rejections,
            rejected_total: s.rejected_total,
        })
    }

    /// A new track at a fix.
    fn start(&self, t_s: f64, f: &Fix) -> State {
        self.start_at(t_s, f, &f.floor_from_camera)
    }

    /// A new track at `floor_from_camera`, with `f`'s floor and noise.
    fn start_at(&self, t_s: f64, f: &Fix, floor_from_camera: &Isometry3<f64>) -> State {
        let mut p = Matrix6::zeros();
        p.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.position_noise(f));
        let v2 = self.config.initial_speed_sigma_mps.powi(2);
        p.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * v2));
        let t = floor_from_camera.translation.vector;
        State {
            t_s,
            floor_index: f.floor_index,
            x: Vector6::new(t.x, t.y, t.z, 0.0, 0.0, 0.0),
            p,
            rotation: floor_from_camera.rotation,
            p_rot: self.rotation_noise(f),
            last_fix_s: t_s,
            stale: false,
            consecutive_rejections: 0,
            rejected_total: 0,
        }
    }

    /// Measurement covariance of a fix's position, floored.
    fn position_noise(&self, f: &Fix) -> Matrix3<f64> {
        let c: Matrix3<f64> = f.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        floored(c, self.config.min_position_sigma_m)
    }

    /// Measurement covariance of a fix's rotation, floored.
    fn rotation_noise(&self, f: &Fix) -> Matrix3<f64> {
        let c: Matrix3<f64> = f.covariance.fixed_view::<3, 3>(3, 3).into_owned();
        floored(c, self.config.min_rotation_sigma_rad)
    }

    /// Moves a state forward to `t_s` (never backwards).
    fn propagate(&self, s: &mut State, t_s: f64) {
        let dt = t_s - s.t_s;
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        if !s.stale && t_s - s.last_fix_s > self.config.stale_after_s {
            // Stale: drop the velocity, hold the position; from here its
            // uncertainty grows at a walking speed.
            s.stale = true;
            s.x[3] = 0.0;
            s.x[4] = 0.0;
            s.x[5] = 0.0;
            let p_pos: Matrix3<f64> = s.p.fixed_view::<3, 3>(0, 0).into_owned();
            s.p = Matrix6::zeros();
            s.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&p_pos);
            s.p.fixed_view_mut::<3, 3>(3, 3)
                .copy_from(&(Matrix3::identity() * self.config.stale_speed_mps.powi(2)));
        }
        let mut f = Matrix6::identity();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
        }
        let q = self.config.acceleration_psd;
        let mut qm = Matrix6::zeros();
        for i in 0..3 {
            qm[(i, i)] = q * dt.powi(3) / 3.0;
            qm[(i, i + 3)] = q * dt.powi(2) / 2.0;
            qm[(i + 3, i)] = q * dt.powi(2) / 2.0;
            qm[(i + 3, i + 3)] = q * dt;
        }
        if s.stale {
            // Held position: the velocity stays zero, only its uncertainty
            // feeds the position's.
            let x = s.x;
            s.p = f * s.p * f.transpose() + qm;
            s.x = x;
        } else {
            s.x = f * s.x;
            s.p = f * s.p * f.transpose() + qm;
        }
        s.p_rot += Matrix3::identity() * (self.config.angular_psd * dt);
        s.t_s = t_s;
    }

    /// Gates and fuses a fix into a propagated state.
    fn fuse(&self, s: &mut State, f: &Fix) -> FixUse {
        if f.floor_index != s.floor_index {
            return FixUse::Rejected {
                mahalanobis2: f64::INFINITY,
            };
        }
        let z = f.floor_from_camera.translation.vector;
        let r = self.position_noise(f);
        let p_pos: Matrix3<f64> = s.p.fixed_view::<3, 3>(0, 0).into_owned();
        let innovation = z - s.x.fixed_rows::<3>(0);
        let s_mat = p_pos + r;
        let Some(s_chol) = s_mat.cholesky() else {
            return FixUse::Rejected {
                mahalanobis2: f64::INFINITY,
            };
        };
        let d2 = innovation.dot(&s_chol.solve(&innovation));
        if d2.is_nan() || d2 > self.config.gate_chi2 {
            return FixUse::Rejected { mahalanobis2: d2 };
        }
        // Position: K = P H^T S^-1 with H = [I 0].
        let ph: nalgebra::Matrix6x3<f64> = s.p.fixed_view::<6, 3>(0, 0).into_owned();
        let k = ph * s_chol.inverse();
        s.x += k * innovation;
        let mut i_kh = Matrix6::identity();
        i_kh.fixed_view_mut::<6, 3>(0, 0).copy_from(&(-k));
        for i in 0..3 {
            i_kh[(i, i)] += 1.0;
        }
        // Joseph form keeps P symmetric positive.
        s.p = i_kh * s.p * i_kh.transpose() + k * r * k.transpose();
        // Orientation: error state in F, nu = log(R_meas R_pred^T).
        let rr = self.rotation_noise(f);
        let nu = (f.floor_from_camera.rotation * s.rotation.inverse()).scaled_axis();
        if let Some(c) = (s.p_rot + rr).cholesky() {
            let kr = s.p_rot * c.inverse();
            s.rotation = UnitQuaternion::from_scaled_axis(kr * nu) * s.rotation;
            let i_k = Matrix3::identity() - kr;
            s.p_rot = i_k * s.p_rot * i_k.transpose() + kr * rr * kr.transpose();
        }
        s.last_fix_s = s.t_s;
        s.stale = false;
        FixUse::Accepted { mahalanobis2: d2 }
    }
}

/// The pose the data chose of a fix the track rejected: where the track's
/// prediction settled the flip ambiguity ([`Ambiguity::ByPrior`]), it chose
/// with a prediction the fix just showed wrong, so the solution with the
/// lower error is taken again.
fn data_choice(f: &Fix) -> &Isometry3<f64> {
    match (&f.ambiguity, &f.alternative) {
        (Ambiguity::ByPrior, Some(alt)) if alt.rms_px < f.rms_px => &alt.floor_from_camera,
        _ => &f.floor_from_camera,
    }
}

fn pose_of(s: &State) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(s.x[0], s.x[1], s.x[2]), s.rotation)
}

/// A symmetric covariance with every variance at least `min_sigma^2`.
fn floored(c: Matrix3<f64>, min_sigma: f64) -> Matrix3<f64> {
    let mut c = (c + c.transpose()) * 0.5;
    let m2 = min_sigma * min_sigma;
    for i in 0..3 {
        if c[(i, i)].is_nan() || c[(i, i)] < m2 {
            c[(i, i)] = m2;
        }
    }
    if c.iter().any(|v| !v.is_finite()) {
        return Matrix3::identity() * m2;
    }
    c + Matrix3::identity() * (m2 * 1e-3)
}

pub(crate) fn horizontal_radius(p: &Matrix3<f64>, k: f64) -> f64 {
    let (a, b, d) = (p[(0, 0)], 0.5 * (p[(0, 1)] + p[(1, 0)]), p[(1, 1)]);
    let max_eig = 0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt();
    k * max_eig.max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraModel;
    use crate::pose::testing::{Rng, camera_pose, observe, paper_map, synthetic_fix};
    use crate::pose::{Solver, SolverConfig};

    /// A walking head: 1.2 m/s along a gentle curve, with a 2.5 cm vertical
    /// bob at 2 Hz and a slow yaw.
    fn walk(t: f64, curved: bool) -> Isometry3<f64> {
        let (x, y) = if curved {
            let r = 2.0;
            let a = 1.2 * t / r;
            (r * a.sin(), r * (1.0 - a.cos()))
        } else {
            (1.2 * t, 0.3)
        };
        let z = 1.5 + 0.025 * (2.0 * std::f64::consts::PI * 2.0 * t).sin();
        camera_pose([x, y, z], [2.0, -1.0, 20.0 * t])
    }

    fn noisy(p: &Isometry3<f64>, sigma_m: f64, sigma_rad: f64, rng: &mut Rng) -> Isometry3<f64> {
        let dp = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * sigma_m;
        let dr = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * sigma_rad;
        Isometry3::from_parts(
            Translation3::from(p.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * p.rotation,
        )
    }

    /// Mean raw and tracked position errors over a 10 s walk at 15 Hz.
    fn walk_errors(curved: bool, sigma_m: f64, seed: u64) -> (f64, f64, f64, f64) {
        let mut rng = Rng::new(seed);
        let mut tracker = Tracker::new(TrackerConfig::default());
        let (mut raw, mut tracked, mut raw_rot, mut tracked_rot, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for k in 0..150 {
            let t = f64::from(k) / 15.0;
            let truth = walk(t, curved);
            let measured = noisy(&truth, sigma_m, 0.01, &mut rng);
            let state = tracker
                .update(t, Some(&synthetic_fix(measured, sigma_m, 0.01)))
                .unwrap();
            assert!(!matches!(state.fix_use, FixUse::Rejected { .. }), "t {t}");
            if k >= 15 {
                raw += (measured.translation.vector - truth.translation.vector).norm();
                tracked +=
                    (state.floor_from_camera.translation.vector - truth.translation.vector).norm();
                raw_rot += measured.rotation.angle_to(&truth.rotation);
                tracked_rot += state.floor_from_camera.rotation.angle_to(&truth.rotation);
                n += 1.0;
            }
        }
        (raw / n, tracked / n, raw_rot / n, tracked_rot / n)
    }

    #[test]
    fn smooths_noise_on_a_straight_walk_without_lag() {
        let (raw, tracked, raw_rot, tracked_rot) = walk_errors(false, 0.01, 1);
        assert!(tracked < 0.95 * raw, "tracked {tracked} vs raw {raw}");
        assert!(
            tracked_rot <= raw_rot,
            "tracked {tracked_rot} vs raw {raw_rot}"
        );
    }

    #[test]
    fn does_not_lag_a_walking_head_with_sharp_fixes() {
        for sigma_m in [0.0005, 0.002] {
            let (raw, tracked, _, _) = walk_errors(true, sigma_m, 2);
            assert!(
                tracked <= raw,
                "sigma {sigma_m}: tracked {tracked} vs raw {raw}"
            );
        }
    }

    /// 20 fixes of the straight walk into a tracker with `config`; the time
    /// of the next pair.
    fn walked(config: TrackerConfig) -> (Tracker, f64) {
        let mut tracker = Tracker::new(config);
        let mut t = 0.0;
        for _ in 0..20 {
            tracker.update(t, Some(&synthetic_fix(walk(t, false), 0.002, 0.01)));
            t += 1.0 / 15.0;
        }
        (tracker, t)
    }

    #[test]
    fn follows_a_fix_it_cannot_explain_at_once() {
        let (mut tracker, mut t) = walked(TrackerConfig::default());
        // A jump on the same floor, one marker: the track restarts there.
        let far = camera_pose([5.0, 5.0, 1.5], [0.0, 0.0, 0.0]);
        let s = tracker
            .update(t, Some(&synthetic_fix(far, 0.002, 0.01)))
            .unwrap();
        assert_eq!(s.fix_use, FixUse::Started);
        assert_eq!(s.rejected_total, 1);
        assert!((s.floor_from_camera.translation.vector - far.translation.vector).norm() < 1e-9);
        // Another floor: followed as well.
        t += 1.0 / 15.0;
        let mut upstairs = synthetic_fix(far, 0.002, 0.01);
        upstairs.floor_index = 1;
        let s = tracker.update(t, Some(&upstairs)).unwrap();
        assert_eq!((s.fix_use, s.floor_index), (FixUse::Started, 1));
        // A fix the track explains is fused, not restarted from.
        t += 1.0 / 15.0;
        let s = tracker.update(t, Some(&upstairs)).unwrap();
        assert!(
            matches!(s.fix_use, FixUse::Accepted { .. }),
            "{:?}",
            s.fix_use
        );
    }

    #[test]
    fn a_restart_takes_the_flip_the_data_prefers() {
        let (mut tracker, t) = walked(TrackerConfig::default());
        // One marker far from the track, its flip settled by the (wrong)
        // prediction although the other solution fits better.
        let chosen = camera_pose([5.0, 5.0, 1.5], [20.0, 0.0, 0.0]);
        let better = camera_pose([5.0, 5.1, 1.5], [-20.0, 0.0, 0.0]);
        let mut fix = synthetic_fix(chosen, 0.002, 0.01);
        fix.ambiguity = Ambiguity::ByPrior;
        fix.rms_px = 0.3;
        fix.alternative = Some(crate::pose::PoseCandidate {
            floor_from_camera: better,
            rms_px: 0.2,
            chi2: 4.0,
        });
        let s = tracker.update(t, Some(&fix)).unwrap();
        assert_eq!(s.fix_use, FixUse::Started);
        assert!((s.floor_from_camera.translation.vector - better.translation.vector).norm() < 1e-9);
        assert!(s.floor_from_camera.rotation.angle_to(&better.rotation) < 1e-9);
    }

    #[test]
    fn gates_outliers_on_too_few_markers_and_restarts_when_the_track_is_wrong() {
        let config = TrackerConfig {
            restart_min_markers: 3,
            ..TrackerConfig::default()
        };
        let (mut tracker, mut t) = walked(config);
        let mut jumped = walk(t, false);
        jumped.translation.vector.x += 0.5;
        let s = tracker
            .update(t, Some(&synthetic_fix(jumped, 0.002, 0.01)))
            .unwrap();
        assert!(matches!(s.fix_use, FixUse::Rejected { .. }));
        assert_eq!((s.consecutive_rejections, s.rejected_total), (1, 1));
        assert!(
            (s.floor_from_camera.translation.vector - walk(t, false).translation.vector).norm()
                < 0.01
        );
        // Next good fix is accepted again.
        t += 1.0 / 15.0;
        let s = tracker
            .update(t, Some(&synthetic_fix(walk(t, false), 0.002, 0.01)))
            .unwrap();
        assert!(matches!(s.fix_use, FixUse::Accepted { .. }));
        assert_eq!(s.consecutive_rejections, 0);
        // Fixes that keep saying somewhere else: the track restarts there.
        let far = camera_pose([5.0, 5.0, 1.5], [0.0, 0.0, 0.0]);
        let mut last = None;
        for _ in 0..4 {
            t += 1.0 / 15.0;
            last = tracker.update(t, Some(&synthetic_fix(far, 0.002, 0.01)));
        }
        let s = last.unwrap();
        assert_eq!(s.fix_use, FixUse::Started);
        assert!((s.floor_from_camera.translation.vector - far.translation.vector).norm() < 1e-9);
        assert_eq!(s.rejected_total, 5);
        // A fix on another floor is rejected.
        t += 1.0 / 15.0;
        let mut other = synthetic_fix(far, 0.002, 0.01);
        other.floor_index = 1;
        let s = tracker.update(t, Some(&other)).unwrap();
        assert!(matches!(s.fix_use, FixUse::Rejected { .. }));
        assert_eq!(s.floor_index, 0);
        // Unless three markers agree on it: the user took the lift.
        t += 1.0 / 15.0;
        other.markers = vec![1, 2, 3];
        let s = tracker.update(t, Some(&other)).unwrap();
        assert_eq!((s.fix_use, s.floor_index), (FixUse::Started, 1));
        // The same for a jump on the same floor; two markers are gated.
        for (markers, started) in [(vec![4, 5], false), (vec![4, 5, 6], true)] {
            t += 1.0 / 15.0;
            let mut jump =
                synthetic_fix(camera_pose([1.0, 1.0, 1.5], [0.0, 0.0, 0.0]), 0.002, 0.01);
            jump.floor_index = 1;
            jump.markers = markers;
            let s = tracker.update(t, Some(&jump)).unwrap();
            assert_eq!(s.fix_use == FixUse::Started, started, "{:?}", s.fix_use);
        }
    }

    #[test]
    fn goes_stale_without_fixes_holding_the_position() {
        let mut tracker = Tracker::new(TrackerConfig::default());
        assert!(tracker.update(0.0, None).is_none());
        assert!(tracker.predict(0.0).is_none());
        let mut t = 0.0;
        for _ in 0..30 {
            tracker.update(t, Some(&synthetic_fix(walk(t, false), 0.002, 0.01)));
            t += 1.0 / 15.0;
        }
        let last_fix_t = t - 1.0 / 15.0;
        // Coasting: the prediction moves on with the walk.
        let p = tracker.predict(t + 0.2).unwrap();
        assert!((p.translation.x - walk(t + 0.2, false).translation.x).abs() < 0.02);
        let mut prev_radius = 0.0;
        let mut held = None;
        while t < last_fix_t + 5.0 {
            let s = tracker.update(t, None).unwrap();
            assert_eq!(s.fix_use, FixUse::Coasted);
            assert!(s.accuracy_radius_m > prev_radius, "uncertainty must grow");
            prev_radius = s.accuracy_radius_m;
            assert_eq!(s.stale, t - last_fix_t > 1.0, "t {t}");
            if s.stale {
                let pos = s.floor_from_camera.translation.vector;
                let h = *held.get_or_insert(pos);
                assert!((pos - h).norm() < 1e-12, "a stale track holds its position");
            }
            t += 1.0 / 15.0;
        }
        assert!(prev_radius > 5.0);
        // A fix brings it back.
        let s = tracker
            .update(t, Some(&synthetic_fix(walk(t, false), 0.002, 0.01)))
            .unwrap();
        assert!(!s.stale);
        assert!(matches!(s.fix_use, FixUse::Accepted { .. }));
        // Stale again, then a fix on another floor: the track restarts
        // there at once instead of rejecting it.
        t += 2.0;
        assert!(tracker.update(t, None).unwrap().stale);
        let mut upstairs = synthetic_fix(walk(t, false), 0.002, 0.01);
        upstairs.floor_index = 1;
        let s = tracker.update(t, Some(&upstairs)).unwrap();
        assert_eq!(
            (s.fix_use, s.floor_index, s.stale),
            (FixUse::Started, 1, false)
        );
        // Forgotten after long silence.
        assert!(tracker.update(t + 31.0, None).is_none());
    }

    /// The solver and the tracker together on the paper scene: the track,
    /// fed its own predictions as priors, is no worse than the raw fixes.
    #[test]
    fn tracked_solver_fixes_are_no_worse_than_raw() {
        let (map, camera) = (paper_map(), CameraModel::reference());
        let mut solver = Solver::new(SolverConfig::default());
        let mut tracker = Tracker::new(TrackerConfig::default());
        let mut rng = Rng::new(3);
        let (mut raw, mut tracked, mut n) = (0.0, 0.0, 0.0);
        for k in 0..120 {
            let t = f64::from(k) / 15.0;
            // Along the marker rows at a walking pace, back and forth.
            let x = 0.1 + 0.8 * (0.5 - 0.5 * (t * 0.9).cos());
            let truth = camera_pose(
                [
                    x,
                    0.6 + 0.1 * (t * 1.3).sin(),
                    1.5 + 0.02 * (12.5 * t).sin(),
                ],
                [2.0 * (t * 2.0).sin(), 2.0 * (t * 1.7).cos(), 10.0 * t],
            );
            let dets = observe(&map, &camera, 0, &truth, 0.2, 0.2, &mut rng);
            let prior = tracker.predict(t);
            let fix = solver.solve(&map, &camera, &dets, prior.as_ref()).unwrap();
            let state = tracker.update(t, Some(&fix)).unwrap();
            raw += (fix.floor_from_camera.translation.vector - truth.translation.vector).norm();
            tracked +=
                (state.floor_from_camera.translation.vector - truth.translation.vector).norm();
            n += 1.0;
        }
        let (raw, tracked) = (raw / n, tracked / n);
        assert!(tracked <= raw, "tracked {tracked} vs raw {raw}");
    }
}

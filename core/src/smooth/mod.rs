//! Fixed-interval smoothing of one user's recorded stream: every position
//! estimated from the fixes before *and after* it.
//!
//! The live track ([`crate::track`]) is causal: a session's pose can only use
//! the pairs already seen. A recording (a `retroloc locate` folder) holds the
//! whole walk, so each pair's position can also lean on the pairs after it.
//! This module runs a constant-acceleration Kalman filter forward over a
//! segment of the track and a Rauch–Tung–Striebel pass backward.
//!
//! The one tunable that matters, the spectral density of the white jerk
//! driving each axis, is not guessed: it is chosen per axis, over the whole
//! recording, as the value under which the fixes' innovations are most
//! likely (a grid search of the filter's log-likelihood). A wearer who
//! walks smoothly gets a small density and much smoothing; one whose head
//! bobs and turns gets a large one, and the smoothed positions follow the
//! fixes, so the smoother does not lag the head it follows. The fixes'
//! own covariances are the measurement noise. Where the chosen model
//! cannot explain a fix (a turn on the spot, a stop), the step into it is
//! marked as a manoeuvre and the model let go there.
//!
//! [`smooth`] works on bare segments of samples; [`smooth_recording`]
//! (`recording.rs`) cuts a tracked recording into the track's stretches
//! and gives every pair a whole pose.

use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, Vector3};
use thiserror::Error;

use crate::pose::Fix;
use crate::track::horizontal_radius;

mod recording;
#[cfg(test)]
mod test_walks;

pub use recording::{RecordingSmoothing, SmoothedPair, TrackedPair, smooth_recording};

/// State `[p, v, a]` of the camera centre (metres, m/s, m/s²), per axis.
type State = SVector<f64, 9>;
/// Covariance of [`State`].
type StateCovariance = SMatrix<f64, 9, 9>;
/// Maps a state to its position.
type Observation = SMatrix<f64, 3, 9>;

/// The smoother's tunables.
#[derive(Debug, Clone, PartialEq)]
pub struct SmootherConfig {
    /// Smallest jerk spectral density tried, m²/s⁵ per axis (default 1e-3:
    /// a camera on a trolley).
    pub jerk_psd_min: f64,
    /// Largest jerk spectral density tried, m²/s⁵ (default 1e7: so rough
    /// a motion that the smoothed positions are the fixes).
    pub jerk_psd_max: f64,
    /// Densities tried per decade between the two, log-spaced (default 4).
    pub jerk_psd_steps_per_decade: usize,
    /// Velocity sigma at a segment's first fix, m/s (default 1.5).
    pub initial_speed_sigma_mps: f64,
    /// Acceleration sigma at a segment's first fix, m/s² (default 10).
    pub initial_acceleration_sigma_mps2: f64,
    /// Smallest position sigma taken from a fix, metres (default 1e-6):
    /// keeps the filter well conditioned.
    pub min_position_sigma_m: f64,
    /// A fix whose innovation on one axis, squared over its variance,
    /// exceeds this marks a manoeuvre on that axis (default 10.83, the
    /// 0.999 quantile of chi-square with one degree of freedom): the step
    /// into it gets the density `jerk_psd_max`, so a stop, a turn or a
    /// bump is followed instead of smoothed through.
    pub manoeuvre_gate: f64,
    /// Rounds of choosing the density and marking manoeuvres (default 4).
    pub manoeuvre_rounds: usize,
    /// The accuracy radius is this many sigmas of the horizontal major
    /// axis (default 2.4477, the 95 % circle, as the tracker's).
    pub radius_sigma_factor: f64,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        SmootherConfig {
            jerk_psd_min: 1e-3,
            jerk_psd_max: 1e7,
            jerk_psd_steps_per_decade: 4,
            initial_speed_sigma_mps: 1.5,
            initial_acceleration_sigma_mps2: 10.0,
            min_position_sigma_m: 1e-6,
            manoeuvre_gate: 10.83,
            manoeuvre_rounds: 4,
            radius_sigma_factor: 2.4477,
        }
    }
}

/// A fix's position, as the smoother takes it.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredPosition {
    /// The fix's camera centre in the floor frame, metres.
    pub position_m: Vector3<f64>,
    /// Its covariance, m².
    pub covariance: Matrix3<f64>,
}

impl MeasuredPosition {
    /// The position part of a fix.
    pub fn of_fix(fix: &Fix) -> Self {
        MeasuredPosition {
            position_m: fix.floor_from_camera.translation.vector,
            covariance: fix.covariance.fixed_view::<3, 3>(0, 0).into_owned(),
        }
    }
}

/// One moment of a segment: its time and the fix taken there, if any (a
/// moment without one is interpolated).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Seconds; strictly increasing within a segment.
    pub t_s: f64,
    /// The fix's position, or `None` where the track took no fix.
    pub fix: Option<MeasuredPosition>,
}

/// A smoothed position.
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothedPosition {
    /// The camera centre in the floor frame, metres.
    pub position_m: Vector3<f64>,
    /// Its covariance, m².
    pub covariance: Matrix3<f64>,
}

impl SmoothedPosition {
    /// Radius of the horizontal circle about the position that holds the
    /// true one with the probability of `sigmas` (2.4477: 95 %), metres.
    pub fn horizontal_radius_m(&self, sigmas: f64) -> f64 {
        horizontal_radius(&self.covariance, sigmas)
    }
}

/// What [`smooth`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Smoothing {
    /// The jerk spectral density chosen for x, y and z, m²/s⁵.
    pub jerk_psd: [f64; 3],
    /// Fixes whose innovations chose it: those after the first three of
    /// each segment. With none (every segment shorter than four fixes),
    /// the density is `jerk_psd_max` and the positions stay the fixes.
    pub likelihood_fixes: usize,
    /// Steps (one axis each) marked as manoeuvres: the motion model let go
    /// there.
    pub manoeuvres: usize,
    /// Segments whose backward pass failed numerically: all `None`.
    pub failed_segments: usize,
    /// Per segment, per sample: the smoothed position, or `None` for a
    /// sample before the segment's first fix or after its last (there the
    /// smoother could only extrapolate, which the live track does better).
    pub segments: Vec<Vec<Option<SmoothedPosition>>>,
}

/// Why [`smooth`] refused its input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SmoothError {
    /// Times within a segment must be finite and strictly increasing.
    #[error("segment {segment}: sample {sample}'s time {t_s} s does not follow the one before")]
    TimeOrder {
        /// Index of the segment.
        segment: usize,
        /// Index of the sample within it.
        sample: usize,
        /// Its time.
        t_s: f64,
    },
    /// A fix's position or covariance is not finite.
    #[error("segment {segment}: sample {sample}'s fix is not finite")]
    NotFinite {
        /// Index of the segment.
        segment: usize,
        /// Index of the sample within it.
        sample: usize,
    },
    /// A tunable is out of its range.
    #[error("smoother configuration: {0}")]
    Config(&'static str),
}

/// Per sample of a segment, per axis: does the step into it let the motion
/// model go (a manoeuvre)?
type Manoeuvres = Vec<[bool; 3]>;

/// Smooths every segment of one user's recording; each segment is one
/// continuous stretch of track on one floor. The jerk density of each axis
/// is chosen over all segments together; then the fixes the chosen model
/// cannot explain mark manoeuvres, and the density is chosen again with
/// the model let go at those steps, for a few rounds. A segment whose
/// backward pass fails (a covariance that lost its positive definiteness)
/// gives `None` throughout and is counted, and the others are smoothed.
pub fn smooth(segments: &[Vec<Sample>], config: &SmootherConfig) -> Result<Smoothing, SmoothError> {
    check_config(config)?;
    for (si, segment) in segments.iter().enumerate() {
        check_segment(si, segment)?;
    }
    let mut manoeuvres: Vec<Manoeuvres> =
        segments.iter().map(|s| vec![[false; 3]; s.len()]).collect();
    let mut marked = 0;
    let (mut jerk_psd, mut likelihood_fixes) = most_likely_jerk_psd(segments, &manoeuvres, config);
    for _ in 0..config.manoeuvre_rounds {
        if likelihood_fixes == 0 {
            break;
        }
        let mut new = 0;
        for (segment, marks) in segments.iter().zip(manoeuvres.iter_mut()) {
            let pass = forward(segment, jerk_psd, true, config, marks);
            for (i, mark) in marks.iter_mut().enumerate() {
                for (axis, m) in mark.iter_mut().enumerate() {
                    if !*m && is_manoeuvre(pass.normalized_innovations[i][axis], config) {
                        *m = true;
                        new += 1;
                    }
                }
            }
        }
        if new == 0 {
            break;
        }
        marked += new;
        (jerk_psd, likelihood_fixes) = most_likely_jerk_psd(segments, &manoeuvres, config);
    }
    let mut failed_segments = 0;
    let segments = segments
        .iter()
        .zip(&manoeuvres)
        .map(|(segment, marks)| {
            smooth_segment(segment, jerk_psd, config, marks).unwrap_or_else(|| {
                failed_segments += 1;
                vec![None; segment.len()]
            })
        })
        .collect();
    Ok(Smoothing {
        jerk_psd,
        likelihood_fixes,
        manoeuvres: marked,
        failed_segments,
        segments,
    })
}

/// Does a fix's normalized innovation on one axis mark a manoeuvre: does
/// it pass the gate? A lone bad fix that the track accepted passes
/// it too, and is then followed (its pair keeps the fix, as the track
/// does) rather than smoothed over. Asking the next fix to lean the same
/// way was tried: where the chosen density is already large, the filter
/// overshoots after a turn and the next innovation points back, so turns
/// went unmarked (docs/ACCURACY.md).
fn is_manoeuvre(z: Option<f64>, config: &SmootherConfig) -> bool {
    z.is_some_and(|z| z * z > config.manoeuvre_gate)
}

fn check_config(config: &SmootherConfig) -> Result<(), SmoothError> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(config.jerk_psd_min) && positive(config.jerk_psd_max)) {
        return Err(SmoothError::Config(
            "jerk_psd_min and jerk_psd_max must be positive",
        ));
    }
    if config.jerk_psd_max < config.jerk_psd_min {
        return Err(SmoothError::Config(
            "jerk_psd_max must not be below jerk_psd_min",
        ));
    }
    let non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !(non_negative(config.initial_speed_sigma_mps)
        && non_negative(config.initial_acceleration_sigma_mps2)
        && positive(config.min_position_sigma_m)
        && non_negative(config.manoeuvre_gate)
        && positive(config.radius_sigma_factor))
    {
        return Err(SmoothError::Config(
            "sigmas, the manoeuvre gate and the radius factor must be finite, the last ones positive",
        ));
    }
    Ok(())
}

fn check_segment(si: usize, segment: &[Sample]) -> Result<(), SmoothError> {
    let mut last = f64::NEG_INFINITY;
    for (i, s) in segment.iter().enumerate() {
        if !(s.t_s.is_finite() && s.t_s > last) {
            return Err(SmoothError::TimeOrder {
                segment: si,
                sample: i,
                t_s: s.t_s,
            });
        }
        last = s.t_s;
        if let Some(m) = &s.fix
            && !(m.position_m.iter().all(|v| v.is_finite())
                && m.covariance.iter().all(|v| v.is_finite()))
        {
            return Err(SmoothError::NotFinite {
                segment: si,
                sample: i,
            });
        }
    }
    Ok(())
}

/// The candidate densities, log-spaced from `jerk_psd_min` to `jerk_psd_max`
/// (both positive and in order: `check_config`).
fn jerk_psd_grid(config: &SmootherConfig) -> Vec<f64> {
    let lo = config.jerk_psd_min.log10();
    let hi = config.jerk_psd_max.log10();
    let steps = ((hi - lo) * config.jerk_psd_steps_per_decade.max(1) as f64).ceil() as usize;
    (0..=steps)
        .map(|i| 10f64.powf(lo + (hi - lo) * i as f64 / steps.max(1) as f64))
        .collect()
}

/// Per axis, the density of the grid under which the fixes are most likely,
/// and the number of fixes that chose it (with none, `jerk_psd_max`). With
/// the fixes' cross-axis covariances left out the axes decouple, so one
/// forward pass per candidate scores all three.
fn most_likely_jerk_psd(
    segments: &[Vec<Sample>],
    manoeuvres: &[Manoeuvres],
    config: &SmootherConfig,
) -> ([f64; 3], usize) {
    let grid = jerk_psd_grid(config);
    let mut best = [(f64::NEG_INFINITY, config.jerk_psd_max); 3];
    let mut scored = 0;
    for &q in &grid {
        let mut log_likelihood = [0.0; 3];
        scored = 0;
        for (segment, marks) in segments.iter().zip(manoeuvres) {
            let pass = forward(segment, [q; 3], true, config, marks);
            for (sum, l) in log_likelihood.iter_mut().zip(pass.log_likelihood) {
                *sum += l;
            }
            scored += pass.scored_fixes;
        }
        if scored == 0 {
            return ([config.jerk_psd_max; 3], 0);
        }
        for (b, l) in best.iter_mut().zip(log_likelihood) {
            if l > b.0 {
                *b = (l, q);
            }
        }
    }
    (best.map(|(_, q)| q), scored)
}

/// The forward pass's record of one sample.
struct Step {
    /// Predicted state and covariance (before this sample's fix).
    prior: (State, StateCovariance),
    /// Filtered state and covariance (after it).
    posterior: (State, StateCovariance),
}

struct ForwardPass {
    /// Index of the segment's first fix; steps start there.
    first: usize,
    steps: Vec<Step>,
    /// Per-axis log-likelihood of the innovations, the first three fixes
    /// left out (they settle position, velocity and acceleration).
    log_likelihood: [f64; 3],
    /// Fixes whose innovations are in `log_likelihood`.
    scored_fixes: usize,
    /// Per sample of the segment, per axis: the innovation over its sigma
    /// (`None` where none was scored; scoring passes only).
    normalized_innovations: Vec<[Option<f64>; 3]>,
}

fn transition(dt: f64) -> StateCovariance {
    let mut f = StateCovariance::identity();
    for i in 0..3 {
        f[(i, i + 3)] = dt;
        f[(i, i + 6)] = 0.5 * dt * dt;
        f[(i + 3, i + 6)] = dt;
    }
    f
}

/// White-jerk process noise over `dt` with density `q[axis]`.
fn process_noise(dt: f64, q: [f64; 3]) -> StateCovariance {
    let (d2, d3, d4, d5) = (dt * dt, dt.powi(3), dt.powi(4), dt.powi(5));
    let block = [
        [d5 / 20.0, d4 / 8.0, d3 / 6.0],
        [d4 / 8.0, d3 / 3.0, d2 / 2.0],
        [d3 / 6.0, d2 / 2.0, dt],
    ];
    let mut m = StateCovariance::zeros();
    for (axis, &qa) in q.iter().enumerate() {
        for (r, row) in block.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                m[(axis + 3 * r, axis + 3 * c)] = qa * v;
            }
        }
    }
    m
}

fn observation() -> Observation {
    let mut h = Observation::zeros();
    for i in 0..3 {
        h[(i, i)] = 1.0;
    }
    h
}

/// The fix's covariance as the filter takes it: floored, and diagonal for
/// the likelihood search.
fn measurement_noise(
    m: &MeasuredPosition,
    diagonal: bool,
    config: &SmootherConfig,
) -> Matrix3<f64> {
    let floor = config.min_position_sigma_m.powi(2);
    let mut r = 0.5 * (m.covariance + m.covariance.transpose());
    if diagonal {
        r = Matrix3::from_diagonal(&r.diagonal());
    }
    for i in 0..3 {
        r[(i, i)] = r[(i, i)].max(floor);
    }
    r
}

/// The filter over one segment with density `q`, the marked steps at
/// `jerk_psd_max`. A `scoring` pass leaves out the fixes' cross-axis
/// covariance, which decouples the axes and scores each one's likelihood,
/// and keeps no steps.
fn forward(
    segment: &[Sample],
    q: [f64; 3],
    scoring: bool,
    config: &SmootherConfig,
    manoeuvres: &[[bool; 3]],
) -> ForwardPass {
    let mut pass = ForwardPass {
        first: segment.len(),
        steps: Vec::new(),
        log_likelihood: [0.0; 3],
        scored_fixes: 0,
        normalized_innovations: vec![[None; 3]; segment.len()],
    };
    let Some(first) = segment.iter().position(|s| s.fix.is_some()) else {
        return pass;
    };
    pass.first = first;
    let h = observation();
    let mut x = State::zeros();
    let mut p = StateCovariance::zeros();
    let mut t_prev = segment[first].t_s;
    let mut fixes_seen = 0usize;
    for (i, sample) in segment.iter().enumerate().skip(first) {
        if i == first {
            let m = sample.fix.as_ref().expect("first fix");
            (x, p) = initial_state(m, scoring, config);
            fixes_seen = 1;
            if !scoring {
                pass.steps.push(Step {
                    prior: (x, p),
                    posterior: (x, p),
                });
            }
            continue;
        }
        let dt = sample.t_s - t_prev;
        t_prev = sample.t_s;
        let f = transition(dt);
        x = f * x;
        let step_q = step_density(q, &manoeuvres[i], config);
        p = f * p * f.transpose() + process_noise(dt, step_q);
        let prior = (x, p);
        if let Some(m) = &sample.fix {
            let r = measurement_noise(m, scoring, config);
            let innovation = m.position_m - h * x;
            let s = h * p * h.transpose() + r;
            if let Some(s_inv) = s.try_inverse() {
                if fixes_seen >= 3 && scoring {
                    pass.scored_fixes += 1;
                    for (axis, ll) in pass.log_likelihood.iter_mut().enumerate() {
                        let var = s[(axis, axis)];
                        let nis = innovation[axis] * innovation[axis] / var;
                        *ll -= 0.5 * ((2.0 * std::f64::consts::PI * var).ln() + nis);
                        pass.normalized_innovations[i][axis] = Some(innovation[axis] / var.sqrt());
                    }
                }
                let k = p * h.transpose() * s_inv;
                x += k * innovation;
                // Joseph form: stays symmetric and positive definite.
                let i_kh = StateCovariance::identity() - k * h;
                p = i_kh * p * i_kh.transpose() + k * r * k.transpose();
                fixes_seen += 1;
            }
        }
        if !scoring {
            pass.steps.push(Step {
                prior,
                posterior: (x, p),
            });
        }
    }
    pass
}

/// The filter's state at a segment's first fix: its position with the
/// fix's covariance, at rest within the configured speed and acceleration
/// sigmas.
fn initial_state(
    m: &MeasuredPosition,
    scoring: bool,
    config: &SmootherConfig,
) -> (State, StateCovariance) {
    let mut x = State::zeros();
    let mut p = StateCovariance::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&m.position_m);
    p.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&measurement_noise(m, scoring, config));
    let v2 = config.initial_speed_sigma_mps.powi(2);
    let a2 = config.initial_acceleration_sigma_mps2.powi(2);
    for k in 0..3 {
        p[(k + 3, k + 3)] = v2;
        p[(k + 6, k + 6)] = a2;
    }
    (x, p)
}

/// The density of the step into a sample: `jerk_psd_max` on the axes
/// marked as a manoeuvre there.
fn step_density(q: [f64; 3], marks: &[bool; 3], config: &SmootherConfig) -> [f64; 3] {
    let mut out = q;
    for (o, &m) in out.iter_mut().zip(marks) {
        if m {
            *o = config.jerk_psd_max;
        }
    }
    out
}

/// One segment, forward then backward; `None` if the backward pass met a
/// covariance it could not factor.
fn smooth_segment(
    segment: &[Sample],
    q: [f64; 3],
    config: &SmootherConfig,
    manoeuvres: &[[bool; 3]],
) -> Option<Vec<Option<SmoothedPosition>>> {
    let pass = forward(segment, q, false, config, manoeuvres);
    let mut out = vec![None; segment.len()];
    let Some(last) = segment.iter().rposition(|s| s.fix.is_some()) else {
        return Some(out);
    };
    let local_last = last - pass.first;
    let (mut xs, mut ps) = pass.steps[local_last].posterior;
    let emit = |x: &State, p: &StateCovariance| SmoothedPosition {
        position_m: x.fixed_rows::<3>(0).into_owned(),
        covariance: p.fixed_view::<3, 3>(0, 0).into_owned(),
    };
    out[last] = Some(emit(&xs, &ps));
    for local in (0..local_last).rev() {
        let i = pass.first + local;
        let (x_post, p_post) = &pass.steps[local].posterior;
        let (x_prior, p_prior) = &pass.steps[local + 1].prior;
        let f = transition(segment[i + 1].t_s - segment[i].t_s);
        // Gain C = P⁺ Fᵀ (P⁻)⁻¹, from Cᵀ = (P⁻)⁻¹ F P⁺ (both symmetric).
        let chol = Cholesky::new(0.5 * (p_prior + p_prior.transpose()))?;
        let c = chol.solve(&(f * p_post)).transpose();
        xs = x_post + c * (xs - x_prior);
        ps = p_post + c * (ps - p_prior) * c.transpose();
        ps = 0.5 * (ps + ps.transpose());
        out[i] = Some(emit(&xs, &ps));
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::test_walks::{Noise, RATE_HZ, samples, walk};
    use super::*;

    fn errors(
        segment: &[Sample],
        smoothed: &[Option<SmoothedPosition>],
        truth: impl Fn(f64) -> Vector3<f64>,
    ) -> (f64, f64, f64, f64) {
        let (mut raw_sum, mut raw_max, mut sm_sum, mut sm_max, mut n) =
            (0.0, 0.0f64, 0.0, 0.0f64, 0);
        for (s, out) in segment.iter().zip(smoothed) {
            if let (Some(m), Some(o)) = (&s.fix, out) {
                let t = truth(s.t_s);
                let raw = (m.position_m - t).norm();
                let sm = (o.position_m - t).norm();
                raw_sum += raw;
                raw_max = raw_max.max(raw);
                sm_sum += sm;
                sm_max = sm_max.max(sm);
                n += 1;
            }
        }
        (raw_sum / n as f64, raw_max, sm_sum / n as f64, sm_max)
    }

    #[test]
    fn a_smooth_walk_is_smoothed_hard() {
        let truth = |t| walk(t, 0.42, 0.012, 0.7);
        let segment = samples(200, 3e-4, None, truth);
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        let (raw_mean, raw_max, mean, max) = errors(&segment, &out.segments[0], truth);
        assert!(mean < 0.6 * raw_mean, "mean {mean} vs fixes {raw_mean}");
        assert!(max < 0.6 * raw_max, "max {max} vs fixes {raw_max}");
        // The lateral axis moves least: it gets the smallest density.
        assert!(out.jerk_psd[0] < out.jerk_psd[2], "{:?}", out.jerk_psd);
    }

    #[test]
    fn a_brisk_bobbing_walk_is_followed_not_lagged() {
        // 1.4 m/s, a 3 cm bob at 2 steps a second: a strong gait.
        let truth = |t| walk(t, 1.4, 0.03, 2.0);
        let segment = samples(300, 3e-4, None, truth);
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        let (raw_mean, raw_max, mean, max) = errors(&segment, &out.segments[0], truth);
        assert!(mean < raw_mean, "mean {mean} vs fixes {raw_mean}");
        assert!(max < raw_max * 1.05, "max {max} vs fixes {raw_max}");
        // The bob needs a far larger density than the sway.
        assert!(
            out.jerk_psd[2] > 10.0 * out.jerk_psd[0],
            "{:?}",
            out.jerk_psd
        );
    }

    #[test]
    fn a_sudden_reversal_is_followed_not_smoothed_through() {
        // The simulator's walk turns back on the spot: the velocity flips
        // from +0.42 to -0.42 m/s between two pairs.
        let turn_s = 4.0;
        let truth = move |t: f64| {
            let along = if t < turn_s { t } else { 2.0 * turn_s - t };
            walk(along, 0.42, 0.012, 0.7)
        };
        let segment = samples(150, 3e-4, None, truth);
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        let (raw_mean, raw_max, mean, max) = errors(&segment, &out.segments[0], truth);
        assert!(out.manoeuvres >= 1, "{out:?}");
        assert!(mean < 0.7 * raw_mean, "mean {mean} vs fixes {raw_mean}");
        assert!(max < raw_max, "max {max} vs fixes {raw_max}");
        // Without the manoeuvre marks the one density must serve the
        // turn too: the smoothed walk cuts the corner.
        let config = SmootherConfig {
            manoeuvre_rounds: 0,
            ..SmootherConfig::default()
        };
        let blind = smooth(std::slice::from_ref(&segment), &config).unwrap();
        let (_, _, _, blind_max) = errors(&segment, &blind.segments[0], truth);
        assert!(blind_max > max, "without marks {blind_max}, with {max}");
    }

    #[test]
    fn rough_motion_leaves_the_fixes_as_they_are() {
        // A random walk of 2 cm a pair: no model smooths that.
        let mut noise = Noise(7);
        let mut p = Vector3::zeros();
        let path: Vec<Vector3<f64>> = (0..150)
            .map(|_| {
                p += Vector3::new(noise.gauss(), noise.gauss(), noise.gauss()) * 0.02;
                p
            })
            .collect();
        let truth = |t: f64| path[(t * RATE_HZ).round() as usize];
        let segment = samples(150, 3e-4, None, truth);
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        let (raw_mean, _, mean, _) = errors(&segment, &out.segments[0], truth);
        assert!(mean < raw_mean * 1.05, "mean {mean} vs fixes {raw_mean}");
        assert!(out.jerk_psd.iter().all(|&q| q > 1e3), "{:?}", out.jerk_psd);
    }

    #[test]
    fn missed_pairs_are_interpolated_and_the_ends_left_alone() {
        let truth = |t| walk(t, 0.42, 0.012, 0.7);
        let mut segment = samples(60, 3e-4, Some(5), truth);
        segment[0].fix = None;
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        let s = &out.segments[0];
        assert!(s[0].is_none(), "before the first fix nothing is made up");
        assert!(s[59].is_none(), "nor after the last");
        for i in (4..55).step_by(5) {
            assert!(segment[i].fix.is_none());
            let o = s[i].as_ref().expect("a missed pair inside is interpolated");
            let err = (o.position_m - truth(segment[i].t_s)).norm();
            let sigma = o.covariance.trace().sqrt();
            assert!(
                err < 1e-3 && err < 4.0 * sigma,
                "pair {i}: {err} m, sigma {sigma}"
            );
        }
    }

    #[test]
    fn the_covariance_is_honest() {
        let truth = |t| walk(t, 0.42, 0.012, 0.7);
        let segment = samples(400, 3e-4, None, truth);
        let out = smooth(std::slice::from_ref(&segment), &SmootherConfig::default()).unwrap();
        // Per axis, error over sigma should have unit variance.
        let mut sum = 0.0;
        let mut n = 0.0;
        for (s, o) in segment.iter().zip(&out.segments[0]) {
            let o = o.as_ref().unwrap();
            let e = o.position_m - truth(s.t_s);
            for a in 0..3 {
                sum += e[a] * e[a] / o.covariance[(a, a)];
                n += 1.0;
            }
        }
        let ratio = sum / n;
        assert!((0.5..2.0).contains(&ratio), "mean squared z {ratio}");
    }

    #[test]
    fn bad_input_is_named() {
        let mut segment = samples(5, 3e-4, None, |t| walk(t, 0.4, 0.0, 1.0));
        segment[3].t_s = segment[2].t_s;
        let err = smooth(&[segment.clone()], &SmootherConfig::default()).unwrap_err();
        assert_eq!(
            err,
            SmoothError::TimeOrder {
                segment: 0,
                sample: 3,
                t_s: segment[2].t_s
            }
        );
        let mut segment = samples(5, 3e-4, None, |t| walk(t, 0.4, 0.0, 1.0));
        segment[1].fix.as_mut().unwrap().position_m.x = f64::NAN;
        let err = smooth(&[Vec::new(), segment], &SmootherConfig::default()).unwrap_err();
        assert_eq!(
            err,
            SmoothError::NotFinite {
                segment: 1,
                sample: 1
            }
        );
        let config = SmootherConfig {
            jerk_psd_max: 0.0,
            ..SmootherConfig::default()
        };
        assert!(matches!(smooth(&[], &config), Err(SmoothError::Config(_))));
    }

    #[test]
    fn segments_without_fixes_give_nothing() {
        let segment = vec![
            Sample {
                t_s: 0.0,
                fix: None,
            },
            Sample {
                t_s: 0.1,
                fix: None,
            },
        ];
        let out = smooth(&[segment, Vec::new()], &SmootherConfig::default()).unwrap();
        assert_eq!(out.segments, vec![vec![None, None], Vec::new()]);
        assert_eq!(out.likelihood_fixes, 0);
    }

    #[test]
    fn short_segments_choose_nothing_and_keep_their_fixes() {
        // Random poses, every fix its own track: nothing to learn from.
        let segments: Vec<Vec<Sample>> = (0..20)
            .map(|i| samples(1, 3e-4, None, move |_| Vector3::new(i as f64, 0.0, 1.5)))
            .collect();
        let config = SmootherConfig::default();
        let out = smooth(&segments, &config).unwrap();
        assert_eq!(out.likelihood_fixes, 0);
        assert_eq!(out.jerk_psd, [config.jerk_psd_max; 3]);
        for (segment, smoothed) in segments.iter().zip(&out.segments) {
            let fix = segment[0].fix.as_ref().unwrap();
            let o = smoothed[0].as_ref().unwrap();
            assert_eq!(o.position_m, fix.position_m);
        }
    }
}

//! A tracked recording smoothed pair by pair: the live track's stretches
//! cut out, their accepted fixes smoothed ([`super::smooth`]), and the pairs
//! between fixes given an interpolated pose and an honest radius.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::{MeasuredPosition, Sample, SmoothError, SmoothedPosition, SmootherConfig, smooth};
use crate::track::{FixUse, TrackState};

/// One pair of a tracked recording, as [`smooth_recording`] takes it.
#[derive(Debug, Clone, Copy)]
pub struct TrackedPair<'a> {
    /// The pair's time, seconds (increasing over the recording).
    pub t_s: f64,
    /// The live track's state after the pair, if a track lived.
    pub state: Option<&'a TrackState>,
    /// The position of the pair's own fix, if it had one.
    pub fix: Option<&'a MeasuredPosition>,
}

/// A whole recording smoothed, pair by pair.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSmoothing {
    /// The jerk spectral density chosen for x, y and z, m²/s⁵.
    pub jerk_psd: [f64; 3],
    /// Fixes whose innovations chose it (see [`super::Smoothing`]).
    pub likelihood_fixes: usize,
    /// Steps marked as manoeuvres (see [`super::Smoothing`]).
    pub manoeuvres: usize,
    /// Stretches left unsmoothed after a numerical failure (see
    /// [`super::Smoothing`]); their pairs are `None`.
    pub failed_stretches: usize,
    /// Per pair: the smoothed pose, or `None` where the pair keeps the live
    /// track's (no track, a stale track, or before the first or after the
    /// last fix of its stretch).
    pub pairs: Vec<Option<SmoothedPair>>,
}

/// One pair of a recording, smoothed.
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothedPair {
    /// The smoothed position and its covariance (which takes the fixes'
    /// errors as independent from pair to pair).
    pub position: SmoothedPosition,
    /// The orientation: the track's at a pair whose fix it took; between
    /// two such pairs, a cubic curve from the one before to the one after
    /// that keeps the turn rates at both ends.
    pub rotation: UnitQuaternion<f64>,
    /// 95 % horizontal radius, metres: the smoothed one, but never below
    /// the track's at the pair's own fix, or, between fixes, below the
    /// larger of the two fixes' either side. The fixes' errors are partly
    /// the same from pair to pair (the survey error of the markers in
    /// view, the calibration), and no averaging over pairs removes them.
    pub accuracy_radius_m: f64,
    /// No fix was taken at this pair: position and rotation are
    /// interpolated.
    pub interpolated: bool,
}

/// Smooths a recording that the live tracker ran over: cuts it into the
/// track's stretches (a new one where the track starts or restarts, or
/// changes floor; none where it is absent or stale), takes the fixes the
/// track accepted as the measurements (a fix its gate rejected is left out,
/// like a missed pair), and smooths every stretch.
pub fn smooth_recording(
    pairs: &[TrackedPair<'_>],
    config: &SmootherConfig,
) -> Result<RecordingSmoothing, SmoothError> {
    let (segments, members) = stretches(pairs);
    let smoothing = smooth(&segments, config)?;
    let mut out = vec![None; pairs.len()];
    for ((indices, segment), smoothed) in members.iter().zip(&segments).zip(smoothing.segments) {
        let stretch = Stretch {
            pairs,
            indices,
            fixed: segment.iter().map(|s| s.fix.is_some()).collect(),
        };
        for (k, position) in smoothed.into_iter().enumerate() {
            if let Some(position) = position {
                out[indices[k]] = stretch.pose(k, position, config);
            }
        }
    }
    Ok(RecordingSmoothing {
        jerk_psd: smoothing.jerk_psd,
        likelihood_fixes: smoothing.likelihood_fixes,
        manoeuvres: smoothing.manoeuvres,
        failed_stretches: smoothing.failed_segments,
        pairs: out,
    })
}

/// The track's stretches: for each, its samples (the accepted fixes'
/// positions) and the indices of its pairs in the recording.
fn stretches(pairs: &[TrackedPair<'_>]) -> (Vec<Vec<Sample>>, Vec<Vec<usize>>) {
    let mut segments: Vec<Vec<Sample>> = Vec::new();
    let mut members: Vec<Vec<usize>> = Vec::new();
    let mut open: Option<usize> = None;
    for (i, pair) in pairs.iter().enumerate() {
        let Some(state) = pair.state.filter(|s| !s.stale) else {
            open = None;
            continue;
        };
        let taken = matches!(state.fix_use, FixUse::Started | FixUse::Accepted { .. });
        let restarted = matches!(state.fix_use, FixUse::Started)
            || open.is_some_and(|s| {
                let first = members[s][0];
                pairs[first].state.map(|f| f.floor_index) != Some(state.floor_index)
            });
        if restarted || open.is_none() {
            segments.push(Vec::new());
            members.push(Vec::new());
            open = Some(segments.len() - 1);
        }
        let s = open.expect("a stretch is open");
        segments[s].push(Sample {
            t_s: pair.t_s,
            fix: pair.fix.filter(|_| taken).cloned(),
        });
        members[s].push(i);
    }
    (segments, members)
}

/// One stretch of the recording, for posing its smoothed pairs.
struct Stretch<'r, 'a> {
    pairs: &'r [TrackedPair<'a>],
    /// The recording's index of each member.
    indices: &'r [usize],
    /// Each member took a fix.
    fixed: Vec<bool>,
}

impl Stretch<'_, '_> {
    /// The nearest member with a fix at or before `k`.
    fn fix_at_or_before(&self, k: usize) -> Option<usize> {
        (0..=k).rev().find(|&m| self.fixed[m])
    }

    /// The nearest member with a fix at or after `k`.
    fn fix_at_or_after(&self, k: usize) -> Option<usize> {
        (k..self.fixed.len()).find(|&m| self.fixed[m])
    }

    fn state(&self, m: usize) -> &TrackState {
        self.pairs[self.indices[m]]
            .state
            .expect("a member has a track")
    }

    fn key(&self, m: usize) -> TimedRotation {
        TimedRotation {
            t_s: self.pairs[self.indices[m]].t_s,
            rotation: self.state(m).floor_from_camera.rotation,
        }
    }

    /// The turn rate at member `m`, a fix, from the fixes either side.
    fn turn_rate(&self, m: usize) -> Option<Vector3<f64>> {
        let neighbour = |n: Option<usize>| {
            n.map(|n| Neighbour {
                key: self.key(n),
                adjacent: n + 1 == m || m + 1 == n,
            })
        };
        let earlier = m.checked_sub(1).and_then(|i| self.fix_at_or_before(i));
        let later = (m + 1 < self.fixed.len())
            .then(|| self.fix_at_or_after(m + 1))
            .flatten();
        turn_rate_at(neighbour(earlier), self.key(m), neighbour(later))
    }

    /// The pose of member `k` from its smoothed position; `None` outside
    /// the stretch's first and last fix.
    fn pose(
        &self,
        k: usize,
        position: SmoothedPosition,
        config: &SmootherConfig,
    ) -> Option<SmoothedPair> {
        let (b, a) = (self.fix_at_or_before(k)?, self.fix_at_or_after(k)?);
        let rotation = if a == b {
            self.state(b).floor_from_camera.rotation
        } else {
            let t_s = self.pairs[self.indices[k]].t_s;
            interpolate_rotation(
                self.key(b),
                self.key(a),
                self.turn_rate(b),
                self.turn_rate(a),
                t_s,
            )
        };
        let floor_m = self
            .state(b)
            .accuracy_radius_m
            .max(self.state(a).accuracy_radius_m);
        Some(SmoothedPair {
            accuracy_radius_m: position
                .horizontal_radius_m(config.radius_sigma_factor)
                .max(floor_m),
            position,
            rotation,
            interpolated: a != b,
        })
    }
}

/// An orientation at a time.
#[derive(Debug, Clone, Copy)]
struct TimedRotation {
    t_s: f64,
    rotation: UnitQuaternion<f64>,
}

/// The nearest fix on one side of another.
#[derive(Debug, Clone, Copy)]
struct Neighbour {
    key: TimedRotation,
    /// It is the very next sample: no gap in between.
    adjacent: bool,
}

/// The turn rate (world frame, rad/s) at a fix, from the nearest fixes
/// either side of it. At a gap's end (a fix next to it on one side only) it
/// is the rate to that neighbour, the best estimate there. With gaps on
/// both sides (or none), it is the central difference over the two, so
/// that both gaps' curves meet the fix at the same rate. `None` without a
/// fix on either side.
fn turn_rate_at(
    earlier: Option<Neighbour>,
    at: TimedRotation,
    later: Option<Neighbour>,
) -> Option<Vector3<f64>> {
    let rate = |a: TimedRotation, b: TimedRotation| {
        (b.rotation * a.rotation.inverse()).scaled_axis() / (b.t_s - a.t_s)
    };
    match (earlier, later) {
        (Some(e), Some(l)) if e.adjacent && !l.adjacent => Some(rate(e.key, at)),
        (Some(e), Some(l)) if l.adjacent && !e.adjacent => Some(rate(at, l.key)),
        (Some(e), Some(l)) => Some(rate(e.key, l.key)),
        (Some(e), None) => Some(rate(e.key, at)),
        (None, Some(l)) => Some(rate(at, l.key)),
        (None, None) => None,
    }
}

/// The orientation at `t_s` between the fixes `from` and `to`: a cubic
/// Hermite curve in the rotation vectors about `from` (world frame,
/// `R = exp(φ) R_from`) that leaves `from` at `start_rate` and reaches `to`
/// at `end_rate` (rad/s, world frame; the chord's rate where unknown). The
/// end rate is mapped into the curve's chart by the inverse left Jacobian
/// at the chord, so the turn rate at `to` is the one asked for. A head that
/// turns at a steady rate is followed exactly; one whose turn rate changes
/// (the tilt of each step) far better than by the shortest arc.
fn interpolate_rotation(
    from: TimedRotation,
    to: TimedRotation,
    start_rate: Option<Vector3<f64>>,
    end_rate: Option<Vector3<f64>>,
    t_s: f64,
) -> UnitQuaternion<f64> {
    let span = to.t_s - from.t_s;
    let chord = (to.rotation * from.rotation.inverse()).scaled_axis();
    let start = start_rate.unwrap_or(chord / span);
    let end = inverse_left_jacobian(&chord) * end_rate.unwrap_or(chord / span);
    let u = (t_s - from.t_s) / span;
    let (u2, u3) = (u * u, u * u * u);
    // Hermite basis: p0 = 0, p1 = chord, tangents scaled by the span.
    let h10 = u3 - 2.0 * u2 + u;
    let h01 = -2.0 * u3 + 3.0 * u2;
    let h11 = u3 - u2;
    let phi = chord * h01 + start * (span * h10) + end * (span * h11);
    UnitQuaternion::from_scaled_axis(phi) * from.rotation
}

/// The inverse of SO(3)'s left Jacobian at `phi`: maps a world-frame rate
/// at `exp(phi)` to the rate of `phi`.
fn inverse_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = phi.cross_matrix();
    let c = if theta < 1e-6 {
        1.0 / 12.0
    } else {
        1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
    };
    Matrix3::identity() - 0.5 * k + c * k * k
}

#[cfg(test)]
mod tests {
    use super::super::test_walks::{Noise, RATE_HZ, fix_at, walk};
    use super::*;

    #[test]
    fn the_inverse_left_jacobian_undoes_the_left_jacobian() {
        // J_l(φ) = I + (1 - cos θ)/θ² [φ]x + (θ - sin θ)/θ³ [φ]x².
        for phi in [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.3, -1.1, 0.7),
            Vector3::new(1e-8, 0.0, 2e-8),
        ] {
            let theta: f64 = phi.norm();
            let k = phi.cross_matrix();
            let j = if theta < 1e-6 {
                Matrix3::identity() + 0.5 * k
            } else {
                Matrix3::identity()
                    + (1.0 - theta.cos()) / (theta * theta) * k
                    + (theta - theta.sin()) / theta.powi(3) * k * k
            };
            let err = (j * inverse_left_jacobian(&phi) - Matrix3::identity()).norm();
            assert!(err < 1e-9, "{phi:?}: {err}");
        }
    }

    #[test]
    fn the_curve_meets_both_fixes_at_their_turn_rates() {
        let from = TimedRotation {
            t_s: 0.0,
            rotation: UnitQuaternion::identity(),
        };
        let to = TimedRotation {
            t_s: 1.0,
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1.0)),
        };
        let (start, end) = (Vector3::new(0.2, 0.0, 0.9), Vector3::new(0.5, 0.0, 1.1));
        let at = |t: f64| interpolate_rotation(from, to, Some(start), Some(end), t);
        assert!(at(0.0).angle_to(&from.rotation) < 1e-12);
        assert!(at(1.0).angle_to(&to.rotation) < 1e-12);
        let h = 1e-6;
        let rate_at = |t: f64| (at(t + h) * at(t - h).inverse()).scaled_axis() / (2.0 * h);
        assert!((rate_at(h) - start).norm() < 1e-4, "{:?}", rate_at(h));
        assert!(
            (rate_at(1.0 - h) - end).norm() < 1e-4,
            "{:?}",
            rate_at(1.0 - h)
        );
    }

    #[test]
    fn a_fix_between_two_gaps_gives_both_the_same_rate() {
        let key = |t_s: f64, yaw: f64| TimedRotation {
            t_s,
            rotation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        };
        let (f1, f2, f3) = (key(0.0, 0.0), key(0.5, 0.4), key(1.0, 0.6));
        let far = |key| {
            Some(Neighbour {
                key,
                adjacent: false,
            })
        };
        let rate = turn_rate_at(far(f1), f2, far(f3)).unwrap();
        let h = 1e-6;
        let before =
            interpolate_rotation(f1, f2, turn_rate_at(None, f1, far(f2)), Some(rate), 0.5 - h);
        let after =
            interpolate_rotation(f2, f3, Some(rate), turn_rate_at(far(f2), f3, None), 0.5 + h);
        let across = (after * before.inverse()).scaled_axis() / (2.0 * h);
        assert!((across - rate).norm() < 1e-3, "{across:?} vs {rate:?}");
    }

    #[test]
    fn a_recording_is_cut_where_the_track_is_and_rejected_fixes_are_left_out() {
        use crate::track::{Tracker, TrackerConfig};
        let truth = |t| walk(t, 0.42, 0.012, 0.7);
        let mut noise = Noise(11);
        // A tracker that gates one marker's fix (see `restart_min_markers`).
        let mut tracker = Tracker::new(TrackerConfig {
            restart_min_markers: 2,
            ..TrackerConfig::default()
        });
        let mut fixes: Vec<Option<MeasuredPosition>> = Vec::new();
        let mut states = Vec::new();
        let mut times = Vec::new();
        for i in 0..150usize {
            let t_s = i as f64 / RATE_HZ;
            let sigma = 3e-4;
            let fix = match i {
                // A wrong fix on one marker, 20 cm off: the gate rejects it.
                30 => {
                    let mut f = fix_at(truth(t_s) + Vector3::new(0.2, 0.0, 0.0), 0, sigma);
                    f.markers = vec![9];
                    Some(f)
                }
                // 2 s without a marker: the track goes stale.
                60..90 => None,
                // The second floor from pair 120 on: the track restarts.
                _ => {
                    let p = truth(t_s)
                        + Vector3::new(noise.gauss(), noise.gauss(), noise.gauss()) * sigma;
                    Some(fix_at(p, usize::from(i >= 120), sigma))
                }
            };
            states.push(tracker.update(t_s, fix.as_ref()));
            fixes.push(fix.as_ref().map(MeasuredPosition::of_fix));
            times.push(t_s);
        }
        assert!(matches!(
            states[30].as_ref().unwrap().fix_use,
            FixUse::Rejected { .. }
        ));
        assert!(states[80].as_ref().unwrap().stale);
        assert!(matches!(
            states[120].as_ref().unwrap().fix_use,
            FixUse::Started
        ));
        let pairs: Vec<TrackedPair<'_>> = (0..150)
            .map(|i| TrackedPair {
                t_s: times[i],
                state: states[i].as_ref(),
                fix: fixes[i].as_ref(),
            })
            .collect();
        let out = smooth_recording(&pairs, &SmootherConfig::default()).unwrap();
        // The rejected pair is interpolated from its neighbours, not pulled
        // towards the wrong fix; its radius is at least its neighbours'.
        let at_30 = out.pairs[30].as_ref().expect("inside a stretch");
        assert!(at_30.interpolated);
        assert!((at_30.position.position_m - truth(times[30])).norm() < 1e-3);
        let neighbours = [29, 31].map(|i| states[i].as_ref().unwrap().accuracy_radius_m);
        assert!(at_30.accuracy_radius_m >= neighbours[0].max(neighbours[1]));
        // The stale pairs keep the track's held position.
        assert!(out.pairs[80].is_none());
        // Coasted but not yet stale pairs past the stretch's last fix too.
        assert!(out.pairs[60].is_none());
        // Every fixed pair of every stretch is smoothed, and better than
        // the fixes on this smooth walk.
        let (mut raw, mut smoothed, mut n) = (0.0, 0.0, 0.0);
        for i in (0..150).filter(|&i| i != 30 && !(60..90).contains(&i)) {
            let o = &out.pairs[i]
                .as_ref()
                .unwrap_or_else(|| panic!("pair {i}"))
                .position;
            let t = truth(times[i]);
            raw += (fixes[i].as_ref().unwrap().position_m - t).norm();
            smoothed += (o.position_m - t).norm();
            n += 1.0;
        }
        assert!(
            smoothed < 0.8 * raw,
            "smoothed {} vs fixes {} mm",
            smoothed / n * 1e3,
            raw / n * 1e3
        );
        assert!(out.likelihood_fixes > 100);
    }

    #[test]
    fn a_gap_between_fixes_is_interpolated_in_position_and_orientation() {
        use crate::track::{Tracker, TrackerConfig};
        // Turning at 60°/s while walking, with a 6° roll at the gait's
        // rhythm; pairs 20-27 see no marker.
        let truth = |t: f64| {
            nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::from(walk(t, 0.42, 0.012, 0.7)),
                UnitQuaternion::from_euler_angles(
                    6f64.to_radians() * (2.2 * t).sin(),
                    0.0,
                    (60.0 * t).to_radians(),
                ),
            )
        };
        let mut noise = Noise(5);
        let mut tracker = Tracker::new(TrackerConfig::default());
        let (mut states, mut fixes) = (Vec::new(), Vec::new());
        for i in 0..45usize {
            let t_s = i as f64 / RATE_HZ;
            let fix = (!(20..28).contains(&i)).then(|| {
                let p = truth(t_s).translation.vector
                    + Vector3::new(noise.gauss(), noise.gauss(), noise.gauss()) * 3e-4;
                let mut f = fix_at(p, 0, 3e-4);
                f.floor_from_camera.rotation = truth(t_s).rotation;
                f
            });
            states.push(tracker.update(t_s, fix.as_ref()));
            fixes.push(fix.as_ref().map(MeasuredPosition::of_fix));
        }
        let pairs: Vec<TrackedPair<'_>> = (0..45)
            .map(|i| TrackedPair {
                t_s: i as f64 / RATE_HZ,
                state: states[i].as_ref(),
                fix: fixes[i].as_ref(),
            })
            .collect();
        let out = smooth_recording(&pairs, &SmootherConfig::default()).unwrap();
        let (mut worst, mut worst_arc) = (0.0f64, 0.0f64);
        let ends = [19, 28].map(|i| states[i].as_ref().unwrap().floor_from_camera.rotation);
        for i in 20..28 {
            let t_s = i as f64 / RATE_HZ;
            let p = out.pairs[i].as_ref().expect("between two fixes");
            assert!(p.interpolated);
            let pos_err = (p.position.position_m - truth(t_s).translation.vector).norm();
            let rot_err = p.rotation.angle_to(&truth(t_s).rotation).to_degrees();
            let coasted = states[i].as_ref().unwrap();
            let coasted_rot = coasted
                .floor_from_camera
                .rotation
                .angle_to(&truth(t_s).rotation);
            assert!(pos_err < 1e-3, "pair {i}: {pos_err} m");
            assert!(
                rot_err < 0.25,
                "pair {i}: {rot_err}° (the track's {coasted_rot} rad)"
            );
            // The shortest arc between the gap's ends, for comparison.
            let arc = ends[0].slerp(&ends[1], (i - 19) as f64 / 9.0);
            worst_arc = worst_arc.max(arc.angle_to(&truth(t_s).rotation).to_degrees());
            worst = worst.max(rot_err);
            assert!(p.accuracy_radius_m >= states[19].as_ref().unwrap().accuracy_radius_m);
        }
        assert!(
            worst < worst_arc / 3.0,
            "{worst}° against the arc's {worst_arc}°"
        );
        assert!(!out.pairs[19].as_ref().unwrap().interpolated);
    }
}

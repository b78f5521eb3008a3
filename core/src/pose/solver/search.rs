//! The search for the pose: the starting group of markers and its joint
//! solve (consensus over the single-marker hypotheses, the prior's choice
//! without a majority), the outlier loop, and the flip ambiguity settled by
//! the data, the prior or not at all.

use super::*;

impl Solver {
    /// Consensus on `members`, and, when no majority emerges, the prior's
    /// choice between the two groups.
    pub(super) fn choose_group(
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
    pub(super) fn prefer_second(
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
                    threshold: test.quantile(st.dof()) * scale2,
                },
            ));
        }
        s.outliers.sort_by_key(|(i, _)| *i);
        s
    }

    /// Squared normalized distance of a `camera_from_floor` pose from the
    /// prior `floor_from_camera`.
    pub(super) fn prior_d2(
        &self,
        camera_from_floor: &Isometry3<f64>,
        prior: &Isometry3<f64>,
    ) -> f64 {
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
    pub(super) fn corner_cost_until(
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
    pub(super) fn consensus(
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
    pub(super) fn outlier_loop(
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
        let fits = FitsAt::new(lm.camera_from_floor, self.markers.len(), &stats);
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
            fits: Some(fits),
        })
    }

    /// Refines the best other local solution and settles the ambiguity by
    /// the data, the prior, or not at all (`fits`: the inliers' figures, if
    /// known at some pose).
    pub(super) fn settle_ambiguity(
        &mut self,
        camera: &CameraModel,
        best: LmResult,
        inliers: &[usize],
        prior: Option<&Isometry3<f64>>,
        fits: Option<&FitsAt>,
    ) -> (LmResult, Option<(LmResult, f64)>, Ambiguity) {
        let best_pose = best.camera_from_floor.inverse();
        let Some(alt_start) = self.flip_partner(camera, &best, inliers, fits) else {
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
    pub(super) fn flip_partner(
        &self,
        camera: &CameraModel,
        best: &LmResult,
        inliers: &[usize],
        fits: Option<&FitsAt>,
    ) -> Option<Isometry3<f64>> {
        let best_pose = best.camera_from_floor.inverse();
        let best_frame = Frame::new(&best.camera_from_floor);
        let best_cost: f64 = inliers
            .iter()
            .map(
                |&j| match fits.and_then(|f| f.get(&best.camera_from_floor, j)) {
                    Some(f) => f.corner_sq_px,
                    None => self.corner_sq_px(camera, &best_frame, j),
                },
            )
            .sum();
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
    pub(super) fn rms_px(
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
                    _ => test.quantile(s.dof()) * scale2,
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

//! The guided fit's linear part and checks: the brightness plane and
//! background by least squares, the normal equations of the corners, the
//! residual sum, the noise and misfit, the evenness over blocks and the
//! test of the marker's parts.

use super::*;

impl GuidedScratch {
    /// Brightness plane and background by linear least squares for the
    /// rendered geometry: `[a0, a_s, a_t, background]`.
    pub(super) fn fit_linear(&self) -> Option<[f64; 4]> {
        // The upper triangle (row a, column c >= a), mirrored, as in
        // `normal_equations`: each entry the same sum in the same order as
        // the outer products' `m += q q^T`.
        let mut upper = [[0.0f64; 4]; 4];
        let mut r = SVector::<f64, 4>::zeros();
        for ((&b, &(s, t)), &y) in self.model.iter().zip(&self.frac).zip(&self.data) {
            let b = f64::from(b);
            let q = [b, b * (s - 0.5), b * (t - 0.5), 1.0];
            for (a, row) in upper.iter_mut().enumerate() {
                for (e, &qc) in row[a..].iter_mut().zip(&q[a..]) {
                    *e += q[a] * qc;
                }
            }
            r += SVector::<f64, 4>::from(q) * f64::from(y);
        }
        let m = SMatrix::<f64, 4, 4>::from_fn(|a, c| upper[a.min(c)][a.max(c)]);
        let x = m.lu().solve(&r)?;
        Some([x[0], x[1], x[2], x[3]])
    }

    /// Gauss–Newton normal equations of all parameters at the rendered
    /// geometry and linear parameters `lin`: the corners through the
    /// rendered changes in `moved`, scaled by the local brightness.
    pub(super) fn normal_equations(
        &self,
        lin: &[f64; 4],
    ) -> (SMatrix<f64, NP, NP>, SVector<f64, NP>) {
        // The upper triangle only (row a, column b >= a), mirrored at the
        // end: each entry is the same sum, in the same order, as a full
        // outer product's.
        let mut upper = [[0.0f64; NP]; NP];
        let mut rhs = SVector::<f64, NP>::zeros();
        let n_px = self.model.len();
        for i in 0..n_px {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let res = f64::from(self.data[i]) - (lin[3] + amp * b);
            let mut q = SVector::<f64, NP>::zeros();
            let mut lit = b.abs() > 1e-5;
            for p in 0..NG {
                let d = f64::from(self.moved[p * n_px + i]);
                lit |= d != 0.0;
                q[p] = amp * d;
            }
            if !lit {
                // Beyond the blurred pattern: only the background.
                upper[11][11] += 1.0;
                rhs[11] += res;
                continue;
            }
            q[8] = b;
            q[9] = b * (s - 0.5);
            q[10] = b * (t - 0.5);
            q[11] = 1.0;
            for (a, row) in upper.iter_mut().enumerate() {
                for (e, &qb) in row[a..].iter_mut().zip(&q.as_slice()[a..]) {
                    *e += qb * q[a];
                }
            }
            rhs.axpy(res, &q, 1.0);
        }
        let n = SMatrix::<f64, NP, NP>::from_fn(|a, b| upper[a.min(b)][a.max(b)]);
        (n, rhs)
    }

    /// The pattern test: at the fitted corners the frame, the set cells and
    /// the blank cells are rendered alone and their brightness fitted
    /// together (the fit's brightness plane and background kept). The set
    /// cells must be as bright as the frame and the blank ones dark, each
    /// within `MAX_PART_DEVIATION` of the frame's brightness and four of
    /// its standard errors: a lit square, another ID or another turn fail
    /// it wherever the signal allows (a faint marker's cells are too small
    /// a part of its light to tell: there the test cannot fail).
    pub(super) fn check_parts(
        &mut self,
        region: &Region,
        pattern: &Pattern,
        inv: &SquareHomography,
        kg: &[f32],
        lin: &[f64; 4],
        noise: f64,
    ) -> Result<(), GuidedFailure> {
        let set = pattern.bits;
        let blank = pattern.all_cells() & !set;
        let parts = [
            pattern.part(true, 0),
            pattern.part(false, set),
            pattern.part(false, blank),
        ];
        let mut models: [Vec<f32>; 3] = Default::default();
        // The geometry is the same for every part, so `frac` stays valid.
        for (m, part) in models.iter_mut().zip(&parts) {
            self.render_pattern(region, part, inv, kg);
            std::mem::swap(m, &mut self.model);
        }
        let mut n = nalgebra::Matrix3::<f64>::zeros();
        let mut r = nalgebra::Vector3::<f64>::zeros();
        let [frame_m, set_m, blank_m] = &models;
        for (i, (&(s, t), &y)) in self.frac.iter().zip(&self.data).enumerate() {
            // The fitted plane's gain, relative to its mean.
            let gain = (lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5)) / lin[0];
            let q = nalgebra::Vector3::new(
                gain * f64::from(frame_m[i]),
                gain * f64::from(set_m[i]),
                gain * f64::from(blank_m[i]),
            );
            n += q * q.transpose();
            r += q * (f64::from(y) - lin[3]);
        }
        let Some(inv_n) = n.try_inverse() else {
            return Err(GuidedFailure::NoConvergence);
        };
        let a = inv_n * r;
        let se = |k: usize| noise * inv_n[(k, k)].max(0.0).sqrt();
        let frame = a[0];
        let set_ok = set == 0 || (a[1] - frame).abs() <= MAX_PART_DEVIATION * frame + 4.0 * se(1);
        let blank_ok = blank == 0 || a[2] <= MAX_PART_DEVIATION * frame + 4.0 * se(2);
        if frame > 0.0 && set_ok && blank_ok {
            Ok(())
        } else {
            Err(GuidedFailure::WrongPattern {
                set: a[1] / frame,
                blank: a[2] / frame,
            })
        }
    }

    /// Residual sum of squares of the rendered geometry with `lin`.
    pub(super) fn rss(&self, lin: &[f64; 4]) -> f64 {
        self.model
            .iter()
            .zip(&self.frac)
            .zip(&self.data)
            .map(|((&b, &(s, t)), &y)| {
                let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
                (f64::from(y) - (lin[3] + amp * f64::from(b))).powi(2)
            })
            .sum()
    }

    /// The noise (MAD of the residual where the pattern is dark) and the
    /// mean squared residual where it is lit, in noise variances.
    pub(super) fn noise_and_chi2(&self, lin: &[f64; 4]) -> Residuals {
        let mut dark = Vec::new();
        let mut inner = Vec::new();
        let (mut lit_rss, mut lit_n) = (0.0, 0usize);
        for i in 0..self.model.len() {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let res = f64::from(self.data[i]) - (lin[3] + amp * b);
            if b < 0.02 {
                dark.push(res);
                if (0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) {
                    inner.push(res);
                }
            } else if b > 0.1 {
                lit_rss += res * res;
                lit_n += 1;
            }
        }
        let (noise, centre) = if dark.len() >= 8 {
            let mid = dark.len() / 2;
            let med = *dark.select_nth_unstable_by(mid, f64::total_cmp).1;
            let mut dev: Vec<f64> = dark.iter().map(|r| (r - med).abs()).collect();
            let m = *dev.select_nth_unstable_by(mid, f64::total_cmp).1;
            ((m * 1.4826).max(0.05), med)
        } else {
            (0.05, 0.0)
        };
        let chi2 = if lit_n > 0 {
            lit_rss / lit_n as f64 / (noise * noise)
        } else {
            f64::INFINITY
        };
        let bright = inner
            .iter()
            .filter(|&&r| (r - centre).abs() > 4.0 * noise)
            .count();
        let clutter = if bright >= 3 {
            bright as f64 / inner.len() as f64
        } else {
            0.0
        };
        Residuals {
            noise,
            chi2,
            clutter,
        }
    }

    /// The brightness of each of the marker's `BLOCKS x BLOCKS` blocks (in
    /// marker fractions) over the fit's; the first that is darker or
    /// brighter than the fit by more than `MAX_BLOCK_DEVIATION` and four of
    /// its standard errors (a hidden part). A block's standard error is
    /// about 4 / `sigmas`, so a wholly hidden block is caught only above
    /// about 16 sigmas: a fainter marker's blocks are too noisy to tell.
    pub(super) fn uneven_block(&self, lin: &[f64; 4], noise: f64) -> Option<f64> {
        const B: usize = BLOCKS;
        let mut num = [0.0f64; B * B];
        let mut den = [0.0f64; B * B];
        for i in 0..self.model.len() {
            let (s, t) = self.frac[i];
            let b = f64::from(self.model[i]);
            if b < 0.02 {
                continue;
            }
            let amp = lin[0] + lin[1] * (s - 0.5) + lin[2] * (t - 0.5);
            let m = amp * b;
            let block = |f: f64| ((f * B as f64).max(0.0) as usize).min(B - 1);
            let q = block(s) + B * block(t);
            num[q] += (f64::from(self.data[i]) - lin[3]) * m;
            den[q] += m * m;
        }
        (0..B * B).find_map(|q| {
            // A block of blank cells expects no light: nothing to compare.
            if den[q] <= 0.0 {
                return None;
            }
            let ratio = num[q] / den[q];
            let se = noise / den[q].sqrt();
            ((ratio - 1.0).abs() > MAX_BLOCK_DEVIATION.max(4.0 * se)).then_some(ratio)
        })
    }
}

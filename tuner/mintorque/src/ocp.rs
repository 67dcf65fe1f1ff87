//! A primal-dual interior-point solver for the SCP's convex subproblem that uses its structure:
//! an optimal-control QP, whose Newton systems a Riccati recursion solves in O(N) with X × X
//! and U × U blocks (the method of HPIPM, Frison & Diehl 2020). X = 2U states (q, q̇) and U
//! torques per stage, Z = X + U: the 2-link arm's problem is `Ocp<4, 2, 6>`; an arm's is padded
//! to [`MAX_JOINTS`](funnelbot_env::chain::MAX_JOINTS) joints (`Ocp<14, 7, 21>`), its unused
//! joints' states and torques zero in every row, so they stay exactly zero.
//!
//! ```text
//! minimise  Σ_k ½ h ‖u_k‖² + g_kᵀ u_k + Σ_j μ_j s_j
//! s.t.      x_0 = 0,  x_{k+1} = A_k x_k + B_k u_k             k = 0..N-1
//!           a_rᵀ (x_k, u_k) + c_r s_j(r) ≤ b_r               every row r of stage k (s optional)
//!           s ≥ 0
//! ```
//!
//! Why by hand: clarabel solves this QP as a general sparse one (an LDLᵀ of a 30,000-row KKT
//! system per interior-point iteration, with iterative refinement), and no Rust library solves
//! optimal-control QPs by Riccati (HPIPM is C on BLASFEO). The states are kept as the forward
//! simulation of the torques, so the dynamics hold exactly in every iterate and the
//! interior-point method only has the inequality rows to make feasible; each slack touches the
//! rows of one stage only and is eliminated there (a rank-one update of the stage's Hessian).
//!
//! The iteration is Mehrotra's predictor-corrector with one step length for primal and dual
//! (Nocedal & Wright, *Numerical Optimization*, §16.6). It stops at the tolerances the
//! subproblem asks of clarabel, with the residuals normalised by the data's largest entries
//! (at least as strict as clarabel's normalisation). When it does not converge or stalls, the
//! caller falls back on clarabel (`transcription.rs`).

use nalgebra::{Cholesky, Const, SMatrix, SVector};

/// One inequality row of a stage: `a · (x_k, u_k) + c s_j ≤ b` (`slack = Some((j, c))`).
/// At the last stage (k = N) there is no u and `a[X..Z]` must be zero.
#[derive(Clone, Debug)]
pub(super) struct Row<const Z: usize> {
    pub(super) a: SVector<f64, Z>,
    pub(super) slack: Option<(usize, f64)>,
    pub(super) b: f64,
    /// A typical size of the row's slackness (its trust-region width): the starting point
    /// keeps at least this much, so that rows active at δ = 0 start in the interior.
    pub(super) scale: f64,
}

/// The QP above. `rows[start[k]..start[k + 1]]` are stage k's rows, k = 0..=N.
#[derive(Debug)]
pub(super) struct Ocp<const X: usize, const U: usize, const Z: usize> {
    pub(super) a: Vec<SMatrix<f64, X, X>>,
    pub(super) b: Vec<SMatrix<f64, X, U>>,
    /// Hessian h (the same for every torque) and gradient g_k of the torque cost.
    pub(super) h: f64,
    pub(super) g: Vec<SVector<f64, U>>,
    pub(super) rows: Vec<Row<Z>>,
    pub(super) start: Vec<usize>,
    /// μ_j of every slack; slack j may appear in the rows of one stage only.
    pub(super) slack_cost: Vec<f64>,
}

/// Stopping tolerances, as clarabel's settings of the same names.
#[derive(Clone, Copy, Debug)]
pub(super) struct Tolerances {
    pub(super) gap_abs: f64,
    pub(super) gap_rel: f64,
    pub(super) feas: f64,
    pub(super) max_iter: u32,
}

/// A solution to the tolerances, with the states of its torques.
pub(super) struct Solution<const X: usize, const U: usize> {
    pub(super) x: Vec<SVector<f64, X>>,
    pub(super) u: Vec<SVector<f64, U>>,
    pub(super) s: Vec<f64>,
    pub(super) iterations: u32,
}

/// The Riccati factors of one Newton matrix, reused by the predictor and the corrector.
struct Factor<const X: usize, const U: usize, const Z: usize> {
    /// u = K x + κ on every stage; Cholesky factor of R̄ = R + BᵀPB; the value function's
    /// Hessians P_k, k ≥ 1 (the costate of the Newton step is P_k Δx_k + p_k; x_0 is fixed,
    /// so P_0 is not kept).
    k: Vec<SMatrix<f64, U, X>>,
    p: Vec<SMatrix<f64, X, X>>,
    rbar: Vec<Cholesky<f64, Const<U>>>,
    /// Per slack: d_j = Σ W c² + W_s and e_j = Σ W c a (its coupling to its stage's z).
    d: Vec<f64>,
    e: Vec<SVector<f64, Z>>,
}

/// A Newton direction.
struct Direction<const X: usize, const U: usize> {
    x: Vec<SVector<f64, X>>,
    u: Vec<SVector<f64, U>>,
    nu: Vec<SVector<f64, X>>,
    s: Vec<f64>,
    /// Row slackness and multipliers, rows first, then one per slack (the rows s ≥ 0).
    t: Vec<f64>,
    lambda: Vec<f64>,
}

impl<const X: usize, const U: usize, const Z: usize> Ocp<X, U, Z> {
    fn n(&self) -> usize {
        self.a.len()
    }

    /// The stage of each slack (`usize::MAX` for one in no row); `None` if a slack appears in
    /// the rows of two stages, which the elimination cannot handle.
    fn stage_of_slacks(&self) -> Option<Vec<usize>> {
        let mut stage = vec![usize::MAX; self.slack_cost.len()];
        for k in 0..=self.n() {
            for r in &self.rows[self.start[k]..self.start[k + 1]] {
                if let Some((j, _)) = r.slack {
                    if stage[j] != usize::MAX && stage[j] != k {
                        return None;
                    }
                    stage[j] = k;
                }
            }
        }
        Some(stage)
    }

    /// z_k = (x_k, u_k), with u_N = 0.
    fn z(x: &[SVector<f64, X>], u: &[SVector<f64, U>], k: usize) -> SVector<f64, Z> {
        let uk = u.get(k).copied().unwrap_or_else(SVector::<f64, U>::zeros);
        SVector::from_fn(|j, _| if j < X { x[k][j] } else { uk[j - X] })
    }

    /// Row values a·z + c s at the iterate, then one −s_j per slack.
    fn row_values(&self, x: &[SVector<f64, X>], u: &[SVector<f64, U>], s: &[f64]) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.rows.len() + s.len());
        for k in 0..=self.n() {
            let z = Self::z(x, u, k);
            for r in &self.rows[self.start[k]..self.start[k + 1]] {
                v.push(r.a.dot(&z) + r.slack.map_or(0.0, |(j, c)| c * s[j]));
            }
        }
        v.extend(s.iter().map(|s| -s));
        v
    }

    fn rhs(&self) -> Vec<f64> {
        self.rows.iter().map(|r| r.b).chain(self.slack_cost.iter().map(|_| 0.0)).collect()
    }

    /// The primal residual r_p = G z + t − b of every row, then of every s ≥ 0.
    fn primal_residual(
        &self,
        x: &[SVector<f64, X>],
        u: &[SVector<f64, U>],
        s: &[f64],
        t: &[f64],
        b: &[f64],
    ) -> Vec<f64> {
        let v = self.row_values(x, u, s);
        (0..v.len()).map(|r| v[r] + t[r] - b[r]).collect()
    }

    /// Gradient of the Lagrangian f + λᵀ(G z − b) + Σ ν_{k+1}ᵀ (A_k x_k + B_k u_k − x_{k+1}): per
    /// stage (∂/∂x_k, ∂/∂u_k; the x_0 part is not a condition, x_0 being fixed), per slack.
    fn lagrangian_gradient(
        &self,
        u: &[SVector<f64, U>],
        nu: &[SVector<f64, X>],
        lambda: &[f64],
    ) -> (Vec<SVector<f64, Z>>, Vec<f64>) {
        let n = self.n();
        let mut gz = vec![SVector::<f64, Z>::zeros(); n + 1];
        let mut gs = self.slack_cost.clone();
        for k in 0..=n {
            let mut gx = -nu[k];
            if k < n {
                let gu = self.h * u[k] + self.g[k] + self.b[k].transpose() * nu[k + 1];
                gz[k].fixed_rows_mut::<U>(X).copy_from(&gu);
                gx += self.a[k].transpose() * nu[k + 1];
            }
            gz[k].fixed_rows_mut::<X>(0).copy_from(&gx);
            for r in self.start[k]..self.start[k + 1] {
                let row = &self.rows[r];
                gz[k] += lambda[r] * row.a;
                if let Some((j, c)) = row.slack {
                    gs[j] += lambda[r] * c;
                }
            }
        }
        let m = self.rows.len();
        for j in 0..gs.len() {
            gs[j] -= lambda[m + j];
        }
        (gz, gs)
    }

    /// The dual residual: the largest entry of the Lagrangian's gradient (without x_0's).
    fn dual_residual(gz: &[SVector<f64, Z>], gs: &[f64]) -> f64 {
        let x0 = gz[0].fixed_rows::<U>(X).amax();
        gz[1..].iter().map(|g| g.amax()).chain(gs.iter().map(|g| g.abs())).fold(x0, f64::max)
    }

    /// Factor the Newton matrix for the weights W = λ / t: stage Hessians with the slacks
    /// eliminated, then the Riccati recursion. `None` if R̄ is not positive definite.
    fn factor(&self, w: &[f64], slack_stage: &[usize]) -> Option<Factor<X, U, Z>> {
        let n = self.n();
        let m = self.rows.len();
        let ns = self.slack_cost.len();
        let mut d: Vec<f64> = (0..ns).map(|j| w[m + j]).collect();
        let mut e = vec![SVector::<f64, Z>::zeros(); ns];
        let mut hess = vec![SMatrix::<f64, Z, Z>::zeros(); n + 1];
        for k in 0..=n {
            let hk = &mut hess[k];
            if k < n {
                for i in X..Z {
                    hk[(i, i)] = self.h;
                }
            }
            for r in self.start[k]..self.start[k + 1] {
                let row = &self.rows[r];
                hk.ger(w[r], &row.a, &row.a, 1.0);
                if let Some((j, c)) = row.slack {
                    d[j] += w[r] * c * c;
                    e[j] += (w[r] * c) * row.a;
                }
            }
        }
        for j in 0..ns {
            let k = slack_stage[j];
            if k != usize::MAX {
                hess[k].ger(-1.0 / d[j], &e[j], &e[j], 1.0);
            }
        }
        let mut gains = vec![SMatrix::<f64, U, X>::zeros(); n];
        let mut rbar = Vec::with_capacity(n);
        let mut p: SMatrix<f64, X, X> = hess[n].fixed_view::<X, X>(0, 0).into_owned();
        let mut hessians = vec![SMatrix::<f64, X, X>::zeros(); n + 1];
        for k in (0..n).rev() {
            hessians[k + 1] = p;
            let (a, b, hk) = (&self.a[k], &self.b[k], &hess[k]);
            let bt_p = b.transpose() * p;
            let r = hk.fixed_view::<U, U>(X, X) + bt_p * b;
            let s = hk.fixed_view::<U, X>(X, 0) + bt_p * a;
            let chol = r.cholesky()?;
            let gain = -chol.solve(&s);
            p = hk.fixed_view::<X, X>(0, 0) + a.transpose() * p * a + s.transpose() * gain;
            p = 0.5 * (p + p.transpose());
            gains[k] = gain;
            rbar.push(chol);
        }
        rbar.reverse();
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(Factor { k: gains, p: hessians, rbar, d, e })
    }

    /// Solve the Newton system for the linear term φ_r = (λ r_p − r_c) / t of every row
    /// (rows, then slacks) added to the Lagrangian gradient, and recover Δt, Δλ.
    #[allow(clippy::too_many_arguments)]
    fn direction(
        &self,
        f: &Factor<X, U, Z>,
        slack_stage: &[usize],
        gz: &[SVector<f64, Z>],
        gs: &[f64],
        rp: &[f64],
        rc: &[f64],
        t: &[f64],
        lambda: &[f64],
    ) -> Direction<X, U> {
        let n = self.n();
        let m = self.rows.len();
        let ns = self.slack_cost.len();
        let phi: Vec<f64> = (0..m + ns).map(|r| (lambda[r] * rp[r] - rc[r]) / t[r]).collect();
        let mut mz = gz.to_vec();
        let mut ms: Vec<f64> = (0..ns).map(|j| gs[j] - phi[m + j]).collect();
        for k in 0..=n {
            for r in self.start[k]..self.start[k + 1] {
                let row = &self.rows[r];
                mz[k] += phi[r] * row.a;
                if let Some((j, c)) = row.slack {
                    ms[j] += phi[r] * c;
                }
            }
        }
        for j in 0..ns {
            let k = slack_stage[j];
            if k != usize::MAX {
                mz[k] -= (ms[j] / f.d[j]) * f.e[j];
            }
        }
        // Backward: the affine part κ_k of u_k = K_k x_k + κ_k.
        let mut kappa = vec![SVector::<f64, U>::zeros(); n];
        let mut p: SVector<f64, X> = mz[n].fixed_rows::<X>(0).into_owned();
        let mut nu = vec![SVector::<f64, X>::zeros(); n + 1];
        for k in (0..n).rev() {
            nu[k + 1] = p;
            let rbar = mz[k].fixed_rows::<U>(X) + self.b[k].transpose() * p;
            kappa[k] = -f.rbar[k].solve(&rbar);
            p = mz[k].fixed_rows::<X>(0) + self.a[k].transpose() * p + f.k[k].transpose() * rbar;
        }
        // Forward from Δx_0 = 0.
        let mut x = vec![SVector::<f64, X>::zeros(); n + 1];
        let mut u = vec![SVector::<f64, U>::zeros(); n];
        for k in 0..n {
            u[k] = f.k[k] * x[k] + kappa[k];
            x[k + 1] = self.a[k] * x[k] + self.b[k] * u[k];
            nu[k + 1] += f.p[k + 1] * x[k + 1];
        }
        let mut s = vec![0.0; ns];
        for j in 0..ns {
            let k = slack_stage[j];
            let ez = if k == usize::MAX { 0.0 } else { f.e[j].dot(&Self::z(&x, &u, k)) };
            s[j] = -(ms[j] + ez) / f.d[j];
        }
        let gdz = self.row_values(&x, &u, &s);
        let dt: Vec<f64> = (0..m + ns).map(|r| -rp[r] - gdz[r]).collect();
        let dl: Vec<f64> = (0..m + ns).map(|r| -(rc[r] + lambda[r] * dt[r]) / t[r]).collect();
        Direction { x, u, nu, s, t: dt, lambda: dl }
    }

    /// Solve to `tol`; `None` if the iteration fails or does not converge within
    /// `tol.max_iter` (the caller then asks clarabel).
    pub(super) fn solve(&self, tol: &Tolerances) -> Option<Solution<X, U>> {
        let n = self.n();
        let m = self.rows.len();
        let ns = self.slack_cost.len();
        let slack_stage = self.stage_of_slacks()?;
        let h = self.rhs();
        // Start at δ = 0 with each slack just large enough for its rows, every row's t at
        // least its `scale` and λ = ‖g‖∞ scale / t; then Mehrotra's start below.
        let mut x = vec![SVector::<f64, X>::zeros(); n + 1];
        let mut u = vec![SVector::<f64, U>::zeros(); n];
        let mut s = vec![0.0_f64; ns];
        for r in &self.rows {
            if let Some((j, c)) = r.slack
                && c < 0.0
            {
                s[j] = s[j].max(r.b / c);
            }
        }
        let gscale = self.g.iter().map(|g| g.amax()).fold(self.h, f64::max);
        let row_scale: Vec<f64> = self.rows.iter().map(|r| r.scale).chain(s.iter().map(|s| s.max(1e-3))).collect();
        let mut t: Vec<f64> = {
            let v = self.row_values(&x, &u, &s);
            (0..m + ns).map(|r| (h[r] - v[r]).max(row_scale[r])).collect()
        };
        let mut lambda: Vec<f64> = (0..m + ns).map(|r| gscale * row_scale[r] / t[r]).collect();
        let mut nu = vec![SVector::<f64, X>::zeros(); n + 1];
        {
            // Mehrotra's start (Nocedal & Wright §16.6): t and λ moved by the affine step
            // from there, kept at least as far from zero as before.
            let rp = self.primal_residual(&x, &u, &s, &t, &h);
            let (gz, gs) = self.lagrangian_gradient(&u, &nu, &lambda);
            let w: Vec<f64> = lambda.iter().zip(&t).map(|(l, t)| l / t).collect();
            let f = self.factor(&w, &slack_stage)?;
            let rc: Vec<f64> = t.iter().zip(&lambda).map(|(t, l)| t * l).collect();
            let aff = self.direction(&f, &slack_stage, &gz, &gs, &rp, &rc, &t, &lambda);
            for r in 0..m + ns {
                let (t0, l0) = (t[r], lambda[r]);
                t[r] = (t0 + aff.t[r]).abs().max(row_scale[r]);
                lambda[r] = (l0 + aff.lambda[r]).abs().max(l0);
            }
        }
        let hmax = h.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        let gmax = self.slack_cost.iter().fold(gscale, |a, v| a.max(v.abs()));
        // Steps this short for this long mean the iteration is stuck (clarabel takes over).
        let mut short_steps = 0;
        for iteration in 0..tol.max_iter {
            let rp = self.primal_residual(&x, &u, &s, &t, &h);
            let (gz, gs) = self.lagrangian_gradient(&u, &nu, &lambda);
            let gap: f64 = t.iter().zip(&lambda).map(|(a, b)| a * b).sum();
            let pobj: f64 = u.iter().zip(&self.g).map(|(u, g)| 0.5 * self.h * u.norm_squared() + g.dot(u)).sum::<f64>()
                + s.iter().zip(&self.slack_cost).map(|(s, mu)| s * mu).sum::<f64>();
            let primal = rp.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
            let dual = Self::dual_residual(&gz, &gs);
            if primal <= tol.feas * (1.0 + hmax)
                && dual <= tol.feas * (1.0 + gmax)
                && (gap <= tol.gap_abs || gap <= tol.gap_rel * pobj.abs())
            {
                return Some(Solution { x, u, s, iterations: iteration });
            }
            let w: Vec<f64> = lambda.iter().zip(&t).map(|(l, t)| l / t).collect();
            let f = self.factor(&w, &slack_stage)?;
            // Predictor (affine scaling), then Mehrotra's centring and corrector.
            let rc: Vec<f64> = t.iter().zip(&lambda).map(|(t, l)| t * l).collect();
            let aff = self.direction(&f, &slack_stage, &gz, &gs, &rp, &rc, &t, &lambda);
            let alpha = step_to_boundary(&t, &lambda, &aff, 1.0);
            let mu = gap / (m + ns) as f64;
            let mu_aff: f64 =
                (0..m + ns).map(|r| (t[r] + alpha * aff.t[r]) * (lambda[r] + alpha * aff.lambda[r])).sum::<f64>()
                    / (m + ns) as f64;
            let sigma = (mu_aff / mu).powi(3).min(1.0);
            let rc: Vec<f64> = (0..m + ns).map(|r| rc[r] + aff.t[r] * aff.lambda[r] - sigma * mu).collect();
            let dir = self.direction(&f, &slack_stage, &gz, &gs, &rp, &rc, &t, &lambda);
            let alpha = step_to_boundary(&t, &lambda, &dir, 0.99);
            if !(alpha > 0.0 && alpha.is_finite()) {
                return None;
            }
            short_steps = if alpha < 1e-8 { short_steps + 1 } else { 0 };
            if short_steps == 5 {
                return None;
            }
            for k in 0..=n {
                x[k] += alpha * dir.x[k];
                nu[k] += alpha * dir.nu[k];
            }
            for k in 0..n {
                u[k] += alpha * dir.u[k];
            }
            for j in 0..ns {
                s[j] += alpha * dir.s[j];
            }
            for r in 0..m + ns {
                t[r] += alpha * dir.t[r];
                lambda[r] += alpha * dir.lambda[r];
            }
            if !(t.iter().chain(&lambda).all(|v| v.is_finite())) {
                return None;
            }
        }
        None
    }
}

/// The largest α ≤ 1 with t + α Δt ≥ 0 and λ + α Δλ ≥ 0, times `fraction`.
fn step_to_boundary<const X: usize, const U: usize>(
    t: &[f64],
    lambda: &[f64],
    d: &Direction<X, U>,
    fraction: f64,
) -> f64 {
    let mut alpha = 1.0_f64 / fraction;
    for r in 0..t.len() {
        if d.t[r] < 0.0 {
            alpha = alpha.min(-t[r] / d.t[r]);
        }
        if d.lambda[r] < 0.0 {
            alpha = alpha.min(-lambda[r] / d.lambda[r]);
        }
    }
    (fraction * alpha).min(1.0)
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::transcription::{ArmProblem, QP_TOLERANCES, TwoLinkProblem, clarabel_solve};
    use crate::{MinTorqueSettings, scp::smoothing_schedule};
    use funnelbot_env::Layers;
    use funnelbot_env::arm::ArmConfig;

    /// f at a solution: Σ ½ h ‖u‖² + gᵀu + μᵀs.
    fn objective<const X: usize, const U: usize, const Z: usize>(
        qp: &Ocp<X, U, Z>,
        u: &[SVector<f64, U>],
        s: &[f64],
    ) -> f64 {
        u.iter().zip(&qp.g).map(|(u, g)| 0.5 * qp.h * u.norm_squared() + g.dot(u)).sum::<f64>()
            + s.iter().zip(&qp.slack_cost).map(|(s, m)| s * m).sum::<f64>()
    }

    /// The largest violation of a row, of s ≥ 0 and of the dynamics by (x, u, s).
    fn infeasibility<const X: usize, const U: usize, const Z: usize>(
        qp: &Ocp<X, U, Z>,
        x: &[SVector<f64, X>],
        u: &[SVector<f64, U>],
        s: &[f64],
    ) -> f64 {
        let n = qp.a.len();
        let mut worst = x[0].amax();
        for k in 0..n {
            worst = worst.max((x[k + 1] - qp.a[k] * x[k] - qp.b[k] * u[k]).amax());
        }
        let v = qp.row_values(x, u, s);
        let b = qp.rhs();
        v.iter().zip(&b).fold(worst, |w, (v, b)| w.max(v - b))
    }

    /// Both solvers on one QP: the same optimal value, both feasible, the same torques.
    fn agree<const X: usize, const U: usize, const Z: usize>(qp: &Ocp<X, U, Z>, dt: f64) -> Result<(), String> {
        let ours = qp.solve(&QP_TOLERANCES).ok_or("the Riccati method did not converge")?;
        let (Solution { x: cx, u: cu, s: cs, .. }, solved) = clarabel_solve(qp, dt).map_err(|e| e.to_string())?;
        if !solved {
            return Err("clarabel did not solve it".into());
        }
        let (fo, fc) = (objective(qp, &ours.u, &ours.s), objective(qp, &cu, &cs));
        let scale = 1.0 + fo.abs().max(fc.abs());
        if (fo - fc).abs() > 1e-6 * scale {
            return Err(format!("optimal values differ: Riccati {fo:.12e}, clarabel {fc:.12e}"));
        }
        let (io, ic) = (infeasibility(qp, &ours.x, &ours.u, &ours.s), infeasibility(qp, &cx, &cu, &cs));
        if io > 1e-6 || ic > 1e-6 {
            return Err(format!("infeasible: Riccati {io:.3e}, clarabel {ic:.3e}"));
        }
        // h > 0 makes f strongly convex in the torques: f(u) − f* ≥ ½ h ‖u − u*‖² for any
        // feasible u, so two solutions within ε = 1e-6 (1 + |f|) of f* lie within √(8ε / h) of
        // each other. (Where μ Σ s dominates f, this bound is loose; the low-μ cases and the
        // random QPs are where it bites.)
        let du2: f64 = ours.u.iter().zip(&cu).map(|(a, b)| (a - b).norm_squared()).sum();
        if 0.5 * qp.h * du2 > 4e-6 * scale {
            return Err(format!("torques differ by {:.3e} (2-norm), more than optimality allows", du2.sqrt()));
        }
        Ok(())
    }

    /// The subproblems the benchmark solves first on the tuner's default problem's preset (the
    /// §4.2 sine experiment, shortened to 1 s), on every continuation stage: violated limits
    /// (slacks), the DC motor's rows that reach into the next interval, and the unstable arm.
    #[test]
    fn riccati_and_clarabel_agree_on_the_benchmarks_subproblems() {
        let mut cfg = Layers::preset("paper-exp-sine-pcc").unwrap().build().unwrap().into_inner();
        cfg.sim.duration = 1.0;
        let settings = MinTorqueSettings::default();
        for eps in smoothing_schedule(cfg.plant.coulomb_smoothing) {
            let mut smooth = cfg.clone();
            smooth.plant.coulomb_smoothing = eps;
            let tr = TwoLinkProblem::two_link(&smooth, &settings).unwrap();
            let guess = tr.reference_guess();
            let gains = tr.lqr_gains(&tr.linearise(&guess)).unwrap();
            let mut it = tr.rollout(&guess, &gains).unwrap();
            let lin = tr.linearise(&it);
            // Out of the funnel on a stretch of the grid and past the motor's limit on
            // another, as the first iterates of a stage are: those rows get slacks.
            for k in 20..40 {
                it.x[k][0] += 1.5 * tr.funnel_side(0, k);
            }
            for k in 50..60 {
                it.tau[k][1] = 2.0 * tr.torque_limit(1);
            }
            for (rho, mu) in [(5e-3, 10.0), (5e-5, 1e4), (0.5, 10.0), (5e-4, 1e8)] {
                let qp = tr.convex_subproblem(&it, &lin, rho, mu);
                // 20 grid points out of the funnel, 10 intervals past the limit.
                assert!(qp.slack_cost.len() >= 30, "ε {eps}: {} slacks", qp.slack_cost.len());
                agree(&qp, settings.dt).unwrap_or_else(|e| panic!("ε {eps}, ρ {rho}, μ {mu}: {e}"));
            }
        }
    }

    /// The same on an arm's first subproblems: the 5-axis Scorbot with its DC motors (0.5 s),
    /// its five joints in the seven slots.
    #[test]
    fn riccati_and_clarabel_agree_on_an_arms_subproblems() {
        let mut cfg = ArmConfig::preset("scorbot-er4u-5axis-pcc").unwrap();
        cfg.sim.duration = 0.5;
        let settings = MinTorqueSettings::default();
        let tr = ArmProblem::arm(&cfg, &settings).unwrap();
        let guess = tr.reference_guess();
        let gains = tr.lqr_gains(&tr.linearise(&guess)).unwrap();
        let mut it = tr.rollout(&guess, &gains).unwrap();
        let lin = tr.linearise(&it);
        for k in 10..20 {
            it.x[k][3] += 1.5 * tr.funnel_side(3, k);
        }
        for k in 25..30 {
            it.tau[k][1] = 2.0 * tr.torque_limit(1);
        }
        for (rho, mu) in [(5e-3, 10.0), (5e-5, 1e4), (0.5, 10.0)] {
            let qp = tr.convex_subproblem(&it, &lin, rho, mu);
            assert!(qp.slack_cost.len() >= 15, "{} slacks", qp.slack_cost.len());
            agree(&qp, settings.dt).unwrap_or_else(|e| panic!("ρ {rho}, μ {mu}: {e}"));
        }
    }

    /// A random optimal-control QP feasible at δ = 0 up to its slacks, on the first `used` of
    /// the U joint slots (the others without rows, as an arm's unused slots): dynamics near the
    /// identity (unstable ones included), boxes on states and torques, general rows, some with
    /// a slack and a right-hand side that δ = 0 violates.
    fn random_qp<const X: usize, const U: usize, const Z: usize>(n: usize, used: usize, seed: u64) -> Ocp<X, U, Z> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut r = |lo: f64, hi: f64| rng.random_range(lo..hi);
        // The slots of the used joints: angles, velocities, torques.
        let active = |j: usize| (j % U) < used;
        let mut a: Vec<SMatrix<f64, X, X>> = Vec::new();
        let mut b: Vec<SMatrix<f64, X, U>> = Vec::new();
        for _ in 0..n {
            let d = SMatrix::<f64, X, X>::from_fn(|i, j| {
                let v = f64::from(u8::from(i == j)) + r(-0.3, 0.3);
                if active(i) && active(j) { v } else { 0.0 }
            });
            a.push(d);
            b.push(SMatrix::from_fn(|i, j| if active(i) && j < used { r(-1.0, 1.0) } else { 0.0 }));
        }
        let g = (0..n).map(|_| SVector::from_fn(|i, _| if i < used { r(-1.0, 1.0) } else { 0.0 })).collect();
        let mut rows = Vec::new();
        let mut start = Vec::new();
        let mut slack_cost = Vec::new();
        for k in 0..=n {
            start.push(rows.len());
            let vars = if k < n { Z } else { X };
            for j in (if k == 0 { X } else { 0 })..vars {
                if !active(j) {
                    continue;
                }
                let w = r(0.01, 2.0);
                for sign in [1.0, -1.0] {
                    let mut a = SVector::<f64, Z>::zeros();
                    a[j] = sign;
                    rows.push(Row { a, slack: None, b: w, scale: w });
                }
            }
            for _ in 0..2 {
                let mut a = SVector::<f64, Z>::from_fn(|j, _| if j < vars && active(j) { r(-1.0, 1.0) } else { 0.0 });
                if k == 0 {
                    a.fixed_rows_mut::<X>(0).fill(0.0);
                    a[X] += 1.0;
                }
                let soft = r(0.0, 1.0) < 0.5;
                let slack = soft.then(|| {
                    slack_cost.push(r(0.1, 100.0));
                    (slack_cost.len() - 1, -r(0.1, 2.0))
                });
                let b = if soft { r(-0.5, 0.5) } else { r(0.01, 1.0) };
                rows.push(Row { a, slack, b, scale: 0.1 });
            }
        }
        start.push(rows.len());
        Ocp { a, b, h: r(0.01, 2.0), g, rows, start, slack_cost }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn riccati_and_clarabel_agree_on_random_qps(n in 1usize..25, seed in any::<u64>()) {
            agree(&random_qp::<4, 2, 6>(n, 2, seed), 1.0).map_err(TestCaseError::fail)?;
        }

        /// An arm's QPs: its joints in the first of the seven slots, the rest without rows.
        #[test]
        fn riccati_and_clarabel_agree_on_random_qps_with_unused_joint_slots(
            n in 1usize..12,
            used in 1usize..=7,
            seed in any::<u64>(),
        ) {
            let qp = random_qp::<14, 7, 21>(n, used, seed);
            let ours = qp.solve(&QP_TOLERANCES).ok_or_else(|| TestCaseError::fail("no convergence"))?;
            // The unused slots stay exactly zero.
            for k in 0..n {
                prop_assert!(ours.u[k].iter().skip(used).all(|v| *v == 0.0), "u[{k}] = {:?}", ours.u[k]);
                prop_assert!(ours.x[k + 1].iter().enumerate().all(|(j, v)| j % 7 < used || *v == 0.0));
            }
            agree(&qp, 1.0).map_err(TestCaseError::fail)?;
        }
    }
}

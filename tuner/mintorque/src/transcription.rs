//! The transcription of the minimum-torque problem on its grid: the one-interval map Φ_k
//! ([`Model`], the env's own sampled integrator), the actuator limits as rows, the merit, the
//! linearisation, the LQR feedback of the closed-loop rollout and the convex subproblem (a QP
//! for clarabel). The method is stated in the parent module's docs.
//!
//! Why one file: the map, its linearisation and the subproblem's rows are built from the same
//! grid indices; apart, an index convention would live in two places.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use funnelbot_env::actuator::{Actuator, ActuatorConfig};
use funnelbot_env::disturbance::Disturbance;
use funnelbot_env::funnel::Funnel;
use funnelbot_env::plant::Plant;
use funnelbot_env::reference::Reference;
use funnelbot_env::{Config, Interval, Mode, Trajectory};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4, Vector6};
use rayon::prelude::*;

use super::ocp::{Ocp, Row, Solution, Tolerances};
use super::{Iteration, MinTorque, MinTorqueSettings, MinTorqueStatus};
use crate::MinTorqueError;

/// The one-interval map Φ_k and everything it needs.
pub(super) struct Model {
    plant: Plant,
    actuator: Actuator,
    disturbance: Disturbance,
    /// Controller periods per grid interval and their length (s).
    samples: usize,
    period: f64,
    /// RK4 steps per period.
    substeps: usize,
    /// DC motor in sampled mode: the voltage is held over each period.
    hold_voltage: bool,
}

impl Model {
    /// x_{k+1} = Φ_k(x_k, τ_k): the env's own sampled-interval integrator ([`Interval`], what
    /// `SampledSim` advances every tick with) over each controller period, with an exact sensor.
    pub(super) fn step(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [f64; 4] {
        let (mut q, mut dq) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
        let interval = Interval {
            plant: &self.plant,
            disturbance: &self.disturbance,
            period: self.period,
            substeps: self.substeps,
        };
        let mut grid = Vec::with_capacity(2 * self.substeps + 1);
        for s in 0..self.samples {
            let t0 = (k * self.samples + s) as f64 * self.period;
            let input = if self.hold_voltage { self.actuator.command(tau, [dq[0], dq[1]]).input } else { tau };
            let torque = |dq: Vector2<f64>| {
                if self.hold_voltage { self.actuator.torque(input, dq) } else { Vector2::new(input[0], input[1]) }
            };
            (q, dq) = interval.advance(t0, (q, dq), torque, &mut grid, |_, _| {});
        }
        [q[0], q[1], dq[0], dq[1]]
    }

    /// The Jacobian [∂Φ/∂x | ∂Φ/∂τ] (4 × 6, row-major) by central differences.
    pub(super) fn jacobian(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [[f64; 6]; 4] {
        let mut jac = [[0.0; 6]; 4];
        for c in 0..6 {
            let h = if c < 4 { 1e-6 } else { 1e-5 };
            let (mut xp, mut xm, mut tp, mut tm) = (x, x, tau, tau);
            if c < 4 {
                xp[c] += h;
                xm[c] -= h;
            } else {
                tp[c - 4] += h;
                tm[c - 4] -= h;
            }
            let (fp, fm) = (self.step(k, xp, tp), self.step(k, xm, tm));
            for r in 0..4 {
                jac[r][c] = (fp[r] - fm[r]) / (2.0 * h);
            }
        }
        jac
    }
}

/// Actuator limits as linear rows: `Ideal` bounds τ (infinite entries mean no row), `Motor`
/// bounds τ + B_e q̇.
pub(super) enum Limit {
    Torque([f64; 2]),
    Motor { limit: [f64; 2], b_e: [f64; 2] },
}

impl Limit {
    /// The torques τ_i allowed at joint velocity `dq`.
    pub(super) fn range(&self, i: usize, dq: f64) -> (f64, f64) {
        match self {
            Limit::Torque(l) => (-l[i], l[i]),
            Limit::Motor { limit, b_e } => (-limit[i] - b_e[i] * dq, limit[i] - b_e[i] * dq),
        }
    }

    /// The limit itself (N·m at the joint): violations are measured in units of it.
    pub(super) fn size(&self, i: usize) -> f64 {
        match self {
            Limit::Torque(l) => l[i],
            Limit::Motor { limit, .. } => limit[i],
        }
    }
}

/// Trust radius of the velocities and torques per radian of ρ (1/s, N·m/rad).
pub(super) const VELOCITY_SCALE: f64 = 10.0;
pub(super) const TORQUE_SCALE: f64 = 50.0;

/// The QP aims at the funnel and actuator limits backed off by this fraction of their size, so
/// that the rollout's O(δ²) departures from the plan land inside the true limits (the merit
/// charges only those): without it every step that touches the funnel is charged for the
/// rollout's second-order error and the trust region shrinks to nothing (the Maratos effect).
pub(super) const BACKOFF: f64 = 1e-3;

/// LQR weights of the rollout feedback: 0.1 mrad, 10 mrad/s and 1 N·m cost the same. The ratio
/// of the angle to the velocity weight places the slowest closed-loop pole near −100 /s (with
/// the angle weight alone large, cheap-control LQR puts it at the zero −√(q_q/q_v)).
pub(super) const LQR_STATE_WEIGHT: [f64; 4] = [1e8, 1e8, 1e4, 1e4];

/// An SCP iterate (dynamically exact once it came out of a rollout).
#[derive(Clone)]
pub(super) struct Iterate {
    pub(super) x: Vec<[f64; 4]>,
    pub(super) tau: Vec<[f64; 2]>,
}

/// A solved convex subproblem.
pub(super) struct Step {
    /// The plan (x + δx, τ + δτ).
    pub(super) plan: Iterate,
    /// Its model merit L.
    pub(super) model: f64,
    pub(super) qp_iterations: u32,
    /// It was solved to the tolerances; only then can a small predicted reduction mean
    /// convergence.
    pub(super) solved: bool,
    /// The Riccati method did not converge and clarabel solved it.
    pub(super) by_clarabel: bool,
}

/// Φ_k linearised at an iterate: x_{k+1} ≈ Φ + A δx + B δτ.
pub(super) struct Linear {
    a: Matrix4<f64>,
    b: Matrix4x2<f64>,
}

/// Dynamics rows scaled to rad/s (position rows divided by Δt), for the QP's conditioning.
pub(super) fn row_scale(j: usize, dt: f64) -> f64 {
    if j < 2 { 1.0 / dt } else { 1.0 }
}

/// The bound a QP row aims at: `limit` backed off by [`BACKOFF`] × `size`, but never inward of
/// the current value `v` while `v` is within `limit`, so that δ = 0 stays feasible with the
/// slack equal to the merit's violation (the QP's model merit equals J at δ = 0).
pub(super) fn backed_off(limit: f64, size: f64, v: f64) -> f64 {
    (limit - BACKOFF * size).max(v.min(limit))
}

/// The whole problem on its grid.
pub(super) struct Transcription {
    model: Model,
    n: usize,
    dt: f64,
    t: Vec<f64>,
    qd: [Vec<f64>; 2],
    dqd: [Vec<f64>; 2],
    /// (1 − m) F_p, (1 − m) F_n at the grid points.
    upper: [Vec<f64>; 2],
    lower: [Vec<f64>; 2],
    /// 1 / F_p, 1 / F_n: violations are measured in units of the funnel side.
    inv_upper: [Vec<f64>; 2],
    inv_lower: [Vec<f64>; 2],
    /// Violations up to this (half the tolerance) are free in the merit: the rollout's
    /// second-order departures from the plan are of that size, and charging them stalls the
    /// trust region (the Maratos effect).
    deadband: f64,
    x0: [f64; 4],
    limit: Limit,
    margin: f64,
}

/// The most RK4 steps of one closed-loop rollout of the benchmark (the default problem's: 10 s at 1 kHz, 2 substeps, 2 × 10⁴).
const MAX_ROLLOUT_STEPS: f64 = 1e8;

impl Transcription {
    pub(super) fn new(cfg: &Config, settings: &MinTorqueSettings) -> Result<Self, MinTorqueError> {
        settings.validate()?;
        let duration = cfg.sim.duration;
        let dt = settings.dt;
        let (samples, period, substeps, hold_voltage) = match cfg.sim.mode {
            Mode::Sampled => {
                let ts = cfg.sim.sample_period;
                let ns = (dt / ts).round();
                if ns < 1.0 || (ns * ts - dt).abs() > 1e-9 * dt {
                    return Err(MinTorqueError::invalid(
                        "benchmark.dt (mintorque --dt)",
                        dt,
                        format!("a whole multiple of sim.sample_period = {ts} (the replay holds τ per period)"),
                    ));
                }
                (ns as usize, ts, cfg.sim.substeps, matches!(cfg.actuator, ActuatorConfig::DcMotor { .. }))
            }
            Mode::Continuous => {
                let ns = (dt / 1e-3).ceil().max(1.0);
                (ns as usize, dt / ns, 1, false)
            }
        };
        let step = samples as f64 * period;
        let n = (duration / step).round();
        if n < 1.0 || (n * step - duration).abs() > 1e-9 * duration {
            return Err(MinTorqueError::invalid(
                "benchmark.dt (mintorque --dt)",
                dt,
                format!("a divisor of sim.duration = {duration}"),
            ));
        }
        let n = n as usize;
        if n > 200_000 {
            return Err(MinTorqueError::invalid(
                "benchmark.dt (mintorque --dt)",
                dt,
                format!("at most 200000 intervals (this is {n})"),
            ));
        }
        // One closed-loop rollout per iteration integrates n × samples × substeps RK4 steps:
        // bounded, so that no setting makes a solve run for days.
        let steps = (n as f64) * (samples as f64) * (substeps as f64);
        if steps > MAX_ROLLOUT_STEPS {
            return Err(MinTorqueError::invalid(
                "benchmark.dt (mintorque --dt)",
                dt,
                format!(
                    "a grid whose rollout takes at most {MAX_ROLLOUT_STEPS:e} RK4 steps (this one: {steps:e}; \
                     fewer substeps or a shorter duration)"
                ),
            ));
        }
        let reference = Reference::new(&cfg.reference, cfg.plant.length);
        let funnels: [Funnel; 2] = cfg.funnel.joints();
        let shrink = 1.0 - settings.margin;
        let t: Vec<f64> = (0..=n).map(|k| (k * samples) as f64 * period).collect();
        let mut qd = [vec![0.0; n + 1], vec![0.0; n + 1]];
        let mut dqd = qd.clone();
        let mut upper = qd.clone();
        let mut lower = qd.clone();
        for (k, &tk) in t.iter().enumerate() {
            let r = reference.eval(tk);
            for i in 0..2 {
                qd[i][k] = r[i].q;
                dqd[i][k] = r[i].dq;
                let (fp, fn_) = funnels[i].sides(tk);
                upper[i][k] = shrink * fp;
                lower[i][k] = shrink * fn_;
            }
        }
        let e0 = cfg.initial.error;
        for i in 0..2 {
            if !(e0[i] < upper[i][0] && -e0[i] < lower[i][0]) {
                let side = if e0[i] >= 0.0 { upper[i][0] } else { lower[i][0] };
                return Err(MinTorqueError::Infeasible(format!(
                    "initial error e{} = {} rad is outside the funnel with margin: |e| must be < (1 − {}) F(0) = {} rad",
                    i + 1,
                    e0[i],
                    settings.margin,
                    side
                )));
            }
        }
        let actuator = Actuator::new(&cfg.actuator, cfg.plant.gear_ratio);
        let limit = match &actuator {
            Actuator::Ideal { limit } => Limit::Torque(*limit),
            Actuator::Motor { k_tau, b_e, v_max, .. } => {
                Limit::Motor { limit: [k_tau[0] * v_max, k_tau[1] * v_max], b_e: *b_e }
            }
        };
        let x0 = [qd[0][0] + e0[0], qd[1][0] + e0[1], cfg.initial.velocity[0], cfg.initial.velocity[1]];
        // A plant whose dynamics overflow on the reference (a payload of 1e300 kg makes det M
        // infinite) is invalid input; caught here, it is not mistaken for a solver failure later.
        let plant = Plant::actual(&cfg.plant);
        for k in 0..=n {
            let (q, dq) = (Vector2::new(qd[0][k], qd[1][k]), Vector2::new(dqd[0][k], dqd[1][k]));
            let det = plant.mass_matrix(q).determinant();
            let ddq = plant.acceleration(q, dq, Vector2::zeros());
            if !(det.is_finite() && det > 0.0) || ddq.iter().any(|a| !a.is_finite()) {
                return Err(MinTorqueError::invalid(
                    "plant",
                    format!("a plant whose dynamics are not finite on the reference at t = {} s", t[k]),
                    "masses, inertias, payload and friction of a physical arm",
                ));
            }
        }
        let model = Model {
            plant,
            actuator,
            disturbance: Disturbance::new(&cfg.disturbance, cfg.sim.seed)
                .with_grid_step(0.5 * (period / substeps as f64)),
            samples,
            period,
            substeps,
            hold_voltage,
        };
        let inv = |side: &[Vec<f64>; 2]| side.clone().map(|v| v.iter().map(|f| shrink / f).collect::<Vec<f64>>());
        let (inv_upper, inv_lower) = (inv(&upper), inv(&lower));
        let deadband = 0.5 * settings.violation_tol;
        Ok(Self {
            model,
            n,
            dt: step,
            t,
            qd,
            dqd,
            upper,
            lower,
            inv_upper,
            inv_lower,
            deadband,
            x0,
            limit,
            margin: settings.margin,
        })
    }

    /// Guess from the reference: the initial error shrinking with the funnel, inverse-dynamics
    /// torque of that motion at each interval's midpoint. Not dynamically exact: it is only the
    /// plan of the first rollout.
    pub(super) fn reference_guess(&self) -> Iterate {
        let e0 = [self.x0[0] - self.qd[0][0], self.x0[1] - self.qd[1][0]];
        let f0 = [self.upper[0][0].max(self.lower[0][0]), self.upper[1][0].max(self.lower[1][0])];
        let x: Vec<[f64; 4]> = (0..=self.n)
            .map(|k| {
                let s = [0, 1].map(|i| (self.upper[i][k].max(self.lower[i][k]) / f0[i]).min(1.0));
                [
                    self.qd[0][k] + e0[0] * s[0],
                    self.qd[1][k] + e0[1] * s[1],
                    if k == 0 { self.x0[2] } else { self.dqd[0][k] },
                    if k == 0 { self.x0[3] } else { self.dqd[1][k] },
                ]
            })
            .collect();
        let tau = (0..self.n).map(|k| self.midpoint_torque(&x[k], &x[k + 1], k)).collect();
        Iterate { x, tau }
    }

    /// Inverse dynamics (with the disturbance) of the motion x_k → x_{k+1} at the midpoint.
    pub(super) fn midpoint_torque(&self, a: &[f64; 4], b: &[f64; 4], k: usize) -> [f64; 2] {
        let q = Vector2::new(0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]));
        let dq = Vector2::new(0.5 * (a[2] + b[2]), 0.5 * (a[3] + b[3]));
        let ddq = Vector2::new((b[2] - a[2]) / self.dt, (b[3] - a[3]) / self.dt);
        let d = self.model.disturbance.eval(self.t[k] + 0.5 * self.dt);
        let tau = self.model.plant.inverse_dynamics(q, dq, ddq);
        [tau[0] + d[0], tau[1] + d[1]]
    }

    /// Guess from a logged rollout: states interpolated at the grid points, torque averaged
    /// over each interval; past the rollout's end (a breach) the reference guess.
    pub(super) fn rollout_guess(&self, tr: &Trajectory) -> Iterate {
        let mut it = self.reference_guess();
        if tr.len() < 2 {
            return it;
        }
        let t_end = tr.t[tr.len() - 1];
        let interp = |col: &[f64], t: f64| -> f64 {
            let j = tr.t.partition_point(|&s| s <= t).clamp(1, tr.len() - 1);
            let (t0, t1) = (tr.t[j - 1], tr.t[j]);
            let w = if t1 > t0 { ((t - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 0.0 };
            col[j - 1] + w * (col[j] - col[j - 1])
        };
        for k in 1..=self.n {
            let tk = self.t[k];
            if tk > t_end {
                break;
            }
            it.x[k] = [interp(&tr.q[0], tk), interp(&tr.q[1], tk), interp(&tr.dq[0], tk), interp(&tr.dq[1], tk)];
        }
        for k in 0..self.n {
            let (a, b) = (self.t[k], self.t[k + 1]);
            if b > t_end {
                break;
            }
            let lo = tr.t.partition_point(|&s| s < a - 1e-12);
            let hi = tr.t.partition_point(|&s| s < b - 1e-12);
            if hi > lo {
                for i in 0..2 {
                    it.tau[k][i] = tr.tau[i][lo..hi].iter().sum::<f64>() / (hi - lo) as f64;
                }
            }
        }
        it
    }

    /// The upper funnel side (with margin) of joint i at grid point k (rad), for tests.
    #[cfg(test)]
    pub(super) fn funnel_side(&self, i: usize, k: usize) -> f64 {
        self.upper[i][k]
    }

    /// The actuator limit of joint i (N·m at the joint), for tests.
    #[cfg(test)]
    pub(super) fn torque_limit(&self, i: usize) -> f64 {
        self.limit.size(i)
    }

    pub(super) fn cost(&self, it: &Iterate) -> f64 {
        it.tau.iter().map(|t| self.dt * (t[0] * t[0] + t[1] * t[1])).sum()
    }

    /// Funnel violation at grid point k of joint i, in units of the funnel side (≤ 0 inside).
    pub(super) fn funnel_violation(&self, it: &Iterate, k: usize, i: usize) -> f64 {
        let e = it.x[k][i] - self.qd[i][k];
        ((e - self.upper[i][k]) * self.inv_upper[i][k]).max((-e - self.lower[i][k]) * self.inv_lower[i][k])
    }

    /// Actuator-limit violation of interval k of joint i at either end, in units of the limit
    /// (≤ 0 inside).
    pub(super) fn actuator_violation(&self, it: &Iterate, k: usize, i: usize) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for j in [k, k + 1] {
            let (lo, hi) = self.limit.range(i, it.x[j][2 + i]);
            worst = worst.max(lo - it.tau[k][i]).max(it.tau[k][i] - hi);
        }
        worst / self.limit.size(i)
    }

    /// The merit's violation Σ max(0, v − dead band) over every funnel and actuator row (as the
    /// QP's slacks measure it), and the largest raw violation max(0, v).
    pub(super) fn violation(&self, it: &Iterate) -> (f64, f64) {
        let (mut sum, mut max) = (0.0, 0.0_f64);
        for k in 0..self.n {
            for i in 0..2 {
                for v in [self.funnel_violation(it, k + 1, i), self.actuator_violation(it, k, i)] {
                    sum += (v - self.deadband).max(0.0);
                    max = max.max(v);
                }
            }
        }
        (sum, max)
    }

    /// Merit J = cost + μ Σ violation, and the largest violation.
    pub(super) fn merit(&self, it: &Iterate, mu: f64) -> (f64, f64) {
        let (sum, max) = self.violation(it);
        (self.cost(it) + mu * sum, max)
    }

    /// Φ_k linearised at every interval of `it` (in parallel: 13 integrations per interval).
    pub(super) fn linearise(&self, it: &Iterate) -> Vec<Linear> {
        (0..self.n)
            .into_par_iter()
            .map(|k| {
                let jac = self.model.jacobian(k, it.x[k], it.tau[k]);
                Linear { a: Matrix4::from_fn(|r, c| jac[r][c]), b: Matrix4x2::from_fn(|r, c| jac[r][4 + c]) }
            })
            .collect()
    }

    /// Time-varying discrete LQR gains of the linearisation (backward Riccati recursion).
    pub(super) fn lqr_gains(&self, lin: &[Linear]) -> Result<Vec<Matrix2x4<f64>>, MinTorqueError> {
        let q = Matrix4::from_diagonal(&LQR_STATE_WEIGHT.into());
        let mut p = q;
        let mut gains = vec![Matrix2x4::zeros(); lin.len()];
        for (k, l) in lin.iter().enumerate().rev() {
            let bt_p = l.b.transpose() * p;
            let s = Matrix2::identity() + bt_p * l.b;
            let gain = s
                .cholesky()
                .ok_or_else(|| {
                    // Non-finite dynamics are the plant's fault (an absurd mass, payload or
                    // friction overflows), not the solver's.
                    if l.a.iter().chain(l.b.iter()).chain(p.iter()).any(|v| !v.is_finite()) {
                        MinTorqueError::invalid(
                            "plant",
                            format!("a plant whose linearised dynamics overflow at interval {k}"),
                            "masses, inertias, payload and friction of a physical arm (finite dynamics)",
                        )
                    } else {
                        MinTorqueError::Optimiser(format!("LQR: R + BᵀPB is not positive definite at interval {k}"))
                    }
                })?
                .solve(&(bt_p * l.a));
            p = q + l.a.transpose() * p * (l.a - l.b * gain);
            p = 0.5 * (p + p.transpose());
            gains[k] = gain;
        }
        Ok(gains)
    }

    /// Follow `plan` on the true plant from x_0 with the feedback `gains` and the actuator
    /// clamp: a dynamically exact iterate, or `None` if the integration blew up.
    pub(super) fn rollout(&self, plan: &Iterate, gains: &[Matrix2x4<f64>]) -> Option<Iterate> {
        let mut x = Vec::with_capacity(self.n + 1);
        let mut tau = Vec::with_capacity(self.n);
        x.push(self.x0);
        for k in 0..self.n {
            let xk = x[k];
            let dx = nalgebra::Vector4::from_fn(|j, _| xk[j] - plan.x[k][j]);
            let u = gains[k] * dx;
            let mut t = [plan.tau[k][0] - u[0], plan.tau[k][1] - u[1]];
            for i in 0..2 {
                let (lo, hi) = self.limit.range(i, xk[2 + i]);
                t[i] = t[i].clamp(lo, hi);
            }
            let next = self.model.step(k, xk, t);
            if !next.iter().all(|v| v.is_finite()) {
                return None;
            }
            tau.push(t);
            x.push(next);
        }
        Some(Iterate { x, tau })
    }

    /// Build and solve the convex subproblem around the exact iterate `it`: by the Riccati
    /// interior-point method of [`super::ocp`], or by clarabel when that one does not converge.
    pub(super) fn subproblem(&self, it: &Iterate, lin: &[Linear], rho: f64, mu: f64) -> Result<Step, MinTorqueError> {
        let qp = self.convex_subproblem(it, lin, rho, mu);
        let (sol, solved, by_clarabel) = match qp.solve(&QP_TOLERANCES) {
            Some(sol) => (sol, true, false),
            None => {
                let (sol, solved) = clarabel_solve(&qp, self.dt)?;
                (sol, solved, true)
            }
        };
        let mut plan = it.clone();
        for k in 1..=self.n {
            for j in 0..4 {
                plan.x[k][j] += sol.x[k][j];
            }
        }
        for k in 0..self.n {
            for i in 0..2 {
                plan.tau[k][i] += sol.u[k][i];
            }
        }
        let slack: f64 = sol.s.iter().sum();
        Ok(Step { model: self.cost(&plan) + mu * slack, plan, qp_iterations: sol.iterations, solved, by_clarabel })
    }

    /// The convex subproblem in the deviations (δx, δτ) from `it`, in stages: minimise
    /// Σ Δt ‖τ̄ + δτ‖² plus μ Σ s subject to the linearised dynamics, and per stage k the funnel
    /// and trust-region rows of grid point k and the trust-region and actuator rows of interval
    /// k. A slack only where the iterate itself violates a limit (past the dead band): there
    /// δ = 0 needs it, everywhere else δ = 0 is feasible without.
    pub(super) fn convex_subproblem(&self, it: &Iterate, lin: &[Linear], rho: f64, mu: f64) -> Ocp {
        let n = self.n;
        let mut slack_cost = Vec::new();
        let mut slack = |v: f64| {
            (v > self.deadband).then(|| {
                slack_cost.push(mu);
                slack_cost.len() - 1
            })
        };
        // Funnel slacks are indexed by grid point k = 1..n, actuator slacks by interval k = 0..n-1.
        let sf: Vec<[Option<usize>; 2]> =
            (0..n).map(|k| [0, 1].map(|i| slack(self.funnel_violation(it, k + 1, i)))).collect();
        let sa: Vec<[Option<usize>; 2]> =
            (0..n).map(|k| [0, 1].map(|i| slack(self.actuator_violation(it, k, i)))).collect();
        let mut rows = Vec::with_capacity(24 * (n + 1));
        let mut start = Vec::with_capacity(n + 2);
        let unit = |j: usize, v: f64| {
            let mut a = Vector6::zeros();
            a[j] = v;
            a
        };
        let put = |rows: &mut Vec<Row>, a: Vector6<f64>, slack: Option<(usize, f64)>, b: f64, scale: f64| {
            rows.push(Row { a, slack, b, scale });
        };
        // Each limit is the true one widened by the dead band, then backed off (see `backed_off`).
        let band = self.deadband;
        for k in 0..=n {
            start.push(rows.len());
            if k >= 1 {
                for i in 0..2 {
                    let e = it.x[k][i] - self.qd[i][k];
                    let (fu, fl) = (1.0 / self.inv_upper[i][k], 1.0 / self.inv_lower[i][k]);
                    let upper = backed_off(self.upper[i][k] + band * fu, fu, e);
                    let lower = backed_off(self.lower[i][k] + band * fl, fl, -e);
                    match sf[k - 1][i] {
                        // Without a slack the funnel row and the trust region bound the same
                        // variable: one row each way, the tighter bound (both are ≥ 0).
                        None => {
                            put(&mut rows, unit(i, 1.0), None, (upper - e).min(rho), rho);
                            put(&mut rows, unit(i, -1.0), None, (lower + e).min(rho), rho);
                        }
                        Some(c) => {
                            put(&mut rows, unit(i, 1.0), Some((c, -fu)), upper - e, rho);
                            put(&mut rows, unit(i, -1.0), Some((c, -fl)), lower + e, rho);
                            put(&mut rows, unit(i, 1.0), None, rho, rho);
                            put(&mut rows, unit(i, -1.0), None, rho, rho);
                        }
                    }
                }
                for j in 2..4 {
                    let r = rho * VELOCITY_SCALE;
                    put(&mut rows, unit(j, 1.0), None, r, r);
                    put(&mut rows, unit(j, -1.0), None, r, r);
                }
            }
            if k < n {
                let r = TORQUE_SCALE * rho;
                for i in 0..2 {
                    put(&mut rows, unit(4 + i, 1.0), None, r, r);
                    put(&mut rows, unit(4 + i, -1.0), None, r, r);
                    let tau = it.tau[k][i];
                    let size = self.limit.size(i);
                    let s = sa[k][i].map(|c| (c, -size));
                    match &self.limit {
                        Limit::Torque(l) if l[i].is_finite() => {
                            let l = l[i] + band * size;
                            put(&mut rows, unit(4 + i, 1.0), s, backed_off(l, size, tau) - tau, r);
                            put(&mut rows, unit(4 + i, -1.0), s, backed_off(l, size, -tau) + tau, r);
                        }
                        Limit::Torque(_) => {}
                        Limit::Motor { limit, b_e } => {
                            let l = limit[i] + band * size;
                            // τ + B_e q̇ at both ends of the interval; at the far end
                            // δq̇_{k+1} = (A δx_k + B δτ_k)_{2+i}, a row of this stage.
                            let near = unit(4 + i, 1.0) + unit(2 + i, b_e[i]);
                            let (ak, bk) = (&lin[k].a, &lin[k].b);
                            let far = unit(4 + i, 1.0)
                                + b_e[i]
                                    * Vector6::from_fn(|j, _| if j < 4 { ak[(2 + i, j)] } else { bk[(2 + i, j - 4)] });
                            for (j, a) in [(k, near), (k + 1, far)] {
                                let u = tau + b_e[i] * it.x[j][2 + i];
                                put(&mut rows, a, s, backed_off(l, size, u) - u, r);
                                put(&mut rows, -a, s, backed_off(l, size, -u) + u, r);
                            }
                        }
                    }
                }
            }
        }
        start.push(rows.len());
        // Objective Σ Δt ‖τ̄ + δτ‖² = const + Σ Δt ‖δτ‖² + 2 Δt τ̄ᵀ δτ.
        Ocp {
            a: lin.iter().map(|l| l.a).collect(),
            b: lin.iter().map(|l| l.b).collect(),
            h: 2.0 * self.dt,
            g: it.tau[..n].iter().map(|t| 2.0 * self.dt * Vector2::new(t[0], t[1])).collect(),
            rows,
            start,
            slack_cost,
        }
    }

    pub(super) fn finish(
        &self,
        it: &Iterate,
        status: MinTorqueStatus,
        iterations: Vec<Iteration>,
        started: Instant,
    ) -> MinTorque {
        let n = self.n;
        let cost = self.cost(it);
        let col = |j: usize| it.x.iter().map(|x| x[j]).collect::<Vec<f64>>();
        let q = [col(0), col(1)];
        let e = [0, 1].map(|i| (0..=n).map(|k| q[i][k] - self.qd[i][k]).collect::<Vec<_>>());
        let s = 1.0 - self.margin;
        let unshrink = |v: &Vec<f64>| v.iter().map(|x| x / s).collect::<Vec<f64>>();
        let bound_upper = [unshrink(&self.upper[0]), unshrink(&self.upper[1])];
        let bound_lower = [unshrink(&self.lower[0]), unshrink(&self.lower[1])];
        let mut ratio = 0.0_f64;
        for k in 1..=n {
            for i in 0..2 {
                let f = if e[i][k] >= 0.0 { bound_upper[i][k] } else { bound_lower[i][k] };
                ratio = ratio.max(e[i][k].abs() / f);
            }
        }
        let qp_seconds = iterations.iter().map(|i| i.qp_seconds).sum();
        MinTorque {
            status,
            cost,
            rms_torque: (cost / (n as f64 * self.dt)).sqrt(),
            dt: self.dt,
            margin: self.margin,
            t: self.t.clone(),
            q,
            dq: [col(2), col(3)],
            e,
            bound_upper,
            bound_lower,
            tau: [it.tau.iter().map(|t| t[0]).collect(), it.tau.iter().map(|t| t[1]).collect()],
            violation: self.violation(it).1,
            max_error_ratio: ratio,
            iterations,
            solve_seconds: started.elapsed().as_secs_f64(),
            qp_seconds,
        }
    }
}

impl Transcription {
    /// Carry a plan made for `from`'s friction over to this one: the same motion needs the
    /// torque plus the change of friction torque along it (Simpson's rule over each interval,
    /// the velocity taken linear), so the first rollout of a stage starts close to its plan.
    pub(super) fn adopt_friction(&self, plan: &mut Iterate, from: &Transcription) {
        let change = |dq: Vector2<f64>| self.model.plant.friction(dq) - from.model.plant.friction(dq);
        for k in 0..self.n {
            let (a, b) = (Vector2::new(plan.x[k][2], plan.x[k][3]), Vector2::new(plan.x[k + 1][2], plan.x[k + 1][3]));
            let d = (change(a) + 4.0 * change(0.5 * (a + b)) + change(b)) / 6.0;
            plan.tau[k][0] += d[0];
            plan.tau[k][1] += d[1];
        }
    }
}

/// The subproblem's tolerances: the ratio test needs the model merit to ~1e-6 of J; clarabel's
/// defaults (1e-8) spend several more interior-point iterations than that needs.
pub(super) const QP_TOLERANCES: Tolerances = Tolerances { gap_abs: 1e-7, gap_rel: 1e-7, feas: 1e-7, max_iter: 200 };

/// Solve `qp` with clarabel, as a general sparse QP (the states as variables, the dynamics as
/// equality rows): the fallback when the Riccati method does not converge, and its check.
/// Also whether clarabel solved it to the tolerances.
pub(super) fn clarabel_solve(qp: &Ocp, dt: f64) -> Result<(Solution, bool), MinTorqueError> {
    let n = qp.a.len();
    let nx = 4 * (n + 1);
    let ntau = 2 * n;
    let ns = qp.slack_cost.len();
    let nvar = nx + ntau + ns;
    // Stage k's z = (x_k, u_k) in the columns of the whole vector; the slacks last.
    let col = |k: usize, j: usize| if j < 4 { 4 * k + j } else { nx + 2 * k + (j - 4) };
    let mut c = vec![0.0; nvar];
    for k in 0..n {
        c[col(k, 4)] = qp.g[k][0];
        c[col(k, 5)] = qp.g[k][1];
    }
    c[nx + ntau..].copy_from_slice(&qp.slack_cost);
    let diag: Vec<usize> = (nx..nx + ntau).collect();
    let p = CscMatrix::new_from_triplets(nvar, nvar, diag.clone(), diag, vec![qp.h; ntau]);
    let (mut ar, mut ac, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut put = |entries: &mut dyn Iterator<Item = (usize, f64)>, rhs: f64, b: &mut Vec<f64>| {
        let row = b.len();
        for (col, v) in entries {
            if v != 0.0 {
                ar.push(row);
                ac.push(col);
                av.push(v);
            }
        }
        b.push(rhs);
    };
    // Equalities δx_0 = 0 and δx_{k+1} = A δx_k + B δτ_k (the iterate is exact, so no residual).
    for j in 0..4 {
        put(&mut std::iter::once((col(0, j), 1.0)), 0.0, &mut b);
    }
    for k in 0..n {
        for j in 0..4 {
            let w = row_scale(j, dt);
            let mut entries = std::iter::once((col(k + 1, j), w))
                .chain((0..4).map(|m| (col(k, m), -w * qp.a[k][(j, m)])))
                .chain((0..2).map(|i| (col(k, 4 + i), -w * qp.b[k][(j, i)])));
            put(&mut entries, 0.0, &mut b);
        }
    }
    let n_eq = b.len();
    for k in 0..=n {
        for r in &qp.rows[qp.start[k]..qp.start[k + 1]] {
            let mut entries = (0..6)
                .filter(|&j| j < 4 || k < n)
                .map(|j| (col(k, j), r.a[j]))
                .chain(r.slack.map(|(j, c)| (nx + ntau + j, c)));
            put(&mut entries, r.b, &mut b);
        }
    }
    for j in 0..ns {
        put(&mut std::iter::once((nx + ntau + j, -1.0)), 0.0, &mut b);
    }
    let rows = b.len();
    let a = CscMatrix::new_from_triplets(rows, nvar, ar, ac, av);
    let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(n_eq), NonnegativeConeT(rows - n_eq)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(QP_TOLERANCES.max_iter)
        .tol_gap_abs(QP_TOLERANCES.gap_abs)
        .tol_gap_rel(QP_TOLERANCES.gap_rel)
        .tol_feas(QP_TOLERANCES.feas)
        // Iterative refinement of each KKT solve to 1e-10 (clarabel: 1e-13 relative, 1e-12
        // absolute), three orders tighter than the tolerances above: 13–18 % less time in
        // clarabel, and the benchmark's cost moved by about 1e-8 relative.
        .iterative_refinement_reltol(1e-10)
        .iterative_refinement_abstol(1e-10)
        .build()
        .map_err(|e| MinTorqueError::Optimiser(format!("clarabel settings: {e:?}")))?;
    let mut solver = DefaultSolver::new(&p, &c, &a, &b, &cones, settings)
        .map_err(|e| MinTorqueError::Optimiser(format!("clarabel setup: {e:?}")))?;
    solver.solve();
    let sol = &solver.solution;
    // δ = 0 with the current violations as slacks is always feasible, so the QP cannot be
    // infeasible; when clarabel stalls on a badly scaled one (huge violations), its last
    // iterate is still a candidate step, judged by the ratio test like any other, but it
    // cannot signal convergence.
    let solved = match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => true,
        SolverStatus::InsufficientProgress | SolverStatus::MaxIterations | SolverStatus::NumericalError => false,
        s => return Err(MinTorqueError::Optimiser(format!("clarabel stopped with status {s:?}"))),
    };
    if !sol.x.iter().all(|v| v.is_finite()) {
        return Err(MinTorqueError::Optimiser(format!(
            "clarabel returned a non-finite step (status {:?})",
            sol.status
        )));
    }
    let d = &sol.x;
    let x = (0..=n).map(|k| Vector4::from_fn(|j, _| d[col(k, j)])).collect();
    let u = (0..n).map(|k| Vector2::new(d[col(k, 4)], d[col(k, 5)])).collect();
    Ok((Solution { x, u, s: d[nx + ntau..].to_vec(), iterations: sol.iterations }, solved))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_is_backed_off_but_never_pushes_the_iterate_inward() {
        let (limit, size) = (1.0, 10.0);
        // Well inside: the QP aims BACKOFF × size inside the limit.
        assert!((backed_off(limit, size, 0.0) - (limit - BACKOFF * size)).abs() < 1e-15);
        // In the band: it may stay where it is (δ = 0 feasible without slack).
        let v = limit - 0.5 * BACKOFF * size;
        assert!((backed_off(limit, size, v) - v).abs() < 1e-15);
        // Outside: the true limit, so the slack δ = 0 needs is exactly the merit's violation.
        assert!((backed_off(limit, size, 1.5) - limit).abs() < 1e-15);
    }
}

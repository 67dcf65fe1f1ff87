//! The minimum-torque benchmark: the least ∫‖τ‖²dt that *any* controller could spend on one
//! scenario while keeping the tracking error inside the spec funnel with margin m,
//!
//! ```text
//! minimise  Σ_k Δt ‖τ_k‖²                                   (N²·m²·s)
//! s.t.      x_{k+1} = Φ_k(x_k, τ_k),  x = (q, q̇),  x_0 = (q_d(0) + e_0, q̇_0)
//!           −(1 − m) F_n,i(t_k) ≤ q_i,k − q_d,i(t_k) ≤ (1 − m) F_p,i(t_k),   k = 1..N
//!           |τ_i,k| ≤ τ_max,i                                (ideal actuator)
//!           −k_τ,i V_max ≤ τ_i,k + B_e,i q̇_i,j ≤ k_τ,i V_max, j ∈ {k, k+1}   (DC motor, eq. (50))
//! ```
//!
//! solved by sequential convex programming (SCvx with virtual controls and an ℓ1 exact penalty,
//! Mao, Szmuk & Açıkmeşe 2016):
//!
//! - **Transcription.** States x_k at the grid t_k = k Δt, torques τ_k held (zero-order hold) on
//!   [t_k, t_{k+1}). Φ_k is the env's own sampled integrator over that interval: in `sampled`
//!   mode, Δt / T_s controller periods, each with `sim.substeps` RK4 steps of the true plant
//!   M q̈ + C q̇ + G + F_f + F_d(t) = τ, the known disturbance evaluated at the same instants, and
//!   for the DC motor the voltage V = (τ_k + B_e q̇(t_s))/k_τ held over each period (so the joint
//!   feels τ_k + B_e (q̇(t_s) − q̇(t)), exactly what the `open_loop` controller does). In
//!   `continuous` mode Φ_k is RK4 with steps ≤ 1 ms and the torque held exactly. Replaying τ*
//!   through [`funnelbot_env::simulate`] with the `open_loop` controller therefore reproduces the
//!   plan up to the SCP's remaining defect, amplified by the open-loop instability of the arm
//!   (it is an inverted double pendulum near q = 0: growth ≈ 12 /s with the Scorbot values, so
//!   open-loop replay is only meaningful over ~1-2 s; the tests replay 1 s).
//! - **Convex subproblem** (a QP for clarabel) in the deviations (δx, δτ) from the current
//!   iterate: the dynamics linearised by central finite differences of Φ_k, with a virtual
//!   control ν = ν⁺ − ν⁻ on every defect row (rows scaled to rad/s: position defects divided by
//!   Δt) penalised by μ Σ(ν⁺ + ν⁻); the initial state as equality rows; funnel and actuator
//!   limits as exact linear inequality rows (they are linear in x and τ); a trust region
//!   |δq| ≤ ρ, |δq̇| ≤ 10ρ /s, |δτ| ≤ 50ρ N·m/rad.
//! - **Ratio test.** True merit J = Σ Δt‖τ‖² + μ Σ |defect| (nonlinear Φ), model merit L from
//!   the QP; a step is accepted when (J − J_trial)/(J − L) > η. ρ halves on rejection or a
//!   ratio below 0.25 and doubles above 0.5. Accepted iterates decrease J strictly (fixed μ).
//!   Convergence is slow near the optimum: the minimum-torque motion lets a joint creep at
//!   |q̇| ≈ ε where the smoothed Coulomb friction holds it for free, and the linear model is
//!   optimistic there (ratios ≈ 0.5, radius shrinking to ~1e-5 rad), hence the relative `tol`.
//! - **Stop** when the true cost stops improving (relative change of J, or the predicted one,
//!   below `tol`) with the defect closed; if the defect is still open, μ is raised ×10 up to
//!   `max_penalty` and the problem is reported infeasible if it stays open.
//!
//! **What the number means.** It is a *local* optimum of a non-convex problem, computed on one
//! scenario whose plant and disturbance are known exactly (the nominal one for the tuner), on a
//! grid (funnel checked at the grid points only): a benchmark, not a certified lower bound. A
//! feedback controller must also cope with what it does not know, so the gap of a tuned
//! controller to this number is an upper estimate of what better tuning alone could gain.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use funnelbot_env::actuator::{Actuator, ActuatorConfig};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::disturbance::Disturbance;
use funnelbot_env::funnel::Funnel;
use funnelbot_env::plant::Plant;
use funnelbot_env::reference::Reference;
use funnelbot_env::{Config, Mode, Trajectory};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::error::TunerError;

/// Settings of [`minimum_torque`]; every default is written once, in [`Default`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoundSettings {
    /// Grid step Δt (s); in sampled mode a whole multiple of `sim.sample_period`, and the
    /// duration a whole multiple of Δt.
    pub dt: f64,
    /// Funnel margin m: |e| ≤ (1 − m) F at every grid point (0 ≤ m < 1); the tuner's is 0.02.
    pub margin: f64,
    /// Largest number of SCP iterations (convex subproblems solved).
    pub max_iterations: usize,
    /// Initial trust radius ρ on the joint-angle deviations (rad).
    pub trust_radius: f64,
    /// Smallest trust radius before the iteration stops (rad).
    pub min_trust_radius: f64,
    /// Relative change of the true merit below which the iteration has converged.
    pub tol: f64,
    /// Initial ℓ1 penalty μ on the dynamics defect (N²·m²·s per rad/s of defect).
    pub penalty: f64,
    /// Largest penalty before a problem whose defect stays open is declared infeasible.
    pub max_penalty: f64,
    /// Largest dynamics defect accepted as "closed" (rad/s; position defects divided by Δt).
    pub defect_tol: f64,
    /// Acceptance threshold η of the ratio test, in (0, 0.25).
    pub accept_ratio: f64,
}

impl Default for BoundSettings {
    fn default() -> Self {
        Self {
            dt: 0.01,
            margin: 0.02,
            max_iterations: 100,
            trust_radius: 0.005,
            min_trust_radius: 1e-7,
            tol: 1e-4,
            penalty: 100.0,
            max_penalty: 1e6,
            defect_tol: 1e-6,
            accept_ratio: 0.1,
        }
    }
}

impl BoundSettings {
    /// Check every field; errors name the field, its value and the allowed range.
    pub fn validate(&self) -> Result<(), TunerError> {
        let bad =
            |name: &str, v: f64, range: &str| Err(TunerError::Usage(format!("bound.{name} = {v}: expected {range}")));
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return bad("dt", self.dt, "> 0 (s)");
        }
        if !(self.margin >= 0.0 && self.margin < 1.0) {
            return bad("margin", self.margin, "0 ≤ margin < 1");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", 0.0, "≥ 1");
        }
        if !(self.trust_radius > 0.0 && self.trust_radius.is_finite()) {
            return bad("trust_radius", self.trust_radius, "> 0 (rad)");
        }
        if !(self.min_trust_radius > 0.0 && self.min_trust_radius < self.trust_radius) {
            return bad("min_trust_radius", self.min_trust_radius, "in (0, trust_radius)");
        }
        if !(self.tol > 0.0 && self.tol < 1.0) {
            return bad("tol", self.tol, "in (0, 1)");
        }
        if !(self.penalty > 0.0 && self.penalty.is_finite()) {
            return bad("penalty", self.penalty, "> 0");
        }
        if !(self.max_penalty >= self.penalty && self.max_penalty.is_finite()) {
            return bad("max_penalty", self.max_penalty, "finite and ≥ penalty");
        }
        if !(self.defect_tol > 0.0) {
            return bad("defect_tol", self.defect_tol, "> 0 (rad/s)");
        }
        if !(self.accept_ratio > 0.0 && self.accept_ratio < 0.25) {
            return bad("accept_ratio", self.accept_ratio, "in (0, 0.25)");
        }
        Ok(())
    }
}

/// How the iteration ended (infeasible problems are errors, never a `Bound`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundStatus {
    /// The true cost stopped improving with the dynamics defect closed: a local optimum.
    Converged,
    /// The iteration budget ran out with the defect closed: a dynamically consistent trajectory
    /// whose cost is above the local optimum it was heading for.
    MaxIterations,
}

impl BoundStatus {
    pub fn name(self) -> &'static str {
        match self {
            BoundStatus::Converged => "converged",
            BoundStatus::MaxIterations => "max_iterations",
        }
    }
}

/// One SCP iteration (one convex subproblem).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Iteration {
    /// ℓ1 penalty μ in force.
    pub penalty: f64,
    /// Trust radius ρ used (rad).
    pub trust_radius: f64,
    /// True merit J of the iterate before the step.
    pub merit: f64,
    /// True merit of the trial point.
    pub trial_merit: f64,
    /// ∫‖τ‖²dt of the trial point (N²·m²·s).
    pub trial_cost: f64,
    /// Largest |defect| of the trial point (rad/s).
    pub trial_defect: f64,
    /// Predicted reduction J − L.
    pub predicted: f64,
    /// Actual reduction J − J_trial.
    pub actual: f64,
    /// actual / predicted.
    pub ratio: f64,
    /// The trial point became the iterate.
    pub accepted: bool,
    /// Interior-point iterations of clarabel.
    pub qp_iterations: u32,
    /// Wall time of building and solving the subproblem (s).
    pub qp_seconds: f64,
}

/// The minimum-torque trajectory: grid `t` (N + 1 points), states at the grid points, torque
/// `tau[i][k]` held on [t_k, t_{k+1}) (N values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bound {
    pub status: BoundStatus,
    /// ∫‖τ*‖²dt = Σ Δt ‖τ_k‖² (N²·m²·s).
    pub cost: f64,
    /// √(cost / T) (N·m), comparable to the tuner's RMS-torque objective.
    pub rms_torque: f64,
    /// Grid step Δt (s).
    pub dt: f64,
    /// Funnel margin m used.
    pub margin: f64,
    /// Grid times (s).
    pub t: Vec<f64>,
    /// Joint angles (rad).
    pub q: [Vec<f64>; 2],
    /// Joint velocities (rad/s).
    pub dq: [Vec<f64>; 2],
    /// Tracking error q − q_d (rad).
    pub e: [Vec<f64>; 2],
    /// Spec funnel sides F_p, F_n at the grid points (rad, both positive widths).
    pub bound_upper: [Vec<f64>; 2],
    pub bound_lower: [Vec<f64>; 2],
    /// Torques (N·m), zero-order hold.
    pub tau: [Vec<f64>; 2],
    /// Largest remaining dynamics defect (rad/s; position defects divided by Δt).
    pub max_defect: f64,
    /// max_k |e_i,k| / F_i(t_k) over k ≥ 1 (≤ 1 − m up to solver tolerance).
    pub max_error_ratio: f64,
    pub iterations: Vec<Iteration>,
    /// Wall time of the whole solve (s).
    pub solve_seconds: f64,
    /// Of which inside clarabel (s).
    pub qp_seconds: f64,
}

impl Bound {
    /// Accepted SCP steps.
    pub fn accepted(&self) -> usize {
        self.iterations.iter().filter(|i| i.accepted).count()
    }

    /// τ* as an open-loop torque table (rows t, τ1, τ2).
    pub fn torque_table(&self) -> Vec<[f64; 3]> {
        (0..self.tau[0].len()).map(|k| [self.t[k], self.tau[0][k], self.tau[1][k]]).collect()
    }

    /// `cfg` with its controller replaced by the open-loop replay of τ*.
    pub fn replay_config(&self, cfg: &Config) -> Config {
        let mut c = cfg.clone();
        c.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples: self.torque_table() };
        c
    }

    /// τ* as CSV `t,tau1,tau2` (the `open_loop` controller's torque-table format).
    pub fn torque_csv(&self) -> String {
        let mut s = String::from("t,tau1,tau2\n");
        for r in self.torque_table() {
            s.push_str(&format!("{},{},{}\n", r[0], r[1], r[2]));
        }
        s
    }

    /// The planned states as CSV `t,q1,q2,dq1,dq2,e1,e2,Fp1,Fp2,Fn1,Fn2` (SI units).
    pub fn state_csv(&self) -> String {
        let mut s = String::from("t,q1,q2,dq1,dq2,e1,e2,Fp1,Fp2,Fn1,Fn2\n");
        for k in 0..self.t.len() {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{}\n",
                self.t[k],
                self.q[0][k],
                self.q[1][k],
                self.dq[0][k],
                self.dq[1][k],
                self.e[0][k],
                self.e[1][k],
                self.bound_upper[0][k],
                self.bound_upper[1][k],
                self.bound_lower[0][k],
                self.bound_lower[1][k]
            ));
        }
        s
    }
}

/// Gap of a rollout to the benchmark: (rollout − bound) / bound, with both costs ∫‖τ‖²dt over
/// the same horizon. 0 means the rollout spends the benchmark's torque; 1.0 means twice as
/// much. A negative gap is possible (the benchmark is a local optimum on a grid) and worth a look.
pub fn gap(bound: &Bound, rollout_cost: f64) -> f64 {
    (rollout_cost - bound.cost) / bound.cost
}

/// The one-interval map Φ_k and everything it needs.
struct Model {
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
    /// x_{k+1} = Φ_k(x_k, τ_k), the same floating-point operations as the env's sampled loop.
    fn step(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [f64; 4] {
        let (mut q, mut dq) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
        for s in 0..self.samples {
            let t0 = (k * self.samples + s) as f64 * self.period;
            let input = if self.hold_voltage { self.actuator.command(tau, [dq[0], dq[1]]).input } else { tau };
            let torque = |dq: Vector2<f64>| {
                if self.hold_voltage { self.actuator.torque(input, dq) } else { Vector2::new(input[0], input[1]) }
            };
            let accel = |d: [f64; 2], q: Vector2<f64>, dq: Vector2<f64>| {
                let tau = torque(dq);
                self.plant.acceleration(q, dq, Vector2::new(tau[0] - d[0], tau[1] - d[1]))
            };
            let h = self.period / self.substeps as f64;
            let mut d_start = self.disturbance.eval(t0);
            for sub in 0..self.substeps {
                let t = t0 + sub as f64 * h;
                let (d_mid, d_end) = (self.disturbance.eval(t + 0.5 * h), self.disturbance.eval(t + h));
                let a1 = accel(d_start, q, dq);
                let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
                let a2 = accel(d_mid, q2, v2);
                let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
                let a3 = accel(d_mid, q3, v3);
                let (q4, v4) = (q + h * v3, dq + h * a3);
                let a4 = accel(d_end, q4, v4);
                d_start = d_end;
                q += (h / 6.0) * (dq + 2.0 * v2 + 2.0 * v3 + v4);
                dq += (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            }
        }
        [q[0], q[1], dq[0], dq[1]]
    }

    /// Φ_k and its Jacobian [∂Φ/∂x | ∂Φ/∂τ] (4 × 6, row-major) by central differences.
    fn linearise(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> ([f64; 4], [[f64; 6]; 4]) {
        let f0 = self.step(k, x, tau);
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
        (f0, jac)
    }
}

/// Actuator limits as linear rows: `Ideal` bounds τ, `Motor` bounds τ + B_e q̇.
enum Limit {
    None,
    Torque([f64; 2]),
    Motor { limit: [f64; 2], b_e: [f64; 2] },
}

/// The whole problem on its grid.
struct Problem {
    model: Model,
    n: usize,
    dt: f64,
    t: Vec<f64>,
    qd: [Vec<f64>; 2],
    dqd: [Vec<f64>; 2],
    /// (1 − m) F_p, (1 − m) F_n at the grid points.
    upper: [Vec<f64>; 2],
    lower: [Vec<f64>; 2],
    x0: [f64; 4],
    limit: Limit,
    margin: f64,
}

/// Trust radius of the velocities and torques per radian of ρ (1/s, N·m/rad).
const VELOCITY_SCALE: f64 = 10.0;
const TORQUE_SCALE: f64 = 50.0;

/// An SCP iterate.
#[derive(Clone)]
struct Iterate {
    x: Vec<[f64; 4]>,
    tau: Vec<[f64; 2]>,
}

/// Defect scaling: position rows divided by Δt so every row is in rad/s.
fn row_scale(j: usize, dt: f64) -> f64 {
    if j < 2 { 1.0 / dt } else { 1.0 }
}

impl Problem {
    fn new(cfg: &Config, settings: &BoundSettings) -> Result<Self, TunerError> {
        settings.validate()?;
        let duration = cfg.sim.duration;
        let dt = settings.dt;
        let (samples, period, substeps, hold_voltage) = match cfg.sim.mode {
            Mode::Sampled => {
                let ts = cfg.sim.sample_period;
                let ns = (dt / ts).round();
                if ns < 1.0 || (ns * ts - dt).abs() > 1e-9 * dt {
                    return Err(TunerError::Usage(format!(
                        "bound dt = {dt}: expected a whole multiple of sim.sample_period = {ts} (the replay holds τ per period)"
                    )));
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
            return Err(TunerError::Usage(format!(
                "bound dt = {dt}: sim.duration = {duration} is not a whole multiple of it"
            )));
        }
        let n = n as usize;
        if n > 200_000 {
            return Err(TunerError::Usage(format!("bound dt = {dt}: {n} intervals, expected at most 200000")));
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
                return Err(TunerError::Infeasible(format!(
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
            Actuator::Ideal { limit } if limit.iter().all(|l| l.is_finite()) => Limit::Torque(*limit),
            Actuator::Ideal { limit } if limit.iter().any(|l| l.is_finite()) => {
                Limit::Torque(limit.map(|l| if l.is_finite() { l } else { 1e12 }))
            }
            Actuator::Ideal { .. } => Limit::None,
            Actuator::Motor { k_tau, b_e, v_max, .. } => {
                Limit::Motor { limit: [k_tau[0] * v_max, k_tau[1] * v_max], b_e: *b_e }
            }
        };
        let x0 = [qd[0][0] + e0[0], qd[1][0] + e0[1], cfg.initial.velocity[0], cfg.initial.velocity[1]];
        let model = Model {
            plant: Plant::actual(&cfg.plant),
            actuator,
            disturbance: Disturbance::new(&cfg.disturbance, cfg.sim.seed),
            samples,
            period,
            substeps,
            hold_voltage,
        };
        Ok(Self { model, n, dt: step, t, qd, dqd, upper, lower, x0, limit, margin: settings.margin })
    }

    /// Clamp the errors of a guess strictly inside the (1 − m) funnel and fix x_0.
    fn clamp(&self, it: &mut Iterate) {
        it.x[0] = self.x0;
        for k in 1..=self.n {
            for i in 0..2 {
                let e = it.x[k][i] - self.qd[i][k];
                it.x[k][i] = self.qd[i][k] + e.clamp(-0.98 * self.lower[i][k], 0.98 * self.upper[i][k]);
            }
        }
    }

    /// Guess from the reference: the initial error shrinking with the funnel, inverse-dynamics
    /// torque of that motion at each interval's midpoint.
    fn reference_guess(&self) -> Iterate {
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
        let mut it = Iterate { x, tau };
        self.clamp(&mut it);
        it
    }

    /// Inverse dynamics (with the disturbance) of the motion x_k → x_{k+1} at the midpoint.
    fn midpoint_torque(&self, a: &[f64; 4], b: &[f64; 4], k: usize) -> [f64; 2] {
        let q = Vector2::new(0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]));
        let dq = Vector2::new(0.5 * (a[2] + b[2]), 0.5 * (a[3] + b[3]));
        let ddq = Vector2::new((b[2] - a[2]) / self.dt, (b[3] - a[3]) / self.dt);
        let d = self.model.disturbance.eval(self.t[k] + 0.5 * self.dt);
        let tau = self.model.plant.inverse_dynamics(q, dq, ddq);
        [tau[0] + d[0], tau[1] + d[1]]
    }

    /// Guess from a logged rollout: states interpolated at the grid points, torque averaged
    /// over each interval; past the rollout's end (a breach) the reference guess.
    fn rollout_guess(&self, tr: &Trajectory) -> Iterate {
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
        self.clamp(&mut it);
        it
    }

    fn cost(&self, it: &Iterate) -> f64 {
        it.tau.iter().map(|t| self.dt * (t[0] * t[0] + t[1] * t[1])).sum()
    }

    /// Σ_j |scaled defect| of every interval, and the largest single entry.
    fn defects(&self, it: &Iterate) -> (Vec<f64>, f64) {
        let mut max = 0.0_f64;
        let sums = (0..self.n)
            .map(|k| {
                let f = self.model.step(k, it.x[k], it.tau[k]);
                (0..4)
                    .map(|j| {
                        let d = ((it.x[k + 1][j] - f[j]) * row_scale(j, self.dt)).abs();
                        max = max.max(d);
                        d
                    })
                    .sum()
            })
            .collect();
        (sums, max)
    }

    /// Build and solve the convex subproblem around `it`; returns the trial iterate, the model
    /// merit L and clarabel's iteration count.
    fn subproblem(&self, it: &Iterate, rho: &[f64], mu: f64) -> Result<(Iterate, f64, Vec<f64>, u32), TunerError> {
        let n = self.n;
        let dt = self.dt;
        let nx = 4 * (n + 1);
        let ntau = 2 * n;
        let nv = 8 * n;
        let nvar = nx + ntau + nv;
        let xi = |k: usize, j: usize| 4 * k + j;
        let ti = |k: usize, i: usize| nx + 2 * k + i;
        let pi = |k: usize, j: usize| nx + ntau + 8 * k + j;
        let ni = |k: usize, j: usize| nx + ntau + 8 * k + 4 + j;

        // Objective ½ δᵀPδ + cᵀδ: Σ Δt ‖τ̄ + δτ‖² + μ Σ (ν⁺ + ν⁻).
        let mut p_rows = Vec::with_capacity(ntau);
        let mut c = vec![0.0; nvar];
        for k in 0..n {
            for i in 0..2 {
                p_rows.push(ti(k, i));
                c[ti(k, i)] = 2.0 * dt * it.tau[k][i];
            }
            for j in 0..4 {
                c[pi(k, j)] = mu;
                c[ni(k, j)] = mu;
            }
        }
        let p_cols = p_rows.clone();
        let p_vals = vec![2.0 * dt; ntau];
        let p = CscMatrix::new_from_triplets(nvar, nvar, p_rows, p_cols, p_vals);

        let (mut ar, mut ac, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut row = 0usize;
        let push = |r: usize, col: usize, v: f64, ar: &mut Vec<usize>, ac: &mut Vec<usize>, av: &mut Vec<f64>| {
            ar.push(r);
            ac.push(col);
            av.push(v);
        };
        // Equalities: the initial state, then the linearised dynamics with virtual controls.
        for j in 0..4 {
            push(row, xi(0, j), 1.0, &mut ar, &mut ac, &mut av);
            b.push(self.x0[j] - it.x[0][j]);
            row += 1;
        }
        let lin: Vec<([f64; 4], [[f64; 6]; 4])> = (0..n).map(|k| self.model.linearise(k, it.x[k], it.tau[k])).collect();
        for (k, (f, jac)) in lin.iter().enumerate() {
            for j in 0..4 {
                let w = row_scale(j, dt);
                push(row, xi(k + 1, j), w, &mut ar, &mut ac, &mut av);
                for l in 0..4 {
                    if jac[j][l] != 0.0 {
                        push(row, xi(k, l), -w * jac[j][l], &mut ar, &mut ac, &mut av);
                    }
                }
                for i in 0..2 {
                    if jac[j][4 + i] != 0.0 {
                        push(row, ti(k, i), -w * jac[j][4 + i], &mut ar, &mut ac, &mut av);
                    }
                }
                push(row, pi(k, j), -1.0, &mut ar, &mut ac, &mut av);
                push(row, ni(k, j), 1.0, &mut ar, &mut ac, &mut av);
                b.push(-w * (it.x[k + 1][j] - f[j]));
                row += 1;
            }
        }
        let n_eq = row;
        // Inequalities A δ ≤ b.
        let mut le = |cols: &[(usize, f64)], rhs: f64, row: &mut usize, b: &mut Vec<f64>| {
            for &(col, v) in cols {
                ar.push(*row);
                ac.push(col);
                av.push(v);
            }
            b.push(rhs);
            *row += 1;
        };
        for k in 1..=n {
            for i in 0..2 {
                let e = it.x[k][i] - self.qd[i][k];
                le(&[(xi(k, i), 1.0)], self.upper[i][k] - e, &mut row, &mut b);
                le(&[(xi(k, i), -1.0)], self.lower[i][k] + e, &mut row, &mut b);
            }
            for j in 0..4 {
                let r = rho[k - 1] * if j < 2 { 1.0 } else { VELOCITY_SCALE };
                le(&[(xi(k, j), 1.0)], r, &mut row, &mut b);
                le(&[(xi(k, j), -1.0)], r, &mut row, &mut b);
            }
        }
        for k in 0..n {
            for i in 0..2 {
                let r = TORQUE_SCALE * rho[k];
                le(&[(ti(k, i), 1.0)], r, &mut row, &mut b);
                le(&[(ti(k, i), -1.0)], r, &mut row, &mut b);
                match &self.limit {
                    Limit::None => {}
                    Limit::Torque(l) => {
                        le(&[(ti(k, i), 1.0)], l[i] - it.tau[k][i], &mut row, &mut b);
                        le(&[(ti(k, i), -1.0)], l[i] + it.tau[k][i], &mut row, &mut b);
                    }
                    Limit::Motor { limit, b_e } => {
                        for kk in [k, k + 1] {
                            let u = it.tau[k][i] + b_e[i] * it.x[kk][2 + i];
                            let cols = [(ti(k, i), 1.0), (xi(kk, 2 + i), b_e[i])];
                            le(&cols, limit[i] - u, &mut row, &mut b);
                            let neg = [(ti(k, i), -1.0), (xi(kk, 2 + i), -b_e[i])];
                            le(&neg, limit[i] + u, &mut row, &mut b);
                        }
                    }
                }
            }
            for j in 0..4 {
                le(&[(pi(k, j), -1.0)], 0.0, &mut row, &mut b);
                le(&[(ni(k, j), -1.0)], 0.0, &mut row, &mut b);
            }
        }
        let a = CscMatrix::new_from_triplets(row, nvar, ar, ac, av);
        let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(n_eq), NonnegativeConeT(row - n_eq)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(200)
            .build()
            .map_err(|e| TunerError::Optimiser(format!("clarabel settings: {e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &c, &a, &b, &cones, settings)
            .map_err(|e| TunerError::Optimiser(format!("clarabel setup: {e:?}")))?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                return Err(TunerError::Infeasible(
                    "the convex subproblem is primal infeasible: the funnel and the actuator limits admit no \
                     trajectory from the initial state (clarabel certificate)"
                        .into(),
                ));
            }
            s => return Err(TunerError::Optimiser(format!("clarabel stopped with status {s:?}"))),
        }
        let d = &sol.x;
        let mut trial = it.clone();
        for k in 0..=n {
            for j in 0..4 {
                trial.x[k][j] += d[xi(k, j)];
            }
        }
        trial.x[0] = self.x0;
        for k in 0..n {
            for i in 0..2 {
                trial.tau[k][i] += d[ti(k, i)];
            }
        }
        let virtual_l1: Vec<f64> = (0..n).map(|k| (0..4).map(|j| d[pi(k, j)] + d[ni(k, j)]).sum()).collect();
        let model_merit = self.cost(&trial) + mu * virtual_l1.iter().sum::<f64>();
        Ok((trial, model_merit, virtual_l1, sol.iterations))
    }

    fn finish(&self, it: &Iterate, status: BoundStatus, iterations: Vec<Iteration>, started: Instant) -> Bound {
        let n = self.n;
        let cost = self.cost(it);
        let (_, max_defect) = self.defects(it);
        let col = |j: usize| it.x.iter().map(|x| x[j]).collect::<Vec<f64>>();
        let q = [col(0), col(1)];
        let e = [0, 1].map(|i| (0..=n).map(|k| q[i][k] - self.qd[i][k]).collect::<Vec<_>>());
        let shrink = |v: &Vec<f64>, s: f64| v.iter().map(|x| x / s).collect::<Vec<f64>>();
        let s = 1.0 - self.margin;
        let bound_upper = [shrink(&self.upper[0], s), shrink(&self.upper[1], s)];
        let bound_lower = [shrink(&self.lower[0], s), shrink(&self.lower[1], s)];
        let mut ratio = 0.0_f64;
        for k in 1..=n {
            for i in 0..2 {
                let f = if e[i][k] >= 0.0 { bound_upper[i][k] } else { bound_lower[i][k] };
                ratio = ratio.max(e[i][k].abs() / f);
            }
        }
        let qp_seconds = iterations.iter().map(|i| i.qp_seconds).sum();
        Bound {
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
            max_defect,
            max_error_ratio: ratio,
            iterations,
            solve_seconds: started.elapsed().as_secs_f64(),
            qp_seconds,
        }
    }
}

/// Solve the minimum-∫‖τ‖² problem on the scenario `cfg` (its actual plant, known disturbance,
/// reference, spec funnel, initial state and actuator limits; its controller is ignored).
///
/// `warm_start`: a logged rollout of `cfg` (e.g. the tuned controller's, `sim.log_period > 0`)
/// or `None` for a guess built from the reference. Errors: [`TunerError::Usage`] for bad
/// settings, [`TunerError::Infeasible`] when the initial error is outside the funnel with margin,
/// a subproblem is certified infeasible, or the dynamics defect cannot be closed;
/// [`TunerError::Optimiser`] for numerical failures or an exhausted budget with the defect open.
pub fn minimum_torque(
    cfg: &Config,
    warm_start: Option<&Trajectory>,
    settings: &BoundSettings,
) -> Result<Bound, TunerError> {
    let started = Instant::now();
    let problem = Problem::new(cfg, settings)?;
    let mut it = match warm_start {
        Some(tr) => problem.rollout_guess(tr),
        None => problem.reference_guess(),
    };
    let mut mu = settings.penalty;
    // One trust radius per interval (on x_{k+1} and τ_k): the model error concentrates where a
    // joint enters or leaves the stiff Coulomb zone |q̇| ≲ ε, and a single radius would have to
    // be tiny everywhere.
    let mut rho = vec![settings.trust_radius; problem.n];
    let max_radius = 50.0 * settings.trust_radius;
    let merit = |p: &Problem, it: &Iterate, mu: f64| {
        let (per, max) = p.defects(it);
        (p.cost(it) + mu * per.iter().sum::<f64>(), per, max)
    };
    let (mut j, _, mut defect) = merit(&problem, &it, mu);
    let mut iterations = Vec::new();
    let mut status = BoundStatus::MaxIterations;
    while iterations.len() < settings.max_iterations {
        let t0 = Instant::now();
        let (trial, model, _, qp_iterations) = problem.subproblem(&it, &rho, mu)?;
        let (jt, _, dmax) = merit(&problem, &trial, mu);
        let predicted = j - model;
        let actual = j - jt;
        let ratio = if predicted > 0.0 { actual / predicted } else { f64::NAN };
        let accepted = predicted > 0.0 && ratio > settings.accept_ratio && jt.is_finite();
        let largest = rho.iter().copied().fold(0.0, f64::max);
        iterations.push(Iteration {
            penalty: mu,
            trust_radius: largest,
            merit: j,
            trial_merit: jt,
            trial_cost: problem.cost(&trial),
            trial_defect: dmax,
            predicted,
            actual,
            ratio,
            accepted,
            qp_iterations,
            qp_seconds: t0.elapsed().as_secs_f64(),
        });
        let scale = settings.tol * j.abs().max(1e-12);
        let stalled = predicted <= scale;
        // Classic trust-region update on one radius for the whole grid. (Per-interval radii,
        // shrunk where the model error concentrates, were tried and converged more slowly.)
        let factor = if !accepted || ratio < 0.25 {
            0.5
        } else if ratio > 0.5 {
            2.0
        } else {
            1.0
        };
        for r in &mut rho {
            *r = (*r * factor).min(max_radius);
        }
        if accepted {
            it = trial;
            j = jt;
            defect = dmax;
        }
        let converged = stalled || (accepted && actual <= scale) || largest < settings.min_trust_radius;
        if converged {
            if defect <= settings.defect_tol {
                status = BoundStatus::Converged;
                break;
            }
            if mu >= settings.max_penalty {
                return Err(TunerError::Infeasible(format!(
                    "the dynamics defect stays at {defect:.3e} rad/s with the largest penalty μ = {mu:e}: no \
                     trajectory keeps the error inside the funnel (margin {}) within the actuator limits \
                     (a local certificate from SCP, not a proof)",
                    settings.margin
                )));
            }
            mu = (10.0 * mu).min(settings.max_penalty);
            for r in &mut rho {
                *r = r.max(settings.trust_radius * 1e-3);
            }
            let m = merit(&problem, &it, mu);
            j = m.0;
            defect = m.2;
        }
    }
    if defect > settings.defect_tol {
        return Err(TunerError::Optimiser(format!(
            "{} SCP iterations without closing the dynamics defect ({defect:.3e} rad/s > {:e}); raise \
             max_iterations",
            iterations.len(),
            settings.defect_tol
        )));
    }
    Ok(problem.finish(&it, status, iterations, started))
}

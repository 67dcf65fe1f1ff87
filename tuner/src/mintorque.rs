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
//! solved by sequential convex programming that keeps every iterate dynamically exact
//! (feasibility-perturbed SQP, Tenny, Wright & Rawlings 2004; the forward pass of iLQR):
//!
//! - **Transcription.** States x_k at the grid t_k = k Δt, torques τ_k held (zero-order hold) on
//!   [t_k, t_{k+1}). Φ_k is the env's own sampled integrator over that interval: in `sampled`
//!   mode, Δt / T_s controller periods, each with `sim.substeps` RK4 steps of the true plant
//!   M q̈ + C q̇ + G + F_f + F_d(t) = τ, the known disturbance evaluated at the same instants, and
//!   for the DC motor the voltage V = (τ_k + B_e q̇(t_s))/k_τ held over each period (so the joint
//!   feels τ_k + B_e (q̇(t_s) − q̇(t)), exactly what the `open_loop` controller does). In
//!   `continuous` mode Φ_k is RK4 with steps ≤ 1 ms and the torque held exactly.
//! - **Convex subproblem** (a QP for clarabel) in the deviations (δx, δτ) from the current
//!   iterate: Σ Δt ‖τ + δτ‖² + μ Σ s subject to the dynamics linearised by central finite
//!   differences of Φ_k (hard equality rows), δx_0 = 0, the funnel and actuator limits as linear
//!   rows, and a trust region |δq| ≤ ρ, |δq̇| ≤ 10ρ /s, |δτ| ≤ 50ρ N·m/rad. Each limit row aims
//!   0.1 % of the limit inside it (a back-off for the rollout's second-order error, see below)
//!   but never inward of where the iterate already is, and carries a slack s ≥ 0 only where the
//!   iterate violates it, so δ = 0 is always feasible and the QP's value at δ = 0 is J.
//! - **Closed-loop rollout.** The QP's plan (x + δx, τ + δτ) is not applied open loop: the
//!   trial is x'_0 = x_0, τ'_k = τ_k + δτ_k − K_k (x'_k − x_k − δx_k), x'_{k+1} = Φ_k(x'_k, τ'_k),
//!   with K_k the time-varying LQR gains of the linearisation and τ'_k clamped to the actuator
//!   limit at x'_k. Every iterate therefore satisfies the true dynamics exactly (no defect, no
//!   virtual controls), and the feedback keeps the trial within O(δ²) of the plan even though
//!   the arm is open-loop unstable. Only the funnel and the motor limit at the interval's end can
//!   be violated, by O(δ²); the merit J = Σ Δt‖τ‖² + μ Σ max(0, v − `violation_tol`/2) charges
//!   violations v (in units of the funnel side or the limit) past a dead band. Without the dead
//!   band and the back-off, every step touching the funnel would be charged for the rollout's
//!   second-order error and the trust region would shrink to nothing (the Maratos effect).
//! - **Continuation in the friction smoothing.** tanh(q̇/ε) with ε = 0.01 rad/s is what makes
//!   the problem hard (the optimum lets joints creep at |q̇| ≈ ε, where the linear model holds
//!   only over tiny steps), so the solve runs stages ε = 0.27, 0.09, 0.03, 0.01 rad/s, each
//!   starting from the last one's trajectory with the torque corrected for the change of
//!   friction; only the last stage, on the true plant, is reported.
//! - **Ratio test.** A step is accepted when (J − J_trial)/(J − L) > η, L the QP's optimal
//!   value; ρ halves on rejection or a ratio below 0.25 and doubles above 0.75. Accepted
//!   iterates decrease J strictly (fixed μ).
//! - **Stop** when the predicted reduction J − L falls below `tol`·J (no better point within the
//!   trust region to first order: converged), or when ρ collapses below `min_trust_radius`
//!   (stalled: the linear model is not trusted anywhere; this happens where a joint creeps at
//!   |q̇| ≈ ε and the smoothed Coulomb friction is at its steepest). If the violation is still
//!   above `violation_tol`, μ is raised ×10 up to `max_penalty`, and the problem is reported
//!   infeasible if it stays. The result satisfies |e| ≤ (1 − m + `violation_tol`) F at every grid
//!   point (default 1e-4: 0.01 % of the funnel's width).
//!
//! **What the number means.** It is the cost of a trajectory that the plant really follows
//! (replaying τ* through the env reproduces it up to floating-point rounding, amplified by the
//! open-loop instability), and a *local* optimum of a non-convex problem, computed on one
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
use funnelbot_env::{Config, Interval, Mode, Trajectory};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::TunerError;

/// Settings of [`minimum_torque`]; every default is written once, in [`Default`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MinTorqueSettings {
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
    /// Predicted relative reduction of the merit below which the iteration has converged.
    pub tol: f64,
    /// Initial ℓ1 penalty μ on constraint violations (N²·m²·s per unit of violation: funnel
    /// violations in units of the funnel side F, actuator ones in units of the limit).
    pub penalty: f64,
    /// Largest penalty before a problem whose violation stays is declared infeasible.
    pub max_penalty: f64,
    /// Largest single violation accepted as none: |e| ≤ (1 − m + violation_tol) F, and the
    /// actuator limit exceeded by at most this fraction of itself.
    pub violation_tol: f64,
    /// Acceptance threshold η of the ratio test, in (0, 0.25).
    pub accept_ratio: f64,
    /// Print one line per iteration to stderr.
    pub verbose: bool,
}

impl Default for MinTorqueSettings {
    fn default() -> Self {
        Self {
            dt: 0.01,
            margin: 0.02,
            max_iterations: 100,
            trust_radius: 0.005,
            min_trust_radius: 1e-7,
            tol: 1e-3,
            penalty: 1e1,
            max_penalty: 1e8,
            violation_tol: 1e-4,
            accept_ratio: 0.1,
            verbose: false,
        }
    }
}

impl MinTorqueSettings {
    /// Check every field; errors name the field, its value and the allowed range.
    pub fn validate(&self) -> Result<(), TunerError> {
        let bad = |name: &str, v: f64, range: &str| Err(TunerError::invalid(format!("bound.{name}"), v, range));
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
        if !(self.violation_tol > 0.0 && self.violation_tol <= 1e-3) {
            return bad("violation_tol", self.violation_tol, "in (0, 1e-3]");
        }
        if !(self.accept_ratio > 0.0 && self.accept_ratio < 0.25) {
            return bad("accept_ratio", self.accept_ratio, "in (0, 0.25)");
        }
        Ok(())
    }
}

/// How the iteration ended (infeasible problems are errors, never a `MinTorque`). In every case the
/// result is a dynamically exact trajectory inside the funnel; only `Converged` claims it is a
/// local optimum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MinTorqueStatus {
    /// The predicted reduction fell below `tol`: a local optimum (to first order).
    Converged,
    /// The trust region collapsed below `min_trust_radius` before that: the cost is above the
    /// local optimum by an unknown (in practice small) amount.
    Stalled,
    /// The iteration budget ran out.
    MaxIterations,
}

impl MinTorqueStatus {
    pub fn name(self) -> &'static str {
        match self {
            MinTorqueStatus::Converged => "converged",
            MinTorqueStatus::Stalled => "stalled",
            MinTorqueStatus::MaxIterations => "max_iterations",
        }
    }
}

/// One SCP iteration (one convex subproblem).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Iteration {
    /// Coulomb smoothing ε of the continuation stage (rad/s).
    pub smoothing: f64,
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
    /// Largest constraint violation of the trial point (see [`MinTorqueSettings::penalty`]).
    pub trial_violation: f64,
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
    /// Wall time of the whole iteration: linearisation, LQR, QP and rollout (s).
    pub seconds: f64,
    /// Of which inside clarabel (s).
    pub qp_seconds: f64,
}

/// The minimum-torque trajectory: grid `t` (N + 1 points), states at the grid points, torque
/// `tau[i][k]` held on [t_k, t_{k+1}) (N values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MinTorque {
    pub status: MinTorqueStatus,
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
    /// Largest remaining constraint violation (≤ `violation_tol`; see [`MinTorqueSettings::penalty`]).
    pub violation: f64,
    /// max_k |e_i,k| / F_i(t_k) over k ≥ 1 (≤ 1 − m + `violation_tol`).
    pub max_error_ratio: f64,
    pub iterations: Vec<Iteration>,
    /// Wall time of the whole solve (s).
    pub solve_seconds: f64,
    /// Of which inside clarabel (s).
    pub qp_seconds: f64,
}

impl MinTorque {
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
pub fn gap(bound: &MinTorque, rollout_cost: f64) -> f64 {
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
    /// x_{k+1} = Φ_k(x_k, τ_k): the env's own sampled-interval integrator ([`Interval`], what
    /// `SampledSim` advances every tick with) over each controller period, with an exact sensor.
    fn step(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [f64; 4] {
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
    fn jacobian(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [[f64; 6]; 4] {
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
enum Limit {
    Torque([f64; 2]),
    Motor { limit: [f64; 2], b_e: [f64; 2] },
}

impl Limit {
    /// The torques τ_i allowed at joint velocity `dq`.
    fn range(&self, i: usize, dq: f64) -> (f64, f64) {
        match self {
            Limit::Torque(l) => (-l[i], l[i]),
            Limit::Motor { limit, b_e } => (-limit[i] - b_e[i] * dq, limit[i] - b_e[i] * dq),
        }
    }

    /// The limit itself (N·m at the joint): violations are measured in units of it.
    fn size(&self, i: usize) -> f64 {
        match self {
            Limit::Torque(l) => l[i],
            Limit::Motor { limit, .. } => limit[i],
        }
    }
}

/// Trust radius of the velocities and torques per radian of ρ (1/s, N·m/rad).
const VELOCITY_SCALE: f64 = 10.0;
const TORQUE_SCALE: f64 = 50.0;

/// The QP aims at the funnel and actuator limits backed off by this fraction of their size, so
/// that the rollout's O(δ²) departures from the plan land inside the true limits (the merit
/// charges only those): without it every step that touches the funnel is charged for the
/// rollout's second-order error and the trust region shrinks to nothing (the Maratos effect).
const BACKOFF: f64 = 1e-3;

/// LQR weights of the rollout feedback: 0.1 mrad, 10 mrad/s and 1 N·m cost the same. The ratio
/// of the angle to the velocity weight places the slowest closed-loop pole near −100 /s (with
/// the angle weight alone large, cheap-control LQR puts it at the zero −√(q_q/q_v)).
const LQR_STATE_WEIGHT: [f64; 4] = [1e8, 1e8, 1e4, 1e4];

/// An SCP iterate (dynamically exact once it came out of a rollout).
#[derive(Clone)]
struct Iterate {
    x: Vec<[f64; 4]>,
    tau: Vec<[f64; 2]>,
}

/// A solved convex subproblem.
struct Step {
    /// The plan (x + δx, τ + δτ).
    plan: Iterate,
    /// Its model merit L.
    model: f64,
    qp_iterations: u32,
    /// clarabel solved it (to its tolerances); only then can a small predicted reduction mean
    /// convergence.
    solved: bool,
}

/// Φ_k linearised at an iterate: x_{k+1} ≈ Φ + A δx + B δτ.
struct Linear {
    a: Matrix4<f64>,
    b: Matrix4x2<f64>,
}

/// Dynamics rows scaled to rad/s (position rows divided by Δt), for the QP's conditioning.
fn row_scale(j: usize, dt: f64) -> f64 {
    if j < 2 { 1.0 / dt } else { 1.0 }
}

/// The bound a QP row aims at: `limit` backed off by [`BACKOFF`] × `size`, but never inward of
/// the current value `v` while `v` is within `limit`, so that δ = 0 stays feasible with the
/// slack equal to the merit's violation (the QP's model merit equals J at δ = 0).
fn backed_off(limit: f64, size: f64, v: f64) -> f64 {
    (limit - BACKOFF * size).max(v.min(limit))
}

/// The whole problem on its grid.
struct Transcription {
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

impl Transcription {
    fn new(cfg: &Config, settings: &MinTorqueSettings) -> Result<Self, TunerError> {
        settings.validate()?;
        let duration = cfg.sim.duration;
        let dt = settings.dt;
        let (samples, period, substeps, hold_voltage) = match cfg.sim.mode {
            Mode::Sampled => {
                let ts = cfg.sim.sample_period;
                let ns = (dt / ts).round();
                if ns < 1.0 || (ns * ts - dt).abs() > 1e-9 * dt {
                    return Err(TunerError::invalid(
                        "bound.dt",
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
            return Err(TunerError::invalid("bound.dt", dt, format!("a divisor of sim.duration = {duration}")));
        }
        let n = n as usize;
        if n > 200_000 {
            return Err(TunerError::invalid("bound.dt", dt, format!("at most 200000 intervals (this is {n})")));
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
                return Err(TunerError::invalid(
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
        Iterate { x, tau }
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
        it
    }

    fn cost(&self, it: &Iterate) -> f64 {
        it.tau.iter().map(|t| self.dt * (t[0] * t[0] + t[1] * t[1])).sum()
    }

    /// Funnel violation at grid point k of joint i, in units of the funnel side (≤ 0 inside).
    fn funnel_violation(&self, it: &Iterate, k: usize, i: usize) -> f64 {
        let e = it.x[k][i] - self.qd[i][k];
        ((e - self.upper[i][k]) * self.inv_upper[i][k]).max((-e - self.lower[i][k]) * self.inv_lower[i][k])
    }

    /// Actuator-limit violation of interval k of joint i at either end, in units of the limit
    /// (≤ 0 inside).
    fn actuator_violation(&self, it: &Iterate, k: usize, i: usize) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for j in [k, k + 1] {
            let (lo, hi) = self.limit.range(i, it.x[j][2 + i]);
            worst = worst.max(lo - it.tau[k][i]).max(it.tau[k][i] - hi);
        }
        worst / self.limit.size(i)
    }

    /// The merit's violation Σ max(0, v − dead band) over every funnel and actuator row (as the
    /// QP's slacks measure it), and the largest raw violation max(0, v).
    fn violation(&self, it: &Iterate) -> (f64, f64) {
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
    fn merit(&self, it: &Iterate, mu: f64) -> (f64, f64) {
        let (sum, max) = self.violation(it);
        (self.cost(it) + mu * sum, max)
    }

    /// Φ_k linearised at every interval of `it` (in parallel: 13 integrations per interval).
    fn linearise(&self, it: &Iterate) -> Vec<Linear> {
        (0..self.n)
            .into_par_iter()
            .map(|k| {
                let jac = self.model.jacobian(k, it.x[k], it.tau[k]);
                Linear { a: Matrix4::from_fn(|r, c| jac[r][c]), b: Matrix4x2::from_fn(|r, c| jac[r][4 + c]) }
            })
            .collect()
    }

    /// Time-varying discrete LQR gains of the linearisation (backward Riccati recursion).
    fn lqr_gains(&self, lin: &[Linear]) -> Result<Vec<Matrix2x4<f64>>, TunerError> {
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
                        TunerError::invalid(
                            "plant",
                            format!("a plant whose linearised dynamics overflow at interval {k}"),
                            "masses, inertias, payload and friction of a physical arm (finite dynamics)",
                        )
                    } else {
                        TunerError::Optimiser(format!("LQR: R + BᵀPB is not positive definite at interval {k}"))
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
    fn rollout(&self, plan: &Iterate, gains: &[Matrix2x4<f64>]) -> Option<Iterate> {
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

    /// Build and solve the convex subproblem around the exact iterate `it`.
    fn subproblem(&self, it: &Iterate, lin: &[Linear], rho: f64, mu: f64) -> Result<Step, TunerError> {
        let n = self.n;
        let dt = self.dt;
        let nx = 4 * (n + 1);
        let ntau = 2 * n;
        let xi = |k: usize, j: usize| 4 * k + j;
        let ti = |k: usize, i: usize| nx + 2 * k + i;
        // A slack only where the iterate itself violates a limit (past the dead band): there
        // δ = 0 needs it, everywhere else δ = 0 is feasible without. Funnel slacks are indexed
        // by grid point k = 1..n, actuator slacks by interval k = 0..n-1.
        let mut nvar = nx + ntau;
        let mut slack = |v: f64| {
            (v > self.deadband).then(|| {
                nvar += 1;
                nvar - 1
            })
        };
        let sf: Vec<[Option<usize>; 2]> =
            (0..n).map(|k| [0, 1].map(|i| slack(self.funnel_violation(it, k + 1, i)))).collect();
        let sa: Vec<[Option<usize>; 2]> =
            (0..n).map(|k| [0, 1].map(|i| slack(self.actuator_violation(it, k, i)))).collect();

        // Objective ½ δᵀPδ + cᵀδ: Σ Δt ‖τ̄ + δτ‖² + μ Σ s (constant Σ Δt ‖τ̄‖² left out).
        let mut c = vec![0.0; nvar];
        for k in 0..n {
            for i in 0..2 {
                c[ti(k, i)] = 2.0 * dt * it.tau[k][i];
            }
        }
        for col in sf.iter().chain(&sa).flatten().flatten() {
            c[*col] = mu;
        }
        let diag: Vec<usize> = (0..n).flat_map(|k| [ti(k, 0), ti(k, 1)]).collect();
        let p = CscMatrix::new_from_triplets(nvar, nvar, diag.clone(), diag, vec![2.0 * dt; ntau]);

        let (mut ar, mut ac, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut row = 0usize;
        let mut put = |cols: &[(usize, f64)], slack: Option<(usize, f64)>, rhs: f64, b: &mut Vec<f64>| {
            for &(col, v) in cols.iter().chain(slack.as_ref()) {
                if v != 0.0 {
                    ar.push(row);
                    ac.push(col);
                    av.push(v);
                }
            }
            b.push(rhs);
            row += 1;
        };
        // Equalities: δx_0 = 0, δx_{k+1} = A δx_k + B δτ_k (the iterate is exact, so no residual).
        for j in 0..4 {
            put(&[(xi(0, j), 1.0)], None, 0.0, &mut b);
        }
        for (k, l) in lin.iter().enumerate() {
            for j in 0..4 {
                let w = row_scale(j, dt);
                let mut cols = vec![(xi(k + 1, j), w)];
                cols.extend((0..4).map(|m| (xi(k, m), -w * l.a[(j, m)])));
                cols.extend((0..2).map(|i| (ti(k, i), -w * l.b[(j, i)])));
                put(&cols, None, 0.0, &mut b);
            }
        }
        let n_eq = b.len();
        // Inequalities A δ ≤ b: funnel, trust region, actuator limits, s ≥ 0. Each limit is the
        // true one widened by the dead band, then backed off (see `backed_off`).
        let band = self.deadband;
        for k in 1..=n {
            for i in 0..2 {
                let e = it.x[k][i] - self.qd[i][k];
                let (fu, fl) = (1.0 / self.inv_upper[i][k], 1.0 / self.inv_lower[i][k]);
                let upper = backed_off(self.upper[i][k] + band * fu, fu, e);
                let lower = backed_off(self.lower[i][k] + band * fl, fl, -e);
                let s = sf[k - 1][i];
                put(&[(xi(k, i), 1.0)], s.map(|c| (c, -fu)), upper - e, &mut b);
                put(&[(xi(k, i), -1.0)], s.map(|c| (c, -fl)), lower + e, &mut b);
            }
            for j in 0..4 {
                let r = rho * if j < 2 { 1.0 } else { VELOCITY_SCALE };
                put(&[(xi(k, j), 1.0)], None, r, &mut b);
                put(&[(xi(k, j), -1.0)], None, r, &mut b);
            }
        }
        for k in 0..n {
            for i in 0..2 {
                put(&[(ti(k, i), 1.0)], None, TORQUE_SCALE * rho, &mut b);
                put(&[(ti(k, i), -1.0)], None, TORQUE_SCALE * rho, &mut b);
                let tau = it.tau[k][i];
                let size = self.limit.size(i);
                let s = sa[k][i].map(|c| (c, -size));
                match &self.limit {
                    Limit::Torque(l) if l[i].is_finite() => {
                        let l = l[i] + band * size;
                        put(&[(ti(k, i), 1.0)], s, backed_off(l, size, tau) - tau, &mut b);
                        put(&[(ti(k, i), -1.0)], s, backed_off(l, size, -tau) + tau, &mut b);
                    }
                    Limit::Torque(_) => {}
                    Limit::Motor { limit, b_e } => {
                        let l = limit[i] + band * size;
                        for j in [k, k + 1] {
                            let u = tau + b_e[i] * it.x[j][2 + i];
                            let (col_t, col_v) = (ti(k, i), xi(j, 2 + i));
                            put(&[(col_t, 1.0), (col_v, b_e[i])], s, backed_off(l, size, u) - u, &mut b);
                            put(&[(col_t, -1.0), (col_v, -b_e[i])], s, backed_off(l, size, -u) + u, &mut b);
                        }
                    }
                }
            }
        }
        for col in sf.iter().chain(&sa).flatten().flatten() {
            put(&[(*col, -1.0)], None, 0.0, &mut b);
        }
        let a = CscMatrix::new_from_triplets(row, nvar, ar, ac, av);
        let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(n_eq), NonnegativeConeT(row - n_eq)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(200)
            // The ratio test needs the model merit to ~1e-6 of J; clarabel's defaults (1e-8)
            // spend several more interior-point iterations than that needs.
            .tol_gap_abs(1e-7)
            .tol_gap_rel(1e-7)
            .tol_feas(1e-7)
            .build()
            .map_err(|e| TunerError::Optimiser(format!("clarabel settings: {e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &c, &a, &b, &cones, settings)
            .map_err(|e| TunerError::Optimiser(format!("clarabel setup: {e:?}")))?;
        solver.solve();
        let sol = &solver.solution;
        // δ = 0 with the current violations as slacks is always feasible, so the QP cannot be
        // infeasible; when clarabel stalls on a badly scaled one (huge violations), its last
        // iterate is still a candidate step, judged by the ratio test like any other, but it
        // cannot signal convergence.
        let solved = match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => true,
            SolverStatus::InsufficientProgress | SolverStatus::MaxIterations | SolverStatus::NumericalError => false,
            s => return Err(TunerError::Optimiser(format!("clarabel stopped with status {s:?}"))),
        };
        if !sol.x.iter().all(|v| v.is_finite()) {
            return Err(TunerError::Optimiser(format!(
                "clarabel returned a non-finite step (status {:?})",
                sol.status
            )));
        }
        let d = &sol.x;
        let mut plan = it.clone();
        for k in 1..=n {
            for j in 0..4 {
                plan.x[k][j] += d[xi(k, j)];
            }
        }
        for k in 0..n {
            for i in 0..2 {
                plan.tau[k][i] += d[ti(k, i)];
            }
        }
        let slack: f64 = sf.iter().chain(&sa).flatten().flatten().map(|&col| d[col]).sum();
        Ok(Step { model: self.cost(&plan) + mu * slack, plan, qp_iterations: sol.iterations, solved })
    }

    fn finish(&self, it: &Iterate, status: MinTorqueStatus, iterations: Vec<Iteration>, started: Instant) -> MinTorque {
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

/// Friction smoothing ε (rad/s) of the first continuation stage: tanh(q̇/ε) is gentle enough
/// there that the linear model holds over large steps.
const FIRST_SMOOTHING: f64 = 0.3;
/// ε shrinks by this factor from stage to stage until it reaches the plant's own.
const SMOOTHING_STEP: f64 = 3.0;

/// The continuation schedule: ε_plant · 3^j down to ε_plant, starting at or above
/// [`FIRST_SMOOTHING`] (just ε_plant when it is already that smooth).
fn smoothing_schedule(eps: f64) -> Vec<f64> {
    let mut stages = vec![eps];
    while *stages.last().unwrap() * SMOOTHING_STEP <= FIRST_SMOOTHING * 1.0001 {
        stages.push(stages.last().unwrap() * SMOOTHING_STEP);
    }
    stages.reverse();
    stages
}

/// The SCP state carried from stage to stage.
struct Scp<'a> {
    settings: &'a MinTorqueSettings,
    mu: f64,
    /// The trust radius a stage ended with, the next one's start.
    radius: Option<f64>,
    iterations: Vec<Iteration>,
}

impl Scp<'_> {
    /// Iterate on one stage from the plan `guess` until `tol` or the remaining budget; returns
    /// the last exact iterate and how the stage ended.
    ///
    /// An intermediate stage (`last == false`) only prepares the next one: it stops at `tol`, at
    /// a stall or after `max_iterations / 8` iterations, whatever its violation.
    fn stage(
        &mut self,
        problem: &Transcription,
        guess: &Iterate,
        smoothing: f64,
        last: bool,
    ) -> Result<(Iterate, MinTorqueStatus), TunerError> {
        let tol = self.settings.tol;
        let budget = if last {
            self.settings.max_iterations
        } else {
            (self.iterations.len() + self.settings.max_iterations / 8).min(self.settings.max_iterations)
        };
        let settings = self.settings;
        let gains = problem.lqr_gains(&problem.linearise(guess))?;
        let mut it = problem
            .rollout(guess, &gains)
            .ok_or_else(|| TunerError::Optimiser("the closed-loop rollout of the first plan diverged".into()))?;
        let mut rho = self.radius.unwrap_or(settings.trust_radius);
        let max_radius = 100.0 * settings.trust_radius;
        let (mut j, mut violation) = problem.merit(&it, self.mu);
        let mut lin = problem.linearise(&it);
        let mut gains = problem.lqr_gains(&lin)?;
        while self.iterations.len() < budget {
            let mu = self.mu;
            let t0 = Instant::now();
            let Step { plan, model, qp_iterations, solved } = problem.subproblem(&it, &lin, rho, mu)?;
            let qp_seconds = t0.elapsed().as_secs_f64();
            let trial = problem.rollout(&plan, &gains);
            let (jt, vt) = trial.as_ref().map_or((f64::INFINITY, f64::INFINITY), |t| problem.merit(t, mu));
            let predicted = j - model;
            let actual = j - jt;
            let ratio = if predicted > 0.0 { actual / predicted } else { f64::NAN };
            let accepted = predicted > 0.0 && ratio > settings.accept_ratio;
            let mut record = Iteration {
                smoothing,
                penalty: mu,
                trust_radius: rho,
                merit: j,
                trial_merit: jt,
                trial_cost: trial.as_ref().map_or(f64::INFINITY, |t| problem.cost(t)),
                trial_violation: vt,
                predicted,
                actual,
                ratio,
                accepted,
                qp_iterations,
                seconds: 0.0,
                qp_seconds,
            };
            let converged = solved && predicted <= tol * j.abs();
            let radius = rho;
            rho = if !accepted || ratio < 0.25 {
                0.5 * rho
            } else if ratio > 0.75 {
                (2.0 * rho).min(max_radius)
            } else {
                rho
            };
            if let (true, Some(t)) = (accepted, trial) {
                it = t;
                (j, violation) = (jt, vt);
                lin = problem.linearise(&it);
                gains = problem.lqr_gains(&lin)?;
            }
            record.seconds = t0.elapsed().as_secs_f64();
            if settings.verbose {
                eprintln!(
                    "bound {:>3}: ε {:.3} μ {:.0e} ρ {:.2e} J {:.6} → {:.6} (viol {:.2e}) pred {:.2e} ratio {:>7.3} {} qp {} it {:.3} s",
                    self.iterations.len(),
                    smoothing,
                    mu,
                    radius,
                    record.merit,
                    jt,
                    vt,
                    predicted,
                    ratio,
                    if accepted { "acc" } else { "rej" },
                    qp_iterations,
                    record.seconds
                );
            }
            self.iterations.push(record);
            let stalled = radius < settings.min_trust_radius;
            if converged || stalled {
                if violation <= settings.violation_tol || !last {
                    self.radius = Some((2.0 * rho).clamp(1e-3 * settings.trust_radius, settings.trust_radius));
                    return Ok((it, if converged { MinTorqueStatus::Converged } else { MinTorqueStatus::Stalled }));
                }
                if self.mu >= settings.max_penalty {
                    return Err(TunerError::Infeasible(format!(
                        "the constraint violation stays at {violation:.3e} (fraction of the funnel or limit) with \
                         the largest penalty μ = {mu:e}: no trajectory keeps the error inside the funnel (margin {}) \
                         within the actuator limits (a local certificate from SCP, not a proof)",
                        settings.margin
                    )));
                }
                self.mu = (10.0 * self.mu).min(settings.max_penalty);
                rho = (4.0 * rho).min(settings.trust_radius);
                (j, violation) = problem.merit(&it, self.mu);
            }
        }
        if last && violation > settings.violation_tol {
            return Err(TunerError::Optimiser(format!(
                "{} SCP iterations without removing the constraint violation ({violation:.3e} > {:e}); raise \
                 max_iterations",
                self.iterations.len(),
                settings.violation_tol
            )));
        }
        self.radius = Some((2.0 * rho).clamp(1e-3 * settings.trust_radius, settings.trust_radius));
        Ok((it, MinTorqueStatus::MaxIterations))
    }
}

/// Check `settings` against the scenario `cfg` (grid, ranges) without solving: usage errors
/// only, so that a tuning run fails before it starts rather than after.
pub fn check(cfg: &Config, settings: &MinTorqueSettings) -> Result<(), TunerError> {
    match Transcription::new(cfg, settings) {
        Err(e @ TunerError::InvalidField { .. }) => Err(e),
        _ => Ok(()),
    }
}

/// Solve the minimum-∫‖τ‖² problem on the scenario `cfg` (its actual plant, known disturbance,
/// reference, spec funnel, initial state and actuator limits; its controller is ignored).
///
/// The smoothed Coulomb friction tanh(q̇/ε) is what makes the problem hard: where a joint
/// creeps at |q̇| ≈ ε the linear model holds only over tiny steps. The solve therefore runs a
/// continuation in ε (`smoothing_schedule`: 0.27, 0.09, 0.03, 0.01 rad/s for the Scorbot),
/// each stage starting from the last one's trajectory; only the last stage, on the true plant,
/// is reported. Intermediate stages stop at 10 × `tol`.
///
/// `warm_start`: a logged rollout of `cfg` (e.g. the tuned controller's, `sim.log_period > 0`)
/// or `None` for a guess built from the reference; either is only the plan of the first
/// closed-loop rollout. Errors: [`TunerError::InvalidField`] for bad settings,
/// [`TunerError::Infeasible`] when the initial error is outside the funnel with margin or the
/// constraint violation cannot be removed with the largest penalty; [`TunerError::Optimiser`]
/// for numerical failures.
pub fn minimum_torque(
    cfg: &Config,
    warm_start: Option<&Trajectory>,
    settings: &MinTorqueSettings,
) -> Result<MinTorque, TunerError> {
    let started = Instant::now();
    let problem = Transcription::new(cfg, settings)?;
    let mut plan = match warm_start {
        Some(tr) => problem.rollout_guess(tr),
        None => problem.reference_guess(),
    };
    let mut solver = Scp { settings, mu: settings.penalty, radius: None, iterations: Vec::new() };
    let schedule = smoothing_schedule(cfg.plant.coulomb_smoothing);
    let mut previous: Option<Transcription> = None;
    for (s, &eps) in schedule.iter().enumerate() {
        let last = s + 1 == schedule.len();
        let mut smooth = cfg.clone();
        smooth.plant.coulomb_smoothing = eps;
        let stage = Transcription::new(&smooth, settings)?;
        if let Some(p) = &previous {
            stage.adopt_friction(&mut plan, p);
        }
        let (it, status) = solver.stage(&stage, &plan, eps, last)?;
        if last {
            return Ok(problem.finish(&it, status, solver.iterations, started));
        }
        plan = it;
        previous = Some(stage);
    }
    unreachable!("the schedule ends with the plant's own smoothing")
}

impl Transcription {
    /// Carry a plan made for `from`'s friction over to this one: the same motion needs the
    /// torque plus the change of friction torque along it (Simpson's rule over each interval,
    /// the velocity taken linear), so the first rollout of a stage starts close to its plan.
    fn adopt_friction(&self, plan: &mut Iterate, from: &Transcription) {
        let change = |dq: Vector2<f64>| self.model.plant.friction(dq) - from.model.plant.friction(dq);
        for k in 0..self.n {
            let (a, b) = (Vector2::new(plan.x[k][2], plan.x[k][3]), Vector2::new(plan.x[k + 1][2], plan.x[k + 1][3]));
            let d = (change(a) + 4.0 * change(0.5 * (a + b)) + change(b)) / 6.0;
            plan.tau[k][0] += d[0];
            plan.tau[k][1] += d[1];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_continuation_starts_smooth_and_ends_at_the_plants_smoothing() {
        let s = smoothing_schedule(0.01);
        assert_eq!(s.len(), 4, "{s:?}");
        assert!((s[0] - 0.27).abs() < 1e-12 && (s[3] - 0.01).abs() < 1e-15, "{s:?}");
        assert!(s.windows(2).all(|w| (w[0] / w[1] - SMOOTHING_STEP).abs() < 1e-9), "{s:?}");
        assert_eq!(smoothing_schedule(0.5), vec![0.5], "an already smooth plant needs no continuation");
    }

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

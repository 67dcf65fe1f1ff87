//! The minimum-torque benchmark: the least ∫‖τ‖²dt that *any* controller could spend on one
//! scenario (of the 2-link arm, or of any serial arm: [`Scenario`]) while keeping the tracking
//! error inside the spec funnel with margin m,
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
//! - **Joints.** Everything below is written once for J joint slots (`transcription.rs`): the
//!   2-link arm's problem has two; an arm's has the chain's [`MAX_JOINTS`](funnelbot_env::chain::MAX_JOINTS),
//!   of which its n are used (the rest have no row and stay zero). On an arm, Φ_k is
//!   [`ArmSim::open_loop_period`] over each period (a tick of the arm's loop without feedback,
//!   with an exact sensor), and the torque a DC motor applies drifts from the command within a
//!   period by B_e (q̇(t_s) − q̇(t)): the cost counts the command, a replay
//!   ([`MinTorque::replay_arm`]) gives the torque at the joints.
//! - **Transcription.** States x_k at the grid t_k = k Δt, torques τ_k held (zero-order hold) on
//!   [t_k, t_{k+1}). Φ_k is the env's own sampled integrator over that interval: in `sampled`
//!   mode, Δt / T_s controller periods, each with `sim.substeps` RK4 steps of the true plant
//!   M q̈ + C q̇ + G + F_f + F_d(t) = τ, the known disturbance evaluated at the same instants, and
//!   for the DC motor the voltage V = (τ_k + B_e q̇(t_s))/k_τ held over each period (so the joint
//!   feels τ_k + B_e (q̇(t_s) − q̇(t)), exactly what the `open_loop` controller does). In
//!   `continuous` mode Φ_k is RK4 with steps ≤ 1 ms and the torque held exactly.
//! - **Convex subproblem**, a QP in the deviations (δx, δτ) from the current iterate: Σ Δt ‖τ + δτ‖² + μ Σ s subject to the dynamics linearised by central finite
//!   differences of Φ_k (hard equality rows), δx_0 = 0, the funnel and actuator limits as linear
//!   rows, and a trust region |δq| ≤ ρ, |δq̇| ≤ 10ρ /s, |δτ| ≤ 50ρ N·m/rad. Each limit row aims
//!   0.1 % of the limit inside it (a back-off for the rollout's second-order error, see below)
//!   but never inward of where the iterate already is, and carries a slack s ≥ 0 only where the
//!   iterate violates it, so δ = 0 is always feasible and the QP's value at δ = 0 is J.
//!   An optimal-control QP: a primal-dual interior-point method whose Newton systems a Riccati
//!   recursion solves in O(N) (`ocp.rs`, by hand: no Rust library solves such QPs) solves it;
//!   should it not converge, clarabel solves the same QP as a general sparse one.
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

use funnelbot_env::arm::{ArmConfig, ArmRollout, ArmSim, ArmTrajectory};
use funnelbot_env::chain::JointVector;
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::{Config, Trajectory};
use serde::{Deserialize, Serialize};

mod error;
mod model;
mod ocp;
mod scp;
mod transcription;

pub use error::MinTorqueError;
use scp::{Scp, smoothing_schedule};
use transcription::{ArmProblem, Logged, Transcription, TwoLinkProblem};

/// The most SCP iterations a solve may be given (the default problem converges in about 50).
pub const MAX_ITERATIONS: usize = 10_000;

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
    /// Least initial ℓ1 penalty μ on constraint violations (N²·m²·s per unit of violation:
    /// funnel violations in units of the funnel side F, actuator ones in units of the limit);
    /// the solve starts at the larger of this and the first plan's ∫‖τ‖²dt / T (× 1 s).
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
    pub fn validate(&self) -> Result<(), MinTorqueError> {
        let bad = |name: &str, v: f64, range: &str| Err(MinTorqueError::invalid(format!("benchmark.{name}"), v, range));
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return bad("dt", self.dt, "> 0 (s)");
        }
        if !(self.margin >= 0.0 && self.margin < 1.0) {
            return bad("margin", self.margin, "0 ≤ margin < 1");
        }
        if !(1..=MAX_ITERATIONS).contains(&self.max_iterations) {
            return bad("max_iterations", self.max_iterations as f64, "1..=10000");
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
    /// Interior-point iterations of the QP solver.
    pub qp_iterations: u32,
    /// Wall time of the whole iteration: linearisation, LQR, QP and rollout (s).
    pub seconds: f64,
    /// Of which in the QP solver (s).
    pub qp_seconds: f64,
}

/// The minimum-torque trajectory: grid `t` (N + 1 points), states at the grid points, torque
/// `tau[i][k]` held on [t_k, t_{k+1}) (N values); every per-joint field has one entry per joint.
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
    pub q: Vec<Vec<f64>>,
    /// Joint velocities (rad/s).
    pub dq: Vec<Vec<f64>>,
    /// Tracking error q − q_d (rad).
    pub e: Vec<Vec<f64>>,
    /// Spec funnel sides F_p, F_n at the grid points (rad, both positive widths).
    pub bound_upper: Vec<Vec<f64>>,
    pub bound_lower: Vec<Vec<f64>>,
    /// Torques (N·m), zero-order hold.
    pub tau: Vec<Vec<f64>>,
    /// Largest remaining constraint violation (≤ `violation_tol`; see [`MinTorqueSettings::penalty`]).
    pub violation: f64,
    /// max_k |e_i,k| / F_i(t_k) over k ≥ 1 (≤ 1 − m + `violation_tol`).
    pub max_error_ratio: f64,
    pub iterations: Vec<Iteration>,
    /// Wall time of the whole solve (s).
    pub solve_seconds: f64,
    /// Of which in the QP solver (s).
    pub qp_seconds: f64,
}

impl MinTorque {
    /// Accepted SCP steps.
    pub fn accepted(&self) -> usize {
        self.iterations.iter().filter(|i| i.accepted).count()
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.tau.len()
    }

    /// `cfg` (a 2-link scenario) with its controller replaced by the open-loop replay of τ*
    /// (the `open_loop` controller's torque table, rows t, τ1, τ2). Refused for a benchmark of
    /// another joint count.
    pub fn replay_config(&self, cfg: &Config) -> Result<Config, MinTorqueError> {
        if self.joints() != 2 {
            return Err(MinTorqueError::invalid(
                "benchmark joints",
                self.joints(),
                "2 (the 2-link arm's replay; replay an arm's benchmark with `replay_arm`)",
            ));
        }
        let samples = (0..self.tau[0].len()).map(|k| [self.t[k], self.tau[0][k], self.tau[1][k]]).collect();
        let mut c = cfg.clone();
        c.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples };
        Ok(c)
    }

    /// Replay τ* through the arm scenario `cfg`'s own loop, open loop (each tick
    /// `ArmSim::tick_with(τ_k, false)`: the command τ_k alone, through the actuators); the
    /// rollout it gives (logged if `cfg` logs). Refused for a benchmark of another joint count
    /// or grid.
    pub fn replay_arm(&self, cfg: &ArmConfig) -> Result<ArmRollout, MinTorqueError> {
        let mut sim = ArmSim::new(cfg)?;
        let samples = (self.dt / sim.period()).round() as usize;
        if sim.n_joints() != self.joints() || samples == 0 {
            return Err(MinTorqueError::invalid(
                "arm",
                format!("{} joints at T_s = {} s", sim.n_joints(), sim.period()),
                format!("the benchmark's {} joints and a sample period dividing Δt = {} s", self.joints(), self.dt),
            ));
        }
        let mut tick = 0;
        loop {
            let k = (tick / samples).min(self.tau[0].len().saturating_sub(1));
            let tau = JointVector::from_fn(|i, _| self.tau.get(i).map_or(0.0, |t| t[k]));
            if !sim.tick_with(&tau, false) {
                break;
            }
            tick += 1;
        }
        Ok(sim.finish())
    }

    /// τ* as CSV `t,tau1,…,taun` (for the 2-link arm, the `open_loop` controller's
    /// torque-table format).
    pub fn torque_csv(&self) -> String {
        let mut s = csv_header(&["tau"], self.joints());
        for k in 0..self.tau.first().map_or(0, Vec::len) {
            let row: Vec<String> =
                std::iter::once(self.t[k]).chain(self.tau.iter().map(|t| t[k])).map(|v| v.to_string()).collect();
            s.push_str(&row.join(","));
            s.push('\n');
        }
        s
    }

    /// The planned states as CSV `t,q1,…,qn,dq1,…,dqn,e1,…,en,bound_upper1,…,bound_lower1,…`
    /// (SI units).
    pub fn state_csv(&self) -> String {
        // Column names as in the trajectory CSV (`funnelbot_env::JOINT_COLUMNS`); before, `Fp`/`Fn`.
        let mut s = csv_header(&["q", "dq", "e", "bound_upper", "bound_lower"], self.joints());
        let signals = [&self.q, &self.dq, &self.e, &self.bound_upper, &self.bound_lower];
        for k in 0..self.t.len() {
            let row: Vec<String> = std::iter::once(self.t[k])
                .chain(signals.iter().flat_map(|s| s.iter().map(move |joint| joint[k])))
                .map(|v| v.to_string())
                .collect();
            s.push_str(&row.join(","));
            s.push('\n');
        }
        s
    }
}

/// `t,name1,…,namen,…` for each name in turn.
fn csv_header(names: &[&str], joints: usize) -> String {
    let mut columns = vec!["t".to_string()];
    for name in names {
        columns.extend((1..=joints).map(|i| format!("{name}{i}")));
    }
    columns.join(",") + "\n"
}

/// Gap of a rollout to the benchmark: (rollout − bound) / bound, with both costs ∫‖τ‖²dt over
/// the same horizon. 0 means the rollout spends the benchmark's torque; 1.0 means twice as
/// much. A negative gap is possible (the benchmark is a local optimum on a grid) and worth a look.
pub fn gap(bound: &MinTorque, rollout_cost: f64) -> f64 {
    (rollout_cost - bound.cost) / bound.cost
}

/// A scenario the benchmark solves: the 2-link arm ([`Config`]) or any serial arm
/// ([`ArmConfig`], its n joints in the chain's joint slots).
pub trait Scenario: sealed::Sealed {
    /// A logged rollout of the scenario (a warm start).
    type Log;
}

impl Scenario for Config {
    type Log = Trajectory;
}

impl Scenario for ArmConfig {
    type Log = ArmTrajectory;
}

mod sealed {
    use super::*;

    /// What [`Scenario`] asks of a scenario, out of the public API.
    pub trait Sealed {
        fn check(&self, settings: &MinTorqueSettings) -> Result<(), MinTorqueError>;
        fn solve(
            &self,
            warm_start: Option<&<Self as Scenario>::Log>,
            settings: &MinTorqueSettings,
        ) -> Result<MinTorque, MinTorqueError>
        where
            Self: Scenario;
    }

    impl Sealed for Config {
        fn check(&self, settings: &MinTorqueSettings) -> Result<(), MinTorqueError> {
            TwoLinkProblem::two_link(self, settings).map(|_| ())
        }

        fn solve(
            &self,
            warm_start: Option<&Trajectory>,
            settings: &MinTorqueSettings,
        ) -> Result<MinTorque, MinTorqueError> {
            let stage = |eps: f64| {
                let mut smooth = self.clone();
                smooth.plant.coulomb_smoothing = eps;
                TwoLinkProblem::two_link(&smooth, settings)
            };
            let problem = TwoLinkProblem::two_link(self, settings)?;
            continuation(&problem, warm_start.map(Logged::two_link), self.plant.coulomb_smoothing, stage, settings)
        }
    }

    impl Sealed for ArmConfig {
        fn check(&self, settings: &MinTorqueSettings) -> Result<(), MinTorqueError> {
            ArmProblem::arm(self, settings).map(|_| ())
        }

        fn solve(
            &self,
            warm_start: Option<&ArmTrajectory>,
            settings: &MinTorqueSettings,
        ) -> Result<MinTorque, MinTorqueError> {
            let chain = self.chain_config()?;
            let stage = |eps: f64| {
                let mut smooth = self.clone();
                (smooth.arm, smooth.chain) = (None, Some(chain.clone()));
                if let Some(c) = smooth.chain.as_mut() {
                    c.coulomb_smoothing = eps;
                }
                ArmProblem::arm(&smooth, settings)
            };
            let problem = ArmProblem::arm(self, settings)?;
            continuation(&problem, warm_start.map(Logged::arm), chain.coulomb_smoothing, stage, settings)
        }
    }
}

/// Check `settings` against the scenario `cfg` (grid, ranges) without solving: usage errors
/// only, so that a tuning run fails before it starts rather than after.
pub fn check<S: Scenario>(cfg: &S, settings: &MinTorqueSettings) -> Result<(), MinTorqueError> {
    match cfg.check(settings) {
        Err(e @ MinTorqueError::InvalidField { .. }) => Err(e),
        _ => Ok(()),
    }
}

/// Solve the minimum-∫‖τ‖² problem on the scenario `cfg`, a 2-link [`Config`] or an
/// [`ArmConfig`] (its actual plant, known disturbance, reference, spec funnel, initial state and
/// actuator limits; its controller is ignored).
///
/// The smoothed Coulomb friction tanh(q̇/ε) is what makes the problem hard: where a joint
/// creeps at |q̇| ≈ ε the linear model holds only over tiny steps. The solve therefore runs a
/// continuation in ε (`smoothing_schedule`: 0.27, 0.09, 0.03, 0.01 rad/s for the Scorbot),
/// each stage starting from the last one's trajectory; only the last stage, on the true plant,
/// is reported. An intermediate stage stops at `tol`, at a stall or after `max_iterations / 8`
/// iterations.
///
/// `warm_start`: a logged rollout of `cfg` (e.g. the tuned controller's, `sim.log_period > 0`;
/// a [`Trajectory`] or an [`ArmTrajectory`])
/// or `None` for a guess built from the reference; either is only the plan of the first
/// closed-loop rollout. Errors: [`MinTorqueError::InvalidField`] for bad settings,
/// [`MinTorqueError::Infeasible`] when the initial error is outside the funnel with margin or the
/// constraint violation cannot be removed with the largest penalty; [`MinTorqueError::Optimiser`]
/// for numerical failures.
pub fn minimum_torque<S: Scenario>(
    cfg: &S,
    warm_start: Option<&S::Log>,
    settings: &MinTorqueSettings,
) -> Result<MinTorque, MinTorqueError> {
    cfg.solve(warm_start, settings)
}

/// The continuation in ε from `problem` (the plant's own smoothing `eps`), each stage's
/// transcription made by `stage(ε)`.
fn continuation<const J: usize, const X: usize, const Z: usize>(
    problem: &Transcription<J, X, Z>,
    warm_start: Option<Logged>,
    eps: f64,
    stage: impl Fn(f64) -> Result<Transcription<J, X, Z>, MinTorqueError>,
    settings: &MinTorqueSettings,
) -> Result<MinTorque, MinTorqueError> {
    let started = Instant::now();
    let mut plan = match &warm_start {
        Some(tr) => problem.rollout_guess(tr),
        None => problem.reference_guess(),
    };
    // The ℓ1 penalty is exact once it exceeds the funnel rows' multipliers, which grow with the
    // torque the arm needs: start at least at the plan's mean ‖τ‖² (per second of violation), so
    // that a heavy arm (the PUMA's ~50 N·m) does not trade the funnel for torque at the 2-link
    // arm's μ = 10 until the iteration budget runs out.
    let mu = settings.penalty.max(problem.cost(&plan) / problem.duration());
    let rms = (problem.cost(&plan) / problem.duration()).sqrt();
    let mut solver = Scp { settings, mu, radius: None, iterations: Vec::new() };
    let schedule = smoothing_schedule(eps);
    let mut previous: Option<Transcription<J, X, Z>> = None;
    for (s, &eps) in schedule.iter().enumerate() {
        let last = s + 1 == schedule.len();
        let stage = stage(eps)?.with_torque_scale(rms);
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

//! The transcription of the minimum-torque problem on its grid: the scenario's targets (the
//! reference, the funnel with margin, the initial state), the actuator limits as rows, the merit,
//! the linearisation of the interval map ([`Dynamics`]), the LQR feedback of the closed-loop
//! rollout and the convex subproblem (a QP for the Riccati method, or for clarabel). The method is
//! stated in the parent module's docs.
//!
//! Generic over the joint slots J, the states X = 2J and the stage vector Z = 3J (const
//! generics, so that the 2-link problem, J = 2, is compiled as it was written for two joints);
//! an arm's problem has J = [`MAX_JOINTS`] slots of which its n joints are used, every row and
//! every finite difference on those n only.
//!
//! Why one file: the map, its linearisation and the subproblem's rows are built from the same
//! grid indices; apart, an index convention would live in two places.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT, ZeroConeT,
};
use funnelbot_env::actuator::{Actuator, ActuatorConfig};
use funnelbot_env::arm::{ArmConfig, ArmSim, ArmTrajectory};
use funnelbot_env::chain::{JointVector, MAX_JOINTS};
use funnelbot_env::disturbance::Disturbance;
use funnelbot_env::funnel::Funnel;
use funnelbot_env::plant::Plant;
use funnelbot_env::reference::Reference;
use funnelbot_env::{Config, Mode, Trajectory};
use nalgebra::{SMatrix, SVector, Vector2};
use rayon::prelude::*;

use super::model::{ArmModel, Dynamics, TwoLinkModel};
use super::ocp::{Ocp, Row, Solution, Tolerances};
use super::{Iteration, MinTorque, MinTorqueSettings, MinTorqueStatus};
use crate::MinTorqueError;

/// Actuator limits as linear rows, per joint: `Ideal` bounds τ (infinite entries mean no row),
/// `Motor` bounds τ + B_e q̇.
pub(super) enum Limit {
    Torque(Vec<f64>),
    Motor { limit: Vec<f64>, b_e: Vec<f64> },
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

/// Trust radius of the velocities and torques per radian of ρ (1/s, N·m/rad); the torques' is at
/// least the first plan's RMS torque per radian ([`Transcription::with_torque_scale`]), so that a
/// heavy or stiff arm, whose torques are hundreds of N·m, can move them as fast as the Scorbot
/// moves its few.
pub(super) const VELOCITY_SCALE: f64 = 10.0;
pub(super) const TORQUE_SCALE: f64 = 50.0;

/// The QP aims at the funnel and actuator limits backed off by this fraction of their size, so
/// that the rollout's O(δ²) departures from the plan land inside the true limits (the merit
/// charges only those): without it every step that touches the funnel is charged for the
/// rollout's second-order error and the trust region shrinks to nothing (the Maratos effect).
pub(super) const BACKOFF: f64 = 1e-3;

/// LQR weights of the rollout feedback on the angles and on the velocities: 0.1 mrad, 10 mrad/s
/// and 1 N·m cost the same. The ratio of the angle to the velocity weight places the slowest
/// closed-loop pole near −100 /s (with the angle weight alone large, cheap-control LQR puts it
/// at the zero −√(q_q/q_v)).
pub(super) const LQR_ANGLE_WEIGHT: f64 = 1e8;
pub(super) const LQR_VELOCITY_WEIGHT: f64 = 1e4;

/// An SCP iterate (dynamically exact once it came out of a rollout): states (q, q̇) at the grid
/// points, torques held on the intervals.
#[derive(Clone)]
pub(super) struct Iterate<const J: usize, const X: usize> {
    pub(super) x: Vec<[f64; X]>,
    pub(super) tau: Vec<[f64; J]>,
}

/// A solved convex subproblem.
pub(super) struct Step<const J: usize, const X: usize> {
    /// The plan (x + δx, τ + δτ).
    pub(super) plan: Iterate<J, X>,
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
pub(super) struct Linear<const J: usize, const X: usize> {
    a: SMatrix<f64, X, X>,
    b: SMatrix<f64, X, J>,
}

/// The rollout's feedback gains of one interval: δτ = −K δx.
pub(super) type Gain<const J: usize, const X: usize> = SMatrix<f64, J, X>;

/// Dynamics rows scaled to rad/s (position rows, the first J, divided by Δt), for the QP's
/// conditioning.
pub(super) fn row_scale<const J: usize>(j: usize, dt: f64) -> f64 {
    if j < J { 1.0 / dt } else { 1.0 }
}

/// The bound a QP row aims at: `limit` backed off by [`BACKOFF`] × `size`, but never inward of
/// the current value `v` while `v` is within `limit`, so that δ = 0 stays feasible with the
/// slack equal to the merit's violation (the QP's model merit equals J at δ = 0).
pub(super) fn backed_off(limit: f64, size: f64, v: f64) -> f64 {
    (limit - BACKOFF * size).max(v.min(limit))
}

/// The whole problem on its grid, for a scenario of `joints` joints in J slots.
pub(super) struct Transcription<const J: usize, const X: usize, const Z: usize> {
    model: Box<dyn Dynamics<J, X>>,
    /// Joints used (the slots past them stay zero).
    joints: usize,
    n: usize,
    dt: f64,
    t: Vec<f64>,
    /// Per joint, at the grid points.
    qd: Vec<Vec<f64>>,
    dqd: Vec<Vec<f64>>,
    /// (1 − m) F_p, (1 − m) F_n at the grid points.
    upper: Vec<Vec<f64>>,
    lower: Vec<Vec<f64>>,
    /// 1 / F_p, 1 / F_n: violations are measured in units of the funnel side.
    inv_upper: Vec<Vec<f64>>,
    inv_lower: Vec<Vec<f64>>,
    /// Violations up to this (half the tolerance) are free in the merit: the rollout's
    /// second-order departures from the plan are of that size, and charging them stalls the
    /// trust region (the Maratos effect).
    deadband: f64,
    x0: [f64; X],
    limit: Limit,
    margin: f64,
    /// The torques' trust radius per radian of ρ (N·m/rad), at least [`TORQUE_SCALE`].
    torque_scale: f64,
}

/// The 2-link problem.
pub(super) type TwoLinkProblem = Transcription<2, 4, 6>;
/// An arm's problem, in [`MAX_JOINTS`] slots.
pub(super) type ArmProblem = Transcription<MAX_JOINTS, { 2 * MAX_JOINTS }, { 3 * MAX_JOINTS }>;

/// The most RK4 steps of one SCP iteration: a closed-loop rollout and the 6n integrations of every
/// interval for the Jacobians (the 2-link default problem's: 13 × 2 × 10⁴; a rollout of 10⁸ steps
/// on the 2-link arm).
const MAX_ITERATION_STEPS: f64 = 1.3e9;

/// The grid: `n` intervals of `samples` controller periods of length `period`, each of
/// `substeps` RK4 steps.
struct Grid {
    n: usize,
    samples: usize,
    period: f64,
    substeps: usize,
}

impl Grid {
    /// The grid of step `dt` over `duration`: in sampled mode (`sample_period` given) a whole
    /// number of controller periods per interval; in continuous mode steps ≤ 1 ms.
    fn new(
        duration: f64,
        dt: f64,
        sample_period: Option<f64>,
        substeps: usize,
        joints: usize,
    ) -> Result<Self, MinTorqueError> {
        let (samples, period, substeps) = match sample_period {
            Some(ts) => {
                let ns = (dt / ts).round();
                if ns < 1.0 || (ns * ts - dt).abs() > 1e-9 * dt {
                    return Err(MinTorqueError::invalid(
                        "benchmark.dt (mintorque --dt)",
                        dt,
                        format!("a whole multiple of sim.sample_period = {ts} (the replay holds τ per period)"),
                    ));
                }
                (ns as usize, ts, substeps)
            }
            None => {
                let ns = (dt / 1e-3).ceil().max(1.0);
                (ns as usize, dt / ns, 1)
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
        // One iteration integrates the grid's n × samples × substeps RK4 steps 1 + 6 × joints
        // times: bounded, so that no setting makes a solve run for days.
        let steps = (n as f64) * (samples as f64) * (substeps as f64) * (1 + 6 * joints) as f64;
        if steps > MAX_ITERATION_STEPS {
            return Err(MinTorqueError::invalid(
                "benchmark.dt (mintorque --dt)",
                dt,
                format!(
                    "a grid whose SCP iteration (a rollout, and 6 per joint for the Jacobians) takes at most \
                     {MAX_ITERATION_STEPS:e} RK4 steps (this one: {steps:e}; fewer substeps or a shorter duration)"
                ),
            ));
        }
        Ok(Self { n, samples, period, substeps })
    }

    /// The grid times t_k = k Δt, k = 0..=n.
    fn times(&self) -> Vec<f64> {
        (0..=self.n).map(|k| (k * self.samples) as f64 * self.period).collect()
    }
}

/// What the grid needs from a scenario besides its dynamics: the reference (q_d, q̇_d of each
/// joint at each grid point), the spec funnels, the initial error and velocity, the actuator
/// limits.
struct Targets {
    reference: Vec<Vec<(f64, f64)>>,
    funnels: Vec<Funnel>,
    /// e(0), for the check that it is inside the funnel with margin.
    initial_error: Vec<f64>,
    /// (q(0), q̇(0)) of each joint.
    initial_state: Vec<(f64, f64)>,
    limit: Limit,
}

impl TwoLinkProblem {
    /// The 2-link scenario `cfg` (its actual plant, known disturbance, reference, spec funnel,
    /// initial state and actuator limits).
    pub(super) fn two_link(cfg: &Config, settings: &MinTorqueSettings) -> Result<Self, MinTorqueError> {
        settings.validate()?;
        let sampled = matches!(cfg.sim.mode, Mode::Sampled);
        let grid =
            Grid::new(cfg.sim.duration, settings.dt, sampled.then_some(cfg.sim.sample_period), cfg.sim.substeps, 2)?;
        let reference = Reference::new(&cfg.reference, cfg.plant.length);
        let actuator = Actuator::new(&cfg.actuator, cfg.plant.gear_ratio);
        let limit = match &actuator {
            Actuator::Ideal { limit } => Limit::Torque(limit.to_vec()),
            Actuator::Motor { k_tau, b_e, v_max, .. } => {
                Limit::Motor { limit: vec![k_tau[0] * v_max, k_tau[1] * v_max], b_e: b_e.to_vec() }
            }
        };
        let mut targets = Targets {
            reference: grid.times().iter().map(|&t| reference.eval(t).iter().map(|r| (r.q, r.dq)).collect()).collect(),
            funnels: cfg.funnel.joints().to_vec(),
            initial_error: cfg.initial.error.to_vec(),
            initial_state: vec![],
            limit,
        };
        let (e0, v0, r0) = (cfg.initial.error, cfg.initial.velocity, &targets.reference[0]);
        targets.initial_state = (0..2).map(|i| (r0[i].0 + e0[i], v0[i])).collect();
        let model = TwoLinkModel {
            plant: Plant::actual(&cfg.plant),
            actuator,
            disturbance: Disturbance::new(&cfg.disturbance, cfg.sim.seed)
                .with_grid_step(0.5 * (grid.period / grid.substeps as f64)),
            samples: grid.samples,
            period: grid.period,
            substeps: grid.substeps,
            hold_voltage: sampled && matches!(cfg.actuator, ActuatorConfig::DcMotor { .. }),
        };
        let problem = Self::on_grid(&grid, 2, targets, settings, Box::new(model))?;
        // A plant whose dynamics overflow on the reference (a payload of 1e300 kg makes det M
        // infinite) is invalid input; caught here, it is not mistaken for a solver failure later.
        let plant = Plant::actual(&cfg.plant);
        for k in 0..=problem.n {
            let (q, dq) =
                (Vector2::new(problem.qd[0][k], problem.qd[1][k]), Vector2::new(problem.dqd[0][k], problem.dqd[1][k]));
            let det = plant.mass_matrix(q).determinant();
            let ddq = plant.acceleration(q, dq, Vector2::zeros());
            if !(det.is_finite() && det > 0.0) || ddq.iter().any(|a| !a.is_finite()) {
                return Err(not_finite(problem.t[k]));
            }
        }
        Ok(problem)
    }
}

/// A plant whose dynamics are not finite on the reference at t, as invalid input.
fn not_finite(t: f64) -> MinTorqueError {
    MinTorqueError::invalid(
        "plant",
        format!("a plant whose dynamics are not finite on the reference at t = {t} s"),
        "masses, inertias, payload and friction of a physical arm",
    )
}

impl ArmProblem {
    /// The arm scenario `cfg` (its true chain with every perturbation, known disturbance,
    /// reference, spec funnel, initial state and actuator limits; its controller is not run).
    pub(super) fn arm(cfg: &ArmConfig, settings: &MinTorqueSettings) -> Result<Self, MinTorqueError> {
        settings.validate()?;
        let sim = ArmSim::new(cfg)?;
        let nj = sim.n_joints();
        if cfg.sim.substeps == 0 && sim.substeps() >= funnelbot_env::MAX_SUBSTEPS {
            // The automatic substeps stopped at their bound: the chain's friction and back-EMF
            // damping are too stiff to integrate stably (its rollouts diverge, and each costs
            // 10⁴ steps a period); refused before any work.
            return Err(MinTorqueError::invalid(
                "sim.substeps",
                format!("0 (automatic: {} needed, the bound)", sim.substeps()),
                "a chain whose friction and actuator damping integrate stably with at most 10000 substeps \
                 per period (lower links[].viscous_friction or coulomb_friction, or raise coulomb_smoothing)",
            ));
        }
        let grid = Grid::new(cfg.sim.duration, settings.dt, Some(sim.period()), sim.substeps(), nj)?;
        let (limit, b_e) = sim.torque_bounds();
        let (limit, b_e) = (limit.as_slice()[..nj].to_vec(), b_e.as_slice()[..nj].to_vec());
        let times = grid.times();
        let reference: Vec<Vec<(f64, f64)>> =
            times.iter().map(|&t| sim.reference_at(t)[..nj].iter().map(|r| (r.q, r.dq)).collect()).collect();
        // As for the 2-link plant: dynamics that are not finite on the reference are bad input.
        for (r, &t) in reference.iter().zip(&times) {
            let q = JointVector::from_fn(|i, _| r.get(i).map_or(0.0, |r| r.0));
            let dq = JointVector::from_fn(|i, _| r.get(i).map_or(0.0, |r| r.1));
            if sim.chain().forward_dynamics(&q, &dq, &JointVector::zeros()).iter().any(|a| !a.is_finite()) {
                return Err(not_finite(t));
            }
        }
        let (q0, dq0) = sim.state();
        let targets = Targets {
            initial_error: (0..nj).map(|i| cfg.initial.error.get(i).copied().unwrap_or(0.0)).collect(),
            initial_state: (0..nj).map(|i| (q0[i], dq0[i])).collect(),
            reference,
            funnels: sim.funnels().to_vec(),
            limit: if sim.has_motors() { Limit::Motor { limit, b_e } } else { Limit::Torque(limit) },
        };
        Self::on_grid(&grid, nj, targets, settings, Box::new(ArmModel { sim, samples: grid.samples }))
    }
}

impl<const J: usize, const X: usize, const Z: usize> Transcription<J, X, Z> {
    /// The problem of `joints` joints on `grid`: the targets at the grid points, the initial
    /// error checked against the funnel with margin.
    fn on_grid(
        grid: &Grid,
        joints: usize,
        targets: Targets,
        settings: &MinTorqueSettings,
        model: Box<dyn Dynamics<J, X>>,
    ) -> Result<Self, MinTorqueError> {
        assert!(X == 2 * J && Z == 3 * J && (1..=J).contains(&joints), "joint slots");
        let n = grid.n;
        let shrink = 1.0 - settings.margin;
        let t = grid.times();
        let per_joint = || vec![vec![0.0; n + 1]; joints];
        let (mut qd, mut dqd, mut upper, mut lower) = (per_joint(), per_joint(), per_joint(), per_joint());
        for (k, &tk) in t.iter().enumerate() {
            for i in 0..joints {
                (qd[i][k], dqd[i][k]) = targets.reference[k][i];
                let (fp, fn_) = targets.funnels[i].sides(tk);
                upper[i][k] = shrink * fp;
                lower[i][k] = shrink * fn_;
            }
        }
        let e0 = &targets.initial_error;
        for i in 0..joints {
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
        let mut x0 = [0.0; X];
        for (i, &(q, dq)) in targets.initial_state.iter().enumerate() {
            (x0[i], x0[J + i]) = (q, dq);
        }
        let inv = |side: &[Vec<f64>]| side.iter().map(|v| v.iter().map(|f| shrink / f).collect()).collect();
        let (inv_upper, inv_lower) = (inv(&upper), inv(&lower));
        Ok(Self {
            model,
            joints,
            n,
            dt: grid.samples as f64 * grid.period,
            t,
            qd,
            dqd,
            upper,
            lower,
            inv_upper,
            inv_lower,
            deadband: 0.5 * settings.violation_tol,
            x0,
            limit: targets.limit,
            margin: settings.margin,
            torque_scale: TORQUE_SCALE,
        })
    }

    /// The torques' trust radius per radian of ρ: [`TORQUE_SCALE`] or, where the plan's RMS
    /// torque `rms` (N·m) is larger, that per radian.
    pub(super) fn with_torque_scale(mut self, rms: f64) -> Self {
        self.torque_scale = if rms > TORQUE_SCALE { rms } else { TORQUE_SCALE };
        self
    }

    /// The horizon T = N Δt (s).
    pub(super) fn duration(&self) -> f64 {
        self.n as f64 * self.dt
    }

    /// The active slots of a state: the joints' angles, then their velocities.
    fn state_slots(&self) -> impl Iterator<Item = usize> + Clone + use<J, X, Z> {
        let n = self.joints;
        (0..n).chain(J..J + n)
    }

    /// Guess from the reference: the initial error shrinking with the funnel, inverse-dynamics
    /// torque of that motion at each interval's midpoint. Not dynamically exact: it is only the
    /// plan of the first rollout.
    pub(super) fn reference_guess(&self) -> Iterate<J, X> {
        let nj = self.joints;
        let e0: Vec<f64> = (0..nj).map(|i| self.x0[i] - self.qd[i][0]).collect();
        let f0: Vec<f64> = (0..nj).map(|i| self.upper[i][0].max(self.lower[i][0])).collect();
        let x: Vec<[f64; X]> = (0..=self.n)
            .map(|k| {
                let mut x = [0.0; X];
                for i in 0..nj {
                    let s = (self.upper[i][k].max(self.lower[i][k]) / f0[i]).min(1.0);
                    x[i] = self.qd[i][k] + e0[i] * s;
                    x[J + i] = if k == 0 { self.x0[J + i] } else { self.dqd[i][k] };
                }
                x
            })
            .collect();
        let tau = (0..self.n).map(|k| self.midpoint_torque(&x[k], &x[k + 1], k)).collect();
        Iterate { x, tau }
    }

    /// Inverse dynamics (with the disturbance) of the motion x_k → x_{k+1} at the midpoint.
    pub(super) fn midpoint_torque(&self, a: &[f64; X], b: &[f64; X], k: usize) -> [f64; J] {
        let q = std::array::from_fn(|i| 0.5 * (a[i] + b[i]));
        let dq = std::array::from_fn(|i| 0.5 * (a[J + i] + b[J + i]));
        let ddq = std::array::from_fn(|i| (b[J + i] - a[J + i]) / self.dt);
        self.model.inverse_dynamics(self.t[k] + 0.5 * self.dt, q, dq, ddq)
    }

    /// Guess from a logged rollout: states interpolated at the grid points, torque averaged
    /// over each interval; past the rollout's end (a breach) the reference guess.
    pub(super) fn rollout_guess(&self, tr: &Logged) -> Iterate<J, X> {
        let mut it = self.reference_guess();
        let rows = tr.t.len();
        if rows < 2 || tr.q.len() != self.joints {
            return it;
        }
        let t_end = tr.t[rows - 1];
        let interp = |col: &[f64], t: f64| -> f64 {
            let j = tr.t.partition_point(|&s| s <= t).clamp(1, rows - 1);
            let (t0, t1) = (tr.t[j - 1], tr.t[j]);
            let w = if t1 > t0 { ((t - t0) / (t1 - t0)).clamp(0.0, 1.0) } else { 0.0 };
            col[j - 1] + w * (col[j] - col[j - 1])
        };
        for k in 1..=self.n {
            let tk = self.t[k];
            if tk > t_end {
                break;
            }
            for i in 0..self.joints {
                it.x[k][i] = interp(&tr.q[i], tk);
                it.x[k][J + i] = interp(&tr.dq[i], tk);
            }
        }
        for k in 0..self.n {
            let (a, b) = (self.t[k], self.t[k + 1]);
            if b > t_end {
                break;
            }
            let lo = tr.t.partition_point(|&s| s < a - 1e-12);
            let hi = tr.t.partition_point(|&s| s < b - 1e-12);
            if hi > lo {
                for i in 0..self.joints {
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

    pub(super) fn cost(&self, it: &Iterate<J, X>) -> f64 {
        it.tau.iter().map(|t| self.dt * sum_of_squares(&t[..self.joints])).sum()
    }

    /// Funnel violation at grid point k of joint i, in units of the funnel side (≤ 0 inside).
    pub(super) fn funnel_violation(&self, it: &Iterate<J, X>, k: usize, i: usize) -> f64 {
        let e = it.x[k][i] - self.qd[i][k];
        ((e - self.upper[i][k]) * self.inv_upper[i][k]).max((-e - self.lower[i][k]) * self.inv_lower[i][k])
    }

    /// Actuator-limit violation of interval k of joint i at either end, in units of the limit
    /// (≤ 0 inside).
    pub(super) fn actuator_violation(&self, it: &Iterate<J, X>, k: usize, i: usize) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for j in [k, k + 1] {
            let (lo, hi) = self.limit.range(i, it.x[j][J + i]);
            worst = worst.max(lo - it.tau[k][i]).max(it.tau[k][i] - hi);
        }
        worst / self.limit.size(i)
    }

    /// The merit's violation Σ max(0, v − dead band) over every funnel and actuator row (as the
    /// QP's slacks measure it), and the largest raw violation max(0, v).
    pub(super) fn violation(&self, it: &Iterate<J, X>) -> (f64, f64) {
        let (mut sum, mut max) = (0.0, 0.0_f64);
        for k in 0..self.n {
            for i in 0..self.joints {
                for v in [self.funnel_violation(it, k + 1, i), self.actuator_violation(it, k, i)] {
                    sum += (v - self.deadband).max(0.0);
                    max = max.max(v);
                }
            }
        }
        (sum, max)
    }

    /// Merit J = cost + μ Σ violation, and the largest violation.
    pub(super) fn merit(&self, it: &Iterate<J, X>, mu: f64) -> (f64, f64) {
        let (sum, max) = self.violation(it);
        (self.cost(it) + mu * sum, max)
    }

    /// Φ_k linearised at every interval of `it` (in parallel: 6n integrations per interval, n joints).
    pub(super) fn linearise(&self, it: &Iterate<J, X>) -> Vec<Linear<J, X>> {
        (0..self.n).into_par_iter().map(|k| self.jacobian(k, it.x[k], it.tau[k])).collect()
    }

    /// [∂Φ_k/∂x | ∂Φ_k/∂τ] by central differences in the joints used (the other columns zero).
    fn jacobian(&self, k: usize, x: [f64; X], tau: [f64; J]) -> Linear<J, X> {
        let mut lin = Linear { a: SMatrix::zeros(), b: SMatrix::zeros() };
        let columns = self.state_slots().chain((0..self.joints).map(|i| X + i));
        for c in columns {
            let h = if c < X { 1e-6 } else { 1e-5 };
            let (mut xp, mut xm, mut tp, mut tm) = (x, x, tau, tau);
            if c < X {
                xp[c] += h;
                xm[c] -= h;
            } else {
                tp[c - X] += h;
                tm[c - X] -= h;
            }
            let (fp, fm) = (self.model.step(k, xp, tp), self.model.step(k, xm, tm));
            for r in 0..X {
                let d = (fp[r] - fm[r]) / (2.0 * h);
                if c < X { lin.a[(r, c)] = d } else { lin.b[(r, c - X)] = d }
            }
        }
        lin
    }

    /// Time-varying discrete LQR gains of the linearisation (backward Riccati recursion).
    pub(super) fn lqr_gains(&self, lin: &[Linear<J, X>]) -> Result<Vec<Gain<J, X>>, MinTorqueError> {
        let weights = SVector::<f64, X>::from_fn(|j, _| if j < J { LQR_ANGLE_WEIGHT } else { LQR_VELOCITY_WEIGHT });
        let q = SMatrix::<f64, X, X>::from_diagonal(&weights);
        let mut p = q;
        let mut gains = vec![SMatrix::zeros(); lin.len()];
        for (k, l) in lin.iter().enumerate().rev() {
            let bt_p = l.b.transpose() * p;
            let s = SMatrix::<f64, J, J>::identity() + bt_p * l.b;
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
    pub(super) fn rollout(&self, plan: &Iterate<J, X>, gains: &[Gain<J, X>]) -> Option<Iterate<J, X>> {
        let mut x = Vec::with_capacity(self.n + 1);
        let mut tau = Vec::with_capacity(self.n);
        x.push(self.x0);
        for k in 0..self.n {
            let xk: [f64; X] = x[k];
            let dx = SVector::<f64, X>::from_fn(|j, _| xk[j] - plan.x[k][j]);
            let u = gains[k] * dx;
            let mut t = [0.0; J];
            for i in 0..self.joints {
                let (lo, hi) = self.limit.range(i, xk[J + i]);
                t[i] = (plan.tau[k][i] - u[i]).clamp(lo, hi);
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

    /// How much of the trust region ρ the step from `it` to `plan` uses: the largest of
    /// |δq|/ρ, |δq̇|/(10ρ), |δτ|/(50ρ) (1 at its boundary; 50 N·m/rad or the torque scale).
    pub(super) fn step_fraction(&self, it: &Iterate<J, X>, plan: &Iterate<J, X>, rho: f64) -> f64 {
        let mut worst = 0.0_f64;
        for k in 0..=self.n {
            for i in 0..self.joints {
                worst = worst.max((plan.x[k][i] - it.x[k][i]).abs() / rho);
                worst = worst.max((plan.x[k][J + i] - it.x[k][J + i]).abs() / (VELOCITY_SCALE * rho));
                if k < self.n {
                    worst = worst.max((plan.tau[k][i] - it.tau[k][i]).abs() / (self.torque_scale * rho));
                }
            }
        }
        worst
    }

    /// Build and solve the convex subproblem around the exact iterate `it`: by the Riccati
    /// interior-point method of [`super::ocp`], or by clarabel when that one does not converge.
    pub(super) fn subproblem(
        &self,
        it: &Iterate<J, X>,
        lin: &[Linear<J, X>],
        rho: f64,
        mu: f64,
    ) -> Result<Step<J, X>, MinTorqueError> {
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
            for j in self.state_slots() {
                plan.x[k][j] += sol.x[k][j];
            }
        }
        for k in 0..self.n {
            for i in 0..self.joints {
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
    /// δ = 0 needs it, everywhere else δ = 0 is feasible without. The unused joint slots get no
    /// row: their cost and dynamics keep them at zero.
    pub(super) fn convex_subproblem(
        &self,
        it: &Iterate<J, X>,
        lin: &[Linear<J, X>],
        rho: f64,
        mu: f64,
    ) -> Ocp<X, J, Z> {
        let (n, nj) = (self.n, self.joints);
        let mut slack_cost = Vec::new();
        let mut slack = |v: f64| {
            (v > self.deadband).then(|| {
                slack_cost.push(mu);
                slack_cost.len() - 1
            })
        };
        // Funnel slacks are indexed by grid point k = 1..n, actuator slacks by interval k = 0..n-1.
        let sf: Vec<Vec<Option<usize>>> =
            (0..n).map(|k| (0..nj).map(|i| slack(self.funnel_violation(it, k + 1, i))).collect()).collect();
        let sa: Vec<Vec<Option<usize>>> =
            (0..n).map(|k| (0..nj).map(|i| slack(self.actuator_violation(it, k, i))).collect()).collect();
        let mut rows = Vec::with_capacity(12 * nj * (n + 1));
        let mut start = Vec::with_capacity(n + 2);
        let unit = |j: usize, v: f64| {
            let mut a = SVector::<f64, Z>::zeros();
            a[j] = v;
            a
        };
        let put = |rows: &mut Vec<Row<Z>>, a: SVector<f64, Z>, slack: Option<(usize, f64)>, b: f64, scale: f64| {
            rows.push(Row { a, slack, b, scale });
        };
        // Each limit is the true one widened by the dead band, then backed off (see `backed_off`).
        let band = self.deadband;
        for k in 0..=n {
            start.push(rows.len());
            if k >= 1 {
                for i in 0..nj {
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
                for j in J..J + nj {
                    let r = rho * VELOCITY_SCALE;
                    put(&mut rows, unit(j, 1.0), None, r, r);
                    put(&mut rows, unit(j, -1.0), None, r, r);
                }
            }
            if k < n {
                let r = self.torque_scale * rho;
                for i in 0..nj {
                    put(&mut rows, unit(X + i, 1.0), None, r, r);
                    put(&mut rows, unit(X + i, -1.0), None, r, r);
                    let tau = it.tau[k][i];
                    let size = self.limit.size(i);
                    let s = sa[k][i].map(|c| (c, -size));
                    match &self.limit {
                        Limit::Torque(l) if l[i].is_finite() => {
                            let l = l[i] + band * size;
                            put(&mut rows, unit(X + i, 1.0), s, backed_off(l, size, tau) - tau, r);
                            put(&mut rows, unit(X + i, -1.0), s, backed_off(l, size, -tau) + tau, r);
                        }
                        Limit::Torque(_) => {}
                        Limit::Motor { limit, b_e } => {
                            let l = limit[i] + band * size;
                            // τ + B_e q̇ at both ends of the interval; at the far end
                            // δq̇_{k+1} = (A δx_k + B δτ_k)_{J+i}, a row of this stage.
                            let near = unit(X + i, 1.0) + unit(J + i, b_e[i]);
                            let (ak, bk) = (&lin[k].a, &lin[k].b);
                            let far = unit(X + i, 1.0)
                                + b_e[i]
                                    * SVector::<f64, Z>::from_fn(|j, _| {
                                        if j < X { ak[(J + i, j)] } else { bk[(J + i, j - X)] }
                                    });
                            for (j, a) in [(k, near), (k + 1, far)] {
                                let u = tau + b_e[i] * it.x[j][J + i];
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
            g: it.tau[..n].iter().map(|t| 2.0 * self.dt * SVector::<f64, J>::from(*t)).collect(),
            rows,
            start,
            slack_cost,
        }
    }

    pub(super) fn finish(
        &self,
        it: &Iterate<J, X>,
        status: MinTorqueStatus,
        iterations: Vec<Iteration>,
        started: Instant,
    ) -> MinTorque {
        let (n, nj) = (self.n, self.joints);
        let cost = self.cost(it);
        let col = |j: usize| it.x.iter().map(|x| x[j]).collect::<Vec<f64>>();
        let q: Vec<Vec<f64>> = (0..nj).map(col).collect();
        let e: Vec<Vec<f64>> = (0..nj).map(|i| (0..=n).map(|k| q[i][k] - self.qd[i][k]).collect()).collect();
        let s = 1.0 - self.margin;
        let unshrink = |v: &Vec<f64>| v.iter().map(|x| x / s).collect::<Vec<f64>>();
        let bound_upper: Vec<Vec<f64>> = self.upper.iter().map(unshrink).collect();
        let bound_lower: Vec<Vec<f64>> = self.lower.iter().map(unshrink).collect();
        let mut ratio = 0.0_f64;
        for k in 1..=n {
            for i in 0..nj {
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
            dq: (J..J + nj).map(col).collect(),
            e,
            bound_upper,
            bound_lower,
            tau: (0..nj).map(|i| it.tau.iter().map(|t| t[i]).collect()).collect(),
            violation: self.violation(it).1,
            max_error_ratio: ratio,
            iterations,
            solve_seconds: started.elapsed().as_secs_f64(),
            qp_seconds,
        }
    }

    /// Carry a plan made for `from`'s friction over to this one: the same motion needs the
    /// torque plus the change of friction torque along it (Simpson's rule over each interval,
    /// the velocity taken linear), so the first rollout of a stage starts close to its plan.
    pub(super) fn adopt_friction(&self, plan: &mut Iterate<J, X>, from: &Self) {
        let friction = |p: &Self, dq: SVector<f64, J>| SVector::<f64, J>::from(p.model.friction(dq.into()));
        let change = |dq: SVector<f64, J>| friction(self, dq) - friction(from, dq);
        let velocity = |x: &[f64; X]| SVector::<f64, J>::from_fn(|i, _| x[J + i]);
        for k in 0..self.n {
            let (a, b) = (velocity(&plan.x[k]), velocity(&plan.x[k + 1]));
            let d = (change(a) + 4.0 * change(0.5 * (a + b)) + change(b)) / 6.0;
            for i in 0..self.joints {
                plan.tau[k][i] += d[i];
            }
        }
    }
}

/// Σ v_i², summed in order (the 2-link cost's t₁² + t₂²).
fn sum_of_squares(v: &[f64]) -> f64 {
    let mut s = v[0] * v[0];
    for x in &v[1..] {
        s += x * x;
    }
    s
}

/// A logged rollout as the warm start reads it: per joint, angle, velocity and torque at the
/// rows' times.
pub(super) struct Logged {
    pub(super) t: Vec<f64>,
    pub(super) q: Vec<Vec<f64>>,
    pub(super) dq: Vec<Vec<f64>>,
    pub(super) tau: Vec<Vec<f64>>,
}

impl Logged {
    pub(super) fn two_link(tr: &Trajectory) -> Self {
        Self { t: tr.t.clone(), q: tr.q.to_vec(), dq: tr.dq.to_vec(), tau: tr.tau.to_vec() }
    }

    pub(super) fn arm(tr: &ArmTrajectory) -> Self {
        Self { t: tr.t.clone(), q: tr.per_joint(&tr.q), dq: tr.per_joint(&tr.dq), tau: tr.per_joint(&tr.tau) }
    }
}

/// The subproblem's tolerances: the ratio test needs the model merit to ~1e-6 of J; clarabel's
/// defaults (1e-8) spend several more interior-point iterations than that needs.
pub(super) const QP_TOLERANCES: Tolerances = Tolerances { gap_abs: 1e-7, gap_rel: 1e-7, feas: 1e-7, max_iter: 200 };

/// Solve `qp` with clarabel, as a general sparse QP (the states as variables, the dynamics as
/// equality rows): the fallback when the Riccati method does not converge, and its check.
/// Also whether clarabel solved it to the tolerances.
pub(super) fn clarabel_solve<const X: usize, const J: usize, const Z: usize>(
    qp: &Ocp<X, J, Z>,
    dt: f64,
) -> Result<(Solution<X, J>, bool), MinTorqueError> {
    let n = qp.a.len();
    let nx = X * (n + 1);
    let ntau = J * n;
    let ns = qp.slack_cost.len();
    let nvar = nx + ntau + ns;
    // Stage k's z = (x_k, u_k) in the columns of the whole vector; the slacks last.
    let col = |k: usize, j: usize| if j < X { X * k + j } else { nx + J * k + (j - X) };
    let mut c = vec![0.0; nvar];
    for k in 0..n {
        for i in 0..J {
            c[col(k, X + i)] = qp.g[k][i];
        }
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
    for j in 0..X {
        put(&mut std::iter::once((col(0, j), 1.0)), 0.0, &mut b);
    }
    for k in 0..n {
        for j in 0..X {
            let w = row_scale::<J>(j, dt);
            let mut entries = std::iter::once((col(k + 1, j), w))
                .chain((0..X).map(|m| (col(k, m), -w * qp.a[k][(j, m)])))
                .chain((0..J).map(|i| (col(k, X + i), -w * qp.b[k][(j, i)])));
            put(&mut entries, 0.0, &mut b);
        }
    }
    let n_eq = b.len();
    for k in 0..=n {
        for r in &qp.rows[qp.start[k]..qp.start[k + 1]] {
            let mut entries = (0..Z)
                .filter(|&j| j < X || k < n)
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
    let x = (0..=n).map(|k| SVector::from_fn(|j, _| d[col(k, j)])).collect();
    let u = (0..n).map(|k| SVector::from_fn(|i, _| d[col(k, X + i)])).collect();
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

//! The minimum-torque benchmark as a tune uses it: its settings from `tune.toml`'s
//! `[benchmark]`, the check that a tuning problem's benchmark can be set up (made before any
//! rollout), the solve after tuning with its summary for `result.json`, and its errors as the
//! tuner's (the same messages and exit codes). For the 2-link arm and for any serial arm.

use funnelbot_env::arm::{ArmConfig, simulate_arm};
use funnelbot_env::{Config, Resolved};
use funnelbot_mintorque::{MinTorque, MinTorqueError, MinTorqueSettings, Scenario, minimum_torque};
use serde::Serialize;

use funnelbot_tuner::TunerError;
use funnelbot_tuner::falsify::AnyArm;
use funnelbot_tuner::problem::{Problem, Tunable};
use funnelbot_tuner::tune_config::{BenchmarkConfig, TuneConfig};

/// The benchmark's settings for a problem with margin `margin` (the tuner's own).
pub fn settings(benchmark: &BenchmarkConfig, margin: f64) -> MinTorqueSettings {
    MinTorqueSettings { dt: benchmark.dt, margin, ..Default::default() }
}

/// The tuning problem of `config` (the 2-link arm's or an arm's), with its benchmark checked
/// against the base config (grid, ranges) when it is enabled: a run that would fail after tuning
/// fails before it starts.
pub fn problem<S>(config: TuneConfig) -> Result<Problem<S>, TunerError>
where
    S: Tunable,
    S::Config: Scenario,
{
    let problem = Problem::<S>::new(config)?;
    let c = &problem.config;
    if c.benchmark.enabled {
        funnelbot_mintorque::check(&problem.paper, &settings(&c.benchmark, c.margin)).map_err(tuner_error)?;
    }
    Ok(problem)
}

/// A benchmark error as the tuner's error of the same kind.
pub fn tuner_error(e: MinTorqueError) -> TunerError {
    match e {
        MinTorqueError::Config(e) => TunerError::Config(e),
        MinTorqueError::InvalidField { field, value, expected } => TunerError::InvalidField { field, value, expected },
        MinTorqueError::Infeasible(m) => TunerError::Infeasible(m),
        MinTorqueError::Optimiser(m) => TunerError::Optimiser(m),
        other => TunerError::Optimiser(other.to_string()),
    }
}

/// The minimum-torque benchmark in `result.json`: costs are ∫‖τ‖²dt over the nominal scenario
/// (N²·m²·s), gaps (controller − benchmark) / benchmark. A local optimum with the plant and the
/// disturbance known: a yardstick, not a certified lower bound (see `funnelbot_mintorque`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchmarkSummary {
    /// `converged`, `stalled`, `max_iterations`, or `infeasible` / `failed` (then `message`
    /// says why and there is no cost).
    pub status: String,
    pub message: Option<String>,
    pub cost: Option<f64>,
    /// √(cost / T) (N·m).
    pub rms_torque: Option<f64>,
    /// The tuned controller's nominal rollout (`None` if it breached).
    pub tuned_cost: Option<f64>,
    pub gap: Option<f64>,
    /// The paper's gains on the same scenario (`None` if they breached).
    pub paper_cost: Option<f64>,
    pub paper_gap: Option<f64>,
    /// An arm's τ* replayed through its loop: ∫‖τ‖²dt of the torque at the joints, which the
    /// gaps are then taken to (with DC motors it drifts from the commanded τ* within each
    /// period by B_e (q̇(t_s) − q̇(t)); ideal actuators apply τ* itself). Absent for the 2-link
    /// arm, whose gaps are to `cost`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub applied_cost: Option<f64>,
    /// SCP iterations (convex subproblems).
    pub iterations: usize,
    pub dt: f64,
    pub margin: f64,
}

/// The benchmark solved for a tuning run, with what the report plots.
pub struct Benchmark {
    pub summary: BenchmarkSummary,
    pub solution: Option<MinTorque>,
    /// Wall time of the solve (s), for report.md only (result.json stays deterministic).
    pub seconds: f64,
}

/// Solve the benchmark on the nominal scenario, warm-started from the tuned controller's
/// rollout, and compare both controllers with it. A failed solve is reported, not fatal.
///
/// `tuned` and `paper` are the two controllers on the nominal scenario (`tuned.toml` and the
/// paper's gains as the report runs them).
pub fn benchmark(problem: &Problem, mut tuned: Config, mut paper: Config) -> Result<Option<Benchmark>, TunerError> {
    let bc = &problem.config.benchmark;
    if !bc.enabled {
        return Ok(None);
    }
    let settings = settings(bc, problem.config.margin);
    let started = std::time::Instant::now();
    tuned.sim.log_period = tuned.sim.sample_period;
    let tuned_run = funnelbot_env::simulate(&Resolved::new(tuned.clone())?)?;
    paper.sim.log_period = 0.0;
    let paper_run = funnelbot_env::simulate(&Resolved::new(paper)?)?;
    let clean = |m: &funnelbot_env::Metrics| (m.completed && m.breach.is_none()).then_some(m.torque_sq_integral);
    let (tuned_cost, paper_cost) = (clean(&tuned_run.metrics), clean(&paper_run.metrics));
    let solved = minimum_torque(&tuned, tuned_run.trajectory.as_ref(), &settings).map_err(tuner_error);
    let (summary, solution) = summarise(&settings, tuned_cost, paper_cost, solved, |_| Ok(None))?;
    Ok(Some(Benchmark { summary, solution, seconds: started.elapsed().as_secs_f64() }))
}

/// [`benchmark`] for an arm base: the same solve on the arm's nominal scenario, its τ* replayed
/// through the arm's loop for the torque at the joints ([`BenchmarkSummary::applied_cost`]), the
/// gaps taken to that.
pub fn arm_benchmark(
    problem: &Problem<AnyArm>,
    mut tuned: ArmConfig,
    mut paper: ArmConfig,
) -> Result<Option<Benchmark>, TunerError> {
    let bc = &problem.config.benchmark;
    if !bc.enabled {
        return Ok(None);
    }
    let settings = settings(bc, problem.config.margin);
    let started = std::time::Instant::now();
    tuned.sim.log_period = tuned.sim.sample_period;
    let tuned_run = simulate_arm(&tuned)?;
    paper.sim.log_period = 0.0;
    let paper_run = simulate_arm(&paper)?;
    let clean = |m: &funnelbot_env::arm::ArmMetrics| {
        (m.completed && m.breach.is_none() && m.joint_limit.is_none()).then_some(m.torque_sq_integral)
    };
    let (tuned_cost, paper_cost) = (clean(&tuned_run.metrics), clean(&paper_run.metrics));
    let solved = minimum_torque(&tuned, tuned_run.trajectory.as_ref(), &settings).map_err(tuner_error);
    let mut replay = tuned.clone();
    replay.sim.log_period = 0.0;
    let applied = |b: &MinTorque| Ok(Some(b.replay_arm(&replay).map_err(tuner_error)?.metrics.torque_sq_integral));
    let (summary, solution) = summarise(&settings, tuned_cost, paper_cost, solved, applied)?;
    Ok(Some(Benchmark { summary, solution, seconds: started.elapsed().as_secs_f64() }))
}

/// The summary of a solve (a failed one is reported, not fatal; bad settings are), the gaps
/// taken to `applied(τ*)` where it gives a cost, else to the benchmark's own.
fn summarise(
    settings: &MinTorqueSettings,
    tuned_cost: Option<f64>,
    paper_cost: Option<f64>,
    solved: Result<MinTorque, TunerError>,
    applied: impl Fn(&MinTorque) -> Result<Option<f64>, TunerError>,
) -> Result<(BenchmarkSummary, Option<MinTorque>), TunerError> {
    let mut summary = BenchmarkSummary {
        status: String::new(),
        message: None,
        cost: None,
        rms_torque: None,
        tuned_cost,
        gap: None,
        paper_cost,
        paper_gap: None,
        applied_cost: None,
        iterations: 0,
        dt: settings.dt,
        margin: settings.margin,
    };
    let solution = match solved {
        Ok(b) => {
            summary.status = b.status.name().into();
            summary.cost = Some(b.cost);
            summary.rms_torque = Some(b.rms_torque);
            summary.applied_cost = applied(&b)?;
            let gap = |c: f64| match summary.applied_cost {
                Some(a) => (c - a) / a,
                None => funnelbot_mintorque::gap(&b, c),
            };
            summary.gap = tuned_cost.map(gap);
            summary.paper_gap = paper_cost.map(gap);
            summary.iterations = b.iterations.len();
            Some(b)
        }
        Err(e @ TunerError::InvalidField { .. }) => return Err(e),
        Err(e) => {
            summary.status = if matches!(e, TunerError::Infeasible(_)) { "infeasible" } else { "failed" }.into();
            summary.message = Some(e.to_string());
            None
        }
    };
    Ok((summary, solution))
}

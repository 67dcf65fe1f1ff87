//! What a tune's outputs need of each kind of arm ([`Reported`]): the problem as the command
//! builds it, the tuned config (`tuned.toml`), the nominal and worst-case rollouts the figures
//! draw ([`Traces`], one row of signals per joint), and the minimum-torque benchmark where it
//! exists (the 2-link arm only). The 2-link arm ([`TwoLink`]) and any serial arm ([`AnyArm`])
//! implement it; `tune` routes a config by its base (an arm preset name is tuned as an arm).

use funnelbot_env::arm::{ArmConfig, ArmTrajectory, simulate_arm};
use funnelbot_env::{Config, Resolved, Trajectory};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::falsify::{AnyArm, Subject, TwoLink};
use funnelbot_tuner::problem::{Problem, Tunable};
use funnelbot_tuner::rounds::FalsifySummary;
use funnelbot_tuner::tune_config::TuneConfig;

use crate::benchmark::Benchmark;
use crate::falsify_output::Shown;

/// A logged rollout as the figures draw it: a time axis and, per joint, the error, the spec
/// funnel's active bound and its two sides (positive widths), the applied torque and the motor
/// voltage (empty without a DC motor).
#[derive(Clone, Debug, Default)]
pub struct Traces {
    pub t: Vec<f64>,
    pub e: Vec<Vec<f64>>,
    pub bound: Vec<Vec<f64>>,
    pub upper: Vec<Vec<f64>>,
    pub lower: Vec<Vec<f64>>,
    pub tau: Vec<Vec<f64>>,
    pub voltage: Vec<Vec<f64>>,
}

impl Traces {
    /// The joint count.
    pub fn joints(&self) -> usize {
        self.e.len()
    }

    fn of_two_link(tr: &Trajectory) -> Self {
        Self {
            t: tr.t.clone(),
            e: tr.e.to_vec(),
            bound: tr.bound.to_vec(),
            upper: tr.bound_upper.to_vec(),
            lower: tr.bound_lower.to_vec(),
            tau: tr.tau.to_vec(),
            voltage: tr.voltage.to_vec(),
        }
    }

    fn of_arm(tr: &ArmTrajectory) -> Self {
        let n = tr.n;
        Self {
            t: tr.t.clone(),
            e: tr.per_joint(&tr.e),
            bound: tr.per_joint(&tr.bound),
            upper: tr.per_joint(&tr.upper),
            lower: tr.per_joint(&tr.lower),
            tau: tr.per_joint(&tr.tau),
            voltage: vec![Vec::new(); n],
        }
    }
}

/// The whole number of sample periods nearest 5 ms (at least one): the figures' log period.
fn about_5_ms(sample_period: f64) -> f64 {
    sample_period * (0.005 / sample_period).round().max(1.0)
}

/// What a tune's outputs need of one kind of arm (module docs).
pub trait Reported: Tunable + Shown + Sized {
    /// The tuning problem of `config` as `tune` runs it, with its benchmark checked against the
    /// base (so a run that would fail after tuning fails before it starts).
    fn problem(config: TuneConfig) -> Result<Problem<Self>, TunerError>;

    /// `tuned.toml`: the tuned controller on the nominal scenario, logging as the base does.
    fn tuned_config(problem: &Problem<Self>, x: &[f64]) -> Result<Self::Config, TunerError>;

    /// A config as the TOML `simulate` reads back.
    fn toml(config: &Self::Config) -> Result<String, TunerError>;

    /// The paper's gains on the nominal scenario (as `tuned_config` for the tuned ones).
    fn paper_config(problem: &Problem<Self>) -> Result<Self::Config, TunerError>;

    /// A rollout of `config` logged about every 5 ms; `None` when it does not run.
    fn traces(config: &Self::Config) -> Option<Traces>;

    /// The tuned gains on the final falsification's worst point, as the search evaluated it
    /// (without stopping at a breach).
    fn worst_traces(problem: &Problem<Self>, x: &[f64], worst: &FalsifySummary) -> Option<Traces>;

    /// Whether the base drives DC motors (the report then draws their voltages).
    fn has_voltages(config: &Self::Config) -> bool;

    /// The minimum-torque benchmark on the nominal scenario (`None` when off).
    fn benchmark(problem: &Problem<Self>, x: &[f64]) -> Result<Option<Benchmark>, TunerError>;

    /// `simulate` flag that reruns `tuned.toml`.
    const SIMULATE: &'static str;
}

impl Reported for TwoLink {
    const SIMULATE: &'static str = "--config";

    fn problem(config: TuneConfig) -> Result<Problem, TunerError> {
        crate::benchmark::problem(config)
    }

    fn tuned_config(problem: &Problem, x: &[f64]) -> Result<Config, TunerError> {
        let mut cfg = problem.candidate_config(x)?;
        problem.scenarios[0].deviation.apply(&mut cfg)?;
        cfg.sim.log_period = problem.paper.sim.log_period;
        cfg.sim.stop_on_breach = problem.paper.sim.stop_on_breach;
        // The RBF layout and M_n follow the reference (as they do for every drawn scenario), so a
        // user who changes the reference of tuned.toml gets the controller the tuner evaluated.
        cfg.controller.follow_reference();
        Ok(cfg)
    }

    fn toml(config: &Config) -> Result<String, TunerError> {
        Ok(config.to_toml())
    }

    fn paper_config(problem: &Problem) -> Result<Config, TunerError> {
        let mut paper = problem.paper.clone();
        problem.scenarios[0].deviation.apply(&mut paper)?;
        Ok(paper)
    }

    fn traces(config: &Config) -> Option<Traces> {
        let mut c = config.clone();
        c.sim.log_period = about_5_ms(c.sim.sample_period);
        let run = Resolved::new(c).and_then(|c| funnelbot_env::simulate(&c)).ok()?;
        run.trajectory.as_ref().map(Traces::of_two_link)
    }

    fn worst_traces(problem: &Problem, x: &[f64], worst: &FalsifySummary) -> Option<Traces> {
        let mut c =
            TwoLink::evaluation_config(&problem.candidate_config(x).ok()?, worst.worst_deviation.as_ref()?).ok()?;
        c.sim.stop_on_breach = false;
        Self::traces(&c)
    }

    fn has_voltages(config: &Config) -> bool {
        matches!(config.actuator, funnelbot_env::actuator::ActuatorConfig::DcMotor { .. })
    }

    fn benchmark(problem: &Problem, x: &[f64]) -> Result<Option<Benchmark>, TunerError> {
        crate::benchmark::benchmark(problem, Self::tuned_config(problem, x)?, Self::paper_config(problem)?)
    }
}

impl Reported for AnyArm {
    const SIMULATE: &'static str = "--arm";

    fn problem(config: TuneConfig) -> Result<Problem<AnyArm>, TunerError> {
        crate::benchmark::problem(config)
    }

    fn tuned_config(problem: &Problem<AnyArm>, x: &[f64]) -> Result<ArmConfig, TunerError> {
        let mut cfg = AnyArm::apply(&problem.candidate_config(x)?, &problem.scenarios[0].deviation)?;
        cfg.sim.log_period = problem.paper.sim.log_period;
        cfg.sim.stop_on_breach = problem.paper.sim.stop_on_breach;
        Ok(cfg)
    }

    fn toml(config: &ArmConfig) -> Result<String, TunerError> {
        crate::arm::arm_toml(config)
    }

    fn paper_config(problem: &Problem<AnyArm>) -> Result<ArmConfig, TunerError> {
        Ok(AnyArm::apply(&problem.paper, &problem.scenarios[0].deviation)?)
    }

    fn traces(config: &ArmConfig) -> Option<Traces> {
        let mut c = config.clone();
        c.sim.log_period = about_5_ms(c.sim.sample_period);
        let run = simulate_arm(&c).ok()?;
        run.trajectory.as_ref().map(Traces::of_arm)
    }

    fn worst_traces(problem: &Problem<AnyArm>, x: &[f64], worst: &FalsifySummary) -> Option<Traces> {
        let point = worst.worst_arm_deviation.as_ref()?;
        let mut c = AnyArm::evaluation_config(&problem.candidate_config(x).ok()?, point).ok()?;
        c.sim.stop_on_breach = false;
        Self::traces(&c)
    }

    fn has_voltages(_: &ArmConfig) -> bool {
        false
    }

    fn benchmark(problem: &Problem<AnyArm>, x: &[f64]) -> Result<Option<Benchmark>, TunerError> {
        crate::benchmark::arm_benchmark(problem, Self::tuned_config(problem, x)?, Self::paper_config(problem)?)
    }
}

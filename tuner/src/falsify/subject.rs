//! What a falsification is searched around: one kind of arm ([`Subject`]), its complete config,
//! the point of the box that deviates it and the metrics of its rollouts. Two implement it: the
//! 2-link arm ([`TwoLink`]: [`Config`], [`Deviation`], the lockstep engine) and any serial arm
//! ([`AnyArm`]: [`ArmConfig`], [`ArmDeviation`], the n-joint lockstep engine). The search,
//! the score and the report are the same for both.

use std::fmt::Debug;

use funnelbot_env::arm::{ArmConfig, ArmDeviation, ArmMetrics};
use funnelbot_env::batch::simulate_arm_batch;
use funnelbot_env::uncertainty::Dimension;
use funnelbot_env::{Breach, Config, Deviation, Error as EnvError, Metrics, Resolved, Uncertainty, simulate_batch};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::TunerError;

/// What the falsifier reads of a rollout's metrics to find its robustness and kind.
#[derive(Clone, Copy, Debug)]
pub struct Outcome {
    /// min over joints of the spec funnel's least relative margin (F − |e|)/F, in dense time
    /// (a lower bound over every control interval).
    pub min_margin: f64,
    /// The same at the control ticks only (≥ `min_margin`), for comparison.
    pub sampled_margin: f64,
    pub diverged: bool,
    pub breach: Option<Breach>,
    /// A joint reached its position limit (an n-joint arm's run stops there).
    pub joint_limit: bool,
}

/// One kind of arm the falsifier can search around (module docs).
pub trait Subject: Send + Sync + 'static {
    /// A complete simulate config.
    type Config: Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync;
    /// A point of the box, as applied to a config.
    type Point: Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync;
    /// What a rollout reports.
    type Metrics: Clone + Debug + Default + PartialEq + Serialize + DeserializeOwned + Send + Sync;

    /// The job kind a worker rebuilds such a falsification from ([`crate::jobs`]).
    const JOB: &'static str;

    /// The box's varying dimensions around `config` (per-joint fields: one per joint).
    fn dimensions(config: &Self::Config, uncertainty: &Uncertainty) -> Result<Vec<Dimension>, TunerError>;

    /// The point at u (one coordinate in [0, 1] per dimension).
    fn point(config: &Self::Config, uncertainty: &Uncertainty, u: &[f64]) -> Result<Self::Point, TunerError>;

    /// The point that changes nothing.
    fn unchanged(config: &Self::Config) -> Result<Self::Point, TunerError>;

    /// `point` applied to `config`, nothing else changed.
    fn apply(config: &Self::Config, point: &Self::Point) -> Result<Self::Config, EnvError>;

    /// `config` with `point` applied, stopping at the first breach and logging nothing: the
    /// config a point is simulated with, which `simulate` reproduces bit for bit.
    fn evaluation_config(config: &Self::Config, point: &Self::Point) -> Result<Self::Config, TunerError>;

    /// Whether `config` builds; `Err` is bad input (not a counterexample).
    fn check(config: &Self::Config) -> Result<(), TunerError>;

    /// Simulate `configs` in order: each its metrics or the config's refusal.
    fn simulate(configs: Vec<Self::Config>) -> Vec<Result<Self::Metrics, EnvError>>;

    /// What the robustness and kind follow from.
    fn outcome(metrics: &Self::Metrics) -> Outcome;

    /// Whether every number of the metrics is finite (what a driver checks of metrics it did
    /// not compute).
    fn is_finite(metrics: &Self::Metrics) -> bool;
}

/// The 2-link arm of the paper: [`Config`], [`Deviation`], rollouts on the lockstep engine.
#[derive(Clone, Copy, Debug)]
pub struct TwoLink;

impl Subject for TwoLink {
    type Config = Config;
    type Point = Deviation;
    type Metrics = Metrics;
    const JOB: &'static str = "falsify";

    fn dimensions(_: &Config, uncertainty: &Uncertainty) -> Result<Vec<Dimension>, TunerError> {
        Ok(uncertainty.dimensions())
    }

    fn point(_: &Config, uncertainty: &Uncertainty, u: &[f64]) -> Result<Deviation, TunerError> {
        Ok(uncertainty.at(u)?)
    }

    fn unchanged(_: &Config) -> Result<Deviation, TunerError> {
        Ok(Deviation::none())
    }

    fn apply(config: &Config, point: &Deviation) -> Result<Config, EnvError> {
        let mut cfg = config.clone();
        point.apply(&mut cfg)?;
        Ok(cfg)
    }

    fn evaluation_config(config: &Config, point: &Deviation) -> Result<Config, TunerError> {
        let mut cfg = Self::apply(config, point)?;
        cfg.sim.stop_on_breach = true;
        cfg.sim.log_period = 0.0;
        Ok(cfg)
    }

    fn check(config: &Config) -> Result<(), TunerError> {
        Resolved::new(Self::evaluation_config(config, &Deviation::none())?)?;
        Ok(())
    }

    /// The configs that resolve run in one batch of the lockstep engine ([`simulate_batch`],
    /// the same bits as one `simulate` each).
    fn simulate(configs: Vec<Config>) -> Vec<Result<Metrics, EnvError>> {
        let mut resolved = Vec::with_capacity(configs.len());
        // Per config: its index in `resolved`, or why it did not resolve.
        let slots: Vec<Result<usize, EnvError>> = configs
            .into_iter()
            .map(|c| {
                Resolved::new(c).map(|r| {
                    resolved.push(r);
                    resolved.len() - 1
                })
            })
            .collect();
        let mut runs: Vec<Option<_>> = simulate_batch(&resolved).into_iter().map(Some).collect();
        slots
            .into_iter()
            .map(|slot| slot.and_then(|k| runs[k].take().expect("each run used once")).map(|run| run.metrics))
            .collect()
    }

    fn outcome(m: &Metrics) -> Outcome {
        Outcome {
            min_margin: m.min_margin[0].min(m.min_margin[1]),
            sampled_margin: m.sampled_min_margin[0].min(m.sampled_min_margin[1]),
            diverged: m.divergence.is_some(),
            breach: m.breach,
            joint_limit: false,
        }
    }

    fn is_finite(m: &Metrics) -> bool {
        m.is_finite()
    }
}

/// Any serial arm: [`ArmConfig`], [`ArmDeviation`], rollouts on the n-joint lockstep engine.
#[derive(Clone, Copy, Debug)]
pub struct AnyArm;

/// The joint count of an arm config's chain.
fn joints(config: &ArmConfig) -> Result<usize, TunerError> {
    Ok(config.chain_config()?.n_joints())
}

impl Subject for AnyArm {
    type Config = ArmConfig;
    type Point = ArmDeviation;
    type Metrics = ArmMetrics;
    const JOB: &'static str = "falsify_arm";

    fn dimensions(config: &ArmConfig, uncertainty: &Uncertainty) -> Result<Vec<Dimension>, TunerError> {
        Ok(uncertainty.dimensions_for(joints(config)?))
    }

    fn point(config: &ArmConfig, uncertainty: &Uncertainty, u: &[f64]) -> Result<ArmDeviation, TunerError> {
        Ok(uncertainty.at_arm(joints(config)?, u)?)
    }

    fn unchanged(config: &ArmConfig) -> Result<ArmDeviation, TunerError> {
        Ok(ArmDeviation::none(joints(config)?))
    }

    fn apply(config: &ArmConfig, point: &ArmDeviation) -> Result<ArmConfig, EnvError> {
        let mut cfg = config.clone();
        point.apply(&mut cfg)?;
        Ok(cfg)
    }

    fn evaluation_config(config: &ArmConfig, point: &ArmDeviation) -> Result<ArmConfig, TunerError> {
        let mut cfg = Self::apply(config, point)?;
        cfg.sim.stop_on_breach = true;
        cfg.sim.log_period = 0.0;
        Ok(cfg)
    }

    fn check(config: &ArmConfig) -> Result<(), TunerError> {
        let cfg = Self::evaluation_config(config, &Self::unchanged(config)?)?;
        funnelbot_env::arm::ArmSim::new(&cfg)?;
        Ok(())
    }

    /// One batch of the n-joint lockstep engine ([`simulate_arm_batch`], the same bits as one
    /// `simulate_arm` each).
    fn simulate(configs: Vec<ArmConfig>) -> Vec<Result<ArmMetrics, EnvError>> {
        simulate_arm_batch(&configs).into_iter().map(|r| r.map(|run| run.metrics)).collect()
    }

    fn outcome(m: &ArmMetrics) -> Outcome {
        Outcome {
            min_margin: m.min_margin.iter().copied().fold(f64::INFINITY, f64::min),
            sampled_margin: m.sampled_min_margin.iter().copied().fold(f64::INFINITY, f64::min),
            diverged: m.divergence.is_some(),
            breach: m.breach,
            joint_limit: m.joint_limit.is_some(),
        }
    }

    fn is_finite(m: &ArmMetrics) -> bool {
        m.is_finite()
    }
}

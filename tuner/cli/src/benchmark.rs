//! The minimum-torque benchmark as a tune uses it: its settings from `tune.toml`'s
//! `[benchmark]`, the check that a tuning problem's benchmark can be set up (made before any
//! rollout), and its errors as the tuner's (the same messages and exit codes).

use funnelbot_mintorque::{MinTorqueError, MinTorqueSettings};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::{BenchmarkConfig, TuneConfig};

/// The benchmark's settings for a problem with margin `margin` (the tuner's own).
pub fn settings(benchmark: &BenchmarkConfig, margin: f64) -> MinTorqueSettings {
    MinTorqueSettings { dt: benchmark.dt, margin, ..Default::default() }
}

/// The tuning problem of `config`, with its benchmark checked against the base config (grid,
/// ranges) when it is enabled: a run that would fail after tuning fails before it starts.
pub fn problem(config: TuneConfig) -> Result<Problem, TunerError> {
    let problem = Problem::new(config)?;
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

//! funnelbot-tuner: the search for gains that use the least torque and never leave the funnel.
//!
//! - CMA-ES is the crate `funnelbot-cmaes`; figures are drawn by `funnelbot-plot`.
//! - [`tune_config`]: `tune.toml`, its tables, defaults and checks; [`problem`]: the tuning
//!   problem: parameters, scenario sets drawn from env's uncertainty box, feasibility; [`run`]:
//!   optimisation, checkpoints, held-out evaluation.
//! - [`evaluator`]: where the rollouts run: cells of a job, evaluated locally with rayon or
//!   by the workers of a cluster (`funnelbot.distributed`), with the same results; [`jobs`]:
//!   the jobs a worker can rebuild.
//! - [`falsify`]: the worst-case search of an uncertainty box for funnel breaches (robustness,
//!   corners, covering designs, local and broad CMA-ES); [`rounds`]: counterexample-guided
//!   tuning, CMA-ES and falsification in turn until the falsifier finds nothing.
//! - [`mintorque`]: the minimum-torque benchmark (sequential convex programming; its QPs by a Riccati interior-point method, clarabel as the fallback).
//! - [`report`]: `result.json`, `report.md`, `tuned.toml` and the figures.
//! - [`io`]: files in and out (layered configs, torque tables, CSVs, the atomic writer);
//!   [`cli`]: what the binaries in `src/bin/` share; [`commands`]: `tune` and `falsify` as
//!   library functions (the binaries and the Python cluster entry points call them).

pub mod cli;
pub mod commands;
mod error;
pub mod evaluator;
pub mod falsify;
pub mod io;
pub mod jobs;
pub mod mintorque;
pub mod problem;
pub mod report;
pub mod rounds;
pub mod run;
pub mod tune_config;

pub use error::TunerError;

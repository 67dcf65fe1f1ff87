//! funnelbot-tuner: the search for gains that use the least torque and never leave the funnel.
//!
//! - [`cmaes`]: CMA-ES as an argmin solver (bounded, IPOP, Deb ranking or augmented Lagrangian).
//! - [`tune_config`]: `tune.toml`, its tables, defaults and checks; [`problem`]: the tuning
//!   problem: parameters, scenario sets drawn from env's uncertainty box, feasibility; [`run`]:
//!   optimisation, checkpoints, held-out evaluation.
//! - [`falsify`]: the worst-case search of an uncertainty box for funnel breaches (robustness,
//!   corners, covering designs, local and broad CMA-ES); [`rounds`]: counterexample-guided
//!   tuning, CMA-ES and falsification in turn until the falsifier finds nothing.
//! - [`mintorque`]: the minimum-torque benchmark (sequential convex programming on clarabel).
//! - [`report`]: `result.json`, `report.md`, `tuned.toml`; [`plot`]: a thin layer on plotters.
//! - [`io`]: files in and out (layered configs, torque tables, CSVs, the atomic writer);
//!   [`cli`]: what the binaries in `src/bin/` share.

pub mod cli;
pub mod cmaes;
mod error;
pub mod falsify;
pub mod io;
pub mod mintorque;
pub mod plot;
pub mod problem;
pub mod report;
pub mod rounds;
pub mod run;
pub mod tune_config;

pub use error::TunerError;

//! funnelbot-tuner: the search for gains that use the least torque and never leave the funnel.
//!
//! - [`tune_config`]: `tune.toml`, its tables, defaults and checks; [`problem`]: the tuning
//!   problem: parameters, scenario sets drawn from env's uncertainty box, feasibility; [`run`]:
//!   optimisation (CMA-ES, the crate `funnelbot-cmaes`), checkpoints, held-out evaluation.
//! - [`evaluator`]: where the rollouts run: cells of a job, evaluated locally with rayon or
//!   by the workers of a cluster (`funnelbot.distributed`), with the same results; [`jobs`]:
//!   the jobs a worker can rebuild.
//! - [`falsify`]: the worst-case search of an uncertainty box for funnel breaches (robustness,
//!   corners, covering designs, local and broad CMA-ES); [`rounds`]: counterexample-guided
//!   tuning, CMA-ES and falsification in turn until the falsifier finds nothing.
//! - [`files`]: the one reader of inputs and the one (atomic) writer of outputs.
//!
//! Above it, the crate `funnelbot-cli` holds the commands, their reports and figures, and the
//! minimum-torque benchmark's use (`funnelbot-mintorque`); the Python binding's cluster workers
//! need only this crate.

mod error;
pub mod evaluator;
pub mod falsify;
pub mod files;
pub mod jobs;
pub mod problem;
pub mod rounds;
pub mod run;
pub mod tune_config;

pub use error::TunerError;

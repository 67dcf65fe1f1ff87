//! funnelbot-tuner: CMA-ES on argmin, tuning problems, reports and the thin binaries.

pub mod bound;
pub mod cmaes;
mod error;
pub mod io;
pub mod plot;

pub use error::TunerError;
pub mod problem;
pub mod report;
pub mod run;

//! The closed list of jobs a worker can be handed: read back from the text a driver's
//! [`crate::evaluator::Batch::job`] sent, rebuilt with the driver's own checks, and run on the
//! cells it is given. Above both jobs (the tuning problem, the falsification); neither names it.

use serde::Deserialize;

use funnelbot_env::arm::ArmConfig;
use funnelbot_env::{Config, Uncertainty};

use crate::error::TunerError;
use crate::evaluator::evaluate_json;
use crate::falsify::{AnyArm, Context, TwoLink};
use crate::problem::Problem;
use crate::tune_config::TuneConfig;

/// A job's description as [`crate::evaluator::Job::describe`] writes it.
#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum Description {
    Tune { config: Box<TuneConfig> },
    TuneArm { config: Box<TuneConfig> },
    Falsify { config: Box<Config>, uncertainty: Box<Uncertainty> },
    FalsifyArm { config: Box<ArmConfig>, uncertainty: Box<Uncertainty> },
}

/// A job rebuilt on a worker from its description.
pub enum Worker {
    Tune(Box<Problem>),
    TuneArm(Box<Problem<AnyArm>>),
    Falsify(Box<Context>),
    FalsifyArm(Box<Context<AnyArm>>),
}

impl Worker {
    /// Rebuild a job from its text; the same checks the driver made, so a job the driver built
    /// builds here.
    pub fn from_text(text: &str) -> Result<Self, TunerError> {
        let job: Description = toml::from_str(text)
            .map_err(|e| TunerError::invalid("job", e, "a job written by funnelbot's driver (same version)"))?;
        Ok(match job {
            Description::Tune { config } => Worker::Tune(Box::new(Problem::<TwoLink>::new(*config)?)),
            Description::TuneArm { config } => Worker::TuneArm(Box::new(Problem::<AnyArm>::new(*config)?)),
            Description::Falsify { config, uncertainty } => {
                Worker::Falsify(Box::new(Context::new(*config, *uncertainty)?))
            }
            Description::FalsifyArm { config, uncertainty } => {
                Worker::FalsifyArm(Box::new(Context::new(*config, *uncertainty)?))
            }
        })
    }

    /// Evaluate cells given as JSON texts, in parallel in the caller's rayon pool (as
    /// [`crate::evaluator::Local`]); the answers (each cell with its result) as JSON texts, in
    /// order.
    pub fn evaluate_json(&self, cells: &[String]) -> Result<Vec<String>, TunerError> {
        match self {
            Worker::Tune(p) => evaluate_json(&**p, cells),
            Worker::TuneArm(p) => evaluate_json(&**p, cells),
            Worker::Falsify(c) => evaluate_json(&**c, cells),
            Worker::FalsifyArm(c) => evaluate_json(&**c, cells),
        }
    }
}

//! The tuner crate's error type; binaries map it to exit codes (2: bad input, 1: failure).

use std::path::PathBuf;

/// Everything the tuner and the binaries can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TunerError {
    /// An invalid simulation config.
    #[error(transparent)]
    Config(#[from] funnelbot_env::Error),
    /// An invalid config inside a named file.
    #[error("{}: {source}", path.display())]
    InFile { path: PathBuf, source: funnelbot_env::Error },
    /// Wrong use of the command line or the tuning config.
    #[error("{0}")]
    Usage(String),
    /// A malformed torque table.
    #[error("{}:{line}: {message}", path.display())]
    Table { path: PathBuf, line: usize, message: String },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A checkpoint that cannot be resumed: the field, the value found and what was expected.
    #[error("{}: cannot resume: `{field}` = {value}; expected {expected}", path.display())]
    Checkpoint { path: PathBuf, field: String, value: String, expected: String },
    /// The optimiser failed.
    #[error("optimiser: {0}")]
    Optimiser(String),
    /// No candidate satisfied the funnel constraint.
    #[error("no feasible point found: {0}")]
    Infeasible(String),
}

impl TunerError {
    /// Exit code: 2 for bad input, 1 for failures.
    pub fn exit_code(&self) -> i32 {
        match self {
            TunerError::Config(_)
            | TunerError::InFile { .. }
            | TunerError::Usage(_)
            | TunerError::Table { .. }
            | TunerError::Checkpoint { .. } => 2,
            _ => 1,
        }
    }
}

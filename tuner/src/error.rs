//! The tuner crate's error type; binaries map it to exit codes (2: bad input, 1: failure).

use std::fmt::Display;
use std::path::PathBuf;

/// Everything the tuner and the binaries can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TunerError {
    /// An invalid simulation config.
    #[error(transparent)]
    Config(#[from] funnelbot_env::Error),
    /// An invalid simulation config inside a named file.
    #[error("{}: {source}", path.display())]
    InFile { path: PathBuf, source: funnelbot_env::Error },
    /// A tuning-config (`tune.toml`), checkpoint or command-line value outside its allowed range;
    /// `field` is its dotted path (`search.budget`, `scenarios.count`, `--threads`).
    #[error("invalid `{field}` = {value}: expected {expected}")]
    InvalidField { field: String, value: String, expected: String },
    /// A file that is not valid TOML / JSON, or does not fit the schema it must have.
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    /// A combination of command-line flags that does not make sense.
    #[error("{0}")]
    Usage(String),
    /// A malformed torque table.
    #[error("{}:{line}: {message}", path.display())]
    Table { path: PathBuf, line: usize, message: String },
    /// An input file (`--config`, `tune.toml`, `--resume DIR`'s checkpoint) that cannot be read:
    /// missing, a directory, unreadable, not text.
    #[error("cannot read {}: {problem}; expected {expected}", path.display())]
    Input { path: PathBuf, problem: String, expected: String },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// An output directory another run is using, or holding another run's files.
    #[error("output directory {}: {message}", path.display())]
    OutputDir { path: PathBuf, message: String },
    /// A checkpoint that cannot be resumed: the field, the value found and what was expected.
    #[error("{}: cannot resume: `{field}` = {value}; expected {expected}", path.display())]
    Checkpoint { path: PathBuf, field: String, value: String, expected: String },
    /// The worker thread pool could not be started.
    #[error("could not start {threads} worker threads: {message}")]
    ThreadPool { threads: usize, message: String },
    /// An output could not be serialised (a bug, not bad input).
    #[error("could not serialise {what}: {message}")]
    Serialize { what: &'static str, message: String },
    /// A figure could not be drawn or encoded (the drawing library's message).
    #[error("plot {}: {message}", path.display())]
    Figure { path: PathBuf, message: String },
    /// The optimiser or the benchmark's QP solver failed numerically.
    #[error("optimiser: {0}")]
    Optimiser(String),
    /// No candidate satisfied the funnel constraint.
    #[error("no feasible point found: {0}")]
    Infeasible(String),
    /// An evaluator (a cluster's workers) failed or returned results that do not fit the cells
    /// it was given.
    #[error("evaluator: {0}")]
    Evaluator(String),
    /// Stopped by the user (Ctrl-C) between two batches of rollouts; a tune's last checkpoint
    /// stands and `--resume` continues from it.
    #[error("interrupted (Ctrl-C); a tune continues from its last checkpoint with --resume DIR")]
    Interrupted,
}

/// argmin's own failures (not the batch function's, which keep their kind) are optimiser failures.
impl From<argmin::core::Error> for TunerError {
    fn from(e: argmin::core::Error) -> Self {
        TunerError::Optimiser(e.to_string())
    }
}

impl TunerError {
    /// A value outside its allowed range: the field's dotted path, the value, what is allowed.
    pub fn invalid(field: impl Into<String>, value: impl Display, expected: impl Into<String>) -> Self {
        TunerError::InvalidField { field: field.into(), value: value.to_string(), expected: expected.into() }
    }

    /// An input file that could not be read (`e`), with what it should have been.
    pub fn input(path: &std::path::Path, e: &std::io::Error, expected: impl Into<String>) -> Self {
        let problem = match e.kind() {
            std::io::ErrorKind::NotFound => "no such file".to_string(),
            std::io::ErrorKind::PermissionDenied => "permission denied".to_string(),
            std::io::ErrorKind::IsADirectory => "it is a directory".to_string(),
            std::io::ErrorKind::InvalidData => "not UTF-8 text".to_string(),
            _ => e.to_string(),
        };
        TunerError::Input { path: path.to_path_buf(), problem, expected: expected.into() }
    }

    /// A serde (or other) failure while writing `what`.
    pub fn serialize(what: &'static str, e: impl Display) -> Self {
        TunerError::Serialize { what, message: e.to_string() }
    }

    /// Exit code: 2 for bad input, 130 for an interruption (128 + SIGINT, as a shell reports
    /// it), 1 for failures.
    pub fn exit_code(&self) -> i32 {
        match self {
            TunerError::Config(_)
            | TunerError::InFile { .. }
            | TunerError::InvalidField { .. }
            | TunerError::Parse { .. }
            | TunerError::Usage(_)
            | TunerError::Table { .. }
            | TunerError::Input { .. }
            | TunerError::OutputDir { .. }
            | TunerError::Checkpoint { .. } => 2,
            TunerError::Interrupted => 130,
            _ => 1,
        }
    }
}

//! The crate's one error type. Breaches and divergence are *outcomes* of a rollout, reported
//! in its metrics, not errors.

use std::fmt::Display;

/// Everything that can go wrong building or running a simulation.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A config value is out of its allowed range.
    #[error("invalid `{field}` = {value}: expected {expected}")]
    InvalidField { field: String, value: String, expected: String },
    /// The initial error is outside the funnel, where the error variable is undefined.
    #[error(
        "initial error of joint {joint} is {error:?} rad, outside its funnel `{funnel}` (bound {bound:?} rad at t = 0): \
         choose |initial.error| < F(0) or widen the funnel"
    )]
    InitialErrorOutsideFunnel { joint: usize, error: f64, bound: f64, funnel: String },
    /// The TOML text could not be read into the config schema.
    #[error("config: {message}")]
    Parse { message: String },
    /// `--preset` / `extends` / `plant.preset` named something that does not exist.
    #[error("unknown {what} `{name}`; known: {known}")]
    UnknownPreset { what: &'static str, name: String, known: String },
    /// An error inside one named source of a config (a `--config` file, Python's `config_toml`).
    #[error("{name}: {error}")]
    InSource { name: String, error: Box<Error> },
}

impl Error {
    pub(crate) fn invalid(field: impl Display, value: impl Display, expected: impl Into<String>) -> Self {
        Error::InvalidField { field: field.to_string(), value: value.to_string(), expected: expected.into() }
    }

    /// The config field the error is about, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Error::InvalidField { field, .. } => Some(field),
            Error::InitialErrorOutsideFunnel { .. } => Some("initial.error"),
            Error::InSource { error, .. } => error.field(),
            _ => None,
        }
    }
}

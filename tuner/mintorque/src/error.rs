//! The benchmark's error type; a caller maps it to its own (the `mintorque` binary: exit code 2
//! for bad input, 1 for failures).

use std::fmt::Display;

/// Everything [`crate::minimum_torque`] and [`crate::check`] can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MinTorqueError {
    /// The scenario's config is invalid.
    #[error(transparent)]
    Config(#[from] funnelbot_env::Error),
    /// A setting, or the scenario's grid, outside its allowed range; `field` is its dotted path
    /// (`benchmark.dt`).
    #[error("invalid `{field}` = {value}: expected {expected}")]
    InvalidField { field: String, value: String, expected: String },
    /// No trajectory keeps the funnel with margin (the initial error is outside it, or the
    /// violation stays at the largest penalty).
    #[error("no feasible point found: {0}")]
    Infeasible(String),
    /// A numerical failure of the iteration or its QP solvers.
    #[error("optimiser: {0}")]
    Optimiser(String),
}

impl MinTorqueError {
    /// A value outside its allowed range: the field's dotted path, the value, what is allowed.
    pub fn invalid(field: impl Into<String>, value: impl Display, expected: impl Into<String>) -> Self {
        MinTorqueError::InvalidField { field: field.into(), value: value.to_string(), expected: expected.into() }
    }
}

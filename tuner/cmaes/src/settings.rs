//! The solver's one configuration surface: [`Settings`], each default written once in
//! [`Default`], checked by [`Settings::validate`], which [`CmaEs::new`](super::CmaEs::new) calls.
//! Build it with struct-update syntax: `Settings { seed: 3, ..Settings::default() }`.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::CmaesError;
use super::real;

/// Default initial step size: a quarter of the width of a `[0, 10]` box.
pub const DEFAULT_SIGMA0: f64 = 2.5;
/// Default `tol_x` relative to σ0.
pub const DEFAULT_TOL_X_REL: f64 = 1e-11;
/// Default `tol_fun`.
pub const DEFAULT_TOL_FUN: f64 = 1e-12;
/// Default limit on the condition number of C.
pub const DEFAULT_MAX_CONDITION: f64 = 1e14;
/// Most IPOP restarts allowed: λ doubles at each, so 2³⁰ λ₀ is already far past any budget.
pub const MAX_IPOP_RESTARTS: usize = 30;
/// Largest initial λ: one generation holds λ samples of n numbers and C costs λ n² per update;
/// a million candidates per generation is far past any budget this crate is used with.
pub const MAX_POPULATION_SIZE: usize = 1_000_000;

/// How candidates are ranked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ranking {
    /// Deb's rules: feasible beats infeasible; feasible by objective; infeasible by violation
    /// (then objective); ties by sample index.
    #[default]
    Deb,
    /// f + P(g) with adaptive Lagrange coefficients (see [`super::lagrangian`]); ties by Deb,
    /// then index.
    AugmentedLagrangian,
}

/// Where an IPOP restart puts the new mean.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum RestartMean {
    /// Uniformly at random in the box (drawn from the solver's RNG); x0 when there are no bounds.
    #[default]
    Uniform,
    /// Always x0.
    X0,
}

/// Settings of a run. Every field has a default (see [`Default`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Initial step size σ0 (> 0). Default 2.5: a quarter of a `[0, 10]` box.
    pub sigma0: f64,
    /// Initial λ (2 ≤ λ ≤ [`MAX_POPULATION_SIZE`]); `None` = 4 + ⌊3 ln n⌋.
    pub population_size: Option<usize>,
    /// RNG seed.
    pub seed: u64,
    /// Ranking mode.
    pub ranking: Ranking,
    /// Evaluation budget (≥ 1); `None` = unlimited. The run stops when the next generation
    /// would exceed it.
    pub max_evaluations: Option<u64>,
    /// Number of IPOP restarts allowed (λ doubles each restart; ≤ [`MAX_IPOP_RESTARTS`]).
    pub ipop_restarts: usize,
    /// Mean of a restarted run.
    pub restart_mean: RestartMean,
    /// Absolute TolX (≥ 0; 0 disables); `None` = 10⁻¹¹ σ0.
    pub tol_x: Option<f64>,
    /// TolFun (≥ 0; 0 disables).
    pub tol_fun: f64,
    /// Maximal condition number of C (> 1; +∞ disables).
    #[serde(with = "real")]
    pub max_condition: f64,
    /// Stop once the best feasible objective is ≤ target (finite).
    pub target: Option<f64>,
    /// Stop once converged (see [`Converged`]); `None` (the default) never stops for it.
    pub converged: Option<Converged>,
    /// AL mode only: rank by Deb's rules (i.e. by violation) until the first feasible point of
    /// the whole run is found, and only then start the augmented Lagrangian (pycma's
    /// `ConstrainedFitnessAL(find_feasible_first=True)`; pycma's default is `False`).
    pub find_feasible_first: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            sigma0: DEFAULT_SIGMA0,
            population_size: None,
            seed: 0,
            ranking: Ranking::Deb,
            max_evaluations: None,
            ipop_restarts: 0,
            restart_mean: RestartMean::Uniform,
            tol_x: None,
            tol_fun: DEFAULT_TOL_FUN,
            max_condition: DEFAULT_MAX_CONDITION,
            target: None,
            converged: None,
            find_feasible_first: true,
        }
    }
}

fn invalid(setting: &'static str, value: impl fmt::Display, requirement: &'static str) -> CmaesError {
    CmaesError::InvalidSetting { setting, value: value.to_string(), requirement }
}

impl Settings {
    /// Checks every field; the error names the field, the value and the allowed range.
    pub fn validate(&self) -> Result<(), CmaesError> {
        if !(self.sigma0.is_finite() && self.sigma0 > 0.0) {
            return Err(invalid("sigma0", self.sigma0, "must be finite and > 0"));
        }
        if let Some(l) = self.population_size
            && !(2..=MAX_POPULATION_SIZE).contains(&l)
        {
            return Err(invalid("population_size", l, "must be >= 2 and <= 1000000"));
        }
        if self.max_evaluations == Some(0) {
            return Err(invalid("max_evaluations", 0, "must be >= 1"));
        }
        if let Some(t) = self.tol_x
            && !(t.is_finite() && t >= 0.0)
        {
            return Err(invalid("tol_x", t, "must be finite and >= 0"));
        }
        if !(self.tol_fun.is_finite() && self.tol_fun >= 0.0) {
            return Err(invalid("tol_fun", self.tol_fun, "must be finite and >= 0"));
        }
        if self.max_condition.is_nan() || self.max_condition <= 1.0 {
            return Err(invalid("max_condition", self.max_condition, "must be > 1 (may be +inf to disable)"));
        }
        if let Some(t) = self.target
            && !t.is_finite()
        {
            return Err(invalid("target", t, "must be finite"));
        }
        if let Some(c) = &self.converged {
            c.validate()?;
        }
        if self.ipop_restarts > MAX_IPOP_RESTARTS {
            return Err(invalid("ipop_restarts", self.ipop_restarts, "must be <= 30 (lambda doubles each restart)"));
        }
        Ok(())
    }

    /// Absolute TolX.
    pub(super) fn tol_x(&self) -> f64 {
        self.tol_x.unwrap_or(DEFAULT_TOL_X_REL * self.sigma0)
    }
}

/// The convergence stop: the whole solver ends (no IPOP restart) once, after a generation,
///
/// * the best feasible objective of the run improved by at most `tolerance` relative to its
///   magnitude over the last `window` evaluations (a feasible point existed `window` evaluations
///   ago), and
/// * σ ≤ `sigma` · σ0 (the distribution has contracted: a flat curve while σ is still large is
///   exploration, not convergence).
///
/// Unlike pycma's Stagnation rule (a window of at least 120 generations, which a budget of a few
/// hundred generations never reaches), this reads the quantity the caller is after, the best
/// feasible objective, over a window counted in evaluations; the budget stays the cap.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Converged {
    /// Evaluations over which the best feasible objective must stay flat (≥ 1).
    pub window: u64,
    /// Largest relative improvement that still counts as flat (≥ 0, finite).
    pub tolerance: f64,
    /// Largest σ/σ0 (> 0, finite; a large value drops the σ condition).
    pub sigma: f64,
}

impl Converged {
    fn validate(&self) -> Result<(), CmaesError> {
        if self.window == 0 {
            return Err(invalid("converged.window", 0, "must be >= 1 evaluation"));
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(invalid("converged.tolerance", self.tolerance, "must be finite and >= 0"));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(invalid("converged.sigma", self.sigma, "must be finite and > 0"));
        }
        Ok(())
    }
}

/// λ = smallest multiple of `threads` that is ≥ 4 + ⌊3 ln n⌋ (`n`, `threads` of 0 count as 1).
pub fn default_population_size(n: usize, threads: usize) -> usize {
    let n = n.max(1);
    let threads = threads.max(1);
    let base = 4 + (3.0 * (n as f64).ln()).floor() as usize;
    base.div_ceil(threads) * threads
}

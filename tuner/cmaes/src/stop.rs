//! Stop rules, as in pycma and Hansen (2009, BBOB). A (re)start ends on the first rule that
//! holds after a generation; [`super::restart`] then restarts (IPOP) or stops the solver.
//!
//! * Numerical: non-finite mean, σ ≤ 0 or non-finite, or non-finite C.
//! * ConditionNumber: cond(C) > `max_condition` (default 10¹⁴), or C not positive definite.
//! * TolX: σ·|p_c,i| < tol_x and σ·√Cᵢᵢ < tol_x for every i (default tol_x = 10⁻¹¹ σ0).
//! * TolUpSigma: σ/σ0 > 10²⁰ √λ_max(C).
//! * TolFun: the range of the best ranking keys of the last 10 + ⌈30n/λ⌉ generations and of all
//!   keys of this generation is < `tol_fun` (10⁻¹²), all of one kind: a Deb key is the objective
//!   of a feasible or the violation of an infeasible candidate, an AL key is f + P.
//! * Stagnation: over the last max(120 + ⌈30n/λ⌉, 20 % of the run) generations (at most
//!   20 000), the medians of the first and of the last 30 % of the generation-best and of the
//!   generation-median *Deb* keys show no improvement. Deb keys in both modes: AL values are not
//!   comparable across generations, since min f + P rises towards f* as λ_AL converges.
//! * Target: the best feasible objective ≤ `target`.
//! * Converged: the best feasible objective flat over the last `converged.window` evaluations
//!   while σ ≤ `converged.sigma` σ0 ([`Converged`](super::settings::Converged)); ends the solver.
//! * Budget: the *next* generation would exceed `max_evaluations`.

use std::cmp::Ordering;
use std::fmt;

use serde::{Deserialize, Serialize};

use super::distribution::Distribution;
use super::rank::{Key, Ranked};
use super::record::Generation;
use super::settings::Settings;

const TOL_UP_SIGMA: f64 = 1e20;
/// Longest key history kept (and longest stagnation window).
pub(super) const STAGNATION_MAX_GENERATIONS: usize = 20_000;

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Stop {
    /// The next generation would exceed the evaluation budget.
    Budget,
    /// All coordinate standard deviations and σ·p_c below `tol_x`.
    TolX,
    /// Range of recent ranking keys below `tol_fun`.
    TolFun,
    /// Condition number of C above the limit (or C lost positive definiteness).
    ConditionNumber,
    /// No improvement of the best and median keys over the stagnation window.
    Stagnation,
    /// σ grew by more than 10²⁰ relative to σ0.
    TolUpSigma,
    /// Non-finite mean, σ or C, or the eigendecomposition failed.
    Numerical,
    /// The best feasible objective reached the target.
    Target,
    /// The best feasible objective was flat over the convergence window with σ contracted.
    Converged,
    /// A run stopped and all allowed IPOP restarts were used.
    MaxRestarts,
}

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Stop::Budget => "CMA-ES: evaluation budget exhausted",
            Stop::TolX => "CMA-ES: TolX reached",
            Stop::TolFun => "CMA-ES: TolFun reached",
            Stop::ConditionNumber => "CMA-ES: condition number of C too large",
            Stop::Stagnation => "CMA-ES: stagnation",
            Stop::TolUpSigma => "CMA-ES: sigma increased too much (TolUpSigma)",
            Stop::Numerical => "CMA-ES: numerical failure",
            Stop::Target => "CMA-ES: target objective reached",
            Stop::Converged => "CMA-ES: converged (best feasible objective flat, sigma contracted)",
            Stop::MaxRestarts => "CMA-ES: all IPOP restarts used",
        };
        f.write_str(s)
    }
}

/// The per-generation keys that TolFun and the stagnation rule read, oldest first.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct KeyHistory {
    /// Best ranking key per generation (TolFun).
    pub(super) best: Vec<Key>,
    /// Best and median Deb keys per generation (stagnation).
    pub(super) deb_best: Vec<Key>,
    pub(super) deb_median: Vec<Key>,
}

impl KeyHistory {
    /// Appends this generation's keys, forgetting the oldest beyond the longest window.
    pub(super) fn push(&mut self, ranked: &Ranked, deb_best: Key, deb_median: Key) {
        self.best.push(ranked.best());
        self.deb_best.push(deb_best);
        self.deb_median.push(deb_median);
        if self.best.len() > STAGNATION_MAX_GENERATIONS {
            self.best.remove(0);
            self.deb_best.remove(0);
            self.deb_median.remove(0);
        }
    }
}

/// The first (re)start-level rule that holds after a generation, if any (Target and Budget are
/// the solver's: they do not depend on the distribution).
pub(super) fn check(
    settings: &Settings,
    dist: &Distribution,
    history: &KeyHistory,
    ranked: &Ranked,
    cond: f64,
) -> Option<Stop> {
    let n = dist.dimension();
    let nf = n as f64;
    let lambda = dist.lambda;
    let finite = dist.sigma.is_finite()
        && dist.sigma > 0.0
        && dist.mean.iter().all(|v| v.is_finite())
        && dist.c.iter().all(|v| v.is_finite());
    if !finite {
        return Some(Stop::Numerical);
    }
    if cond.is_nan() || cond > settings.max_condition {
        return Some(Stop::ConditionNumber);
    }
    let tol_x = settings.tol_x();
    if (0..n).all(|i| dist.sigma * dist.pc[i].abs() < tol_x && dist.sigma * dist.c[i * n + i].sqrt() < tol_x) {
        return Some(Stop::TolX);
    }
    let dmax = dist.d.iter().copied().fold(0.0, f64::max);
    if dist.sigma / settings.sigma0 > TOL_UP_SIGMA * dmax {
        return Some(Stop::TolUpSigma);
    }
    let extra = (30.0 * nf / lambda as f64).ceil() as usize;
    if tol_fun(settings, history, ranked, 10 + extra) {
        return Some(Stop::TolFun);
    }
    if stagnation(history, 120 + extra) {
        return Some(Stop::Stagnation);
    }
    None
}

/// The convergence stop after the generation whose record is last in `history`: the best
/// feasible objective `window` evaluations ago against now, and σ against σ0.
pub(super) fn converged(settings: &Settings, history: &[Generation], sigma: f64) -> bool {
    let (Some(c), Some(last)) = (settings.converged, history.last()) else {
        return false;
    };
    let Some(now) = last.best_feasible_objective else {
        return false;
    };
    let Some(start) = last.evaluations.checked_sub(c.window) else {
        return false;
    };
    // The best feasible objective as it stood `window` evaluations ago: that of the last
    // generation recorded at or before then.
    let then = history.iter().rev().find(|g| g.evaluations <= start).and_then(|g| g.best_feasible_objective);
    match then {
        Some(then) => then - now <= c.tolerance * now.abs() && sigma <= c.sigma * settings.sigma0,
        None => false,
    }
}

/// TolFun over the last `w` generations' best keys and this generation's keys.
fn tol_fun(settings: &Settings, history: &KeyHistory, ranked: &Ranked, w: usize) -> bool {
    if history.best.len() < w {
        return false;
    }
    let keys = &ranked.keys;
    let recent = &history.best[history.best.len() - w..];
    let all = recent.iter().chain(ranked.order.iter().map(|&k| &keys[k]));
    let (mut lo, mut hi) = (ranked.best(), ranked.best());
    let mut same_class = true;
    for k in all {
        same_class &= k.class == lo.class;
        if k.cmp(&lo) == Ordering::Less {
            lo = *k;
        }
        if k.cmp(&hi) == Ordering::Greater {
            hi = *k;
        }
    }
    let range = if lo.same(&hi) { 0.0 } else { hi.value - lo.value };
    same_class && range < settings.tol_fun
}

/// Stagnation once at least `min_len` generations are recorded.
fn stagnation(history: &KeyHistory, min_len: usize) -> bool {
    let len = history.deb_best.len();
    if len < min_len {
        return false;
    }
    let window = min_len.max(len / 5).min(STAGNATION_MAX_GENERATIONS).min(len);
    let k = (0.3 * window as f64).ceil() as usize;
    let stagnant = |h: &[Key]| {
        let h = &h[h.len() - window..];
        let med = |s: &[Key]| {
            let mut v = s.to_vec();
            v.sort_by(|a, b| a.cmp(b));
            v[v.len() / 2]
        };
        let first = med(&h[..k]);
        let last = med(&h[window - k..]);
        last.cmp(&first) != Ordering::Less
    };
    stagnant(&history.deb_best) && stagnant(&history.deb_median)
}

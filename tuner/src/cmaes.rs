//! CMA-ES with constraints, box bounds and IPOP restarts, as an argmin 0.11 [`Solver`].
//!
//! # Algorithm
//! One argmin iteration is one generation of the (μ/μ_w, λ)-CMA-ES of Hansen, *The CMA Evolution
//! Strategy: A Tutorial* (arXiv:1604.00772), with the positive-weight defaults of pycma written
//! down in `shared/tuning.md`:
//!
//! * λ = 4 + ⌊3 ln n⌋ ([`default_population_size`]), μ = ⌊λ/2⌋, w′ᵢ = ln((λ+1)/2) − ln i,
//!   wᵢ = w′ᵢ/Σw′, μ_eff = 1/Σwᵢ²;
//! * c_σ = (μ_eff+2)/(n+μ_eff+5), d_σ = 1 + 2 max(0, √((μ_eff−1)/(n+1)) − 1) + c_σ,
//!   c_c = (4+μ_eff/n)/(n+4+2μ_eff/n), c₁ = 2/((n+1.3)²+μ_eff),
//!   c_μ = min(1−c₁, 2(μ_eff−2+1/μ_eff)/((n+2)²+μ_eff)), E‖N(0,I)‖ ≈ √n(1 − 1/(4n) + 1/(21n²));
//! * sample yₖ = B D zₖ, xₖ = m + σ yₖ; m′ = m + σ Σ wᵢ yᵢ:λ;
//!   p_σ ← (1−c_σ)p_σ + √(c_σ(2−c_σ)μ_eff) C^{−1/2} ȳ; σ ← σ exp(min(1, (c_σ/d_σ)(‖p_σ‖/E‖N‖ − 1)));
//!   h_σ = [‖p_σ‖/√(1−(1−c_σ)^{2(g+1)}) < (1.4 + 2/(n+1)) E‖N‖];
//!   p_c ← (1−c_c)p_c + h_σ √(c_c(2−c_c)μ_eff) ȳ;
//!   C ← (1−c₁−c_μ)C + c₁(p_c p_cᵀ + (1−h_σ)c_c(2−c_c)C) + c_μ Σ wᵢ yᵢ yᵢᵀ.
//!
//! C is decomposed (`nalgebra::SymmetricEigen`) after every generation. When the best and the
//! ⌈0.1 + λ/4⌉-th ranked candidates tie ("flat fitness"), σ is multiplied by exp(0.2 + c_σ/d_σ)
//! as pycma does.
//!
//! # Constraints
//! The problem returns a [`Fitness`]: objective f, graded violation v ≥ 0 (v = 0 ⟺ feasible,
//! v = +∞ for a diverged evaluation) and a signed constraint value g (g ≤ 0 feasible) used only by
//! the augmented Lagrangian. [`Ranking::Deb`] orders candidates by Deb's feasibility rules (no
//! parameters); [`Ranking::AugmentedLagrangian`] ranks by f + P(g) after Atamna et al. (FOGA 2017)
//! as implemented in pycma's `AugmentedLagrangian` (the engine behind `ConstrainedFitnessAL`):
//!
//! * P(g) = λ_AL g + ½ μ_AL g² if μ_AL g ≥ −λ_AL, else −λ_AL²/(2μ_AL);
//! * once per generation, from f and g *at the distribution mean* (evaluated as one extra point in
//!   the same batch, so an AL generation costs λ + 1 evaluations):
//!   λ_AL ← max(0, λ_AL + μ_AL g/5); unless λ_AL was clamped to 0 or the constraint is inactive
//!   (μ_AL g < −λ_AL), μ_AL ← μ_AL χ^{1/4} if μ_AL g² < k₁|Δh|/n or k₂|Δg| < |g_prev|, else
//!   μ_AL ← μ_AL/χ, with χ = 2^{0.2}, k₁ = 3, k₂ = 5, h = f + P(g) (pycma's current defaults);
//! * initial coefficients (pycma's `set_coefficients`, repeated each generation until ≥ 20 % of the
//!   population has g > 0 and ≥ 20 % has g < 0 — |mean sign g| < 0.8 — or for 2 + n generations):
//!   λ_AL = iqr(f)/(n iqr(g) + 10⁻¹¹(iqr f + 1)),
//!   μ_AL = 0.4 iqr(f)/n/(iqr(g) + 10⁻⁶ iqr(g²) + 10⁻¹¹(iqr f + 1)); pycma's extra rules that only
//!   let μ_AL decrease or increase depending on the sign average are left out;
//! * until the first feasible point of the whole run is found, candidates are ranked by Deb's
//!   rules (by violation), as pycma's `ConstrainedFitnessAL(find_feasible_first=True)`; this is
//!   the default here ([`CmaesConfig::find_feasible_first`]), not in pycma.
//!
//! Whatever the ranking, the solver keeps the best *feasible* point seen over the whole run
//! (across restarts), [`CmaEs::best_feasible`], and the Deb-best point,
//! [`CmaEs::least_violating`], which is the answer when nothing feasible was ever found.
//!
//! # Bounds
//! With [`CmaEs::with_bounds`] the distribution lives in an unbounded genotype space and every
//! candidate is mapped into the box by pycma's `BoundTransform` (`BoxConstraintsLinQuadTransformation`):
//! periodic with mirroring, the identity in the interior and quadratic over a margin `a` at
//! each bound, so f∘T stays smooth and an optimum on the boundary is approached at the usual
//! linear rate. Unlike pycma (a = min((u−l)/2, (1+|bound|)/20)) the margin here is
//! a = (u−l)/20 on both sides, which is translation invariant. Only transformed (in-box) points
//! are ever sent to the problem and reported; x0 and restart means are mapped back with the
//! inverse transform.
//!
//! # Restarts and stopping
//! IPOP ([`CmaEs::with_ipop_restarts`]): when a run stops on TolX, TolFun, ConditionNumber,
//! Stagnation, TolUpSigma or a numerical failure, a new run starts with λ doubled, σ = σ0, and a
//! mean drawn uniformly in the box ([`RestartMean::Uniform`], the default; without bounds, or with
//! [`RestartMean::X0`], it restarts from x0). Criteria, as in pycma / Hansen (2009, BBOB):
//! TolX (σ·max(|p_c,i|, √Cᵢᵢ) < tol_x for all i; default 10⁻¹¹σ0), TolFun (range of the best
//! ranking keys of the last 10 + ⌈30n/λ⌉ generations and of all keys of the current generation
//! < 10⁻¹², all of one kind: a Deb key is the objective of a feasible or the violation of an
//! infeasible candidate, an AL key is f + P), condition number of C > 10¹⁴, stagnation (the
//! medians of the first and of the last 30 % of the generation-best and of the generation-median
//! *Deb* keys, in both ranking modes, over the last max(120 + ⌈30n/λ⌉, 20 % of the run)
//! generations show no improvement; AL values are not comparable across generations since
//! min f + P rises towards f* as λ_AL converges), TolUpSigma (σ/σ0 > 10²⁰ √λ_max(C)), a target
//! on the best feasible objective, and the evaluation budget: the run stops when the *next*
//! generation would exceed it.
//!
//! # Determinism
//! One seeded `ChaCha8Rng`; all sampling, ranking and updates are serial; only
//! `Problem::bulk_cost` (rayon, order preserving) runs in parallel. The same seed gives a
//! bit-identical run whatever the thread count.
//!
//! # Checkpoint and resume through argmin
//! The solver holds everything needed to continue (RNG position, distribution, AL coefficients,
//! restart counters, incumbents, evaluation counter, history) and is `Serialize`/`Deserialize`.
//! argmin's `PopulationState` is *not* a good JSON payload: its default `target_cost` is −∞,
//! which serde_json writes as `null` and cannot read back. The recipe is therefore:
//!
//! ```ignore
//! let res = Executor::new(problem, solver).configure(|s| s.max_iters(50)).run()?;
//! let json = serde_json::to_string(&res.solver)?;              // checkpoint
//! let solver: CmaEs = serde_json::from_str(&json)?;            // later
//! let state = solver.resume_state();                           // iter = generations done
//! let res = Executor::new(problem, solver).configure(|_| state).run()?;
//! ```
//!
//! `resume_state` sets `iter` to the number of generations done, so argmin skips `init` and
//! `max_iters` keeps counting generations of the whole run. The continuation is bit-identical to
//! an uninterrupted run (tested below). Non-finite floats are written as the strings `"inf"`,
//! `"-inf"`, `"NaN"` in human-readable formats. With argmin's own `FileCheckpoint` (bincode) the
//! trap of `shared/tuning.md` applies: `run()` loads an existing file first, replacing the
//! configured state and solver, so delete stale files before a fresh run.

use std::cmp::Ordering;
use std::fmt;

use argmin::core::{
    CostFunction, Error, KV, PopulationState, Problem, Solver, State, TerminationReason, TerminationStatus,
};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// argmin state type used by [`CmaEs`].
pub type CmaesState = PopulationState<Vec<f64>, f64>;

/// Default initial step size: a quarter of the width of a `[0, 10]` box.
pub const DEFAULT_SIGMA0: f64 = 2.5;
/// Default `tol_x` relative to σ0.
pub const DEFAULT_TOL_X_REL: f64 = 1e-11;
/// Default `tol_fun`.
pub const DEFAULT_TOL_FUN: f64 = 1e-12;
/// Default limit on the condition number of C.
pub const DEFAULT_MAX_CONDITION: f64 = 1e14;
const TOL_UP_SIGMA: f64 = 1e20;
const AL_CHI: f64 = 1.148_698_354_997_035; // 2^0.2, pycma's `chi_domega`
const AL_K1: f64 = 3.0;
const AL_K2: f64 = 5.0;
const AL_DGAMMA: f64 = 5.0;
const STAGNATION_MAX_GENERATIONS: usize = 20_000;

/// Errors of the CMA-ES settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CmaesError {
    /// A setting is out of range.
    #[error("invalid CMA-ES setting `{setting}` = {value}: {requirement}")]
    InvalidSetting {
        /// Name of the setter / config field.
        setting: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What is required.
        requirement: &'static str,
    },
    /// x0 is empty or has a non-finite entry.
    #[error("invalid CMA-ES x0: {reason}")]
    InvalidX0 {
        /// What is wrong.
        reason: String,
    },
    /// Lower/upper bounds and x0 have different lengths.
    #[error("CMA-ES bounds: lower has {lower} entries, upper has {upper}, x0 has {dimension}; all must match")]
    BoundsLength {
        /// Length of `lower`.
        lower: usize,
        /// Length of `upper`.
        upper: usize,
        /// Length of x0.
        dimension: usize,
    },
    /// A bound pair is not finite or not ordered.
    #[error("CMA-ES bounds at index {index}: need finite lower < upper, got lower = {lower}, upper = {upper}")]
    InvalidBound {
        /// Coordinate index.
        index: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// x0 lies outside the bounds.
    #[error("CMA-ES x0[{index}] = {value} lies outside the bounds [{lower}, {upper}]")]
    X0OutsideBounds {
        /// Coordinate index.
        index: usize,
        /// x0 at that index.
        value: f64,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
}

/// Result of one evaluation.
///
/// * `objective`: the value to minimise.
/// * `violation` ≥ 0: graded constraint violation; 0 means feasible, +∞ a diverged evaluation.
/// * `constraint`: signed constraint value g (g ≤ 0 feasible), used only by
///   [`Ranking::AugmentedLagrangian`]. Problems without a constraint use [`Fitness::feasible`]
///   (g = 0, neutral for the AL). It should agree with `violation` in sign; it is not checked.
///
/// The solver sanitises every value it receives: a NaN objective, violation or constraint, or an
/// objective of +∞, is treated as a diverged evaluation (violation = g = +∞); a negative
/// violation counts as 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fitness {
    /// Objective to minimise.
    #[serde(with = "real")]
    pub objective: f64,
    /// Graded violation, ≥ 0; 0 = feasible; +∞ = diverged.
    #[serde(with = "real")]
    pub violation: f64,
    /// Signed constraint value g (≤ 0 feasible), for the augmented Lagrangian.
    #[serde(with = "real")]
    pub constraint: f64,
}

impl Fitness {
    /// A feasible evaluation (violation 0, g = 0).
    pub fn feasible(objective: f64) -> Self {
        Fitness { objective, violation: 0.0, constraint: 0.0 }
    }

    /// An evaluation with a signed constraint value g; violation = max(0, g).
    pub fn with_constraint(objective: f64, constraint: f64) -> Self {
        Fitness { objective, violation: constraint.max(0.0), constraint }
    }

    /// Full constructor: objective, graded violation ≥ 0, signed constraint value.
    pub fn new(objective: f64, violation: f64, constraint: f64) -> Self {
        Fitness { objective, violation, constraint }
    }

    /// A diverged evaluation: everything +∞.
    pub fn diverged() -> Self {
        Fitness { objective: f64::INFINITY, violation: f64::INFINITY, constraint: f64::INFINITY }
    }

    /// `violation == 0` (after sanitising).
    pub fn is_feasible(&self) -> bool {
        let s = self.sanitized();
        s.violation <= 0.0
    }

    fn sanitized(self) -> Self {
        let mut f = self;
        if f.objective.is_nan() || f.objective == f64::INFINITY || f.violation.is_nan() || f.constraint.is_nan() {
            return Fitness {
                objective: if f.objective.is_nan() { f64::INFINITY } else { f.objective },
                violation: f64::INFINITY,
                constraint: f64::INFINITY,
            };
        }
        if f.violation < 0.0 {
            f.violation = 0.0;
        }
        if f.violation == f64::INFINITY {
            f.constraint = f64::INFINITY;
        }
        f
    }
}

/// Deb's feasibility rules as a total order (smaller is better).
fn deb_cmp(a: &Fitness, b: &Fitness) -> Ordering {
    match (a.violation <= 0.0, b.violation <= 0.0) {
        (true, false) => Ordering::Less,
        (false, true) => Ordering::Greater,
        (true, true) => a.objective.total_cmp(&b.objective),
        (false, false) => a.violation.total_cmp(&b.violation).then(a.objective.total_cmp(&b.objective)),
    }
}

/// How candidates are ranked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ranking {
    /// Deb's rules: feasible beats infeasible; feasible by objective; infeasible by violation
    /// (then objective); ties by sample index.
    #[default]
    Deb,
    /// f + P(g) with adaptive Lagrange coefficients (see the module docs); ties by Deb, then index.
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
            Stop::MaxRestarts => "CMA-ES: all IPOP restarts used",
        };
        f.write_str(s)
    }
}

/// Settings; each default is written once, in [`Default`]. Validated by [`CmaesConfig::validate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CmaesConfig {
    /// Initial step size σ0 (> 0). Default 2.5: a quarter of a `[0, 10]` box.
    pub sigma0: f64,
    /// Initial λ (≥ 2); `None` = 4 + ⌊3 ln n⌋.
    pub population_size: Option<usize>,
    /// RNG seed.
    pub seed: u64,
    /// Ranking mode.
    pub ranking: Ranking,
    /// Evaluation budget (≥ 1); `None` = unlimited.
    pub max_evaluations: Option<u64>,
    /// Number of IPOP restarts allowed (λ doubles each restart).
    pub ipop_restarts: usize,
    /// Mean of a restarted run.
    pub restart_mean: RestartMean,
    /// Absolute TolX (≥ 0); `None` = 10⁻¹¹ σ0.
    pub tol_x: Option<f64>,
    /// TolFun (≥ 0).
    pub tol_fun: f64,
    /// Maximal condition number of C (> 1).
    #[serde(with = "real")]
    pub max_condition: f64,
    /// Stop once the best feasible objective is ≤ target (finite).
    pub target: Option<f64>,
    /// AL mode only: rank by Deb's rules (i.e. by violation) until the first feasible point of
    /// the whole run is found, and only then start the augmented Lagrangian (pycma's
    /// `ConstrainedFitnessAL(find_feasible_first=True)`; pycma's default is `False`).
    pub find_feasible_first: bool,
}

impl Default for CmaesConfig {
    fn default() -> Self {
        CmaesConfig {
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
            find_feasible_first: true,
        }
    }
}

fn invalid(setting: &'static str, value: impl fmt::Display, requirement: &'static str) -> CmaesError {
    CmaesError::InvalidSetting { setting, value: value.to_string(), requirement }
}

impl CmaesConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), CmaesError> {
        if !(self.sigma0.is_finite() && self.sigma0 > 0.0) {
            return Err(invalid("sigma0", self.sigma0, "must be finite and > 0"));
        }
        if let Some(l) = self.population_size
            && l < 2
        {
            return Err(invalid("population_size", l, "must be >= 2"));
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
        if self.ipop_restarts > 30 {
            return Err(invalid("ipop_restarts", self.ipop_restarts, "must be <= 30 (lambda doubles each restart)"));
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

/// Telemetry of one generation. Never contains NaN.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generation {
    /// Generation index over the whole run (0-based; equals argmin's iteration).
    pub generation: u64,
    /// Evaluations after this generation (including AL mean evaluations).
    pub evaluations: u64,
    /// Restart index (0 = first run).
    pub restart: usize,
    /// λ of this generation.
    pub population_size: usize,
    /// σ after the update.
    #[serde(with = "real")]
    pub sigma: f64,
    /// Best feasible objective over the whole run so far.
    #[serde(with = "real_opt")]
    pub best_feasible_objective: Option<f64>,
    /// Best feasible objective within this generation.
    #[serde(with = "real_opt")]
    pub generation_best_objective: Option<f64>,
    /// Fraction of this generation's candidates that are feasible.
    pub feasible_fraction: f64,
    /// Smallest violation within this generation.
    #[serde(with = "real")]
    pub generation_min_violation: f64,
    /// Violation of the Deb-best point of the whole run so far.
    #[serde(with = "real")]
    pub least_violation: f64,
    /// Condition number of C after the update (+∞ if C is not positive definite).
    #[serde(with = "real")]
    pub condition_number: f64,
    /// AL multiplier λ_AL (AL mode only).
    #[serde(with = "real_opt")]
    pub al_multiplier: Option<f64>,
    /// AL penalty factor μ_AL (AL mode only).
    #[serde(with = "real_opt")]
    pub al_penalty: Option<f64>,
}

/// An evaluated point (in-box phenotype) and its sanitised fitness.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Candidate {
    #[serde(with = "real_vec")]
    x: Vec<f64>,
    fitness: Fitness,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Bounds {
    #[serde(with = "real_vec")]
    lower: Vec<f64>,
    #[serde(with = "real_vec")]
    upper: Vec<f64>,
}

impl Bounds {
    fn margin(&self, i: usize) -> f64 {
        (self.upper[i] - self.lower[i]) / 20.0
    }

    /// pycma's BoundTransform (shift, mirror, lin-quad map), margin a = (u − l)/20.
    fn phenotype_of(&self, i: usize, x: f64) -> f64 {
        let (lb, ub, a) = (self.lower[i], self.upper[i], self.margin(i));
        if !x.is_finite() {
            return 0.5 * (lb + ub);
        }
        let r = 2.0 * (ub - lb + 2.0 * a);
        let s = lb - 2.0 * a - 0.5 * (ub - lb);
        let mut y = x - r * ((x - s) / r).floor();
        if y > ub + a {
            y -= 2.0 * (y - ub - a);
        }
        if y < lb - a {
            y += 2.0 * (lb - a - y);
        }
        let v = if y < lb + a {
            lb + (y - (lb - a)).powi(2) / (4.0 * a)
        } else if y < ub - a {
            y
        } else {
            ub - (y - (ub + a)).powi(2) / (4.0 * a)
        };
        if v.is_finite() { v.clamp(lb, ub) } else { 0.5 * (lb + ub) }
    }

    /// Inverse of [`Bounds::phenotype_of`] on [l, u] (the branch nearest the box).
    fn genotype_of(&self, i: usize, x: f64) -> f64 {
        let (lb, ub, a) = (self.lower[i], self.upper[i], self.margin(i));
        let x = x.clamp(lb, ub);
        if x < lb + a {
            lb - a + 2.0 * (a * (x - lb)).sqrt()
        } else if x > ub - a {
            ub + a - 2.0 * (a * (ub - x)).sqrt()
        } else {
            x
        }
    }
}

/// Ranking key comparable across generations: class 0 (feasible / AL value) before class 1
/// (infeasible, by violation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Key {
    class: u8,
    #[serde(with = "real")]
    value: f64,
}

impl Key {
    fn deb(f: &Fitness) -> Key {
        if f.violation <= 0.0 { Key { class: 0, value: f.objective } } else { Key { class: 1, value: f.violation } }
    }

    fn cmp(&self, other: &Key) -> Ordering {
        self.class.cmp(&other.class).then(self.value.total_cmp(&other.value))
    }

    fn same(&self, other: &Key) -> bool {
        self.class == other.class && self.value.to_bits() == other.value.to_bits()
    }
}

/// Strategy parameters derived from (n, λ).
struct Params {
    weights: Vec<f64>,
    mueff: f64,
    cs: f64,
    ds: f64,
    cc: f64,
    c1: f64,
    cmu: f64,
    chi_n: f64,
}

impl Params {
    fn new(n: usize, lambda: usize) -> Self {
        let nf = n as f64;
        let mu = lambda / 2;
        let half = ((lambda as f64) + 1.0) / 2.0;
        let raw: Vec<f64> = (1..=mu).map(|i| half.ln() - (i as f64).ln()).collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mueff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cs = (mueff + 2.0) / (nf + mueff + 5.0);
        let ds = 1.0 + 2.0 * (((mueff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let cc = (4.0 + mueff / nf) / (nf + 4.0 + 2.0 * mueff / nf);
        let c1 = 2.0 / ((nf + 1.3).powi(2) + mueff);
        let cmu = (1.0 - c1).min(2.0 * (mueff - 2.0 + 1.0 / mueff) / ((nf + 2.0).powi(2) + mueff));
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Params { weights, mueff, cs, ds, cc, c1, cmu, chi_n }
    }
}

/// Distribution state of one (re)start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Run {
    lambda: usize,
    generation: u64,
    #[serde(with = "real_vec")]
    mean: Vec<f64>,
    #[serde(with = "real")]
    sigma: f64,
    #[serde(with = "real_vec")]
    ps: Vec<f64>,
    #[serde(with = "real_vec")]
    pc: Vec<f64>,
    /// C, column-major n×n.
    #[serde(with = "real_vec")]
    c: Vec<f64>,
    /// Eigenvectors of C, column-major.
    #[serde(with = "real_vec")]
    b: Vec<f64>,
    /// √eigenvalues of C.
    #[serde(with = "real_vec")]
    d: Vec<f64>,
    /// Best ranking key per generation (TolFun).
    best_keys: Vec<Key>,
    /// Best and median Deb keys per generation (stagnation). In AL mode the ranking keys are
    /// not comparable across generations: min f + P rises towards f* as λ_AL converges.
    deb_best_keys: Vec<Key>,
    deb_median_keys: Vec<Key>,
}

impl Run {
    fn new(mean: Vec<f64>, sigma: f64, lambda: usize) -> Self {
        let n = mean.len();
        let eye: Vec<f64> = DMatrix::<f64>::identity(n, n).as_slice().to_vec();
        Run {
            lambda,
            generation: 0,
            mean,
            sigma,
            ps: vec![0.0; n],
            pc: vec![0.0; n],
            c: eye.clone(),
            b: eye,
            d: vec![1.0; n],
            best_keys: Vec::new(),
            deb_best_keys: Vec::new(),
            deb_median_keys: Vec::new(),
        }
    }
}

/// Augmented-Lagrangian coefficients (one constraint).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AlState {
    set: bool,
    initialised: bool,
    #[serde(with = "real")]
    lam: f64,
    #[serde(with = "real")]
    mu: f64,
    count: u64,
    /// (f, g) at the previous mean.
    prev: Option<(f64, f64)>,
}

impl AlState {
    fn penalty(&self, g: f64) -> f64 {
        if !self.set {
            return 0.0;
        }
        if g == f64::INFINITY {
            return f64::INFINITY;
        }
        let (lam, mu) = (self.lam, self.mu);
        if mu * g < -lam || g == f64::NEG_INFINITY {
            if mu > 0.0 { -lam * lam / (2.0 * mu) } else { 0.0 }
        } else {
            lam * g + 0.5 * mu * g * g
        }
    }

    fn value(&self, f: &Fitness) -> f64 {
        if f.violation == f64::INFINITY {
            return f64::INFINITY;
        }
        let v = f.objective + self.penalty(f.constraint);
        if v.is_nan() { f64::INFINITY } else { v }
    }

    /// pycma `AugmentedLagrangian.set_coefficients` (simple variant).
    fn set_coefficients(&mut self, pop: &[Fitness], n: usize) {
        if self.initialised && self.mu > 0.0 {
            return;
        }
        let pairs: Vec<(f64, f64)> = pop
            .iter()
            .filter(|p| p.objective.is_finite() && p.constraint.is_finite())
            .map(|p| (p.objective, p.constraint))
            .collect();
        if pairs.len() < 2 {
            return;
        }
        let sign_avg = pairs
            .iter()
            .map(|&(_, g)| {
                if g > 0.0 {
                    1.0
                } else if g < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / pairs.len() as f64;
        if sign_avg <= -0.8 {
            return;
        }
        let nf = n as f64;
        let df = iqr(pairs.iter().map(|p| p.0).collect());
        let dg = iqr(pairs.iter().map(|p| p.1).collect());
        let dg2 = iqr(pairs.iter().map(|p| p.1 * p.1).collect());
        let mu = 0.4 * df / nf / (dg + 1e-6 * dg2 + 1e-11 * (df + 1.0));
        let lam = df / (nf * dg + 1e-11 * (df + 1.0));
        if mu.is_finite() && lam.is_finite() {
            self.mu = mu;
            self.lam = lam;
            self.set = true;
            if self.count > 2 + n as u64 || sign_avg.abs() < 0.8 {
                self.initialised = true;
            }
        }
    }

    /// pycma `AugmentedLagrangian.update` with f, g at the mean.
    fn update(&mut self, f: f64, g: f64, n: usize) {
        if !self.set || !f.is_finite() || !g.is_finite() {
            return;
        }
        if let Some((f_old, g_old)) = self.prev
            && self.mu > 0.0
        {
            let dg = g - g_old;
            let dh = f + self.penalty(g) - f_old - self.penalty(g_old);
            if g * self.mu >= -self.lam {
                self.lam += self.mu * g / AL_DGAMMA;
                if self.lam < 0.0 {
                    self.lam = 0.0;
                } else if self.mu * g * g < AL_K1 * dh.abs() / n as f64 || AL_K2 * dg.abs() < g_old.abs() {
                    self.mu *= AL_CHI.powf(0.25);
                } else {
                    self.mu /= AL_CHI;
                }
            }
            self.count += 1;
        }
        self.prev = Some((f, g));
    }
}

/// Interquartile range with numpy's linear interpolation.
fn iqr(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(v.len() - 1);
        let t = pos - lo as f64;
        v[lo] + t * (v[hi] - v[lo])
    };
    q(0.75) - q(0.25)
}

/// CMA-ES solver for argmin; see the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CmaEs {
    config: CmaesConfig,
    #[serde(with = "real_vec")]
    x0: Vec<f64>,
    bounds: Option<Bounds>,
    /// rand_chacha's own serde form: seed, stream and word position.
    rng: ChaCha8Rng,
    run: Option<Run>,
    al: AlState,
    restarts: usize,
    evaluations: u64,
    generation: u64,
    best_feasible: Option<Candidate>,
    least_violating: Option<Candidate>,
    history: Vec<Generation>,
    run_stops: Vec<Stop>,
    stop: Option<Stop>,
}

impl CmaEs {
    /// A solver starting at `x0` (non-empty, finite) with default settings.
    pub fn new(x0: Vec<f64>) -> Result<Self, CmaesError> {
        if x0.is_empty() {
            return Err(CmaesError::InvalidX0 { reason: "x0 is empty".into() });
        }
        if let Some((i, v)) = x0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(CmaesError::InvalidX0 { reason: format!("x0[{i}] = {v} is not finite") });
        }
        let config = CmaesConfig::default();
        Ok(CmaEs {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            x0,
            bounds: None,
            run: None,
            al: AlState::default(),
            restarts: 0,
            evaluations: 0,
            generation: 0,
            best_feasible: None,
            least_violating: None,
            history: Vec::new(),
            run_stops: Vec::new(),
            stop: None,
        })
    }

    /// Replaces all settings (validated).
    pub fn with_config(mut self, config: CmaesConfig) -> Result<Self, CmaesError> {
        config.validate()?;
        self.rng = ChaCha8Rng::seed_from_u64(config.seed);
        self.config = config;
        Ok(self)
    }

    /// Box bounds: same length as x0, finite, lower < upper, x0 inside.
    pub fn with_bounds(mut self, lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, CmaesError> {
        let n = self.x0.len();
        if lower.len() != n || upper.len() != n {
            return Err(CmaesError::BoundsLength { lower: lower.len(), upper: upper.len(), dimension: n });
        }
        for i in 0..n {
            let (l, u) = (lower[i], upper[i]);
            if !(l.is_finite() && u.is_finite() && l < u) {
                return Err(CmaesError::InvalidBound { index: i, lower: l, upper: u });
            }
            let v = self.x0[i];
            if !(l..=u).contains(&v) {
                return Err(CmaesError::X0OutsideBounds { index: i, value: v, lower: l, upper: u });
            }
        }
        self.bounds = Some(Bounds { lower, upper });
        Ok(self)
    }

    /// Initial λ (≥ 2); IPOP doubles it at each restart.
    pub fn with_population_size(mut self, lambda: usize) -> Result<Self, CmaesError> {
        self.config.population_size = Some(lambda);
        self.config.validate()?;
        Ok(self)
    }

    /// Initial step size σ0 (> 0, finite).
    pub fn with_sigma0(mut self, sigma0: f64) -> Result<Self, CmaesError> {
        self.config.sigma0 = sigma0;
        self.config.validate()?;
        Ok(self)
    }

    /// RNG seed.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.config.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self
    }

    /// Ranking mode.
    pub fn with_ranking(mut self, ranking: Ranking) -> Self {
        self.config.ranking = ranking;
        self
    }

    /// Evaluation budget (≥ 1): the solver stops when the next generation would exceed it.
    pub fn with_max_evaluations(mut self, budget: u64) -> Result<Self, CmaesError> {
        self.config.max_evaluations = Some(budget);
        self.config.validate()?;
        Ok(self)
    }

    /// Allow up to `max_restarts` IPOP restarts (≤ 30).
    pub fn with_ipop_restarts(mut self, max_restarts: usize) -> Result<Self, CmaesError> {
        self.config.ipop_restarts = max_restarts;
        self.config.validate()?;
        Ok(self)
    }

    /// AL mode: rank by violation until a first feasible point is found (default `true`).
    pub fn with_find_feasible_first(mut self, on: bool) -> Self {
        self.config.find_feasible_first = on;
        self
    }

    /// Mean of restarted runs.
    pub fn with_restart_mean(mut self, restart_mean: RestartMean) -> Self {
        self.config.restart_mean = restart_mean;
        self
    }

    /// Absolute TolX (≥ 0; 0 disables). Default 10⁻¹¹ σ0.
    pub fn with_tol_x(mut self, tol_x: f64) -> Result<Self, CmaesError> {
        self.config.tol_x = Some(tol_x);
        self.config.validate()?;
        Ok(self)
    }

    /// TolFun (≥ 0; 0 disables). Default 10⁻¹².
    pub fn with_tol_fun(mut self, tol_fun: f64) -> Result<Self, CmaesError> {
        self.config.tol_fun = tol_fun;
        self.config.validate()?;
        Ok(self)
    }

    /// Maximal condition number of C (> 1; +∞ disables). Default 10¹⁴.
    pub fn with_max_condition(mut self, max_condition: f64) -> Result<Self, CmaesError> {
        self.config.max_condition = max_condition;
        self.config.validate()?;
        Ok(self)
    }

    /// Stop once the best feasible objective is ≤ `target` (finite).
    pub fn with_target(mut self, target: f64) -> Result<Self, CmaesError> {
        self.config.target = Some(target);
        self.config.validate()?;
        Ok(self)
    }

    /// The settings.
    pub fn config(&self) -> &CmaesConfig {
        &self.config
    }

    /// Dimension n.
    pub fn dimension(&self) -> usize {
        self.x0.len()
    }

    /// Best feasible point seen over the whole run and its objective.
    pub fn best_feasible(&self) -> Option<(&[f64], f64)> {
        self.best_feasible.as_ref().map(|c| (c.x.as_slice(), c.fitness.objective))
    }

    /// Deb-best point seen (least violation, then objective): the answer when nothing feasible
    /// was found; equals [`CmaEs::best_feasible`] once a feasible point exists.
    pub fn least_violating(&self) -> Option<(&[f64], Fitness)> {
        self.least_violating.as_ref().map(|c| (c.x.as_slice(), c.fitness))
    }

    /// Per-generation telemetry.
    pub fn history(&self) -> &[Generation] {
        &self.history
    }

    /// Evaluations so far.
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// Generations so far (over all restarts).
    pub fn generations(&self) -> u64 {
        self.generation
    }

    /// Restarts done so far.
    pub fn restarts(&self) -> usize {
        self.restarts
    }

    /// Why the solver stopped (`None` while running, or if argmin stopped it, e.g. max_iters).
    pub fn stop_reason(&self) -> Option<Stop> {
        self.stop
    }

    /// The stopping reason of each finished (re)start.
    pub fn run_stops(&self) -> &[Stop] {
        &self.run_stops
    }

    /// λ in use (of the current restart).
    pub fn population_size(&self) -> usize {
        self.run.as_ref().map_or_else(|| self.initial_lambda(), |r| r.lambda)
    }

    /// Current σ (σ0 before the first generation).
    pub fn sigma(&self) -> f64 {
        self.run.as_ref().map_or(self.config.sigma0, |r| r.sigma)
    }

    /// Current mean mapped into the box (x0 before the first generation).
    pub fn mean(&self) -> Vec<f64> {
        match &self.run {
            Some(r) => self.phenotype_of(&r.mean),
            None => self.x0.clone(),
        }
    }

    /// An argmin state to continue this solver with (see "Checkpoint and resume" in the module
    /// docs): `iter` = generations done, best individual/cost as [`CmaEs::next_iter`] sets them.
    pub fn resume_state(&self) -> CmaesState {
        let mut s = CmaesState::new();
        s.iter = self.generation;
        s.last_best_iter = self.generation;
        if let Some(b) = &self.best_feasible {
            s.best_individual = Some(b.x.clone());
            s.best_cost = b.fitness.objective;
        } else if let Some(l) = &self.least_violating {
            s.best_individual = Some(l.x.clone());
        }
        s
    }

    fn initial_lambda(&self) -> usize {
        self.config.population_size.unwrap_or_else(|| default_population_size(self.dimension(), 1))
    }

    fn tol_x(&self) -> f64 {
        self.config.tol_x.unwrap_or(DEFAULT_TOL_X_REL * self.config.sigma0)
    }

    fn evals_per_generation(&self, lambda: usize) -> u64 {
        lambda as u64 + u64::from(self.config.ranking == Ranking::AugmentedLagrangian)
    }

    fn budget_allows(&self, lambda: usize) -> bool {
        self.config.max_evaluations.is_none_or(|b| self.evaluations + self.evals_per_generation(lambda) <= b)
    }

    fn phenotype_of(&self, geno: &[f64]) -> Vec<f64> {
        match &self.bounds {
            Some(b) => geno.iter().enumerate().map(|(i, &x)| b.phenotype_of(i, x)).collect(),
            None => geno.to_vec(),
        }
    }

    fn genotype_of(&self, pheno: &[f64]) -> Vec<f64> {
        match &self.bounds {
            Some(b) => pheno.iter().enumerate().map(|(i, &x)| b.genotype_of(i, x)).collect(),
            None => pheno.to_vec(),
        }
    }

    /// Starts the first run if not started yet (idempotent, so safe after a resume).
    fn ensure_started(&mut self) {
        if self.run.is_some() || self.stop.is_some() {
            return;
        }
        let lambda = self.initial_lambda();
        if !self.budget_allows(lambda) {
            self.stop = Some(Stop::Budget);
            self.run_stops.push(Stop::Budget);
            return;
        }
        let mean = self.genotype_of(&self.x0);
        self.run = Some(Run::new(mean, self.config.sigma0, lambda));
    }

    /// Ends the current run for `reason`: restart (IPOP) or stop.
    fn end_run(&mut self, reason: Stop) {
        self.run_stops.push(reason);
        let restartable = !matches!(reason, Stop::Budget | Stop::Target | Stop::MaxRestarts);
        if !restartable {
            self.stop = Some(reason);
            return;
        }
        if self.restarts >= self.config.ipop_restarts {
            self.stop = Some(if self.config.ipop_restarts > 0 { Stop::MaxRestarts } else { reason });
            return;
        }
        let lambda = self.initial_lambda() << (self.restarts + 1);
        if !self.budget_allows(lambda) {
            self.stop = Some(Stop::Budget);
            return;
        }
        self.restarts += 1;
        let pheno = match (&self.bounds, self.config.restart_mean) {
            (Some(b), RestartMean::Uniform) => {
                let rng = &mut self.rng;
                (0..self.x0.len())
                    .map(|i| {
                        let u: f64 = rng.random();
                        b.lower[i] + u * (b.upper[i] - b.lower[i])
                    })
                    .collect()
            }
            _ => self.x0.clone(),
        };
        let mean = self.genotype_of(&pheno);
        self.run = Some(Run::new(mean, self.config.sigma0, lambda));
        self.al = AlState::default();
    }

    fn update_incumbents(&mut self, x: &[f64], f: &Fitness) -> bool {
        let mut improved = false;
        if f.violation <= 0.0 && self.best_feasible.as_ref().is_none_or(|b| f.objective < b.fitness.objective) {
            self.best_feasible = Some(Candidate { x: x.to_vec(), fitness: *f });
            improved = true;
        }
        if self.least_violating.as_ref().is_none_or(|b| deb_cmp(f, &b.fitness) == Ordering::Less) {
            self.least_violating = Some(Candidate { x: x.to_vec(), fitness: *f });
        }
        improved
    }

    /// Run-level termination criteria after a generation.
    fn check_run(&self, run: &Run, keys: &[Key], order: &[usize], cond: f64) -> Option<Stop> {
        let n = self.dimension();
        let nf = n as f64;
        let lambda = run.lambda;
        let finite = run.sigma.is_finite()
            && run.sigma > 0.0
            && run.mean.iter().all(|v| v.is_finite())
            && run.c.iter().all(|v| v.is_finite());
        if !finite {
            return Some(Stop::Numerical);
        }
        if cond.is_nan() || cond > self.config.max_condition {
            return Some(Stop::ConditionNumber);
        }
        let tol_x = self.tol_x();
        if (0..n).all(|i| run.sigma * run.pc[i].abs() < tol_x && run.sigma * run.c[i * n + i].sqrt() < tol_x) {
            return Some(Stop::TolX);
        }
        let dmax = run.d.iter().copied().fold(0.0, f64::max);
        if run.sigma / self.config.sigma0 > TOL_UP_SIGMA * dmax {
            return Some(Stop::TolUpSigma);
        }
        let extra = (30.0 * nf / lambda as f64).ceil() as usize;
        let w = 10 + extra;
        if run.best_keys.len() >= w {
            let recent = &run.best_keys[run.best_keys.len() - w..];
            let all = recent.iter().chain(order.iter().map(|&k| &keys[k]));
            let (mut lo, mut hi) = (keys[order[0]], keys[order[0]]);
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
            if same_class && range < self.config.tol_fun {
                return Some(Stop::TolFun);
            }
        }
        let min_len = 120 + extra;
        let len = run.deb_best_keys.len();
        if len >= min_len {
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
            if stagnant(&run.deb_best_keys) && stagnant(&run.deb_median_keys) {
                return Some(Stop::Stagnation);
            }
        }
        None
    }
}

impl<O> Solver<O, CmaesState> for CmaEs
where
    O: CostFunction<Param = Vec<f64>, Output = Fitness> + Sync,
{
    fn name(&self) -> &str {
        "CMA-ES"
    }

    fn init(&mut self, _problem: &mut Problem<O>, state: CmaesState) -> Result<(CmaesState, Option<KV>), Error> {
        self.ensure_started();
        let kv = argmin::kv!(
            "dimension" => self.dimension() as u64;
            "population_size" => self.population_size() as u64;
            "sigma0" => self.config.sigma0;
            "seed" => self.config.seed;
        );
        Ok((state, Some(kv)))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<O>,
        mut state: CmaesState,
    ) -> Result<(CmaesState, Option<KV>), Error> {
        self.ensure_started();
        if self.stop.is_some() {
            return Ok((state, None));
        }
        let Some(mut run) = self.run.take() else {
            return Ok((state, None));
        };
        let n = self.dimension();
        let lambda = run.lambda;
        let p = Params::new(n, lambda);
        let b = DMatrix::from_column_slice(n, n, &run.b);
        let d = DVector::from_column_slice(&run.d);
        let mean = DVector::from_column_slice(&run.mean);

        // Sample serially: the only source of randomness.
        let mut ys: Vec<DVector<f64>> = Vec::with_capacity(lambda);
        let mut batch: Vec<Vec<f64>> = Vec::with_capacity(lambda + 1);
        for _ in 0..lambda {
            let z: Vec<f64> = (0..n).map(|_| self.rng.sample::<f64, _>(StandardNormal)).collect();
            let y = &b * DVector::from_vec(z).component_mul(&d);
            let x = &mean + run.sigma * &y;
            batch.push(self.phenotype_of(x.as_slice()));
            ys.push(y);
        }
        let al_mode = self.config.ranking == Ranking::AugmentedLagrangian;
        if al_mode {
            batch.push(self.phenotype_of(&run.mean));
        }

        // Parallel, order-preserving evaluation.
        let raw = problem.bulk_cost(&batch)?;
        if raw.len() != batch.len() {
            return Err(argmin::core::ArgminError::InvalidParameter {
                text: format!("bulk_cost returned {} values for {} points", raw.len(), batch.len()),
            }
            .into());
        }
        let fits: Vec<Fitness> = raw.into_iter().map(Fitness::sanitized).collect();
        self.evaluations += batch.len() as u64;
        let mut improved = false;
        for (x, f) in batch.iter().zip(&fits) {
            improved |= self.update_incumbents(x, f);
        }
        let pop = &fits[..lambda];

        // Ranking keys.
        let al_active = al_mode && (!self.config.find_feasible_first || self.best_feasible.is_some());
        let keys: Vec<Key> = if al_active {
            self.al.set_coefficients(pop, n);
            let mf = fits[lambda];
            self.al.update(mf.objective, mf.constraint, n);
            pop.iter().map(|f| Key { class: 0, value: self.al.value(f) }).collect()
        } else {
            pop.iter().map(Key::deb).collect()
        };
        let mut order: Vec<usize> = (0..lambda).collect();
        order.sort_by(|&i, &j| keys[i].cmp(&keys[j]).then_with(|| deb_cmp(&pop[i], &pop[j])).then(i.cmp(&j)));

        // Distribution update.
        let mut y_w = DVector::<f64>::zeros(n);
        for (w, &k) in p.weights.iter().zip(&order) {
            y_w.axpy(*w, &ys[k], 1.0);
        }
        let new_mean = &mean + run.sigma * &y_w;
        let inv_sqrt_c_yw = &b * (b.transpose() * &y_w).component_div(&d);
        let mut ps = DVector::from_column_slice(&run.ps);
        ps = (1.0 - p.cs) * ps + (p.cs * (2.0 - p.cs) * p.mueff).sqrt() * inv_sqrt_c_yw;
        let ps_norm = ps.norm();
        let gen_f = (run.generation + 1) as f64;
        let hsig = ps_norm / (1.0 - (1.0 - p.cs).powf(2.0 * gen_f)).sqrt() < (1.4 + 2.0 / (n as f64 + 1.0)) * p.chi_n;
        let hsig_f = if hsig { 1.0 } else { 0.0 };
        let mut pc = DVector::from_column_slice(&run.pc);
        pc = (1.0 - p.cc) * pc + hsig_f * (p.cc * (2.0 - p.cc) * p.mueff).sqrt() * &y_w;
        let c_old = DMatrix::from_column_slice(n, n, &run.c);
        let mut rank_mu = DMatrix::<f64>::zeros(n, n);
        for (w, &k) in p.weights.iter().zip(&order) {
            rank_mu.ger(*w, &ys[k], &ys[k], 1.0);
        }
        let rank_one = &pc * pc.transpose() + (1.0 - hsig_f) * p.cc * (2.0 - p.cc) * &c_old;
        let mut c = (1.0 - p.c1 - p.cmu) * &c_old + p.c1 * rank_one + p.cmu * rank_mu;
        c = 0.5 * (&c + c.transpose());
        let mut sigma = run.sigma * ((p.cs / p.ds) * (ps_norm / p.chi_n - 1.0)).min(1.0).exp();

        // Flat fitness: pycma increases σ.
        let flat_idx = ((0.1 + lambda as f64 / 4.0).ceil() as usize).min(lambda - 1);
        if keys[order[0]].same(&keys[order[flat_idx]]) {
            sigma *= (0.2 + p.cs / p.ds).exp();
        }

        // Eigendecomposition.
        let mut cond = f64::INFINITY;
        if c.iter().all(|v| v.is_finite())
            && let Some(eig) = SymmetricEigen::try_new(c.clone(), f64::EPSILON, 1000 + 100 * n)
        {
            let emin = eig.eigenvalues.min();
            let emax = eig.eigenvalues.max();
            if emin > 0.0 && emax.is_finite() {
                cond = emax / emin;
                run.b = eig.eigenvectors.as_slice().to_vec();
                run.d = eig.eigenvalues.iter().map(|e| e.sqrt()).collect();
            }
        }
        run.mean = new_mean.as_slice().to_vec();
        run.sigma = sigma;
        run.ps = ps.as_slice().to_vec();
        run.pc = pc.as_slice().to_vec();
        run.c = c.as_slice().to_vec();
        let mut deb_order: Vec<usize> = (0..lambda).collect();
        deb_order.sort_by(|&i, &j| deb_cmp(&pop[i], &pop[j]).then(i.cmp(&j)));
        run.best_keys.push(keys[order[0]]);
        run.deb_best_keys.push(Key::deb(&pop[deb_order[0]]));
        run.deb_median_keys.push(Key::deb(&pop[deb_order[lambda / 2]]));
        if run.best_keys.len() > STAGNATION_MAX_GENERATIONS {
            run.best_keys.remove(0);
            run.deb_best_keys.remove(0);
            run.deb_median_keys.remove(0);
        }
        run.generation += 1;

        // Telemetry.
        let n_feasible = pop.iter().filter(|f| f.violation <= 0.0).count();
        let gen_best_feasible = (0..lambda)
            .filter(|&k| pop[k].violation <= 0.0)
            .min_by(|&i, &j| pop[i].objective.total_cmp(&pop[j].objective).then(i.cmp(&j)));
        let gen_deb_best = deb_order[0];
        let gen_min_violation = pop.iter().map(|f| f.violation).fold(f64::INFINITY, f64::min);
        let record = Generation {
            generation: self.generation,
            evaluations: self.evaluations,
            restart: self.restarts,
            population_size: lambda,
            sigma,
            best_feasible_objective: self.best_feasible.as_ref().map(|c| c.fitness.objective),
            generation_best_objective: gen_best_feasible.map(|k| pop[k].objective),
            feasible_fraction: n_feasible as f64 / lambda as f64,
            generation_min_violation: gen_min_violation,
            least_violation: self.least_violating.as_ref().map_or(f64::INFINITY, |c| c.fitness.violation),
            condition_number: cond,
            al_multiplier: al_mode.then_some(self.al.lam),
            al_penalty: al_mode.then_some(self.al.mu),
        };
        let kv = argmin::kv!(
            "generation" => record.generation;
            "evaluations" => record.evaluations;
            "restart" => record.restart as u64;
            "population_size" => lambda as u64;
            "sigma" => sigma;
            "best_feasible_objective" => record.best_feasible_objective.unwrap_or(f64::INFINITY);
            "generation_best_objective" => record.generation_best_objective.unwrap_or(f64::INFINITY);
            "feasible_fraction" => record.feasible_fraction;
            "generation_min_violation" => gen_min_violation;
            "least_violation" => record.least_violation;
            "condition_number" => cond;
            "al_multiplier" => record.al_multiplier.unwrap_or(0.0);
            "al_penalty" => record.al_penalty.unwrap_or(0.0);
        );
        self.history.push(record);
        self.generation += 1;

        // argmin state: best = best feasible (cost = objective) or, while none exists, the
        // least-violating point with cost +inf (individual set to it too, so that argmin's
        // `update()`, which accepts inf-after-inf, keeps it).
        let (individual, cost) = match (gen_best_feasible, &self.best_feasible) {
            (Some(k), _) => (batch[k].clone(), pop[k].objective),
            (None, Some(_)) => (batch[gen_deb_best].clone(), f64::INFINITY),
            (None, None) => (
                self.least_violating.as_ref().map_or_else(|| batch[gen_deb_best].clone(), |c| c.x.clone()),
                f64::INFINITY,
            ),
        };
        if let Some(bf) = &self.best_feasible {
            state.best_individual = Some(bf.x.clone());
            state.best_cost = bf.fitness.objective;
        } else if let Some(lv) = &self.least_violating {
            state.best_individual = Some(lv.x.clone());
            state.best_cost = f64::INFINITY;
        }
        if improved {
            state.last_best_iter = state.iter;
        }
        state = state.individual(individual).cost(cost).population(batch[..lambda].to_vec());

        // Termination of this run / of the solver.
        let target_hit = match (self.config.target, &self.best_feasible) {
            (Some(t), Some(bf)) => bf.fitness.objective <= t,
            _ => false,
        };
        let reason = if target_hit { Some(Stop::Target) } else { self.check_run(&run, &keys, &order, cond) };
        let lambda_now = run.lambda;
        self.run = Some(run);
        match reason {
            Some(r) => self.end_run(r),
            None => {
                if !self.budget_allows(lambda_now) {
                    self.end_run(Stop::Budget);
                }
            }
        }
        Ok((state, Some(kv)))
    }

    fn terminate(&mut self, _state: &CmaesState) -> TerminationStatus {
        match self.stop {
            None => TerminationStatus::NotTerminated,
            Some(Stop::TolX | Stop::TolFun) => TerminationStatus::Terminated(TerminationReason::SolverConverged),
            Some(Stop::Target) => TerminationStatus::Terminated(TerminationReason::TargetCostReached),
            Some(s) => TerminationStatus::Terminated(TerminationReason::SolverExit(s.to_string())),
        }
    }
}

/// f64 serde that survives non-finite values: human-readable formats write "inf", "-inf",
/// "NaN" as strings (serde_json would write `null` and fail to read it back); binary formats
/// write the raw f64.
mod real {
    use serde::de::{self, Visitor};
    use serde::{Deserialize, Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() || !s.is_human_readable() {
            s.serialize_f64(*v)
        } else if v.is_nan() {
            s.serialize_str("NaN")
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    struct RealVisitor;

    impl Visitor<'_> for RealVisitor {
        type Value = f64;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a number or one of \"inf\", \"-inf\", \"NaN\"")
        }

        fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
            Ok(v)
        }

        fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
            Ok(v as f64)
        }

        fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
            Ok(v as f64)
        }

        fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
            match v {
                "inf" | "+inf" | "Infinity" | "infinity" => Ok(f64::INFINITY),
                "-inf" | "-Infinity" | "-infinity" => Ok(f64::NEG_INFINITY),
                "NaN" | "nan" => Ok(f64::NAN),
                _ => v.parse().map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self)),
            }
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        if d.is_human_readable() { d.deserialize_any(RealVisitor) } else { f64::deserialize(d) }
    }

    /// Newtype for containers.
    pub struct Real(pub f64);

    impl serde::Serialize for Real {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            serialize(&self.0, s)
        }
    }

    impl<'de> Deserialize<'de> for Real {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            deserialize(d).map(Real)
        }
    }
}

mod real_vec {
    use super::real::Real;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| Real(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Vec::<Real>::deserialize(d).map(|v| v.into_iter().map(|r| r.0).collect())
    }
}

mod real_opt {
    use super::real::Real;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        v.map(Real).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        Option::<Real>::deserialize(d).map(|v| v.map(|r| r.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use argmin::core::Executor;
    use std::sync::Mutex;

    /// Unconstrained test functions; `shift` moves the optimum.
    #[derive(Clone, Copy)]
    enum Func {
        Sphere,
        Ellipsoid,
        Rosenbrock,
    }

    struct Plain {
        func: Func,
        center: Vec<f64>,
    }

    impl Plain {
        fn new(func: Func, n: usize) -> Self {
            Plain { func, center: vec![0.0; n] }
        }

        fn value(&self, x: &[f64]) -> f64 {
            let n = x.len();
            let y: Vec<f64> = x.iter().zip(&self.center).map(|(a, c)| a - c).collect();
            match self.func {
                Func::Sphere => y.iter().map(|v| v * v).sum(),
                Func::Ellipsoid => {
                    y.iter().enumerate().map(|(i, v)| 1e6_f64.powf(i as f64 / (n as f64 - 1.0)) * v * v).sum()
                }
                Func::Rosenbrock => {
                    (0..n - 1).map(|i| 100.0 * (y[i + 1] - y[i] * y[i]).powi(2) + (1.0 - y[i]).powi(2)).sum()
                }
            }
        }
    }

    impl CostFunction for Plain {
        type Param = Vec<f64>;
        type Output = Fitness;

        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            Ok(Fitness::feasible(self.value(x)))
        }
    }

    /// Records every evaluated point.
    struct Recorder<P> {
        inner: P,
        seen: Mutex<Vec<Vec<f64>>>,
    }

    impl<P: CostFunction<Param = Vec<f64>, Output = Fitness>> CostFunction for Recorder<P> {
        type Param = Vec<f64>;
        type Output = Fitness;

        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            self.seen.lock().unwrap().push(x.clone());
            self.inner.cost(x)
        }
    }

    /// min ‖x‖² s.t. x₀ ≥ 1: g = 1 − x₀, violation = max(0, g); optimum (1, 0, …, 0).
    struct HalfSpace;

    impl CostFunction for HalfSpace {
        type Param = Vec<f64>;
        type Output = Fitness;

        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            let f = x.iter().map(|v| v * v).sum();
            Ok(Fitness::with_constraint(f, 1.0 - x[0]))
        }
    }

    /// Never feasible: violation = 1 + ‖x − c‖²; diverges (NaN) for x₀ > 4.
    struct NeverFeasible;

    impl CostFunction for NeverFeasible {
        type Param = Vec<f64>;
        type Output = Fitness;

        fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
            if x[0] > 4.0 {
                return Ok(Fitness::new(f64::NAN, f64::NAN, f64::NAN));
            }
            let d: f64 = x.iter().map(|v| (v - 0.5) * (v - 0.5)).sum();
            Ok(Fitness::new(x[1], 1.0 + d, 1.0 + d))
        }
    }

    fn boxed(n: usize, x0: f64) -> CmaEs {
        CmaEs::new(vec![x0; n]).unwrap().with_bounds(vec![-5.0; n], vec![5.0; n]).unwrap()
    }

    fn run<P>(problem: P, solver: CmaEs) -> (CmaEs, CmaesState)
    where
        P: CostFunction<Param = Vec<f64>, Output = Fitness> + Sync,
    {
        let res = Executor::new(problem, solver).run().unwrap();
        (res.solver, res.state)
    }

    /// Runs `func` in n dimensions to f < 1e-8 and returns the evaluations used.
    fn converge(func: Func, n: usize, x0: f64, budget: u64, seed: u64) -> u64 {
        let solver = boxed(n, x0).with_seed(seed).with_target(0.99e-8).unwrap().with_max_evaluations(budget).unwrap();
        let (s, state) = run(Plain::new(func, n), solver);
        let (x, f) = s.best_feasible().unwrap();
        assert!(f < 1e-8, "n = {n}: f = {f:e} after {} evaluations, stop {:?}", s.evaluations(), s.stop_reason());
        assert_eq!(s.stop_reason(), Some(Stop::Target));
        assert_eq!(state.best_cost.to_bits(), f.to_bits());
        assert_eq!(state.best_individual.as_deref(), Some(x));
        s.evaluations()
    }

    // Budgets: 2 × pycma 4.5.0's median evaluations to f < 1e-8 (20 seeds, same x0, σ0 = 2.5,
    // box [-5, 5]ⁿ): sphere 240 / 716 / 1515, ellipsoid 465 / 1484 / 4050,
    // Rosenbrock 492 / 1740 / 5170 for n = 2 / 5 / 10.
    #[test]
    fn sphere_converges_within_pycma_budgets() {
        for (n, budget) in [(2, 480), (5, 1432), (10, 3030)] {
            let e = converge(Func::Sphere, n, 3.0, budget, 1);
            eprintln!("sphere n={n}: {e} evaluations");
        }
    }

    #[test]
    fn ellipsoid_converges_within_pycma_budgets() {
        for (n, budget) in [(2, 930), (5, 2968), (10, 8100)] {
            let e = converge(Func::Ellipsoid, n, 3.0, budget, 1);
            eprintln!("ellipsoid n={n}: {e} evaluations");
        }
    }

    #[test]
    fn rosenbrock_converges_within_pycma_budgets() {
        for (n, budget) in [(2, 984), (5, 3480), (10, 10340)] {
            let e = converge(Func::Rosenbrock, n, 0.0, budget, 2);
            eprintln!("rosenbrock n={n}: {e} evaluations");
        }
    }

    /// Evaluation counts over 20 seeds (release: `cargo test --release -p funnelbot-tuner --lib
    /// survey -- --ignored --nocapture`), to compare with pycma's figures above.
    #[test]
    #[ignore = "survey, slow in debug"]
    fn survey_evaluation_counts() {
        for (func, name, x0) in
            [(Func::Sphere, "sphere", 3.0), (Func::Ellipsoid, "ellipsoid", 3.0), (Func::Rosenbrock, "rosenbrock", 0.0)]
        {
            for n in [2, 5, 10] {
                let mut evals = Vec::new();
                let mut fails = 0;
                for seed in 1..=20 {
                    let solver = boxed(n, x0)
                        .with_seed(seed)
                        .with_target(0.99e-8)
                        .unwrap()
                        .with_max_evaluations(100_000)
                        .unwrap();
                    let (s, _) = run(Plain::new(func, n), solver);
                    if s.stop_reason() == Some(Stop::Target) {
                        evals.push(s.evaluations());
                    } else {
                        fails += 1;
                    }
                }
                evals.sort_unstable();
                eprintln!(
                    "{name} n={n}: median {} min {} max {} fails {fails}",
                    evals[evals.len() / 2],
                    evals[0],
                    evals[evals.len() - 1]
                );
            }
        }
    }

    #[test]
    fn unbounded_sphere_converges() {
        let solver = CmaEs::new(vec![3.0; 5]).unwrap().with_sigma0(1.0).unwrap().with_target(1e-10).unwrap();
        let (s, _) = run(Plain::new(Func::Sphere, 5), solver);
        assert_eq!(s.stop_reason(), Some(Stop::Target));
        assert!(s.evaluations() < 1500, "{}", s.evaluations());
    }

    #[test]
    fn candidates_stay_in_box_and_boundary_optimum_is_found() {
        let n = 4;
        let mut inner = Plain::new(Func::Sphere, n);
        inner.center = vec![7.0, 0.0, -6.0, 1.0]; // optimum of the box: (5, 0, -5, 1)
        let rec = Recorder { inner, seen: Mutex::new(Vec::new()) };
        let solver = CmaEs::new(vec![0.5; n])
            .unwrap()
            .with_bounds(vec![-5.0; n], vec![5.0; n])
            .unwrap()
            .with_sigma0(4.0)
            .unwrap()
            .with_max_evaluations(4000)
            .unwrap();
        let res = Executor::new(rec, solver).run().unwrap();
        let seen = res.problem.problem.as_ref().unwrap().seen.lock().unwrap();
        assert_eq!(seen.len() as u64, res.solver.evaluations());
        assert!(seen.iter().flatten().all(|v| (-5.0..=5.0).contains(v)));
        let (x, _) = res.solver.best_feasible().unwrap();
        let want = [5.0, 0.0, -5.0, 1.0];
        for (a, b) in x.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "best {x:?}, want {want:?}");
        }
    }

    #[test]
    fn same_seed_same_result_for_any_thread_count() {
        let go = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let solver = boxed(6, 2.0)
                    .with_seed(7)
                    .with_population_size(16)
                    .unwrap()
                    .with_ranking(Ranking::AugmentedLagrangian)
                    .with_ipop_restarts(1)
                    .unwrap()
                    .with_max_evaluations(3000)
                    .unwrap();
                run(HalfSpace, solver).0
            })
        };
        let (a, b) = (go(1), go(2));
        assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
        let (xa, fa) = a.best_feasible().unwrap();
        let (xb, fb) = b.best_feasible().unwrap();
        assert_eq!(fa.to_bits(), fb.to_bits());
        assert!(xa.iter().zip(xb).all(|(p, q)| p.to_bits() == q.to_bits()));
        assert_eq!(a.history(), b.history());
    }

    fn check_halfspace(ranking: Ranking, x0: f64) {
        let n = 4;
        let solver = boxed(n, x0).with_ranking(ranking).with_seed(3).with_max_evaluations(6000).unwrap();
        let (s, state) = run(HalfSpace, solver);
        let (x, f) = s.best_feasible().unwrap();
        assert!(x[0] >= 1.0, "{ranking:?}: best {x:?} infeasible");
        assert!((f - 1.0).abs() < 1e-6, "{ranking:?}: f = {f}, x = {x:?}");
        assert!((x[0] - 1.0).abs() < 1e-6);
        assert!(x[1..].iter().all(|v| v.abs() < 1e-3), "{x:?}");
        assert_eq!(state.best_cost.to_bits(), f.to_bits());
        let (_, lv) = s.least_violating().unwrap();
        assert!(lv.is_feasible());
        let last = s.history().last().unwrap();
        eprintln!(
            "{ranking:?} from {x0}: f - 1 = {:e} after {} evaluations, stop {:?}, lambda_AL {:?}",
            f - 1.0,
            s.evaluations(),
            s.stop_reason(),
            last.al_multiplier
        );
    }

    #[test]
    fn constrained_deb_converges_to_boundary() {
        check_halfspace(Ranking::Deb, 3.0);
        check_halfspace(Ranking::Deb, -3.0);
    }

    #[test]
    fn constrained_al_converges_to_boundary() {
        check_halfspace(Ranking::AugmentedLagrangian, 3.0);
        check_halfspace(Ranking::AugmentedLagrangian, -3.0);
    }

    #[test]
    fn never_feasible_reports_least_violating() {
        for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
            let solver = boxed(3, 0.0).with_ranking(ranking).with_max_evaluations(3000).unwrap();
            let (s, state) = run(NeverFeasible, solver);
            assert!(s.best_feasible().is_none());
            let (x, fit) = s.least_violating().unwrap();
            assert!(!fit.is_feasible());
            assert!((fit.violation - 1.0).abs() < 1e-8, "{ranking:?}: {fit:?}");
            assert!(x.iter().all(|v| (v - 0.5).abs() < 1e-3), "{x:?}");
            assert!(state.best_cost.is_infinite());
            assert_eq!(state.best_individual.as_deref(), Some(x));
            let json = serde_json::to_string(&s).unwrap();
            assert!(!json.contains("NaN"));
            let back: CmaEs = serde_json::from_str(&json).unwrap();
            assert_eq!(back, s);
        }
    }

    #[test]
    fn checkpoint_resume_is_bit_identical() {
        let make = || {
            boxed(5, 2.0)
                .with_seed(11)
                .with_ranking(Ranking::AugmentedLagrangian)
                .with_ipop_restarts(2)
                .unwrap()
                .with_max_evaluations(4000)
                .unwrap()
        };
        let (full, full_state) = run(HalfSpace, make());
        assert!(full.generations() > 60);

        let first = Executor::new(HalfSpace, make()).configure(|s| s.max_iters(40)).run().unwrap();
        assert_eq!(first.solver.generations(), 40);
        let json = serde_json::to_string(&first.solver).unwrap();
        let solver: CmaEs = serde_json::from_str(&json).unwrap();
        assert_eq!(solver, first.solver);
        let state = solver.resume_state();
        let second = Executor::new(HalfSpace, solver).configure(|_| state).run().unwrap();

        assert_eq!(serde_json::to_string(&second.solver).unwrap(), serde_json::to_string(&full).unwrap());
        assert_eq!(second.solver, full);
        assert_eq!(second.state.iter, full_state.iter);
        assert_eq!(second.state.best_cost.to_bits(), full_state.best_cost.to_bits());
        assert_eq!(second.state.best_individual, full_state.best_individual);
    }

    #[test]
    fn ipop_restarts_double_lambda() {
        // Rastrigin-like multimodal function: runs end on TolFun/stagnation and restart.
        struct Rastrigin;
        impl CostFunction for Rastrigin {
            type Param = Vec<f64>;
            type Output = Fitness;
            fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
                let f = x.iter().map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos() + 10.0).sum();
                Ok(Fitness::feasible(f))
            }
        }
        let solver = boxed(3, 3.0).with_sigma0(0.3).unwrap().with_ipop_restarts(3).unwrap().with_tol_fun(1e-9).unwrap();
        let (s, _) = run(Rastrigin, solver);
        assert_eq!(s.restarts(), 3);
        assert_eq!(s.stop_reason(), Some(Stop::MaxRestarts));
        assert_eq!(s.run_stops().len(), 4);
        let lambdas: Vec<usize> = s.history().iter().map(|g| g.population_size).collect();
        assert_eq!(lambdas.first(), Some(&7));
        assert_eq!(lambdas.last(), Some(&56));
        assert_eq!(s.population_size(), 56);
    }

    #[test]
    fn budget_is_never_exceeded() {
        for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
            let solver =
                boxed(5, 1.0).with_ranking(ranking).with_max_evaluations(500).unwrap().with_ipop_restarts(5).unwrap();
            let (s, _) = run(Plain::new(Func::Rosenbrock, 5), solver);
            assert!(s.evaluations() <= 500);
            assert!(s.evaluations() + s.evals_per_generation(s.population_size()) > 500);
            assert_eq!(s.stop_reason(), Some(Stop::Budget));
        }
        // A budget smaller than one generation stops before evaluating anything.
        let solver = boxed(5, 1.0).with_max_evaluations(3).unwrap();
        let (s, state) = run(Plain::new(Func::Sphere, 5), solver);
        assert_eq!(s.evaluations(), 0);
        assert_eq!(s.stop_reason(), Some(Stop::Budget));
        assert!(state.termination_status.terminated());
    }

    #[test]
    fn nan_and_inf_fitness_do_not_panic() {
        struct Wild;
        impl CostFunction for Wild {
            type Param = Vec<f64>;
            type Output = Fitness;
            fn cost(&self, x: &Vec<f64>) -> Result<Fitness, Error> {
                Ok(match (x[0] * 10.0).floor() as i64 % 4 {
                    0 => Fitness::new(f64::NAN, 0.0, 0.0),
                    1 => Fitness::diverged(),
                    2 => Fitness::new(1.0, f64::NAN, f64::NEG_INFINITY),
                    _ => Fitness::feasible(x[1].abs()),
                })
            }
        }
        for ranking in [Ranking::Deb, Ranking::AugmentedLagrangian] {
            let solver =
                boxed(2, 0.0).with_ranking(ranking).with_max_evaluations(2000).unwrap().with_ipop_restarts(2).unwrap();
            let (s, _) = run(Wild, solver);
            assert!(s.stop_reason().is_some());
            let json = serde_json::to_string(&s).unwrap();
            let back: CmaEs = serde_json::from_str(&json).unwrap();
            assert_eq!(serde_json::to_string(&back).unwrap(), json);
        }
        // Everything diverges: flat fitness, still no panic and in-box points.
        struct AllInf;
        impl CostFunction for AllInf {
            type Param = Vec<f64>;
            type Output = Fitness;
            fn cost(&self, _x: &Vec<f64>) -> Result<Fitness, Error> {
                Ok(Fitness::diverged())
            }
        }
        let (s, _) = run(AllInf, boxed(3, 0.0).with_max_evaluations(2000).unwrap());
        assert!(s.best_feasible().is_none());
        let (x, _) = s.least_violating().unwrap();
        assert!(x.iter().all(|v| (-5.0..=5.0).contains(v)));
        let json = serde_json::to_string(&s).unwrap();
        let back: CmaEs = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn bound_transform_is_inverse_and_in_box() {
        let b = Bounds { lower: vec![0.0], upper: vec![10.0] };
        for k in -2000..=2000 {
            let x = f64::from(k) * 0.0137;
            let y = b.phenotype_of(0, x);
            assert!((0.0..=10.0).contains(&y));
            let back = b.phenotype_of(0, b.genotype_of(0, y));
            assert!((back - y).abs() < 1e-12, "x = {x}, y = {y}, back = {back}");
        }
        assert_eq!(b.phenotype_of(0, 3.0).to_bits(), 3.0_f64.to_bits());
        assert!((b.phenotype_of(0, 10.5) - 10.0).abs() < 1e-15);
        assert!((b.phenotype_of(0, -0.5)).abs() < 1e-15);
    }

    #[test]
    fn default_population_size_rounds_up_to_threads() {
        assert_eq!(default_population_size(10, 1), 10);
        assert_eq!(default_population_size(10, 4), 12);
        assert_eq!(default_population_size(2, 2), 6);
        assert_eq!(default_population_size(1, 0), 4);
        assert_eq!(default_population_size(30, 8), 16);
    }

    #[test]
    fn bad_settings_name_the_setting() {
        let s = || CmaEs::new(vec![1.0, 2.0]).unwrap();
        let msg = |e: CmaesError| e.to_string();
        assert!(msg(s().with_population_size(1).unwrap_err()).contains("population_size"));
        assert!(msg(s().with_sigma0(0.0).unwrap_err()).contains("sigma0"));
        assert!(msg(s().with_sigma0(f64::NAN).unwrap_err()).contains("sigma0"));
        assert!(msg(s().with_max_evaluations(0).unwrap_err()).contains("max_evaluations"));
        assert!(msg(s().with_tol_x(-1.0).unwrap_err()).contains("tol_x"));
        assert!(msg(s().with_tol_fun(f64::INFINITY).unwrap_err()).contains("tol_fun"));
        assert!(msg(s().with_max_condition(0.5).unwrap_err()).contains("max_condition"));
        assert!(msg(s().with_target(f64::NAN).unwrap_err()).contains("target"));
        assert!(msg(s().with_ipop_restarts(31).unwrap_err()).contains("ipop_restarts"));
        assert!(matches!(CmaEs::new(vec![]).unwrap_err(), CmaesError::InvalidX0 { .. }));
        assert!(msg(CmaEs::new(vec![f64::INFINITY]).unwrap_err()).contains("x0[0]"));
        assert_eq!(
            s().with_bounds(vec![0.0], vec![1.0, 2.0]).unwrap_err(),
            CmaesError::BoundsLength { lower: 1, upper: 2, dimension: 2 }
        );
        let e = s().with_bounds(vec![0.0, 3.0], vec![5.0, 3.0]).unwrap_err();
        assert!(matches!(e, CmaesError::InvalidBound { index: 1, .. }));
        assert!(msg(e).contains("index 1"));
        let e = s().with_bounds(vec![0.0, f64::NEG_INFINITY], vec![5.0, 3.0]).unwrap_err();
        assert!(matches!(e, CmaesError::InvalidBound { index: 1, .. }));
        let e = s().with_bounds(vec![0.0, 3.0], vec![5.0, 4.0]).unwrap_err();
        assert!(matches!(e, CmaesError::X0OutsideBounds { index: 1, .. }));
        let bad = CmaesConfig { sigma0: -1.0, ..CmaesConfig::default() };
        assert!(msg(s().with_config(bad).unwrap_err()).contains("sigma0"));
        let toml_like: Result<CmaesConfig, _> = serde_json::from_str(r#"{"sigma": 1.0}"#);
        assert!(toml_like.is_err());
    }

    #[test]
    fn fitness_sanitising() {
        assert!(Fitness::feasible(1.0).is_feasible());
        assert!(!Fitness::new(f64::NAN, 0.0, 0.0).is_feasible());
        assert!(!Fitness::new(1.0, f64::NAN, 0.0).is_feasible());
        assert!(!Fitness::new(f64::INFINITY, 0.0, 0.0).is_feasible());
        assert!(Fitness::new(1.0, -1.0, -1.0).is_feasible());
        assert!(!Fitness::with_constraint(1.0, 0.5).is_feasible());
        let json = serde_json::to_string(&Fitness::diverged()).unwrap();
        assert_eq!(json, r#"{"objective":"inf","violation":"inf","constraint":"inf"}"#);
        let back: Fitness = serde_json::from_str(&json).unwrap();
        assert_eq!(back, Fitness::diverged());
    }
}

//! The falsifier: a worst-case search of an uncertainty box for the lowest robustness of the
//! funnel guarantee around one complete simulate config ([`falsify`]).
//!
//! # Robustness and the search score
//! Each point u of the unit cube [0, 1]^d is one deviation ([`Uncertainty::at`]), applied to the
//! config and simulated as evaluated: `sim.stop_on_breach = true`, `sim.log_period = 0`, the
//! config's own substeps and `sim.violation_margin` ([`counterexample_config`] is that config).
//! Its robustness is that of the spec funnel,
//!
//! ρ = min over t and joints of (F_j(t) − |e_j(t)|) / F_j(t)  (= min of `metrics.min_margin`),
//!
//! taken in dense time: a lower bound over every control interval, not only at its ticks
//! (docs/model.md, "Dense-time margin"; `metrics.sampled_min_margin` is the ticks' value). So
//! ρ ≤ 0 when the true error reached the spec funnel, at a tick or between two. A run is a counterexample when
//! any [`BreachKind`] occurs. The search minimises a *score* ([`Evaluation::score`]) that ranks
//! every counterexample below every clean run (clean runs have ρ > 0, counterexamples a score
//! ≤ 0) and stays graded, so CMA-ES can descend:
//!
//! | kind                   | score                                                        |
//! |------------------------|--------------------------------------------------------------|
//! | none                   | ρ (> 0)                                                      |
//! | [`BreachKind::Spec`] / [`BreachKind::ControllerFunnel`] | min(ρ, 1 − \|e_b\|/F_b) ≤ 0, with e_b, F_b the error and the bound of the funnel left, at the breach (the measured error and the PCC's own funnel for a controller-funnel exit) |
//! | [`BreachKind::RejectedInitial`] | 1 − \|e_0\|/F_0 ≤ 0 of the funnel that refused the initial error (also its robustness: no run) |
//! | [`BreachKind::Divergence`] | min(ρ, 0) − 1: below every other kind                   |
//!
//! The report orders by what a user reads: counterexamples first, then by ρ (then score), so
//! [`Falsification::worst`] is the counterexample of lowest spec robustness when there is one.
//!
//! Clean runs are graded by the spec margin only; a run that approaches the PCC's own (tighter)
//! funnel is not graded towards it, because the rollout does not record the measured error's
//! margin to that funnel (a `controller_min_margin` metric would add that).
//!
//! # Methods and the budget split ([`FalsifySettings`])
//! One budget of simulations is spent in this order, each method on what it is good at:
//! 1. [`Method::Random`] (`random_share`, default 5 %): uniform points of the cube (log-uniform
//!    on log-scaled dimensions, as the scenario draws), seeded ChaCha8: the interior.
//! 2. [`Method::Corners`] (up to `corner_share`, default 70 %): the corners of the box, where
//!    the worst case of a monotone effect sits ([`all_corners`], [`covering_design`]). The noise seed is not a corner
//!    dimension (its ends are not extremes of anything); each corner gets a drawn seed.
//! 3. [`Method::Broad`] (`broad_share`, default 10 %): one CMA-ES from the centre with a large σ.
//! 4. [`Method::Local`] (the rest, including what the corners left): `local_restarts` CMA-ES runs
//!    with a small σ, each from one of the worst distinct points found before this phase (as
//!    many as the budget left holds at least one generation each for), the budget shared evenly
//!    among the restarts left.
//!
//! The CMA-ES runs search the unbounded space and evaluate the point clipped to the cube, plus
//! the squared distance to the cube: clipping puts probability mass on the faces and corners
//! (the worst case is often at a corner, where a smooth box transform never quite arrives) and
//! the penalty keeps the mean from drifting away from them.
//!
//! # Determinism
//! Points are evaluated in batches (a generation, or 64 sampled points) by the evaluator
//! ([`crate::evaluator`]: rayon here, Ray actors on a cluster), collected in order; every decision
//! is taken from the ordered results. The result is bit-identical at any thread count and on any
//! evaluator, for a seed.

mod certify;
mod corners;
mod envelope;
mod evaluate;
mod search;
mod subject;

#[cfg(test)]
mod tests;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use funnelbot_env::{Config, Deviation, Metrics, Uncertainty};

pub use certify::{Certificate, CertifySettings, MAX_DRAWS, clopper_pearson_upper};
pub use corners::{all_corners, covering_design};
pub use envelope::{Direction, Edge, Envelope, EnvelopeSettings, Step, envelope};
pub use evaluate::SEED_DIMENSION;
pub use subject::{AnyArm, Outcome, Subject, TwoLink};

use crate::error::TunerError;
use crate::evaluator::Evaluator;
pub use evaluate::{Context, PointCell};
use funnelbot_cmaes::default_population_size;

/// Settings of one falsification. Every field has a default ([`Default`]); [`falsify`] checks
/// them ([`FalsifySettings::validate`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FalsifySettings {
    /// Simulations in all (1 ..= 10⁸). Default 3000.
    pub budget: u64,
    /// Seed of every random choice (sampling, corner seeds, CMA-ES).
    pub seed: u64,
    /// Share of the budget for uniform random sampling, in [0, 1]. Default 0.05.
    pub random_share: f64,
    /// Largest share of the budget the corners may take, in [0, 1]; what they leave goes to the
    /// local searches. Default 0.7 (the 2¹¹ corners of the default box in a budget of 3000).
    pub corner_share: f64,
    /// Share of the budget for the broad CMA-ES, in [0, 1]. Default 0.1.
    /// `random_share + corner_share + broad_share` ≤ 1; the local searches get the rest.
    pub broad_share: f64,
    /// Every corner is enumerated when the box has at most this many corner dimensions and
    /// they fit in the corner share; otherwise a strength-3 covering design, filled up with
    /// distinct random corners (0 ..= 24). Default 12.
    pub corner_limit: usize,
    /// Local CMA-ES runs, each from one of the worst distinct points found before it (1 ..= 1000).
    /// Default 4.
    pub local_restarts: usize,
    /// σ0 of the local CMA-ES runs, in unit-cube units, in (0, 1]. Default 0.1.
    pub local_sigma: f64,
    /// σ0 of the broad CMA-ES, in unit-cube units, in (0, 1]. Default 0.3.
    pub broad_sigma: f64,
}

impl Default for FalsifySettings {
    fn default() -> Self {
        Self {
            budget: 3000,
            seed: 0,
            random_share: 0.05,
            corner_share: 0.7,
            broad_share: 0.1,
            corner_limit: 12,
            local_restarts: 4,
            local_sigma: 0.1,
            broad_sigma: 0.3,
        }
    }
}

/// Most simulations one falsification may be given.
pub const MAX_BUDGET: u64 = 100_000_000;
/// Largest `corner_limit`: 2²⁴ corners is already far past any budget this tool runs.
pub const MAX_CORNER_LIMIT: usize = 24;

impl FalsifySettings {
    /// Check every field; the error names `falsify.<field>`, the value and the allowed range.
    pub fn validate(&self) -> Result<(), TunerError> {
        if !(1..=MAX_BUDGET).contains(&self.budget) {
            return Err(TunerError::invalid("falsify.budget", self.budget, format!("1..={MAX_BUDGET}")));
        }
        for (name, share) in [
            ("random_share", self.random_share),
            ("corner_share", self.corner_share),
            ("broad_share", self.broad_share),
        ] {
            if !(0.0..=1.0).contains(&share) {
                return Err(TunerError::invalid(format!("falsify.{name}"), share, "a share in [0, 1]"));
            }
        }
        let sum = self.random_share + self.corner_share + self.broad_share;
        if sum > 1.0 {
            return Err(TunerError::invalid(
                "falsify.random_share + corner_share + broad_share",
                sum,
                "at most 1 (the local searches get the rest)",
            ));
        }
        if self.corner_limit > MAX_CORNER_LIMIT {
            return Err(TunerError::invalid(
                "falsify.corner_limit",
                self.corner_limit,
                format!("0..={MAX_CORNER_LIMIT}"),
            ));
        }
        if !(1..=1000).contains(&self.local_restarts) {
            return Err(TunerError::invalid("falsify.local_restarts", self.local_restarts, "1..=1000"));
        }
        for (name, sigma) in [("local_sigma", self.local_sigma), ("broad_sigma", self.broad_sigma)] {
            if !(sigma > 0.0 && sigma <= 1.0) {
                return Err(TunerError::invalid(format!("falsify.{name}"), sigma, "in (0, 1] (unit-cube units)"));
            }
        }
        Ok(())
    }
}

/// How a point was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Random,
    Corners,
    Local,
    Broad,
}

impl Method {
    /// Every method, in the order the budget is spent.
    pub const ALL: [Method; 4] = [Method::Random, Method::Corners, Method::Broad, Method::Local];

    /// The snake_case name (as in the JSON).
    pub fn name(self) -> &'static str {
        match self {
            Method::Random => "random",
            Method::Corners => "corners",
            Method::Local => "local",
            Method::Broad => "broad",
        }
    }
}

/// What makes a run a counterexample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BreachKind {
    /// The true error reached the spec funnel (ρ ≤ 0).
    Spec,
    /// The measured error reached the PCC's own funnel (PCC is undefined there: the run stops).
    ControllerFunnel,
    /// The drawn initial error is outside a funnel at t = 0: the config refuses it.
    RejectedInitial,
    /// The run blew up or the integrator could not continue.
    Divergence,
    /// A joint of an n-joint arm reached its position limit: the run stops at the mechanical
    /// stop, where the rigid model ends (the 2-link arm has no limits).
    JointLimit,
}

impl BreachKind {
    /// Every kind, in the order reports list them.
    pub const ALL: [BreachKind; 5] = [
        BreachKind::Spec,
        BreachKind::ControllerFunnel,
        BreachKind::RejectedInitial,
        BreachKind::Divergence,
        BreachKind::JointLimit,
    ];

    /// The snake_case name (as in the JSON).
    pub fn name(self) -> &'static str {
        match self {
            BreachKind::Spec => "spec",
            BreachKind::ControllerFunnel => "controller_funnel",
            BreachKind::RejectedInitial => "rejected_initial",
            BreachKind::Divergence => "divergence",
            BreachKind::JointLimit => "joint_limit",
        }
    }
}

/// One simulated point of the box: of the 2-link arm by default, of any serial arm as
/// `Evaluation<ArmDeviation, ArmMetrics>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation<P = Deviation, M = Metrics> {
    pub method: Method,
    /// The point of the unit cube, one coordinate per [`Falsification::dimensions`] entry.
    pub u: Vec<f64>,
    /// The deviation at `u`.
    pub deviation: P,
    /// ρ of the spec funnel (module docs); for a rejected initial condition the margin of the
    /// initial error to the funnel that refused it.
    pub robustness: f64,
    /// Why it is a counterexample, if it is one.
    pub kind: Option<BreachKind>,
    /// The run's metrics (all zero for a rejected initial condition: nothing ran).
    pub metrics: M,
    /// The search score (module docs): ρ for a clean run, ≤ 0 for a counterexample.
    pub score: f64,
}

/// An evaluation of the subject `S` (inside the falsifier, which is generic over it).
type Eval<S> = Evaluation<<S as Subject>::Point, <S as Subject>::Metrics>;

impl<P, M> Evaluation<P, M> {
    /// Whether some [`BreachKind`] occurred.
    pub fn is_counterexample(&self) -> bool {
        self.kind.is_some()
    }
}

/// What one method contributed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: Method,
    pub evaluations: u64,
    /// Lowest robustness among its evaluations (`None`: it had none).
    pub worst_robustness: Option<f64>,
    /// Its distinct counterexamples.
    pub counterexamples: u64,
}

/// The result of [`falsify`] (for [`AnyArm`]: `Falsification<ArmDeviation, ArmMetrics>`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Falsification<P = Deviation, M = Metrics> {
    /// Simulations run.
    pub evaluations: u64,
    /// The names of the box's varying dimensions, in the order of every `u`.
    pub dimensions: Vec<String>,
    /// The worst evaluation: a counterexample if there is one, the lowest robustness among
    /// those (then the lowest score).
    pub worst: Evaluation<P, M>,
    /// Every distinct point with a kind, worst first in the order of `worst`.
    pub counterexamples: Vec<Evaluation<P, M>>,
    /// One entry per method, in [`Method::ALL`] order.
    pub methods: Vec<MethodSummary>,
}

/// The statistical certificate around a config of `S`: N = ⌈ln(1/δ)/ε⌉ i.i.d. draws from the
/// box's law, and the exact Clopper–Pearson bound on the probability that a drawn arm breaches
/// ([`clopper_pearson_upper`]; docs/tuning.md, "The statistical certificate").
pub fn certify<S: Subject>(
    config: &S::Config,
    uncertainty: &Uncertainty,
    settings: &CertifySettings,
    evaluator: &dyn Evaluator,
    progress: &mut dyn FnMut(u64),
) -> Result<Certificate<S::Point, S::Metrics>, TunerError> {
    certify::certify_subject::<S>(config, uncertainty, settings, evaluator, progress)
}

/// Search `uncertainty` around `config` (a complete simulate config of the arm `S`, e.g.
/// `tuned.toml` or the tuner's candidate; for [`AnyArm`] an `arm.toml`, whose per-joint fields
/// of the box are one dimension per joint of the chain and where a joint reaching its position
/// limit is a counterexample, [`BreachKind::JointLimit`]) for the lowest robustness, every
/// rollout on `evaluator` ([`crate::evaluator::Local`]: inside the caller's rayon pool).
/// Deterministic for a seed at any thread count and on any evaluator.
/// `progress(evaluations_done)` after every batch.
pub fn falsify<S: Subject>(
    config: &S::Config,
    uncertainty: &Uncertainty,
    settings: &FalsifySettings,
    evaluator: &dyn Evaluator,
    progress: &mut dyn FnMut(u64),
) -> Result<Falsification<S::Point, S::Metrics>, TunerError> {
    settings.validate()?;
    uncertainty.validate("uncertainty")?;
    let ctx = Context::<S>::new(config.clone(), uncertainty.clone())?;
    let search = search::Search { ctx: &ctx, evaluator };
    let mut log = search::Log::default();
    let budget = settings.budget;
    let share = |s: f64| ((budget as f64) * s).floor() as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);

    search::random(search, &mut log, share(settings.random_share), &mut rng, progress)?;
    let corners =
        corners::plan(&ctx.corner_dimensions(), share(settings.corner_share), settings.corner_limit, &mut rng);
    search::corners(search, &mut log, &corners, &mut rng, progress)?;
    let broad_budget = share(settings.broad_share);
    let centre = vec![0.5; ctx.dimension()];
    let seed = settings.seed.wrapping_add(1);
    search::cmaes(search, &mut log, Method::Broad, centre, settings.broad_sigma, broad_budget, seed, progress)?;
    if log.len() == 0 {
        // A budget too small for any share (`--budget 1`: every share rounds down to nothing)
        // goes to random points, so that every budget of at least one simulation runs one.
        search::random(search, &mut log, budget, &mut rng, progress)?;
    }
    // The starts are chosen before the local phase, so each restart opens a different basin
    // rather than re-entering the one the previous restart deepened.
    // As many restarts as the budget left holds generations for, up to `local_restarts`.
    let lambda = default_population_size(ctx.dimension(), 1) as u64;
    let affordable = (budget.saturating_sub(log.len()) / lambda).max(1) as usize;
    let starts = log.worst_distinct(settings.local_restarts.min(affordable));
    for (k, start) in starts.iter().enumerate() {
        let left = budget.saturating_sub(log.len());
        let restarts_left = (starts.len() - k) as u64;
        let seed = settings.seed.wrapping_add(2 + k as u64);
        let start = start.clone();
        search::cmaes(
            search,
            &mut log,
            Method::Local,
            start,
            settings.local_sigma,
            left / restarts_left,
            seed,
            progress,
        )?;
    }
    log.finish(ctx.dimension_names())
}

/// The complete config of one evaluation (deviation applied, evaluation sim settings), which
/// `simulate --config` reproduces bit for bit (for an arm: [`Subject::evaluation_config`] of
/// [`AnyArm`], which `simulate --arm` reproduces).
pub fn counterexample_config(config: &Config, e: &Evaluation) -> Result<Config, TunerError> {
    TwoLink::evaluation_config(config, &e.deviation)
}

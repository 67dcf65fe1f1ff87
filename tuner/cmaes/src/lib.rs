//! CMA-ES with constraints, box bounds and IPOP restarts, as an argmin 0.11 [`Solver`].
//!
//! One argmin iteration is one generation of the (μ/μ_w, λ)-CMA-ES of Hansen, *The CMA
//! Evolution Strategy: A Tutorial* (arXiv:1604.00772), with pycma's positive-weight defaults.
//! A generation is a short pipeline, one module per step:
//!
//! | step     | what                                                        | module             |
//! |----------|-------------------------------------------------------------|--------------------|
//! | sample   | λ points m + σ B D z in genotype space, mapped into the box | `distribution.rs`, [`bounds`] |
//! | evaluate | the problem's `bulk_cost` (parallel, order preserving)      | [`fitness`]        |
//! | rank     | Deb's feasibility rules or f + P(g) (augmented Lagrangian)  | [`rank`], [`lagrangian`] |
//! | update   | mean, evolution paths, C, σ; eigendecomposition of C        | `distribution.rs`, `strategy.rs` |
//! | record   | telemetry ([`Generation`]), argmin's state and log line     | [`record`]         |
//! | stop     | stop rules, then an IPOP restart or the end                 | [`stop`], [`restart`] |
//!
//! The solver has one configuration surface, [`Settings`] (defaults written once, validated by
//! [`CmaEs::new`]).
//!
//! Whatever the ranking, the solver keeps the best *feasible* point seen over the whole run
//! (across restarts), [`CmaEs::best_feasible`], and the Deb-best point,
//! [`CmaEs::least_violating`], which is the answer when nothing feasible was ever found.
//!
//! # Determinism
//! One seeded `ChaCha8Rng`; all sampling, ranking and updates are serial; only
//! `Problem::bulk_cost` (rayon, order preserving) runs in parallel. The same seed gives a
//! bit-identical run whatever the thread count.
//!
//! # Checkpoint and resume through argmin
//! The solver holds everything needed to continue (RNG position in rand_chacha's own serde form,
//! distribution, AL coefficients, restart counters, incumbents, evaluation counter, history) and
//! is `Serialize`/`Deserialize`; [`CmaEs::check_resumable`] validates a deserialised solver
//! against a fresh one built from the same problem before it is trusted. argmin's
//! `PopulationState` is *not* a good JSON payload: its default `target_cost` is −∞, which
//! serde_json writes as `null` and cannot read back. The recipe is therefore:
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
//! an uninterrupted run (tested). Non-finite floats are written as the strings `"inf"`, `"-inf"`,
//! `"NaN"` (`real.rs`). With argmin's own `FileCheckpoint` (bincode), `run()` loads an existing
//! file first, replacing the configured state and solver: delete stale files before a fresh run.

pub mod bounds;
mod distribution;
pub mod fitness;
pub mod lagrangian;
pub mod objective;
pub mod rank;
pub mod real;
pub mod record;
pub mod restart;
pub mod settings;
pub mod stop;
mod strategy;
mod validate;

#[cfg(test)]
mod tests;

use std::cmp::Ordering;

use argmin::core::{
    CostFunction, Error, KV, PopulationState, Problem, Solver, State, TerminationReason, TerminationStatus,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use bounds::Bounds;
pub use fitness::Fitness;
pub use objective::Batched;
pub use record::Generation;
pub use settings::{
    Converged, DEFAULT_MAX_CONDITION, DEFAULT_SIGMA0, DEFAULT_TOL_FUN, DEFAULT_TOL_X_REL, MAX_IPOP_RESTARTS,
    MAX_POPULATION_SIZE, Ranking, RestartMean, Settings, default_population_size,
};
pub use stop::Stop;

use distribution::Distribution;
use lagrangian::AlState;
use rank::{Key, Ranked, deb_cmp};
use record::Evaluated;
use stop::KeyHistory;
use strategy::Strategy;

/// argmin state type used by [`CmaEs`].
pub type CmaesState = PopulationState<Vec<f64>, f64>;

/// Errors of the CMA-ES set-up and of a deserialised solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CmaesError {
    /// A setting is out of range.
    #[error("invalid CMA-ES setting `{setting}` = {value}: {requirement}")]
    InvalidSetting {
        /// Name of the [`Settings`] field.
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
    /// A deserialised solver breaks an invariant or disagrees with the problem it is resumed on.
    #[error("solver state `{field}` = {value}: expected {expected}")]
    InvalidState {
        /// Path of the field inside the serialised solver, e.g. `run.distribution.sigma`.
        field: String,
        /// The value found, formatted.
        value: String,
        /// What it must be.
        expected: String,
    },
}

/// An evaluated point (in-box phenotype) and its sanitised fitness.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Candidate {
    #[serde(with = "real::vec")]
    x: Vec<f64>,
    fitness: Fitness,
}

/// One (re)start: its distribution and the key history its stop rules read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Run {
    distribution: Distribution,
    keys: KeyHistory,
}

/// CMA-ES solver for argmin; see the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CmaEs {
    settings: Settings,
    #[serde(with = "real::vec")]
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
    /// A solver starting at `x0` (non-empty, finite, inside `bounds` if any) with `settings`
    /// (validated).
    pub fn new(x0: Vec<f64>, bounds: Option<Bounds>, settings: Settings) -> Result<Self, CmaesError> {
        settings.validate()?;
        if x0.is_empty() {
            return Err(CmaesError::InvalidX0 { reason: "x0 is empty".into() });
        }
        if let Some((i, v)) = x0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(CmaesError::InvalidX0 { reason: format!("x0[{i}] = {v} is not finite") });
        }
        if let Some(b) = &bounds {
            if b.len() != x0.len() {
                return Err(CmaesError::BoundsLength {
                    lower: b.lower.len(),
                    upper: b.upper.len(),
                    dimension: x0.len(),
                });
            }
            b.check()?;
            if let Some(i) = (0..x0.len()).find(|&i| !b.contains(i, x0[i])) {
                return Err(CmaesError::X0OutsideBounds {
                    index: i,
                    value: x0[i],
                    lower: b.lower[i],
                    upper: b.upper[i],
                });
            }
        }
        Ok(CmaEs {
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            settings,
            x0,
            bounds,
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

    /// The settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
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
        self.run
            .as_ref()
            .map_or_else(|| self.settings.lambda_of_restart(self.dimension(), 0), |r| r.distribution.lambda)
    }

    /// Current σ (σ0 before the first generation).
    pub fn sigma(&self) -> f64 {
        self.run.as_ref().map_or(self.settings.sigma0, |r| r.distribution.sigma)
    }

    /// Current mean mapped into the box (x0 before the first generation).
    pub fn mean(&self) -> Vec<f64> {
        match &self.run {
            Some(r) => self.phenotype_of(&r.distribution.mean),
            None => self.x0.clone(),
        }
    }

    /// An argmin state to continue this solver with (see "Checkpoint and resume" in the module
    /// docs): `iter` = generations done, best individual/cost as a generation sets them.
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

    /// Evaluate: the batch (λ candidates, plus the mean in AL mode) through the problem's
    /// `bulk_cost`, sanitised and counted.
    fn evaluate<O>(
        &mut self,
        problem: &mut Problem<O>,
        points: Vec<Vec<f64>>,
        lambda: usize,
    ) -> Result<Evaluated, Error>
    where
        O: CostFunction<Param = Vec<f64>, Output = Fitness> + Sync,
    {
        let raw = problem.bulk_cost(&points)?;
        if raw.len() != points.len() {
            return Err(argmin::core::ArgminError::InvalidParameter {
                text: format!("bulk_cost returned {} values for {} points", raw.len(), points.len()),
            }
            .into());
        }
        self.evaluations += points.len() as u64;
        let fitness = raw.into_iter().map(Fitness::sanitized).collect();
        Ok(Evaluated { points, fitness, lambda })
    }

    /// Keeps the run's incumbents; true if the best feasible point improved.
    fn update_incumbents(&mut self, ev: &Evaluated) -> bool {
        let mut improved = false;
        for (x, f) in ev.points.iter().zip(&ev.fitness) {
            if f.violation <= 0.0 && self.best_feasible.as_ref().is_none_or(|b| f.objective < b.fitness.objective) {
                self.best_feasible = Some(Candidate { x: x.to_vec(), fitness: *f });
                improved = true;
            }
            if self.least_violating.as_ref().is_none_or(|b| deb_cmp(f, &b.fitness) == Ordering::Less) {
                self.least_violating = Some(Candidate { x: x.to_vec(), fitness: *f });
            }
        }
        improved
    }

    /// Rank: the ranking keys of the population (AL once active, else Deb) and the orders.
    fn rank(&mut self, ev: &Evaluated) -> Ranked {
        let pop = ev.population();
        let al_active = self.settings.ranking == Ranking::AugmentedLagrangian
            && (!self.settings.find_feasible_first || self.best_feasible.is_some());
        let keys = if al_active {
            self.al.keys(pop, ev.fitness[ev.lambda], self.dimension())
        } else {
            pop.iter().map(Key::deb).collect()
        };
        Ranked::new(pop, keys)
    }

    /// Stop: Target, the (re)start's own rules, then the budget for one more generation; a
    /// rule that holds ends the (re)start (restart or stop).
    fn stop_or_continue(&mut self, run: Run, ranked: &Ranked, cond: f64) {
        let target_hit = match (self.settings.target, &self.best_feasible) {
            (Some(t), Some(bf)) => bf.fitness.objective <= t,
            _ => false,
        };
        let reason = if target_hit {
            Some(Stop::Target)
        } else if stop::converged(&self.settings, &self.history, run.distribution.sigma) {
            Some(Stop::Converged)
        } else {
            stop::check(&self.settings, &run.distribution, &run.keys, ranked, cond)
        };
        let lambda = run.distribution.lambda;
        self.run = Some(run);
        match reason {
            Some(r) => self.end_run(r),
            None if !self.budget_allows(lambda) => self.end_run(Stop::Budget),
            None => {}
        }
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
            "sigma0" => self.settings.sigma0;
            "seed" => self.settings.seed;
        );
        Ok((state, Some(kv)))
    }

    /// One generation: sample → evaluate → rank → update → record → stop.
    fn next_iter(&mut self, problem: &mut Problem<O>, state: CmaesState) -> Result<(CmaesState, Option<KV>), Error> {
        self.ensure_started();
        if self.stop.is_some() {
            return Ok((state, None));
        }
        let Some(mut run) = self.run.take() else {
            return Ok((state, None));
        };
        let lambda = run.distribution.lambda;

        let (steps, genotypes) = run.distribution.sample(&mut self.rng);
        let mut points: Vec<Vec<f64>> = genotypes.iter().map(|g| self.phenotype_of(g)).collect();
        if self.settings.ranking == Ranking::AugmentedLagrangian {
            points.push(self.phenotype_of(&run.distribution.mean));
        }

        let ev = self.evaluate(problem, points, lambda)?;
        let improved = self.update_incumbents(&ev);

        let ranked = self.rank(&ev);

        let strategy = Strategy::new(self.dimension(), lambda);
        let cond = run.distribution.update(&strategy, &steps, &ranked.order, ranked.is_flat());
        let pop = ev.population();
        let deb_best = ranked.deb_order[0];
        run.keys.push(&ranked, Key::deb(&pop[deb_best]), Key::deb(&pop[ranked.deb_order[lambda / 2]]));

        let (record, kv) = self.record(&ev, run.distribution.sigma, cond);
        self.history.push(record);
        self.generation += 1;
        let state = self.argmin_state(state, &ev, deb_best, improved);

        self.stop_or_continue(run, &ranked, cond);
        Ok((state, Some(kv)))
    }

    fn terminate(&mut self, _state: &CmaesState) -> TerminationStatus {
        match self.stop {
            None => TerminationStatus::NotTerminated,
            Some(Stop::TolX | Stop::TolFun | Stop::Converged) => {
                TerminationStatus::Terminated(TerminationReason::SolverConverged)
            }
            Some(Stop::Target) => TerminationStatus::Terminated(TerminationReason::TargetCostReached),
            Some(s) => TerminationStatus::Terminated(TerminationReason::SolverExit(s.to_string())),
        }
    }
}

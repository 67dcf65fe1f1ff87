//! What a generation leaves behind: its [`Generation`] record (the run's telemetry, copied into
//! `result.json`), argmin's key-value log line, and argmin's state (best individual and cost).

use argmin::core::KV;
use serde::{Deserialize, Serialize};

use super::fitness::Fitness;
use super::real;
use super::{CmaEs, CmaesState};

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
    #[serde(with = "real::opt")]
    pub best_feasible_objective: Option<f64>,
    /// Best feasible objective within this generation.
    #[serde(with = "real::opt")]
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
    #[serde(with = "real::opt")]
    pub al_multiplier: Option<f64>,
    /// AL penalty factor μ_AL (AL mode only).
    #[serde(with = "real::opt")]
    pub al_penalty: Option<f64>,
}

/// This generation's evaluated points (in-box) and their sanitised fitness; in AL mode the last
/// point is the mean, which is not part of the population.
pub(super) struct Evaluated {
    pub(super) points: Vec<Vec<f64>>,
    pub(super) fitness: Vec<Fitness>,
    pub(super) lambda: usize,
}

impl Evaluated {
    /// The λ candidates' fitness.
    pub(super) fn population(&self) -> &[Fitness] {
        &self.fitness[..self.lambda]
    }
}

impl CmaEs {
    /// The telemetry of the generation just updated (σ and cond(C) after the update) and its
    /// argmin log line.
    pub(super) fn record(&self, ev: &Evaluated, sigma: f64, cond: f64) -> (Generation, KV) {
        let pop = ev.population();
        let lambda = ev.lambda;
        let al_mode = self.settings.ranking == super::Ranking::AugmentedLagrangian;
        let n_feasible = pop.iter().filter(|f| f.violation <= 0.0).count();
        let gen_min_violation = pop.iter().map(|f| f.violation).fold(f64::INFINITY, f64::min);
        let record = Generation {
            generation: self.generation,
            evaluations: self.evaluations,
            restart: self.restarts,
            population_size: lambda,
            sigma,
            best_feasible_objective: self.best_feasible.as_ref().map(|c| c.fitness.objective),
            generation_best_objective: generation_best_feasible(pop).map(|k| pop[k].objective),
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
        (record, kv)
    }

    /// argmin's state after a generation: the best is the best feasible point (cost = objective)
    /// or, while none exists, the least-violating point with cost +∞ (the individual set to it
    /// too, so that argmin's `update()`, which accepts ∞ after ∞, keeps it).
    /// `deb_best` is the index of the generation's Deb-best candidate.
    pub(super) fn argmin_state(
        &self,
        mut state: CmaesState,
        ev: &Evaluated,
        deb_best: usize,
        improved: bool,
    ) -> CmaesState {
        let pop = ev.population();
        let (individual, cost) = match (generation_best_feasible(pop), &self.best_feasible) {
            (Some(k), _) => (ev.points[k].clone(), pop[k].objective),
            (None, Some(_)) => (ev.points[deb_best].clone(), f64::INFINITY),
            (None, None) => (
                self.least_violating.as_ref().map_or_else(|| ev.points[deb_best].clone(), |c| c.x.clone()),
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
        state.individual(individual).cost(cost).population(ev.points[..ev.lambda].to_vec())
    }
}

/// The generation's best feasible candidate (lowest objective, then index).
fn generation_best_feasible(pop: &[Fitness]) -> Option<usize> {
    (0..pop.len())
        .filter(|&k| pop[k].violation <= 0.0)
        .min_by(|&i, &j| pop[i].objective.total_cmp(&pop[j].objective).then(i.cmp(&j)))
}

//! The tuning loop: CMA-ES (argmin) one generation per `Executor` run, a checkpoint after every
//! generation, held-out validation of the winner and of the paper's gains.
//!
//! Running the executor one generation at a time is what makes kill-and-resume exact: after each
//! generation the whole solver (RNG position included) is written atomically to
//! `checkpoint.json`, and `--resume` continues from it with `CmaEs::resume_state` — the
//! continuation is bit-identical to an uninterrupted run.

use std::path::Path;

use argmin::core::{CostFunction, Error as ArgminError, Executor};
use serde::{Deserialize, Serialize};

use crate::cmaes::{CmaEs, CmaesConfig, Fitness, default_population_size};
use crate::error::TunerError;
use crate::io::write_atomic;
use crate::problem::{Problem, ScenarioResult, TuneConfig, fitness_of};

/// What `checkpoint.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    pub config: TuneConfig,
    pub solver: CmaEs,
}

/// A borrowed problem for argmin (which takes its problem by value).
struct Shared<'a>(&'a Problem);

impl CostFunction for Shared<'_> {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Self::Param) -> Result<Self::Output, ArgminError> {
        Ok(self.0.fitness(x))
    }
}

/// A fresh solver for a problem, starting from the paper's gains.
pub fn new_solver(problem: &Problem) -> Result<CmaEs, TunerError> {
    let s = &problem.config.search;
    let n = problem.params.len();
    let cfg = CmaesConfig {
        sigma0: s.sigma0,
        // A multiple of 4 so 1, 2 or 4 threads split a generation evenly; not the thread count
        // itself, so that the result does not depend on --threads.
        population_size: Some(s.population.unwrap_or_else(|| default_population_size(n, 4))),
        seed: s.seed,
        ranking: s.ranking,
        max_evaluations: Some(s.budget),
        ipop_restarts: s.restarts,
        ..CmaesConfig::default()
    };
    let opt = |e: crate::cmaes::CmaesError| TunerError::Usage(format!("search: {e}"));
    let x0: Vec<f64> = problem.paper_point().iter().map(|x| x.clamp(0.5, 9.5)).collect();
    CmaEs::new(x0).map_err(opt)?.with_config(cfg).map_err(opt)?.with_bounds(vec![0.0; n], vec![10.0; n]).map_err(opt)
}

/// Run generations until CMA-ES stops (or `stop_after` generations have been done in total, an
/// interruption), checkpointing into `dir` after each one; `progress` is called after every
/// generation.
pub fn optimise(
    problem: &Problem,
    mut solver: CmaEs,
    dir: &Path,
    stop_after: Option<u64>,
    progress: &mut dyn FnMut(&CmaEs),
) -> Result<CmaEs, TunerError> {
    while solver.stop_reason().is_none() && stop_after.is_none_or(|n| solver.generations() < n) {
        let state = solver.resume_state();
        let next = solver.generations() + 1;
        let res = Executor::new(Shared(problem), solver)
            .configure(|_| state.max_iters(next))
            .run()
            .map_err(|e| TunerError::Optimiser(e.to_string()))?;
        let stalled = res.solver.generations() < next && res.solver.stop_reason().is_none();
        solver = res.solver;
        let ck = Checkpoint { config: problem.config.clone(), solver: solver.clone() };
        let json = serde_json::to_vec(&ck).map_err(|e| TunerError::Optimiser(e.to_string()))?;
        write_atomic(&dir.join("checkpoint.json"), &json)?;
        progress(&solver);
        if stalled {
            // argmin ended the run without a generation (it should not): do not spin.
            break;
        }
    }
    Ok(solver)
}

/// Read `DIR/checkpoint.json`.
pub fn load_checkpoint(dir: &Path) -> Result<Checkpoint, TunerError> {
    let path = dir.join("checkpoint.json");
    let text = std::fs::read_to_string(&path).map_err(|source| TunerError::Io { path: path.clone(), source })?;
    serde_json::from_str(&text)
        .map_err(|e| TunerError::Usage(format!("{}: not a tune checkpoint: {e}", path.display())))
}

/// One controller's results on a scenario set.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Evaluation {
    pub fitness: Fitness,
    pub scenarios: Vec<ScenarioResult>,
}

impl Evaluation {
    pub fn breaches(&self) -> usize {
        self.scenarios.iter().filter(|s| !s.feasible).count()
    }
}

/// Evaluate a box point on a scenario set (the paper's point too).
pub fn evaluate(problem: &Problem, x: &[f64], held_out: bool) -> Result<Evaluation, TunerError> {
    let cfg = problem.candidate_config(x)?;
    let set = if held_out { &problem.held_out } else { &problem.scenarios };
    let runs = run_parallel(problem, &cfg, set);
    let fitness = fitness_of(&runs, problem.config.objective, problem.config.margin);
    Ok(Evaluation { fitness, scenarios: runs })
}

/// The paper's gains on a scenario set.
pub fn evaluate_paper(problem: &Problem, held_out: bool) -> Evaluation {
    let set = if held_out { &problem.held_out } else { &problem.scenarios };
    let runs = run_parallel(problem, &problem.paper, set);
    let fitness = fitness_of(&runs, problem.config.objective, problem.config.margin);
    Evaluation { fitness, scenarios: runs }
}

fn run_parallel(
    problem: &Problem,
    cfg: &funnelbot_env::Config,
    set: &[crate::problem::Scenario],
) -> Vec<ScenarioResult> {
    use rayon::prelude::*;
    set.par_iter().map(|s| problem.run_scenario(cfg, s)).collect()
}

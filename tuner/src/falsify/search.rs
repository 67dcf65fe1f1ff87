//! The four methods over one shared, ordered log of evaluations. Every batch goes to the
//! evaluator ([`crate::evaluator`]) and is collected in order before anything is decided from it.

use std::collections::HashSet;
use std::sync::Mutex;

use argmin::core::Executor;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::evaluate::{Context, PointCell};
use super::subject::Subject;
use super::{Eval, Evaluation, Falsification, Method, MethodSummary};
use crate::error::TunerError;
use crate::evaluator::{Evaluator, evaluate};
use funnelbot_cmaes::{Batched, CmaEs, Fitness, Settings as CmaesSettings};

/// What every method searches with: the box and where its points run.
pub(super) struct Search<'a, S: Subject> {
    pub ctx: &'a Context<S>,
    pub evaluator: &'a dyn Evaluator,
}

// Not derived: a derive would ask `S: Copy`, and `S` is only a marker.
impl<S: Subject> Clone for Search<'_, S> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<S: Subject> Copy for Search<'_, S> {}

/// Points per batch of the sampling methods (a generation is the CMA-ES batch).
const BATCH: usize = 64;

/// Every evaluation so far, in the order the search made them.
pub(super) struct Log<S: Subject> {
    evaluations: Vec<Eval<S>>,
}

impl<S: Subject> Default for Log<S> {
    fn default() -> Self {
        Self { evaluations: Vec::new() }
    }
}

/// The bits of a point, to recognise one evaluated twice.
fn key(u: &[f64]) -> Vec<u64> {
    u.iter().map(|x| x.to_bits()).collect()
}

/// Lower score first; ties keep the search order (the sort is stable).
fn by_score<P, M>(a: &Evaluation<P, M>, b: &Evaluation<P, M>) -> std::cmp::Ordering {
    a.score.total_cmp(&b.score)
}

/// The order of the report: counterexamples before clean runs, then lower robustness, then
/// lower score. (The search descends the score; a user reads ρ.)
pub(super) fn by_severity<P, M>(a: &Evaluation<P, M>, b: &Evaluation<P, M>) -> std::cmp::Ordering {
    (!a.is_counterexample())
        .cmp(&!b.is_counterexample())
        .then(a.robustness.total_cmp(&b.robustness))
        .then(by_score(a, b))
}

impl<S: Subject> Log<S> {
    pub fn len(&self) -> u64 {
        self.evaluations.len() as u64
    }

    /// Evaluate `points` (in parallel, by the evaluator), append them in order.
    fn run(&mut self, search: Search<'_, S>, method: Method, points: Vec<Vec<f64>>) -> Result<&[Eval<S>], TunerError> {
        let cells: Vec<PointCell> = points.into_iter().map(|u| PointCell { method, u }).collect();
        let done = evaluate(search.evaluator, search.ctx, &cells)?;
        let from = self.evaluations.len();
        self.evaluations.extend(done);
        Ok(&self.evaluations[from..])
    }

    /// The points of the `n` lowest-scoring distinct evaluations, worst first.
    pub fn worst_distinct(&self, n: usize) -> Vec<Vec<f64>> {
        let mut sorted: Vec<&Eval<S>> = self.evaluations.iter().collect();
        sorted.sort_by(|a, b| by_score(a, b));
        let mut seen = HashSet::new();
        sorted.into_iter().filter(|e| seen.insert(key(&e.u))).take(n).map(|e| e.u.clone()).collect()
    }

    /// The result: the worst evaluation and the distinct counterexamples worst first (by
    /// [`by_severity`]), per-method sums.
    pub fn finish(self, dimensions: Vec<String>) -> Result<Falsification<S::Point, S::Metrics>, TunerError> {
        let worst = self
            .evaluations
            .iter()
            .min_by(|a, b| by_severity(a, b))
            .cloned()
            .ok_or_else(|| TunerError::invalid("falsify.budget", 0, "at least one simulation"))?;
        let mut seen = HashSet::new();
        let mut counterexamples: Vec<Eval<S>> =
            self.evaluations.iter().filter(|e| e.is_counterexample() && seen.insert(key(&e.u))).cloned().collect();
        counterexamples.sort_by(by_severity);
        let methods = Method::ALL
            .iter()
            .map(|&method| {
                let mine = self.evaluations.iter().filter(|e| e.method == method);
                MethodSummary {
                    method,
                    evaluations: mine.clone().count() as u64,
                    worst_robustness: mine.map(|e| e.robustness).min_by(f64::total_cmp),
                    counterexamples: counterexamples.iter().filter(|e| e.method == method).count() as u64,
                }
            })
            .collect();
        Ok(Falsification { evaluations: self.len(), dimensions, worst, counterexamples, methods })
    }
}

/// `n` uniform points of the cube.
pub(super) fn random<S: Subject>(
    search: Search<'_, S>,
    log: &mut Log<S>,
    n: u64,
    rng: &mut ChaCha8Rng,
    progress: &mut dyn FnMut(u64),
) -> Result<(), TunerError> {
    let d = search.ctx.dimension();
    let mut left = n as usize;
    while left > 0 {
        let k = left.min(BATCH);
        let points = (0..k).map(|_| (0..d).map(|_| rng.random_range(0.0..=1.0)).collect()).collect();
        log.run(search, Method::Random, points)?;
        left -= k;
        progress(log.len());
    }
    Ok(())
}

/// The planned corners (one bit per corner dimension), each with a drawn coordinate for the
/// other dimensions (the noise seed).
pub(super) fn corners<S: Subject>(
    search: Search<'_, S>,
    log: &mut Log<S>,
    plan: &[Vec<bool>],
    rng: &mut ChaCha8Rng,
    progress: &mut dyn FnMut(u64),
) -> Result<(), TunerError> {
    let ctx = search.ctx;
    let dims = ctx.corner_dimensions();
    for chunk in plan.chunks(BATCH) {
        let points = chunk
            .iter()
            .map(|bits| {
                let mut u: Vec<f64> = (0..ctx.dimension()).map(|_| rng.random_range(0.0..=1.0)).collect();
                for (&k, &hi) in dims.iter().zip(bits) {
                    u[k] = if hi { 1.0 } else { 0.0 };
                }
                u
            })
            .collect();
        log.run(search, Method::Corners, points)?;
        progress(log.len());
    }
    Ok(())
}

/// The CMA-ES objective: the score of the point clipped to the cube plus its squared distance
/// to the cube; every evaluation is appended to the log in the solver's order.
fn clipped<S: Subject>(
    search: Search<'_, S>,
    method: Method,
    log: &Mutex<Log<S>>,
    xs: &[&[f64]],
) -> Result<Vec<Fitness>, TunerError> {
    let clipped: Vec<Vec<f64>> = xs.iter().map(|x| x.iter().map(|v| v.clamp(0.0, 1.0)).collect()).collect();
    let penalty: Vec<f64> =
        xs.iter().zip(&clipped).map(|(x, c)| x.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum()).collect();
    let mut log = log.lock().unwrap_or_else(|p| p.into_inner());
    let done = log.run(search, method, clipped)?;
    Ok(done.iter().zip(penalty).map(|(e, p)| Fitness::feasible(e.score + p)).collect())
}

/// One CMA-ES run from `x0` with step size `sigma` and at most `budget` evaluations, one
/// generation per executor run (so `progress` sees every generation). Skipped when the budget
/// does not hold one generation.
#[allow(clippy::too_many_arguments)] // the method's own knobs, each used once
pub(super) fn cmaes<S: Subject>(
    search: Search<'_, S>,
    log: &mut Log<S>,
    method: Method,
    x0: Vec<f64>,
    sigma: f64,
    budget: u64,
    seed: u64,
    progress: &mut dyn FnMut(u64),
) -> Result<(), TunerError> {
    let settings =
        CmaesSettings { sigma0: sigma, seed, max_evaluations: Some(budget.max(1)), ..CmaesSettings::default() };
    let mut solver = CmaEs::new(x0, None, settings).map_err(|e| TunerError::Optimiser(e.to_string()))?;
    if (solver.population_size() as u64) > budget {
        return Ok(());
    }
    let shared = Mutex::new(std::mem::take(log));
    let error = Mutex::new(None);
    let batch = |xs: &[&[f64]]| clipped(search, method, &shared, xs);
    let problem = Batched::new(&batch, &error);
    let outcome = loop {
        if solver.stop_reason().is_some() {
            break Ok(());
        }
        let state = solver.resume_state();
        let next = solver.generations() + 1;
        match Executor::new(problem, solver).configure(|_| state.max_iters(next)).run() {
            Ok(res) => {
                let stalled = res.solver.generations() < next && res.solver.stop_reason().is_none();
                solver = res.solver;
                progress(shared.lock().unwrap_or_else(|p| p.into_inner()).len());
                if stalled {
                    break Ok(());
                }
            }
            Err(e) => break Err(problem.error_of(e)),
        }
    };
    *log = shared.into_inner().unwrap_or_else(|p| p.into_inner());
    outcome
}

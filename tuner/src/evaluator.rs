//! The evaluator seam: where the rollouts of the tuner and the falsifier run.
//!
//! Both decide everything from ordered results of *cells*, one rollout each: a candidate of a
//! tuning problem on one of its scenarios ([`Cell::Scenario`]), or one point of an uncertainty
//! box ([`Cell::Point`]). An [`Evaluator`] evaluates a batch of cells of one [`Job`] and returns
//! their results in cell order: [`Local`] with rayon on this machine (the default everywhere),
//! `funnelbot.distributed` with Ray actors across a cluster, each running [`Worker`] on its
//! chunk of the batch.
//!
//! A cell's result depends only on its job and the cell (every rollout is seeded from its
//! scenario, nothing is shared between rollouts), so any evaluator, chunking, order of
//! completion or retry gives the same bits; the driver reduces them in cell order, which makes
//! the same `checkpoint.json` and `falsify.json` whatever evaluated them. The job crosses to
//! workers as TOML, the format of the configs it holds (floats in shortest round-trip form, read
//! back exactly, and `inf` for an unlimited torque, which JSON cannot carry); cells and results
//! as JSON (every number in them is finite: box points, and metrics that report an overflow as
//! ∓`f64::MAX`). A worker answers each cell with the cell itself, which the driver compares with
//! the cell it sent in that place, and every evaluator's results are checked against their cells
//! (kind, scenario, point), so results that are reordered, repeated or another job's fail the run
//! instead of changing it.

use std::hash::Hasher;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use funnelbot_env::{Config, Uncertainty};

use crate::error::TunerError;
use crate::falsify::{Context, Evaluation, Method};
use crate::problem::{Problem, Scenario, ScenarioResult, TuneConfig};

/// What every cell of a batch shares, as a worker rebuilds it ([`Worker::new`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Job {
    /// A tuning problem (one counterexample round's config).
    Tune { config: Box<TuneConfig> },
    /// An uncertainty box around a complete simulate config.
    Falsify { config: Box<Config>, uncertainty: Box<Uncertainty> },
}

impl Job {
    /// The job as workers receive it (TOML), and its id: the FNV-1a hash of that text (workers
    /// keep the rebuilt job under it, so a batch of an unchanged job is not rebuilt).
    pub fn encode(&self) -> Result<(String, String), TunerError> {
        let text = toml::to_string(self).map_err(|e| TunerError::serialize("an evaluation job", e))?;
        let mut h = fnv::FnvHasher::default();
        h.write(text.as_bytes());
        Ok((format!("{:016x}", h.finish()), text))
    }
}

/// Which candidate a [`Cell::Scenario`] runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "x", rename_all = "snake_case", deny_unknown_fields)]
pub enum Candidate {
    /// The base config's own gains.
    Paper,
    /// A point of the search box [0, 10]ⁿ.
    Point(Vec<f64>),
}

/// Which scenario set a [`Cell::Scenario`] indexes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioSet {
    Training,
    HeldOut,
}

impl ScenarioSet {
    /// The scenarios of this set in `problem`.
    pub fn of(self, problem: &Problem) -> &[Scenario] {
        match self {
            ScenarioSet::Training => &problem.scenarios,
            ScenarioSet::HeldOut => &problem.held_out,
        }
    }
}

/// One rollout of a job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Cell {
    /// A candidate of a [`Job::Tune`] on scenario `index` of a set.
    Scenario { candidate: Candidate, set: ScenarioSet, index: usize },
    /// A point `u` of the unit cube of a [`Job::Falsify`], found by `method`.
    Point { method: Method, u: Vec<f64> },
}

/// The result of one [`Cell`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "result", rename_all = "snake_case", deny_unknown_fields)]
// One value per rollout (a millisecond or more of work): its size does not matter.
#[allow(clippy::large_enum_variant)]
pub enum CellResult {
    Scenario(ScenarioResult),
    Point(Evaluation),
}

impl CellResult {
    fn into_scenario(self) -> Option<ScenarioResult> {
        match self {
            CellResult::Scenario(s) => Some(s),
            CellResult::Point(_) => None,
        }
    }

    fn into_point(self) -> Option<Evaluation> {
        match self {
            CellResult::Point(e) => Some(e),
            CellResult::Scenario(_) => None,
        }
    }
}

/// A job as the driver holds it: what evaluates its cells here, and what describes it to workers.
#[derive(Clone, Copy)]
pub enum JobRef<'a> {
    Tune(&'a Problem),
    Falsify(&'a Context),
}

impl JobRef<'_> {
    /// The description a worker rebuilds this job from.
    pub fn job(&self) -> Job {
        match self {
            JobRef::Tune(p) => Job::Tune { config: Box::new(p.config.clone()) },
            JobRef::Falsify(c) => {
                Job::Falsify { config: Box::new(c.config().clone()), uncertainty: Box::new(c.uncertainty().clone()) }
            }
        }
    }

    /// Run cells, results in order: their rollouts go through the lockstep engine together
    /// ([`funnelbot_env::simulate_batch`]; the same bits as one `simulate` each).
    pub fn evaluate_many(&self, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError> {
        match self {
            JobRef::Tune(p) => {
                let runs = cells.iter().map(|cell| tune_cell(p, cell)).collect::<Result<Vec<_>, _>>()?;
                let runs: Vec<(&Config, &Scenario)> = runs.iter().map(|(c, s)| (c, *s)).collect();
                Ok(p.run_scenarios(&runs).into_iter().map(CellResult::Scenario).collect())
            }
            JobRef::Falsify(c) => {
                let points = cells
                    .iter()
                    .map(|cell| match cell {
                        Cell::Point { method, u } => Ok((*method, u.as_slice())),
                        other => Err(wrong_kind(other)),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                Ok(c.evaluate_many(&points)?.into_iter().map(CellResult::Point).collect())
            }
        }
    }
}

fn wrong_kind(cell: &Cell) -> TunerError {
    TunerError::invalid("cell.kind", format!("{cell:?}"), "a cell of the job's kind")
}

/// The candidate config and scenario a cell of a tuning problem runs.
fn tune_cell<'p>(p: &'p Problem, cell: &Cell) -> Result<(Config, &'p Scenario), TunerError> {
    let Cell::Scenario { candidate, set, index } = cell else { return Err(wrong_kind(cell)) };
    let scenarios = set.of(p);
    let scenario = scenarios.get(*index).ok_or_else(|| {
        TunerError::invalid("cell.index", index, format!("0..{} (the {set:?} scenarios)", scenarios.len()))
    })?;
    let cfg = match candidate {
        Candidate::Paper => p.paper.clone(),
        Candidate::Point(x) => {
            if x.len() != p.params.len() || !x.iter().all(|v| (0.0..=10.0).contains(v)) {
                return Err(TunerError::invalid(
                    "cell.candidate",
                    format!("{x:?}"),
                    format!("{} coordinates in [0, 10], one per search parameter", p.params.len()),
                ));
            }
            p.candidate_config(x)?
        }
    };
    Ok((cfg, scenario))
}

/// Evaluate `cells` in parallel chunks of lockstep batches (one per thread of the caller's rayon
/// pool), results in cell order.
fn evaluate_chunked(job: JobRef<'_>, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError> {
    let chunk = funnelbot_env::batch::chunk_len(cells.len(), rayon::current_num_threads());
    let chunks: Vec<Vec<CellResult>> =
        cells.par_chunks(chunk).map(|c| job.evaluate_many(c)).collect::<Result<_, _>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

/// Evaluates batches of cells; results in cell order. `Sync`: the tuner calls it from inside
/// argmin's solver.
pub trait Evaluator: Sync {
    fn evaluate(&self, job: JobRef<'_>, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError>;
}

/// Every cell on this machine: in parallel in the caller's rayon pool, each thread's share on
/// the lanes of the lockstep engine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Local;

impl Evaluator for Local {
    fn evaluate(&self, job: JobRef<'_>, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError> {
        evaluate_chunked(job, cells)
    }
}

/// What a worker sends back for a cell: the cell itself with its result, so the driver checks
/// that every answer is for the cell it sent in that place.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Answer {
    cell: Cell,
    result: CellResult,
}

/// A job rebuilt on a worker from its description.
pub enum Worker {
    Tune(Box<Problem>),
    Falsify(Box<Context>),
}

impl Worker {
    /// Rebuild a job; the same checks the driver made, so a job the driver built builds here.
    pub fn new(job: &Job) -> Result<Self, TunerError> {
        Ok(match job {
            Job::Tune { config } => Worker::Tune(Box::new(Problem::new((**config).clone())?)),
            Job::Falsify { config, uncertainty } => {
                Worker::Falsify(Box::new(Context::new((**config).clone(), (**uncertainty).clone())?))
            }
        })
    }

    /// Rebuild a job from its text ([`Job::encode`]).
    pub fn from_text(text: &str) -> Result<Self, TunerError> {
        let job: Job = toml::from_str(text)
            .map_err(|e| TunerError::invalid("job", e, "a job written by funnelbot's driver (same version)"))?;
        Self::new(&job)
    }

    pub fn job(&self) -> JobRef<'_> {
        match self {
            Worker::Tune(p) => JobRef::Tune(p),
            Worker::Falsify(c) => JobRef::Falsify(c),
        }
    }

    /// Evaluate cells given as JSON texts, in parallel in the caller's rayon pool (as
    /// [`Local`]); the answers (each cell with its result) as JSON texts, in order.
    pub fn evaluate_json(&self, cells: &[String]) -> Result<Vec<String>, TunerError> {
        let cells = cells
            .iter()
            .map(|text| {
                serde_json::from_str(text)
                    .map_err(|e| TunerError::invalid("cell", e, "a cell written by funnelbot's driver"))
            })
            .collect::<Result<Vec<Cell>, _>>()?;
        let results = evaluate_chunked(self.job(), &cells)?;
        cells
            .into_iter()
            .zip(results)
            .map(|(cell, result)| {
                serde_json::to_string(&Answer { cell, result }).map_err(|e| TunerError::serialize("a cell result", e))
            })
            .collect()
    }
}

/// The cells as workers receive them.
pub fn encode_cells(cells: &[Cell]) -> Result<Vec<String>, TunerError> {
    cells.iter().map(|c| serde_json::to_string(c).map_err(|e| TunerError::serialize("a cell", e))).collect()
}

/// Read back the workers' answers to `cells` (JSON texts, [`Worker::evaluate_json`]): one per
/// cell, each for the cell in its place.
pub fn decode_results(cells: &[Cell], texts: &[String]) -> Result<Vec<CellResult>, TunerError> {
    if texts.len() != cells.len() {
        return Err(TunerError::Evaluator(format!("{} results for {} cells", texts.len(), cells.len())));
    }
    cells
        .iter()
        .zip(texts)
        .enumerate()
        .map(|(k, (cell, text))| {
            let answer: Answer = serde_json::from_str(text)
                .map_err(|e| TunerError::Evaluator(format!("a result that does not parse ({e}): {text:.200}")))?;
            if answer.cell != *cell {
                return Err(TunerError::Evaluator(format!("result {k} answers another cell than cell {k} ({cell:?})")));
            }
            Ok(answer.result)
        })
        .collect()
}

/// Evaluate `cells` with `evaluator`, checked: one result per cell, each of its cell's kind and
/// for its cell (the scenario's name, the point and its method).
fn run(evaluator: &dyn Evaluator, job: JobRef<'_>, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError> {
    let results = evaluator.evaluate(job, cells)?;
    if results.len() != cells.len() {
        return Err(TunerError::Evaluator(format!("{} results for {} cells", results.len(), cells.len())));
    }
    for (k, (cell, r)) in cells.iter().zip(&results).enumerate() {
        let fits = match (job, cell, r) {
            (JobRef::Tune(p), Cell::Scenario { set, index, .. }, CellResult::Scenario(s)) => {
                set.of(p).get(*index).is_some_and(|sc| sc.name == s.scenario)
            }
            (JobRef::Falsify(_), Cell::Point { method, u }, CellResult::Point(e)) => e.method == *method && e.u == *u,
            _ => false,
        };
        if !fits {
            return Err(TunerError::Evaluator(format!("result {k} is not the result of cell {k} ({cell:?})")));
        }
    }
    Ok(results)
}

/// The scenario results of a batch of [`Cell::Scenario`] cells of a tuning problem (`run` has
/// refused results of the other kind, so nothing is dropped here).
pub(crate) fn scenario_results(
    evaluator: &dyn Evaluator,
    problem: &Problem,
    cells: &[Cell],
) -> Result<Vec<ScenarioResult>, TunerError> {
    Ok(run(evaluator, JobRef::Tune(problem), cells)?.into_iter().filter_map(CellResult::into_scenario).collect())
}

/// The evaluations of a batch of [`Cell::Point`] cells of a falsification (as above).
pub(crate) fn point_results(
    evaluator: &dyn Evaluator,
    context: &Context,
    cells: &[Cell],
) -> Result<Vec<Evaluation>, TunerError> {
    Ok(run(evaluator, JobRef::Falsify(context), cells)?.into_iter().filter_map(CellResult::into_point).collect())
}

//! The evaluator seam: where the rollouts of the tuner and the falsifier run.
//!
//! Both decide everything from ordered results of *cells*, one rollout each, of a [`Job`]: a
//! tuning problem's candidate on one of its scenarios, or one point of an uncertainty box. Each
//! job implements the trait in its own module (`problem`, `falsify`); this module names neither.
//! An [`Evaluator`] evaluates one [`Batch`] of a job's cells: [`Local`] with rayon on this
//! machine (the default everywhere), `funnelbot.distributed` with Ray actors across a cluster,
//! each running a worker ([`crate::jobs::Worker`]) on its chunk of the batch.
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
//! ([`Job::check`]), so results that are reordered, repeated or another job's fail the run
//! instead of changing it.

use std::fmt::Debug;
use std::sync::Mutex;

use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::TunerError;

/// Work whose cells an evaluator runs; implemented by the tuning problem and the falsifier's
/// context, each in its own module.
pub trait Job: Sync {
    /// One rollout of the job.
    type Cell: Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync;
    /// The result of one cell.
    type Output: Serialize + DeserializeOwned + Send;

    /// The description a worker rebuilds the job from: TOML with the job's `kind`
    /// ([`crate::jobs`] reads it back).
    fn describe(&self) -> Result<String, TunerError>;

    /// Evaluate cells on this thread, results in order (their rollouts go through the lockstep
    /// engine together, [`funnelbot_env::simulate_batch`]: the same bits as one `simulate` each).
    fn evaluate_many(&self, cells: &[Self::Cell]) -> Result<Vec<Self::Output>, TunerError>;

    /// Whether `output` can be `cell`'s result (the names and points it echoes are the cell's,
    /// its values are sane); `Err` says why not.
    fn check(&self, cell: &Self::Cell, output: &Self::Output) -> Result<(), String>;
}

/// A batch of one job's cells as an evaluator sees it (the job's types erased): run it here, or
/// send its job and cells to workers and hand back their answers.
pub trait Batch: Sync {
    /// The job's id (the FNV-1a hash of its text: workers keep the rebuilt job under it, so a
    /// batch of an unchanged job is not rebuilt) and its text.
    fn job(&self) -> Result<(String, String), TunerError>;
    /// The cells as JSON texts, in order.
    fn cells(&self) -> Result<Vec<String>, TunerError>;
    /// Evaluate every cell on this machine, in parallel in the caller's rayon pool, each thread's
    /// share on the lanes of the lockstep engine.
    fn run_here(&self) -> Result<(), TunerError>;
    /// Take the workers' answers ([`crate::jobs::Worker::evaluate_json`]): one JSON text per
    /// cell, in order, each naming the cell it answers.
    fn answer(&self, texts: &[String]) -> Result<(), TunerError>;
}

/// Evaluates batches of cells. `Sync`: the tuner calls it from inside argmin's solver.
pub trait Evaluator: Sync {
    /// Evaluate `batch` by calling exactly one of [`Batch::run_here`] and [`Batch::answer`].
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError>;
}

/// Every cell on this machine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Local;

impl Evaluator for Local {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        batch.run_here()
    }
}

/// Evaluate `cells` of `job` with `evaluator`, checked: one result per cell, each for its cell
/// ([`Job::check`]).
pub fn evaluate<J: Job>(evaluator: &dyn Evaluator, job: &J, cells: &[J::Cell]) -> Result<Vec<J::Output>, TunerError> {
    let batch = Cells { job, cells, results: Mutex::new(None) };
    evaluator.evaluate(&batch)?;
    let results = batch
        .results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .ok_or_else(|| TunerError::Evaluator("the evaluator returned without results".into()))?;
    if results.len() != cells.len() {
        return Err(TunerError::Evaluator(format!("{} results for {} cells", results.len(), cells.len())));
    }
    for (k, (cell, r)) in cells.iter().zip(&results).enumerate() {
        if let Err(why) = job.check(cell, r) {
            return Err(TunerError::Evaluator(format!("result {k} is not the result of cell {k} ({cell:?}): {why}")));
        }
    }
    Ok(results)
}

/// The cells of `job` given as JSON texts, evaluated here (as [`Local`]); the answers (each cell
/// with its result) as JSON texts, in order. What a worker runs.
pub fn evaluate_json<J: Job>(job: &J, cells: &[String]) -> Result<Vec<String>, TunerError> {
    let cells = cells
        .iter()
        .map(|text| {
            serde_json::from_str(text)
                .map_err(|e| TunerError::invalid("cell", e, "a cell written by funnelbot's driver"))
        })
        .collect::<Result<Vec<J::Cell>, _>>()?;
    let results = evaluate_chunked(job, &cells)?;
    cells
        .into_iter()
        .zip(results)
        .map(|(cell, result)| {
            serde_json::to_string(&Answer { cell, result }).map_err(|e| TunerError::serialize("a cell result", e))
        })
        .collect()
}

/// Evaluate `cells` in parallel chunks of lockstep batches (one per thread of the caller's rayon
/// pool), results in cell order.
fn evaluate_chunked<J: Job>(job: &J, cells: &[J::Cell]) -> Result<Vec<J::Output>, TunerError> {
    let chunk = funnelbot_env::batch::chunk_len(cells.len(), rayon::current_num_threads());
    let chunks: Vec<Vec<J::Output>> =
        cells.par_chunks(chunk).map(|c| job.evaluate_many(c)).collect::<Result<_, _>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

/// What a worker sends back for a cell: the cell itself with its result, so the driver checks
/// that every answer is for the cell it sent in that place.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Answer<C, O> {
    cell: C,
    result: O,
}

/// A batch of one job's cells and, once evaluated, their results.
struct Cells<'a, J: Job> {
    job: &'a J,
    cells: &'a [J::Cell],
    results: Mutex<Option<Vec<J::Output>>>,
}

impl<J: Job> Cells<'_, J> {
    fn store(&self, results: Vec<J::Output>) -> Result<(), TunerError> {
        let mut slot = self.results.lock().unwrap_or_else(|p| p.into_inner());
        if slot.is_some() {
            return Err(TunerError::Evaluator("a batch was answered twice".into()));
        }
        *slot = Some(results);
        Ok(())
    }
}

impl<J: Job> Batch for Cells<'_, J> {
    fn job(&self) -> Result<(String, String), TunerError> {
        let text = self.job.describe()?;
        Ok((crate::files::fnv_hex(text.as_bytes()), text))
    }

    fn cells(&self) -> Result<Vec<String>, TunerError> {
        self.cells.iter().map(|c| serde_json::to_string(c).map_err(|e| TunerError::serialize("a cell", e))).collect()
    }

    fn run_here(&self) -> Result<(), TunerError> {
        self.store(evaluate_chunked(self.job, self.cells)?)
    }

    fn answer(&self, texts: &[String]) -> Result<(), TunerError> {
        if texts.len() != self.cells.len() {
            return Err(TunerError::Evaluator(format!("{} results for {} cells", texts.len(), self.cells.len())));
        }
        let results = self
            .cells
            .iter()
            .zip(texts)
            .enumerate()
            .map(|(k, (cell, text))| {
                let answer: Answer<J::Cell, J::Output> = serde_json::from_str(text)
                    .map_err(|e| TunerError::Evaluator(format!("a result that does not parse ({e}): {text:.200}")))?;
                if answer.cell != *cell {
                    return Err(TunerError::Evaluator(format!(
                        "result {k} answers another cell than cell {k} ({cell:?})"
                    )));
                }
                Ok(answer.result)
            })
            .collect::<Result<Vec<_>, _>>()?;
        self.store(results)
    }
}

//! The cluster side of the binding (`funnelbot.distributed`): the `tune` and `falsify` commands
//! with an evaluator written in Python, and the worker that evaluates a chunk of cells on a node.
//! The commands, their flags, outputs and exit codes are the Rust binaries' own
//! (`funnelbot_tuner::commands`); only where the rollouts run changes.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::{Cell, CellResult, Evaluator, JobRef, Local, Worker, decode_results, encode_cells};

/// Hands each batch to a Python callable `evaluator(job_id, job, cells) -> results`: the job's
/// id and JSON text, the cells' JSON texts; one JSON text per cell back, in order.
struct PyEvaluator {
    callable: Py<PyAny>,
}

impl Evaluator for PyEvaluator {
    fn evaluate(&self, job: JobRef<'_>, cells: &[Cell]) -> Result<Vec<CellResult>, TunerError> {
        let (id, text) = job.job().encode()?;
        let texts = encode_cells(cells)?;
        let results = Python::attach(|py| -> PyResult<Vec<String>> {
            self.callable.bind(py).call1((id, text, texts))?.extract()
        })
        .map_err(|e| TunerError::Evaluator(e.to_string()))?;
        decode_results(&results)
    }
}

/// Run a command (the GIL released) with the Python evaluator, or locally without one.
fn command(
    py: Python<'_>,
    run: fn(Vec<String>, &dyn Evaluator) -> u8,
    argv: Vec<String>,
    evaluator: Option<Py<PyAny>>,
) -> u8 {
    py.detach(|| match evaluator {
        Some(callable) => run(argv, &PyEvaluator { callable }),
        None => run(argv, &Local),
    })
}

/// `tune` with these arguments (`argv[0]` is the program name), every rollout through
/// `evaluator` (local rayon when None). Returns tune's exit code.
#[pyfunction]
#[pyo3(signature = (argv, evaluator=None))]
pub fn tune_main(py: Python<'_>, argv: Vec<String>, evaluator: Option<Py<PyAny>>) -> u8 {
    command(py, |a, e| funnelbot_tuner::commands::tune::main(a, e), argv, evaluator)
}

/// `falsify` with these arguments, every rollout through `evaluator`. Returns its exit code.
#[pyfunction]
#[pyo3(signature = (argv, evaluator=None))]
pub fn falsify_main(py: Python<'_>, argv: Vec<String>, evaluator: Option<Py<PyAny>>) -> u8 {
    command(py, |a, e| funnelbot_tuner::commands::falsify::main(a, e), argv, evaluator)
}

/// A job rebuilt on a node from its JSON text, evaluating chunks of its cells on `threads`
/// threads of its own (a Ray task sets OMP_NUM_THREADS, not rayon's count). Pickles as its job
/// and thread count.
#[pyclass(module = "funnelbot._core", frozen)]
pub struct CellWorker {
    job: String,
    threads: usize,
    worker: Worker,
    pool: rayon::ThreadPool,
}

#[pymethods]
impl CellWorker {
    #[new]
    #[pyo3(signature = (job, threads=1))]
    fn new(py: Python<'_>, job: String, threads: usize) -> PyResult<Self> {
        if !(1..=funnelbot_env::config::MAX_THREADS).contains(&threads) {
            return Err(PyValueError::new_err(format!(
                "invalid `threads` = {threads}: expected 1..={}",
                funnelbot_env::config::MAX_THREADS
            )));
        }
        let worker = py.detach(|| Worker::from_json(&job)).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let pool = crate::pool(threads)?;
        Ok(Self { job, threads, worker, pool })
    }

    /// The results of these cells (JSON texts), in order.
    fn evaluate(&self, py: Python<'_>, cells: Vec<String>) -> PyResult<Vec<String>> {
        py.detach(|| self.pool.install(|| self.worker.evaluate_json(&cells)))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let me = slf.get();
        let args = PyTuple::new(
            slf.py(),
            [me.job.clone().into_pyobject(slf.py())?.into_any(), me.threads.into_pyobject(slf.py())?.into_any()],
        )?;
        Ok((slf.get_type().into_any(), args))
    }
}

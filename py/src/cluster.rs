//! The worker side of `funnelbot.distributed`: a job rebuilt on a node, evaluating a chunk of
//! cells (the driver's commands are in `driver.rs`).

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use funnelbot_tuner::jobs::Worker;

/// A job rebuilt on a node from its TOML text, evaluating chunks of its cells on `threads`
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
        let worker = py.detach(|| Worker::from_text(&job)).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let pool = crate::pool(threads)?;
        Ok(Self { job, threads, worker, pool })
    }

    /// The answers to these cells (JSON texts: each cell with its result), in order.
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

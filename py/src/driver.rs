//! The driver side of `funnelbot.distributed`: the `tune` and `falsify` commands with an
//! evaluator written in Python. The commands, their flags, outputs and exit codes are the Rust
//! binaries' own (`funnelbot_cli::commands`); only where the rollouts run changes. Built with the
//! `commands` feature (the default), which brings the reports' figures and the minimum-torque
//! benchmark into the module; without it the module holds the envs, the rollouts and the cluster's
//! workers only.

use std::ffi::OsString;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError};
use pyo3::prelude::*;

use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::{Batch, Evaluator, Local};

/// Hands each batch to a Python callable `evaluator(job_id, job, cells) -> answers`: the job's
/// id and TOML text, the cells' JSON texts; one answer per cell back, in order (the JSON texts
/// `CellWorker.evaluate` returns). A `KeyboardInterrupt` it raises interrupts the command.
struct PyEvaluator<'a> {
    callable: Py<PyAny>,
    interrupted: &'a AtomicBool,
}

impl Evaluator for PyEvaluator<'_> {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        let (id, text) = batch.job()?;
        let texts = batch.cells()?;
        let results = Python::attach(|py| -> Result<Vec<String>, TunerError> {
            let returned = self.callable.bind(py).call1((id, text, texts)).map_err(|e| {
                if e.is_instance_of::<PyKeyboardInterrupt>(py) {
                    self.interrupted.store(true, Ordering::Relaxed);
                    TunerError::Interrupted
                } else {
                    TunerError::Evaluator(e.to_string())
                }
            })?;
            returned.extract().map_err(|e| {
                TunerError::Evaluator(format!("the evaluator must return a list of str, one per cell: {e}"))
            })
        })?;
        batch.answer(&results)
    }
}

/// Refuses every batch once Ctrl-C was pressed: the command stops between two batches, as if
/// killed there (a tune's last checkpoint stands).
struct Interruptible<'a> {
    inner: &'a dyn Evaluator,
    interrupted: &'a AtomicBool,
}

impl Evaluator for Interruptible<'_> {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        if self.interrupted.load(Ordering::Relaxed) {
            return Err(TunerError::Interrupted);
        }
        self.inner.evaluate(batch)
    }
}

/// Run a command with the Python evaluator, or locally without one, on a thread of its own with
/// the GIL released. The calling (main) thread meanwhile checks Python's signals: a Ctrl-C stops
/// the command before its next batch and is raised here as `KeyboardInterrupt` once it returned.
fn command(
    py: Python<'_>,
    run: fn(Vec<OsString>, &dyn Evaluator) -> u8,
    argv: Vec<OsString>,
    evaluator: Option<Py<PyAny>>,
) -> PyResult<u8> {
    let interrupted = AtomicBool::new(false);
    // What a signal handler raised (KeyboardInterrupt for Ctrl-C, or a user handler's own
    // exception): raised here once the command has stopped.
    let raised: std::sync::Mutex<Option<PyErr>> = std::sync::Mutex::new(None);
    let outer = evaluator.map(|callable| PyEvaluator { callable, interrupted: &interrupted });
    let code = py.detach(|| {
        std::thread::scope(|s| {
            let worker = s.spawn(|| {
                let inner: &dyn Evaluator = match &outer {
                    Some(e) => e,
                    None => &Local,
                };
                run(argv, &Interruptible { inner, interrupted: &interrupted })
            });
            while !worker.is_finished() {
                std::thread::sleep(Duration::from_millis(50));
                if let Err(e) = Python::attach(|py| py.check_signals()) {
                    interrupted.store(true, Ordering::Relaxed);
                    raised.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
                }
            }
            worker.join()
        })
    });
    let code = code.map_err(|_| PyRuntimeError::new_err("the command panicked (a bug in funnelbot)"))?;
    if let Some(e) = raised.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    if interrupted.load(Ordering::Relaxed) {
        return Err(PyKeyboardInterrupt::new_err(format!("interrupted (the command's exit code {code})")));
    }
    Ok(code)
}

/// `tune` with these arguments (`argv[0]` is the program name), every rollout through
/// `evaluator` (local rayon when None). Returns tune's exit code; raises `KeyboardInterrupt`
/// when interrupted.
#[pyfunction]
#[pyo3(signature = (argv, evaluator=None))]
pub fn tune_main(py: Python<'_>, argv: Vec<OsString>, evaluator: Option<Py<PyAny>>) -> PyResult<u8> {
    command(py, |a, e| funnelbot_cli::commands::tune::main(a, e), argv, evaluator)
}

/// `falsify` with these arguments, every rollout through `evaluator`. Returns its exit code;
/// raises `KeyboardInterrupt` when interrupted.
#[pyfunction]
#[pyo3(signature = (argv, evaluator=None))]
pub fn falsify_main(py: Python<'_>, argv: Vec<OsString>, evaluator: Option<Py<PyAny>>) -> PyResult<u8> {
    command(py, |a, e| funnelbot_cli::commands::falsify::main(a, e), argv, evaluator)
}

//! `funnelbot.simulate_arm`: one rollout of the n-joint closed loop of `funnelbot_env::arm`.
//! Conversions and error mapping only: the config is assembled, read and validated by the env
//! (`ArmConfig::from_sources`: a preset, the caller's TOML, a dict, then `key.path=value`
//! overrides); the run holds no GIL; every bad input is a `ValueError` naming the field.

use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use funnelbot_env::arm::{ARM_PRESET_NAMES, ArmConfig, ArmDeviation, ArmTrajectory, simulate_arm as run_arm};
use funnelbot_env::config::MAX_LOG_ROWS;
use funnelbot_env::{ConfigText, Error};

fn value_error(e: Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn parse_error(e: impl std::fmt::Display) -> Error {
    Error::Parse { message: e.to_string() }
}

/// The preset's TOML (every default written out), the caller's TOML text, the dict's, merged in
/// that order; then the overrides; read and checked against the chain's joint count.
pub(crate) fn arm_config(
    preset: Option<&str>,
    config_toml: Option<&str>,
    config_json: Option<&str>,
    overrides: &[String],
) -> Result<ArmConfig, Error> {
    let dict = config_json.map(crate::json_as_toml).transpose()?;
    let texts: Vec<ConfigText<'_>> =
        [config_toml, dict.as_deref()].into_iter().flatten().map(|text| ConfigText { name: "config", text }).collect();
    ArmConfig::from_sources(preset, &texts, overrides)
}

/// A point of the uncertainty box from its JSON (`arm_box_point`'s, possibly edited by the env:
/// a field set to `null` keeps the base config's); a `ValueError` naming `deviations` otherwise.
pub(crate) fn arm_deviation(text: &str) -> PyResult<ArmDeviation> {
    serde_json::from_str(text)
        .map_err(|e| PyValueError::new_err(format!("invalid `deviations` entry {text:.200}: {e}")))
}

/// `log`: a trajectory at `sim.log_period`, or, when none is set, one row per controller
/// period (as `simulate --arm --out` logs), within the env's row bound (which the env checks for
/// a configured period); otherwise metrics only.
fn set_log(cfg: &mut ArmConfig, log: bool) -> Result<(), Error> {
    let s = &mut cfg.sim;
    if !log {
        s.log_period = 0.0;
    } else if s.log_period <= 0.0 {
        s.log_period = s.sample_period.max(s.duration / MAX_LOG_ROWS as f64);
    }
    Ok(())
}

/// The trajectory as numpy arrays: `t` (T,), and every per-joint signal of
/// `ArmTrajectory::SIGNALS` (`q`, `dq`, `qd`, `dqd`, `e`, `bound`, `upper`, `lower`, `tau`) of
/// shape (T, n).
fn trajectory<'py>(py: Python<'py>, tr: ArmTrajectory) -> PyResult<Bound<'py, PyDict>> {
    let (rows, n) = (tr.len(), tr.n);
    let d = PyDict::new(py);
    for name in ArmTrajectory::SIGNALS {
        let col = tr.signal(name).unwrap_or_default().to_vec();
        d.set_item(name, col.into_pyarray(py).reshape([rows, n])?)?;
    }
    d.set_item("t", tr.t.into_pyarray(py))?;
    Ok(d)
}

/// One arm rollout. Returns (metrics as JSON, trajectory dict or None, resolved config as TOML).
#[pyfunction]
#[pyo3(signature = (preset=None, config_toml=None, config_json=None, overrides=Vec::new(), log=true))]
pub fn simulate_arm<'py>(
    py: Python<'py>,
    preset: Option<&str>,
    config_toml: Option<&str>,
    config_json: Option<&str>,
    overrides: Vec<String>,
    log: bool,
) -> PyResult<(String, Option<Bound<'py, PyDict>>, String)> {
    if preset.is_none() && config_toml.is_none() && config_json.is_none() {
        return Err(PyValueError::new_err(format!(
            "give a `preset` (one of {}) or a `config`",
            ARM_PRESET_NAMES.join(", ")
        )));
    }
    let mut cfg = arm_config(preset, config_toml, config_json, &overrides).map_err(value_error)?;
    set_log(&mut cfg, log).map_err(value_error)?;
    let rollout = py.detach(|| run_arm(&cfg)).map_err(value_error)?;
    let metrics = serde_json::to_string(&rollout.metrics).map_err(|e| value_error(parse_error(e)))?;
    let traj = rollout.trajectory.map(|t| trajectory(py, t)).transpose()?;
    let config = toml::to_string(&cfg).map_err(|e| value_error(parse_error(e)))?;
    Ok((metrics, traj, config))
}

/// Many arm rollouts in parallel (metrics only), each thread's share on the n-joint SIMD lanes
/// (the same bits as one `simulate_arm` each). Returns one metrics JSON per config, in order; an
/// error names the first config (in order) that fails.
#[pyfunction]
#[pyo3(signature = (configs, threads=0))]
pub fn rollout_arm_batch(py: Python<'_>, configs: Vec<crate::BatchItem>, threads: usize) -> PyResult<Vec<String>> {
    use rayon::prelude::*;
    let pool = crate::pool(threads)?;
    let built: Vec<Result<ArmConfig, Error>> = py.detach(|| {
        pool.install(|| {
            configs
                .par_iter()
                .map(|(p, t, j, o)| {
                    let mut cfg = arm_config(p.as_deref(), t.as_deref(), j.as_deref(), o)?;
                    cfg.sim.log_period = 0.0;
                    Ok(cfg)
                })
                .collect()
        })
    });
    let cfgs = built
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.map_err(|e| PyValueError::new_err(format!("config {i}: {e}"))))
        .collect::<PyResult<Vec<_>>>()?;
    let results = py.detach(|| crate::batched(&pool, &cfgs, funnelbot_env::batch::simulate_arm_batch));
    crate::metrics_texts(results.into_iter().map(|r| r.map(|r| r.metrics)))
}

/// The built-in arm loops (`simulate_arm(preset=...)`).
#[pyfunction]
pub fn arm_preset_names() -> Vec<&'static str> {
    ARM_PRESET_NAMES.to_vec()
}

//! `funnelbot.simulate_arm`: one rollout of the n-joint closed loop of `funnelbot_env::arm`.
//! Conversions and error mapping only: the config is layered as a 2-link one is (a preset's or
//! the caller's TOML, a dict, then `key.path=value` overrides by `Layers`), read and validated
//! by the env; the run holds no GIL; every bad input is a `ValueError` naming the field.

use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use funnelbot_env::arm::{ARM_PRESET_NAMES, ArmConfig, ArmTrajectory, simulate_arm as run_arm};
use funnelbot_env::chain::Chain;
use funnelbot_env::config::MAX_LOG_ROWS;
use funnelbot_env::{Error, Layers};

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
    let base = preset.map(|p| toml::to_string(&ArmConfig::preset(p)?).map_err(parse_error)).transpose()?;
    let dict = config_json.map(crate::json_as_toml).transpose()?;
    let texts: Vec<&str> = [base.as_deref(), config_toml, dict.as_deref()].into_iter().flatten().collect();
    let cfg = if let ([one], []) = (texts.as_slice(), overrides) {
        // One text as given, so a parse error points at the caller's line.
        ArmConfig::from_toml(one)?
    } else {
        let mut layers = Layers::default();
        for text in texts {
            let table: toml::Table =
                text.parse().map_err(|e| Error::InSource { name: "config".into(), error: Box::new(parse_error(e)) })?;
            layers.push_table(table)?;
        }
        for s in overrides {
            layers.set(s)?;
        }
        ArmConfig::from_toml(&toml::to_string(layers.table()).map_err(parse_error)?)?
    };
    cfg.validate(&Chain::actual(&cfg.chain_config()?)?)?;
    Ok(cfg)
}

/// `log`: a trajectory at `sim.log_period`, or, when none is set, one row per controller
/// period (as `simulate --arm --out` logs), within the env's row bound; otherwise metrics only.
fn set_log(cfg: &mut ArmConfig, log: bool) -> Result<(), Error> {
    let s = &mut cfg.sim;
    if !log {
        s.log_period = 0.0;
    } else if s.log_period <= 0.0 {
        s.log_period = s.sample_period.max(s.duration / MAX_LOG_ROWS as f64);
    } else if s.duration / s.log_period.max(s.sample_period) > MAX_LOG_ROWS as f64 {
        return Err(Error::InvalidField {
            field: "sim.log_period".into(),
            value: s.log_period.to_string(),
            expected: format!(
                "at most {MAX_LOG_ROWS} logged rows (sim.duration / sim.log_period; sim.duration = {}): a longer log period, or log=False",
                s.duration
            ),
        });
    }
    Ok(())
}

/// The trajectory as numpy arrays: `t` (T,), and `q`, `qd` (q_d), `e` (q − q_d), `bound`, `tau`
/// of shape (T, n), without copying the logged rows.
fn trajectory<'py>(py: Python<'py>, tr: ArmTrajectory) -> PyResult<Bound<'py, PyDict>> {
    let (rows, n) = (tr.t.len(), tr.n);
    let e: Vec<f64> = tr.q.iter().zip(&tr.qd).map(|(q, qd)| q - qd).collect();
    let d = PyDict::new(py);
    d.set_item("t", tr.t.into_pyarray(py))?;
    for (name, col) in [("q", tr.q), ("qd", tr.qd), ("e", e), ("bound", tr.bound), ("tau", tr.tau)] {
        d.set_item(name, col.into_pyarray(py).reshape([rows, n])?)?;
    }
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

/// The built-in arm loops (`simulate_arm(preset=...)`).
#[pyfunction]
pub fn arm_preset_names() -> Vec<&'static str> {
    ARM_PRESET_NAMES.to_vec()
}

//! `funnelbot.Chain`: the general serial chain of `funnelbot_env::chain` (1-7 revolute joints
//! from a preset, a DH/URDF-style config or a URDF file) and its dynamics terms on numpy arrays.
//! Conversions and error mapping only: every bad input is a `ValueError` naming the argument,
//! what was given and what is expected.

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use funnelbot_env::Error;
use funnelbot_env::chain::{Chain, ChainConfig, JointVector, PRESET_NAMES};

fn value_error(e: Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A rigid serial chain (1 to 7 revolute joints on a fixed base) and its rigid-body dynamics,
/// M(q) q̈ + C(q, q̇) q̇ + G(q) + F_f(q̇) = τ. Build it with `Chain.preset(name)`,
/// `Chain.from_config(dict or TOML text)` or `Chain.from_urdf(path, tip=None)`; `model` picks the
/// true chain ("actual": perturbation and payload applied) or the nominal one ("nominal").
/// Arguments are 1-D arrays of n_joints floats; results are numpy arrays (M is n × n).
#[pyclass(name = "Chain", module = "funnelbot._core", frozen)]
pub struct PyChain {
    chain: Chain,
    config: ChainConfig,
    actual: bool,
}

fn build(config: ChainConfig, model: &str) -> PyResult<PyChain> {
    let actual = match model {
        "actual" => true,
        "nominal" => false,
        _ => {
            return Err(PyValueError::new_err(format!(
                "invalid `model` = {model:?}: expected \"actual\" (perturbation and payload applied) or \"nominal\""
            )));
        }
    };
    let chain = if actual { Chain::actual(&config) } else { Chain::nominal(&config) }.map_err(value_error)?;
    Ok(PyChain { chain, config, actual })
}

impl PyChain {
    /// `arg` as a joint vector: a 1-D array-like of n finite numbers.
    fn joints(&self, name: &str, arg: &Bound<'_, PyAny>) -> PyResult<JointVector> {
        let n = self.chain.n_joints();
        let bad = |what: String| {
            PyValueError::new_err(format!(
                "invalid `{name}` = {what}: expected a 1-D array of {n} finite numbers (one per joint)"
            ))
        };
        let shown = || arg.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
        let py = arg.py();
        let given = arg.cast::<PyArrayDyn<f64>>().is_ok() || arg.cast::<numpy::PyUntypedArray>().is_ok();
        let array = match arg.cast::<PyArrayDyn<f64>>() {
            Ok(a) => a.clone(),
            Err(_) => py
                .import(intern!(py, "numpy"))?
                .call_method1(intern!(py, "asarray"), (arg, intern!(py, "float64")))
                .map_err(|_| bad(shown()))?
                .cast::<PyArrayDyn<f64>>()
                .map_err(|_| bad(shown()))?
                .clone(),
        };
        if array.ndim() != 1 {
            // An ndarray is described by its shape, anything else as Python shows it.
            return Err(bad(if given { format!("an array of shape {:?}", array.shape()) } else { shown() }));
        }
        let ro = array.readonly();
        let values = ro.as_slice().map_err(|_| bad("a non-contiguous array".into()))?;
        if values.len() != n {
            return Err(bad(format!("{} values", values.len())));
        }
        if let Some(i) = values.iter().position(|x| !x.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "invalid `{name}[{i}]` = {}: expected a finite number",
                values[i]
            )));
        }
        let mut v = JointVector::zeros();
        v.rows_mut(0, n).copy_from_slice(values);
        Ok(v)
    }

    fn out<'py>(&self, py: Python<'py>, v: &JointVector) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &v.as_slice()[..self.chain.n_joints()])
    }
}

#[pymethods]
impl PyChain {
    /// A built-in chain: "puma560", "scorbot-2link" or "scorbot-er4u-5axis" (`preset_names()`).
    #[staticmethod]
    #[pyo3(signature = (name, model="actual"))]
    fn preset(name: &str, model: &str) -> PyResult<Self> {
        build(ChainConfig::preset(name).map_err(value_error)?, model)
    }

    /// A chain from its description: a dict (the TOML schema's fields) or TOML text.
    #[staticmethod]
    #[pyo3(signature = (config, model="actual"))]
    fn from_config(py: Python<'_>, config: &Bound<'_, PyAny>, model: &str) -> PyResult<Self> {
        let cfg = if let Ok(text) = config.extract::<String>() {
            ChainConfig::from_toml(&text).map_err(value_error)?
        } else if config.cast::<PyDict>().is_ok() {
            let json: String =
                py.import(intern!(py, "json"))?.call_method1(intern!(py, "dumps"), (config,))?.extract()?;
            let cfg: ChainConfig = serde_json::from_str(&json)
                .map_err(|e| value_error(Error::Parse { message: format!("chain config: {e}") }))?;
            cfg.validate("").map_err(value_error)?;
            cfg
        } else {
            return Err(PyValueError::new_err(format!(
                "invalid `config` of type {}: expected a dict or TOML text",
                config.get_type().name()?
            )));
        };
        build(cfg, model)
    }

    /// A chain from a URDF file, from its root link to `tip` (a link name) or to its single leaf.
    #[staticmethod]
    #[pyo3(signature = (path, tip=None, model="actual"))]
    fn from_urdf(path: PathBuf, tip: Option<&str>, model: &str) -> PyResult<Self> {
        build(ChainConfig::from_urdf_file(&path, tip).map_err(value_error)?, model)
    }

    /// The built-in chains' names.
    #[staticmethod]
    fn preset_names() -> Vec<&'static str> {
        PRESET_NAMES.to_vec()
    }

    /// This chain's description as TOML text (edit it and pass it to `from_config`).
    fn config_toml(&self) -> String {
        self.config.to_toml()
    }

    /// Number of joints n.
    #[getter]
    fn n_joints(&self) -> usize {
        self.chain.n_joints()
    }

    /// "actual" or "nominal".
    #[getter]
    fn model(&self) -> &'static str {
        if self.actual { "actual" } else { "nominal" }
    }

    /// The joint names, base to tip.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.chain.joints().iter().map(|j| j.name.clone()).collect()
    }

    /// M(q), n × n (kg·m²), reflected rotor inertia included.
    fn mass_matrix<'py>(&self, py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = self.chain.mass_matrix(&self.joints("q", q)?);
        let n = self.chain.n_joints();
        let rows: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| m[(i, j)]).collect()).collect();
        Ok(PyArray2::from_vec2(py, &rows)?)
    }

    /// C(q, q̇) q̇ + G(q) + F_f(q̇) (N·m).
    fn bias<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.out(py, &self.chain.bias(&self.joints("q", q)?, &self.joints("dq", dq)?)))
    }

    /// G(q) (N·m).
    fn gravity<'py>(&self, py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.out(py, &self.chain.gravity(&self.joints("q", q)?)))
    }

    /// C(q, q̇) q̇ (N·m).
    fn coriolis_times_dq<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.out(py, &self.chain.coriolis_times_dq(&self.joints("q", q)?, &self.joints("dq", dq)?)))
    }

    /// F_f(q̇) = F_v q̇ + F_c tanh(q̇ / ε) (N·m).
    fn friction<'py>(&self, py: Python<'py>, dq: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.out(py, &self.chain.friction(&self.joints("dq", dq)?)))
    }

    /// τ = M q̈ + C q̇ + G + F_f (N·m), by RNEA.
    fn inverse_dynamics<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        ddq: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (q, dq, ddq) = (self.joints("q", q)?, self.joints("dq", dq)?, self.joints("ddq", ddq)?);
        Ok(self.out(py, &self.chain.inverse_dynamics(&q, &dq, &ddq)))
    }

    /// q̈ = M⁻¹ (τ − C q̇ − G − F_f) (rad/s²), by CRBA and Cholesky.
    fn forward_dynamics<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        tau: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (q, dq, tau) = (self.joints("q", q)?, self.joints("dq", dq)?, self.joints("tau", tau)?);
        let ddq = self.chain.forward_dynamics(&q, &dq, &tau);
        if !ddq[0].is_finite() {
            return Err(PyValueError::new_err(
                "forward_dynamics: the mass matrix is not positive definite at this `q` (a joint axis about which no link has inertia)",
            ));
        }
        Ok(self.out(py, &ddq))
    }

    /// Kinetic plus potential energy (J); V = 0 with every centre of mass at the base origin.
    fn energy(&self, q: &Bound<'_, PyAny>, dq: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.chain.energy(&self.joints("q", q)?, &self.joints("dq", dq)?))
    }

    fn __repr__(&self) -> String {
        let name = if self.config.name.is_empty() { "chain" } else { self.config.name.as_str() };
        format!("Chain({name}, n_joints={}, model={})", self.chain.n_joints(), self.model())
    }
}

//! The info dicts of a step, converted from the stepping core's flat records (`INFO_NAMES`):
//! one dict per env (`ScorbotEnv`), or Gymnasium's vector layout (`ScorbotVecEnv`): arrays over
//! the envs, each key `k` with its boolean mask `_k`. Keys are interned once per process.

use numpy::ndarray::{ArrayView2, s};
use numpy::{PyArray1, PyArrayMethods, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyString};
use pyo3::{IntoPyObjectExt, intern};

use funnelbot_env::step::{INFO_DIM, INFO_NAMES};

const fn same(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// The column of `name` in a step record. Only used in constants, so a name that is not in
/// `INFO_NAMES` fails the build instead of failing at run time.
const fn col(name: &str) -> usize {
    let mut i = 0;
    while i < INFO_DIM {
        if same(INFO_NAMES[i].as_bytes(), name.as_bytes()) {
            return i;
        }
        i += 1;
    }
    panic!("not a column of INFO_NAMES")
}

pub const REWARD: usize = col("reward");
pub const TERMINATED: usize = col("terminated");
pub const TRUNCATED: usize = col("truncated");
const BREACH: usize = col("breach");
const BREACH_T: usize = col("breach_t");
const BREACH_JOINT: usize = col("breach_joint");
const BREACH_ERROR: usize = col("breach_error");
const BREACH_BOUND: usize = col("breach_bound");
const BREACH_FUNNEL: usize = col("breach_funnel");
const DIVERGED: usize = col("diverged");
const DIVERGENCE_T: usize = col("divergence_t");
const DIVERGENCE_JOINT: usize = col("divergence_joint");

/// Scalar entries: key, column, and whether the value is a 0/1 integer rather than a float.
const SCALARS: [(&str, usize, bool); 7] = [
    ("reward_track", col("reward_track"), false),
    ("reward_torque", col("reward_torque"), false),
    ("reward_rate", col("reward_rate"), false),
    ("reward_breach", col("reward_breach"), false),
    ("cost", col("cost"), false),
    ("constraint_violation", col("constraint_violation"), true),
    ("t", col("t"), false),
];

/// Per-joint entries (arrays of 2): key and the column of joint 1; joint 2's is the next one
/// (checked at compile time below).
const PAIRS: [(&str, usize); 9] = [
    ("constraint_values", col("constraint_values_1")),
    ("q", col("q_1")),
    ("dq", col("dq_1")),
    ("e", col("e_1")),
    ("bound", col("bound_1")),
    ("agent_torque", col("agent_torque_1")),
    ("gain_c", col("gain_c_1")),
    ("gain_k", col("gain_k_1")),
    ("torque_rms", col("torque_rms_1")),
];

const fn is_pair(key: &str, c: usize) -> bool {
    let (k, a, b) = (key.as_bytes(), INFO_NAMES[c].as_bytes(), INFO_NAMES[c + 1].as_bytes());
    if a.len() != k.len() + 2 || b.len() != a.len() {
        return false;
    }
    let mut i = 0;
    while i < k.len() {
        if a[i] != k[i] || b[i] != k[i] {
            return false;
        }
        i += 1;
    }
    a[k.len()] == b'_' && a[k.len() + 1] == b'1' && b[k.len()] == b'_' && b[k.len() + 1] == b'2'
}

const _: () = {
    let mut i = 0;
    while i < PAIRS.len() {
        assert!(is_pair(PAIRS[i].0, PAIRS[i].1), "PAIRS: joint 2 must follow joint 1");
        i += 1;
    }
};

/// `[key, "_" + key]`, interned.
type KeyPair = [Py<PyString>; 2];

struct Keys {
    scalars: Vec<KeyPair>,
    pairs: Vec<KeyPair>,
}

static KEYS: PyOnceLock<Keys> = PyOnceLock::new();

fn keys(py: Python<'_>) -> &Keys {
    let pair = |k: &str| [PyString::intern(py, k).unbind(), PyString::intern(py, &format!("_{k}")).unbind()];
    KEYS.get_or_init(py, || Keys {
        scalars: SCALARS.iter().map(|(k, ..)| pair(k)).collect(),
        pairs: PAIRS.iter().map(|(k, _)| pair(k)).collect(),
    })
}

fn funnel_name(code: f64) -> &'static str {
    if code < 0.5 { "spec" } else { "controller" }
}

/// The info dict of one step (`ScorbotEnv.step`): the reward terms, the constraint channel, the
/// state, and `breach` / `divergence` dicts on the step that ends so.
pub fn env_info<'py>(py: Python<'py>, rec: &[f64; INFO_DIM], reason: Option<&str>) -> PyResult<Bound<'py, PyDict>> {
    let k = keys(py);
    let d = PyDict::new(py);
    for ((_, c, int), [key, _]) in SCALARS.iter().zip(&k.scalars) {
        if *int {
            d.set_item(key.bind(py), rec[*c] as i64)?;
        } else {
            d.set_item(key.bind(py), rec[*c])?;
        }
    }
    for ((_, c), [key, _]) in PAIRS.iter().zip(&k.pairs) {
        d.set_item(key.bind(py), PyArray1::from_slice(py, &rec[*c..*c + 2]))?;
    }
    if rec[BREACH] > 0.5 {
        let b = PyDict::new(py);
        b.set_item(intern!(py, "t"), rec[BREACH_T])?;
        b.set_item(intern!(py, "joint"), rec[BREACH_JOINT] as i64)?;
        b.set_item(intern!(py, "error"), rec[BREACH_ERROR])?;
        b.set_item(intern!(py, "bound"), rec[BREACH_BOUND])?;
        b.set_item(intern!(py, "funnel"), funnel_name(rec[BREACH_FUNNEL]))?;
        d.set_item(intern!(py, "breach"), b)?;
    }
    if rec[DIVERGED] > 0.5 {
        let v = PyDict::new(py);
        v.set_item(intern!(py, "t"), rec[DIVERGENCE_T])?;
        v.set_item(intern!(py, "joint"), rec[DIVERGENCE_JOINT] as i64)?;
        v.set_item(intern!(py, "reason"), reason.unwrap_or(""))?;
        d.set_item(intern!(py, "divergence"), v)?;
    }
    Ok(d)
}

/// A column of the records as int64 (0/1 flags, joint numbers).
fn int_column<'py>(py: Python<'py>, recs: ArrayView2<'_, f64>, c: usize) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let a = PyArray1::<i64>::zeros(py, recs.nrows(), false);
    {
        let mut w = a.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?;
        let out = w.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?;
        for (x, r) in out.iter_mut().zip(recs.column(c)) {
            *x = *r as i64;
        }
    }
    Ok(a)
}

/// Gymnasium's vector info dict of one batch step. `recs` holds one record per env (zeros where
/// the env did not step), `stepped` which envs stepped (the mask of every key); `breach` and
/// `divergence` (dicts of arrays with their own masks) appear when a stepped env ended so, and
/// `reason(i)` gives env i's divergence reason.
pub fn vector_info<'py>(
    py: Python<'py>,
    recs: ArrayView2<'_, f64>,
    stepped: &[bool],
    reason: impl Fn(usize) -> Option<String>,
) -> PyResult<Bound<'py, PyDict>> {
    let k = keys(py);
    let d = PyDict::new(py);
    let mask = || PyArray1::from_slice(py, stepped);
    // Floats first, then the integer flags (the order the vector env always had).
    for pass_int in [false, true] {
        for ((_, c, int), [key, masked]) in SCALARS.iter().zip(&k.scalars).filter(|((_, _, int), _)| *int == pass_int) {
            if *int {
                d.set_item(key.bind(py), int_column(py, recs, *c)?)?;
            } else {
                d.set_item(key.bind(py), recs.column(*c).to_pyarray(py))?;
            }
            d.set_item(masked.bind(py), mask())?;
        }
    }
    for ((_, c), [key, masked]) in PAIRS.iter().zip(&k.pairs) {
        d.set_item(key.bind(py), recs.slice(s![.., *c..*c + 2]).to_pyarray(py))?;
        d.set_item(masked.bind(py), mask())?;
    }
    let flagged = |c: usize| -> Vec<bool> { stepped.iter().zip(recs.column(c)).map(|(s, x)| *s && *x > 0.5).collect() };
    let any = |c: usize| stepped.iter().zip(recs.column(c)).any(|(s, x)| *s && *x > 0.5);
    if any(BREACH) {
        let breach = flagged(BREACH);
        let funnel = breach
            .iter()
            .zip(recs.column(BREACH_FUNNEL))
            .map(|(b, x)| if *b { funnel_name(*x).into_py_any(py) } else { Ok(py.None()) })
            .collect::<PyResult<Vec<_>>>()?;
        let b = PyDict::new(py);
        b.set_item(intern!(py, "t"), recs.column(BREACH_T).to_pyarray(py))?;
        b.set_item(intern!(py, "joint"), int_column(py, recs, BREACH_JOINT)?)?;
        b.set_item(intern!(py, "error"), recs.column(BREACH_ERROR).to_pyarray(py))?;
        b.set_item(intern!(py, "bound"), recs.column(BREACH_BOUND).to_pyarray(py))?;
        b.set_item(intern!(py, "funnel"), PyArray1::from_vec(py, funnel))?;
        for key in ["t", "joint", "error", "bound", "funnel"] {
            b.set_item(format!("_{key}"), PyArray1::from_slice(py, &breach))?;
        }
        d.set_item(intern!(py, "breach"), b)?;
        d.set_item(intern!(py, "_breach"), PyArray1::from_slice(py, &breach))?;
    }
    if any(DIVERGED) {
        let diverged = flagged(DIVERGED);
        let reasons = diverged
            .iter()
            .enumerate()
            .map(|(i, dv)| if *dv { reason(i).unwrap_or_default().into_py_any(py) } else { Ok(py.None()) })
            .collect::<PyResult<Vec<_>>>()?;
        let v = PyDict::new(py);
        v.set_item(intern!(py, "t"), recs.column(DIVERGENCE_T).to_pyarray(py))?;
        v.set_item(intern!(py, "joint"), int_column(py, recs, DIVERGENCE_JOINT)?)?;
        v.set_item(intern!(py, "reason"), PyArray1::from_vec(py, reasons))?;
        for key in ["t", "joint", "reason"] {
            v.set_item(format!("_{key}"), PyArray1::from_slice(py, &diverged))?;
        }
        d.set_item(intern!(py, "divergence"), v)?;
        d.set_item(intern!(py, "_divergence"), PyArray1::from_slice(py, &diverged))?;
    }
    Ok(d)
}

//! The info dicts of a step, built from the stepping core's record rows by the record's own
//! layout (`funnelbot_env::step::RECORD_FIELDS`): one dict per env (`ScorbotEnv`), or Gymnasium's
//! vector layout (`ScorbotVecEnv`): arrays over the envs, each key `k` with its boolean mask `_k`.
//! Keys are interned once per process.

use numpy::ndarray::{ArrayView2, s};
use numpy::{PyArray1, PyArrayMethods, ToPyArray};
use pyo3::IntoPyObjectExt;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyString};

use funnelbot_env::step::{MemberKind, RECORD_FIELDS, Show, columns, funnel_name};

/// `[key, "_" + key]`, interned.
type KeyPair = [Py<PyString>; 2];

struct Member {
    keys: KeyPair,
    col: usize,
    kind: MemberKind,
}

struct Group {
    keys: KeyPair,
    flag: usize,
    members: Vec<Member>,
    reason: bool,
}

/// Where each info entry is in a record row, in the order the dicts list them.
struct Layout {
    /// Scalars: keys, column, shown as an integer.
    scalars: Vec<(KeyPair, usize, bool)>,
    /// Per-joint pairs: keys and the column of joint 1.
    pairs: Vec<(KeyPair, usize)>,
    groups: Vec<Group>,
    reason: KeyPair,
}

static LAYOUT: PyOnceLock<Layout> = PyOnceLock::new();

fn layout(py: Python<'_>) -> &Layout {
    let pair = |k: &str| [PyString::intern(py, k).unbind(), PyString::intern(py, &format!("_{k}")).unbind()];
    LAYOUT.get_or_init(py, || {
        let mut l = Layout { scalars: Vec::new(), pairs: Vec::new(), groups: Vec::new(), reason: pair("reason") };
        for (f, col) in RECORD_FIELDS.iter().zip(columns()) {
            match f.show {
                Show::Returned(_) => {}
                Show::Float => l.scalars.push((pair(f.name), col, false)),
                Show::Int => l.scalars.push((pair(f.name), col, true)),
                Show::Pair => l.pairs.push((pair(f.name), col)),
                Show::Group { key, reason } => {
                    l.groups.push(Group { keys: pair(key), flag: col, members: Vec::new(), reason });
                }
                Show::Member { key, kind } => {
                    // The env crate's tests check that every member follows a group.
                    if let Some(g) = l.groups.last_mut() {
                        g.members.push(Member { keys: pair(key), col, kind });
                    }
                }
            }
        }
        l
    })
}

/// The info dict of one step (`ScorbotEnv.step`): the scalars, the per-joint pairs, and the
/// `breach` / `divergence` dicts on the step that ends so.
pub fn env_info<'py>(py: Python<'py>, rec: &[f64], reason: Option<&str>) -> PyResult<Bound<'py, PyDict>> {
    let l = layout(py);
    let d = PyDict::new(py);
    for ([key, _], c, int) in &l.scalars {
        if *int {
            d.set_item(key.bind(py), rec[*c] as i64)?;
        } else {
            d.set_item(key.bind(py), rec[*c])?;
        }
    }
    for ([key, _], c) in &l.pairs {
        d.set_item(key.bind(py), PyArray1::from_slice(py, &rec[*c..*c + 2]))?;
    }
    for g in &l.groups {
        if rec[g.flag] > 0.5 {
            let sub = PyDict::new(py);
            for m in &g.members {
                let key = m.keys[0].bind(py);
                let x = rec[m.col];
                match m.kind {
                    MemberKind::Float => sub.set_item(key, x)?,
                    MemberKind::Int => sub.set_item(key, x as i64)?,
                    MemberKind::Flag => sub.set_item(key, x > 0.5)?,
                    MemberKind::Funnel => sub.set_item(key, funnel_name(x))?,
                }
            }
            if g.reason {
                sub.set_item(l.reason[0].bind(py), reason.unwrap_or(""))?;
            }
            d.set_item(g.keys[0].bind(py), sub)?;
        }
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
/// the env did not step), `stepped` which envs stepped (the mask of every key); each group
/// (`breach`, `divergence`: dicts of arrays with their own masks) appears when a stepped env
/// ended so, and `reason(i)` gives env i's divergence reason.
pub fn vector_info<'py>(
    py: Python<'py>,
    recs: ArrayView2<'_, f64>,
    stepped: &[bool],
    reason: impl Fn(usize) -> Option<String>,
) -> PyResult<Bound<'py, PyDict>> {
    let l = layout(py);
    let d = PyDict::new(py);
    let mask = || PyArray1::from_slice(py, stepped);
    // Floats first, then the integer flags (the order the vector env always had).
    for pass_int in [false, true] {
        for ([key, masked], c, int) in l.scalars.iter().filter(|(_, _, int)| *int == pass_int) {
            if *int {
                d.set_item(key.bind(py), int_column(py, recs, *c)?)?;
            } else {
                d.set_item(key.bind(py), recs.column(*c).to_pyarray(py))?;
            }
            d.set_item(masked.bind(py), mask())?;
        }
    }
    for ([key, masked], c) in &l.pairs {
        d.set_item(key.bind(py), recs.slice(s![.., *c..*c + 2]).to_pyarray(py))?;
        d.set_item(masked.bind(py), mask())?;
    }
    for g in &l.groups {
        let flagged: Vec<bool> = stepped.iter().zip(recs.column(g.flag)).map(|(s, x)| *s && *x > 0.5).collect();
        if !flagged.iter().any(|f| *f) {
            continue;
        }
        let sub = PyDict::new(py);
        for m in &g.members {
            let key = m.keys[0].bind(py);
            match m.kind {
                MemberKind::Float => sub.set_item(key, recs.column(m.col).to_pyarray(py))?,
                MemberKind::Int => sub.set_item(key, int_column(py, recs, m.col)?)?,
                MemberKind::Flag => {
                    let flags: Vec<bool> = recs.column(m.col).iter().map(|x| *x > 0.5).collect();
                    sub.set_item(key, PyArray1::from_vec(py, flags))?;
                }
                MemberKind::Funnel => {
                    let names = flagged
                        .iter()
                        .zip(recs.column(m.col))
                        .map(|(f, x)| if *f { funnel_name(*x).into_py_any(py) } else { Ok(py.None()) })
                        .collect::<PyResult<Vec<_>>>()?;
                    sub.set_item(key, PyArray1::from_vec(py, names))?;
                }
            }
        }
        if g.reason {
            let reasons = flagged
                .iter()
                .enumerate()
                .map(|(i, f)| if *f { reason(i).unwrap_or_default().into_py_any(py) } else { Ok(py.None()) })
                .collect::<PyResult<Vec<_>>>()?;
            sub.set_item(l.reason[0].bind(py), PyArray1::from_vec(py, reasons))?;
        }
        let masks = g.members.iter().map(|m| &m.keys[1]).chain(g.reason.then_some(&l.reason[1]));
        for masked in masks {
            sub.set_item(masked.bind(py), PyArray1::from_slice(py, &flagged))?;
        }
        d.set_item(g.keys[0].bind(py), sub)?;
        d.set_item(g.keys[1].bind(py), PyArray1::from_slice(py, &flagged))?;
    }
    Ok(d)
}

//! Episode deviations for the envs: a `Core.reset` episode dict read as a [`Deviation`], the
//! episode options' names and kinds, and the uncertainty box of `randomize=` (read from JSON and
//! mapped from the unit cube by the Rust box itself: `box_point` for the 2-link arm,
//! `arm_box_point` for any serial arm), so the envs draw exactly the tuner's law.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use funnelbot_env::uncertainty::{DEVIATION_OPTIONS, OptionKind, OptionValue, RENAMED_OPTIONS};
use funnelbot_env::{Deviation, Uncertainty};

use crate::value_error;

fn pair(field: &str, v: &Bound<'_, PyAny>) -> PyResult<[f64; 2]> {
    let two = v.extract::<Vec<f64>>().ok().filter(|x| x.len() == 2).map(|x| [x[0], x[1]]);
    two.ok_or(())
        .or_else(|_| v.extract::<f64>().map(|x| [x, x]))
        .map_err(|_| PyValueError::new_err(format!("invalid `{field}` = {v}: expected a number or two numbers")))
}

fn number(field: &str, v: &Bound<'_, PyAny>) -> PyResult<f64> {
    v.extract::<f64>().map_err(|_| PyValueError::new_err(format!("invalid `{field}` = {v}: expected a number")))
}

/// A renamed option ([`RENAMED_OPTIONS`]) is refused with the env crate's error, which names its
/// new name; any other name passes.
fn refuse_renamed(name: &str) -> PyResult<()> {
    if RENAMED_OPTIONS.iter().any(|(old, _)| *old == name) {
        Deviation::option_kind(name).map_err(value_error)?;
    }
    Ok(())
}

/// A [`Deviation`] from an episode dict: `seed` and the options of [`DEVIATION_OPTIONS`]; unknown
/// keys are errors naming the known ones, renamed ones errors naming the new name.
pub(crate) fn deviation(d: &Bound<'_, PyDict>) -> PyResult<Deviation> {
    let mut dev = Deviation::none();
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        refuse_renamed(&key)?;
        let kind = Deviation::option_kind(&key).map_err(|_| {
            let known: Vec<&str> = DEVIATION_OPTIONS.iter().map(|(n, _)| *n).collect();
            PyValueError::new_err(format!("unknown episode option `{key}`; known: seed, {}", known.join(", ")))
        })?;
        let value = match kind {
            OptionKind::Integer => OptionValue::Integer(v.extract::<u64>().map_err(|_| {
                PyValueError::new_err(format!("invalid `{key}` = {v}: expected an integer in [0, 2^64)"))
            })?),
            OptionKind::Number => OptionValue::Numbers([number(&key, &v)?; 2]),
            OptionKind::PerJoint | OptionKind::Shared => OptionValue::Numbers(pair(&key, &v)?),
        };
        dev.set(&key, value).map_err(value_error)?;
    }
    Ok(dev)
}

/// The episode options, in the order the envs draw them: (name, kind), kind one of `number`,
/// `integer`, `per_joint` (two values, drawn per joint), `shared` (two values, drawn once).
#[pyfunction]
pub(crate) fn episode_options() -> Vec<(&'static str, &'static str)> {
    DEVIATION_OPTIONS
        .iter()
        .map(|(name, kind)| {
            let kind = match kind {
                OptionKind::Number => "number",
                OptionKind::Integer => "integer",
                OptionKind::PerJoint => "per_joint",
                OptionKind::Shared => "shared",
            };
            (*name, kind)
        })
        .collect()
}

/// Refuse a renamed episode option (the old names are not read): a `ValueError` naming its new
/// name. Any other name, known or not, passes.
#[pyfunction]
pub(crate) fn check_renamed_option(name: &str) -> PyResult<()> {
    refuse_renamed(name)
}

/// The path the box's errors name: the envs' `randomize=` argument.
const BOX_PATH: &str = "randomize";

fn box_error(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// An [`Uncertainty`] from a JSON object of its fields (serde names); a field not given is
/// [`Uncertainty::none`]'s, i.e. not randomised. Each field is read on its own first, so a wrong
/// type or an unknown name is an error naming `randomize.<field>`; then the box's own
/// validation. A renamed field is refused naming its new name.
fn uncertainty(box_json: &Bound<'_, PyAny>) -> PyResult<Uncertainty> {
    use serde_json::{Map, Value};
    let text: &str = &box_json.extract::<String>().map_err(|_| box_error("box_json: expected a JSON text (str)"))?;
    let given: Value = serde_json::from_str(text).map_err(|e| box_error(format!("invalid `{BOX_PATH}`: {e}")))?;
    let Value::Object(given) = given else {
        return Err(box_error(format!("invalid `{BOX_PATH}` = {given}: expected a dict of box fields")));
    };
    let Ok(Value::Object(mut merged)) = serde_json::to_value(Uncertainty::none()) else {
        return Err(box_error("Uncertainty::none() did not serialise to an object"));
    };
    for (key, value) in given {
        if let Some((_, new)) = RENAMED_OPTIONS.iter().find(|(old, _)| *old == key) {
            return Err(box_error(format!(
                "invalid `{BOX_PATH}.{key}`: expected `{new}` (renamed; the old name is not read)"
            )));
        }
        let one = Value::Object(Map::from_iter([(key.clone(), value.clone())]));
        serde_json::from_value::<Uncertainty>(one)
            .map_err(|e| box_error(format!("invalid `{BOX_PATH}.{key}` = {value}: {e}")))?;
        merged.insert(key, value);
    }
    let b: Uncertainty =
        serde_json::from_value(Value::Object(merged)).map_err(|e| box_error(format!("invalid `{BOX_PATH}`: {e}")))?;
    b.validate(BOX_PATH).map_err(value_error)?;
    Ok(b)
}

/// The tuner's default box (`Uncertainty::default()`, the `[scenarios]` default) as JSON.
#[pyfunction]
pub(crate) fn default_box_json() -> PyResult<String> {
    serde_json::to_string(&Uncertainty::default()).map_err(box_error)
}

/// The names of the box's varying dimensions for an arm of `joints` joints, in the order of
/// `Uncertainty::dimensions_for(joints)` (the coordinates of `box_point`'s and
/// `arm_box_point`'s `u`). Fields not given are `Uncertainty::none()`'s.
#[pyfunction]
#[pyo3(signature = (box_json, joints=2))]
pub(crate) fn box_dimensions(box_json: &Bound<'_, PyAny>, joints: usize) -> PyResult<Vec<String>> {
    if !(1..=funnelbot_env::chain::MAX_JOINTS).contains(&joints) {
        return Err(box_error(format!(
            "invalid `joints` = {joints}: expected 1..={}",
            funnelbot_env::chain::MAX_JOINTS
        )));
    }
    Ok(uncertainty(box_json)?.dimensions_for(joints).into_iter().map(|d| d.name).collect())
}

/// The n-joint deviation at the point `u` of the unit cube (`Uncertainty::at_arm`: the law of
/// `box_point` and of the tuner's draws), as the JSON of an `ArmDeviation` that `ArmCore.reset`
/// takes.
#[pyfunction]
pub(crate) fn arm_box_point(box_json: &Bound<'_, PyAny>, joints: usize, u: &Bound<'_, PyAny>) -> PyResult<String> {
    let b = uncertainty(box_json)?;
    let u: Vec<f64> = u.extract().map_err(|_| box_error(format!("invalid `u` = {u}: expected a list of numbers")))?;
    if !(1..=funnelbot_env::chain::MAX_JOINTS).contains(&joints) {
        return Err(box_error(format!(
            "invalid `joints` = {joints}: expected 1..={}",
            funnelbot_env::chain::MAX_JOINTS
        )));
    }
    let d = b.at_arm(joints, &u).map_err(value_error)?;
    serde_json::to_string(&d).map_err(box_error)
}

/// The deviation at the point `u` of the unit cube (`Uncertainty::at`), as an episode dict of
/// `Core.reset`: `seed` and the options of [`DEVIATION_OPTIONS`] (in that order) whose value is
/// not `None`.
#[pyfunction]
pub(crate) fn box_point<'py>(
    py: Python<'py>,
    box_json: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let b = uncertainty(box_json)?;
    let u: Vec<f64> = u.extract().map_err(|_| box_error(format!("invalid `u` = {u}: expected a list of numbers")))?;
    let d = b.at(&u).map_err(value_error)?;
    let out = PyDict::new(py);
    out.set_item("seed", d.seed)?;
    for (name, _) in DEVIATION_OPTIONS {
        match name {
            "initial_error" => d.initial_error.map(|v| out.set_item(name, v)).transpose()?,
            "friction_scale" => Some(out.set_item(name, d.friction_scale)?),
            "mass_scale" => Some(out.set_item(name, d.mass_scale)?),
            "inertia_scale" => Some(out.set_item(name, d.inertia_scale)?),
            "payload" => Some(out.set_item(name, d.payload)?),
            "disturbance_scale" => Some(out.set_item(name, d.disturbance_scale)?),
            "reference_amplitude_scale" => Some(out.set_item(name, d.reference_amplitude_scale)?),
            "reference_frequency_scale" => Some(out.set_item(name, d.reference_frequency_scale)?),
            "encoder_noise" => d.encoder_noise.map(|v| out.set_item(name, v)).transpose()?,
            "reference_offset" => Some(out.set_item(name, d.reference_offset)?),
            "encoder_resolution" => Some(out.set_item(name, d.encoder_resolution)?),
            "velocity_cutoff_hz" => Some(out.set_item(name, d.velocity_cutoff_hz)?),
            "substeps" => d.substeps.map(|v| out.set_item(name, v)).transpose()?,
            other => return Err(box_error(format!("episode option `{other}` has no field of Deviation here"))),
        };
    }
    Ok(out)
}

//! Validation helpers: each error names the field, the value and the allowed range.
//!
//! A leaf module: every config section validates itself with these, and `config` calls the
//! sections, so nothing here imports a config type (no import circle).
//!
//! Fields are named by anything `Display`, so a caller can pass `format_args!("{path}.x")` and
//! the name is only written out when the check fails: every resolved config runs these checks.

use std::fmt::Display;

use crate::error::Error;

/// Largest `sim.substeps` (RK4 steps per sample period), also the ceiling of the stability rule.
pub const MAX_SUBSTEPS: usize = 10_000;

pub fn finite(field: impl Display, v: f64) -> Result<(), Error> {
    if v.is_finite() { Ok(()) } else { Err(Error::invalid(field, v, "a finite number")) }
}

pub fn positive(field: impl Display, v: f64) -> Result<(), Error> {
    if v > 0.0 && v.is_finite() { Ok(()) } else { Err(Error::invalid(field, v, "> 0 and finite")) }
}

/// Both joints' values > 0 and finite; the error names the joint (`field[1]`, `field[2]`).
pub fn positive2(field: impl Display, v: [f64; 2]) -> Result<(), Error> {
    for (i, x) in v.iter().enumerate() {
        positive(format_args!("{field}[{}]", i + 1), *x)?;
    }
    Ok(())
}

/// Both joints' values ≥ 0 and finite; the error names the joint (`field[1]`, `field[2]`).
pub fn non_negative2(field: impl Display, v: [f64; 2]) -> Result<(), Error> {
    for (i, x) in v.iter().enumerate() {
        non_negative(format_args!("{field}[{}]", i + 1), *x)?;
    }
    Ok(())
}

pub fn non_negative(field: impl Display, v: f64) -> Result<(), Error> {
    if v >= 0.0 && v.is_finite() { Ok(()) } else { Err(Error::invalid(field, v, "≥ 0 and finite")) }
}

pub fn open_interval(field: impl Display, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if v > lo && v < hi { Ok(()) } else { Err(Error::invalid(field, v, format!("in ({lo}, {hi})"))) }
}

pub fn in_range(field: impl Display, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if v >= lo && v <= hi { Ok(()) } else { Err(Error::invalid(field, v, format!("in [{lo}, {hi}]"))) }
}

pub fn all_finite(field: impl Display, v: &[f64]) -> Result<(), Error> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::invalid(format!("{field}[{}]", i + 1), v[i], "a finite number")),
    }
}

/// `sim.substeps` in `1..=MAX_SUBSTEPS`.
pub fn substeps(field: impl Display, n: usize) -> Result<(), Error> {
    if (1..=MAX_SUBSTEPS).contains(&n) { Ok(()) } else { Err(Error::invalid(field, n, format!("1..={MAX_SUBSTEPS}"))) }
}

/// How many periods `v` spans when it is a whole multiple (≥ 1) of `period`, to a relative
/// 1e-6: 0.003 / 0.001 is 2.9999999999999996 in floating point, and must count as 3.
pub fn whole_multiple(v: f64, period: f64) -> Option<u64> {
    let ratio = v / period;
    (ratio >= 1.0 - 1e-9 && (ratio - ratio.round()).abs() <= 1e-6 * ratio).then(|| ratio.round() as u64)
}

//! Radial-basis-function network per joint, paper eqs. (14)-(15):
//! Φ_j(X) = exp(−‖X − m_j‖² / (2 σ_j²)), f̂ = Ŵᵀ Φ(X), with X_i = [q_i, q̇_i].
//!
//! Widths are per input (σ_q, σ_q̇), which reduces to the paper's scalar σ_j when the inputs are
//! scaled alike. On a grid of centres (the default rule of `docs/decisions.md` D-3) the Gaussian
//! factorises, Φ_{jk} = exp(−(q − c_j)²/2σ_q²) · exp(−(q̇ − d_k)²/2σ_q̇²), so a 5×5 grid costs 10
//! exponentials instead of 25. On an evenly spaced axis the factors follow a recurrence,
//! exp(−k(d − jΔ)²) = exp(−k d²) · exp(2kΔd)^j · exp(−kΔ²j²), so each axis costs 2 exponentials
//! (the last factor is precomputed); far outside the grid, where the product would under- or
//! overflow, it falls back to one exponential per centre. The general layout evaluates each unit.

use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::math;

/// The RBF layout of one joint, fully explicit (what `--dump-config` prints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RbfLayout {
    /// A tensor grid: centres_q × centres_dq, unit index = j · len(centres_dq) + k.
    Grid {
        /// Position centres (rad).
        centres_q: Vec<f64>,
        /// Velocity centres (rad/s).
        centres_dq: Vec<f64>,
        /// Width σ_q (rad).
        width_q: f64,
        /// Width σ_q̇ (rad/s).
        width_dq: f64,
    },
    /// Arbitrary centres [q, q̇] with per-unit widths [σ_q, σ_q̇].
    Points { centres: Vec<[f64; 2]>, widths: Vec<[f64; 2]> },
}

impl RbfLayout {
    /// The default rule: an n_q × n_dq grid spanning [lo_q, hi_q] × [lo_dq, hi_dq], each width
    /// equal to its grid spacing.
    pub fn grid(size: [usize; 2], q_range: (f64, f64), dq_range: (f64, f64)) -> Self {
        let axis = |n: usize, (lo, hi): (f64, f64)| -> (Vec<f64>, f64) {
            if n == 1 {
                return (vec![0.5 * (lo + hi)], (hi - lo).max(f64::MIN_POSITIVE));
            }
            let step = (hi - lo) / (n - 1) as f64;
            ((0..n).map(|j| lo + step * j as f64).collect(), step)
        };
        let (centres_q, width_q) = axis(size[0], q_range);
        let (centres_dq, width_dq) = axis(size[1], dq_range);
        RbfLayout::Grid { centres_q, centres_dq, width_q, width_dq }
    }

    /// Number of units.
    pub fn len(&self) -> usize {
        match self {
            RbfLayout::Grid { centres_q, centres_dq, .. } => centres_q.len() * centres_dq.len(),
            RbfLayout::Points { centres, .. } => centres.len(),
        }
    }

    /// True when the layout has no units.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        match self {
            RbfLayout::Grid { centres_q, centres_dq, width_q, width_dq } => {
                check::positive(&format!("{path}.width_q"), *width_q)?;
                check::positive(&format!("{path}.width_dq"), *width_dq)?;
                check::all_finite(&format!("{path}.centres_q"), centres_q)?;
                check::all_finite(&format!("{path}.centres_dq"), centres_dq)?;
                if centres_q.is_empty() || centres_dq.is_empty() {
                    return Err(Error::invalid(format!("{path}.centres_q"), "[]", "at least one centre per input"));
                }
            }
            RbfLayout::Points { centres, widths } => {
                if centres.len() != widths.len() || centres.is_empty() {
                    return Err(Error::invalid(
                        format!("{path}.widths"),
                        format!("{} entries", widths.len()),
                        format!("one [σ_q, σ_dq] per centre ({} centres, at least 1)", centres.len()),
                    ));
                }
                for (u, (c, w)) in centres.iter().zip(widths).enumerate() {
                    check::all_finite(&format!("{path}.centres[{u}]"), c)?;
                    check::positive(&format!("{path}.widths[{u}][0]"), w[0])?;
                    check::positive(&format!("{path}.widths[{u}][1]"), w[1])?;
                }
            }
        }
        Ok(())
    }
}

/// A ready-to-evaluate network: precomputed 1/(2σ²) factors.
#[derive(Clone, Debug)]
pub struct Rbf {
    kind: Kind,
}

#[derive(Clone, Debug)]
enum Kind {
    Grid { q: Axis, dq: Axis, eq: Vec<f64>, edq: Vec<f64> },
    Points { centres: Vec<[f64; 2]>, k: Vec<[f64; 2]> },
}

/// One input of a grid: its centres and the factor k = 1/(2σ²).
#[derive(Clone, Debug)]
struct Axis {
    centres: Vec<f64>,
    k: f64,
    /// Spacing Δ and exp(−kΔ²j²) when the centres are evenly spaced.
    even: Option<(f64, Vec<f64>)>,
}

impl Axis {
    fn new(centres: &[f64], width: f64) -> Self {
        let k = 0.5 / (width * width);
        let n = centres.len();
        let step = if n > 1 { (centres[n - 1] - centres[0]) / (n - 1) as f64 } else { 0.0 };
        let tol = 1e-12 * (centres[0].abs() + step.abs() * n as f64).max(1e-300);
        let even = (n > 1
            && step > 0.0
            && centres.iter().enumerate().all(|(j, c)| (c - centres[0] - step * j as f64).abs() <= tol))
        .then(|| (step, (0..n).map(|j| math::exp(-k * step * step * (j * j) as f64)).collect()));
        Self { centres: centres.to_vec(), k, even }
    }

    /// exp(−k (x − c_j)²) for every centre into `out`.
    #[inline]
    fn eval(&self, x: f64, out: &mut [f64]) {
        let d = x - self.centres[0];
        if let Some((step, tail)) = &self.even {
            let growth = 2.0 * self.k * step * d;
            // Keep every factor of the product well inside the f64 range.
            if self.k * d * d < 600.0 && growth.abs() * (out.len() as f64) < 600.0 {
                let (mut head, ratio) = (math::exp(-self.k * d * d), math::exp(growth));
                for (o, t) in out.iter_mut().zip(tail) {
                    *o = head * t;
                    head *= ratio;
                }
                return;
            }
        }
        for (o, c) in out.iter_mut().zip(&self.centres) {
            let d = x - c;
            *o = math::exp(-self.k * d * d);
        }
    }
}

impl Rbf {
    pub fn new(layout: &RbfLayout) -> Self {
        let kind = match layout {
            RbfLayout::Grid { centres_q, centres_dq, width_q, width_dq } => Kind::Grid {
                q: Axis::new(centres_q, *width_q),
                dq: Axis::new(centres_dq, *width_dq),
                eq: vec![0.0; centres_q.len()],
                edq: vec![0.0; centres_dq.len()],
            },
            RbfLayout::Points { centres, widths } => Kind::Points {
                centres: centres.clone(),
                k: widths.iter().map(|w| [0.5 / (w[0] * w[0]), 0.5 / (w[1] * w[1])]).collect(),
            },
        };
        Self { kind }
    }

    /// Number of units.
    pub fn len(&self) -> usize {
        match &self.kind {
            Kind::Grid { eq, edq, .. } => eq.len() * edq.len(),
            Kind::Points { centres, .. } => centres.len(),
        }
    }

    /// True when the network has no units.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Φ(q, q̇) into `phi` (length `len()`). Allocation-free.
    #[inline]
    pub fn eval(&mut self, q: f64, dq: f64, phi: &mut [f64]) {
        match &mut self.kind {
            Kind::Grid { q: axis_q, dq: axis_dq, eq, edq } => {
                axis_q.eval(q, eq);
                axis_dq.eval(dq, edq);
                let n = edq.len();
                for (j, a) in eq.iter().enumerate() {
                    for (p, b) in phi[j * n..(j + 1) * n].iter_mut().zip(edq.iter()) {
                        *p = a * b;
                    }
                }
            }
            Kind::Points { centres, k } => {
                for ((p, c), k) in phi.iter_mut().zip(centres.iter()).zip(k.iter()) {
                    let (a, b) = (q - c[0], dq - c[1]);
                    *p = math::exp(-(k[0] * a * a + k[1] * b * b));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The evenly-spaced recurrence equals one exponential per centre, near the grid and far
    /// outside it (where it falls back), to a few ulps.
    #[test]
    fn recurrence_matches_direct_exponentials() {
        let centres: Vec<f64> = (0..7).map(|j| -0.3 + 0.1 * j as f64).collect();
        let axis = Axis::new(&centres, 0.1);
        assert!(axis.even.is_some());
        let mut out = [0.0; 7];
        for x in [-0.31, -0.3, 0.0, 0.17, 0.3, 1.2, -4.0, 55.0, -1e6, 1e300] {
            axis.eval(x, &mut out);
            for (o, c) in out.iter().zip(&centres) {
                let direct = (-axis.k * (x - c) * (x - c)).exp();
                // The argument k d² itself is rounded (≈ 1e-16 · k d²): relative 1e-12 covers it.
                assert!((o - direct).abs() <= 1e-12 * direct.max(1e-300), "x = {x}: {o} vs {direct}");
            }
        }
        let uneven = Axis::new(&[0.0, 0.1, 0.3], 0.1);
        assert!(uneven.even.is_none());
    }
}

//! Radial-basis-function network per joint, paper eqs. (14)-(15):
//! Φ_j(X) = exp(−‖X − m_j‖² / (2 σ_j²)), f̂ = Ŵᵀ Φ(X), with X_i = [q_i, q̇_i].
//!
//! Widths are per input (σ_q, σ_q̇), which reduces to the paper's scalar σ_j when the inputs are
//! scaled alike. On a grid of centres (the default rule of `shared/paper.md` §4) the Gaussian
//! factorises, Φ_{jk} = exp(−(q − c_j)²/2σ_q²) · exp(−(q̇ − d_k)²/2σ_q̇²), so a 5×5 grid costs 10
//! exponentials instead of 25. That identity is exact; the general layout evaluates each unit.

use serde::{Deserialize, Serialize};

use crate::config::check;
use crate::error::Error;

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
    Grid { cq: Vec<f64>, cdq: Vec<f64>, kq: f64, kdq: f64, scratch: Vec<f64> },
    Points { centres: Vec<[f64; 2]>, k: Vec<[f64; 2]> },
}

impl Rbf {
    pub fn new(layout: &RbfLayout) -> Self {
        let kind = match layout {
            RbfLayout::Grid { centres_q, centres_dq, width_q, width_dq } => Kind::Grid {
                cq: centres_q.clone(),
                cdq: centres_dq.clone(),
                kq: 0.5 / (width_q * width_q),
                kdq: 0.5 / (width_dq * width_dq),
                scratch: vec![0.0; centres_dq.len()],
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
            Kind::Grid { cq, cdq, .. } => cq.len() * cdq.len(),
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
            Kind::Grid { cq, cdq, kq, kdq, scratch } => {
                for (s, c) in scratch.iter_mut().zip(cdq.iter()) {
                    let d = dq - c;
                    *s = (-*kdq * d * d).exp();
                }
                let n = cdq.len();
                for (j, c) in cq.iter().enumerate() {
                    let d = q - c;
                    let eq = (-*kq * d * d).exp();
                    for (p, s) in phi[j * n..(j + 1) * n].iter_mut().zip(scratch.iter()) {
                        *p = eq * s;
                    }
                }
            }
            Kind::Points { centres, k } => {
                for ((p, c), k) in phi.iter_mut().zip(centres.iter()).zip(k.iter()) {
                    let (a, b) = (q - c[0], dq - c[1]);
                    *p = (-(k[0] * a * a + k[1] * b * b)).exp();
                }
            }
        }
    }
}

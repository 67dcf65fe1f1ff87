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
use pulp::Simd;

use crate::lanes::{LANES, Lanes, Vectors};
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
                check::positive(format_args!("{path}.width_q"), *width_q)?;
                check::positive(format_args!("{path}.width_dq"), *width_dq)?;
                check::all_finite(format_args!("{path}.centres_q"), centres_q)?;
                check::all_finite(format_args!("{path}.centres_dq"), centres_dq)?;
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
                    check::all_finite(format_args!("{path}.centres[{u}]"), c)?;
                    check::positive(format_args!("{path}.widths[{u}][0]"), w[0])?;
                    check::positive(format_args!("{path}.widths[{u}][1]"), w[1])?;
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
            // Keep every factor of the product well inside the f64 range; both arguments are
            // then within ±600, where `exp_normal` gives `exp`'s bits sooner (these two start
            // the chain from the measurement to the torque).
            if self.k * d * d < 600.0 && growth.abs() * (out.len() as f64) < 600.0 {
                let (mut head, ratio) = (math::exp_normal(-self.k * d * d), math::exp_normal(growth));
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

impl Rbf {
    /// (units along q, along q̇) of a grid whose axes are both evenly spaced: the networks the
    /// batched engine runs ([`GridLanes`]); `None` for the others.
    pub(crate) fn even_grid_size(&self) -> Option<[usize; 2]> {
        match &self.kind {
            Kind::Grid { q, dq, .. } if q.even.is_some() && dq.even.is_some() => {
                Some([q.centres.len(), dq.centres.len()])
            }
            _ => None,
        }
    }
}

/// Evenly spaced grid networks of [`Rbf`] on SIMD lanes: each lane's axes transposed into one
/// column per lane, evaluated with the same operations as [`Rbf::eval`].
#[derive(Clone, Debug)]
pub(crate) struct GridLanes {
    q: AxisLanes,
    dq: AxisLanes,
    eq: Vec<Lanes>,
    edq: Vec<Lanes>,
}

#[derive(Clone, Debug)]
struct AxisLanes {
    first: Lanes,
    k: Lanes,
    step: Lanes,
    /// exp(−kΔ²j²) per centre j.
    tail: Vec<Lanes>,
    centres: Vec<Lanes>,
}

impl AxisLanes {
    fn new(n: usize) -> Self {
        Self {
            first: [0.0; LANES],
            k: [0.0; LANES],
            step: [0.0; LANES],
            tail: vec![[0.0; LANES]; n],
            centres: vec![[0.0; LANES]; n],
        }
    }

    fn set(&mut self, l: usize, axis: &Axis) {
        let (step, tail) = axis.even.as_ref().expect("an even axis (GridLanes holds only those)");
        (self.first[l], self.k[l], self.step[l]) = (axis.centres[0], axis.k, *step);
        for (j, (t, c)) in tail.iter().zip(&axis.centres).enumerate() {
            (self.tail[j][l], self.centres[j][l]) = (*t, *c);
        }
    }

    /// [`Axis::eval`] on every lane: the recurrence on all lanes, then the direct exponentials
    /// for a lane whose guard fails (far outside the grid).
    #[inline(always)]
    fn eval<S: Simd>(&self, v: Vectors<S>, x: &Lanes, out: &mut [Lanes]) {
        let n = out.len() as f64;
        let (mut head, mut ratio, mut fits) = ([0.0; LANES], [0.0; LANES], [false; LANES]);
        for l in 0..LANES {
            let (k, d) = (self.k[l], x[l] - self.first[l]);
            let growth = 2.0 * k * self.step[l] * d;
            fits[l] = k * d * d < 600.0 && growth.abs() * n < 600.0;
            head[l] = math::exp(-k * d * d);
            ratio[l] = math::exp(growth);
        }
        for (o, t) in out.iter_mut().zip(&self.tail) {
            *o = v.mul(&head, t);
            head = v.mul(&head, &ratio);
        }
        if fits.iter().all(|&f| f) {
            return;
        }
        for l in (0..LANES).filter(|&l| !fits[l]) {
            for (o, c) in out.iter_mut().zip(&self.centres) {
                let d = x[l] - c[l];
                o[l] = math::exp(-self.k[l] * d * d);
            }
        }
    }
}

impl GridLanes {
    pub(crate) fn new([nq, ndq]: [usize; 2]) -> Self {
        Self {
            q: AxisLanes::new(nq),
            dq: AxisLanes::new(ndq),
            eq: vec![[0.0; LANES]; nq],
            edq: vec![[0.0; LANES]; ndq],
        }
    }

    /// Put `rbf` (a grid of this size with even axes) into lane `l`.
    pub(crate) fn set(&mut self, l: usize, rbf: &Rbf) {
        let Kind::Grid { q, dq, .. } = &rbf.kind else { unreachable!("GridLanes holds grids") };
        self.q.set(l, q);
        self.dq.set(l, dq);
    }

    /// Φ(q, q̇) of every lane into `phi` (unit-major: `phi[unit][lane]`), as [`Rbf::eval`].
    #[inline(always)]
    pub(crate) fn eval<S: Simd>(&mut self, v: Vectors<S>, q: &Lanes, dq: &Lanes, phi: &mut [Lanes]) {
        self.q.eval(v, q, &mut self.eq);
        self.dq.eval(v, dq, &mut self.edq);
        let n = self.edq.len();
        for (j, a) in self.eq.iter().enumerate() {
            for (p, b) in phi[j * n..(j + 1) * n].iter_mut().zip(&self.edq) {
                *p = v.mul(a, b);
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

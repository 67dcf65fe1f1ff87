//! Box bounds by a smooth transform, pycma's `BoundTransform`
//! (`BoxConstraintsLinQuadTransformation`). The distribution lives in an unbounded genotype space;
//! each coordinate is mapped into [l, u] by shifting into one period of length 2(u − l + 2a),
//! mirroring, and a map that is the identity in the interior and quadratic over a margin `a` at
//! each bound:
//!
//! T(y) = l + (y − (l − a))²/(4a) for y < l + a, y on [l + a, u − a], u − (y − (u + a))²/(4a) above.
//!
//! So f∘T stays smooth and an optimum on the boundary is approached at the usual linear rate.
//! Unlike pycma (a = min((u − l)/2, (1 + |bound|)/20)) the margin is a = (u − l)/20 on both
//! sides, which is translation invariant. Only in-box points ever reach the problem; x0 and
//! restart means are mapped back with the inverse on [l, u].

use serde::{Deserialize, Serialize};

use super::CmaesError;
use super::real;

/// Box bounds: finite, lower < upper in every coordinate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    #[serde(with = "real::vec")]
    pub(super) lower: Vec<f64>,
    #[serde(with = "real::vec")]
    pub(super) upper: Vec<f64>,
}

impl Bounds {
    /// Checks lengths, finiteness and lower < upper.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, CmaesError> {
        if lower.len() != upper.len() {
            return Err(CmaesError::BoundsLength { lower: lower.len(), upper: upper.len(), dimension: lower.len() });
        }
        let b = Bounds { lower, upper };
        b.check()?;
        Ok(b)
    }

    /// Finite and ordered in every coordinate.
    pub(super) fn check(&self) -> Result<(), CmaesError> {
        for (i, (&l, &u)) in self.lower.iter().zip(&self.upper).enumerate() {
            if !(l.is_finite() && u.is_finite() && l < u) {
                return Err(CmaesError::InvalidBound { index: i, lower: l, upper: u });
            }
        }
        Ok(())
    }

    /// Number of coordinates.
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// No coordinates.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// Whether `x[i]` lies in [lᵢ, uᵢ].
    pub(super) fn contains(&self, i: usize, x: f64) -> bool {
        (self.lower[i]..=self.upper[i]).contains(&x)
    }

    fn margin(&self, i: usize) -> f64 {
        (self.upper[i] - self.lower[i]) / 20.0
    }

    /// Coordinate `i` of the in-box point of genotype `x` (shift, mirror, lin-quad map).
    pub(super) fn phenotype_of(&self, i: usize, x: f64) -> f64 {
        let (lb, ub, a) = (self.lower[i], self.upper[i], self.margin(i));
        if !x.is_finite() {
            return 0.5 * (lb + ub);
        }
        let r = 2.0 * (ub - lb + 2.0 * a);
        let s = lb - 2.0 * a - 0.5 * (ub - lb);
        let mut y = x - r * ((x - s) / r).floor();
        if y > ub + a {
            y -= 2.0 * (y - ub - a);
        }
        if y < lb - a {
            y += 2.0 * (lb - a - y);
        }
        let v = if y < lb + a {
            lb + (y - (lb - a)).powi(2) / (4.0 * a)
        } else if y < ub - a {
            y
        } else {
            ub - (y - (ub + a)).powi(2) / (4.0 * a)
        };
        if v.is_finite() { v.clamp(lb, ub) } else { 0.5 * (lb + ub) }
    }

    /// Inverse of [`Bounds::phenotype_of`] on [l, u] (the branch nearest the box).
    pub(super) fn genotype_of(&self, i: usize, x: f64) -> f64 {
        let (lb, ub, a) = (self.lower[i], self.upper[i], self.margin(i));
        let x = x.clamp(lb, ub);
        if x < lb + a {
            lb - a + 2.0 * (a * (x - lb)).sqrt()
        } else if x > ub - a {
            ub + a - 2.0 * (a * (ub - x)).sqrt()
        } else {
            x
        }
    }
}

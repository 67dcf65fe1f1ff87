//! What the problem returns for one candidate: [`Fitness`] (objective, graded violation, signed
//! constraint value), and how the solver cleans it before ranking.

use serde::{Deserialize, Serialize};

use super::real;

/// Result of one evaluation.
///
/// * `objective`: the value to minimise.
/// * `violation` ≥ 0: graded constraint violation; 0 means feasible, +∞ a diverged evaluation.
/// * `constraint`: signed constraint value g (g ≤ 0 feasible), used only by
///   [`Ranking::AugmentedLagrangian`](super::Ranking::AugmentedLagrangian). Problems without a
///   constraint use [`Fitness::feasible`] (g = 0, neutral for the AL). It should agree with
///   `violation` in sign; it is not checked.
///
/// The solver sanitises every value it receives: a NaN objective, violation or constraint, or an
/// objective of +∞, is treated as a diverged evaluation (violation = g = +∞); a negative
/// violation counts as 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fitness {
    /// Objective to minimise.
    #[serde(with = "real")]
    pub objective: f64,
    /// Graded violation, ≥ 0; 0 = feasible; +∞ = diverged.
    #[serde(with = "real")]
    pub violation: f64,
    /// Signed constraint value g (≤ 0 feasible), for the augmented Lagrangian.
    #[serde(with = "real")]
    pub constraint: f64,
}

impl Fitness {
    /// A feasible evaluation (violation 0, g = 0).
    pub fn feasible(objective: f64) -> Self {
        Fitness { objective, violation: 0.0, constraint: 0.0 }
    }

    /// An evaluation with a signed constraint value g; violation = max(0, g).
    pub fn with_constraint(objective: f64, constraint: f64) -> Self {
        Fitness { objective, violation: constraint.max(0.0), constraint }
    }

    /// Full constructor: objective, graded violation ≥ 0, signed constraint value.
    pub fn new(objective: f64, violation: f64, constraint: f64) -> Self {
        Fitness { objective, violation, constraint }
    }

    /// A diverged evaluation: everything +∞.
    pub fn diverged() -> Self {
        Fitness { objective: f64::INFINITY, violation: f64::INFINITY, constraint: f64::INFINITY }
    }

    /// `violation == 0` (after sanitising).
    pub fn is_feasible(&self) -> bool {
        let s = self.sanitized();
        s.violation <= 0.0
    }

    /// The form the solver ranks: NaN anywhere or an objective of +∞ is a divergence
    /// (violation = g = +∞, a NaN objective becomes +∞); a negative violation is 0.
    pub(super) fn sanitized(self) -> Self {
        let mut f = self;
        if f.objective.is_nan() || f.objective == f64::INFINITY || f.violation.is_nan() || f.constraint.is_nan() {
            return Fitness {
                objective: if f.objective.is_nan() { f64::INFINITY } else { f.objective },
                violation: f64::INFINITY,
                constraint: f64::INFINITY,
            };
        }
        if f.violation < 0.0 {
            f.violation = 0.0;
        }
        if f.violation == f64::INFINITY {
            f.constraint = f64::INFINITY;
        }
        f
    }
}

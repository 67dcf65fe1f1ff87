//! Constraint handling by an augmented Lagrangian, after Atamna et al. (FOGA 2017) as pycma's
//! `AugmentedLagrangian` implements it (the engine behind its `ConstrainedFitnessAL`), for one
//! constraint g ≤ 0.
//!
//! * Penalty: P(g) = λ_AL g + ½ μ_AL g² where μ_AL g ≥ −λ_AL, else the constant −λ_AL²/(2μ_AL)
//!   (the constraint is inactive there). Candidates are ranked by h = f + P(g).
//! * Once per generation, from f and g *at the distribution mean* (evaluated as one extra point
//!   in the same batch, so an AL generation costs λ + 1 evaluations): λ_AL ← max(0, λ_AL +
//!   μ_AL g/5); unless λ_AL was clamped to 0 or the constraint is inactive, μ_AL grows by
//!   χ^{1/4} if μ_AL g² < k₁|Δh|/n or k₂|Δg| < |g_prev|, and shrinks by 1/χ otherwise, with
//!   χ = 2^{0.2}, k₁ = 3, k₂ = 5 (pycma's current defaults).
//! * Initial coefficients (pycma's `set_coefficients`), recomputed each generation until at
//!   least 20 % of the population has g > 0 and 20 % has g < 0 (|mean sign g| < 0.8), or for
//!   2 + n generations: λ_AL = iqr(f)/(n iqr(g) + 10⁻¹¹(iqr f + 1)),
//!   μ_AL = 0.4 iqr(f)/n/(iqr(g) + 10⁻⁶ iqr(g²) + 10⁻¹¹(iqr f + 1)). pycma's extra rules that
//!   only let μ_AL fall or rise depending on the sign average are left out.
//! * With [`Settings::find_feasible_first`](super::Settings::find_feasible_first) (the default
//!   here, not in pycma) candidates are ranked by Deb's rules until the run has found its first
//!   feasible point.

use serde::{Deserialize, Serialize};

use super::fitness::Fitness;
use super::rank::Key;
use super::real;

const AL_CHI: f64 = 1.148_698_354_997_035; // 2^0.2, pycma's `chi_domega`
const AL_K1: f64 = 3.0;
const AL_K2: f64 = 5.0;
const AL_DGAMMA: f64 = 5.0;

/// Augmented-Lagrangian coefficients (one constraint).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct AlState {
    pub(super) set: bool,
    pub(super) initialised: bool,
    #[serde(with = "real")]
    pub(super) lam: f64,
    #[serde(with = "real")]
    pub(super) mu: f64,
    pub(super) count: u64,
    /// (f, g) at the previous mean.
    pub(super) prev: Option<(f64, f64)>,
}

impl AlState {
    pub(super) fn penalty(&self, g: f64) -> f64 {
        if !self.set {
            return 0.0;
        }
        if g == f64::INFINITY {
            return f64::INFINITY;
        }
        let (lam, mu) = (self.lam, self.mu);
        if mu * g < -lam || g == f64::NEG_INFINITY {
            if mu > 0.0 { -lam * lam / (2.0 * mu) } else { 0.0 }
        } else {
            lam * g + 0.5 * mu * g * g
        }
    }

    pub(super) fn value(&self, f: &Fitness) -> f64 {
        if f.violation == f64::INFINITY {
            return f64::INFINITY;
        }
        let v = f.objective + self.penalty(f.constraint);
        if v.is_nan() { f64::INFINITY } else { v }
    }

    /// pycma `AugmentedLagrangian.set_coefficients` (simple variant).
    pub(super) fn set_coefficients(&mut self, pop: &[Fitness], n: usize) {
        if self.initialised && self.mu > 0.0 {
            return;
        }
        let pairs: Vec<(f64, f64)> = pop
            .iter()
            .filter(|p| p.objective.is_finite() && p.constraint.is_finite())
            .map(|p| (p.objective, p.constraint))
            .collect();
        if pairs.len() < 2 {
            return;
        }
        let sign_avg = pairs
            .iter()
            .map(|&(_, g)| {
                if g > 0.0 {
                    1.0
                } else if g < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / pairs.len() as f64;
        if sign_avg <= -0.8 {
            return;
        }
        let nf = n as f64;
        let df = iqr(pairs.iter().map(|p| p.0).collect());
        let dg = iqr(pairs.iter().map(|p| p.1).collect());
        let dg2 = iqr(pairs.iter().map(|p| p.1 * p.1).collect());
        let mu = 0.4 * df / nf / (dg + 1e-6 * dg2 + 1e-11 * (df + 1.0));
        let lam = df / (nf * dg + 1e-11 * (df + 1.0));
        if mu.is_finite() && lam.is_finite() {
            self.mu = mu;
            self.lam = lam;
            self.set = true;
            if self.count > 2 + n as u64 || sign_avg.abs() < 0.8 {
                self.initialised = true;
            }
        }
    }

    /// pycma `AugmentedLagrangian.update` with f, g at the mean.
    pub(super) fn update(&mut self, f: f64, g: f64, n: usize) {
        if !self.set || !f.is_finite() || !g.is_finite() {
            return;
        }
        if let Some((f_old, g_old)) = self.prev
            && self.mu > 0.0
        {
            let dg = g - g_old;
            let dh = f + self.penalty(g) - f_old - self.penalty(g_old);
            if g * self.mu >= -self.lam {
                self.lam += self.mu * g / AL_DGAMMA;
                if self.lam < 0.0 {
                    self.lam = 0.0;
                } else if self.mu * g * g < AL_K1 * dh.abs() / n as f64 || AL_K2 * dg.abs() < g_old.abs() {
                    self.mu *= AL_CHI.powf(0.25);
                } else {
                    self.mu /= AL_CHI;
                }
            }
            self.count += 1;
        }
        self.prev = Some((f, g));
    }
}

/// Interquartile range with numpy's linear interpolation.
fn iqr(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(v.len() - 1);
        let t = pos - lo as f64;
        v[lo] + t * (v[hi] - v[lo])
    };
    q(0.75) - q(0.25)
}

impl AlState {
    /// This generation's ranking keys h = f + P(g) of the population `pop`, after updating the
    /// coefficients with the population and with `at_mean`, the fitness at the mean.
    pub(super) fn keys(&mut self, pop: &[Fitness], at_mean: Fitness, n: usize) -> Vec<Key> {
        self.set_coefficients(pop, n);
        self.update(at_mean.objective, at_mean.constraint, n);
        pop.iter().map(|f| Key { class: 0, value: self.value(f) }).collect()
    }
}

//! A statistical certificate ([`super::certify`]): how likely a breach is for an arm drawn from the box,
//! not only whether a search found one.
//!
//! N points are drawn i.i.d. from the box's own law (u ~ U[0, 1]^d mapped by the box: scale
//! factors and substeps log-uniform, the rest uniform, the noise seed uniform; the law of the
//! tuner's scenario draws) and simulated as the falsifier simulates a point. With k of them
//! counterexamples (any [`BreachKind`](super::BreachKind)), the breach probability p of an arm
//! drawn from the box is at most the exact one-sided Clopper–Pearson bound p_u(k, N, δ) with
//! confidence 1 − δ: the p at which P(X ≤ k) = δ for X ~ Binomial(N, p). With no failure,
//! p_u = 1 − δ^{1/N}, so N = ⌈ln(1/δ)/ε⌉ draws without a failure give p ≤ ε at confidence 1 − δ
//! ((1 − ε)^N ≤ e^{−εN} ≤ δ): the scenario bound of randomised robust control.
//!
//! What it is not: a proof that no arm of the box breaches (the adversarial search is the tool
//! for that question, and it finds the rare corners that draws miss), nor a statement about
//! arms outside the box or about another law on it. Its confidence is over the draws' seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::evaluate::{Context, PointCell};
use super::subject::Subject;
use super::{Eval, Method};
use crate::error::TunerError;
use crate::evaluator::{Evaluator, evaluate};

/// The settings of a certificate: the breach probability ε to certify, the confidence 1 − δ,
/// the seed of the draws.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CertifySettings {
    /// The breach probability to certify, in (0, 1). Default 5e-3.
    pub epsilon: f64,
    /// One minus the confidence, in (0, 1). Default 1e-6.
    pub delta: f64,
    /// Seed of the draws.
    pub seed: u64,
}

/// ε = 5·10⁻³ and δ = 10⁻⁶: 2,764 draws, so that `tune` certifies its default result in about
/// 16 s here (ε = 10⁻³ would take 13,816 draws, longer than the rest of the default tune).
impl Default for CertifySettings {
    fn default() -> Self {
        Self { epsilon: 5e-3, delta: 1e-6, seed: 0 }
    }
}

/// Most draws one certificate may take (the falsifier's budget bound).
pub const MAX_DRAWS: u64 = super::MAX_BUDGET;

/// Points per batch sent to the evaluator.
const BATCH: usize = 256;

impl CertifySettings {
    /// Check ε, δ and that N fits [`MAX_DRAWS`]; errors name `certify.<field>`.
    pub fn validate(&self) -> Result<(), TunerError> {
        for (name, v) in [("epsilon", self.epsilon), ("delta", self.delta)] {
            if !(v > 0.0 && v < 1.0) {
                return Err(TunerError::invalid(format!("certify.{name}"), v, "in (0, 1)"));
            }
        }
        let n = draws_needed(self.epsilon, self.delta);
        if n > MAX_DRAWS as f64 {
            return Err(TunerError::invalid(
                "certify.epsilon",
                self.epsilon,
                format!("ln(1/δ)/ε ≤ {MAX_DRAWS} draws (here {n:.3e})"),
            ));
        }
        Ok(())
    }

    /// N = ⌈ln(1/δ)/ε⌉.
    pub fn draws(&self) -> u64 {
        draws_needed(self.epsilon, self.delta) as u64
    }
}

fn draws_needed(epsilon: f64, delta: f64) -> f64 {
    ((1.0 / delta).ln() / epsilon).ceil().max(1.0)
}

/// The exact one-sided Clopper–Pearson upper bound on a binomial probability after `failures`
/// in `draws` trials, at confidence 1 − `delta`: the p with P(X ≤ failures) = δ for
/// X ~ Binomial(draws, p). Closed form for no failure (1 − δ^{1/N}); otherwise the bisection of
/// the binomial tail I_{1−p}(N − k, k + 1) (the regularised incomplete beta function, statrs),
/// to the resolution of f64.
pub fn clopper_pearson_upper(failures: u64, draws: u64, delta: f64) -> f64 {
    if failures >= draws {
        return 1.0;
    }
    let n = draws as f64;
    if failures == 0 {
        return -f64::exp_m1(delta.ln() / n);
    }
    let k = failures as f64;
    // P(X ≤ k | p) falls from 1 at p = 0 to 0 at p = 1.
    let tail = |p: f64| statrs::function::beta::beta_reg(n - k, k + 1.0, 1.0 - p);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if tail(mid) > delta { lo = mid } else { hi = mid }
    }
    hi
}

/// The result of [`super::certify`]: the draws, the failures, the bound, and every failing point as a
/// counterexample (worst first, as the falsifier orders them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Certificate<P, M> {
    pub settings: CertifySettings,
    /// N, the points drawn and simulated.
    pub draws: u64,
    /// k, the counterexamples among them.
    pub failures: u64,
    /// The Clopper–Pearson bound p_u(k, N, δ) on the breach probability.
    pub breach_probability_bound: f64,
    /// p_u ≤ ε.
    pub certified: bool,
    /// The lowest robustness among the draws (a counterexample's when there is one).
    pub worst: super::Evaluation<P, M>,
    /// Every failing draw, worst first.
    pub counterexamples: Vec<super::Evaluation<P, M>>,
}

impl<P, M> Certificate<P, M> {
    /// "P(breach) ≤ 1.0e-3 with confidence 1 − 1.0e-6 (13816 draws, 0 failures)".
    pub fn statement(&self) -> String {
        format!(
            "P(breach) ≤ {:.3e} with confidence 1 − {:.1e} ({} draws from the box, {} failures){}",
            self.breach_probability_bound,
            self.settings.delta,
            self.draws,
            self.failures,
            if self.certified {
                format!(": certified at ε = {:.1e}", self.settings.epsilon)
            } else {
                format!(": not certified at ε = {:.1e}", self.settings.epsilon)
            },
        )
    }
}

/// Draw and simulate the certificate's N points around `S`'s `config`, on `evaluator`, in
/// batches; `progress(draws_done)` after each. Bit-identical for a seed on any evaluator.
pub(super) fn certify_subject<S: Subject>(
    config: &S::Config,
    uncertainty: &funnelbot_env::Uncertainty,
    settings: &CertifySettings,
    evaluator: &dyn Evaluator,
    progress: &mut dyn FnMut(u64),
) -> Result<Certificate<S::Point, S::Metrics>, TunerError> {
    settings.validate()?;
    uncertainty.validate("uncertainty")?;
    let ctx = Context::<S>::new(config.clone(), uncertainty.clone())?;
    let n = settings.draws();
    let d = ctx.dimension();
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut failures: Vec<Eval<S>> = Vec::new();
    let mut worst: Option<Eval<S>> = None;
    let mut done = 0u64;
    while done < n {
        let k = (n - done).min(BATCH as u64) as usize;
        let cells: Vec<PointCell> = (0..k)
            .map(|_| PointCell { method: Method::Random, u: (0..d).map(|_| rng.random_range(0.0..1.0)).collect() })
            .collect();
        for e in evaluate(evaluator, &ctx, &cells)? {
            let lower = worst.as_ref().is_none_or(|w| super::search::by_severity(&e, w).is_lt());
            if e.is_counterexample() {
                if lower {
                    worst = Some(e.clone());
                }
                failures.push(e);
            } else if lower {
                worst = Some(e);
            }
        }
        done += k as u64;
        progress(done);
    }
    failures.sort_by(super::search::by_severity);
    let k = failures.len() as u64;
    let bound = clopper_pearson_upper(k, n, settings.delta);
    let worst = worst.ok_or_else(|| TunerError::invalid("certify", 0, "at least one draw"))?;
    Ok(Certificate {
        settings: *settings,
        draws: n,
        failures: k,
        breach_probability_bound: bound,
        certified: bound <= settings.epsilon,
        worst,
        counterexamples: failures,
    })
}

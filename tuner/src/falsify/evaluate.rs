//! One point of the box: its config, its rollout, its kind and its score (the table of the
//! module docs of [`super`]).

use funnelbot_env::uncertainty::Dimension;
use funnelbot_env::{Error as EnvError, FunnelKind, Uncertainty};

use serde::{Deserialize, Serialize};

use super::subject::{Outcome, Subject, TwoLink};
use super::{BreachKind, Eval, Evaluation, Method};
use crate::error::TunerError;
use crate::evaluator::Job;

/// One cell of a falsification: a point `u` of the unit cube, found by `method`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCell {
    pub method: Method,
    pub u: Vec<f64>,
}

impl<S: Subject> Job for Context<S> {
    type Cell = PointCell;
    type Output = Evaluation<S::Point, S::Metrics>;

    fn describe(&self) -> Result<String, TunerError> {
        #[derive(Serialize)]
        struct Description<'a, C> {
            kind: &'static str,
            config: &'a C,
            uncertainty: &'a Uncertainty,
        }
        let d = Description { kind: S::JOB, config: &self.config, uncertainty: &self.uncertainty };
        toml::to_string(&d).map_err(|e| TunerError::serialize("a falsification job", e))
    }

    fn evaluate_many(&self, cells: &[PointCell]) -> Result<Vec<Self::Output>, TunerError> {
        let points: Vec<(Method, &[f64])> = cells.iter().map(|c| (c.method, c.u.as_slice())).collect();
        self.evaluate_points(&points)
    }

    fn check(&self, cell: &PointCell, e: &Self::Output) -> Result<(), String> {
        if e.method != cell.method || e.u != cell.u {
            return Err("it is the evaluation of another point".into());
        }
        // Everything but the rollout follows from the point: its deviation, and the
        // robustness, kind and score from the metrics (bit for bit, as `conclude` makes them).
        if S::point(&self.config, &self.uncertainty, &cell.u).ok().as_ref() != Some(&e.deviation) {
            return Err("its deviation is not the one of its point".into());
        }
        if !S::is_finite(&e.metrics) {
            return Err("its metrics hold a number that is not finite".into());
        }
        let derived = match e.kind {
            Some(BreachKind::RejectedInitial) => {
                let ok = e.metrics == S::Metrics::default()
                    && e.robustness <= 0.0
                    && e.robustness.to_bits() == e.score.to_bits();
                ok.then_some((e.robustness, e.kind, e.score))
            }
            _ => Some(classify(S::outcome(&e.metrics))),
        };
        let same = derived.is_some_and(|(rho, kind, score)| {
            rho.to_bits() == e.robustness.to_bits() && kind == e.kind && score.to_bits() == e.score.to_bits()
        });
        if !same {
            return Err("its robustness, kind or score does not follow from its metrics".into());
        }
        Ok(())
    }
}

/// The name [`Uncertainty::dimensions`] gives the noise seed: not a corner dimension.
pub const SEED_DIMENSION: &str = "seed";

/// What every evaluation of one falsification shares: the base config and the box, around one
/// kind of arm ([`Subject`]; the 2-link arm by default). A [`Job`] whose cells are points of the
/// box ([`PointCell`]).
#[derive(Clone, Debug)]
pub struct Context<S: Subject = TwoLink> {
    config: S::Config,
    uncertainty: Uncertainty,
    dimensions: Vec<Dimension>,
}

impl<S: Subject> Context<S> {
    pub fn new(config: S::Config, uncertainty: Uncertainty) -> Result<Self, TunerError> {
        // A base that does not build is bad input, not a counterexample.
        S::check(&config)?;
        let dimensions = S::dimensions(&config, &uncertainty)?;
        Ok(Self { config, uncertainty, dimensions })
    }

    /// The base config.
    pub fn config(&self) -> &S::Config {
        &self.config
    }

    /// The box.
    pub fn uncertainty(&self) -> &Uncertainty {
        &self.uncertainty
    }

    /// The box's varying dimensions around the base config, in the order of every point.
    pub fn dimensions(&self) -> &[Dimension] {
        &self.dimensions
    }

    /// d, the number of varying dimensions.
    pub fn dimension(&self) -> usize {
        self.dimensions.len()
    }

    pub fn dimension_names(&self) -> Vec<String> {
        self.dimensions.iter().map(|d| d.name.clone()).collect()
    }

    /// Indices of the dimensions a corner sets (all but the noise seed).
    pub fn corner_dimensions(&self) -> Vec<usize> {
        (0..self.dimensions.len()).filter(|&k| self.dimensions[k].name != SEED_DIMENSION).collect()
    }

    /// Simulate points of the unit cube, in order ([`Subject::simulate`]: for the 2-link arm
    /// one batch of the lockstep engine, the same bits as one `simulate` each).
    pub fn evaluate_points(&self, points: &[(Method, &[f64])]) -> Result<Vec<Eval<S>>, TunerError> {
        let mut deviations = Vec::with_capacity(points.len());
        let mut configs = Vec::with_capacity(points.len());
        for (_, u) in points {
            let deviation = S::point(&self.config, &self.uncertainty, u)?;
            configs.push(S::evaluation_config(&self.config, &deviation)?);
            deviations.push(deviation);
        }
        points
            .iter()
            .zip(deviations)
            .zip(S::simulate(configs))
            .map(|(((method, u), deviation), outcome)| conclude::<S>(*method, u, deviation, outcome))
            .collect()
    }
}

/// The evaluation of point `u` from its rollout (or its config's refusal).
fn conclude<S: Subject>(
    method: Method,
    u: &[f64],
    deviation: S::Point,
    outcome: Result<S::Metrics, EnvError>,
) -> Result<Eval<S>, TunerError> {
    let (robustness, kind, metrics, score) = match outcome {
        Ok(metrics) => {
            let (rho, kind, score) = classify(S::outcome(&metrics));
            (rho, kind, metrics, score)
        }
        Err(EnvError::InitialErrorOutsideFunnel { error, bound, .. }) => {
            let margin = margin(error, bound).min(0.0);
            (margin, Some(BreachKind::RejectedInitial), S::Metrics::default(), margin)
        }
        // Any other refusal is the same for every point of a box (a reference change the
        // base cannot take, an invalid combination): bad input, said once.
        Err(e) => return Err(e.into()),
    };
    Ok(Evaluation { method, u: u.to_vec(), deviation, robustness, kind, metrics, score })
}

/// (1 − |e|/F), the relative margin of an error e to its bound F > 0; −1 for a degenerate bound.
fn margin(error: f64, bound: f64) -> f64 {
    let m = 1.0 - error.abs() / bound;
    if bound > 0.0 && m.is_finite() { m } else { -1.0 }
}

/// (ρ, kind, score) of a finished rollout.
fn classify(m: Outcome) -> (f64, Option<BreachKind>, f64) {
    let rho = m.min_margin;
    if m.diverged {
        return (rho, Some(BreachKind::Divergence), rho.min(0.0) - 1.0);
    }
    match m.breach {
        Some(b) => {
            let kind = match b.funnel {
                FunnelKind::Spec => BreachKind::Spec,
                FunnelKind::Controller => BreachKind::ControllerFunnel,
            };
            (rho, Some(kind), rho.min(margin(b.error, b.bound)).min(0.0))
        }
        // The arm at its mechanical stop: the run ends there, with the margin it had; ranked
        // with the breaches (score ≤ 0), above a divergence.
        None if m.joint_limit => (rho, Some(BreachKind::JointLimit), rho.min(0.0)),
        // No breach recorded means the dense margin stayed > 0 on every control interval, so
        // ρ > 0; the test keeps a spec breach a counterexample should that ever not hold.
        None if rho <= 0.0 => (rho, Some(BreachKind::Spec), rho),
        None => (rho, None, rho),
    }
}

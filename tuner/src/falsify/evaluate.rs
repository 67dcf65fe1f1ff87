//! One point of the box: its config, its rollout, its kind and its score (the table of the
//! module docs of [`super`]).

use funnelbot_env::uncertainty::Dimension;
use funnelbot_env::{
    Config, Deviation, Error as EnvError, FunnelKind, Metrics, Resolved, Rollout, Uncertainty, simulate_batch,
};

use serde::{Deserialize, Serialize};

use super::{BreachKind, Evaluation, Method};
use crate::error::TunerError;
use crate::evaluator::Job;

/// One cell of a falsification: a point `u` of the unit cube, found by `method`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCell {
    pub method: Method,
    pub u: Vec<f64>,
}

impl Job for Context {
    type Cell = PointCell;
    type Output = Evaluation;

    fn describe(&self) -> Result<String, TunerError> {
        #[derive(Serialize)]
        struct Description<'a> {
            kind: &'static str,
            config: &'a Config,
            uncertainty: &'a Uncertainty,
        }
        let d = Description { kind: "falsify", config: &self.config, uncertainty: &self.uncertainty };
        toml::to_string(&d).map_err(|e| TunerError::serialize("a falsification job", e))
    }

    fn evaluate_many(&self, cells: &[PointCell]) -> Result<Vec<Evaluation>, TunerError> {
        let points: Vec<(Method, &[f64])> = cells.iter().map(|c| (c.method, c.u.as_slice())).collect();
        self.evaluate_points(&points)
    }

    fn check(&self, cell: &PointCell, e: &Evaluation) -> Result<(), String> {
        if e.method != cell.method || e.u != cell.u {
            return Err("it is the evaluation of another point".into());
        }
        // Everything but the rollout follows from the point: its deviation, and the
        // robustness, kind and score from the metrics (bit for bit, as `conclude` makes them).
        if self.uncertainty.at(&cell.u).ok().as_ref() != Some(&e.deviation) {
            return Err("its deviation is not the one of its point".into());
        }
        if !e.metrics.is_finite() {
            return Err("its metrics hold a number that is not finite".into());
        }
        let derived = match e.kind {
            Some(BreachKind::RejectedInitial) => {
                let ok = e.metrics == Metrics::default()
                    && e.robustness <= 0.0
                    && e.robustness.to_bits() == e.score.to_bits();
                ok.then_some((e.robustness, e.kind, e.score))
            }
            _ => Some(classify(&e.metrics)),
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

/// What every evaluation of one falsification shares: the base config and the box. A [`Job`]
/// whose cells are points of the box ([`PointCell`]).
#[derive(Clone, Debug)]
pub struct Context {
    config: Config,
    uncertainty: Uncertainty,
    dimensions: Vec<Dimension>,
}

impl Context {
    pub fn new(config: Config, uncertainty: Uncertainty) -> Result<Self, TunerError> {
        // A base that does not resolve is bad input, not a counterexample.
        Resolved::new(evaluation_config(&config, &Deviation::none())?)?;
        let dimensions = uncertainty.dimensions();
        Ok(Self { config, uncertainty, dimensions })
    }

    /// The base config.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The box.
    pub fn uncertainty(&self) -> &Uncertainty {
        &self.uncertainty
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

    /// Simulate points of the unit cube, in order: their rollouts in one batch of the lockstep
    /// engine ([`simulate_batch`], the same bits as one `simulate` each).
    pub fn evaluate_points(&self, points: &[(Method, &[f64])]) -> Result<Vec<Evaluation>, TunerError> {
        let mut deviations = Vec::with_capacity(points.len());
        let mut configs = Vec::with_capacity(points.len());
        // Per point: its config's index in `configs`, or why it did not resolve.
        let mut slots = Vec::with_capacity(points.len());
        for (_, u) in points {
            let deviation = self.uncertainty.at(u)?;
            match Resolved::new(evaluation_config(&self.config, &deviation)?) {
                Ok(c) => {
                    slots.push(Ok(configs.len()));
                    configs.push(c);
                }
                Err(e) => slots.push(Err(e)),
            }
            deviations.push(deviation);
        }
        let mut runs: Vec<Option<Result<Rollout, EnvError>>> = simulate_batch(&configs).into_iter().map(Some).collect();
        points
            .iter()
            .zip(deviations)
            .zip(slots)
            .map(|(((method, u), deviation), slot)| {
                let outcome = slot.and_then(|k| runs[k].take().expect("each run used once"));
                conclude(*method, u, deviation, outcome)
            })
            .collect()
    }
}

/// The evaluation of point `u` from its rollout (or its config's refusal).
fn conclude(
    method: Method,
    u: &[f64],
    deviation: Deviation,
    outcome: Result<Rollout, EnvError>,
) -> Result<Evaluation, TunerError> {
    let (robustness, kind, metrics, score) = match outcome {
        Ok(run) => {
            let (rho, kind, score) = classify(&run.metrics);
            (rho, kind, run.metrics, score)
        }
        Err(EnvError::InitialErrorOutsideFunnel { error, bound, .. }) => {
            let margin = margin(error, bound).min(0.0);
            (margin, Some(BreachKind::RejectedInitial), Metrics::default(), margin)
        }
        // Any other refusal is the same for every point of a box (a reference change the
        // base cannot take, an invalid combination): bad input, said once.
        Err(e) => return Err(e.into()),
    };
    Ok(Evaluation { method, u: u.to_vec(), deviation, robustness, kind, metrics, score })
}

/// The config a point is simulated with: the deviation applied, stop at the first breach, no
/// trajectory; substeps and `sim.violation_margin` are the base config's (or the deviation's).
pub(super) fn evaluation_config(config: &Config, deviation: &Deviation) -> Result<Config, TunerError> {
    let mut cfg = config.clone();
    deviation.apply(&mut cfg)?;
    cfg.sim.stop_on_breach = true;
    cfg.sim.log_period = 0.0;
    Ok(cfg)
}

/// (1 − |e|/F), the relative margin of an error e to its bound F > 0; −1 for a degenerate bound.
fn margin(error: f64, bound: f64) -> f64 {
    let m = 1.0 - error.abs() / bound;
    if bound > 0.0 && m.is_finite() { m } else { -1.0 }
}

/// (ρ, kind, score) of a finished rollout.
fn classify(m: &Metrics) -> (f64, Option<BreachKind>, f64) {
    let rho = m.min_margin[0].min(m.min_margin[1]);
    if m.divergence.is_some() {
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
        // No breach recorded means |e| < F at every sample, so ρ > 0; the test keeps a spec
        // breach a counterexample should that ever not hold.
        None if rho <= 0.0 => (rho, Some(BreachKind::Spec), rho),
        None => (rho, None, rho),
    }
}

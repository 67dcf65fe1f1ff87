//! A tuning problem: a controller family, the parameters searched (with bounds), the spec
//! funnel the error must never leave, a scenario set, the objective and the constraint.
//!
//! Parameters are config paths (`controller.c[1]`, `controller.funnel.rho_inf[2]`, ...) so any
//! numeric field of the simulation config can be searched. CMA-ES works in a box [0, 10]^n:
//! coordinate x maps to lo·(hi/lo)^{x/10} for a log-scaled parameter, lo + (hi − lo)·x/10 otherwise.
//!
//! For PCC with `search.funnel = "searched"` the controller's own funnel F_c is searched inside
//! the spec funnel F_s (fixed: the requirement; by default F_c = F_s and only the gains are searched). With ρ0,c ≤ ρ0,s, ρ∞,c ≤ ρ∞,s and a_c ≥ a_s, F_c(t) ≤ F_s(t) for all t ≥ 0
//! (F is a convex combination of ρ0 and ρ∞ with weight e^{−at}), so the default bounds cannot
//! leave the spec; user bounds are checked analytically ([`funnelbot_env::funnel::Envelope::inside`])
//! and a candidate outside the spec is infeasible.

use argmin::core::{CostFunction, Error as ArgminError};
use funnelbot_env::config::path;
use funnelbot_env::{Deviation, Metrics, Uncertainty};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::error::TunerError;
use crate::evaluator::{Evaluator, Job, Local, evaluate};
use crate::falsify::TwoLink;
use crate::tune_config::{Objective, TuneConfig};
use funnelbot_cmaes::Fitness;

mod tunable;

pub use tunable::{Tunable, TuneMetrics};

/// A controller funnel must admit this multiple of the largest initial error of the uncertainty
/// set: room for the encoder's quantisation and noise on the first measurement (the measured
/// error, not the true one, must be inside the PCC's funnel). The default search box starts
/// ρ0 at the same multiple.
pub const INITIAL_ERROR_ROOM: f64 = 1.1;

/// One scenario: a named point of the uncertainty box (for the 2-link arm by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scenario<P = Deviation> {
    pub name: String,
    #[serde(flatten)]
    pub deviation: P,
}

impl Scenario {
    /// The unperturbed base config, started at `initial_error`.
    pub fn nominal(initial_error: [f64; 2]) -> Self {
        Self {
            name: "nominal".into(),
            deviation: Deviation { initial_error: Some(initial_error), ..Deviation::none() },
        }
    }
}

/// Draw a scenario set around `base`: the nominal scenario (the base's own initial error) and
/// `count` seeded draws from the box.
pub fn draw_scenarios<S: Tunable>(
    base: &S::Config,
    uncertainty: &Uncertainty,
    count: usize,
    seed: u64,
    prefix: &str,
) -> Vec<Scenario<S::Point>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let nominal = Scenario { name: "nominal".into(), deviation: S::nominal(base, &S::initial_error(base)) };
    let mut out = vec![nominal];
    out.extend(
        (0..count)
            .map(|k| Scenario { name: format!("{prefix}{}", k + 1), deviation: S::draw(base, uncertainty, &mut rng) }),
    );
    out
}

/// What one candidate did on one scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult<M = Metrics> {
    pub scenario: String,
    pub metrics: M,
    /// No breach, no divergence and |e|/F < 1 − m throughout.
    pub feasible: bool,
}

/// The assembled problem: what CMA-ES minimises, on the 2-link arm ([`TwoLink`], the default)
/// or any serial arm ([`crate::falsify::AnyArm`]).
#[derive(Clone, Debug)]
pub struct Problem<S: Tunable = TwoLink> {
    pub config: TuneConfig,
    pub params: Vec<crate::tune_config::Param>,
    /// Unresolved base table (with the PCC's own funnel made explicit), params applied on top.
    base: Table,
    /// The base config's controller: the paper's gains.
    pub paper: S::Config,
    /// The training scenarios: nominal, drawn, then the counterexamples of earlier rounds.
    pub scenarios: Vec<Scenario<S::Point>>,
    /// How many of `scenarios` the objective averages over: the nominal and drawn ones. The
    /// counterexamples constrain (the candidate must not breach on them) but do not weigh the
    /// torque: they are worst cases, not typical operation, and with them in the average each
    /// round's objective would measure another mix and the rounds' torques would not compare.
    pub objective_scenarios: usize,
    pub held_out: Vec<Scenario<S::Point>>,
}

impl<S: Tunable> Problem<S> {
    pub fn new(config: TuneConfig) -> Result<Self, TunerError> {
        config.validate()?;
        let c = &config;
        let base_name = c.base_label();
        let (mut base, paper) = S::base(c)?;
        check_rollout_steps::<S>(c, &paper)?;
        if S::controller_name(&paper) != c.controller.name() {
            return Err(TunerError::invalid(
                "controller",
                format!("\"{}\"", c.controller.name()),
                format!("\"{}\", the controller.kind of base `{base_name}`", S::controller_name(&paper)),
            ));
        }
        check_box_corners::<S>(c, &paper, &base_name)?;
        let counterexamples = stored_counterexamples::<S>(c, &paper, &base_name)?;
        S::explicit_funnel(&mut base, &paper)?;
        // Metrics only, with the constraint margin in the graded violation.
        path::set(&mut base, "sim.log_period", Value::Float(0.0))?;
        path::set(&mut base, "sim.violation_margin", Value::Float(c.margin))?;
        path::set(&mut base, "sim.stop_on_breach", Value::Boolean(true))?;
        let sc = &c.scenarios;
        // The box must fit the base: e.g. a circle reference takes one amplitude and frequency
        // factor for both joints. A probe point with a different coordinate in every dimension
        // (so the joints differ wherever the box lets them) finds such a misfit before any run.
        let d = S::dimensions(&paper, &sc.uncertainty)?.len();
        let probe: Vec<f64> = (0..d).map(|k| (k + 1) as f64 / (d + 1) as f64).collect();
        let point = S::point(&paper, &sc.uncertainty, &probe)?;
        S::evaluation_config(&paper, &point).map_err(|e| match e {
            TunerError::Config(funnelbot_env::Error::InvalidField { field, value, expected }) => {
                TunerError::invalid(format!("scenarios.{field}"), value, format!("{expected} (base `{base_name}`)"))
            }
            other => other,
        })?;
        let params = if c.search.params.is_empty() {
            S::default_params(c.controller, &paper, sc, c.search.funnel)?
        } else {
            c.search.params.clone()
        };
        for p in &params {
            let mut probe = base.clone();
            path::set(&mut probe, &p.path, Value::Float(p.lo))?;
        }
        if let Some(x0) = c.search.x0.as_ref().filter(|x0| x0.len() != params.len()) {
            return Err(TunerError::invalid(
                "search.x0",
                format!("{} coordinates", x0.len()),
                format!("one per search parameter ({})", params.len()),
            ));
        }
        let lambda = c.search.population.unwrap_or_else(|| funnelbot_cmaes::default_population_size(params.len(), 4));
        let largest = (lambda as u64).saturating_mul(1 << c.search.restarts);
        let limit = c.limits.population as u64;
        if largest > limit {
            return Err(TunerError::invalid(
                "search.restarts",
                c.search.restarts,
                format!(
                    "λ·2^restarts ≤ {limit} (λ = {lambda}: {largest}; `limits.population`, raise it in the [limits] table if so large a population is meant)"
                ),
            ));
        }
        let mut scenarios = draw_scenarios::<S>(&paper, &sc.uncertainty, sc.count, sc.seed, "train-");
        let objective_scenarios = scenarios.len();
        scenarios.extend(counterexamples);
        let mut held_out =
            draw_scenarios::<S>(&paper, &sc.uncertainty, c.validation.count, c.validation.seed, "held-out-");
        for s in &mut held_out {
            S::with_substeps(&mut s.deviation, c.validation.substeps);
        }
        let problem = Self { config, params, base, paper, scenarios, objective_scenarios, held_out };
        // The infeasible-spec check: the paper's own controller at the nominal point must be valid.
        problem.candidate_config(&problem.paper_point())?;
        Ok(problem)
    }

    /// The paper's gains in box coordinates (clamped into the box).
    pub fn paper_point(&self) -> Vec<f64> {
        let table = Table::try_from(&self.paper).unwrap_or_default();
        self.params.iter().map(|p| path::get(&table, &p.path).map_or(5.0, |v| p.encode(v))).collect()
    }

    /// Physical parameter values of a box point.
    pub fn decode(&self, x: &[f64]) -> Vec<f64> {
        self.params.iter().zip(x).map(|(p, &x)| p.decode(x)).collect()
    }

    /// The simulation config of a candidate (no scenario applied).
    pub fn candidate_config(&self, x: &[f64]) -> Result<S::Config, TunerError> {
        let mut t = self.base.clone();
        for (p, v) in self.params.iter().zip(self.decode(x)) {
            path::set(&mut t, &p.path, Value::Float(v))?;
        }
        let cfg = S::from_table(t)?;
        S::check_inside_spec(&cfg, &self.paper)?;
        // The controller must admit every initial error the uncertainty set allows: a constraint
        // of the search, not a rejection at `simulate` time. The PCC's own funnel needs
        // INITIAL_ERROR_ROOM (it sees the measured error); the spec funnel the true error.
        let e = self.max_initial_error();
        let room = if S::controller_name(&cfg) == "pcc" { INITIAL_ERROR_ROOM } else { 1.0 };
        let admissible = S::admissible_initial_error(&cfg);
        if let Some(j) = (0..e.len()).find(|&j| !(admissible[j][0] < -room * e[j] && room * e[j] < admissible[j][1])) {
            return Err(TunerError::invalid(
                format!("controller.funnel (joint {})", j + 1),
                format!("admissible initial errors ({:.4}, {:.4}) rad", admissible[j][0], admissible[j][1]),
                format!(
                    "a funnel admitting every initial error of the uncertainty set: |e(0)| ≤ {:.4} rad, with room \
                     ×{room} for the first measurement",
                    e[j]
                ),
            ));
        }
        Ok(cfg)
    }

    /// Largest |initial error| per joint over the scenarios: the box's `initial_error` and the
    /// base config's own (the nominal scenario's) initial error.
    pub fn max_initial_error(&self) -> Vec<f64> {
        let e = self.config.scenarios.uncertainty.initial_error;
        S::initial_error(&self.paper).iter().map(|e0| e.max(e0.abs())).collect()
    }

    /// Run configs on scenarios (metrics only), in order ([`crate::falsify::Subject::simulate`]:
    /// for the 2-link arm one batch of the lockstep engine, the same bits as one `simulate` each).
    pub fn run_scenarios(&self, runs: &[(&S::Config, &Scenario<S::Point>)]) -> Vec<ScenarioResult<S::Metrics>> {
        let mut configs = Vec::with_capacity(runs.len());
        // Per run: its index in `configs`, or why its scenario does not apply.
        let slots: Vec<Result<usize, String>> = runs
            .iter()
            .map(|(cfg, s)| {
                let c = S::apply(cfg, &s.deviation).map_err(|e| e.to_string())?;
                configs.push(c);
                Ok(configs.len() - 1)
            })
            .collect();
        let mut rollouts: Vec<Option<_>> = S::simulate(configs).into_iter().map(Some).collect();
        runs.iter()
            .zip(slots)
            .map(|((_, s), slot)| {
                let outcome = slot.and_then(|k| rollouts[k].take().expect("used once").map_err(|e| e.to_string()));
                self.scenario_result(s, outcome)
            })
            .collect()
    }

    fn scenario_result(
        &self,
        s: &Scenario<S::Point>,
        outcome: Result<S::Metrics, String>,
    ) -> ScenarioResult<S::Metrics> {
        match outcome {
            Ok(metrics) => {
                let feasible = self.feasible(&metrics);
                ScenarioResult { scenario: s.name.clone(), metrics, feasible }
            }
            // A scenario the config rejects (e.g. initial error outside a searched funnel, or a
            // reference change the base cannot take) counts as an immediate breach.
            Err(reason) => {
                ScenarioResult { scenario: s.name.clone(), metrics: S::Metrics::refused(reason), feasible: false }
            }
        }
    }

    fn feasible(&self, m: &S::Metrics) -> bool {
        m.completed()
            && m.breach().is_none()
            && m.divergence().is_none()
            && m.max_error_ratio().iter().all(|r| *r < 1.0 - self.config.margin)
    }

    /// Fitness of a candidate over the training scenarios, its rollouts on this machine.
    pub fn fitness(&self, x: &[f64]) -> Fitness {
        // Local evaluation of valid candidates' cells cannot fail; were it to, rank it last.
        self.fitness_batch(&[x], &Local).ok().and_then(|mut f| f.pop()).unwrap_or_else(ranked_last)
    }

    /// Fitness of candidates over the training scenarios: every (candidate, scenario) rollout
    /// in one batch of the evaluator, reduced per candidate in scenario order.
    pub fn fitness_batch(&self, xs: &[&[f64]], evaluator: &dyn Evaluator) -> Result<Vec<Fitness>, TunerError> {
        // Outside the spec funnel or an invalid combination: infeasible, ranked last, no rollout
        // (and no chunk of the results below).
        let valid: Vec<bool> = xs.iter().map(|x| self.candidate_config(x).is_ok()).collect();
        let n = self.scenarios.len();
        let cells: Vec<ScenarioCell> = xs
            .iter()
            .zip(&valid)
            .filter(|(_, ok)| **ok)
            .flat_map(|(x, _)| {
                (0..n).map(|index| ScenarioCell { gains: Gains::Point(x.to_vec()), set: ScenarioSet::Training, index })
            })
            .collect();
        let runs = evaluate(evaluator, self, &cells)?;
        // n ≥ 1: the training set always holds the nominal scenario.
        let mut chunks = runs.chunks(n.max(1));
        Ok(valid
            .iter()
            .map(|&ok| match ok.then(|| chunks.next()).flatten() {
                Some(runs) => fitness_of(runs, self.objective_scenarios, self.config.objective, self.config.margin),
                None => ranked_last(),
            })
            .collect())
    }

    /// The scenarios of a set.
    pub fn set(&self, set: ScenarioSet) -> &[Scenario<S::Point>] {
        match set {
            ScenarioSet::Training => &self.scenarios,
            ScenarioSet::HeldOut => &self.held_out,
        }
    }
}

/// The fitness of a candidate that cannot run (outside the spec funnel, an invalid combination).
fn ranked_last() -> Fitness {
    Fitness::new(f64::INFINITY, 1e6, 1e6)
}

/// Deb-compatible fitness: objective over the first `objective_runs` rollouts, violation over all
/// = Σ (graded funnel violation + the fraction of the run lost to a stop), +∞ for divergence;
/// g = max ratio − (1 − m) over all.
pub fn fitness_of<M: TuneMetrics + Clone>(
    runs: &[ScenarioResult<M>],
    objective_runs: usize,
    objective: Objective,
    margin: f64,
) -> Fitness {
    let mut violation = 0.0;
    let mut g = f64::NEG_INFINITY;
    let metrics: Vec<&M> = runs.iter().take(objective_runs).map(|r| &r.metrics).collect();
    for r in runs {
        let m = &r.metrics;
        if m.divergence().is_some() {
            return Fitness::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        }
        let lost = if m.completed() { 0.0 } else { 1.0 };
        violation += m.violation() + lost;
        g = g.max(largest(m.max_error_ratio()) - (1.0 - margin));
        if !r.feasible && m.violation() + lost <= 0.0 {
            // Breach recorded exactly at the threshold: keep it infeasible.
            violation += f64::MIN_POSITIVE;
        }
    }
    Fitness::new(objective_of(objective, &metrics), violation, g)
}

/// The objective over a set of completed rollouts.
pub fn objective_of<M: TuneMetrics>(objective: Objective, runs: &[&M]) -> f64 {
    let n = runs.len().max(1) as f64;
    match objective {
        Objective::RmsTorque => {
            (runs.iter().map(|m| m.torque_sq_integral() / m.duration().max(f64::MIN_POSITIVE)).sum::<f64>() / n).sqrt()
        }
        Objective::PeakTorque => runs.iter().map(|m| largest(m.peak_torque())).fold(0.0, f64::max),
        Objective::TorqueSqIntegral => runs.iter().map(|m| m.torque_sq_integral()).sum::<f64>() / n,
        Objective::ElectricalEnergy => runs.iter().map(|m| m.electrical_energy()).sum::<f64>() / n,
    }
}

/// The largest of per-joint values (`f64::max` joint by joint, as `a.max(b)` for two joints).
pub fn largest(v: &[f64]) -> f64 {
    v.iter().copied().reduce(f64::max).unwrap_or(f64::NEG_INFINITY)
}

impl<S: Tunable> CostFunction for Problem<S> {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Self::Param) -> Result<Self::Output, ArgminError> {
        Ok(self.fitness(x))
    }
}

/// One rollout's RK4 steps (duration / sample period × the most substeps any scenario uses)
/// within `limits.rollout_steps`.
fn check_rollout_steps<S: Tunable>(c: &TuneConfig, paper: &S::Config) -> Result<(), TunerError> {
    let (duration, sample_period, base_substeps) = S::timing(paper);
    let substeps = [base_substeps, c.validation.substeps, c.scenarios.uncertainty.substeps.map_or(1, |s| s[1])]
        .into_iter()
        .max()
        .unwrap_or(1);
    let steps = (duration / sample_period).ceil() * substeps as f64;
    let limit = c.limits.rollout_steps;
    if steps <= limit as f64 {
        return Ok(());
    }
    Err(TunerError::invalid(
        "sim.duration",
        duration,
        format!(
            "at most {limit} RK4 steps per rollout (sim.duration / sim.sample_period × {substeps} substeps = {steps:.3e}; `limits.rollout_steps`, raise it in the [limits] table if so long a run is meant)"
        ),
    ))
}

/// Every scenario the box can draw must be a valid config of the base: checked at the box's
/// two corners (every range at its low end, every range at its high end; initial errors −e and
/// +e), with the training and with the validation substeps, so that an initial error outside
/// the spec funnel or a perturbation the plant refuses is an input error now rather than a
/// per-scenario failure after the whole run. Each check the config makes is monotone in
/// these ranges, so the corners stand for the box.
fn check_box_corners<S: Tunable>(c: &TuneConfig, paper: &S::Config, base_name: &str) -> Result<(), TunerError> {
    let u = &c.scenarios.uncertainty;
    let n = S::dimensions(paper, u)?.len();
    for (corner, at) in [("low", 0.0), ("high", 1.0)] {
        let corner_point = S::point(paper, u, &vec![at; n])?;
        let mut validation = corner_point.clone();
        S::with_substeps(&mut validation, c.validation.substeps);
        for point in [corner_point, validation] {
            if let Err(e) = S::runs(paper, &point) {
                return Err(TunerError::invalid(
                    "scenarios",
                    format!("the box's {corner} corner on base `{base_name}`"),
                    format!("every scenario a valid config of the base; there: {e}"),
                ));
            }
        }
    }
    Ok(())
}

/// The `[[counterexamples]]` entries as scenarios, each a valid config of the base (applied,
/// resolved, with finite dynamics): one that is not would make every candidate infeasible and
/// be found only after the whole run, as "no feasible point".
fn stored_counterexamples<S: Tunable>(
    c: &TuneConfig,
    paper: &S::Config,
    base_name: &str,
) -> Result<Vec<Scenario<S::Point>>, TunerError> {
    let mut out = Vec::with_capacity(c.counterexamples.len());
    for (k, cx) in c.counterexamples.iter().enumerate() {
        let point = S::stored(cx, k + 1)?;
        if let Err(e) = S::runs(paper, &point) {
            return Err(TunerError::invalid(
                format!("counterexamples[{}]", k + 1),
                format!("`{}` on base `{base_name}`", cx.name),
                format!("a deviation that makes a valid config of the base; there: {e}"),
            ));
        }
        out.push(Scenario { name: cx.name.clone(), deviation: point });
    }
    Ok(out)
}

/// Which gains a [`ScenarioCell`] runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "x", rename_all = "snake_case", deny_unknown_fields)]
pub enum Gains {
    /// The base config's own gains.
    Paper,
    /// A point of the search box [0, 10]ⁿ.
    Point(Vec<f64>),
}

/// Which scenario set a [`ScenarioCell`] indexes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioSet {
    Training,
    HeldOut,
}

/// One cell of a tuning problem: `gains` on scenario `index` of a set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioCell {
    pub gains: Gains,
    pub set: ScenarioSet,
    pub index: usize,
}

impl<S: Tunable> Job for Problem<S> {
    type Cell = ScenarioCell;
    type Output = ScenarioResult<S::Metrics>;

    fn describe(&self) -> Result<String, TunerError> {
        #[derive(Serialize)]
        struct Description<'a> {
            kind: &'static str,
            config: &'a TuneConfig,
        }
        toml::to_string(&Description { kind: S::TUNE_JOB, config: &self.config })
            .map_err(|e| TunerError::serialize("a tuning job", e))
    }

    fn evaluate_many(&self, cells: &[ScenarioCell]) -> Result<Vec<Self::Output>, TunerError> {
        let runs = cells.iter().map(|cell| self.cell_run(cell)).collect::<Result<Vec<_>, _>>()?;
        let runs: Vec<(&S::Config, &Scenario<S::Point>)> = runs.iter().map(|(c, s)| (c, *s)).collect();
        Ok(self.run_scenarios(&runs))
    }

    fn check(&self, cell: &ScenarioCell, r: &Self::Output) -> Result<(), String> {
        if self.set(cell.set).get(cell.index).is_none_or(|sc| sc.name != r.scenario) {
            return Err(format!("it is the result of scenario `{}`", r.scenario));
        }
        if !r.metrics.is_finite() {
            return Err("its metrics hold a number that is not finite".into());
        }
        // Feasibility is a function of the metrics: a result that claims otherwise is forged or
        // corrupt (a feasible one with a breach, say).
        if r.feasible != self.feasible(&r.metrics) {
            return Err(format!("`feasible` = {} does not follow from its metrics", r.feasible));
        }
        Ok(())
    }
}

impl<S: Tunable> Problem<S> {
    /// The candidate config and scenario a cell runs.
    fn cell_run(&self, cell: &ScenarioCell) -> Result<(S::Config, &Scenario<S::Point>), TunerError> {
        let ScenarioCell { gains, set, index } = cell;
        let scenarios = self.set(*set);
        let scenario = scenarios.get(*index).ok_or_else(|| {
            TunerError::invalid("cell.index", index, format!("0..{} (the {set:?} scenarios)", scenarios.len()))
        })?;
        let cfg = match gains {
            Gains::Paper => self.paper.clone(),
            Gains::Point(x) => {
                if x.len() != self.params.len() || !x.iter().all(|v| (0.0..=10.0).contains(v)) {
                    return Err(TunerError::invalid(
                        "cell.gains",
                        format!("{x:?}"),
                        format!("{} coordinates in [0, 10], one per search parameter", self.params.len()),
                    ));
                }
                self.candidate_config(x)?
            }
        };
        Ok((cfg, scenario))
    }
}

#[cfg(test)]
mod tests {
    // Applied deviations are compared bit for bit.
    #![allow(clippy::float_cmp)]
    use super::*;
    use funnelbot_env::step::{ActionMode, RewardWeights, StepSpec, Stepper};
    use funnelbot_env::{Resolved, Uncertainty};

    /// A training scenario and a Python episode with the same deviation run the same plant,
    /// sensor, disturbance, initial state, seed and substeps.
    #[test]
    fn a_deviation_applies_the_same_through_the_tuner_and_the_stepper() {
        let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
        let scenario = &problem.held_out[3];
        assert!(scenario.deviation.encoder_noise.is_some() && scenario.deviation.substeps.is_some());
        let mut tuned = problem.paper.clone();
        scenario.deviation.apply(&mut tuned).unwrap();
        let tuned = Resolved::new(tuned).unwrap();
        let spec = StepSpec {
            mode: ActionMode::Residual,
            agent_period: 0.01,
            episode_duration: 1.0,
            torque_scale: [1.0; 2],
            c_bounds: None,
            k_bounds: None,
            weights: RewardWeights { track: 1.0, torque: 0.0, rate: 0.0, breach: 0.0 },
        };
        let stepper = Stepper::new(&Resolved::new(problem.paper.clone()).unwrap(), spec).unwrap();
        let episode = stepper.episode_config(&scenario.deviation).unwrap();
        assert_eq!(tuned.plant, episode.plant);
        assert_eq!(tuned.sensor, episode.sensor);
        assert_eq!(tuned.disturbance, episode.disturbance);
        assert_eq!(tuned.initial, episode.initial);
        assert_eq!((tuned.sim.seed, tuned.sim.substeps), (episode.sim.seed, episode.sim.substeps));
        assert_ne!(tuned.plant, problem.paper.plant, "the scenario perturbs the plant");
    }

    /// An arm base: the default search space is the family's gains of every joint, the
    /// scenarios are n-joint points drawn with the box's law (draw for draw), the paper's point
    /// decodes to the preset's gains, and the 2-link problem refuses the arm preset.
    #[test]
    fn an_arm_problem_searches_every_joints_gains_on_n_joint_scenarios() {
        use crate::falsify::AnyArm;
        let config = TuneConfig {
            base: Some("puma560-pcc".into()),
            set: vec!["sim.duration=0.2".into()],
            ..TuneConfig::default()
        };
        let p = Problem::<AnyArm>::new(config.clone()).unwrap();
        let paths: Vec<&str> = p.params.iter().map(|q| q.path.as_str()).collect();
        assert_eq!(paths.len(), 12);
        assert_eq!((paths[0], paths[11]), ("controller.c[1]", "controller.k[6]"));
        let mut rng = ChaCha8Rng::seed_from_u64(p.config.scenarios.seed);
        for s in &p.scenarios[1..] {
            assert_eq!(s.deviation, p.config.scenarios.uncertainty.draw_arm(6, &mut rng));
        }
        assert_eq!(p.scenarios[0].deviation.initial_error, Some(vec![0.05, -0.05, 0.05, -0.05, 0.05, -0.05]));
        assert!(p.held_out.iter().all(|s| s.deviation.substeps == Some(p.config.validation.substeps)));
        for (q, v) in p.params.iter().zip(p.decode(&p.paper_point())) {
            let preset = if q.path.starts_with("controller.c") { 5.0 } else { 50.0 };
            assert!((v / preset - 1.0).abs() < 1e-12, "{}: {v}", q.path);
        }
        p.candidate_config(&p.paper_point()).unwrap();
        let e = Problem::<TwoLink>::new(config).unwrap_err().to_string();
        assert!(e.contains("base") && e.contains("puma560-pcc"), "{e}");
    }

    /// `[bound]`, the benchmark table's old name, is refused naming `[benchmark]`; an unknown key
    /// names the file.
    #[test]
    fn the_old_bound_table_is_refused_naming_benchmark() {
        let path = std::path::Path::new("tune.toml");
        let new = TuneConfig::from_toml("[benchmark]\nenabled = false\ndt = 0.02\n", path).unwrap();
        assert!(!new.benchmark.enabled);
        for text in ["[bound]\nenabled = false\n", "[bound]\nenabled = false\n[benchmark]\nenabled = true\n"] {
            let e = TuneConfig::from_toml(text, path).unwrap_err();
            assert!(e.to_string().contains("`bound`") && e.to_string().contains("[benchmark]"), "{e}");
            assert_eq!(e.exit_code(), 2);
        }
        let e = TuneConfig::from_toml("[benchmark]\nenable = false\n", path).unwrap_err();
        assert!(e.to_string().contains("tune.toml") && e.to_string().contains("enable"), "{e}");
    }

    /// The `[scenarios]` keys of tune.toml still read, unknown ones are refused.
    #[test]
    fn scenario_table_keys() {
        let t: TuneConfig =
            toml::from_str("[scenarios]\ncount = 2\npayload = [0.0, 0.5]\nencoder_noise = [0.0, 0.0]\n").unwrap();
        assert_eq!((t.scenarios.count, t.scenarios.uncertainty.payload), (2, [0.0, 0.5]));
        assert_eq!(t.scenarios.uncertainty.friction_scale, Uncertainty::default().friction_scale);
        let e = toml::from_str::<TuneConfig>("[scenarios]\npayloads = [0.0, 0.5]\n").unwrap_err();
        assert!(e.to_string().contains("payloads"), "{e}");
    }
}

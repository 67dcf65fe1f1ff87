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
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::funnel::FunnelConfig;
use funnelbot_env::{
    Config, Deviation, Error as EnvError, Layers, Metrics, Resolved, Rollout, Uncertainty, simulate_batch,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::error::TunerError;
use crate::evaluator::{Evaluator, Job, Local, evaluate};
use crate::tune_config::{Family, FunnelSearch, Objective, Param, ScenarioConfig, TuneConfig};
use funnelbot_cmaes::Fitness;

/// A controller funnel must admit this multiple of the largest initial error of the uncertainty
/// set: room for the encoder's quantisation and noise on the first measurement (the measured
/// error, not the true one, must be inside the PCC's funnel). The default search box starts
/// ρ0 at the same multiple.
pub const INITIAL_ERROR_ROOM: f64 = 1.1;

/// The open interval (lo, hi) of initial errors e(0) a config admits, per joint: inside the spec
/// funnel at t = 0 and, for PCC, inside its own funnel (where the error variable is defined).
pub fn admissible_initial_error(cfg: &Config) -> [[f64; 2]; 2] {
    let spec = cfg.funnel.joints();
    let own = match &cfg.controller {
        ControllerConfig::Pcc { funnel: Some(f), .. } => Some(f.joints()),
        _ => None,
    };
    std::array::from_fn(|j| {
        let (p, n) = spec[j].sides(0.0);
        let (cp, cn) = own.map_or((p, n), |f| f[j].sides(0.0));
        [-n.min(cn), p.min(cp)]
    })
}

/// One scenario: a named point of the uncertainty box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub name: String,
    #[serde(flatten)]
    pub deviation: Deviation,
}

impl Scenario {
    /// The unperturbed base config, started at `initial_error`.
    pub fn nominal(initial_error: [f64; 2]) -> Self {
        Self {
            name: "nominal".into(),
            deviation: Deviation { initial_error: Some(initial_error), ..Deviation::none() },
        }
    }

    /// Apply to a config ([`Deviation::apply`]).
    pub fn apply(&self, cfg: &mut Config) -> Result<(), funnelbot_env::Error> {
        self.deviation.apply(cfg)
    }
}

/// Draw a scenario set: the nominal scenario and `count` seeded draws from the box.
pub fn draw_scenarios(
    uncertainty: &Uncertainty,
    count: usize,
    seed: u64,
    nominal_error: [f64; 2],
    prefix: &str,
) -> Vec<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = vec![Scenario::nominal(nominal_error)];
    out.extend(
        (0..count).map(|k| Scenario { name: format!("{prefix}{}", k + 1), deviation: uncertainty.draw(&mut rng) }),
    );
    out
}

/// What one candidate did on one scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    pub scenario: String,
    pub metrics: Metrics,
    /// No breach, no divergence and |e|/F < 1 − m throughout.
    pub feasible: bool,
}

/// The assembled problem: what CMA-ES minimises.
#[derive(Clone, Debug)]
pub struct Problem {
    pub config: TuneConfig,
    pub params: Vec<Param>,
    /// Unresolved base table (with the PCC's own funnel made explicit), params applied on top.
    base: Table,
    /// The base config's controller: the paper's gains.
    pub paper: Config,
    /// The training scenarios: nominal, drawn, then the counterexamples of earlier rounds.
    pub scenarios: Vec<Scenario>,
    /// How many of `scenarios` the objective averages over: the nominal and drawn ones. The
    /// counterexamples constrain (the candidate must not breach on them) but do not weigh the
    /// torque: they are worst cases, not typical operation, and with them in the average each
    /// round's objective would measure another mix and the rounds' torques would not compare.
    pub objective_scenarios: usize,
    pub held_out: Vec<Scenario>,
    spec: FunnelConfig,
}

impl Problem {
    pub fn new(config: TuneConfig) -> Result<Self, TunerError> {
        config.validate()?;
        let c = &config;
        let base_name = c.base.clone().unwrap_or_else(|| c.controller.default_base().to_string());
        let layers = Layers::from_sources(Some(&base_name), &[], &c.set)?;
        let paper = layers.build()?.into_inner();
        check_rollout_steps(c, &paper)?;
        if paper.controller.name() != c.controller.name() {
            return Err(TunerError::invalid(
                "controller",
                format!("\"{}\"", c.controller.name()),
                format!("\"{}\", the controller.kind of base `{base_name}`", paper.controller.name()),
            ));
        }
        check_box_corners(c, &paper, &base_name)?;
        check_counterexamples(c, &paper, &base_name)?;
        let mut base = layers.table().clone();
        let spec = paper.funnel.clone();
        if c.controller == Family::Pcc
            && let Some(Value::Table(ctrl)) = base.get_mut("controller")
            && !ctrl.contains_key("funnel")
        {
            let f = Table::try_from(&spec).map_err(|e| TunerError::serialize("the spec funnel", e))?;
            ctrl.insert("funnel".into(), Value::Table(f));
        }
        // Metrics only, with the constraint margin in the graded violation.
        path::set(&mut base, "sim.log_period", Value::Float(0.0))?;
        path::set(&mut base, "sim.violation_margin", Value::Float(c.margin))?;
        path::set(&mut base, "sim.stop_on_breach", Value::Boolean(true))?;
        let sc = &c.scenarios;
        // The box must fit the base: e.g. a circle reference takes one amplitude and frequency
        // factor for both joints. A probe point with a different coordinate in every dimension
        // (so the joints differ wherever the box lets them) finds such a misfit before any run.
        let d = sc.uncertainty.dimensions().len();
        let probe: Vec<f64> = (0..d).map(|k| (k + 1) as f64 / (d + 1) as f64).collect();
        sc.uncertainty.at(&probe)?.apply(&mut paper.clone()).map_err(|e| match e {
            funnelbot_env::Error::InvalidField { field, value, expected } => {
                TunerError::invalid(format!("scenarios.{field}"), value, format!("{expected} (base `{base_name}`)"))
            }
            other => TunerError::Config(other),
        })?;
        let e0 = paper.initial.error;
        let params = if c.search.params.is_empty() {
            default_params(c.controller, &paper, sc, c.search.funnel)?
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
        let mut scenarios = draw_scenarios(&sc.uncertainty, sc.count, sc.seed, e0, "train-");
        let objective_scenarios = scenarios.len();
        scenarios.extend(
            c.counterexamples.iter().map(|c| Scenario { name: c.name.clone(), deviation: c.deviation.clone() }),
        );
        let mut held_out = draw_scenarios(&sc.uncertainty, c.validation.count, c.validation.seed, e0, "held-out-");
        for s in &mut held_out {
            s.deviation.substeps = Some(c.validation.substeps);
        }
        let problem = Self { config, params, base, paper, scenarios, objective_scenarios, held_out, spec };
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
    pub fn candidate_config(&self, x: &[f64]) -> Result<Config, TunerError> {
        let mut t = self.base.clone();
        for (p, v) in self.params.iter().zip(self.decode(x)) {
            path::set(&mut t, &p.path, Value::Float(v))?;
        }
        let cfg = Config::from_table(t)?.into_inner();
        if let ControllerConfig::Pcc { funnel: Some(f), .. } = &cfg.controller {
            let (fc, fs) = (f.joints(), self.spec.joints());
            if let Some(j) = (0..2).find(|&j| !fc[j].inside(&fs[j])) {
                return Err(TunerError::invalid(
                    "controller.funnel",
                    format!("joint {}'s funnel", j + 1),
                    "a funnel inside the spec funnel for all t ≥ 0",
                ));
            }
        }
        // The controller must admit every initial error the uncertainty set allows: a constraint
        // of the search, not a rejection at `simulate` time. The PCC's own funnel needs
        // INITIAL_ERROR_ROOM (it sees the measured error); the spec funnel the true error.
        let e = self.max_initial_error();
        let room = if matches!(cfg.controller, ControllerConfig::Pcc { .. }) { INITIAL_ERROR_ROOM } else { 1.0 };
        let admissible = admissible_initial_error(&cfg);
        if let Some(j) = (0..2).find(|&j| !(admissible[j][0] < -room * e[j] && room * e[j] < admissible[j][1])) {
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
    pub fn max_initial_error(&self) -> [f64; 2] {
        let e0 = self.paper.initial.error;
        let e = self.config.scenarios.uncertainty.initial_error;
        [e.max(e0[0].abs()), e.max(e0[1].abs())]
    }

    /// Run configs on scenarios (metrics only), in order: their rollouts in one batch of the
    /// lockstep engine ([`simulate_batch`], the same bits as one `simulate` each).
    pub fn run_scenarios(&self, runs: &[(&Config, &Scenario)]) -> Vec<ScenarioResult> {
        let mut configs = Vec::with_capacity(runs.len());
        let slots: Vec<Result<usize, EnvError>> = runs
            .iter()
            .map(|(cfg, s)| {
                let mut c = (*cfg).clone();
                let resolved = s.apply(&mut c).and_then(|()| Resolved::new(c))?;
                configs.push(resolved);
                Ok(configs.len() - 1)
            })
            .collect();
        let mut rollouts: Vec<Option<Result<Rollout, EnvError>>> =
            simulate_batch(&configs).into_iter().map(Some).collect();
        runs.iter()
            .zip(slots)
            .map(|((_, s), slot)| self.scenario_result(s, slot.and_then(|k| rollouts[k].take().expect("used once"))))
            .collect()
    }

    fn scenario_result(&self, s: &Scenario, outcome: Result<Rollout, EnvError>) -> ScenarioResult {
        match outcome {
            Ok(r) => {
                let feasible = self.feasible(&r.metrics);
                ScenarioResult { scenario: s.name.clone(), metrics: r.metrics, feasible }
            }
            Err(e) => {
                // A scenario the config rejects (e.g. initial error outside a searched
                // funnel, or a reference change the base cannot take) counts as an immediate breach.
                let m = Metrics {
                    divergence: Some(funnelbot_env::Divergence { t: 0.0, joint: 0, reason: e.to_string() }),
                    ..Metrics::default()
                };
                ScenarioResult { scenario: s.name.clone(), metrics: m, feasible: false }
            }
        }
    }

    fn feasible(&self, m: &Metrics) -> bool {
        m.completed
            && m.breach.is_none()
            && m.divergence.is_none()
            && m.max_error_ratio.iter().all(|r| *r < 1.0 - self.config.margin)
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
}

/// The fitness of a candidate that cannot run (outside the spec funnel, an invalid combination).
fn ranked_last() -> Fitness {
    Fitness::new(f64::INFINITY, 1e6, 1e6)
}

/// Deb-compatible fitness: objective over the first `objective_runs` rollouts, violation over all
/// = Σ (graded funnel violation + the fraction of the run lost to a stop), +∞ for divergence;
/// g = max ratio − (1 − m) over all.
pub fn fitness_of(runs: &[ScenarioResult], objective_runs: usize, objective: Objective, margin: f64) -> Fitness {
    let mut violation = 0.0;
    let mut g = f64::NEG_INFINITY;
    let metrics: Vec<Metrics> = runs.iter().take(objective_runs).map(|r| r.metrics.clone()).collect();
    for r in runs {
        let m = &r.metrics;
        if m.divergence.is_some() {
            return Fitness::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        }
        let lost = if m.completed { 0.0 } else { 1.0 };
        violation += m.violation + lost;
        g = g.max(m.max_error_ratio[0].max(m.max_error_ratio[1]) - (1.0 - margin));
        if !r.feasible && m.violation + lost <= 0.0 {
            // Breach recorded exactly at the threshold: keep it infeasible.
            violation += f64::MIN_POSITIVE;
        }
    }
    Fitness::new(objective.of(&metrics), violation, g)
}

impl CostFunction for Problem {
    type Param = Vec<f64>;
    type Output = Fitness;

    fn cost(&self, x: &Self::Param) -> Result<Self::Output, ArgminError> {
        Ok(self.fitness(x))
    }
}

/// One rollout's RK4 steps (duration / sample period × the most substeps any scenario uses)
/// within `limits.rollout_steps`.
fn check_rollout_steps(c: &TuneConfig, paper: &Config) -> Result<(), TunerError> {
    let sim = &paper.sim;
    let substeps = [sim.substeps, c.validation.substeps, c.scenarios.uncertainty.substeps.map_or(1, |s| s[1])]
        .into_iter()
        .max()
        .unwrap_or(1);
    let steps = (sim.duration / sim.sample_period).ceil() * substeps as f64;
    let limit = c.limits.rollout_steps;
    if steps <= limit as f64 {
        return Ok(());
    }
    Err(TunerError::invalid(
        "sim.duration",
        sim.duration,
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
fn check_box_corners(c: &TuneConfig, paper: &Config, base_name: &str) -> Result<(), TunerError> {
    let u = &c.scenarios.uncertainty;
    let n = u.dimensions().len();
    for (corner, at) in [("low", 0.0), ("high", 1.0)] {
        let mut d = u.at(&vec![at; n])?;
        for substeps in [d.substeps, Some(c.validation.substeps)] {
            d.substeps = substeps;
            let mut cfg = paper.clone();
            let checked = d.apply(&mut cfg).and_then(|()| Resolved::new(cfg)).map_err(|e| e.to_string());
            if let Err(e) = checked.and_then(|r| finite_dynamics(&r)) {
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

/// Every `[[counterexamples]]` entry is a valid config of the base (applied, resolved, with
/// finite dynamics): one that is not would make every candidate infeasible and be found only
/// after the whole run, as "no feasible point".
fn check_counterexamples(c: &TuneConfig, paper: &Config, base_name: &str) -> Result<(), TunerError> {
    for (k, cx) in c.counterexamples.iter().enumerate() {
        let mut cfg = paper.clone();
        let checked = cx.deviation.apply(&mut cfg).and_then(|()| Resolved::new(cfg)).map_err(|e| e.to_string());
        if let Err(e) = checked.and_then(|r| finite_dynamics(&r)) {
            return Err(TunerError::invalid(
                format!("counterexamples[{}]", k + 1),
                format!("`{}` on base `{base_name}`", cx.name),
                format!("a deviation that makes a valid config of the base; there: {e}"),
            ));
        }
    }
    Ok(())
}

/// The plant's dynamics are finite at the start of the reference: a valid but absurd arm (a
/// payload of 1e300 kg makes det M infinite) diverges on its first step, in every candidate.
fn finite_dynamics(cfg: &Config) -> Result<(), String> {
    use funnelbot_env::plant::Plant;
    use nalgebra::Vector2;
    let r = funnelbot_env::reference::Reference::new(&cfg.reference, cfg.plant.length).eval(0.0);
    let (q, dq) = (Vector2::new(r[0].q, r[1].q), Vector2::new(r[0].dq, r[1].dq));
    let plant = Plant::actual(&cfg.plant);
    let det = plant.mass_matrix(q).determinant();
    let ddq = plant.acceleration(q, dq, Vector2::zeros());
    if det.is_finite() && det > 0.0 && ddq.iter().all(|a| a.is_finite()) {
        Ok(())
    } else {
        Err("the plant's dynamics are not finite at t = 0 (masses, inertias, payload and friction of a physical arm)"
            .into())
    }
}

/// The family's default search space (see the module docs for the funnel bounds).
fn default_params(
    family: Family,
    paper: &Config,
    sc: &ScenarioConfig,
    funnel: FunnelSearch,
) -> Result<Vec<Param>, TunerError> {
    let p = |path: String, lo: f64, hi: f64| Param { path, lo, hi, log: true };
    let mut out = Vec::new();
    match family {
        Family::Pcc => {
            for j in 1..=2 {
                out.push(p(format!("controller.c[{j}]"), 0.01, 50.0));
                out.push(p(format!("controller.k[{j}]"), 0.1, 100.0));
            }
            match &paper.funnel {
                _ if funnel == FunnelSearch::Spec => {}
                FunnelConfig::Symmetric { rho0, rho_inf, decay } => {
                    let e0 = paper.initial.error.iter().fold(sc.uncertainty.initial_error, |a, e| a.max(e.abs()));
                    for j in 1..=2 {
                        let i = j - 1;
                        if INITIAL_ERROR_ROOM * e0 < rho0[i] {
                            out.push(p(format!("controller.funnel.rho0[{j}]"), INITIAL_ERROR_ROOM * e0, rho0[i]));
                        }
                        out.push(p(format!("controller.funnel.rho_inf[{j}]"), rho_inf[i] / 20.0, rho_inf[i]));
                        out.push(p(format!("controller.funnel.decay[{j}]"), decay[i], 10.0 * decay[i]));
                    }
                }
                // Asymmetric specs: only the gains are searched by default (give params to search
                // the controller's own upper/lower envelopes).
                FunnelConfig::Asymmetric { .. } => {}
            }
        }
        Family::Smc => {
            for j in 1..=2 {
                out.push(p(format!("controller.c[{j}]"), 0.5, 500.0));
                out.push(p(format!("controller.k[{j}]"), 0.5, 500.0));
            }
        }
        Family::Fsmc => {
            for j in 1..=2 {
                out.push(p(format!("controller.k1[{j}]"), 0.5, 500.0));
                out.push(p(format!("controller.k2[{j}]"), 0.01, 50.0));
                out.push(p(format!("controller.beta[{j}]"), 0.05, 20.0));
            }
        }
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

impl ScenarioSet {
    /// The scenarios of this set in `problem`.
    pub fn of(self, problem: &Problem) -> &[Scenario] {
        match self {
            ScenarioSet::Training => &problem.scenarios,
            ScenarioSet::HeldOut => &problem.held_out,
        }
    }
}

/// One cell of a tuning problem: `gains` on scenario `index` of a set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioCell {
    pub gains: Gains,
    pub set: ScenarioSet,
    pub index: usize,
}

impl Job for Problem {
    type Cell = ScenarioCell;
    type Output = ScenarioResult;

    fn describe(&self) -> Result<String, TunerError> {
        #[derive(Serialize)]
        struct Description<'a> {
            kind: &'static str,
            config: &'a TuneConfig,
        }
        toml::to_string(&Description { kind: "tune", config: &self.config })
            .map_err(|e| TunerError::serialize("a tuning job", e))
    }

    fn evaluate_many(&self, cells: &[ScenarioCell]) -> Result<Vec<ScenarioResult>, TunerError> {
        let runs = cells.iter().map(|cell| self.cell_run(cell)).collect::<Result<Vec<_>, _>>()?;
        let runs: Vec<(&Config, &Scenario)> = runs.iter().map(|(c, s)| (c, *s)).collect();
        Ok(self.run_scenarios(&runs))
    }

    fn check(&self, cell: &ScenarioCell, r: &ScenarioResult) -> Result<(), String> {
        if cell.set.of(self).get(cell.index).is_none_or(|sc| sc.name != r.scenario) {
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

impl Problem {
    /// The candidate config and scenario a cell runs.
    fn cell_run(&self, cell: &ScenarioCell) -> Result<(Config, &Scenario), TunerError> {
        let ScenarioCell { gains, set, index } = cell;
        let scenarios = set.of(self);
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

    /// A training scenario and a Python episode with the same deviation run the same plant,
    /// sensor, disturbance, initial state, seed and substeps.
    #[test]
    fn a_deviation_applies_the_same_through_the_tuner_and_the_stepper() {
        let problem = Problem::new(TuneConfig::default()).unwrap();
        let scenario = &problem.held_out[3];
        assert!(scenario.deviation.encoder_noise.is_some() && scenario.deviation.substeps.is_some());
        let mut tuned = problem.paper.clone();
        scenario.apply(&mut tuned).unwrap();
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

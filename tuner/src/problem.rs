//! A tuning problem: a controller family, the parameters searched (with bounds), the spec
//! funnel the error must never leave, a scenario set, the objective and the constraint.
//!
//! Parameters are config paths (`controller.c[1]`, `controller.funnel.rho_inf[2]`, ...) so any
//! numeric field of the simulation config can be searched. CMA-ES works in a box [0, 10]^n:
//! coordinate x maps to lo·(hi/lo)^{x/10} for a log-scaled parameter, lo + (hi − lo)·x/10 otherwise.
//!
//! For PCC the controller's own funnel F_c is searched inside the spec funnel F_s (fixed: the
//! requirement). With ρ0,c ≤ ρ0,s, ρ∞,c ≤ ρ∞,s and a_c ≥ a_s, F_c(t) ≤ F_s(t) for all t ≥ 0
//! (F is a convex combination of ρ0 and ρ∞ with weight e^{−at}), so the default bounds cannot
//! leave the spec; user bounds are checked analytically ([`funnelbot_env::funnel::Envelope::inside`])
//! and a candidate outside the spec is infeasible.

use argmin::core::{CostFunction, Error as ArgminError};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::funnel::FunnelConfig;
use funnelbot_env::{Config, Deviation, Layers, Metrics, Resolved, Uncertainty, simulate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::cmaes::Fitness;
use crate::error::TunerError;

/// Controller family to tune.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Pcc,
    Smc,
    Fsmc,
}

impl Family {
    pub fn name(self) -> &'static str {
        match self {
            Family::Pcc => "pcc",
            Family::Smc => "smc",
            Family::Fsmc => "fsmc",
        }
    }

    /// The §4.2 sine-experiment preset with this family's paper gains.
    pub fn default_base(self) -> &'static str {
        match self {
            Family::Pcc => "paper-exp-sine-pcc",
            Family::Smc => "paper-exp-sine-smc",
            Family::Fsmc => "paper-exp-sine-fsmc",
        }
    }
}

/// What is minimised over the scenario set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// √(mean over scenarios of ∫‖τ‖²dt / T) (N·m): the RMS of the applied torque vector.
    #[default]
    RmsTorque,
    /// Largest |τ_i| over all scenarios and joints (N·m).
    PeakTorque,
    /// Mean over scenarios of ∫‖τ‖² dt (N²·m²·s).
    TorqueSqIntegral,
    /// Mean over scenarios of the electrical energy drawn, ∫ΣV·I dt (J).
    ElectricalEnergy,
}

impl Objective {
    /// Name for reports and plots.
    pub fn label(self) -> &'static str {
        match self {
            Objective::RmsTorque => "RMS torque ‖τ‖",
            Objective::PeakTorque => "peak torque",
            Objective::TorqueSqIntegral => "∫‖τ‖² dt",
            Objective::ElectricalEnergy => "electrical energy",
        }
    }

    /// Unit for reports.
    pub fn unit(self) -> &'static str {
        match self {
            Objective::RmsTorque | Objective::PeakTorque => "N·m",
            Objective::TorqueSqIntegral => "N²·m²·s",
            Objective::ElectricalEnergy => "J",
        }
    }

    /// The objective over a set of completed rollouts.
    pub fn of(self, runs: &[Metrics]) -> f64 {
        let n = runs.len().max(1) as f64;
        match self {
            Objective::RmsTorque => {
                (runs.iter().map(|m| m.torque_sq_integral / m.duration.max(f64::MIN_POSITIVE)).sum::<f64>() / n).sqrt()
            }
            Objective::PeakTorque => runs.iter().map(|m| m.peak_torque[0].max(m.peak_torque[1])).fold(0.0, f64::max),
            Objective::TorqueSqIntegral => runs.iter().map(|m| m.torque_sq_integral).sum::<f64>() / n,
            Objective::ElectricalEnergy => runs.iter().map(|m| m.electrical_energy).sum::<f64>() / n,
        }
    }
}

/// One searched parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Param {
    /// Config path, with 1-based indices for per-joint arrays: `controller.k[2]`.
    pub path: String,
    /// Lower bound (physical units).
    pub lo: f64,
    /// Upper bound (physical units).
    pub hi: f64,
    /// Search in log space (for positive scale parameters).
    #[serde(default = "yes")]
    pub log: bool,
}

fn yes() -> bool {
    true
}

impl Param {
    /// Physical value of box coordinate x ∈ [0, 10].
    pub fn decode(&self, x: f64) -> f64 {
        let u = (x / 10.0).clamp(0.0, 1.0);
        if self.log { self.lo * (self.hi / self.lo).powf(u) } else { self.lo + (self.hi - self.lo) * u }
    }

    /// Box coordinate of a physical value (clamped into the box).
    pub fn encode(&self, v: f64) -> f64 {
        let u =
            if self.log { (v / self.lo).ln() / (self.hi / self.lo).ln() } else { (v - self.lo) / (self.hi - self.lo) };
        10.0 * if u.is_finite() { u.clamp(0.0, 1.0) } else { 0.5 }
    }
}

/// The `[scenarios]` table: the uncertainty box (its keys sit beside `count` and `seed`) and how
/// many training scenarios are drawn from it, from which seed. The held-out set is drawn from the
/// same box (`[validation]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// Perturbed scenarios besides the nominal one.
    pub count: usize,
    /// Seed of the draws.
    pub seed: u64,
    /// The box every scenario is drawn from (see [`funnelbot_env::uncertainty`]).
    #[serde(flatten)]
    pub uncertainty: Uncertainty,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self { count: 7, seed: 7, uncertainty: Uncertainty::default() }
    }
}

/// Held-out validation: other seeds, a finer integration step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Held-out perturbed scenarios (plus the nominal one).
    pub count: usize,
    /// Seed of the held-out draws (must differ from `scenarios.seed`).
    pub seed: u64,
    /// RK4 substeps per sample period in validation (training uses the base config's).
    pub substeps: usize,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self { count: 16, seed: 1001, substeps: 4 }
    }
}

/// Search settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// Evaluation budget (candidates; each runs every scenario).
    pub budget: u64,
    /// Seed of CMA-ES.
    pub seed: u64,
    /// λ; default 4 + ⌊3 ln n⌋ rounded up to a multiple of 4, independent of --threads so the
    /// result is too.
    pub population: Option<usize>,
    /// σ0 in the [0, 10] box.
    pub sigma0: f64,
    /// IPOP restarts (λ doubles each).
    pub restarts: usize,
    /// `deb` (feasibility rules) or `augmented_lagrangian`.
    pub ranking: crate::cmaes::Ranking,
    /// Parameters; empty = the family's default set.
    pub params: Vec<Param>,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            budget: 2400,
            seed: 1,
            population: None,
            sigma0: 2.5,
            restarts: 2,
            ranking: crate::cmaes::Ranking::Deb,
            params: Vec::new(),
        }
    }
}

/// `tune.toml`: everything about one tuning run. Every field has a default; the defaults are
/// the built-in problem (PCC on the §4.2 sine experiment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TuneConfig {
    /// Controller family.
    pub controller: Family,
    /// Preset giving plant, actuator, reference, spec funnel, timing and the paper's gains;
    /// default: the family's §4.2 preset.
    pub base: Option<String>,
    /// `key.path=value` overrides of the base config (same syntax as `simulate --set`).
    pub set: Vec<String>,
    pub objective: Objective,
    /// Safety margin m: a candidate is feasible only if |e|/F < 1 − m everywhere, on every scenario.
    pub margin: f64,
    pub search: SearchConfig,
    pub scenarios: ScenarioConfig,
    pub validation: ValidationConfig,
    pub bound: BenchmarkConfig,
}

/// The minimum-torque benchmark (`crate::bound`) on the nominal scenario, solved after tuning
/// and reported beside the tuned and the paper's gains.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchmarkConfig {
    /// Solve it (about 15 s for the default 10 s problem at 10 ms).
    pub enabled: bool,
    /// Grid step Δt (s), a whole multiple of `sim.sample_period` dividing `sim.duration`.
    pub dt: f64,
}

impl Default for BenchmarkConfig {
    fn default() -> Self {
        Self { enabled: true, dt: 0.01 }
    }
}

impl BenchmarkConfig {
    /// The benchmark's settings for a problem with margin `margin` (the tuner's own).
    pub fn settings(&self, margin: f64) -> crate::mintorque::MinTorqueSettings {
        crate::mintorque::MinTorqueSettings { dt: self.dt, margin, ..Default::default() }
    }
}

impl TuneConfig {
    /// The same problem for another controller family: that family's base preset and default
    /// parameters unless it is the family already configured.
    pub fn for_family(mut self, family: Family) -> Self {
        if family != self.controller {
            self.base = None;
            self.search.params.clear();
        }
        self.controller = family;
        self
    }
}

impl Default for TuneConfig {
    fn default() -> Self {
        Self {
            controller: Family::Pcc,
            base: None,
            set: Vec::new(),
            objective: Objective::RmsTorque,
            margin: 0.02,
            search: SearchConfig::default(),
            scenarios: ScenarioConfig::default(),
            validation: ValidationConfig::default(),
            bound: BenchmarkConfig::default(),
        }
    }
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
    pub scenarios: Vec<Scenario>,
    pub held_out: Vec<Scenario>,
    spec: FunnelConfig,
}

impl Problem {
    pub fn new(config: TuneConfig) -> Result<Self, TunerError> {
        let c = &config;
        if !(c.margin >= 0.0 && c.margin < 0.5) {
            return Err(TunerError::invalid("margin", c.margin, "0 ≤ margin < 0.5"));
        }
        if c.search.budget == 0 {
            return Err(TunerError::invalid("search.budget", 0, "at least 1 evaluation"));
        }
        if c.validation.seed == c.scenarios.seed {
            return Err(TunerError::invalid(
                "validation.seed",
                c.validation.seed,
                "a seed other than scenarios.seed (held-out scenarios must be other draws)",
            ));
        }
        let base_name = c.base.clone().unwrap_or_else(|| c.controller.default_base().to_string());
        let mut layers = Layers::preset(&base_name)?;
        for s in &c.set {
            layers.set(s)?;
        }
        let paper = layers.build()?.into_inner();
        if c.bound.enabled {
            crate::mintorque::check(&paper, &c.bound.settings(c.margin))?;
        }
        if paper.controller.name() != c.controller.name() {
            return Err(TunerError::invalid(
                "controller",
                format!("\"{}\"", c.controller.name()),
                format!("\"{}\", the controller.kind of base `{base_name}`", paper.controller.name()),
            ));
        }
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
        set_path(&mut base, "sim.log_period", Value::Float(0.0))?;
        set_path(&mut base, "sim.violation_margin", Value::Float(c.margin))?;
        set_path(&mut base, "sim.stop_on_breach", Value::Boolean(true))?;
        let sc = &c.scenarios;
        sc.uncertainty.validate("scenarios")?;
        let e0 = paper.initial.error;
        let params = if c.search.params.is_empty() {
            default_params(c.controller, &paper, sc)?
        } else {
            c.search.params.clone()
        };
        for p in &params {
            if !(p.lo < p.hi) || !p.lo.is_finite() || !p.hi.is_finite() || (p.log && !(p.lo > 0.0)) {
                return Err(TunerError::invalid(
                    format!("search.params[path = \"{}\"].lo, hi", p.path),
                    format!("[{}, {}]", p.lo, p.hi),
                    format!("lo < hi, both finite{}", if p.log { ", lo > 0 for log = true" } else { "" }),
                ));
            }
            let mut probe = base.clone();
            set_path(&mut probe, &p.path, Value::Float(p.lo))?;
        }
        let scenarios = draw_scenarios(&sc.uncertainty, sc.count, sc.seed, e0, "train-");
        let mut held_out = draw_scenarios(&sc.uncertainty, c.validation.count, c.validation.seed, e0, "held-out-");
        for s in &mut held_out {
            s.deviation.substeps = Some(c.validation.substeps.max(1));
        }
        let problem = Self { config, params, base, paper, scenarios, held_out, spec };
        // The infeasible-spec check: the paper's own controller at the nominal point must be valid.
        problem.candidate_config(&problem.paper_point())?;
        Ok(problem)
    }

    /// The paper's gains in box coordinates (clamped into the box).
    pub fn paper_point(&self) -> Vec<f64> {
        let table = Table::try_from(&self.paper).unwrap_or_default();
        self.params.iter().map(|p| get_path(&table, &p.path).map_or(5.0, |v| p.encode(v))).collect()
    }

    /// Physical parameter values of a box point.
    pub fn decode(&self, x: &[f64]) -> Vec<f64> {
        self.params.iter().zip(x).map(|(p, &x)| p.decode(x)).collect()
    }

    /// The simulation config of a candidate (no scenario applied).
    pub fn candidate_config(&self, x: &[f64]) -> Result<Config, TunerError> {
        let mut t = self.base.clone();
        for (p, v) in self.params.iter().zip(self.decode(x)) {
            set_path(&mut t, &p.path, Value::Float(v))?;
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
        Ok(cfg)
    }

    /// Run a config on one scenario (metrics only).
    pub fn run_scenario(&self, cfg: &Config, s: &Scenario) -> ScenarioResult {
        let mut c = cfg.clone();
        match s.apply(&mut c).and_then(|()| Resolved::new(c)).and_then(|c| simulate(&c)) {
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

    /// Fitness of a candidate over the training scenarios.
    pub fn fitness(&self, x: &[f64]) -> Fitness {
        let cfg = match self.candidate_config(x) {
            Ok(c) => c,
            // Outside the spec funnel or an invalid combination: infeasible, ranked last.
            Err(_) => return Fitness::new(f64::INFINITY, 1e6, 1e6),
        };
        let runs: Vec<_> = self.scenarios.iter().map(|s| self.run_scenario(&cfg, s)).collect();
        fitness_of(&runs, self.config.objective, self.config.margin)
    }
}

/// Deb-compatible fitness: objective over completed rollouts, violation = Σ (graded funnel
/// violation + the fraction of the run lost to a stop), +∞ for divergence; g = max ratio − (1 − m).
pub fn fitness_of(runs: &[ScenarioResult], objective: Objective, margin: f64) -> Fitness {
    let mut violation = 0.0;
    let mut g = f64::NEG_INFINITY;
    let metrics: Vec<Metrics> = runs.iter().map(|r| r.metrics.clone()).collect();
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

/// The family's default search space (see the module docs for the funnel bounds).
fn default_params(family: Family, paper: &Config, sc: &ScenarioConfig) -> Result<Vec<Param>, TunerError> {
    let p = |path: String, lo: f64, hi: f64| Param { path, lo, hi, log: true };
    let mut out = Vec::new();
    match family {
        Family::Pcc => {
            for j in 1..=2 {
                out.push(p(format!("controller.c[{j}]"), 0.01, 50.0));
                out.push(p(format!("controller.k[{j}]"), 0.1, 100.0));
            }
            match &paper.funnel {
                FunnelConfig::Symmetric { rho0, rho_inf, decay } => {
                    let e0 = paper.initial.error.iter().fold(sc.uncertainty.initial_error, |a, e| a.max(e.abs()));
                    for j in 1..=2 {
                        let i = j - 1;
                        if 1.1 * e0 < rho0[i] {
                            out.push(p(format!("controller.funnel.rho0[{j}]"), 1.1 * e0, rho0[i]));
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

/// Split `a.b.c[2]` into keys and an optional 1-based index.
fn parse_path(path: &str) -> Result<(Vec<&str>, Option<usize>), TunerError> {
    let bad = || {
        TunerError::invalid("config path", path, "a dotted path with an optional 1-based index, like controller.k[1]")
    };
    let (keys, index) = match path.split_once('[') {
        None => (path, None),
        Some((k, rest)) => {
            let i: usize = rest.strip_suffix(']').ok_or_else(bad)?.parse().map_err(|_| bad())?;
            if i == 0 {
                return Err(bad());
            }
            (k, Some(i))
        }
    };
    let keys: Vec<&str> = keys.split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(bad());
    }
    if keys.len() > funnelbot_env::config::MAX_PATH_DEPTH {
        let max = funnelbot_env::config::MAX_PATH_DEPTH;
        return Err(TunerError::invalid("config path", format!("{} keys", keys.len()), format!("at most {max} keys")));
    }
    Ok((keys, index))
}

/// Set a value at a config path, creating tables on the way; array elements must exist.
pub fn set_path(table: &mut Table, path: &str, value: Value) -> Result<(), TunerError> {
    let (keys, index) = parse_path(path)?;
    let (last, parents) = keys.split_last().expect("non-empty");
    let mut t = table;
    for k in parents {
        let entry = t.entry(k.to_string()).or_insert_with(|| Value::Table(Table::new()));
        t = entry.as_table_mut().ok_or_else(|| {
            TunerError::invalid("config path", path, format!("a path through tables (`{k}` is a value)"))
        })?;
    }
    match index {
        None => {
            t.insert(last.to_string(), value);
        }
        Some(i) => {
            let arr = t.get_mut(*last).and_then(Value::as_array_mut).ok_or_else(|| {
                TunerError::invalid("config path", path, format!("`{last}` to be an array in the base config"))
            })?;
            let n = arr.len();
            let slot = arr
                .get_mut(i - 1)
                .ok_or_else(|| TunerError::invalid("config path", path, format!("an index in 1..={n}")))?;
            *slot = value;
        }
    }
    Ok(())
}

/// Read a number at a config path.
pub fn get_path(table: &Table, path: &str) -> Option<f64> {
    let (keys, index) = parse_path(path).ok()?;
    let mut v = table.get(keys[0])?;
    for k in &keys[1..] {
        v = v.get(k)?;
    }
    if let Some(i) = index {
        v = v.as_array()?.get(i - 1)?;
    }
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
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

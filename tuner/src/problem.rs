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
    /// PCC's default set: whether its own funnel is searched too (`searched`: ρ0, ρ∞ and the
    /// decay of each joint, inside the spec funnel) or is the spec funnel (`spec`, the default:
    /// the gains c and k only). Ignored when `params` is given.
    pub funnel: FunnelSearch,
    /// Start point in box coordinates (one per parameter, each in [0, 10]); default: the
    /// paper's gains. The counterexample rounds set it to warm-start a round from the last.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x0: Option<Vec<f64>>,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            budget: 600,
            seed: 1,
            population: None,
            sigma0: 2.5,
            restarts: 2,
            ranking: crate::cmaes::Ranking::Deb,
            params: Vec::new(),
            funnel: FunnelSearch::Spec,
            x0: None,
        }
    }
}

/// `search.funnel`: whether PCC's default parameter set includes its own funnel.
///
/// Why the default is `spec`: on the default problem the torque is nearly flat in the PCC's own
/// funnel, while a funnel tighter than the spec adds a failure mode (the measured error
/// reaching it stops PCC): with it searched, that exit was 95 % of the first round's
/// counterexamples and the counterexample rounds did not converge within 6 rounds; with the
/// gains alone they converge in 4 (docs/tuning.md, "Counterexample rounds").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FunnelSearch {
    /// The PCC's own funnel is the spec funnel; the gains are searched.
    #[default]
    Spec,
    /// ρ0, ρ∞ and the decay of each joint are searched too, inside the spec funnel.
    Searched,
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
    /// The minimum-torque benchmark; `[bound]`, its old name, is read with a deprecation
    /// warning ([`TuneConfig::from_toml`]).
    #[serde(alias = "bound")]
    pub benchmark: BenchmarkConfig,
    /// Ceilings on the job's size; written out only when raised, so a default config (and its
    /// checkpoint's hash) reads as before the table existed.
    #[serde(skip_serializing_if = "Limits::is_default")]
    pub limits: Limits,
    /// The falsification of each round's best point (`[falsify]`, see [`crate::falsify`]).
    pub falsify: crate::falsify::FalsifySettings,
    /// Counterexample-guided rounds (`[rounds]`, see [`crate::rounds`]).
    pub rounds: crate::rounds::RoundsConfig,
    /// Training scenarios beyond the drawn ones: the counterexamples earlier rounds added (a
    /// user may list scenarios of their own too). Each is a named deviation, like `[scenarios]`
    /// draws.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub counterexamples: Vec<Counterexample>,
}

/// `[limits]`: ceilings on the size of a tuning job, checked by [`Problem::new`] before anything
/// is allocated or run. Each one turns a slip (`count = 1e11`, `duration = 1e6`) into an error
/// naming the setting instead of an out-of-memory kill or a run of years; a large job that is
/// intended raises the ceiling it hits, e.g. `[limits] scenarios = 1000000`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Most scenarios in one set: `scenarios.count` and `validation.count` (each scenario is
    /// one rollout per candidate).
    pub scenarios: usize,
    /// Most evaluations, `search.budget` (the checkpoint keeps about 0.5 kB per generation).
    pub budget: u64,
    /// Largest λ: `search.population`, and λ after the IPOP restarts (it doubles at each).
    pub population: usize,
    /// Most RK4 steps in one rollout: `sim.duration / sim.sample_period` × substeps (the
    /// largest of the base's, `validation.substeps` and `scenarios.substeps`).
    pub rollout_steps: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self { scenarios: 100_000, budget: 1_000_000, population: 100_000, rollout_steps: 100_000_000 }
    }
}

impl Limits {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// `value` (of `field`) is at most `limit` (the `limits.{key}` ceiling).
    fn check(field: &str, value: u64, key: &str, limit: u64) -> Result<(), TunerError> {
        if value <= limit {
            return Ok(());
        }
        Err(TunerError::invalid(
            field,
            value,
            format!("at most {limit} (`limits.{key}`; raise it in the [limits] table if so large a job is meant)"),
        ))
    }
}

/// The minimum-torque benchmark ([`crate::mintorque`]) on the nominal scenario, solved after tuning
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
    /// Parse `tune.toml` text. Deprecated keys are read under their new name, each with a
    /// warning in the returned list: `[bound]` is now `[benchmark]` (giving both is an error).
    pub fn from_toml(text: &str, path: &std::path::Path) -> Result<(Self, Vec<String>), TunerError> {
        let parse =
            |message: String| TunerError::Parse { path: path.to_path_buf(), message: message.trim().to_string() };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| parse(e.to_string()))?;
        let mut warnings = Vec::new();
        if let Some(old) = table.remove("bound") {
            if table.contains_key("benchmark") {
                return Err(TunerError::invalid(
                    "bound",
                    "a [bound] table beside [benchmark]",
                    "only [benchmark] ([bound] is its deprecated name)",
                ));
            }
            warnings.push("`[bound]` in tune.toml is deprecated: rename it to `[benchmark]` (same keys)".to_string());
            table.insert("benchmark".into(), old);
        }
        let config = Self::deserialize(table).map_err(|e| parse(e.to_string()))?;
        Ok((config, warnings))
    }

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
            benchmark: BenchmarkConfig::default(),
            limits: Limits::default(),
            falsify: crate::falsify::FalsifySettings::default(),
            rounds: crate::rounds::RoundsConfig::default(),
            counterexamples: Vec::new(),
        }
    }
}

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

/// A counterexample a round added to the training set (`[[counterexamples]]` of `tune.toml`):
/// its name and its deviation as a table of its own, so an unknown key in it is refused (the
/// flattened [`Scenario`] could not refuse one).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counterexample {
    pub name: String,
    pub deviation: Deviation,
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

/// Most RK4 substeps per sample period anywhere in a tuning run (the simulation's own ceiling).
const MAX_SUBSTEPS: usize = 10_000;

impl TuneConfig {
    /// Check every field that does not need the base config; errors name the `tune.toml` key,
    /// the value and what is allowed. [`Problem::new`] calls it, then checks what depends on
    /// the base (parameter paths, the scenario box against the base, rollout length).
    pub fn validate(&self) -> Result<(), TunerError> {
        let (s, lim) = (&self.search, &self.limits);
        self.falsify.validate()?;
        self.rounds.validate()?;
        for (k, c) in self.counterexamples.iter().enumerate() {
            c.deviation.validate().map_err(|e| match e {
                funnelbot_env::Error::InvalidField { field, value, expected } => {
                    TunerError::invalid(format!("counterexamples[{}].{field}", k + 1), value, expected)
                }
                other => TunerError::Config(other),
            })?;
        }
        Limits::check("counterexamples", self.counterexamples.len() as u64, "scenarios", lim.scenarios as u64)?;
        if let Some(x0) = &s.x0
            && let Some((k, v)) = x0.iter().enumerate().find(|(_, v)| !(0.0..=10.0).contains(*v))
        {
            return Err(TunerError::invalid(format!("search.x0[{}]", k + 1), v, "in [0, 10] (box coordinates)"));
        }
        if !(self.margin >= 0.0 && self.margin < 0.5) {
            return Err(TunerError::invalid("margin", self.margin, "0 ≤ margin < 0.5"));
        }
        if s.budget == 0 {
            return Err(TunerError::invalid("search.budget", 0, "at least 1 evaluation"));
        }
        Limits::check("search.budget", s.budget, "budget", lim.budget)?;
        if !(s.sigma0 > 0.0 && s.sigma0 <= 10.0) {
            return Err(TunerError::invalid("search.sigma0", s.sigma0, "in (0, 10], the width of the search box"));
        }
        if let Some(l) = s.population {
            if l < 2 {
                return Err(TunerError::invalid("search.population", l, "at least 2 (CMA-ES ranks a population)"));
            }
            Limits::check("search.population", l as u64, "population", lim.population as u64)?;
        }
        if s.restarts > crate::cmaes::MAX_IPOP_RESTARTS {
            let expected = format!("at most {} (λ doubles at each restart)", crate::cmaes::MAX_IPOP_RESTARTS);
            return Err(TunerError::invalid("search.restarts", s.restarts, expected));
        }
        let mut seen = std::collections::HashSet::new();
        for p in &s.params {
            let field = format!("search.params[path = \"{}\"]", p.path);
            let key = parse_path(&p.path).map_err(|_| {
                TunerError::invalid(
                    &field,
                    &p.path,
                    "a dotted path with an optional 1-based index, like controller.k[1]",
                )
            })?;
            if !seen.insert(key) {
                return Err(TunerError::invalid(field, "given twice", "each parameter path once"));
            }
            if !(p.lo < p.hi) || !p.lo.is_finite() || !p.hi.is_finite() || (p.log && !(p.lo > 0.0)) {
                return Err(TunerError::invalid(
                    format!("{field}.lo, hi"),
                    format!("[{}, {}]", p.lo, p.hi),
                    format!("lo < hi, both finite{}", if p.log { ", lo > 0 for log = true" } else { "" }),
                ));
            }
        }
        Limits::check("scenarios.count", self.scenarios.count as u64, "scenarios", lim.scenarios as u64)?;
        self.scenarios.uncertainty.validate("scenarios")?;
        Limits::check("validation.count", self.validation.count as u64, "scenarios", lim.scenarios as u64)?;
        if self.validation.seed == self.scenarios.seed {
            return Err(TunerError::invalid(
                "validation.seed",
                self.validation.seed,
                "a seed other than scenarios.seed (held-out scenarios must be other draws)",
            ));
        }
        if !(1..=MAX_SUBSTEPS).contains(&self.validation.substeps) {
            return Err(TunerError::invalid(
                "validation.substeps",
                self.validation.substeps,
                format!("1..={MAX_SUBSTEPS} RK4 substeps per sample period"),
            ));
        }
        Ok(())
    }
}

impl Problem {
    pub fn new(config: TuneConfig) -> Result<Self, TunerError> {
        config.validate()?;
        let c = &config;
        let base_name = c.base.clone().unwrap_or_else(|| c.controller.default_base().to_string());
        let mut layers = Layers::preset(&base_name)?;
        for s in &c.set {
            layers.set(s)?;
        }
        let paper = layers.build()?.into_inner();
        check_rollout_steps(c, &paper)?;
        if c.benchmark.enabled {
            crate::mintorque::check(&paper, &c.benchmark.settings(c.margin))?;
        }
        if paper.controller.name() != c.controller.name() {
            return Err(TunerError::invalid(
                "controller",
                format!("\"{}\"", c.controller.name()),
                format!("\"{}\", the controller.kind of base `{base_name}`", paper.controller.name()),
            ));
        }
        check_box_corners(c, &paper, &base_name)?;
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
            set_path(&mut probe, &p.path, Value::Float(p.lo))?;
        }
        if let Some(x0) = c.search.x0.as_ref().filter(|x0| x0.len() != params.len()) {
            return Err(TunerError::invalid(
                "search.x0",
                format!("{} coordinates", x0.len()),
                format!("one per search parameter ({})", params.len()),
            ));
        }
        let lambda = c.search.population.unwrap_or_else(|| crate::cmaes::default_population_size(params.len(), 4));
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
        fitness_of(&runs, self.objective_scenarios, self.config.objective, self.config.margin)
    }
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

/// Set a value at a config path, creating tables on the way; array elements must exist. An
/// indexed path names an element of the base, so a key missing on the way is reported as
/// unknown (with the keys there are), not as "not an array".
pub fn set_path(table: &mut Table, path: &str, value: Value) -> Result<(), TunerError> {
    let (keys, index) = parse_path(path)?;
    let (last, parents) = keys.split_last().expect("non-empty");
    let unknown = |key: &str, within: &str, t: &Table| {
        let known: Vec<&str> = t.keys().map(String::as_str).collect();
        TunerError::invalid(
            "config path",
            path,
            format!("a path of the base config: it has no `{key}`{within} (there: {})", known.join(", ")),
        )
    };
    let mut t = table;
    let mut within = String::new();
    for (depth, k) in parents.iter().enumerate() {
        if index.is_some() && !t.contains_key(*k) {
            return Err(unknown(k, &within, t));
        }
        let entry = t.entry(k.to_string()).or_insert_with(|| Value::Table(Table::new()));
        t = entry.as_table_mut().ok_or_else(|| {
            TunerError::invalid("config path", path, format!("a path through tables (`{k}` is a value)"))
        })?;
        within = format!(" in `{}`", keys[..=depth].join("."));
    }
    match index {
        None => {
            t.insert(last.to_string(), value);
        }
        Some(i) => {
            if !t.contains_key(*last) {
                return Err(unknown(last, &within, t));
            }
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

    /// `[bound]`, the benchmark table's old name, reads as `[benchmark]` with a warning; both at
    /// once is an error naming the new name.
    #[test]
    fn the_deprecated_bound_table_reads_as_benchmark() {
        let path = std::path::Path::new("tune.toml");
        let (old, warnings) = TuneConfig::from_toml("[bound]\nenabled = false\ndt = 0.02\n", path).unwrap();
        let (new, none) = TuneConfig::from_toml("[benchmark]\nenabled = false\ndt = 0.02\n", path).unwrap();
        assert_eq!(old, new);
        assert!(!old.benchmark.enabled && none.is_empty());
        assert!(warnings.len() == 1 && warnings[0].contains("[benchmark]"), "{warnings:?}");
        let e = TuneConfig::from_toml("[bound]\nenabled = false\n[benchmark]\nenabled = true\n", path).unwrap_err();
        assert!(e.to_string().contains("[benchmark]"), "{e}");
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

//! `tune.toml`: the tuning config ([`TuneConfig`]) and its tables, with their defaults and the
//! checks that need no base config ([`TuneConfig::validate`]; [`crate::problem::Problem::new`]
//! does the rest). Every field has a default; the defaults are the built-in problem.

use funnelbot_env::{Deviation, Uncertainty};
use serde::{Deserialize, Serialize};

use crate::error::TunerError;
use funnelbot_env::config::path;
/// Controller family to tune.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Pcc,
    Smc,
    Fsmc,
}

impl Family {
    /// Every family, in the order reports list them.
    pub const ALL: [Family; 3] = [Family::Pcc, Family::Smc, Family::Fsmc];

    /// The family of a name (`pcc`, `smc`, `fsmc`).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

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
    pub ranking: funnelbot_cmaes::Ranking,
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
    /// `[search.converged]`: stop a CMA-ES run once its best feasible objective is flat and σ has
    /// contracted, before the budget (which stays the cap).
    pub converged: ConvergedConfig,
}

/// `[search.converged]`: CMA-ES ends (no further IPOP restart) after a generation at which the
/// best feasible objective improved by at most `tolerance` (relative) over the last `window`
/// evaluations and σ ≤ `sigma` · σ0. `window = 0` switches the rule off.
///
/// On the default problem the rule ends the first round at 520 of its 600 evaluations with the
/// point the full budget finds (1.9004 N·m either way: the best moved by 0.09 % over the last
/// 160 evaluations, σ had shrunk to 0.07 σ0); a plateau early in the run, while σ is still 4× σ0, does
/// not stop it. A later round's budget (`rounds.budget` = 120) is below the window, so those
/// rounds run to their budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConvergedConfig {
    /// Evaluations over which the best feasible objective must stay flat; 0 = off.
    pub window: u64,
    /// Largest relative improvement over the window that still counts as flat (≥ 0).
    pub tolerance: f64,
    /// Largest σ/σ0 at which the rule may stop the run (> 0).
    pub sigma: f64,
}

impl Default for ConvergedConfig {
    fn default() -> Self {
        Self { window: 160, tolerance: 1e-3, sigma: 0.5 }
    }
}

impl ConvergedConfig {
    /// The solver's rule; `None` when switched off.
    pub fn rule(&self) -> Option<funnelbot_cmaes::Converged> {
        (self.window > 0).then_some(funnelbot_cmaes::Converged {
            window: self.window,
            tolerance: self.tolerance,
            sigma: self.sigma,
        })
    }
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            budget: 600,
            seed: 1,
            population: None,
            sigma0: 2.5,
            restarts: 2,
            ranking: funnelbot_cmaes::Ranking::Deb,
            params: Vec::new(),
            funnel: FunnelSearch::Spec,
            x0: None,
            converged: ConvergedConfig::default(),
        }
    }
}

/// `search.funnel`: whether PCC's default parameter set includes its own funnel.
///
/// Why the default is `spec`: on the default problem searching the PCC's own funnel bought no
/// torque (round 1: 2.0074 N·m searched, 1000 evaluations; 1.9057 N·m with the gains alone, 600;
/// measured with libm's elementary functions, before D-23),
/// while a funnel tighter than the spec adds a failure mode (the measured error
/// reaching it stops PCC): with it searched, that exit was 96 % (793 of 823) of the first round's
/// counterexamples and 296 counterexamples were left after 3 rounds (the run was stopped there);
/// with the gains alone the rounds converge in 4 (docs/tuning.md, "Counterexample rounds").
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
    /// An n-joint arm of the user's own instead of a preset (`tune --arm FILE` fills it): the
    /// tables of an `arm.toml` inline (its chain a DH table, a URDF's `[chain]` table, ...), so
    /// the tuning job carries it whole to every worker. With it `base` is not given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm: Option<toml::Table>,
    /// `key.path=value` overrides of the base config (same syntax as `simulate --set`).
    pub set: Vec<String>,
    pub objective: Objective,
    /// Safety margin m: a candidate is feasible only if |e|/F < 1 − m everywhere, on every scenario.
    pub margin: f64,
    pub search: SearchConfig,
    pub scenarios: ScenarioConfig,
    pub validation: ValidationConfig,
    /// The minimum-torque benchmark (`[bound]`, its old name, is refused naming this one:
    /// [`TuneConfig::from_toml`]).
    pub benchmark: BenchmarkConfig,
    /// Ceilings on the job's size; written out only when raised, so a default config (and its
    /// checkpoint's hash) reads as before the table existed.
    #[serde(skip_serializing_if = "Limits::is_default")]
    pub limits: Limits,
    /// The falsification of each round's best point (`[falsify]`, see [`crate::falsify`]).
    pub falsify: crate::falsify::FalsifySettings,
    /// Counterexample-guided rounds (`[rounds]`, see [`crate::rounds`]).
    pub rounds: RoundsConfig,
    /// The statistical certificate of the final gains (`[certify]`).
    pub certify: CertifyConfig,
    /// Training scenarios beyond the drawn ones: the counterexamples earlier rounds added (a
    /// user may list scenarios of their own too). Each is a named deviation, like `[scenarios]`
    /// draws.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub counterexamples: Vec<Counterexample>,
}

/// `[limits]`: ceilings on the size of a tuning job, checked by [`Problem::new`](crate::problem::Problem::new) before anything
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

/// The largest values the `[limits]` ceilings may be raised to: each far above any job this
/// machine class could run, and small enough that the allocations sized by them cannot overflow.
const LIMITS_MAX: Limits =
    Limits { scenarios: 100_000_000, budget: 1_000_000_000, population: 100_000_000, rollout_steps: 1_000_000_000_000 };

impl Limits {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Every ceiling is at least 1 and at most [`LIMITS_MAX`]'s (a ceiling of 2⁶³ let a
    /// scenario count through that aborted the run allocating it).
    fn validate(&self) -> Result<(), TunerError> {
        let m = &LIMITS_MAX;
        for (key, value, max) in [
            ("scenarios", self.scenarios as u64, m.scenarios as u64),
            ("budget", self.budget, m.budget),
            ("population", self.population as u64, m.population as u64),
            ("rollout_steps", self.rollout_steps, m.rollout_steps),
        ] {
            if !(1..=max).contains(&value) {
                return Err(TunerError::invalid(format!("limits.{key}"), value, format!("1..={max}")));
            }
        }
        Ok(())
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

/// The minimum-torque benchmark (the crate `funnelbot-mintorque`) on the nominal scenario, solved after tuning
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

impl TuneConfig {
    /// Parse `tune.toml` text; a table under a name it had before a rename (`[bound]`, now
    /// `[benchmark]`) is refused with an error naming the new one.
    pub fn from_toml(text: &str, path: &std::path::Path) -> Result<Self, TunerError> {
        let parse =
            |message: String| TunerError::Parse { path: path.to_path_buf(), message: message.trim().to_string() };
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| parse(e.to_string()))?;
        if table.contains_key("bound") {
            return Err(TunerError::invalid(
                "bound",
                "a [bound] table",
                "[benchmark]: the table was renamed (same keys) and the old name is not read",
            ));
        }
        Self::deserialize(table).map_err(|e| parse(e.to_string()))
    }

    /// Whether the problem is posed on an n-joint arm: an `[arm]` table, or a `base` that names
    /// an arm preset.
    pub fn is_arm(&self) -> bool {
        self.arm.is_some() || self.base.as_deref().is_some_and(|b| funnelbot_env::arm::ARM_PRESET_NAMES.contains(&b))
    }

    /// How reports and messages name the base: the preset, `[arm]` for an arm given inline, or
    /// the family's default preset.
    pub fn base_label(&self) -> String {
        match (&self.base, &self.arm) {
            (Some(b), _) => b.clone(),
            (None, Some(_)) => "[arm]".into(),
            (None, None) => self.controller.default_base().into(),
        }
    }

    /// The same problem for another controller family: that family's base preset and default
    /// parameters unless it is the family already configured. An arm base is kept (the arm
    /// presets are PCC only: another family on one is refused naming the base's controller).
    pub fn for_family(mut self, family: Family) -> Self {
        if family != self.controller {
            if !self.is_arm() {
                self.base = None;
            }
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
            arm: None,
            set: Vec::new(),
            objective: Objective::RmsTorque,
            margin: 0.02,
            search: SearchConfig::default(),
            scenarios: ScenarioConfig::default(),
            validation: ValidationConfig::default(),
            benchmark: BenchmarkConfig::default(),
            limits: Limits::default(),
            falsify: crate::falsify::FalsifySettings::default(),
            rounds: RoundsConfig::default(),
            certify: CertifyConfig::default(),
            counterexamples: Vec::new(),
        }
    }
}

/// `[certify]`: after the rounds, `tune` draws N = ⌈ln(1/δ)/ε⌉ arms from the falsification box
/// and bounds the breach probability of the final gains ([`crate::falsify::certify`]). The
/// defaults are [`crate::falsify::CertifySettings`]'s: 2,764 draws, about 16 s of the default
/// problem on this project's 2-core VM.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CertifyConfig {
    /// Run it (default true).
    pub enabled: bool,
    /// The breach probability to certify, in (0, 1).
    pub epsilon: f64,
    /// One minus the confidence, in (0, 1).
    pub delta: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl Default for CertifyConfig {
    fn default() -> Self {
        let s = crate::falsify::CertifySettings::default();
        Self { enabled: true, epsilon: s.epsilon, delta: s.delta, seed: s.seed }
    }
}

impl CertifyConfig {
    /// The certificate's settings.
    pub fn settings(&self) -> crate::falsify::CertifySettings {
        crate::falsify::CertifySettings { epsilon: self.epsilon, delta: self.delta, seed: self.seed }
    }
}

/// A counterexample a round added to the training set (`[[counterexamples]]` of `tune.toml`):
/// its name and its point of the box as a table of its own, so an unknown key in it is refused
/// (the flattened [`Scenario`](crate::problem::Scenario) could not refuse one). The table is
/// `deviation` on a 2-link base and `arm_deviation` (one value per joint) on an arm base;
/// exactly one is given ([`crate::problem::Tunable::stored`] checks it against the base).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counterexample {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deviation: Option<Deviation>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_deviation: Option<funnelbot_env::arm::ArmDeviation>,
}

/// Most RK4 substeps per sample period anywhere in a tuning run (the simulation's own ceiling).
const MAX_SUBSTEPS: usize = 10_000;

impl TuneConfig {
    /// Check every field that does not need the base config; errors name the `tune.toml` key,
    /// the value and what is allowed. [`Problem::new`](crate::problem::Problem::new) calls it, then checks what depends on
    /// the base (parameter paths, the scenario box against the base, rollout length).
    pub fn validate(&self) -> Result<(), TunerError> {
        self.limits.validate()?;
        let (s, lim) = (&self.search, &self.limits);
        self.falsify.validate()?;
        if self.certify.enabled {
            self.certify.settings().validate()?;
        }
        self.rounds.validate()?;
        for (k, c) in self.counterexamples.iter().enumerate() {
            let Some(deviation) = &c.deviation else { continue };
            deviation.validate().map_err(|e| match e {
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
        let c = &s.converged;
        if !(c.tolerance.is_finite() && c.tolerance >= 0.0) {
            return Err(TunerError::invalid("search.converged.tolerance", c.tolerance, "finite and ≥ 0"));
        }
        if !(c.sigma.is_finite() && c.sigma > 0.0) {
            return Err(TunerError::invalid("search.converged.sigma", c.sigma, "finite and > 0 (σ/σ0)"));
        }
        if s.restarts > funnelbot_cmaes::MAX_IPOP_RESTARTS {
            let expected = format!("at most {} (λ doubles at each restart)", funnelbot_cmaes::MAX_IPOP_RESTARTS);
            return Err(TunerError::invalid("search.restarts", s.restarts, expected));
        }
        let mut seen = std::collections::HashSet::new();
        for p in &s.params {
            let field = format!("search.params[path = \"{}\"]", p.path);
            let key = path::parse(&p.path).map_err(|_| {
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

/// `[rounds]` of `tune.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoundsConfig {
    /// Most rounds (1 ..= 100); 0 switches the falsifier off (one CMA-ES run, as before
    /// counterexample rounds existed). Default 6.
    pub max: usize,
    /// Counterexamples added to the training set after a round: the worst distinct ones
    /// (1 ..= 100). Default 12.
    pub add: usize,
    /// CMA-ES evaluations of every round after the first (the first uses `search.budget`).
    /// Default 120: the warm start is near, and the default run stays under 3 minutes
    /// (a larger budget buys a little less torque).
    pub budget: u64,
    /// Simulations of a round's first, screening falsification (1 ..= falsify.budget; default
    /// 1000). A round whose screening finds counterexamples goes on with them; one whose
    /// screening finds nothing gets the full `falsify.budget` search, and only that decides
    /// "robust". Rounds with counterexamples (most of them) thus cost a third of a full search.
    pub screen_budget: u64,
    /// σ0 of the warm start of later rounds, in box units (the box is [0, 10] per parameter), in
    /// (0, 10]. Default 1.0: near the last round's point, which the new scenarios moved only a
    /// little.
    pub sigma0: f64,
}

impl Default for RoundsConfig {
    fn default() -> Self {
        Self { max: 6, add: 12, budget: 120, screen_budget: 1000, sigma0: 1.0 }
    }
}

impl RoundsConfig {
    /// Check every field; errors name `rounds.<field>`.
    pub fn validate(&self) -> Result<(), TunerError> {
        if self.max > 100 {
            return Err(TunerError::invalid("rounds.max", self.max, "0..=100 (0 switches the falsifier off)"));
        }
        if !(1..=100).contains(&self.add) {
            return Err(TunerError::invalid("rounds.add", self.add, "1..=100 counterexamples per round"));
        }
        if self.budget == 0 {
            return Err(TunerError::invalid("rounds.budget", 0, "at least 1 evaluation"));
        }
        if self.screen_budget == 0 {
            return Err(TunerError::invalid(
                "rounds.screen_budget",
                0,
                "at least 1 simulation (at most falsify.budget)",
            ));
        }
        if !(self.sigma0 > 0.0 && self.sigma0 <= 10.0) {
            return Err(TunerError::invalid("rounds.sigma0", self.sigma0, "in (0, 10], box units"));
        }
        Ok(())
    }
}

//! One serde schema for a whole simulation, read from TOML.
//!
//! Configs are layered (like safe-control-gym, but strict): a preset, optionally `extends =
//! "other-preset"` and `plant.preset = "scorbot-er4u"`, then user files, then `key.path=value`
//! overrides, merged table by table. A table whose `kind` changes is replaced, not merged.
//! Unknown keys are errors at every level (`deny_unknown_fields`). After merging, the config is
//! *resolved* (derived defaults made explicit: the controller's funnel, M_n, RBF centres) and
//! validated, once, by [`Resolved::new`]: the rollouts take only a [`Resolved`].
//! [`Config::to_toml`] prints the resolved config, which reloads to the same config.
//!
//! Hostile input: every table entering the layers (a file, a JSON dict, a `--set` path) is at
//! most [`MAX_PATH_DEPTH`] keys deep, checked without recursion before anything recursive (the
//! merge, serde, even dropping the table) touches it; a `--set` value is one line; and a serde
//! error inside an internally tagged table (`controller`, `funnel`, …), which serde reports
//! without the key ("invalid length 3 … in `controller`"), is located to its full path.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::actuator::ActuatorConfig;
use crate::check;
use crate::controller::ControllerConfig;
use crate::disturbance::DisturbanceConfig;
use crate::error::Error;
use crate::funnel::FunnelConfig;
use crate::plant::{Plant, PlantConfig};
use crate::presets;
use crate::rbf::RbfLayout;
use crate::reference::{Reference, ReferenceConfig};
use crate::sensor::SensorConfig;
use path::MAX_PATH_DEPTH;

pub mod path;
mod shape;

pub use shape::MAX_TABLE_KEYS;
use shape::{check_depth, check_width, too_deep};

/// The most worker threads a front end accepts (the CLIs' `--threads`, Python's `threads=`): more
/// only adds contention on any machine this tool runs on, and an unbounded count can exhaust the
/// process table. Defined here, the one crate every front end depends on.
pub const MAX_THREADS: usize = 1024;

/// Time semantics of a rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Controller at period T_s with zero-order hold; plant by RK4 substeps; adaptive laws
    /// advanced by Euler at the sample rate (what a real 1 kHz loop does).
    #[default]
    Sampled,
    /// Controller inside the ODE; adaptive-step Dormand-Prince 5(4); breach located as an event.
    Continuous,
}

/// Most control ticks of one sampled rollout (10⁶ s at 1 kHz; about 11 minutes of CPU at
/// today's speed): a larger `sim.duration / sim.sample_period` is refused up front.
pub const MAX_SIM_TICKS: u64 = 1_000_000_000;
/// Most rows of a logged trajectory (each row is about 30 numbers: 2.4 GB at this bound).
pub const MAX_LOG_ROWS: u64 = 10_000_000;
/// The continuous integrator's step budget is this many steps (accepted and rejected) per
/// simulated second, plus [`CONTINUOUS_STEPS_FLOOR`] ([`continuous_step_budget`]): about
/// 200–1,300 times what the §4.1 presets take (790–5,400 accepted steps per second), about 4 s of
/// computing per simulated second. A loop stiffer than that (a gain of 10⁸, say: nanosecond
/// steps, hours for a second) stops with a divergence record instead of running on.
pub const CONTINUOUS_STEPS_PER_SECOND: f64 = 1e6;
/// See [`CONTINUOUS_STEPS_PER_SECOND`].
pub const CONTINUOUS_STEPS_FLOOR: f64 = 1e5;

/// The most integrator steps (accepted and rejected) a continuous run of `duration` seconds takes
/// before it stops with a divergence (see [`CONTINUOUS_STEPS_PER_SECOND`]).
pub fn continuous_step_budget(duration: f64) -> f64 {
    CONTINUOUS_STEPS_FLOOR + CONTINUOUS_STEPS_PER_SECOND * duration
}

/// `[sim]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub mode: Mode,
    /// Length of the run (s).
    pub duration: f64,
    /// Controller period T_s (s), sampled mode.
    pub sample_period: f64,
    /// RK4 substeps per sample period, sampled mode; with `stable_substeps` a minimum.
    pub substeps: usize,
    /// Raise `substeps` until RK4 is stable on the stiffest mode of the plant (smooth Coulomb
    /// friction near rest plus back-EMF over the smallest inertia): h·λ_max ≤ 2.5, inside RK4's
    /// real-axis limit 2.785. Without it a 1 ms step on the Scorbot near a stretched elbow has
    /// h·λ ≈ 2.9 and the velocity jitters in the stick zone.
    pub stable_substeps: bool,
    /// Trajectory logging period (s); 0 logs nothing (metrics only). Sampled mode: a multiple
    /// of `sample_period`.
    pub log_period: f64,
    /// Relative tolerance of the adaptive integrator, continuous mode.
    pub rtol: f64,
    /// Absolute tolerance of the adaptive integrator, continuous mode.
    pub atol: f64,
    /// Largest step of the adaptive integrator (s).
    pub max_step: f64,
    /// Smallest step before the run is declared stuck (s).
    pub min_step: f64,
    /// Stop SMC/FSMC at the first breach too (PCC always stops: it is undefined outside).
    pub stop_on_breach: bool,
    /// |q̇| above this (rad/s) counts as divergence.
    pub max_velocity: f64,
    /// Seed of every random element (sensor noise, disturbance noise).
    pub seed: u64,
    /// Margin m of the graded violation metric ∫ Σ max(0, |e|/F − (1 − m))² dt (0 ≤ m < 1).
    pub violation_margin: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Sampled,
            duration: 10.0,
            sample_period: 1e-3,
            substeps: 1,
            stable_substeps: true,
            log_period: 0.01,
            rtol: 1e-8,
            atol: 1e-10,
            max_step: 1e-2,
            min_step: 1e-12,
            stop_on_breach: false,
            max_velocity: 1e3,
            seed: 0,
            violation_margin: 0.0,
        }
    }
}

/// `[initial]` section: q(0) = q_d(0) + error, q̇(0) = velocity.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialConfig {
    /// q(0) − q_d(0) (rad).
    pub error: [f64; 2],
    /// q̇(0) (rad/s).
    pub velocity: [f64; 2],
}

/// A complete simulation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub sim: SimConfig,
    #[serde(default)]
    pub plant: PlantConfig,
    #[serde(default = "default_actuator")]
    pub actuator: ActuatorConfig,
    #[serde(default = "default_sensor")]
    pub sensor: SensorConfig,
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    pub reference: ReferenceConfig,
    /// The specification funnel: the requirement the error must never leave.
    pub funnel: FunnelConfig,
    #[serde(default)]
    pub initial: InitialConfig,
    pub controller: ControllerConfig,
}

fn default_actuator() -> ActuatorConfig {
    ActuatorConfig::Ideal { torque_limit: [f64::INFINITY; 2] }
}

fn default_sensor() -> SensorConfig {
    SensorConfig::Exact
}

impl Config {
    /// A built-in preset, resolved and validated.
    pub fn preset(name: &str) -> Result<Resolved, Error> {
        Layers::preset(name)?.build()
    }

    /// A config from TOML text (it may `extends` a preset), resolved and validated.
    pub fn from_toml(text: &str) -> Result<Resolved, Error> {
        let mut layers = Layers::default();
        layers.push_toml(text)?;
        layers.build()
    }

    /// Deserialize a merged table, resolve and validate.
    pub fn from_table(table: Table) -> Result<Resolved, Error> {
        Resolved::new(deserialize(&table)?)
    }

    /// The resolved config as TOML (every value explicit); reloading it gives the same config.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# could not serialise the config: {e}\n"))
    }

    /// Make the derived defaults explicit: the PCC's own funnel (= spec), M_n, RBF layouts, and
    /// the RK4 substeps needed for stability. Idempotent. Run only by [`Resolved::new`].
    fn resolve(&mut self) -> Result<(), Error> {
        self.plant.validate("plant")?;
        Reference::validate(&self.reference, self.plant.length, "reference")?;
        check_reference_is_finite(&Reference::new(&self.reference, self.plant.length))?;
        self.funnel.validate("funnel")?;
        check::positive("sim.duration", self.sim.duration)?;
        if let ControllerConfig::Pcc { funnel, .. } = &mut self.controller
            && funnel.is_none()
        {
            *funnel = Some(self.funnel.clone());
        }
        let rbf_funnel = match &self.controller {
            ControllerConfig::Pcc { funnel: Some(f), .. } => f.clone(),
            _ => self.funnel.clone(),
        };
        let reference = Reference::new(&self.reference, self.plant.length);
        let nominal = Plant::nominal(&self.plant);
        let duration = self.sim.duration;
        self.controller.validate_rbf_size("controller")?;
        self.actuator.validate("actuator")?;
        check::positive("sim.sample_period", self.sim.sample_period)?;
        check::substeps("sim.substeps", self.sim.substeps)?;
        if self.sim.mode == Mode::Sampled && self.sim.stable_substeps {
            let actuator = crate::actuator::Actuator::new(&self.actuator, self.plant.gear_ratio);
            let rate = Plant::actual(&self.plant).stiffest_rate(actuator.damping());
            let need = (self.sim.sample_period * rate / 2.5).ceil().clamp(1.0, check::MAX_SUBSTEPS as f64) as usize;
            self.sim.substeps = self.sim.substeps.max(need);
        }
        if let Some((rbf, nominal_inertia)) = self.controller.resolvable_mut() {
            let r0 = reference.eval(0.0);
            if nominal_inertia.is_none() {
                let m = nominal.mass_matrix(Vector2::new(r0[0].q, r0[1].q));
                *nominal_inertia = Some([m[(0, 0)], m[(1, 1)]]);
            }
            if rbf.joints.is_none() {
                let n = ((duration / 1e-3).ceil() as usize).clamp(2000, 200_000);
                let (lo, hi) = reference.extent(duration, n);
                let funnels = rbf_funnel.joints();
                rbf.joints = Some([0, 1].map(|i| {
                    let (rho0, a) = (funnels[i].max_rho0(), funnels[i].max_decay());
                    RbfLayout::grid(
                        rbf.size,
                        (lo[i][0] - rho0, hi[i][0] + rho0),
                        (lo[i][1] - rho0 * a, hi[i][1] + rho0 * a),
                    )
                }));
            }
        }
        Ok(())
    }

    /// Check every rule; errors name the field, the value and the allowed range. Run only by
    /// [`Resolved::new`], after [`Config::resolve`].
    fn validate(&self) -> Result<(), Error> {
        let s = &self.sim;
        check::positive("sim.duration", s.duration)?;
        check::positive("sim.sample_period", s.sample_period)?;
        check::non_negative("sim.log_period", s.log_period)?;
        check::positive("sim.rtol", s.rtol)?;
        check::positive("sim.atol", s.atol)?;
        check::positive("sim.max_step", s.max_step)?;
        check::open_interval("sim.min_step", s.min_step, 0.0, s.max_step)?;
        check::positive("sim.max_velocity", s.max_velocity)?;
        if !(s.violation_margin >= 0.0 && s.violation_margin < 1.0) {
            return Err(Error::invalid("sim.violation_margin", s.violation_margin, "in [0, 1)"));
        }
        // Bounds that keep an absurd duration a clear error, not an abort on a failed
        // allocation of the trajectory or a run that never ends.
        if s.mode == Mode::Sampled && s.duration / s.sample_period > MAX_SIM_TICKS as f64 {
            return Err(Error::invalid(
                "sim.duration",
                s.duration,
                format!(
                    "at most {MAX_SIM_TICKS} sample periods (sim.duration / sim.sample_period, sim.sample_period = {})",
                    s.sample_period
                ),
            ));
        }
        if s.log_period > 0.0 && s.duration / s.log_period > MAX_LOG_ROWS as f64 {
            return Err(Error::invalid(
                "sim.log_period",
                s.log_period,
                format!(
                    "at most {MAX_LOG_ROWS} logged rows (sim.duration / sim.log_period; sim.duration = {}): a longer log period, or 0 for metrics only",
                    s.duration
                ),
            ));
        }
        if s.mode == Mode::Sampled {
            if s.sample_period > s.duration {
                return Err(Error::invalid(
                    "sim.sample_period",
                    s.sample_period,
                    format!("≤ sim.duration = {}", s.duration),
                ));
            }
            if s.log_period > 0.0 && check::whole_multiple(s.log_period, s.sample_period).is_none() {
                return Err(Error::invalid(
                    "sim.log_period",
                    s.log_period,
                    format!("0 or a whole multiple of sim.sample_period = {}", s.sample_period),
                ));
            }
        } else if !matches!(self.sensor, SensorConfig::Exact) {
            return Err(Error::invalid(
                "sensor.kind",
                "encoder",
                "`exact` in continuous mode (an encoder is a sampled device; use sim.mode = \"sampled\")",
            ));
        }
        self.plant.validate("plant")?;
        self.actuator.validate("actuator")?;
        self.sensor.validate("sensor")?;
        self.disturbance.validate("disturbance")?;
        Reference::validate(&self.reference, self.plant.length, "reference")?;
        self.funnel.validate("funnel")?;
        check::all_finite("initial.error", &self.initial.error)?;
        check::all_finite("initial.velocity", &self.initial.velocity)?;
        self.controller.validate("controller")?;
        let mut funnels = vec![("funnel", self.funnel.joints())];
        if let ControllerConfig::Pcc { funnel: Some(f), .. } = &self.controller {
            funnels.push(("controller.funnel", f.joints()));
        }
        for (name, joints) in funnels {
            for i in 0..2 {
                let e = self.initial.error[i];
                let (bound, _) = joints[i].bound(0.0, e);
                if !(e.abs() < bound) {
                    return Err(Error::InitialErrorOutsideFunnel {
                        joint: i + 1,
                        error: e,
                        bound,
                        funnel: name.into(),
                    });
                }
            }
        }
        Ok(())
    }
}

/// A config whose derived defaults are explicit and whose every rule holds: the only form the
/// rollouts ([`crate::simulate`], [`crate::SampledSim`], [`crate::step::Stepper`]) accept.
///
/// [`Resolved::new`] is its one constructor, and the one place where a config is resolved and
/// validated. A caller that perturbs a config (a scenario, an episode, a `--set` after loading)
/// edits a copy and resolves it again with [`Resolved::edit`] (or `into_inner`, change,
/// [`Resolved::new`]); the derived values already made explicit are kept, as resolution only
/// fills what is unset.
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved(Config);

impl Resolved {
    /// Resolve the derived defaults, then check every rule.
    pub fn new(mut cfg: Config) -> Result<Self, Error> {
        cfg.resolve()?;
        cfg.validate()?;
        Ok(Self(cfg))
    }

    /// A copy changed by `change`, resolved and validated again.
    pub fn edit(&self, change: impl FnOnce(&mut Config)) -> Result<Self, Error> {
        let mut cfg = self.0.clone();
        change(&mut cfg);
        Self::new(cfg)
    }

    /// The plain config, to change and resolve again.
    pub fn into_inner(self) -> Config {
        self.0
    }
}

impl std::ops::Deref for Resolved {
    type Target = Config;

    fn deref(&self) -> &Config {
        &self.0
    }
}

/// The largest |q_d(0)| (rad) of a reference. Far beyond any arm; above it the default RBF grid
/// around q_d (spacing ~ the funnel width) is lost in rounding (a width of 0 at 2e15 rad).
pub const MAX_REFERENCE_ANGLE: f64 = 1e9;

/// A reference whose q_d, q̇_d or q̈_d overflows at t = 0 (a sine's A ω² above f64::MAX, e.g.
/// `reference.omega = [1e200, 1e200]`) is refused: the first control command would be infinite
/// and the run would diverge before its first row. So is |q_d(0)| > [`MAX_REFERENCE_ANGLE`].
/// Large but finite references are run, and end in a divergence when they blow up.
fn check_reference_is_finite(reference: &Reference) -> Result<(), Error> {
    for (i, r) in reference.eval(0.0).iter().enumerate() {
        if !(r.q.is_finite() && r.dq.is_finite() && r.ddq.is_finite() && r.q.abs() <= MAX_REFERENCE_ANGLE) {
            return Err(Error::invalid(
                "reference",
                format!("q_d = {}, q̇_d = {}, q̈_d = {} at t = 0 for joint {}", r.q, r.dq, r.ddq, i + 1),
                format!(
                    "finite values, |q_d| ≤ {MAX_REFERENCE_ANGLE:e} rad (lower the amplitude, frequency or offset)"
                ),
            ));
        }
    }
    Ok(())
}

/// serde consumes what it reads, so this takes a copy; `table` stays for the error's location.
/// A table wider than any of the schema's cannot deserialise, so its width is checked on the
/// error path only, before the location search it would make slow.
fn deserialize(table: &Table) -> Result<Config, Error> {
    deserialize_table(table)
}

/// A merged table read into a schema (the 2-link [`Config`], the arm's `ArmConfig`); an error
/// names the full path of the key it is about ([`locate`]) and, for a table wider than any
/// schema could hold, the table ([`check_width`]).
pub(crate) fn deserialize_table<T: serde::de::DeserializeOwned>(table: &Table) -> Result<T, Error> {
    try_deserialize::<T>(table.clone()).map_err(|message| match check_width(table) {
        Err(wide) => wide,
        Ok(()) => Error::Parse { message: locate::<T>(table, message) },
    })
}

fn try_deserialize<T: serde::de::DeserializeOwned>(table: Table) -> Result<T, String> {
    Value::Table(table).try_into().map_err(|e: toml::de::Error| e.to_string().trim().to_string())
}

/// The error `message` of deserialising `table`, with the full path of the key it is about.
///
/// serde reads an internally tagged table (`kind = "pcc"`) through a buffer that forgets the
/// keys, so the error names only the outer table. The key is found by removing one key at a
/// time (the tag `kind` aside): the culprit is the key whose removal makes the table read, or
/// turns the error into "missing field" for that key (serde reports a bad value before a missing
/// field). The search descends into the culprit while it is a table. Only error paths pay for it.
fn locate<T: serde::de::DeserializeOwned>(table: &Table, message: String) -> String {
    let first_line = |m: &str| m.lines().next().unwrap_or_default().to_string();
    let original = first_line(&message);
    let missing = original.starts_with("missing field");
    let mut path: Vec<String> = Vec::new();
    'descend: while let Some(here) = table_at(table, &path) {
        for key in here.keys().filter(|k| *k != "kind") {
            let mut trial = table.clone();
            if let Some(t) = table_at_mut(&mut trial, &path) {
                t.remove(key);
            }
            let culprit = match try_deserialize::<T>(trial) {
                Ok(_) => true,
                // A missing field of this very table would also be reported when a required
                // key declared before it is removed: then only a table can hold the culprit.
                Err(e) => {
                    first_line(&e).starts_with(&format!("missing field `{key}`"))
                        && (!missing || here.get(key).is_some_and(Value::is_table))
                }
            };
            if culprit {
                path.push(key.clone());
                continue 'descend;
            }
        }
        break;
    }
    if path.len() < 2 {
        return message;
    }
    // toml appends "in `outer`" (on the same line or the next): the located path replaces it.
    let detail = original.split(" in `").next().unwrap_or(&original).trim_end().to_string();
    format!("`{}`: {detail}", path.join("."))
}

fn table_at<'a>(table: &'a Table, path: &[String]) -> Option<&'a Table> {
    path.iter().try_fold(table, |t, k| t.get(k)?.as_table())
}

fn table_at_mut<'a>(table: &'a mut Table, path: &[String]) -> Option<&'a mut Table> {
    path.iter().try_fold(table, |t, k| t.get_mut(k)?.as_table_mut())
}

/// The most characters of a parse error shown: toml quotes the offending line, which in hostile
/// input (a 50 000-key dotted path) is itself 100 kB.
const MAX_MESSAGE: usize = 600;

fn parse_error(e: impl std::fmt::Display) -> Error {
    let message = e.to_string().trim().to_string();
    let message = if message.chars().count() > MAX_MESSAGE {
        // Keep the first line (where) and the last (what).
        let first = message.lines().next().unwrap_or_default();
        let last = message.lines().last().unwrap_or_default();
        let cut = |s: &str| s.chars().take(MAX_MESSAGE / 2).collect::<String>();
        format!("{} … {}", cut(first), cut(last))
    } else {
        message
    };
    Error::Parse { message }
}

/// An override's value: [`document_value`], read as a lone TOML value first, which skips
/// building the document (every `rollout_batch` item pays for a few overrides; with one table
/// copy fewer in `build`, `cargo bench -p funnelbot-env --bench rollout --
/// setup_bench-pcc-1khz/layers` went from 33 to 20 µs). The document is read when the lone value
/// is not valid (a trailing `# comment`, say), and a test holds the two readings equal.
fn override_value(raw: &str) -> Value {
    raw.parse::<Value>().ok().unwrap_or_else(|| document_value(raw))
}

/// The rule for an override's value: the value of a `v = raw` TOML document, or `raw` itself as a
/// string when that is not valid TOML.
fn document_value(raw: &str) -> Value {
    match format!("v = {raw}").parse::<Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(Value::String(raw.into())),
        Err(_) => Value::String(raw.into()),
    }
}

/// A config under construction: TOML tables merged in order.
#[derive(Clone, Debug, Default)]
pub struct Layers {
    table: Table,
}

/// One TOML layer of a config and the name its errors carry (a file path, `config_toml`).
#[derive(Clone, Copy, Debug)]
pub struct ConfigText<'a> {
    pub name: &'a str,
    pub text: &'a str,
}

impl Layers {
    /// Sources → config: the preset (or the defaults), then each TOML text in order, then each
    /// `key.path=value` override. The one way every front end assembles a config: the CLIs,
    /// the Python bindings and the tuner's base. An error inside a text names that text.
    pub fn from_sources(
        preset: Option<&str>,
        texts: &[ConfigText<'_>],
        sets: &[impl AsRef<str>],
    ) -> Result<Self, Error> {
        let mut layers = match preset {
            Some(name) => Self::preset(name)?,
            None => Self::default(),
        };
        for t in texts {
            layers.push_toml(t.text).map_err(|e| Error::InSource { name: t.name.to_string(), error: Box::new(e) })?;
        }
        for s in sets {
            layers.set(s.as_ref())?;
        }
        Ok(layers)
    }

    /// Start from a built-in preset.
    pub fn preset(name: &str) -> Result<Self, Error> {
        let mut l = Self::default();
        l.push_table(expanded_preset(name)?)?;
        Ok(l)
    }

    /// Merge TOML text over what is there (its `extends` is expanded first).
    pub fn push_toml(&mut self, text: &str) -> Result<&mut Self, Error> {
        let t: Table = text.parse().map_err(parse_error)?;
        check_depth(&t)?;
        self.push_table(expand(t, 0)?)
    }

    /// Merge a table over what is there; refused when it is nested deeper than [`MAX_PATH_DEPTH`].
    pub fn push_table(&mut self, t: Table) -> Result<&mut Self, Error> {
        check_depth(&t)?;
        merge(&mut self.table, t);
        Ok(self)
    }

    /// Apply one `key.path=value` override; the value is read as TOML (`5`, `[1, 2]`, `true`,
    /// `"text"`), and as a bare string when it is not valid TOML (`--set controller.kind=smc`).
    /// A path may end in a 1-based index (`controller.k[2]=20`, the grammar of [`path`]): it sets
    /// one element of an array the layers already hold.
    /// The path has at most [`MAX_PATH_DEPTH`] keys; the value is one line (after a newline TOML
    /// would read another key, which would be dropped or, worse, set).
    pub fn set(&mut self, assignment: &str) -> Result<&mut Self, Error> {
        let (path, raw) = assignment.split_once('=').ok_or_else(|| Error::Parse {
            message: format!("override `{}` is not of the form key.path=value", clipped(assignment)),
        })?;
        let (path, raw) = (path.trim(), raw.trim());
        let keys: Vec<&str> = path.split('.').collect();
        if keys.len() > MAX_PATH_DEPTH {
            return Err(too_deep(&keys));
        }
        if raw.contains(['\n', '\r']) {
            return Err(Error::invalid(path, format!("{raw:?}"), "a value on one line (no newline)"));
        }
        let value = override_value(raw);
        if path.contains('[') {
            // An element of an array the layers already hold: `controller.k[2]=20`.
            path::set(&mut self.table, path, value)?;
            return Ok(self);
        }
        if keys.iter().any(|k| k.is_empty()) {
            return Err(Error::Parse { message: format!("override path `{path}` has an empty key") });
        }
        let mut nested = value;
        for k in keys.iter().rev() {
            let mut t = Table::new();
            t.insert((*k).to_string(), nested);
            nested = Value::Table(t);
        }
        if let Value::Table(t) = nested {
            let t = if keys.first() == Some(&"plant") && keys.get(1) == Some(&"preset") { expand(t, 0)? } else { t };
            merge(&mut self.table, t);
        }
        Ok(self)
    }

    /// The merged table (before resolution).
    pub fn table(&self) -> &Table {
        &self.table
    }

    /// The file an open-loop controller replays (`controller.torque_table` when
    /// `controller.kind = "open_loop"`), which the caller reads and hands to
    /// [`Layers::build_with_torque_table`]: data, not config. `Some("")` when the kind is open
    /// loop and no file is named; `None` for every other controller.
    pub fn torque_table_path(&self) -> Option<&str> {
        let controller = self.table.get("controller")?;
        let open_loop = controller.get("kind").and_then(Value::as_str) == Some("open_loop");
        open_loop.then(|| controller.get("torque_table").and_then(Value::as_str).unwrap_or_default())
    }

    /// Deserialize, resolve and validate.
    pub fn build(&self) -> Result<Resolved, Error> {
        self.build_with_torque_table(None)
    }

    /// Deserialize, attach an open-loop torque table (rows t, τ1, τ2; s, N·m, N·m) when given,
    /// resolve and validate. The table is data, not part of the TOML schema (`samples` is set by
    /// the caller that read the file or array), so it is attached between deserialisation and
    /// validation. Every front end (CLI, Python) builds its config here.
    pub fn build_with_torque_table(&self, torque_table: Option<Vec<[f64; 3]>>) -> Result<Resolved, Error> {
        let mut cfg = deserialize(&self.table)?;
        if let Some(rows) = torque_table {
            match &mut cfg.controller {
                ControllerConfig::OpenLoop { samples, .. } => *samples = rows,
                other => {
                    return Err(Error::invalid(
                        "controller.kind",
                        other.name(),
                        "`open_loop` when a torque table is given",
                    ));
                }
            }
        }
        Resolved::new(cfg)
    }
}

/// A built-in preset with its `extends` and `plant.preset` expanded, parsed once per process:
/// every rollout of a batch starts from its preset, and parsing and expanding the TOML each time
/// was a fifth of a rollout's set-up. The presets are compiled in, so the table of a name never
/// changes; errors (an unknown name) are not kept.
fn expanded_preset(name: &str) -> Result<Table, Error> {
    static EXPANDED: Mutex<BTreeMap<String, Arc<Table>>> = Mutex::new(BTreeMap::new());
    let cached = EXPANDED.lock().unwrap_or_else(PoisonError::into_inner).get(name).cloned();
    let table = match cached {
        Some(t) => t,
        None => {
            let t = Arc::new(expand(preset_table(name)?, 0)?);
            EXPANDED.lock().unwrap_or_else(PoisonError::into_inner).insert(name.to_string(), Arc::clone(&t));
            t
        }
    };
    Ok(Table::clone(&table))
}

fn preset_table(name: &str) -> Result<Table, Error> {
    let text = presets::text(name).ok_or_else(|| Error::UnknownPreset {
        what: "preset",
        name: name.into(),
        known: presets::names().join(", "),
    })?;
    text.parse().map_err(|e| Error::Parse { message: format!("preset `{name}`: {e}") })
}

/// Expand `extends = "preset"` (recursively) and `plant.preset = "..."` into plain tables.
fn expand(mut t: Table, depth: usize) -> Result<Table, Error> {
    if depth > 8 {
        return Err(Error::Parse { message: "`extends` chain deeper than 8 (a cycle?)".into() });
    }
    let mut out = match t.remove("extends") {
        None => Table::new(),
        Some(Value::String(base)) => expand(preset_table(&base)?, depth + 1)?,
        Some(other) => {
            return Err(Error::invalid("extends", other, "the name of a preset (a string)"));
        }
    };
    if let Some(Value::Table(plant)) = t.get_mut("plant")
        && let Some(p) = plant.remove("preset")
    {
        let base = match p.as_str() {
            Some("scorbot-paper") => PlantConfig::scorbot_paper(),
            Some("scorbot-er4u") => PlantConfig::scorbot_er4u(),
            _ => {
                return Err(Error::UnknownPreset {
                    what: "plant preset",
                    name: p.to_string(),
                    known: "scorbot-paper, scorbot-er4u".into(),
                });
            }
        };
        let mut base = Table::try_from(base).map_err(parse_error)?;
        merge(&mut base, std::mem::take(plant));
        *plant = base;
    }
    merge(&mut out, t);
    Ok(out)
}

/// Recursive merge; `over` wins. A table whose `kind` changes is replaced whole.
pub fn merge(base: &mut Table, over: Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(Value::Table(b)), Value::Table(o)) => {
                let kind_changed = matches!((b.get("kind"), o.get("kind")), (Some(x), Some(y)) if x != y);
                if kind_changed {
                    *b = o;
                } else {
                    merge(b, o);
                }
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// `text` for an error message: whole up to 80 characters, else its first 60 and its length, so a
/// hostile 100 kB input does not become a 100 kB message.
fn clipped(text: &str) -> String {
    if text.chars().count() <= 80 {
        return text.to_string();
    }
    let head: String = text.chars().take(60).collect();
    format!("{head}… ({} characters)", text.chars().count())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Same kind and same value; floats by their bits (NaN included), which `==` cannot do.
    fn same(a: &Value, b: &Value) -> bool {
        match (a, b) {
            (Value::Float(x), Value::Float(y)) => x.to_bits() == y.to_bits(),
            (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y)),
            (Value::Table(x), Value::Table(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|((kx, x), (ky, y))| kx == ky && same(x, y))
            }
            _ => a == b,
        }
    }

    #[rustfmt::skip] // a table, not one value per line
    const VALUES: &[&str] = &[
        "5", "-0.0", "+1.5", "1e3", "1E-300", "1_000", "0x1F", "0o17", "0b101", "01", "1.", ".5", "1e",
        "inf", "+inf", "-inf", "nan", "-nan", "9223372036854775807", "9223372036854775808", "true",
        "false", "True", "\"pcc\"", "'literal'", "\"\"", "\"unterminated", "smc", "open_loop", "a b",
        "[1, 2]", "[1,2,]", "[ 1 , 2 ]", "[[1, 2], [3, 4]]", "[1, \"a\"]", "[]", "[", "]", "{}",
        "{ kind = \"symmetric\" }", "{a=1,b=[2]}", "{a=1,}", "1979-05-27", "1979-05-27T07:32:00Z",
        "07:32:00", "5 # a comment", "[1, 2] # note", "\"a\" \"b\"", "5, x = 3", "=", "", " ", "#",
        "\"tab\tinside\"", "1 2", "-", "+", "0.1e+2", "3.14_15",
        "\"\"\"multi\"\"\"", "'''lit'''", "\"\\u00e9\"", "\"a\\\"b\"", "{a.b = 1}", "{ }", "[ ]",
        "[\t1\t]", "[1,[2,{a=3}]]", "-0x1", "1__0", "1e+01", "0.0e0", "1979-05-27 07:32:00", "a.b",
    ];

    #[test]
    fn an_override_value_reads_as_its_document_would() {
        for raw in VALUES {
            let (got, want) = (override_value(raw), document_value(raw));
            assert!(same(&got, &want), "{raw:?}: {got:?} against the document's {want:?}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// Random strings of TOML's punctuation, digits and letters, and random joins of the
        /// values above, read the same both ways.
        #[test]
        fn random_override_values_read_as_their_documents_would(
            raw in prop_oneof![
                "[-+0-9a-fnixobe_.,:# \\[\\]{}=\"'tT]{0,12}",
                prop::collection::vec(prop::sample::select(VALUES), 1..4).prop_map(|v| v.join(" ")),
                prop::collection::vec(prop::sample::select(VALUES), 1..4).prop_map(|v| format!("[{}]", v.join(","))),
            ]
        ) {
            let raw = raw.trim();
            let (got, want) = (override_value(raw), document_value(raw));
            prop_assert!(same(&got, &want), "{:?}: {:?} against the document's {:?}", raw, got, want);
        }
    }
}

//! `arm.toml`: the closed loop of an n-joint arm as a user writes it. Every per-joint array has
//! one entry per joint of the chain; a wrong length is refused naming the field and the length
//! expected.
//!
//! ```toml
//! arm = "puma560"                  # a chain preset, or a [chain] table (ChainConfig)
//! [controller]
//! kind = "pcc"
//! c = [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
//! k = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
//! adaptation = { gamma = 10.0, eta = 0.1, eta_sigma = 1.0, eta_sigma_prime = 0.1 }
//! [funnel]
//! kind = "symmetric"
//! rho0 = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
//! rho_inf = [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
//! decay = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
//! [reference]
//! kind = "sine"
//! amplitude = [0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
//! omega = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
//! ```

use serde::{Deserialize, Serialize};

use crate::chain::{Chain, ChainConfig};
use crate::check;
use crate::controller::{AdaptationConfig, SdotVariant};
use crate::disturbance::Sinusoid;
use crate::error::Error;
use crate::funnel::{Envelope, Funnel};
use crate::rbf::RbfLayout;
use crate::sensor::SensorConfig;

use super::task::TaskReference;

/// The whole closed loop of an n-joint arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// A chain preset (`puma560`, `scorbot-er4u-5axis`, `scorbot-2link`); or give `[chain]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm: Option<String>,
    /// The chain itself (a DH table or an `origin` table); or name a preset in `arm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chain: Option<ChainConfig>,
    pub controller: ArmController,
    /// The spec funnel, which a PCC also enforces.
    pub funnel: ArmFunnel,
    pub reference: ArmReference,
    #[serde(default)]
    pub actuator: ArmActuator,
    #[serde(default = "exact")]
    pub sensor: SensorConfig,
    #[serde(default)]
    pub disturbance: ArmDisturbance,
    #[serde(default)]
    pub initial: ArmInitial,
    #[serde(default)]
    pub sim: ArmSimSettings,
}

fn exact() -> SensorConfig {
    SensorConfig::Exact
}

/// The decentralised controller of every joint: the law's per-joint gains and the parts every
/// law has (adaptive laws, RBF networks, nominal inertias).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmController {
    /// Prescribed-performance controller, enforcing the spec funnel.
    Pcc {
        c: Vec<f64>,
        k: Vec<f64>,
        #[serde(default)]
        sdot: SdotVariant,
        adaptation: AdaptationConfig,
        #[serde(default)]
        rbf: ArmRbf,
        /// M_n,i (kg·m²); default: M_ii of the nominal chain at q_d(0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<Vec<f64>>,
    },
    /// Sliding-mode baseline.
    Smc {
        c: Vec<f64>,
        k: Vec<f64>,
        /// γ_s of the switching term γ_s sat(r/φ); empty: 0 (off) on every joint.
        #[serde(default)]
        switching_gain: Vec<f64>,
        /// φ of sat(r/φ); empty: 0.01 on every joint.
        #[serde(default)]
        boundary_layer: Vec<f64>,
        adaptation: AdaptationConfig,
        #[serde(default)]
        rbf: ArmRbf,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<Vec<f64>>,
    },
    /// Finite-time terminal sliding-mode baseline.
    Fsmc {
        beta: Vec<f64>,
        gamma: Vec<f64>,
        zeta: Vec<f64>,
        k1: Vec<f64>,
        k2: Vec<f64>,
        adaptation: AdaptationConfig,
        #[serde(default)]
        rbf: ArmRbf,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        nominal_inertia: Option<Vec<f64>>,
    },
}

/// RBF networks of the joints: a `size` grid per joint sized from the reference and the funnel
/// (the 2-link rule), or explicit layouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmRbf {
    #[serde(default = "default_size")]
    pub size: [usize; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<RbfLayout>>,
}

fn default_size() -> [usize; 2] {
    [5, 5]
}

impl Default for ArmRbf {
    fn default() -> Self {
        Self { size: default_size(), joints: None }
    }
}

/// Parts every law has, borrowed.
pub(crate) struct ArmCommon<'a> {
    pub adaptation: &'a AdaptationConfig,
    pub rbf: &'a ArmRbf,
    pub nominal_inertia: Option<&'a [f64]>,
}

impl ArmController {
    pub fn name(&self) -> &'static str {
        match self {
            ArmController::Pcc { .. } => "pcc",
            ArmController::Smc { .. } => "smc",
            ArmController::Fsmc { .. } => "fsmc",
        }
    }

    pub(crate) fn common(&self) -> ArmCommon<'_> {
        match self {
            ArmController::Pcc { adaptation, rbf, nominal_inertia, .. }
            | ArmController::Smc { adaptation, rbf, nominal_inertia, .. }
            | ArmController::Fsmc { adaptation, rbf, nominal_inertia, .. } => {
                ArmCommon { adaptation, rbf, nominal_inertia: nominal_inertia.as_deref() }
            }
        }
    }

    fn validate(&self, n: usize) -> Result<(), Error> {
        let gains: Vec<(&str, &[f64])> = match self {
            ArmController::Pcc { c, k, .. } => vec![("c", c), ("k", k)],
            ArmController::Smc { c, k, switching_gain, boundary_layer, .. } => {
                let mut g = vec![("c", c.as_slice()), ("k", k.as_slice())];
                if !switching_gain.is_empty() {
                    g.push(("switching_gain", switching_gain));
                }
                if !boundary_layer.is_empty() {
                    g.push(("boundary_layer", boundary_layer));
                }
                g
            }
            ArmController::Fsmc { beta, gamma, zeta, k1, k2, .. } => {
                vec![("beta", beta), ("gamma", gamma), ("zeta", zeta), ("k1", k1), ("k2", k2)]
            }
        };
        for (name, v) in &gains {
            let field = format!("controller.{name}");
            per_joint(&field, v, n)?;
            for (i, x) in v.iter().enumerate() {
                let f = format!("{field}[{}]", i + 1);
                match *name {
                    "switching_gain" => check::non_negative(&f, *x)?,
                    "gamma" => check::open_interval(&f, *x, 1.0, 2.0)?,
                    "zeta" => check::open_interval(&f, *x, 0.0, 1.0)?,
                    _ => check::positive(&f, *x)?,
                }
            }
        }
        let common = self.common();
        common.adaptation.validate("controller.adaptation")?;
        if let Some(m) = common.nominal_inertia {
            per_joint("controller.nominal_inertia", m, n)?;
            for (i, x) in m.iter().enumerate() {
                check::positive(format_args!("controller.nominal_inertia[{}]", i + 1), *x)?;
            }
        }
        let [a, b] = common.rbf.size;
        if !(1..=64).contains(&a) || !(1..=64).contains(&b) {
            return Err(Error::invalid("controller.rbf.size", format!("[{a}, {b}]"), "two grid sizes in 1..=64"));
        }
        if let Some(layouts) = &common.rbf.joints
            && layouts.len() != n
        {
            return Err(length_error("controller.rbf.joints", layouts.len(), n));
        }
        Ok(())
    }
}

/// The spec funnel of every joint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmFunnel {
    /// |e_i| < F_i(t).
    Symmetric { rho0: Vec<f64>, rho_inf: Vec<f64>, decay: Vec<f64> },
    /// −F_n,i(t) < e_i < F_p,i(t).
    Asymmetric { upper: ArmEnvelope, lower: ArmEnvelope },
}

/// One side's envelopes, per joint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmEnvelope {
    pub rho0: Vec<f64>,
    pub rho_inf: Vec<f64>,
    pub decay: Vec<f64>,
}

impl ArmEnvelope {
    fn joint(&self, i: usize) -> Envelope {
        Envelope { rho0: self.rho0[i], rho_inf: self.rho_inf[i], decay: self.decay[i] }
    }

    fn validate(&self, path: &str, n: usize) -> Result<(), Error> {
        per_joint(&format!("{path}.rho0"), &self.rho0, n)?;
        per_joint(&format!("{path}.rho_inf"), &self.rho_inf, n)?;
        per_joint(&format!("{path}.decay"), &self.decay, n)?;
        (0..n).try_for_each(|i| crate::funnel::check_envelope(path, i + 1, &self.joint(i)))
    }
}

impl ArmFunnel {
    /// The per-joint funnels (after validation: one per joint).
    pub fn joints(&self) -> Vec<Funnel> {
        match self {
            ArmFunnel::Symmetric { rho0, rho_inf, decay } => (0..rho0.len())
                .map(|i| Funnel::Symmetric {
                    envelope: Envelope { rho0: rho0[i], rho_inf: rho_inf[i], decay: decay[i] },
                })
                .collect(),
            ArmFunnel::Asymmetric { upper, lower } => (0..upper.rho0.len())
                .map(|i| Funnel::Asymmetric { upper: upper.joint(i), lower: lower.joint(i) })
                .collect(),
        }
    }

    fn validate(&self, n: usize) -> Result<(), Error> {
        match self {
            ArmFunnel::Symmetric { rho0, rho_inf, decay } => {
                ArmEnvelope { rho0: rho0.clone(), rho_inf: rho_inf.clone(), decay: decay.clone() }.validate("funnel", n)
            }
            ArmFunnel::Asymmetric { upper, lower } => {
                upper.validate("funnel.upper", n)?;
                lower.validate("funnel.lower", n)
            }
        }
    }
}

/// The reference of every joint (joint space).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmReference {
    /// q_d,i = offset_i + A_i sin(ω_i t + φ_i).
    Sine {
        amplitude: Vec<f64>,
        /// ω_i (rad/s).
        omega: Vec<f64>,
        /// φ_i (rad); empty: 0.
        #[serde(default)]
        phase: Vec<f64>,
        /// Offsets (rad); empty: 0.
        #[serde(default)]
        offset: Vec<f64>,
    },
    /// A quintic rest-to-rest move from `start` to `end` over `move_time` from `t_start`.
    PointToPoint {
        start: Vec<f64>,
        end: Vec<f64>,
        #[serde(default)]
        t_start: f64,
        move_time: f64,
    },
    /// A path of the tool point in the base frame through inverse kinematics (`task.rs`).
    Task(TaskReference),
}

impl ArmReference {
    fn validate(&self, n: usize) -> Result<(), Error> {
        match self {
            ArmReference::Sine { amplitude, omega, phase, offset } => {
                for (name, v, optional) in [
                    ("amplitude", amplitude, false),
                    ("omega", omega, false),
                    ("phase", phase, true),
                    ("offset", offset, true),
                ] {
                    let field = format!("reference.{name}");
                    if !(optional && v.is_empty()) {
                        per_joint(&field, v, n)?;
                    }
                    check::all_finite(&field, v)?;
                }
            }
            ArmReference::PointToPoint { start, end, t_start, move_time } => {
                per_joint("reference.start", start, n)?;
                per_joint("reference.end", end, n)?;
                check::all_finite("reference.start", start)?;
                check::all_finite("reference.end", end)?;
                check::non_negative("reference.t_start", *t_start)?;
                check::positive("reference.move_time", *move_time)?;
            }
            // Checked with the chain when the run is built (`TaskRef::new`).
            ArmReference::Task(_) => {}
        }
        Ok(())
    }
}

/// How each joint's command reaches it. The gear ratio of a DC motor is the chain's
/// (`links[i].gear_ratio`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmActuator {
    /// τ = clamp(τ_cmd, ±τ_max); `torque_limit` empty: none.
    Ideal {
        #[serde(default)]
        torque_limit: Vec<f64>,
    },
    /// τ_i = k_τ,i V_i − B_e,i q̇_i with k_τ = N K_t / R, B_e = N² K_t K_b / R, |V_i| ≤ V_max,i.
    DcMotor { torque_constant: Vec<f64>, back_emf_constant: Vec<f64>, resistance: Vec<f64>, voltage_limit: Vec<f64> },
}

impl Default for ArmActuator {
    fn default() -> Self {
        ArmActuator::Ideal { torque_limit: Vec::new() }
    }
}

impl ArmActuator {
    fn validate(&self, n: usize) -> Result<(), Error> {
        match self {
            ArmActuator::Ideal { torque_limit } => {
                if !torque_limit.is_empty() {
                    per_joint("actuator.torque_limit", torque_limit, n)?;
                }
                for (i, l) in torque_limit.iter().enumerate() {
                    if !(*l > 0.0) {
                        return Err(Error::invalid(
                            format!("actuator.torque_limit[{}]", i + 1),
                            l,
                            "> 0 (inf for none)",
                        ));
                    }
                }
            }
            ArmActuator::DcMotor { torque_constant, back_emf_constant, resistance, voltage_limit } => {
                for (name, v) in [
                    ("torque_constant", torque_constant),
                    ("back_emf_constant", back_emf_constant),
                    ("resistance", resistance),
                    ("voltage_limit", voltage_limit),
                ] {
                    let field = format!("actuator.{name}");
                    per_joint(&field, v, n)?;
                    for (i, x) in v.iter().enumerate() {
                        let f = format!("{field}[{}]", i + 1);
                        if name == "back_emf_constant" {
                            check::non_negative(&f, *x)?
                        } else {
                            check::positive(&f, *x)?
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// External torque F_d on the joints: a scale, sinusoids (joint from 1), band-limited noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmDisturbance {
    pub scale: f64,
    pub sines: Vec<Sinusoid>,
    pub noise: Option<ArmNoise>,
}

impl Default for ArmDisturbance {
    fn default() -> Self {
        Self { scale: 1.0, sines: Vec::new(), noise: None }
    }
}

/// A sum of `tones` sinusoids per joint with random frequencies below `bandwidth_hz` and random
/// phases, of standard deviation `std[i]` (seeded by `sim.seed`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmNoise {
    pub std: Vec<f64>,
    pub bandwidth_hz: f64,
    #[serde(default = "default_tones")]
    pub tones: usize,
}

fn default_tones() -> usize {
    32
}

impl ArmDisturbance {
    fn validate(&self, n: usize) -> Result<(), Error> {
        check::finite("disturbance.scale", self.scale)?;
        for (k, s) in self.sines.iter().enumerate() {
            let at = |f: &str| format!("disturbance.sines[{}].{f}", k + 1);
            if !(1..=n).contains(&s.joint) {
                return Err(Error::invalid(at("joint"), s.joint, format!("a joint in 1..={n}")));
            }
            check::finite(at("amplitude"), s.amplitude)?;
            check::finite(at("omega"), s.omega)?;
            check::finite(at("phase"), s.phase)?;
        }
        if let Some(noise) = &self.noise {
            per_joint("disturbance.noise.std", &noise.std, n)?;
            for (i, s) in noise.std.iter().enumerate() {
                check::non_negative(format_args!("disturbance.noise.std[{}]", i + 1), *s)?;
            }
            check::positive("disturbance.noise.bandwidth_hz", noise.bandwidth_hz)?;
            if !(1..=4096).contains(&noise.tones) {
                return Err(Error::invalid("disturbance.noise.tones", noise.tones, "1..=4096"));
            }
        }
        Ok(())
    }
}

/// The initial state relative to the reference: q(0) = q_d(0) + `error`, q̇(0) = `velocity`
/// (each empty: zero).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmInitial {
    pub error: Vec<f64>,
    pub velocity: Vec<f64>,
}

/// The sampled loop's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmSimSettings {
    /// Simulated time (s).
    pub duration: f64,
    /// Controller period T_s (s).
    pub sample_period: f64,
    /// RK4 steps per period; 0: enough for the stiffest friction and back-EMF damping.
    pub substeps: usize,
    /// Seed of the sensor noise and the disturbance noise.
    pub seed: u64,
    /// Trajectory row every this many seconds (0: metrics only).
    pub log_period: f64,
    /// |q̇_i| above this (rad/s) ends the run as a divergence.
    pub max_velocity: f64,
    /// Stop at the first spec breach (a PCC always does: it is undefined outside its funnel).
    pub stop_on_breach: bool,
    /// Margin m of the graded violation metric ∫ Σ_i max(0, |e_i|/F_i − (1 − m))² dt
    /// (0 ≤ m < 1), the 2-link `sim.violation_margin`.
    pub violation_margin: f64,
}

impl Default for ArmSimSettings {
    fn default() -> Self {
        Self {
            duration: 10.0,
            sample_period: 1e-3,
            substeps: 0,
            seed: 0,
            log_period: 0.0,
            max_velocity: 1e3,
            stop_on_breach: false,
            // The 2-link default, so a margin left out means the same in both loops.
            violation_margin: crate::config::SimConfig::default().violation_margin,
        }
    }
}

/// The longest run, in controller ticks: a typo'd duration is an error, not a run that never ends.
pub const MAX_ARM_TICKS: f64 = 1e9;

impl ArmSimSettings {
    fn validate(&self) -> Result<(), Error> {
        check::positive("sim.duration", self.duration)?;
        check::positive("sim.sample_period", self.sample_period)?;
        let ticks = self.duration / self.sample_period;
        if !(ticks <= MAX_ARM_TICKS) {
            return Err(Error::invalid(
                "sim.duration",
                self.duration,
                format!("at most {MAX_ARM_TICKS:e} controller periods of sim.sample_period = {}", self.sample_period),
            ));
        }
        if self.substeps > check::MAX_SUBSTEPS {
            return Err(Error::invalid("sim.substeps", self.substeps, format!("0..={}", check::MAX_SUBSTEPS)));
        }
        check::non_negative("sim.log_period", self.log_period)?;
        let max = crate::config::MAX_LOG_ROWS;
        if self.log_period > 0.0 && self.duration / self.log_period.max(self.sample_period) > max as f64 {
            return Err(Error::invalid(
                "sim.log_period",
                self.log_period,
                format!(
                    "at most {max} logged rows (sim.duration / sim.log_period; sim.duration = {}): a longer log period, or 0 for metrics only",
                    self.duration
                ),
            ));
        }
        check::positive("sim.max_velocity", self.max_velocity)?;
        // The 2-link check's range and wording (`Config::validate`), so a margin is valid in
        // one loop exactly when it is in the other.
        if !(self.violation_margin >= 0.0 && self.violation_margin < 1.0) {
            return Err(Error::invalid("sim.violation_margin", self.violation_margin, "in [0, 1)"));
        }
        Ok(())
    }
}

pub(crate) fn length_error(field: &str, got: usize, n: usize) -> Error {
    Error::invalid(field, format!("{got} values"), format!("{n} (one per joint of the chain)"))
}

/// A per-joint array must have one entry per joint.
pub(crate) fn per_joint(field: &str, v: &[f64], n: usize) -> Result<(), Error> {
    if v.len() != n { Err(length_error(field, v.len(), n)) } else { Ok(()) }
}

impl ArmConfig {
    /// Read `arm.toml` text (unknown keys refused) and check it.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let cfg: ArmConfig = toml::from_str(text).map_err(|e| Error::Parse { message: e.to_string() })?;
        cfg.chain_config()?;
        Ok(cfg)
    }

    /// The chain's description: the preset `arm` or the table `[chain]`, exactly one.
    pub fn chain_config(&self) -> Result<ChainConfig, Error> {
        match (&self.arm, &self.chain) {
            (Some(name), None) => ChainConfig::preset(name),
            (None, Some(c)) => Ok(c.clone()),
            (Some(name), Some(_)) => Err(Error::invalid(
                "arm",
                format!("\"{name}\""),
                "either a preset in `arm` or a [chain] table, not both",
            )),
            (None, None) => Err(Error::invalid("arm", "missing", "a chain preset name or a [chain] table")),
        }
    }

    /// Every field checked against the chain's joint count n; errors name the field.
    pub fn validate(&self, chain: &Chain) -> Result<(), Error> {
        let n = chain.n_joints();
        self.controller.validate(n)?;
        self.funnel.validate(n)?;
        self.reference.validate(n)?;
        self.actuator.validate(n)?;
        self.sensor.validate("sensor")?;
        self.disturbance.validate(n)?;
        for (name, v) in [("initial.error", &self.initial.error), ("initial.velocity", &self.initial.velocity)] {
            if !v.is_empty() {
                per_joint(name, v, n)?;
            }
            check::all_finite(name, v)?;
        }
        self.sim.validate()
    }
}

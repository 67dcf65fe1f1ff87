//! The paper's decentralised controllers on any serial arm: the sampled closed loop of an
//! n-joint [`Chain`](crate::chain::Chain) (1 ≤ n ≤ 7) with PCC, SMC or FSMC on every joint (each
//! from its own joint's signals), RBF networks and adaptive laws, symmetric or asymmetric
//! funnels, per-joint sine or point-to-point references or a tool-point path, ideal or DC-motor actuators (the
//! chain's gear ratios), encoders and disturbances (`docs/model.md` §Any serial arm).
//!
//! ```
//! use funnelbot_env::arm::{ArmConfig, simulate_arm};
//!
//! let cfg = ArmConfig::preset("puma560-pcc")?;
//! let run = simulate_arm(&cfg)?;
//! assert!(run.metrics.completed && run.metrics.breach.is_none());
//! # Ok::<(), funnelbot_env::Error>(())
//! ```
//!
//! Layout, each module naming only those above it: `task` (task-space references by inverse
//! kinematics, a leaf), `config` (`arm.toml`, validated against the chain's joint count),
//! `deviation` (a point of the uncertainty box and how it changes a config), `metrics` (what a
//! rollout reports), `parts` (reference, actuator, sensor and disturbance per joint), `sim` (the
//! loop),
//! `step` (the episode logic of the arm's RL envs, over `sim`), and here the presets and the
//! 2-link mapping.
//!
//! This is the general engine beside the 2-link one, not yet behind it: the 2-link presets, their
//! batched lanes and the Scorbot Gymnasium envs run the closed-form 2-link loop ([`crate::sim`]);
//! the falsifier, the tuner and the arm envs run this one for any chain, many rollouts at once on
//! its own batched lanes ([`crate::batch::simulate_arm_batch`], which drives the tick in three
//! parts: [`ArmSim`]'s start of a tick, the lanes' integration, its end). [`ArmConfig::from_resolved`]
//! maps a 2-link config onto this engine, and the tests hold the two to 1e-9 rad over whole
//! closed-loop rollouts (except where the loop itself is chaotic: `docs/model.md` §Any serial arm).

mod config;
mod deviation;
mod metrics;
mod parts;
mod sim;
pub mod step;
mod task;

pub use config::{
    ArmActuator, ArmConfig, ArmController, ArmDisturbance, ArmEnvelope, ArmFunnel, ArmInitial, ArmNoise, ArmRbf,
    ArmReference, ArmSimSettings, MAX_ARM_TICKS,
};
pub use deviation::ArmDeviation;
pub use metrics::{ArmMetrics, ArmRollout, ArmTrajectory, JointLimitHit};
pub(crate) use parts::Held;
pub(crate) use sim::HeldTick;
pub use sim::{ArmSim, simulate_arm};
pub use task::{KNOT_STEP, MAX_KNOTS, MIN_SINGULAR_RATIO, TaskPath, TaskReference};

use crate::chain::ChainConfig;
use crate::config::{ConfigText, Layers, Resolved};
use crate::controller::ControllerConfig;
use crate::error::Error;
use crate::funnel::FunnelConfig;
use crate::reference::ReferenceConfig;

/// The built-in arm loops.
pub const ARM_PRESET_NAMES: [&str; 2] = ["puma560-pcc", "scorbot-er4u-5axis-pcc"];

const PUMA560_PCC: &str = include_str!("presets/puma560-pcc.toml");
const SCORBOT5_PCC: &str = include_str!("presets/scorbot-er4u-5axis-pcc.toml");

/// A built-in loop's `arm.toml` text.
pub fn preset_text(name: &str) -> Result<&'static str, Error> {
    match name {
        "puma560-pcc" => Ok(PUMA560_PCC),
        "scorbot-er4u-5axis-pcc" => Ok(SCORBOT5_PCC),
        other => Err(Error::UnknownPreset {
            what: "arm preset",
            name: other.to_string(),
            known: ARM_PRESET_NAMES.join(", "),
        }),
    }
}

fn parse_text(text: &str) -> Result<toml::Table, Error> {
    text.parse().map_err(|e: toml::de::Error| Error::Parse { message: e.to_string().trim().to_string() })
}

impl ArmConfig {
    /// A built-in loop ([`ARM_PRESET_NAMES`]).
    pub fn preset(name: &str) -> Result<Self, Error> {
        Self::from_toml(preset_text(name)?)
    }

    /// Sources → arm config, as [`crate::Layers::from_sources`] for the 2-link config: the preset
    /// (or nothing), then each TOML text merged over it table by table, then each
    /// `key.path=value` override (one grammar: `controller.k[2]=80` sets one joint's gain). An
    /// error inside a text names the text; an error of the merged config names the key's full
    /// path. The result is checked against its chain (every per-joint length).
    pub fn from_sources(
        preset: Option<&str>,
        texts: &[ConfigText<'_>],
        sets: &[impl AsRef<str>],
    ) -> Result<Self, Error> {
        if let (None, [one], []) = (preset, texts, sets) {
            // One text as written: a schema error points at its line.
            let in_source = |e| Error::InSource { name: one.name.to_string(), error: Box::new(e) };
            let cfg = Self::from_toml(one.text).map_err(in_source)?;
            cfg.validate(&crate::chain::Chain::actual(&cfg.chain_config()?)?)?;
            return Ok(cfg);
        }
        let mut layers = Layers::default();
        if let Some(name) = preset {
            layers.push_table(parse_text(preset_text(name)?)?)?;
        }
        for t in texts {
            let table =
                parse_text(t.text).map_err(|e| Error::InSource { name: t.name.to_string(), error: Box::new(e) })?;
            layers.push_table(table)?;
        }
        if !sets.is_empty() {
            // A tagged section the sources leave to its default (a preset without `[actuator]`)
            // gets that default's `kind` first, so that `--set actuator.torque_limit=[…]` edits
            // the ideal actuator it has rather than a table without a `kind` (a `--set` of the
            // kind replaces it).
            let mut defaults = toml::Table::new();
            for (key, kind) in [("actuator", "ideal"), ("sensor", "exact")] {
                if !layers.table().contains_key(key) {
                    let mut t = toml::Table::new();
                    t.insert("kind".into(), toml::Value::String(kind.into()));
                    defaults.insert(key.into(), toml::Value::Table(t));
                }
            }
            if !defaults.is_empty() {
                layers.push_table(defaults)?;
            }
        }
        for s in sets {
            layers.set(s.as_ref())?;
        }
        Self::from_table(layers.table())
    }

    /// A merged `arm.toml` table → arm config, checked against its chain (every per-joint
    /// length); an error names the key's full path. What [`ArmConfig::from_sources`] ends with,
    /// and what the tuner builds each candidate with.
    pub fn from_table(table: &toml::Table) -> Result<Self, Error> {
        let cfg: ArmConfig = crate::config::deserialize_table(table)?;
        cfg.validate(&crate::chain::Chain::actual(&cfg.chain_config()?)?)?;
        Ok(cfg)
    }

    /// A resolved 2-link config as an arm loop on the 2-link chain
    /// ([`ChainConfig::from_plant`]) with the same controller (its resolved M_n and RBF
    /// layouts), funnel, reference, actuator, sensor, disturbance, initial state and settings.
    /// A circle reference becomes a task-space circle of the tip on the IK branch of its start.
    /// Refused, naming the field, for what the arm engine does not have: an open-loop controller, a PCC funnel other than the spec funnel, the continuous mode.
    pub fn from_resolved(cfg: &Resolved) -> Result<Self, Error> {
        let v2 = |a: [f64; 2]| a.to_vec();
        let unsupported = |field: &str, value: &str, why: &str| Err(Error::invalid(field, value, why));
        if cfg.sim.mode != crate::config::Mode::Sampled {
            return unsupported("sim.mode", "continuous", "\"sampled\" (the arm engine is the sampled loop)");
        }
        let common = cfg.controller.common();
        let rbf = |c: &crate::controller::Common<'_>| ArmRbf {
            size: c.rbf.size,
            joints: c.rbf.joints.as_ref().map(|j| j.to_vec()),
        };
        let controller = match &cfg.controller {
            ControllerConfig::Pcc { c, k, sdot, funnel, adaptation, nominal_inertia, .. } => {
                if funnel.as_ref() != Some(&cfg.funnel) {
                    return unsupported("controller.funnel", "a funnel of its own", "the spec funnel [funnel]");
                }
                ArmController::Pcc {
                    c: v2(*c),
                    k: v2(*k),
                    sdot: *sdot,
                    adaptation: adaptation.clone(),
                    rbf: rbf(common.as_ref().expect("feedback")),
                    nominal_inertia: nominal_inertia.map(v2),
                }
            }
            ControllerConfig::Smc { c, k, switching_gain, boundary_layer, adaptation, nominal_inertia, .. } => {
                ArmController::Smc {
                    c: v2(*c),
                    k: v2(*k),
                    switching_gain: v2(*switching_gain),
                    boundary_layer: v2(*boundary_layer),
                    adaptation: adaptation.clone(),
                    rbf: rbf(common.as_ref().expect("feedback")),
                    nominal_inertia: nominal_inertia.map(v2),
                }
            }
            ControllerConfig::Fsmc { beta, gamma, zeta, k1, k2, adaptation, nominal_inertia, .. } => {
                ArmController::Fsmc {
                    beta: v2(*beta),
                    gamma: v2(*gamma),
                    zeta: v2(*zeta),
                    k1: v2(*k1),
                    k2: v2(*k2),
                    adaptation: adaptation.clone(),
                    rbf: rbf(common.as_ref().expect("feedback")),
                    nominal_inertia: nominal_inertia.map(v2),
                }
            }
            ControllerConfig::OpenLoop { .. } => {
                return unsupported("controller.kind", "open_loop", "pcc, smc or fsmc");
            }
        };
        let funnel = match &cfg.funnel {
            FunnelConfig::Symmetric { rho0, rho_inf, decay } => {
                ArmFunnel::Symmetric { rho0: v2(*rho0), rho_inf: v2(*rho_inf), decay: v2(*decay) }
            }
            FunnelConfig::Asymmetric { upper, lower } => {
                let side = |e: &crate::funnel::EnvelopeConfig| ArmEnvelope {
                    rho0: v2(e.rho0),
                    rho_inf: v2(e.rho_inf),
                    decay: v2(e.decay),
                };
                ArmFunnel::Asymmetric { upper: side(upper), lower: side(lower) }
            }
        };
        let reference = match &cfg.reference {
            ReferenceConfig::Sine { amplitude, omega, phase, offset } => ArmReference::Sine {
                amplitude: v2(*amplitude),
                omega: v2(*omega),
                phase: v2(*phase),
                offset: v2(*offset),
            },
            ReferenceConfig::PointToPoint { start, end, t_start, move_time } => ArmReference::PointToPoint {
                start: v2(*start),
                end: v2(*end),
                t_start: *t_start,
                move_time: *move_time,
            },
            // The plant's (x, y) are the chain base frame's (y, x) (`ChainConfig::from_plant`):
            // the circle x_c + R cos, y_c + R sin lies in the base frame's x–y plane with its
            // cosine along y and its sine along x; the elbow branch is the one the IK at t = 0
            // starts on.
            ReferenceConfig::Circle { centre, radius, omega, phase, elbow } => {
                let start = crate::reference::Reference::new(&cfg.reference, cfg.plant.length).eval(0.0);
                let _ = elbow;
                ArmReference::Task(TaskReference {
                    path: TaskPath::Circle {
                        centre: [centre[1], centre[0], 0.0],
                        radius: *radius,
                        omega: *omega,
                        phase: *phase,
                        u: [0.0, 1.0, 0.0],
                        v: [1.0, 0.0, 0.0],
                    },
                    tool: [0.0; 3],
                    joints: vec![1, 2],
                    axes: vec![1, 2],
                    posture: vec![start[0].q, start[1].q],
                })
            }
        };
        let actuator = match &cfg.actuator {
            crate::actuator::ActuatorConfig::Ideal { torque_limit } => {
                ArmActuator::Ideal { torque_limit: v2(*torque_limit) }
            }
            crate::actuator::ActuatorConfig::DcMotor {
                torque_constant,
                back_emf_constant,
                resistance,
                voltage_limit,
            } => ArmActuator::DcMotor {
                torque_constant: vec![*torque_constant; 2],
                back_emf_constant: vec![*back_emf_constant; 2],
                resistance: vec![*resistance; 2],
                voltage_limit: vec![*voltage_limit; 2],
            },
        };
        let d = &cfg.disturbance;
        let disturbance = ArmDisturbance {
            scale: d.scale,
            sines: d.sines.clone(),
            noise: d.noise.as_ref().map(|n| ArmNoise { std: v2(n.std), bandwidth_hz: n.bandwidth_hz, tones: n.tones }),
        };
        Ok(ArmConfig {
            arm: None,
            chain: Some(ChainConfig::from_plant(&cfg.plant)),
            controller,
            funnel,
            reference,
            actuator,
            sensor: cfg.sensor.clone(),
            disturbance,
            initial: ArmInitial { error: v2(cfg.initial.error), velocity: v2(cfg.initial.velocity) },
            sim: ArmSimSettings {
                duration: cfg.sim.duration,
                sample_period: cfg.sim.sample_period,
                substeps: cfg.sim.substeps,
                seed: cfg.sim.seed,
                log_period: cfg.sim.log_period,
                max_velocity: cfg.sim.max_velocity,
                stop_on_breach: cfg.sim.stop_on_breach,
                violation_margin: cfg.sim.violation_margin,
            },
        })
    }
}

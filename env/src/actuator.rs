//! Actuators: how the controller's torque command reaches the joint.
//!
//! - `ideal`: τ = clamp(τ_cmd, ±τ_max).
//! - `dc_motor` (paper eq. (50), with the back-EMF corrected to N², see `docs/decisions.md` D-2):
//!   τ_i = k_τ,i V_i − B_e,i q̇_i, k_τ = N K_t / R, B_e = N² K_t K_b / R, |V_i| ≤ V_max.
//!   The controller's τ is turned into a voltage by inverting this model with the *measured*
//!   velocity, the voltage saturates and is held; the joint then feels the torque of that voltage
//!   at its *true* velocity, continuously (back-EMF acts inside the sample period).

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::lanes::Lanes;

fn unlimited() -> [f64; 2] {
    [f64::INFINITY; 2]
}

/// `[actuator]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ActuatorConfig {
    Ideal {
        /// Torque limit per joint (N·m); `inf` for none.
        #[serde(default = "unlimited")]
        torque_limit: [f64; 2],
    },
    DcMotor {
        /// Motor torque constant K_t (N·m/A).
        torque_constant: f64,
        /// Back-EMF constant K_b (V·s/rad).
        back_emf_constant: f64,
        /// Armature resistance R (Ω).
        resistance: f64,
        /// Supply limit V_max (V).
        voltage_limit: f64,
    },
}

impl ActuatorConfig {
    /// The paper's motor: K_t = K_b = 0.0182, R = 0.83 Ω, 12 V.
    pub fn paper_motor() -> Self {
        ActuatorConfig::DcMotor {
            torque_constant: 0.0182,
            back_emf_constant: 0.0182,
            resistance: 0.83,
            voltage_limit: 12.0,
        }
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        match self {
            ActuatorConfig::Ideal { torque_limit } => {
                for (i, l) in torque_limit.iter().enumerate() {
                    if !(*l > 0.0) {
                        return Err(Error::invalid(format!("{path}.torque_limit[{}]", i + 1), l, "> 0 (inf for none)"));
                    }
                }
            }
            ActuatorConfig::DcMotor { torque_constant, back_emf_constant, resistance, voltage_limit } => {
                check::positive(format_args!("{path}.torque_constant"), *torque_constant)?;
                check::non_negative(format_args!("{path}.back_emf_constant"), *back_emf_constant)?;
                check::positive(format_args!("{path}.resistance"), *resistance)?;
                check::positive(format_args!("{path}.voltage_limit"), *voltage_limit)?;
            }
        }
        Ok(())
    }
}

/// What the actuator holds over a sample period: a torque (ideal) or a voltage (motor).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Drive {
    /// Held torque (N·m) or voltage (V) per joint.
    pub input: [f64; 2],
    /// Whether each joint's command hit its limit.
    pub saturated: [bool; 2],
}

/// Runtime actuator.
#[derive(Clone, Debug, PartialEq)]
pub enum Actuator {
    Ideal { limit: [f64; 2] },
    Motor { k_tau: [f64; 2], b_e: [f64; 2], v_max: f64, k_b_n: [f64; 2], r: f64 },
}

/// [`Actuator`]s of one kind on SIMD lanes (per joint, one column per lane).
#[derive(Clone, Debug, Default)]
pub(crate) struct ActuatorLanes {
    motor: bool,
    limit: [Lanes; 2],
    k_tau: [Lanes; 2],
    b_e: [Lanes; 2],
    v_max: Lanes,
    k_b_n: [Lanes; 2],
    r: Lanes,
}

impl ActuatorLanes {
    pub(crate) fn new(motor: bool) -> Self {
        Self { motor, ..Self::default() }
    }

    /// Put `a` (of this kind) into lane `l`.
    pub(crate) fn set(&mut self, l: usize, a: &Actuator) {
        match *a {
            Actuator::Ideal { limit } => (self.limit[0][l], self.limit[1][l]) = (limit[0], limit[1]),
            Actuator::Motor { k_tau, b_e, v_max, k_b_n, r } => {
                for i in 0..2 {
                    (self.k_tau[i][l], self.b_e[i][l], self.k_b_n[i][l]) = (k_tau[i], b_e[i], k_b_n[i]);
                }
                (self.v_max[l], self.r[l]) = (v_max, r);
            }
        }
    }

    #[inline(always)]
    pub(crate) fn get(&self, l: usize) -> Actuator {
        let pair = |x: &[Lanes; 2]| [x[0][l], x[1][l]];
        if self.motor {
            Actuator::Motor {
                k_tau: pair(&self.k_tau),
                b_e: pair(&self.b_e),
                v_max: self.v_max[l],
                k_b_n: pair(&self.k_b_n),
                r: self.r[l],
            }
        } else {
            Actuator::Ideal { limit: pair(&self.limit) }
        }
    }
}

impl Actuator {
    /// `gear_ratio` comes from the plant (the same N reflects the rotor inertia).
    pub fn new(cfg: &ActuatorConfig, gear_ratio: [f64; 2]) -> Self {
        match *cfg {
            ActuatorConfig::Ideal { torque_limit } => Actuator::Ideal { limit: torque_limit },
            ActuatorConfig::DcMotor { torque_constant: kt, back_emf_constant: kb, resistance: r, voltage_limit } => {
                Actuator::Motor {
                    k_tau: gear_ratio.map(|n| n * kt / r),
                    b_e: gear_ratio.map(|n| n * n * kt * kb / r),
                    v_max: voltage_limit,
                    k_b_n: gear_ratio.map(|n| n * kb),
                    r,
                }
            }
        }
    }

    /// Velocity damping the actuator adds at the joint (B_e for the motor, 0 for ideal).
    pub fn damping(&self) -> [f64; 2] {
        match self {
            Actuator::Ideal { .. } => [0.0; 2],
            Actuator::Motor { b_e, .. } => *b_e,
        }
    }

    /// True for the DC motor (the trajectory then carries voltages).
    pub fn has_voltage(&self) -> bool {
        matches!(self, Actuator::Motor { .. })
    }

    /// Turn a torque command into the held input, using the measured velocity.
    #[inline]
    pub fn command(&self, tau: [f64; 2], dq_measured: [f64; 2]) -> Drive {
        let mut d = Drive::default();
        for i in 0..2 {
            let (raw, lim) = match self {
                Actuator::Ideal { limit } => (tau[i], limit[i]),
                Actuator::Motor { k_tau, b_e, v_max, .. } => ((tau[i] + b_e[i] * dq_measured[i]) / k_tau[i], *v_max),
            };
            d.saturated[i] = raw.abs() > lim;
            d.input[i] = raw.clamp(-lim, lim);
        }
        d
    }

    /// Torque at the joint for a held input at the true velocity.
    #[inline]
    pub fn torque(&self, input: [f64; 2], dq: Vector2<f64>) -> Vector2<f64> {
        match self {
            Actuator::Ideal { .. } => Vector2::new(input[0], input[1]),
            Actuator::Motor { k_tau, b_e, .. } => {
                Vector2::new(k_tau[0] * input[0] - b_e[0] * dq[0], k_tau[1] * input[1] - b_e[1] * dq[1])
            }
        }
    }

    /// Electrical power drawn from the supply, Σ V_i I_i with I = (V − N K_b q̇)/R (W); zero for
    /// the ideal actuator.
    #[inline]
    pub fn power(&self, input: [f64; 2], dq: Vector2<f64>) -> f64 {
        match self {
            Actuator::Ideal { .. } => 0.0,
            Actuator::Motor { k_b_n, r, .. } => (0..2).map(|i| input[i] * (input[i] - k_b_n[i] * dq[i]) / r).sum(),
        }
    }
}

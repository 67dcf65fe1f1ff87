//! The n-joint loop's pieces besides the chain and the controllers: reference, actuator, sensor
//! and disturbance, each the 2-link piece's model applied joint by joint, with the same
//! floating-point operations (and, for the seeded noise, the same draws in the same order), so
//! that a 2-joint arm runs the 2-link loop's numbers.

use super::config::{ArmActuator, ArmDisturbance, ArmReference};
use super::task::{KNOT_STEP, TaskRef};
use crate::chain::{Chain, JointVector, MAX_JOINTS};
use crate::dense::ReferenceBound;
use crate::error::Error;
use crate::lanes::{Packed, Real};
use crate::math;
use crate::reference::JointRef;
use crate::sensor::{Encoder, SensorConfig};

/// q_d, q̇_d, q̈_d of every joint (entries beyond n unused).
pub(crate) type Refs = [JointRef; MAX_JOINTS];

/// An evaluable reference.
pub(crate) struct ArmRef {
    cfg: ArmReference,
    n: usize,
    task: Option<TaskRef>,
    /// Per joint, what the dense-time margin needs of q_d.
    dense: [ReferenceBound; MAX_JOINTS],
}

impl ArmRef {
    /// `chain` is the controller's nominal model (a task reference's inverse kinematics).
    pub(crate) fn new(cfg: &ArmReference, chain: &Chain, duration: f64) -> Result<Self, Error> {
        let task = match cfg {
            ArmReference::Task(t) => Some(TaskRef::new(t, chain, duration)?),
            _ => None,
        };
        let n = chain.n_joints();
        let mut dense = [ReferenceBound::default(); MAX_JOINTS];
        for (i, bound) in dense.iter_mut().enumerate().take(n) {
            *bound = match cfg {
                ArmReference::Sine { amplitude, omega, .. } => ReferenceBound::sine(amplitude[i], omega[i]),
                ArmReference::PointToPoint { start, end, t_start, move_time } => {
                    ReferenceBound::quintic(end[i] - start[i], *t_start, *move_time)
                }
                ArmReference::Task(_) => match &task {
                    Some(task) => ReferenceBound::estimated(task.knot_angles(i), KNOT_STEP),
                    None => ReferenceBound::default(),
                },
            };
        }
        Ok(Self { cfg: cfg.clone(), n, task, dense })
    }

    /// The Hermite remainder the reference adds to joint `i`'s dense-time margin over
    /// [t_a, t_a + T] (rad).
    #[inline(always)]
    pub(crate) fn dense_slack(&self, i: usize, t_a: f64, period: f64) -> f64 {
        self.dense[i].slack(t_a, period)
    }

    /// The reference at time t (the 2-link `Reference::eval`, joint by joint).
    pub(crate) fn eval(&self, t: f64) -> Refs {
        let mut out = [JointRef::default(); MAX_JOINTS];
        match &self.cfg {
            ArmReference::Task(_) => {
                if let Some(task) = &self.task {
                    task.eval(t, &mut out);
                }
            }
            ArmReference::Sine { amplitude, omega, phase, offset } => {
                for (i, r) in out.iter_mut().enumerate().take(self.n) {
                    let (p, o) = (phase.get(i).copied().unwrap_or(0.0), offset.get(i).copied().unwrap_or(0.0));
                    let (s, c) = math::sin_cos(omega[i] * t + p);
                    let (a, w) = (amplitude[i], omega[i]);
                    *r = JointRef { q: o + a * s, dq: a * w * c, ddq: -a * w * w * s };
                }
            }
            ArmReference::PointToPoint { start, end, t_start, move_time } => {
                let (s, ds, dds) = crate::reference::quintic(t, *t_start, *move_time);
                for (i, r) in out.iter_mut().enumerate().take(self.n) {
                    let d = end[i] - start[i];
                    *r = JointRef { q: start[i] + d * s, dq: d * ds, ddq: d * dds };
                }
            }
        }
        out
    }

    /// Lowest and highest (q_d, q̇_d) of each joint over [0, duration] at `samples` + 1 instants
    /// (the RBF grids' extent).
    pub(crate) fn extent(&self, duration: f64, samples: usize) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let (mut lo, mut hi) = (vec![[f64::INFINITY; 2]; self.n], vec![[f64::NEG_INFINITY; 2]; self.n]);
        for s in 0..=samples {
            let r = self.eval(duration * s as f64 / samples as f64);
            for i in 0..self.n {
                lo[i] = [lo[i][0].min(r[i].q), lo[i][1].min(r[i].dq)];
                hi[i] = [hi[i][0].max(r[i].q), hi[i][1].max(r[i].dq)];
            }
        }
        (lo, hi)
    }
}

/// The held actuator input of one period: torque (ideal) or voltage (DC motor) per joint.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ArmDrive {
    pub input: JointVector,
    pub saturated: [bool; MAX_JOINTS],
}

/// Per-joint actuators.
pub(crate) enum ArmAct {
    Ideal { limit: JointVector },
    Motor { k_tau: JointVector, b_e: JointVector, v_max: JointVector },
}

impl ArmAct {
    /// From the config and the chain's gear ratios.
    pub(crate) fn new(cfg: &ArmActuator, gear_ratio: &[f64]) -> Self {
        let n = gear_ratio.len();
        let vector = |f: &dyn Fn(usize) -> f64| {
            let mut v = JointVector::zeros();
            (0..n).for_each(|i| v[i] = f(i));
            v
        };
        match cfg {
            ArmActuator::Ideal { torque_limit } => {
                Self::Ideal { limit: vector(&|i| torque_limit.get(i).copied().unwrap_or(f64::INFINITY)) }
            }
            ArmActuator::DcMotor { torque_constant: kt, back_emf_constant: kb, resistance: r, voltage_limit } => {
                Self::Motor {
                    k_tau: vector(&|i| gear_ratio[i] * kt[i] / r[i]),
                    b_e: vector(&|i| gear_ratio[i] * gear_ratio[i] * kt[i] * kb[i] / r[i]),
                    v_max: vector(&|i| voltage_limit[i]),
                }
            }
        }
    }

    /// Back-EMF damping B_e per joint (0 for an ideal actuator).
    pub(crate) fn damping(&self) -> JointVector {
        match self {
            Self::Ideal { .. } => JointVector::zeros(),
            Self::Motor { b_e, .. } => *b_e,
        }
    }

    /// The input that realises `tau` at the measured velocity, saturated.
    pub(crate) fn command(&self, n: usize, tau: &JointVector, dq_measured: &JointVector) -> ArmDrive {
        let mut d = ArmDrive::default();
        for i in 0..n {
            let (raw, lim) = match self {
                Self::Ideal { limit } => (tau[i], limit[i]),
                Self::Motor { k_tau, b_e, v_max } => ((tau[i] + b_e[i] * dq_measured[i]) / k_tau[i], v_max[i]),
            };
            d.saturated[i] = raw.abs() > lim;
            d.input[i] = raw.clamp(-lim, lim);
        }
        d
    }

    /// The input `input` held over a period, as a torque law of the true velocity.
    #[inline]
    pub(crate) fn held(&self, input: &JointVector) -> Held {
        match self {
            Self::Ideal { .. } => {
                Held { motor: false, input: *input, k_tau: JointVector::zeros(), b_e: JointVector::zeros() }
            }
            Self::Motor { k_tau, b_e, .. } => Held { motor: true, input: *input, k_tau: *k_tau, b_e: *b_e },
        }
    }
}

/// The actuators' torque over one period with their input held: the input itself (ideal
/// actuators) or K_τ V − B_e q̇ at the true velocity (DC motors), per joint. Generic over the
/// number type, so that the batched engine holds [`LANES`](crate::lanes::LANES) rollouts' inputs
/// in one (all of one kind).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Held<T: Real = f64> {
    motor: bool,
    input: JointVector<T>,
    k_tau: JointVector<T>,
    b_e: JointVector<T>,
}

impl<T: Real> Held<T> {
    /// The joint torque at the true velocity `dq`.
    #[inline(always)]
    pub(crate) fn torque(&self, dq: &JointVector<T>) -> JointVector<T> {
        if self.motor { self.k_tau.component_mul(&self.input) - self.b_e.component_mul(dq) } else { self.input }
    }
}

impl Held<Packed> {
    /// Zero inputs of one kind of actuator (DC motors or not) in every lane.
    pub(crate) fn lanes(motor: bool) -> Self {
        let z = JointVector::zeros();
        Held { motor, input: z, k_tau: z, b_e: z }
    }

    /// Lane `l` becomes `held` (of this one's kind).
    #[inline]
    pub(crate) fn set_lane(&mut self, l: usize, held: &Held) {
        debug_assert_eq!(self.motor, held.motor, "one kind of actuator per batch");
        for i in 0..held.input.len() {
            self.input[i].0[l] = held.input[i];
            self.k_tau[i].0[l] = held.k_tau[i];
            self.b_e[i].0[l] = held.b_e[i];
        }
    }
}

/// What the joint controllers read.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ArmMeasurement {
    pub q: JointVector,
    pub dq: JointVector,
}

/// An exact sensor, or per-joint encoders: the 2-link sensor's [`Encoder`] (same constants,
/// same noise stream), joint by joint.
#[allow(clippy::large_enum_variant)] // one per rollout; boxing would add an indirection per tick
pub(crate) enum ArmSensor {
    Exact,
    Encoder { encoder: Encoder, last: Option<ArmMeasurement> },
}

impl ArmSensor {
    pub(crate) fn new(cfg: &SensorConfig, sample_period: f64, seed: u64) -> Self {
        match *cfg {
            SensorConfig::Exact => Self::Exact,
            SensorConfig::Encoder { resolution, velocity_cutoff_hz, noise_std } => Self::Encoder {
                encoder: Encoder::new(resolution, velocity_cutoff_hz, noise_std, sample_period, seed),
                last: None,
            },
        }
    }

    pub(crate) fn measure(&mut self, n: usize, q: &JointVector, dq: &JointVector) -> ArmMeasurement {
        match self {
            Self::Exact => ArmMeasurement { q: *q, dq: *dq },
            Self::Encoder { encoder, last } => {
                let mut qm = JointVector::zeros();
                for i in 0..n {
                    qm[i] = encoder.quantise(q[i]);
                }
                let m = match last {
                    None => ArmMeasurement { q: qm, dq: *dq },
                    Some(prev) => {
                        let mut v = JointVector::zeros();
                        for i in 0..n {
                            v[i] = encoder.velocity(qm[i], prev.q[i], prev.dq[i]);
                        }
                        ArmMeasurement { q: qm, dq: v }
                    }
                };
                *last = Some(m);
                m
            }
        }
    }
}

/// F_d(t) as a sum of sinusoids per joint (the configured ones and the noise's tones).
#[derive(Default)]
pub(crate) struct ArmDist {
    /// (joint, amplitude, ω, phase).
    terms: Vec<(usize, f64, f64, f64)>,
}

impl ArmDist {
    pub(crate) fn new(cfg: &ArmDisturbance, seed: u64) -> Self {
        let noise = cfg.noise.as_ref().map(|n| (&n.std[..], n.bandwidth_hz, n.tones));
        Self { terms: crate::disturbance::terms(cfg.scale, &cfg.sines, noise, seed) }
    }

    /// F_d at t0, t0 + δ, …, t0 + (len − 1) δ into `out` (the 2-link disturbance's grid).
    pub(crate) fn eval_grid(&self, t0: f64, delta: f64, out: &mut [JointVector]) {
        out.iter_mut().for_each(|o| *o = JointVector::zeros());
        crate::disturbance::add_grid(&self.terms, None, t0, delta, out);
    }
}

//! The plant side of the benchmark: the one-interval map Φ_k of a scenario and what the guesses
//! need from its dynamics, for the 2-link arm ([`TwoLinkModel`], the closed-form model through
//! the env's [`Interval`]) and for any serial arm ([`ArmModel`], the chain through
//! [`ArmSim::open_loop_period`]). Both are the env's own sampled integrator, so a replay of τ*
//! through the env follows the benchmark's trajectory.
//!
//! A state is (q, q̇) as `[q_1 … q_J, q̇_1 … q̇_J]`, J the problem's joint slots: 2 for the
//! 2-link arm, [`MAX_JOINTS`] for an arm, whose slots past its n joints stay zero.

use funnelbot_env::Interval;
use funnelbot_env::actuator::Actuator;
use funnelbot_env::arm::ArmSim;
use funnelbot_env::chain::{JointVector, MAX_JOINTS};
use funnelbot_env::disturbance::Disturbance;
use funnelbot_env::plant::Plant;
use nalgebra::Vector2;

/// One scenario's dynamics as the transcription uses them; J joint slots, X = 2J states.
pub(super) trait Dynamics<const J: usize, const X: usize>: Sync {
    /// x_{k+1} = Φ_k(x_k, τ_k): the torque command τ_k held over grid interval k.
    fn step(&self, k: usize, x: [f64; X], tau: [f64; J]) -> [f64; X];

    /// The torque that makes the arm move with (q, q̇, q̈) at time t against the disturbance
    /// there: M q̈ + C q̇ + G + F_f + F_d (the first rollout's plan).
    fn inverse_dynamics(&self, t: f64, q: [f64; J], dq: [f64; J], ddq: [f64; J]) -> [f64; J];

    /// The friction torque F_f(q̇) (the continuation's torque correction).
    fn friction(&self, dq: [f64; J]) -> [f64; J];
}

/// The 2-link arm: the closed-form plant, its actuator and disturbance.
pub(super) struct TwoLinkModel {
    pub(super) plant: Plant,
    pub(super) actuator: Actuator,
    pub(super) disturbance: Disturbance,
    /// Controller periods per grid interval and their length (s).
    pub(super) samples: usize,
    pub(super) period: f64,
    /// RK4 steps per period.
    pub(super) substeps: usize,
    /// DC motor in sampled mode: the voltage is held over each period.
    pub(super) hold_voltage: bool,
}

impl Dynamics<2, 4> for TwoLinkModel {
    /// The env's own sampled-interval integrator ([`Interval`], what `SampledSim` advances every
    /// tick with) over each controller period, with an exact sensor.
    fn step(&self, k: usize, x: [f64; 4], tau: [f64; 2]) -> [f64; 4] {
        let (mut q, mut dq) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
        let interval = Interval {
            plant: &self.plant,
            disturbance: &self.disturbance,
            period: self.period,
            substeps: self.substeps,
        };
        let mut grid = Vec::with_capacity(2 * self.substeps + 1);
        for s in 0..self.samples {
            let t0 = (k * self.samples + s) as f64 * self.period;
            let input = if self.hold_voltage { self.actuator.command(tau, [dq[0], dq[1]]).input } else { tau };
            let torque = |dq: Vector2<f64>| {
                if self.hold_voltage { self.actuator.torque(input, dq) } else { Vector2::new(input[0], input[1]) }
            };
            (q, dq) = interval.advance(t0, (q, dq), torque, &mut grid, |_| {});
        }
        [q[0], q[1], dq[0], dq[1]]
    }

    fn inverse_dynamics(&self, t: f64, q: [f64; 2], dq: [f64; 2], ddq: [f64; 2]) -> [f64; 2] {
        let d = self.disturbance.eval(t);
        let tau = self.plant.inverse_dynamics(q.into(), dq.into(), ddq.into());
        [tau[0] + d[0], tau[1] + d[1]]
    }

    fn friction(&self, dq: [f64; 2]) -> [f64; 2] {
        self.plant.friction(dq.into()).into()
    }
}

/// Any serial arm: its loop ([`ArmSim`], built from the scenario's config) integrates each
/// period open loop, as a tick without feedback under an exact sensor.
pub(super) struct ArmModel {
    pub(super) sim: ArmSim,
    /// Controller periods per grid interval.
    pub(super) samples: usize,
}

fn joints(v: [f64; MAX_JOINTS]) -> JointVector {
    JointVector::from(v)
}

impl Dynamics<MAX_JOINTS, { 2 * MAX_JOINTS }> for ArmModel {
    fn step(&self, k: usize, x: [f64; 2 * MAX_JOINTS], tau: [f64; MAX_JOINTS]) -> [f64; 2 * MAX_JOINTS] {
        let mut q = JointVector::from_fn(|i, _| x[i]);
        let mut dq = JointVector::from_fn(|i, _| x[MAX_JOINTS + i]);
        let tau = joints(tau);
        let mut stage = Vec::with_capacity(2 * self.sim.substeps() + 1);
        for s in 0..self.samples {
            let t0 = (k * self.samples + s) as f64 * self.sim.period();
            (q, dq) = self.sim.open_loop_period(t0, (&q, &dq), &tau, &mut stage);
        }
        std::array::from_fn(|j| if j < MAX_JOINTS { q[j] } else { dq[j - MAX_JOINTS] })
    }

    fn inverse_dynamics(
        &self,
        t: f64,
        q: [f64; MAX_JOINTS],
        dq: [f64; MAX_JOINTS],
        ddq: [f64; MAX_JOINTS],
    ) -> [f64; MAX_JOINTS] {
        let tau = self.sim.chain().inverse_dynamics(&joints(q), &joints(dq), &joints(ddq)) + self.sim.disturbance_at(t);
        tau.into()
    }

    fn friction(&self, dq: [f64; MAX_JOINTS]) -> [f64; MAX_JOINTS] {
        self.sim.chain().friction(&joints(dq)).into()
    }
}

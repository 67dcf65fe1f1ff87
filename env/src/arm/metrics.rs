//! What an n-joint rollout reports: its summary metrics ([`ArmMetrics`]), the joint-limit hit that
//! ends a run, and the logged trajectory ([`ArmTrajectory`]). A leaf beside the loop (`sim.rs`),
//! which fills them.

use crate::metrics::{Breach, Divergence};

/// Summary of one arm rollout; per-joint vectors have n entries.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ArmMetrics {
    /// Simulated time reached (s).
    pub duration: f64,
    /// The run reached `sim.duration`.
    pub completed: bool,
    pub breach: Option<Breach>,
    pub divergence: Option<Divergence>,
    /// A joint reached its position limit (`links[i].limits`), which ends the run: the arm is at
    /// its mechanical stop, where the rigid model no longer holds.
    pub joint_limit: Option<JointLimitHit>,
    /// RMS of the applied torque per joint (N·m).
    pub rms_torque: Vec<f64>,
    /// Peak |applied torque| per joint (N·m).
    pub peak_torque: Vec<f64>,
    /// ∫ ‖τ‖² dt (N²·m²·s).
    pub torque_sq_integral: f64,
    /// RMS of the controller's commanded torque per joint, before the actuator (N·m).
    pub rms_commanded_torque: Vec<f64>,
    /// Fraction of the time at the voltage or torque limit, per joint.
    pub saturated_fraction: Vec<f64>,
    /// max |e| / F per joint (spec funnel), in dense time (as the 2-link `Metrics`).
    pub max_error_ratio: Vec<f64>,
    /// min (F − |e|) / F per joint (spec funnel), in dense time: a lower bound over every
    /// control interval (docs/model.md); ≤ 0 after a breach.
    pub min_margin: Vec<f64>,
    /// `max_error_ratio` at the ticks only.
    pub sampled_max_error_ratio: Vec<f64>,
    /// `min_margin` at the ticks only.
    pub sampled_min_margin: Vec<f64>,
    /// RMS tracking error per joint (rad).
    pub tracking_rmse: Vec<f64>,
    /// max |e| per joint over the final 20 % of `sim.duration` (rad); 0 if the run ended before.
    pub final_max_error: Vec<f64>,
    /// Total variation Σ |τ_k − τ_{k−1}| of the applied torque per joint (N·m), a chattering
    /// measure.
    pub torque_variation: Vec<f64>,
    /// ∫ Σ V_i I_i dt drawn from the supply (J); 0 for the ideal actuator.
    pub electrical_energy: f64,
    /// ∫ Σ_i max(0, |e_i|/F_i − (1 − sim.violation_margin))² dt, graded funnel violation (s),
    /// in dense time (as the 2-link `Metrics`).
    pub violation: f64,
    /// Controller ticks.
    pub steps: u64,
    /// RK4 substeps per period used.
    pub substeps: usize,
}

impl ArmMetrics {
    /// Whether every number in the metrics is finite, as a rollout reports them (an overflow is
    /// `f64::MAX`, a margin never computed `f64::MIN`): what a driver checks of metrics it did
    /// not compute itself.
    pub fn is_finite(&self) -> bool {
        // Destructured field by field, so a field added to `ArmMetrics` must be added here.
        let ArmMetrics {
            duration,
            completed: _,
            breach,
            divergence,
            joint_limit,
            rms_torque,
            peak_torque,
            torque_sq_integral,
            rms_commanded_torque,
            saturated_fraction,
            max_error_ratio,
            min_margin,
            sampled_max_error_ratio,
            sampled_min_margin,
            tracking_rmse,
            final_max_error,
            torque_variation,
            electrical_energy,
            violation,
            steps: _,
            substeps: _,
        } = self;
        let scalars = [*duration, *torque_sq_integral, *electrical_energy, *violation];
        let lists = [
            rms_torque,
            peak_torque,
            rms_commanded_torque,
            saturated_fraction,
            max_error_ratio,
            min_margin,
            sampled_max_error_ratio,
            sampled_min_margin,
            tracking_rmse,
            final_max_error,
            torque_variation,
        ];
        scalars.iter().all(|v| v.is_finite())
            && lists.iter().all(|l| l.iter().all(|v| v.is_finite()))
            && breach.is_none_or(|b| b.t.is_finite() && b.error.is_finite() && b.bound.is_finite())
            && divergence.as_ref().is_none_or(|d| d.t.is_finite())
            && joint_limit.is_none_or(|l| l.t.is_finite() && l.q.is_finite() && l.limit.is_finite())
    }
}

/// The first joint found beyond its position limit at the end of a controller period.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointLimitHit {
    /// Time (s).
    pub t: f64,
    /// Joint, from 1.
    pub joint: usize,
    /// Its angle (rad).
    pub q: f64,
    /// The limit it passed (rad).
    pub limit: f64,
}

/// Rows of a logged arm rollout, each a time and n values per signal (row-major: joint i of row
/// r is at `r * n + i`); [`ArmTrajectory::SIGNALS`] names the per-joint signals in order.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ArmTrajectory {
    pub n: usize,
    pub t: Vec<f64>,
    /// True joint angle (rad) and velocity (rad/s).
    pub q: Vec<f64>,
    pub dq: Vec<f64>,
    /// Reference angle (rad) and velocity (rad/s).
    pub qd: Vec<f64>,
    pub dqd: Vec<f64>,
    /// Tracking error q − q_d (rad).
    pub e: Vec<f64>,
    /// The active spec bound on the side of the error (rad).
    pub bound: Vec<f64>,
    /// The upper spec bound F_p and the lower one F_n as a positive width (rad).
    pub upper: Vec<f64>,
    pub lower: Vec<f64>,
    /// Applied torque at the tick (N·m).
    pub tau: Vec<f64>,
}

impl ArmTrajectory {
    /// The per-joint signals, in the order of [`ArmTrajectory::signal`].
    pub const SIGNALS: [&'static str; 9] = ["q", "dq", "qd", "dqd", "e", "bound", "upper", "lower", "tau"];

    /// A per-joint signal by name ([`ArmTrajectory::SIGNALS`]), row-major.
    pub fn signal(&self, name: &str) -> Option<&[f64]> {
        Some(match name {
            "q" => &self.q,
            "dq" => &self.dq,
            "qd" => &self.qd,
            "dqd" => &self.dqd,
            "e" => &self.e,
            "bound" => &self.bound,
            "upper" => &self.upper,
            "lower" => &self.lower,
            "tau" => &self.tau,
            _ => return None,
        })
    }

    /// A row-major per-joint signal (one of this trajectory's) as one column per joint.
    pub fn per_joint(&self, signal: &[f64]) -> Vec<Vec<f64>> {
        let n = self.n.max(1);
        (0..self.n).map(|i| signal.iter().skip(i).step_by(n).copied().collect()).collect()
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// No row.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// A finished arm rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmRollout {
    pub metrics: ArmMetrics,
    pub trajectory: Option<ArmTrajectory>,
}

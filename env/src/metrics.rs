//! What a rollout reports: the trajectory at the logging rate and summary metrics. Torque
//! metrics are on the torque actually applied at the joint (after the actuator's limits and
//! back-EMF); all values are finite by construction.

use serde::{Deserialize, Serialize};

use crate::dense::Pending;

/// Which funnel a breach left.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FunnelKind {
    /// The specification `[funnel]`, on the true error.
    Spec,
    /// The PCC's own funnel `controller.funnel`, on the measured error (PCC is undefined there).
    Controller,
}

/// The first time the error reached its bound.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Breach {
    /// Time (s).
    pub t: f64,
    /// Joint, 1 or 2.
    pub joint: usize,
    /// Error e (rad).
    pub error: f64,
    /// The bound on the side of the error (rad).
    pub bound: f64,
    pub funnel: FunnelKind,
    /// Found between two ticks by the dense-time margin (the error at both ticks inside): `t` is
    /// the end of the RK4 substep where the bound is lowest, and `error` and `bound` are the
    /// margin's lower bound over that substep (1 − |error|/bound), not a sample of the error. A
    /// *possible* breach: the bound is conservative by its remainder term.
    #[serde(default)]
    pub between_samples: bool,
}

/// The run blew up or the integrator could not continue.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Divergence {
    /// Time (s).
    pub t: f64,
    /// Joint, 1 or 2 (0 when not joint-specific).
    pub joint: usize,
    /// What went wrong, e.g. "velocity 1.2e3 rad/s exceeds sim.max_velocity".
    pub reason: String,
}

/// Summary of one rollout. Per-joint arrays are [joint 1, joint 2]. `Default` is the summary of
/// a rollout that never started (all zeros, not completed).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Simulated time reached (s); less than `sim.duration` when the run stopped early.
    pub duration: f64,
    /// The run reached `sim.duration`.
    pub completed: bool,
    /// First breach of a funnel, if any.
    pub breach: Option<Breach>,
    /// Divergence record, if the run blew up.
    pub divergence: Option<Divergence>,
    /// RMS of the applied torque (N·m).
    pub rms_torque: [f64; 2],
    /// Peak |applied torque| (N·m).
    pub peak_torque: [f64; 2],
    /// ∫ ‖τ‖² dt of the applied torque (N²·m²·s).
    pub torque_sq_integral: f64,
    /// RMS of the controller's commanded torque (N·m).
    pub rms_commanded_torque: [f64; 2],
    /// Fraction of time at the voltage or torque limit.
    pub saturated_fraction: [f64; 2],
    /// max |e| / F over the run (spec funnel), in dense time: 1 − `min_margin`, or more.
    pub max_error_ratio: [f64; 2],
    /// min (F − |e|) / F over the run (spec funnel), in dense time: a lower bound over every
    /// control interval, not only at the ticks (`dense` module, docs/model.md); ≤ 0 after a
    /// breach. Continuous mode takes it at the integrator's steps.
    pub min_margin: [f64; 2],
    /// `max_error_ratio` at the ticks only (what the ticks sampled; ≤ the dense value).
    pub sampled_max_error_ratio: [f64; 2],
    /// `min_margin` at the ticks only (≥ the dense value).
    pub sampled_min_margin: [f64; 2],
    /// RMS tracking error (rad).
    pub tracking_rmse: [f64; 2],
    /// max |e| over the final 20 % of `sim.duration` (rad); 0 if the run ended before.
    pub final_max_error: [f64; 2],
    /// Total variation Σ |τ_k − τ_{k−1}| of the applied torque (N·m), a chattering measure.
    pub torque_variation: [f64; 2],
    /// ∫ Σ V_i I_i dt drawn from the supply (J); 0 for the ideal actuator.
    pub electrical_energy: f64,
    /// ∫ Σ_i max(0, |e_i|/F_i − (1 − sim.violation_margin))² dt, graded funnel violation (s),
    /// in dense time: each control interval weighted by its length at its dense ratio (an upper
    /// bound of the integral), so 0 exactly when no interval's ratio exceeds the threshold.
    pub violation: f64,
    /// Controller ticks (sampled) or accepted integrator steps (continuous).
    pub steps: u64,
}

impl Metrics {
    /// Whether every number in the metrics is finite, as a rollout reports them (an overflow is
    /// ∓`f64::MAX`, never ±∞ or NaN): what a driver checks of metrics it did not compute itself.
    pub fn is_finite(&self) -> bool {
        // Destructured field by field, so a field added to `Metrics` must be added here.
        let Metrics {
            duration,
            completed: _,
            breach,
            divergence,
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
        } = self;
        let scalars = [*duration, *torque_sq_integral, *electrical_energy, *violation];
        let pairs = [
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
        let breach_ok = breach.is_none_or(|b| b.t.is_finite() && b.error.is_finite() && b.bound.is_finite());
        scalars.iter().chain(pairs.iter().flat_map(|p| p.iter())).all(|v| v.is_finite())
            && breach_ok
            && divergence.as_ref().is_none_or(|d| d.t.is_finite())
    }

    /// ‖(RMS τ_1, RMS τ_2)‖ (N·m): the one-number torque effort the reports and studies compare.
    pub fn rms_norm(&self) -> f64 {
        self.rms_torque[0].hypot(self.rms_torque[1])
    }
}

/// Running sums behind [`Metrics`]; fixed size, no allocation.
#[derive(Clone, Debug)]
pub(crate) struct Accumulator {
    duration: f64,
    threshold: f64,
    final_from: f64,
    t: f64,
    tau_sq: [f64; 2],
    cmd_sq: [f64; 2],
    peak: [f64; 2],
    sat_time: [f64; 2],
    tv: [f64; 2],
    last_tau: Option<[f64; 2]>,
    err_sq: [f64; 2],
    err_time: f64,
    torque_time: f64,
    max_ratio: [f64; 2],
    min_margin: [f64; 2],
    sampled_max_ratio: [f64; 2],
    sampled_min_margin: [f64; 2],
    final_max: [f64; 2],
    energy: f64,
    violation: f64,
    pub breach: Option<Breach>,
    pub divergence: Option<Divergence>,
    pub steps: u64,
    /// Each joint's control interval in progress, for the dense-time margin.
    pub dense: [Pending; 2],
}

impl Accumulator {
    pub fn new(duration: f64, violation_margin: f64) -> Self {
        Self {
            duration,
            threshold: 1.0 - violation_margin,
            final_from: 0.8 * duration,
            t: 0.0,
            tau_sq: [0.0; 2],
            cmd_sq: [0.0; 2],
            peak: [0.0; 2],
            sat_time: [0.0; 2],
            tv: [0.0; 2],
            last_tau: None,
            err_sq: [0.0; 2],
            err_time: 0.0,
            torque_time: 0.0,
            max_ratio: [0.0; 2],
            min_margin: [1.0; 2],
            sampled_max_ratio: [0.0; 2],
            sampled_min_margin: [1.0; 2],
            final_max: [0.0; 2],
            energy: 0.0,
            violation: 0.0,
            breach: None,
            divergence: None,
            steps: 0,
            dense: [Pending::default(); 2],
        }
    }

    /// Torque over an interval of length `dt` (weight of this sample).
    #[inline]
    pub fn torque(&mut self, dt: f64, tau: [f64; 2], cmd: [f64; 2], saturated: [bool; 2], power: f64) {
        for i in 0..2 {
            self.tau_sq[i] += dt * tau[i] * tau[i];
            self.cmd_sq[i] += dt * cmd[i] * cmd[i];
            self.peak[i] = self.peak[i].max(tau[i].abs());
            if saturated[i] {
                self.sat_time[i] += dt;
            }
            if let Some(last) = self.last_tau {
                self.tv[i] += (tau[i] - last[i]).abs();
            }
        }
        self.last_tau = Some(tau);
        self.energy += dt * power;
        self.torque_time += dt;
    }

    /// Tracking error at the tick t with its active spec bound, weighted by `dt` (the sums over
    /// ticks: RMS error, the final window) and counted in the sampled margins.
    #[inline]
    pub fn error(&mut self, dt: f64, t: f64, e: [f64; 2], bound: [f64; 2]) {
        self.t = self.t.max(t);
        for i in 0..2 {
            let ratio = e[i].abs() / bound[i];
            self.err_sq[i] += dt * e[i] * e[i];
            self.sampled_max_ratio[i] = self.sampled_max_ratio[i].max(ratio);
            self.sampled_min_margin[i] = self.sampled_min_margin[i].min(1.0 - ratio);
            // A tick lies in the intervals on both sides of it, but a run may end at its first.
            self.max_ratio[i] = self.max_ratio[i].max(ratio);
            self.min_margin[i] = self.min_margin[i].min(1.0 - ratio);
            if t >= self.final_from {
                self.final_max[i] = self.final_max[i].max(e[i].abs());
            }
        }
        self.err_time += dt;
    }

    /// The dense-time margin's floor for joint `i` ([`Pending::substep`]): a margin above it
    /// changes none of the sums (the least margin so far and the violation's threshold; 1e-9
    /// above both, so that neither a ratio's last bit nor the violation can move).
    #[inline(always)]
    pub fn dense_floor(&self, i: usize) -> f64 {
        self.min_margin[i].max(1.0 - self.threshold) + 1e-9
    }

    /// An interval of length `dt` whose lowest margin on joint `i` is `margin` (the dense margin
    /// of a control interval, or a continuous step's end): the margins, the ratios and the
    /// graded violation.
    #[inline]
    pub fn interval(&mut self, dt: f64, i: usize, margin: f64) {
        let ratio = 1.0 - margin;
        self.max_ratio[i] = self.max_ratio[i].max(ratio);
        self.min_margin[i] = self.min_margin[i].min(margin);
        let v = (ratio - self.threshold).max(0.0);
        self.violation += dt * v * v;
    }

    pub fn finish(self) -> Metrics {
        let rms = |sum: [f64; 2], time: f64| sum.map(|s| if time > 0.0 { (s / time).sqrt() } else { 0.0 });
        let frac = self.sat_time.map(|s| if self.torque_time > 0.0 { s / self.torque_time } else { 0.0 });
        let completed = self.divergence.is_none() && self.t >= self.duration * (1.0 - 1e-12);
        let finite = |x: f64| if x.is_finite() { x } else { f64::MAX };
        Metrics {
            duration: self.t,
            completed,
            breach: self.breach,
            divergence: self.divergence,
            rms_torque: rms(self.tau_sq, self.torque_time).map(finite),
            peak_torque: self.peak.map(finite),
            torque_sq_integral: finite(self.tau_sq[0] + self.tau_sq[1]),
            rms_commanded_torque: rms(self.cmd_sq, self.torque_time).map(finite),
            saturated_fraction: frac,
            max_error_ratio: self.max_ratio.map(finite),
            min_margin: self.min_margin.map(|m| if m.is_finite() { m } else { f64::MIN }),
            sampled_max_error_ratio: self.sampled_max_ratio.map(finite),
            sampled_min_margin: self.sampled_min_margin.map(|m| if m.is_finite() { m } else { f64::MIN }),
            tracking_rmse: rms(self.err_sq, self.err_time).map(finite),
            final_max_error: self.final_max.map(finite),
            torque_variation: self.tv.map(finite),
            electrical_energy: finite(self.energy),
            violation: finite(self.violation),
            steps: self.steps,
        }
    }
}

/// Names of the per-joint columns of a [`Trajectory`], in order: its field names, and the names
/// the CSV (`bound1`, `bound2`, ...), Python and the plots use. (CSVs before this list wrote `F`,
/// `Fp`, `Fn` and `V` for `bound`, `bound_upper`, `bound_lower` and `voltage`.)
pub const JOINT_COLUMNS: [&str; 14] = [
    "q",
    "dq",
    "qd",
    "dqd",
    "e",
    "bound",
    "bound_upper",
    "bound_lower",
    "tau",
    "tau_cmd",
    "voltage",
    "r",
    "w_norm",
    "sigma_hat",
];

/// One per-joint trajectory signal by value: its column name and both joints' samples.
pub type NamedColumn = (&'static str, [Vec<f64>; 2]);

/// A logged trajectory, one entry per logging instant; per-joint columns are `[joint1, joint2]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Time (s).
    pub t: Vec<f64>,
    /// True joint angle q (rad).
    pub q: [Vec<f64>; 2],
    /// True joint velocity q̇ (rad/s).
    pub dq: [Vec<f64>; 2],
    /// Reference q_d (rad).
    pub qd: [Vec<f64>; 2],
    /// Reference velocity q̇_d (rad/s).
    pub dqd: [Vec<f64>; 2],
    /// Tracking error e = q − q_d (rad).
    pub e: [Vec<f64>; 2],
    /// Spec bound on the side the error is on (rad).
    pub bound: [Vec<f64>; 2],
    /// Upper spec bound F_p (rad); equals `bound` for a symmetric funnel.
    pub bound_upper: [Vec<f64>; 2],
    /// Lower spec bound F_n (rad), as a positive width.
    pub bound_lower: [Vec<f64>; 2],
    /// Applied joint torque (N·m).
    pub tau: [Vec<f64>; 2],
    /// Commanded torque (N·m).
    pub tau_cmd: [Vec<f64>; 2],
    /// Motor voltage (V); empty without a DC motor.
    pub voltage: [Vec<f64>; 2],
    /// Driving signal r (PCC/SMC) or s (FSMC).
    pub r: [Vec<f64>; 2],
    /// ‖Ŵ‖ per joint.
    pub w_norm: [Vec<f64>; 2],
    /// σ̂ per joint.
    pub sigma_hat: [Vec<f64>; 2],
}

/// One logged instant.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Row {
    pub t: f64,
    pub q: [f64; 2],
    pub dq: [f64; 2],
    pub qd: [f64; 2],
    pub dqd: [f64; 2],
    pub bound: [f64; 2],
    pub upper: [f64; 2],
    pub lower: [f64; 2],
    pub tau: [f64; 2],
    pub tau_cmd: [f64; 2],
    pub voltage: Option<[f64; 2]>,
    pub r: [f64; 2],
    pub w_norm: [f64; 2],
    pub sigma_hat: [f64; 2],
}

impl Trajectory {
    pub(crate) fn push(&mut self, row: &Row) {
        self.t.push(row.t);
        for i in 0..2 {
            self.q[i].push(row.q[i]);
            self.dq[i].push(row.dq[i]);
            self.qd[i].push(row.qd[i]);
            self.dqd[i].push(row.dqd[i]);
            self.e[i].push(row.q[i] - row.qd[i]);
            self.bound[i].push(row.bound[i]);
            self.bound_upper[i].push(row.upper[i]);
            self.bound_lower[i].push(row.lower[i]);
            self.tau[i].push(row.tau[i]);
            self.tau_cmd[i].push(row.tau_cmd[i]);
            if let Some(v) = row.voltage {
                self.voltage[i].push(v[i]);
            }
            self.r[i].push(row.r[i]);
            self.w_norm[i].push(row.w_norm[i]);
            self.sigma_hat[i].push(row.sigma_hat[i]);
        }
    }

    /// The per-joint columns in order, by their one name (the field name): the CSV writes
    /// `{name}1`, `{name}2` after `t`, Python's trajectory dict uses the name as its key.
    /// `voltage` is empty without a DC motor.
    pub fn joint_columns(&self) -> [(&'static str, &[Vec<f64>; 2]); 14] {
        let names = JOINT_COLUMNS;
        let cols = [
            &self.q,
            &self.dq,
            &self.qd,
            &self.dqd,
            &self.e,
            &self.bound,
            &self.bound_upper,
            &self.bound_lower,
            &self.tau,
            &self.tau_cmd,
            &self.voltage,
            &self.r,
            &self.w_norm,
            &self.sigma_hat,
        ];
        std::array::from_fn(|k| (names[k], cols[k]))
    }

    /// [`Trajectory::joint_columns`], by value: (t, the named per-joint columns).
    pub fn into_columns(self) -> (Vec<f64>, [NamedColumn; 14]) {
        let cols = [
            self.q,
            self.dq,
            self.qd,
            self.dqd,
            self.e,
            self.bound,
            self.bound_upper,
            self.bound_lower,
            self.tau,
            self.tau_cmd,
            self.voltage,
            self.r,
            self.w_norm,
            self.sigma_hat,
        ];
        let mut cols = cols.into_iter();
        (self.t, std::array::from_fn(|k| (JOINT_COLUMNS[k], cols.next().unwrap_or_default())))
    }

    /// Number of logged instants.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when nothing was logged.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any one non-finite number, in any field or in a breach or divergence, makes metrics not
    /// finite; a rollout's own metrics are.
    #[test]
    fn one_non_finite_number_anywhere_is_caught() {
        let good = Metrics {
            breach: Some(Breach {
                t: 1.0,
                joint: 1,
                error: 0.1,
                bound: 0.2,
                funnel: FunnelKind::Spec,
                between_samples: false,
            }),
            divergence: Some(Divergence { t: 2.0, joint: 2, reason: "r".into() }),
            ..Metrics::default()
        };
        assert!(good.is_finite());
        let edits: [fn(&mut Metrics); 8] = [
            |m| m.duration = f64::NAN,
            |m| m.rms_torque[1] = f64::INFINITY,
            |m| m.min_margin[0] = f64::NEG_INFINITY,
            |m| m.torque_variation[1] = f64::NAN,
            |m| m.violation = f64::INFINITY,
            |m| m.breach.as_mut().unwrap().bound = f64::NAN,
            |m| m.breach.as_mut().unwrap().t = f64::INFINITY,
            |m| m.divergence.as_mut().unwrap().t = f64::NAN,
        ];
        for (k, edit) in edits.iter().enumerate() {
            let mut m = good.clone();
            edit(&mut m);
            assert!(!m.is_finite(), "edit {k}");
        }
        let run = crate::simulate(&crate::Config::preset("paper-sim-pcc-k5").unwrap()).unwrap();
        assert!(run.metrics.is_finite());
    }
}

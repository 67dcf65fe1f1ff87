//! The episode logic of the n-joint arm envs over `funnelbot_env::arm::ArmSim`: one
//! [`ArmStepper`] per sub-env, rebuilt at reset with the sim seed it is given, stepped
//! `agent_period / sim.sample_period` controller ticks per action; the settings checked once
//! into an [`ArmSpec`]. Beside the 2-link stepping core [`crate::step`], whose constants,
//! reward definitions and helpers it shares; the Python binding wraps it (`py/src/arm_env.rs`).
//!
//! Modes (actions a ∈ [−1, 1]^m, clipped): residual (m = n), τ_cmd = u_ctrl + a ⊙ torque_scale;
//! gains (m = 2n, (a_c, a_k)), the PCC's c_i, k_i = lo · (hi/lo)^{(a+1)/2} within their bounds
//! before the step's first tick; torque (m = n), the controllers off and τ_cmd = a ⊙ torque_scale.
//!
//! Observation (5n + 1 entries, each clipped to ±`OBS_LIMIT`; names [`obs_names`]): per joint,
//! from the measurement the controllers read at the step's last tick (taken at t − T_s, with the
//! reference and funnel at that instant; at reset, the sensor's reading of the initial state,
//! which the first tick's controllers use), e/F,
//! `DE_TIME`·(q̇ − q̇_d)/F, q_d/π, q̇_d/`VEL_SCALE`, F/ρ0; then t / episode_duration. Reward,
//! with the true error at the end of the step and τ the applied torque of every tick:
//! ```text
//! reward_track  = −w_track  Σ_i min((e_i / F_i)², 25)
//! reward_torque = −w_torque Σ_i mean_ticks(τ_i²) / torque_scale_i²
//! reward_rate   = −w_rate   Σ_j (a_j − a_prev,j)²
//! reward_breach = −w_breach on the step that ends the episode (breach, divergence, joint limit)
//! reward = ((reward_track + reward_torque) + reward_rate) + reward_breach
//! ```
//! the 2-link stepping core's definitions (`funnelbot_env::step`). An overflowing term is
//! reported as −`f64::MAX`; no output holds a NaN or an infinity.

use crate::arm::{ArmConfig, ArmController, ArmDeviation, ArmSim, JointLimitHit};
use crate::chain::{JointVector, MAX_JOINTS};
use crate::check::whole_multiple;
use crate::error::Error;
use crate::metrics::{Breach, Divergence};
use crate::step::{
    ActionMode, DE_TIME, DEFAULT_GAIN_RANGE, MAX_EPISODE_TICKS, MAX_TICKS_PER_STEP, MAX_TORQUE_SCALE, RewardWeights,
    VEL_SCALE, clip, finite_or_max, log_scale, ticks_within,
};

fn invalid(field: impl std::fmt::Display, value: impl std::fmt::Display, expected: impl Into<String>) -> Error {
    Error::invalid(field, value, expected)
}

fn positive(field: &str, v: f64) -> Result<(), Error> {
    crate::check::positive(field, v)
}

/// One value for every joint, or n values; errors name the field and n.
fn per_joint<T: Copy>(field: &str, v: &[T], n: usize) -> Result<Vec<T>, Error> {
    match v {
        [one] => Ok(vec![*one; n]),
        _ if v.len() == n => Ok(v.to_vec()),
        _ => {
            Err(invalid(field, format!("{} values", v.len()), format!("one value, or {n} (one per joint of the arm)")))
        }
    }
}

/// Per-joint `[lo, hi]` gain bounds: given (one pair or n), or g_0 ÷/× `DEFAULT_GAIN_RANGE`.
fn gain_bounds(field: &str, given: Option<&[[f64; 2]]>, g0: &[f64]) -> Result<Vec<[f64; 2]>, Error> {
    let b = match given {
        Some(v) => per_joint(field, v, g0.len())?,
        None => g0.iter().map(|g| [g / DEFAULT_GAIN_RANGE, g * DEFAULT_GAIN_RANGE]).collect(),
    };
    for (i, [lo, hi]) in b.iter().enumerate() {
        if !(*lo > 0.0 && lo.is_finite() && hi.is_finite() && lo <= hi && (hi / lo).is_finite()) {
            return Err(invalid(
                format!("{field}[{}]", i + 1),
                format!("[{lo}, {hi}]"),
                "0 < low ≤ high, finite, with high / low finite",
            ));
        }
    }
    Ok(b)
}

/// The observation's entry names for n joints: five per joint, then `time_fraction`.
pub fn obs_names(n: usize) -> Vec<String> {
    let mut out = Vec::with_capacity(5 * n + 1);
    for name in ["e_over_f", "de_scaled", "qd_scaled", "dqd_scaled", "f_scaled"] {
        out.extend((1..=n).map(|i| format!("{name}_{i}")));
    }
    out.push("time_fraction".into());
    out
}

/// `[lo, hi]` of c per joint and of k per joint (gains mode).
pub type GainBounds = (Vec<[f64; 2]>, Vec<[f64; 2]>);

/// How the agent is attached to every sub-env: checked once, shared.
#[derive(Clone, Debug)]
pub struct ArmSpec {
    pub mode: ActionMode,
    pub n: usize,
    /// sim.sample_period (s).
    pub sample_period: f64,
    pub ticks_per_step: u64,
    pub total_ticks: u64,
    pub episode_duration: f64,
    pub torque_scale: Vec<f64>,
    /// Gains mode: `[lo, hi]` of c and of k per joint.
    pub bounds: Option<GainBounds>,
    /// The config's c and k (a PCC's; zeros otherwise).
    pub gains0: (Vec<f64>, Vec<f64>),
    pub weights: RewardWeights,
}

impl ArmSpec {
    pub fn action_dim(&self) -> usize {
        if self.mode == ActionMode::Gains { 2 * self.n } else { self.n }
    }

    pub fn obs_dim(&self) -> usize {
        5 * self.n + 1
    }
}

/// What a step reports (entries 0..n of the per-joint arrays).
#[derive(Clone, Debug, Default)]
pub struct ArmRecord {
    pub reward: f64,
    pub reward_track: f64,
    pub reward_torque: f64,
    pub reward_rate: f64,
    pub reward_breach: f64,
    pub cost: f64,
    pub constraint_violation: bool,
    pub constraint_values: [f64; MAX_JOINTS],
    pub t: f64,
    pub q: [f64; MAX_JOINTS],
    pub dq: [f64; MAX_JOINTS],
    pub e: [f64; MAX_JOINTS],
    pub bound: [f64; MAX_JOINTS],
    pub agent_torque: [f64; MAX_JOINTS],
    pub gain_c: [f64; MAX_JOINTS],
    pub gain_k: [f64; MAX_JOINTS],
    pub torque_rms: [f64; MAX_JOINTS],
    pub terminated: bool,
    pub truncated: bool,
    pub breach: Option<Breach>,
    pub divergence: Option<Divergence>,
    pub joint_limit: Option<JointLimitHit>,
}

/// One sub-env: the base config and the episode's `ArmSim`.
pub struct ArmStepper {
    pub base: ArmConfig,
    pub sim: Option<Box<ArmSim>>,
    /// The measurement behind the observation: its time and (q, q̇).
    pub seen: (f64, JointVector, JointVector),
    pub prev_action: [f64; 2 * MAX_JOINTS],
    pub gains: ([f64; MAX_JOINTS], [f64; MAX_JOINTS]),
    pub done: bool,
    pub k: u64,
}

impl ArmStepper {
    pub fn new(base: ArmConfig) -> Self {
        Self {
            base,
            sim: None,
            seen: (0.0, JointVector::zeros(), JointVector::zeros()),
            prev_action: [0.0; 2 * MAX_JOINTS],
            gains: ([0.0; MAX_JOINTS], [0.0; MAX_JOINTS]),
            done: true,
            k: 0,
        }
    }

    /// Start an episode: the base config with `deviation` applied (a point of the uncertainty
    /// box, if given), sim seed `seed` and the initial error, if given (over the deviation's);
    /// writes the first observation.
    pub fn reset(
        &mut self,
        spec: &ArmSpec,
        seed: u64,
        deviation: Option<&ArmDeviation>,
        initial_error: Option<&[f64]>,
        obs: &mut [f32],
    ) -> Result<(), Error> {
        let mut cfg = self.base.clone();
        if let Some(d) = deviation {
            d.apply(&mut cfg)?;
        }
        cfg.sim.seed = seed;
        if let Some(e) = initial_error {
            cfg.initial.error = per_joint("initial_error", e, spec.n)?;
        }
        let mut sim = ArmSim::new(&cfg)?;
        // What the controllers will read at t = 0 (the sensor's reading, as the 2-link core).
        let (qv, dqv) = sim.measure_initial();
        self.seen = (sim.time(), qv, dqv);
        self.sim = Some(Box::new(sim));
        self.prev_action = [0.0; 2 * MAX_JOINTS];
        for i in 0..spec.n {
            (self.gains.0[i], self.gains.1[i]) = (spec.gains0.0[i], spec.gains0.1[i]);
        }
        self.done = false;
        self.k = 0;
        self.observe(spec, obs);
        Ok(())
    }

    fn observe(&self, spec: &ArmSpec, obs: &mut [f32]) {
        let n = spec.n;
        let Some(sim) = self.sim.as_ref() else { return };
        let (ts, q, dq) = &self.seen;
        let refs = sim.reference_at(*ts);
        for (i, f) in sim.funnels().iter().enumerate().take(n) {
            let e = q[i] - refs[i].q;
            let (upper, lower) = f.sides(*ts);
            let bound = if e >= 0.0 { upper } else { lower };
            let vals = [
                e / bound,
                DE_TIME * (dq[i] - refs[i].dq) / bound,
                refs[i].q / std::f64::consts::PI,
                refs[i].dq / VEL_SCALE,
                bound / f.max_rho0(),
            ];
            for (j, v) in vals.into_iter().enumerate() {
                obs[j * n + i] = clip(v);
            }
        }
        obs[5 * n] = clip(sim.time() / spec.episode_duration);
    }

    /// Whether `action` may be stepped: its length, finite entries, a running episode.
    pub fn check_step(&self, spec: &ArmSpec, action: &[f64]) -> Result<(), Error> {
        let m = spec.action_dim();
        if action.len() != m {
            return Err(invalid("action", format!("{} entries", action.len()), format!("{m} entries")));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(invalid(format!("action[{}]", i + 1), action[i], "a finite number in [-1, 1]"));
        }
        if self.done || self.sim.is_none() {
            return Err(invalid("episode", "finished", "reset() before step()"));
        }
        Ok(())
    }

    /// One agent step: `action` held for `ticks_per_step` ticks; writes the next observation and
    /// the record.
    pub fn step(&mut self, spec: &ArmSpec, action: &[f64], obs: &mut [f32], rec: &mut ArmRecord) -> Result<(), Error> {
        self.check_step(spec, action)?;
        let n = spec.n;
        let m = spec.action_dim();
        let mut a = [0.0; 2 * MAX_JOINTS];
        for (dst, x) in a.iter_mut().zip(action) {
            *dst = x.clamp(-1.0, 1.0);
        }
        let mut extra = JointVector::zeros();
        if spec.mode != ActionMode::Gains {
            for i in 0..n {
                extra[i] = a[i] * spec.torque_scale[i];
            }
        }
        let Some(sim) = self.sim.as_mut() else {
            return Err(invalid("episode", "finished", "reset() before step()"));
        };
        if let Some((bc, bk)) = &spec.bounds {
            for i in 0..n {
                self.gains.0[i] = log_scale(bc[i], a[i]);
                self.gains.1[i] = log_scale(bk[i], a[n + i]);
            }
            sim.set_pcc_gains(&self.gains.0[..n], &self.gains.1[..n])?;
        }
        let feedback = spec.mode != ActionMode::Torque;
        let (mut tau_sq, mut count, mut early) = ([0.0; MAX_JOINTS], 0u64, false);
        for _ in 0..spec.ticks_per_step {
            let t0 = sim.time();
            let alive = sim.tick_with(&extra, feedback);
            #[allow(clippy::float_cmp)] // the clock is k · T_s: it moves exactly when the tick integrated
            let integrated = sim.time() != t0;
            if integrated {
                if let Some((q, dq)) = sim.last_measurement() {
                    let (seen_q, seen_dq) = (&mut self.seen.1, &mut self.seen.2);
                    for i in 0..n {
                        (seen_q[i], seen_dq[i]) = (q[i], dq[i]);
                    }
                    self.seen.0 = t0;
                }
                let (tau, _) = sim.last_torque();
                for i in 0..n {
                    tau_sq[i] += tau[i] * tau[i];
                }
                count += 1;
            }
            if !alive {
                early = true;
                break;
            }
        }
        self.k += count;
        let t = sim.time();
        let refs = sim.reference_at(t);
        let (q, dq) = sim.state();
        *rec = ArmRecord::default();
        let mut outside = false;
        for (i, f) in sim.funnels().iter().enumerate().take(n) {
            let e = q[i] - refs[i].q;
            let (upper, lower) = f.sides(t);
            rec.q[i] = q[i];
            rec.dq[i] = dq[i];
            rec.e[i] = e;
            rec.bound[i] = if e >= 0.0 { upper } else { lower };
            outside |= !(e.abs() < rec.bound[i]);
        }
        let at_end = self.k >= spec.total_ticks;
        if !early && (outside || at_end) {
            // The tick at a state outside the funnel, or at the end, records it and stops
            // before integrating.
            sim.tick_with(&JointVector::zeros(), feedback);
        }
        let (mut terminated, mut truncated) = (false, false);
        if sim.is_finished() {
            let (breach, divergence, limit) = sim.outcome();
            rec.breach = breach.copied();
            rec.divergence = divergence.cloned();
            rec.joint_limit = limit.copied();
            terminated = breach.is_some() || divergence.is_some() || limit.is_some();
            truncated = !terminated;
        }
        let w = spec.weights;
        let sq = |x: f64| if x.is_finite() { (x * x).min(25.0) } else { 25.0 };
        let mut track = 0.0;
        let mut torque = 0.0;
        for i in 0..n {
            let ratio = rec.e[i] / rec.bound[i];
            track += sq(ratio);
            let mean = if count > 0 { tau_sq[i] / count as f64 } else { 0.0 };
            torque += mean / (spec.torque_scale[i] * spec.torque_scale[i]);
            rec.torque_rms[i] = finite_or_max(mean.sqrt(), f64::MAX);
            rec.constraint_values[i] = if ratio.is_finite() { ratio.abs() - 1.0 } else { f64::MAX };
            rec.agent_torque[i] = extra[i];
            rec.gain_c[i] = self.gains.0[i];
            rec.gain_k[i] = self.gains.1[i];
        }
        let rate: f64 = (0..m).map(|j| (a[j] - self.prev_action[j]).powi(2)).sum();
        let terms = [-w.track * track, -w.torque * torque, -w.rate * rate, if terminated { -w.breach } else { 0.0 }];
        let [track, torque, rate, breach] = terms.map(|x| finite_or_max(x, -f64::MAX));
        rec.reward = finite_or_max(((track + torque) + rate) + breach, -f64::MAX);
        (rec.reward_track, rec.reward_torque, rec.reward_rate, rec.reward_breach) = (track, torque, rate, breach);
        let violation = outside || rec.breach.is_some();
        rec.cost = f64::from(u8::from(violation));
        rec.constraint_violation = violation;
        rec.t = t;
        rec.terminated = terminated;
        rec.truncated = truncated;
        self.prev_action = a;
        self.done = terminated || truncated;
        self.observe(spec, obs);
        Ok(())
    }
}

/// The base config of the episodes: the arm config with the env's duration, no log, stopping
/// at the first breach; and the checked spec.
#[allow(clippy::too_many_arguments)] // the settings of `ArmCore::new`, one per argument
pub fn arm_spec(
    cfg: &mut ArmConfig,
    mode: ActionMode,
    agent_period: f64,
    episode_duration: f64,
    torque_scale: &[f64],
    c_bounds: Option<&[[f64; 2]]>,
    k_bounds: Option<&[[f64; 2]]>,
    weights: RewardWeights,
) -> Result<ArmSpec, Error> {
    positive("agent_period", agent_period)?;
    positive("episode_duration", episode_duration)?;
    let w = weights;
    for (name, x) in [("w_track", w.track), ("w_torque", w.torque), ("w_rate", w.rate), ("w_breach", w.breach)] {
        if !(x >= 0.0 && x.is_finite()) {
            return Err(invalid(name, x, "≥ 0 and finite"));
        }
    }
    let dt = cfg.sim.sample_period;
    positive("sim.sample_period", dt)?;
    ticks_within("agent_period", agent_period, dt, MAX_TICKS_PER_STEP, "use a shorter agent_period")?;
    let ticks_per_step = whole_multiple(agent_period, dt).ok_or_else(|| {
        invalid("agent_period", agent_period, format!("a whole multiple of sim.sample_period = {dt}"))
    })?;
    let total_ticks =
        ticks_within("episode_duration", episode_duration, dt, MAX_EPISODE_TICKS, "split it into shorter episodes")?;
    cfg.sim.duration = episode_duration;
    cfg.sim.log_period = 0.0;
    cfg.sim.stop_on_breach = true;
    let n = crate::chain::Chain::actual(&cfg.chain_config()?)?.n_joints();
    let torque_scale = per_joint("torque_scale", torque_scale, n)?;
    for (i, x) in torque_scale.iter().enumerate() {
        if !(*x > 0.0 && *x <= MAX_TORQUE_SCALE) {
            return Err(invalid(format!("torque_scale[{}]", i + 1), x, format!("in (0, {MAX_TORQUE_SCALE}] N·m")));
        }
    }
    let gains0 = match &cfg.controller {
        ArmController::Pcc { c, k, .. } => Some((c.clone(), k.clone())),
        _ => None,
    };
    let bounds = match (mode, &gains0) {
        (ActionMode::Gains, Some((c, k))) => {
            Some((gain_bounds("c_bounds", c_bounds, c)?, gain_bounds("k_bounds", k_bounds, k)?))
        }
        (ActionMode::Gains, None) => {
            return Err(invalid("controller.kind", cfg.controller.name(), "pcc in gains mode"));
        }
        _ => None,
    };
    Ok(ArmSpec {
        mode,
        n,
        sample_period: dt,
        ticks_per_step,
        total_ticks,
        episode_duration,
        torque_scale,
        bounds,
        gains0: gains0.unwrap_or_else(|| (vec![0.0; n], vec![0.0; n])),
        weights,
    })
}

//! A stepping API around [`SampledSim`] for reinforcement learning: an agent acts every
//! `agent_period` (a whole number of controller ticks), episodes restart with new randomised
//! parameters (a [`Deviation`] of the base config), and each step reports a normalised observation, reward terms and the funnel
//! constraint. The physics is [`SampledSim`]'s; this module only chooses what the agent sees and
//! what it may change.
//!
//! Three action modes, each with actions a ∈ [−1, 1]^n (clipped; see [`Stepper::action_dim`]):
//! - **Residual** (n = 2): τ_cmd = u_base + a ⊙ `torque_scale` (N·m) added to the base
//!   controller's command.
//! - **Gains** (n = 4, a = (a_c,1, a_c,2, a_k,1, a_k,2)): the PCC's c_i and k_i are scheduled on a
//!   log scale within their bounds, g = lo · (hi / lo)^{(a + 1)/2}, through
//!   [`SampledSim::set_pcc_gains`] before the step's first tick. Constant gains are bit-identical
//!   to a config with those gains.
//! - **Torque** (n = 2): the controller is an open loop of zero torque; τ_cmd = a ⊙ `torque_scale`.
//!
//! Observation (measured signals, as a real agent would see; see [`OBS_NAMES`]): the measurement
//! the controller read at the last tick ([`SampledSim::last_measurement`], taken at t − T_s)
//! with the reference and funnel at that same instant; at reset, the sensor's reading of the
//! initial state ([`SampledSim::measure_initial`], the one the first tick uses). Every entry is clipped to ±[`OBS_LIMIT`]. Reward and constraint use the true
//! error at the end of the step, and the joint torque τ actually applied
//! ([`SampledSim::last_torque`], after the actuator and its saturation), averaged over the step:
//! ```text
//! reward_track  = −w_track  Σ_i min((e_i / F_i)², 25)
//! reward_torque = −w_torque Σ_i mean_ticks(τ_i²) / torque_scale_i²
//! reward_rate   = −w_rate   Σ_j (a_j − a_prev,j)²
//! reward_breach = −w_breach  on the step that ends in a funnel breach or divergence
//! reward = ((reward_track + reward_torque) + reward_rate) + reward_breach
//! ```
//!
//! Hostile settings, decided per case (no output ever holds a NaN or an infinity):
//! - refused up front, with the bound in the message: more than [`MAX_TICKS_PER_STEP`] ticks per
//!   step or [`MAX_EPISODE_TICKS`] per episode (a step cannot be interrupted; an absurd episode
//!   is a typo), `torque_scale` above [`MAX_TORQUE_SCALE`], gains-mode bounds whose ratio
//!   hi / lo overflows (the log interpolation would give an infinite gain mid-episode);
//! - ended as a divergence (Gymnasium's `terminated`, with `info["divergence"]` saying when and
//!   why): physically absurd episodes (a payload of 1e300 kg, a disturbance scaled by 1e12, gains
//!   of 1e200) are legal inputs whose rollout blows up; the record then holds the last finite
//!   state ([`SampledSim`] keeps it), and a reward term that overflows is reported as
//!   ∓`f64::MAX` (the convention of [`crate::Metrics`]), never as an infinity or a NaN.

use pulp::{Simd, WithSimd};

use crate::batch::{Lockstep, Shape};
use crate::check;
use crate::config::{Mode, Resolved};
use crate::controller::ControllerConfig;
use crate::error::Error;
use crate::funnel::Funnel;
use crate::lanes::{LANES, Vectors};
use crate::metrics::{Breach, Divergence, FunnelKind};
use crate::reference::Reference;
use crate::sensor::Measurement;
use crate::sim::{SampledSim, Status};
use crate::uncertainty::Deviation;

mod record;
pub use record::{
    Column, INFO_DIM, MemberKind, RECORD_FIELDS, REWARD_COLUMN, RecordField, Returned, Show, StepRecord,
    TERMINATED_COLUMN, TRUNCATED_COLUMN, columns, funnel_name, info_names,
};

/// What the agent's action does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionMode {
    Residual,
    Gains,
    Torque,
}

impl ActionMode {
    /// `"residual"`, `"gains"` or `"torque"`.
    pub fn parse(name: &str) -> Result<Self, Error> {
        match name {
            "residual" => Ok(Self::Residual),
            "gains" => Ok(Self::Gains),
            "torque" => Ok(Self::Torque),
            other => Err(Error::invalid("mode", other, "one of residual, gains, torque")),
        }
    }
}

/// Reward weights (all ≥ 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardWeights {
    pub track: f64,
    pub torque: f64,
    pub rate: f64,
    pub breach: f64,
}

/// How the agent is attached to the simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct StepSpec {
    pub mode: ActionMode,
    /// Agent period (s), a whole multiple of `sim.sample_period`.
    pub agent_period: f64,
    /// Simulated length of an episode (s); the episode is truncated there.
    pub episode_duration: f64,
    /// N·m per unit action (residual and torque modes; the torque penalty's scale in all modes).
    pub torque_scale: [f64; 2],
    /// Gains mode: `[lo, hi]` of c per joint (0 < lo ≤ hi); `None`: the config's c ÷/× [`DEFAULT_GAIN_RANGE`].
    pub c_bounds: Option<[[f64; 2]; 2]>,
    /// Gains mode: `[lo, hi]` of k per joint (0 < lo ≤ hi); `None`: the config's k ÷/× [`DEFAULT_GAIN_RANGE`].
    pub k_bounds: Option<[[f64; 2]; 2]>,
    pub weights: RewardWeights,
}

/// Gains mode: default bounds are [g_0 / this, g_0 · this] around the config's gain g_0.
pub const DEFAULT_GAIN_RANGE: f64 = 4.0;
/// The largest action dimension (gains mode).
pub const ACTION_MAX: usize = 4;
/// The most controller ticks in one agent step (`agent_period / sim.sample_period`): 10⁶ ticks,
/// 1000 s at 1 kHz, about a second of compute that cannot be interrupted.
pub const MAX_TICKS_PER_STEP: u64 = 1_000_000;
/// The most controller ticks in one episode (`episode_duration / sim.sample_period`): 10⁹ ticks,
/// 11.6 days of simulated time at 1 kHz.
pub const MAX_EPISODE_TICKS: u64 = 1_000_000_000;
/// The largest `torque_scale` (N·m per unit action); the Scorbot's joints give a few N·m.
pub const MAX_TORQUE_SCALE: f64 = 1e6;
/// Number of observation entries.
pub const OBS_DIM: usize = 24;
/// Every observation entry is clipped to ±this.
pub const OBS_LIMIT: f32 = 5.0;
/// Observation entries, in order (`_1`, `_2`: joints).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "e_over_f_1",
    "e_over_f_2",
    "de_scaled_1",
    "de_scaled_2",
    "sin_q_1",
    "sin_q_2",
    "cos_q_1",
    "cos_q_2",
    "dq_scaled_1",
    "dq_scaled_2",
    "qd_scaled_1",
    "qd_scaled_2",
    "dqd_scaled_1",
    "dqd_scaled_2",
    "ddqd_scaled_1",
    "ddqd_scaled_2",
    "f_scaled_1",
    "f_scaled_2",
    "df_scaled_1",
    "df_scaled_2",
    "prev_action_1",
    "prev_action_2",
    "prev_action_3",
    "prev_action_4",
];

/// Time constant (s) that scales ė / F into the observation.
pub const DE_TIME: f64 = 0.1;
/// Velocity scale (rad/s) of q̇ and q̇_d.
pub const VEL_SCALE: f64 = 10.0;
/// Acceleration scale (rad/s²) of q̈_d.
pub const ACC_SCALE: f64 = 100.0;

/// Sign-aware spec bounds, exactly as the rollout checks them.
fn active_bound(f: &Funnel, t: f64, e: f64) -> f64 {
    let (upper, lower) = f.sides(t);
    if e >= 0.0 { upper } else { lower }
}

pub(crate) fn clip(x: f64) -> f32 {
    let x = x as f32;
    if x.is_nan() { 0.0 } else { x.clamp(-OBS_LIMIT, OBS_LIMIT) }
}

/// `[lo, hi]` of one gain per joint (row i: joint i + 1).
pub type JointRanges = [[f64; 2]; 2];

/// Gain-scheduling bounds of the PCC, `[lo, hi]` per joint.
#[derive(Clone, Copy, Debug)]
struct GainRanges {
    c: JointRanges,
    k: JointRanges,
}

/// g = lo · (hi / lo)^{(a + 1)/2}: exactly lo at a = −1, and exactly lo when lo = hi.
pub(crate) fn log_scale(b: [f64; 2], a: f64) -> f64 {
    b[0] * (b[1] / b[0]).powf(0.5 * (a + 1.0))
}

/// The bounds of one gain: given, or the config's gain ÷/× [`DEFAULT_GAIN_RANGE`]. Refused
/// unless 0 < lo ≤ hi and hi / lo is finite, so [`log_scale`] is finite for every action.
fn bounds_of(field: &str, given: Option<[[f64; 2]; 2]>, g0: [f64; 2]) -> Result<[[f64; 2]; 2], Error> {
    let b = given.unwrap_or(g0.map(|g| [g / DEFAULT_GAIN_RANGE, g * DEFAULT_GAIN_RANGE]));
    for (i, [lo, hi]) in b.iter().enumerate() {
        if !(*lo > 0.0 && lo.is_finite() && hi.is_finite() && lo <= hi && (hi / lo).is_finite()) {
            return Err(Error::invalid(
                format!("{field}[{}]", i + 1),
                format!("[{lo}, {hi}]"),
                "0 < low ≤ high, finite, with high / low finite",
            ));
        }
    }
    Ok(b)
}

/// A ticks count of `duration` at `dt`, refused above `max` with the settings that make it.
pub(crate) fn ticks_within(field: &str, duration: f64, dt: f64, max: u64, how: &str) -> Result<u64, Error> {
    let ticks = (duration / dt).round();
    if ticks > max as f64 {
        return Err(Error::invalid(
            field,
            duration,
            format!(
                "at most {max} ticks of sim.sample_period = {dt} s (this is {ticks:.3e} ticks); {how}, or raise sim.sample_period"
            ),
        ));
    }
    Ok(ticks as u64)
}

/// A reward term or RMS that overflowed is reported as ∓`f64::MAX` (a NaN, from ∞/∞ or ∞ − ∞,
/// as the worst value), never as a non-finite number.
pub(crate) fn finite_or_max(x: f64, worst: f64) -> f64 {
    if x.is_finite() {
        x
    } else if x.is_nan() {
        worst
    } else {
        x.signum() * f64::MAX
    }
}

/// One RL environment instance: a [`SampledSim`] restarted per episode.
pub struct Stepper {
    base: Resolved,
    spec: StepSpec,
    ticks_per_step: u64,
    bounds: Option<GainRanges>,
    /// c, k in force (gains mode; the config's otherwise).
    gains: ([f64; 2], [f64; 2]),
    sim: Option<Box<SampledSim>>,
    reference: Reference,
    funnel: [Funnel; 2],
    /// The measurement behind the observation and the time it was taken (s).
    seen: (f64, Measurement),
    prev_action: [f64; ACTION_MAX],
    done: bool,
    divergence: Option<Divergence>,
    /// Ticks done in this episode, and per episode.
    k: u64,
    total_ticks: u64,
}

fn pcc_gains(cfg: &ControllerConfig) -> Option<([f64; 2], [f64; 2])> {
    match cfg {
        ControllerConfig::Pcc { c, k, .. } => Some((*c, *k)),
        _ => None,
    }
}

impl Stepper {
    /// `cfg` is the base config (any controller for residual mode, PCC for gains; replaced by a
    /// zero open loop in torque mode). Sampled mode only.
    pub fn new(cfg: &Resolved, spec: StepSpec) -> Result<Self, Error> {
        let mut base = (**cfg).clone();
        if base.sim.mode != Mode::Sampled {
            return Err(Error::invalid("sim.mode", "continuous", "`sampled` for a stepped environment"));
        }
        check::positive("agent_period", spec.agent_period)?;
        check::positive("episode_duration", spec.episode_duration)?;
        check::positive2("torque_scale", spec.torque_scale)?;
        for (i, x) in spec.torque_scale.iter().enumerate() {
            if *x > MAX_TORQUE_SCALE {
                return Err(Error::invalid(format!("torque_scale[{}]", i + 1), x, format!("≤ {MAX_TORQUE_SCALE} N·m")));
            }
        }
        let w = spec.weights;
        for (name, x) in [("track", w.track), ("torque", w.torque), ("rate", w.rate), ("breach", w.breach)] {
            // Named as the env arguments are (`w_track`, ...), the only place a user sets them.
            check::non_negative(format_args!("w_{name}"), x)?;
        }
        let dt = base.sim.sample_period;
        ticks_within("agent_period", spec.agent_period, dt, MAX_TICKS_PER_STEP, "use a shorter agent_period")?;
        let ticks_per_step = check::whole_multiple(spec.agent_period, dt).ok_or_else(|| {
            Error::invalid("agent_period", spec.agent_period, format!("a whole multiple of sim.sample_period = {dt}"))
        })?;
        let total_ticks = ticks_within(
            "episode_duration",
            spec.episode_duration,
            dt,
            MAX_EPISODE_TICKS,
            "split it into shorter episodes",
        )?;
        if spec.mode == ActionMode::Torque {
            base.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples: vec![[0.0; 3]] };
        }
        base.sim.duration = spec.episode_duration;
        base.sim.log_period = 0.0;
        base.sim.stop_on_breach = true;
        let base = Resolved::new(base)?;
        let gains = pcc_gains(&base.controller);
        let bounds = match (spec.mode, gains) {
            (ActionMode::Gains, Some((c, k))) => Some(GainRanges {
                c: bounds_of("c_bounds", spec.c_bounds, c)?,
                k: bounds_of("k_bounds", spec.k_bounds, k)?,
            }),
            (ActionMode::Gains, None) => {
                return Err(Error::invalid("controller.kind", base.controller.name(), "`pcc` in gains mode"));
            }
            _ => None,
        };
        let reference = Reference::new(&base.reference, base.plant.length);
        let funnel = base.funnel.joints();
        Ok(Self {
            gains: gains.unwrap_or(([0.0; 2], [0.0; 2])),
            base,
            spec,
            ticks_per_step,
            bounds,
            sim: None,
            reference,
            funnel,
            seen: (0.0, Measurement { q: [0.0; 2], dq: [0.0; 2] }),
            prev_action: [0.0; ACTION_MAX],
            done: true,
            divergence: None,
            k: 0,
            total_ticks,
        })
    }

    /// The resolved base config.
    pub fn config(&self) -> &Resolved {
        &self.base
    }

    /// Controller ticks per agent step.
    pub fn ticks_per_step(&self) -> u64 {
        self.ticks_per_step
    }

    /// Entries of an action: 4 in gains mode (c_1, c_2, k_1, k_2), 2 otherwise.
    pub fn action_dim(&self) -> usize {
        if self.spec.mode == ActionMode::Gains { ACTION_MAX } else { 2 }
    }

    /// Gains mode: the `[lo, hi]` bounds of c and of k per joint.
    pub fn gain_bounds(&self) -> Option<(JointRanges, JointRanges)> {
        self.bounds.map(|b| (b.c, b.k))
    }

    /// The config of one episode: the base with the deviation `dev` applied (see
    /// [`crate::uncertainty`] for what it changes), resolved and validated again.
    pub fn episode_config(&self, dev: &Deviation) -> Result<Resolved, Error> {
        let mut cfg = (*self.base).clone();
        dev.apply(&mut cfg)?;
        Resolved::new(cfg)
    }

    /// Start an episode; writes the first observation.
    pub fn reset(&mut self, dev: &Deviation, obs: &mut [f32]) -> Result<(), Error> {
        let cfg = self.episode_config(dev)?;
        let mut sim = SampledSim::new(&cfg)?;
        self.reference = Reference::new(&cfg.reference, cfg.plant.length);
        // The first observation is the sensor's reading at t = 0, the one the first tick's
        // controller uses.
        self.seen = (sim.time(), sim.measure_initial());
        self.gains = pcc_gains(&cfg.controller).unwrap_or(([0.0; 2], [0.0; 2]));
        self.sim = Some(Box::new(sim));
        self.k = 0;
        self.prev_action = [0.0; ACTION_MAX];
        self.done = false;
        self.divergence = None;
        self.observe(obs);
        Ok(())
    }

    /// True after a terminal or truncating step, until the next reset.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The divergence record of the last episode, if it diverged.
    pub fn divergence(&self) -> Option<&Divergence> {
        self.divergence.as_ref()
    }

    fn observe(&self, obs: &mut [f32]) {
        let (t, m) = self.seen;
        let refs = self.reference.eval(t);
        let mut o = [0.0f64; OBS_DIM];
        for i in 0..2 {
            let e = m.q[i] - refs[i].q;
            let de = m.dq[i] - refs[i].dq;
            let (f, df) = self.funnel[i].bound(t, e);
            o[i] = e / f;
            o[2 + i] = DE_TIME * de / f;
            o[4 + i] = m.q[i].sin();
            o[6 + i] = m.q[i].cos();
            o[8 + i] = m.dq[i] / VEL_SCALE;
            o[10 + i] = refs[i].q / std::f64::consts::PI;
            o[12 + i] = refs[i].dq / VEL_SCALE;
            o[14 + i] = refs[i].ddq / ACC_SCALE;
            let (rho0, a) = (self.funnel[i].max_rho0(), self.funnel[i].max_decay());
            o[16 + i] = f / rho0;
            o[18 + i] = df / (rho0 * a);
        }
        o[20..20 + ACTION_MAX].copy_from_slice(&self.prev_action);
        for (dst, src) in obs.iter_mut().zip(o) {
            *dst = clip(src);
        }
    }

    /// One agent step: `action` ([`Stepper::action_dim`] entries, each clipped to [−1, 1]; NaN is
    /// an error) held for `ticks_per_step` controller ticks. Writes the next observation and the
    /// step record.
    pub fn step(&mut self, action: &[f64], obs: &mut [f32], rec: &mut StepRecord) -> Result<(), Error> {
        self.check_step(action)?;
        let begun = self.begin(action)?;
        let Some(sim) = self.sim.as_mut() else {
            return Err(Error::invalid("episode", "finished", "reset() before step()"));
        };
        let ticks = Ticks::run(sim, begun.extra, self.ticks_per_step);
        self.end(begun, ticks, obs, rec);
        Ok(())
    }

    /// The errors [`Stepper::step`] gives `action` before it changes anything.
    fn check_step(&self, action: &[f64]) -> Result<(), Error> {
        let n_act = self.action_dim();
        if action.len() != n_act {
            return Err(Error::invalid("action", format!("{} entries", action.len()), format!("{n_act} entries")));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(Error::invalid(format!("action[{}]", i + 1), action[i], "a finite number in [-1, 1]"));
        }
        if self.done || self.sim.is_none() {
            return Err(Error::invalid("episode", "finished", "reset() before step()"));
        }
        Ok(())
    }

    /// The start of a step: the action clipped, the torque it adds, the gains it schedules.
    fn begin(&mut self, action: &[f64]) -> Result<Begun, Error> {
        let mut a = [0.0; ACTION_MAX];
        for (dst, x) in a.iter_mut().zip(action) {
            *dst = x.clamp(-1.0, 1.0);
        }
        let extra = match self.spec.mode {
            ActionMode::Residual | ActionMode::Torque => [0, 1].map(|i| a[i] * self.spec.torque_scale[i]),
            ActionMode::Gains => [0.0; 2],
        };
        // Borrowed in place (a `SampledSim` is large); taken out only when the episode ends.
        let Some(sim) = self.sim.as_mut() else {
            return Err(Error::invalid("episode", "finished", "reset() before step()"));
        };
        if let Some(b) = self.bounds {
            let c = [0, 1].map(|i| log_scale(b.c[i], a[i]));
            let k = [0, 1].map(|i| log_scale(b.k[i], a[2 + i]));
            sim.set_pcc_gains(c, k)?;
            self.gains = (c, k);
        }
        Ok(Begun { a, extra })
    }

    /// The end of a step, after its ticks: the observation, the reward and the record.
    fn end(&mut self, begun: Begun, ticks: Ticks, obs: &mut [f32], rec: &mut StepRecord) {
        let Begun { a, extra } = begun;
        let n_act = self.action_dim();
        let Ticks { tau_sq, n, early, seen } = ticks;
        if let Some(seen) = seen {
            self.seen = seen;
        }
        self.k += u64::from(n);
        let Some(sim) = self.sim.as_mut() else { return };
        let tau_ms = if n > 0 { tau_sq.map(|s| s / f64::from(n)) } else { [0.0; 2] };
        let t = sim.time();
        let (q, dq) = sim.state();
        let refs = self.reference.eval(t);
        let e = [q[0] - refs[0].q, q[1] - refs[1].q];
        let bound = [0, 1].map(|i| active_bound(&self.funnel[i], t, e[i]));
        let outside = (0..2).any(|i| !(e[i].abs() < bound[i]));
        let at_end = self.k >= self.total_ticks;
        *rec = StepRecord::default();
        let (mut terminated, mut truncated) = (false, false);
        if outside || early || at_end {
            if !early {
                // Let the rollout record the breach or the end: a tick at a state outside the
                // funnel, or at the end, stops before integrating.
                sim.tick([0.0; 2]);
            }
            let metrics = self.sim.take().map(|sim| sim.finish().metrics).unwrap_or_default();
            if let Some(b) = metrics.breach {
                terminated = true;
                rec.write_breach(&b);
            }
            if let Some(d) = metrics.divergence {
                terminated = true;
                rec.diverged = true;
                rec.divergence_t = d.t;
                rec.divergence_joint = d.joint;
                self.divergence = Some(d);
            }
            truncated = !terminated;
        }
        let w = self.spec.weights;
        let ratio = [0, 1].map(|i| e[i] / bound[i]);
        let sq = |x: f64| if x.is_finite() { (x * x).min(25.0) } else { 25.0 };
        let track = -w.track * (sq(ratio[0]) + sq(ratio[1]));
        let ts = self.spec.torque_scale;
        let torque = -w.torque * (tau_ms[0] / (ts[0] * ts[0]) + tau_ms[1] / (ts[1] * ts[1]));
        let rate = -w.rate * (0..n_act).map(|j| (a[j] - self.prev_action[j]).powi(2)).sum::<f64>();
        let breach = if terminated { -w.breach } else { 0.0 };
        let [track, torque, rate, breach] = [track, torque, rate, breach].map(|x| finite_or_max(x, -f64::MAX));
        rec.reward = finite_or_max(((track + torque) + rate) + breach, -f64::MAX);
        rec.reward_track = track;
        rec.reward_torque = torque;
        rec.reward_rate = rate;
        rec.reward_breach = breach;
        let violation = outside || rec.breach;
        rec.cost = f64::from(u8::from(violation));
        rec.constraint_violation = violation;
        rec.constraint_values = ratio.map(|r| if r.is_finite() { r.abs() - 1.0 } else { f64::MAX });
        rec.t = t;
        rec.q = q;
        rec.dq = dq;
        rec.e = e;
        rec.bound = bound;
        rec.agent_torque = extra;
        rec.gain_k = self.gains.1;
        rec.gain_c = self.gains.0;
        rec.torque_rms = tau_ms.map(|x| finite_or_max(x.sqrt(), f64::MAX));
        rec.terminated = terminated;
        rec.truncated = truncated;
        self.prev_action = a;
        self.done = terminated || truncated;
        self.observe(obs);
    }
}

/// What a step decided before its ticks.
#[derive(Clone, Copy, Debug)]
struct Begun {
    /// The action, clipped.
    a: [f64; ACTION_MAX],
    /// Torque added to the controller's command (N·m).
    extra: [f64; 2],
}

/// What a step's ticks leave for its end.
#[derive(Clone, Copy, Debug, Default)]
struct Ticks {
    /// Σ τ² of the applied torque over the ticks that integrated, and their number.
    tau_sq: [f64; 2],
    n: u32,
    /// The rollout ended during the step.
    early: bool,
    /// The last measurement the controller read, and when.
    seen: Option<(f64, Measurement)>,
}

impl Ticks {
    /// Up to `count` ticks of `sim` alone with `extra` torque, counted; it stops where the
    /// rollout ends.
    fn run(sim: &mut SampledSim, extra: [f64; 2], count: u64) -> Self {
        let mut ticks = Ticks::default();
        for _ in 0..count {
            let t0 = sim.time();
            let status = sim.tick(extra);
            ticks.count(t0, sim);
            if status == Status::Finished {
                ticks.early = true;
                break;
            }
        }
        ticks
    }

    /// Count a tick that started at `t0`, from what `sim` reports after it.
    fn count(&mut self, t0: f64, sim: &SampledSim) {
        #[allow(clippy::float_cmp)] // the clock is k · T_s: it moves exactly when the tick integrated
        let integrated = sim.time() != t0;
        if integrated {
            if let Some(m) = sim.last_measurement() {
                self.seen = Some((t0, m));
            }
            let (tau, _) = sim.last_torque();
            self.tau_sq[0] += tau[0] * tau[0];
            self.tau_sq[1] += tau[1] * tau[1];
            self.n += 1;
        }
    }
}

/// [`Stepper::step`] of many envs at once (one row of `actions`, `obs` and `recs` per env; an
/// env with `skip` set is left alone): the envs that run on the lanes of the batched engine
/// ([`crate::batch`]) tick in lockstep, [`LANES`] at a time, the others one by one. The same
/// numbers as a `step` each. Every action is checked before any env steps.
pub fn step_many(
    envs: &mut [Stepper],
    actions: &[f64],
    skip: &[bool],
    obs: &mut [f32],
    recs: &mut [StepRecord],
) -> Result<(), Error> {
    let n = envs.len();
    let dim = envs.first().map_or(0, Stepper::action_dim);
    if actions.len() != n * dim || skip.len() != n || obs.len() != n * OBS_DIM || recs.len() != n {
        return Err(Error::invalid("step_many", "buffers of other lengths", "one row per env in each"));
    }
    for (i, env) in envs.iter().enumerate() {
        if !skip[i] {
            env.check_step(&actions[i * dim..(i + 1) * dim])?;
        }
    }
    let mut begun = Vec::with_capacity(n);
    for (i, env) in envs.iter_mut().enumerate() {
        begun.push(if skip[i] { None } else { Some(env.begin(&actions[i * dim..(i + 1) * dim])?) });
    }
    let mut ticks = vec![Ticks::default(); n];
    // The envs that tick on lanes, by shape; the others tick alone.
    let mut groups: Vec<(Shape, Vec<usize>)> = Vec::new();
    for i in (0..n).filter(|&i| !skip[i]) {
        let Some(sim) = envs[i].sim.as_mut() else { continue };
        match Shape::of(sim) {
            Some(shape) => match groups.iter_mut().find(|(s, _)| *s == shape) {
                Some((_, members)) => members.push(i),
                None => groups.push((shape, vec![i])),
            },
            None => ticks[i] = Ticks::run(sim, begun[i].expect("not skipped").extra, envs[i].ticks_per_step),
        }
    }
    let arch = pulp::Arch::new();
    ENGINES.with_borrow_mut(|engines| {
        for (shape, members) in groups {
            let k = match engines.iter().position(|e| *e.shape() == shape) {
                Some(k) => k,
                None => {
                    engines.push(Lockstep::stepping(shape));
                    engines.len() - 1
                }
            };
            let engine = &mut engines[k];
            for chunk in members.chunks(LANES) {
                engine
                    .restep(chunk.iter().map(|&i| envs[i].sim.take().expect("grouped envs have a rollout")).collect());
                for (l, &i) in chunk.iter().enumerate() {
                    let extra = begun[i].expect("not skipped").extra;
                    (engine.extra[0][l], engine.extra[1][l]) = (extra[0], extra[1]);
                }
                let mut lane_ticks = [Ticks::default(); LANES];
                let count = envs[chunk[0]].ticks_per_step;
                arch.dispatch(LockstepTicks { engine: &mut *engine, ticks: &mut lane_ticks, count });
                for ((&i, sim), t) in chunk.iter().zip(engine.take_sims()).zip(lane_ticks) {
                    envs[i].sim = Some(sim);
                    ticks[i] = t;
                }
            }
        }
    });
    for (i, env) in envs.iter_mut().enumerate() {
        if let Some(b) = begun[i] {
            env.end(b, ticks[i], &mut obs[i * OBS_DIM..(i + 1) * OBS_DIM], &mut recs[i]);
        }
    }
    Ok(())
}

thread_local! {
    /// The lane engines of [`step_many`], one per shape met on this thread, kept between calls
    /// so that a vector env's step reuses their buffers (the results do not depend on them).
    static ENGINES: std::cell::RefCell<Vec<Lockstep>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `count` ticks of a stepping [`Lockstep`], each lane's counted as [`Stepper::step`] counts.
struct LockstepTicks<'a> {
    engine: &'a mut Lockstep,
    ticks: &'a mut [Ticks; LANES],
    count: u64,
}

impl WithSimd for LockstepTicks<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let Self { engine, ticks, count } = self;
        for _ in 0..count {
            if engine.idle() {
                break;
            }
            let mut t0 = [None; LANES];
            for (l, t) in t0.iter_mut().enumerate() {
                *t = engine.sim(l).filter(|s| !s.is_finished()).map(SampledSim::time);
            }
            engine.tick(Vectors(simd));
            for l in 0..LANES {
                let (Some(t0), Some(sim)) = (t0[l], engine.sim(l)) else { continue };
                ticks[l].count(t0, sim);
                if sim.is_finished() {
                    ticks[l].early = true;
                }
            }
        }
    }
}

impl StepRecord {
    fn write_breach(&mut self, b: &Breach) {
        self.breach = true;
        self.breach_t = b.t;
        self.breach_joint = b.joint;
        self.breach_error = b.error;
        self.breach_bound = b.bound;
        self.breach_funnel = match b.funnel {
            FunnelKind::Spec => 0.0,
            FunnelKind::Controller => 1.0,
        };
        self.breach_between_samples = b.between_samples;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_scale_hits_the_bounds() {
        assert_eq!(log_scale([2.0, 8.0], -1.0).to_bits(), 2.0f64.to_bits());
        assert!((log_scale([2.0, 8.0], 1.0) - 8.0).abs() < 1e-12);
        assert!((log_scale([2.0, 8.0], 0.0) - 4.0).abs() < 1e-12);
        assert_eq!(log_scale([3.5, 3.5], 0.3).to_bits(), 3.5f64.to_bits());
    }
}

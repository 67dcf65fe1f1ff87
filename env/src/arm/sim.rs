//! The sampled closed loop of an n-joint arm: at every tick of T_s the joint controllers read
//! the sensor, their commands go through the actuators and are held, and the chain is
//! integrated over the period by RK4 substeps with the disturbance at the stage times. The
//! order of a tick is the 2-link `SampledSim::tick`'s: spec check on the true error, sensor,
//! controllers (joint i from joint i's signals only), adaptive states, actuator, integration,
//! divergence check.
//!
//! Why one file: the tick's pieces (spec check with its dense-time margin, integration, the
//! running sums, the summary) share one accumulator and must keep the 2-link loop's order step
//! for step, which the batched arm lanes also call piece by piece; side by side, that order is
//! read and changed in one place.

use crate::chain::{Chain, JointVector, MAX_JOINTS};
use crate::controller::{Adaptation, JointController, JointSignals, Law};
use crate::dense::{Node, Pending};
use crate::error::Error;
use crate::funnel::Funnel;
use crate::metrics::{Breach, Divergence, FunnelKind};

use super::metrics::{ArmMetrics, ArmRollout, ArmTrajectory, JointLimitHit};
use crate::rbf::RbfLayout;

use super::config::{ArmActuator, ArmConfig, ArmController};
use super::parts::{ArmAct, ArmDist, ArmMeasurement, ArmRef, ArmSensor, Held};

/// Run an arm's closed loop to the end.
pub fn simulate_arm(cfg: &ArmConfig) -> Result<ArmRollout, Error> {
    Ok(ArmSim::new(cfg)?.run())
}

/// What a tick holds over its period: the actuators' input (and as a torque law of the true
/// velocity), which joints saturated, and the commanded torque.
pub(crate) struct HeldTick {
    pub(crate) held: Held,
    pub(crate) input: JointVector,
    pub(crate) saturated: [bool; MAX_JOINTS],
    pub(crate) cmd: JointVector,
}

/// An n-joint sampled-time rollout, stepped tick by tick.
pub struct ArmSim {
    n: usize,
    chain: Chain,
    act: ArmAct,
    sensor: ArmSensor,
    dist: ArmDist,
    reference: ArmRef,
    spec: Vec<Funnel>,
    joints: Vec<JointController>,
    stops_at_breach: bool,
    dt: f64,
    substeps: usize,
    ticks: u64,
    k: u64,
    q: JointVector,
    dq: JointVector,
    w: Vec<Vec<f64>>,
    dw: Vec<Vec<f64>>,
    sigma: JointVector,
    stage: Vec<JointVector>,
    max_velocity: f64,
    log_every: u64,
    traj: Option<ArmTrajectory>,
    acc: Acc,
    finished: bool,
    /// What the controllers read at the last tick, and the torque held over it.
    measured: Option<ArmMeasurement>,
    /// The sensor's reading at t = 0 taken by [`ArmSim::measure_initial`], which the first tick
    /// then uses instead of reading the sensor again (its noise and filter advance once a tick).
    initial: Option<ArmMeasurement>,
    last_tau: JointVector,
    last_cmd: JointVector,
    /// The DC motors' electrical constants, for the power drawn (`None`: ideal actuator).
    supply: Option<Supply>,
}

/// What the electrical power of the DC motors needs beyond [`ArmAct`]'s torque constants: the
/// back-EMF constant through the gearing N K_b and the winding resistance R, per joint.
struct Supply {
    k_b_n: JointVector,
    r: JointVector,
}

impl Supply {
    fn new(cfg: &ArmActuator, gear_ratio: &[f64]) -> Option<Self> {
        let ArmActuator::DcMotor { back_emf_constant: kb, resistance, .. } = cfg else { return None };
        let (mut k_b_n, mut r) = (JointVector::zeros(), JointVector::zeros());
        for (i, n) in gear_ratio.iter().enumerate() {
            (k_b_n[i], r[i]) = (n * kb[i], resistance[i]);
        }
        Some(Self { k_b_n, r })
    }

    /// Σ V_i I_i with I = (V − N K_b q̇)/R (W): the 2-link `Actuator::power`'s operations, in
    /// joint order, so a 2-joint arm draws the same bits.
    #[inline]
    fn power(&self, n: usize, voltage: &JointVector, dq: &JointVector) -> f64 {
        (0..n).map(|i| voltage[i] * (voltage[i] - self.k_b_n[i] * dq[i]) / self.r[i]).sum()
    }
}

/// Running sums of the metrics, each accumulated as the 2-link `metrics::Accumulator` does (the
/// same samples, weights and order), so the 2-link chain reports the 2-link loop's numbers.
#[derive(Default)]
struct Acc {
    t: f64,
    /// 1 − sim.violation_margin: the ratio |e|/F above which the violation grows.
    threshold: f64,
    /// The start of the final 20 % of the run, for `final_max_error`.
    final_from: f64,
    tau_sq: JointVector,
    cmd_sq: JointVector,
    peak: JointVector,
    sat_time: JointVector,
    tv: JointVector,
    last_tau: Option<JointVector>,
    torque_time: f64,
    err_sq: JointVector,
    err_time: f64,
    max_ratio: JointVector,
    min_margin: JointVector,
    sampled_max_ratio: JointVector,
    sampled_min_margin: JointVector,
    /// Each joint's control interval in progress, for the dense-time margin.
    dense: [Pending; MAX_JOINTS],
    final_max: JointVector,
    energy: f64,
    violation: f64,
    steps: u64,
    breach: Option<Breach>,
    divergence: Option<Divergence>,
    joint_limit: Option<JointLimitHit>,
}

impl Acc {
    /// As the 2-link `Accumulator::dense_floor`.
    #[inline(always)]
    fn dense_floor(&self, i: usize) -> f64 {
        self.min_margin[i].max(1.0 - self.threshold) + 1e-9
    }

    /// As the 2-link `Accumulator::interval`: a control interval of length `dt` whose dense
    /// margin on joint `i` is `margin`.
    #[inline]
    fn interval(&mut self, dt: f64, i: usize, margin: f64) {
        let ratio = 1.0 - margin;
        self.max_ratio[i] = self.max_ratio[i].max(ratio);
        self.min_margin[i] = self.min_margin[i].min(margin);
        let v = (ratio - self.threshold).max(0.0);
        self.violation += dt * v * v;
    }
}

impl ArmSim {
    /// Build the loop; every field is checked against the chain's joint count.
    pub fn new(cfg: &ArmConfig) -> Result<Self, Error> {
        let chain_cfg = cfg.chain_config()?;
        let chain = Chain::actual(&chain_cfg)?;
        let nominal = Chain::nominal(&chain_cfg)?;
        cfg.validate(&chain)?;
        let n = chain.n_joints();
        let gear: Vec<f64> = chain_cfg.links.iter().map(|l| l.gear_ratio).collect();
        let act = ArmAct::new(&cfg.actuator, &gear);
        let reference = ArmRef::new(&cfg.reference, &nominal, cfg.sim.duration)?;
        let spec = cfg.funnel.joints();
        let r0 = reference.eval(0.0);
        let mut q = JointVector::zeros();
        let mut dq = JointVector::zeros();
        for i in 0..n {
            q[i] = r0[i].q + cfg.initial.error.get(i).copied().unwrap_or(0.0);
            dq[i] = cfg.initial.velocity.get(i).copied().unwrap_or(0.0);
        }
        for (i, f) in spec.iter().enumerate() {
            let e = q[i] - r0[i].q;
            let (bound, _) = f.bound(0.0, e);
            if !(e.abs() < bound) {
                return Err(Error::InitialErrorOutsideFunnel {
                    joint: i + 1,
                    error: e,
                    bound,
                    funnel: "funnel".into(),
                });
            }
        }
        for (i, j) in chain.joints().iter().enumerate() {
            if let Some([lo, hi]) = j.limits
                && !(lo <= q[i] && q[i] <= hi)
            {
                return Err(Error::invalid(
                    format!("initial.error[{}]", i + 1),
                    q[i] - r0[i].q,
                    format!("q_{} = q_d(0) + error = {} rad inside the joint's limits [{lo}, {hi}] rad", i + 1, q[i]),
                ));
            }
        }
        let joints = controllers(cfg, &nominal, &reference, &spec)?;
        let dt = cfg.sim.sample_period;
        let substeps = if cfg.sim.substeps > 0 { cfg.sim.substeps } else { stable_substeps(&chain, &act, &q, dt) };
        let units: Vec<usize> = joints.iter().map(JointController::units).collect();
        let ticks = (cfg.sim.duration / dt).round() as u64;
        let log_every = if cfg.sim.log_period > 0.0 { (cfg.sim.log_period / dt).round().max(1.0) as u64 } else { 0 };
        let sigma0 = cfg.controller.common().adaptation.sigma_hat0;
        let mut sigma = JointVector::zeros();
        (0..n).for_each(|i| sigma[i] = sigma0);
        let mut min_margin = JointVector::zeros();
        (0..n).for_each(|i| min_margin[i] = f64::INFINITY);
        Ok(Self {
            n,
            act,
            sensor: ArmSensor::new(&cfg.sensor, dt, cfg.sim.seed),
            dist: ArmDist::new(&cfg.disturbance, cfg.sim.seed),
            reference,
            spec,
            joints,
            stops_at_breach: cfg.sim.stop_on_breach || matches!(cfg.controller, ArmController::Pcc { .. }),
            dt,
            substeps,
            ticks,
            k: 0,
            q,
            dq,
            w: units.iter().map(|&u| vec![0.0; u]).collect(),
            dw: units.iter().map(|&u| vec![0.0; u]).collect(),
            sigma,
            stage: vec![JointVector::zeros(); 2 * substeps + 1],
            max_velocity: cfg.sim.max_velocity,
            log_every,
            traj: (log_every > 0).then(|| ArmTrajectory { n, ..ArmTrajectory::default() }),
            acc: Acc {
                min_margin,
                sampled_min_margin: min_margin,
                threshold: 1.0 - cfg.sim.violation_margin,
                // Of the ticks actually run, as the 2-link loop's `Accumulator::new`.
                final_from: 0.8 * (ticks as f64 * dt),
                ..Acc::default()
            },
            finished: false,
            measured: None,
            initial: None,
            last_tau: JointVector::zeros(),
            last_cmd: JointVector::zeros(),
            supply: Supply::new(&cfg.actuator, &gear),
            chain,
        })
    }

    /// Number of joints.
    pub fn n_joints(&self) -> usize {
        self.n
    }

    /// The true chain the loop integrates.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The controller period T_s (s).
    pub fn period(&self) -> f64 {
        self.dt
    }

    /// RK4 substeps per period.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// Whether the actuators are DC motors (their torque then depends on the true velocity).
    pub fn has_motors(&self) -> bool {
        self.supply.is_some()
    }

    /// Whether the run logs a trajectory.
    pub fn logs(&self) -> bool {
        self.log_every > 0
    }

    /// The rest of the run, alone, and its metrics (and trajectory).
    pub fn run(mut self) -> ArmRollout {
        while self.tick() {}
        self.finish()
    }

    /// The true state (q, q̇) as joint-space vectors.
    pub(crate) fn state_vectors(&self) -> (JointVector, JointVector) {
        (self.q, self.dq)
    }

    /// Set the true state at the end of an integration done elsewhere (the batched engine's).
    pub(crate) fn set_state(&mut self, q: JointVector, dq: JointVector) {
        (self.q, self.dq) = (q, dq);
    }

    /// F_d at the RK4 stage times of the period [`ArmSim::begin_tick`] started.
    pub(crate) fn stages(&self) -> &[JointVector] {
        &self.stage
    }

    /// Current time (s).
    pub fn time(&self) -> f64 {
        self.k as f64 * self.dt
    }

    /// True joint state (q, q̇), n entries each.
    pub fn state(&self) -> (&[f64], &[f64]) {
        (&self.q.as_slice()[..self.n], &self.dq.as_slice()[..self.n])
    }

    /// One controller period; `false` once the run has ended. Allocation-free when nothing is
    /// logged.
    pub fn tick(&mut self) -> bool {
        self.tick_with(&JointVector::zeros(), true)
    }

    /// [`ArmSim::tick`] with `extra` (N·m, entries 0..n) added to the command: a residual
    /// policy's torque. Without `feedback` the controllers are not run (nor their adaptive
    /// states): the command is `extra` alone, a policy's own torque.
    pub fn tick_with(&mut self, extra: &JointVector, feedback: bool) -> bool {
        let Some(held) = self.begin_tick(extra, feedback) else { return false };
        let before = (self.q, self.dq);
        self.integrate(&held);
        self.end_tick(before)
    }

    /// A tick up to the integration: the spec check, the sensor, the controllers and the
    /// actuator; the input to hold over the period, or `None` when the run has ended (at a
    /// breach, a singular controller or the end). The batched engine runs this per lane, then
    /// integrates all lanes at once.
    pub(crate) fn begin_tick(&mut self, extra: &JointVector, feedback: bool) -> Option<HeldTick> {
        if self.finished {
            return None;
        }
        let n = self.n;
        let t = self.time();
        let refs = self.reference.eval(t);
        let mut bound = [0.0; MAX_JOINTS];
        let at_end = self.k >= self.ticks;
        let weight = if at_end { 0.0 } else { self.dt };
        let h = self.dt / self.substeps as f64;
        let mut between = None;
        for i in 0..n {
            let e = self.q[i] - refs[i].q;
            let spec = self.spec[i].at(t, None);
            let (upper, lower) = spec.sides();
            bound[i] = if e >= 0.0 { upper } else { lower };
            let ratio = e.abs() / bound[i];
            let acc = &mut self.acc;
            acc.err_sq[i] += weight * e * e;
            acc.sampled_max_ratio[i] = acc.sampled_max_ratio[i].max(ratio);
            acc.sampled_min_margin[i] = acc.sampled_min_margin[i].min(1.0 - ratio);
            acc.max_ratio[i] = acc.max_ratio[i].max(ratio);
            acc.min_margin[i] = acc.min_margin[i].min(1.0 - ratio);
            if t >= acc.final_from {
                acc.final_max[i] = acc.final_max[i].max(e.abs());
            }
            // The control interval that ends here, in dense time (as the 2-link loop's
            // `SampledSim::check_spec`).
            let node = Node { e, de: self.dq[i] - refs[i].dq, upper: spec.upper, lower: spec.lower };
            let slack = self.reference.dense_slack(i, t - h, h);
            let floor = acc.dense_floor(i);
            if let Some(m) = acc.dense[i].close(node, t, h, slack, floor) {
                acc.interval(self.dt, i, m.margin);
                if m.margin <= 0.0 && between.is_none() {
                    let funnel = FunnelKind::Spec;
                    between = Some(Breach {
                        t: m.t,
                        joint: i + 1,
                        error: m.error,
                        bound: m.bound,
                        funnel,
                        between_samples: true,
                    });
                }
            }
        }
        self.acc.err_time += weight;
        self.acc.t = self.acc.t.max(t);
        if self.acc.breach.is_none() {
            let sampled = (0..n).find(|&i| !((self.q[i] - refs[i].q).abs() < bound[i])).map(|i| Breach {
                t,
                joint: i + 1,
                error: self.q[i] - refs[i].q,
                bound: bound[i],
                funnel: FunnelKind::Spec,
                between_samples: false,
            });
            self.acc.breach = sampled.or(between);
            if self.acc.breach.is_some() && self.stops_at_breach {
                self.stop(t, &refs, &bound, &JointVector::zeros());
                return None;
            }
        }
        if at_end {
            self.stop(t, &refs, &bound, &JointVector::zeros());
            return None;
        }
        let m = match self.initial.take() {
            Some(m) => m,
            None => self.sensor.measure(n, &self.q, &self.dq),
        };
        self.measured = Some(m);
        let mut u = JointVector::zeros();
        for i in (0..n).filter(|_| feedback) {
            // Decentralised: joint i's controller gets joint i's signals and nothing else.
            let s = JointSignals { t, q: m.q[i], dq: m.dq[i], qd: refs[i].q, dqd: refs[i].dq, ddqd: refs[i].ddq };
            match self.joints[i].evaluate(&s, &self.w[i], self.sigma[i], &mut self.dw[i]) {
                Ok(o) => {
                    u[i] = o.u;
                    self.sigma[i] += self.dt * o.dsigma;
                }
                Err(singular) => {
                    self.acc.breach.get_or_insert(Breach {
                        t,
                        joint: i + 1,
                        error: singular.error,
                        bound: singular.bound,
                        funnel: FunnelKind::Controller,
                        between_samples: false,
                    });
                    self.stop(t, &refs, &bound, &JointVector::zeros());
                    return None;
                }
            }
        }
        for i in (0..n).filter(|_| feedback) {
            for (w, d) in self.w[i].iter_mut().zip(&self.dw[i]) {
                *w += self.dt * d;
            }
        }
        for i in 0..n {
            u[i] += extra[i];
        }
        let drive = self.act.command(n, &u, &m.dq);
        let held = self.act.held(&drive.input);
        let tau0 = held.torque(&self.dq);
        (self.last_tau, self.last_cmd) = (tau0, u);
        if self.log_every > 0 && self.k.is_multiple_of(self.log_every) {
            self.log(t, &refs, &bound, &tau0);
        }
        let h = self.dt / self.substeps as f64;
        self.dist.eval_grid(t, 0.5 * h, &mut self.stage);
        Some(HeldTick { held, input: drive.input, saturated: drive.saturated, cmd: u })
    }

    /// A tick after the integration (`before`: the state it started from): the clock, the joint
    /// limits and the divergence check; `false` once the run has ended.
    pub(crate) fn end_tick(&mut self, before: (JointVector, JointVector)) -> bool {
        let n = self.n;
        self.acc.steps += 1;
        self.k += 1;
        let t1 = self.time();
        if let Some(hit) = self.joint_limit(t1) {
            self.acc.joint_limit = Some(hit);
            self.acc.t = t1;
            self.finished = true;
            return false;
        }
        if let Some(d) = self.divergence(t1) {
            let r = self.reference.eval(t1);
            if self.acc.breach.is_none() {
                for i in 0..n {
                    let e = self.q[i] - r[i].q;
                    let (b, _) = self.spec[i].bound(t1, e);
                    if e.is_finite() && !(e.abs() < b) {
                        self.acc.breach = Some(Breach {
                            t: t1,
                            joint: i + 1,
                            error: e,
                            bound: b,
                            funnel: FunnelKind::Spec,
                            between_samples: false,
                        });
                        break;
                    }
                }
            }
            if !(self.q.iter().chain(self.dq.iter()).all(|x| x.is_finite())) {
                (self.q, self.dq) = before;
                self.k -= 1;
            }
            self.acc.divergence = Some(d);
            self.finished = true;
            return false;
        }
        true
    }

    fn joint_limit(&self, t: f64) -> Option<JointLimitHit> {
        self.chain.joints().iter().enumerate().find_map(|(i, j)| {
            let [lo, hi] = j.limits?;
            let q = self.q[i];
            if q < lo {
                Some(JointLimitHit { t, joint: i + 1, q, limit: lo })
            } else if q > hi {
                Some(JointLimitHit { t, joint: i + 1, q, limit: hi })
            } else {
                None
            }
        })
    }

    /// Replace the PCC gains c, k of every joint from the next tick on (gain scheduling; the
    /// adaptive states are kept). Refused for another controller, a length other than n, or
    /// gains that are not > 0.
    pub fn set_pcc_gains(&mut self, c: &[f64], k: &[f64]) -> Result<(), Error> {
        super::config::per_joint("controller.c", c, self.n)?;
        super::config::per_joint("controller.k", k, self.n)?;
        for i in 0..self.n {
            crate::check::positive(format_args!("controller.c[{}]", i + 1), c[i])?;
            crate::check::positive(format_args!("controller.k[{}]", i + 1), k[i])?;
        }
        for (i, j) in self.joints.iter_mut().enumerate() {
            let Law::Pcc { c: ci, k: ki, .. } = &mut j.law else {
                return Err(Error::invalid("controller.kind", "not pcc", "pcc (gain scheduling needs a PCC)"));
            };
            (*ci, *ki) = (c[i], k[i]);
        }
        Ok(())
    }

    /// The sensor's reading of the initial state (encoder quantisation and noise as every later
    /// one; deterministic per `sim.seed`): the measurement the first tick's controllers then use,
    /// so calling it does not change the run, and calling it again returns the same reading.
    /// After the first tick, the last tick's measurement. (q, q̇; entries 0..n.)
    pub fn measure_initial(&mut self) -> (JointVector, JointVector) {
        let n = self.n;
        let m = match self.measured {
            Some(m) => m,
            None => *self.initial.get_or_insert_with(|| self.sensor.measure(n, &self.q, &self.dq)),
        };
        (m.q, m.dq)
    }

    /// What the controllers read at the last tick (q, q̇; n entries each), `None` before it.
    pub fn last_measurement(&self) -> Option<(&[f64], &[f64])> {
        self.measured.as_ref().map(|m| (&m.q.as_slice()[..self.n], &m.dq.as_slice()[..self.n]))
    }

    /// The applied and the commanded torque held over the last tick (N·m, n entries each).
    pub fn last_torque(&self) -> (&[f64], &[f64]) {
        (&self.last_tau.as_slice()[..self.n], &self.last_cmd.as_slice()[..self.n])
    }

    /// q_d, q̇_d, q̈_d of every joint at t (entries 0..n).
    pub fn reference_at(&self, t: f64) -> [crate::reference::JointRef; MAX_JOINTS] {
        self.reference.eval(t)
    }

    /// The spec funnel of every joint.
    pub fn funnels(&self) -> &[Funnel] {
        &self.spec
    }

    /// The disturbance torque F_d of every joint at t (N·m; entries 0..n).
    pub fn disturbance_at(&self, t: f64) -> JointVector {
        let mut out = [JointVector::zeros()];
        self.dist.eval_grid(t, 0.0, &mut out);
        out[0]
    }

    /// What bounds each joint's torque at its velocity q̇: τ_i + B_e,i q̇_i ∈ [−limit_i, limit_i],
    /// with limit = the torque limit and B_e = 0 for an ideal actuator (∞: none), and
    /// limit = k_τ V_max for a DC motor. Returns (limit, B_e).
    pub fn torque_bounds(&self) -> (JointVector, JointVector) {
        match &self.act {
            ArmAct::Ideal { limit } => (*limit, JointVector::zeros()),
            ArmAct::Motor { k_tau, b_e, v_max } => (k_tau.component_mul(v_max), *b_e),
        }
    }

    /// The true arm over one controller period from any state, open loop: (q, q̇) at t0 + T_s
    /// from (q, q̇) at t0 with the torque command `tau` held as a tick without feedback
    /// ([`ArmSim::tick_with`]`(tau, false)`) holds it under an exact sensor (the actuator's
    /// input from `tau` at the velocity at t0, saturated; a DC motor's voltage held), with the
    /// same RK4 substeps and disturbance. `stage` is scratch for the disturbance (resized to
    /// 2·substeps + 1). The minimum-torque benchmark's interval map; the run's own state is
    /// not touched.
    pub fn open_loop_period(
        &self,
        t0: f64,
        (q, dq): (&JointVector, &JointVector),
        tau: &JointVector,
        stage: &mut Vec<JointVector>,
    ) -> (JointVector, JointVector) {
        let drive = self.act.command(self.n, tau, dq);
        let held = self.act.held(&drive.input);
        let h = self.dt / self.substeps as f64;
        stage.resize(2 * self.substeps + 1, JointVector::zeros());
        self.dist.eval_grid(t0, 0.5 * h, stage);
        let (mut q, mut dq) = (*q, *dq);
        for s in 0..self.substeps {
            let d = &stage[2 * s..2 * s + 3];
            (q, dq) = self.chain.rk4_step(h, &q, &dq, |k, _, dq| held.torque(dq) - d[k]);
        }
        (q, dq)
    }

    /// The run has ended (a tick returned `false`).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// How the run stands: its first breach, its divergence, its joint-limit hit.
    pub fn outcome(&self) -> (Option<&Breach>, Option<&Divergence>, Option<&JointLimitHit>) {
        (self.acc.breach.as_ref(), self.acc.divergence.as_ref(), self.acc.joint_limit.as_ref())
    }

    fn divergence(&self, t: f64) -> Option<Divergence> {
        for i in 0..self.n {
            if !self.q[i].is_finite() || !self.dq[i].is_finite() {
                return Some(Divergence { t, joint: i + 1, reason: "state became non-finite".into() });
            }
            if self.dq[i].abs() > self.max_velocity {
                return Some(Divergence {
                    t,
                    joint: i + 1,
                    reason: format!(
                        "velocity {:.4e} rad/s exceeds sim.max_velocity = {}",
                        self.dq[i], self.max_velocity
                    ),
                });
            }
        }
        None
    }

    /// The chain over one period with the actuator input held: `substeps` RK4 steps, F_d at the
    /// stage times t0 + j h/2 (put in `stage` by [`ArmSim::begin_tick`]).
    fn integrate(&mut self, tick: &HeldTick) {
        let h = self.dt / self.substeps as f64;
        let (mut q, mut dq) = (self.q, self.dq);
        for s in 0..self.substeps {
            self.account_substep(h, tick, &dq);
            let d = &self.stage[2 * s..2 * s + 3];
            let stages;
            (q, dq, stages) = self.chain.rk4_step_stages(h, &q, &dq, |k, _, dq| tick.held.torque(dq) - d[k]);
            self.account_dense(s, &stages, &q, &dq);
        }
        (self.q, self.dq) = (q, dq);
    }

    /// Substep `index` of the period begun at this tick, for the dense-time margin: its RK4 stage
    /// accelerations and, for a substep that ends inside the period, its end state (q, q̇) as a
    /// node (the 2-link loop's `sim::dense_substep`, joint by joint).
    #[inline]
    pub(crate) fn account_dense(&mut self, index: usize, stages: &[JointVector; 4], q: &JointVector, dq: &JointVector) {
        for (i, pending) in self.acc.dense.iter_mut().enumerate().take(self.n) {
            pending.stages(stages.map(|a| a[i]));
        }
        if index + 1 == self.substeps {
            return;
        }
        let h = self.dt / self.substeps as f64;
        let t0 = self.time();
        let (t_start, t_end) = (t0 + index as f64 * h, t0 + (index + 1) as f64 * h);
        let refs = self.reference.eval(t_end);
        for i in 0..self.n {
            let spec = self.spec[i].at(t_end, None);
            let node = Node { e: q[i] - refs[i].q, de: dq[i] - refs[i].dq, upper: spec.upper, lower: spec.lower };
            let slack = self.reference.dense_slack(i, t_start, h);
            let floor = self.acc.dense_floor(i);
            self.acc.dense[i].substep(node, t_end, h, slack, floor);
        }
    }

    /// The torque metrics of one substep of length `h`, at its start (true velocity `dq`; the
    /// commanded torque held over the period).
    #[inline]
    pub(crate) fn account_substep(&mut self, h: f64, tick: &HeldTick, dq: &JointVector) {
        let (acc, n, cmd) = (&mut self.acc, self.n, &tick.cmd);
        let tau = tick.held.torque(dq);
        for i in 0..n {
            acc.tau_sq[i] += h * tau[i] * tau[i];
            acc.cmd_sq[i] += h * cmd[i] * cmd[i];
            acc.peak[i] = acc.peak[i].max(tau[i].abs());
            if tick.saturated[i] {
                acc.sat_time[i] += h;
            }
            if let Some(last) = &acc.last_tau {
                acc.tv[i] += (tau[i] - last[i]).abs();
            }
        }
        acc.last_tau = Some(tau);
        if let Some(supply) = &self.supply {
            acc.energy += h * supply.power(n, &tick.input, dq);
        }
        acc.torque_time += h;
    }

    fn log(&mut self, t: f64, refs: &super::parts::Refs, bound: &[f64; MAX_JOINTS], tau: &JointVector) {
        let n = self.n;
        let finite =
            self.q.iter().take(n).chain(self.dq.iter().take(n)).chain(tau.iter().take(n)).all(|x| x.is_finite());
        let spec = &self.spec;
        if let Some(traj) = self.traj.as_mut().filter(|_| finite) {
            traj.t.push(t);
            traj.q.extend_from_slice(&self.q.as_slice()[..n]);
            traj.dq.extend_from_slice(&self.dq.as_slice()[..n]);
            traj.qd.extend(refs.iter().take(n).map(|r| r.q));
            traj.dqd.extend(refs.iter().take(n).map(|r| r.dq));
            traj.e.extend((0..n).map(|i| self.q[i] - refs[i].q));
            traj.bound.extend_from_slice(&bound[..n]);
            for f in spec.iter() {
                let (upper, lower) = f.sides(t);
                traj.upper.push(upper);
                traj.lower.push(lower);
            }
            traj.tau.extend_from_slice(&tau.as_slice()[..n]);
        }
    }

    fn stop(&mut self, t: f64, refs: &super::parts::Refs, bound: &[f64; MAX_JOINTS], tau: &JointVector) -> bool {
        if self.log_every > 0 {
            self.log(t, refs, bound, tau);
        }
        self.finished = true;
        false
    }

    /// The metrics (and trajectory) so far.
    pub fn finish(self) -> ArmRollout {
        let n = self.n;
        let a = &self.acc;
        let finite = |x: f64| if x.is_finite() { x } else { f64::MAX };
        let rms = |v: &JointVector, time: f64| {
            (0..n).map(|i| finite(if time > 0.0 { (v[i] / time).sqrt() } else { 0.0 })).collect::<Vec<_>>()
        };
        let metrics = ArmMetrics {
            duration: a.t,
            completed: a.divergence.is_none()
                && a.joint_limit.is_none()
                && a.t >= self.ticks as f64 * self.dt * (1.0 - 1e-12),
            breach: a.breach,
            divergence: a.divergence.clone(),
            joint_limit: a.joint_limit,
            rms_torque: rms(&a.tau_sq, a.torque_time),
            peak_torque: (0..n).map(|i| finite(a.peak[i])).collect(),
            torque_sq_integral: finite((0..n).map(|i| a.tau_sq[i]).sum()),
            rms_commanded_torque: rms(&a.cmd_sq, a.torque_time),
            saturated_fraction: (0..n)
                .map(|i| if a.torque_time > 0.0 { a.sat_time[i] / a.torque_time } else { 0.0 })
                .collect(),
            max_error_ratio: (0..n).map(|i| finite(a.max_ratio[i])).collect(),
            min_margin: (0..n).map(|i| if a.min_margin[i].is_finite() { a.min_margin[i] } else { f64::MIN }).collect(),
            sampled_max_error_ratio: (0..n).map(|i| finite(a.sampled_max_ratio[i])).collect(),
            sampled_min_margin: (0..n)
                .map(|i| if a.sampled_min_margin[i].is_finite() { a.sampled_min_margin[i] } else { f64::MIN })
                .collect(),
            tracking_rmse: rms(&a.err_sq, a.err_time),
            final_max_error: (0..n).map(|i| finite(a.final_max[i])).collect(),
            torque_variation: (0..n).map(|i| finite(a.tv[i])).collect(),
            electrical_energy: finite(a.energy),
            violation: finite(a.violation),
            steps: a.steps,
            substeps: self.substeps,
        };
        ArmRollout { metrics, trajectory: self.traj }
    }
}

/// Each joint's controller: its law's gains, M_n,i (given, or M_ii of the nominal chain at
/// q_d(0)) and its RBF network (given, or the 2-link rule: a `size` grid over the reference's
/// range widened by the funnel's largest ρ0 and ρ0·a).
fn controllers(
    cfg: &ArmConfig,
    nominal: &Chain,
    reference: &ArmRef,
    spec: &[Funnel],
) -> Result<Vec<JointController>, Error> {
    let n = nominal.n_joints();
    let common = cfg.controller.common();
    let r0 = reference.eval(0.0);
    let mut qd0 = JointVector::zeros();
    (0..n).for_each(|i| qd0[i] = r0[i].q);
    let mn: Vec<f64> = match common.nominal_inertia {
        Some(m) => m.to_vec(),
        None => {
            let m = nominal.mass_matrix(&qd0);
            (0..n).map(|i| m[(i, i)]).collect()
        }
    };
    let layouts: Vec<RbfLayout> = match &common.rbf.joints {
        Some(l) => l.clone(),
        None => {
            let samples = ((cfg.sim.duration / 1e-3).ceil() as usize).clamp(2000, 200_000);
            let (lo, hi) = reference.extent(cfg.sim.duration, samples);
            (0..n)
                .map(|i| {
                    let (rho0, a) = (spec[i].max_rho0(), spec[i].max_decay());
                    RbfLayout::grid(
                        common.rbf.size,
                        (lo[i][0] - rho0, hi[i][0] + rho0),
                        (lo[i][1] - rho0 * a, hi[i][1] + rho0 * a),
                    )
                })
                .collect()
        }
    };
    let adaptation = Adaptation::from(common.adaptation);
    let law = |i: usize| match &cfg.controller {
        ArmController::Pcc { c, k, sdot, .. } => Law::Pcc { c: c[i], k: k[i], sdot: *sdot, funnel: spec[i] },
        ArmController::Smc { c, k, switching_gain, boundary_layer, .. } => Law::Smc {
            c: c[i],
            k: k[i],
            switching_gain: switching_gain.get(i).copied().unwrap_or(0.0),
            boundary_layer: boundary_layer.get(i).copied().unwrap_or(0.01),
        },
        ArmController::Fsmc { beta, gamma, zeta, k1, k2, .. } => {
            Law::Fsmc { beta: beta[i], gamma: gamma[i], zeta: zeta[i], k1: k1[i], k2: k2[i] }
        }
    };
    Ok((0..n).map(|i| JointController::new(law(i), mn[i], adaptation, &layouts[i])).collect())
}

/// RK4 substeps that keep the stiffest velocity mode stable: the fastest decay rate of the
/// friction's and the back-EMF's damping D = diag(F_v + F_c/ε + B_e) through M, bounded by
/// max_i D_i / λ_min(M(q0)) (at the initial pose: M varies with q, and for geared arms it is
/// dominated by the reflected rotor inertia, which does not), with h·rate ≤ 2.5 as in the 2-link
/// rule.
fn stable_substeps(chain: &Chain, act: &ArmAct, q0: &JointVector, dt: f64) -> usize {
    let n = chain.n_joints();
    let m = chain.mass_matrix(q0);
    let block = m.view((0, 0), (n, n)).into_owned();
    let lambda_min = block.symmetric_eigenvalues().min();
    let damping = act.damping();
    let inv_eps = 1.0 / chain.coulomb_smoothing();
    let d_max = chain
        .joints()
        .iter()
        .enumerate()
        .map(|(i, j)| j.viscous_friction + j.coulomb_friction * inv_eps + damping[i])
        .fold(0.0, f64::max);
    let rate = d_max / lambda_min;
    (dt * rate / 2.5).ceil().clamp(1.0, crate::check::MAX_SUBSTEPS as f64) as usize
}

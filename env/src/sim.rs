//! Closed-loop rollouts in two time semantics.
//!
//! Why one file: both semantics share the rollout's parts, its breach and divergence records and
//! its metrics, and differ only in where the controller is evaluated; side by side, a change to
//! one is seen against the other.
//!
//! **Sampled** (what a real loop does): at t_k = k T_s the sensor is read, each joint's
//! controller computes u_i from its own signals, the adaptive laws advance by one Euler step,
//! the actuator holds its input (torque, or voltage for the DC motor) and the plant is
//! integrated over [t_k, t_k + T_s] by `substeps` RK4 steps ([`Plant::rk4_step`]). The spec
//! funnel is checked on the true error at every tick.
//!
//! **Continuous** (the paper's analysis): the controller lives inside the ODE right-hand side,
//! the adaptive weights are part of the state, and Dormand–Prince 5(4) integrates the whole loop
//! with error control. A spec breach is located between steps on the dense output; PCC refusing
//! a state (|e| ≥ F) shrinks the step until the crossing is bracketed to `sim.min_step`.
//!
//! **A divergence ends the record.** The metrics report it ([`Divergence`]: when and why); no
//! output holds a NaN or an infinity. The trajectory ends at its last row whose every value is
//! finite (a blow-up usually shows first in the commanded torque, one tick before the state), and
//! a sampled run whose state became non-finite keeps the last finite state and clock, so
//! [`SampledSim::state`] and [`SampledSim::time`] (what the Gymnasium envs report) stay finite.
//! None of this changes the metrics or a run that stays finite.

use nalgebra::Vector2;

use crate::actuator::{Actuator, Drive};
use crate::config::{Config, Mode, Resolved, continuous_step_budget};
use crate::controller::{Adaptation, ControllerConfig, JointController, JointSignals, Law, Singular};
use crate::dense::Node;
use crate::disturbance::Disturbance;
use crate::error::Error;
use crate::funnel::{Funnel, FunnelAt};
use crate::math;
use crate::metrics::{Accumulator, Breach, Divergence, FunnelKind, Metrics, Row, Trajectory};
use crate::ode::{Dopri5, StepFailure};
use crate::plant::Plant;
use crate::reference::{JointRef, Reference};
use crate::sensor::{Measurement, Sensor};

/// The result of one rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    pub metrics: Metrics,
    /// `None` when `sim.log_period = 0`.
    pub trajectory: Option<Trajectory>,
}

/// Run one rollout of `cfg`.
pub fn simulate(cfg: &Resolved) -> Result<Rollout, Error> {
    match cfg.sim.mode {
        Mode::Sampled => Ok(SampledSim::new(cfg)?.run()),
        Mode::Continuous => run_continuous(cfg),
    }
}

/// A zero-order-hold torque table (open-loop replay).
#[derive(Clone, Debug)]
pub(crate) struct TorqueTable {
    rows: Vec<[f64; 3]>,
    cursor: usize,
}

impl TorqueTable {
    /// τ(t) = τ_k for t_k ≤ t < t_{k+1}; zero before the first row, the last row after the end.
    fn at(&mut self, t: f64) -> [f64; 2] {
        if t < self.rows[0][0] {
            return [0.0; 2];
        }
        if self.rows[self.cursor][0] > t {
            self.cursor = 0;
        }
        while self.cursor + 1 < self.rows.len() && self.rows[self.cursor + 1][0] <= t {
            self.cursor += 1;
        }
        let r = self.rows[self.cursor];
        [r[1], r[2]]
    }
}

pub(crate) enum Control {
    Feedback(Box<[JointController; 2]>),
    OpenLoop(TorqueTable),
}

/// The runtime pieces shared by both semantics.
pub(crate) struct Parts {
    pub(crate) plant: Plant,
    pub(crate) actuator: Actuator,
    pub(crate) disturbance: Disturbance,
    pub(crate) reference: Reference,
    pub(crate) spec: [Funnel; 2],
    pub(crate) control: Control,
    /// The controller is a PCC: undefined outside its funnel, so the run stops at every breach.
    pcc: bool,
    /// A PCC whose own funnel is the spec funnel: its refusing a state is a spec breach.
    pcc_funnel_is_spec: bool,
    /// The decay rate a of every envelope of the spec funnels and a PCC's own, when they share
    /// one (they do in every preset): one e^{−a t} per instant then serves all of them.
    shared_decay: Option<f64>,
    stop_on_breach: bool,
    pub(crate) max_velocity: f64,
}

impl Parts {
    fn new(cfg: &Config) -> Result<Self, Error> {
        let plant = Plant::actual(&cfg.plant);
        let control = match &cfg.controller {
            ControllerConfig::OpenLoop { samples, .. } => {
                Control::OpenLoop(TorqueTable { rows: samples.clone(), cursor: 0 })
            }
            other => {
                let common = other.common().expect("feedback controller");
                let mn = common.nominal_inertia.expect("resolved");
                let layouts = common.rbf.joints.as_ref().expect("resolved");
                let adaptation = Adaptation::from(common.adaptation);
                let laws: [Law; 2] = match other {
                    ControllerConfig::Pcc { c, k, sdot, funnel, .. } => {
                        let f = funnel.as_ref().expect("resolved").joints();
                        [0, 1].map(|i| Law::Pcc { c: c[i], k: k[i], sdot: *sdot, funnel: f[i] })
                    }
                    ControllerConfig::Smc { c, k, switching_gain, boundary_layer, .. } => [0, 1].map(|i| Law::Smc {
                        c: c[i],
                        k: k[i],
                        switching_gain: switching_gain[i],
                        boundary_layer: boundary_layer[i],
                    }),
                    ControllerConfig::Fsmc { beta, gamma, zeta, k1, k2, .. } => [0, 1].map(|i| Law::Fsmc {
                        beta: beta[i],
                        gamma: gamma[i],
                        zeta: zeta[i],
                        k1: k1[i],
                        k2: k2[i],
                    }),
                    ControllerConfig::OpenLoop { .. } => unreachable!("handled above"),
                };
                let [l1, l2] = laws;
                Control::Feedback(Box::new([
                    JointController::new(l1, mn[0], adaptation, &layouts[0]),
                    JointController::new(l2, mn[1], adaptation, &layouts[1]),
                ]))
            }
        };
        let (pcc, pcc_funnel_is_spec) = match &cfg.controller {
            ControllerConfig::Pcc { funnel, .. } => (true, funnel.as_ref() == Some(&cfg.funnel)),
            _ => (false, false),
        };
        let spec = cfg.funnel.joints();
        let own = match &control {
            Control::Feedback(joints) => [joints[0].law.funnel(), joints[1].law.funnel()],
            Control::OpenLoop(_) => [None; 2],
        };
        let shared_decay = shared_decay(spec.iter().chain(own.into_iter().flatten()));
        Ok(Self {
            plant,
            actuator: Actuator::new(&cfg.actuator, cfg.plant.gear_ratio),
            disturbance: Disturbance::new(&cfg.disturbance, cfg.sim.seed),
            reference: Reference::new(&cfg.reference, cfg.plant.length),
            spec,
            control,
            pcc,
            pcc_funnel_is_spec,
            shared_decay,
            stop_on_breach: cfg.sim.stop_on_breach,
            max_velocity: cfg.sim.max_velocity,
        })
    }

    pub(crate) fn stops_at_breach(&self) -> bool {
        self.pcc || self.stop_on_breach
    }

    fn units(&self) -> [usize; 2] {
        match &self.control {
            Control::Feedback(j) => [j[0].units(), j[1].units()],
            Control::OpenLoop(_) => [0, 0],
        }
    }

    /// Spec bounds at t for errors e: (active, upper, lower).
    #[inline]
    pub(crate) fn bounds(&self, t: f64, e: [f64; 2]) -> ([f64; 2], [f64; 2], [f64; 2]) {
        bounds_of(&self.spec_funnels(t), e)
    }

    /// The spec funnels at t, as a tick computes them.
    #[inline]
    pub(crate) fn spec_funnels(&self, t: f64) -> [FunnelAt; 2] {
        self.spec_at(t, self.decayed(t))
    }

    /// e^{−a t} for the decay rate a the funnels share, if they share one.
    #[inline]
    fn decayed(&self, t: f64) -> Option<f64> {
        self.shared_decay.map(|a| math::exp(-a * t))
    }

    /// The spec funnels at t; `decayed` as [`Funnel::at`].
    #[inline]
    fn spec_at(&self, t: f64, decayed: Option<f64>) -> [FunnelAt; 2] {
        [self.spec[0].at(t, decayed), self.spec[1].at(t, decayed)]
    }

    /// A PCC's own funnels at t (defaults for another controller); `decayed` as [`Funnel::at`].
    #[inline]
    fn controller_at(&self, t: f64, decayed: Option<f64>) -> [FunnelAt; 2] {
        match &self.control {
            Control::Feedback(joints) => {
                [0, 1].map(|i| joints[i].law.funnel().map_or_else(FunnelAt::default, |f| f.at(t, decayed)))
            }
            Control::OpenLoop(_) => [FunnelAt::default(); 2],
        }
    }

    /// The spec funnels and the controller's at t, with one exponential for all of them when
    /// they share their decay rate.
    #[inline]
    fn funnels_at(&self, t: f64) -> FunnelsAt {
        let decayed = self.decayed(t);
        let spec = self.spec_at(t, decayed);
        let controller = if self.pcc_funnel_is_spec { spec } else { self.controller_at(t, decayed) };
        FunnelsAt { spec, controller }
    }

    /// Every joint's controller output at one instant; Ŵ̇ goes to `dw`.
    #[inline]
    #[allow(clippy::too_many_arguments)] // the per-joint signals, split so each joint sees only its own
    fn control(
        &mut self,
        t: f64,
        q: [f64; 2],
        dq: [f64; 2],
        refs: &[JointRef; 2],
        funnels: &[FunnelAt; 2],
        w: [&[f64]; 2],
        sigma: [f64; 2],
        dw: [&mut [f64]; 2],
    ) -> Result<ControlOut, (usize, Singular)> {
        match &mut self.control {
            Control::OpenLoop(table) => Ok(ControlOut { u: table.at(t), ..ControlOut::default() }),
            Control::Feedback(joints) => {
                let mut out = ControlOut::default();
                // Both networks first: their exponentials then overlap, instead of the second
                // joint's waiting behind the first joint's law.
                for i in 0..2 {
                    joints[i].features(q[i], dq[i]);
                }
                for (i, dw) in dw.into_iter().enumerate() {
                    // Decentralized: joint i's controller gets joint i's signals and nothing else.
                    let signals =
                        JointSignals { t, q: q[i], dq: dq[i], qd: refs[i].q, dqd: refs[i].dq, ddqd: refs[i].ddq };
                    let o =
                        joints[i].evaluate_features(&signals, &funnels[i], w[i], sigma[i], dw).map_err(|s| (i, s))?;
                    out.u[i] = o.u;
                    out.r[i] = o.r;
                    out.dsigma[i] = o.dsigma;
                }
                Ok(out)
            }
        }
    }
}

/// The decay rate of every envelope of `funnels`, if they share one.
fn shared_decay<'a>(funnels: impl Iterator<Item = &'a Funnel>) -> Option<f64> {
    let mut rate: Option<f64> = None;
    for f in funnels {
        let a = f.decay()?;
        if rate.is_some_and(|r| r.to_bits() != a.to_bits()) {
            return None;
        }
        rate = Some(a);
    }
    rate
}

/// Spec bounds for errors e: (active, upper, lower).
#[inline]
fn bounds_of(spec: &[FunnelAt; 2], e: [f64; 2]) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let mut out = ([0.0; 2], [0.0; 2], [0.0; 2]);
    for i in 0..2 {
        let (upper, lower) = spec[i].sides();
        out.0[i] = if e[i] >= 0.0 { upper } else { lower };
        out.1[i] = upper;
        out.2[i] = lower;
    }
    out
}

/// The funnels at one instant.
#[derive(Clone, Copy, Debug)]
struct FunnelsAt {
    spec: [FunnelAt; 2],
    /// A PCC's own (unused by another controller).
    controller: [FunnelAt; 2],
}

#[derive(Clone, Copy, Debug, Default)]
struct ControlOut {
    u: [f64; 2],
    r: [f64; 2],
    dsigma: [f64; 2],
}

fn norm(w: &[f64]) -> f64 {
    w.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Every value of the row, and the error it implies, is finite: the row may be recorded.
fn finite_row(row: &Row) -> bool {
    let pairs = [row.q, row.dq, row.qd, row.dqd, row.bound, row.upper, row.lower, row.tau, row.tau_cmd, row.r];
    let more =
        [row.w_norm, row.sigma_hat, row.voltage.unwrap_or_default(), [row.q[0] - row.qd[0], row.q[1] - row.qd[1]]];
    row.t.is_finite() && pairs.iter().chain(&more).flatten().all(|x| x.is_finite())
}

/// A trajectory being recorded: rows are pushed until the first one that is not finite, which
/// ends the record (see the module docs).
#[derive(Debug, Default)]
struct Recorder {
    traj: Trajectory,
    ended: bool,
}

impl Recorder {
    fn push(&mut self, row: &Row) {
        if !self.ended && finite_row(row) {
            self.traj.push(row);
        } else {
            self.ended = true;
        }
    }
}

pub(crate) fn breach_of(t: f64, e: [f64; 2], bound: [f64; 2]) -> Option<Breach> {
    (0..2).find(|&i| !(e[i].abs() < bound[i])).map(|i| Breach {
        t,
        joint: i + 1,
        error: e[i],
        bound: bound[i],
        funnel: FunnelKind::Spec,
        between_samples: false,
    })
}

/// One substep of the dense-time margin, the same on both engines: the stages, and for a
/// substep that ends inside the interval (not at the tick, which the next tick's head closes) its
/// end node at `t0 + (index + 1) h`, with the reference and the spec funnel there: `at_end`
/// gives them (the scalar engine evaluates them; the lanes have them for every
/// lane at once, with the same bits).
#[inline(always)]
#[allow(clippy::too_many_arguments)] // one substep's data, as both engines have it
pub(crate) fn dense_substep(
    parts: &Parts,
    acc: &mut Accumulator,
    t0: f64,
    index: usize,
    substeps: usize,
    h: f64,
    stages: [[f64; 2]; 4],
    end: [[f64; 2]; 2],
    at_end: impl FnOnce(f64) -> ([JointRef; 2], [FunnelAt; 2]),
) {
    for (i, pending) in acc.dense.iter_mut().enumerate() {
        pending.stages(stages.map(|a| a[i]));
    }
    if index + 1 == substeps {
        return;
    }
    let (t_start, t_end) = (t0 + index as f64 * h, t0 + (index + 1) as f64 * h);
    let (refs, spec) = at_end(t_end);
    let slack = parts.reference.dense_slack(t_start, h);
    let [q, dq] = end;
    for i in 0..2 {
        let node = Node { e: q[i] - refs[i].q, de: dq[i] - refs[i].dq, upper: spec[i].upper, lower: spec[i].lower };
        let floor = acc.dense_floor(i);
        acc.dense[i].substep(node, t_end, h, slack[i], floor);
    }
}

pub(crate) fn divergence_of(t: f64, q: Vector2<f64>, dq: Vector2<f64>, max_velocity: f64) -> Option<Divergence> {
    for i in 0..2 {
        if !q[i].is_finite() || !dq[i].is_finite() {
            return Some(Divergence { t, joint: i + 1, reason: "state became non-finite".into() });
        }
        if dq[i].abs() > max_velocity {
            return Some(Divergence {
                t,
                joint: i + 1,
                reason: format!("velocity {:.4e} rad/s exceeds sim.max_velocity = {max_velocity}", dq[i]),
            });
        }
    }
    None
}

/// Outcome of one controller tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Running,
    Finished,
}

/// A sampled-time rollout that can be stepped tick by tick (the Gymnasium env drives it) or
/// run to the end.
pub struct SampledSim {
    pub(crate) parts: Parts,
    pub(crate) sensor: Sensor,
    pub(crate) dt: f64,
    pub(crate) substeps: usize,
    pub(crate) ticks: u64,
    pub(crate) k: u64,
    pub(crate) q: Vector2<f64>,
    pub(crate) dq: Vector2<f64>,
    pub(crate) w: [Vec<f64>; 2],
    dw: [Vec<f64>; 2],
    pub(crate) sigma: [f64; 2],
    pub(crate) acc: Accumulator,
    traj: Option<Recorder>,
    pub(crate) log_every: u64,
    last: Row,
    pub(crate) measured: Option<Measurement>,
    /// The sensor's reading at t = 0 taken by [`SampledSim::measure_initial`]; the first tick uses
    /// it instead of reading the sensor again (the sensor's noise and filter advance once per tick).
    pub(crate) initial: Option<Measurement>,
    /// F_d at the RK4 stage times of one period (2·substeps + 1 instants).
    stage_disturbance: Vec<[f64; 2]>,
    pub(crate) finished: bool,
}

impl SampledSim {
    pub fn new(cfg: &Resolved) -> Result<Self, Error> {
        let mut parts = Parts::new(cfg)?;
        let dt = cfg.sim.sample_period;
        // The stage grid of `integrate`: steps of h/2, h = dt / substeps (the same operations).
        let stage_step = 0.5 * (dt / cfg.sim.substeps as f64);
        parts.disturbance = std::mem::take(&mut parts.disturbance).with_grid_step(stage_step);
        let r0 = parts.reference.eval(0.0);
        let q = Vector2::new(r0[0].q + cfg.initial.error[0], r0[1].q + cfg.initial.error[1]);
        let dq = Vector2::new(cfg.initial.velocity[0], cfg.initial.velocity[1]);
        let units = parts.units();
        let sigma0 = cfg.controller.common().map_or(0.0, |c| c.adaptation.sigma_hat0);
        let ticks = (cfg.sim.duration / dt).round() as u64;
        let log_every = if cfg.sim.log_period > 0.0 { (cfg.sim.log_period / dt).round().max(1.0) as u64 } else { 0 };
        let traj = (log_every > 0).then(|| {
            let mut r = Recorder::default();
            let n = (ticks / log_every + 2) as usize;
            r.traj.t.reserve(n);
            r
        });
        Ok(Self {
            sensor: Sensor::new(&cfg.sensor, dt, cfg.sim.seed),
            dt,
            substeps: cfg.sim.substeps,
            ticks,
            k: 0,
            q,
            dq,
            w: units.map(|n| vec![0.0; n]),
            dw: units.map(|n| vec![0.0; n]),
            sigma: [sigma0; 2],
            acc: Accumulator::new(ticks as f64 * dt, cfg.sim.violation_margin),
            traj,
            log_every,
            last: Row::default(),
            measured: None,
            initial: None,
            stage_disturbance: vec![[0.0; 2]; 2 * cfg.sim.substeps + 1],
            finished: false,
            parts,
        })
    }

    /// Current time (s).
    pub fn time(&self) -> f64 {
        self.k as f64 * self.dt
    }

    /// True joint state (q, q̇).
    pub fn state(&self) -> ([f64; 2], [f64; 2]) {
        ([self.q[0], self.q[1]], [self.dq[0], self.dq[1]])
    }

    /// What the controllers saw at the last tick (`None` before the first).
    pub fn last_measurement(&self) -> Option<Measurement> {
        self.measured
    }

    /// The sensor's reading of the initial state, through the configured sensor (encoder
    /// quantisation, noise) like every later one; deterministic per `sim.seed`. It is the
    /// measurement the first tick's controller then uses, so calling this does not change the
    /// rollout, and calling it again returns the same reading. After the first tick it returns
    /// the last tick's measurement, as [`SampledSim::last_measurement`].
    pub fn measure_initial(&mut self) -> Measurement {
        if let Some(m) = self.measured {
            return m;
        }
        let (q, dq) = self.state();
        *self.initial.get_or_insert_with(|| self.sensor.measure(q, dq))
    }

    /// Applied and commanded torque (N·m) held over the last tick.
    pub fn last_torque(&self) -> ([f64; 2], [f64; 2]) {
        (self.last.tau, self.last.tau_cmd)
    }

    /// The rollout has ended (a tick returned [`Status::Finished`]).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// What the batched engine's lane held over its last tick: applied and commanded torque.
    pub(crate) fn held_torque(&mut self, tau: [f64; 2], cmd: [f64; 2]) {
        (self.last.tau, self.last.tau_cmd) = (tau, cmd);
    }

    /// Replace the PCC gains c, k of both joints from the next tick on (gain scheduling). The
    /// adaptive states are kept. Errors for another controller or gains that are not > 0.
    pub fn set_pcc_gains(&mut self, c: [f64; 2], k: [f64; 2]) -> Result<(), Error> {
        for i in 0..2 {
            crate::check::positive(format_args!("controller.c[{}]", i + 1), c[i])?;
            crate::check::positive(format_args!("controller.k[{}]", i + 1), k[i])?;
        }
        let not_pcc = || Error::invalid("controller.kind", "not pcc", "pcc (gain scheduling needs a PCC)");
        let Control::Feedback(joints) = &mut self.parts.control else { return Err(not_pcc()) };
        for (i, j) in joints.iter_mut().enumerate() {
            let Law::Pcc { c: ci, k: ki, .. } = &mut j.law else { return Err(not_pcc()) };
            (*ci, *ki) = (c[i], k[i]);
        }
        Ok(())
    }

    /// Run to the end.
    pub fn run(mut self) -> Rollout {
        while self.tick([0.0; 2]) == Status::Running {}
        self.finish()
    }

    /// Metrics and trajectory so far.
    pub fn finish(self) -> Rollout {
        Rollout { metrics: self.acc.finish(), trajectory: self.traj.map(|r| r.traj) }
    }

    fn log(&mut self, row: Row) {
        if let Some(traj) = &mut self.traj {
            traj.push(&row);
        }
    }

    /// One controller period; `extra` is added to the controller's torque command (N·m), for
    /// residual policies. Allocation-free when nothing is logged.
    pub fn tick(&mut self, extra: [f64; 2]) -> Status {
        if self.finished {
            return Status::Finished;
        }
        let t = self.time();
        let funnels = self.parts.funnels_at(t);
        let refs = self.parts.reference.eval(t);
        let (q, dq) = ([self.q[0], self.q[1]], [self.dq[0], self.dq[1]]);
        let at_end = self.k >= self.ticks;
        let (bounds, stops) = self.check_spec(t, q, dq, &refs, &funnels.spec, at_end);
        let (bound, upper, lower) = bounds;
        let logging = self.traj.is_some();
        let row = Row {
            t,
            q,
            dq,
            qd: [refs[0].q, refs[1].q],
            dqd: [refs[0].dq, refs[1].dq],
            bound,
            upper,
            lower,
            w_norm: if logging { [norm(&self.w[0]), norm(&self.w[1])] } else { [0.0; 2] },
            sigma_hat: self.sigma,
            ..self.last
        };
        if stops || at_end {
            return self.stop(row);
        }
        let mut row = row;
        let p = &mut self.parts;
        let m = match self.initial.take() {
            Some(m) => m,
            None => self.sensor.measure(q, dq),
        };
        self.measured = Some(m);
        let [w0, w1] = &self.w;
        let [d0, d1] = &mut self.dw;
        let out = match p.control(t, m.q, m.dq, &refs, &funnels.controller, [w0, w1], self.sigma, [d0, d1]) {
            Ok(o) => o,
            Err((i, s)) => {
                self.acc.breach.get_or_insert(Breach {
                    t,
                    joint: i + 1,
                    error: s.error,
                    bound: s.bound,
                    funnel: FunnelKind::Controller,
                    between_samples: false,
                });
                return self.stop(row);
            }
        };
        for i in 0..2 {
            for (w, d) in self.w[i].iter_mut().zip(&self.dw[i]) {
                *w += self.dt * d;
            }
            self.sigma[i] += self.dt * out.dsigma[i];
        }
        let cmd = [out.u[0] + extra[0], out.u[1] + extra[1]];
        let drive = p.actuator.command(cmd, m.dq);
        let tau0 = p.actuator.torque(drive.input, self.dq);
        row.tau = [tau0[0], tau0[1]];
        row.tau_cmd = cmd;
        row.voltage = p.actuator.has_voltage().then_some(drive.input);
        row.r = out.r;
        self.last = row;
        if self.log_every > 0 && self.k.is_multiple_of(self.log_every) {
            self.log(row);
        }
        let before = (self.q, self.dq);
        self.integrate(t, &drive, cmd);
        self.acc.steps += 1;
        self.k += 1;
        let t1 = self.time();
        if let Some(d) = divergence_of(t1, self.q, self.dq, self.parts.max_velocity) {
            // A blow-up usually carries the error out of the funnel too: record that first.
            let r = self.parts.reference.eval(t1);
            let e = [self.q[0] - r[0].q, self.q[1] - r[1].q];
            if self.acc.breach.is_none() && e.iter().all(|x| x.is_finite()) {
                self.acc.breach = breach_of(t1, e, self.parts.bounds(t1, e).0);
            }
            if !(self.q.iter().chain(self.dq.iter()).all(|x| x.is_finite())) {
                // Keep the last finite state, at its own time: the divergence records t1.
                (self.q, self.dq) = before;
                self.k -= 1;
            }
            self.acc.divergence = Some(d);
            self.finished = true;
            return Status::Finished;
        }
        Status::Running
    }

    /// The spec funnel at the tick t (the head of every tick, on both engines; `q`, `q̇` the
    /// state there): the sampled metrics, the dense margin of the control interval that ends
    /// here, and the first breach, sampled before between-samples. Returns the active, upper
    /// and lower bounds, and whether the run stops here at a breach.
    #[inline(always)]
    #[allow(clippy::type_complexity)] // the three bound arrays a trajectory row records
    pub(crate) fn check_spec(
        &mut self,
        t: f64,
        q: [f64; 2],
        dq: [f64; 2],
        refs: &[JointRef; 2],
        spec: &[FunnelAt; 2],
        at_end: bool,
    ) -> (([f64; 2], [f64; 2], [f64; 2]), bool) {
        let e = [q[0] - refs[0].q, q[1] - refs[1].q];
        let bounds = bounds_of(spec, e);
        self.acc.error(if at_end { 0.0 } else { self.dt }, t, e, bounds.0);
        let h = self.dt / self.substeps as f64;
        let slack = self.parts.reference.dense_slack(t - h, h);
        let mut dense = [None; 2];
        for i in 0..2 {
            let node = Node { e: e[i], de: dq[i] - refs[i].dq, upper: spec[i].upper, lower: spec[i].lower };
            let floor = self.acc.dense_floor(i);
            dense[i] = self.acc.dense[i].close(node, t, h, slack[i], floor);
            if let Some(m) = dense[i] {
                self.acc.interval(self.dt, i, m.margin);
            }
        }
        if self.acc.breach.is_some() {
            return (bounds, false);
        }
        let between = || {
            (0..2).find_map(|i| {
                let m = dense[i].filter(|m| m.margin <= 0.0)?;
                let funnel = FunnelKind::Spec;
                Some(Breach { t: m.t, joint: i + 1, error: m.error, bound: m.bound, funnel, between_samples: true })
            })
        };
        self.acc.breach = breach_of(t, e, bounds.0).or_else(between);
        (bounds, self.acc.breach.is_some() && self.parts.stops_at_breach())
    }

    fn stop(&mut self, row: Row) -> Status {
        self.log(row);
        self.finished = true;
        Status::Finished
    }

    /// The plant over one sample period with the actuator input held; the torque metrics
    /// accumulate per RK4 substep.
    #[inline]
    fn integrate(&mut self, t0: f64, drive: &Drive, cmd: [f64; 2]) {
        let p = &self.parts;
        let acc = &mut self.acc;
        let interval =
            Interval { plant: &p.plant, disturbance: &p.disturbance, period: self.dt, substeps: self.substeps };
        (self.q, self.dq) = interval.advance(
            t0,
            (self.q, self.dq),
            |v| p.actuator.torque(drive.input, v),
            &mut self.stage_disturbance,
            |sub| {
                let (h, dq) = (sub.h, sub.dq_start);
                let tau = p.actuator.torque(drive.input, dq);
                acc.torque(h, [tau[0], tau[1]], cmd, drive.saturated, p.actuator.power(drive.input, dq));
                let end = [[sub.q[0], sub.q[1]], [sub.dq[0], sub.dq[1]]];
                let stages = sub.stages.map(|a| [a[0], a[1]]);
                let at_end = |t| (p.reference.eval(t), p.spec_funnels(t));
                dense_substep(p, acc, t0, sub.index, self.substeps, h, stages, end, at_end);
            },
        );
    }
}

/// One controller period of the sampled loop seen from the plant: a zero-order-hold torque
/// τ(q̇) (the actuator's, with its input held), the disturbance on the RK4 stage grid, and
/// `substeps` RK4 steps of h = T_s / substeps. [`SampledSim`] advances every tick with it, and
/// the minimum-torque benchmark uses it as its one-interval map, so both integrate the plant
/// with the same floating-point operations.
#[derive(Clone, Copy, Debug)]
pub struct Interval<'a> {
    pub plant: &'a Plant,
    /// Built with [`Disturbance::with_grid_step`]`(0.5 * period / substeps)` for speed; the
    /// values are the same without it.
    pub disturbance: &'a Disturbance,
    /// T_s (s).
    pub period: f64,
    /// RK4 steps per period.
    pub substeps: usize,
}

impl Interval<'_> {
    /// (q, q̇) at t0 + T_s from (q, q̇) at t0. `stage_disturbance` is scratch for F_d at the
    /// 2·substeps + 1 stage times t0 + j h/2 (resized if needed; no allocation when it has that
    /// length); `each_substep` sees every substep ([`Substep`]).
    #[inline]
    pub fn advance(
        &self,
        t0: f64,
        (mut q, mut dq): (Vector2<f64>, Vector2<f64>),
        torque: impl Fn(Vector2<f64>) -> Vector2<f64>,
        stage_disturbance: &mut Vec<[f64; 2]>,
        mut each_substep: impl FnMut(&Substep),
    ) -> (Vector2<f64>, Vector2<f64>) {
        let h = self.period / self.substeps as f64;
        stage_disturbance.resize(2 * self.substeps + 1, [0.0; 2]);
        self.disturbance.eval_grid(t0, 0.5 * h, stage_disturbance);
        for index in 0..self.substeps {
            let d = &stage_disturbance[2 * index..2 * index + 3];
            let dq_start = dq;
            let stages;
            (q, dq, stages) = self.plant.rk4_step_stages(h, q, dq, [d[0], d[1], d[2]], &torque);
            each_substep(&Substep { index, h, dq_start, stages, q, dq });
        }
        (q, dq)
    }
}

/// One RK4 substep of [`Interval::advance`], as its callback sees it.
#[derive(Clone, Copy, Debug)]
pub struct Substep {
    /// 0 for the interval's first.
    pub index: usize,
    /// Its length h = T_s / substeps (s).
    pub h: f64,
    /// q̇ at its start.
    pub dq_start: Vector2<f64>,
    /// Its four stage accelerations q̈.
    pub stages: [Vector2<f64>; 4],
    /// (q, q̇) at its end.
    pub q: Vector2<f64>,
    pub dq: Vector2<f64>,
}

/// What the continuous right-hand side computed besides the derivative.
#[derive(Clone, Copy, Debug, Default)]
struct Aux {
    tau: [f64; 2],
    cmd: [f64; 2],
    drive: Drive,
    r: [f64; 2],
    power: f64,
}

/// State layout: [q1, q2, q̇1, q̇2, Ŵ1 (n1), Ŵ2 (n2), σ̂1, σ̂2].
struct Continuous {
    parts: Parts,
    n: [usize; 2],
}

impl Continuous {
    fn split(&self, y: &[f64]) -> ([f64; 2], [f64; 2], usize, usize) {
        let (a, b) = (4, 4 + self.n[0]);
        ([y[0], y[1]], [y[2], y[3]], a, b)
    }

    fn rhs(&mut self, t: f64, y: &[f64], dy: &mut [f64]) -> Result<Aux, (usize, Singular)> {
        let (q, dq, a, b) = self.split(y);
        let c = b + self.n[1];
        let refs = self.parts.reference.eval(t);
        let funnels = self.parts.controller_at(t, self.parts.decayed(t));
        let (head, tail) = dy.split_at_mut(b);
        let (dw1, rest) = tail.split_at_mut(self.n[1]);
        let (w, sigma) = ([&y[a..b], &y[b..c]], [y[c], y[c + 1]]);
        let out = self.parts.control(t, q, dq, &refs, &funnels, w, sigma, [&mut head[a..b], dw1])?;
        let p = &self.parts;
        let drive = p.actuator.command(out.u, dq);
        let dqv = Vector2::new(dq[0], dq[1]);
        let tau = p.actuator.torque(drive.input, dqv);
        let d = p.disturbance.eval(t);
        let ddq = p.plant.acceleration(Vector2::new(q[0], q[1]), dqv, Vector2::new(tau[0] - d[0], tau[1] - d[1]));
        head[0] = dq[0];
        head[1] = dq[1];
        head[2] = ddq[0];
        head[3] = ddq[1];
        rest[0] = out.dsigma[0];
        rest[1] = out.dsigma[1];
        Ok(Aux { tau: [tau[0], tau[1]], cmd: out.u, drive, r: out.r, power: p.actuator.power(drive.input, dqv) })
    }

    fn row(&self, t: f64, y: &[f64], aux: &Aux) -> Row {
        let (q, dq, a, b) = self.split(y);
        let c = b + self.n[1];
        let refs = self.parts.reference.eval(t);
        let e = [q[0] - refs[0].q, q[1] - refs[1].q];
        let (bound, upper, lower) = self.parts.bounds(t, e);
        Row {
            t,
            q,
            dq,
            qd: [refs[0].q, refs[1].q],
            dqd: [refs[0].dq, refs[1].dq],
            bound,
            upper,
            lower,
            tau: aux.tau,
            tau_cmd: aux.cmd,
            voltage: self.parts.actuator.has_voltage().then_some(aux.drive.input),
            r: aux.r,
            w_norm: [norm(&y[a..b]), norm(&y[b..c])],
            sigma_hat: [y[c], y[c + 1]],
        }
    }

    fn error(&self, t: f64, y: &[f64]) -> ([f64; 2], [f64; 2]) {
        let refs = self.parts.reference.eval(t);
        let e = [y[0] - refs[0].q, y[1] - refs[1].q];
        (e, self.parts.bounds(t, e).0)
    }
}

fn run_continuous(cfg: &Resolved) -> Result<Rollout, Error> {
    let parts = Parts::new(cfg)?;
    let n = parts.units();
    let len = 4 + n[0] + n[1] + 2;
    let r0 = parts.reference.eval(0.0);
    let mut y = vec![0.0; len];
    y[0] = r0[0].q + cfg.initial.error[0];
    y[1] = r0[1].q + cfg.initial.error[1];
    y[2] = cfg.initial.velocity[0];
    y[3] = cfg.initial.velocity[1];
    let sigma0 = cfg.controller.common().map_or(0.0, |c| c.adaptation.sigma_hat0);
    y[len - 2] = sigma0;
    y[len - 1] = sigma0;
    let s = &cfg.sim;
    let duration = s.duration;
    let mut sys = Continuous { parts, n };
    let mut dp = Dopri5::new(len, s.rtol, s.atol, s.max_step, s.min_step);
    let mut acc = Accumulator::new(duration, s.violation_margin);
    let mut traj = (s.log_period > 0.0).then(Recorder::default);
    let mut scratch = vec![0.0; len];
    let mut ylog = vec![0.0; len];
    let spec_is_controller = sys.parts.pcc_funnel_is_spec;
    let stops = sys.parts.stops_at_breach();

    let mut aux0 = sys.rhs(0.0, &y, &mut scratch).map_err(|(i, s)| Error::InitialErrorOutsideFunnel {
        joint: i + 1,
        error: s.error,
        bound: s.bound,
        funnel: "controller.funnel".into(),
    })?;
    let (mut e0, b0) = sys.error(0.0, &y);
    acc.error(0.0, 0.0, e0, b0);
    let mut next_log = 0.0;
    let mut log_index = 0u64;
    let mut t = 0.0;
    let budget = continuous_step_budget(duration);
    while t < duration {
        let taken = dp.accepted + dp.rejected;
        if taken as f64 >= budget {
            acc.divergence = Some(Divergence {
                t,
                joint: 0,
                reason: format!(
                    "the continuous integrator took {taken} steps by t = {t:.6} s (mean step {:.1e} s), its budget for \
                     sim.duration = {duration} s: a loop this stiff needs sim.mode = \"sampled\" or smaller gains",
                    t / taken as f64
                ),
            });
            break;
        }
        let mut aux1 = Aux::default();
        let step = dp.step(t, &mut y, duration, |tt, yy, dy| sys.rhs(tt, yy, dy).map(|a| aux1 = a));
        let h = match step {
            Ok(h) => h,
            Err(failure) => {
                let refusal = match failure {
                    StepFailure::AtStart(r) => Ok((t, r)),
                    StepFailure::TooSmall { last: Some((tb, r)), .. } => Ok((tb, r)),
                    StepFailure::TooSmall { h, last: None } => Err(h),
                };
                match refusal {
                    // PCC refused a state: the error reached its funnel within `min_step` of tb.
                    Ok((tb, (i, sg))) => {
                        let funnel = if spec_is_controller { FunnelKind::Spec } else { FunnelKind::Controller };
                        acc.breach.get_or_insert(Breach {
                            t: tb,
                            joint: i + 1,
                            error: sg.error,
                            bound: sg.bound,
                            funnel,
                            between_samples: false,
                        });
                    }
                    Err(h) => {
                        acc.divergence = Some(Divergence {
                            t,
                            joint: 0,
                            reason: format!(
                                "integrator step {h:.3e} s fell below sim.min_step (stiff or singular loop)"
                            ),
                        });
                    }
                }
                break;
            }
        };
        let t1 = if duration - (t + h) < 1e-12 * duration { duration } else { t + h };
        // Locate a spec breach inside the step on the dense output.
        let (e1, b1) = sys.error(t1, &y);
        let mut stop_at = None;
        if acc.breach.is_none() && breach_of(t1, e1, b1).is_some() {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                dp.dense(mid, h, &y, &mut ylog);
                let (em, bm) = sys.error(t + mid * h, &ylog);
                if breach_of(t, em, bm).is_some() {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            dp.dense(hi, h, &y, &mut ylog);
            let tb = t + hi * h;
            let (eb, bb) = sys.error(tb, &ylog);
            acc.breach = breach_of(tb, eb, bb).or(breach_of(t1, e1, b1).map(|b| Breach { t: tb, ..b }));
            if stops {
                stop_at = Some(tb);
            }
        }
        // Logging on the dense output, at the log instants inside the step.
        if let Some(traj) = &mut traj {
            let end = stop_at.unwrap_or(t1);
            while next_log <= end + 1e-12 * duration {
                let theta = ((next_log - t) / h).clamp(0.0, 1.0);
                dp.dense(theta, h, &y, &mut ylog);
                let aux = sys.rhs(next_log, &ylog, &mut scratch).unwrap_or(if theta < 0.5 { aux0 } else { aux1 });
                traj.push(&sys.row(next_log, &ylog, &aux));
                log_index += 1;
                next_log = log_index as f64 * s.log_period;
            }
        }
        // Trapezoidal metrics over the step.
        let half = 0.5 * h;
        acc.torque(half, aux0.tau, aux0.cmd, aux0.drive.saturated, aux0.power);
        acc.torque(half, aux1.tau, aux1.cmd, aux1.drive.saturated, aux1.power);
        let (_, bs) = sys.error(t, dp.previous());
        acc.error(half, t, e0, bs);
        acc.error(half, stop_at.unwrap_or(t1), e1, b1);
        // The margins and violation at the step's ends (no dense-time bound in this mode yet).
        for (e, b) in [(e0, bs), (e1, b1)] {
            for i in 0..2 {
                acc.interval(half, i, 1.0 - e[i].abs() / b[i]);
            }
        }
        acc.steps = dp.accepted;
        e0 = e1;
        aux0 = aux1;
        if stop_at.is_some() {
            break;
        }
        t = t1;
        let (qv, dqv) = (Vector2::new(y[0], y[1]), Vector2::new(y[2], y[3]));
        if let Some(d) = divergence_of(t, qv, dqv, sys.parts.max_velocity) {
            acc.divergence = Some(d);
            break;
        }
    }
    Ok(Rollout { metrics: acc.finish(), trajectory: traj.map(|r| r.traj) })
}

//! The lockstep engine: one [`Shape`] of rollouts, their state and parameters struct-of-arrays,
//! and the tick that advances all lanes at once (see the module docs of [`crate::batch`]).
//!
//! Why one file: the tick is one loop over the lanes whose order must be the scalar tick's, step
//! for step (that is what keeps the bits equal); its parts read in that order, top to bottom.

use nalgebra::Vector2;
use pulp::{Simd, WithSimd};

use crate::actuator::ActuatorLanes;
use crate::controller::{AdaptationLanes, JointSignals, Law, LawOutput, SdotVariant, law_output, sigma_rate};
use crate::disturbance::DisturbanceLanes;
use crate::funnel::{EnvelopeLanes, Funnel};
use crate::funnel::{FunnelAt, SidesLanes};
use crate::lanes::{LANES, Lanes, Vectors};
use crate::math;
use crate::metrics::{Breach, FunnelKind};
use crate::plant::{PlantLanes, Trig};
use crate::rbf::GridLanes;
use crate::reference::{JointRef, SineLanes};
use crate::sim::{Control, Rollout, SampledSim, breach_of, dense_substep, divergence_of};

/// The fewest rollouts of one shape worth a lockstep batch: eight lanes advance at 2.8–4.8× the
/// scalar engine's ticks/s (BENCHMARKS.md), so one or two rollouts finish sooner one at a time,
/// and three (at 3/8 of the lanes' rate, 1.05–1.8× the scalar engine's) are worth the lanes
/// (the same bits either way). The same holds at the end of a batch: when the queue is empty
/// and fewer than this many rollouts are left in the lanes, they finish on the scalar engine.
pub(super) const MIN_GROUP: usize = 3;

/// A rollout of a batch (its index) waiting for a lane or in one; boxed, so that the queue, the
/// lanes and a vector env's sub-envs move it without copying it.
pub(super) type Queued = (usize, Box<SampledSim>);

/// The kind of a joint's law, with what a lane loop must not vary.
#[derive(Clone, Copy, Debug, PartialEq)]
enum LawKind {
    Pcc { sdot: SdotVariant, asymmetric: bool },
    Smc,
    Fsmc,
}

/// What all lanes of one lockstep batch share: the structure of the loop (the parameters vary).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Shape {
    period_bits: u64,
    substeps: usize,
    laws: [LawKind; 2],
    grids: [[usize; 2]; 2],
    motor: bool,
}

impl Shape {
    /// `None` for a rollout the lanes do not run (see the module docs).
    pub(crate) fn of(sim: &SampledSim) -> Option<Self> {
        if sim.log_every > 0 {
            return None;
        }
        let Control::Feedback(joints) = &sim.parts.control else { return None };
        let grid = |i: usize| joints[i].rbf.even_grid_size();
        let law = |i: usize| match joints[i].law {
            Law::Pcc { sdot, funnel, .. } => {
                LawKind::Pcc { sdot, asymmetric: matches!(funnel, Funnel::Asymmetric { .. }) }
            }
            Law::Smc { .. } => LawKind::Smc,
            Law::Fsmc { .. } => LawKind::Fsmc,
        };
        Some(Self {
            period_bits: sim.dt.to_bits(),
            substeps: sim.substeps,
            laws: [law(0), law(1)],
            grids: [grid(0)?, grid(1)?],
            motor: sim.parts.actuator.has_voltage(),
        })
    }
}

/// The laws of one joint on lanes: every law's gains (a batch uses one kind).
#[derive(Clone, Debug)]
struct LawLanes {
    kind: LawKind,
    c: Lanes,
    k: Lanes,
    switching_gain: Lanes,
    boundary_layer: Lanes,
    beta: Lanes,
    gamma: Lanes,
    zeta: Lanes,
    k1: Lanes,
    k2: Lanes,
    /// A PCC's funnel (the symmetric envelope in `upper`).
    upper: EnvelopeLanes,
    lower: EnvelopeLanes,
}

impl LawLanes {
    fn new(kind: LawKind) -> Self {
        let z = [0.0; LANES];
        Self {
            kind,
            c: z,
            k: z,
            switching_gain: z,
            boundary_layer: z,
            beta: z,
            gamma: z,
            zeta: z,
            k1: z,
            k2: z,
            upper: EnvelopeLanes::default(),
            lower: EnvelopeLanes::default(),
        }
    }

    fn set(&mut self, l: usize, law: &Law) {
        match *law {
            Law::Pcc { c, k, funnel, .. } => {
                (self.c[l], self.k[l]) = (c, k);
                match funnel {
                    Funnel::Symmetric { envelope } => self.upper.set(l, &envelope),
                    Funnel::Asymmetric { upper, lower } => {
                        self.upper.set(l, &upper);
                        self.lower.set(l, &lower);
                    }
                }
            }
            Law::Smc { c, k, switching_gain, boundary_layer } => {
                (self.c[l], self.k[l], self.switching_gain[l], self.boundary_layer[l]) =
                    (c, k, switching_gain, boundary_layer);
            }
            Law::Fsmc { beta, gamma, zeta, k1, k2 } => {
                (self.beta[l], self.gamma[l], self.zeta[l], self.k1[l], self.k2[l]) = (beta, gamma, zeta, k1, k2);
            }
        }
    }
}

/// One joint's controller on lanes: law, nominal inertia, adaptation, network, adaptive states.
#[derive(Clone, Debug)]
struct JointLanes {
    law: LawLanes,
    nominal_inertia: Lanes,
    adaptation: AdaptationLanes,
    rbf: GridLanes,
    /// Ŵ, Ŵ̇ and Φ, unit-major (`w[unit][lane]`).
    w: Vec<Lanes>,
    dw: Vec<Lanes>,
    phi: Vec<Lanes>,
    sigma: Lanes,
}

/// The controller's output on every lane.
#[derive(Clone, Copy, Debug, Default)]
struct JointOut {
    u: Lanes,
    dsigma: Lanes,
    refused: [bool; LANES],
    error: Lanes,
    bound: Lanes,
}

impl JointLanes {
    /// [`JointController::evaluate`](crate::controller::JointController::evaluate) on every lane:
    /// Φ, f̂ = ŴᵀΦ (summed in unit order, as the scalar sum), the law, Ŵ̇.
    #[inline(always)]
    fn evaluate<S: Simd>(&mut self, v: Vectors<S>, t: &Lanes, q: &Lanes, dq: &Lanes, refs: &RefLanes) -> JointOut {
        self.rbf.eval(v, q, dq, &mut self.phi);
        let mut f_hat = [-0.0; LANES]; // `Iterator::sum` of f64 starts from −0.0
        for (w, p) in self.w.iter().zip(&self.phi) {
            f_hat = v.add(&f_hat, &v.mul(w, p));
        }
        let mut out = JointOut::default();
        let mut r = [0.0; LANES];
        // One loop per kind of law, so that the compiler sees one law's formulas in the loop body
        // (a `match` on the kind inside it keeps the loop from vectorising).
        let law = &self.law;
        match law.kind {
            LawKind::Pcc { sdot, asymmetric: false } => self.laws(t, q, dq, refs, &f_hat, &mut out, &mut r, |l| {
                Law::Pcc { c: law.c[l], k: law.k[l], sdot, funnel: Funnel::Symmetric { envelope: law.upper.get(l) } }
            }),
            LawKind::Pcc { sdot, asymmetric: true } => self.laws(t, q, dq, refs, &f_hat, &mut out, &mut r, |l| {
                let funnel = Funnel::Asymmetric { upper: law.upper.get(l), lower: law.lower.get(l) };
                Law::Pcc { c: law.c[l], k: law.k[l], sdot, funnel }
            }),
            LawKind::Smc => self.laws(t, q, dq, refs, &f_hat, &mut out, &mut r, |l| Law::Smc {
                c: law.c[l],
                k: law.k[l],
                switching_gain: law.switching_gain[l],
                boundary_layer: law.boundary_layer[l],
            }),
            LawKind::Fsmc => self.laws(t, q, dq, refs, &f_hat, &mut out, &mut r, |l| Law::Fsmc {
                beta: law.beta[l],
                gamma: law.gamma[l],
                zeta: law.zeta[l],
                k1: law.k1[l],
                k2: law.k2[l],
            }),
        }
        // Ŵ̇ = Γ (r φ − η Ŵ), as `weight_rate`.
        let (gamma, eta) = (&self.adaptation.gamma, &self.adaptation.eta);
        for ((dw, w), p) in self.dw.iter_mut().zip(&self.w).zip(&self.phi) {
            *dw = v.mul(gamma, &v.sub(&v.mul(&r, p), &v.mul(eta, w)));
        }
        out
    }

    /// The law of lane `l` is `law(l)`: u, r, the refusal flag and σ̂̇ on every lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)] // the signals of one joint, split into lanes
    fn laws(
        &self,
        t: &Lanes,
        q: &Lanes,
        dq: &Lanes,
        refs: &RefLanes,
        f_hat: &Lanes,
        out: &mut JointOut,
        r: &mut Lanes,
        law: impl Fn(usize) -> Law,
    ) {
        for l in 0..LANES {
            let s = JointSignals { t: t[l], q: q[l], dq: dq[l], qd: refs.q[l], dqd: refs.dq[l], ddqd: refs.ddq[l] };
            let a = self.adaptation.get(l);
            let sigma = self.sigma[l];
            let LawOutput { u, r: rl, refused, bound } =
                law_output(&law(l), self.nominal_inertia[l], &a, &s, f_hat[l], sigma, |f, e| f.bound(s.t, e));
            (out.u[l], r[l], out.refused[l], out.bound[l], out.error[l]) = (u, rl, refused, bound, s.q - s.qd);
            out.dsigma[l] = sigma_rate(&a, rl, sigma);
        }
    }
}

/// What a tick computes on the lanes before its per-lane start: the sine references
/// (`[joint][q, q̇, q̈]`) and the spec funnels (`[joint][lane]`).
struct Pre {
    refs: [[Lanes; 3]; 2],
    funnels: [[FunnelAt; LANES]; 2],
}

/// One joint's reference on every lane.
#[derive(Clone, Copy, Debug, Default)]
struct RefLanes {
    q: Lanes,
    dq: Lanes,
    ddq: Lanes,
}

/// sin and cos of both joint angles on every lane.
#[derive(Clone, Copy, Debug)]
struct TrigLanes {
    sin: [Lanes; 2],
    cos: [Lanes; 2],
}

impl TrigLanes {
    #[inline(always)]
    fn of(q: &[Lanes; 2]) -> Self {
        let (s0, c0) = math::sin_cos_lanes(&q[0]);
        let (s1, c1) = math::sin_cos_lanes(&q[1]);
        Self { sin: [s0, s1], cos: [c0, c1] }
    }

    #[inline(always)]
    fn get(&self, l: usize) -> Trig {
        Trig { sin: [self.sin[0][l], self.sin[1][l]], cos: [self.cos[0][l], self.cos[1][l]] }
    }

    /// [`Trig::shifted`] on every lane.
    #[inline(always)]
    fn shifted(&self, from: &[Lanes; 2], to: &[Lanes; 2]) -> Self {
        let mut out = *self;
        let mut fits = [false; LANES];
        for l in 0..LANES {
            let (f, t) = (at(from, l), at(to, l));
            let s = self.get(l).shifted_by_series(f, t);
            fits[l] = Trig::shift_fits(f, t);
            for i in 0..2 {
                (out.sin[i][l], out.cos[i][l]) = (s.sin[i], s.cos[i]);
            }
        }
        for l in (0..LANES).filter(|&l| !fits[l]) {
            let s = Trig::of(at(to, l));
            for i in 0..2 {
                (out.sin[i][l], out.cos[i][l]) = (s.sin[i], s.cos[i]);
            }
        }
        out
    }
}

/// x + c·y on every lane, as nalgebra's `x + c * y` for vectors.
#[inline(always)]
fn axpy(x: &[Lanes; 2], c: f64, y: &[Lanes; 2]) -> [Lanes; 2] {
    let mut out = [[0.0; LANES]; 2];
    for i in 0..2 {
        for l in 0..LANES {
            out[i][l] = x[i][l] + c * y[i][l];
        }
    }
    out
}

/// Lane `l` of a pair of lane arrays as a vector.
#[inline(always)]
fn at(x: &[Lanes; 2], l: usize) -> Vector2<f64> {
    Vector2::new(x[0][l], x[1][l])
}

/// The lockstep engine of one [`Shape`]: the lanes' scalar rollouts (their cold parts) and the
/// struct-of-arrays state and parameters of the hot loop. Two uses: run a queue of rollouts to
/// their ends, refilling lanes ([`simulate_batch`]), or step a fixed set of rollouts tick by
/// tick and hand them back (`keep`, the batched Gymnasium env, [`crate::step::step_many`]).
pub(crate) struct Lockstep {
    shape: Shape,
    queue: std::vec::IntoIter<Queued>,
    /// The rollout in each lane (its index in the batch), `None` for an idle lane. Its
    /// reference, spec funnel, sensor, disturbance and metrics are used from here; its plant,
    /// controller and state are mirrored into the fields below while it runs ([`Lockstep::sync`]
    /// copies them back).
    lanes: [Option<Queued>; LANES],
    done: Vec<(usize, Rollout)>,
    /// A rollout that ends stays in its lane, finished, instead of being replaced.
    keep: bool,
    /// Torque added to each lane's command (N·m), for residual policies.
    pub(crate) extra: [Lanes; 2],
    dt: f64,
    substeps: usize,
    q: [Lanes; 2],
    dq: [Lanes; 2],
    plant: PlantLanes,
    actuator: ActuatorLanes,
    joints: [JointLanes; 2],
    reference: SineLanes,
    spec: SidesLanes,
    /// `sim.max_velocity` (rad/s).
    max_velocity: Lanes,
    disturbance: DisturbanceLanes,
    /// F_d at the RK4 stage times of one period.
    stage_disturbance: Vec<[Lanes; 2]>,
}

impl Lockstep {
    /// An engine that steps rollouts of `shape` (see [`Lockstep::restep`]), with no lanes yet.
    pub(crate) fn stepping(shape: Shape) -> Self {
        let mut me = Self::new(shape, Vec::new());
        me.keep = true;
        me
    }

    /// The shape of every rollout this engine runs.
    pub(crate) fn shape(&self) -> &Shape {
        &self.shape
    }

    /// Step `sims` (at most [`LANES`], of this engine's shape) in lanes 0, 1, … from now on, the
    /// other lanes empty, no extra torque; the buffers are reused (no allocation, unless a
    /// disturbance has more terms than any before).
    // The boxes are the vector env's own: moved into the lanes and back, never copied.
    #[allow(clippy::vec_box)]
    pub(crate) fn restep(&mut self, sims: Vec<Box<SampledSim>>) {
        debug_assert!(self.keep && sims.len() <= LANES);
        if !self.disturbance.fits(sims.iter().map(|sim| &sim.parts.disturbance)) {
            self.disturbance = DisturbanceLanes::new(sims.iter().map(|sim| &sim.parts.disturbance));
        }
        self.lanes = std::array::from_fn(|_| None);
        self.extra = [[0.0; LANES]; 2];
        for (l, sim) in sims.into_iter().enumerate() {
            self.load(l, l, sim);
        }
        self.pad();
    }

    /// The rollouts of a stepping engine, synced, in lane order; the lanes are empty after.
    pub(crate) fn take_sims(&mut self) -> impl Iterator<Item = Box<SampledSim>> {
        (0..LANES).filter_map(|l| self.sync(l).then(|| self.lanes[l].take().map(|(_, s)| s)).flatten())
    }

    /// Lane `l`'s rollout (its state as of the last [`Lockstep::sync`]).
    pub(crate) fn sim(&self, l: usize) -> Option<&SampledSim> {
        self.lanes[l].as_ref().map(|(_, s)| &**s)
    }

    /// Copy lane `l`'s state from the lanes back into its [`SampledSim`] (which then reports
    /// it: [`SampledSim::state`], and steps on alone as it would have). False for an empty lane.
    pub(crate) fn sync(&mut self, l: usize) -> bool {
        let Some((_, sim)) = &mut self.lanes[l] else { return false };
        for j in 0..2 {
            (sim.q[j], sim.dq[j]) = (self.q[j][l], self.dq[j][l]);
            for (v, w) in sim.w[j].iter_mut().zip(&self.joints[j].w) {
                *v = w[l];
            }
            sim.sigma[j] = self.joints[j].sigma[l];
        }
        true
    }

    pub(super) fn new(shape: Shape, members: Vec<Queued>) -> Self {
        let joint = |i: usize| {
            let n = shape.grids[i][0] * shape.grids[i][1];
            JointLanes {
                law: LawLanes::new(shape.laws[i]),
                nominal_inertia: [0.0; LANES],
                adaptation: AdaptationLanes::default(),
                rbf: GridLanes::new(shape.grids[i]),
                w: vec![[0.0; LANES]; n],
                dw: vec![[0.0; LANES]; n],
                phi: vec![[0.0; LANES]; n],
                sigma: [0.0; LANES],
            }
        };
        let done = Vec::with_capacity(members.len());
        let disturbance = DisturbanceLanes::new(members.iter().map(|(_, sim)| &sim.parts.disturbance));
        let mut me = Self {
            shape: shape.clone(),
            queue: members.into_iter(),
            lanes: std::array::from_fn(|_| None),
            done,
            keep: false,
            extra: [[0.0; LANES]; 2],
            dt: f64::from_bits(shape.period_bits),
            substeps: shape.substeps,
            q: [[0.0; LANES]; 2],
            dq: [[0.0; LANES]; 2],
            plant: PlantLanes::default(),
            actuator: ActuatorLanes::new(shape.motor),
            joints: [joint(0), joint(1)],
            reference: SineLanes::default(),
            spec: SidesLanes::default(),
            max_velocity: [0.0; LANES],
            disturbance,
            stage_disturbance: vec![[[0.0; LANES]; 2]; 2 * shape.substeps + 1],
        };
        for l in 0..LANES {
            me.refill(l);
        }
        me.pad();
        me
    }

    /// Lane `l`'s rollout has ended (or the lane is idle): record it and start the next one.
    fn refill(&mut self, l: usize) {
        if let Some((i, sim)) = self.lanes[l].take() {
            self.done.push((i, sim.finish()));
        }
        if let Some((i, sim)) = self.queue.next() {
            self.load(l, i, sim);
        }
    }

    /// Lane `l`'s rollout ended in this tick: replaced, or kept (finished) when stepping.
    fn end(&mut self, l: usize) {
        if self.keep {
            if let Some((_, sim)) = &mut self.lanes[l] {
                sim.finished = true;
            }
        } else {
            self.refill(l);
        }
    }

    /// With the queue empty and fewer than [`MIN_GROUP`] rollouts left in the lanes, those
    /// finish sooner one at a time: each is handed its state ([`Lockstep::sync`]) and runs on
    /// the scalar engine, with the same bits as on the lanes.
    fn finish_alone(&mut self) {
        debug_assert!(!self.keep, "a stepping engine hands its rollouts back instead");
        for l in 0..LANES {
            if self.active(l) && self.sync(l) {
                let (i, sim) = self.lanes[l].take().expect("an active lane holds a rollout");
                self.done.push((i, sim.run()));
            }
        }
    }

    /// Lane `l` holds a rollout that has not ended.
    fn active(&self, l: usize) -> bool {
        self.lanes[l].as_ref().is_some_and(|(_, sim)| !sim.finished)
    }

    /// Put rollout `i` into lane `l`: its state and parameters into the lanes.
    fn load(&mut self, l: usize, i: usize, sim: Box<SampledSim>) {
        self.mirror(l, &sim);
        self.lanes[l] = Some((i, sim));
    }

    /// Give the lanes no rollout holds lane 0's parameters and state; their results are never
    /// read. Left at zero, their mass matrix is zero and their arithmetic NaN, which sends
    /// sin/cos down its scalar path. With this, the weight update below and the saturated
    /// friction argument of `acceleration`, a batch of 7 costs what one of 8 does; before, it
    /// took 1.4× as long (BENCHMARKS.md; the three were measured together).
    fn pad(&mut self) {
        let Some((i, first)) = self.lanes[0].take() else { return };
        for l in 1..LANES {
            if self.lanes[l].is_none() {
                self.mirror(l, &first);
            }
        }
        self.lanes[0] = Some((i, first));
    }

    /// Rollout `sim`'s state and parameters into lane `l`.
    fn mirror(&mut self, l: usize, sim: &SampledSim) {
        for j in 0..2 {
            (self.q[j][l], self.dq[j][l]) = (sim.q[j], sim.dq[j]);
        }
        self.plant.set(l, &sim.parts.plant);
        self.reference.set(l, &sim.parts.reference);
        self.spec.set(l, &sim.parts.spec);
        self.max_velocity[l] = sim.parts.max_velocity;
        // The grid step of `integrate`, as `SampledSim::new` computes it.
        self.disturbance.set(l, &sim.parts.disturbance, 0.5 * (self.dt / self.substeps as f64));
        self.actuator.set(l, &sim.parts.actuator);
        let Control::Feedback(controllers) = &sim.parts.control else { unreachable!("Shape::of checked") };
        for (j, (c, lanes)) in controllers.iter().zip(&mut self.joints).enumerate() {
            lanes.law.set(l, &c.law);
            lanes.nominal_inertia[l] = c.nominal_inertia;
            lanes.adaptation.set(l, &c.adaptation);
            lanes.rbf.set(l, &c.rbf);
            for (w, v) in lanes.w.iter_mut().zip(&sim.w[j]) {
                w[l] = *v;
            }
            lanes.sigma[l] = sim.sigma[j];
        }
    }

    /// No lane holds a rollout that has not ended.
    pub(crate) fn idle(&self) -> bool {
        (0..LANES).all(|l| !self.active(l))
    }

    /// The start of [`SampledSim::tick`] for lane `l`: the reference, the spec funnel's metrics
    /// and breach test, the end of the run, the sensor. `None` when the rollout ended here.
    /// `pre` holds the sine references and spec funnels of every lane at its time, computed
    /// on the lanes; `None` for a lane refilled since (its values are computed here).
    #[inline]
    fn head(
        &mut self,
        l: usize,
        pre: Option<&Pre>,
        refs: &mut [RefLanes; 2],
        meas: &mut [[Lanes; 2]; 2],
        t: &mut Lanes,
    ) -> Option<()> {
        let (_, sim) = self.lanes[l].as_mut().filter(|(_, sim)| !sim.finished)?;
        let now = sim.time();
        let r = match pre {
            Some(p) if self.reference.sine[l] => {
                [0, 1].map(|i| JointRef { q: p.refs[i][0][l], dq: p.refs[i][1][l], ddq: p.refs[i][2][l] })
            }
            _ => sim.parts.reference.eval(now),
        };
        let (q, dq) = ([self.q[0][l], self.q[1][l]], [self.dq[0][l], self.dq[1][l]]);
        let spec = match pre {
            Some(p) => [p.funnels[0][l], p.funnels[1][l]],
            None => sim.parts.spec_funnels(now),
        };
        let at_end = sim.k >= sim.ticks;
        let (_, stops) = sim.check_spec(now, q, dq, &r, &spec, at_end);
        if stops || at_end {
            return None;
        }
        // The reading `SampledSim::measure_initial` took, if it did (as the scalar tick).
        let m = match sim.initial.take() {
            Some(m) => m,
            None => sim.sensor.measure(q, dq),
        };
        sim.measured = Some(m);
        t[l] = now;
        for j in 0..2 {
            (refs[j].q[l], refs[j].dq[l], refs[j].ddq[l]) = (r[j].q, r[j].dq, r[j].ddq);
            (meas[0][j][l], meas[1][j][l]) = (m.q[j], m.dq[j]);
        }
        Some(())
    }

    /// One controller period of every lane (the lanes' [`SampledSim::tick`] with `extra`).
    #[inline(always)]
    pub(crate) fn tick<S: Simd>(&mut self, v: Vectors<S>) {
        let mut refs = [RefLanes::default(); 2];
        let mut meas = [[[0.0; LANES]; 2]; 2]; // [q, q̇][joint][lane]
        let mut t = [0.0; LANES];
        for l in 0..LANES {
            if let Some((_, sim)) = &self.lanes[l] {
                t[l] = sim.time();
            }
        }
        let before = (self.q, self.dq);
        let pre = Pre { refs: self.reference.eval(&t), funnels: self.spec.at(&t) };
        for l in 0..LANES {
            let mut fresh = true;
            while self.active(l) && self.head(l, fresh.then_some(&pre), &mut refs, &mut meas, &mut t).is_none() {
                self.end(l);
                fresh = false;
            }
        }
        let [mq, mdq] = meas;
        let [j0, j1] = &mut self.joints;
        let out = [j0.evaluate(v, &t, &mq[0], &mdq[0], &refs[0]), j1.evaluate(v, &t, &mq[1], &mdq[1], &refs[1])];
        // A PCC that refused its state ends the lane's rollout (joint 1 first, as the scalar
        // loop). The lanes below still compute on it, and the lane is refilled at the end of the
        // tick: `stepping` keeps its metrics and clock out of this period.
        let mut stepping = [false; LANES];
        for l in 0..LANES {
            if !self.active(l) {
                continue;
            }
            let Some((_, sim)) = &mut self.lanes[l] else { continue };
            match (0..2).find(|&j| out[j].refused[l]) {
                Some(j) => {
                    sim.acc.breach.get_or_insert(Breach {
                        t: t[l],
                        joint: j + 1,
                        error: out[j].error[l],
                        bound: out[j].bound[l],
                        funnel: FunnelKind::Controller,
                        between_samples: false,
                    });
                }
                None => stepping[l] = true,
            }
        }
        // The adaptive laws' Euler step, on the lanes that step (an ended lane keeps its state:
        // a kept rollout is handed back as it ended). A lane without a rollout steps its
        // weights too (nothing reads them), so that a batch with idle lanes keeps the vector
        // path over the RBF units.
        let dt = self.dt;
        let update: [bool; LANES] = std::array::from_fn(|l| stepping[l] || self.lanes[l].is_none());
        let all = update.iter().all(|&s| s);
        for (joint, o) in self.joints.iter_mut().zip(&out) {
            for (w, d) in joint.w.iter_mut().zip(&joint.dw) {
                if all {
                    *w = v.add(w, &v.mul(&[dt; LANES], d));
                } else {
                    for l in (0..LANES).filter(|&l| update[l]) {
                        w[l] += dt * d[l];
                    }
                }
            }
            for l in 0..LANES {
                if stepping[l] {
                    joint.sigma[l] += dt * o.dsigma[l];
                }
            }
        }
        // The command (`u + extra`, as the scalar tick) and the held input.
        let (mut cmd, mut input, mut saturated) = ([[0.0; LANES]; 2], [[0.0; LANES]; 2], [[false; LANES]; 2]);
        for l in 0..LANES {
            let c = [out[0].u[l] + self.extra[0][l], out[1].u[l] + self.extra[1][l]];
            let drive = self.actuator.get(l).command(c, [mdq[0][l], mdq[1][l]]);
            for j in 0..2 {
                (cmd[j][l], input[j][l], saturated[j][l]) = (c[j], drive.input[j], drive.saturated[j]);
            }
        }
        self.integrate(v, &stepping, &t, &cmd, &input, &saturated);
        for l in (0..LANES).filter(|&l| !stepping[l]) {
            for j in 0..2 {
                (self.q[j][l], self.dq[j][l]) = (before.0[j][l], before.1[j][l]);
            }
        }
        // The divergence test on the lanes first: a lane whose state is finite and within its
        // velocity limit only counts the tick (`divergence_of` would find nothing).
        let mut calm = [false; LANES];
        for l in 0..LANES {
            let (q, dq) = (at(&self.q, l), at(&self.dq, l));
            let within = |v: f64| v.abs() <= self.max_velocity[l];
            calm[l] = q.iter().chain(dq.iter()).all(|x| x.is_finite()) && within(dq[0]) && within(dq[1]);
        }
        for l in 0..LANES {
            if !self.active(l) {
                continue;
            }
            if stepping[l] && calm[l] {
                if let Some((_, sim)) = &mut self.lanes[l] {
                    sim.acc.steps += 1;
                    sim.k += 1;
                }
            } else if !(stepping[l] && self.continues_after_step(l, &before)) {
                self.end(l);
            }
        }
    }

    /// The plant over one period on every lane ([`Interval::advance`](crate::sim::Interval::advance)).
    #[inline(always)]
    fn integrate<S: Simd>(
        &mut self,
        v: Vectors<S>,
        stepping: &[bool; LANES],
        t0: &Lanes,
        cmd: &[Lanes; 2],
        input: &[Lanes; 2],
        saturated: &[[bool; LANES]; 2],
    ) {
        let h = self.dt / self.substeps as f64;
        self.disturbance.eval_grid(v, t0, &mut self.stage_disturbance);
        for s in 0..self.substeps {
            // The torque metrics at the substep's start.
            let (mut tau, mut power) = ([[0.0; LANES]; 2], [0.0; LANES]);
            for l in 0..LANES {
                let a = self.actuator.get(l);
                let (u, v) = ([input[0][l], input[1][l]], at(&self.dq, l));
                let tl = a.torque(u, v);
                (tau[0][l], tau[1][l], power[l]) = (tl[0], tl[1], a.power(u, v));
            }
            for l in (0..LANES).filter(|&l| stepping[l]) {
                let Some((_, sim)) = &mut self.lanes[l] else { continue };
                let c = [cmd[0][l], cmd[1][l]];
                if s == 0 {
                    // What the tick held: `SampledSim::last_torque`.
                    sim.held_torque([tau[0][l], tau[1][l]], c);
                }
                sim.acc.torque(h, [tau[0][l], tau[1][l]], c, [saturated[0][l], saturated[1][l]], power[l]);
            }
            let d = &self.stage_disturbance[2 * s..2 * s + 3];
            let stages;
            (self.q, self.dq, stages) = self.rk4_step(h, [d[0], d[1], d[2]], input, stepping);
            // The dense-time margin's node at an interior substep's end: the sine references and
            // the spec funnels of every lane at once (the scalar evaluations' bits).
            let interior = s + 1 < self.substeps;
            let t_end: Lanes = std::array::from_fn(|l| t0[l] + (s + 1) as f64 * h);
            let at = interior.then(|| Pre { refs: self.reference.eval(&t_end), funnels: self.spec.at(&t_end) });
            for l in (0..LANES).filter(|&l| stepping[l]) {
                let Some((_, sim)) = &mut self.lanes[l] else { continue };
                let end = [[self.q[0][l], self.q[1][l]], [self.dq[0][l], self.dq[1][l]]];
                let stages = stages.map(|a| [a[0][l], a[1][l]]);
                let sine = self.reference.sine[l];
                let parts = &sim.parts;
                let at_end = |t: f64| match &at {
                    Some(p) if sine => (
                        [0, 1].map(|i| JointRef { q: p.refs[i][0][l], dq: p.refs[i][1][l], ddq: p.refs[i][2][l] }),
                        [p.funnels[0][l], p.funnels[1][l]],
                    ),
                    Some(p) => (parts.reference.eval(t), [p.funnels[0][l], p.funnels[1][l]]),
                    None => (parts.reference.eval(t), parts.spec_funnels(t)),
                };
                dense_substep(parts, &mut sim.acc, t0[l], s, self.substeps, h, stages, end, at_end);
            }
        }
    }

    /// [`Plant::rk4_step_stages`](crate::plant::Plant::rk4_step_stages) on every lane, the
    /// actuator's input held.
    #[inline(always)]
    fn rk4_step(
        &self,
        h: f64,
        dist: [[Lanes; 2]; 3],
        input: &[Lanes; 2],
        stepping: &[bool; LANES],
    ) -> ([Lanes; 2], [Lanes; 2], [[Lanes; 2]; 4]) {
        let [d_start, d_mid, d_end] = dist;
        let (q, dq) = (self.q, self.dq);
        let trig = TrigLanes::of(&q);
        let a1 = self.acceleration(input, &d_start, &trig, &dq, stepping);
        let (q2, v2) = (axpy(&q, 0.5 * h, &dq), axpy(&dq, 0.5 * h, &a1));
        let a2 = self.acceleration(input, &d_mid, &trig.shifted(&q, &q2), &v2, stepping);
        let (q3, v3) = (axpy(&q, 0.5 * h, &v2), axpy(&dq, 0.5 * h, &a2));
        let a3 = self.acceleration(input, &d_mid, &trig.shifted(&q, &q3), &v3, stepping);
        let (q4, v4) = (axpy(&q, h, &v3), axpy(&dq, h, &a3));
        let a4 = self.acceleration(input, &d_end, &trig.shifted(&q, &q4), &v4, stepping);
        let (mut q1, mut dq1) = ([[0.0; LANES]; 2], [[0.0; LANES]; 2]);
        let c = h / 6.0;
        for i in 0..2 {
            for l in 0..LANES {
                q1[i][l] = q[i][l] + c * (dq[i][l] + 2.0 * v2[i][l] + 2.0 * v3[i][l] + v4[i][l]);
                dq1[i][l] = dq[i][l] + c * (a1[i][l] + 2.0 * a2[i][l] + 2.0 * a3[i][l] + a4[i][l]);
            }
        }
        (q1, dq1, [a1, a2, a3, a4])
    }

    /// q̈ on every lane at velocity `v` with the actuator input held and disturbance `d`.
    #[inline(always)]
    fn acceleration(
        &self,
        input: &[Lanes; 2],
        d: &[Lanes; 2],
        trig: &TrigLanes,
        v: &[Lanes; 2],
        stepping: &[bool; LANES],
    ) -> [Lanes; 2] {
        let mut arg = [[0.0; LANES]; 2];
        for l in 0..LANES {
            for i in 0..2 {
                // A lane whose step is thrown away (idle, ended, refused) takes a saturated
                // argument, so that it does not keep the others off tanh's saturated shortcut
                // (see `pad`).
                arg[i][l] = if stepping[l] { self.plant.get(l).coulomb_argument(at(v, l), i) } else { f64::INFINITY };
            }
        }
        let tanh = [math::tanh_lanes(&arg[0]), math::tanh_lanes(&arg[1])];
        let mut a = [[0.0; LANES]; 2];
        for l in 0..LANES {
            let v = at(v, l);
            let tau = self.actuator.get(l).torque([input[0][l], input[1][l]], v);
            let load = Vector2::new(tau[0] - d[0][l], tau[1] - d[1][l]);
            let al = self.plant.get(l).acceleration_using(&trig.get(l), v, load, [tanh[0][l], tanh[1][l]]);
            (a[0][l], a[1][l]) = (al[0], al[1]);
        }
        a
    }

    /// The end of [`SampledSim::tick`] for lane `l`: the clock, and the divergence test (with
    /// the breach a blow-up carries). False when the rollout ended.
    fn continues_after_step(&mut self, l: usize, before: &([Lanes; 2], [Lanes; 2])) -> bool {
        let Some((_, sim)) = &mut self.lanes[l] else { return false };
        sim.acc.steps += 1;
        sim.k += 1;
        let t1 = sim.time();
        let (q, dq) = (at(&self.q, l), at(&self.dq, l));
        let Some(d) = divergence_of(t1, q, dq, sim.parts.max_velocity) else { return true };
        let r = sim.parts.reference.eval(t1);
        let e = [q[0] - r[0].q, q[1] - r[1].q];
        if sim.acc.breach.is_none() && e.iter().all(|x| x.is_finite()) {
            sim.acc.breach = breach_of(t1, e, sim.parts.bounds(t1, e).0);
        }
        sim.acc.divergence = Some(d);
        if !(q.iter().chain(dq.iter()).all(|x| x.is_finite())) {
            // Keep the last finite state, at its own time (as the scalar tick).
            for j in 0..2 {
                (self.q[j][l], self.dq[j][l]) = (before.0[j][l], before.1[j][l]);
            }
            sim.k -= 1;
        }
        false
    }
}

impl WithSimd for Lockstep {
    type Output = Vec<(usize, Rollout)>;

    #[inline(always)]
    fn with_simd<S: Simd>(mut self, simd: S) -> Self::Output {
        // The loops above are plain Rust over `[f64; LANES]` (and `Vectors` where they nest);
        // inlined here, they are compiled with the instruction set `pulp` detected.
        while !self.idle() {
            if self.queue.as_slice().is_empty() && (0..LANES).filter(|&l| self.active(l)).count() < MIN_GROUP {
                self.finish_alone();
                break;
            }
            self.tick(Vectors(simd));
        }
        self.done
    }
}

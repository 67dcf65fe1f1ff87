//! The lockstep engine for any serial arm: [`LANES`] n-joint rollouts of one [`ArmShape`] side
//! by side, their chains packed into one [`Chain<Packed>`] whose RK4 steps advance every lane at
//! once (see the module docs of [`crate::batch`]).
//!
//! **What runs on the lanes, and what per lane.** The integration (the chain's forward dynamics
//! four times per RK4 substep, a few substeps per tick: most of an n-joint tick) runs on the
//! lanes, with the chain's own generic code ([`Chain::rk4_step`] on [`Packed`] numbers), so a lane
//! computes the bits one [`ArmSim`] computes alone. The rest of a tick, whose cost grows with
//! n rather than n², runs per lane with the scalar code of [`ArmSim`] itself: the spec check,
//! the sensor, the joint controllers with their RBF networks, the actuator
//! ([`ArmSim::begin_tick`]), the torque metrics of each substep
//! ([`ArmSim::account_substep`]), the clock, the joint limits and the divergence check
//! ([`ArmSim::end_tick`]). A lane whose rollout ends is refilled from the queue at once.

use pulp::{Arch, Simd, WithSimd};

use crate::arm::{ArmConfig, ArmRollout, ArmSim, Held, HeldTick};
use crate::chain::{Chain, JointVector};
use crate::error::Error;
use crate::lanes::{LANES, Packed};

use super::Instructions;

/// The fewest rollouts of one shape worth a lockstep batch (and, at the end of a batch, the
/// fewest left in the lanes worth keeping there): below it, they finish sooner one at a time
/// (the same bits either way). Eight lanes advance the 5- and 6-joint presets at about 1.4–2×
/// the scalar loop's ticks/s on AVX2 (BENCHMARKS.md), so five lanes are about 0.9–1.25× and four
/// 0.7–1×.
pub const ARM_MIN_GROUP: usize = 5;

/// A rollout of a batch (its index) waiting for a lane or in one.
type Queued = (usize, Box<ArmSim>);

/// What all lanes of one batch share: the structure of the integration (the parameters vary).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct ArmShape {
    joints: usize,
    period_bits: u64,
    substeps: usize,
    motor: bool,
}

impl ArmShape {
    /// `None` for a rollout the lanes do not run: one that logs a trajectory.
    fn of(sim: &ArmSim) -> Option<Self> {
        (!sim.logs()).then(|| ArmShape {
            joints: sim.n_joints(),
            period_bits: sim.period().to_bits(),
            substeps: sim.substeps(),
            motor: sim.has_motors(),
        })
    }
}

/// Run every arm config as [`crate::arm::simulate_arm`] does and return the results in order, bit
/// for bit the same; rollouts without a trajectory go [`LANES`] at a time through the lockstep
/// engine when at least [`ARM_MIN_GROUP`] share a shape (joint count, period, substeps, actuator
/// kind). Single-threaded: callers split work across threads (the results do not depend on how).
pub fn simulate_arm_batch(cfgs: &[ArmConfig]) -> Vec<Result<ArmRollout, Error>> {
    run(Arch::new(), cfgs)
}

/// [`simulate_arm_batch`] on chosen instructions (to compare them, or to check they agree: the
/// results are the same bits on all). Errors when this CPU lacks them.
pub fn simulate_arm_batch_on(
    instructions: Instructions,
    cfgs: &[ArmConfig],
) -> Result<Vec<Result<ArmRollout, Error>>, Error> {
    Ok(run(instructions.arch()?, cfgs))
}

/// Whether [`simulate_arm_batch`] can run `cfg` on the lanes (otherwise on the scalar loop, with
/// the same results): a rollout that builds and logs no trajectory. It does when the batch holds
/// at least [`ARM_MIN_GROUP`] such rollouts of the same shape.
pub fn arm_runs_on_lanes(cfg: &ArmConfig) -> bool {
    ArmSim::new(cfg).is_ok_and(|sim| ArmShape::of(&sim).is_some())
}

fn run(arch: Arch, cfgs: &[ArmConfig]) -> Vec<Result<ArmRollout, Error>> {
    let mut out: Vec<Option<Result<ArmRollout, Error>>> = (0..cfgs.len()).map(|_| None).collect();
    let mut groups: Vec<(ArmShape, Vec<Queued>)> = Vec::new();
    for (i, cfg) in cfgs.iter().enumerate() {
        let sim = match ArmSim::new(cfg) {
            Ok(sim) => sim,
            Err(e) => {
                out[i] = Some(Err(e));
                continue;
            }
        };
        match ArmShape::of(&sim) {
            None => out[i] = Some(Ok(sim.run())),
            Some(shape) => match groups.iter_mut().find(|(s, _)| *s == shape) {
                Some((_, members)) => members.push((i, Box::new(sim))),
                None => groups.push((shape, vec![(i, Box::new(sim))])),
            },
        }
    }
    for (shape, members) in groups {
        if members.len() < ARM_MIN_GROUP {
            for (i, sim) in members {
                out[i] = Some(Ok(sim.run()));
            }
            continue;
        }
        for (i, rollout) in arch.dispatch(ArmLockstep::new(shape, members)) {
            out[i] = Some(Ok(rollout));
        }
    }
    out.into_iter().map(|r| r.expect("every config answered")).collect()
}

/// Lane `l` of a packed joint-space vector.
#[inline(always)]
fn lane(v: &JointVector<Packed>, l: usize) -> JointVector {
    JointVector::from_fn(|i, _| v[i].0[l])
}

/// Lane `l` of `dst` becomes `v`.
#[inline(always)]
fn set_lane(dst: &mut JointVector<Packed>, l: usize, v: &JointVector) {
    for (d, x) in dst.iter_mut().zip(v.iter()) {
        d.0[l] = *x;
    }
}

/// The lockstep engine of one [`ArmShape`]: the lanes' rollouts, and the packed chain, inputs,
/// state and disturbance of the integration.
struct ArmLockstep {
    queue: std::vec::IntoIter<Queued>,
    /// The rollout in each lane (its index in the batch), `None` for an idle lane.
    lanes: [Option<Queued>; LANES],
    done: Vec<(usize, ArmRollout)>,
    dt: f64,
    substeps: usize,
    chain: Chain<Packed>,
    held: Held<Packed>,
    /// F_d at the RK4 stage times of one period.
    stages: Vec<JointVector<Packed>>,
}

impl ArmLockstep {
    /// The engine of a nonempty group of one shape, its lanes empty until the first refill.
    fn new(shape: ArmShape, members: Vec<Queued>) -> Self {
        let chain = Chain::splat(members[0].1.chain());
        let mut me = Self {
            queue: members.into_iter(),
            lanes: std::array::from_fn(|_| None),
            done: Vec::new(),
            dt: f64::from_bits(shape.period_bits),
            substeps: shape.substeps,
            chain,
            held: Held::lanes(shape.motor),
            stages: vec![JointVector::zeros(); 2 * shape.substeps + 1],
        };
        me.done.reserve(me.queue.len());
        me
    }

    /// Lane `l`'s rollout has ended (or the lane is idle): record it and load the next one.
    fn refill(&mut self, l: usize) {
        if let Some((i, sim)) = self.lanes[l].take() {
            self.done.push((i, sim.finish()));
        }
        if let Some((i, sim)) = self.queue.next() {
            // Every member has the shape's joint count, so this cannot fail.
            let packed = self.chain.set_lane(l, sim.chain());
            debug_assert!(packed.is_ok(), "{packed:?}");
            self.lanes[l] = Some((i, sim));
        }
    }

    fn active(&self) -> usize {
        self.lanes.iter().filter(|s| s.is_some()).count()
    }

    /// The start of every lane's tick, refilling the lanes whose rollout ends there; then one
    /// period of RK4 substeps on all lanes; then the end of every lane's tick.
    #[inline(always)]
    fn tick(&mut self) {
        let mut ticks: [Option<HeldTick>; LANES] = std::array::from_fn(|_| None);
        for (l, tick) in ticks.iter_mut().enumerate() {
            loop {
                let Some((_, sim)) = &mut self.lanes[l] else {
                    if self.queue.len() == 0 {
                        break;
                    }
                    self.refill(l);
                    continue;
                };
                *tick = sim.begin_tick(&JointVector::zeros(), true);
                if tick.is_some() {
                    break;
                }
                self.refill(l);
            }
        }
        let (mut q, mut dq) = (JointVector::<Packed>::zeros(), JointVector::<Packed>::zeros());
        for (l, tick) in ticks.iter().enumerate() {
            let (Some(tick), Some((_, sim))) = (tick, &self.lanes[l]) else { continue };
            let (ql, dql) = sim.state_vectors();
            set_lane(&mut q, l, &ql);
            set_lane(&mut dq, l, &dql);
            self.held.set_lane(l, &tick.held);
            for (dst, d) in self.stages.iter_mut().zip(sim.stages()) {
                set_lane(dst, l, d);
            }
        }
        let h = self.dt / self.substeps as f64;
        let (chain, held) = (&self.chain, &self.held);
        for s in 0..self.substeps {
            for (l, tick) in ticks.iter().enumerate() {
                if let (Some(tick), Some((_, sim))) = (tick, &mut self.lanes[l]) {
                    sim.account_substep(h, tick, &lane(&dq, l));
                }
            }
            let d = &self.stages[2 * s..2 * s + 3];
            let stages;
            (q, dq, stages) = chain.rk4_step_stages(h, &q, &dq, |k, _, dq| held.torque(dq) - d[k]);
            for (l, tick) in ticks.iter().enumerate() {
                if let (Some(_), Some((_, sim))) = (tick, &mut self.lanes[l]) {
                    sim.account_dense(s, &stages.map(|a| lane(&a, l)), &lane(&q, l), &lane(&dq, l));
                }
            }
        }
        for (l, tick) in ticks.iter().enumerate() {
            let (Some(_), Some((_, sim))) = (tick, &mut self.lanes[l]) else { continue };
            let before = sim.state_vectors();
            sim.set_state(lane(&q, l), lane(&dq, l));
            if !sim.end_tick(before) {
                self.refill(l);
            }
        }
    }

    /// With the queue empty and fewer than [`ARM_MIN_GROUP`] rollouts left in the lanes, those
    /// finish sooner one at a time, on the scalar loop, with the same bits.
    fn finish_alone(&mut self) {
        for slot in &mut self.lanes {
            if let Some((i, sim)) = slot.take() {
                self.done.push((i, sim.run()));
            }
        }
    }
}

impl WithSimd for ArmLockstep {
    type Output = Vec<(usize, ArmRollout)>;

    #[inline(always)]
    fn with_simd<S: Simd>(mut self, _: S) -> Self::Output {
        // The packed arithmetic is plain Rust over `[f64; LANES]`; inlined here (the chain's
        // dynamics are `#[inline(always)]`), it is compiled with the instruction set `pulp`
        // detected.
        for l in 0..LANES {
            self.refill(l);
        }
        loop {
            let active = self.active();
            if active == 0 {
                break;
            }
            if self.queue.len() == 0 && active < ARM_MIN_GROUP {
                self.finish_alone();
                break;
            }
            self.tick();
        }
        self.done
    }
}

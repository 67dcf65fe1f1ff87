//! Many sampled rollouts in lockstep on SIMD lanes.
//!
//! Layout: `lockstep.rs` is the 2-link engine, `arm.rs` the n-joint one; here the entry points
//! and the choice of instructions.
//!
//! [`simulate_batch`] runs its configs [`LANES`] at a time through the sampled loop of
//! [`crate::sim::SampledSim::tick`]: each lane is one rollout, and every step of the tick (the controller
//! with its RBF network and adaptive laws, the actuator, the RK4 plant) is a loop over the lanes
//! that the compiler turns into vector instructions. The state and the parameters the loops
//! read are stored struct-of-arrays (one `[f64; LANES]` per quantity, the `*Lanes` mirrors of
//! the scalar types), so a loop's loads are contiguous.
//!
//! **The same numbers as one rollout alone.** A lane computes with the scalar engine's own
//! functions (the control law, the plant's acceleration, the RBF recurrence, the elementary
//! functions of [`crate::math`]) in the same order; IEEE arithmetic gives a vector lane
//! the bits of the scalar operation, and Rust never contracts `a * b + c` into a fused
//! multiply-add. Where the scalar code branches, the lane loops compute the branch-free form
//! ([`crate::math::tanh_lanes`], the series of `Trig::shifted`) and fix up the rare lane that needs the
//! other path (an angle beyond the sine's reduction range, a stage shift beyond the series'
//! reach, an RBF input far outside its grid) with the scalar call. The sine references, the
//! spec funnels and the disturbance run on the lanes too; the parts that are branchy per
//! rollout (other references, the breach and divergence tests, the sensor, the metrics) run per
//! lane with the scalar code. FSMC's sig(x)^p calls libm's `powf`, so its law runs lane by lane
//! (the rest of its tick is on the lanes). `tests/batch.rs` checks batch = scalar bit for bit;
//! `math`'s tests check the lane functions against the scalar ones on any input.
//!
//! **Lanes stay busy.** A lane whose rollout ends (a PCC breach, a divergence, the end of a
//! shorter scenario) is refilled from the queue at once, mid-batch.
//!
//! **One binary, every machine.** `pulp` detects the CPU at run time and compiles the batch
//! loop three times: AVX-512 (8 `f64` lanes per instruction), AVX2 + FMA (4; two instructions
//! per lane group) and a scalar fallback. `pulp` rather than `wide` + `multiversion` because its
//! dispatch needs no `unsafe` in this crate (which forbids it) and the loops stay plain Rust
//! over arrays, so the scalar and the vector path are one text.
//!
//! What goes through the lanes: sampled rollouts of a feedback controller (PCC, SMC, FSMC) with
//! evenly spaced grid RBF networks (every sampled preset and tuning scenario), metrics only. Others
//! (continuous time, open-loop torque tables, general RBF layouts, logged trajectories) run on
//! the scalar engine inside the same call, with the same results either way.
//!
//! **Any serial arm.** [`simulate_arm_batch`] does the same for n-joint arm configs
//! (`arm.rs`): there the chain's integration, most of an n-joint tick, runs on the lanes through
//! the chain's own code generic over the number type, and the rest of each lane's tick with the
//! arm loop's scalar code.

mod arm;
mod lockstep;

use pulp::Arch;

use crate::config::{Mode, Resolved};
use crate::error::Error;
use crate::lanes::LANES;
use crate::sim::{Rollout, SampledSim, simulate};

pub use arm::{ARM_MIN_GROUP, arm_runs_on_lanes, simulate_arm_batch, simulate_arm_batch_on};
pub(crate) use lockstep::{Lockstep, Shape};
use lockstep::{MIN_GROUP, Queued};

/// Run every config as [`simulate`] does and return the results in order, bit for bit the same;
/// the sampled rollouts without a trajectory (see the module docs) go [`LANES`] at a time
/// through the lockstep engine. Single-threaded: callers split work across threads (the
/// results do not depend on how).
pub fn simulate_batch(cfgs: &[Resolved]) -> Vec<Result<Rollout, Error>> {
    run(Arch::new(), cfgs)
}

/// How many of `n` rollouts to give each [`simulate_batch`] call when `threads` threads share
/// them: one chunk per thread, in whole batches of [`LANES`] (a chunk's last batch may be
/// partly idle, so fewer, larger chunks keep the lanes fuller). Results do not depend on it.
pub fn chunk_len(n: usize, threads: usize) -> usize {
    n.div_ceil(threads.max(1)).div_ceil(LANES).max(1) * LANES
}

/// The vector instructions the lanes run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Instructions {
    /// The best this CPU has (what [`simulate_batch`] uses).
    Best,
    /// AVX-512 (x86-64 v4): one instruction per 8 lanes.
    Avx512,
    /// AVX2 + FMA (x86-64 v3): two instructions per 8 lanes.
    Avx2,
    /// No vector instructions: a lane at a time.
    Scalar,
}

impl Instructions {
    /// What [`Instructions::Best`] runs on this CPU: [`Instructions::Avx512`],
    /// [`Instructions::Avx2`], or [`Instructions::Scalar`] (also off x86-64, where the lanes take
    /// `pulp`'s choice for the target).
    pub fn detected() -> Self {
        match Arch::new() {
            #[cfg(target_arch = "x86_64")]
            Arch::V4(_) => Instructions::Avx512,
            #[cfg(target_arch = "x86_64")]
            Arch::V3(_) => Instructions::Avx2,
            _ => Instructions::Scalar,
        }
    }

    /// `pulp`'s dispatcher for these instructions; an error when this CPU lacks them.
    fn arch(self) -> Result<Arch, Error> {
        let missing = || Error::invalid("instructions", format!("{self:?}"), "instructions this CPU has");
        Ok(match self {
            Instructions::Best => Arch::new(),
            Instructions::Scalar => Arch::Scalar,
            #[cfg(target_arch = "x86_64")]
            Instructions::Avx512 => Arch::V4(pulp::x86::V4::try_new().ok_or_else(missing)?),
            #[cfg(target_arch = "x86_64")]
            Instructions::Avx2 => Arch::V3(pulp::x86::V3::try_new().ok_or_else(missing)?),
            #[cfg(not(target_arch = "x86_64"))]
            Instructions::Avx512 | Instructions::Avx2 => return Err(missing()),
        })
    }

    /// Lower-case name: "avx512", "avx2" or "scalar" ("best" for [`Instructions::Best`]).
    pub fn name(self) -> &'static str {
        match self {
            Instructions::Best => "best",
            Instructions::Avx512 => "avx512",
            Instructions::Avx2 => "avx2",
            Instructions::Scalar => "scalar",
        }
    }
}

/// [`simulate_batch`] on chosen instructions (to compare them, or to check they agree: the
/// results are the same bits on all). Errors when this CPU lacks them.
pub fn simulate_batch_on(instructions: Instructions, cfgs: &[Resolved]) -> Result<Vec<Result<Rollout, Error>>, Error> {
    Ok(run(instructions.arch()?, cfgs))
}

fn run(arch: Arch, cfgs: &[Resolved]) -> Vec<Result<Rollout, Error>> {
    let mut out: Vec<Option<Result<Rollout, Error>>> = (0..cfgs.len()).map(|_| None).collect();
    let mut groups: Vec<(Shape, Vec<Queued>)> = Vec::new();
    for (i, cfg) in cfgs.iter().enumerate() {
        if cfg.sim.mode != Mode::Sampled {
            out[i] = Some(simulate(cfg));
            continue;
        }
        let sim = match SampledSim::new(cfg) {
            Ok(sim) => sim,
            Err(e) => {
                out[i] = Some(Err(e));
                continue;
            }
        };
        match Shape::of(&sim) {
            None => out[i] = Some(Ok(sim.run())),
            Some(shape) => match groups.iter_mut().find(|(s, _)| *s == shape) {
                Some((_, members)) => members.push((i, Box::new(sim))),
                None => groups.push((shape, vec![(i, Box::new(sim))])),
            },
        }
    }
    for (shape, members) in groups {
        if members.len() < MIN_GROUP {
            for (i, sim) in members {
                out[i] = Some(Ok(sim.run()));
            }
            continue;
        }
        for (i, rollout) in arch.dispatch(Lockstep::new(shape, members)) {
            out[i] = Some(Ok(rollout));
        }
    }
    out.into_iter().map(|r| r.expect("every config answered")).collect()
}

/// Whether [`simulate_batch`] can run `cfg` on the lanes (otherwise on the scalar engine, with
/// the same results): a sampled rollout of a feedback controller with evenly spaced grid RBF
/// networks and no trajectory. It does when the batch holds at least three such rollouts of
/// the same shape (period, substeps, laws, grid sizes, motor); one or two run one at a time.
pub fn runs_on_lanes(cfg: &Resolved) -> bool {
    cfg.sim.mode == Mode::Sampled && SampledSim::new(cfg).is_ok_and(|sim| Shape::of(&sim).is_some())
}

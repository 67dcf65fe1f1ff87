//! The serial chain's per-call dynamics allocate nothing: every workspace is a fixed-capacity
//! array on the stack. Counted with the wrapping global allocator of `counting/mod.rs` (its own
//! test binary, as `no_alloc.rs`), only on the thread that runs the calls, after the chain is built.

use std::hint::black_box;

use funnelbot_env::chain::{Chain, ChainConfig, JointVector, PRESET_NAMES};

#[path = "counting/mod.rs"]
mod counting;

use counting::counting;

/// 1,000 RK4 steps and every dynamics entry point, on each preset: zero allocations. The
/// counter itself is checked to count (a `Vec` made inside the window is seen).
#[test]
fn chain_dynamics_do_not_allocate() {
    let (_, seen) = counting(|| black_box(vec![1.0f64; 16]));
    assert!(seen >= 1, "the counter counts");
    for name in PRESET_NAMES {
        let chain = Chain::actual(&ChainConfig::preset(name).unwrap()).unwrap();
        let n = chain.n_joints();
        let mut q = JointVector::zeros();
        let mut dq = JointVector::zeros();
        for i in 0..n {
            q[i] = 0.3 + 0.1 * i as f64;
            dq[i] = 0.5 - 0.2 * i as f64;
        }
        let ((q, dq, sum), allocations) = counting(|| {
            let (mut q, mut dq) = (q, dq);
            let mut sum = 0.0;
            for _ in 0..1000 {
                let target = q;
                (q, dq) = chain.rk4_step(5e-4, &q, &dq, |_, q, dq| 20.0 * (target - q) - 2.0 * dq);
                sum += chain.mass_matrix(&q)[(0, 0)]
                    + chain.bias(&q, &dq)[0]
                    + chain.gravity(&q)[0]
                    + chain.coriolis_times_dq(&q, &dq)[0]
                    + chain.inverse_dynamics(&q, &dq, &dq)[0]
                    + chain.energy(&q, &dq);
            }
            (q, dq, sum)
        });
        assert!(sum.is_finite() && q.iter().chain(dq.iter()).all(|x| x.is_finite()), "{name}");
        assert_eq!(allocations, 0, "{name}: {allocations} allocations in 1,000 steps");
    }
}

/// The n-joint closed loop's tick (sensor, controllers with RBF networks, actuator, chain RK4
/// substeps with disturbance, metrics) allocates nothing: the set-up does, the ticks do not.
#[test]
fn arm_ticks_do_not_allocate() {
    use funnelbot_env::arm::{ARM_PRESET_NAMES, ArmConfig, ArmSim};
    for name in ARM_PRESET_NAMES {
        let mut cfg = ArmConfig::preset(name).unwrap();
        cfg.sensor = funnelbot_env::sensor::DEFAULT_ENCODER.with_noise(1e-4);
        let n = cfg.chain_config().unwrap().n_joints();
        cfg.disturbance.noise = Some(funnelbot_env::arm::ArmNoise { std: vec![0.1; n], bandwidth_hz: 20.0, tones: 8 });
        let mut sim = ArmSim::new(&cfg).unwrap();
        // The first tick outside the window: once-per-thread set-up is not a tick's cost.
        assert!(sim.tick());
        let (running, allocations) = counting(|| (0..2000).all(|_| sim.tick()));
        assert!(running, "{name}: the run must not end inside the counted ticks");
        assert_eq!(allocations, 0, "{name}: {allocations} allocations in 2,000 ticks");
    }
}

/// The n-joint batched lanes allocate per rollout (its loop, its metrics), never per tick: the
/// allocations of a batch do not grow with its duration.
#[test]
fn the_batched_arm_lanes_allocate_per_rollout_not_per_tick() {
    use funnelbot_env::arm::ArmConfig;
    use funnelbot_env::batch::{arm_runs_on_lanes, simulate_arm_batch};
    let batch = |duration: f64| -> Vec<ArmConfig> {
        (0..10)
            .map(|l| {
                let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
                (cfg.sim.duration, cfg.sim.substeps) = (duration, 3);
                cfg.initial.error.iter_mut().for_each(|e| *e *= 1.0 - 0.05 * l as f64);
                cfg
            })
            .collect()
    };
    let (short, long) = (batch(0.05), batch(0.25));
    assert!(short.iter().chain(&long).all(arm_runs_on_lanes));
    // Once outside the window: once-per-thread set-up is not a tick's cost.
    black_box(simulate_arm_batch(&short));
    let (runs, few) = counting(|| simulate_arm_batch(&short));
    let (runs_long, many) = counting(|| simulate_arm_batch(&long));
    assert!(runs.iter().chain(&runs_long).all(|r| r.as_ref().is_ok_and(|r| r.metrics.completed)));
    // 200 more ticks per rollout, 2,000 in all: not one more allocation.
    assert_eq!(many, few, "{few} allocations for 50-tick rollouts, {many} for 250-tick ones");
}

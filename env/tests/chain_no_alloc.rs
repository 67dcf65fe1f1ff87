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

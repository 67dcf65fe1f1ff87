//! The batched engine for any serial arm gives every rollout the bits it gets alone: on both arm
//! presets and on planar arms of 1 to 7 joints, over points of the uncertainty box (payload,
//! friction, mass and inertia per link, disturbance, encoder noise, initial error, reference),
//! with lanes that end early (breaches, divergences, joint limits, shorter runs) and are
//! refilled mid-batch, on every instruction set this CPU has.

use funnelbot_env::Uncertainty;
use funnelbot_env::arm::{ArmConfig, ArmController, ArmReference, ArmRollout, simulate_arm};
use funnelbot_env::batch::{ARM_MIN_GROUP, Instructions, arm_runs_on_lanes, simulate_arm_batch, simulate_arm_batch_on};
use funnelbot_env::lanes::LANES;

#[path = "planar/mod.rs"]
mod planar;

/// Every field of every metric, with the bits of each float (`{:?}` of an f64 round-trips).
fn fingerprint(r: &Result<ArmRollout, funnelbot_env::Error>) -> String {
    match r {
        Ok(r) => format!("{:?}", r.metrics),
        Err(e) => format!("error: {e}"),
    }
}

/// The batch gives each config the bits `simulate_arm` gives it: on the best instructions of this
/// CPU, without vector instructions, and on AVX-512 and AVX2 where the CPU has them.
fn assert_batch_equals_scalar(cfgs: &[ArmConfig]) {
    let alone: Vec<String> = cfgs.iter().map(|c| fingerprint(&simulate_arm(c))).collect();
    let check = |what: &str, batch: Vec<Result<ArmRollout, funnelbot_env::Error>>| {
        assert_eq!(batch.len(), cfgs.len());
        for (i, (b, a)) in batch.iter().zip(&alone).enumerate() {
            assert_eq!(&fingerprint(b), a, "{what}: config {i}");
        }
    };
    check("best", simulate_arm_batch(cfgs));
    check("Scalar", simulate_arm_batch_on(Instructions::Scalar, cfgs).expect("the scalar path runs anywhere"));
    for isa in [Instructions::Avx512, Instructions::Avx2] {
        if let Ok(batch) = simulate_arm_batch_on(isa, cfgs) {
            check(&format!("{isa:?}"), batch);
        }
    }
}

/// `count` points of the default box around `base`, from a fixed sequence, each run for
/// `duration` s (the first unchanged).
fn perturbed(base: &ArmConfig, count: usize, duration: f64) -> Vec<ArmConfig> {
    let unc = Uncertainty::default();
    let n = base.chain_config().unwrap().n_joints();
    let dims = unc.dimensions_for(n).len();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    (0..count)
        .map(|k| {
            let mut cfg = base.clone();
            if k > 0 {
                let u: Vec<f64> = (0..dims)
                    .map(|_| {
                        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                        (x >> 11) as f64 / (1u64 << 53) as f64
                    })
                    .collect();
                unc.at_arm(n, &u).unwrap().apply(&mut cfg).unwrap();
            }
            cfg.sim.duration = duration;
            cfg
        })
        .collect()
}

#[test]
fn the_arm_presets_run_in_a_batch_as_alone_over_the_box() {
    for name in ["puma560-pcc", "scorbot-er4u-5axis-pcc"] {
        let mut cfgs = perturbed(&ArmConfig::preset(name).unwrap(), 2 * LANES + 3, 0.25);
        // One substep count for all, so that every config shares one lockstep batch; then
        // shorter runs, so lanes are refilled mid-batch.
        for (k, cfg) in cfgs.iter_mut().enumerate() {
            cfg.sim.substeps = 5;
            cfg.sim.duration = 0.1 + 0.05 * (k % 4) as f64;
        }
        assert!(cfgs.iter().all(arm_runs_on_lanes), "{name}");
        assert_batch_equals_scalar(&cfgs);
        // The substep rule of each config (the box's friction and inertia vary it): several
        // batches, some too small for the lanes.
        let mut own = perturbed(&ArmConfig::preset(name).unwrap(), LANES + 2, 0.1);
        own.iter_mut().for_each(|c| c.sim.substeps = 0);
        assert_batch_equals_scalar(&own);
    }
}

/// The shared planar arm of `n` links (geared N = 100, J_m = 1e-4 kg·m²), with Coulomb friction
/// (the friction's tanh on the lanes) and a short run of 2 substeps.
fn planar_arm(n: usize) -> ArmConfig {
    let mut cfg = planar::planar_arm(n, 100.0, 1e-4);
    for link in &mut cfg.chain.as_mut().expect("a chain table").links {
        link.coulomb_friction = 0.05;
    }
    (cfg.sim.duration, cfg.sim.substeps) = (0.2, 2);
    cfg
}

#[test]
fn arms_of_1_to_7_joints_run_in_a_batch_as_alone_in_one_call() {
    // All joint counts in one call: one batch per count, each with its lanes refilled.
    let cfgs: Vec<ArmConfig> = (1..=7).flat_map(|n| perturbed(&planar_arm(n), LANES + 1, 0.15)).collect();
    assert_batch_equals_scalar(&cfgs);
}

#[test]
fn lanes_that_breach_diverge_or_hit_a_limit_end_and_are_refilled_with_the_same_bits() {
    let base = ArmConfig::preset("puma560-pcc").unwrap();
    let mut cfgs = perturbed(&base, 3 * LANES, 0.6);
    for (k, cfg) in cfgs.iter_mut().enumerate() {
        cfg.sim.substeps = 4;
        match k % 3 {
            // A funnel too narrow for the initial transient: a PCC breach (the run stops there).
            0 => {
                if let funnelbot_env::arm::ArmFunnel::Symmetric { rho_inf, decay, .. } = &mut cfg.funnel {
                    rho_inf.iter_mut().for_each(|r| *r = 1e-4);
                    decay.iter_mut().for_each(|d| *d = 40.0);
                }
            }
            // Joint 2 driven past its lower limit (−45° = −0.785 rad), first thing.
            1 => {
                if let ArmReference::Sine { amplitude, offset, phase, .. } = &mut cfg.reference {
                    (amplitude[1], offset[1]) = (0.3, -0.7);
                    *phase = vec![0.0, std::f64::consts::PI, 0.0, 0.0, 0.0, 0.0];
                }
            }
            _ => {}
        }
    }
    // Destabilising SMCs on a coarse period (a batch of their own): divergences, at different
    // times (the state is restored, no NaN).
    for (k, mut cfg) in perturbed(&base, LANES + 2, 0.6).into_iter().enumerate() {
        cfg.controller = match cfg.controller.clone() {
            ArmController::Pcc { adaptation, rbf, nominal_inertia, .. } => ArmController::Smc {
                c: vec![1e4; 6],
                k: vec![1e4 * (1.0 + k as f64); 6],
                switching_gain: Vec::new(),
                boundary_layer: Vec::new(),
                adaptation,
                rbf,
                nominal_inertia,
            },
            other => other,
        };
        (cfg.sim.sample_period, cfg.sim.substeps) = (0.01, 4);
        cfgs.push(cfg);
    }
    let alone: Vec<_> = cfgs.iter().map(|c| simulate_arm(c).unwrap().metrics).collect();
    // The endings asked for happen (so the refills are exercised), and none leaks a NaN.
    let mixed = &alone[..3 * LANES];
    assert!(mixed.iter().step_by(3).all(|m| m.breach.is_some()), "breaches");
    assert!(mixed.iter().skip(1).step_by(3).all(|m| m.joint_limit.is_some()), "joint limits");
    assert!(mixed.iter().skip(2).step_by(3).all(|m| m.completed), "completed runs");
    assert!(alone[3 * LANES..].iter().all(|m| m.divergence.is_some()), "divergences");
    assert!(alone.iter().all(|m| m.is_finite()));
    assert_batch_equals_scalar(&cfgs);
}

#[test]
fn logged_or_refused_configs_and_small_groups_take_the_scalar_loop_with_the_same_answers() {
    let mut cfgs = perturbed(&ArmConfig::preset("scorbot-er4u-5axis-pcc").unwrap(), ARM_MIN_GROUP + 2, 0.1);
    cfgs.iter_mut().for_each(|c| c.sim.substeps = 3);
    // A trajectory is logged on the scalar loop; a bad config is refused in its place.
    cfgs[1].sim.log_period = 0.01;
    cfgs[2].initial.error = vec![0.5; 5];
    assert!(!arm_runs_on_lanes(&cfgs[1]) && !arm_runs_on_lanes(&cfgs[2]));
    let batch = simulate_arm_batch(&cfgs);
    assert!(batch[1].as_ref().unwrap().trajectory.is_some());
    let e = batch[2].as_ref().expect_err("refused").to_string();
    assert!(e.contains("joint"), "{e}");
    assert_batch_equals_scalar(&cfgs);
    // Fewer than ARM_MIN_GROUP of a shape: one at a time, the same bits.
    assert_batch_equals_scalar(&cfgs[3..3 + ARM_MIN_GROUP - 1]);
    assert!(simulate_arm_batch(&[]).is_empty());
}

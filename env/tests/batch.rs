//! The batched engine gives every rollout the bits it gets alone: on every preset, and on
//! random batches of perturbed scenarios whose lanes end early (breaches, shorter runs,
//! divergences) and are refilled mid-batch.

use funnelbot_env::batch::{Instructions, runs_on_lanes, simulate_batch_on};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::disturbance::NoiseConfig;
use funnelbot_env::lanes::LANES;
use funnelbot_env::{Config, Deviation, Resolved, Rollout, simulate, simulate_batch};
use proptest::prelude::*;

/// Every field of every metric, with the bits of each float (`{:?}` of an f64 round-trips).
fn fingerprint(r: &Result<Rollout, funnelbot_env::Error>) -> String {
    match r {
        Ok(r) => format!("{:?}", r.metrics),
        Err(e) => format!("error: {e}"),
    }
}

/// The batch gives each config the bits [`simulate`] gives it, on the best instructions of this
/// CPU, without vector instructions (always there), and on AVX-512 and AVX2 where the CPU has them.
fn assert_batch_equals_scalar(cfgs: &[Resolved]) {
    let alone: Vec<String> = cfgs.iter().map(|c| fingerprint(&simulate(c))).collect();
    let check = |what: &str, batch: Vec<Result<Rollout, funnelbot_env::Error>>| {
        assert_eq!(batch.len(), cfgs.len());
        for (i, (b, a)) in batch.iter().zip(&alone).enumerate() {
            assert_eq!(&fingerprint(b), a, "{what}: config {i} ({})", cfgs[i].controller.name());
        }
    };
    check("best", simulate_batch(cfgs));
    check("Scalar", simulate_batch_on(Instructions::Scalar, cfgs).expect("the scalar path runs anywhere"));
    for isa in [Instructions::Avx512, Instructions::Avx2] {
        if let Ok(batch) = simulate_batch_on(isa, cfgs) {
            check(&format!("{isa:?}"), batch);
        }
    }
}

/// `Instructions::detected` names what `Best` runs: the sets this CPU can run are exactly those
/// at or below it.
#[test]
fn the_detected_instructions_are_the_best_this_cpu_runs() {
    let detected = Instructions::detected();
    let runs = |isa| simulate_batch_on(isa, &[]).is_ok();
    assert!(runs(Instructions::Scalar) && runs(Instructions::Best));
    assert_eq!(runs(Instructions::Avx512), detected == Instructions::Avx512, "{detected:?}");
    assert_eq!(runs(Instructions::Avx2), detected != Instructions::Scalar, "{detected:?}");
    assert_eq!(detected.name(), format!("{detected:?}").to_lowercase());
}

#[test]
fn every_preset_runs_in_a_batch_as_alone() {
    let cfgs: Vec<Resolved> = funnelbot_env::presets::names()
        .into_iter()
        .flat_map(|p| {
            // Each preset as it is (most log a trajectory, which runs on the scalar engine) and
            // metrics only (on the lanes, where it can).
            [false, true].map(|metrics_only| {
                Config::preset(p)
                    .and_then(|c| {
                        c.edit(|c| {
                            c.sim.duration = c.sim.duration.min(1.5);
                            if metrics_only {
                                c.sim.log_period = 0.0;
                            }
                        })
                    })
                    .unwrap()
            })
        })
        .collect();
    let on_lanes = cfgs.iter().filter(|c| runs_on_lanes(c)).count();
    assert!(on_lanes > LANES, "{on_lanes} of {} presets fill the lanes more than once", cfgs.len());
    // Three of each lane rollout, so that every preset's shape (laws, motor, grid) makes a
    // lockstep group: one or two of a shape run one at a time.
    let lanes: Vec<Resolved> = cfgs.iter().filter(|c| runs_on_lanes(c)).cloned().collect();
    let cfgs: Vec<Resolved> = cfgs.into_iter().chain(lanes.clone()).chain(lanes).collect();
    assert_batch_equals_scalar(&cfgs);
}

/// A batch built to end lanes early in every way: PCC breaches (gains far too small),
/// divergences (a huge disturbance with the velocity limit low), runs of different lengths; the
/// lanes are refilled mid-batch, and every rollout still gets its own bits.
#[test]
fn lanes_that_end_early_are_refilled_and_keep_their_bits() {
    let mut cfgs = Vec::new();
    for (i, preset) in SAMPLED.iter().cycle().take(40).enumerate() {
        let cfg = Config::preset(preset)
            .and_then(|c| {
                c.edit(|c| {
                    c.sim.log_period = 0.0;
                    c.sim.duration = 0.05 + 0.03 * i as f64;
                    match i % 4 {
                        0 => {
                            if let ControllerConfig::Pcc { k, c: cc, .. } = &mut c.controller {
                                *k = [1e-3; 2];
                                *cc = [1e-3; 2];
                            }
                            c.disturbance.scale = 40.0;
                        }
                        1 => {
                            c.disturbance.scale = 400.0;
                            c.sim.max_velocity = 2.0;
                        }
                        _ => {}
                    }
                })
            })
            .unwrap();
        cfgs.push(cfg);
    }
    assert!(cfgs.iter().all(runs_on_lanes));
    let runs: Vec<_> = simulate_batch(&cfgs).into_iter().map(Result::unwrap).collect();
    let breached = runs.iter().filter(|r| r.metrics.breach.is_some()).count();
    let diverged = runs.iter().filter(|r| r.metrics.divergence.is_some()).count();
    let completed = runs.iter().filter(|r| r.metrics.completed).count();
    assert!(
        breached >= 5 && diverged >= 5 && completed >= 10,
        "{breached} breached, {diverged} diverged, {completed} completed"
    );
    assert_batch_equals_scalar(&cfgs);
}

/// Presets whose sampled rollouts go through the lanes, with a short run each.
const SAMPLED: [&str; 8] = [
    "bench-pcc-1khz",
    "paper-exp-sine-pcc",
    "paper-exp-sine-smc",
    "paper-exp-sine-fsmc",
    "paper-exp-asym-pcc",
    "paper-exp-circle-pcc",
    "paper-exp-circle-smc",
    "paper-exp-circle-fsmc",
];

#[derive(Clone, Debug)]
struct Case {
    preset: usize,
    duration: f64,
    payload: f64,
    mass: f64,
    friction: f64,
    disturbance: f64,
    initial_error: [f64; 2],
    noise: Option<f64>,
    seed: u64,
    substeps: usize,
    /// Multiplies a PCC's or SMC's k: small values breach early.
    gain: f64,
    log: bool,
    /// Disturbance noise tones (a different number of terms per lane).
    tones: Option<usize>,
}

fn case() -> impl Strategy<Value = Case> {
    (
        0..SAMPLED.len(),
        0.01f64..0.6,
        (0.0f64..1.5, 0.5f64..2.0, 0.2f64..5.0, 0.0f64..20.0),
        (-0.08f64..0.08, -0.08f64..0.08),
        prop_oneof![Just(None), (1e-5f64..1e-3).prop_map(Some)],
        (any::<u64>(), 1usize..4, prop_oneof![Just(1.0), 0.001f64..2.0], proptest::bool::weighted(0.1)),
        prop_oneof![Just(None), (1usize..12).prop_map(Some)],
    )
        .prop_map(
            |(
                preset,
                duration,
                (payload, mass, friction, disturbance),
                e,
                noise,
                (seed, substeps, gain, log),
                tones,
            )| {
                Case {
                    preset,
                    duration,
                    payload,
                    mass,
                    friction,
                    disturbance,
                    initial_error: [e.0, e.1],
                    noise,
                    seed,
                    substeps,
                    gain,
                    log,
                    tones,
                }
            },
        )
}

fn config(c: &Case) -> Option<Resolved> {
    let base = Config::preset(SAMPLED[c.preset]).ok()?;
    let dev = Deviation {
        payload: c.payload,
        mass_scale: [c.mass, 1.0 / c.mass],
        friction_scale: [c.friction, c.friction],
        disturbance_scale: c.disturbance,
        initial_error: Some(c.initial_error),
        encoder_noise: c.noise,
        seed: c.seed,
        substeps: Some(c.substeps),
        ..Deviation::none()
    };
    // A deviation the config refuses (an initial error outside a funnel) is not a batch case.
    base.edit(|cfg| {
        dev.apply(cfg).ok();
        cfg.sim.duration = c.duration;
        cfg.sim.log_period = if c.log { 0.01 } else { 0.0 };
        cfg.disturbance.noise = c.tones.map(|tones| NoiseConfig { std: [0.05, 0.02], bandwidth_hz: 30.0, tones });
        match &mut cfg.controller {
            ControllerConfig::Pcc { k, .. } | ControllerConfig::Smc { k, .. } => *k = k.map(|k| k * c.gain),
            _ => {}
        }
    })
    .ok()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn random_batches_run_as_alone(cases in proptest::collection::vec(case(), 1..28)) {
        let cfgs: Vec<Resolved> = cases.iter().filter_map(config).collect();
        prop_assume!(cfgs.iter().any(runs_on_lanes));
        assert_batch_equals_scalar(&cfgs);
    }
}

/// The batched vector env: `step_many` gives every env the observations and records `step`
/// gives it alone, through episodes that end (breaches, divergences, truncation) and restart,
/// with skipped envs, in every action mode (torque mode runs on the scalar engine).
#[test]
fn step_many_steps_each_env_as_step_does() {
    use funnelbot_env::step::{ActionMode, OBS_DIM, RewardWeights, StepRecord, StepSpec, Stepper, step_many};
    for (mode, preset) in [
        (ActionMode::Residual, "paper-exp-sine-pcc"),
        (ActionMode::Gains, "bench-pcc-1khz"),
        (ActionMode::Residual, "paper-exp-circle-smc"),
        (ActionMode::Torque, "paper-exp-sine-pcc"),
    ] {
        let cfg = Config::preset(preset).unwrap();
        let spec = StepSpec {
            mode,
            agent_period: 0.01,
            episode_duration: 0.3,
            torque_scale: [2.0; 2],
            c_bounds: None,
            k_bounds: None,
            weights: RewardWeights { track: 1.0, torque: 0.01, rate: 0.01, breach: 10.0 },
        };
        let n = 2 * LANES + 3;
        let mut alone: Vec<Stepper> = (0..n).map(|_| Stepper::new(&cfg, spec.clone()).unwrap()).collect();
        let mut many: Vec<Stepper> = (0..n).map(|_| Stepper::new(&cfg, spec.clone()).unwrap()).collect();
        let dim = alone[0].action_dim();
        let episode = |i: usize, e: u64| Deviation {
            payload: 0.1 * (i % 4) as f64,
            // Every fourth env gets a disturbance that breaches or diverges early.
            disturbance_scale: if i % 4 == 3 { 300.0 } else { 1.0 },
            encoder_noise: i.is_multiple_of(3).then_some(1e-4),
            seed: 17 * i as u64 + e,
            ..Deviation::none()
        };
        let (mut obs_a, mut obs_m) = (vec![0.0f32; n * OBS_DIM], vec![0.0f32; n * OBS_DIM]);
        let mut episodes = vec![0u64; n];
        for i in 0..n {
            alone[i].reset(&episode(i, 0), &mut obs_a[i * OBS_DIM..(i + 1) * OBS_DIM]).unwrap();
            many[i].reset(&episode(i, 0), &mut obs_m[i * OBS_DIM..(i + 1) * OBS_DIM]).unwrap();
        }
        let mut recs_m = vec![StepRecord::default(); n];
        let (mut ended, mut steps) = (0, 0);
        for step in 0..45 {
            let actions: Vec<f64> = (0..n * dim).map(|j| ((j * 7 + step * 13) % 17) as f64 / 8.0 - 1.0).collect();
            let skip: Vec<bool> = (0..n).map(|i| (i + step) % 5 == 0).collect();
            let mut recs_a = vec![StepRecord::default(); n];
            for i in (0..n).filter(|&i| !skip[i]) {
                let (act, o) = (&actions[i * dim..(i + 1) * dim], &mut obs_a[i * OBS_DIM..(i + 1) * OBS_DIM]);
                alone[i].step(act, o, &mut recs_a[i]).unwrap();
            }
            step_many(&mut many, &actions, &skip, &mut obs_m, &mut recs_m).unwrap();
            for i in (0..n).filter(|&i| !skip[i]) {
                steps += 1;
                let a = &obs_a[i * OBS_DIM..(i + 1) * OBS_DIM];
                let m = &obs_m[i * OBS_DIM..(i + 1) * OBS_DIM];
                assert!(a.iter().zip(m).all(|(x, y)| x.to_bits() == y.to_bits()), "{mode:?} env {i} step {step}");
                assert_eq!(format!("{:?}", recs_a[i]), format!("{:?}", recs_m[i]), "{mode:?} env {i} step {step}");
                assert_eq!(alone[i].is_done(), many[i].is_done(), "{mode:?} env {i} step {step}");
                if many[i].is_done() {
                    ended += 1;
                    episodes[i] += 1;
                    let ep = episode(i, episodes[i]);
                    alone[i].reset(&ep, &mut obs_a[i * OBS_DIM..(i + 1) * OBS_DIM]).unwrap();
                    many[i].reset(&ep, &mut obs_m[i * OBS_DIM..(i + 1) * OBS_DIM]).unwrap();
                }
            }
        }
        assert!(ended >= n && steps > 20 * n, "{mode:?}: {ended} episodes ended in {steps} steps");
    }
}

/// Determinism across batch sizes: a config's result does not depend on what else is in its
/// batch, or where (chunks of 1, 3, 8 and 17 of the same configs, in another order).
#[test]
fn results_do_not_depend_on_the_batch_they_run_in() {
    let cfgs: Vec<Resolved> = SAMPLED
        .iter()
        .cycle()
        .take(3 * LANES)
        .enumerate()
        .map(|(i, p)| {
            Config::preset(p)
                .and_then(|c| {
                    c.edit(|c| {
                        c.sim.log_period = 0.0;
                        c.sim.duration = 0.1 + 0.02 * i as f64;
                        c.plant.payload = 0.05 * (i % 5) as f64;
                    })
                })
                .unwrap()
        })
        .collect();
    let whole: Vec<String> = simulate_batch(&cfgs).iter().map(fingerprint).collect();
    for chunk in [1, 3, 8, 17] {
        let parts: Vec<String> = cfgs.chunks(chunk).flat_map(simulate_batch).map(|r| fingerprint(&r)).collect();
        assert_eq!(parts, whole, "chunks of {chunk}");
    }
    let reversed: Vec<Resolved> = cfgs.iter().rev().cloned().collect();
    let mut back: Vec<String> = simulate_batch(&reversed).iter().map(fingerprint).collect();
    back.reverse();
    assert_eq!(back, whole, "in reverse order");
}

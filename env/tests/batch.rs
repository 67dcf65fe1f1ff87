//! The batched engine gives every rollout the bits it gets alone: on every preset, and on
//! random batches of perturbed scenarios whose lanes end early (breaches, shorter runs,
//! divergences) and are refilled mid-batch.

use funnelbot_env::batch::{Instructions, LANES, runs_on_lanes, simulate_batch_on};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::disturbance::NoiseConfig;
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
/// CPU and on every other instruction set it has.
fn assert_batch_equals_scalar(cfgs: &[Resolved]) {
    let alone: Vec<String> = cfgs.iter().map(|c| fingerprint(&simulate(c))).collect();
    let check = |what: &str, batch: Vec<Result<Rollout, funnelbot_env::Error>>| {
        assert_eq!(batch.len(), cfgs.len());
        for (i, (b, a)) in batch.iter().zip(&alone).enumerate() {
            assert_eq!(&fingerprint(b), a, "{what}: config {i} ({})", cfgs[i].controller.name());
        }
    };
    check("best", simulate_batch(cfgs));
    for isa in [Instructions::Avx512, Instructions::Avx2, Instructions::Scalar] {
        if let Ok(batch) = simulate_batch_on(isa, cfgs) {
            check(&format!("{isa:?}"), batch);
        }
    }
}

#[test]
fn the_scalar_instructions_are_always_there() {
    assert!(simulate_batch_on(Instructions::Scalar, &[]).is_ok());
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

//! Closed-loop speed: control ticks per second per core for the `bench-pcc-1khz` preset
//! (sampled 1 kHz PCC, 25 RBF units per joint, RK4 plant, DC motor, metrics only), and the
//! time of whole rollouts. Results with machine and commit go into BENCHMARKS.md.
//!
//! `batch_*` compares the batched engine with the scalar one on the same 64 perturbed rollouts
//! (throughput in control ticks); `setup_*` times what a rollout costs before its first tick.
//!
//! Run: `cargo bench -p funnelbot-env --bench rollout`

use std::hint::black_box;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use funnelbot_env::batch::{Instructions, simulate_batch_on};
use funnelbot_env::{Config, Deviation, Layers, Resolved, SampledSim, Status, simulate, simulate_batch};

const TICKS: u64 = 10_000;

fn ticks(c: &mut Criterion) {
    let mut g = c.benchmark_group("pcc_1khz_25_units");
    g.throughput(Throughput::Elements(TICKS));
    // `stable`: the preset as resolved (2 RK4 substeps, what RK4 stability needs on this plant);
    // `1_substep`: the same loop with one RK4 step per tick (unstable in the stick zone).
    for (name, stable) in [("ticks_stable", true), ("ticks_1_substep", false)] {
        let cfg = Config::preset("bench-pcc-1khz")
            .and_then(|c| {
                c.edit(|c| {
                    c.sim.duration = TICKS as f64 * c.sim.sample_period;
                    c.sim.stable_substeps = stable;
                    c.sim.substeps = 1;
                })
            })
            .unwrap();
        // Set-up (config resolution, RBF layout, buffers) is excluded: this is the per-tick cost.
        g.bench_function(name, |b| {
            b.iter_batched(
                || SampledSim::new(&cfg).unwrap(),
                |mut sim| {
                    while sim.tick([0.0; 2]) == Status::Running {}
                    black_box(sim.finish())
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn rollouts(c: &mut Criterion) {
    let mut g = c.benchmark_group("rollout_10s");
    g.sample_size(20);
    for preset in ["bench-pcc-1khz", "paper-exp-sine-pcc", "paper-sim-pcc-k5"] {
        let cfg = Config::preset(preset)
            .and_then(|c| {
                c.edit(|c| {
                    c.sim.duration = 10.0;
                    c.sim.log_period = 0.0;
                })
            })
            .unwrap();
        g.bench_function(preset, |b| b.iter(|| black_box(simulate(&cfg).unwrap())));
    }
    g.finish();
}

/// 64 rollouts of `preset`, 2 s each, with payload, mass, friction, disturbance and initial
/// error varied per rollout (the kind of set a tuner's population or a falsifier evaluates).
pub fn perturbed(preset: &str, n: usize) -> Vec<Resolved> {
    let base = Config::preset(preset).unwrap();
    (0..n)
        .map(|i| {
            let u = (i as f64 * 0.618_034).fract();
            let dev = Deviation {
                payload: 0.4 * u,
                mass_scale: [0.9 + 0.2 * u, 1.1 - 0.2 * u],
                friction_scale: [0.5 + u, 1.5 - u],
                disturbance_scale: 2.0 * u,
                initial_error: Some([0.02 * (u - 0.5), -0.02 * (u - 0.5)]),
                seed: i as u64,
                ..Deviation::none()
            };
            base.edit(|c| {
                dev.apply(c).unwrap();
                c.sim.duration = 2.0;
                c.sim.log_period = 0.0;
            })
            .unwrap()
        })
        .collect()
}

fn batch(c: &mut Criterion) {
    for preset in ["bench-pcc-1khz", "paper-exp-sine-pcc"] {
        let cfgs = perturbed(preset, 64);
        let ticks: u64 = cfgs.iter().map(|c| (c.sim.duration / c.sim.sample_period).round() as u64).sum();
        let mut g = c.benchmark_group(format!("batch_{preset}"));
        g.sample_size(10);
        g.throughput(Throughput::Elements(ticks));
        g.bench_function("scalar", |b| {
            b.iter(|| black_box(cfgs.iter().map(|c| simulate(c).unwrap()).collect::<Vec<_>>()))
        });
        g.bench_function("lanes", |b| b.iter(|| black_box(simulate_batch(&cfgs))));
        // The same lanes on the narrower instruction sets (skipped where the CPU lacks them).
        for (name, isa) in [("lanes_avx2", Instructions::Avx2), ("lanes_no_simd", Instructions::Scalar)] {
            if simulate_batch_on(isa, &[]).is_ok() {
                g.bench_function(name, |b| b.iter(|| black_box(simulate_batch_on(isa, &cfgs))));
            }
        }
        // Two threads, each with one half on its lanes (as the tuner's evaluator splits work).
        g.bench_function("lanes_2_threads", |b| {
            b.iter(|| {
                let (a, z) = cfgs.split_at(cfgs.len() / 2);
                std::thread::scope(|s| {
                    let other = s.spawn(|| simulate_batch(z));
                    black_box((simulate_batch(a), other.join().unwrap()))
                })
            })
        });
        g.finish();
    }
}

/// The set-up of one rollout, which every rollout pays before its first tick: `layers` resolves a
/// preset with four `key=value` overrides, as `funnelbot.rollout_batch` does for each of its
/// items; `edit` varies a resolved config in place, as the tuner and the falsifier do for each
/// candidate and scenario; `one_tick_rollout` is the rest.
fn setup(c: &mut Criterion) {
    let mut g = c.benchmark_group("setup_bench-pcc-1khz");
    g.bench_function("layers", |b| {
        let mut i = 0u32;
        b.iter(|| {
            i += 1;
            let u = (f64::from(i) * 0.618_034).fract();
            let mut l = Layers::preset("bench-pcc-1khz").unwrap();
            for o in [
                format!("plant.payload={}", 0.4 * u),
                format!("disturbance.scale={}", 2.0 * u),
                format!("plant.perturbation.friction=[{},{}]", 0.5 + u, 1.5 - u),
                format!("initial.error=[{},{}]", 0.02 * (u - 0.5), -0.02 * (u - 0.5)),
                "sim.duration=2.0".to_string(),
                "sim.log_period=0.0".to_string(),
            ] {
                l.set(&o).unwrap();
            }
            black_box(l.build().unwrap())
        })
    });
    let base = Config::preset("bench-pcc-1khz").unwrap();
    g.bench_function("edit", |b| {
        let mut i = 0u32;
        b.iter(|| {
            i += 1;
            let u = (f64::from(i) * 0.618_034).fract();
            let dev = Deviation { payload: 0.4 * u, friction_scale: [0.5 + u, 1.5 - u], ..Deviation::none() };
            black_box(base.edit(|c| dev.apply(c).unwrap()).unwrap())
        })
    });
    // A rollout of one tick from a resolved config: building the engine's state (controllers,
    // RBF networks, disturbance, sensor) and the metrics, what a rollout costs besides its ticks.
    let one_tick = base.edit(|c| c.sim.duration = c.sim.sample_period).unwrap();
    g.bench_function("one_tick_rollout", |b| b.iter(|| black_box(simulate(&one_tick).unwrap())));
    g.finish();
}

/// The n-joint loop (`funnelbot_env::arm`, scalar) beside the 2-link one on the same ticks:
/// `bench-pcc-1khz` on the closed-form 2-link loop and mapped onto the arm loop's 2-link chain,
/// and the 6-joint PUMA 560 and 5-joint Scorbot presets (metrics only).
fn arm_ticks(c: &mut Criterion) {
    use funnelbot_env::arm::{ArmConfig, ArmSim};
    let mut g = c.benchmark_group("arm_ticks");
    g.throughput(Throughput::Elements(TICKS));
    let two = Config::preset("bench-pcc-1khz")
        .and_then(|c| c.edit(|c| c.sim.duration = TICKS as f64 * c.sim.sample_period))
        .unwrap();
    g.bench_function("2link_closed_form", |b| {
        b.iter_batched(
            || SampledSim::new(&two).unwrap(),
            |mut sim| {
                while sim.tick([0.0; 2]) == Status::Running {}
                black_box(sim.finish())
            },
            BatchSize::SmallInput,
        )
    });
    let mut on_chain = ArmConfig::from_resolved(&two).unwrap();
    on_chain.sim.log_period = 0.0;
    let mut arms = vec![("2link_chain", on_chain)];
    for name in ["puma560-pcc", "scorbot-er4u-5axis-pcc"] {
        let mut cfg = ArmConfig::preset(name).unwrap();
        cfg.sim.duration = TICKS as f64 * cfg.sim.sample_period;
        arms.push((name, cfg));
    }
    for (name, cfg) in &arms {
        g.bench_function(*name, |b| {
            b.iter_batched(
                || ArmSim::new(cfg).unwrap(),
                |mut sim| {
                    while sim.tick() {}
                    black_box(sim.finish())
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
    // The same arms, LANES rollouts at once on the n-joint lockstep engine (each its own initial
    // error, so the lanes differ): ticks per second of all lanes together, on one core.
    let mut g = c.benchmark_group("arm_ticks_lanes");
    g.throughput(Throughput::Elements(TICKS * funnelbot_env::lanes::LANES as u64));
    for (name, cfg) in &arms {
        let cfgs: Vec<_> = (0..funnelbot_env::lanes::LANES)
            .map(|l| {
                let mut c = cfg.clone();
                c.initial.error.iter_mut().for_each(|e| *e *= 1.0 - 0.05 * l as f64);
                c
            })
            .collect();
        g.bench_function(*name, |b| b.iter(|| black_box(funnelbot_env::batch::simulate_arm_batch(&cfgs))));
    }
    g.finish();
}

criterion_group!(benches, ticks, rollouts, batch, setup, arm_ticks);
criterion_main!(benches);

//! The general serial chain's dynamics, per call: PUMA 560 forward dynamics (CRBA + RNEA bias +
//! Cholesky) and inverse dynamics (RNEA), and the `scorbot-2link` chain against the closed-form
//! `Plant::acceleration` it reproduces. Each iteration walks a fixed table of 64 states so that
//! no call is a repeat of the last. Results go into BENCHMARKS.md (with the Pinocchio baseline
//! of `experiments/scripts/bench_chain_pinocchio.py`).
//!
//! Run: `cargo bench -p funnelbot-env --bench chain`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use funnelbot_env::chain::{Chain, JointVector};
use funnelbot_env::plant::{Plant, PlantConfig};
use nalgebra::Vector2;

const STATES: usize = 64;

/// A deterministic table of (q, q̇, τ) in [−1, 1) · (3, 2, 20).
fn states(n: usize) -> Vec<[JointVector; 3]> {
    let mut x: u64 = 0x9e3779b97f4a7c15;
    let mut next = || {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    (0..STATES)
        .map(|_| {
            let mut s = [JointVector::zeros(); 3];
            for (k, scale) in [3.0, 2.0, 20.0].into_iter().enumerate() {
                for i in 0..n {
                    s[k][i] = scale * next();
                }
            }
            s
        })
        .collect()
}

fn chain(c: &mut Criterion) {
    let puma = Chain::preset("puma560").unwrap();
    let table = states(6);
    let mut g = c.benchmark_group("puma560");
    let mut k = 0;
    g.bench_function("forward_dynamics", |b| {
        b.iter(|| {
            let [q, dq, tau] = &table[k % STATES];
            k += 1;
            black_box(puma.forward_dynamics(black_box(q), black_box(dq), black_box(tau)))
        })
    });
    g.bench_function("inverse_dynamics", |b| {
        b.iter(|| {
            let [q, dq, ddq] = &table[k % STATES];
            k += 1;
            black_box(puma.inverse_dynamics(black_box(q), black_box(dq), black_box(ddq)))
        })
    });
    g.bench_function("mass_matrix", |b| {
        b.iter(|| {
            let [q, _, _] = &table[k % STATES];
            k += 1;
            black_box(puma.mass_matrix(black_box(q)))
        })
    });
    g.finish();

    let cfg = PlantConfig::scorbot_paper();
    let plant = Plant::actual(&cfg);
    let two = Chain::from_plant_config(&cfg).unwrap();
    let table = states(2);
    let mut g = c.benchmark_group("scorbot_2link_forward_dynamics");
    g.bench_function("chain", |b| {
        b.iter(|| {
            let [q, dq, tau] = &table[k % STATES];
            k += 1;
            black_box(two.forward_dynamics(black_box(q), black_box(dq), black_box(tau)))
        })
    });
    g.bench_function("closed_form_plant", |b| {
        b.iter(|| {
            let [q, dq, tau] = &table[k % STATES];
            k += 1;
            let v = |x: &JointVector| Vector2::new(x[0], x[1]);
            black_box(plant.acceleration(black_box(v(q)), black_box(v(dq)), black_box(v(tau))))
        })
    });
    g.finish();
}

criterion_group!(benches, chain);
criterion_main!(benches);

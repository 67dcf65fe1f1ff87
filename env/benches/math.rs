//! The simulation's elementary functions (`funnelbot_env::math`) against the platform's libm:
//! time per call over 4,096 independent arguments, as in the tick loop (no call waits for the
//! previous one). `tanh` twice: on |x| < 1 and where the smooth Coulomb friction saturates
//! (|q̇/ε| > 22, most ticks). Results go into BENCHMARKS.md.
//!
//! Run: `cargo bench -p funnelbot-env --bench math`

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use funnelbot_env::math;

const N: usize = 4096;

fn arguments(scale: f64, offset: f64) -> Vec<f64> {
    (0..N).map(|i| offset + scale * ((i as f64) * 0.37).sin()).collect()
}

/// Each function is a generic parameter, so both are inlined into the loop as in the engine.
fn compare(c: &mut Criterion, name: &str, xs: &[f64], libm: impl Fn(f64) -> f64, own: impl Fn(f64) -> f64) {
    let mut g = c.benchmark_group(name);
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("libm", |b| b.iter(|| black_box(xs).iter().map(|&x| libm(x)).sum::<f64>()));
    g.bench_function("own", |b| b.iter(|| black_box(xs).iter().map(|&x| own(x)).sum::<f64>()));
    g.finish();
}

fn functions(c: &mut Criterion) {
    compare(c, "exp", &arguments(3.0, 0.0), f64::exp, math::exp);
    compare(c, "tanh", &arguments(0.9, 0.0), f64::tanh, math::tanh);
    compare(c, "tanh_saturated", &arguments(100.0, 130.0), f64::tanh, math::tanh);
    compare(c, "sin_cos", &arguments(3.0, 0.0), libm_sin_cos, own_sin_cos);
}

/// sin + cos, so that the pair is computed (libm's `sincos` on glibc, as in the old tick loop).
fn libm_sin_cos(x: f64) -> f64 {
    let (s, c) = x.sin_cos();
    s + c
}

fn own_sin_cos(x: f64) -> f64 {
    let (s, c) = math::sin_cos(x);
    s + c
}

criterion_group!(benches, functions);
criterion_main!(benches);

//! The minimum-torque benchmark on the default tuning problem's nominal scenario (PCC §4.2 sine
//! experiment: 10 s, DC motor, 1 kHz replay), 10 ms grid (1000 intervals), warm start from the
//! reference (ε-continuation, 4 stages). One sample = one whole SCP solve. Results go into
//! BENCHMARKS.md.
//!
//! Run: `cargo bench -p funnelbot-tuner --bench mintorque`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use funnelbot_mintorque::{MinTorqueSettings, minimum_torque};
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::TuneConfig;

fn bound(c: &mut Criterion) {
    let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
    let mut cfg = problem.paper.clone();
    problem.scenarios[0].deviation.apply(&mut cfg).unwrap();
    let settings = MinTorqueSettings { dt: 0.01, margin: problem.config.margin, ..MinTorqueSettings::default() };
    let b = minimum_torque(&cfg, None, &settings).unwrap();
    eprintln!(
        "bound: status {:?}, cost {:.6} N²·m²·s, rms {:.4} N·m, {} iterations ({} accepted), {:.2} s (QP solver {:.2} s), violation {:.2e}",
        b.status,
        b.cost,
        b.rms_torque,
        b.iterations.len(),
        b.accepted(),
        b.solve_seconds,
        b.qp_seconds,
        b.violation
    );
    let mut g = c.benchmark_group("bound_default_nominal");
    g.sample_size(10);
    g.bench_function("T10s_dt10ms", |bench| bench.iter(|| black_box(minimum_torque(&cfg, None, &settings).unwrap())));
    g.finish();
}

criterion_group!(benches, bound);
criterion_main!(benches);

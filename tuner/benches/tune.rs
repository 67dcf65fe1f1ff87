//! Throughput of the default tuning problem (PCC on §4.2, 8 training scenarios of 10 s at
//! 1 kHz): one CMA-ES generation's worth of candidates evaluated at 1 and 2 threads.
//! generations/s = 1 / time; rollouts/s = λ · scenarios / time. Results go into BENCHMARKS.md.
//!
//! Run: `cargo bench -p funnelbot-tuner --bench tune`

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::TuneConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

fn generation(c: &mut Criterion) {
    let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
    // A fixed population around the paper's gains (what the first generations look like).
    let x0 = problem.paper_point();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let lambda = 12;
    let population: Vec<Vec<f64>> =
        (0..lambda).map(|_| x0.iter().map(|x| (x + rng.random_range(-1.0..1.0)).clamp(0.0, 10.0)).collect()).collect();
    let rollouts = (lambda * problem.scenarios.len()) as u64;
    let mut g = c.benchmark_group("default_problem_generation");
    g.sample_size(10);
    g.throughput(Throughput::Elements(rollouts));
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        g.bench_function(format!("threads_{threads}"), |b| {
            b.iter(|| pool.install(|| black_box(population.par_iter().map(|x| problem.fitness(x)).collect::<Vec<_>>())))
        });
    }
    g.finish();
}

criterion_group!(benches, generation);
criterion_main!(benches);

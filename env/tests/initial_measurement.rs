//! The first measurement of a sampled rollout goes through the configured sensor like every
//! later one: `SampledSim::measure_initial` is the encoder's reading at t = 0 (quantised, noisy
//! when configured, deterministic per seed), it is the reading the first tick's controller uses,
//! and the stepping API's reset observation is built from it.
// Every claim here is bit-for-bit: the same reading, not a close one.
#![allow(clippy::float_cmp)]

use funnelbot_env::Deviation;
use funnelbot_env::sensor::Measurement;
use funnelbot_env::step::{ActionMode, OBS_DIM, RewardWeights, StepSpec, Stepper};
use funnelbot_env::{Layers, Resolved, SampledSim, Status};

/// A coarse encoder (0.01 rad per count) so the quantisation of the initial angle is visible;
/// the initial errors are not multiples of it.
const RESOLUTION: f64 = 0.01;

fn config(sensor: &str, seed: u64) -> Resolved {
    let mut l = Layers::preset("paper-exp-sine-pcc").unwrap();
    l.push_toml(sensor).unwrap();
    l.set("initial.error=[-0.0537, 0.0421]").unwrap();
    l.set("initial.velocity=[0.3, -0.2]").unwrap();
    l.set("sim.duration=0.2").unwrap();
    l.set(&format!("sim.seed={seed}")).unwrap();
    l.build().unwrap()
}

fn encoder(noise_std: f64) -> String {
    format!(
        "[sensor]\nkind = \"encoder\"\nresolution = {RESOLUTION}\nvelocity_cutoff_hz = 50.0\nnoise_std = {noise_std}\n"
    )
}

const EXACT: &str = "[sensor]\nkind = \"exact\"\n";

fn sim(cfg: &Resolved) -> SampledSim {
    SampledSim::new(cfg).unwrap()
}

#[test]
fn encoder_quantises_the_initial_angle() {
    let mut s = sim(&config(&encoder(0.0), 0));
    let (q, dq) = s.state();
    let m = s.measure_initial();
    for i in 0..2 {
        let counts = m.q[i] / RESOLUTION;
        assert!((counts - counts.round()).abs() < 1e-9, "joint {}: {} is not on the encoder grid", i + 1, m.q[i]);
        assert!((m.q[i] - q[i]).abs() <= 0.5 * RESOLUTION + 1e-12);
        assert!(m.q[i] != q[i], "joint {}: the reading equals the exact angle {}", i + 1, q[i]);
        assert_eq!(m.q[i].to_bits(), ((q[i] / RESOLUTION).round() * RESOLUTION).to_bits());
    }
    // The velocity filter starts at the true initial velocity (no previous sample to difference).
    assert_eq!(m.dq, dq);
}

#[test]
fn exact_sensor_reads_the_exact_initial_state() {
    let mut s = sim(&config(EXACT, 0));
    let (q, dq) = s.state();
    assert_eq!(s.measure_initial(), Measurement { q, dq });
}

#[test]
fn noisy_initial_reading_is_deterministic_per_seed() {
    let read = |seed: u64| sim(&config(&encoder(0.02), seed)).measure_initial();
    assert_eq!(read(7), read(7));
    assert_ne!(read(7).q, read(8).q);
}

#[test]
fn first_tick_uses_the_initial_reading_and_the_rollout_is_unchanged() {
    let cfg = config(&encoder(0.02), 3);
    let mut probed = sim(&cfg);
    let m = probed.measure_initial();
    assert_eq!(probed.measure_initial(), m, "a second call returns the same reading");
    assert_eq!(probed.tick([0.0; 2]), Status::Running);
    assert_eq!(probed.last_measurement(), Some(m));
    assert_eq!(probed.measure_initial(), m, "after a tick: the last tick's measurement");
    let mut plain = sim(&cfg);
    plain.tick([0.0; 2]);
    assert_eq!(plain.last_measurement(), Some(m));
    while probed.tick([0.0; 2]) == Status::Running {}
    while plain.tick([0.0; 2]) == Status::Running {}
    assert_eq!(probed.finish(), plain.finish());
}

fn stepper(sensor: &str) -> Stepper {
    let spec = StepSpec {
        mode: ActionMode::Residual,
        agent_period: 0.01,
        episode_duration: 0.2,
        torque_scale: [2.0; 2],
        c_bounds: None,
        k_bounds: None,
        weights: RewardWeights { track: 1.0, torque: 0.01, rate: 0.01, breach: 10.0 },
    };
    Stepper::new(&config(sensor, 0), spec).unwrap()
}

fn reset_obs(env: &mut Stepper) -> [f32; OBS_DIM] {
    let mut obs = [0.0f32; OBS_DIM];
    env.reset(&Deviation { seed: 5, ..Deviation::none() }, &mut obs).unwrap();
    obs
}

#[test]
fn reset_observation_is_the_sensor_reading() {
    let mut env = stepper(&encoder(0.0));
    let obs = reset_obs(&mut env);
    let mut s = sim(&env.episode_config(&Deviation { seed: 5, ..Deviation::none() }).unwrap());
    let m = s.measure_initial();
    // sin q_i and cos q_i of the quantised angles (entries 4-7).
    for i in 0..2 {
        assert_eq!(obs[4 + i], m.q[i].sin() as f32);
        assert_eq!(obs[6 + i], m.q[i].cos() as f32);
    }
    let exact = reset_obs(&mut stepper(EXACT));
    assert_ne!(obs[..2], exact[..2], "e/F must show the quantised angle, not the exact one");
}

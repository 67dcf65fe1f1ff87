//! The dense-time margin on whole rollouts: breaches that happen only between two ticks are
//! found (one driven by the reference, one by the plant), the bound needs the reference's own
//! fourth derivative to find the first, and on every preset the dense margin is never above the
//! sampled one. (Its soundness against a fine integration is tested in `env/src/dense/tests.rs`.)

use funnelbot_env::actuator::ActuatorConfig;
use funnelbot_env::arm::{ArmConfig, simulate_arm};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::disturbance::DisturbanceConfig;
use funnelbot_env::funnel::FunnelConfig;
use funnelbot_env::metrics::Metrics;
use funnelbot_env::plant::Plant;
use funnelbot_env::reference::ReferenceConfig;
use funnelbot_env::{Config, Mode, Resolved, presets, simulate};
use nalgebra::Vector2;

/// A frictionless 2-link arm hanging at rest (q = [π, 0]) under zero torque with an exact
/// sensor, open loop, sampled at 1 kHz with one RK4 step per tick, a funnel of constant width `rho`, and a constant reference at the rest
/// pose unless the test sets one.
fn hanging_arm(rho: f64) -> Config {
    let mut cfg = Config::preset("paper-sim-pcc-k5").unwrap().into_inner();
    cfg.plant.viscous_friction = [0.0; 2];
    cfg.plant.coulomb_friction = [0.0; 2];
    cfg.disturbance = DisturbanceConfig::default();
    cfg.actuator = ActuatorConfig::Ideal { torque_limit: [f64::INFINITY; 2] };
    let pi = std::f64::consts::PI;
    cfg.reference = ReferenceConfig::Sine { amplitude: [0.0; 2], omega: [1.0; 2], phase: [0.0; 2], offset: [pi, 0.0] };
    cfg.funnel = FunnelConfig::Symmetric { rho0: [rho; 2], rho_inf: [rho; 2], decay: [1.0; 2] };
    cfg.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples: vec![[0.0, 0.0, 0.0]] };
    cfg.initial.error = [0.0; 2];
    cfg.initial.velocity = [0.0; 2];
    cfg.sim.mode = Mode::Sampled;
    (cfg.sim.sample_period, cfg.sim.substeps) = (1e-3, 1);
    cfg.sim.log_period = 0.0;
    cfg.sim.stop_on_breach = false;
    cfg
}

fn run(cfg: Config) -> Metrics {
    simulate(&Resolved::new(cfg).unwrap()).unwrap().metrics
}

/// The reference q_d = π + A sin(ωt) with ω = π/T_s is back at π at every tick, while the arm
/// rests at π: the error −A sin(ωt) is 0 at the ticks and reaches A between them, past a funnel
/// of 0.9 A (true margin 1 − 1/0.9 = −0.111). The sampled margin sees nothing; the dense one
/// finds the breach in the first interval (the cubic through the ticks reaches πA/4, the
/// reference's remainder A ω⁴ T_s⁴/384 = π⁴A/384 takes the bound to −0.154). Without that
/// remainder the bound would be +0.128: the reference term cannot be left to the plant's stages.
#[test]
fn a_breach_driven_by_the_reference_between_every_pair_of_ticks_is_found() {
    let a = 0.01;
    let mut cfg = hanging_arm(0.9 * a);
    let period = cfg.sim.sample_period;
    let pi = std::f64::consts::PI;
    cfg.reference =
        ReferenceConfig::Sine { amplitude: [a, 0.0], omega: [pi / period, 1.0], phase: [0.0; 2], offset: [pi, 0.0] };
    cfg.sim.duration = 20.0 * period;
    let m = run(cfg);
    assert!(m.sampled_min_margin[0] > 0.99, "the ticks see |e| ≈ 0: {m:?}");
    let b = m.breach.expect("a breach between the ticks");
    assert!(b.between_samples && b.joint == 1, "{b:?}");
    assert!((b.t - period).abs() < 1e-12, "found at the end of the first interval: {b:?}");
    let true_margin = 1.0 - 1.0 / 0.9;
    assert!(m.min_margin[0] <= true_margin, "{} above the true {true_margin}", m.min_margin[0]);
    let expected = (0.9 - pi / 4.0 - pi.powi(4) / 384.0) / 0.9;
    assert!((m.min_margin[0] - expected).abs() < 1e-6, "{} vs {expected}", m.min_margin[0]);
    // The breach record reads as the margin: 1 − |error|/bound.
    assert!((1.0 - b.error.abs() / b.bound - m.min_margin[0]).abs() < 1e-12, "{b:?}");
    assert!(m.violation > 0.0);
}

/// The plant alone: a torque held over one tick, and an initial velocity that brings each joint
/// back to where it started at the next tick (q̇(0) = −q̈ T_s/2), so the error is a parabola from
/// 0 to 0 dipping by |q̈| T_s²/8 ≈ 1e-6 rad between the ticks, past a funnel of 5e-7 rad. The
/// interpolant is exact for a parabola, so the dense margin is the dip's.
#[test]
fn a_breach_driven_by_the_plant_between_two_ticks_is_found() {
    let rho = 5e-7;
    let mut cfg = hanging_arm(rho);
    let period = cfg.sim.sample_period;
    cfg.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples: vec![[0.0, 0.5, 0.0]] };
    let plant = Plant::actual(&cfg.plant);
    let q0 = Vector2::new(std::f64::consts::PI, 0.0);
    let ddq = plant.acceleration(q0, Vector2::zeros(), Vector2::new(0.5, 0.0));
    cfg.initial.velocity = [-0.5 * period * ddq[0], -0.5 * period * ddq[1]];
    cfg.sim.duration = period;
    let dips = [0, 1].map(|i| ddq[i].abs() * period * period / 8.0);
    assert!(dips.iter().all(|&d| d > 1.2 * rho), "the construction dips past the funnel: {dips:?}");
    let m = run(cfg);
    assert!(m.sampled_min_margin.iter().all(|&s| s > 0.0), "no breach at either tick: {m:?}");
    let b = m.breach.expect("a breach between the ticks");
    assert!(b.between_samples && b.joint == 1 && (b.t - period).abs() < 1e-12, "{b:?}");
    for i in 0..2 {
        let true_margin = 1.0 - dips[i] / rho;
        assert!(
            m.min_margin[i] <= true_margin + 1e-3,
            "joint {}: {} vs the dip's {true_margin}",
            i + 1,
            m.min_margin[i]
        );
        assert!(m.min_margin[i] >= true_margin - 0.05, "joint {}: {} far below {true_margin}", i + 1, m.min_margin[i]);
    }
}

/// On every preset (2-link and arm) the dense margin is at most the sampled one and the dense
/// ratio at least the sampled one, joint by joint; a PCC preset's runs, whose funnels the
/// controller keeps, stay inside in dense time too.
#[test]
fn on_every_preset_the_dense_margin_is_at_most_the_sampled_one() {
    for name in presets::names() {
        let cfg = Config::preset(name).unwrap().edit(|c| c.sim.duration = c.sim.duration.min(2.0)).unwrap();
        let m = simulate(&cfg).unwrap().metrics;
        for i in 0..2 {
            assert!(m.min_margin[i] <= m.sampled_min_margin[i], "{name} joint {}: {m:?}", i + 1);
            assert!(m.max_error_ratio[i] >= m.sampled_max_error_ratio[i], "{name} joint {}: {m:?}", i + 1);
            // The excursion between ticks is small against the funnel on the paper's runs.
            assert!(m.sampled_min_margin[i] - m.min_margin[i] < 0.05, "{name} joint {}: {m:?}", i + 1);
        }
        if name.contains("pcc") {
            assert!(m.breach.is_none(), "{name}: {:?}", m.breach);
        }
    }
    for name in funnelbot_env::arm::ARM_PRESET_NAMES {
        let mut cfg = ArmConfig::preset(name).unwrap();
        cfg.sim.duration = cfg.sim.duration.min(1.0);
        let m = simulate_arm(&cfg).unwrap().metrics;
        for i in 0..m.min_margin.len() {
            assert!(m.min_margin[i] <= m.sampled_min_margin[i], "{name} joint {}: {m:?}", i + 1);
            assert!(m.max_error_ratio[i] >= m.sampled_max_error_ratio[i], "{name} joint {}: {m:?}", i + 1);
        }
    }
}

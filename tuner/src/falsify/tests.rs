//! The falsifier's claims: the corner designs cover what they say, every counterexample
//! reproduces, the result does not depend on the thread count, a planted weakness is found and a
//! wide margin is not reported as one.

use std::collections::HashSet;

use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use funnelbot_env::{Config, Layers, Resolved, Uncertainty, simulate};

use super::*;
use crate::evaluator::Local;

/// The §4.2 sine experiment with the paper's PCC gains, `seconds` long.
fn paper_pcc(seconds: f64) -> Config {
    layers(seconds).build().unwrap().into_inner()
}

fn layers(seconds: f64) -> Layers {
    let mut l = Layers::preset("paper-exp-sine-pcc").unwrap();
    l.set(&format!("sim.duration={seconds}")).unwrap();
    l
}

/// A planted weakness: the same with a funnel (the spec's and so the PCC's own) that closes at
/// 2.6 /s instead of 1 /s, which a few corners of the default box breach within 2 s.
fn planted(seconds: f64) -> Config {
    let mut l = layers(seconds);
    l.set("funnel.decay=[2.6, 2.6]").unwrap();
    l.build().unwrap().into_inner()
}

fn small(budget: u64) -> FalsifySettings {
    FalsifySettings { budget, seed: 5, local_restarts: 2, ..FalsifySettings::default() }
}

fn run(config: &Config, box_: &Uncertainty, settings: &FalsifySettings) -> Falsification {
    falsify::<TwoLink>(config, box_, settings, &Local, &mut |_| {}).unwrap()
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
}

/// A box of only the payload, in [0, `hi`] kg (and the noise seed, always a dimension).
fn payload_box(hi: f64) -> Uncertainty {
    Uncertainty { payload: [0.0, hi], ..Uncertainty::none() }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn corner_enumeration_visits_every_corner_once(d in 0usize..=12) {
        let corners: Vec<Vec<bool>> = all_corners(d).collect();
        let distinct: HashSet<&Vec<bool>> = corners.iter().collect();
        prop_assert_eq!(corners.len(), 1 << d);
        prop_assert_eq!(distinct.len(), 1 << d);
        prop_assert!(corners.iter().all(|c| c.len() == d));
    }

    #[test]
    fn the_covering_design_shows_every_sign_pattern_of_every_three_dimensions(d in 3usize..=40) {
        let rows = covering_design(d);
        prop_assert!(rows.len() <= 4 * d, "{} rows for d = {d}", rows.len());
        for a in 0..d {
            for b in a + 1..d {
                for c in b + 1..d {
                    let seen: HashSet<[bool; 3]> = rows.iter().map(|r| [r[a], r[b], r[c]]).collect();
                    prop_assert_eq!(seen.len(), 8, "dimensions {}, {}, {}", a, b, c);
                }
            }
        }
    }

    #[test]
    fn a_partial_corner_plan_is_distinct_and_within_budget(d in 13usize..=20, budget in 1u64..400) {
        let dims: Vec<usize> = (0..d).collect();
        let plan = corners::plan(&dims, budget, 12, &mut ChaCha8Rng::seed_from_u64(1));
        let distinct: HashSet<&Vec<bool>> = plan.iter().collect();
        prop_assert_eq!(plan.len() as u64, budget);
        prop_assert_eq!(distinct.len(), plan.len());
    }
}

#[test]
fn every_corner_is_planned_when_the_budget_allows() {
    let dims: Vec<usize> = (0..11).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(corners::plan(&dims, 2100, 12, &mut rng).len(), 2048);
    // Too few for all: the design first, then random corners up to the budget.
    let plan = corners::plan(&dims, 100, 12, &mut rng);
    assert_eq!(plan.len(), 100);
    assert_eq!(plan[..32], covering_design(11)[..]);
}

#[test]
fn a_planted_weakness_is_found_and_every_counterexample_reproduces() {
    let config = planted(2.0);
    let box_ = Uncertainty::default();
    let f = run(&config, &box_, &small(60));
    assert_eq!(f.evaluations, f.methods.iter().map(|m| m.evaluations).sum::<u64>());
    assert!(f.evaluations <= 60);
    assert!(!f.counterexamples.is_empty(), "worst {:?}", f.worst.robustness);
    assert!(f.worst.score <= 0.0 && f.worst.kind.is_some());
    for e in &f.counterexamples {
        let cfg = counterexample_config(&config, e).unwrap();
        // Through the TOML `simulate --config` reads, too.
        let text = Resolved::new(cfg.clone()).map(|r| r.to_toml());
        match e.kind {
            Some(BreachKind::RejectedInitial) => assert!(text.is_err()),
            _ => {
                let again = simulate(&Resolved::new(cfg).unwrap()).unwrap().metrics;
                assert_eq!(again, e.metrics, "{:?}", e.u);
                let reloaded = simulate(&Config::from_toml(&text.unwrap()).unwrap()).unwrap().metrics;
                assert_eq!(reloaded, e.metrics, "{:?}", e.u);
            }
        }
    }
    let rho: Vec<f64> = f.counterexamples.iter().map(|e| e.robustness).collect();
    assert!(rho.windows(2).all(|w| w[0] <= w[1]), "worst first: {rho:?}");
    assert_eq!(f.worst, f.counterexamples[0]);
}

#[test]
fn a_wide_margin_is_not_reported() {
    let f = run(&paper_pcc(2.0), &payload_box(0.01), &small(24));
    assert!(f.counterexamples.is_empty(), "{:?}", f.counterexamples.first().map(|e| (&e.kind, e.robustness)));
    assert!(f.worst.robustness > 0.0);
}

#[test]
fn the_result_does_not_depend_on_the_thread_count() {
    let config = planted(1.5);
    let box_ = Uncertainty::default();
    let settings = small(64);
    let one = pool(1).install(|| run(&config, &box_, &settings));
    let two = pool(2).install(|| run(&config, &box_, &settings));
    assert_eq!(one, two);
}

#[test]
fn clean_runs_rank_above_counterexamples() {
    let f = run(&planted(2.0), &Uncertainty::default(), &small(60));
    let clean = f.evaluations - f.counterexamples.len() as u64;
    assert!(clean > 0, "most of the default box is clean for the planted weakness");
    for e in &f.counterexamples {
        assert!(e.score <= 0.0, "{:?} scores {}", e.kind, e.score);
    }
    assert!(f.worst.score.is_finite() && f.worst.robustness.is_finite());
}

#[test]
fn a_refused_initial_error_is_a_counterexample() {
    // A controller funnel narrower than the initial errors the box allows.
    let config = Config::preset("paper-exp-sine-pcc")
        .unwrap()
        .edit(|c| {
            c.sim.duration = 0.5;
            c.initial.error = [0.0; 2];
            if let funnelbot_env::controller::ControllerConfig::Pcc { funnel, .. } = &mut c.controller {
                *funnel = Some(funnelbot_env::funnel::FunnelConfig::Symmetric {
                    rho0: [0.02; 2],
                    rho_inf: [0.01; 2],
                    decay: [1.0; 2],
                });
            }
        })
        .unwrap()
        .into_inner();
    let box_ = Uncertainty { initial_error: 0.05, ..Uncertainty::none() };
    let f = run(&config, &box_, &small(16));
    let rejected = f.counterexamples.iter().find(|e| e.kind == Some(BreachKind::RejectedInitial)).unwrap();
    assert!(rejected.robustness <= 0.0 && rejected.score <= 0.0);
    assert_eq!(rejected.metrics, funnelbot_env::Metrics::default());
}

#[test]
fn bad_settings_name_their_field() {
    for (s, field) in [
        (FalsifySettings { budget: 0, ..FalsifySettings::default() }, "falsify.budget"),
        (FalsifySettings { random_share: 1.5, ..FalsifySettings::default() }, "falsify.random_share"),
        (FalsifySettings { local_sigma: 0.0, ..FalsifySettings::default() }, "falsify.local_sigma"),
        (FalsifySettings { local_restarts: 0, ..FalsifySettings::default() }, "falsify.local_restarts"),
        (FalsifySettings { corner_limit: 99, ..FalsifySettings::default() }, "falsify.corner_limit"),
    ] {
        match s.validate() {
            Err(TunerError::InvalidField { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    let over = FalsifySettings { random_share: 0.5, corner_share: 0.5, broad_share: 0.5, ..FalsifySettings::default() };
    assert!(over.validate().unwrap_err().to_string().contains("at most 1"));
    let text = toml::to_string(&FalsifySettings::default()).unwrap();
    assert_eq!(toml::from_str::<FalsifySettings>(&text).unwrap(), FalsifySettings::default());
    assert!(toml::from_str::<FalsifySettings>("budgett = 3").is_err());
}

/// The PUMA 560 preset, `seconds` long.
fn puma(seconds: f64) -> funnelbot_env::arm::ArmConfig {
    let mut cfg = funnelbot_env::arm::ArmConfig::preset("puma560-pcc").unwrap();
    cfg.sim.duration = seconds;
    cfg
}

fn run_arm(
    config: &funnelbot_env::arm::ArmConfig,
    box_: &Uncertainty,
    settings: &FalsifySettings,
) -> Falsification<funnelbot_env::arm::ArmDeviation, funnelbot_env::arm::ArmMetrics> {
    falsify::<AnyArm>(config, box_, settings, &Local, &mut |_| {}).unwrap()
}

#[test]
fn an_arm_box_has_one_dimension_per_joint_and_its_counterexamples_rerun() {
    // A planted weakness on the 6-joint arm: funnels that close at 8 /s to ρ∞ = 4 mrad (the
    // nominal arm stays inside; at 3 mrad it does not) under a heavy payload range.
    let mut config = puma(1.0);
    let funnelbot_env::arm::ArmFunnel::Symmetric { decay, rho_inf, .. } = &mut config.funnel else {
        panic!("a symmetric funnel")
    };
    decay.iter_mut().for_each(|a| *a = 8.0);
    rho_inf.iter_mut().for_each(|r| *r = 0.004);
    assert!(funnelbot_env::arm::simulate_arm(&config).unwrap().metrics.completed, "the nominal arm holds");
    let box_ = Uncertainty { payload: [0.0, 5.0], ..Uncertainty::default() };
    let f = run_arm(&config, &box_, &small(40));
    assert_eq!(f.dimensions.len(), 4 + 7 * 6, "{:?}", f.dimensions);
    assert!(f.dimensions.iter().any(|d| d == "mass_scale[6]"));
    assert!(!f.counterexamples.is_empty(), "worst {:?}", f.worst.robustness);
    for e in &f.counterexamples {
        let cfg = AnyArm::evaluation_config(&config, &e.deviation).unwrap();
        // Through the TOML `simulate --arm` reads, too.
        let text = toml::to_string(&cfg).unwrap();
        let reloaded = funnelbot_env::arm::ArmConfig::from_toml(&text).unwrap();
        match e.kind {
            Some(BreachKind::RejectedInitial) => assert!(funnelbot_env::arm::simulate_arm(&reloaded).is_err()),
            _ => assert_eq!(funnelbot_env::arm::simulate_arm(&reloaded).unwrap().metrics, e.metrics, "{:?}", e.u),
        }
    }
    assert_eq!(f.worst, f.counterexamples[0]);
}

#[test]
fn an_arm_falsification_does_not_depend_on_the_thread_count_and_a_wide_margin_is_clean() {
    let config = puma(0.5);
    let settings = small(24);
    let box_ = payload_box(0.01);
    let one = pool(1).install(|| run_arm(&config, &box_, &settings));
    let two = pool(2).install(|| run_arm(&config, &box_, &settings));
    assert_eq!(one, two);
    assert!(one.counterexamples.is_empty(), "{:?}", one.counterexamples.first().map(|e| (&e.kind, e.robustness)));
    assert!(one.worst.robustness > 0.0);
}

#[test]
fn a_joint_at_its_position_limit_is_a_counterexample() {
    // Joint 2's sine (0.7 ± 0.2 rad) against a stop at 0.85 rad: the box's larger amplitudes
    // reach it, the smaller ones do not.
    let mut config = puma(1.5);
    let mut chain = config.chain_config().unwrap();
    chain.links[1].limits = Some([-2.0, 0.85]);
    config.arm = None;
    config.chain = Some(chain);
    let box_ = Uncertainty { reference_amplitude_scale: [0.25, 1.0], ..Uncertainty::none() };
    let f = run_arm(&config, &box_, &small(24));
    let hit = f.counterexamples.iter().find(|e| e.kind == Some(BreachKind::JointLimit)).expect("a joint-limit hit");
    let limit = hit.metrics.joint_limit.unwrap();
    assert_eq!(limit.joint, 2);
    assert!(hit.score <= 0.0);
    assert!(f.evaluations > f.counterexamples.len() as u64, "the small amplitudes stay clear of the stop");
}

#[test]
fn the_certificates_draw_count_and_bound_are_the_scenario_bound() {
    let s = CertifySettings::default();
    assert_eq!(s.draws(), 2_764, "⌈ln(10⁶)/(5·10⁻³)⌉");
    assert_eq!(CertifySettings { epsilon: 1e-3, ..s }.draws(), 13_816, "⌈ln(10⁶)/10⁻³⌉");
    // No failure in N draws: p_u = 1 − δ^{1/N} ≤ ε.
    let p0 = clopper_pearson_upper(0, s.draws(), s.delta);
    assert!(p0 <= s.epsilon && p0 > 0.99 * s.epsilon, "{p0}");
    assert!((p0 - (1.0 - s.delta.powf(1.0 / s.draws() as f64))).abs() < 1e-15);
    // With k failures the bound is the p at which P(X ≤ k) = δ, X ~ Binomial(n, p): checked
    // against the binomial sum itself.
    for (k, n, delta) in [(1u64, 20u64, 0.05), (3, 50, 1e-3), (10, 200, 1e-6), (49, 50, 0.1)] {
        let p = clopper_pearson_upper(k, n, delta);
        let mut tail = 0.0;
        let mut term = (1.0 - p).powi(n as i32); // i = 0
        for i in 0..=k {
            if i > 0 {
                term *= (n - i + 1) as f64 / i as f64 * p / (1.0 - p);
            }
            tail += term;
        }
        assert!((tail - delta).abs() < 1e-9 * delta.max(1e-3), "k {k}, n {n}: P(X ≤ k) = {tail} at p {p}");
        assert!(p > k as f64 / n as f64, "the bound is above the observed rate");
    }
    assert!(clopper_pearson_upper(2, 100, 1e-3) < clopper_pearson_upper(3, 100, 1e-3));
    assert_eq!(clopper_pearson_upper(5, 5, 0.1).to_bits(), 1.0f64.to_bits(), "all failed: no bound");
    for (s, field) in [
        (CertifySettings { epsilon: 0.0, ..s }, "certify.epsilon"),
        (CertifySettings { delta: 1.0, ..s }, "certify.delta"),
        (CertifySettings { epsilon: 1e-12, ..s }, "certify.epsilon"),
    ] {
        match s.validate() {
            Err(TunerError::InvalidField { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn a_planted_weakness_is_not_certified_and_its_failures_reproduce() {
    // A funnel closing at 4 /s breaches in about a quarter of the default box within 1.5 s
    // (the 2.6 /s of `planted` breaches only near corners, which 139 draws miss: the
    // adversarial search is the tool for those).
    let mut l = layers(1.5);
    l.set("funnel.decay=[4, 4]").unwrap();
    let config = l.build().unwrap().into_inner();
    let settings = CertifySettings { epsilon: 0.05, delta: 1e-3, seed: 4 };
    let c = certify::<TwoLink>(&config, &Uncertainty::default(), &settings, &Local, &mut |_| {}).unwrap();
    assert_eq!(c.draws, 139);
    assert!(c.failures > 0 && !c.certified, "{}", c.statement());
    assert_eq!(c.failures as usize, c.counterexamples.len());
    assert!(c.breach_probability_bound > c.failures as f64 / c.draws as f64);
    assert_eq!(c.worst, c.counterexamples[0]);
    for e in c.counterexamples.iter().take(5) {
        if e.kind != Some(BreachKind::RejectedInitial) {
            let cfg = counterexample_config(&config, e).unwrap();
            assert_eq!(simulate(&Resolved::new(cfg).unwrap()).unwrap().metrics, e.metrics);
        }
    }
    let again = pool(1)
        .install(|| certify::<TwoLink>(&config, &Uncertainty::default(), &settings, &Local, &mut |_| {}).unwrap());
    assert_eq!(again, c, "the same draws at any thread count");
}

#[test]
fn a_wide_margin_is_certified_on_the_arm_too() {
    let settings = CertifySettings { epsilon: 0.2, delta: 0.01, seed: 1 };
    let c = certify::<AnyArm>(&puma(0.3), &payload_box(0.01), &settings, &Local, &mut |_| {}).unwrap();
    assert_eq!(c.draws, 24);
    assert!(c.certified && c.failures == 0, "{}", c.statement());
    assert!(c.statement().contains("certified at"));
}

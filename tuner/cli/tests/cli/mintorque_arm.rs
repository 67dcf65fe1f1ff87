//! The minimum-torque benchmark on any serial arm: on the 2-link chain it is the 2-link
//! benchmark (an independent check: the chain's recursive dynamics against the closed-form
//! model), on the PUMA 560 and the 5-axis Scorbot it is feasible, below the hand-chosen
//! controller, and its torques replayed open loop through the arm's own loop follow the plan
//! inside the funnel; bad input is refused by name, also by the CLI.

use crate::common::Scratch;

use std::process::Command;

use funnelbot_env::Resolved;
use funnelbot_env::arm::{ArmConfig, simulate_arm};
use funnelbot_mintorque::{MinTorque, MinTorqueError, MinTorqueSettings, minimum_torque};
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::TuneConfig;

fn settings(dt: f64) -> MinTorqueSettings {
    MinTorqueSettings { dt, ..MinTorqueSettings::default() }
}

/// An arm preset shortened to `duration`.
fn preset(name: &str, duration: f64) -> ArmConfig {
    let mut cfg = ArmConfig::preset(name).unwrap();
    cfg.sim.duration = duration;
    cfg
}

/// τ* replayed open loop through the arm's loop: the largest angle deviation from the plan at
/// the grid points, the replay's largest error ratio, and its ∫‖τ‖²dt of the torque at the
/// joints relative to the plan's (the plan counts the commanded torque, which the replay's
/// commanded-torque metric must give to rounding; with DC motors the joint torque drifts from it
/// within each period by B_e (q̇(t_s) − q̇(t))).
fn replay(cfg: &ArmConfig, b: &MinTorque) -> (f64, f64, f64) {
    let mut c = cfg.clone();
    c.sim.log_period = b.dt;
    let run = b.replay_arm(&c).unwrap();
    let m = &run.metrics;
    assert!(m.completed && m.breach.is_none() && m.joint_limit.is_none(), "{m:?}");
    let tr = run.trajectory.unwrap();
    assert_eq!(tr.len(), b.t.len());
    let mut worst = 0.0_f64;
    for k in 0..b.t.len() {
        assert!((tr.t[k] - b.t[k]).abs() < 1e-12);
        for i in 0..tr.n {
            worst = worst.max((tr.q[k * tr.n + i] - b.q[i][k]).abs());
        }
    }
    let ratio = m.max_error_ratio.iter().fold(0.0_f64, |a, r| a.max(*r));
    let commanded: f64 = m.rms_commanded_torque.iter().map(|r| r * r * m.duration).sum();
    assert!((commanded - b.cost).abs() < 1e-9 * b.cost, "commanded {commanded} vs planned {}", b.cost);
    (worst, ratio, (m.torque_sq_integral - b.cost).abs() / b.cost)
}

/// The tuner's default problem (2-link, DC motors, disturbance) as the 2-link benchmark and as
/// the arm benchmark on its chain: the same problem through two independent models (closed
/// form and RNEA/CRBA, which agree to ~1e-12), so the same local optimum to the solver's
/// tolerance, and the same per-joint shapes.
#[test]
fn the_arm_benchmark_on_the_2_link_chain_is_the_2_link_benchmark() {
    let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
    let mut cfg = problem.paper.clone();
    problem.scenarios[0].deviation.apply(&mut cfg).unwrap();
    cfg.sim.duration = 1.0;
    let two = minimum_torque(&cfg, None, &settings(0.02)).unwrap();
    let arm_cfg = ArmConfig::from_resolved(&Resolved::new(cfg).unwrap()).unwrap();
    let arm = minimum_torque(&arm_cfg, None, &settings(0.02)).unwrap();
    assert_eq!((arm.joints(), arm.t.len(), arm.tau[0].len()), (2, two.t.len(), two.tau[0].len()));
    let rel = (arm.cost - two.cost).abs() / two.cost;
    assert!(rel < 2e-3, "costs: arm {} vs 2-link {} ({rel:.2e} relative)", arm.cost, two.cost);
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..2 {
        for (a, b) in arm.tau[i].iter().zip(&two.tau[i]) {
            num += (a - b) * (a - b);
            den += b * b;
        }
    }
    assert!((num / den).sqrt() < 0.05, "τ* differ by {:.3e} (relative L2)", (num / den).sqrt());
    let (deviation, ratio, cost) = replay(&arm_cfg, &arm);
    assert!(
        deviation < 1e-4 && ratio < 0.99 && cost < 1e-3,
        "replay: {deviation:.2e} rad, ratio {ratio}, cost {cost:.2e}"
    );
}

/// The PUMA 560 (ideal actuators, gravity-loaded) and the 5-axis Scorbot (DC motors with their
/// voltage limit): converged inside the funnel with margin, below the preset's own PCC on the
/// same scenario, and reproduced by an open-loop replay through the arm's loop.
#[test]
fn the_6_and_5_joint_benchmarks_are_feasible_below_the_controller_and_replay() {
    for (name, joints) in [("puma560-pcc", 6), ("scorbot-er4u-5axis-pcc", 5)] {
        let cfg = preset(name, 0.5);
        let b = minimum_torque(&cfg, None, &settings(0.01)).unwrap();
        let tol = MinTorqueSettings::default().violation_tol;
        assert_eq!(b.joints(), joints, "{name}");
        assert!(b.violation <= tol && b.max_error_ratio <= 0.98 + tol, "{name}: {} {}", b.violation, b.max_error_ratio);
        let pcc = simulate_arm(&cfg).unwrap().metrics;
        assert!(pcc.completed && pcc.breach.is_none(), "{name}: {pcc:?}");
        assert!(b.cost < pcc.torque_sq_integral, "{name}: benchmark {} ≥ PCC {}", b.cost, pcc.torque_sq_integral);
        let (deviation, ratio, cost) = replay(&cfg, &b);
        assert!(deviation < 1e-4, "{name}: replay deviates by {deviation:.3e} rad");
        // Between the grid points (every 10 ticks) the replay's error may pass (1 − m) F a little.
        assert!(ratio < 0.99, "{name}: replay ratio {ratio}");
        // Ideal actuators apply the command; the Scorbot's back-EMF (510:1 arm gearing) adds 5.5 % here.
        let drift = if cfg.actuator == funnelbot_env::arm::ArmActuator::default() { 1e-9 } else { 0.1 };
        assert!(cost < drift, "{name}: replayed joint-torque cost off by {cost:.2e} relative");
    }
}

/// Bad arm input: a grid that does not fit, an initial error outside the funnel with margin, a
/// benchmark replayed on another arm; each refused with what is wrong.
#[test]
fn bad_arm_input_is_refused_by_name() {
    let cfg = preset("puma560-pcc", 0.5);
    match minimum_torque(&cfg, None, &settings(0.0015)) {
        Err(e @ MinTorqueError::InvalidField { .. }) => assert!(e.to_string().contains("benchmark.dt"), "{e}"),
        other => panic!("expected InvalidField, got {other:?}"),
    }
    let mut outside = cfg.clone();
    outside.initial.error = vec![0.0, 0.0, 0.0, 0.199, 0.0, 0.0];
    match minimum_torque(&outside, None, &settings(0.01)) {
        Err(MinTorqueError::Infeasible(m)) => assert!(m.contains("e4"), "{m}"),
        other => panic!("expected Infeasible, got {other:?}"),
    }
    let b = minimum_torque(&preset("scorbot-er4u-5axis-pcc", 0.1), None, &settings(0.01)).unwrap();
    let e = b.replay_arm(&cfg).expect_err("a 5-joint benchmark on a 6-joint arm");
    assert!(e.to_string().contains("5 joints"), "{e}");
    let e = b
        .replay_config(&funnelbot_env::Layers::preset("paper-exp-sine-pcc").unwrap().build().unwrap())
        .expect_err("a 5-joint benchmark as a 2-link torque table");
    assert!(e.to_string().contains("replay_arm"), "{e}");
}

/// `mintorque --arm-preset`: one JSON line with the joint count and the gap, a CSV per joint,
/// and exit 2 naming a bad `--set` on the arm.
#[test]
fn the_cli_solves_an_arm_preset() {
    let dir = Scratch::new("mintorque", "arm-cli");
    let bin = env!("CARGO_BIN_EXE_mintorque");
    let out = Command::new(bin)
        .args(["--arm-preset", "scorbot-er4u-5axis-pcc", "--set", "sim.duration=0.2", "--warm-start", "controller"])
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["joints"], 5, "{v}");
    assert!(v["gap"].as_f64().is_some_and(|g| g > 0.0), "{v}");
    let csv = std::fs::read_to_string(dir.join("tau_star.csv")).unwrap();
    assert_eq!(csv.lines().next(), Some("t,tau1,tau2,tau3,tau4,tau5"));
    assert_eq!(csv.lines().count(), 21, "a header and 20 intervals");
    // `--out` naming a file is a usage error (exit 2), not an I/O failure.
    let file = dir.join("tau_star.csv");
    let out = Command::new(bin).args(["--arm-preset", "puma560-pcc", "--out"]).arg(&file).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a directory"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bad = Command::new(bin).args(["--arm-preset", "puma560-pcc", "--set", "initial.error=[0.1]"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("initial.error"), "{stderr}");
}

/// Found by an attack: on the PUMA (torques of ~50 N·m) the 2-link arm's starting penalty μ = 10
/// let the merit trade the funnel for torque until the budget ran out; it now starts at the
/// arm's own torque scale and converges from the reference.
#[test]
fn a_heavy_arm_converges_from_the_reference() {
    let b = minimum_torque(&preset("puma560-pcc", 0.3), None, &settings(0.01)).unwrap();
    assert_eq!(b.status, funnelbot_mintorque::MinTorqueStatus::Converged, "{:?}", b.status);
    assert!(b.violation <= MinTorqueSettings::default().violation_tol, "{}", b.violation);
    assert!(b.iterations[0].penalty > 100.0, "μ₀ = {}", b.iterations[0].penalty);
}

/// Found by an attack: a plant whose friction is far stiffer than the presets' (a planar 3-link
/// arm with viscous friction 1e4 N·m·s/rad, where zero torque is feasible) was reported
/// `converged` after its first step, at 125 times its own controller's cost: the trust region
/// alone held the step back. Such a step is no longer convergence; and the torques' trust region,
/// the Scorbot's 50 N·m per radian, now scales with the plan's torque.
#[test]
fn a_step_the_trust_region_cut_short_is_not_convergence() {
    let link = "[[chain.links]]\ndh = { a = 0.2 }\nmass = 1.0\ncom = [-0.1, 0.0, 0.0]\n\
                inertia = [[0.002, 0.0, 0.0], [0.0, 0.004, 0.0], [0.0, 0.0, 0.004]]\n\
                viscous_friction = 10000.0\ngear_ratio = 100.0\nrotor_inertia = 0.0001\n";
    let text = format!(
        "[chain]\ngravity = [-9.81, 0.0, 0.0]\nreflect_rotor_inertia = true\n{link}{link}{link}\
         [controller]\nkind = \"pcc\"\nc = [5.0, 5.0, 5.0]\nk = [20.0, 20.0, 20.0]\n\
         adaptation = {{ gamma = 1.0, eta = 0.001, eta_sigma = 0.2, eta_sigma_prime = 0.1 }}\n\
         [funnel]\nkind = \"symmetric\"\nrho0 = [0.2, 0.2, 0.2]\nrho_inf = [0.02, 0.02, 0.02]\ndecay = [1.0, 1.0, 1.0]\n\
         [reference]\nkind = \"sine\"\namplitude = [0.2, 0.2, 0.2]\nomega = [2.0, 2.0, 2.0]\noffset = [0.3, 0.3, 0.3]\n\
         [initial]\nerror = [0.05, 0.05, 0.05]\n[sim]\nduration = 0.5\n"
    );
    let cfg = ArmConfig::from_toml(&text).unwrap();
    let pcc = simulate_arm(&cfg).unwrap().metrics;
    assert!(pcc.completed && pcc.breach.is_none(), "{pcc:?}");
    let b = minimum_torque(&cfg, None, &MinTorqueSettings { max_iterations: 24, ..settings(0.02) }).unwrap();
    let converged = b.status == funnelbot_mintorque::MinTorqueStatus::Converged;
    assert!(
        !converged || b.cost < pcc.torque_sq_integral,
        "{:?} at {} against the PCC's {} after {} iterations",
        b.status,
        b.cost,
        pcc.torque_sq_integral,
        b.iterations.len()
    );
    // And with the torque trust region at the plan's own scale (its RMS torque is ~2500 N·m),
    // it reaches the optimum, zero torque, within the budget.
    assert!(converged && b.cost < 1e-6 * pcc.torque_sq_integral, "{:?} at {}", b.status, b.cost);
}

/// Found by an attack: absurd chains are refused before any work, naming what is wrong (a
/// friction too stiff to integrate used to run for minutes; a mass of 1e300 kg was called
/// infeasible).
#[test]
fn absurd_chains_are_refused_by_name() {
    type Edit = fn(&mut funnelbot_env::chain::ChainConfig);
    let cases: [(&str, Edit, &str); 3] = [
        ("viscous friction 1e200", |c| c.links[0].viscous_friction = 1e200, "sim.substeps"),
        ("coulomb smoothing 1e-12", |c| c.coulomb_smoothing = 1e-12, "sim.substeps"),
        ("mass 1e300", |c| c.links.iter_mut().for_each(|l| l.mass = 1e300), "plant"),
    ];
    for (what, edit, field) in cases {
        let mut cfg = preset("puma560-pcc", 0.3);
        let mut chain = cfg.chain_config().unwrap();
        edit(&mut chain);
        (cfg.arm, cfg.chain) = (None, Some(chain));
        match minimum_torque(&cfg, None, &settings(0.01)) {
            Err(e @ MinTorqueError::InvalidField { .. }) => assert!(e.to_string().contains(field), "{what}: {e}"),
            Err(MinTorqueError::Config(e)) => {
                assert!(e.to_string().contains("mass") || e.to_string().contains("friction"), "{what}: {e}")
            }
            other => panic!("{what}: expected a refusal, got {other:?}"),
        }
    }
}

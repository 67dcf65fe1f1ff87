//! The minimum-torque benchmark (`funnelbot_tuner::bound`): the narrow-funnel limit, open-loop
//! replay, monotone SCP, infeasibility, bad input, the gap on the default problem, and the CLI.
//! Short horizons and coarse grids keep the file fast in debug builds; the 10 s problem is in
//! `benches/mintorque.rs`.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::process::Command;

use funnelbot_env::funnel::FunnelConfig;
use funnelbot_env::plant::Plant;
use funnelbot_env::reference::Reference;
use funnelbot_env::{Config, Resolved, simulate};
use funnelbot_mintorque::MinTorqueError;
use funnelbot_mintorque::{MinTorque, MinTorqueSettings, gap, minimum_torque};
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::TuneConfig;
use nalgebra::Vector2;

/// The tuner's default problem, nominal scenario, shortened to `duration`.
fn nominal(duration: f64) -> Config {
    let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
    let mut cfg = problem.paper.clone();
    problem.scenarios[0].deviation.apply(&mut cfg).unwrap();
    cfg.sim.duration = duration;
    cfg
}

fn settings(dt: f64, margin: f64) -> MinTorqueSettings {
    MinTorqueSettings { dt, margin, ..MinTorqueSettings::default() }
}

/// Inverse dynamics of the reference plus the known disturbance, at each interval's midpoint.
fn reference_torque(cfg: &Config, b: &MinTorque) -> [Vec<f64>; 2] {
    let plant = Plant::actual(&cfg.plant);
    let reference = Reference::new(&cfg.reference, cfg.plant.length);
    let dist = funnelbot_env::disturbance::Disturbance::new(&cfg.disturbance, cfg.sim.seed);
    let mut out = [Vec::new(), Vec::new()];
    for k in 0..b.tau[0].len() {
        let t = b.t[k] + 0.5 * b.dt;
        let r = reference.eval(t);
        let tau = plant.inverse_dynamics(
            Vector2::new(r[0].q, r[1].q),
            Vector2::new(r[0].dq, r[1].dq),
            Vector2::new(r[0].ddq, r[1].ddq),
        );
        let d = dist.eval(t);
        out[0].push(tau[0] + d[0]);
        out[1].push(tau[1] + d[1]);
    }
    out
}

fn relative_l2(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..2 {
        for (x, y) in a[i].iter().zip(&b[i]) {
            num += (x - y) * (x - y);
            den += y * y;
        }
    }
    (num / den).sqrt()
}

/// With a very narrow funnel (width w, starting on the reference at its velocity) the optimum is
/// forced onto the reference, so τ* tends to its inverse-dynamics torque as w → 0. (Starting at
/// rest would not do: with the angles pinned at the grid points, a velocity error is a mode of
/// the zero-order-hold sampling zero at z = −1 and would ring through the whole horizon.)
#[test]
fn narrow_funnel_tends_to_the_inverse_dynamics_torque() {
    let mut diffs = Vec::new();
    for w in [2e-3, 1e-5, 1e-7] {
        let mut cfg = nominal(1.0);
        cfg.funnel = FunnelConfig::Symmetric { rho0: [w; 2], rho_inf: [w; 2], decay: [1.0; 2] };
        cfg.initial.error = [0.0; 2];
        let r = Reference::new(&cfg.reference, cfg.plant.length).eval(0.0);
        cfg.initial.velocity = [r[0].dq, r[1].dq];
        let b = minimum_torque(&cfg, None, &settings(0.02, 0.0)).unwrap();
        let id = reference_torque(&cfg, &b);
        let id_cost: f64 = (0..id[0].len()).map(|k| b.dt * (id[0][k].powi(2) + id[1][k].powi(2))).sum();
        diffs.push((relative_l2(&b.tau, &id), b.cost / id_cost));
    }
    for pair in diffs.windows(2) {
        assert!(pair[1].0 < pair[0].0, "the torque gap must shrink with the funnel: {diffs:?}");
        assert!(pair[0].1 < pair[1].1 + 1e-3, "a wider funnel cannot cost (much) more: {diffs:?}");
    }
    let narrow = diffs[2];
    assert!(narrow.0 < 0.05, "w = 1e-7: ‖τ* − τ_ID‖/‖τ_ID‖ = {:.4} (expected < 5 %)", narrow.0);
    assert!((narrow.1 - 1.0).abs() < 0.01, "w = 1e-7: cost / ID cost = {:.4}", narrow.1);
}

/// τ* replayed open-loop through the env (the `open_loop` controller, 1 kHz, DC motor) follows
/// the planned states and stays inside the funnel. Every SCP iterate is a rollout of the env's
/// own sampled integrator, so the only difference is floating-point rounding, amplified by the
/// open-loop instability of the arm.
#[test]
fn open_loop_replay_reproduces_the_plan_inside_the_funnel() {
    let cfg = nominal(1.0);
    let b = minimum_torque(&cfg, None, &settings(0.02, 0.02)).unwrap();
    let tol = MinTorqueSettings::default().violation_tol;
    assert!(b.violation <= tol, "violation {:.3e}", b.violation);
    assert!(b.max_error_ratio <= 0.98 + tol, "plan outside the margin: {}", b.max_error_ratio);
    let mut replay = b.replay_config(&cfg).unwrap();
    replay.sim.log_period = b.dt;
    let run = simulate(&Resolved::new(replay).unwrap()).unwrap();
    let tr = run.trajectory.unwrap();
    assert_eq!(tr.len(), b.t.len());
    let mut worst = 0.0_f64;
    for k in 0..b.t.len() {
        assert!((tr.t[k] - b.t[k]).abs() < 1e-12);
        for i in 0..2 {
            worst = worst.max((tr.q[i][k] - b.q[i][k]).abs());
        }
    }
    assert!(worst < 1e-4, "replay deviates from the plan by {worst:.3e} rad");
    let m = &run.metrics;
    assert!(m.breach.is_none() && m.completed, "{m:?}");
    assert!(m.max_error_ratio.iter().all(|r| *r < 0.99), "replay error ratio {:?}", m.max_error_ratio);
    let rel = (m.torque_sq_integral - b.cost).abs() / b.cost;
    assert!(rel < 1e-3, "replayed ∫‖τ‖²dt {} vs planned {}", m.torque_sq_integral, b.cost);
}

/// Accepted SCP iterates decrease the true merit (within a continuation stage, for a fixed
/// penalty), and the reported cost is the last accepted iterate's.
#[test]
fn accepted_iterates_decrease_the_true_merit() {
    let cfg = nominal(2.0);
    let b = minimum_torque(&cfg, None, &settings(0.02, 0.02)).unwrap();
    let accepted: Vec<_> = b.iterations.iter().filter(|i| i.accepted).collect();
    assert!(accepted.len() >= 3, "{} accepted steps", accepted.len());
    for w in accepted.windows(2) {
        let same = |a: f64, b: f64| (a - b).abs() <= f64::EPSILON * a;
        if same(w[0].penalty, w[1].penalty) && same(w[0].smoothing, w[1].smoothing) {
            assert!(w[1].trial_merit < w[0].trial_merit, "merit rose: {} → {}", w[0].trial_merit, w[1].trial_merit);
        }
    }
    for i in &b.iterations {
        assert!(!i.accepted || i.trial_merit < i.merit);
    }
    let last = accepted.last().unwrap();
    assert!((last.trial_cost - b.cost).abs() <= 1e-12 * b.cost);
}

/// An initial error outside the funnel with margin is infeasible, reported as such.
#[test]
fn initial_error_outside_the_funnel_is_infeasible() {
    let mut cfg = nominal(1.0);
    cfg.initial.error = [-0.05, 0.199]; // inside F(0) = 0.2, outside (1 − 0.02) F(0) = 0.196
    match minimum_torque(&cfg, None, &settings(0.02, 0.02)) {
        Err(MinTorqueError::Infeasible(msg)) => assert!(msg.contains("e2"), "{msg}"),
        other => panic!("expected Infeasible, got {other:?}"),
    }
}

/// A 0.01 V supply (0.014 N·m at the joint) cannot hold the arm in the funnel: infeasible, never
/// a fake bound.
#[test]
fn limits_too_tight_are_infeasible() {
    let mut cfg = nominal(1.0);
    if let funnelbot_env::actuator::ActuatorConfig::DcMotor { voltage_limit, .. } = &mut cfg.actuator {
        *voltage_limit = 0.01;
    } else {
        panic!("the default problem drives DC motors");
    }
    let s = MinTorqueSettings { max_iterations: 200, ..settings(0.02, 0.02) };
    match minimum_torque(&cfg, None, &s) {
        Err(MinTorqueError::Infeasible(_)) => {}
        other => panic!("expected Infeasible, got {other:?}"),
    }
}

/// Malformed settings are usage errors naming the field.
#[test]
fn bad_settings_are_usage_errors() {
    let cfg = nominal(1.0);
    for (s, field) in [
        (settings(0.0015, 0.02), "dt"),
        (settings(0.03, 0.02), "dt"),
        (settings(0.02, 1.0), "margin"),
        (MinTorqueSettings { max_iterations: 0, ..settings(0.02, 0.02) }, "max_iterations"),
        (MinTorqueSettings { max_iterations: usize::MAX, ..settings(0.02, 0.02) }, "1..=10000"),
        (MinTorqueSettings { accept_ratio: 0.5, ..settings(0.02, 0.02) }, "accept_ratio"),
    ] {
        match minimum_torque(&cfg, None, &s) {
            Err(e @ MinTorqueError::InvalidField { .. }) => {
                assert!(e.to_string().contains(field), "{e}");
                assert_eq!(funnelbot_cli::benchmark::tuner_error(e).exit_code(), 2);
            }
            other => panic!("{field}: expected InvalidField, got {other:?}"),
        }
    }
    // A grid whose every rollout would take more than 10⁸ RK4 steps is refused before any work.
    let mut long = cfg.clone();
    long.sim.duration = 200.0;
    long.sim.substeps = 1000;
    let e = minimum_torque(&long, None, &settings(0.02, 0.02)).expect_err("too much work");
    assert!(e.to_string().contains("RK4 steps"), "{e}");
}

/// On the default problem's nominal scenario the benchmark lies below the paper's PCC gains,
/// warm-starting from that rollout gives a benchmark as well, and the gap is positive.
#[test]
fn bound_is_below_the_controller_on_the_default_problem() {
    let mut cfg = nominal(2.0);
    let b = minimum_torque(&cfg, None, &settings(0.02, 0.02)).unwrap();
    cfg.sim.log_period = cfg.sim.sample_period;
    let run = simulate(&Resolved::new(cfg.clone()).unwrap()).unwrap();
    let paper = run.metrics.torque_sq_integral;
    assert!(b.cost < paper, "bound {} ≥ paper PCC {paper}", b.cost);
    let g = gap(&b, paper);
    assert!(g > 0.0 && ((paper - b.cost) / b.cost - g).abs() < 1e-12);
    let warm = minimum_torque(&cfg, run.trajectory.as_ref(), &settings(0.02, 0.02)).unwrap();
    assert!(warm.cost < paper, "warm-started bound {} ≥ paper PCC {paper}", warm.cost);
}

/// The CLI prints one JSON line, writes a replayable torque table, and exits 2 on bad input.
#[test]
fn cli_prints_one_json_line_and_writes_files() {
    let dir = Scratch::new("mintorque", "cli");
    let bin = env!("CARGO_BIN_EXE_mintorque");
    let out = Command::new(bin)
        .args(["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=0.5", "--dt", "0.02", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in ["status", "cost", "iterations", "solve_seconds", "gap", "controller_cost"] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    let table = funnelbot_cli::io::read_torque_table(&dir.join("tau_star.csv")).unwrap();
    assert_eq!(table.len(), 25);
    for f in ["q_star.csv", "tau_star.png", "iterations.json"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let bad = Command::new(bin).args(["--preset", "paper-exp-sine-pcc", "--dt", "0.0015"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2), "{}", String::from_utf8_lossy(&bad.stderr));
    let infeasible = Command::new(bin)
        .args(["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=0.5", "--set", "initial.error=[0.0,0.199]"])
        .args(["--dt", "0.02"])
        .output()
        .unwrap();
    assert_eq!(infeasible.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&infeasible.stdout).contains("infeasible"));
}

/// A negative value is read as a value (not as a flag), and refused by name.
#[test]
fn a_negative_value_is_refused_by_name() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mintorque"))
        .args(["--preset", "paper-exp-sine-pcc", "--dt", "-0.01"])
        .output()
        .expect("run mintorque");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("dt") && stderr.contains("-0.01"), "{stderr}");
}

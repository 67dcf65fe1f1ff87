//! The `tune` binary end to end on a small problem (1 s runs, a few scenarios, a small budget):
//! kill-and-resume gives the same result, outputs are complete and reproducible, bad input is
//! exit code 2.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// One CMA-ES run: the counterexample rounds have their own tests (rounds_cli.rs).
fn small() -> String {
    common::small_problem(2, "[rounds]\nmax = 0\n")
}

fn dir(name: &str) -> Scratch {
    Scratch::new("tune", name)
}

fn tune(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tune")).args(args).output().expect("run tune")
}

fn write_config(d: &Path, text: &str) -> String {
    let p = d.join("tune.toml");
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

fn result(d: &Path) -> String {
    std::fs::read_to_string(d.join("result.json")).expect("result.json")
}

/// An interrupted run resumed from its checkpoint ends with exactly the result of an
/// uninterrupted run (result.json is deterministic: no timings in it), whatever the threads.
#[test]
fn interrupted_and_resumed_run_matches_uninterrupted_run() {
    let a = dir("a");
    let cfg = write_config(&a, &small());
    let out = tune(&["--config", &cfg, "--out", a.to_str().unwrap(), "--threads", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let reference = result(&a);
    for f in [
        "report.md",
        "tuned.toml",
        "convergence.png",
        "errors.png",
        "torques.png",
        "voltages.png",
        "benchmark.png",
        "checkpoint.json",
    ] {
        assert!(a.join(f).is_file(), "missing {f}");
    }
    // The minimum-torque benchmark: below the tuned controller, with the gap that says by how much.
    let r: serde_json::Value = serde_json::from_str(&reference).unwrap();
    let b = &r["benchmark"];
    assert!(r.get("bound").is_none(), "`bound`, the benchmark's old key, is gone from result.json");
    let (cost, tuned, gap) =
        (b["cost"].as_f64().unwrap(), b["tuned_cost"].as_f64().unwrap(), b["gap"].as_f64().unwrap());
    assert!(cost > 0.0 && cost < tuned, "benchmark {cost} vs tuned {tuned}");
    assert!((gap - (tuned - cost) / cost).abs() < 1e-12, "{b}");
    assert!(std::fs::read_to_string(a.join("report.md")).unwrap().contains("## Minimum-torque benchmark"));

    // Deterministic interruption after 3 generations, then resume with another thread count.
    let b = dir("b");
    let out = tune(&["--config", &cfg, "--out", b.to_str().unwrap(), "--stop-after-generations", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!b.join("result.json").exists(), "an interrupted run must not write a result");
    let out = tune(&["--resume", b.to_str().unwrap(), "--threads", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(result(&b), reference, "resumed result differs");

    // A real kill (SIGKILL) as soon as the first checkpoint is on disk.
    let c = dir("c");
    let mut child = Command::new(env!("CARGO_BIN_EXE_tune"))
        .args(["--config", &cfg, "--out", c.to_str().unwrap()])
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !c.join("checkpoint.json").exists() && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    let out = tune(&["--resume", c.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(result(&c), reference, "result after SIGKILL + resume differs");
}

/// `simulate --config DIR/tuned.toml` reproduces the tuned controller's nominal rollout.
#[test]
fn tuned_toml_reproduces_the_nominal_rollout() {
    let d = dir("tuned");
    let cfg = write_config(&d, &small());
    let out = tune(&["--config", &cfg, "--out", d.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(&result(&d)).unwrap();
    let nominal = &r["tuned"]["training"]["scenarios"][0];
    assert_eq!(nominal["scenario"], "nominal");
    // The certificate of the final gains ([certify] of the small problem: ε 0.2, δ 0.01).
    let c = &r["robustness"]["certificate"];
    assert_eq!(c["draws"], 24, "{c}");
    assert!(c["statement"].as_str().unwrap().starts_with("P(breach) ≤"), "{c}");
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(report.contains("Statistical certificate of the tuned gains"), "{report}");
    let sim = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--config", d.join("tuned.toml").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let m: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    for key in ["rms_torque", "peak_torque", "max_error_ratio", "min_margin", "tracking_rmse", "torque_sq_integral"] {
        assert_eq!(m[key], nominal["metrics"][key], "{key}");
    }
}

fn expect_input_error(args: &[&str], needle: &str) {
    let out = tune(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "args {args:?}: {err}");
    assert!(err.contains(needle), "args {args:?}: `{needle}` not in: {err}");
}

/// Bad input: an infeasible spec, inverted bounds, unknown keys, an unknown controller.
#[test]
fn bad_input_is_exit_code_2_with_a_clear_message() {
    let d = dir("bad");
    let cfg = write_config(&d, "set = [\"initial.error=[0.3, 0.05]\"]\n");
    expect_input_error(&["--config", &cfg, "--out", d.to_str().unwrap()], "initial error of joint 1 is 0.3 rad");
    let cfg = write_config(&d, "[[search.params]]\npath = \"controller.k[1]\"\nlo = 10.0\nhi = 1.0\n");
    expect_input_error(&["--config", &cfg], "[10, 1]: expected lo < hi");
    let cfg = write_config(&d, "[search]\nbudgett = 10\n");
    expect_input_error(&["--config", &cfg], "unknown field `budgett`");
    let cfg = write_config(&d, "[[search.params]]\npath = \"controller.nope[1]\"\nlo = 1.0\nhi = 2.0\n");
    expect_input_error(&["--config", &cfg], "controller.nope[1]");
    expect_input_error(&["--controller", "lqr"], "invalid value 'lqr'");
    expect_input_error(&["--threads", "0"], "invalid `--threads` = 0: expected 1..=1024");
    expect_input_error(&["--threads", "100000"], "invalid `--threads` = 100000");
}

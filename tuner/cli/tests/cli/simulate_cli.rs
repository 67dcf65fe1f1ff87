//! The `simulate` binary: one JSON line, the CSV columns, `--dump-config` round trip, the
//! open-loop torque table, and exit codes; the n-joint arm (`--arm`, `--arm-preset`): its
//! output directory, overrides and bad input.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::process::{Command, Output};

fn simulate(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_simulate")).args(args).output().expect("run simulate")
}

fn metrics(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert_eq!(text.lines().count(), 1, "exactly one line: {text}");
    serde_json::from_str(&text).unwrap()
}

/// One JSON line with the documented keys; the CSV has the documented columns in SI units.
#[test]
fn prints_one_json_line_and_writes_the_csv() {
    let d = Scratch::new("sim", "csv");
    let csv = d.join("traj.csv");
    let m = metrics(&simulate(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=0.5",
        "--out",
        csv.to_str().unwrap(),
    ]));
    for key in ["breach", "rms_torque", "peak_torque", "max_error_ratio", "min_margin", "tracking_rmse", "duration"] {
        assert!(m.get(key).is_some(), "missing {key}: {m}");
    }
    assert!(m["breach"].is_null());
    let text = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let mut expected = vec!["t".to_string()];
    for name in funnelbot_env::metrics::JOINT_COLUMNS {
        expected.extend([format!("{name}1"), format!("{name}2")]);
    }
    // The preset has a DC motor, so every column is logged, in the order of `JOINT_COLUMNS`.
    assert_eq!(header, expected);
    assert!(header.contains(&"bound_upper1") && header.contains(&"voltage2"));
    // 0.5 s at the preset's 1 ms logging period, both ends included.
    assert_eq!(text.lines().count(), 1 + 501);
}

/// A breach is reported as {t, joint, error, bound} and SMC keeps running after it.
#[test]
fn breach_record_has_time_and_joint() {
    let m = metrics(&simulate(&["--preset", "paper-sim-smc-k5", "--set", "sim.duration=3"]));
    let b = &m["breach"];
    assert!(b["t"].as_f64().unwrap() > 0.0);
    assert!(matches!(b["joint"].as_u64(), Some(1 | 2)));
    assert!(b["error"].as_f64().unwrap().abs() >= b["bound"].as_f64().unwrap());
    assert_eq!(m["duration"].as_f64(), Some(3.0));
}

/// `--dump-config` prints a complete config that reproduces the same rollout.
#[test]
fn dumped_config_reproduces_the_rollout() {
    let args = ["--preset", "paper-exp-asym-pcc", "--set", "sim.duration=1"];
    let direct = metrics(&simulate(&args));
    let dump = simulate(&[&args[..], &["--dump-config"]].concat());
    assert!(dump.status.success());
    let text = String::from_utf8(dump.stdout).unwrap();
    assert!(text.contains("centres_q"), "RBF centres are explicit");
    let d = Scratch::new("sim", "dump");
    let path = d.join("dumped.toml");
    std::fs::write(&path, text).unwrap();
    assert_eq!(metrics(&simulate(&["--config", path.to_str().unwrap()])), direct);
}

/// The open-loop controller replays a torque table (zero-order hold) from a CSV beside the config.
#[test]
fn open_loop_replays_a_torque_table() {
    let d = Scratch::new("sim", "open-loop");
    let table = d.join("torque.csv");
    std::fs::write(&table, "t,tau1,tau2\n0.0,1.0,-0.5\n0.25,0.0,0.0\n").unwrap();
    let cfg = d.join("open.toml");
    std::fs::write(
        &cfg,
        "extends = \"paper-sim-pcc-k5\"\n[sim]\nmode = \"sampled\"\nduration = 0.5\n[funnel]\nkind = \"symmetric\"\n\
         rho0 = [10.0, 10.0]\nrho_inf = [10.0, 10.0]\ndecay = [1.0, 1.0]\n[controller]\nkind = \"open_loop\"\n\
         torque_table = \"torque.csv\"\n",
    )
    .unwrap();
    let m = metrics(&simulate(&["--config", cfg.to_str().unwrap()]));
    // τ1 = 1 N·m for half the run, then 0: RMS = √(1² · 0.25 / 0.5).
    let rms1 = m["rms_torque"][0].as_f64().unwrap();
    assert!((rms1 - 0.5f64.sqrt()).abs() < 1e-9, "{rms1}");
    assert_eq!(m["peak_torque"][1].as_f64(), Some(0.5));
}

/// Bad input: exit code 2 and a message naming the field, the value and the range.
#[test]
fn bad_input_is_exit_code_2() {
    for (args, needle) in [
        (
            vec!["--preset", "paper-sim-pcc-k5", "--set", "funnel.decay=[0.0, 1.0]"],
            "`funnel.decay[1]` = 0: expected > 0",
        ),
        (vec!["--preset", "no-such-preset"], "unknown preset `no-such-preset`"),
        (vec!["--preset", "paper-sim-pcc-k5", "--set", "sim.durration=1"], "unknown field `durration`"),
        (vec![], "give a --preset NAME or a --config FILE"),
        (vec!["--config", "/nonexistent/x.toml"], "/nonexistent/x.toml"),
    ] {
        let out = simulate(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{needle}` not in {err}");
    }
}

fn arm_run(args: &[&str]) -> (serde_json::Value, String) {
    let out = simulate(args);
    let summary = String::from_utf8_lossy(&out.stderr).into_owned();
    (metrics(&out), summary)
}

/// The PUMA 560 preset under PCC tracks inside its funnel on all six joints; `--out DIR` writes
/// the metrics, a CSV with t and five per-joint signals for joints 1..6 logged every controller
/// period, a PNG and the resolved config, which `--arm` reruns to the same metrics.
#[test]
fn the_puma_preset_runs_and_writes_its_output_directory() {
    let d = Scratch::new("sim", "arm-out");
    let dir = d.join("puma");
    let args = ["--arm-preset", "puma560-pcc", "--set", "sim.duration=0.5", "--out", dir.to_str().unwrap()];
    let (m, summary) = arm_run(&args);
    assert!(m["completed"].as_bool().unwrap() && m["breach"].is_null(), "{m}");
    assert_eq!(m["rms_torque"].as_array().unwrap().len(), 6);
    assert!(summary.starts_with("pcc on 6 joints: completed 0.5 s"), "{summary}");
    assert_eq!(summary.lines().count(), 1, "{summary}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(written, m);
    let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut expected = vec!["t".to_string()];
    for name in ["q", "dq", "qd", "dqd", "e", "bound", "upper", "lower", "tau"] {
        expected.extend((1..=6).map(|j| format!("{name}{j}")));
    }
    assert_eq!(csv.lines().next().unwrap().split(',').collect::<Vec<_>>(), expected);
    // 0.5 s at the preset's 1 ms period, both ends included; every row complete.
    assert_eq!(csv.lines().count(), 1 + 501);
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == 1 + 9 * 6));
    assert!(std::fs::read(dir.join("trajectory.png")).unwrap().starts_with(b"\x89PNG"));
    assert!(!dir.join("lock").exists(), "the lock is released");
    let (again, _) = arm_run(&["--arm", dir.join("arm.toml").to_str().unwrap()]);
    assert_eq!(again, m, "arm.toml reruns the run");
}

/// A per-joint gain set by index changes that joint's loop and leaves the others' settings.
#[test]
fn a_set_override_of_one_joint_gain_changes_the_run() {
    let base = ["--arm-preset", "puma560-pcc", "--set", "sim.duration=0.3"];
    let (m0, _) = arm_run(&base);
    let (m1, _) = arm_run(&[&base[..], &["--set", "controller.k[2]=80"]].concat());
    let rms = |m: &serde_json::Value, j: usize| m["rms_torque"][j].as_f64().unwrap();
    assert!((rms(&m1, 1) - rms(&m0, 1)).abs() > 1e-6 * rms(&m0, 1), "{m0} vs {m1}");
    let dump = simulate(&[&base[..], &["--set", "controller.k[2]=80", "--dump-config"]].concat());
    let text = String::from_utf8(dump.stdout).unwrap();
    assert!(text.contains("k = [50.0, 80.0, 50.0, 50.0, 50.0, 50.0]"), "{text}");
}

/// Bad arm input: exit code 2, a message naming the field, the value and what is expected.
#[test]
fn bad_arm_input_is_exit_code_2_naming_the_field() {
    let d = Scratch::new("sim", "arm-bad");
    let urdf = d.join("arm.toml");
    std::fs::write(&urdf, "arm = \"puma560\"\n[chain]\nurdf = \"x.urdf\"\n").unwrap();
    let puma = ["--arm-preset", "puma560-pcc"];
    for (args, needles) in [
        (
            [&puma[..], &["--set", "controller.k=[1, 2, 3, 4, 5, 6, 7]"]].concat(),
            vec!["`controller.k`", "7 values", "expected 6"],
        ),
        ([&puma[..], &["--set", "controller.bogus=1"]].concat(), vec!["unknown field `bogus`", "controller.bogus"]),
        ([&puma[..], &["--set", "controller.k[7]=1"]].concat(), vec!["controller.k[7]", "1..=6"]),
        (vec!["--arm-preset", "no-such-arm"], vec!["unknown arm preset `no-such-arm`", "puma560-pcc"]),
        (vec!["--arm", "/nonexistent/arm.toml"], vec!["/nonexistent/arm.toml", "no such file"]),
        // A URDF file is not read from arm.toml (yet): the key is refused, naming the file and line.
        (vec!["--arm", urdf.to_str().unwrap()], vec!["arm.toml", "line 3", "unknown field `urdf`"]),
        ([&puma[..], &["--preset", "paper-sim-pcc-k5"]].concat(), vec!["cannot be used with"]),
    ] {
        let out = simulate(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        for needle in needles {
            assert!(err.contains(needle), "{args:?}: `{needle}` not in {err}");
        }
        assert!(!err.contains("panicked"), "{err}");
    }
}

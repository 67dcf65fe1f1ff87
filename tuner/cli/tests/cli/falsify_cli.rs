//! The `falsify` binary: exit code 3 and reproducible counterexample configs on a planted
//! weakness, 0 on a wide margin, 2 on bad input.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::path::Path;
use std::process::{Command, Output};

fn falsify(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_falsify")).args(args).output().expect("run falsify")
}

fn dir(name: &str) -> Scratch {
    Scratch::new("falsify", name)
}

fn code(out: &Output) -> Option<i32> {
    out.status.code()
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A planted weakness (the paper's gains with a funnel that closes at 2.6 /s instead of 1 /s,
/// which a few corners of the default box breach within 2 s): exit 3, and the first saved counterexample
/// reproduces its metrics under `simulate --config`, bit for bit.
#[test]
fn a_counterexample_exits_3_and_reproduces() {
    let out_dir = dir("planted");
    let out = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=2",
        "--set",
        "funnel.decay=[2.6, 2.6]",
        "--budget",
        "40",
        "--threads",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), Some(3), "{}", text(&out));
    let report = json(&out_dir.join("falsify.json"));
    assert!(report["evaluations"].as_u64().unwrap() <= 40);
    assert!(report["counterexample_count"].as_u64().unwrap() >= 1);
    let first = &report["counterexamples"][0];
    assert!(first["kind"].is_string(), "{first}");
    assert!(out_dir.join("falsify.md").is_file());
    let saved = out_dir.join("counterexamples/001.toml");
    let sim = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--config", saved.to_str().unwrap()])
        .output()
        .expect("run simulate");
    if first["kind"] == "rejected_initial" {
        assert_eq!(code(&sim), Some(2), "{}", text(&sim));
    } else {
        assert!(sim.status.success(), "{}", text(&sim));
        let metrics: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
        assert_eq!(metrics, first["metrics"]);
        assert!(out_dir.join("worst.png").is_file());
    }
}

/// A box too small to matter: nothing found, exit 0.
#[test]
fn a_wide_margin_exits_0() {
    let out_dir = dir("wide");
    let box_file = out_dir.join("box.toml");
    std::fs::write(
        &box_file,
        "payload = [0.0, 0.01]\nfriction_scale = [1.0, 1.0]\nmass_scale = [1.0, 1.0]\ninertia_scale = [1.0, 1.0]\n\
         disturbance_scale = [1.0, 1.0]\ninitial_error = 0.0\nencoder_resolution = 0.0\nencoder_noise = [0.0, 0.0]\n",
    )
    .unwrap();
    let out = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=2",
        "--uncertainty",
        box_file.to_str().unwrap(),
        "--budget",
        "12",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), Some(0), "{}", text(&out));
    let report = json(&out_dir.join("falsify.json"));
    assert_eq!(report["counterexample_count"].as_u64(), Some(0));
    assert!(report["worst_robustness"].as_f64().unwrap() > 0.0);
    assert!(!out_dir.join("counterexamples/001.toml").exists());
}

/// Bad input exits 2 and names what is wrong.
#[test]
fn bad_input_exits_2() {
    let out_dir = dir("bad");
    let base = ["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=0.2", "--out", out_dir.to_str().unwrap()];
    let zero = falsify(&[&base[..], &["--budget", "0"]].concat());
    assert_eq!(code(&zero), Some(2), "{}", text(&zero));
    assert!(text(&zero).contains("falsify.budget"), "{}", text(&zero));

    let box_file = out_dir.join("box.toml");
    std::fs::write(&box_file, "count = 3\n").unwrap();
    let unknown = falsify(&[&base[..], &["--uncertainty", box_file.to_str().unwrap()]].concat());
    assert_eq!(code(&unknown), Some(2), "{}", text(&unknown));
    assert!(text(&unknown).contains("count"), "{}", text(&unknown));

    std::fs::write(&box_file, "friction_scale = [2.0, 1.0]\n").unwrap();
    let reversed = falsify(&[&base[..], &["--uncertainty", box_file.to_str().unwrap()]].concat());
    assert_eq!(code(&reversed), Some(2), "{}", text(&reversed));
    assert!(text(&reversed).contains("uncertainty.friction_scale"), "{}", text(&reversed));

    let preset = falsify(&["--preset", "no-such-preset", "--budget", "3"]);
    assert_eq!(code(&preset), Some(2), "{}", text(&preset));
}

/// Nothing of the user's in the output directory is removed or replaced: a config of theirs in
/// `counterexamples/` survives a run; a file there with one of falsify's own names that no earlier
/// run wrote, and a `counterexamples` that is a symbolic link, are refused before the search.
#[test]
fn the_users_files_in_the_output_directory_are_never_deleted() {
    let out_dir = dir("users-files");
    let cx = out_dir.join("counterexamples");
    std::fs::create_dir_all(&cx).unwrap();
    std::fs::write(cx.join("my-case.toml"), "# mine\n").unwrap();
    let args = |out: &Path| {
        let o = out.to_str().unwrap().to_string();
        vec![
            "--preset".to_string(),
            "paper-exp-sine-pcc".into(),
            "--set".into(),
            "sim.duration=2".into(),
            "--set".into(),
            "funnel.decay=[2.6, 2.6]".into(),
            "--budget".into(),
            "20".into(),
            "--out".into(),
            o,
        ]
    };
    let run = |out: &Path| {
        let a = args(out);
        falsify(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let first = run(&out_dir);
    assert!(matches!(code(&first), Some(0 | 3)), "{}", text(&first));
    assert_eq!(std::fs::read_to_string(cx.join("my-case.toml")).unwrap(), "# mine\n");
    // A second run replaces only the first run's own files.
    let second = run(&out_dir);
    assert!(matches!(code(&second), Some(0 | 3)), "{}", text(&second));
    assert_eq!(std::fs::read_to_string(cx.join("my-case.toml")).unwrap(), "# mine\n");

    let taken = dir("users-001");
    std::fs::create_dir_all(taken.join("counterexamples")).unwrap();
    std::fs::write(taken.join("counterexamples/001.toml"), "# mine too\n").unwrap();
    let refused = run(&taken);
    assert_eq!(code(&refused), Some(2), "{}", text(&refused));
    assert!(text(&refused).contains("not a file of an earlier `falsify` run"), "{}", text(&refused));
    assert_eq!(std::fs::read_to_string(taken.join("counterexamples/001.toml")).unwrap(), "# mine too\n");
    assert!(!taken.join("falsify.json").exists(), "refused before the search");

    #[cfg(unix)]
    {
        let linked = dir("users-link");
        let elsewhere = dir("users-elsewhere");
        std::fs::create_dir_all(&linked).unwrap();
        std::fs::write(elsewhere.join("keep.toml"), "# keep\n").unwrap();
        std::os::unix::fs::symlink(&*elsewhere, linked.join("counterexamples")).unwrap();
        let refused = run(&linked);
        assert_eq!(code(&refused), Some(2), "{}", text(&refused));
        assert!(text(&refused).contains("is not a directory"), "{}", text(&refused));
        assert_eq!(std::fs::read_to_string(elsewhere.join("keep.toml")).unwrap(), "# keep\n");
    }
}

/// The smallest budget runs one simulation (every method's share of a budget of 1 rounds down to
/// nothing; it used to be refused as "budget = 0").
#[test]
fn a_budget_of_one_runs_one_simulation() {
    let out_dir = dir("budget-1");
    let out = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=1",
        "--budget",
        "1",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(matches!(code(&out), Some(0 | 3)), "{}", text(&out));
    assert_eq!(json(&out_dir.join("falsify.json"))["evaluations"], 1);
}

/// A negative number is read as a value and refused naming its flag (clap used to call it an
/// unexpected argument `-1`), by every command that takes a number.
#[test]
fn a_negative_number_is_refused_naming_its_flag() {
    for (bin, args) in [
        (env!("CARGO_BIN_EXE_falsify"), ["--preset", "paper-exp-sine-pcc", "--seed", "-1"]),
        (env!("CARGO_BIN_EXE_tune"), ["--seed", "1", "--budget", "-1"]),
        (env!("CARGO_BIN_EXE_mintorque"), ["--preset", "paper-exp-sine-pcc", "--max-iterations", "-1"]),
    ] {
        let flag = args[2];
        let out = Command::new(bin).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin} {flag}: {err}");
        assert!(err.contains(&format!("invalid value '-1' for '{flag}")), "{bin} {flag}: {err}");
    }
}

/// An uncertainty box whose ranges have too many elements is refused naming the key (the extra
/// elements used to be dropped without a word).
#[test]
fn an_uncertainty_range_of_three_numbers_is_refused() {
    let d = dir("u3");
    let u = d.join("u.toml");
    std::fs::write(&u, "payload = [0.0, 1.0, 2.0]\n").unwrap();
    let out = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--uncertainty",
        u.to_str().unwrap(),
        "--out",
        d.join("o").to_str().unwrap(),
    ]);
    assert_eq!(code(&out), Some(2), "{}", text(&out));
    assert!(text(&out).contains("invalid length 3"), "{}", text(&out));
}

/// Any serial arm: the PUMA 560 with a planted fast funnel (8 /s to 4 mrad) under a heavy
/// payload range; exit 3, a box of one dimension per joint, and the first counterexample config reruns
/// under `simulate --arm` to the same metrics, bit for bit; the plot has one panel per joint.
#[test]
fn an_arm_counterexample_exits_3_and_reruns_under_simulate_arm() {
    let out_dir = dir("arm");
    let box_file = out_dir.join("box.toml");
    std::fs::create_dir_all(&*out_dir).unwrap();
    std::fs::write(&box_file, "payload = [0.0, 5.0]\n").unwrap();
    let out = falsify(&[
        "--arm-preset",
        "puma560-pcc",
        "--set",
        "sim.duration=1",
        "--set",
        "funnel.decay=[8, 8, 8, 8, 8, 8]",
        "--set",
        "funnel.rho_inf=[0.004, 0.004, 0.004, 0.004, 0.004, 0.004]",
        "--uncertainty",
        box_file.to_str().unwrap(),
        "--budget",
        "30",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), Some(3), "{}", text(&out));
    let report = json(&out_dir.join("falsify.json"));
    let dims = report["dimensions"].as_array().unwrap();
    assert_eq!(dims.len(), 4 + 7 * 6, "{dims:?}");
    let first = &report["counterexamples"][0];
    assert_eq!(first["deviation"]["mass_scale"].as_array().unwrap().len(), 6, "{first}");
    let saved = out_dir.join("counterexamples/001.toml");
    let sim = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--arm", saved.to_str().unwrap()])
        .output()
        .expect("run simulate");
    assert!(sim.status.success(), "{}", text(&sim));
    let metrics: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    assert_eq!(metrics, first["metrics"]);
    assert!(out_dir.join("worst.png").is_file());
    let md = std::fs::read_to_string(out_dir.join("falsify.md")).unwrap();
    assert!(md.contains("simulate --arm counterexamples/001.toml"), "{md}");
}

/// A bad arm input is refused before any work, naming what is wrong.
#[test]
fn a_bad_arm_input_exits_2_naming_it() {
    let out_dir = dir("arm-bad");
    for (args, needle) in [
        (vec!["--arm-preset", "no-such-arm"], "no-such-arm"),
        (vec!["--arm-preset", "puma560-pcc", "--set", "controller.k=[1, 2]"], "controller.k"),
        (vec!["--arm-preset", "puma560-pcc", "--preset", "paper-exp-sine-pcc"], "--preset"),
    ] {
        let mut all = args.clone();
        all.extend(["--budget", "4", "--out", out_dir.to_str().unwrap()]);
        let out = falsify(&all);
        assert_eq!(code(&out), Some(2), "{args:?}: {}", text(&out));
        assert!(text(&out).contains(needle), "{args:?}: {}", text(&out));
    }
    assert!(!out_dir.join("falsify.json").exists(), "nothing written");
}

/// `--certify`: a funnel closing at 4 /s breaches in part of the default box, so the draws find
/// failures: exit 3, the certificate's N and k, and its first failure reruns bit for bit.
#[test]
fn a_certificate_with_failures_exits_3_and_its_failures_rerun() {
    let out_dir = dir("certify");
    let out = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=1.5",
        "--set",
        "funnel.decay=[4, 4]",
        "--certify",
        "--epsilon",
        "0.05",
        "--delta",
        "1e-3",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), Some(3), "{}", text(&out));
    assert!(text(&out).contains("not certified"), "{}", text(&out));
    let c = json(&out_dir.join("certificate.json"));
    assert_eq!(c["draws"], 139);
    let k = c["failures"].as_u64().unwrap();
    assert!(k > 0 && !c["certified"].as_bool().unwrap());
    assert!(c["breach_probability_bound"].as_f64().unwrap() > k as f64 / 139.0);
    assert!(!out_dir.join("falsify.json").exists(), "the certificate writes its own files only");
    let first = &c["counterexamples"][0];
    let saved = out_dir.join("certificate-failures/001.toml");
    let sim = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--config", saved.to_str().unwrap()])
        .output()
        .expect("run simulate");
    assert!(sim.status.success(), "{}", text(&sim));
    let metrics: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    assert_eq!(metrics, first["metrics"]);
    let md = std::fs::read_to_string(out_dir.join("certificate.md")).unwrap();
    assert!(md.contains("Clopper–Pearson") && md.contains("not a proof"), "{md}");
}

/// A wide margin certifies (exit 0); bad ε, δ and a lone `--epsilon` are bad input (exit 2).
#[test]
fn a_clean_certificate_exits_0_and_bad_settings_exit_2() {
    let out_dir = dir("certify-clean");
    let box_file = out_dir.join("box.toml");
    std::fs::create_dir_all(&*out_dir).unwrap();
    std::fs::write(&box_file, "payload = [0.0, 0.01]\nfriction_scale = [1.0, 1.0]\nmass_scale = [1.0, 1.0]\ninertia_scale = [1.0, 1.0]\ndisturbance_scale = [1.0, 1.0]\ninitial_error = 0.0\nencoder_resolution = 0.0\nreference_amplitude_scale = [1.0, 1.0]\nreference_offset = [0.0, 0.0]\nreference_frequency_scale = [1.0, 1.0]\n").unwrap();
    let base = ["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=1"];
    let mut args = base.to_vec();
    let out = out_dir.to_str().unwrap();
    let boxed = box_file.to_str().unwrap();
    args.extend(["--uncertainty", boxed, "--certify", "--epsilon", "0.3", "--delta", "0.01", "--out", out]);
    let run = falsify(&args);
    assert_eq!(code(&run), Some(0), "{}", text(&run));
    assert_eq!(json(&out_dir.join("certificate.json"))["certified"], true);
    for (extra, needle) in [
        (vec!["--certify", "--epsilon", "0"], "certify.epsilon"),
        (vec!["--certify", "--delta", "1.5"], "certify.delta"),
        (vec!["--epsilon", "0.1"], "--certify"),
        (vec!["--certify", "--budget", "10"], "--budget"),
    ] {
        let mut args = base.to_vec();
        args.extend(extra.iter().copied());
        args.extend(["--out", out]);
        let run = falsify(&args);
        assert_eq!(code(&run), Some(2), "{extra:?}: {}", text(&run));
        assert!(text(&run).contains(needle), "{extra:?}: {}", text(&run));
    }
}

/// `--envelope` on a planted weakness (the funnel closing at 2.6 /s): the payload alone never
/// breaches up to the widest widening, the reference amplitude and the whole box do; exit 0
/// (the stated box is clean), the table and the picture are written, and the first
/// counterexample past each edge reruns under `simulate --config` bit for bit.
#[test]
fn the_envelope_finds_each_edge_and_its_counterexamples_rerun() {
    let out_dir = dir("envelope");
    std::fs::create_dir_all(&*out_dir).unwrap();
    let box_file = out_dir.join("box.toml");
    std::fs::write(
        &box_file,
        "payload = [0.0, 0.1]\nfriction_scale = [1.0, 1.0]\nmass_scale = [1.0, 1.0]\ninertia_scale = [1.0, 1.0]\n\
         disturbance_scale = [1.0, 1.0]\ninitial_error = 0.0\nencoder_resolution = 0.0\nencoder_noise = [0.0, 0.0]\n\
         reference_amplitude_scale = [0.9, 1.1]\nreference_offset = [0.0, 0.0]\nreference_frequency_scale = [1.0, 1.0]\n",
    )
    .unwrap();
    let out = out_dir.join("out");
    let run = falsify(&[
        "--preset",
        "paper-exp-sine-pcc",
        "--set",
        "sim.duration=1.5",
        "--set",
        "funnel.decay=[2.6, 2.6]",
        "--uncertainty",
        box_file.to_str().unwrap(),
        "--envelope",
        "--budget",
        "12",
        "--directions",
        "payload,reference_amplitude_scale,whole",
        "--max-widening",
        "20",
        "--smallest-widening",
        "0.5",
        "--bisections",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code(&run), Some(0), "{}", text(&run));
    let e = json(&out.join("envelope.json"));
    let edges = e["edges"].as_array().unwrap();
    assert_eq!(edges.len(), 3);
    assert_eq!((edges[0]["direction"].as_str(), edges[0]["clean"].as_f64()), (Some("payload"), Some(20.0)));
    assert!(edges[0]["breached"].is_null() && edges[0]["first_counterexample"].is_null());
    for edge in &edges[1..] {
        let (clean, breached) = (edge["clean"].as_f64().unwrap(), edge["breached"].as_f64().unwrap());
        // Bracketed by a doubling, then two bisections: to a quarter of the bracket.
        assert!(0.0 < clean && clean < breached && breached - clean <= breached / 4.0 + 1e-12, "{edge}");
        let widened = edge["breached_box"]["reference_amplitude_scale"][1].as_f64().unwrap();
        assert!((widened - 1.1 * (1.0 + breached)).abs() < 1e-12, "{edge}");
    }
    let files = e["counterexample_files"].as_array().unwrap();
    assert_eq!(files.len(), 2);
    for (edge, file) in edges[1..].iter().zip(files) {
        let sim = Command::new(env!("CARGO_BIN_EXE_simulate"))
            .args(["--config", out.join(file.as_str().unwrap()).to_str().unwrap()])
            .output()
            .expect("run simulate");
        assert!(sim.status.success(), "{}", text(&sim));
        let metrics: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
        assert_eq!(metrics, edge["first_counterexample"]["metrics"]);
    }
    let md = std::fs::read_to_string(out.join("envelope.md")).unwrap();
    assert!(md.contains("| reference_amplitude_scale | ×[0.9, 1.1] |") && md.contains("not a proof"), "{md}");
    assert!(out.join("envelope.png").is_file() && !out.join("falsify.json").exists());
}

/// The stated box itself breaching is exit 3 ("no widening is clean"); bad envelope settings
/// are bad input (exit 2), each named.
#[test]
fn an_envelope_of_a_breaching_box_exits_3_and_bad_settings_exit_2() {
    let out_dir = dir("envelope-bad");
    let out = out_dir.to_str().unwrap();
    let base = ["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=2", "--set", "funnel.decay=[2.6, 2.6]"];
    let mut args = base.to_vec();
    args.extend(["--envelope", "--budget", "40", "--threads", "2", "--directions", "payload", "--out", out]);
    let run = falsify(&args);
    assert_eq!(code(&run), Some(3), "{}", text(&run));
    assert!(text(&run).contains("the stated box breaches"), "{}", text(&run));
    let e = json(&out_dir.join("envelope.json"));
    assert!(e["edges"][0]["clean"].is_null() && e["edges"][0]["breached"] == 0.0, "{e}");
    for (extra, needle) in [
        (vec!["--envelope", "--directions", "payload,bogus"], "bogus"),
        (vec!["--envelope", "--max-widening", "0"], "envelope.max_widening"),
        (vec!["--envelope", "--smallest-widening", "5", "--max-widening", "2"], "envelope.smallest_widening"),
        (vec!["--envelope", "--bisections", "21"], "envelope.bisections"),
        (vec!["--bisections", "2"], "--envelope"),
        (vec!["--envelope", "--certify"], "--certify"),
        (vec!["--envelope", "--epsilon", "0.1"], "--epsilon"),
        (vec!["--envelope", "--directions", "payload,payload"], "envelope.directions[2]"),
        (vec!["--envelope", "--smallest-widening", "1e-300"], "2^20"),
    ] {
        let mut args = base.to_vec();
        args.extend(extra.iter().copied());
        args.extend(["--out", out]);
        let run = falsify(&args);
        assert_eq!(code(&run), Some(2), "{extra:?}: {}", text(&run));
        assert!(text(&run).contains(needle), "{extra:?}: {}", text(&run));
    }
}

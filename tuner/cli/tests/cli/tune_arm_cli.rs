//! `tune` on an n-joint arm base (the 5-axis Scorbot preset), end to end on a small problem:
//! counterexample rounds whose counterexamples are n-joint points, the outputs (result.json with
//! one gain pair per joint, `tuned.toml` that `simulate --arm` reruns bit for bit, the report),
//! kill and `--resume` inside, between and after the rounds, and the refusals an arm base has.

use crate::common;

use common::{Scratch, json, stderr};

use std::path::Path;
use std::process::{Command, Output};

/// The 5-axis Scorbot at 500 Hz with a funnel narrowing to 1 mrad: coarse enough sampling that
/// round 1's point (24 evaluations) breaches somewhere in the box, so round 2 trains on n-joint
/// counterexamples (the Ray test runs the same problem on a cluster).
const SMALL_ARM: &str = include_str!("../../../../tests/data/tune-arm-small.toml");

fn tune(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tune")).args(args).output().expect("run tune")
}

/// Run tune with `config` into a fresh `name` dir; returns the dir and the output.
fn run(name: &str, config: &str, extra: &[&str]) -> (Scratch, Output) {
    common::run_with_config(env!("CARGO_BIN_EXE_tune"), "tune-arm", name, config, extra)
}

#[test]
fn an_arm_base_is_tuned_through_rounds_of_n_joint_counterexamples() {
    let (d, out) = run("rounds", SMALL_ARM, &["--threads", "2"]);
    assert!(matches!(out.status.code(), Some(0 | 3)), "{}", stderr(&out));
    let rounds = json(&d.join("rounds.json"));
    let first = &rounds["state"]["rounds"][0];
    assert!(!first["added"].as_array().unwrap().is_empty(), "needs counterexamples in round 1: {first}");
    // The counterexamples joined the next round's config as arm points, one value per joint.
    let cx = &rounds["state"]["next"]["counterexamples"][0];
    assert!(cx.get("deviation").is_none(), "{cx}");
    assert_eq!(cx["arm_deviation"]["friction_scale"].as_array().unwrap().len(), 5, "{cx}");

    let result = json(&d.join("result.json"));
    let paths: Vec<&str> = result["params"].as_array().unwrap().iter().map(|p| p["path"].as_str().unwrap()).collect();
    let expected: Vec<String> =
        (1..=5).flat_map(|j| [format!("controller.c[{j}]"), format!("controller.k[{j}]")]).collect();
    assert_eq!(paths, expected);
    assert_eq!(result["admissible_initial_error"]["paper"].as_array().unwrap().len(), 5);
    // The minimum-torque benchmark on the arm's nominal scenario, its gaps to τ* as replayed.
    let bench = &result["benchmark"];
    assert_eq!(bench["status"], "converged", "{bench}");
    let (cost, applied) = (bench["cost"].as_f64().unwrap(), bench["applied_cost"].as_f64().unwrap());
    assert!(cost > 0.0 && (applied - cost).abs() < 0.1 * cost, "{bench}");
    let tuned_cost = bench["tuned_cost"].as_f64().unwrap();
    assert!((bench["gap"].as_f64().unwrap() - (tuned_cost - applied) / applied).abs() < 1e-12, "{bench}");
    let tuned = &result["robustness"]["tuned"];
    assert_eq!(tuned["worst_arm_deviation"]["mass_scale"].as_array().unwrap().len(), 5, "{tuned}");
    assert!(tuned.get("worst_deviation").is_none(), "{tuned}");
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(report.contains("## Minimum-torque benchmark") && report.contains("at the joints"), "{report}");
    assert!(d.join("benchmark.png").exists());
    assert!(report.contains("simulate -- --arm tuned.toml"), "{report}");
    // The box as searched: 4 + 7n dimensions, with the seed and the substeps added.
    assert!(report.contains("The box (40 dimensions)") && report.contains("friction_scale[5]"), "{report}");
    for png in ["convergence.png", "errors.png", "margins.png", "torques.png"] {
        assert!(d.join(png).exists(), "{png}");
    }

    // tuned.toml is a complete arm config whose rollout is the tuned nominal one, to the bit.
    let sim = Scratch::new("tune-arm", "rerun");
    let out = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--arm", d.join("tuned.toml").to_str().unwrap(), "--out", sim.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let rerun = json(&sim.join("metrics.json"));
    let nominal = &result["tuned"]["training"]["scenarios"][0];
    assert_eq!(nominal["scenario"], "nominal");
    for key in ["rms_torque", "max_error_ratio", "torque_sq_integral", "steps"] {
        assert_eq!(rerun[key], nominal["metrics"][key], "{key}");
    }
}

#[test]
fn an_arm_run_killed_inside_between_or_after_rounds_resumes_to_the_same_result() {
    let (reference, out) = run("whole", SMALL_ARM, &["--threads", "1"]);
    assert!(matches!(out.status.code(), Some(0 | 3)), "{}", stderr(&out));
    let expected = std::fs::read_to_string(reference.join("result.json")).unwrap();
    assert_eq!(json(&reference.join("rounds.json"))["state"]["rounds"].as_array().unwrap().len(), 2, "needs round 2");
    let stops = [
        ("inside", vec!["--stop-in-round", "2", "--stop-after-generations", "1"]),
        ("between", vec!["--stop-after-round", "1"]),
        ("after-last", vec!["--stop-after-round", "2"]),
    ];
    common::assert_resumes_to(env!("CARGO_BIN_EXE_tune"), "tune-arm", SMALL_ARM, &expected, &stops);
}

/// What an arm base refuses, each with exit 2 naming the key: a comparison of the families
/// (the arm presets are PCC only), another family than the base's, a searched funnel (the arm's
/// PCC enforces the spec funnel itself), and a counterexample table of the other kind of arm.
#[test]
fn an_arm_base_refuses_what_it_cannot_tune_naming_the_key() {
    let arm_point = "[[counterexamples]]\nname = \"mine\"\n[counterexamples.arm_deviation]\npayload = 0.0\nfriction_scale = [1.0, 1.0]\nmass_scale = [1.0, 1.0]\ninertia_scale = [1.0, 1.0]\ndisturbance_scale = 1.0\nseed = 0\nencoder_resolution = 0.001\nvelocity_cutoff_hz = 50.0\nreference_amplitude_scale = [1.0, 1.0]\nreference_offset = [0.0, 0.0]\nreference_frequency_scale = [1.0, 1.0]\n";
    let two_link_point = "[[counterexamples]]\nname = \"theirs\"\n[counterexamples.deviation]\npayload = 0.1\n";
    for (name, config, extra, needle) in [
        ("compare", SMALL_ARM.to_string(), vec!["--compare"], "base"),
        ("family", SMALL_ARM.to_string(), vec!["--controller", "smc"], "controller"),
        ("funnel", SMALL_ARM.replace("[search]\n", "[search]\nfunnel = \"searched\"\n"), vec![], "search.funnel"),
        ("two-link-point", format!("{SMALL_ARM}{two_link_point}"), vec![], "counterexamples[1]"),
        ("arm-point-on-two-link", format!("{}{arm_point}", common::small_problem(1, "")), vec![], "counterexamples[1]"),
    ] {
        let (_d, out) = run(name, &config, &extra);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(needle), "{name}: {err}");
    }
}

/// The shipped arm tuning configs (experiments/configs/) are valid problems: `--dump-config`
/// builds each and prints its 2n searched gains.
#[test]
fn the_shipped_arm_configs_build() {
    for (file, joints) in [("tune-puma560.toml", 6), ("tune-scorbot5.toml", 5)] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/configs").join(file);
        let out = tune(&["--config", path.to_str().unwrap(), "--dump-config"]);
        assert!(out.status.success(), "{file}: {}", stderr(&out));
        let dumped = String::from_utf8_lossy(&out.stdout);
        assert_eq!(dumped.matches("[[search.params]]").count(), 2 * joints, "{file}: {dumped}");
    }
}

/// An arm of one's own, given as a file (`tune --arm arm.toml`, here the 5-axis Scorbot's preset
/// written out by `simulate --dump-config`), is tuned exactly as its preset: the same searched
/// gains, objective and falsification, its tables carried in the config's `[arm]`. An arm preset
/// in `base` beside it is refused naming the key.
#[test]
fn an_arm_file_is_tuned_as_its_preset() {
    let files = Scratch::new("tune-arm", "file-config");
    let dumped = Command::new(env!("CARGO_BIN_EXE_simulate"))
        .args(["--arm-preset", "scorbot-er4u-5axis-pcc", "--dump-config"])
        .output()
        .unwrap();
    assert!(dumped.status.success(), "{}", stderr(&dumped));
    let arm = files.join("my-arm.toml");
    std::fs::write(&arm, &dumped.stdout).unwrap();
    let without_base: String = SMALL_ARM.lines().filter(|l| !l.starts_with("base = ")).collect::<Vec<_>>().join("\n");
    let (from_file, out) = run("file", &without_base, &["--arm", arm.to_str().unwrap(), "--rounds", "1"]);
    assert!(matches!(out.status.code(), Some(0 | 3)), "{}", stderr(&out));
    let (from_preset, out) = run("preset", SMALL_ARM, &["--rounds", "1"]);
    assert!(matches!(out.status.code(), Some(0 | 3)), "{}", stderr(&out));
    let (a, b) = (json(&from_file.join("result.json")), json(&from_preset.join("result.json")));
    assert!(
        a["config"]["arm"]["chain"].is_null() && a["config"]["arm"]["arm"] == "scorbot-er4u-5axis",
        "{}",
        a["config"]
    );
    for key in ["params", "fitness", "tuned"] {
        assert_eq!(a[key], b[key], "{key}");
    }
    assert_eq!(a["robustness"]["tuned"], b["robustness"]["tuned"]);

    let (_d, out) = run("both", SMALL_ARM, &["--arm", arm.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("`base`") && stderr(&out).contains("not both"), "{}", stderr(&out));
    // A bad arm file is refused before any work, naming the file and the line.
    let bad = files.join("bad-arm.toml");
    std::fs::write(&bad, format!("gains = 3\n{}", String::from_utf8_lossy(&dumped.stdout))).unwrap();
    let (_d, out) = run("bad-file", &without_base, &["--arm", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("bad-arm.toml") && stderr(&out).contains("gains"), "{}", stderr(&out));
}

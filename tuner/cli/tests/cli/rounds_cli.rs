//! Counterexample rounds end to end on a small problem (1 s runs, small budgets): what the
//! falsifier finds joins the training set and the next round's point holds on it, a round limit
//! with counterexamples left is exit code 3 and a stated failure, and a run killed inside a later
//! round, between two rounds or after the last one resumes to the uninterrupted run's result.json.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::{Scratch, json, stderr};

use std::process::Output;

/// Two rounds of at most two counterexamples each. The default box (with its reference family)
/// is far wider than 3 training scenarios cover, so round 1's point has counterexamples.
fn small(max_rounds: usize) -> String {
    common::small_problem(
        2,
        &format!("[falsify]\nbudget = 80\nlocal_restarts = 2\n[rounds]\nmax = {max_rounds}\nadd = 2\nbudget = 48\n"),
    )
}

/// Run tune with `config` into a fresh `name` dir; returns the dir and the output.
fn run(name: &str, config: &str, extra: &[&str]) -> (Scratch, Output) {
    common::run_with_config(env!("CARGO_BIN_EXE_tune"), "rounds", name, config, extra)
}

#[test]
fn counterexamples_join_the_training_set_and_the_next_round_holds_on_them() {
    let (d, out) = run("two", &small(2), &["--threads", "2"]);
    let code = out.status.code();
    assert!(matches!(code, Some(0 | 3)), "exit {code:?}: {}", stderr(&out));
    let rounds = json(&d.join("rounds.json"));
    assert_eq!(rounds["version"], 2, "{rounds}");
    assert_eq!(rounds["state"]["finished"]["exit_code"], code.unwrap(), "{rounds}");
    let first = &rounds["state"]["rounds"][0];
    let found = first["falsification"]["counterexamples"].as_u64().unwrap();
    assert!(found > 0, "round 1 must find counterexamples for this test to mean anything: {first}");
    let added: Vec<&str> = first["added"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(added, ["counterexample-1-1", "counterexample-1-2"]);

    // The final point is feasible on every training scenario, the added ones included.
    let result = json(&d.join("result.json"));
    let training = result["tuned"]["training"]["scenarios"].as_array().unwrap();
    for name in &added {
        let s = training.iter().find(|s| s["scenario"] == *name).unwrap_or_else(|| panic!("{name} not trained on"));
        assert_eq!(s["feasible"], true, "{name}: {s}");
    }
    assert_eq!(rounds["state"]["rounds"][1]["training_scenarios"], training.len());
    // The outcome, the exit code and the last round's falsification agree.
    let last = rounds["state"]["rounds"][1]["falsification"]["counterexamples"].as_u64().unwrap();
    let outcome = result["robustness"]["outcome"].as_str().unwrap();
    assert_eq!((outcome, code), if last == 0 { ("robust", Some(0)) } else { ("round_limit", Some(3)) });
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(report.contains("## Robustness"), "{report}");
    assert!(report.contains("falsification of the paper's gains"), "{report}");
    // The final falsification's worst point is kept, and the margin figure shows the tuned
    // gains on it.
    let worst = &result["robustness"]["tuned"]["worst_deviation"];
    assert!(worst["seed"].is_u64(), "{worst}");
    assert!(d.join("margins.png").is_file() && report.contains("![margins](margins.png)"));
}

#[test]
fn a_round_limit_with_counterexamples_left_is_exit_code_3_and_a_stated_failure() {
    let (d, out) = run("one", &small(1), &[]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("counterexamples remain"), "{}", stderr(&out));
    let result = json(&d.join("result.json"));
    assert_eq!(result["robustness"]["outcome"], "round_limit");
    assert!(result["robustness"]["tuned"]["counterexamples"].as_u64().unwrap() > 0);
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(report.contains("FAILED: counterexamples remain"), "{report}");
    // Switched off, the same problem is one CMA-ES run and says it was not falsified.
    let (d, out) = run("off", &small(1), &["--rounds", "0"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(json(&d.join("result.json"))["robustness"]["outcome"], "not_falsified");
}

#[test]
fn a_run_killed_inside_between_or_after_rounds_resumes_to_the_same_result() {
    let config = small(2);
    let (reference, out) = run("whole", &config, &["--threads", "1"]);
    assert!(matches!(out.status.code(), Some(0 | 3)), "{}", stderr(&out));
    let expected = std::fs::read_to_string(reference.join("result.json")).unwrap();
    assert_eq!(
        json(&reference.join("rounds.json"))["state"]["rounds"].as_array().unwrap().len(),
        2,
        "needs a second round"
    );

    let stops = [
        ("inside", vec!["--stop-in-round", "2", "--stop-after-generations", "2"]),
        ("between", vec!["--stop-after-round", "1"]),
        ("after-last", vec!["--stop-after-round", "2"]),
    ];
    common::assert_resumes_to(env!("CARGO_BIN_EXE_tune"), "rounds", &config, &expected, &stops);
}

/// Every edit of a rounds.json is refused on `--resume` (exit 2, naming the file and the field):
/// its `next` config, a round, the original config, the version; a round whose objective is
/// infinite is written as "inf" and read back.
#[test]
fn an_edited_rounds_json_is_refused_on_resume() {
    let config = small(2);
    // Stopped as if killed after round 1: a run `--resume` would continue.
    let (d, out) = run("edited", &config, &["--threads", "2", "--stop-after-round", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = d.join("rounds.json");
    let pristine = std::fs::read_to_string(&path).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&pristine).unwrap();
    let mut edits: Vec<(&str, serde_json::Value)> = Vec::new();
    let mut e = doc.clone();
    e["state"]["next"] = serde_json::json!(null);
    edits.push(("content_hash", e));
    let mut e = doc.clone();
    e["state"]["original"]["controller"] = serde_json::json!("smc");
    edits.push(("content_hash", e));
    let mut e = doc.clone();
    e["state"]["rounds"][0]["objective"] = serde_json::json!(0.5);
    edits.push(("content_hash", e));
    let mut e = doc.clone();
    e["version"] = serde_json::json!(0);
    edits.push(("version", e));
    let mut e = doc.clone();
    e.as_object_mut().unwrap().remove("version");
    edits.push(("version", e));
    for (field, edited) in edits {
        std::fs::write(&path, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_tune"))
            .args(["--resume", d.to_str().unwrap()])
            .output()
            .unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{field}: {err}");
        assert!(err.contains("rounds.json") && err.contains(&format!("`{field}`")), "{field}: {err}");
    }
    std::fs::write(&path, &pristine).unwrap();
}

/// Non-finite numbers are written one way (as `cmaes`'s `Fitness` writes them) and read back.
#[test]
fn an_infinite_round_objective_round_trips() {
    let round = funnelbot_tuner::rounds::Round {
        round: 1,
        training_scenarios: 1,
        evaluations: 1,
        stop: "Budget".into(),
        feasible: false,
        objective: f64::INFINITY,
        falsification: None,
        added: Vec::new(),
    };
    let text = serde_json::to_string(&round).unwrap();
    assert!(text.contains("\"objective\":\"inf\""), "{text}");
    let back: funnelbot_tuner::rounds::Round = serde_json::from_str(&text).unwrap();
    assert!(back.objective.is_infinite() && back.objective > 0.0);
}

/// `tune --compare` tunes every family through the same rounds on its paper preset and tables
/// each: tuned torque, the final falsification, the certificate, the paper gains' falsification.
#[test]
fn compare_tables_every_family_through_the_same_rounds() {
    let (d, out) = run("compare", &small(1), &["--compare", "--threads", "2"]);
    assert!(matches!(out.status.code(), Some(0 | 1 | 3)), "{}", stderr(&out));
    let md = std::fs::read_to_string(d.join("compare.md")).unwrap();
    assert!(md.contains("| final falsification (tuned) | certificate (tuned) | falsification (paper gains) |"), "{md}");
    for family in ["pcc", "smc", "fsmc"] {
        let row = md.lines().find(|l| l.starts_with(&format!("| {family} |"))).unwrap_or_else(|| panic!("{md}"));
        let result = json(&d.join(family).join("result.json"));
        assert_eq!(result["controller"], family);
        assert!(result["robustness"]["paper"]["evaluations"].as_u64().unwrap() > 0, "{family}: paper gains falsified");
        if result["feasible"].as_bool().unwrap() {
            assert!(row.contains("P(breach) ≤"), "{family}: {row}");
        }
    }
}

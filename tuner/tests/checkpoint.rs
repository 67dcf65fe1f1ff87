//! `--resume` trusts nothing in `checkpoint.json`: every edit that used to panic the resumed
//! run or silently change `result.json` is refused with the field, the value found and what was
//! expected (exit code 2), and random mutations of a valid checkpoint never panic the loader or
//! a run resumed from what it accepts.

mod common;

use common::Scratch;

use std::path::Path;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::Local;
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::run::{
    CHECKPOINT_VERSION, checkpoint_hash, config_hash, load_checkpoint, new_solver, optimise, resume_solver,
};
use funnelbot_tuner::tune_config::TuneConfig;
use proptest::prelude::*;
use serde_json::{Value, json};

/// A small problem (1 s runs, two perturbed scenarios, λ = 8) stopped after two generations.
fn small() -> String {
    common::small_problem(1, "[benchmark]\nenabled = false\n")
}

struct Fixture {
    problem: Problem,
    checkpoint: Value,
}

fn fresh_dir() -> Scratch {
    static N: AtomicUsize = AtomicUsize::new(0);
    let k = N.fetch_add(1, Ordering::Relaxed);
    Scratch::new("checkpoint", &k.to_string())
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let config: TuneConfig = toml::from_str(&small()).unwrap();
        let problem = Problem::<TwoLink>::new(config).unwrap();
        let dir = fresh_dir();
        let solver = optimise(&problem, &Local, new_solver(&problem).unwrap(), &dir, Some(2), &mut |_| {}).unwrap();
        assert_eq!(solver.generations(), 2);
        let text = std::fs::read_to_string(dir.join("checkpoint.json")).unwrap();
        Fixture { problem, checkpoint: serde_json::from_str(&text).unwrap() }
    })
}

/// Writes `doc` as a checkpoint and resumes it on the fixture's problem.
fn resume_text(text: &str) -> (Scratch, Result<funnelbot_cmaes::CmaEs, TunerError>) {
    let dir = fresh_dir();
    std::fs::write(dir.join("checkpoint.json"), text).unwrap();
    let r = resume_solver(&fixture().problem, &dir);
    (dir, r)
}

/// The fixture's checkpoint after `edit`, with its content hash recomputed (as a deliberate
/// edit would) so that the edit reaches the checks behind it; with `rehash`, its config hash too.
fn edited(edit: impl FnOnce(&mut Value), rehash: bool) -> String {
    let mut doc = fixture().checkpoint.clone();
    edit(&mut doc);
    if rehash {
        let config: TuneConfig = serde_json::from_value(doc["config"].clone()).unwrap();
        doc["config_hash"] = json!(config_hash(&config).unwrap());
    }
    let config = serde_json::from_value::<TuneConfig>(doc["config"].clone());
    let solver = serde_json::from_value::<funnelbot_cmaes::CmaEs>(doc["solver"].clone());
    if let (Ok(config), Ok(solver), Some(hash)) = (config, solver, doc["config_hash"].as_str()) {
        doc["content_hash"] = json!(checkpoint_hash(hash, &config, &solver).unwrap());
    }
    serde_json::to_string(&doc).unwrap()
}

/// An edit that keeps every invariant of the solver (a moved mean, a changed RNG position, an
/// early stop) is refused by the content hash: it would change the resumed run without a trace.
#[test]
fn an_edit_that_keeps_the_invariants_is_refused() {
    let mut edits: Vec<fn(&mut Value)> = vec![
        |d| {
            let m = &mut d["solver"]["run"]["distribution"]["mean"][0];
            *m = json!(m.as_f64().unwrap() + 1e-3);
        },
        |d| d["solver"]["run"]["distribution"]["sigma"] = json!(1e-3),
    ];
    edits.push(|d| d["config"]["search"]["budget"] = json!(17));
    for (k, edit) in edits.into_iter().enumerate() {
        let mut doc = fixture().checkpoint.clone();
        edit(&mut doc);
        let field = if k == 2 { "config_hash" } else { "content_hash" };
        refused(serde_json::to_string(&doc).unwrap(), field, "was edited");
    }
}

/// The edit is refused as a checkpoint error on `field` (exit code 2) with `needle` in the
/// message, and returns that message.
fn refused(text: String, field: &str, needle: &str) -> String {
    let (_, r) = resume_text(&text);
    let e = r.expect_err("the edited checkpoint was accepted");
    let msg = e.to_string();
    assert_eq!(e.exit_code(), 2, "{msg}");
    match &e {
        TunerError::Checkpoint { field: f, .. } => assert_eq!(f, field, "{msg}"),
        other => panic!("not a checkpoint error: {other:?}"),
    }
    assert!(msg.contains(needle), "`{needle}` not in: {msg}");
    msg
}

fn dist(doc: &mut Value) -> &mut Value {
    &mut doc["solver"]["run"]["distribution"]
}

#[test]
fn the_unedited_checkpoint_resumes() {
    let text = serde_json::to_string(&fixture().checkpoint).unwrap();
    let (_, r) = resume_text(&text);
    assert_eq!(r.unwrap().generations(), 2);
}

#[test]
fn a_short_mean_vector_is_refused() {
    let text = edited(|d| drop(dist(d)["mean"].as_array_mut().unwrap().pop()), false);
    refused(text, "solver.run.distribution.mean", "entries");
}

#[test]
fn lambda_zero_or_one_is_refused() {
    for lambda in [0, 1] {
        let text = edited(|d| dist(d)["lambda"] = json!(lambda), false);
        refused(text, "solver.run.distribution.lambda", "expected 8");
        let text = edited(|d| d["solver"]["settings"]["population_size"] = json!(lambda), false);
        refused(text, "solver.settings.population_size", "must be >= 2");
    }
}

#[test]
fn inverted_bounds_are_refused() {
    let text = edited(
        |d| {
            let b = &mut d["solver"]["bounds"];
            let (lo, hi) = (b["lower"][0].clone(), b["upper"][0].clone());
            b["lower"][0] = hi;
            b["upper"][0] = lo;
        },
        false,
    );
    refused(text, "solver.bounds.lower[0]", "< bounds.upper[0]");
}

#[test]
fn a_negative_or_nan_sigma_is_refused() {
    for sigma in [json!(-1.0), json!(0.0), json!("NaN"), json!("inf")] {
        let text = edited(|d| dist(d)["sigma"] = sigma, false);
        refused(text, "solver.run.distribution.sigma", "finite and > 0");
    }
}

#[test]
fn a_covariance_with_nan_or_asymmetry_is_refused() {
    let text = edited(|d| dist(d)["c"][1] = json!("NaN"), false);
    refused(text, "solver.run.distribution.c[1]", "a finite number");
    let text = edited(|d| dist(d)["c"][1] = json!(0.5), false);
    refused(text, "solver.run.distribution.c[1, 0]", "symmetric");
}

#[test]
fn a_changed_controller_family_is_refused() {
    let family = |d: &mut Value| d["config"]["controller"] = json!("smc");
    refused(edited(family, false), "config_hash", "the config was edited");
    // With the hash recomputed the config is another problem; the solver no longer fits it.
    let text = edited(family, true);
    let mut doc: Value = serde_json::from_str(&text).unwrap();
    let config: TuneConfig = serde_json::from_value(doc["config"].take()).unwrap();
    let problem = Problem::<TwoLink>::new(config).unwrap();
    let dir = fresh_dir();
    std::fs::write(dir.join("checkpoint.json"), &text).unwrap();
    let e = resume_solver(&problem, &dir).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert!(matches!(&e, TunerError::Checkpoint { field, .. } if field.starts_with("solver.")), "{e}");
}

#[test]
fn a_budget_that_disagrees_with_the_config_is_refused() {
    let text = edited(|d| d["config"]["search"]["budget"] = json!(48), false);
    refused(text, "config_hash", "the config was edited");
    let text = edited(|d| d["solver"]["settings"]["max_evaluations"] = json!(4800), false);
    refused(text, "solver.settings.max_evaluations", "what the saved config gives");
    let text = edited(|d| d["solver"]["evaluations"] = json!(17), false);
    refused(text, "solver.evaluations", "the sum over the history");
    let text = edited(|d| d["solver"]["evaluations"] = json!(1000), false);
    refused(text, "solver.evaluations", "the budget");
}

#[test]
fn an_unknown_missing_or_old_version_is_refused() {
    let msg = refused(edited(|d| d["version"] = json!(99), false), "version", "99");
    assert!(msg.contains(&format!("expected {CHECKPOINT_VERSION}")), "{msg}");
    let msg = refused(edited(|d| drop(d.as_object_mut().unwrap().remove("version")), false), "version", "missing");
    assert!(msg.contains(&format!("expected {CHECKPOINT_VERSION}")), "{msg}");
    refused(edited(|d| d["version"] = json!("2"), false), "version", "\"2\"");
    refused(edited(|d| d["versions"] = json!(2), false), "(document)", "unknown field `versions`");
}

#[test]
fn a_huge_scenario_count_is_refused_up_front() {
    let start = Instant::now();
    refused(edited(|d| d["config"]["scenarios"]["count"] = json!(1_000_000), false), "config_hash", "edited");
    refused(edited(|d| d["config"]["validation"]["count"] = json!(1_000_000), false), "config_hash", "edited");
    assert!(start.elapsed() < Duration::from_secs(30), "took {:?}", start.elapsed());
}

#[test]
fn a_truncated_or_foreign_file_is_refused() {
    let text = serde_json::to_string(&fixture().checkpoint).unwrap();
    refused(text[..text.len() / 2].to_string(), "(document)", "EOF");
    refused("[1, 2, 3]".into(), "(document)", "a JSON object written by `tune`");
    let (_, r) = resume_text("");
    assert_eq!(r.unwrap_err().exit_code(), 2);
}

/// A mutation of one place of a JSON document.
#[derive(Clone, Debug)]
enum Mutation {
    /// Replace the `k`-th node (pre-order, modulo the node count) by a value.
    Replace(usize, Value),
    /// Remove the `k`-th node from its parent.
    Remove(usize),
    /// Cut the text after `k` ‰ of its bytes.
    Truncate(usize),
}

fn value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(json!(null)),
        Just(json!(true)),
        Just(json!(0)),
        Just(json!(1)),
        Just(json!(-1)),
        Just(json!(u64::MAX)),
        Just(json!(1e308)),
        Just(json!(-1e-300)),
        Just(json!("NaN")),
        Just(json!("inf")),
        Just(json!("")),
        Just(json!([])),
        Just(json!({})),
        any::<i64>().prop_map(|v| json!(v)),
        (-1e6..1e6f64).prop_map(|v| json!(v)),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), value()).prop_map(|(k, v)| Mutation::Replace(k, v)),
        2 => any::<usize>().prop_map(Mutation::Remove),
        1 => (0..1000usize).prop_map(Mutation::Truncate),
    ]
}

fn count(v: &Value) -> usize {
    1 + match v {
        Value::Array(a) => a.iter().map(count).sum(),
        Value::Object(o) => o.values().map(count).sum(),
        _ => 0,
    }
}

/// Applies `f` to the `k`-th node's parent and the node's key/index (pre-order, root excluded).
fn visit(v: &mut Value, k: &mut usize, f: &mut dyn FnMut(&mut Value, &Value)) -> bool {
    let keys: Vec<Value> = match v {
        Value::Array(a) => (0..a.len()).map(|i| json!(i)).collect(),
        Value::Object(o) => o.keys().map(|s| json!(s)).collect(),
        _ => return false,
    };
    for key in keys {
        if *k == 0 {
            f(v, &key);
            return true;
        }
        *k -= 1;
        let child = match (&mut *v, &key) {
            (Value::Array(a), Value::Number(i)) => &mut a[i.as_u64().unwrap() as usize],
            (Value::Object(o), Value::String(s)) => o.get_mut(s).unwrap(),
            _ => unreachable!(),
        };
        if visit(child, k, f) {
            return true;
        }
    }
    false
}

fn mutate(doc: &Value, m: &Mutation) -> String {
    let mut doc = doc.clone();
    let nodes = count(&doc) - 1;
    let mut apply = |k: usize, f: &mut dyn FnMut(&mut Value, &Value)| {
        let mut k = k % nodes;
        visit(&mut doc, &mut k, f);
    };
    match m {
        Mutation::Replace(k, new) => apply(*k, &mut |parent, key| match (parent, key) {
            (Value::Array(a), Value::Number(i)) => a[i.as_u64().unwrap() as usize] = new.clone(),
            (Value::Object(o), Value::String(s)) => drop(o.insert(s.clone(), new.clone())),
            _ => {}
        }),
        Mutation::Remove(k) => apply(*k, &mut |parent, key| match (parent, key) {
            (Value::Array(a), Value::Number(i)) => drop(a.remove(i.as_u64().unwrap() as usize)),
            (Value::Object(o), Value::String(s)) => drop(o.remove(s)),
            _ => {}
        }),
        Mutation::Truncate(_) => {}
    }
    let text = serde_json::to_string(&doc).unwrap();
    match m {
        Mutation::Truncate(permille) => {
            let mut cut = text.len() * permille / 1000;
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            text[..cut].to_string()
        }
        _ => text,
    }
}

/// Runs one more generation from an accepted checkpoint in `dir`: it must not panic either.
fn continue_run(dir: &Path, solver: funnelbot_cmaes::CmaEs) {
    let next = solver.generations() + 1;
    let problem = &fixture().problem;
    let after = optimise(problem, &Local, solver, dir, Some(next), &mut |_| {}).unwrap();
    assert!(after.generations() <= next);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_mutations_never_panic_the_loader(m in mutation()) {
        let text = mutate(&fixture().checkpoint, &m);
        let (dir, r) = resume_text(&text);
        match r {
            Ok(solver) => {
                // An accepted edit changes nothing: the solver is the one that was written.
                let written = serde_json::to_value(&fixture().checkpoint["solver"]).unwrap();
                prop_assert_eq!(serde_json::to_value(&solver).unwrap(), written);
                continue_run(&dir, solver)
            }
            Err(e) => prop_assert_eq!(e.exit_code(), 2, "{}", e),
        }
        let _ = load_checkpoint(&dir);
    }
}

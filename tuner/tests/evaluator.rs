//! The evaluator seam: an evaluator that does what a cluster does (the job and the cells through
//! JSON, a worker rebuilt from the job's text, uneven chunks evaluated out of order, results read
//! back from JSON) gives the same tuning checkpoint and the same falsification, byte for byte, as
//! the local one.

mod common;

use common::Scratch;

use std::sync::Mutex;

use funnelbot_env::actuator::ActuatorConfig;
use funnelbot_env::{Layers, Uncertainty};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::{Batch, Evaluator, Job, Local, evaluate};
use funnelbot_tuner::falsify::{FalsifySettings, TwoLink, falsify};
use funnelbot_tuner::jobs::Worker;
use funnelbot_tuner::problem::{Gains, Problem, ScenarioCell, ScenarioSet};
use funnelbot_tuner::run::{new_solver, optimise};
use funnelbot_tuner::tune_config::TuneConfig;

/// A cluster in one process: chunks of `chunk` cells, the last chunk first, each on a worker
/// rebuilt from the job's JSON.
struct Remote {
    chunk: usize,
    /// Cells evaluated and batches seen.
    seen: Mutex<(usize, usize)>,
}

impl Evaluator for Remote {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        let (_id, text) = batch.job()?;
        let worker = Worker::from_text(&text)?;
        let texts = batch.cells()?;
        let mut out: Vec<Option<Vec<String>>> = vec![None; texts.len().div_ceil(self.chunk)];
        for (k, chunk) in texts.chunks(self.chunk).enumerate().rev() {
            out[k] = Some(worker.evaluate_json(chunk)?);
        }
        let mut seen = self.seen.lock().unwrap();
        seen.0 += texts.len();
        seen.1 += 1;
        batch.answer(&out.into_iter().flatten().flatten().collect::<Vec<_>>())
    }
}

fn remote(chunk: usize) -> Remote {
    Remote { chunk, seen: Mutex::new((0, 0)) }
}

fn temp(name: &str) -> Scratch {
    Scratch::new("evaluator", name)
}

#[test]
fn a_remote_tuning_writes_the_local_checkpoint() {
    let config: TuneConfig = toml::from_str(&common::small_problem(1, "[benchmark]\nenabled = false\n")).unwrap();
    let problem = Problem::<TwoLink>::new(config).unwrap();
    let run = |evaluator: &dyn Evaluator, name: &str| {
        let dir = temp(name);
        optimise(&problem, evaluator, new_solver(&problem).unwrap(), &dir, Some(3), &mut |_| {}).unwrap();
        std::fs::read(dir.join("checkpoint.json")).unwrap()
    };
    let local = run(&Local, "local");
    let far = remote(5);
    let distributed = run(&far, "remote");
    assert!(local == distributed, "the checkpoints differ");
    let (cells, batches) = *far.seen.lock().unwrap();
    // Three generations of λ = 8 on 3 training scenarios: one batch each, every valid
    // candidate's scenarios in it.
    assert_eq!(batches, 3);
    assert!(cells > 0 && cells <= 3 * 8 * 3, "{cells} cells");
}

/// The falsification of `preset` (1 s runs, sampled) by the local and by the remote evaluator.
fn both_falsifications(preset: &str) {
    let mut layers = Layers::preset(preset).unwrap();
    layers.set("sim.duration=1.0").unwrap();
    layers.set("sim.mode=\"sampled\"").unwrap();
    let config = layers.build().unwrap().into_inner();
    let uncertainty = Uncertainty::default();
    let settings = FalsifySettings { budget: 120, seed: 4, local_restarts: 2, ..FalsifySettings::default() };
    let local = falsify::<TwoLink>(&config, &uncertainty, &settings, &Local, &mut |_| {}).unwrap();
    let far = remote(7);
    let distributed = falsify::<TwoLink>(&config, &uncertainty, &settings, &far, &mut |_| {}).unwrap();
    assert_eq!(serde_json::to_string(&local).unwrap(), serde_json::to_string(&distributed).unwrap());
    assert_eq!(far.seen.lock().unwrap().0 as u64, local.evaluations);
}

#[test]
fn a_remote_falsification_is_the_local_one() {
    both_falsifications("bench-pcc-1khz");
}

/// The ideal actuator's unlimited torque (`torque_limit = [inf, inf]`) crosses to a worker: the
/// job is TOML, which carries `inf` (JSON would write `null`, which no worker can read).
#[test]
fn a_job_with_an_unlimited_torque_crosses_to_workers() {
    let config = Layers::preset("paper-sim-pcc-k10").unwrap().build().unwrap().into_inner();
    let unlimited = matches!(config.actuator, ActuatorConfig::Ideal { torque_limit } if torque_limit.iter().all(|t| t.is_infinite()));
    assert!(unlimited, "the preset has an unlimited torque");
    both_falsifications("paper-sim-pcc-k10");
}

/// An evaluator that returns results for other cells: in reverse order, or one result repeated
/// (each answer still naming the cell it was computed for, as a worker's would).
struct Shuffled {
    repeat: bool,
}

impl Evaluator for Shuffled {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        let worker = Worker::from_text(&batch.job()?.1)?;
        let mut r = worker.evaluate_json(&batch.cells()?)?;
        if self.repeat {
            let first = r[0].clone();
            r.iter_mut().for_each(|x| *x = first.clone());
        } else {
            r.reverse();
        }
        batch.answer(&r)
    }
}

/// A forger: answers that name their cell but carry a result changed in one way.
#[derive(Clone, Copy)]
enum Forgery {
    /// Another scenario's name, or another point.
    Identity,
    /// A scenario's `feasible` flipped; a point's robustness moved.
    Verdict,
}

struct Forged(Forgery);

impl Evaluator for Forged {
    fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
        let worker = Worker::from_text(&batch.job()?.1)?;
        let cells = batch.cells()?;
        let answers = worker.evaluate_json(&cells)?;
        let forged: Vec<String> = answers
            .iter()
            .map(|a| {
                let mut v: serde_json::Value = serde_json::from_str(a).unwrap();
                let result = &mut v["result"];
                let tune = result.get("scenario").is_some();
                match (self.0, tune) {
                    (Forgery::Identity, true) => result["scenario"] = serde_json::json!("forged"),
                    (Forgery::Identity, false) => result["u"][0] = serde_json::json!(0.123_456),
                    (Forgery::Verdict, true) => {
                        let feasible = result["feasible"].as_bool().unwrap();
                        result["feasible"] = serde_json::json!(!feasible);
                    }
                    (Forgery::Verdict, false) => {
                        let rho = result["robustness"].as_f64().unwrap();
                        result["robustness"] = serde_json::json!(rho + 0.5);
                    }
                }
                v.to_string()
            })
            .collect();
        batch.answer(&forged)
    }
}

/// Results that are not their cells' fail the run: they would change it without a trace.
#[test]
fn results_for_other_cells_are_refused() {
    let config: TuneConfig = toml::from_str(&common::small_problem(1, "[benchmark]\nenabled = false\n")).unwrap();
    let problem = Problem::<TwoLink>::new(config).unwrap();
    let box_config = Layers::preset("bench-pcc-1khz").unwrap().build().unwrap().into_inner();
    let settings = FalsifySettings { budget: 8, seed: 1, ..FalsifySettings::default() };
    for repeat in [false, true] {
        let bad = Shuffled { repeat };
        let dir = temp(&format!("shuffled-{repeat}"));
        let e = optimise(&problem, &bad, new_solver(&problem).unwrap(), &dir, Some(1), &mut |_| {}).unwrap_err();
        assert!(e.to_string().contains("answers another cell"), "{e}");
        let e = falsify::<TwoLink>(&box_config, &Uncertainty::default(), &settings, &bad, &mut |_| {}).unwrap_err();
        assert!(e.to_string().contains("answers another cell"), "{e}");
    }
    // Forged values are refused too: every number of a result is checked against what its cell
    // and its metrics imply.
    for (forgery, tune_says, falsify_says) in [
        (Forgery::Identity, "`forged`", "another point"),
        (Forgery::Verdict, "does not follow from its metrics", "does not follow from its metrics"),
    ] {
        let dir = temp("forged");
        let e = optimise(&problem, &Forged(forgery), new_solver(&problem).unwrap(), &dir, Some(1), &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("is not the result of cell 0") && e.contains(tune_says), "{e}");
        let e = falsify::<TwoLink>(&box_config, &Uncertainty::default(), &settings, &Forged(forgery), &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("is not the result of cell 0") && e.contains(falsify_says), "{e}");
    }
}

/// What a worker is given is checked as input: a job or a cell that is not one, or a cell of
/// another job's kind, is refused with the field named, never a panic.
#[test]
fn a_worker_refuses_what_is_not_its_job() {
    let bad = Worker::from_text("kind = \"tune\"").err().expect("refused");
    assert!(bad.to_string().contains("`job`"), "{bad}");
    let config: TuneConfig = toml::from_str(&common::small_problem(1, "[benchmark]\nenabled = false\n")).unwrap();
    let problem = Problem::<TwoLink>::new(config).unwrap();
    let worker = Worker::from_text(&problem.describe().unwrap()).unwrap();
    let short = "{\"gains\": {\"kind\": \"point\", \"x\": [1.0]}, \"set\": \"training\", \"index\": 0}";
    for (cell, field) in [
        (short, "`cell.gains`"),
        ("{\"kind\": \"nonsense\"}", "`cell`"),
        // A falsification's cell given to a tuning job.
        ("{\"method\": \"random\", \"u\": [0.5]}", "`cell`"),
        ("{\"gains\": {\"kind\": \"paper\"}, \"set\": \"training\", \"index\": 99}", "`cell.index`"),
    ] {
        let e = worker.evaluate_json(&[cell.to_string()]).expect_err("refused");
        assert!(e.to_string().contains(field), "{cell}: {e}");
    }
    let cell = ScenarioCell { gains: Gains::Paper, set: ScenarioSet::Training, index: 0 };
    let other = ScenarioCell { gains: Gains::Paper, set: ScenarioSet::Training, index: 1 };
    /// Hands the batch fixed answers.
    struct Answers(Vec<String>);
    impl Evaluator for Answers {
        fn evaluate(&self, batch: &dyn Batch) -> Result<(), TunerError> {
            batch.answer(&self.0)
        }
    }
    let run = |answers: Vec<String>| evaluate(&Answers(answers), &problem, std::slice::from_ref(&cell));
    let garbage = run(vec!["not json".to_string()]).expect_err("refused");
    assert!(garbage.to_string().contains("does not parse"), "{garbage}");
    // A worker's answer for another cell than the one in its place.
    let answer = worker.evaluate_json(&[serde_json::to_string(&other).unwrap()]).unwrap();
    let e = run(answer).expect_err("refused");
    assert!(e.to_string().contains("answers another cell"), "{e}");
    let e = run(Vec::new()).expect_err("refused");
    assert!(e.to_string().contains("0 results for 1 cells"), "{e}");
}

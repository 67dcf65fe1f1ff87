//! The tuning loop: CMA-ES (argmin) one generation per `Executor` run, a checkpoint after every
//! generation, held-out validation of the winner and of the paper's gains.
//!
//! Running the executor one generation at a time is what makes kill-and-resume exact: after each
//! generation the whole solver (RNG position included) is written atomically to
//! `checkpoint.json`, and `--resume` continues from it with `CmaEs::resume_state` — the
//! continuation is bit-identical to an uninterrupted run.
//!
//! # The checkpoint is input, and is checked as input
//! `checkpoint.json` is `{version, config_hash, content_hash, config, solver}`. On `--resume`:
//! [`load_checkpoint`] refuses a file larger than [`MAX_CHECKPOINT_BYTES`], a missing or other
//! `version` than [`CHECKPOINT_VERSION`] (naming both), unknown keys, and a `config_hash` that
//! is not the hash of the saved config's canonical form (so an edited config — a changed
//! controller family, budget or scenario count — is refused before any work is done), and a
//! `content_hash` that is not the hash of the whole content (an edited solver state);
//! [`resume_solver`] then checks the solver against a fresh one built from that config
//! ([`CmaEs::check_resumable`]: settings, x0, bounds, dimensions, σ, C, λ, counters). Every
//! refusal is [`TunerError::Checkpoint`] (field, value, expected; exit code 2).
//!
//! # One run per output directory ([`claim_dir`])
//! A run holds `DIR/lock` (an advisory `flock`, with its pid written in it) from before its
//! first write to its exit, so a second `tune` on the same `--out` is refused while the first
//! runs. The kernel drops the lock when its holder dies, so a lock file left by a killed run is
//! stale by construction: the next run names the dead pid and takes it over.
//!
//! A directory's run is identified by the [`config_hash`] of its tuning config (which holds
//! the seed): `checkpoint.json` records it, `result.json` holds the config it hashes. A new run
//! into a directory holding another run's files is refused (continue that run with `--resume`,
//! write elsewhere, or start afresh with `--fresh`, which first deletes that run's files,
//! [`RUN_FILES`], and nothing else); `--resume` refuses a directory whose `checkpoint.json`
//! and `result.json` belong to different runs. The same config started again from scratch
//! overwrites its own files with the same bits.

use std::fs;
use std::path::Path;
use std::sync::Mutex;

use argmin::core::Executor;
use serde::{Deserialize, Serialize};

use crate::error::TunerError;
use crate::evaluator::Evaluator;
use crate::files::{DirLock, write_atomic};
use crate::problem::{Gains, Problem, ScenarioCell, ScenarioResult, ScenarioSet, Tunable, fitness_of};
use crate::tune_config::TuneConfig;
use funnelbot_cmaes::{Batched, Bounds, CmaEs, CmaesError, Fitness, Settings, default_population_size};

/// Format version of `checkpoint.json`; a checkpoint of any other version is refused.
/// 1 (unversioned): hand-written RNG form, no config hash. 2: rand_chacha's RNG form, the solver's
/// `settings`, `run.distribution` / `run.keys`, and `version` / `config_hash`. 3: the config's
/// `bound` table is named `benchmark`. 4: `content_hash`, over the whole content.
pub const CHECKPOINT_VERSION: u32 = 4;

/// Largest `checkpoint.json` read. A long run's checkpoint is dominated by its history (about
/// 0.5 kB per generation) and key windows (at most 3 × 20 000 keys): tens of MB at most.
pub const MAX_CHECKPOINT_BYTES: u64 = 256 << 20;

/// What `checkpoint.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// [`CHECKPOINT_VERSION`].
    pub version: u32,
    /// [`config_hash`] of `config`.
    pub config_hash: String,
    /// [`checkpoint_hash`] of the three fields after it: an edited solver state (its mean, its
    /// covariance, its RNG position, an early `stop`) is refused, not only one that breaks the
    /// solver's invariants.
    pub content_hash: String,
    pub config: TuneConfig,
    pub solver: CmaEs,
}

/// FNV-1a (64 bit) of a checkpoint's content (its config hash, config and solver, serialised as
/// they are written), as 16 hex digits. It detects edits; it is not a cryptographic seal.
pub fn checkpoint_hash(config_hash: &str, config: &TuneConfig, solver: &CmaEs) -> Result<String, TunerError> {
    let bytes =
        serde_json::to_vec(&(config_hash, config, solver)).map_err(|e| TunerError::serialize("checkpoint.json", e))?;
    Ok(crate::files::fnv_hex(&bytes))
}

/// FNV-1a (64 bit) of the config's canonical serialisation (serde_json, fields in declaration
/// order, floats in shortest round-trip form), as 16 hex digits. It detects edits of the saved
/// config; it is not a cryptographic seal.
pub fn config_hash(config: &TuneConfig) -> Result<String, TunerError> {
    let bytes = serde_json::to_vec(config).map_err(|e| TunerError::serialize("the tuning config", e))?;
    Ok(crate::files::fnv_hex(&bytes))
}

/// A fresh solver for a problem, starting from the paper's gains, in the box [0, 10]ⁿ.
pub fn new_solver<S: Tunable>(problem: &Problem<S>) -> Result<CmaEs, TunerError> {
    let s = &problem.config.search;
    let n = problem.params.len();
    let settings = Settings {
        sigma0: s.sigma0,
        // A multiple of 4 so 1, 2 or 4 threads split a generation evenly; not the thread count
        // itself, so that the result does not depend on --threads.
        population_size: Some(s.population.unwrap_or_else(|| default_population_size(n, 4))),
        seed: s.seed,
        ranking: s.ranking,
        max_evaluations: Some(s.budget),
        ipop_restarts: s.restarts,
        converged: s.converged.rule(),
        ..Settings::default()
    };
    // The settings come from `[search]`; anything else CMA-ES refuses here is a bug, not input.
    let opt = |e: CmaesError| match e {
        CmaesError::InvalidSetting { setting, value, requirement } => {
            TunerError::invalid(format!("search (CMA-ES `{setting}`)"), value, requirement)
        }
        other => TunerError::Optimiser(other.to_string()),
    };
    let x0: Vec<f64> = match &s.x0 {
        Some(x0) if x0.len() == n => x0.clone(),
        Some(x0) => {
            return Err(TunerError::invalid(
                "search.x0",
                format!("{} coordinates", x0.len()),
                format!("{n}, one per search parameter"),
            ));
        }
        None => problem.paper_point().iter().map(|x| x.clamp(0.5, 9.5)).collect(),
    };
    let bounds = Bounds::new(vec![0.0; n], vec![10.0; n]).map_err(opt)?;
    CmaEs::new(x0, Some(bounds), settings).map_err(opt)
}

/// Run generations until CMA-ES stops (or `stop_after` generations have been done in total, an
/// interruption), every rollout on `evaluator`, checkpointing into `dir` after each one;
/// `progress` is called after every generation.
pub fn optimise<S: Tunable>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    mut solver: CmaEs,
    dir: &Path,
    stop_after: Option<u64>,
    progress: &mut dyn FnMut(&CmaEs),
) -> Result<CmaEs, TunerError> {
    let config_hash = config_hash(&problem.config)?;
    let error = Mutex::new(None);
    let batch = |xs: &[&[f64]]| problem.fitness_batch(xs, evaluator);
    // A generation is one batch of the evaluator.
    let objective = Batched::new(&batch, &error);
    while solver.stop_reason().is_none() && stop_after.is_none_or(|n| solver.generations() < n) {
        let state = solver.resume_state();
        let next = solver.generations() + 1;
        let res = Executor::new(objective, solver)
            .configure(|_| state.max_iters(next))
            .run()
            .map_err(|e| objective.error_of(e))?;
        let stalled = res.solver.generations() < next && res.solver.stop_reason().is_none();
        solver = res.solver;
        let ck = Checkpoint {
            version: CHECKPOINT_VERSION,
            content_hash: checkpoint_hash(&config_hash, &problem.config, &solver)?,
            config_hash: config_hash.clone(),
            config: problem.config.clone(),
            solver: solver.clone(),
        };
        let json = serde_json::to_vec(&ck).map_err(|e| TunerError::serialize("checkpoint.json", e))?;
        write_atomic(&dir.join("checkpoint.json"), &json)?;
        progress(&solver);
        if stalled {
            // argmin ended the run without a generation (it should not): do not spin.
            break;
        }
    }
    Ok(solver)
}

/// Read and check `DIR/checkpoint.json`: size, version, keys, and that the config is the one the
/// run was started with (its hash). The solver is checked against the problem by
/// [`resume_solver`].
pub fn load_checkpoint(dir: &Path) -> Result<Checkpoint, TunerError> {
    let path = dir.join("checkpoint.json");
    let refuse = |field: &str, value: String, expected: String| TunerError::Checkpoint {
        path: path.clone(),
        field: field.into(),
        value,
        expected,
    };
    let expected = "the checkpoint.json of a `tune --out DIR` run (--resume DIR)";
    let size = fs::metadata(&path).map_err(|e| TunerError::input(&path, &e, expected))?.len();
    if size > MAX_CHECKPOINT_BYTES {
        return Err(refuse("(file size)", format!("{size} bytes"), format!("at most {MAX_CHECKPOINT_BYTES} bytes")));
    }
    let text = crate::files::read_input(&path, expected)?;
    // The version first, so that an old or future file gets that message rather than a list
    // of fields that do not match.
    #[derive(Deserialize)]
    struct Header {
        version: Option<serde_json::Value>,
    }
    let header: Header = serde_json::from_str(&text)
        .map_err(|e| refuse("(document)", e.to_string(), "a JSON object written by `tune` (checkpoint.json)".into()))?;
    let expected_version = format!("{CHECKPOINT_VERSION} (written by this `tune`; start a new run)");
    match header.version {
        None => return Err(refuse("version", "missing (an unversioned, older checkpoint)".into(), expected_version)),
        Some(v) if v != CHECKPOINT_VERSION => {
            return Err(refuse("version", v.to_string(), expected_version));
        }
        Some(_) => {}
    }
    let ck: Checkpoint = serde_json::from_str(&text)
        .map_err(|e| refuse("(document)", e.to_string(), format!("a version {CHECKPOINT_VERSION} tune checkpoint")))?;
    let hash = config_hash(&ck.config)?;
    if ck.config_hash != hash {
        return Err(refuse(
            "config_hash",
            ck.config_hash,
            format!("{hash}, the hash of the saved config: the config was edited after the run started"),
        ));
    }
    let content = checkpoint_hash(&ck.config_hash, &ck.config, &ck.solver)?;
    if ck.content_hash != content {
        return Err(refuse(
            "content_hash",
            ck.content_hash,
            format!("{content}, the hash of the file's content: it was edited after `tune` wrote it"),
        ));
    }
    Ok(ck)
}

/// The solver of `DIR/checkpoint.json`, checked against `problem` (built from the checkpoint's
/// own config): its settings, start and box must be those a fresh solver of the problem would
/// have, and its state must satisfy the solver's invariants.
pub fn resume_solver<S: Tunable>(problem: &Problem<S>, dir: &Path) -> Result<CmaEs, TunerError> {
    let ck = load_checkpoint(dir)?;
    let path = dir.join("checkpoint.json");
    if ck.config != problem.config {
        return Err(TunerError::Checkpoint {
            path,
            field: "config".into(),
            value: "a different tuning config".into(),
            expected: "the config of the problem being resumed".into(),
        });
    }
    let fresh = new_solver(problem)?;
    ck.solver.check_resumable(&fresh).map_err(|e| match e {
        CmaesError::InvalidState { field, value, expected } => {
            TunerError::Checkpoint { path: path.clone(), field: format!("solver.{field}"), value, expected }
        }
        CmaesError::InvalidSetting { setting, value, requirement } => TunerError::Checkpoint {
            path: path.clone(),
            field: format!("solver.settings.{setting}"),
            value,
            expected: requirement.into(),
        },
        other => TunerError::Checkpoint {
            path: path.clone(),
            field: "solver".into(),
            value: other.to_string(),
            expected: "a solver of this problem".into(),
        },
    })?;
    Ok(ck.solver)
}

/// The best feasible point, else the least violating one.
pub fn best_point(solver: &CmaEs) -> (Vec<f64>, Fitness, bool) {
    if let Some((x, f)) = solver.best_feasible() {
        return (x.to_vec(), Fitness::feasible(f), true);
    }
    match solver.least_violating() {
        Some((x, f)) => (x.to_vec(), f, false),
        None => (solver.mean(), Fitness::diverged(), false),
    }
}

/// One controller's results on a scenario set.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SetResults<M = funnelbot_env::Metrics> {
    pub fitness: Fitness,
    pub scenarios: Vec<ScenarioResult<M>>,
}

impl<M> SetResults<M> {
    pub fn breaches(&self) -> usize {
        self.scenarios.iter().filter(|s| !s.feasible).count()
    }
}

/// Evaluate a box point on a scenario set, every rollout on `evaluator`.
pub fn evaluate<S: Tunable>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    x: &[f64],
    held_out: bool,
) -> Result<SetResults<S::Metrics>, TunerError> {
    problem.candidate_config(x)?;
    assess(problem, evaluator, Gains::Point(x.to_vec()), held_out)
}

/// The paper's gains on a scenario set.
pub fn evaluate_paper<S: Tunable>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    held_out: bool,
) -> Result<SetResults<S::Metrics>, TunerError> {
    assess(problem, evaluator, Gains::Paper, held_out)
}

/// One candidate on every scenario of a set. The objective averages over every held-out
/// scenario and over the training set's nominal and drawn ones (not its counterexamples:
/// [`Problem::objective_scenarios`]).
fn assess<S: Tunable>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    gains: Gains,
    held_out: bool,
) -> Result<SetResults<S::Metrics>, TunerError> {
    let (set, objective_runs) = if held_out {
        (ScenarioSet::HeldOut, problem.held_out.len())
    } else {
        (ScenarioSet::Training, problem.objective_scenarios)
    };
    let n = problem.set(set).len();
    let cells: Vec<ScenarioCell> = (0..n).map(|index| ScenarioCell { gains: gains.clone(), set, index }).collect();
    let runs = crate::evaluator::evaluate(evaluator, problem, &cells)?;
    let fitness = fitness_of(&runs, objective_runs, problem.config.objective, problem.config.margin);
    Ok(SetResults { fitness, scenarios: runs })
}

/// The files a `tune` run writes into its directory (what `--fresh` deletes).
pub const RUN_FILES: [&str; 12] = [
    "checkpoint.json",
    "rounds.json",
    "falsification_box.toml",
    "result.json",
    "report.md",
    "tuned.toml",
    "convergence.png",
    "errors.png",
    "margins.png",
    "torques.png",
    "voltages.png",
    "benchmark.png",
];

/// How a run treats the files already in its directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// A new run: refuse a directory holding another run's files.
    New,
    /// A new run that first deletes another run's files ([`RUN_FILES`]).
    Fresh,
    /// `--resume`: the directory's files must all belong to the run being resumed.
    Resume,
}

/// Take `dir` for the run of `problem` (see the module docs): create it, hold its lock, and
/// check (or, with [`Claim::Fresh`], delete) the files of any other run in it.
pub fn claim_dir<S: Tunable>(dir: &Path, problem: &Problem<S>, claim: Claim) -> Result<DirLock, TunerError> {
    let lock = crate::files::lock_dir(dir, "tune")?;
    let ours = config_hash(&problem.config)?;
    let mut found = run_identities(dir)?;
    // A run with counterexample rounds changes its config each round (the counterexamples
    // join it); its rounds.json names the config it started from. The same config started
    // again is the same run (it overwrites its own files with the same bits).
    if claim == Claim::New && started_from(dir).is_some_and(|h| h == ours) {
        found.clear();
    }
    let foreign: Vec<(&str, &str)> =
        found.iter().filter(|(_, hash, _)| *hash != ours).map(|(f, _, id)| (f.as_str(), id.as_str())).collect();
    let refuse = |message: String| TunerError::OutputDir { path: dir.to_path_buf(), message };
    match claim {
        Claim::Resume => {
            if let Some((file, id)) = foreign.first() {
                return Err(refuse(format!(
                    "its {file} belongs to another run ({id}) than its checkpoint.json ({}): the directory mixes two runs; resume refused (move {file} away to continue the checkpoint's run)",
                    describe(&problem.config, &ours)
                )));
            }
        }
        Claim::New => {
            if let Some((file, id)) = foreign.first() {
                return Err(refuse(format!(
                    "it holds {file} of another run ({id}; this one is {}): continue that run with `--resume {}`, write elsewhere with --out, or pass --fresh to delete its files first",
                    describe(&problem.config, &ours),
                    dir.display()
                )));
            }
        }
        Claim::Fresh => {
            for name in RUN_FILES {
                match fs::remove_file(dir.join(name)) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                        return Err(TunerError::Io { path: dir.join(name), source: e });
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(lock)
}

/// `controller pcc, seed 1, config hash …`: how a run is named in messages.
fn describe(config: &TuneConfig, hash: &str) -> String {
    format!("controller {}, seed {}, config hash {hash}", config.controller.name(), config.search.seed)
}

/// (file, config hash, description) of each run file in `dir` that records its run:
/// `checkpoint.json` and `result.json`, by the hash of the config they hold; a file that
/// cannot be read as either is an unidentified run's (hash empty).
fn run_identities(dir: &Path) -> Result<Vec<(String, String, String)>, TunerError> {
    #[derive(Deserialize)]
    struct Saved {
        config: TuneConfig,
    }
    let mut out = Vec::new();
    for name in ["checkpoint.json", "result.json"] {
        let path = dir.join(name);
        if fs::symlink_metadata(&path).is_err() {
            continue;
        }
        let text = crate::files::read_input(&path, "a file of a `tune` run")?;
        let (hash, id) = match serde_json::from_str::<Saved>(&text) {
            Ok(saved) => {
                let hash = config_hash(&saved.config)?;
                let id = describe(&saved.config, &hash);
                (hash, id)
            }
            Err(_) => (String::new(), "unidentified: not a file this `tune` can read".into()),
        };
        out.push((name.to_string(), hash, id));
    }
    Ok(out)
}

/// The config hash a run with rounds started from (its `rounds.json`), if there is one.
fn started_from(dir: &Path) -> Option<String> {
    let state = crate::rounds::RoundsState::read(&dir.join(crate::rounds::ROUNDS_FILE)).ok()?;
    config_hash(&state.original).ok()
}

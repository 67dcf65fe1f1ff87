//! Counterexample-guided tuning: `tune` alternates CMA-ES on the current training set with a
//! falsification of its best feasible point, until the falsifier finds nothing.
//!
//! ```text
//! round 1:  CMA-ES on the drawn training set, search.budget evaluations, from the paper's gains
//!           falsify the best feasible point over the falsification box: a screening search
//!           (rounds.screen_budget runs), and when it finds nothing the full one (falsify.budget)
//!           none found by the full search → robust, stop
//! round r:  the worst `rounds.add` distinct counterexamples of round r−1 join the training set;
//!           CMA-ES warm-starts from round r−1's best point (σ0 = rounds.sigma0,
//!           rounds.budget evaluations); falsify again
//! stop:     no counterexample (robust), no feasible point (infeasible), or `rounds.max`
//!           rounds with counterexamples left (round limit: reported as a failure)
//! ```
//!
//! **Every round is a plain tuning problem.** The counterexamples added so far live in the
//! config (`counterexamples`), and so do the warm start (`search.x0`) and the round's budget and
//! σ0: a round's `checkpoint.json` describes it completely, so kill and `--resume` work inside
//! any round exactly as without rounds. What the config does not hold — the rounds already done
//! and the config the run started from — is in `rounds.json`, written after every round.
//!
//! **The falsification box** is the training box (`[scenarios]`) with the integration setting
//! added when the box does not state one: RK4 substeps log-uniform in [1, validation.substeps]
//! (1 is raised to the stable minimum, as for every config). A counterexample must be a
//! breach of the physics, not of a coarse integrator, and a tuning that only holds at the
//! training scenarios' substeps is not one the falsifier should pass.
//!
//! Each round's falsification uses `falsify.seed + round − 1`, so later rounds search afresh
//! rather than re-walk the same points; the paper's gains are falsified once, with the last
//! round's settings, for the report.

use std::path::Path;

use funnelbot_env::Uncertainty;
use serde::{Deserialize, Serialize};

use crate::error::TunerError;
use crate::falsify::{BreachKind, Evaluation, Falsification, FalsifySettings, MethodSummary};
use crate::files::write_atomic;
use crate::problem::{Problem, Tunable};
use crate::tune_config::TuneConfig;

/// How the rounds ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The last round's falsification found no counterexample within its budget.
    Robust,
    /// `rounds.max` rounds, and the last falsification still found counterexamples: a failure.
    RoundLimit,
    /// A round found no feasible point on its training set (nothing to falsify): a failure.
    Infeasible,
    /// `rounds.max = 0`: no falsification was run; the result is untested beyond its scenarios.
    NotFalsified,
}

impl Outcome {
    /// Whether the run delivered what `tune` promises (feasible and never out of the funnel in
    /// the falsifier's search); `NotFalsified` counts when the user switched the falsifier off.
    pub fn success(self) -> bool {
        matches!(self, Outcome::Robust | Outcome::NotFalsified)
    }

    pub fn describe(self) -> &'static str {
        match self {
            Outcome::Robust => "robust: the final falsification found no counterexample",
            Outcome::RoundLimit => "FAILED: counterexamples remain after the last round (rounds.max)",
            Outcome::Infeasible => "FAILED: a round found no feasible point",
            Outcome::NotFalsified => "not falsified (rounds.max = 0)",
        }
    }
}

/// A falsification as `result.json` and the report show it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FalsifySummary {
    pub evaluations: u64,
    /// Lowest spec robustness found (≤ 0: a spec breach).
    pub worst_robustness: f64,
    /// The worst evaluation's kind (`None`: it is no counterexample).
    pub worst_kind: Option<BreachKind>,
    /// Distinct counterexamples found.
    pub counterexamples: usize,
    /// Counterexamples per kind, in the order spec, controller funnel, rejected initial, divergence.
    pub by_kind: Vec<(BreachKind, usize)>,
    pub methods: Vec<MethodSummary>,
    /// The deviation of the worst evaluation: `falsify --config` with the searched config
    /// reproduces it, and the report plots the tuned gains on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst_deviation: Option<funnelbot_env::Deviation>,
    /// The same for an arm base: the worst evaluation's point, one value per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst_arm_deviation: Option<funnelbot_env::arm::ArmDeviation>,
    /// The seed it ran with.
    pub seed: u64,
    /// Wall time of this process's run of it (0 when it ran before a `--resume`). Not saved:
    /// result.json holds no timings, so a run and its resumed twin write the same bytes.
    #[serde(skip)]
    pub seconds: f64,
}

impl FalsifySummary {
    pub fn of<S: Tunable>(f: &Falsification<S::Point, S::Metrics>, seed: u64, seconds: f64) -> Self {
        let worst = S::store(String::new(), &f.worst.deviation);
        Self {
            evaluations: f.evaluations,
            worst_robustness: f.worst.robustness,
            worst_kind: f.worst.kind,
            counterexamples: f.counterexamples.len(),
            by_kind: BreachKind::ALL
                .into_iter()
                .map(|k| (k, f.counterexamples.iter().filter(|e| e.kind == Some(k)).count()))
                .filter(|(_, n)| *n > 0)
                .collect(),
            methods: f.methods.clone(),
            worst_deviation: worst.deviation,
            worst_arm_deviation: worst.arm_deviation,
            seed,
            seconds,
        }
    }

    /// One line: "none in 3000 runs (worst ρ +0.041)" or "5 counterexamples (spec 5) in 3000 runs (worst ρ −0.020)".
    pub fn line(&self) -> String {
        let kinds = self.by_kind.iter().map(|(k, n)| format!("{} {n}", k.name())).collect::<Vec<_>>().join(", ");
        if self.counterexamples == 0 {
            format!("none in {} runs (worst ρ {:+.4})", self.evaluations, self.worst_robustness)
        } else {
            format!(
                "{} counterexample(s) ({kinds}) in {} runs (worst ρ {:+.4})",
                self.counterexamples, self.evaluations, self.worst_robustness
            )
        }
    }
}

/// One round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Round {
    /// 1-based.
    pub round: usize,
    /// Training scenarios this round tuned on (nominal + drawn + counterexamples so far).
    pub training_scenarios: usize,
    /// CMA-ES evaluations of this round.
    pub evaluations: u64,
    /// Why this round's CMA-ES stopped (`Budget`, `Converged`, …; as `stop_reason` in
    /// result.json). Empty in a rounds.json written before the field existed.
    #[serde(default)]
    pub stop: String,
    pub feasible: bool,
    /// The round's best feasible objective (the least-violating point's when not feasible);
    /// infinite when nothing finite was found, written as `"inf"` like every non-finite number.
    #[serde(with = "funnelbot_cmaes::real")]
    pub objective: f64,
    /// The falsification of the round's best point (`None` when there was nothing to falsify).
    pub falsification: Option<FalsifySummary>,
    /// Names of the counterexamples added to the training set after this round.
    pub added: Vec<String>,
}

impl Round {
    /// How the run ended if this was its last round (`None`: another round follows).
    pub fn outcome(&self, max_rounds: usize) -> Option<Outcome> {
        match &self.falsification {
            _ if !self.feasible => Some(Outcome::Infeasible),
            None => Some(Outcome::NotFalsified),
            Some(f) if f.counterexamples == 0 => Some(Outcome::Robust),
            Some(_) if self.round >= max_rounds => Some(Outcome::RoundLimit),
            Some(_) => None,
        }
    }
}

/// `rounds.json`: the config the run started from, the rounds done so far, and the config of
/// the round that follows them.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundsState {
    pub original: TuneConfig,
    pub rounds: Vec<Round>,
    /// The next round's config, written with the round before it. A run killed between that
    /// write and the next round's first checkpoint resumes from this, not from the old
    /// checkpoint (whose round is done).
    pub next: Option<TuneConfig>,
    /// Set once the run has written all its outputs (the last write of a run): `--resume` of a
    /// finished run reports it and exits with its code, with no rollout (and, on a cluster,
    /// without joining it).
    pub finished: Option<Finished>,
}

/// How a finished run ended: its exit code and its one-line summary.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Finished {
    pub exit_code: u8,
    pub summary: String,
}

/// The file around a [`RoundsState`]: its format version and the hash of its content, both
/// checked on `--resume` (an edited rounds.json would change the resumed run without a trace).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RoundsFile {
    version: u32,
    /// FNV-1a (64 bits, hex) of the state's compact JSON.
    content_hash: String,
    state: RoundsState,
}

/// Format version of `rounds.json`; a file of any other version is refused. 1: `{version,
/// content_hash, state}` (before it, the bare state, without a version); 2: the state's
/// `finished`.
pub const ROUNDS_VERSION: u32 = 2;

pub const ROUNDS_FILE: &str = "rounds.json";

/// [`crate::files::fnv_hex`] of a state's compact JSON.
fn content_hash(state: &RoundsState) -> Result<String, TunerError> {
    let json = serde_json::to_vec(state).map_err(|e| TunerError::serialize(ROUNDS_FILE, e))?;
    Ok(crate::files::fnv_hex(&json))
}

impl RoundsState {
    pub fn new(original: TuneConfig) -> Self {
        Self { original, rounds: Vec::new(), next: None, finished: None }
    }

    /// The state of an interrupted run, or a fresh one for `config` when the run had not
    /// finished its first round. The file is checked whole: its version, the hash of its whole
    /// content (so an edit of `next`, of `original` or of a round is refused) and rounds numbered
    /// 1..n; a mismatch is [`TunerError::Checkpoint`] naming the file and the field.
    pub fn load_or_new(dir: &Path, config: &TuneConfig) -> Result<Self, TunerError> {
        let path = dir.join(ROUNDS_FILE);
        if std::fs::symlink_metadata(&path).is_err() {
            return Ok(Self::new(config.clone()));
        }
        Self::read(&path)
    }

    /// Read and check a `rounds.json` (see [`RoundsState::load_or_new`]).
    pub fn read(path: &Path) -> Result<Self, TunerError> {
        let refuse = |field: &str, value: String, expected: String| TunerError::Checkpoint {
            path: path.to_path_buf(),
            field: field.into(),
            value,
            expected,
        };
        let text = crate::files::read_input(path, "the rounds.json of a `tune --out DIR` run")?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| refuse("(document)", e.to_string(), "a JSON object written by `tune` (rounds.json)".into()))?;
        let expected_version = format!("{ROUNDS_VERSION} (written by this `tune`; start a new run)");
        match value.get("version") {
            None => {
                return Err(refuse("version", "missing (an unversioned, older rounds.json)".into(), expected_version));
            }
            Some(v) if v.as_u64() != Some(u64::from(ROUNDS_VERSION)) => {
                return Err(refuse("version", v.to_string(), expected_version));
            }
            Some(_) => {}
        }
        let file: RoundsFile = serde_json::from_value(value)
            .map_err(|e| refuse("(document)", e.to_string(), format!("a version {ROUNDS_VERSION} rounds.json")))?;
        let hash = content_hash(&file.state)?;
        if file.content_hash != hash {
            return Err(refuse(
                "content_hash",
                file.content_hash,
                format!("{hash}, the hash of the file's content: it was edited after `tune` wrote it"),
            ));
        }
        let state = file.state;
        for (k, r) in state.rounds.iter().enumerate() {
            if r.round != k + 1 {
                return Err(refuse(&format!("rounds[{}].round", k + 1), r.round.to_string(), format!("{}", k + 1)));
            }
        }
        Ok(state)
    }

    pub fn save(&self, dir: &Path) -> Result<(), TunerError> {
        let file = RoundsFile { version: ROUNDS_VERSION, content_hash: content_hash(self)?, state: self.clone() };
        let json = serde_json::to_vec_pretty(&file).map_err(|e| TunerError::serialize(ROUNDS_FILE, e))?;
        write_atomic(&dir.join(ROUNDS_FILE), &json)
    }
}

/// The falsification box of a problem (module docs).
pub fn falsification_box<S: Tunable>(problem: &Problem<S>) -> Uncertainty {
    let mut u = problem.config.scenarios.uncertainty.clone();
    if u.substeps.is_none() {
        u.substeps = Some([1, problem.config.validation.substeps.max(1)]);
    }
    u
}

/// The falsifier's settings for round `round` (1-based): the full search.
pub fn round_settings(config: &TuneConfig, round: usize) -> FalsifySettings {
    FalsifySettings { seed: config.falsify.seed.wrapping_add(round as u64 - 1), ..config.falsify.clone() }
}

/// The round's screening search (the full one's settings with `rounds.screen_budget`), or
/// `None` when the screening budget is not smaller than the full one.
pub fn screen_settings(config: &TuneConfig, round: usize) -> Option<FalsifySettings> {
    let full = round_settings(config, round);
    (config.rounds.screen_budget < full.budget)
        .then_some(FalsifySettings { budget: config.rounds.screen_budget, ..full })
}

/// Two counterexamples closer than this in every coordinate of the unit cube count as the same
/// weakness when a round picks what joins the training set.
pub const DISTINCT_DISTANCE: f64 = 0.25;

/// Indices of the first `n` points of `worst_first` (points of the unit cube, worst first) that
/// are pairwise at least [`DISTINCT_DISTANCE`] apart in L∞; when fewer are that far apart, the
/// worst of the rest fill up to `n`. In pick order.
///
/// Why: the local CMA-ES restarts leave dozens of near-copies of each weakness at the top of the
/// list; training on four copies of one corner removes one weakness per round, four distinct ones
/// remove up to four.
pub fn distinct_worst(worst_first: &[&[f64]], n: usize) -> Vec<usize> {
    let far = |a: &[f64], b: &[f64]| a.iter().zip(b).any(|(x, y)| (x - y).abs() >= DISTINCT_DISTANCE);
    let mut picked: Vec<usize> = Vec::with_capacity(n);
    for (i, u) in worst_first.iter().enumerate() {
        if picked.len() < n && picked.iter().all(|&p| far(worst_first[p], u)) {
            picked.push(i);
        }
    }
    for i in 0..worst_first.len() {
        if picked.len() < n && !picked.contains(&i) {
            picked.push(i);
        }
    }
    picked
}

/// Indices of `worst_first` taken one kind at a time, in turn (spec, controller funnel, refused
/// initial error, divergence; each kind worst first), so the first picks cover every kind found.
pub fn interleave_by_kind<P, M>(worst_first: &[Evaluation<P, M>]) -> Vec<usize> {
    let mut queues: Vec<std::collections::VecDeque<usize>> = BreachKind::ALL
        .iter()
        .map(|&k| (0..worst_first.len()).filter(|&i| worst_first[i].kind == Some(k)).collect())
        .collect();
    let mut order = Vec::with_capacity(worst_first.len());
    while queues.iter().any(|q| !q.is_empty()) {
        order.extend(queues.iter_mut().filter_map(|q| q.pop_front()));
    }
    order
}

/// The config of the next round: the `rounds.add` worst distinct counterexamples
/// ([`distinct_worst`]) join the training set,
/// CMA-ES warm-starts from `x` with the rounds' budget and σ0. Returns it and the names added.
pub fn next_round<S: Tunable>(
    config: &TuneConfig,
    round: usize,
    x: &[f64],
    f: &Falsification<S::Point, S::Metrics>,
) -> (TuneConfig, Vec<String>) {
    let mut next = config.clone();
    let mut names = Vec::new();
    // Every kind gets its turn: ordered by ρ alone, the spec breaches would crowd out the
    // controller-funnel exits (whose spec ρ is positive), however many of those there are.
    let order = interleave_by_kind(&f.counterexamples);
    // The noise seed is no distance: two draws of one corner with other seeds are one weakness.
    let physical: Vec<usize> =
        (0..f.dimensions.len()).filter(|&j| f.dimensions[j] != crate::falsify::SEED_DIMENSION).collect();
    let points: Vec<Vec<f64>> =
        order.iter().map(|&i| physical.iter().map(|&j| f.counterexamples[i].u[j]).collect()).collect();
    let points: Vec<&[f64]> = points.iter().map(Vec::as_slice).collect();
    for (k, i) in distinct_worst(&points, config.rounds.add).into_iter().enumerate() {
        let e = &f.counterexamples[order[i]];
        let name = format!("counterexample-{round}-{}", k + 1);
        names.push(name.clone());
        next.counterexamples.push(S::store(name, &e.deviation));
    }
    next.search.x0 = Some(x.to_vec());
    next.search.budget = config.rounds.budget;
    next.search.sigma0 = config.rounds.sigma0;
    (next, names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::falsify::TwoLink;
    use crate::tune_config::RoundsConfig;

    #[test]
    fn bad_round_settings_name_the_field() {
        for (bad, field) in [
            (RoundsConfig { max: 101, ..Default::default() }, "rounds.max"),
            (RoundsConfig { add: 0, ..Default::default() }, "rounds.add"),
            (RoundsConfig { budget: 0, ..Default::default() }, "rounds.budget"),
            (RoundsConfig { screen_budget: 0, ..Default::default() }, "rounds.screen_budget"),
            (RoundsConfig { sigma0: f64::NAN, ..Default::default() }, "rounds.sigma0"),
            (RoundsConfig { sigma0: 0.0, ..Default::default() }, "rounds.sigma0"),
        ] {
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        RoundsConfig::default().validate().unwrap();
    }

    #[test]
    fn the_falsification_box_adds_the_integration_setting() {
        let problem = Problem::<TwoLink>::new(TuneConfig::default()).unwrap();
        let u = falsification_box(&problem);
        assert_eq!(u.substeps, Some([1, problem.config.validation.substeps]));
        assert!(u.dimensions().iter().any(|d| d.name == "substeps"));
        let mut given = TuneConfig::default();
        given.scenarios.uncertainty.substeps = Some([4, 4]);
        assert_eq!(falsification_box(&Problem::<TwoLink>::new(given).unwrap()).substeps, Some([4, 4]));
    }

    #[test]
    fn near_copies_of_one_weakness_are_skipped_then_fill_up() {
        let (a, a2, b, c) = ([0.0, 0.0], [0.1, 0.2], [0.0, 0.3], [0.9, 0.9]);
        let worst_first: [&[f64]; 4] = [&a, &a2, &b, &c];
        assert_eq!(distinct_worst(&worst_first, 2), vec![0, 2]);
        assert_eq!(distinct_worst(&worst_first, 3), vec![0, 2, 3]);
        assert_eq!(distinct_worst(&worst_first, 4), vec![0, 2, 3, 1], "the near copy fills up last");
        assert_eq!(distinct_worst(&worst_first, 9).len(), 4);
        assert!(distinct_worst(&[], 3).is_empty());
    }

    #[test]
    fn every_kind_takes_its_turn() {
        use crate::falsify::Method;
        use funnelbot_env::{Deviation, Metrics};
        let e = |kind| Evaluation {
            method: Method::Corners,
            u: vec![0.0],
            deviation: Deviation::default(),
            robustness: 0.0,
            kind: Some(kind),
            metrics: Metrics::default(),
            score: 0.0,
        };
        let (s, c, d) = (BreachKind::Spec, BreachKind::ControllerFunnel, BreachKind::Divergence);
        let worst_first = [e(s), e(s), e(c), e(c), e(c), e(d)];
        assert_eq!(interleave_by_kind(&worst_first), vec![0, 2, 5, 1, 3, 4]);
        assert!(interleave_by_kind::<Deviation, Metrics>(&[]).is_empty());
    }
}

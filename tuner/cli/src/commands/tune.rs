//! `tune`: find the gains and funnel that use the least torque while never leaving the spec
//! funnel, on every scenario. With no arguments: PCC on the paper's §4.2 sine experiment.

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::ThreadArgs;
use crate::report::{Assessment, Robustness, TuneResult, assemble, fair_comparison, write_all};
use funnelbot_cmaes::CmaEs;
use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::Evaluator;
use funnelbot_tuner::falsify::{AnyArm, Falsification, FalsifySettings, Subject, TwoLink, certify, falsify};
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::rounds::{
    FalsifySummary, Finished, Outcome, Round, RoundsState, falsification_box, next_round, round_settings,
    screen_settings,
};
use funnelbot_tuner::run::best_point;
use funnelbot_tuner::run::{
    Claim, claim_dir, evaluate, evaluate_paper, load_checkpoint, new_solver, optimise, resume_solver,
};
use funnelbot_tuner::tune_config::{Family, TuneConfig};

use crate::tuned::Reported;

/// Tune PCC / SMC / FSMC for minimum torque subject to never breaching the funnel.
/// `--controller pcc|smc|fsmc`, listed in `--help` and in clap's error for anything else.
fn family_parser() -> impl clap::builder::TypedValueParser<Value = Family> {
    use clap::builder::{PossibleValuesParser, TypedValueParser};
    PossibleValuesParser::new(Family::ALL.map(Family::name))
        .map(|name| Family::from_name(&name).expect("a listed name"))
}

#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    /// Tuning config (TOML; every key optional; `tune --dump-config` prints the defaults).
    #[arg(long, value_name = "tune.toml")]
    config: Option<PathBuf>,
    /// Controller family (overrides the config).
    #[arg(long, value_parser = family_parser())]
    controller: Option<Family>,
    /// An n-joint arm of your own to tune (an `arm.toml`, as `simulate --arm` reads it): its
    /// tables become the tuning config's `[arm]` (give no `base` then).
    #[arg(long, value_name = "arm.toml")]
    arm: Option<PathBuf>,
    /// CMA-ES evaluations of the first round (overrides search.budget; later rounds use
    /// rounds.budget).
    #[arg(long)]
    budget: Option<u64>,
    /// CMA-ES seed (overrides search.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Simulations of each round's worst-case search (overrides falsify.budget): more is more
    /// confidence in "never out of the funnel", at more time.
    #[arg(long, value_name = "N")]
    falsify_budget: Option<u64>,
    /// Most counterexample rounds (overrides rounds.max; 0 switches the falsifier off).
    #[arg(long, value_name = "N")]
    rounds: Option<usize>,
    #[command(flatten)]
    threads: ThreadArgs,
    /// Output directory (default out/tune, or out/compare with --compare).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Continue an interrupted run from DIR/checkpoint.json (its config is used as saved).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "controller", "arm", "budget", "seed", "falsify_budget", "rounds", "compare", "fresh"])]
    resume: Option<PathBuf>,
    /// Delete the files of another run found in the output directory before starting (without
    /// it, such a directory is refused).
    #[arg(long)]
    fresh: bool,
    /// Tune all three families on the same problem and table the least feasible torque of each.
    #[arg(long)]
    compare: bool,
    /// Print the tuning config with every default explicit (parameters included) and exit.
    #[arg(long)]
    dump_config: bool,
    /// Stop after this many generations, as if killed after that checkpoint (for testing resume).
    #[arg(long, hide = true)]
    stop_after_generations: Option<u64>,
    /// The counterexample round `--stop-after-generations` counts in (for testing resume).
    #[arg(long, hide = true, default_value_t = 1)]
    stop_in_round: usize,
    /// Stop once this round is recorded, as if killed there: before the next round's first
    /// checkpoint, or before the report when it was the last round (for testing resume).
    #[arg(long, hide = true)]
    stop_after_round: Option<usize>,
}

/// Where a test run stops as if killed (the hidden flags).
#[derive(Clone, Copy, Default)]
struct StopAt {
    generations: Option<u64>,
    in_round: usize,
    after_round: Option<usize>,
}

fn load(args: &Args) -> Result<TuneConfig, TunerError> {
    let mut cfg = match &args.config {
        None => TuneConfig::default(),
        Some(path) => {
            let text = funnelbot_tuner::files::read_input(path, "a tune.toml (TOML tuning config)")?;
            TuneConfig::from_toml(&text, path)?
        }
    };
    if let Some(path) = &args.arm {
        let text = funnelbot_tuner::files::read_input(path, "an arm config (arm.toml, a TOML file)")?;
        // Checked as written first, so an error names the file and its line.
        let name = path.display().to_string();
        let source = [funnelbot_env::ConfigText { name: &name, text: &text }];
        funnelbot_env::arm::ArmConfig::from_sources(None, &source, &[] as &[String])?;
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| TunerError::Parse {
            path: path.clone(),
            message: e.to_string().trim().to_string(),
        })?;
        cfg.arm = Some(table);
    }
    if let Some(c) = args.controller {
        cfg = cfg.for_family(c);
    }
    if let Some(b) = args.budget {
        cfg.search.budget = b;
    }
    if let Some(s) = args.seed {
        cfg.search.seed = s;
    }
    if let Some(b) = args.falsify_budget {
        cfg.falsify.budget = b;
    }
    if let Some(r) = args.rounds {
        cfg.rounds.max = r;
    }
    Ok(cfg)
}

struct Summary {
    family: &'static str,
    feasible: bool,
    objective: f64,
    unit: &'static str,
    held_out_breaches: usize,
    held_out: usize,
    paper_breaches: usize,
    /// Nominal ∫‖τ‖²dt relative to the minimum-torque benchmark.
    gap: Option<f64>,
    outcome: Outcome,
    /// The final falsification of the tuned and of the paper's gains (one line each).
    falsified: Option<String>,
    paper_falsified: Option<String>,
    /// The tuned gains' certificate, one line.
    certificate: Option<String>,
}

impl Summary {
    fn of<P, M>(result: &TuneResult<P, M>) -> Self {
        Summary {
            family: result.controller,
            feasible: result.feasible,
            objective: result.fitness.objective,
            unit: result.objective_unit,
            held_out_breaches: result.tuned.held_out.breaches(),
            held_out: result.tuned.held_out.scenarios.len(),
            paper_breaches: result.paper.held_out.breaches(),
            gap: result.benchmark.as_ref().and_then(|b| b.gap),
            outcome: result.robustness.outcome,
            falsified: result.robustness.tuned.as_ref().map(|f| f.line()),
            paper_falsified: result.robustness.paper.as_ref().map(|f| f.line()),
            certificate: result.robustness.certificate.as_ref().map(|c| {
                format!(
                    "P(breach) ≤ {:.2e} at 1 − {:.0e} ({} draws, {} failures)",
                    c.breach_probability_bound, c.delta, c.draws, c.failures
                )
            }),
        }
    }

    /// The exit code: 0 feasible and robust (or not falsified), 1 no feasible point, 3
    /// counterexamples remain after the last round (as `falsify`'s 3).
    fn exit_code(&self) -> u8 {
        match (self.feasible, self.outcome) {
            (false, _) | (_, Outcome::Infeasible) => 1,
            (true, Outcome::RoundLimit) => 3,
            _ => 0,
        }
    }
}

/// One round's CMA-ES, with a progress bar; `None` when interrupted (`--stop-after-generations`).
fn search<S: Reported>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    solver: CmaEs,
    dir: &std::path::Path,
    round: usize,
    stop_after: Option<u64>,
) -> Result<Option<CmaEs>, TunerError> {
    let budget = problem.config.search.budget;
    let bar = ProgressBar::new(budget).with_style(
        ProgressStyle::with_template("{prefix} [{bar:28}] {pos}/{len} evals  {msg}  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("tune {} round {round}", problem.config.controller.name()));
    bar.set_position(solver.evaluations().min(budget));
    let solver = optimise(problem, evaluator, solver, dir, stop_after, &mut |s| {
        if let Some(g) = s.history().last() {
            bar.set_position(g.evaluations.min(budget));
            let best = g
                .best_feasible_objective
                .map_or("none yet".into(), |b| format!("{b:.4} {}", problem.config.objective.unit()));
            bar.set_message(format!(
                "gen {} | best feasible {best} | feasible {:.0}% | σ {:.3}",
                g.generation + 1,
                100.0 * g.feasible_fraction,
                g.sigma
            ));
        }
    })?;
    bar.finish_and_clear();
    if solver.stop_reason().is_none() {
        eprintln!("stopped after {} generations; continue with --resume {}", solver.generations(), dir.display());
        return Ok(None);
    }
    Ok(Some(solver))
}

/// A falsification of one kind of arm and its summary for result.json.
type Found<S> = (Falsification<<S as Subject>::Point, <S as Subject>::Metrics>, FalsifySummary);

/// Falsify `config` over the problem's falsification box, with a progress bar.
fn falsify_with_bar<S: Reported>(
    config: &S::Config,
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    settings: &FalsifySettings,
    label: &str,
) -> Result<Found<S>, TunerError> {
    let bar = ProgressBar::new(settings.budget).with_style(
        ProgressStyle::with_template("{prefix} [{bar:28}] {pos}/{len} runs  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    let started = Instant::now();
    let f = falsify::<S>(config, &falsification_box(problem), settings, evaluator, &mut |n| bar.set_position(n))?;
    bar.finish_and_clear();
    let summary = FalsifySummary::of::<S>(&f, settings.seed, started.elapsed().as_secs_f64());
    Ok((f, summary))
}

/// The statistical certificate of the final point `x` over the falsification box (`[certify]`);
/// `None` when it is off or `x` is not a valid candidate (no feasible point).
fn certify_final<S: Reported>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    x: &[f64],
) -> Result<Option<crate::report::CertificateSummary>, TunerError> {
    let c = &problem.config.certify;
    let Some(candidate) = c.enabled.then(|| problem.candidate_config(x).ok()).flatten() else { return Ok(None) };
    let settings = c.settings();
    let bar = ProgressBar::new(settings.draws()).with_style(
        ProgressStyle::with_template("{prefix} [{bar:28}] {pos}/{len} draws  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("certify tuned gains");
    let started = Instant::now();
    let cert =
        certify::<S>(&candidate, &falsification_box(problem), &settings, evaluator, &mut |n| bar.set_position(n))?;
    bar.finish_and_clear();
    Ok(Some(crate::report::CertificateSummary::of(&cert, started.elapsed().as_secs_f64())))
}

/// A round's falsification of its best point `x`: a screening search first, and the full one
/// when the screening finds nothing (only a full search may call a point robust; see `rounds`).
fn falsify_round<S: Reported>(
    problem: &Problem<S>,
    evaluator: &dyn Evaluator,
    x: &[f64],
    round: usize,
) -> Result<Found<S>, TunerError> {
    let candidate = problem.candidate_config(x)?;
    if let Some(screen) = screen_settings(&problem.config, round) {
        let found = falsify_with_bar(&candidate, problem, evaluator, &screen, &format!("screen round {round}"))?;
        if !found.0.counterexamples.is_empty() {
            return Ok(found);
        }
    }
    let settings = round_settings(&problem.config, round);
    falsify_with_bar(&candidate, problem, evaluator, &settings, &format!("falsify round {round}"))
}

fn tune_one<S: Reported>(
    config: TuneConfig,
    evaluator: &dyn Evaluator,
    dir: &std::path::Path,
    claim: Claim,
    threads: usize,
    stop: StopAt,
) -> Result<Option<Summary>, TunerError> {
    let start = Instant::now();
    // The rounds done so far (an interrupted run's, on --resume) and the config the run began with.
    let state =
        if claim == Claim::Resume { RoundsState::load_or_new(dir, &config)? } else { RoundsState::new(config.clone()) };
    let problem = S::problem(config)?;
    let _lock = claim_dir(dir, &problem, claim)?;
    let Some(done) = run_rounds(problem, state, evaluator, dir, claim == Claim::Resume, stop)? else {
        return Ok(None);
    };
    let (result, bench) = assess(&done, evaluator)?;
    write_all(dir, &done.problem, &result, &done.x, bench.as_ref(), start.elapsed().as_secs_f64(), threads)?;
    let summary = Summary::of(&result);
    let line = result_line(&result);
    eprintln!("{line}; wrote {}", dir.join("report.md").display());
    // The run's last write: from here `--resume` reports this line and exits with this code.
    let mut state = done.state;
    state.finished = Some(Finished { exit_code: summary.exit_code(), summary: line });
    state.save(dir)?;
    Ok(Some(summary))
}

/// [`tune_one`] for the kind of arm the config's base is ([`TuneConfig::is_arm`]).
fn tune_routed(
    config: TuneConfig,
    evaluator: &dyn Evaluator,
    dir: &std::path::Path,
    claim: Claim,
    threads: usize,
    stop: StopAt,
) -> Result<Option<Summary>, TunerError> {
    if config.is_arm() {
        tune_one::<AnyArm>(config, evaluator, dir, claim, threads, stop)
    } else {
        tune_one::<TwoLink>(config, evaluator, dir, claim, threads, stop)
    }
}

/// `--resume` of a run that wrote all its outputs: its summary line and exit code, read from
/// its (hash-checked) rounds.json, when the directory holds one run (as for any resume), the
/// rounds end with the checkpoint's config, and its result.json and report.md are still there;
/// `None` when the run has work left (or its outputs were removed: the last step is redone).
fn finished_run<S: Reported>(dir: &std::path::Path, config: &TuneConfig) -> Result<Option<Finished>, TunerError> {
    let problem = S::problem(config.clone())?;
    let _lock = claim_dir(dir, &problem, Claim::Resume)?;
    let state = RoundsState::load_or_new(dir, config)?;
    let Some(finished) = state.finished else { return Ok(None) };
    let last = S::problem(state.next.unwrap_or(state.original))?;
    let outputs = ["result.json", "report.md"].iter().all(|f| std::fs::symlink_metadata(dir.join(f)).is_ok());
    Ok((outputs && last.config == problem.config).then_some(finished))
}

/// What the counterexample rounds end with: the last round's problem and solver, its best
/// point, how the rounds ended and the final falsification of that point.
struct RoundsDone<S: Reported> {
    problem: Problem<S>,
    state: RoundsState,
    solver: CmaEs,
    x: Vec<f64>,
    outcome: Outcome,
    final_falsification: Option<FalsifySummary>,
}

/// Search, falsify, add the counterexamples, search again, until a round ends the run
/// ([`Round::outcome`]); resumes where an interrupted run stopped. `None`: stopped on request
/// (`stop`) or interrupted, with the state saved for `--resume`.
fn run_rounds<S: Reported>(
    mut problem: Problem<S>,
    mut state: RoundsState,
    evaluator: &dyn Evaluator,
    dir: &std::path::Path,
    mut resume: bool,
    stop: StopAt,
) -> Result<Option<RoundsDone<S>>, TunerError> {
    // Killed between a round's end and the next round's first checkpoint: the checkpoint is
    // the finished round's, rounds.json holds the next round's config.
    if let Some(next) = state.next.as_ref().filter(|next| resume && **next != problem.config) {
        problem = S::problem(next.clone())?;
        resume = false;
    }
    // Killed after the last round was recorded: report it (the checkpoint holds its best point).
    let finished = match state.rounds.last() {
        Some(last) if resume => last.outcome(problem.config.rounds.max).map(|o| (o, last.falsification.clone())),
        _ => None,
    };
    let (solver, x, outcome, final_falsification) = if let Some((outcome, falsification)) = finished {
        let solver = resume_solver(&problem, dir)?;
        let (x, _, _) = best_point(&solver);
        (solver, x, outcome, falsification)
    } else {
        loop {
            let round = state.rounds.len() + 1;
            let solver = if resume { resume_solver(&problem, dir)? } else { new_solver(&problem)? };
            resume = false;
            let stop_after = stop.generations.filter(|_| round == stop.in_round);
            let Some(solver) = search(&problem, evaluator, solver, dir, round, stop_after)? else { return Ok(None) };
            let (x, fitness, feasible) = best_point(&solver);
            let mut record = Round {
                round,
                training_scenarios: problem.scenarios.len(),
                evaluations: solver.evaluations(),
                stop: crate::report::stop_reason(&solver),
                feasible,
                objective: fitness.objective,
                falsification: None,
                added: Vec::new(),
            };
            let max_rounds = problem.config.rounds.max;
            let falsified =
                if max_rounds > 0 && feasible { Some(falsify_round(&problem, evaluator, &x, round)?) } else { None };
            record.falsification = falsified.as_ref().map(|(_, summary)| summary.clone());
            // The last round (Round::outcome decides, as it does on --resume): record it and report.
            let (f, summary) = match (record.outcome(max_rounds), falsified) {
                (None, Some(found)) => found,
                (Some(outcome), _) => {
                    let summary = record.falsification.clone();
                    state.rounds.push(record);
                    state.save(dir)?;
                    if stop.after_round == Some(round) {
                        eprintln!("stopped after the last round {round}; continue with --resume {}", dir.display());
                        return Ok(None);
                    }
                    break (solver, x, outcome, summary);
                }
                (None, None) => unreachable!("Round::outcome is Some for a round without a falsification"),
            };
            let (next, added) = next_round::<S>(&problem.config, round, &x, &f);
            eprintln!(
                "round {round}: {} {:.4} {}; falsification: {}; adding {} counterexample(s)",
                problem.config.objective.label(),
                fitness.objective,
                problem.config.objective.unit(),
                summary.line(),
                added.len()
            );
            record.added = added;
            state.rounds.push(record);
            problem = S::problem(next)?;
            state.next = Some(problem.config.clone());
            state.save(dir)?;
            if stop.after_round == Some(round) {
                eprintln!("stopped after round {round}; continue with --resume {}", dir.display());
                return Ok(None);
            }
        }
    };
    Ok(Some(RoundsDone { problem, state, solver, x, outcome, final_falsification }))
}

/// The tuned and the paper's gains on the training and held-out scenarios, the paper gains'
/// falsification (same seed as the tuned gains' final one) and the benchmark, as one result.
#[allow(clippy::type_complexity)]
fn assess<S: Reported>(
    done: &RoundsDone<S>,
    evaluator: &dyn Evaluator,
) -> Result<(TuneResult<S::Point, S::Metrics>, Option<crate::benchmark::Benchmark>), TunerError> {
    let RoundsDone { problem, state, solver, x, outcome, final_falsification } = done;
    let paper_falsification = match &final_falsification {
        Some(t) => {
            let settings = FalsifySettings { seed: t.seed, ..problem.config.falsify.clone() };
            Some(falsify_with_bar(&problem.paper, problem, evaluator, &settings, "falsify paper gains")?.1)
        }
        None => None,
    };
    let certificate = certify_final(problem, evaluator, x)?;
    let robustness = Robustness {
        outcome: *outcome,
        falsification_box: falsification_box(problem),
        tuned: final_falsification.clone(),
        paper: paper_falsification,
        certificate,
    };
    let tuned = Assessment {
        training: evaluate(problem, evaluator, x, false)?,
        held_out: evaluate(problem, evaluator, x, true)?,
    };
    let paper = Assessment {
        training: evaluate_paper(problem, evaluator, false)?,
        held_out: evaluate_paper(problem, evaluator, true)?,
    };
    if problem.config.benchmark.enabled && !problem.config.is_arm() {
        eprintln!("solving the minimum-torque benchmark on the nominal scenario...");
    }
    let bench = S::benchmark(problem, x)?;
    let result = assemble(
        problem,
        solver,
        tuned,
        paper,
        bench.as_ref().map(|b| b.summary.clone()),
        state.rounds.clone(),
        robustness,
    );
    Ok((result, bench))
}

/// The run's one-line summary.
fn result_line<P, M: funnelbot_tuner::problem::TuneMetrics>(result: &TuneResult<P, M>) -> String {
    let feasible = result.feasible;
    let (n, t_rms, p_rms) = fair_comparison(result);
    format!(
        "{}: {} {} = {:.4} {} after {} evaluations; {}{}; held-out breaches: tuned {}/{}, paper {}/{}{}{}",
        result.controller,
        if feasible { "best feasible" } else { "NO FEASIBLE POINT; least violating" },
        result.objective,
        result.fitness.objective,
        result.objective_unit,
        result.rounds.iter().map(|r| r.evaluations).sum::<u64>().max(result.evaluations),
        match &result.robustness.tuned {
            Some(f) => format!("{}; final falsification: {}", result.robustness.outcome.describe(), f.line()),
            None => result.robustness.outcome.describe().to_string(),
        },
        match &result.robustness.certificate {
            Some(c) => format!(
                "; certificate: P(breach) ≤ {:.2e} at confidence 1 − {:.0e} ({} draws, {} failures)",
                c.breach_probability_bound, c.delta, c.draws, c.failures
            ),
            None => String::new(),
        },
        result.tuned.held_out.breaches(),
        result.tuned.held_out.scenarios.len(),
        result.paper.held_out.breaches(),
        result.paper.held_out.scenarios.len(),
        if n > 0 {
            format!("; RMS ‖τ‖ where the paper does not breach: tuned {t_rms:.3} vs paper {p_rms:.3} N·m")
        } else {
            String::new()
        },
        match result.benchmark.as_ref() {
            Some(b) => match (b.cost, b.gap) {
                (Some(c), Some(g)) => format!("; benchmark ∫‖τ‖²dt {c:.3}, tuned gap {:+.1} %", 100.0 * g),
                (Some(c), None) => format!("; benchmark ∫‖τ‖²dt {c:.3}"),
                _ => format!("; benchmark {}", b.status),
            },
            None => String::new(),
        },
    )
}

/// The exit code of a run that did not fail with an error.
fn run(args: Args, evaluator: &dyn Evaluator) -> Result<u8, TunerError> {
    let pool = args.threads.pool()?;
    let threads = pool.current_num_threads();
    let stop = StopAt {
        generations: args.stop_after_generations,
        in_round: args.stop_in_round,
        after_round: args.stop_after_round,
    };
    if let Some(dir) = &args.resume {
        let config = load_checkpoint(dir)?.config;
        if args.dump_config {
            print!("{}", toml::to_string(&config).map_err(|e| TunerError::serialize("the tuning config", e))?);
            return Ok(0);
        }
        let finished = if config.is_arm() {
            finished_run::<AnyArm>(dir, &config)?
        } else {
            finished_run::<TwoLink>(dir, &config)?
        };
        if let Some(finished) = finished {
            eprintln!("{}: finished already, nothing to resume; its summary: {}", dir.display(), finished.summary);
            return Ok(finished.exit_code);
        }
        let out = args.out.clone().unwrap_or_else(|| dir.clone());
        if out != *dir {
            return Err(TunerError::Usage("--resume DIR writes into DIR; drop --out".into()));
        }
        return pool
            .install(|| tune_routed(config, evaluator, dir, Claim::Resume, threads, stop))
            .map(|s| s.map_or(0, |s| s.exit_code()));
    }
    let config = load(&args)?;
    if args.dump_config {
        let (mut c, params) = if config.is_arm() {
            let problem = AnyArm::problem(config)?;
            (problem.config, problem.params)
        } else {
            let problem = TwoLink::problem(config)?;
            (problem.config, problem.params)
        };
        c.search.params = params;
        print!("{}", toml::to_string(&c).map_err(|e| TunerError::serialize("the tuning config", e))?);
        return Ok(0);
    }
    let claim = if args.fresh { Claim::Fresh } else { Claim::New };
    if !args.compare {
        let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out/tune"));
        return pool
            .install(|| tune_routed(config, evaluator, &dir, claim, threads, stop))
            .map(|s| s.map_or(0, |s| s.exit_code()));
    }
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out/compare"));
    if config.is_arm() {
        return Err(TunerError::invalid(
            "base",
            format!("\"{}\" with --compare", config.base.as_deref().unwrap_or_default()),
            "a 2-link base: --compare tunes every family on its paper preset, and the arm presets are PCC only (tune an arm family by family with its own base)",
        ));
    }
    let mut rows = Vec::new();
    for family in Family::ALL {
        let c = config.clone().for_family(family);
        if let Some(row) = pool.install(|| {
            tune_one::<TwoLink>(c, evaluator, &dir.join(family.name()), claim, threads, StopAt::default())
        })? {
            rows.push(row);
        }
    }
    let mut md = String::from(
        "# Price of honouring the funnel, per controller\n\nEach family tuned on the same spec funnel, scenarios, budget and counterexample rounds (`tune --compare`); every result faces the same worst-case search (the final falsification), and the paper's gains the same one.\n\n| controller | feasible | least feasible objective | outcome | final falsification (tuned) | certificate (tuned) | falsification (paper gains) | held-out breaches (tuned) | held-out breaches (paper gains) | nominal gap to the minimum-torque benchmark |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {}/{} | {}/{} | {} |\n",
            r.family,
            if r.feasible { "yes" } else { "no" },
            if r.feasible { format!("{:.4} {}", r.objective, r.unit) } else { "—".into() },
            r.outcome.describe(),
            r.falsified.as_deref().unwrap_or("—"),
            r.certificate.as_deref().unwrap_or("—"),
            r.paper_falsified.as_deref().unwrap_or("—"),
            r.held_out_breaches,
            r.held_out,
            r.paper_breaches,
            r.held_out,
            r.gap.map_or("—".into(), |g| format!("{:+.1} %", 100.0 * g))
        ));
    }
    funnelbot_tuner::files::write_atomic(&dir.join("compare.md"), md.as_bytes())?;
    print!("{md}");
    // The best any family did: 0 when one is feasible and robust.
    Ok(rows.iter().map(Summary::exit_code).min().unwrap_or(1))
}

/// `tune` with these arguments (the first is the program name), every rollout on `evaluator`;
/// prints what the command prints and returns its exit code: 0 feasible and robust, 1 no
/// feasible point or a failure, 2 bad input, 3 counterexamples remain after the last round.
pub fn main<I, T>(argv: I, evaluator: &dyn Evaluator) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    super::run(argv, |args: Args| {
        let code = run(args, evaluator)?;
        match code {
            0 => {}
            3 => eprintln!("error: counterexamples remain after the last round (see the report's robustness section)"),
            _ => eprintln!("error: no feasible point found (see the report for the least-violating point)"),
        }
        Ok(code)
    })
}

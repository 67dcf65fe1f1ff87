//! `tune`: find the gains and funnel that use the least torque while never leaving the spec
//! funnel, on every scenario. With no arguments: PCC on the paper's §4.2 sine experiment.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use funnelbot_tuner::TunerError;
use funnelbot_tuner::cli::ThreadArgs;
use funnelbot_tuner::problem::{Family, Problem, TuneConfig};
use funnelbot_tuner::report::{Assessment, assemble, benchmark, best_point, fair_comparison, write_all};
use funnelbot_tuner::run::{
    Claim, claim_dir, evaluate, evaluate_paper, load_checkpoint, new_solver, optimise, resume_solver,
};
use indicatif::{ProgressBar, ProgressStyle};

/// Tune PCC / SMC / FSMC for minimum torque subject to never breaching the funnel.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Tuning config (TOML; every key optional; `tune --dump-config` prints the defaults).
    #[arg(long, value_name = "tune.toml")]
    config: Option<PathBuf>,
    /// Controller family (overrides the config).
    #[arg(long, value_enum)]
    controller: Option<Family>,
    /// Evaluation budget (overrides search.budget).
    #[arg(long)]
    budget: Option<u64>,
    /// CMA-ES seed (overrides search.seed).
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    threads: ThreadArgs,
    /// Output directory (default out/tune, or out/compare with --compare).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Continue an interrupted run from DIR/checkpoint.json (its config is used as saved).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "controller", "budget", "seed", "compare", "fresh"])]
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
}

fn load(args: &Args) -> Result<TuneConfig, TunerError> {
    let mut cfg = match &args.config {
        None => TuneConfig::default(),
        Some(path) => {
            let text = funnelbot_tuner::io::read_input(path, "a tune.toml (TOML tuning config)")?;
            let (cfg, warnings) = TuneConfig::from_toml(&text, path)?;
            for w in warnings {
                eprintln!("warning: {}: {w}", path.display());
            }
            cfg
        }
    };
    if let Some(c) = args.controller {
        cfg = cfg.for_family(c);
    }
    if let Some(b) = args.budget {
        cfg.search.budget = b;
    }
    if let Some(s) = args.seed {
        cfg.search.seed = s;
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
}

fn tune_one(
    config: TuneConfig,
    dir: &std::path::Path,
    claim: Claim,
    threads: usize,
    stop_after: Option<u64>,
) -> Result<Option<Summary>, TunerError> {
    let start = Instant::now();
    let problem = Problem::new(config)?;
    let _lock = claim_dir(dir, &problem, claim)?;
    let solver = if claim == Claim::Resume { resume_solver(&problem, dir)? } else { new_solver(&problem)? };
    let budget = problem.config.search.budget;
    let bar = ProgressBar::new(budget).with_style(
        ProgressStyle::with_template("{prefix} [{bar:28}] {pos}/{len} evals  {msg}  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("tune {}", problem.config.controller.name()));
    bar.set_position(solver.evaluations().min(budget));
    let solver = optimise(&problem, solver, dir, stop_after, &mut |s| {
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
    let (x, _, feasible) = best_point(&solver);
    let tuned = Assessment { training: evaluate(&problem, &x, false)?, held_out: evaluate(&problem, &x, true)? };
    let paper = Assessment { training: evaluate_paper(&problem, false), held_out: evaluate_paper(&problem, true) };
    if problem.config.benchmark.enabled {
        eprintln!("solving the minimum-torque benchmark on the nominal scenario...");
    }
    let bench = benchmark(&problem, &x)?;
    let result = assemble(&problem, &solver, tuned, paper, bench.as_ref().map(|b| b.summary.clone()));
    write_all(dir, &problem, &result, &x, bench.as_ref(), start.elapsed().as_secs_f64(), threads)?;
    let (n, t_rms, p_rms) = fair_comparison(&result);
    eprintln!(
        "{}: {} {} = {:.4} {} after {} evaluations; held-out breaches: tuned {}/{}, paper {}/{}{}{}; wrote {}",
        result.controller,
        if feasible { "best feasible" } else { "NO FEASIBLE POINT; least violating" },
        result.objective,
        result.fitness.objective,
        result.objective_unit,
        result.evaluations,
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
        dir.join("report.md").display()
    );
    Ok(Some(Summary {
        family: result.controller,
        feasible,
        objective: result.fitness.objective,
        unit: result.objective_unit,
        held_out_breaches: result.tuned.held_out.breaches(),
        held_out: result.tuned.held_out.scenarios.len(),
        paper_breaches: result.paper.held_out.breaches(),
        gap: result.benchmark.as_ref().and_then(|b| b.gap),
    }))
}

fn run(args: Args) -> Result<bool, TunerError> {
    let pool = args.threads.pool()?;
    let threads = pool.current_num_threads();
    if let Some(dir) = &args.resume {
        let config = load_checkpoint(dir)?.config;
        if args.dump_config {
            print!("{}", toml::to_string(&config).map_err(|e| TunerError::serialize("the tuning config", e))?);
            return Ok(true);
        }
        let out = args.out.clone().unwrap_or_else(|| dir.clone());
        if out != *dir {
            return Err(TunerError::Usage("--resume DIR writes into DIR; drop --out".into()));
        }
        return pool
            .install(|| tune_one(config, dir, Claim::Resume, threads, args.stop_after_generations))
            .map(|s| s.is_none_or(|s| s.feasible));
    }
    let config = load(&args)?;
    if args.dump_config {
        let problem = Problem::new(config)?;
        let mut c = problem.config.clone();
        c.search.params = problem.params.clone();
        print!("{}", toml::to_string(&c).map_err(|e| TunerError::serialize("the tuning config", e))?);
        return Ok(true);
    }
    let claim = if args.fresh { Claim::Fresh } else { Claim::New };
    if !args.compare {
        let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out/tune"));
        return pool
            .install(|| tune_one(config, &dir, claim, threads, args.stop_after_generations))
            .map(|s| s.is_none_or(|s| s.feasible));
    }
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("out/compare"));
    let mut rows = Vec::new();
    for family in [Family::Pcc, Family::Smc, Family::Fsmc] {
        let c = config.clone().for_family(family);
        if let Some(row) = pool.install(|| tune_one(c, &dir.join(family.name()), claim, threads, None))? {
            rows.push(row);
        }
    }
    let mut md = String::from(
        "# Price of honouring the funnel, per controller\n\nEach family tuned on the same spec funnel, scenarios and budget (`tune --compare`).\n\n| controller | feasible | least feasible objective | held-out breaches (tuned) | held-out breaches (paper gains) | nominal gap to the minimum-torque benchmark |\n|---|---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {} | {}/{} | {}/{} | {} |\n",
            r.family,
            if r.feasible { "yes" } else { "no" },
            if r.feasible { format!("{:.4} {}", r.objective, r.unit) } else { "—".into() },
            r.held_out_breaches,
            r.held_out,
            r.paper_breaches,
            r.held_out,
            r.gap.map_or("—".into(), |g| format!("{:+.1} %", 100.0 * g))
        ));
    }
    funnelbot_tuner::io::write_atomic(&dir.join("compare.md"), md.as_bytes())?;
    print!("{md}");
    Ok(rows.iter().any(|r| r.feasible))
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("error: no feasible point found (see the report for the least-violating point)");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

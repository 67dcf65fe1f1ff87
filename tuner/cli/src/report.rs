//! The outputs of a tuning run in its directory: `result.json` (deterministic: same seed, same
//! file), `report.md`, PNG plots, and `tuned.toml`, a complete `simulate` config of the tuned
//! controller on the nominal scenario.

use std::fmt::Write as _;
use std::path::Path;

use funnelbot_env::{Deviation, Metrics};
use serde::Serialize;

use crate::io::write_png;
use funnelbot_cmaes::{CmaEs, Fitness, Generation};
use funnelbot_mintorque::MinTorque;
use funnelbot_plot::{Figure, Panel, Series};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::write_atomic;
use funnelbot_tuner::problem::{Problem, ScenarioResult, TuneMetrics, largest};
use funnelbot_tuner::run::{SetResults, best_point};
use funnelbot_tuner::tune_config::TuneConfig;

use crate::benchmark::{Benchmark, BenchmarkSummary};
use crate::tuned::{Reported, Traces};

/// One searched parameter in the result.
#[derive(Clone, Debug, Serialize)]
pub struct ParamResult {
    pub path: String,
    /// Tuned value (physical units).
    pub value: f64,
    /// The paper's value (the base preset's).
    pub paper: f64,
    pub lo: f64,
    pub hi: f64,
    pub log: bool,
}

/// Training and held-out results of one controller.
#[derive(Clone, Debug, Serialize)]
pub struct Assessment<M = Metrics> {
    pub training: SetResults<M>,
    pub held_out: SetResults<M>,
}

/// `result.json` (of a 2-link tune by default; an arm's holds its points and metrics).
#[derive(Clone, Debug, Serialize)]
pub struct TuneResult<P = Deviation, M = Metrics> {
    pub funnelbot_version: &'static str,
    pub controller: &'static str,
    pub seed: u64,
    pub config: TuneConfig,
    /// A feasible point was found (if not, `params` are the least-violating point's).
    pub feasible: bool,
    pub objective: String,
    pub objective_unit: &'static str,
    pub params: Vec<ParamResult>,
    pub fitness: Fitness,
    pub stop_reason: String,
    pub evaluations: u64,
    pub generations: u64,
    pub restarts: usize,
    pub tuned: Assessment<M>,
    pub paper: Assessment<M>,
    pub history: Vec<Generation>,
    /// The training and held-out scenarios as drawn (so other optimisers can pose the same problem).
    pub scenarios: Vec<funnelbot_tuner::problem::Scenario<P>>,
    pub held_out_scenarios: Vec<funnelbot_tuner::problem::Scenario<P>>,
    /// The counterexample rounds, in order (empty with `rounds.max = 0`). `config` is the last
    /// round's (with the counterexamples it added); `rounds.json` keeps the one the run began with.
    pub rounds: Vec<funnelbot_tuner::rounds::Round>,
    /// How the rounds ended and the falsifications of the tuned and the paper's gains.
    pub robustness: Robustness,
    /// Initial errors e(0) (rad) each controller admits, per joint, as open intervals (lo, hi):
    /// inside the spec funnel at t = 0 and, for PCC, inside its own funnel.
    pub admissible_initial_error: Admissible,
    /// The minimum-torque benchmark on the nominal scenario (`None` when `benchmark.enabled = false`).
    pub benchmark: Option<BenchmarkSummary>,
}

/// The robustness section of `result.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Robustness {
    pub outcome: funnelbot_tuner::rounds::Outcome,
    /// The box the falsifier searched ([`funnelbot_tuner::rounds::falsification_box`]).
    pub falsification_box: funnelbot_env::Uncertainty,
    /// The last round's falsification of the tuned point.
    pub tuned: Option<funnelbot_tuner::rounds::FalsifySummary>,
    /// The same falsification of the paper's gains.
    pub paper: Option<funnelbot_tuner::rounds::FalsifySummary>,
    /// The statistical certificate of the tuned gains over the same box (`None` with
    /// `certify.enabled = false` or without a feasible point).
    pub certificate: Option<CertificateSummary>,
}

/// The certificate in `result.json`: what `falsify --certify` writes, without the failing
/// points (they are counterexamples of the final gains, reproducible by `falsify --certify` with
/// the same box and seed).
#[derive(Clone, Debug, Serialize)]
pub struct CertificateSummary {
    pub statement: String,
    pub epsilon: f64,
    pub delta: f64,
    pub seed: u64,
    pub draws: u64,
    pub failures: u64,
    pub breach_probability_bound: f64,
    pub certified: bool,
    /// The lowest spec robustness among the draws.
    pub worst_robustness: f64,
    /// Wall time (not saved: result.json holds no timings).
    #[serde(skip)]
    pub seconds: f64,
}

impl CertificateSummary {
    pub fn of<P, M>(c: &funnelbot_tuner::falsify::Certificate<P, M>, seconds: f64) -> Self {
        Self {
            statement: c.statement(),
            epsilon: c.settings.epsilon,
            delta: c.settings.delta,
            seed: c.settings.seed,
            draws: c.draws,
            failures: c.failures,
            breach_probability_bound: c.breach_probability_bound,
            certified: c.certified,
            worst_robustness: c.worst.robustness,
            seconds,
        }
    }
}

/// Admissible initial errors of the tuned and the paper's controller, and the largest |e(0)| the
/// uncertainty set draws (the tuner requires the tuned controller to admit it).
#[derive(Clone, Debug, Serialize)]
pub struct Admissible {
    /// `None` when the reported point is not a valid candidate (no feasible point found).
    pub tuned: Option<Vec<[f64; 2]>>,
    pub paper: Vec<[f64; 2]>,
    pub uncertainty: Vec<f64>,
}

/// Assemble the result from a finished solver.
pub fn assemble<S: Reported>(
    problem: &Problem<S>,
    solver: &CmaEs,
    tuned: Assessment<S::Metrics>,
    paper: Assessment<S::Metrics>,
    benchmark: Option<BenchmarkSummary>,
    rounds: Vec<funnelbot_tuner::rounds::Round>,
    robustness: Robustness,
) -> TuneResult<S::Point, S::Metrics> {
    let (x, fitness, feasible) = best_point(solver);
    let values = problem.decode(&x);
    let paper_x = problem.paper_point();
    let paper_values = problem.decode(&paper_x);
    let table = toml::Table::try_from(&problem.paper).unwrap_or_default();
    let params = problem
        .params
        .iter()
        .zip(values)
        .zip(paper_values)
        .map(|((p, value), decoded)| ParamResult {
            path: p.path.clone(),
            value,
            paper: funnelbot_env::config::path::get(&table, &p.path).unwrap_or(decoded),
            lo: p.lo,
            hi: p.hi,
            log: p.log,
        })
        .collect();
    TuneResult {
        funnelbot_version: env!("CARGO_PKG_VERSION"),
        controller: problem.config.controller.name(),
        seed: problem.config.search.seed,
        config: problem.config.clone(),
        feasible,
        objective: problem.config.objective.label().into(),
        objective_unit: problem.config.objective.unit(),
        params,
        fitness,
        stop_reason: stop_reason(solver),
        evaluations: solver.evaluations(),
        generations: solver.generations(),
        restarts: solver.restarts(),
        tuned,
        paper,
        history: solver.history().to_vec(),
        scenarios: problem.scenarios.clone(),
        held_out_scenarios: problem.held_out.clone(),
        rounds,
        robustness,
        admissible_initial_error: Admissible {
            tuned: problem.candidate_config(&x).ok().map(|c| S::admissible_initial_error(&c)),
            paper: S::admissible_initial_error(&problem.paper),
            uncertainty: problem.max_initial_error(),
        },
        benchmark,
    }
}

fn breach_text<M: TuneMetrics>(r: &ScenarioResult<M>) -> String {
    match (r.metrics.breach(), r.metrics.divergence()) {
        (Some(b), _) => format!("joint {} at {:.3} s", b.joint, b.t),
        (None, Some(d)) => format!("diverged at {:.3} s", d.t),
        (None, None) if !r.feasible => "inside margin".into(),
        _ => "—".into(),
    }
}

/// Held-out comparison where the paper's gains do not breach: (count, tuned mean RMS, paper mean RMS).
pub fn fair_comparison<P, M: TuneMetrics>(r: &TuneResult<P, M>) -> (usize, f64, f64) {
    let pairs: Vec<_> = r
        .tuned
        .held_out
        .scenarios
        .iter()
        .zip(&r.paper.held_out.scenarios)
        .filter(|(_, p)| p.feasible)
        .map(|(t, p)| (t.metrics.rms_norm(), p.metrics.rms_norm()))
        .collect();
    let n = pairs.len();
    let mean = |f: fn(&(f64, f64)) -> f64| if n > 0 { pairs.iter().map(f).sum::<f64>() / n as f64 } else { f64::NAN };
    (n, mean(|p| p.0), mean(|p| p.1))
}

/// Write result.json, tuned.toml, the plots and report.md into `dir`.
pub fn write_all<S: Reported>(
    dir: &Path,
    problem: &Problem<S>,
    result: &TuneResult<S::Point, S::Metrics>,
    x: &[f64],
    benchmark: Option<&Benchmark>,
    wall_seconds: f64,
    threads: usize,
) -> Result<(), TunerError> {
    let json = serde_json::to_vec_pretty(result).map_err(|e| TunerError::serialize("result.json", e))?;
    write_atomic(&dir.join("result.json"), &json)?;
    let tuned = S::tuned_config(problem, x)?;
    let header = format!(
        "# funnelbot tune: {} tuned on the nominal scenario of `{}` (seed {}).\n# `simulate {} tuned.toml` reproduces its nominal rollout. The RBF layout and M_n are\n# not written: they follow the config's reference (derived when it is loaded), as in tuning.\n\n",
        problem.config.controller.name(),
        problem.config.base_label(),
        problem.config.search.seed,
        S::SIMULATE,
    );
    write_atomic(&dir.join("tuned.toml"), format!("{header}{}", S::toml(&tuned)?).as_bytes())?;
    let boxed = toml::to_string(&result.robustness.falsification_box)
        .map_err(|e| TunerError::serialize("falsification_box.toml", e))?;
    write_atomic(
        &dir.join("falsification_box.toml"),
        format!("# The uncertainty box the falsifier searched (`falsify --uncertainty`).\n{boxed}").as_bytes(),
    )?;

    // Nominal rollouts with trajectories, for the figures.
    let (tt, tp) = (S::traces(&tuned), S::traces(&S::paper_config(problem)?));
    plots(dir, result, tt.as_ref(), tp.as_ref())?;
    // The tuned gains on the final falsification's worst point, as the search evaluated it.
    let worst = result
        .robustness
        .tuned
        .as_ref()
        .and_then(|f| S::worst_traces(problem, x, f).map(|tr| (tr, f.worst_robustness)));
    margin_plot(dir, problem.config.margin, tt.as_ref(), tp.as_ref(), worst.as_ref())?;
    if let (Some(b), Some(t)) = (benchmark.and_then(|b| b.solution.as_ref()), tt.as_ref()) {
        benchmark_plot(dir, b, t)?;
    }
    let md = markdown(problem, result, benchmark, wall_seconds, threads);
    write_atomic(&dir.join("report.md"), md.as_bytes())
}

fn plots<P, M>(
    dir: &Path,
    r: &TuneResult<P, M>,
    tuned: Option<&Traces>,
    paper: Option<&Traces>,
) -> Result<(), TunerError> {
    let evals: Vec<f64> = r.history.iter().map(|g| g.evaluations as f64).collect();
    let best: Vec<f64> = r.history.iter().map(|g| g.best_feasible_objective.unwrap_or(f64::NAN)).collect();
    let gen_best: Vec<f64> = r.history.iter().map(|g| g.generation_best_objective.unwrap_or(f64::NAN)).collect();
    let feas: Vec<f64> = r.history.iter().map(|g| g.feasible_fraction).collect();
    let sigma: Vec<f64> = r.history.iter().map(|g| g.sigma).collect();
    let unit = r.objective_unit;
    let fig = Figure::new(vec![
        Panel::new("Best feasible objective", "evaluations", format!("{} ({unit})", r.objective))
            .with_series(Series::line("best so far", evals.clone(), best))
            .with_series(Series::points("generation best (feasible)", evals.clone(), gen_best))
            .with_log_y(),
        Panel::new("Feasible fraction and step size", "evaluations", "fraction / σ")
            .with_series(Series::line("feasible fraction", evals.clone(), feas))
            .with_series(Series::dashed("σ (box units)", evals, sigma)),
    ])
    .with_columns(2)
    .with_title("CMA-ES convergence");
    write_png(&dir.join("convergence.png"), &fig)?;

    let (Some(t), Some(p)) = (tuned, paper) else { return Ok(()) };
    let joint_panels = |title: &str, unit: &str, pick: &dyn Fn(&Traces, usize) -> Vec<f64>, funnel: bool| {
        (0..t.joints())
            .map(|j| {
                let mut panel = Panel::new(format!("{title}, joint {}", j + 1), "t (s)", unit.to_string());
                if funnel {
                    panel = panel.with_funnel("±F (spec)", &t.t, &t.upper[j], &t.lower[j], 6);
                }
                panel.push(Series::line("paper gains", p.t.clone(), pick(p, j)).with_color(1));
                panel.push(Series::line("tuned", t.t.clone(), pick(t, j)).with_color(0));
                panel
            })
            .collect::<Vec<_>>()
    };
    let write = |name: &str, title: &str, panels: Vec<Panel>| {
        write_png(&dir.join(name), &Figure::new(panels).with_columns(2).with_title(title))
    };
    write(
        "errors.png",
        "Tracking error inside the spec funnel (nominal scenario)",
        joint_panels("Error e", "rad", &|tr, j| tr.e[j].clone(), true),
    )?;
    write(
        "torques.png",
        "Applied joint torque (nominal scenario)",
        joint_panels("Torque τ", "N·m", &|tr, j| tr.tau[j].clone(), false),
    )?;
    if t.voltage.first().is_some_and(|v| !v.is_empty()) {
        write(
            "voltages.png",
            "Motor voltage (nominal scenario)",
            joint_panels("Voltage V", "V", &|tr, j| tr.voltage[j].clone(), false),
        )?;
    }
    Ok(())
}

/// |e|/F on each joint's active side of the spec funnel: 1 is the funnel wall.
fn ratio(tr: &Traces, j: usize) -> Vec<f64> {
    tr.e[j].iter().zip(&tr.bound[j]).map(|(e, b)| if *b > 0.0 { e.abs() / b } else { f64::NAN }).collect()
}

/// `margins.png`: the normalised error |e|/F per joint against the wall (1) and the tuner's
/// constraint (1 − m), on a linear axis where the late, narrow funnel is as visible as the
/// early one: the tuned and the paper's gains on the nominal scenario, and the tuned gains on
/// the final falsification's worst point.
fn margin_plot(
    dir: &Path,
    margin: f64,
    tuned: Option<&Traces>,
    paper: Option<&Traces>,
    worst: Option<&(Traces, f64)>,
) -> Result<(), TunerError> {
    let Some(t) = tuned else { return Ok(()) };
    let limits = |p: Panel, tr: &Traces| {
        let (t0, t1) = (tr.t.first().copied().unwrap_or(0.0), tr.t.last().copied().unwrap_or(1.0));
        p.with_series(Series::dashed("wall |e| = F", vec![t0, t1], vec![1.0, 1.0]).with_color(6)).with_series(
            Series::dashed(format!("constraint 1 − {margin}"), vec![t0, t1], vec![1.0 - margin; 2]).with_color(3),
        )
    };
    let mut panels = Vec::new();
    for j in 0..t.joints() {
        let mut p = Panel::new(format!("Nominal, joint {}", j + 1), "t (s)", "|e| / F");
        if let Some(p_tr) = paper {
            p.push(Series::line("paper gains", p_tr.t.clone(), ratio(p_tr, j)).with_color(1));
        }
        p.push(Series::line("tuned", t.t.clone(), ratio(t, j)).with_color(0));
        panels.push(limits(p, t).with_y_range(0.0, 1.2));
    }
    if let Some((w, rho)) = worst {
        for j in 0..w.joints() {
            let p = Panel::new(format!("Worst case found (ρ = {rho:+.4}), joint {}", j + 1), "t (s)", "|e| / F")
                .with_series(Series::line("tuned", w.t.clone(), ratio(w, j)).with_color(0));
            panels.push(limits(p, w).with_y_range(0.0, 1.2));
        }
    }
    let fig =
        Figure::new(panels).with_columns(2).with_title("Normalised tracking error |e|/F: distance to the funnel wall");
    write_png(&dir.join("margins.png"), &fig)
}

/// `benchmark.png`: τ* against the tuned controller's torque, and both errors in the funnel;
/// two columns, the torques of every joint, then the errors.
fn benchmark_plot(dir: &Path, b: &MinTorque, tuned: &Traces) -> Result<(), TunerError> {
    let n = b.tau[0].len();
    let joints = b.joints().min(tuned.joints());
    let mut panels = Vec::new();
    for j in 0..joints {
        panels.push(
            Panel::new(format!("Torque, joint {}", j + 1), "t (s)", "N·m")
                .with_series(Series::line("tuned", tuned.t.clone(), tuned.tau[j].clone()).with_color(0))
                .with_series(Series::line("benchmark τ*", b.t[..n].to_vec(), b.tau[j].clone()).with_color(3)),
        );
    }
    for j in 0..joints {
        let mut panel = Panel::new(format!("Error, joint {}", j + 1), "t (s)", "rad").with_funnel(
            "±F (spec)",
            &b.t,
            &b.bound_upper[j],
            &b.bound_lower[j],
            6,
        );
        panel.push(Series::line("tuned", tuned.t.clone(), tuned.e[j].clone()).with_color(0));
        panel.push(Series::line("benchmark", b.t.clone(), b.e[j].clone()).with_color(3));
        panels.push(panel);
    }
    let fig = Figure::new(panels).with_columns(2).with_title(format!(
        "Minimum-torque benchmark vs tuned controller (nominal): ∫‖τ*‖²dt = {:.3} N²·m²·s",
        b.cost
    ));
    write_png(&dir.join("benchmark.png"), &fig)
}

/// ", 12.3 s" for a falsification this process ran, nothing for one before a `--resume`.
fn took(seconds: f64) -> String {
    if seconds > 0.0 { format!(", {seconds:.1} s") } else { String::new() }
}

/// The robustness section of report.md: the counterexample rounds and the final falsifications.
fn robustness_section<P, M>(s: &mut String, r: &TuneResult<P, M>, joints: usize, flag: &str) {
    let rb = &r.robustness;
    let _ = writeln!(s, "## Robustness: worst-case search and counterexample rounds\n");
    let _ = writeln!(s, "**Outcome: {}.**\n", rb.outcome.describe());
    if r.rounds.is_empty() {
        return;
    }
    let dims: Vec<String> = rb.falsification_box.dimensions_for(joints).into_iter().map(|d| d.name).collect();
    let _ = writeln!(
        s,
        "After each CMA-ES round the falsifier searches the box below for the lowest spec robustness \
         ρ = min over t and joints of (F − |e|)/F (random points, the corners or a strength-3 covering design of \
         them, a broad and local CMA-ES restarts), and the worst counterexamples join the training set. \
         The box ({} dimensions): {}.\n",
        dims.len(),
        dims.join(", ")
    );
    let _ = writeln!(
        s,
        "The objective averages over the nominal and drawn scenarios only: the counterexamples constrain (no \
         breach on them) but do not weigh, so every round's torque is measured on the same scenarios and the \
         rounds compare.\n\n\
         | round | training scenarios | CMA-ES evaluations | best feasible {} ({}) | vs round 1 | falsification | added |\n|---|---|---|---|---|---|---|",
        r.objective, r.objective_unit
    );
    // Each round's torque against round 1's, in percent (both feasible).
    let first = r.rounds.first().filter(|a| a.feasible).map(|a| a.objective);
    let change = |round: &funnelbot_tuner::rounds::Round| {
        first.filter(|_| round.feasible).map(|a| 100.0 * (round.objective / a - 1.0))
    };
    for round in &r.rounds {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            round.round,
            round.training_scenarios,
            match round.stop.as_str() {
                "" | "Budget" => round.evaluations.to_string(),
                stop => format!("{} (stop: {stop})", round.evaluations),
            },
            if round.feasible { format!("{:.4}", round.objective) } else { "none feasible".into() },
            change(round).map_or("—".into(), |c| format!("{c:+.1} %")),
            round.falsification.as_ref().map_or("—".into(), |f| f.line()),
            round.added.len()
        );
    }
    let last = r.rounds.last().filter(|_| r.rounds.len() > 1);
    let price = match (first, last.and_then(|l| change(l).map(|c| (l, c)))) {
        (Some(a), Some((last, c))) => format!(
            " Removing the counterexamples cost {:+.4} {} ({c:+.1} %) over the first round's point.",
            last.objective - a,
            r.objective_unit
        ),
        _ => String::new(),
    };
    let _ = writeln!(s, "{price}\n");
    if let Some(t) = &rb.tuned {
        let _ =
            writeln!(s, "- Final falsification of the tuned gains (seed {}{}): {}.", t.seed, took(t.seconds), t.line());
    }
    if let Some(p) = &rb.paper {
        let _ = writeln!(
            s,
            "- The same falsification of the paper's gains (seed {}{}): {}.",
            p.seed,
            took(p.seconds),
            p.line()
        );
    }
    if let Some(c) = &rb.certificate {
        let _ = writeln!(
            s,
            "- Statistical certificate of the tuned gains over the same box (seed {}{}): {}; lowest \
             robustness among the draws ρ = {:+.4}. A bound on the breach rate of arms drawn from the box \
             (exact Clopper–Pearson), not a proof that none breaches: the search above looks for the rare \
             ones.",
            c.seed,
            took(c.seconds),
            c.statement,
            c.worst_robustness
        );
    }
    let _ = writeln!(
        s,
        "\nReproduce or extend the search: `cargo run --release --bin falsify -- {flag} tuned.toml --uncertainty falsification_box.toml --seed S --budget N`.\n"
    );
}

/// The benchmark section of report.md.
fn benchmark_section<P, M>(s: &mut String, r: &TuneResult<P, M>, benchmark: Option<&Benchmark>) {
    let Some(b) = &r.benchmark else { return };
    let _ = writeln!(s, "\n## Minimum-torque benchmark\n");
    let Some(cost) = b.cost else {
        let _ = writeln!(s, "The benchmark did not solve ({}): {}\n", b.status, b.message.as_deref().unwrap_or(""));
        return;
    };
    let seconds = benchmark.map_or(String::new(), |b| format!(" in {:.1} s", b.seconds));
    let _ = writeln!(
        s,
        "The least ∫‖τ‖²dt that any controller could spend on the nominal scenario with the plant and the \
         disturbance known, keeping |e| ≤ (1 − {}) F at every {} ms grid point: {cost:.4} N²·m²·s (RMS ‖τ‖ {:.3} N·m), \
         status `{}` after {} SCP iterations{seconds}, warm-started from the tuned rollout. It is a local optimum \
         of a non-convex problem, a yardstick rather than a certified lower bound: a feedback controller must \
         also cope with what it does not know.\n",
        b.margin,
        1e3 * b.dt,
        b.rms_torque.unwrap_or(f64::NAN),
        b.status,
        b.iterations,
    );
    let _ = writeln!(s, "| controller | ∫‖τ‖²dt (N²·m²·s) | gap to the benchmark |\n|---|---|---|");
    let _ = writeln!(s, "| benchmark τ* | {cost:.4} | — |");
    if let Some(a) = b.applied_cost {
        let _ = writeln!(
            s,
            "| benchmark τ* at the joints (replayed through the arm's loop; the gaps are to this) | {a:.4} | — |"
        );
    }
    for (name, c, g) in [("tuned", b.tuned_cost, b.gap), ("paper gains", b.paper_cost, b.paper_gap)] {
        match (c, g) {
            (Some(c), Some(g)) => {
                let _ = writeln!(s, "| {name} | {c:.4} | {:+.1} % |", 100.0 * g);
            }
            _ => {
                let _ = writeln!(s, "| {name} | breached | — |");
            }
        }
    }
    let _ = writeln!(s, "\n![benchmark](benchmark.png)\n");
}

fn markdown<S: Reported>(
    problem: &Problem<S>,
    r: &TuneResult<S::Point, S::Metrics>,
    benchmark: Option<&Benchmark>,
    wall: f64,
    threads: usize,
) -> String {
    let mut s = String::new();
    let c = &problem.config;
    let base = c.base_label();
    let _ = writeln!(s, "# Tuning report: {} on `{base}`\n", c.controller.name());
    let _ = writeln!(
        s,
        "Minimise {} ({}) subject to |e_i(t)|/F_i(t) < 1 − {} on every scenario, F the spec funnel of `{base}`. \
         {} training scenarios (nominal + {} seeded perturbations + {} counterexamples of the rounds), {} held-out scenarios (seed {}, {} RK4 substeps). \
         {} CMA-ES evaluations in {} round(s); the last round: CMA-ES seed {}, budget {} evaluations, λ {}; {} evaluations in {} generations ({} restarts), stop: {}. \
         Wall time {:.1} s on {} thread(s).\n",
        r.objective,
        r.objective_unit,
        c.margin,
        problem.scenarios.len(),
        problem.objective_scenarios - 1,
        problem.scenarios.len() - problem.objective_scenarios,
        problem.held_out.len(),
        c.validation.seed,
        c.validation.substeps,
        r.rounds.iter().map(|x| x.evaluations).sum::<u64>().max(r.evaluations),
        r.rounds.len().max(1),
        c.search.seed,
        c.search.budget,
        r.history.first().map_or_else(|| "–".to_string(), |g| g.population_size.to_string()),
        r.evaluations,
        r.generations,
        r.restarts,
        r.stop_reason,
        wall,
        threads
    );
    if r.feasible {
        let _ = writeln!(
            s,
            "**Result:** feasible; {} = {:.4} {} on the training scenarios.\n",
            r.objective, r.fitness.objective, r.objective_unit
        );
    } else {
        let _ = writeln!(
            s,
            "**Result: no feasible point found.** The least-violating point (violation {:.4e}) is reported below; it is not a valid tuning.\n",
            r.fitness.violation
        );
    }
    let _ = writeln!(s, "| parameter | tuned | paper | bounds |\n|---|---|---|---|");
    for p in &r.params {
        let _ = writeln!(
            s,
            "| `{}` | {:.5} | {:.5} | [{}, {}]{} |",
            p.path,
            p.value,
            p.paper,
            p.lo,
            p.hi,
            if p.log { " log" } else { "" }
        );
    }
    let a = &r.admissible_initial_error;
    let range = |v: &Vec<[f64; 2]>| {
        v.iter()
            .enumerate()
            .map(|(j, r)| format!("e_{}(0) ∈ ({:.4}, {:.4})", j + 1, r[0], r[1]))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let _ = writeln!(
        s,
        "\n**Admissible initial errors** (rad): tuned {}; paper {}. The uncertainty set draws |e_i(0)| up to {}.",
        a.tuned.as_ref().map_or("— (no valid point)".into(), range),
        range(&a.paper),
        a.uncertainty.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>().join(", ")
    );
    let (n, t_rms, p_rms) = fair_comparison(r);
    let _ = writeln!(s, "\n## Held-out scenarios\n");
    let _ = writeln!(
        s,
        "Tuned: {} of {} held-out scenarios breach (or leave the margin); paper gains: {} of {}.",
        r.tuned.held_out.breaches(),
        r.tuned.held_out.scenarios.len(),
        r.paper.held_out.breaches(),
        r.paper.held_out.scenarios.len()
    );
    if n > 0 {
        let _ = writeln!(
            s,
            "On the {n} held-out scenarios where the paper's gains do not breach, mean RMS ‖τ‖: tuned {t_rms:.3} N·m, paper {p_rms:.3} N·m ({:.1} % less).\n",
            100.0 * (1.0 - t_rms / p_rms)
        );
    } else {
        let _ = writeln!(
            s,
            "The paper's gains breach on every held-out scenario, so there is no like-for-like torque comparison.\n"
        );
    }
    let _ = writeln!(
        s,
        "| scenario | tuned RMS ‖τ‖ (N·m) | tuned peak (N·m) | tuned min margin | tuned breach | paper RMS ‖τ‖ (N·m) | paper peak (N·m) | paper min margin | paper breach |\n|---|---|---|---|---|---|---|---|---|"
    );
    for (t, p) in r.tuned.held_out.scenarios.iter().zip(&r.paper.held_out.scenarios) {
        let (mt, mp) = (&t.metrics, &p.metrics);
        let _ = writeln!(
            s,
            "| {} | {:.3} | {:.2} | {:.3} | {} | {:.3} | {:.2} | {:.3} | {} |",
            t.scenario,
            mt.rms_norm(),
            largest(mt.peak_torque()),
            least(mt.min_margin()),
            breach_text(t),
            mp.rms_norm(),
            largest(mp.peak_torque()),
            least(mp.min_margin()),
            breach_text(p)
        );
    }
    let _ = writeln!(
        s,
        "\nMargins are min (F − |e|)/F over the run; a breach stops PCC (it is undefined outside its funnel).\n"
    );
    robustness_section(&mut s, r, S::joints(&problem.paper), S::SIMULATE);
    benchmark_section(&mut s, r, benchmark);
    let _ = writeln!(
        s,
        "## Figures\n\n![convergence](convergence.png)\n\n![errors](errors.png)\n\n![margins](margins.png)\n\n![torques](torques.png)\n"
    );
    if S::has_voltages(&problem.paper) {
        let _ = writeln!(s, "![voltages](voltages.png)\n");
    }
    let _ = writeln!(
        s,
        "`tuned.toml` reproduces the tuned nominal rollout: `cargo run --release --bin simulate -- {} tuned.toml`.",
        S::SIMULATE
    );
    s
}

/// The least of per-joint values (joint by joint with `f64::min`).
fn least(v: &[f64]) -> f64 {
    v.iter().copied().reduce(f64::min).unwrap_or(f64::NAN)
}

/// The solver's stop reason as result.json and rounds.json write it (`"none"` while running).
pub fn stop_reason(solver: &CmaEs) -> String {
    solver.stop_reason().map_or("none".into(), |s| format!("{s:?}"))
}

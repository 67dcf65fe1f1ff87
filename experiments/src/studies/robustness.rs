//! Study 4: breach rate and RMS torque over tip payload × friction factor for the §4.2 PCC,
//! with the paper's gains and with gains tuned by the tuner (in-process, or read from a
//! `result.json` of `tune` with `--tuned`).
//!
//! Each cell runs the same scenario draws as the tuner (mass, inertia and disturbance scales,
//! initial error, encoder noise from `ScenarioConfig::default()`, the first one nominal), with
//! the payload and both joints' friction factor replaced by the cell's values.

use std::fmt::Write as _;
use std::path::Path;

use funnelbot_env::Config;
use funnelbot_plot::Heatmap;
use funnelbot_tuner::evaluator::Local;

use crate::common::write_heatmap_png;
use funnelbot_tuner::falsify::TwoLink;
use funnelbot_tuner::problem::{Problem, Scenario, draw_scenarios};
use funnelbot_tuner::run::{best_point, new_solver, optimise};
use funnelbot_tuner::tune_config::TuneConfig;

use crate::common::{Ctx, ExpError, Outputs, QUICK_DURATION, failed, write_text};

/// Tuner budget in quick mode.
pub const QUICK_BUDGET: u64 = 48;

fn payloads(ctx: &Ctx) -> Vec<f64> {
    if ctx.quick { vec![0.0, 1.0] } else { vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0] }
}

fn frictions(ctx: &Ctx) -> Vec<f64> {
    let n = if ctx.quick { 2 } else { 7 };
    (0..n).map(|i| 0.5 * 4.0_f64.powf(i as f64 / (n - 1) as f64)).collect()
}

fn scenarios_per_cell(ctx: &Ctx) -> usize {
    if ctx.quick { 1 } else { 8 }
}

fn tune_config(ctx: &Ctx) -> TuneConfig {
    let mut c = TuneConfig::default();
    if ctx.quick {
        c.search.budget = QUICK_BUDGET;
        c.set.push(format!("sim.duration={QUICK_DURATION}"));
        c.scenarios.count = 1;
        c.validation.count = 1;
    }
    c
}

pub(crate) fn units(ctx: &Ctx) -> u64 {
    let grid = payloads(ctx).len() * frictions(ctx).len() * (scenarios_per_cell(ctx) + 1) * 2;
    let tuning = if ctx.tuned.is_some() { 0 } else { tune_config(ctx).search.budget };
    grid as u64 + tuning
}

/// Tuned gains: (problem, box point, source description).
fn tuned(ctx: &Ctx) -> Result<(Problem, Vec<f64>, String), ExpError> {
    if let Some(path) = &ctx.tuned {
        return read_tuned(path);
    }
    let problem = Problem::new(tune_config(ctx))?;
    let dir = ctx.path("tune");
    std::fs::create_dir_all(&dir).map_err(|source| ExpError::Io { path: dir.clone(), source })?;
    let budget = problem.config.search.budget;
    let mut done = 0;
    let solver = optimise(&problem, &Local, new_solver(&problem)?, &dir, None, &mut |s| {
        let e = s.evaluations().min(budget);
        ctx.bar.inc(e.saturating_sub(done));
        done = e;
    })?;
    ctx.bar.inc(budget.saturating_sub(done));
    let (x, fitness, feasible) = best_point(&solver);
    let params: Vec<serde_json::Value> = problem
        .params
        .iter()
        .zip(problem.decode(&x))
        .map(|(p, v)| serde_json::json!({ "path": p.path, "value": v, "lo": p.lo, "hi": p.hi, "log": p.log }))
        .collect();
    let result = serde_json::json!({
        "config": problem.config,
        "feasible": feasible,
        "objective": fitness.objective,
        "evaluations": solver.evaluations(),
        "params": params,
    });
    let text = serde_json::to_string_pretty(&result).map_err(|e| ExpError::Usage(e.to_string()))?;
    write_text(&dir.join("result.json"), &text)?;
    let source = format!(
        "tuned in-process (budget {budget}, {} evaluations, {}; best training RMS ‖τ‖ {:.4} N·m; `--tuned {}` reuses it)",
        solver.evaluations(),
        if feasible { "feasible" } else { "NO feasible point: least violating" },
        fitness.objective,
        dir.join("result.json").display()
    );
    Ok((problem, x, source))
}

/// Read the tuned gains of a `tune` result.json (or the one this study writes).
pub fn read_tuned(path: &Path) -> Result<(Problem, Vec<f64>, String), ExpError> {
    let text = std::fs::read_to_string(path).map_err(|source| ExpError::Io { path: path.to_path_buf(), source })?;
    let bad = |what: String| ExpError::Usage(format!("--tuned {}: {what}", path.display()));
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let config: TuneConfig =
        serde_json::from_value(v["config"].clone()).map_err(|e| bad(format!("no tuning `config`: {e}")))?;
    let params = v["params"].as_array().ok_or_else(|| bad("no `params` array".into()))?;
    let problem = Problem::new(config)?;
    let x = problem
        .params
        .iter()
        .map(|p| {
            params
                .iter()
                .find(|q| q["path"].as_str() == Some(p.path.as_str()))
                .and_then(|q| q["value"].as_f64())
                .map(|val| p.encode(val))
                .ok_or_else(|| bad(format!("parameter `{}` missing", p.path)))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((problem, x, format!("read from `{}`", path.display())))
}

struct Cell {
    breach_rate: f64,
    rms: f64,
}

fn grid(ctx: &Ctx, base: &Config, scen: &[Scenario]) -> Result<Vec<Vec<Cell>>, ExpError> {
    let (ps, fs) = (payloads(ctx), frictions(ctx));
    let jobs: Vec<(usize, usize, &Scenario)> =
        (0..fs.len()).flat_map(|fi| (0..ps.len()).flat_map(move |pi| scen.iter().map(move |s| (fi, pi, s)))).collect();
    let cfgs = jobs
        .iter()
        .map(|&(fi, pi, s)| {
            let mut s = s.clone();
            s.deviation.payload = ps[pi];
            s.deviation.friction_scale = [fs[fi]; 2];
            let mut cfg = base.clone();
            s.deviation
                .apply(&mut cfg)
                .map_err(|source| ExpError::Config { context: "robustness cell".into(), source })?;
            cfg.sim.log_period = 0.0;
            if ctx.quick {
                cfg.sim.duration = cfg.sim.duration.min(QUICK_DURATION);
            }
            Ok((cfg, "robustness cell".to_string()))
        })
        .collect::<Result<Vec<_>, ExpError>>()?;
    let results: Vec<(usize, usize, bool, f64)> = jobs
        .iter()
        .zip(ctx.simulate_many(&cfgs))
        .map(|(&(fi, pi, _), run)| match run {
            Ok(r) => Ok((fi, pi, failed(&r.metrics), r.metrics.rms_norm())),
            // A scenario the config rejects (initial error outside the funnel) is a breach.
            Err(ExpError::Config { .. }) => Ok((fi, pi, true, f64::NAN)),
            Err(e) => Err(e),
        })
        .collect::<Result<_, ExpError>>()?;
    let n = scen.len() as f64;
    let mut out: Vec<Vec<Cell>> =
        (0..fs.len()).map(|_| (0..ps.len()).map(|_| Cell { breach_rate: 0.0, rms: 0.0 }).collect()).collect();
    for (fi, pi, f, rms) in results {
        out[fi][pi].breach_rate += f64::from(u8::from(f)) / n;
        out[fi][pi].rms += rms / n;
    }
    Ok(out)
}

pub(crate) fn run(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let (problem, x, source) = tuned(ctx)?;
    let mut tuned_cfg = problem.candidate_config(&x).map_err(ExpError::Tuner)?;
    let mut paper_cfg = problem.paper.clone();
    for c in [&mut tuned_cfg, &mut paper_cfg] {
        c.sim.stop_on_breach = true;
    }
    let sc = &problem.config.scenarios;
    let n = scenarios_per_cell(ctx);
    let scen = draw_scenarios::<TwoLink>(&problem.paper, &sc.uncertainty, n - 1, sc.seed ^ 0x5eed, "robust-");
    let (ps, fs) = (payloads(ctx), frictions(ctx));
    let mut out = Outputs::default();
    let mut md = String::from("## Study 4: robustness over payload × friction (PCC, §4.2 sine, 1 kHz)\n\n");
    let values: Vec<String> =
        problem.params.iter().zip(problem.decode(&x)).map(|(p, v)| format!("{} = {v:.4}", p.path)).collect();
    let _ = writeln!(
        md,
        "Command: `cargo run --release -p funnelbot-experiments --bin repro -- --only robustness` (add `--tuned out/tune/result.json` to use a `cargo run --release --bin tune` result). Tuned gains {source}: {}. Grid: payload ∈ {{{}}} kg × friction factor ∈ {{{}}} (both joints); {n} scenarios per cell (the first nominal, the others drawn like the tuner's: mass/inertia ×0.8-1.2, disturbance ×0.5-2, initial error ±0.05 rad, encoder); breach = spec funnel left or divergence.\n",
        values.join(", "),
        ps.iter().map(|p| format!("{p:.1}")).collect::<Vec<_>>().join(", "),
        fs.iter().map(|f| format!("{f:.2}")).collect::<Vec<_>>().join(", ")
    );
    let mut summaries = Vec::new();
    let mut grids = Vec::new();
    let exact = [Scenario::nominal(problem.paper.initial.error)];
    let mut exact_summaries = Vec::new();
    for (tag, cfg) in [("paper", &paper_cfg), ("tuned", &tuned_cfg)] {
        let g = grid(ctx, cfg, &scen)?;
        grids.push((tag, g));
        // The same grid with exact sensors and no other perturbation: what payload and friction alone do.
        let e = grid(ctx, cfg, &exact)?;
        let cells: Vec<&Cell> = e.iter().flatten().collect();
        let fails = cells.iter().filter(|c| c.breach_rate > 0.0).count();
        let finite: Vec<f64> = cells.iter().map(|c| c.rms).filter(|r| r.is_finite()).collect();
        exact_summaries.push(format!(
            "{tag} gains {fails} of {} cells breach, mean RMS ‖τ‖ {:.3} N·m",
            cells.len(),
            finite.iter().sum::<f64>() / finite.len().max(1) as f64
        ));
    }
    let rms_all: Vec<f64> = grids
        .iter()
        .flat_map(|(_, g)| g.iter().flatten().map(|c| c.rms))
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    let (rlo, rhi) = rms_all.iter().fold((f64::INFINITY, 0.0_f64), |(l, h), r| (l.min(*r), h.max(*r)));
    for (tag, g) in &grids {
        let rate: Vec<Vec<f64>> = g.iter().map(|r| r.iter().map(|c| c.breach_rate).collect()).collect();
        let rms: Vec<Vec<f64>> = g.iter().map(|r| r.iter().map(|c| c.rms).collect()).collect();
        let marks: Vec<Vec<bool>> = g.iter().map(|r| r.iter().map(|c| c.breach_rate > 0.0).collect()).collect();
        let label = if *tag == "paper" { "paper gains (c = k = 10)" } else { "tuned gains" };
        let name = format!("study4_robust_{tag}_breach.png");
        write_heatmap_png(
            &ctx.path(&name),
            &Heatmap::new(
                format!("breach rate ({n} scenarios/cell), {label}"),
                "tip payload [kg]",
                "friction factor [-]",
                ps.clone(),
                fs.clone(),
                rate.clone(),
            )
            .with_colorbar_label("breach rate [-]")
            .with_z_range(0.0, 1.0)
            .with_log_y()
            .with_annotations()
            .with_size(900, 580),
        )?;
        out.files.push(name);
        let name = format!("study4_robust_{tag}_rms.png");
        let mut map = Heatmap::new(
            format!("mean RMS ‖τ‖, {label} (framed: breach in cell)"),
            "tip payload [kg]",
            "friction factor [-]",
            ps.clone(),
            fs.clone(),
            rms.clone(),
        )
        .with_colorbar_label("RMS ‖τ‖ [N·m]")
        .with_marks(marks, "≥ 1 breach in the cell")
        .with_log_y()
        .with_log_z()
        .with_annotations()
        .with_size(900, 580);
        if rlo.is_finite() && rhi > rlo {
            map = map.with_z_range(rlo, rhi);
        }
        write_heatmap_png(&ctx.path(&name), &map)?;
        out.files.push(name);
        let cells = (ps.len() * fs.len()) as f64;
        let mean_rate = rate.iter().flatten().sum::<f64>() / cells;
        let finite: Vec<f64> = rms.iter().flatten().copied().filter(|r| r.is_finite()).collect();
        let mean_rms = finite.iter().sum::<f64>() / finite.len().max(1) as f64;
        let breaching = rate.iter().flatten().filter(|r| **r > 0.0).count();
        let worst = rate.iter().flatten().fold(0.0_f64, |a, r| a.max(*r));
        summaries.push(format!(
            "{label}: mean breach rate {:.3} ({} of {} cells with a breach, worst cell {:.3}), mean RMS ‖τ‖ {mean_rms:.3} N·m",
            mean_rate,
            breaching,
            ps.len() * fs.len(),
            worst
        ));
    }
    let _ = writeln!(
        md,
        "**Findings.** With the tuner's scenario draws (encoder on every perturbed scenario): {}. Payload and friction alone (exact sensors, nominal otherwise, one run per cell): {}.\n",
        summaries.join("; "),
        exact_summaries.join("; ")
    );
    md.push_str("Figures: `study4_robust_paper_breach.png`, `study4_robust_tuned_breach.png`, `study4_robust_paper_rms.png`, `study4_robust_tuned_rms.png`.\n\n");
    out.studies_md = md;
    Ok(out)
}

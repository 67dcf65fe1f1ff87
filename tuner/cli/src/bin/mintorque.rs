//! `mintorque`: the minimum-torque benchmark of one scenario (see `funnelbot_tuner::mintorque`); one JSON
//! line on stdout with the cost, iterations, solve time and status.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use funnelbot_cli::arm;
use funnelbot_cli::benchmark::tuner_error;
use funnelbot_cli::cli::{self, ConfigArgs};
use funnelbot_cli::io::write_png;
use funnelbot_env::arm::simulate_arm;
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::{Config, Resolved, simulate};
use funnelbot_mintorque::{MinTorqueSettings, Scenario, gap, minimum_torque};
use funnelbot_plot::{Figure, Panel, Series};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::write_atomic;
use serde_json::json;

/// Where the SCP starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum WarmStart {
    /// The reference, with the initial error shrinking with the funnel.
    Reference,
    /// A rollout of the config's own controller.
    Controller,
}

/// Least ∫‖τ‖²dt any controller could use on this scenario (plant and disturbance known)
/// while keeping |e| ≤ (1 − m) F: a local optimum of a non-convex problem — a benchmark, not a
/// certified lower bound. Also reports the gap of the config's own controller to it.
///
/// The 2-link arm (`--preset`, `--config`), or any serial arm (`--arm FILE`, `--arm-preset
/// NAME`), each with `--set` overrides. Exit codes: 0 solved, 2 bad input (naming the field),
/// 1 an infeasible problem (a JSON line says so) or another failure.
#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    /// An n-joint arm's scenario (arm.toml), with --set overrides.
    #[arg(long, value_name = "FILE.toml", conflicts_with_all = ["preset", "config", "arm_preset"])]
    arm: Option<PathBuf>,
    /// A built-in n-joint arm scenario (`simulate --list-arm-presets`), with --set overrides.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["preset", "config"])]
    arm_preset: Option<String>,
    /// Grid step Δt (s), a multiple of sim.sample_period.
    #[arg(long, default_value_t = MinTorqueSettings::default().dt)]
    dt: f64,
    /// Funnel margin m: |e| ≤ (1 − m) F at the grid points.
    #[arg(long, default_value_t = MinTorqueSettings::default().margin)]
    margin: f64,
    /// Largest number of SCP iterations.
    #[arg(long, default_value_t = MinTorqueSettings::default().max_iterations)]
    max_iterations: usize,
    /// Start from the reference or from a rollout of the config's controller.
    #[arg(long, value_enum, default_value_t = WarmStart::Reference)]
    warm_start: WarmStart,
    /// Print one line per SCP iteration to stderr.
    #[arg(long)]
    verbose: bool,
    /// Directory for tau_star.csv (a replayable torque table), q_star.csv, iterations.json and
    /// tau_star.png.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// The config's own controller on the benchmark's scenario: for the gap and the plot.
struct Controller {
    name: String,
    cost: f64,
    completed: bool,
    /// Logged times and per-joint torques.
    t: Vec<f64>,
    tau: Vec<Vec<f64>>,
}

fn run(args: Args) -> Result<bool, TunerError> {
    // The output directory is taken before the solve: one run at a time writes into it.
    let _lock = args.out.as_deref().map(|dir| funnelbot_tuner::files::lock_dir(dir, "mintorque")).transpose()?;
    let settings = MinTorqueSettings {
        dt: args.dt,
        margin: args.margin,
        max_iterations: args.max_iterations,
        verbose: args.verbose,
        ..Default::default()
    };
    let warm_start = args.warm_start == WarmStart::Controller;
    let (bound, controller) = if args.arm.is_some() || args.arm_preset.is_some() {
        let mut cfg = arm::load_arm(args.arm_preset.as_deref(), args.arm.as_deref(), &args.config.set)?;
        settings.validate().map_err(tuner_error)?;
        cfg.sim.log_period = cfg.sim.sample_period;
        let run = simulate_arm(&cfg)?;
        let tr = run.trajectory.as_ref();
        let m = &run.metrics;
        let controller = tr.map(|tr| Controller {
            name: cfg.controller.name().into(),
            cost: m.torque_sq_integral,
            completed: m.completed && m.breach.is_none() && m.joint_limit.is_none(),
            t: tr.t.clone(),
            tau: tr.per_joint(&tr.tau),
        });
        (solve(&cfg, if warm_start { tr } else { None }, &settings)?, controller)
    } else {
        let cfg = args.config.load()?;
        settings.validate().map_err(tuner_error)?;
        let cfg: &Config = &cfg;
        let rollout = if matches!(cfg.controller, ControllerConfig::OpenLoop { .. }) {
            None
        } else {
            let mut logged = cfg.clone();
            logged.sim.log_period = logged.sim.sample_period;
            Some(simulate(&Resolved::new(logged)?)?)
        };
        let tr = rollout.as_ref().and_then(|r| r.trajectory.as_ref());
        let controller = rollout.as_ref().map(|r| Controller {
            name: cfg.controller.name().into(),
            cost: r.metrics.torque_sq_integral,
            completed: r.metrics.completed && r.metrics.breach.is_none(),
            t: tr.map(|tr| tr.t.clone()).unwrap_or_default(),
            tau: tr.map(|tr| tr.tau.to_vec()).unwrap_or_default(),
        });
        (solve(cfg, if warm_start { tr } else { None }, &settings)?, controller)
    };
    let mut line = json!({
        "status": bound.status.name(),
        "cost": bound.cost,
        "rms_torque": bound.rms_torque,
        "iterations": bound.iterations.len(),
        "accepted": bound.accepted(),
        "solve_seconds": bound.solve_seconds,
        "qp_seconds": bound.qp_seconds,
        "violation": bound.violation,
        "max_error_ratio": bound.max_error_ratio,
        "joints": bound.joints(),
        "intervals": bound.tau[0].len(),
        "dt": bound.dt,
        "margin": bound.margin,
    });
    if let Some(c) = &controller {
        line["controller"] = json!(c.name);
        line["controller_cost"] = json!(c.cost);
        line["controller_completed"] = json!(c.completed);
        line["gap"] = json!(gap(&bound, c.cost));
    }
    if let Some(dir) = &args.out {
        write_atomic(&dir.join("tau_star.csv"), bound.torque_csv().as_bytes())?;
        write_atomic(&dir.join("q_star.csv"), bound.state_csv().as_bytes())?;
        let iters =
            serde_json::to_string_pretty(&bound.iterations).map_err(|e| TunerError::serialize("iterations.json", e))?;
        write_atomic(&dir.join("iterations.json"), iters.as_bytes())?;
        let panels = (0..bound.joints())
            .map(|i| {
                let mut p = Panel::new(format!("joint {}", i + 1), "time [s]", "torque [N·m]");
                if let Some(c) = controller.as_ref().filter(|c| c.tau.len() > i) {
                    p.push(Series::line(format!("τ ({})", c.name), c.t.clone(), c.tau[i].clone()));
                }
                let n = bound.tau[i].len();
                p.push(Series::line("τ* (benchmark)", bound.t[..n].to_vec(), bound.tau[i].clone()));
                p
            })
            .collect();
        let fig =
            Figure::new(panels).with_title(format!("minimum-torque benchmark: ∫‖τ*‖²dt = {:.4} N²·m²·s", bound.cost));
        let png = dir.join("tau_star.png");
        write_png(&png, &fig)?;
    }
    println!("{line}");
    Ok(true)
}

/// The benchmark, an infeasible problem printed as a JSON line before it is reported.
fn solve<S: Scenario>(
    cfg: &S,
    warm: Option<&S::Log>,
    settings: &MinTorqueSettings,
) -> Result<funnelbot_mintorque::MinTorque, TunerError> {
    match minimum_torque(cfg, warm, settings).map_err(tuner_error) {
        Err(e @ TunerError::Infeasible(_)) => {
            println!("{}", json!({ "status": "infeasible", "message": e.to_string() }));
            Err(e)
        }
        other => other,
    }
}

pub fn main() -> ExitCode {
    cli::exit(run(Args::parse()).map(|_| ()))
}

//! `mintorque`: the minimum-torque benchmark of one scenario (see `funnelbot_tuner::mintorque`); one JSON
//! line on stdout with the cost, iterations, solve time and status.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use funnelbot_cli::benchmark::tuner_error;
use funnelbot_cli::cli::{self, ConfigArgs};
use funnelbot_cli::io::write_png;
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::simulate;
use funnelbot_mintorque::{MinTorqueSettings, gap, minimum_torque};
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
#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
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

fn run(args: Args) -> Result<bool, TunerError> {
    let cfg = args.config.load()?;
    // The output directory is taken before the solve: one run at a time writes into it.
    let _lock = args.out.as_deref().map(|dir| funnelbot_tuner::files::lock_dir(dir, "mintorque")).transpose()?;
    let settings = MinTorqueSettings {
        dt: args.dt,
        margin: args.margin,
        max_iterations: args.max_iterations,
        verbose: args.verbose,
        ..Default::default()
    };
    settings.validate().map_err(tuner_error)?;
    // The config's own controller on the same scenario, for the gap and the warm start.
    let rollout = if matches!(cfg.controller, ControllerConfig::OpenLoop { .. }) {
        None
    } else {
        Some(simulate(&cfg.edit(|c| c.sim.log_period = c.sim.sample_period)?)?)
    };
    let warm = match args.warm_start {
        WarmStart::Reference => None,
        WarmStart::Controller => rollout.as_ref().and_then(|r| r.trajectory.as_ref()),
    };
    let bound = match minimum_torque(&cfg, warm, &settings).map_err(tuner_error) {
        Ok(b) => b,
        Err(e @ TunerError::Infeasible(_)) => {
            println!("{}", json!({ "status": "infeasible", "message": e.to_string() }));
            return Err(e);
        }
        Err(e) => return Err(e),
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
        "intervals": bound.tau[0].len(),
        "dt": bound.dt,
        "margin": bound.margin,
    });
    if let Some(r) = &rollout {
        let m = &r.metrics;
        line["controller"] = json!(cfg.controller.name());
        line["controller_cost"] = json!(m.torque_sq_integral);
        line["controller_completed"] = json!(m.completed && m.breach.is_none());
        line["gap"] = json!(gap(&bound, m.torque_sq_integral));
    }
    if let Some(dir) = &args.out {
        write_atomic(&dir.join("tau_star.csv"), bound.torque_csv().as_bytes())?;
        write_atomic(&dir.join("q_star.csv"), bound.state_csv().as_bytes())?;
        let iters =
            serde_json::to_string_pretty(&bound.iterations).map_err(|e| TunerError::serialize("iterations.json", e))?;
        write_atomic(&dir.join("iterations.json"), iters.as_bytes())?;
        let panels = (0..2)
            .map(|i| {
                let mut p = Panel::new(format!("joint {}", i + 1), "time [s]", "torque [N·m]");
                if let Some(tr) = rollout.as_ref().and_then(|r| r.trajectory.as_ref()) {
                    p.push(Series::line(format!("τ ({})", cfg.controller.name()), tr.t.clone(), tr.tau[i].clone()));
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

pub fn main() -> ExitCode {
    cli::exit(run(Args::parse()).map(|_| ()))
}

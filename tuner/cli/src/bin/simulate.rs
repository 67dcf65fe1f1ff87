//! `simulate`: one rollout of a preset or config (the 2-link Scorbot loop), or of an n-joint arm
//! (`--arm FILE`, `--arm-preset NAME`); one JSON line of metrics on stdout.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use funnelbot_cli::arm;
use funnelbot_cli::cli::{self, ConfigArgs};
use funnelbot_cli::io::trajectory_csv;
use funnelbot_env::arm::{ARM_PRESET_NAMES, simulate_arm};
use funnelbot_env::{presets, simulate};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::write_atomic;

/// Simulate the Scorbot arm under PCC / SMC / FSMC (or a torque table) and print its metrics.
///
/// Any serial arm: `--arm arm.toml` or `--arm-preset NAME` (`--list-arm-presets`) runs the
/// n-joint closed loop (1 to 7 joints, PCC / SMC / FSMC on every joint) with the same `--set`
/// overrides, prints its metrics as one JSON line on stdout and a one-line summary on stderr
/// (controller, joints, completed or the breach's time and joint, RMS torque per joint).
/// `--out DIR` then writes DIR/metrics.json, DIR/trajectory.csv (t, q1..qn, qd1..qdn, e1..en,
/// bound1..boundn, tau1..taun; logged every controller period unless sim.log_period is set),
/// DIR/trajectory.png (one panel per joint: the error in the spec funnel) and DIR/arm.toml
/// (the resolved config, which `--arm` reruns). Example:
/// `simulate --arm-preset puma560-pcc --set controller.k[2]=80 --out out/puma`.
///
/// Exit codes: 0 when the run was simulated (a breach or a divergence is in the metrics), 2 for
/// bad input (naming the field, the value and what is expected), 1 for other failures.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    /// An n-joint arm loop (arm.toml: a chain preset in `arm` or a `[chain]` table, then
    /// `[controller]`, `[funnel]`, `[reference]`, ...), with --set overrides.
    #[arg(long, value_name = "FILE.toml", conflicts_with_all = ["preset", "config", "arm_preset"])]
    arm: Option<PathBuf>,
    /// A built-in n-joint arm loop (`--list-arm-presets` lists them), with --set overrides.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["preset", "config"])]
    arm_preset: Option<String>,
    /// 2-link: write the trajectory (at sim.log_period) to this CSV file. With --arm or
    /// --arm-preset: the output directory (metrics.json, trajectory.csv, trajectory.png,
    /// arm.toml).
    #[arg(long, value_name = "traj.csv | DIR")]
    out: Option<PathBuf>,
    /// Print the fully resolved config as TOML and exit.
    #[arg(long)]
    dump_config: bool,
    /// List the built-in 2-link presets (for --preset) and exit.
    #[arg(long)]
    list_presets: bool,
    /// List the built-in arm presets (for --arm-preset) and exit.
    #[arg(long)]
    list_arm_presets: bool,
}

fn run(args: Args) -> Result<(), TunerError> {
    if args.list_presets || args.list_arm_presets {
        let names: &[&str] = if args.list_presets { &presets::names() } else { &ARM_PRESET_NAMES };
        for name in names {
            println!("{name}");
        }
        return Ok(());
    }
    if args.arm.is_some() || args.arm_preset.is_some() {
        return run_arm(&args);
    }
    check_files(&args.config.config)?;
    let cfg = args.config.load()?;
    if args.dump_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    if args.out.is_some() && cfg.sim.log_period <= 0.0 {
        return Err(TunerError::Usage(
            "--out needs a trajectory: set sim.log_period > 0 (e.g. --set sim.log_period=0.01)".into(),
        ));
    }
    let rollout = simulate(&cfg)?;
    if let (Some(path), Some(tr)) = (&args.out, &rollout.trajectory) {
        write_atomic(path, trajectory_csv(tr).as_bytes())?;
    }
    let line = serde_json::to_string(&rollout.metrics).map_err(|e| TunerError::serialize("the metrics", e))?;
    println!("{line}");
    Ok(())
}

/// The n-joint loop: load, run, print the metrics line and the summary, write `--out DIR`.
fn run_arm(args: &Args) -> Result<(), TunerError> {
    let mut cfg = arm::load_arm(args.arm_preset.as_deref(), args.arm.as_deref(), &args.config.set)?;
    if args.dump_config {
        print!("{}", arm::arm_toml(&cfg)?);
        return Ok(());
    }
    if args.out.is_some() {
        arm::ensure_log(&mut cfg);
    }
    let rollout = simulate_arm(&cfg)?;
    if let Some(dir) = &args.out {
        arm::write_outputs(dir, &cfg, &rollout)?;
    }
    let line = serde_json::to_string(&rollout.metrics).map_err(|e| TunerError::serialize("the metrics", e))?;
    println!("{line}");
    eprintln!("{}", arm::summary(&cfg, &rollout.metrics));
    Ok(())
}

/// A `--config` that is missing, a directory or unreadable is bad input (exit 2), named with what
/// was expected, before any layer is read.
fn check_files(files: &[PathBuf]) -> Result<(), TunerError> {
    const EXPECTED: &str = "a TOML config file (a readable regular file)";
    for f in files {
        let problem = match std::fs::metadata(f) {
            Err(e) => return Err(TunerError::input(f, &e, EXPECTED)),
            Ok(m) if m.is_dir() => Some("it is a directory"),
            Ok(m) if !m.is_file() => Some("it is not a regular file"),
            Ok(_) => match std::fs::File::open(f) {
                Err(e) => return Err(TunerError::input(f, &e, EXPECTED)),
                Ok(_) => None,
            },
        };
        if let Some(problem) = problem {
            return Err(TunerError::Input { path: f.clone(), problem: problem.into(), expected: EXPECTED.into() });
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    cli::exit(run(Args::parse()))
}

//! `simulate`: one rollout of a preset or config; one JSON line of metrics on stdout.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use funnelbot_cli::cli::{self, ConfigArgs};
use funnelbot_cli::io::trajectory_csv;
use funnelbot_env::{presets, simulate};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::write_atomic;

/// Simulate the Scorbot arm under PCC / SMC / FSMC (or a torque table) and print its metrics.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    /// Write the trajectory (at sim.log_period) to this CSV file.
    #[arg(long, value_name = "traj.csv")]
    out: Option<PathBuf>,
    /// Print the fully resolved config as TOML and exit.
    #[arg(long)]
    dump_config: bool,
    /// List the built-in presets and exit.
    #[arg(long)]
    list_presets: bool,
}

fn run(args: Args) -> Result<(), TunerError> {
    if args.list_presets {
        for name in presets::names() {
            println!("{name}");
        }
        return Ok(());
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

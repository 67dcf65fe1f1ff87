//! `simulate`: one rollout of a preset or config; one JSON line of metrics on stdout.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use funnelbot_env::{presets, simulate};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::io::{load_config, trajectory_csv, write_atomic};

/// Simulate the Scorbot arm under PCC / SMC / FSMC (or a torque table) and print its metrics.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Built-in preset to start from (see --list-presets).
    #[arg(long)]
    preset: Option<String>,
    /// TOML config file(s) merged over the preset, in order.
    #[arg(long = "config", value_name = "FILE.toml")]
    config: Vec<PathBuf>,
    /// Override one value, e.g. `--set sim.duration=5 --set controller.k=[20,20]`.
    #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
    set: Vec<String>,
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
    let cfg = load_config(args.preset.as_deref(), &args.config, &args.set)?;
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
    let line = serde_json::to_string(&rollout.metrics).map_err(|e| TunerError::Optimiser(e.to_string()))?;
    println!("{line}");
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

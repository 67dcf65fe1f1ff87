//! `repro`: regenerate every paper figure, the claims table and the studies into one directory.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use funnelbot_experiments::{ExpError, Job, Options, run};

/// Regenerate the figures of Han & Lee (2015), `claims.md` and the studies beyond the paper.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "experiments/results")]
    out: PathBuf,
    /// Short horizons and coarse grids (what the test runs); the numbers are not the paper's.
    #[arg(long)]
    quick: bool,
    /// Run one job: fig2, fig45, fig6, fig7, claims, sampling, sdot, plants, robustness.
    #[arg(long, value_name = "NAME")]
    only: Option<String>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Take study 4's tuned gains from this `tune` result instead of tuning in-process.
    #[arg(long, value_name = "DIR/result.json")]
    tuned: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    no_progress: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let only = match args.only.as_deref().map(Job::parse).transpose() {
        Ok(j) => j,
        Err(e) => return fail(&e),
    };
    let opts = Options {
        out: args.out,
        quick: args.quick,
        only,
        threads: args.threads,
        tuned: args.tuned,
        progress: !args.no_progress,
    };
    match run(&opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => fail(&e),
    }
}

fn fail(e: &ExpError) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(e.exit_code())
}

//! `falsify`: a worst-case search of an uncertainty box around one config for the lowest
//! robustness of the funnel guarantee. Exit code 0: no counterexample found; 3: counterexample
//! found; 2: bad input; 1: failure.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use funnelbot_env::Uncertainty;
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::{ConfigArgs, ThreadArgs};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::Evaluator;
use funnelbot_tuner::falsify::{FalsifySettings, falsify};

use crate::falsify_output::{check_output_dir, write_outputs};

/// How many of the worst counterexamples are written as configs.
const SAVED_COUNTEREXAMPLES: usize = 10;

/// Search an uncertainty box around a config (e.g. `tune`'s tuned.toml) for funnel breaches.
#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    /// The uncertainty box: a TOML file with the keys of tune.toml's `[scenarios]` table except
    /// `count` and `seed` (default: the default problem's box).
    #[arg(long, value_name = "FILE.toml")]
    uncertainty: Option<PathBuf>,
    /// The search's settings: a TOML file with the keys of tune.toml's `[falsify]` table (method
    /// shares, restarts, step sizes; `--budget` and `--seed` override its budget and seed).
    #[arg(long, value_name = "FILE.toml")]
    settings: Option<PathBuf>,
    /// Simulations in all (default 3000).
    #[arg(long)]
    budget: Option<u64>,
    /// Seed of every random choice (default 0).
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    threads: ThreadArgs,
    /// Output directory.
    #[arg(long, default_value = "out/falsify")]
    out: PathBuf,
}

/// A TOML file's table into `T`, through a parsed table: `toml::from_str` straight into a
/// fixed-size array takes its first elements and drops the rest (`payload = [0, 1, 2]` read as
/// [0, 1]); deserialising the parsed value refuses the wrong length.
fn from_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, TunerError> {
    let parse = |message: String| TunerError::Parse { path: path.to_path_buf(), message: message.trim().to_string() };
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| parse(e.to_string()))?;
    T::deserialize(table).map_err(|e| parse(e.to_string()))
}

fn read_uncertainty(path: &Path) -> Result<Uncertainty, TunerError> {
    let path = path.to_path_buf();
    let text = funnelbot_tuner::files::read_input(&path, "an uncertainty box (the keys of tune.toml's [scenarios])")?;
    let u: Uncertainty = from_toml(&text, &path)?;
    u.validate("uncertainty").map_err(|source| TunerError::InFile { path: path.clone(), source })?;
    Ok(u)
}

/// Whether a counterexample was found.
fn run(args: Args, evaluator: &dyn Evaluator) -> Result<bool, TunerError> {
    let config = args.config.load()?.into_inner();
    let uncertainty = match &args.uncertainty {
        Some(path) => read_uncertainty(path)?,
        None => Uncertainty::default(),
    };
    let mut settings = match &args.settings {
        Some(path) => {
            let text =
                funnelbot_tuner::files::read_input(path, "falsifier settings (the keys of tune.toml's [falsify])")?;
            toml::from_str(&text).map_err(|e| TunerError::Parse { path: path.clone(), message: e.to_string() })?
        }
        None => FalsifySettings::default(),
    };
    settings.budget = args.budget.unwrap_or(settings.budget);
    settings.seed = args.seed.unwrap_or(settings.seed);
    settings.validate()?;
    // Before the search: a directory falsify may not write into fails now, not after it.
    check_output_dir(&args.out, SAVED_COUNTEREXAMPLES)?;
    // One run at a time writes into an output directory (`tune`, `falsify` and `mintorque` take
    // the same lock).
    let _lock = funnelbot_tuner::files::lock_dir(&args.out, "falsify")?;
    let pool = args.threads.pool()?;
    let start = Instant::now();
    let bar = ProgressBar::new(settings.budget).with_style(
        ProgressStyle::with_template("falsify [{bar:28}] {pos}/{len} simulations  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let found = pool.install(|| falsify(&config, &uncertainty, &settings, evaluator, &mut |n| bar.set_position(n)))?;
    bar.finish_and_clear();
    let out = write_outputs(&args.out, &config, &uncertainty, &settings, &found, SAVED_COUNTEREXAMPLES)?;
    let verdict = if found.counterexamples.is_empty() {
        "no counterexample".to_string()
    } else {
        format!("{} counterexamples", found.counterexamples.len())
    };
    println!(
        "falsify: {verdict} in {} simulations ({:.1} s); worst robustness {:.6}; wrote {}",
        found.evaluations,
        start.elapsed().as_secs_f64(),
        found.worst.robustness,
        out.markdown.display()
    );
    Ok(!found.counterexamples.is_empty())
}

/// `falsify` with these arguments (the first is the program name), every rollout on
/// `evaluator`; prints what the command prints and returns its exit code: 0 no counterexample
/// found, 3 counterexamples found, 2 bad input, 1 failure.
pub fn main<I, T>(argv: I, evaluator: &dyn Evaluator) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    super::run(argv, |args: Args| run(args, evaluator).map(|found| if found { 3 } else { 0 }))
}

//! `falsify`: a worst-case search of an uncertainty box around one config (the 2-link arm's, or
//! any serial arm's with `--arm` / `--arm-preset`) for the lowest robustness of the funnel
//! guarantee. Exit code 0: no counterexample found; 3: counterexample found; 2: bad input; 1:
//! failure.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use funnelbot_env::Uncertainty;
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::{ConfigArgs, ThreadArgs};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::evaluator::Evaluator;
use funnelbot_tuner::falsify::{
    AnyArm, CertifySettings, Direction, EnvelopeSettings, FalsifySettings, TwoLink, certify, envelope, falsify,
};

use crate::falsify_output::{
    CERTIFICATE, ENVELOPE, SEARCH, check_output_dir, write_certificate, write_envelope, write_outputs,
};

/// `--envelope`: simulations per search when `--budget` is not given (each of its searches is
/// a whole falsification, about twenty in all).
const ENVELOPE_BUDGET: u64 = 500;

/// How many of the worst counterexamples are written as configs.
const SAVED_COUNTEREXAMPLES: usize = 10;

/// Search an uncertainty box around a config (e.g. `tune`'s tuned.toml) for funnel breaches.
///
/// Any serial arm: `--arm arm.toml` or `--arm-preset NAME` (`simulate --list-arm-presets`)
/// searches the same box around the n-joint loop, each per-joint field one dimension per joint
/// of the chain; a joint reaching its position limit is a counterexample too. The outputs are
/// the same files; the counterexample configs rerun with `simulate --arm`.
#[derive(Parser, Debug)]
#[command(version, allow_negative_numbers = true)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    /// An n-joint arm loop (arm.toml), with --set overrides.
    #[arg(long, value_name = "FILE.toml", conflicts_with_all = ["preset", "config", "arm_preset"])]
    arm: Option<PathBuf>,
    /// A built-in n-joint arm loop, with --set overrides.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["preset", "config"])]
    arm_preset: Option<String>,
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
    /// Instead of the worst-case search: a statistical certificate. N = ⌈ln(1/δ)/ε⌉ points drawn
    /// i.i.d. from the box's law; with k failures, the exact Clopper–Pearson bound on the
    /// probability that an arm drawn from the box breaches, at confidence 1 − δ. Writes
    /// certificate.json, certificate.md and certificate-failures/NNN.toml. Exit 0 when the bound
    /// is at most ε, 3 otherwise.
    #[arg(long, conflicts_with_all = ["settings", "budget"])]
    certify: bool,
    /// --certify: the breach probability to certify, in (0, 1) (default 5e-3).
    // `requires` alone is not enforced beside `--envelope`, which conflicts with `--certify`.
    #[arg(long, requires = "certify", conflicts_with = "envelope")]
    epsilon: Option<f64>,
    /// --certify: one minus the confidence, in (0, 1) (default 1e-6).
    #[arg(long, requires = "certify", conflicts_with = "envelope")]
    delta: Option<f64>,
    /// Instead of one search: the robustness envelope. For each direction of the box (payload,
    /// friction, mass, inertia, disturbance, encoder noise, initial error, reference amplitude,
    /// offset, frequency, and all at once), the widest outward widening at which the search
    /// finds nothing and the narrowest at which it breaches, by bisection with the same search
    /// at every step (`--budget` simulations each, default 500). Writes envelope.json,
    /// envelope.md, envelope.png and the first counterexample past each edge as
    /// envelope-counterexamples/NNN.toml. Exit 3 when the stated box itself breaches, 0 otherwise.
    #[arg(long, conflicts_with = "certify")]
    envelope: bool,
    /// --envelope: the widest widening searched, in (0, 100] (default 4: ranges reaching 5× as far).
    #[arg(long, requires = "envelope")]
    max_widening: Option<f64>,
    /// --envelope: the first widening searched past the stated box, in (0, max-widening]; the
    /// next ones double it until one breaches (default 0.01).
    #[arg(long, requires = "envelope")]
    smallest_widening: Option<f64>,
    /// --envelope: bisection steps per edge, 0..=20: an edge at w is placed to w / 2^bisections
    /// (default 4).
    #[arg(long, requires = "envelope")]
    bisections: Option<usize>,
    /// --envelope: the directions, comma-separated (default all: payload, friction_scale,
    /// mass_scale, inertia_scale, disturbance_scale, encoder_noise, initial_error,
    /// reference_amplitude_scale, reference_offset, reference_frequency_scale, whole).
    #[arg(long, requires = "envelope", value_delimiter = ',')]
    directions: Option<Vec<String>>,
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

/// The config searched around.
enum Base {
    TwoLink(funnelbot_env::Config),
    Arm(funnelbot_env::arm::ArmConfig),
}

/// Whether a counterexample was found.
fn run(args: Args, evaluator: &dyn Evaluator) -> Result<bool, TunerError> {
    let base = match (&args.arm, &args.arm_preset) {
        (None, None) => Base::TwoLink(args.config.load()?.into_inner()),
        (file, preset) => Base::Arm(crate::arm::load_arm(preset.as_deref(), file.as_deref(), &args.config.set)?),
    };
    let uncertainty = match &args.uncertainty {
        Some(path) => read_uncertainty(path)?,
        None => Uncertainty::default(),
    };
    if args.certify {
        return run_certificate(&args, &base, &uncertainty, evaluator);
    }
    let mut settings = match &args.settings {
        Some(path) => {
            let text =
                funnelbot_tuner::files::read_input(path, "falsifier settings (the keys of tune.toml's [falsify])")?;
            toml::from_str(&text).map_err(|e| TunerError::Parse { path: path.clone(), message: e.to_string() })?
        }
        None => FalsifySettings::default(),
    };
    let default_budget = if args.envelope && args.settings.is_none() { ENVELOPE_BUDGET } else { settings.budget };
    settings.budget = args.budget.unwrap_or(default_budget);
    settings.seed = args.seed.unwrap_or(settings.seed);
    settings.validate()?;
    if args.envelope {
        return run_envelope(&args, &base, &uncertainty, &settings, evaluator);
    }
    // Before the search: a directory falsify may not write into fails now, not after it.
    check_output_dir(&args.out, &SEARCH, SAVED_COUNTEREXAMPLES)?;
    // One run at a time writes into an output directory (`tune`, `falsify` and `mintorque` take
    // the same lock).
    let _lock = funnelbot_tuner::files::lock_dir(&args.out, "falsify")?;
    let pool = args.threads.pool()?;
    let start = Instant::now();
    let bar = progress_bar(settings.budget, "simulations");
    let mut progress = |n| bar.set_position(n);
    // (counterexamples, simulations, worst robustness, falsify.md)
    let (found, evaluations, worst, markdown) = match &base {
        Base::TwoLink(config) => {
            let f = pool.install(|| falsify::<TwoLink>(config, &uncertainty, &settings, evaluator, &mut progress))?;
            bar.finish_and_clear();
            let out = write_outputs::<TwoLink>(&args.out, config, &uncertainty, &settings, &f, SAVED_COUNTEREXAMPLES)?;
            (f.counterexamples.len(), f.evaluations, f.worst.robustness, out.markdown)
        }
        Base::Arm(arm) => {
            let f = pool.install(|| falsify::<AnyArm>(arm, &uncertainty, &settings, evaluator, &mut progress))?;
            bar.finish_and_clear();
            let out = write_outputs::<AnyArm>(&args.out, arm, &uncertainty, &settings, &f, SAVED_COUNTEREXAMPLES)?;
            (f.counterexamples.len(), f.evaluations, f.worst.robustness, out.markdown)
        }
    };
    let verdict = if found == 0 { "no counterexample".to_string() } else { format!("{found} counterexamples") };
    println!(
        "falsify: {verdict} in {evaluations} simulations ({:.1} s); worst robustness {worst:.6}; wrote {}",
        start.elapsed().as_secs_f64(),
        markdown.display()
    );
    Ok(found > 0)
}

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    ProgressBar::new(len).with_style(
        ProgressStyle::with_template(&format!("falsify [{{bar:28}}] {{pos}}/{{len}} {what}  ETA {{eta}} {{msg}}"))
            .expect("valid template")
            .progress_chars("=> "),
    )
}

/// `--certify`: the draws, the bound, the files; whether it is not certified.
fn run_certificate(
    args: &Args,
    base: &Base,
    uncertainty: &Uncertainty,
    evaluator: &dyn Evaluator,
) -> Result<bool, TunerError> {
    let defaults = CertifySettings::default();
    let settings = CertifySettings {
        epsilon: args.epsilon.unwrap_or(defaults.epsilon),
        delta: args.delta.unwrap_or(defaults.delta),
        seed: args.seed.unwrap_or(defaults.seed),
    };
    settings.validate()?;
    check_output_dir(&args.out, &CERTIFICATE, SAVED_COUNTEREXAMPLES)?;
    let _lock = funnelbot_tuner::files::lock_dir(&args.out, "falsify")?;
    let pool = args.threads.pool()?;
    let start = Instant::now();
    let bar = progress_bar(settings.draws(), "draws");
    let mut progress = |n| bar.set_position(n);
    let (statement, certified, markdown) = match base {
        Base::TwoLink(config) => {
            let c = pool.install(|| certify::<TwoLink>(config, uncertainty, &settings, evaluator, &mut progress))?;
            bar.finish_and_clear();
            let out = write_certificate::<TwoLink>(&args.out, config, uncertainty, &c, SAVED_COUNTEREXAMPLES)?;
            (c.statement(), c.certified, out.markdown)
        }
        Base::Arm(arm) => {
            let c = pool.install(|| certify::<AnyArm>(arm, uncertainty, &settings, evaluator, &mut progress))?;
            bar.finish_and_clear();
            let out = write_certificate::<AnyArm>(&args.out, arm, uncertainty, &c, SAVED_COUNTEREXAMPLES)?;
            (c.statement(), c.certified, out.markdown)
        }
    };
    println!("falsify --certify: {statement} ({:.1} s); wrote {}", start.elapsed().as_secs_f64(), markdown.display());
    Ok(!certified)
}

/// `--envelope`: the searches, the edges, the files; whether the stated box itself breaches.
fn run_envelope(
    args: &Args,
    base: &Base,
    uncertainty: &Uncertainty,
    settings: &FalsifySettings,
    evaluator: &dyn Evaluator,
) -> Result<bool, TunerError> {
    let defaults = EnvelopeSettings::default();
    let directions = match &args.directions {
        Some(names) => names.iter().map(|n| Direction::parse(n.trim())).collect::<Result<Vec<_>, _>>()?,
        None => defaults.directions.clone(),
    };
    let env_settings = EnvelopeSettings {
        max_widening: args.max_widening.unwrap_or(defaults.max_widening),
        smallest_widening: args.smallest_widening.unwrap_or(defaults.smallest_widening),
        bisections: args.bisections.unwrap_or(defaults.bisections),
        directions,
    };
    env_settings.validate()?;
    // Up to one counterexample per direction is written.
    check_output_dir(&args.out, &ENVELOPE, env_settings.directions.len())?;
    let _lock = funnelbot_tuner::files::lock_dir(&args.out, "falsify")?;
    let pool = args.threads.pool()?;
    let start = Instant::now();
    // The stated box, then per direction the doublings and the bisections (fewer when an edge is
    // near or breaches at the stated box).
    let doublings = (env_settings.max_widening / env_settings.smallest_widening).log2().ceil() as usize + 1;
    let most = 1 + env_settings.directions.len() * (doublings + env_settings.bisections);
    let bar = progress_bar(most as u64, "searches");
    let mut progress = |d: Direction, n: usize| {
        bar.set_message(d.name());
        bar.set_position(n as u64);
    };
    let (stated_breaches, summary, markdown) = match base {
        Base::TwoLink(config) => {
            let e = pool.install(|| {
                envelope::<TwoLink>(config, uncertainty, settings, &env_settings, evaluator, &mut progress)
            })?;
            bar.finish_and_clear();
            let out = write_envelope::<TwoLink>(&args.out, config, uncertainty, &e)?;
            (e.edges[0].clean.is_none(), envelope_summary(&e.edges), out.markdown)
        }
        Base::Arm(arm) => {
            let e = pool
                .install(|| envelope::<AnyArm>(arm, uncertainty, settings, &env_settings, evaluator, &mut progress))?;
            bar.finish_and_clear();
            let out = write_envelope::<AnyArm>(&args.out, arm, uncertainty, &e)?;
            (e.edges[0].clean.is_none(), envelope_summary(&e.edges), out.markdown)
        }
    };
    println!("falsify --envelope: {summary} ({:.1} s); wrote {}", start.elapsed().as_secs_f64(), markdown.display());
    Ok(stated_breaches)
}

/// One line: each direction's edge (`payload 0.75–1.00`: clean at 0.75, breached at 1.00).
fn envelope_summary<P, M>(edges: &[funnelbot_tuner::falsify::Edge<P, M>]) -> String {
    if edges.first().is_some_and(|e| e.clean.is_none()) {
        return "the stated box breaches (no widening is clean)".into();
    }
    let parts: Vec<String> = edges
        .iter()
        .map(|e| match e.breached {
            _ if !e.widened => format!("{} not widened", e.direction.name()),
            Some(b) => format!("{} {:.4}–{b:.4}", e.direction.name(), e.clean.unwrap_or(0.0)),
            None => format!("{} > {:.4}", e.direction.name(), e.clean.unwrap_or(0.0)),
        })
        .collect();
    format!("widest clean widening by direction: {}", parts.join(", "))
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

//! The shared machinery: options, the error type, the job list, rollouts and small helpers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use funnelbot_env::{Config, Layers, Metrics, Resolved, Rollout, Trajectory, simulate, simulate_batch};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::plot::PlotError;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

/// Everything `repro` can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExpError {
    /// A preset or override was rejected by the simulator.
    #[error("{context}: {source}")]
    Config { context: String, source: funnelbot_env::Error },
    /// The tuner failed (study 4).
    #[error(transparent)]
    Tuner(#[from] TunerError),
    /// A figure could not be drawn or written.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// Wrong use of the command line.
    #[error("{0}")]
    Usage(String),
}

impl ExpError {
    /// Exit code: 2 for bad input, 1 for failures.
    pub fn exit_code(&self) -> u8 {
        match self {
            ExpError::Usage(_) | ExpError::Config { .. } => 2,
            ExpError::Tuner(e) => e.exit_code() as u8,
            _ => 1,
        }
    }
}

/// One piece of the reproduction, selectable with `--only`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Job {
    Fig2,
    Fig45,
    Fig6,
    Fig7,
    Claims,
    Sampling,
    Sdot,
    Plants,
    Robustness,
}

impl Job {
    pub const ALL: [Job; 9] = [
        Job::Fig2,
        Job::Fig45,
        Job::Fig6,
        Job::Fig7,
        Job::Claims,
        Job::Sampling,
        Job::Sdot,
        Job::Plants,
        Job::Robustness,
    ];

    /// The `--only` name.
    pub fn name(self) -> &'static str {
        match self {
            Job::Fig2 => "fig2",
            Job::Fig45 => "fig45",
            Job::Fig6 => "fig6",
            Job::Fig7 => "fig7",
            Job::Claims => "claims",
            Job::Sampling => "sampling",
            Job::Sdot => "sdot",
            Job::Plants => "plants",
            Job::Robustness => "robustness",
        }
    }

    /// Parse an `--only` name (also `study1`..`study4`, `fig4`, `fig5`).
    pub fn parse(name: &str) -> Result<Job, ExpError> {
        let alias = match name {
            "fig4" | "fig5" => "fig45",
            "study1" => "sampling",
            "study2" => "sdot",
            "study3" => "plants",
            "study4" => "robustness",
            other => other,
        };
        Job::ALL.into_iter().find(|j| j.name() == alias).ok_or_else(|| {
            let names: Vec<_> = Job::ALL.iter().map(|j| j.name()).collect();
            ExpError::Usage(format!("--only {name}: unknown; expected one of {}", names.join(", ")))
        })
    }

    /// Rollouts (and tuner evaluations) this job performs, for the progress bar.
    fn units(self, ctx: &Ctx) -> u64 {
        match self {
            Job::Fig2 => 9,
            Job::Fig45 => 3,
            Job::Fig6 => 1,
            Job::Fig7 => 3,
            Job::Claims => crate::claims::units(),
            Job::Sampling => crate::studies::sampling::units(ctx),
            Job::Sdot => crate::studies::sdot::units(),
            Job::Plants => crate::studies::plants::units(),
            Job::Robustness => crate::studies::robustness::units(ctx),
        }
    }
}

/// Command-line options of `repro`.
#[derive(Clone, Debug)]
pub struct Options {
    /// Output directory (created).
    pub out: PathBuf,
    /// Short horizons and coarse grids (the test mode).
    pub quick: bool,
    /// Run one job only.
    pub only: Option<Job>,
    /// Worker threads (None: all cores).
    pub threads: Option<usize>,
    /// A tuner `result.json` to take the tuned gains from instead of tuning in-process.
    pub tuned: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            out: PathBuf::from("experiments/results"),
            quick: false,
            only: None,
            threads: None,
            tuned: None,
            progress: true,
        }
    }
}

/// What one job wrote.
#[derive(Clone, Debug, Default)]
pub struct Outputs {
    /// Files written (relative to the output directory).
    pub files: Vec<String>,
    /// Markdown for `studies.md` (studies only).
    pub studies_md: String,
    /// Markdown for `claims.md` (claims only).
    pub claims_md: String,
}

/// The run context shared by every job.
pub struct Ctx {
    pub out: PathBuf,
    pub quick: bool,
    pub tuned: Option<PathBuf>,
    pub bar: ProgressBar,
}

/// Simulated horizon of every rollout in quick mode (s).
pub const QUICK_DURATION: f64 = 0.4;

/// One rollout: a preset plus `key=value` overrides (what `simulate --preset P --set ...` runs).
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    pub preset: String,
    pub sets: Vec<String>,
    /// Keep the trajectory (the preset's `sim.log_period`); otherwise metrics only.
    pub log: bool,
}

impl Run {
    pub fn new(preset: &str, sets: &[&str]) -> Self {
        Self { preset: preset.into(), sets: sets.iter().map(|s| s.to_string()).collect(), log: false }
    }

    pub fn logged(mut self) -> Self {
        self.log = true;
        self
    }

    pub fn with(mut self, set: impl Into<String>) -> Self {
        self.sets.push(set.into());
        self
    }

    /// The equivalent `simulate` command (runnable as written in a shell).
    pub fn command(&self) -> String {
        let mut s = format!("cargo run --release --bin simulate -- --preset {}", self.preset);
        for set in &self.sets {
            if set.contains(['[', ' ', '"']) {
                let _ = write!(s, " --set '{set}'");
            } else {
                let _ = write!(s, " --set {set}");
            }
        }
        s
    }
}

impl Ctx {
    /// The resolved config of a run (quick horizon applied first, so a run's own overrides win).
    pub fn config(&self, run: &Run) -> Result<Config, ExpError> {
        let context = || format!("preset {} with {:?}", run.preset, run.sets);
        let wrap = |source| ExpError::Config { context: context(), source };
        let mut layers = Layers::preset(&run.preset).map_err(wrap)?;
        if self.quick {
            layers.set(&format!("sim.duration={QUICK_DURATION}")).map_err(wrap)?;
        }
        for s in &run.sets {
            layers.set(s).map_err(wrap)?;
        }
        if !run.log {
            layers.set("sim.log_period=0").map_err(wrap)?;
        }
        layers.build().map(Resolved::into_inner).map_err(wrap)
    }

    /// Simulate one run and count it on the progress bar.
    pub fn rollout(&self, run: &Run) -> Result<Rollout, ExpError> {
        let cfg = self.config(run)?;
        let r = self.simulate(&cfg, &format!("preset {}", run.preset))?;
        Ok(r)
    }

    /// Resolve and simulate a config (the caller may have changed it) and count it on the
    /// progress bar.
    pub fn simulate(&self, cfg: &Config, context: &str) -> Result<Rollout, ExpError> {
        let r = Resolved::new(cfg.clone())
            .and_then(|c| simulate(&c))
            .map_err(|source| ExpError::Config { context: context.into(), source })?;
        self.bar.inc(1);
        Ok(r)
    }

    /// Simulate runs in parallel (results in input order).
    pub fn rollouts(&self, runs: &[Run]) -> Result<Vec<Rollout>, ExpError> {
        let cfgs = runs
            .iter()
            .map(|r| Ok((self.config(r)?, format!("preset {}", r.preset))))
            .collect::<Result<Vec<_>, ExpError>>()?;
        self.simulate_many(&cfgs).into_iter().collect()
    }

    /// Resolve and simulate configs (each with the context its error names) in parallel,
    /// results in order: each thread's share in lockstep batches on SIMD lanes
    /// ([`funnelbot_env::simulate_batch`], the same bits as [`Ctx::simulate`] each), counted
    /// on the progress bar as they finish.
    pub fn simulate_many(&self, cfgs: &[(Config, String)]) -> Vec<Result<Rollout, ExpError>> {
        // Several chunks per thread, so that the bar moves; each still fills the lanes many times.
        let chunk = funnelbot_env::batch::chunk_len(cfgs.len(), 8 * rayon::current_num_threads());
        let chunks: Vec<Vec<Result<Rollout, ExpError>>> = cfgs
            .par_chunks(chunk)
            .map(|chunk| {
                let resolved: Vec<Result<Resolved, _>> = chunk.iter().map(|(c, _)| Resolved::new(c.clone())).collect();
                let ok: Vec<Resolved> = resolved.iter().filter_map(|r| r.as_ref().ok().cloned()).collect();
                let mut runs = simulate_batch(&ok).into_iter();
                let out: Vec<_> = resolved
                    .into_iter()
                    .zip(chunk)
                    .map(|(r, (_, context))| {
                        r.and_then(|_| runs.next().expect("one run per resolved config"))
                            .map_err(|source| ExpError::Config { context: context.clone(), source })
                    })
                    .collect();
                self.bar.inc(out.len() as u64);
                out
            })
            .collect();
        chunks.into_iter().flatten().collect()
    }

    /// Path of an output file.
    pub fn path(&self, name: &str) -> PathBuf {
        self.out.join(name)
    }

    /// Write a text file into the output directory.
    pub fn write(&self, name: &str, text: &str) -> Result<(), ExpError> {
        write_text(&self.path(name), text)
    }
}

pub(crate) fn write_text(path: &Path, text: &str) -> Result<(), ExpError> {
    funnelbot_tuner::io::write_atomic(path, text.as_bytes()).map_err(|e| match e {
        TunerError::Io { path, source } => ExpError::Io { path, source },
        other => ExpError::Tuner(other),
    })
}

/// The trajectory of a logged rollout.
pub fn traj(r: &Rollout) -> &Trajectory {
    static EMPTY: std::sync::OnceLock<Trajectory> = std::sync::OnceLock::new();
    r.trajectory.as_ref().unwrap_or_else(|| EMPTY.get_or_init(Trajectory::default))
}

/// The run left the funnel or blew up.
pub fn failed(m: &Metrics) -> bool {
    m.breach.is_some() || m.divergence.is_some()
}

/// Time of the first breach or divergence (s).
pub fn fail_time(m: &Metrics) -> Option<f64> {
    match (&m.breach, &m.divergence) {
        (Some(b), Some(d)) => Some(b.t.min(d.t)),
        (Some(b), None) => Some(b.t),
        (None, Some(d)) => Some(d.t),
        (None, None) => None,
    }
}

/// "no" or "joint 2 at 1.111 s" (breach) / "diverged at 1.659 s".
pub fn breach_text(m: &Metrics) -> String {
    match (&m.breach, &m.divergence) {
        (Some(b), _) => format!("joint {} at {:.3} s", b.joint, b.t),
        (None, Some(d)) => format!("diverged at {:.3} s", d.t),
        (None, None) => "no".into(),
    }
}

/// The points of (t, y) with lo ≤ t ≤ hi.
pub fn window(t: &[f64], y: &[f64], lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    t.iter().zip(y).filter(|(t, _)| **t >= lo && **t <= hi).map(|(t, y)| (*t, *y)).unzip()
}

/// Run the selected jobs; returns the files written (relative to the output directory).
pub fn run(opts: &Options) -> Result<Vec<String>, ExpError> {
    let threads = opts.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        return Err(ExpError::Usage("--threads 0: expected at least 1".into()));
    }
    std::fs::create_dir_all(&opts.out).map_err(|source| ExpError::Io { path: opts.out.clone(), source })?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| ExpError::Usage(format!("--threads {threads}: {e}")))?;
    let jobs: Vec<Job> = match opts.only {
        Some(j) => vec![j],
        None => Job::ALL.to_vec(),
    };
    let bar = if opts.progress { ProgressBar::new(0) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("repro [{bar:30}] {pos}/{len} rollouts  {msg}  {elapsed} (ETA {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let ctx = Ctx { out: opts.out.clone(), quick: opts.quick, tuned: opts.tuned.clone(), bar };
    ctx.bar.set_length(jobs.iter().map(|j| j.units(&ctx)).sum());
    let start = Instant::now();
    let mut files = Vec::new();
    let mut studies_md = String::new();
    let mut timings = Vec::new();
    for job in jobs {
        ctx.bar.set_message(job.name());
        let t0 = Instant::now();
        let out = pool.install(|| run_job(&ctx, job))?;
        timings.push((job.name(), t0.elapsed().as_secs_f64()));
        files.extend(out.files);
        if !out.claims_md.is_empty() {
            ctx.write("claims.md", &out.claims_md)?;
            files.push("claims.md".into());
        }
        studies_md.push_str(&out.studies_md);
    }
    if !studies_md.is_empty() {
        let head = format!(
            "# Studies beyond the paper (generated)\n\nWritten by `cargo run --release -p funnelbot-experiments --bin repro{}`; every number below comes from that run.\n\n",
            if opts.quick { " -- --quick" } else { "" }
        );
        ctx.write("studies.md", &format!("{head}{studies_md}"))?;
        files.push("studies.md".into());
    }
    ctx.bar.finish_and_clear();
    let mut summary = format!(
        "repro{}: {} jobs, {} files in {:.1} s on {threads} threads\n",
        if opts.quick { " --quick" } else { "" },
        timings.len(),
        files.len(),
        start.elapsed().as_secs_f64()
    );
    for (name, secs) in &timings {
        let _ = writeln!(summary, "  {name:<10} {secs:7.1} s");
    }
    ctx.write("timing.txt", &summary)?;
    eprint!("{summary}");
    Ok(files)
}

fn run_job(ctx: &Ctx, job: Job) -> Result<Outputs, ExpError> {
    match job {
        Job::Fig2 => crate::figures::fig2(ctx),
        Job::Fig45 => crate::figures::fig45(ctx),
        Job::Fig6 => crate::figures::fig6(ctx),
        Job::Fig7 => crate::figures::fig7(ctx),
        Job::Claims => crate::claims::claims(ctx),
        Job::Sampling => crate::studies::sampling::run(ctx),
        Job::Sdot => crate::studies::sdot::run(ctx),
        Job::Plants => crate::studies::plants::run(ctx),
        Job::Robustness => crate::studies::robustness::run(ctx),
    }
}

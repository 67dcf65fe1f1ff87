//! The shared machinery of the jobs: the error type, the run context, rollouts and small helpers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use funnelbot_env::{Config, Layers, Metrics, Resolved, Rollout, Trajectory, simulate, simulate_batch};
use funnelbot_plot::{Figure, Heatmap, PlotError};
use funnelbot_tuner::TunerError;
use indicatif::ProgressBar;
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
    /// A figure could not be drawn.
    #[error("plot {}: {source}", path.display())]
    Plot { path: PathBuf, source: PlotError },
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
    write_bytes(path, text.as_bytes())
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), ExpError> {
    funnelbot_tuner::files::write_atomic(path, bytes).map_err(|e| match e {
        TunerError::Io { path, source } => ExpError::Io { path, source },
        other => ExpError::Tuner(other),
    })
}

/// Render a figure and write it as a PNG.
pub fn write_png(path: &Path, fig: &Figure) -> Result<(), ExpError> {
    let png = funnelbot_plot::render_png(fig).map_err(|source| ExpError::Plot { path: path.to_path_buf(), source })?;
    write_bytes(path, &png)
}

/// Render a heat map and write it as a PNG.
pub fn write_heatmap_png(path: &Path, map: &Heatmap) -> Result<(), ExpError> {
    let png = funnelbot_plot::render_heatmap_png(map)
        .map_err(|source| ExpError::Plot { path: path.to_path_buf(), source })?;
    write_bytes(path, &png)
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

//! The job list and the dispatch: which pieces `repro` runs, in what order, and what it writes
//! around them (`claims.md`, `studies.md`, `timing.txt`). The top of the crate: it names every
//! job's module, and none of them names it.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::common::{Ctx, ExpError, Outputs};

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

    /// Parse an `--only` name; the names jobs had before a rename (`fig4`, `fig5`, `study1` ..
    /// `study4`) are refused naming the current one.
    pub fn parse(name: &str) -> Result<Job, ExpError> {
        let renamed = match name {
            "fig4" | "fig5" => Some("fig45"),
            "study1" => Some("sampling"),
            "study2" => Some("sdot"),
            "study3" => Some("plants"),
            "study4" => Some("robustness"),
            _ => None,
        };
        if let Some(new) = renamed {
            return Err(ExpError::Usage(format!("--only {name}: renamed `{new}` (the old name is not read)")));
        }
        Job::ALL.into_iter().find(|j| j.name() == name).ok_or_else(|| {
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

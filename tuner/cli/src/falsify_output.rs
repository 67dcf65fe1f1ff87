//! What the `falsify` binary writes: `falsify.json`, `counterexamples/NNN.toml` (complete
//! configs that `simulate --config` reproduces, `simulate --arm` for an n-joint arm) and
//! `falsify.md` with `worst.png`, the worst case re-simulated with a trajectory; the
//! certificate's and the envelope's files beside them under their own names ([`Files`]). The
//! files are the same for both kinds of arm; [`Shown`] is what differs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use funnelbot_env::arm::{ArmConfig, simulate_arm};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::{Config, Resolved, Uncertainty, simulate};

use crate::io::write_png;
use funnelbot_plot::{Figure, Panel, Series};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::falsify::{
    AnyArm, BreachKind, Certificate, Envelope, Evaluation, Falsification, FalsifySettings, MethodSummary,
    SEED_DIMENSION, Subject, TwoLink,
};
use funnelbot_tuner::files::{read_input, write_atomic};

/// Log period of the worst case's re-simulation when the config logs nothing (s).
const PLOT_LOG_PERIOD: f64 = 0.005;

/// `falsify.json`.
#[derive(Serialize)]
struct Json<'a, P: Serialize, M: Serialize> {
    settings: &'a FalsifySettings,
    uncertainty: &'a Uncertainty,
    dimensions: &'a [String],
    evaluations: u64,
    worst_robustness: f64,
    counterexample_count: usize,
    worst: &'a Evaluation<P, M>,
    methods: &'a [MethodSummary],
    counterexamples: &'a [Evaluation<P, M>],
    /// The counterexample configs this run wrote (relative to the output directory): the only
    /// files of `counterexamples/` the next run into the same directory may replace or remove.
    counterexample_files: &'a [String],
}

/// The names of one kind of run's files inside the output directory: the search's
/// ([`SEARCH`]) or the certificate's ([`CERTIFICATE`]), so that the two can share a directory
/// without either replacing the other's files.
#[derive(Clone, Copy, Debug)]
pub struct Files {
    /// The JSON document, which lists the counterexample files the run wrote.
    pub json: &'static str,
    pub markdown: &'static str,
    /// The directory of the counterexample configs.
    pub counterexamples: &'static str,
    pub plot: &'static str,
}

/// `falsify`'s files.
pub const SEARCH: Files =
    Files { json: "falsify.json", markdown: "falsify.md", counterexamples: "counterexamples", plot: "worst.png" };

/// `falsify --certify`'s files.
pub const CERTIFICATE: Files = Files {
    json: "certificate.json",
    markdown: "certificate.md",
    counterexamples: "certificate-failures",
    plot: "certificate-worst.png",
};

/// `falsify --envelope`'s files.
pub const ENVELOPE: Files = Files {
    json: "envelope.json",
    markdown: "envelope.md",
    counterexamples: "envelope-counterexamples",
    plot: "envelope.png",
};

impl Files {
    /// The name of the `i`-th (1-based) counterexample config, relative to the output directory.
    fn counterexample(&self, i: usize) -> String {
        format!("{}/{i:03}.toml", self.counterexamples)
    }
}

/// The counterexample configs the last run of this kind wrote into `dir` (its JSON's
/// `counterexample_files`); none when there is no readable one. A JSON file that is a link is
/// not trusted, and only names of our own form count.
fn previous_counterexamples(dir: &Path, files: &Files) -> Vec<String> {
    let json = dir.join(files.json);
    if !std::fs::symlink_metadata(&json).is_ok_and(|m| m.file_type().is_file()) {
        return Vec::new();
    }
    let Some(doc) = read_input(&json, files.json).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    else {
        return Vec::new();
    };
    let names = doc.get("counterexample_files").and_then(|v| v.as_array()).cloned().unwrap_or_default();
    names
        .iter()
        .filter_map(|v| v.as_str())
        .filter(|n| (1..=999).any(|i| *n == files.counterexample(i)))
        .map(str::to_string)
        .collect()
}

/// Check that `falsify` may write its outputs into `dir` before any work: `counterexamples/` is a
/// real directory (not a link), and each of the `keep` counterexample names it may write is free
/// or was written by the last run there. Nothing of the user's is replaced or removed.
pub fn check_output_dir(dir: &Path, files: &Files, keep: usize) -> Result<(), TunerError> {
    claim_output_dir(dir, files, keep).map(|_| ())
}

/// [`check_output_dir`], returning the last run's counterexample files (the ones this run may
/// replace or remove).
fn claim_output_dir(dir: &Path, files: &Files, keep: usize) -> Result<Vec<String>, TunerError> {
    let refuse = |message: String| TunerError::OutputDir { path: dir.to_path_buf(), message };
    if let Ok(m) = std::fs::symlink_metadata(dir)
        && !m.is_dir()
    {
        return Err(refuse("it exists and is not a directory".into()));
    }
    let cx_dir = dir.join(files.counterexamples);
    match std::fs::symlink_metadata(&cx_dir) {
        Ok(m) if !m.is_dir() => {
            return Err(refuse(format!(
                "{} is not a directory (a symbolic link or a file); falsify writes only into its own directory there",
                cx_dir.display()
            )));
        }
        _ => {}
    }
    let previous = previous_counterexamples(dir, files);
    for name in (1..=keep).map(|i| files.counterexample(i)) {
        let path = dir.join(&name);
        if std::fs::symlink_metadata(&path).is_ok() && !previous.contains(&name) {
            return Err(refuse(format!(
                "{} is not a file of an earlier `falsify` run here (its {} does not list it); move it or choose another --out",
                path.display(),
                files.json
            )));
        }
    }
    Ok(previous)
}

/// The files written.
#[derive(Clone, Debug, PartialEq)]
pub struct WrittenOutputs {
    pub json: PathBuf,
    pub markdown: PathBuf,
    /// `None` when the worst case has no run to plot (a rejected initial condition).
    pub plot: Option<PathBuf>,
    pub counterexamples: Vec<PathBuf>,
}

/// Write the outputs of `f` into `dir`: the JSON, the `keep` worst counterexamples as configs
/// (the last run's counterexample files, as its `falsify.json` lists them, are replaced or
/// removed; nothing else in `counterexamples/` is touched: [`check_output_dir`]), the plot and
/// the note.
pub fn write_outputs<S: Shown>(
    dir: &Path,
    config: &S::Config,
    uncertainty: &Uncertainty,
    settings: &FalsifySettings,
    f: &Falsification<S::Point, S::Metrics>,
    keep: usize,
) -> Result<WrittenOutputs, TunerError> {
    let files = &SEARCH;
    let names: Vec<String> = (1..=f.counterexamples.len().min(keep)).map(|i| files.counterexample(i)).collect();
    let doc = Json {
        settings,
        uncertainty,
        dimensions: &f.dimensions,
        evaluations: f.evaluations,
        worst_robustness: f.worst.robustness,
        counterexample_count: f.counterexamples.len(),
        worst: &f.worst,
        methods: &f.methods,
        counterexamples: &f.counterexamples,
        counterexample_files: &names,
    };
    let text = serde_json::to_string_pretty(&doc).map_err(|e| TunerError::serialize("falsify.json", e))?;
    let (json, written) = write_run::<S>(dir, files, config, &text, &f.counterexamples, &names)?;
    let plot = S::plot_worst(dir, files.plot, config, &f.worst)?;
    let markdown = dir.join(files.markdown);
    let dimensions = S::dimensions(config, uncertainty)?;
    write_atomic(&markdown, note::<S>(f, settings, &dimensions, plot.is_some(), written.len()).as_bytes())?;
    Ok(WrittenOutputs { json, markdown, plot, counterexamples: written })
}

/// `certificate.json`.
#[derive(Serialize)]
struct CertificateJson<'a, P: Serialize, M: Serialize> {
    statement: String,
    uncertainty: &'a Uncertainty,
    dimensions: &'a [String],
    #[serde(flatten)]
    certificate: &'a Certificate<P, M>,
    counterexample_files: &'a [String],
}

/// Write a certificate into `dir`: `certificate.json` (the statement, the settings, the box, N,
/// k, the bound and every failing draw), the `keep` worst failures as configs in
/// `certificate-failures/` (with the same care for earlier files as [`write_outputs`]),
/// `certificate-worst.png` and `certificate.md`.
pub fn write_certificate<S: Shown>(
    dir: &Path,
    config: &S::Config,
    uncertainty: &Uncertainty,
    c: &Certificate<S::Point, S::Metrics>,
    keep: usize,
) -> Result<WrittenOutputs, TunerError> {
    let files = &CERTIFICATE;
    let dimensions: Vec<String> = S::dimensions(config, uncertainty)?.into_iter().map(|d| d.name).collect();
    let names: Vec<String> = (1..=c.counterexamples.len().min(keep)).map(|i| files.counterexample(i)).collect();
    let doc = CertificateJson {
        statement: c.statement(),
        uncertainty,
        dimensions: &dimensions,
        certificate: c,
        counterexample_files: &names,
    };
    let text = serde_json::to_string_pretty(&doc).map_err(|e| TunerError::serialize("certificate.json", e))?;
    let (json, written) = write_run::<S>(dir, files, config, &text, &c.counterexamples, &names)?;
    let plot = S::plot_worst(dir, files.plot, config, &c.worst)?;
    let markdown = dir.join(files.markdown);
    let mut md = format!(
        "# funnelbot falsify --certify\n\n**{}.**\n\n{} points drawn i.i.d. from the box's law (seed {}: \
         scale factors log-uniform, the rest uniform), each simulated as `falsify` simulates a point; \
         a failure is any counterexample kind. The bound is the exact one-sided Clopper–Pearson bound \
         on the probability that an arm drawn from this box breaches, at confidence 1 − δ over the draws. \
         It is a statement about random arms of the box, not a proof that none breaches: the rare \
         corners a worst-case search finds (`falsify`) can be missed by every draw.\n\n\
         Lowest robustness among the draws: ρ = {:.6} ({}).\n",
        c.statement(),
        c.draws,
        c.settings.seed,
        c.worst.robustness,
        kind_name(&c.worst),
    );
    if plot.is_some() {
        md.push_str(&format!("\n![lowest robustness]({})\n", files.plot));
    }
    if !written.is_empty() {
        md.push_str(&format!(
            "\n## Failures\n\nThe {} worst are in `{}/NNN.toml`; `{} {}` reruns the first. Every one is in `certificate.json`.\n",
            written.len(),
            files.counterexamples,
            S::RERUN,
            files.counterexample(1),
        ));
    }
    write_atomic(&markdown, md.as_bytes())?;
    Ok(WrittenOutputs { json, markdown, plot, counterexamples: written })
}

/// `envelope.json`.
#[derive(Serialize)]
struct EnvelopeJson<'a, P: Serialize, M: Serialize> {
    uncertainty: &'a Uncertainty,
    #[serde(flatten)]
    envelope: &'a Envelope<P, M>,
    /// Per edge, in order: its first counterexample's config file, if it has one.
    counterexample_files: &'a [String],
}

/// Write an envelope into `dir`: `envelope.json` (settings, the stated box, every search of every
/// direction), the first counterexample past each edge as a config in
/// `envelope-counterexamples/NNN.toml` (in the order of the table; with the same care for
/// earlier files as [`write_outputs`]), `envelope.png` (the worst ρ against the widening, one
/// line per direction) and `envelope.md` (the table).
pub fn write_envelope<S: Shown>(
    dir: &Path,
    config: &S::Config,
    stated: &Uncertainty,
    envelope: &Envelope<S::Point, S::Metrics>,
) -> Result<WrittenOutputs, TunerError> {
    let files = &ENVELOPE;
    // The first counterexample past each breached edge, in the order of the edges.
    let cx: Vec<Evaluation<S::Point, S::Metrics>> =
        envelope.edges.iter().filter_map(|e| e.first_counterexample.clone()).collect();
    let names: Vec<String> = (1..=cx.len()).map(|i| files.counterexample(i)).collect();
    let doc = EnvelopeJson { uncertainty: stated, envelope, counterexample_files: &names };
    let text = serde_json::to_string_pretty(&doc).map_err(|e| TunerError::serialize("envelope.json", e))?;
    let (json, written) = write_run::<S>(dir, files, config, &text, &cx, &names)?;
    let plot = dir.join(files.plot);
    // Edges near the stated box and far from it on one axis: log₁₀ w (the stated box, w = 0,
    // is in the table).
    let mut panel = Panel::new(
        "Worst robustness found against the widening of the box",
        "log₁₀ w (ranges reach 1 + w as far as stated)",
        "worst ρ",
    );
    for (k, edge) in envelope.edges.iter().enumerate() {
        let widened = || edge.steps.iter().filter(|s| s.widening > 0.0);
        let x: Vec<f64> = widened().map(|s| s.widening.log10()).collect();
        let y: Vec<f64> = widened().map(|s| s.worst_robustness).collect();
        let series = if edge.direction == funnelbot_tuner::falsify::Direction::Whole {
            Series::dashed(edge.direction.name(), x, y)
        } else {
            Series::line(edge.direction.name(), x, y)
        };
        panel.push(series.with_color(k));
    }
    let w = envelope.settings.max_widening;
    let ends = vec![envelope.settings.smallest_widening.log10(), w.log10()];
    panel.push(Series::dashed("ρ = 0 (breach)", ends, vec![0.0, 0.0]).with_color(envelope.edges.len()));
    write_png(&plot, &Figure::new(vec![panel]).with_title("funnelbot falsify --envelope"))
        .map_err(|e| TunerError::Optimiser(e.to_string()))?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# funnelbot falsify --envelope\n\nHow far the stated box can be widened before the falsifier finds a \
         counterexample, one direction at a time and all at once (`whole`). A widening w scales how far a \
         range reaches past its nominal point by 1 + w: a factor range [lo, hi] becomes [lo/(1 + w), hi(1 + w)], \
         a range from zero (payload, encoder noise) reaches hi(1 + w), the offset and the initial error grow \
         by 1 + w. Every search has the same settings (budget {}, seed {}); widenings double from {} up to \
         w = {w} until one breaches, and {} bisection steps place an edge at w to w/{}. The edge is where *this search* first breaches: a wider \
         box could still hold a counterexample the search missed, so \"clean\" is not a proof.\n",
        envelope.falsify.budget,
        envelope.falsify.seed,
        envelope.settings.smallest_widening,
        envelope.settings.bisections,
        2u64.pow(envelope.settings.bisections as u32),
    );
    let _ = writeln!(
        md,
        "| direction | stated range | widest clean w | narrowest breached w | range there | first counterexample |\n|---|---|---:|---:|---|---|"
    );
    let mut file = names.iter();
    for edge in &envelope.edges {
        let (clean, breached) = if edge.widened {
            (
                edge.clean.map_or("— (the stated box breaches)".to_string(), |c| format!("{c:.4}")),
                edge.breached.map_or(format!("none up to {w}"), |b| format!("{b:.4}")),
            )
        } else {
            ("— (the range is the point 0: not widened)".to_string(), "—".to_string())
        };
        let range = |u: &Uncertainty| range_text(u, edge.direction.name());
        let there = edge.breached_box.as_ref().map_or("—".into(), range);
        let cx = edge.first_counterexample.as_ref().map_or("—".to_string(), |c| {
            format!("`{}` (ρ {:.4}, {})", file.next().map_or("", |s| s.as_str()), c.robustness, kind_name(c))
        });
        let _ =
            writeln!(md, "| {} | {} | {clean} | {breached} | {there} | {cx} |", edge.direction.name(), range(stated));
    }
    let _ = writeln!(
        md,
        "\n{} simulations in all. `{} envelope-counterexamples/001.toml` reruns the first counterexample \
         (the table gives each edge's file).\n\n![envelope]({})\n",
        envelope.evaluations,
        S::RERUN,
        files.plot
    );
    let markdown = dir.join(files.markdown);
    write_atomic(&markdown, md.as_bytes())?;
    Ok(WrittenOutputs { json, markdown, plot: Some(plot), counterexamples: written })
}

/// The range of box key `name` as written in the box (`whole`: "every range").
fn range_text(u: &Uncertainty, name: &str) -> String {
    let pair = |r: [f64; 2]| format!("[{}, {}]", short(r[0]), short(r[1]));
    match name {
        "payload" => format!("{} kg", pair(u.payload)),
        "friction_scale" => format!("×{}", pair(u.friction_scale)),
        "mass_scale" => format!("×{}", pair(u.mass_scale)),
        "inertia_scale" => format!("×{}", pair(u.inertia_scale)),
        "disturbance_scale" => format!("×{}", pair(u.disturbance_scale)),
        "encoder_noise" => format!("{} rad", pair(u.encoder_noise)),
        "initial_error" => format!("±{} rad", short(u.initial_error)),
        "reference_amplitude_scale" => format!("×{}", pair(u.reference_amplitude_scale)),
        "reference_offset" => format!("{} rad", pair(u.reference_offset)),
        "reference_frequency_scale" => format!("×{}", pair(u.reference_frequency_scale)),
        _ => "every range".into(),
    }
}

/// A number in four decimals (small ones in exponent form).
fn short(x: f64) -> String {
    if x != 0.0 && x.abs() < 1e-3 {
        return format!("{x:.3e}");
    }
    let s = format!("{x:.4}");
    let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if s == "-0" { "0".into() } else { s }
}

/// The part every kind of run writes alike: claim the directory, write the JSON `text`, replace
/// or remove the last run's counterexample files (its own only) and write `names.len()`
/// counterexamples as configs. Returns the JSON's path and the configs written.
fn write_run<S: Shown>(
    dir: &Path,
    files: &Files,
    config: &S::Config,
    text: &str,
    counterexamples: &[Evaluation<S::Point, S::Metrics>],
    names: &[String],
) -> Result<(PathBuf, Vec<PathBuf>), TunerError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| TunerError::Io { path, source }
    };
    let previous = claim_output_dir(dir, files, names.len())?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let json = dir.join(files.json);
    // The last run's counterexamples that this one does not replace: its own files only, never
    // through a link.
    for name in previous.iter().filter(|n| !names.contains(n)) {
        let path = dir.join(name);
        if std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_file()) {
            std::fs::remove_file(&path).map_err(io(&path))?;
        }
    }
    write_atomic(&json, text.as_bytes())?;

    let cx_dir = dir.join(files.counterexamples);
    let mut written = Vec::new();
    for (i, (e, name)) in counterexamples.iter().zip(names).enumerate() {
        std::fs::create_dir_all(&cx_dir).map_err(io(&cx_dir))?;
        let path = dir.join(name);
        let body = S::counterexample_toml(config, e)?;
        let header = format!(
            "# funnelbot falsify: counterexample {} of {} ({}, found by {}), robustness {:.6}.\n# `{} {name}` reproduces it.\n\n",
            i + 1,
            counterexamples.len(),
            kind_name(e),
            e.method.name(),
            e.robustness,
            S::RERUN,
        );
        write_atomic(&path, format!("{header}{body}").as_bytes())?;
        written.push(path);
    }
    Ok((json, written))
}

fn kind_name<P, M>(e: &Evaluation<P, M>) -> &'static str {
    e.kind.map_or("none", BreachKind::name)
}

/// What the outputs show differently for each kind of arm.
pub trait Shown: Subject {
    /// The command that reruns a counterexample config.
    const RERUN: &'static str;
    /// A counterexample's complete config as TOML ([`Subject::evaluation_config`]).
    fn counterexample_toml(
        config: &Self::Config,
        e: &Evaluation<Self::Point, Self::Metrics>,
    ) -> Result<String, TunerError>;
    /// The plot `name` in `dir` (`worst.png`); `None` when the worst case has no run (a refused
    /// initial error).
    fn plot_worst(
        dir: &Path,
        name: &str,
        config: &Self::Config,
        worst: &Evaluation<Self::Point, Self::Metrics>,
    ) -> Result<Option<PathBuf>, TunerError>;
}

impl Shown for TwoLink {
    const RERUN: &'static str = "simulate --config";

    fn counterexample_toml(config: &Config, e: &Evaluation) -> Result<String, TunerError> {
        let cfg = TwoLink::evaluation_config(config, &e.deviation)?;
        // Resolved where it can be (every derived value explicit); a rejected initial condition
        // cannot be, and `simulate --config` reproduces its refusal.
        Ok(match Resolved::new(cfg.clone()) {
            Ok(r) => r.to_toml(),
            Err(_) => cfg.to_toml(),
        })
    }

    fn plot_worst(dir: &Path, name: &str, config: &Config, worst: &Evaluation) -> Result<Option<PathBuf>, TunerError> {
        plot_two_link(&dir.join(name), config, worst)
    }
}

impl Shown for AnyArm {
    const RERUN: &'static str = "simulate --arm";

    fn counterexample_toml(
        config: &ArmConfig,
        e: &Evaluation<Self::Point, Self::Metrics>,
    ) -> Result<String, TunerError> {
        crate::arm::arm_toml(&AnyArm::evaluation_config(config, &e.deviation)?)
    }

    /// One panel per joint, as `simulate --arm --out` draws them.
    fn plot_worst(
        dir: &Path,
        name: &str,
        config: &ArmConfig,
        worst: &Evaluation<Self::Point, Self::Metrics>,
    ) -> Result<Option<PathBuf>, TunerError> {
        let mut cfg = AnyArm::evaluation_config(config, &worst.deviation)?;
        crate::arm::ensure_log(&mut cfg);
        let Ok(run) = simulate_arm(&cfg) else { return Ok(None) };
        let Some(tr) = &run.trajectory else { return Ok(None) };
        let path = dir.join(name);
        let title = format!("Worst case found: robustness {:.4}", worst.robustness);
        write_png(&path, &crate::arm::arm_figure(&cfg, tr, &run.metrics).with_title(title))?;
        Ok(Some(path))
    }
}

/// `worst.png`: |e_j(t)| of the worst case against the spec funnel F_j(t) on the error's side (and
/// the PCC's own funnel where it differs from the spec).
fn plot_two_link(path: &Path, config: &Config, worst: &Evaluation) -> Result<Option<PathBuf>, TunerError> {
    let mut cfg = TwoLink::evaluation_config(config, &worst.deviation)?;
    cfg.sim.log_period = if config.sim.log_period > 0.0 { config.sim.log_period } else { PLOT_LOG_PERIOD };
    let Ok(resolved) = Resolved::new(cfg) else { return Ok(None) };
    let Some(tr) = simulate(&resolved)?.trajectory else { return Ok(None) };
    let controller = match &resolved.controller {
        ControllerConfig::Pcc { funnel: Some(f), .. } if f != &resolved.funnel => Some(f.joints()),
        _ => None,
    };
    // |e| against the bound on its side, on a log axis: the funnels close by two decades, and
    // a late breach is invisible on a linear one.
    let panels = (0..2)
        .map(|j| {
            let abs: Vec<f64> = tr.e[j].iter().map(|e| e.abs()).collect();
            let mut p = Panel::new(format!("Joint {}", j + 1), "t (s)", "|e| (rad)")
                .with_series(Series::line("|e|", tr.t.clone(), abs.clone()).with_color(0))
                .with_series(Series::dashed("spec funnel F", tr.t.clone(), tr.bound[j].clone()).with_color(6))
                .with_log_y();
            // Two decades below the narrowest bound: the zero crossings of e need no more.
            let lo = tr.bound[j].iter().copied().fold(f64::INFINITY, f64::min) / 100.0;
            let hi = abs.iter().chain(&tr.bound[j]).copied().fold(0.0, f64::max) * 1.5;
            if lo > 0.0 && lo.is_finite() && hi > lo {
                p = p.with_y_range(lo, hi);
            }
            if let Some(c) = &controller {
                let side = tr.t.iter().zip(&tr.e[j]).map(|(&t, &e)| {
                    let (up, lo) = c[j].sides(t);
                    if e >= 0.0 { up } else { lo }
                });
                p = p.with_series(
                    Series::dashed("controller funnel", tr.t.clone(), side.collect::<Vec<f64>>()).with_color(1),
                );
            }
            p
        })
        .collect();
    let title = format!("Worst case found: robustness {:.4}", worst.robustness);
    write_png(path, &Figure::new(panels).with_columns(2).with_title(title))
        .map_err(|e| TunerError::Optimiser(e.to_string()))?;
    Ok(Some(path.to_path_buf()))
}

/// `falsify.md`.
fn note<S: Shown>(
    f: &Falsification<S::Point, S::Metrics>,
    s: &FalsifySettings,
    dimensions: &[funnelbot_env::uncertainty::Dimension],
    plotted: bool,
    saved: usize,
) -> String {
    let mut md = String::new();
    let verdict = if f.counterexamples.is_empty() {
        format!("No counterexample in {} simulations.", f.evaluations)
    } else {
        format!("**{} counterexamples** in {} simulations.", f.counterexamples.len(), f.evaluations)
    };
    let _ = writeln!(
        md,
        "# funnelbot falsify\n\n{verdict} Worst robustness ρ = {:.6} ({}, found by {}; {:.6} at the ticks \
         only).\n",
        f.worst.robustness,
        kind_name(&f.worst),
        f.worst.method.name(),
        S::outcome(&f.worst.metrics).sampled_margin,
    );
    let _ = writeln!(
        md,
        "ρ = min over t and joints of (F − |e|)/F of the spec funnel in dense time (a lower bound over \
         every control interval, not only at its ticks); ρ ≤ 0 is a spec breach. \
         Budget {} (seed {}): random {:.0} %, corners up to {:.0} %, broad CMA-ES {:.0} % (σ {}), \
         local CMA-ES the rest ({} restarts, σ {}).\n",
        s.budget,
        s.seed,
        100.0 * s.random_share,
        100.0 * s.corner_share,
        100.0 * s.broad_share,
        s.broad_sigma,
        s.local_restarts,
        s.local_sigma,
    );
    let _ = writeln!(md, "| method | evaluations | worst ρ | counterexamples |\n|---|---:|---:|---:|");
    for m in &f.methods {
        let worst = m.worst_robustness.map_or("—".into(), |r| format!("{r:.6}"));
        let _ = writeln!(md, "| {} | {} | {worst} | {} |", m.method.name(), m.evaluations, m.counterexamples);
    }
    let _ = writeln!(md, "\n## Worst case\n");
    for (dim, u) in dimensions.iter().zip(&f.worst.u) {
        // The noise seed is the integer part of its value.
        let value = if dim.name == SEED_DIMENSION { dim.at(*u).floor() } else { dim.at(*u) };
        let _ = writeln!(md, "- `{}` = {value} (u = {u:.4})", dim.name);
    }
    if plotted {
        let _ = writeln!(md, "\n![worst case](worst.png)\n");
    } else {
        let _ = writeln!(md, "\nNo plot: the worst case's initial error is refused, nothing ran.\n");
    }
    if !f.counterexamples.is_empty() {
        let _ = writeln!(
            md,
            "## Counterexamples\n\nThe {saved} worst are in `counterexamples/NNN.toml` (in this order); \
             `{} counterexamples/001.toml` reproduces the first. Every one is in `falsify.json`.\n",
            S::RERUN
        );
        let _ = writeln!(md, "| # | kind | method | ρ | ρ at the ticks | breach |\n|---:|---|---|---:|---:|---|");
        for (i, e) in f.counterexamples.iter().take(20).enumerate() {
            let outcome = S::outcome(&e.metrics);
            let at = outcome.breach.map_or("—".into(), |b| {
                let when = if b.between_samples { "between the ticks ending" } else { "at" };
                format!("joint {} {when} {:.3} s", b.joint, b.t)
            });
            // Nothing ran for a refused initial error.
            let ran = e.kind != Some(BreachKind::RejectedInitial);
            let sampled = if ran { format!("{:.6}", outcome.sampled_margin) } else { "—".into() };
            let (k, method, rho) = (kind_name(e), e.method.name(), e.robustness);
            let _ = writeln!(md, "| {} | {k} | {method} | {rho:.6} | {sampled} | {at} |", i + 1);
        }
    }
    md
}

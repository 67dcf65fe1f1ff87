//! `simulate --arm FILE` / `--arm-preset NAME`: the n-joint closed loop of
//! [`funnelbot_env::arm`] from the command line. The config is assembled as a 2-link one is (a
//! base table, then `--set key.path=value` overrides by [`Layers`], the one override grammar)
//! and read and validated by the env ([`ArmConfig::from_toml`], [`ArmConfig::validate`]); this
//! module adds only the command line's files: `metrics.json`, `trajectory.csv`,
//! `trajectory.png` and the resolved `arm.toml`, and the one-line summary.

use std::fmt::Write as _;
use std::path::Path;

use funnelbot_env::arm::{ArmConfig, ArmMetrics, ArmRollout, ArmTrajectory};
use funnelbot_env::chain::Chain;
use funnelbot_env::{ConfigText, Error, Layers};
use funnelbot_plot::{Figure, Panel, Series};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::{lock_dir, read_input, write_atomic};

use crate::io::write_png;

/// The per-joint columns of `trajectory.csv`, in order, each written `{name}1..{name}n` after
/// `t`: joint angle q, reference q_d, error e = q − q_d (rad), the active spec bound on the
/// side of the error (rad) and the applied torque τ (N·m).
pub const ARM_COLUMNS: [&str; 5] = ["q", "qd", "e", "bound", "tau"];

/// An arm config from a preset or an `arm.toml` file (exactly one), then `key.path=value`
/// overrides, validated against its chain's joint count. A file is read through the one bounded
/// reader; every error names the field, the value and what is expected.
pub fn load_arm(preset: Option<&str>, file: Option<&Path>, sets: &[String]) -> Result<ArmConfig, TunerError> {
    let (name, text) = match (preset, file) {
        (Some(p), None) => (format!("arm preset `{p}`"), preset_toml(p)?),
        (None, Some(f)) => (f.display().to_string(), read_input(f, "an arm config (arm.toml, a TOML file)")?),
        _ => return Err(TunerError::Usage("give exactly one of --arm FILE and --arm-preset NAME".into())),
    };
    let cfg = arm_from_sources(&[ConfigText { name: &name, text: &text }], sets).map_err(|e| match file {
        Some(f) if sets.is_empty() => TunerError::InFile { path: f.to_path_buf(), source: e },
        _ => TunerError::Config(e),
    })?;
    let chain = Chain::actual(&cfg.chain_config()?)?;
    cfg.validate(&chain)?;
    Ok(cfg)
}

/// A built-in arm loop as TOML text (every default written out).
fn preset_toml(name: &str) -> Result<String, TunerError> {
    let cfg = ArmConfig::preset(name)?;
    toml::to_string(&cfg).map_err(|e| TunerError::serialize("the arm preset", e))
}

/// TOML texts merged in order, then the overrides, read as an [`ArmConfig`]. Without
/// overrides the text itself is read, so the env's parse errors point at the user's lines.
fn arm_from_sources(texts: &[ConfigText<'_>], sets: &[String]) -> Result<ArmConfig, Error> {
    if let ([one], []) = (texts, sets) {
        return ArmConfig::from_toml(one.text);
    }
    let mut layers = Layers::default();
    for t in texts {
        let table: toml::Table = t.text.parse().map_err(|e: toml::de::Error| Error::InSource {
            name: t.name.to_string(),
            error: Box::new(Error::Parse { message: e.to_string() }),
        })?;
        layers.push_table(table)?;
    }
    for s in sets {
        layers.set(s)?;
    }
    let merged = toml::to_string(layers.table()).map_err(|e| Error::Parse { message: e.to_string() })?;
    ArmConfig::from_toml(&merged)
}

/// Ask for a trajectory when none is configured: one row per controller period (the ticks the
/// spec funnel is checked at), coarsened only as far as keeps the log within the env's row
/// bound ([`funnelbot_env::config::MAX_LOG_ROWS`]).
pub fn ensure_log(cfg: &mut ArmConfig) {
    if cfg.sim.log_period <= 0.0 {
        let rows = funnelbot_env::config::MAX_LOG_ROWS as f64;
        cfg.sim.log_period = cfg.sim.sample_period.max(cfg.sim.duration / rows);
    }
}

/// A configured log finer than the env's row bound is refused naming `sim.log_period` (the arm
/// engine would try to hold it all in memory).
pub fn check_log(cfg: &ArmConfig) -> Result<(), TunerError> {
    let max = funnelbot_env::config::MAX_LOG_ROWS;
    let s = &cfg.sim;
    if s.log_period > 0.0 && s.duration / s.log_period.max(s.sample_period) > max as f64 {
        return Err(TunerError::invalid(
            "sim.log_period",
            s.log_period,
            format!(
                "at most {max} logged rows (sim.duration / sim.log_period; sim.duration = {}): a longer log period, or 0 for metrics only",
                s.duration
            ),
        ));
    }
    Ok(())
}

/// The config as TOML text ending in a newline: `--dump-config` and `DIR/arm.toml`, which
/// `--arm` reads back.
pub fn arm_toml(cfg: &ArmConfig) -> Result<String, TunerError> {
    let mut text = toml::to_string(cfg).map_err(|e| TunerError::serialize("the arm config", e))?;
    if !text.ends_with('\n') {
        text.push('\n');
    }
    Ok(text)
}

/// `DIR/metrics.json`, `DIR/trajectory.csv`, `DIR/trajectory.png` and the resolved
/// `DIR/arm.toml`, written atomically under the output directory's lock.
pub fn write_outputs(dir: &Path, cfg: &ArmConfig, run: &ArmRollout) -> Result<(), TunerError> {
    let _lock = lock_dir(dir, "simulate --arm")?;
    let metrics = serde_json::to_string_pretty(&run.metrics).map_err(|e| TunerError::serialize("the metrics", e))?;
    write_atomic(&dir.join("metrics.json"), format!("{metrics}\n").as_bytes())?;
    write_atomic(&dir.join("arm.toml"), arm_toml(cfg)?.as_bytes())?;
    if let Some(tr) = &run.trajectory {
        write_atomic(&dir.join("trajectory.csv"), arm_csv(tr).as_bytes())?;
        write_png(&dir.join("trajectory.png"), &arm_figure(cfg, tr, &run.metrics))?;
    }
    Ok(())
}

/// The error e = q − q_d, row-major like the trajectory's other signals.
fn errors(tr: &ArmTrajectory) -> Vec<f64> {
    tr.q.iter().zip(&tr.qd).map(|(q, qd)| q - qd).collect()
}

/// The trajectory as CSV (SI units): `t`, then [`ARM_COLUMNS`] for joints 1..n.
pub fn arm_csv(tr: &ArmTrajectory) -> String {
    let n = tr.n;
    let e = errors(tr);
    let cols: [&[f64]; 5] = [&tr.q, &tr.qd, &e, &tr.bound, &tr.tau];
    let mut out = String::from("t");
    for name in ARM_COLUMNS {
        for j in 1..=n {
            let _ = write!(out, ",{name}{j}");
        }
    }
    out.push('\n');
    for (r, t) in tr.t.iter().enumerate() {
        let _ = write!(out, "{t}");
        for col in cols {
            for x in &col[r * n..(r + 1) * n] {
                let _ = write!(out, ",{x}");
            }
        }
        out.push('\n');
    }
    out
}

/// One panel per joint: the error inside the spec funnel (−F_n,i, F_p,i, both sides whatever
/// the error's sign), in a grid of ⌈√n⌉ columns.
pub fn arm_figure(cfg: &ArmConfig, tr: &ArmTrajectory, m: &ArmMetrics) -> Figure {
    let n = tr.n;
    let e = errors(tr);
    let funnels = cfg.funnel.joints();
    let panels = (0..n)
        .map(|j| {
            let pick = |v: &[f64]| v.iter().skip(j).step_by(n).copied().collect::<Vec<f64>>();
            let (upper, lower): (Vec<f64>, Vec<f64>) = tr.t.iter().map(|&t| funnels[j].sides(t)).unzip();
            Panel::new(format!("Joint {}", j + 1), "t (s)", "e (rad)")
                .with_funnel("±F (spec)", &tr.t, &upper, &lower, 6)
                .with_series(Series::line(format!("e{}", j + 1), tr.t.clone(), pick(&e)).with_color(0))
        })
        .collect();
    let columns = (1..=n).find(|c| c * c >= n).unwrap_or(1);
    Figure::new(panels).with_columns(columns).with_title(format!(
        "{} on {n} joints: tracking error in the spec funnel ({})",
        cfg.controller.name().to_uppercase(),
        outcome(m)
    ))
}

/// "completed 10 s", "breach at t = 4.512 s on joint 2 (…)", "diverged at …", "joint limit at
/// …", "stopped at …".
fn outcome(m: &ArmMetrics) -> String {
    match (&m.breach, &m.divergence) {
        (Some(b), _) => format!(
            "breach at t = {:.4} s on joint {} (e = {:.4e} rad, bound {:.4e} rad)",
            b.t, b.joint, b.error, b.bound
        ),
        (None, Some(d)) => format!("diverged at t = {:.4} s on joint {}: {}", d.t, d.joint, d.reason),
        (None, None) if let Some(l) = &m.joint_limit => format!(
            "joint limit at t = {:.4} s on joint {} (q = {:.6} rad, limit {:.6} rad)",
            l.t, l.joint, l.q, l.limit
        ),
        (None, None) if m.completed => format!("completed {} s", m.duration),
        (None, None) => format!("stopped at t = {:.4} s", m.duration),
    }
}

/// The one-line summary: controller, joints, outcome, RMS torque per joint.
pub fn summary(cfg: &ArmConfig, m: &ArmMetrics) -> String {
    let rms: Vec<String> = m.rms_torque.iter().map(|x| format!("{x:.3}")).collect();
    format!(
        "{} on {} joints: {}; RMS torque (N·m) per joint: [{}]",
        cfg.controller.name(),
        m.rms_torque.len(),
        outcome(m),
        rms.join(", ")
    )
}

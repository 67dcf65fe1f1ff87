//! `simulate --arm FILE` / `--arm-preset NAME`: the n-joint closed loop of
//! [`funnelbot_env::arm`] from the command line. The config is assembled, read and validated by
//! the env ([`ArmConfig::from_sources`]: a preset or a file, then `--set key.path=value`
//! overrides in the one override grammar); this
//! module adds only the command line's files: `metrics.json`, `trajectory.csv`,
//! `trajectory.png` and the resolved `arm.toml`, and the one-line summary.

use std::fmt::Write as _;
use std::path::Path;

use funnelbot_env::ConfigText;
use funnelbot_env::arm::{ArmConfig, ArmMetrics, ArmRollout, ArmTrajectory};
use funnelbot_plot::{Figure, Panel, Series};
use funnelbot_tuner::TunerError;
use funnelbot_tuner::files::{lock_dir, read_input, write_atomic};

use crate::io::write_png;

/// The per-joint columns of `trajectory.csv`, in order, each written `{name}1..{name}n` after
/// `t`: the env's [`ArmTrajectory::SIGNALS`] (q, q̇, q_d, q̇_d, e = q − q_d, the active spec
/// bound, its upper and lower sides, the applied torque; SI units).
pub const ARM_COLUMNS: [&str; 9] = ArmTrajectory::SIGNALS;

/// An arm config from a preset or an `arm.toml` file (exactly one), then `key.path=value`
/// overrides, validated against its chain's joint count ([`ArmConfig::from_sources`], the env's
/// one "sources → config" function for arms). A file is read through the one bounded reader;
/// every error names the field, the value and what is expected, and an error inside the file
/// names the file.
pub fn load_arm(preset: Option<&str>, file: Option<&Path>, sets: &[String]) -> Result<ArmConfig, TunerError> {
    let text = match (preset, file) {
        (Some(_), None) => None,
        (None, Some(f)) => Some(read_input(f, "an arm config (arm.toml, a TOML file)")?),
        _ => return Err(TunerError::Usage("give exactly one of --arm FILE and --arm-preset NAME".into())),
    };
    let name = file.map(|f| f.display().to_string()).unwrap_or_default();
    let texts: Vec<ConfigText<'_>> = text.as_deref().map(|text| ConfigText { name: &name, text }).into_iter().collect();
    Ok(ArmConfig::from_sources(preset, &texts, sets)?)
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

/// The trajectory as CSV (SI units): `t`, then [`ARM_COLUMNS`] for joints 1..n.
pub fn arm_csv(tr: &ArmTrajectory) -> String {
    let n = tr.n;
    let cols: Vec<&[f64]> = ARM_COLUMNS.iter().map(|name| tr.signal(name).unwrap_or_default()).collect();
    let mut out = String::from("t");
    for name in ARM_COLUMNS {
        for j in 1..=n {
            let _ = write!(out, ",{name}{j}");
        }
    }
    out.push('\n');
    for (r, t) in tr.t.iter().enumerate() {
        let _ = write!(out, "{t}");
        for col in &cols {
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
    let panels = (0..n)
        .map(|j| {
            let pick = |v: &[f64]| v.iter().skip(j).step_by(n).copied().collect::<Vec<f64>>();
            Panel::new(format!("Joint {}", j + 1), "t (s)", "e (rad)")
                .with_funnel("±F (spec)", &tr.t, &pick(&tr.upper), &pick(&tr.lower), 6)
                .with_series(Series::line(format!("e{}", j + 1), tr.t.clone(), pick(&tr.e)).with_color(0))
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

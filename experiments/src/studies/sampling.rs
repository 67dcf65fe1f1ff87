//! Study 1: sample period T_s × c/ρ∞ for the §4.2 PCC (paper-exp-sine-pcc), with the paper's
//! DC motor and with an ideal actuator, against the estimate c·T_s/ρ∞ ≲ 1 (`docs/decisions.md` D-17).
//!
//! c is set per joint to (c/ρ∞)·ρ∞,i so both joints sit at the same c/ρ∞; k stays at the
//! paper's 10. The estimate comes from the steady-state error dynamics ė ≈ −(c/ρ∞) e; the
//! decentralized controller scales by M_n = M_ii while the joint's effective inertia is
//! 1/(M⁻¹)_ii, so the loop gain is κ = M_ii (M⁻¹)_ii times larger than designed: the corrected
//! estimate is κ c T_s/ρ∞.

use std::fmt::Write as _;

use funnelbot_env::plant::Plant;
use funnelbot_plot::Heatmap;

use crate::common::write_heatmap_png;
use nalgebra::Vector2;

use crate::common::{Ctx, ExpError, Outputs, Run, fail_time, failed};

const PRESET: &str = "paper-exp-sine-pcc";

/// An ideal-actuator cell with RMS ‖τ‖ above this (N·m) counts as chattering (continuous
/// time needs about 1.6 N·m on this task, see claims C7).
const CHATTER_RMS: f64 = 10.0;

fn periods_ms(ctx: &Ctx) -> Vec<f64> {
    if ctx.quick { vec![0.5, 2.0] } else { vec![0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0, 5.0] }
}

fn ratios(ctx: &Ctx) -> Vec<f64> {
    if ctx.quick { vec![500.0, 2500.0] } else { vec![50.0, 100.0, 200.0, 500.0, 1000.0, 2500.0, 5000.0, 10000.0] }
}

const ACTUATORS: [(&str, &str, &str); 2] =
    [("motor", "DC motor, 12 V", "actuator.kind=dc_motor"), ("ideal", "ideal actuator", "actuator.kind=ideal")];

pub(crate) fn units(ctx: &Ctx) -> u64 {
    (periods_ms(ctx).len() * ratios(ctx).len() * ACTUATORS.len()) as u64 + 1
}

/// First t > 0.5 s at which |V_j| reaches the limit (the chattering onset), per joint.
fn onset(tr: &funnelbot_env::Trajectory, limit: f64) -> [Option<f64>; 2] {
    [0, 1]
        .map(|j| tr.t.iter().zip(&tr.voltage[j]).find(|(t, v)| **t > 0.5 && v.abs() >= 0.999 * limit).map(|(t, _)| *t))
}

/// t at which F(t) = x for F = (ρ0 − ρ∞) e^{−a t} + ρ∞ (None if F never gets down to x).
fn time_of_width(rho0: f64, rho_inf: f64, a: f64, x: f64) -> Option<f64> {
    if x >= rho0 {
        Some(0.0)
    } else if x > rho_inf {
        Some(((rho0 - rho_inf) / (x - rho_inf)).ln() / a)
    } else {
        None
    }
}

fn run_of(ts_ms: f64, ratio: f64, rho_inf: [f64; 2], actuator: &str) -> Run {
    let c = [ratio * rho_inf[0], ratio * rho_inf[1]];
    let mut r = Run::new(PRESET, &[])
        .with(format!("sim.sample_period={}", ts_ms * 1e-3))
        .with(format!("controller.c=[{},{}]", c[0], c[1]));
    if actuator != "actuator.kind=dc_motor" {
        r = r.with(actuator);
    }
    r
}

/// κ_i = M_n,i (M⁻¹)_ii at q = q_d(0) with the nominal plant.
fn kappa(cfg: &funnelbot_env::Config) -> [f64; 2] {
    let mn = cfg.controller.common().and_then(|c| *c.nominal_inertia).unwrap_or([1.0; 2]);
    let plant = Plant::nominal(&cfg.plant);
    let m = plant.mass_matrix(Vector2::zeros());
    let inv = m.try_inverse().unwrap_or(m);
    [mn[0] * inv[(0, 0)], mn[1] * inv[(1, 1)]]
}

pub(crate) fn run(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let base = ctx.config(&Run::new(PRESET, &[]))?;
    let (rho0, rho_inf, decay) = match &base.funnel {
        funnelbot_env::funnel::FunnelConfig::Symmetric { rho0, rho_inf, decay } => (*rho0, *rho_inf, *decay),
        funnelbot_env::funnel::FunnelConfig::Asymmetric { .. } => {
            return Err(ExpError::Usage(format!("{PRESET}: study 1 expects a symmetric funnel")));
        }
    };
    let kap = kappa(&base);
    let (ts, rs) = (periods_ms(ctx), ratios(ctx));
    let duration = base.sim.duration;
    let mut out = Outputs::default();
    let mut md = String::from("## Study 1: sampling period × c/ρ∞ (PCC, §4.2 sine)\n\n");
    let _ = writeln!(
        md,
        "Grid: T_s ∈ {{{}}} ms × c/ρ∞ ∈ {{{}}} 1/s, c_i = (c/ρ∞)·ρ∞,i (ρ∞ = {} / {} rad), k = 10, {duration} s, preset `{PRESET}`; command `cargo run --release -p funnelbot-experiments --bin repro -- --only sampling` (one cell: `{}`). The paper's point is T_s = 1 ms, c/ρ∞ = {:.0} / {:.0} 1/s (c T_s/ρ∞ = {:.2} / {:.2}). κ = M_n,i (M⁻¹)_ii at q = 0: {:.2} / {:.2}.\n",
        ts.iter().map(|t| format!("{t}")).collect::<Vec<_>>().join(", "),
        rs.iter().map(|r| format!("{r}")).collect::<Vec<_>>().join(", "),
        rho_inf[0],
        rho_inf[1],
        run_of(1.0, 2500.0, rho_inf, ACTUATORS[0].2).command(),
        10.0 / rho_inf[0],
        10.0 / rho_inf[1],
        10.0 * 1e-3 / rho_inf[0],
        10.0 * 1e-3 / rho_inf[1],
        kap[0],
        kap[1]
    );
    for (tag, label, act) in ACTUATORS {
        let runs: Vec<Run> =
            rs.iter().flat_map(|&r| ts.iter().map(move |&t| (t, r))).map(|(t, r)| run_of(t, r, rho_inf, act)).collect();
        let rolls = ctx.rollouts(&runs)?;
        let at = |ri: usize, ti: usize| &rolls[ri * ts.len() + ti].metrics;
        let grid = |f: &dyn Fn(&funnelbot_env::Metrics) -> f64| -> Vec<Vec<f64>> {
            (0..rs.len()).map(|ri| (0..ts.len()).map(|ti| f(at(ri, ti))).collect()).collect()
        };
        let marks: Vec<Vec<bool>> =
            (0..rs.len()).map(|ri| (0..ts.len()).map(|ti| failed(at(ri, ti))).collect()).collect();
        let rms = grid(&|m| m.rms_norm());
        let time = grid(&|m| fail_time(m).unwrap_or(duration));
        let sat = grid(&|m| 100.0 * m.saturated_fraction[0].max(m.saturated_fraction[1]));
        let map = |title: String, z: Vec<Vec<f64>>, bar: &str| {
            Heatmap::new(title, "sample period T_s [ms]", "c/ρ∞ [1/s]", ts.clone(), rs.clone(), z)
                .with_colorbar_label(bar)
                .with_marks(marks.clone(), "breach or divergence")
                .with_log_x()
                .with_log_y()
                .with_annotations()
                .with_size(900, 620)
        };
        let name = format!("study1_sampling_{tag}_rms.png");
        write_heatmap_png(
            &ctx.path(&name),
            &map(format!("PCC RMS torque ‖τ‖, {label} (framed: breach/divergence)"), rms.clone(), "RMS ‖τ‖ [N·m]")
                .with_log_z(),
        )?;
        out.files.push(name);
        let name = format!("study1_sampling_{tag}_time.png");
        write_heatmap_png(
            &ctx.path(&name),
            &map(format!("time of first breach/divergence, {label} ({duration} s = none)"), time.clone(), "time [s]")
                .with_z_range(0.0, duration),
        )?;
        out.files.push(name);
        if tag == "motor" {
            let name = "study1_sampling_motor_saturation.png".to_string();
            write_heatmap_png(
                &ctx.path(&name),
                &map(format!("ticks at the 12 V limit, {label}"), sat.clone(), "saturated [% of ticks]")
                    .with_z_range(0.0, 100.0),
            )?;
            out.files.push(name);
        }
        // Agreement with the estimates.
        let n = rs.len() * ts.len();
        let (mut fails, mut agree1, mut agree_k, mut agree_kc, mut chatter) = (0, 0, 0, 0, 0);
        let mut onset = Vec::new();
        for (ti, t) in ts.iter().enumerate() {
            let mut first_fail = None;
            let mut last_ok = None;
            for (ri, r) in rs.iter().enumerate() {
                let m = at(ri, ti);
                let est = r * t * 1e-3;
                let est_k = est * kap[0].max(kap[1]);
                let f = failed(m);
                fails += usize::from(f);
                agree1 += usize::from(f == (est > 1.0));
                agree_k += usize::from(f == (est_k > 1.0));
                let chat = if tag == "motor" { sat[ri][ti] > 10.0 } else { rms[ri][ti] > CHATTER_RMS };
                chatter += usize::from(!f && chat);
                agree_kc += usize::from((f || chat) == (est_k > 1.0));
                if f && first_fail.is_none() {
                    first_fail = Some(est);
                }
                if !f {
                    last_ok = Some(est);
                }
            }
            onset.push(format!(
                "T_s = {t} ms: largest c T_s/ρ∞ inside {}, smallest failing {}",
                last_ok.map_or("none".into(), |e| format!("{e:.3}")),
                first_fail.map_or("none".into(), |e| format!("{e:.3}"))
            ));
        }
        let paper_cell =
            rs.iter().position(|r| (r - 2500.0).abs() < 1e-9).zip(ts.iter().position(|t| (t - 1.0).abs() < 1e-9));
        let _ = writeln!(
            md,
            "**{label}.** {fails} of {n} cells breach or diverge. The estimate \"fails iff c T_s/ρ∞ > 1\" matches {agree1} of {n} cells; the κ-corrected estimate \"fails iff κ c T_s/ρ∞ > 1\" (κ = {:.2}) matches {agree_k} of {n}. {chatter} cell(s) stay inside but chatter ({}); \"fails or chatters iff κ c T_s/ρ∞ > 1\" matches {agree_kc} of {n}.{}\n",
            kap[0].max(kap[1]),
            if tag == "motor" { "voltage saturated on more than 10 % of ticks".to_string() } else { format!("RMS ‖τ‖ > {CHATTER_RMS} N·m") },
            paper_cell.map_or(String::new(), |(ri, ti)| {
                let m = at(ri, ti);
                format!(
                    " At T_s = 1 ms, c/ρ∞ = 2500 (the paper's joint-1 value; joint 2 gets c = 2500 ρ∞,2 instead of the paper's 10): breach {}, RMS ‖τ‖ = {:.3} N·m, saturated {:.1} %.",
                    crate::common::breach_text(m),
                    m.rms_norm(),
                    sat[ri][ti]
                )
            })
        );
        for o in onset {
            let _ = writeln!(md, "- {o}");
        }
        md.push('\n');
    }
    // Chattering onset at the paper's point against the funnel width where κ c T_s/F and c T_s/F reach 1.
    let logged = ctx.rollout(&Run::new(PRESET, &[]).logged())?;
    let limit = match &base.actuator {
        funnelbot_env::actuator::ActuatorConfig::DcMotor { voltage_limit, .. } => *voltage_limit,
        _ => 12.0,
    };
    let seen = onset(crate::common::traj(&logged), limit);
    let c = match &base.controller {
        funnelbot_env::controller::ControllerConfig::Pcc { c, .. } => *c,
        _ => [10.0; 2],
    };
    let ts0 = base.sim.sample_period;
    let fmt = |t: Option<f64>| t.map_or("never".to_string(), |t| format!("{t:.3} s"));
    let _ = writeln!(
        md,
        "**Chattering onset at the paper's point** (`{}`): the voltage first hits the {limit} V limit after t = 0.5 s at {} (joint 1) and {} (joint 2). The funnel narrows to F = κ c T_s (κ-corrected estimate = 1) at {} / {}, and to F = c T_s (uncorrected estimate = 1) at {} / {}.\n",
        Run::new(PRESET, &[]).command(),
        fmt(seen[0]),
        fmt(seen[1]),
        fmt(time_of_width(rho0[0], rho_inf[0], decay[0], kap[0] * c[0] * ts0)),
        fmt(time_of_width(rho0[1], rho_inf[1], decay[1], kap[1] * c[1] * ts0)),
        fmt(time_of_width(rho0[0], rho_inf[0], decay[0], c[0] * ts0)),
        fmt(time_of_width(rho0[1], rho_inf[1], decay[1], c[1] * ts0)),
    );
    // The estimate itself, for reading the maps.
    let est: Vec<Vec<f64>> = rs.iter().map(|r| ts.iter().map(|t| r * t * 1e-3).collect()).collect();
    let name = "study1_sampling_estimate.png".to_string();
    write_heatmap_png(
        &ctx.path(&name),
        &Heatmap::new(
            "estimate c·T_s/ρ∞ (stable if ≲ 1)",
            "sample period T_s [ms]",
            "c/ρ∞ [1/s]",
            ts.clone(),
            rs.clone(),
            est,
        )
        .with_colorbar_label("c·T_s/ρ∞ [-]")
        .with_log_x()
        .with_log_y()
        .with_log_z()
        .with_annotations()
        .with_size(900, 620),
    )?;
    out.files.push(name);
    let _ = writeln!(
        md,
        "Figures: `study1_sampling_motor_rms.png`, `study1_sampling_motor_time.png`, `study1_sampling_motor_saturation.png`, `study1_sampling_ideal_rms.png`, `study1_sampling_ideal_time.png`, `study1_sampling_estimate.png`.\n"
    );
    out.studies_md = md;
    Ok(out)
}

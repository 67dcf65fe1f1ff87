//! Study 2: the `paper` ṡ variant (|ė|, Assumption 1) versus the `exact` one (sgn(e) ė), in
//! continuous time (the §4.1 presets and the §4.2 sine in continuous mode) and at 1 kHz (the
//! §4.2 sine, asymmetric and circle presets).

use std::fmt::Write as _;

use funnelbot_env::Trajectory;
use funnelbot_plot::{Figure, Panel, Series};

use crate::common::write_png;

use super::{metrics_header, metrics_row};
use crate::common::{Ctx, ExpError, Outputs, Run, failed, traj};

const VARIANTS: [&str; 2] = ["paper", "exact"];

/// (label, preset, extra override).
fn cases() -> Vec<(&'static str, &'static str, Option<&'static str>)> {
    vec![
        ("§4.1 k = 5, continuous", "paper-sim-pcc-k5", None),
        ("§4.1 k = 10, continuous", "paper-sim-pcc-k10", None),
        ("§4.1 k = 15, continuous", "paper-sim-pcc-k15", None),
        ("§4.2 sine, continuous (DC motor)", "paper-exp-sine-pcc", Some("sim.mode=continuous")),
        ("§4.2 sine, 1 kHz", "paper-exp-sine-pcc", None),
        ("§4.2 asymmetric, 1 kHz", "paper-exp-asym-pcc", None),
        ("§4.3 circle, 1 kHz", "paper-exp-circle-pcc", None),
    ]
}

fn runs() -> Vec<Run> {
    let mut v = Vec::new();
    for (_, preset, extra) in cases() {
        for var in VARIANTS {
            let mut r = Run::new(preset, &[]).logged().with(format!("controller.sdot={var}"));
            if let Some(e) = extra {
                r = r.with(e);
            }
            v.push(r);
        }
    }
    v
}

pub(crate) fn units() -> u64 {
    runs().len() as u64
}

fn err_panel(title: String, a: &Trajectory, b: &Trajectory, j: usize) -> Panel {
    Panel::new(title, "time [s]", format!("e{} [rad]", j + 1))
        .with_series(Series::line("ṡ = |ė| (paper)", a.t.clone(), a.e[j].clone()).with_color(0))
        .with_series(Series::line("ṡ = sgn(e) ė (exact)", b.t.clone(), b.e[j].clone()).with_color(1))
        .with_funnel("±F", &a.t, &a.bound_upper[j], &a.bound_upper[j], 6)
}

pub(crate) fn run(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let runs = runs();
    let rolls = ctx.rollouts(&runs)?;
    let cases = cases();
    let mut md = String::from("## Study 2: `paper` versus `exact` ṡ\n\n");
    let _ = writeln!(
        md,
        "PCC's Λ = c e (ṡ − Ḟ)/D² with ṡ = |ė| (`controller.sdot=paper`, the paper's Assumption 1) or the exact d|e|/dt = sgn(e) ė (`controller.sdot=exact`). Command: `cargo run --release -p funnelbot-experiments --bin repro -- --only sdot`; each row is `simulate --preset P --set controller.sdot=V` (plus `--set sim.mode=continuous` where stated).\n"
    );
    md.push_str(&metrics_header("case, ṡ variant"));
    let mut cont_dr = 0.0_f64;
    let mut cont_dt = 0.0_f64;
    let mut sampled = Vec::new();
    for (i, (label, _, _)) in cases.iter().enumerate() {
        let (p, e) = (&rolls[2 * i].metrics, &rolls[2 * i + 1].metrics);
        md.push_str(&metrics_row(&format!("{label}, paper"), p));
        md.push_str(&metrics_row(&format!("{label}, exact"), e));
        if label.contains("continuous") {
            let dr = (p.max_error_ratio[0] - e.max_error_ratio[0])
                .abs()
                .max((p.max_error_ratio[1] - e.max_error_ratio[1]).abs());
            cont_dr = cont_dr.max(dr);
            cont_dt = cont_dt.max((p.rms_norm() - e.rms_norm()).abs() / p.rms_norm());
        } else {
            sampled.push(format!(
                "{label}: paper {} (RMS ‖τ‖ {:.3} N·m), exact {} (RMS ‖τ‖ {:.3} N·m)",
                if failed(p) { format!("fails ({})", crate::common::breach_text(p)) } else { "inside".into() },
                p.rms_norm(),
                if failed(e) { format!("fails ({})", crate::common::breach_text(e)) } else { "inside".into() },
                e.rms_norm()
            ));
        }
    }
    let _ = writeln!(
        md,
        "\n**Findings.** In continuous time the two variants differ by at most {cont_dr:.4} in max |e|/F and by at most {:.2} % in RMS ‖τ‖ over the four continuous cases. At 1 kHz: {}.\n",
        100.0 * cont_dt,
        sampled.join("; ")
    );
    md.push_str("Figure: `study2_sdot.png`.\n\n");
    // Figure: §4.1 k = 5 continuous and §4.2 sine 1 kHz.
    let t = |i: usize| traj(&rolls[i]);
    let (c5p, c5e, s1p, s1e) = (t(0), t(1), t(8), t(9));
    let mut panels = Vec::new();
    for j in 0..2 {
        panels.push(err_panel(format!("({}) §4.1 k = 5, continuous, joint {}", ["a", "b"][j], j + 1), c5p, c5e, j));
    }
    for j in 0..2 {
        panels.push(err_panel(format!("({}) §4.2 sine, 1 kHz, joint {}", ["c", "d"][j], j + 1), s1p, s1e, j));
    }
    for j in 0..2 {
        panels.push(
            Panel::new(
                format!("({}) §4.2 sine, 1 kHz, joint {} control input", ["e", "f"][j], j + 1),
                "time [s]",
                "motor voltage [V]",
            )
            .with_series(Series::line("paper", s1p.t.clone(), s1p.voltage[j].clone()).with_color(0))
            .with_series(Series::line("exact", s1e.t.clone(), s1e.voltage[j].clone()).with_color(1))
            .with_y_range(-13.0, 13.0),
        );
    }
    let fig =
        Figure::new(panels).with_columns(2).with_title("Study 2 — PCC with ṡ = |ė| (paper) vs ṡ = sgn(e) ė (exact)");
    let mut out = Outputs { studies_md: md, ..Outputs::default() };
    write_png(&ctx.path("study2_sdot.png"), &fig)?;
    out.files.push("study2_sdot.png".into());
    Ok(out)
}

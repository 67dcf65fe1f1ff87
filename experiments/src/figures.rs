//! The paper's figures: Fig. 2 (a)-(j) (§4.1 simulation), Figs. 4-5 (§4.2 sine experiment, one
//! figure per link), Fig. 6 (asymmetric funnel), Fig. 7 (end-point circle).

use funnelbot_env::Trajectory;
use funnelbot_plot::{Figure, Legend, Panel, Series};

use crate::common::write_png;

use crate::common::{Ctx, ExpError, Outputs, Run, traj, window};

/// Palette index of the funnel bounds (black) and of each controller.
const FUNNEL: usize = 6;
const PCC: usize = 0;
const SMC: usize = 1;
const FSMC: usize = 2;

/// Symmetric funnel ±F of joint `j` as two dashed black series.
fn funnel(p: Panel, tr: &Trajectory, j: usize) -> Panel {
    p.with_funnel("±F", &tr.t, &tr.bound_upper[j], &tr.bound_upper[j], FUNNEL)
}

/// Asymmetric funnel: +F_p and −F_n.
fn funnel_asym(p: Panel, tr: &Trajectory, j: usize) -> Panel {
    let neg: Vec<f64> = tr.bound_lower[j].iter().map(|b| -b).collect();
    p.with_series(Series::dashed("F_p", tr.t.clone(), tr.bound_upper[j].clone()).with_color(FUNNEL))
        .with_series(Series::dashed("−F_n", tr.t.clone(), neg).with_color(4))
}

/// Errors of several runs of joint `j` (with labels and colours) plus the funnel.
fn errors(title: String, runs: &[(&str, usize, &Trajectory)], j: usize) -> Panel {
    let mut p = Panel::new(title, "time [s]", format!("e{} [rad]", j + 1));
    for (label, c, tr) in runs {
        p.push(Series::line(*label, tr.t.clone(), tr.e[j].clone()).with_color(*c));
    }
    funnel(p, runs[0].2, j)
}

/// The same as [`errors`] restricted to t ∈ [lo, hi] with a fixed y range ±y.
fn errors_zoom(title: String, runs: &[(&str, usize, &Trajectory)], j: usize, lo: f64, hi: f64, y: f64) -> Panel {
    let mut p = Panel::new(title, "time [s]", format!("e{} [rad]", j + 1));
    for (label, c, tr) in runs {
        let (t, e) = window(&tr.t, &tr.e[j], lo, hi);
        p.push(Series::line(*label, t, e).with_color(*c));
    }
    let tr = runs[0].2;
    let (t, f) = window(&tr.t, &tr.bound_upper[j], lo, hi);
    p.with_funnel("±F", &t, &f, &f, FUNNEL).with_x_range(lo, hi).with_y_range(-y, y)
}

fn last(v: &[f64]) -> f64 {
    v.last().copied().unwrap_or(1.0)
}

fn duration(tr: &Trajectory) -> f64 {
    last(&tr.t).max(1e-3)
}

fn save(ctx: &Ctx, out: &mut Outputs, name: &str, fig: &Figure) -> Result<(), ExpError> {
    write_png(&ctx.path(name), fig)?;
    out.files.push(name.into());
    Ok(())
}

/// The three §4.1 controllers at k = 5, 10, 15, in this order.
pub fn fig2_runs() -> Vec<Run> {
    let mut v = Vec::new();
    for c in ["pcc", "smc", "fsmc"] {
        for k in [5, 10, 15] {
            v.push(Run::new(&format!("paper-sim-{c}-k{k}"), &[]).logged());
        }
    }
    v
}

/// Fig. 2 (a)-(j): errors of PCC, SMC, FSMC for k = 5, 10, 15 with the funnel, control inputs at
/// k = 5, and e·400 against −k e/(F − |e|) for PCC k = 5.
pub fn fig2(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let rolls = ctx.rollouts(&fig2_runs())?;
    let tr: Vec<&Trajectory> = rolls.iter().map(traj).collect();
    let labels = ["k = 5", "k = 10", "k = 15"];
    let names = ["PCC", "SMC", "FSMC"];
    let letters = ["a", "b", "c", "d", "e", "f", "g", "h", "i", "j"];
    let mut panels = Vec::new();
    for (ci, name) in names.iter().enumerate() {
        for j in 0..2 {
            let runs: Vec<_> = (0..3).map(|ki| (labels[ki], ki, tr[3 * ci + ki])).collect();
            let mut p = errors(
                format!(
                    "({}) {name}, joint {}: error{}",
                    letters[2 * ci + j],
                    j + 1,
                    if ci > 0 { " (y clipped at ±0.3 rad)" } else { "" }
                ),
                &runs,
                j,
            );
            if ci > 0 {
                p = p.with_y_range(-0.3, 0.3);
            }
            panels.push(p);
        }
    }
    for j in 0..2 {
        let mut p = Panel::new(
            format!("({}) control input at k = 5, joint {}", letters[6 + j], j + 1),
            "time [s]",
            format!("τ{} [N·m]", j + 1),
        );
        for (ci, name) in names.iter().enumerate() {
            let t = tr[3 * ci];
            p.push(Series::line(*name, t.t.clone(), t.tau[j].clone()).with_color([PCC, SMC, FSMC][ci]));
        }
        panels.push(p);
    }
    let k = 5.0;
    let pcc5 = tr[0];
    for j in 0..2 {
        let e400: Vec<f64> = pcc5.e[j].iter().map(|e| 400.0 * e).collect();
        let term: Vec<f64> = pcc5.e[j].iter().zip(&pcc5.bound[j]).map(|(e, f)| -k * e / (f - e.abs())).collect();
        panels.push(
            Panel::new(
                format!("({}) PCC k = 5, joint {}: e·400 and −k e/(F − |e|)", letters[8 + j], j + 1),
                "time [s]",
                "e·400 [rad], −k e/(F − |e|) [1/s]",
            )
            .with_series(Series::line("e·400", pcc5.t.clone(), e400).with_color(PCC))
            .with_series(Series::dashed("−k e/(F − |e|)", pcc5.t.clone(), term).with_color(SMC)),
        );
    }
    let fig = Figure::new(panels)
        .with_columns(2)
        .with_title("Fig. 2 — §4.1 simulation, continuous time (presets paper-sim-{pcc,smc,fsmc}-k{5,10,15})");
    let mut out = Outputs::default();
    save(ctx, &mut out, "fig2_simulation.png", &fig)?;
    Ok(out)
}

/// The §4.2 sine presets in the order PCC, SMC, FSMC.
pub fn sine_runs() -> Vec<Run> {
    ["paper-exp-sine-pcc", "paper-exp-sine-smc", "paper-exp-sine-fsmc"]
        .iter()
        .map(|p| Run::new(p, &[]).logged())
        .collect()
}

/// Figs. 4-5: the §4.2 sine experiment, one figure per link: outputs, errors with the funnel,
/// control inputs (motor voltage), and zooms on the steady state.
pub fn fig45(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let rolls = ctx.rollouts(&sine_runs())?;
    let tr: Vec<&Trajectory> = rolls.iter().map(traj).collect();
    let names = ["PCC", "SMC", "FSMC"];
    let cols = [PCC, SMC, FSMC];
    let mut out = Outputs::default();
    let tend = duration(tr[0]);
    let (z0, z1) = (0.5 * tend, 0.5 * tend + 0.05_f64.min(0.1 * tend));
    for j in 0..2 {
        let runs: Vec<_> = (0..3).map(|c| (names[c], cols[c], tr[c])).collect();
        let mut outp = Panel::new(format!("(a) link {} output", j + 1), "time [s]", format!("q{} [rad]", j + 1));
        for c in 0..3 {
            outp.push(Series::line(names[c], tr[c].t.clone(), tr[c].q[j].clone()).with_color(cols[c]));
        }
        outp.push(Series::dashed("q_d", tr[0].t.clone(), tr[0].qd[j].clone()).with_color(FUNNEL));
        let rho_inf = last(&tr[0].bound_upper[j]);
        let lo = (0.3 * tend).min(3.0);
        let mut panels = vec![
            outp,
            errors(format!("(b) link {} errors with the funnel", j + 1), &runs, j),
            errors_zoom(
                format!("(c) link {} errors, t ≥ {lo:.1} s (y = ±4 ρ∞)", j + 1),
                &runs,
                j,
                lo,
                tend,
                4.0 * rho_inf,
            ),
        ];
        for c in 0..3 {
            panels.push(
                Panel::new(
                    format!("({}) {} control input, link {}", ["d", "e", "f"][c], names[c], j + 1),
                    "time [s]",
                    "motor voltage [V]",
                )
                .with_series(Series::line(names[c], tr[c].t.clone(), tr[c].voltage[j].clone()).with_color(cols[c]))
                .with_y_range(-13.0, 13.0)
                .with_legend(Legend::Hidden),
            );
        }
        let mut zv = Panel::new(format!("(g) control inputs, zoom {z0:.2}-{z1:.2} s"), "time [s]", "motor voltage [V]");
        let mut zt =
            Panel::new(format!("(h) applied torque, zoom {z0:.2}-{z1:.2} s"), "time [s]", format!("τ{} [N·m]", j + 1));
        for c in 0..3 {
            let (t, v) = window(&tr[c].t, &tr[c].voltage[j], z0, z1);
            zv.push(Series::line(names[c], t, v).with_color(cols[c]));
            let (t, v) = window(&tr[c].t, &tr[c].tau[j], z0, z1);
            zt.push(Series::line(names[c], t, v).with_color(cols[c]));
        }
        panels.push(zv.with_y_range(-13.0, 13.0));
        panels.push(zt);
        let fig = Figure::new(panels).with_columns(2).with_title(format!(
            "Fig. {} — §4.2 sine experiment, link {}: 1 kHz, DC motor, 12 V (presets paper-exp-sine-*)",
            4 + j,
            j + 1
        ));
        save(ctx, &mut out, &format!("fig{}_sine_link{}.png", 4 + j, j + 1), &fig)?;
    }
    Ok(out)
}

/// Fig. 6: PCC errors inside the asymmetric funnel, with zooms and the control inputs.
pub fn fig6(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let rolls = ctx.rollouts(&[Run::new("paper-exp-asym-pcc", &[]).logged()])?;
    let tr = traj(&rolls[0]);
    let tend = duration(tr);
    let lo = (0.3 * tend).min(3.0);
    let mut panels = Vec::new();
    for j in 0..2 {
        let p = Panel::new(
            format!("({}) joint {} error, asymmetric funnel", ["a", "b"][j], j + 1),
            "time [s]",
            format!("e{} [rad]", j + 1),
        )
        .with_series(Series::line("PCC", tr.t.clone(), tr.e[j].clone()).with_color(PCC));
        panels.push(funnel_asym(p, tr, j));
    }
    for j in 0..2 {
        let (t, e) = window(&tr.t, &tr.e[j], lo, tend);
        let (_, up) = window(&tr.t, &tr.bound_upper[j], lo, tend);
        let (_, dn) = window(&tr.t, &tr.bound_lower[j], lo, tend);
        let neg: Vec<f64> = dn.iter().map(|b| -b).collect();
        let (ymax, ymin) = (1.5 * last(&up), -1.5 * last(&dn));
        panels.push(
            Panel::new(
                format!("({}) joint {} error, t ≥ {lo:.1} s", ["c", "d"][j], j + 1),
                "time [s]",
                format!("e{} [rad]", j + 1),
            )
            .with_series(Series::line("PCC", t.clone(), e).with_color(PCC))
            .with_series(Series::dashed("F_p", t.clone(), up).with_color(FUNNEL))
            .with_series(Series::dashed("−F_n", t, neg).with_color(4))
            .with_x_range(lo, tend)
            .with_y_range(ymin, ymax),
        );
    }
    for j in 0..2 {
        panels.push(
            Panel::new(format!("({}) joint {} control input", ["e", "f"][j], j + 1), "time [s]", "motor voltage [V]")
                .with_series(Series::line("PCC", tr.t.clone(), tr.voltage[j].clone()).with_color(PCC))
                .with_y_range(-13.0, 13.0)
                .with_legend(Legend::Hidden),
        );
    }
    let fig = Figure::new(panels)
        .with_columns(2)
        .with_title("Fig. 6 — §4.2 asymmetric funnel, PCC c = k = 10, 1 kHz, DC motor (preset paper-exp-asym-pcc)");
    let mut out = Outputs::default();
    save(ctx, &mut out, "fig6_asymmetric.png", &fig)?;
    Ok(out)
}

/// The §4.3 circle presets in the order PCC, SMC, FSMC.
pub fn circle_runs() -> Vec<Run> {
    ["paper-exp-circle-pcc", "paper-exp-circle-smc", "paper-exp-circle-fsmc"]
        .iter()
        .map(|p| Run::new(p, &[]).logged())
        .collect()
}

/// End-point position (53) for angles from the vertical.
pub fn forward(l: [f64; 2], q1: f64, q2: f64) -> (f64, f64) {
    (l[0] * q1.sin() + l[1] * (q1 + q2).sin(), l[0] * q1.cos() + l[1] * (q1 + q2).cos())
}

/// Fig. 7: the end-point circle in the task plane and the joint errors.
pub fn fig7(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let runs = circle_runs();
    let cfg = ctx.config(&runs[0])?;
    let l = cfg.plant.length;
    let rolls = ctx.rollouts(&runs)?;
    let tr: Vec<&Trajectory> = rolls.iter().map(traj).collect();
    let names = ["PCC", "SMC", "FSMC"];
    let cols = [PCC, SMC, FSMC];
    let xy = |tr: &Trajectory, desired: bool| -> (Vec<f64>, Vec<f64>) {
        let (a, b) = if desired { (&tr.qd[0], &tr.qd[1]) } else { (&tr.q[0], &tr.q[1]) };
        a.iter().zip(b).map(|(q1, q2)| forward(l, *q1, *q2)).unzip()
    };
    let mut plane = Panel::new("(a) end point in the task plane", "x [m]", "y [m]");
    let mut perr = Panel::new("(b) end-point position error", "time [s]", "‖Y − Y_d‖ [mm]").with_log_y();
    let (xd, yd) = xy(tr[0], true);
    for c in 0..3 {
        let (x, y) = xy(tr[c], false);
        let err: Vec<f64> =
            x.iter().zip(&y).zip(xd.iter().zip(&yd)).map(|((x, y), (a, b))| 1e3 * (x - a).hypot(y - b)).collect();
        perr.push(Series::line(names[c], tr[c].t.clone(), err).with_color(cols[c]));
        plane.push(Series::line(names[c], x, y).with_color(cols[c]));
    }
    let (cx, cy) = (-0.1, -0.1);
    plane.push(Series::dashed("Y_d (circle)", xd, yd).with_color(FUNNEL));
    let plane = plane.with_x_range(cx - 0.025, cx + 0.025).with_y_range(cy - 0.025, cy + 0.025);
    let mut panels = vec![plane, perr];
    let all: Vec<_> = (0..3).map(|c| (names[c], cols[c], tr[c])).collect();
    let tend = duration(tr[0]);
    let lo = (0.1 * tend).min(1.0);
    for j in 0..2 {
        panels.push(errors(format!("({}) joint {} errors with the funnel", ["c", "d"][j], j + 1), &all, j));
    }
    for j in 0..2 {
        let rho_inf = last(&tr[0].bound_upper[j]);
        panels.push(errors_zoom(
            format!("({}) joint {} errors, t ≥ {lo:.1} s (y = ±4 ρ∞, off-scale clipped)", ["e", "f"][j], j + 1),
            &all,
            j,
            lo,
            tend,
            4.0 * rho_inf,
        ));
    }
    let fig = Figure::new(panels).with_columns(2).with_panel_size(640, 520).with_title(
        "Fig. 7 — §4.3 end-point circle by inverse kinematics, 1 kHz, DC motor (presets paper-exp-circle-*)",
    );
    let mut out = Outputs::default();
    save(ctx, &mut out, "fig7_circle.png", &fig)?;
    Ok(out)
}

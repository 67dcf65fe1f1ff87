//! Study 3: the `scorbot-paper` plant (N = 65.5, rotor inertia not reflected) versus
//! `scorbot-er4u` (N = 510, N² J_m on the diagonal of M) under the same controllers and presets.

use std::fmt::Write as _;

use funnelbot_env::Trajectory;
use funnelbot_plot::{Figure, Panel, Series};

use crate::common::write_png;

use super::{metrics_header, metrics_row};
use crate::common::{Ctx, ExpError, Outputs, Run, failed, traj};

const PRESETS: [&str; 16] = [
    "paper-sim-pcc-k5",
    "paper-sim-pcc-k10",
    "paper-sim-pcc-k15",
    "paper-sim-smc-k5",
    "paper-sim-smc-k10",
    "paper-sim-smc-k15",
    "paper-sim-fsmc-k5",
    "paper-sim-fsmc-k10",
    "paper-sim-fsmc-k15",
    "paper-exp-sine-pcc",
    "paper-exp-sine-smc",
    "paper-exp-sine-fsmc",
    "paper-exp-asym-pcc",
    "paper-exp-circle-pcc",
    "paper-exp-circle-smc",
    "paper-exp-circle-fsmc",
];

const PLANTS: [&str; 2] = ["scorbot-paper", "scorbot-er4u"];

fn runs() -> Vec<Run> {
    PRESETS
        .iter()
        .flat_map(|p| {
            PLANTS.iter().map(move |pl| {
                let r = Run::new(p, &[]).with(format!("plant.preset={pl}"));
                if p.starts_with("paper-exp-sine") { r.logged() } else { r }
            })
        })
        .collect()
}

pub(crate) fn units() -> u64 {
    runs().len() as u64
}

fn ratio(tr: &Trajectory, j: usize) -> Vec<f64> {
    tr.e[j].iter().zip(&tr.bound[j]).map(|(e, f)| e / f).collect()
}

pub(crate) fn run(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let runs = runs();
    let rolls = ctx.rollouts(&runs)?;
    let mn: Vec<[f64; 2]> = [0, 1]
        .iter()
        .map(|&k| {
            ctx.config(&runs[2 * 9 + k])
                .map(|c| c.controller.common().and_then(|c| *c.nominal_inertia).unwrap_or([f64::NAN; 2]))
        })
        .collect::<Result<_, _>>()?;
    let mut md = String::from("## Study 3: `scorbot-paper` (N = 65.5) versus `scorbot-er4u` (N = 510)\n\n");
    let _ = writeln!(
        md,
        "Every paper preset with `--set plant.preset=scorbot-paper` and `--set plant.preset=scorbot-er4u` (command: `cargo run --release -p funnelbot-experiments --bin repro -- --only plants`). The er4u plant reflects the rotor inertia N² J_m into M, so M_n (resolved from the nominal plant at q_d(0)) is {:.4} / {:.4} kg·m² against {:.4} / {:.4} for scorbot-paper; with the DC motor the torque per volt and the back-EMF damping scale with N and N².\n",
        mn[1][0], mn[1][1], mn[0][0], mn[0][1]
    );
    md.push_str(&metrics_header("preset, plant"));
    let mut changed = Vec::new();
    let mut tau_ratio = Vec::new();
    for (i, p) in PRESETS.iter().enumerate() {
        let (a, b) = (&rolls[2 * i].metrics, &rolls[2 * i + 1].metrics);
        md.push_str(&metrics_row(&format!("{p}, {}", PLANTS[0]), a));
        md.push_str(&metrics_row(&format!("{p}, {}", PLANTS[1]), b));
        if failed(a) != failed(b) {
            changed.push(format!(
                "{p} ({} → {})",
                if failed(a) { "fails" } else { "inside" },
                if failed(b) { "fails" } else { "inside" }
            ));
        }
        tau_ratio.push((p, b.rms_norm() / a.rms_norm()));
    }
    let fails = |k: usize| (0..PRESETS.len()).filter(|i| failed(&rolls[2 * i + k].metrics)).count();
    let (lo, hi) = tau_ratio.iter().fold((f64::INFINITY, 0.0_f64), |(l, h), (_, r)| (l.min(*r), h.max(*r)));
    let _ = writeln!(
        md,
        "\n**Findings.** Runs that leave the funnel or diverge: {} of {} with scorbot-paper, {} of {} with scorbot-er4u. Outcome changed by the plant: {}. RMS ‖τ‖ er4u / paper ranges from {lo:.2} to {hi:.2} over the presets (sine PCC: {:.2}).\n",
        fails(0),
        PRESETS.len(),
        fails(1),
        PRESETS.len(),
        if changed.is_empty() { "none".into() } else { changed.join(", ") },
        tau_ratio[9].1
    );
    md.push_str("Figure: `study3_plants.png`.\n\n");
    let names = ["PCC", "SMC", "FSMC"];
    let mut panels = Vec::new();
    for c in 0..3 {
        let (a, b) = (traj(&rolls[2 * (9 + c)]), traj(&rolls[2 * (9 + c) + 1]));
        for j in 0..2 {
            let ones = vec![1.0; a.t.len()];
            panels.push(
                Panel::new(
                    format!("({}) §4.2 sine, {}, joint {}", ["a", "b", "c", "d", "e", "f"][2 * c + j], names[c], j + 1),
                    "time [s]",
                    "e/F [-]",
                )
                .with_series(Series::line("scorbot-paper (N = 65.5)", a.t.clone(), ratio(a, j)).with_color(0))
                .with_series(Series::line("scorbot-er4u (N = 510)", b.t.clone(), ratio(b, j)).with_color(1))
                .with_funnel("±1 (funnel)", &a.t, &ones, &ones, 6)
                .with_y_range(-1.5, 1.5),
            );
        }
    }
    let fig = Figure::new(panels).with_columns(2).with_title(
        "Study 3 — normalised error e/F, §4.2 sine at 1 kHz with the DC motor, two plants (y clipped at ±1.5)",
    );
    write_png(&ctx.path("study3_plants.png"), &fig)?;
    Ok(Outputs { files: vec!["study3_plants.png".into()], studies_md: md, ..Outputs::default() })
}

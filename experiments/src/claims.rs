//! `claims.md`: each claim of the paper (§4.1's stated claims, and what Figs. 4-7 show) next to
//! the measured numbers and a verdict computed from them by a rule stated in the table.

use std::fmt::Write as _;

use funnelbot_env::Metrics;

use crate::common::{Ctx, ExpError, Outputs, Run, breach_text, failed};
use crate::figures::{circle_runs, fig2_runs, sine_runs};

/// The three verdicts.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    Holds,
    DoesNotHold,
    /// Holds only under the stated conditions.
    Conditional(String),
}

impl Verdict {
    /// The text in the table; every verdict starts with one of [`Verdict::LABELS`].
    pub fn text(&self) -> String {
        match self {
            Verdict::Holds => "**holds**".into(),
            Verdict::DoesNotHold => "**does not hold**".into(),
            Verdict::Conditional(c) => format!("**holds only under stated conditions**: {c}"),
        }
    }

    /// The verdict labels.
    pub const LABELS: [&'static str; 3] = ["**holds**", "**does not hold**", "**holds only under stated conditions**"];
}

/// One row of the table.
#[derive(Clone, Debug)]
pub struct Claim {
    pub id: &'static str,
    pub source: &'static str,
    pub claim: String,
    pub measured: String,
    pub rule: String,
    pub verdict: Verdict,
    pub commands: Vec<String>,
}

/// Extra runs besides the figure presets: the §4.2 PCC with an ideal actuator and in continuous time.
fn extra_runs() -> Vec<Run> {
    vec![
        Run::new("paper-exp-sine-pcc", &["actuator.kind=ideal"]),
        Run::new("paper-exp-sine-pcc", &["sim.mode=continuous"]),
    ]
}

fn all_runs() -> Vec<Run> {
    let mut v: Vec<Run> = fig2_runs().into_iter().chain(sine_runs()).chain(circle_runs()).collect();
    v.push(Run::new("paper-exp-asym-pcc", &[]));
    v.extend(extra_runs());
    v.into_iter()
        .map(|mut r| {
            r.log = false;
            r
        })
        .collect()
}

pub(crate) fn units() -> u64 {
    all_runs().len() as u64
}

fn rmse(m: &Metrics) -> f64 {
    m.tracking_rmse[0].hypot(m.tracking_rmse[1])
}

fn ratio(m: &Metrics) -> f64 {
    m.max_error_ratio[0].max(m.max_error_ratio[1])
}

/// (max − min)/mean.
fn spread(v: &[f64]) -> f64 {
    let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(*x), b.max(*x)));
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    (hi - lo) / mean
}

fn tau(m: &Metrics) -> String {
    format!("{:.3} N·m ({:.3}, {:.3})", m.rms_norm(), m.rms_torque[0], m.rms_torque[1])
}

/// Compute every claim from one set of rollouts.
pub fn evaluate(ctx: &Ctx) -> Result<Vec<Claim>, ExpError> {
    let runs = all_runs();
    let r = ctx.rollouts(&runs)?;
    let m: Vec<&Metrics> = r.iter().map(|r| &r.metrics).collect();
    let cmd = |idx: &[usize]| idx.iter().map(|&i| runs[i].command()).collect::<Vec<_>>();
    let ks = [5, 10, 15];
    // Indices: fig2 runs 0..9 (pcc k5,k10,k15, smc ..., fsmc ...), sine 9..12, circle 12..15,
    // asym 15, sine-pcc ideal 16, sine-pcc continuous 17.
    let sim = |c: usize, k: usize| m[3 * c + k];
    let names = ["PCC", "SMC", "FSMC"];
    let mut claims = Vec::new();

    // C1: PCC inside the funnel for every k.
    let measured = (0..3)
        .map(|k| format!("k = {}: breach {}, max \\|e\\|/F = {:.3}", ks[k], breach_text(sim(0, k)), ratio(sim(0, k))))
        .collect::<Vec<_>>()
        .join("; ");
    let ok = (0..3).all(|k| !failed(sim(0, k)));
    claims.push(Claim {
        id: "C1",
        source: "paper §4.1 / Fig. 2(a)-(b)",
        claim: "PCC errors stay inside the funnel (k = 5, 10, 15)".into(),
        measured,
        rule: "holds if no PCC run breaches".into(),
        verdict: if ok { Verdict::Holds } else { Verdict::DoesNotHold },
        commands: cmd(&[0, 1, 2]),
    });

    // C2 / C3: sensitivity to k.
    let spreads: Vec<f64> = (0..3).map(|c| spread(&(0..3).map(|k| rmse(sim(c, k))).collect::<Vec<_>>())).collect();
    let rm = |c: usize| (0..3).map(|k| format!("{:.2e}", rmse(sim(c, k)))).collect::<Vec<_>>().join(" / ");
    let measured = format!(
        "RMS ‖e‖ for k = 5 / 10 / 15 (rad): PCC {} (spread {:.2}); SMC {} (spread {:.2}); FSMC {} (spread {:.2})",
        rm(0),
        spreads[0],
        rm(1),
        spreads[1],
        rm(2),
        spreads[2]
    );
    let pcc_rm: Vec<f64> = (0..3).map(|k| rmse(sim(0, k))).collect();
    let factor = pcc_rm.iter().fold(0.0_f64, |a, x| a.max(*x)) / pcc_rm.iter().fold(f64::INFINITY, |a, x| a.min(*x));
    let verdict = if !(spreads[0] < spreads[1] && spreads[0] < spreads[2]) {
        Verdict::DoesNotHold
    } else if factor > 1.5 {
        Verdict::Conditional(format!(
            "relative to SMC/FSMC only: PCC's own RMS ‖e‖ still changes by a factor {factor:.2} over k, but max \\|e\\|/F stays within the funnel for every k"
        ))
    } else {
        Verdict::Holds
    };
    claims.push(Claim {
        id: "C2",
        source: "paper §4.1 / Fig. 2(a)-(b)",
        claim: "PCC errors are insensitive to k".into(),
        measured,
        rule: "spread = (max − min)/mean of RMS ‖e‖ over k; holds if PCC's spread is below SMC's and FSMC's and its max/min ≤ 1.5".into(),
        verdict,
        commands: cmd(&[0, 1, 2, 3, 4, 5, 6, 7, 8]),
    });

    let mut breached = Vec::new();
    let mut kept = Vec::new();
    let mut parts = Vec::new();
    for c in 1..3 {
        for k in 0..3 {
            let mm = sim(c, k);
            parts.push(format!(
                "{} k = {}: breach {}, max \\|e\\|/F = {:.2}",
                names[c],
                ks[k],
                breach_text(mm),
                ratio(mm)
            ));
            if failed(mm) {
                breached.push(format!("{} k = {}", names[c], ks[k]));
            } else {
                kept.push(format!("{} k = {}", names[c], ks[k]));
            }
        }
    }
    let depends = spreads[1] > spreads[0] && spreads[2] > spreads[0];
    let verdict = match (kept.is_empty(), depends) {
        (true, true) => Verdict::Holds,
        (_, false) => Verdict::DoesNotHold,
        (false, true) if breached.is_empty() => Verdict::DoesNotHold,
        (false, true) => Verdict::Conditional(format!("leave the funnel only for {}", breached.join(", "))),
    };
    claims.push(Claim {
        id: "C3",
        source: "paper §4.1 / Fig. 2(c)-(f)",
        claim: "SMC/FSMC errors depend on k and leave the funnel".into(),
        measured: format!("{}; spreads as in C2", parts.join("; ")),
        rule: "holds if all six runs breach and both spreads exceed PCC's".into(),
        verdict,
        commands: cmd(&[3, 4, 5, 6, 7, 8]),
    });

    // C4: torque.
    let mut wins = Vec::new();
    let mut parts = Vec::new();
    for k in 0..3 {
        let (p, s, f) = (sim(0, k).rms_norm(), sim(1, k).rms_norm(), sim(2, k).rms_norm());
        parts.push(format!("k = {}: PCC {p:.3}, SMC {s:.3}, FSMC {f:.3}", ks[k]));
        if p < s && p < f {
            wins.push(format!("k = {}", ks[k]));
        }
    }
    let verdict = match wins.len() {
        3 => Verdict::Holds,
        0 => Verdict::DoesNotHold,
        _ => Verdict::Conditional(format!("only at {} (where SMC/FSMC leave the funnel far)", wins.join(", "))),
    };
    claims.push(Claim {
        id: "C4",
        source: "paper §4.1 / Fig. 2(g)-(h)",
        claim: "PCC needs smaller torque than SMC/FSMC".into(),
        measured: format!("RMS ‖τ‖ (N·m) {}", parts.join("; ")),
        rule: "holds if PCC's RMS ‖τ‖ is the smallest at every k".into(),
        verdict,
        commands: cmd(&[0, 1, 2, 3, 4, 5, 6, 7, 8]),
    });

    // C5: §4.2 PCC inside at 1 kHz with the motor.
    let (pcc, ideal, cont) = (m[9], m[16], m[17]);
    let sat = pcc.saturated_fraction[0].max(pcc.saturated_fraction[1]);
    let measured = format!(
        "breach {}, max \\|e\\|/F = {:.3} / {:.3}, voltage saturated {:.1} % / {:.1} % of ticks, RMS τ {}; same loop with an ideal actuator: {}",
        breach_text(pcc),
        pcc.max_error_ratio[0],
        pcc.max_error_ratio[1],
        100.0 * pcc.saturated_fraction[0],
        100.0 * pcc.saturated_fraction[1],
        tau(pcc),
        breach_text(ideal)
    );
    let verdict = if failed(pcc) {
        Verdict::DoesNotHold
    } else if sat > 0.25 || failed(ideal) {
        Verdict::Conditional(
            "inside, but the command chatters at the 12 V limit; the saturation is what bounds it (the ideal-actuator loop fails)".into(),
        )
    } else {
        Verdict::Holds
    };
    claims.push(Claim {
        id: "C5",
        source: "paper §4.2, Figs. 4-5",
        claim: "PCC (c = k = 10) keeps both errors inside the funnel in the 1 kHz experiment".into(),
        measured,
        rule: "holds if no breach and saturated < 25 % of ticks and the ideal-actuator loop also stays inside".into(),
        verdict,
        commands: cmd(&[9, 16]),
    });

    // C6: SMC / FSMC leave the funnel in the experiment.
    let (smc, fsmc) = (m[10], m[11]);
    let left: Vec<&str> = [("SMC", smc), ("FSMC", fsmc)].iter().filter(|(_, m)| failed(m)).map(|(n, _)| *n).collect();
    let verdict = match left.len() {
        2 => Verdict::Holds,
        0 => Verdict::DoesNotHold,
        _ => Verdict::Conditional(format!("only {} leaves the funnel", left[0])),
    };
    claims.push(Claim {
        id: "C6",
        source: "paper §4.2, Figs. 4-5",
        claim: "SMC and FSMC (k = 100) leave the funnel in the experiment".into(),
        measured: format!(
            "SMC: breach {}, max \\|e\\|/F = {:.3}; FSMC: breach {}, max \\|e\\|/F = {:.3}",
            breach_text(smc),
            ratio(smc),
            breach_text(fsmc),
            ratio(fsmc)
        ),
        rule: "holds if both breach".into(),
        verdict,
        commands: cmd(&[10, 11]),
    });

    // C7: torque in the experiment.
    let (p, s, f) = (pcc.rms_norm(), smc.rms_norm(), fsmc.rms_norm());
    let verdict = if p < s && p < f {
        Verdict::Holds
    } else if p < s || p < f {
        Verdict::Conditional(format!("smaller than {} only", if p < s { "SMC" } else { "FSMC" }))
    } else {
        Verdict::DoesNotHold
    };
    claims.push(Claim {
        id: "C7",
        source: "paper §4.2, Figs. 4-5",
        claim: "PCC needs smaller control input than SMC/FSMC in the experiment".into(),
        measured: format!(
            "RMS τ: PCC {}, SMC {}, FSMC {}; PCC in continuous time (same gains, same motor): {}",
            tau(pcc),
            tau(smc),
            tau(fsmc),
            tau(cont)
        ),
        rule: "holds if PCC's RMS ‖τ‖ is the smallest".into(),
        verdict,
        commands: cmd(&[9, 10, 11, 17]),
    });

    // C8: asymmetric funnel.
    let asym = m[15];
    claims.push(Claim {
        id: "C8",
        source: "paper §4.2, Fig. 6",
        claim: "PCC keeps the errors inside the asymmetric funnel".into(),
        measured: format!(
            "breach {}, max \\|e\\|/F_a = {:.3} / {:.3}, voltage saturated {:.1} % / {:.1} %",
            breach_text(asym),
            asym.max_error_ratio[0],
            asym.max_error_ratio[1],
            100.0 * asym.saturated_fraction[0],
            100.0 * asym.saturated_fraction[1]
        ),
        rule: "holds if no breach (conditional if saturated > 25 % of ticks)".into(),
        verdict: if failed(asym) {
            Verdict::DoesNotHold
        } else if asym.saturated_fraction[0].max(asym.saturated_fraction[1]) > 0.25 {
            Verdict::Conditional("inside, with the command chattering at the 12 V limit".into())
        } else {
            Verdict::Holds
        },
        commands: cmd(&[15]),
    });

    // C9: circle.
    let (cp, cs, cf) = (m[12], m[13], m[14]);
    let ok_p = !failed(cp);
    let out_b = failed(cs) && failed(cf);
    let verdict = match (ok_p, out_b) {
        (true, true) => Verdict::Holds,
        (false, _) => Verdict::DoesNotHold,
        (true, false) => Verdict::Conditional("PCC inside, but not both baselines leave the funnel".into()),
    };
    claims.push(Claim {
        id: "C9",
        source: "paper §4.3, Fig. 7",
        claim: "PCC tracks the end-point circle inside the funnel; SMC/FSMC leave it".into(),
        measured: format!(
            "PCC: breach {}, max \\|e\\|/F = {:.3}, saturated {:.1} %; SMC: breach {}, max \\|e\\|/F = {:.3}; FSMC: breach {}, max \\|e\\|/F = {:.3}",
            breach_text(cp),
            ratio(cp),
            100.0 * cp.saturated_fraction[0].max(cp.saturated_fraction[1]),
            breach_text(cs),
            ratio(cs),
            breach_text(cf),
            ratio(cf)
        ),
        rule: "holds if PCC does not breach and both baselines do".into(),
        verdict,
        commands: cmd(&[12, 13, 14]),
    });

    // C10: the prediction of docs/decisions.md D-17.
    let verdict = if failed(pcc) {
        Verdict::Holds
    } else if failed(ideal) {
        Verdict::Conditional(
            "only with an ideal (unsaturated) actuator; with the 12 V motor the loop chatters at the limit instead"
                .into(),
        )
    } else {
        Verdict::DoesNotHold
    };
    claims.push(Claim {
        id: "C10",
        source: "docs/decisions.md D-17 (our prediction, not the paper's claim)",
        claim: "with c T_s/ρ∞ = 2.5 the §4.2 PCC at 1 kHz goes unstable and breaches".into(),
        measured: format!(
            "DC motor: breach {}, RMS τ {} vs {} in continuous time; ideal actuator: {}",
            breach_text(pcc),
            tau(pcc),
            tau(cont),
            breach_text(ideal)
        ),
        rule: "holds if the 1 kHz run breaches or diverges".into(),
        verdict,
        commands: cmd(&[9, 16, 17]),
    });
    Ok(claims)
}

/// The markdown table.
pub fn markdown(claims: &[Claim], quick: bool) -> String {
    let mut s = String::from("# Claims of the paper against our measurements (generated)\n\n");
    let _ = writeln!(
        s,
        "Generated by `cargo run --release -p funnelbot-experiments --bin repro -- --only claims{}`; the `simulate` command in each row prints the metrics (one JSON line) the numbers come from. RMS torques are of the applied torque over the run, as ‖(τ1, τ2)‖ with the per-joint values in brackets; \"breach\" is the first exit from the spec funnel (PCC stops there; SMC/FSMC run on).\n",
        if quick { " --quick" } else { "" }
    );
    if quick {
        s.push_str("**Quick mode: short horizons, the numbers are not the paper's experiments.**\n\n");
    }
    s.push_str("| # | claim | source | measured | verdict (rule) | command |\n|---|---|---|---|---|---|\n");
    for c in claims {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} ({}) | {} |",
            c.id,
            c.claim,
            c.source,
            c.measured,
            c.verdict.text(),
            c.rule,
            c.commands.iter().map(|c| format!("`{c}`")).collect::<Vec<_>>().join("<br>")
        );
    }
    s
}

pub(crate) fn claims(ctx: &Ctx) -> Result<Outputs, ExpError> {
    let claims = evaluate(ctx)?;
    Ok(Outputs { claims_md: markdown(&claims, ctx.quick), ..Outputs::default() })
}

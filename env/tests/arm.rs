//! The n-joint closed loop (`funnelbot_env::arm`): on the 2-link chain it is the 2-link loop
//! (every paper preset and hostile variants, to 1e-9 rad over whole rollouts), it runs the
//! 6- and 5-joint presets inside their funnels, and every length mismatch is refused naming the
//! field and the length expected.
//!
//! Why one file: these tests share one fixture, the 2-link loop as the reference the n-joint loop
//! must reproduce (its presets, configs and metrics side by side); split, each part would carry
//! its own copy of that comparison.

use funnelbot_env::arm::{ARM_PRESET_NAMES, ArmConfig, ArmController, ArmMetrics, ArmSim, simulate_arm};
use funnelbot_env::{Layers, Metrics, Resolved, simulate};

#[path = "planar/mod.rs"]
mod planar;

use planar::planar_arm;

fn resolved(preset: &str, sets: &[&str]) -> Resolved {
    let mut l = Layers::preset(preset).unwrap();
    for s in sets {
        l.set(s).unwrap();
    }
    l.build().unwrap()
}

/// The 2-link loop and the arm loop on its chain: the same trajectory to 1e-9 rad at every
/// tick, the same breach (joint and tick), torque metrics to 1e-9 relative, and the summary
/// metrics of [`summary_metrics_agree`].
fn agree(preset: &str, sets: &[&str]) {
    // Logged at every tick, so that the trajectories hold every sample the metrics are made of.
    let log = format!("sim.log_period={:?}", resolved(preset, sets).sim.sample_period);
    let cfg = resolved(preset, &[sets, &[log.as_str()]].concat());
    let two = simulate(&cfg).unwrap();
    let arm_cfg = ArmConfig::from_resolved(&cfg).unwrap();
    let arm = simulate_arm(&arm_cfg).unwrap();
    let (a, b) = (two.trajectory.as_ref().unwrap(), arm.trajectory.as_ref().unwrap());
    assert_eq!(a.t.len(), b.t.len(), "{preset} {sets:?}: rows");
    assert!(a.t.len() > 100, "{preset}: a trajectory long enough to mean something");
    let (mut worst, mut qd_worst) = (0.0f64, 0.0f64);
    for r in 0..a.t.len() {
        assert_eq!(a.t[r].to_bits(), b.t[r].to_bits(), "{preset}: time of row {r}");
        for i in 0..2 {
            worst = worst.max((a.q[i][r] - b.q[r * 2 + i]).abs());
            qd_worst = qd_worst.max((a.qd[i][r] - b.qd[r * 2 + i]).abs());
        }
    }
    assert!(worst < 1e-9, "{preset} {sets:?}: |q_2link − q_arm| reaches {worst:e} rad");
    // Joint-space references are the same operations (0); a circle goes through the chain's
    // inverse kinematics instead of the closed form.
    let qd_tol =
        if matches!(cfg.reference, funnelbot_env::reference::ReferenceConfig::Circle { .. }) { 1e-12 } else { 0.0 };
    assert!(qd_worst <= qd_tol, "{preset} {sets:?}: |q_d,2link − q_d,arm| reaches {qd_worst:e} rad");
    let (m2, ma) = (&two.metrics, &arm.metrics);
    assert_eq!(m2.completed, ma.completed, "{preset}: completed");
    assert_eq!(
        m2.breach.as_ref().map(|b| (b.joint, (b.t * 1e3).round())),
        ma.breach.as_ref().map(|b| (b.joint, (b.t * 1e3).round())),
        "{preset} {sets:?}: breach"
    );
    for i in 0..2 {
        let rel = |x: f64, y: f64| (x - y).abs() / x.abs().max(1e-300);
        assert!(rel(m2.rms_torque[i], ma.rms_torque[i]) < 1e-9, "{preset}: rms torque {i}");
        assert!(rel(m2.tracking_rmse[i], ma.tracking_rmse[i]) < 1e-9, "{preset}: tracking rmse {i}");
        assert!((m2.min_margin[i] - ma.min_margin[i]).abs() < 1e-6, "{preset}: margin {i}");
    }
    let label = format!("{preset} {sets:?}");
    let logged =
        Logged { two: a, arm: b, dt: cfg.sim.sample_period, margin: cfg.sim.violation_margin, substeps: ma.substeps };
    for (name, rel, widened) in summary_metrics_agree(&label, m2, ma, &logged) {
        // The measured disagreements, for `cargo test -- --nocapture` (the report quotes them).
        let within = widened.map_or("1e-9 rel / 1e-12 abs".into(), |b| format!("the states' bound {b:.1e} rel"));
        eprintln!("disagreement {name:>20}: {rel:.3e} rel, within {within}  ({label})");
    }
}

/// Both loops' trajectories logged at every tick, and what turns their disagreement into a
/// bound on the summary metrics'.
struct Logged<'a> {
    two: &'a funnelbot_env::Trajectory,
    arm: &'a funnelbot_env::arm::ArmTrajectory,
    /// T_s (s).
    dt: f64,
    /// `sim.violation_margin`.
    margin: f64,
    /// RK4 substeps per tick, the torque metrics' samples.
    substeps: usize,
}

/// The summary metrics beside the trajectory's (max |e|/F, the final 20 %'s max |e|, the graded
/// violation, the commanded torque's RMS, the torque's total variation, the electrical energy)
/// agree to 1e-9 relative, or 1e-12 absolute for a value near 0 (a relative difference of two
/// tiny sums means nothing), and the tick count exactly.
///
/// The two loops' states are not the same bits (the chain's RNEA against the closed form): on
/// a run where they drift apart (an encoder hides small differences from the controllers, an
/// FSMC's |e|^ζ magnifies them) a metric can differ by more than 1e-9 relative only because its
/// samples do. With the per-tick trajectories the tolerance is widened to what their
/// disagreement allows, which the metrics' own arithmetic cannot add to: |max x − max y| ≤
/// max |x − y| for max |e|/F and the late max |e|, Σ dt |v₂ − v_arm| for the violation, and
/// 2 · substeps · Σ_k |τ₂ − τ_arm| for the total variation (each substep's torque taken as its
/// tick's: within a tick a DC motor's torque changes only by the back-EMF of velocities that
/// agree far closer than the held voltages). The commanded torque and the energy are held to
/// the strict tolerance alone: no trajectory here holds what they are made of.
///
/// Returns each metric's largest relative difference (0 when both values are 0) and, where it
/// did not meet the strict tolerance, the relative bound from the states it met instead.
fn summary_metrics_agree(
    label: &str,
    m2: &Metrics,
    ma: &ArmMetrics,
    logged: &Logged<'_>,
) -> Vec<(&'static str, f64, Option<f64>)> {
    assert_eq!(m2.steps, ma.steps, "{label}: controller ticks");
    assert!(m2.steps > 0, "{label}: a run that ticked");
    let (mut de, mut dratio, mut dtau, mut dviolation) = ([0.0f64; 2], [0.0f64; 2], [0.0f64; 2], 0.0f64);
    let Logged { two: a, arm: b, dt, margin, substeps } = *logged;
    let v = |ratio: f64| (ratio - (1.0 - margin)).max(0.0).powi(2);
    for r in 0..a.t.len() {
        for i in 0..2 {
            let (e2, ea) = (a.e[i][r], b.e[r * 2 + i]);
            let (r2, ra) = (e2.abs() / a.bound[i][r], ea.abs() / b.bound[r * 2 + i]);
            de[i] = de[i].max((e2 - ea).abs());
            dratio[i] = dratio[i].max((r2 - ra).abs());
            // Every row weighted dt (the last one's weight is 0 or dt): an upper bound.
            dviolation += dt * (v(r2) - v(ra)).abs();
            // The last row is where the run stopped: the 2-link loop logs the torque held
            // before it, the arm loop none; neither applies it.
            if r + 1 < a.t.len() {
                dtau[i] += 2.0 * substeps as f64 * (a.tau[i][r] - b.tau[r * 2 + i]).abs();
            }
        }
    }
    // (metric, 2-link values, arm values, the bound the states imply on each difference)
    type Compared<'a> = (&'static str, &'a [f64], &'a [f64], &'a [f64]);
    let pairs: [Compared; 6] = [
        ("max_error_ratio", &m2.max_error_ratio, &ma.max_error_ratio, &dratio),
        ("final_max_error", &m2.final_max_error, &ma.final_max_error, &de),
        ("rms_commanded_torque", &m2.rms_commanded_torque, &ma.rms_commanded_torque, &[0.0; 2]),
        ("torque_variation", &m2.torque_variation, &ma.torque_variation, &dtau),
        ("violation", &[m2.violation], &[ma.violation], &[dviolation]),
        ("electrical_energy", &[m2.electrical_energy], &[ma.electrical_energy], &[0.0]),
    ];
    pairs
        .iter()
        .map(|&(name, two, arm, implied)| {
            assert_eq!(two.len(), arm.len(), "{label}: {name} has one entry per joint");
            let (mut worst, mut widened) = (0.0f64, None::<f64>);
            for (j, (&x, &y)) in two.iter().zip(arm).enumerate() {
                let (diff, scale) = ((x - y).abs(), x.abs().max(y.abs()));
                let tight = (1e-9 * scale).max(1e-12);
                assert!(
                    diff <= tight.max(implied[j]),
                    "{label}: {name}[{j}] {x:e} (2-link) vs {y:e} (arm), beyond {tight:e} and the states' {:e}",
                    implied[j]
                );
                if diff > tight {
                    widened = Some(widened.unwrap_or(0.0).max(implied[j] / scale));
                }
                if scale > 0.0 {
                    worst = worst.max(diff / scale);
                }
            }
            (name, worst, widened)
        })
        .collect()
}

#[test]
fn the_arm_loop_on_the_2_link_chain_is_the_2_link_loop_over_whole_rollouts() {
    // SMC and FSMC as the paper runs them (12 V DC motor), 10 s.
    agree("paper-exp-sine-smc", &[]);
    agree("paper-exp-sine-fsmc", &[]);
    // PCC without voltage saturation (see the next test for why), symmetric funnel, 10 s.
    agree("paper-exp-sine-pcc", &["actuator={kind=\"ideal\"}"]);
    agree("paper-exp-sine-pcc", &["actuator={kind=\"ideal\"}", "controller.sdot=\"exact\""]);
}

/// The paper's PCC at 12 V spends three quarters of its time at the voltage limit, and there its
/// closed loop is chaotic: the 2-link loop against itself with an initial error changed by
/// 1e-15 rad drifts apart by more than 1e-6 rad within 10 s. No second implementation whose
/// floating-point operations differ (a chain's RNEA against the closed form) can stay within
/// 1e-9 rad of it past the onset; until then it does.
#[test]
fn the_saturated_paper_pcc_is_chaotic_and_the_arm_loop_follows_it_until_the_onset() {
    let cfg = resolved("paper-exp-sine-pcc", &[]);
    let nudged = resolved("paper-exp-sine-pcc", &["initial.error=[-0.050000000000001, 0.05]"]);
    let (a, b) = (simulate(&cfg).unwrap(), simulate(&nudged).unwrap());
    let (a, b) = (a.trajectory.unwrap(), b.trajectory.unwrap());
    let drift = (0..a.t.len().min(b.t.len())).map(|r| (a.q[0][r] - b.q[0][r]).abs()).fold(0.0, f64::max);
    assert!(drift > 1e-6, "a 1e-15 rad change grew only to {drift:e} rad: the loop is not chaotic here");
    agree("paper-exp-sine-pcc", &["sim.duration=2.5"]);
    agree("paper-exp-asym-pcc", &["sim.duration=0.75"]);
}

#[test]
fn the_arm_loop_agrees_with_encoders_noise_payload_perturbation_and_the_real_gearing() {
    // 5 s: with an encoder the 2-link loop itself is sensitive (a 1e-15 rad change of the
    // initial error grows to 1e-9 rad by 5 s and to 1e-4 rad by 7.5 s), as the saturated PCC is.
    let hostile = [
        "sim.duration=5.0",
        "sensor={kind=\"encoder\", resolution=1.54e-4, velocity_cutoff_hz=200.0, noise_std=1e-4}",
        "disturbance.noise={std=[0.1, 0.05], bandwidth_hz=20.0}",
        "plant.payload=0.4",
        "plant.perturbation={mass=[1.1, 0.9], inertia=[0.8, 1.2], friction=[1.5, 0.7]}",
        "initial.error=[0.05, -0.04]",
    ];
    agree("paper-exp-sine-smc", &hostile);
    // The ER-4u gearing (N = 510, rotor inertia reflected): stiffer, several substeps.
    agree("paper-exp-sine-smc", &["sim.duration=4.0", "plant.preset=\"scorbot-er4u\"", "sim.substeps=4"]);
    // A point-to-point move.
    agree(
        "paper-exp-sine-fsmc",
        &["reference={kind=\"point_to_point\", start=[0.0, 0.0], end=[0.3, -0.2], move_time=2.0}"],
    );
}

#[test]
fn a_breach_is_the_same_breach_in_both_loops() {
    // Gains far too low for a funnel this narrow: a breach at the same tick, same joint.
    let sets = ["sim.duration=3.0", "controller.k=[0.5, 0.5]", "controller.c=[0.5, 0.5]"];
    assert!(simulate(&resolved("paper-exp-sine-smc", &sets)).unwrap().metrics.breach.is_some(), "must breach");
    agree("paper-exp-sine-smc", &sets);
}

/// What the comparisons above compare is not vacuous: on a complete DC-motor run (the SMC sine
/// experiment) every summary metric is non-zero in both loops; with an ideal actuator (the
/// unsaturated PCC, which breaches before the last 20 % of its run) the energy and the late
/// error are 0 in both, as the 2-link rules say, and the rest are not.
#[test]
fn the_summary_metrics_compared_are_not_trivially_zero() {
    let both = |preset: &str, sets: &[&str]| {
        let cfg = resolved(preset, sets);
        let m2 = simulate(&cfg).unwrap().metrics;
        let ma = simulate_arm(&ArmConfig::from_resolved(&cfg).unwrap()).unwrap().metrics;
        (cfg, m2, ma)
    };
    let (cfg, m2, ma) = both("paper-exp-sine-smc", &[]);
    assert!(m2.completed && ma.completed);
    assert!(m2.electrical_energy > 0.0 && ma.electrical_energy > 0.0, "{m2:?}\n{ma:?}");
    let ticks = (cfg.sim.duration / cfg.sim.sample_period).round() as u64;
    assert_eq!((m2.steps, ma.steps), (ticks, ticks), "every tick counted once");
    let all = |m: [&[f64]; 4]| m.iter().all(|v| v.iter().all(|&x| x > 0.0));
    assert!(all([&m2.rms_commanded_torque, &m2.torque_variation, &m2.final_max_error, &m2.max_error_ratio]));
    assert!(all([&ma.rms_commanded_torque, &ma.torque_variation, &ma.final_max_error, &ma.max_error_ratio]));

    let (cfg, m2, ma) = both("paper-exp-sine-pcc", &["actuator={kind=\"ideal\"}"]);
    let stop = ma.breach.expect("the unsaturated PCC breaches").t;
    assert!(stop < 0.8 * cfg.sim.duration, "{stop}: the run must end before its last 20 % for this check");
    assert!(m2.electrical_energy == 0.0 && ma.electrical_energy == 0.0, "an ideal actuator draws nothing");
    let zero = |v: &[f64]| v.iter().all(|&x| x == 0.0);
    assert!(zero(&m2.final_max_error) && zero(&ma.final_max_error), "{m2:?}\n{ma:?}");
    assert!(all([&m2.rms_commanded_torque, &m2.torque_variation, &m2.max_error_ratio, &[m2.violation]]));
    assert!(all([&ma.rms_commanded_torque, &ma.torque_variation, &ma.max_error_ratio, &[ma.violation]]));
    assert_eq!(m2.steps, ma.steps);
}

/// `sim.violation_margin` reaches the arm loop and means there what it means in the 2-link
/// loop: with margins the run crosses (the threshold 1 − m at a half and a quarter of the run's
/// own largest |e|/F) the violation is positive, grows with the margin and is the 2-link value;
/// with margin 0 on a run that never leaves its funnel it is exactly 0. The margin is a
/// metric's: the runs themselves are the same.
#[test]
fn the_violation_margin_means_the_same_in_both_loops() {
    let clean = resolved("paper-exp-sine-smc", &[]);
    let arm_clean = ArmConfig::from_resolved(&clean).unwrap();
    assert_eq!(arm_clean.sim.violation_margin.to_bits(), clean.sim.violation_margin.to_bits());
    let m0 = simulate_arm(&arm_clean).unwrap().metrics;
    assert!(m0.completed && m0.breach.is_none(), "a clean run: {m0:?}");
    assert!(m0.violation == 0.0 && simulate(&clean).unwrap().metrics.violation == 0.0);
    let peak = m0.max_error_ratio.iter().copied().fold(0.0, f64::max);
    assert!(peak > 0.0 && peak < 1.0, "{peak}");
    let mut last = 0.0;
    for threshold in [0.5 * peak, 0.25 * peak] {
        let margin = format!("sim.violation_margin={:?}", 1.0 - threshold);
        let cfg = resolved("paper-exp-sine-smc", &[margin.as_str()]);
        let arm_cfg = ArmConfig::from_resolved(&cfg).unwrap();
        let mapped = arm_cfg.sim.violation_margin.to_bits() == cfg.sim.violation_margin.to_bits();
        assert!(mapped, "from_resolved maps the margin");
        let (m2, ma) = (simulate(&cfg).unwrap().metrics, simulate_arm(&arm_cfg).unwrap().metrics);
        assert!(ma.violation > last, "{margin}: violation {} after {last}", ma.violation);
        let rel = (m2.violation - ma.violation).abs() / m2.violation;
        assert!(rel < 1e-9, "{margin}: {} (2-link) vs {} (arm)", m2.violation, ma.violation);
        eprintln!("disagreement {:>20}: {rel:.3e} rel  ({margin})", "violation");
        assert_eq!(format!("{:?}", ma.tracking_rmse), format!("{:?}", m0.tracking_rmse));
        last = ma.violation;
    }
}

/// The summary metrics of a 6-joint run are what its own trajectory, logged at every tick, says:
/// per joint, not just on joints 1 and 2. With an ideal actuator and no torque limit the applied
/// torque is the command, held over the period, so the tick samples are the substeps' values.
#[test]
fn the_summary_metrics_of_a_6_joint_run_are_its_trajectorys() {
    let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
    (cfg.sim.duration, cfg.sim.log_period) = (2.0, cfg.sim.sample_period);
    cfg.sim.violation_margin = 0.8;
    let run = simulate_arm(&cfg).unwrap();
    let (m, tr) = (&run.metrics, run.trajectory.as_ref().unwrap());
    let n = tr.n;
    assert!(m.completed && n == 6, "{m:?}");
    let ticks = (cfg.sim.duration / cfg.sim.sample_period).round() as usize;
    assert_eq!((m.steps, tr.len()), (ticks as u64, ticks + 1), "a row per tick and the end's");
    let dt = cfg.sim.sample_period;
    let (mut ratio, mut late, mut tv, mut cmd_sq) = (vec![0.0f64; n], vec![0.0f64; n], vec![0.0f64; n], vec![0.0; n]);
    let (mut violation, mut violation_hi) = (0.0, 0.0);
    let thr = 1.0 - cfg.sim.violation_margin;
    for r in 0..tr.len() {
        // The last row is the end of the run: in the maxima, not in the integrals.
        let w = if r + 1 < tr.len() { dt } else { 0.0 };
        for i in 0..n {
            let (e, b, tau) = (tr.e[r * n + i], tr.bound[r * n + i], tr.tau[r * n + i]);
            ratio[i] = ratio[i].max(e.abs() / b);
            if tr.t[r] >= 0.8 * (ticks as f64 * dt) {
                late[i] = late[i].max(e.abs());
            }
            let v = (e.abs() / b - thr).max(0.0);
            violation += w * v * v;
            // The dense violation weighs each interval at its highest ratio, which is at least
            // both ticks' (and above them by the bound's remainder and the excursion between).
            if r + 1 < tr.len() {
                let next = tr.e[(r + 1) * n + i].abs() / tr.bound[(r + 1) * n + i];
                let v = ((e.abs() / b).max(next) * (1.0 + 1e-2) - thr).max(0.0);
                violation_hi += dt * v * v;
            }
            if r + 1 < tr.len() {
                cmd_sq[i] += w * tau * tau;
                if r > 0 {
                    tv[i] += (tau - tr.tau[(r - 1) * n + i]).abs();
                }
            }
        }
    }
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * x.abs().max(y.abs());
    let rms: Vec<f64> = cmd_sq.iter().map(|s| (s / (ticks as f64 * dt)).sqrt()).collect();
    for i in 0..n {
        assert!(
            close(m.sampled_max_error_ratio[i], ratio[i]),
            "sampled_max_error_ratio[{i}]: {} vs {}",
            m.sampled_max_error_ratio[i],
            ratio[i]
        );
        // Dense time: at least the ticks' ratio, and within 1 % of it on this smooth run (the
        // excursion between ticks where the error moves fastest, at the start, and the remainder).
        let dense = m.max_error_ratio[i];
        assert!(dense >= ratio[i] && dense <= ratio[i] * (1.0 + 1e-2), "max_error_ratio[{i}]: {dense} vs {}", ratio[i]);
        assert!(close(m.final_max_error[i], late[i]), "final_max_error[{i}]: {} vs {}", m.final_max_error[i], late[i]);
        assert!(close(m.torque_variation[i], tv[i]), "torque_variation[{i}]: {} vs {}", m.torque_variation[i], tv[i]);
        // Σ over substeps of h τ² against Σ over ticks of T_s τ²: the same value, summed differently.
        assert!((m.rms_commanded_torque[i] - rms[i]).abs() <= 1e-9 * rms[i], "rms_commanded_torque[{i}]");
    }
    assert!(violation > 0.0, "the threshold 1 − 0.8 is below |e(0)|/F(0) = 0.05 / 0.2 on every joint");
    assert!(
        violation <= m.violation && m.violation <= violation_hi,
        "violation: {} outside [{violation}, {violation_hi}]",
        m.violation
    );
    assert!(m.electrical_energy == 0.0, "an ideal actuator draws nothing");
}

/// A margin outside [0, 1) is refused as the 2-link loop refuses it: the field, the value and
/// the range, word for word.
#[test]
fn a_bad_violation_margin_is_refused_naming_field_value_and_range() {
    for bad in [-0.1, 1.0, 1.5, f64::NAN, f64::INFINITY] {
        let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
        cfg.sim.violation_margin = bad;
        let e = ArmSim::new(&cfg).err().expect("refused").to_string();
        assert!(e.contains("sim.violation_margin") && e.contains(&bad.to_string()) && e.contains("[0, 1)"), "{e}");
        // TOML spells them `nan` and `inf`.
        let set = format!("sim.violation_margin={}", format!("{bad:?}").to_lowercase());
        let mut two = Layers::preset("paper-exp-sine-pcc").unwrap();
        two.set(&set).unwrap();
        let two = two.build().expect_err("the 2-link loop refuses it too").to_string();
        assert_eq!(e, two, "the same check in both loops");
        let arm = ArmConfig::from_sources(Some("puma560-pcc"), &[], &[set.as_str()]).unwrap_err().to_string();
        assert_eq!(arm, e, "through an override as set directly");
    }
    // The ends of the range that are in it.
    for ok in [0.0, 0.999] {
        let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
        cfg.sim.violation_margin = ok;
        assert!(ArmSim::new(&cfg).is_ok(), "{ok}");
    }
}

#[test]
fn the_6_and_5_joint_presets_track_inside_their_funnels() {
    for name in ARM_PRESET_NAMES {
        let cfg = ArmConfig::preset(name).unwrap();
        let run = simulate_arm(&cfg).unwrap();
        let m = &run.metrics;
        assert!(m.completed, "{name}: {m:?}");
        assert!(m.breach.is_none() && m.divergence.is_none(), "{name}: {m:?}");
        assert!(m.min_margin.iter().all(|&x| x > 0.0), "{name}: margins {:?}", m.min_margin);
        let n = if name.starts_with("puma") { 6 } else { 5 };
        assert_eq!(m.rms_torque.len(), n);
        assert!(m.rms_torque.iter().all(|t| t.is_finite() && *t > 0.0), "{name}: {:?}", m.rms_torque);
    }
    // What the PUMA preset's comment says of the paper's gains on it.
    let mut paper = ArmConfig::preset("puma560-pcc").unwrap();
    if let ArmController::Pcc { c, k, .. } = &mut paper.controller {
        (*c, *k) = (vec![10.0; 6], vec![10.0; 6]);
    }
    if let funnelbot_env::arm::ArmFunnel::Symmetric { rho_inf, .. } = &mut paper.funnel {
        *rho_inf = vec![0.005; 6];
    }
    let b = simulate_arm(&paper).unwrap().metrics.breach.expect("the paper's gains breach on the PUMA");
    assert!(b.joint == 2 && (4.0..5.0).contains(&b.t), "{b:?}");
}

#[test]
fn every_length_mismatch_is_refused_naming_the_field_and_the_length() {
    let base = ArmConfig::preset("puma560-pcc").unwrap();
    let err = |edit: &dyn Fn(&mut ArmConfig)| {
        let mut c = base.clone();
        edit(&mut c);
        ArmSim::new(&c).err().map(|e| e.to_string()).unwrap_or_default()
    };
    type Edit<'a> = &'a dyn Fn(&mut ArmConfig);
    let cases: [(&str, Edit); 6] = [
        ("controller.c", &|c| {
            if let ArmController::Pcc { c: gains, .. } = &mut c.controller {
                gains.push(1.0);
            }
        }),
        ("funnel.rho0", &|c| {
            if let funnelbot_env::arm::ArmFunnel::Symmetric { rho0, .. } = &mut c.funnel {
                rho0.truncate(2);
            }
        }),
        ("reference.amplitude", &|c| {
            if let funnelbot_env::arm::ArmReference::Sine { amplitude, .. } = &mut c.reference {
                *amplitude = vec![0.1; 7];
            }
        }),
        ("initial.error", &|c| c.initial.error = vec![0.0; 2]),
        ("actuator.torque_limit", &|c| c.actuator = funnelbot_env::arm::ArmActuator::Ideal { torque_limit: vec![1.0] }),
        ("disturbance.sines[1].joint", &|c| {
            c.disturbance.sines =
                vec![funnelbot_env::disturbance::Sinusoid { joint: 7, amplitude: 1.0, omega: 1.0, phase: 0.0 }]
        }),
    ];
    for (field, edit) in cases {
        let e = err(edit);
        assert!(e.contains(field), "`{field}` not named in: {e}");
        assert!(e.contains('6'), "the chain's joint count not stated in: {e}");
    }
    // Both a preset and a table, or neither.
    let mut both = base.clone();
    both.chain = Some(funnelbot_env::chain::ChainConfig::preset("puma560").unwrap());
    assert!(ArmSim::new(&both).err().unwrap().to_string().contains("not both"));
    let mut neither = base;
    neither.arm = None;
    assert!(ArmSim::new(&neither).err().unwrap().to_string().contains("`arm`"));
    // Unknown keys in arm.toml.
    let e = ArmConfig::from_toml("arm = \"puma560\"\nbogus = 1\n").unwrap_err().to_string();
    assert!(e.contains("bogus"), "{e}");
}

#[test]
fn an_unstable_arm_ends_as_a_divergence_with_time_and_joint_and_no_nan() {
    let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
    // An SMC with a destabilising sign is not expressible (gains must be > 0); a huge gain with
    // a coarse step is: the loop blows up, and the run must say when and where.
    cfg.controller = match cfg.controller {
        ArmController::Pcc { adaptation, rbf, nominal_inertia, .. } => ArmController::Smc {
            c: vec![1e4; 6],
            k: vec![1e4; 6],
            switching_gain: Vec::new(),
            boundary_layer: Vec::new(),
            adaptation,
            rbf,
            nominal_inertia,
        },
        other => other,
    };
    cfg.sim.sample_period = 0.01;
    let run = simulate_arm(&cfg).unwrap();
    let m = &run.metrics;
    assert!(m.divergence.is_some() || m.breach.is_some(), "{m:?}");
    if let Some(d) = &m.divergence {
        assert!((1..=6).contains(&d.joint) && d.t.is_finite(), "{d:?}");
    }
    let nums = m.rms_torque.iter().chain(&m.peak_torque).chain(&m.min_margin).chain(&m.tracking_rmse);
    assert!(nums.copied().chain([m.torque_sq_integral, m.duration]).all(f64::is_finite), "{m:?}");
    // Every field, the summary metrics of a blow-up included (an overflow is f64::MAX).
    assert!(m.is_finite(), "{m:?}");
}

/// `ArmMetrics::is_finite` sees one non-finite number in any of the summary metrics, as a
/// driver checking metrics it did not compute needs it to.
#[test]
fn one_non_finite_summary_metric_makes_arm_metrics_not_finite() {
    let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
    cfg.sim.duration = 0.1;
    let good = simulate_arm(&cfg).unwrap().metrics;
    assert!(good.is_finite(), "{good:?}");
    let edits: [fn(&mut ArmMetrics); 6] = [
        |m| m.rms_commanded_torque[5] = f64::NAN,
        |m| m.max_error_ratio[0] = f64::INFINITY,
        |m| m.final_max_error[3] = f64::NAN,
        |m| m.torque_variation[1] = f64::INFINITY,
        |m| m.electrical_energy = f64::NAN,
        |m| m.violation = f64::INFINITY,
    ];
    for (k, edit) in edits.iter().enumerate() {
        let mut m = good.clone();
        edit(&mut m);
        assert!(!m.is_finite(), "edit {k}");
    }
}

/// A joint at its position limit is at its mechanical stop, which the rigid model does not
/// describe: the run ends there, saying when, which joint, its angle and the limit. A start
/// outside the limits is refused.
#[test]
fn a_joint_limit_ends_the_run_with_time_joint_angle_and_limit() {
    use funnelbot_env::arm::ArmReference;
    let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
    // Joint 2 of the PUMA is limited to [−45°, 225°]: a reference down to −0.9 rad crosses it.
    if let ArmReference::Sine { amplitude, offset, .. } = &mut cfg.reference {
        (amplitude[1], offset[1]) = (0.3, -0.6);
    }
    let m = simulate_arm(&cfg).unwrap().metrics;
    let hit = m.joint_limit.expect("the limit must be reached");
    assert_eq!(hit.joint, 2, "{hit:?}");
    assert!((hit.limit - (-45f64).to_radians()).abs() < 1e-15, "{hit:?}");
    assert!(hit.q < hit.limit && hit.limit - hit.q < 0.01, "{hit:?}");
    assert!(!m.completed && hit.t > 0.0 && hit.t < cfg.sim.duration && (m.duration - hit.t).abs() < 1e-12, "{m:?}");
    // The same reference, starting below the limit: refused before any tick.
    if let ArmReference::Sine { offset, .. } = &mut cfg.reference {
        offset[1] = -1.0;
    }
    let e = ArmSim::new(&cfg).err().expect("refused").to_string();
    assert!(e.contains("initial.error[2]") && e.contains("limits"), "{e}");
}

#[test]
fn a_tip_circle_through_the_chain_inverse_kinematics_is_the_2_link_circle() {
    // The paper's circle experiment: the 2-link loop's closed-form IK against the arm loop's
    // task reference (Newton on the chain's kinematics, J̇ q̇ by differences), 25 s.
    agree("paper-exp-circle-smc", &[]);
    agree("paper-exp-circle-fsmc", &[]);
}

#[test]
fn the_tool_point_jacobian_is_the_derivative_of_the_tool_point() {
    use funnelbot_env::chain::{Chain, JointVector};
    use nalgebra::Vector3;
    for name in ["puma560", "scorbot-er4u-5axis", "scorbot-2link"] {
        let chain = Chain::preset(name).unwrap();
        let n = chain.n_joints();
        let tool = Vector3::new(0.01, -0.02, 0.05);
        for k in 0..20 {
            let q = JointVector::from_fn(|i, _| if i < n { (0.37 * (k * 7 + i) as f64).sin() * 1.5 } else { 0.0 });
            let (_, columns) = chain.point_jacobian(&q, &tool);
            for j in 0..n {
                let h = 1e-6;
                let mut qp = q;
                let mut qm = q;
                qp[j] += h;
                qm[j] -= h;
                let fd = (chain.point_jacobian(&qp, &tool).0 - chain.point_jacobian(&qm, &tool).0) / (2.0 * h);
                assert!((fd - columns[j]).norm() < 1e-8, "{name} joint {j}: {fd:?} vs {:?}", columns[j]);
            }
        }
    }
}

fn puma_task(path: &str) -> ArmConfig {
    let head = include_str!("../src/arm/presets/puma560-pcc.toml").split("[reference]").next().unwrap();
    let text = format!(
        "{head}\n[initial]\nerror = [0.05, -0.05, 0.05, -0.05, 0.05, -0.05]\n\n[reference]\nkind = \"task\"\njoints = [1, 2, 3]\naxes = [1, 2, 3]\nposture = [0.0, 0.7, -1.2, 0.0, 0.6, 0.0]\npath = {path}\n"
    );
    ArmConfig::from_toml(&text).unwrap()
}

/// Where the tool of the PUMA's posture is, for paths placed around it.
fn puma_tool() -> [f64; 3] {
    use funnelbot_env::chain::{Chain, JointVector};
    let chain = Chain::preset("puma560").unwrap();
    let q = JointVector::from_row_slice(&[0.0, 0.7, -1.2, 0.0, 0.6, 0.0, 0.0]);
    let p = chain.point_jacobian(&q, &nalgebra::Vector3::zeros()).0;
    [p.x, p.y, p.z]
}

#[test]
fn the_puma_follows_a_tool_circle_and_bad_paths_are_refused_before_the_run() {
    let [x, y, z] = puma_tool();
    let circle = |c: [f64; 3], r: f64| {
        format!("{{ kind = \"circle\", centre = [{}, {}, {}], radius = {r}, omega = 1.0 }}", c[0], c[1], c[2])
    };
    let ok = puma_task(&circle([x - 0.05, y, z], 0.05));
    let m = simulate_arm(&ok).unwrap().metrics;
    assert!(m.completed && m.breach.is_none(), "{m:?}");
    // Out of reach: a circle 3 m away.
    let e = ArmSim::new(&puma_task(&circle([x + 3.0, y, z], 0.05))).err().unwrap().to_string();
    assert!(e.contains("reference.path") && e.contains("reach"), "{e}");
    // Into the shoulder singularity: the tool point onto the base's z axis (x = y = 0), where
    // joint 1 no longer moves it; refused at the knot where the Jacobian gets that close.
    let e = ArmSim::new(&puma_task(&format!(
        "{{ kind = \"line\", start = [{x}, {y}, {z}], end = [0.0, {}, {z}], move_time = 5.0 }}",
        y
    )))
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(e.contains("reference.path") && e.contains("singularity at t = 4."), "a line to the base axis: {e}");
    // Wrong shapes.
    let mut bad = ok.clone();
    if let funnelbot_env::arm::ArmReference::Task(t) = &mut bad.reference {
        t.joints = vec![1, 2];
    }
    let e = ArmSim::new(&bad).err().unwrap().to_string();
    assert!(e.contains("reference.joints") && e.contains("as many as `axes`"), "{e}");
}

/// What a learning agent drives: a residual torque on top of the controllers, the controllers
/// off (the agent's own torque), and the PCC gains scheduled during a run.
#[test]
fn residual_torque_feedback_off_and_gain_scheduling_do_what_they_say() {
    use funnelbot_env::chain::JointVector;
    let cfg = ArmConfig::preset("puma560-pcc").unwrap();
    let run = |f: &dyn Fn(&mut ArmSim, u64) -> bool| {
        let mut sim = ArmSim::new(&cfg).unwrap();
        let mut k = 0;
        while f(&mut sim, k) {
            k += 1;
        }
        sim.finish().metrics
    };
    let plain = run(&|s, _| s.tick());
    // The preset's own gains, set at every tick: the same bits.
    let (c, k) = match &cfg.controller {
        ArmController::Pcc { c, k, .. } => (c.clone(), k.clone()),
        _ => unreachable!(),
    };
    let scheduled = run(&|s, _| {
        s.set_pcc_gains(&c, &k).unwrap();
        s.tick()
    });
    assert_eq!(format!("{plain:?}"), format!("{scheduled:?}"));
    // A zero residual is the plain run.
    assert_eq!(format!("{plain:?}"), format!("{:?}", run(&|s, _| s.tick_with(&JointVector::zeros(), true))));
    // No feedback and no torque: the PUMA falls under its own weight out of the funnel.
    let falling = run(&|s, _| s.tick_with(&JointVector::zeros(), false));
    let b = falling.breach.expect("an unactuated arm must leave the funnel");
    assert!(b.t < 1.0 && (b.joint == 2 || b.joint == 3), "{b:?}");
    // Gains of the wrong length or sign are refused, naming the field.
    let mut sim = ArmSim::new(&cfg).unwrap();
    let e = sim.set_pcc_gains(&[1.0; 5], &k).unwrap_err().to_string();
    assert!(e.contains("controller.c") && e.contains('6'), "{e}");
    let e = sim.set_pcc_gains(&c, &[1.0, 1.0, -1.0, 1.0, 1.0, 1.0]).unwrap_err().to_string();
    assert!(e.contains("controller.k[3]"), "{e}");
    // The measurement and torque accessors after one tick.
    assert!(sim.last_measurement().is_none());
    assert!(sim.tick());
    let (q, dq) = sim.last_measurement().unwrap();
    assert_eq!((q.len(), dq.len()), (6, 6));
    let (tau, cmd) = sim.last_torque();
    assert!(tau.iter().chain(cmd).all(|x| x.is_finite()) && tau.len() == 6);
}

/// Geared arms (N = 100, J_m = 1e-4 kg·m²: a reflected rotor inertia of 1 kg·m² per joint) of
/// any length track inside their funnels under the decentralised PCC.
#[test]
fn arms_of_1_to_7_joints_track_inside_their_funnels_and_8_is_refused() {
    for n in 1..=7 {
        let m = simulate_arm(&planar_arm(n, 100.0, 1e-4)).unwrap().metrics;
        assert!(m.completed && m.breach.is_none(), "n = {n}: {m:?}");
        assert_eq!(m.rms_torque.len(), n);
        assert!(m.min_margin.iter().all(|&x| x > 0.0), "n = {n}: {:?}", m.min_margin);
    }
    let mut eight = planar_arm(7, 100.0, 1e-4);
    let chain = eight.chain.as_mut().unwrap();
    chain.links.push(chain.links[0].clone());
    let e = ArmSim::new(&eight).err().expect("8 joints").to_string();
    assert!(e.contains("links") && e.contains('7'), "{e}");
}

/// The decentralised design's limit: each joint's law scales its command by its own nominal
/// inertia M_ii and treats the coupling M_ij q̈_j as a disturbance. With little gearing (N = 50,
/// J_m = 1e-5: 0.025 kg·m² reflected) M is far from diagonal on a long arm, and the same gains
/// that hold 1 to 3 joints lose the 7-joint arm at 1 kHz: it leaves its funnel.
#[test]
fn without_gearing_the_decentralised_pcc_loses_a_long_arm() {
    for n in 1..=3 {
        let m = simulate_arm(&planar_arm(n, 50.0, 1e-5)).unwrap().metrics;
        assert!(m.completed && m.breach.is_none(), "n = {n}: {m:?}");
    }
    let m = simulate_arm(&planar_arm(7, 50.0, 1e-5)).unwrap().metrics;
    assert!(m.breach.is_some(), "a 7-link arm with N = 50, J_m = 1e-5 must leave its funnel: {m:?}");
}

/// Sources → arm config, the one assembly for the CLI and Python: a preset, texts merged over
/// it, indexed overrides; errors name the text, the key's full path, or the per-joint length.
#[test]
fn arm_configs_from_sources_merge_override_and_name_their_errors() {
    use funnelbot_env::ConfigText;
    let none: [&str; 0] = [];
    let base = ArmConfig::from_sources(Some("puma560-pcc"), &[], &none).unwrap();
    assert_eq!(base, ArmConfig::preset("puma560-pcc").unwrap());
    let over = ConfigText { name: "mine.toml", text: "[sim]\nduration = 2.0\n" };
    let cfg = ArmConfig::from_sources(Some("puma560-pcc"), &[over], &["controller.k[2]=80"]).unwrap();
    assert!((cfg.sim.duration - 2.0).abs() < 1e-12);
    match &cfg.controller {
        ArmController::Pcc { k, .. } => assert_eq!(k, &vec![50.0, 80.0, 50.0, 50.0, 50.0, 50.0]),
        other => panic!("{other:?}"),
    }
    let e = |texts: &[ConfigText<'_>], sets: &[&str]| {
        ArmConfig::from_sources(Some("puma560-pcc"), texts, sets).unwrap_err().to_string()
    };
    let broken = ConfigText { name: "mine.toml", text: "[sim\n" };
    assert!(e(&[broken], &[]).starts_with("mine.toml: "), "{}", e(&[broken], &[]));
    let bogus = e(&[], &["controller.bogus=1"]);
    assert!(bogus.contains("controller.bogus") && bogus.contains("unknown field"), "{bogus}");
    let long = e(&[], &["controller.c=[1, 2]"]);
    assert!(long.contains("controller.c") && long.contains("6 (one per joint"), "{long}");
    let rows = e(&[], &["sim.log_period=1e-3", "sim.duration=1e5"]);
    assert!(rows.contains("sim.log_period") && rows.contains("logged rows"), "{rows}");
}

/// The sensor's reading at t = 0 is the one the first tick uses: reading it changes nothing,
/// reading it twice gives the same numbers, and with a noisy encoder it is not the true state.
#[test]
fn the_initial_measurement_is_the_first_ticks_and_changes_nothing() {
    let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
    cfg.sensor = funnelbot_env::sensor::DEFAULT_ENCODER.with_noise(1e-4);
    cfg.sim.duration = 0.5;
    let plain = simulate_arm(&cfg).unwrap().metrics;
    let mut sim = ArmSim::new(&cfg).unwrap();
    let first = sim.measure_initial();
    assert_eq!(first, sim.measure_initial());
    let true_q = sim.state().0.to_vec();
    assert!((0..6).any(|i| (first.0[i] - true_q[i]).abs() > 1e-12), "a noisy encoder reads differently from the truth");
    while sim.tick() {}
    assert_eq!(format!("{plain:?}"), format!("{:?}", sim.finish().metrics));
}

/// The benchmark's interval map: `ArmSim::open_loop_period` from the run's state is the tick
/// `tick_with(τ, false)` takes, bit for bit (ideal actuators on the PUMA, DC motors with their
/// voltage clamp on the 5-axis Scorbot, both with a disturbance and its noise), and it leaves
/// the run alone.
#[test]
fn the_open_loop_period_is_the_tick_without_feedback_bit_for_bit() {
    use funnelbot_env::chain::JointVector;
    use funnelbot_env::disturbance::Sinusoid;
    for name in ["puma560-pcc", "scorbot-er4u-5axis-pcc"] {
        let mut cfg = ArmConfig::preset(name).unwrap();
        cfg.disturbance.sines = vec![Sinusoid { joint: 2, amplitude: 0.7, omega: 3.0, phase: 0.2 }];
        let n = ArmSim::new(&cfg).unwrap().n_joints();
        // Wide enough that the open-loop motion stays inside (a PCC run stops at a breach).
        cfg.funnel = funnelbot_env::arm::ArmFunnel::Symmetric {
            rho0: vec![50.0; n],
            rho_inf: vec![50.0; n],
            decay: vec![1.0; n],
        };
        cfg.sim.max_velocity = 1e6;
        cfg.disturbance.noise = Some(funnelbot_env::arm::ArmNoise { std: vec![0.05; n], bandwidth_hz: 20.0, tones: 8 });
        let mut sim = ArmSim::new(&cfg).unwrap();
        let mut stage = Vec::new();
        for k in 0..200 {
            let mut tau = JointVector::zeros();
            // Large enough that the 5-axis Scorbot's motors saturate on some ticks.
            (0..n).for_each(|i| tau[i] = 40.0 * ((k * (i + 3)) as f64 * 0.01).sin());
            let (q0, dq0) = sim.state();
            let (q0, dq0) = (JointVector::from_fn(|i, _| q0.get(i).copied().unwrap_or(0.0)), {
                JointVector::from_fn(|i, _| dq0.get(i).copied().unwrap_or(0.0))
            });
            let predicted = sim.open_loop_period(sim.time(), (&q0, &dq0), &tau, &mut stage);
            assert_eq!(sim.state(), (&q0.as_slice()[..n], &dq0.as_slice()[..n]), "{name}: the run is not touched");
            assert!(sim.tick_with(&tau, false), "{name}: tick {k}");
            let (q1, dq1) = sim.state();
            for i in 0..n {
                assert_eq!(predicted.0[i].to_bits(), q1[i].to_bits(), "{name}: q{} at tick {k}", i + 1);
                assert_eq!(predicted.1[i].to_bits(), dq1[i].to_bits(), "{name}: dq{} at tick {k}", i + 1);
            }
        }
        let (limit, b_e) = sim.torque_bounds();
        if sim.has_motors() {
            assert!((0..n).all(|i| limit[i] > 0.0 && limit[i].is_finite() && b_e[i] > 0.0), "{name}: {limit:?}");
        } else {
            assert!((0..n).all(|i| limit[i] == f64::INFINITY && b_e[i] == 0.0), "{name}: {limit:?}");
        }
    }
}

/// A `--set` into a section a preset leaves to its default edits that default: the PUMA preset
/// has no `[actuator]` table (an ideal actuator without limits), and `actuator.torque_limit`
/// used to fail with "missing field kind". A set of the kind still replaces it, and sets
/// elsewhere leave the default as it was.
#[test]
fn a_set_into_a_defaulted_section_edits_its_default() {
    use funnelbot_env::arm::ArmActuator;
    use funnelbot_env::sensor::SensorConfig;
    let none: [funnelbot_env::ConfigText<'_>; 0] = [];
    let limited =
        ArmConfig::from_sources(Some("puma560-pcc"), &none, &["actuator.torque_limit=[9, 9, 9, 9, 9, 9]"]).unwrap();
    assert_eq!(limited.actuator, ArmActuator::Ideal { torque_limit: vec![9.0; 6] });
    let sets = ["sensor.kind=\"encoder\"", "sensor.resolution=1e-4", "sensor.velocity_cutoff_hz=50"];
    let encoder = ArmConfig::from_sources(Some("puma560-pcc"), &none, &sets).unwrap();
    assert_eq!(encoder.sensor, SensorConfig::Encoder { resolution: 1e-4, velocity_cutoff_hz: 50.0, noise_std: 0.0 });
    let motor = [
        "actuator.kind=\"dc_motor\"",
        "actuator.torque_constant=[0.1, 0.1, 0.1, 0.1, 0.1, 0.1]",
        "actuator.back_emf_constant=[0.1, 0.1, 0.1, 0.1, 0.1, 0.1]",
        "actuator.resistance=[1, 1, 1, 1, 1, 1]",
        "actuator.voltage_limit=[40, 40, 40, 40, 40, 40]",
    ];
    let motor = ArmConfig::from_sources(Some("puma560-pcc"), &none, &motor).unwrap();
    assert!(matches!(motor.actuator, ArmActuator::DcMotor { .. }), "{:?}", motor.actuator);
    let other = ArmConfig::from_sources(Some("puma560-pcc"), &none, &["sim.duration=1"]).unwrap();
    let mut preset = ArmConfig::preset("puma560-pcc").unwrap();
    preset.sim.duration = 1.0;
    assert_eq!(other, preset);
}

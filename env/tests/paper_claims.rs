//! The paper's claims as integration tests on the presets (continuous time, §4.1, Fig. 2), and
//! the §4.2 1 kHz PCC preset reported cleanly. Where a claim did not hold here it would be
//! reported in experiments/CLAIMS.md, not bent to hold.

use funnelbot_env::{Config, Metrics, simulate};

fn run(preset: &str) -> Metrics {
    let cfg = Config::preset(preset).and_then(|c| c.edit(|c| c.sim.log_period = 0.0)).expect("preset");
    simulate(&cfg).expect("rollout").metrics
}

/// §4.1: "PCC errors stay inside the funnel" for k = 5 and k = 10 over the whole run.
#[test]
fn pcc_k5_and_k10_never_breach() {
    for preset in ["paper-sim-pcc-k5", "paper-sim-pcc-k10"] {
        let m = run(preset);
        assert!(m.breach.is_none(), "{preset}: {:?}", m.breach);
        assert!(m.completed, "{preset} stopped at {}", m.duration);
        assert!(m.max_error_ratio.iter().all(|r| *r < 1.0), "{preset}: {:?}", m.max_error_ratio);
    }
}

/// §4.1 / Fig. 2(c)-(f): SMC and FSMC errors leave the funnel at k = 5.
#[test]
fn smc_and_fsmc_k5_leave_the_funnel() {
    for preset in ["paper-sim-smc-k5", "paper-sim-fsmc-k5"] {
        let m = run(preset);
        let b = m.breach.unwrap_or_else(|| panic!("{preset} did not breach: {:?}", m.max_error_ratio));
        assert!(b.t > 0.0 && b.t < 10.0 && (b.joint == 1 || b.joint == 2), "{preset}: {b:?}");
        // They keep running after the first breach (the paper's figures show the errors outside).
        assert!(m.completed, "{preset} stopped at {}", m.duration);
        assert!(m.max_error_ratio.iter().any(|r| *r > 1.0));
    }
}

/// §4.1 / Fig. 2(g)-(h): at k = 5 PCC needs less torque (RMS over the run) than SMC and FSMC,
/// on each joint and in norm.
#[test]
fn pcc_k5_uses_less_rms_torque_than_smc_and_fsmc() {
    let pcc = run("paper-sim-pcc-k5");
    for other in ["paper-sim-smc-k5", "paper-sim-fsmc-k5"] {
        let m = run(other);
        for j in 0..2 {
            assert!(
                pcc.rms_torque[j] < m.rms_torque[j],
                "joint {}: pcc {} vs {other} {}",
                j + 1,
                pcc.rms_torque[j],
                m.rms_torque[j]
            );
        }
        assert!(pcc.rms_norm() < m.rms_norm());
    }
}

/// §4.2 at 1 kHz with the DC motor: whatever happens is reported cleanly — finite metrics,
/// and a breach record with time and joint if it breaches.
#[test]
fn sampled_pcc_experiment_reports_cleanly() {
    for preset in ["paper-exp-sine-pcc", "paper-exp-asym-pcc", "paper-exp-circle-pcc"] {
        let m = run(preset);
        assert!(all_finite(&m), "{preset}: {m:?}");
        if let Some(b) = m.breach {
            assert!(b.t >= 0.0 && b.t <= 25.0 && (b.joint == 1 || b.joint == 2));
            assert!(b.error.abs() >= b.bound * 0.999, "{b:?}");
        } else {
            assert!(m.completed);
        }
        assert!(m.divergence.is_none(), "{preset}: {:?}", m.divergence);
        // The voltage limit bounds the applied torque: stall torque k_τ V_max plus back-EMF.
        assert!(m.peak_torque.iter().all(|t| *t < 40.0), "{preset}: {:?}", m.peak_torque);
    }
}

fn all_finite(m: &Metrics) -> bool {
    let arrays = [
        m.rms_torque,
        m.peak_torque,
        m.rms_commanded_torque,
        m.saturated_fraction,
        m.max_error_ratio,
        m.min_margin,
        m.tracking_rmse,
        m.final_max_error,
        m.torque_variation,
    ];
    let scalars = [m.duration, m.torque_sq_integral, m.electrical_energy, m.violation];
    arrays.iter().flatten().chain(scalars.iter()).all(|x| x.is_finite())
        && m.breach.is_none_or(|b| b.t.is_finite() && b.error.is_finite() && b.bound.is_finite())
}

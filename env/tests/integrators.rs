//! The two time semantics agree with each other and with themselves as their resolution
//! increases, on a non-stiff case (§4.1 PCC with a wide funnel, ideal actuator).

use funnelbot_env::{Config, Layers, Mode, Resolved, simulate};

/// A non-stiff closed loop: c/ρ∞ = 5 / 0.2.
fn base() -> Layers {
    let mut l = Layers::preset("paper-sim-pcc-k5").unwrap();
    l.set("funnel.rho_inf=[0.2, 0.2]").unwrap();
    l.set("funnel.rho0=[0.5, 0.5]").unwrap();
    l.set("sim.duration=2.0").unwrap();
    l.set("sim.log_period=0.1").unwrap();
    l
}

fn final_state(cfg: &Config) -> [f64; 4] {
    let tr = simulate(&Resolved::new(cfg.clone()).unwrap()).unwrap().trajectory.unwrap();
    let k = tr.len() - 1;
    assert!((tr.t[k] - 2.0).abs() < 1e-9, "ended at {}", tr.t[k]);
    [tr.q[0][k], tr.q[1][k], tr.dq[0][k], tr.dq[1][k]]
}

fn dist(a: [f64; 4], b: [f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// Continuous DP5(4): the result converges as rtol tightens (differences shrink).
#[test]
fn adaptive_integrator_converges_with_tolerance() {
    let at = |rtol: f64| {
        let mut cfg = base().build().unwrap().into_inner();
        cfg.sim.rtol = rtol;
        cfg.sim.atol = rtol * 1e-2;
        final_state(&cfg)
    };
    let (a, b, c, d) = (at(1e-5), at(1e-7), at(1e-9), at(1e-11));
    let (d1, d2, d3) = (dist(a, d), dist(b, d), dist(c, d));
    assert!(d1 > d2 && d2 > d3, "{d1:e} {d2:e} {d3:e}");
    assert!(d3 < 1e-8, "{d3:e}");
}

/// Sampled → continuous as T_s → 0: the controller-held input and the Euler step of the
/// adaptive laws are first order in T_s, so the gap shrinks about tenfold per decade.
#[test]
fn sampled_converges_to_continuous_as_period_shrinks() {
    let mut cont = base().build().unwrap().into_inner();
    cont.sim.rtol = 1e-11;
    cont.sim.atol = 1e-13;
    let reference = final_state(&cont);
    let gap = |ts: f64| {
        let mut cfg = base().build().unwrap().into_inner();
        cfg.sim.mode = Mode::Sampled;
        cfg.sim.sample_period = ts;
        dist(final_state(&cfg), reference)
    };
    let (g1, g2, g3) = (gap(1e-3), gap(1e-4), gap(1e-5));
    assert!(g1 > 5.0 * g2 && g2 > 5.0 * g3, "{g1:e} {g2:e} {g3:e}");
    assert!(g3 < 1e-4, "{g3:e}");
}

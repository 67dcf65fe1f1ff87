//! Control laws and adaptive laws against values computed by hand (an independent Python
//! evaluation of the formulas in `docs/model.md` §PCC-§FSMC, pasted as literals), at fixed states.
//! One RBF unit at the origin with unit widths, so Φ = exp(−(q² + q̇²)/2).

use funnelbot_env::controller::{Adaptation, JointController, JointSignals, Law, SdotVariant};
use funnelbot_env::funnel::{Envelope, Funnel};
use funnelbot_env::rbf::RbfLayout;

const TOL: f64 = 1e-12;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL * (1.0 + b.abs())
}

fn joint(law: Law) -> JointController {
    let layout = RbfLayout::Points { centres: vec![[0.0, 0.0]], widths: vec![[1.0, 1.0]] };
    let a = Adaptation { gamma: 1.0, eta: 0.001, eta_sigma: 0.2, eta_sigma_prime: 0.1, varsigma: 0.01 };
    JointController::new(law, 0.2, a, &layout)
}

fn signals(q: f64, dq: f64) -> JointSignals {
    JointSignals { t: 0.5, q, dq, qd: 0.01, dqd: 0.1, ddqd: -0.5 }
}

fn symmetric() -> Funnel {
    Funnel::Symmetric { envelope: Envelope { rho0: 0.25, rho_inf: 0.01, decay: 1.0 } }
}

/// Evaluate with Ŵ = [0.7], σ̂ = 0.3; returns (u, r, Ŵ̇, σ̂̇).
fn eval(law: Law, q: f64, dq: f64) -> (f64, f64, f64, f64) {
    let mut c = joint(law);
    let mut dw = [0.0];
    let o = c.evaluate(&signals(q, dq), &[0.7], 0.3, &mut dw).expect("inside the funnel");
    (o.u, o.r, dw[0], o.dsigma)
}

/// PCC (7), (18), (22): u = M_n[−f̂ − k r + q̈_d − Θ − Λ − σ̂ r/(|r|+ς)] with c = 5, k = 10 (kept
/// separate), both ṡ variants; and the adaptive laws (23)-(24) driven by r.
#[test]
fn pcc_matches_hand_computation() {
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Paper, funnel: symmetric() }, 0.03, 0.2);
    assert!(close(u, -2.9766134765443546), "u = {u} (Paper, q = 0.03, dq = 0.2)");
    assert!(close(r, 0.8376406919121141), "r = {r}");
    assert!(close(dw, 0.8199849036065717), "dW = {dw}");
    assert!(close(ds, 0.15955173328553549), "dsigma = {ds}");
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Exact, funnel: symmetric() }, 0.03, 0.2);
    assert!(close(u, -2.9766134765443546), "u = {u} (Exact, q = 0.03, dq = 0.2)");
    assert!(close(r, 0.8376406919121141), "r = {r}");
    assert!(close(dw, 0.8199849036065717), "dW = {dw}");
    assert!(close(ds, 0.15955173328553549), "dsigma = {ds}");
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Paper, funnel: symmetric() }, 0.03, 0.05);
    assert!(close(u, -1.5181849917039762), "u = {u} (Paper, q = 0.03, dq = 0.05)");
    assert!(close(r, 0.6876406919121141), "r = {r}");
    assert!(close(dw, 0.6857726958138394), "dW = {dw}");
    assert!(close(ds, 0.1295568064349488), "dsigma = {ds}");
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Exact, funnel: symmetric() }, 0.03, 0.05);
    assert!(close(u, -1.4093622336310598), "u = {u} (Exact, q = 0.03, dq = 0.05)");
    assert!(close(r, 0.6876406919121141), "r = {r}");
    assert!(close(dw, 0.6857726958138394), "dW = {dw}");
    assert!(close(ds, 0.1295568064349488), "dsigma = {ds}");
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Paper, funnel: symmetric() }, -0.01, 0.05);
    assert!(close(u, 1.97635318636403), "u = {u} (Paper, q = -0.01, dq = 0.05)");
    assert!(close(r, -0.7876406919121144), "r = {r}");
    assert!(close(dw, -0.7873174242806993), "dW = {dw}");
    assert!(close(ds, 0.14955321232887872), "dsigma = {ds}");
    let (u, r, dw, ds) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Exact, funnel: symmetric() }, -0.01, 0.05);
    assert!(close(u, 1.97635318636403), "u = {u} (Exact, q = -0.01, dq = 0.05)");
    assert!(close(r, -0.7876406919121144), "r = {r}");
    assert!(close(dw, -0.7873174242806993), "dW = {dw}");
    assert!(close(ds, 0.14955321232887872), "dsigma = {ds}");
}

/// With e > 0 and ė < 0 the paper's |ė| and the exact sgn(e) ė differ, and so does u.
#[test]
fn sdot_variants_differ_when_error_and_rate_disagree() {
    let (up, ..) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Paper, funnel: symmetric() }, 0.03, 0.05);
    let (ue, ..) = eval(Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Exact, funnel: symmetric() }, 0.03, 0.05);
    assert!((up - ue).abs() > 1e-3, "paper {up} vs exact {ue}");
    assert!(close(up, -1.5181849917039762) && close(ue, -1.4093622336310598));
}

/// Asymmetric PCC (13), (27)-(31): F_a = F_p for e ≥ 0 and F_n for e < 0; the branch switches at
/// e = 0 (checked on both sides of it) and r is continuous there.
#[test]
fn asymmetric_pcc_switches_branch_at_zero_error() {
    let funnel = Funnel::Asymmetric {
        upper: Envelope { rho0: 0.05, rho_inf: 0.0025, decay: 1.0 },
        lower: Envelope { rho0: 0.2, rho_inf: 0.01, decay: 1.0 },
    };
    let law = Law::Pcc { c: 5.0, k: 10.0, sdot: SdotVariant::Paper, funnel };
    let (u, r, ..) = eval(law.clone(), 0.03, 0.2);
    assert!(close(u, -47.16087499586645) && close(r, 8.94157167660223), "q = 0.03: u = {u}, r = {r}");
    let (u, r, ..) = eval(law.clone(), -0.01, 0.2);
    assert!(close(u, 0.9609577241201255) && close(r, -0.8502015940277934), "q = -0.01: u = {u}, r = {r}");
    let (u, r, ..) = eval(law.clone(), 0.010000000001, 0.2);
    assert!(close(u, -3.685613134222225) && close(r, 0.10000000015969235), "q = 0.010000000001: u = {u}, r = {r}");
    let (u, r, ..) = eval(law.clone(), 0.009999999999, 0.2);
    assert!(close(u, -1.2902280890181235) && close(r, 0.09999999996007693), "q = 0.009999999999: u = {u}, r = {r}");
    // Just above the upper bound F_p(0.5) = 0.03131020633635009 PCC is undefined; the same
    // |e| on the lower side is still inside F_n.
    let fp = 0.03131020633635009;
    let mut c = joint(law);
    let err = c.evaluate(&signals(0.01 + fp * 1.0001, 0.2), &[0.7], 0.3, &mut [0.0]).unwrap_err();
    assert!(close(err.bound, fp));
    assert!(c.evaluate(&signals(0.01 - fp * 1.0001, 0.2), &[0.7], 0.3, &mut [0.0]).is_ok());
}

/// SMC (43)-(44) with the −c ė term: u = M_n[−f̂ − k r − c ė + q̈_d − σ̂ r/(|r|+ς) − γ_s sat(r/φ)].
#[test]
fn smc_matches_hand_computation() {
    let (u, r, dw, ds) = eval(Law::Smc { c: 5.0, k: 10.0, switching_gain: 0.5, boundary_layer: 0.01 }, 0.03, 0.2);
    assert!(close(u, -0.8943089327816168), "u = {u}");
    assert!(close(r, 0.19999999999999998), "r = {r}");
    assert!(close(dw, 0.19525153662679953) && close(ds, 0.03209523809523809), "dW = {dw}, dsigma = {ds}");
}

/// FSMC (45)-(48): s = e + β sig(ė)^γ, u = M_n[q̈_d − f̂ − sig(ė)^{2−γ}/(βγ) − σ̂ s/(|s|+ς)] − k1 s − k2 sig(s)^ζ.
#[test]
fn fsmc_matches_hand_computation() {
    let law = Law::Fsmc { beta: 1.0, gamma: 5.0 / 3.0, zeta: 0.5, k1: 10.0, k2: 1.0 };
    let (u, s, dw, ds) = eval(law.clone(), 0.03, 0.2);
    assert!(close(u, -0.9604924528647468) && close(s, 0.04154434690031883), "q = 0.03, dq = 0.2: u = {u}, s = {s}");
    assert!(close(dw, 0.04000339306637146) && close(ds, 0.000696884772686314), "dW = {dw}, dsigma = {ds}");
    let (u, s, dw, ds) = eval(law.clone(), 0.03, 0.05);
    assert!(close(u, -0.4767988351937849) && close(s, 0.01321395595851273), "q = 0.03, dq = 0.05: u = {u}, s = {s}");
    assert!(close(dw, 0.01249151131673419) && close(ds, -0.0044956581085484155), "dW = {dw}, dsigma = {ds}");
    let (u, s, dw, ds) = eval(law.clone(), -0.02, 0.1);
    assert!(close(u, 0.2789311912334804) && close(s, -0.03), "q = -0.02, dq = 0.1: u = {u}, s = {s}");
    assert!(close(dw, -0.030544404897873002) && close(ds, -0.0015), "dW = {dw}, dsigma = {ds}");
}

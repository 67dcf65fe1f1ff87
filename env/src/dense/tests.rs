//! The dense-time margin against the math: the cubic's minimum against a brute-force scan, the
//! bound against functions with a known fourth derivative, the kink constant, and the bound on
//! the simulated arm against a fine integration of the same interval (the calibration of κ).

use std::f64::consts::PI;

use nalgebra::Vector2;
use proptest::array::{uniform2, uniform4};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::actuator::Actuator;
use crate::config::Config;
use crate::disturbance::Disturbance;
use crate::plant::Plant;
use crate::sim::Interval;

/// The cubic through (d0, s0) and (d1, s1), by its Hermite basis.
fn hermite(d0: f64, s0: f64, d1: f64, s1: f64, x: f64) -> f64 {
    let (x2, x3) = (x * x, x * x * x);
    d0 * (2.0 * x3 - 3.0 * x2 + 1.0) + s0 * (x3 - 2.0 * x2 + x) + d1 * (3.0 * x2 - 2.0 * x3) + s1 * (x3 - x2)
}

proptest! {
    /// The exact minimum is at most every point of the cubic, and within rounding of the
    /// lowest of 20 001 points.
    #[test]
    fn cubic_minimum_is_the_minimum(d0 in -2.0..2.0f64, s0 in -8.0..8.0f64, d1 in -2.0..2.0f64, s1 in -8.0..8.0f64) {
        let low = cubic_hermite_min(d0, s0, d1, s1);
        let scan = (0..=20_000).map(|k| hermite(d0, s0, d1, s1, k as f64 / 20_000.0)).fold(f64::INFINITY, f64::min);
        let scale = 1.0 + d0.abs() + d1.abs() + s0.abs() + s1.abs();
        prop_assert!(low <= scan + 1e-13 * scale, "min {low} above the scan's {scan}");
        // The scan's spacing misses the minimum by at most |p''| Δx²/8.
        prop_assert!(low >= scan - 1e-8 * scale, "min {low} far below the scan's {scan}");
    }
}

proptest! {
    /// The quick bound a substep keeps when it is above the floor is never above the exact one:
    /// so a substep it decides changes nothing the exact bound would have changed (both above the
    /// floor), and the metrics are the exact bound's.
    #[test]
    fn the_quick_bound_is_below_the_exact_one(
        e in uniform4(-0.01..0.01f64), de in uniform2(-5.0..5.0f64),
        f in uniform4(0.001..0.02f64), df in uniform4(-0.05..0.0f64),
        h in 1e-5..2e-3f64, slack in 0.0..1e-5f64,
    ) {
        let a = Node { e: e[0], de: de[0], upper: (f[0].max(f[2]), df[0]), lower: (f[1].max(f[3]), df[1]) };
        let b = Node { e: e[1], de: de[1], upper: (f[0].min(f[2]), df[2]), lower: (f[1].min(f[3]), df[3]) };
        let exact = interval_margin(&a, &b, h, slack).unwrap().margin;
        let quick = quick_margin(&a, &b, h, slack);
        prop_assert!(quick <= exact, "quick {quick} above exact {exact}");
    }
}

/// A symmetric funnel's node from e, ė and (F, Ḟ).
fn node(e: f64, de: f64, f: (f64, f64)) -> Node {
    Node { e, de, upper: f, lower: f }
}

/// For errors with a known sup|e⁗| (quartics, sines) and an exponential funnel, the bound with
/// that M4 and κ = 1 is never above the true minimum margin, and below it by no more than twice
/// the remainder and the funnel's change over the interval account for.
#[test]
fn never_above_the_true_margin_of_known_functions() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut worst_gap = 0.0_f64;
    for case in 0..4000 {
        let period = [0.5e-3, 1e-3, 2e-3][case % 3];
        let t0 = rng.random_range(0.0..5.0);
        // e(t) = A sin(ω t + φ) + c t⁴ (relative to t0) + b.
        let (a, w, phi) = (rng.random_range(0.0..0.01), rng.random_range(0.0..500.0), rng.random_range(0.0..6.3));
        let c = rng.random_range(-1e6..1e6);
        let b = rng.random_range(-0.002..0.002);
        let e = |s: f64| a * (w * (t0 + s) + phi).sin() + c * s.powi(4) + b;
        let de = |s: f64| a * w * (w * (t0 + s) + phi).cos() + 4.0 * c * s.powi(3);
        let m4 = a * w.powi(4) + 24.0 * c.abs();
        let (rho_inf, decay) = (rng.random_range(0.001..0.02), rng.random_range(0.0..5.0));
        let rho0 = rho_inf * rng.random_range(1.0..20.0);
        let f = |s: f64| {
            let x = (rho0 - rho_inf) * (-decay * (t0 + s)).exp();
            (x + rho_inf, -decay * x)
        };
        let (na, nb) = (node(e(0.0), de(0.0), f(0.0)), node(e(period), de(period), f(period)));
        let slack = period.powi(4) * m4 / 384.0;
        let bound = interval_margin(&na, &nb, period, slack).unwrap().margin;
        let n = 4000;
        let truth = (0..=n)
            .map(|k| {
                let s = period * k as f64 / n as f64;
                1.0 - e(s).abs() / f(s).0
            })
            .fold(f64::INFINITY, f64::min);
        // Between the scan's points |e| moves by at most sup|ė| Δs / 2.
        let spacing = (a * w + 4.0 * c.abs() * period.powi(3)) * period / n as f64 / f(period).0;
        assert!(bound <= truth + 1e-12, "case {case}: bound {bound} above the true {truth}");
        let (fa, fb) = (f(0.0).0, f(period).0);
        let allowed = 2.0 * slack / fb + truth.abs() * (fa - fb) / fb + spacing + 1e-12;
        assert!(truth - bound <= allowed, "case {case}: bound {bound} below the true {truth} by more than {allowed}");
        worst_gap = worst_gap.max(truth - bound);
    }
    eprintln!("worst gap {worst_gap:.3e}");
}

/// The kink term: the cubic Hermite interpolant of (t − c)³₊/6 on [0, 1] misses it by at most
/// 1/192 for every c, and by that much at c = t = 1/2.
#[test]
fn the_kink_constant_is_the_largest_hermite_error() {
    let f = |t: f64, c: f64| (t - c).max(0.0).powi(3) / 6.0;
    let df = |t: f64, c: f64| (t - c).max(0.0).powi(2) / 2.0;
    let mut largest = 0.0_f64;
    for i in 0..=200 {
        let c = i as f64 / 200.0;
        for k in 0..=200 {
            let t = k as f64 / 200.0;
            let p = hermite(f(0.0, c), df(0.0, c), f(1.0, c), df(1.0, c), t);
            largest = largest.max((f(t, c) - p).abs());
        }
    }
    assert!(largest <= 1.0 / 192.0 + 1e-15, "{largest}");
    assert!(largest >= 1.0 / 192.0 - 1e-12, "{largest}");
}

/// One draw of an interval of the simulated arm: a plant of a preset (ideal actuator or DC
/// motor), a state, a held input, a disturbance.
struct Draw {
    /// Both velocities start in the stick zone |q̇| < 3ε of the smooth Coulomb term.
    stick: bool,
    plant: Plant,
    actuator: Actuator,
    disturbance: Disturbance,
    input: [f64; 2],
    q: Vector2<f64>,
    dq: Vector2<f64>,
    t0: f64,
    period: f64,
    substeps: usize,
}

fn draw(rng: &mut ChaCha8Rng) -> Draw {
    let motor = rng.random_bool(0.5);
    let preset = if motor { "paper-exp-sine-pcc" } else { "paper-sim-pcc-k5" };
    let eps = [0.01, 0.1][rng.random_range(0..2)];
    let coulomb = if rng.random_bool(0.7) { rng.random_range(0.1..2.0) } else { 0.0 };
    let (period, substeps) = ([0.5e-3, 1e-3, 2e-3][rng.random_range(0..3)], [1, 2, 4][rng.random_range(0..3)]);
    let payload = rng.random_range(0.0..1.0);
    // Resolved as the sims resolve it: at least as many substeps as RK4 needs to be stable.
    let cfg = Config::preset(preset)
        .unwrap()
        .edit(|c| {
            c.plant.coulomb_smoothing = eps;
            c.plant.coulomb_friction = [coulomb; 2];
            c.plant.payload = payload;
            c.sim.sample_period = period;
            c.sim.substeps = substeps;
            c.sim.log_period = 0.0;
        })
        .unwrap();
    let input = if motor {
        [rng.random_range(-12.0..12.0), rng.random_range(-12.0..12.0)]
    } else {
        [rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0)]
    };
    let stick = rng.random_bool(0.3);
    let v = |rng: &mut ChaCha8Rng| {
        if stick { rng.random_range(-3.0 * eps..3.0 * eps) } else { rng.random_range(-5.0..5.0) }
    };
    Draw {
        stick,
        plant: Plant::actual(&cfg.plant),
        actuator: Actuator::new(&cfg.actuator, cfg.plant.gear_ratio),
        disturbance: Disturbance::new(&cfg.disturbance, 1),
        input,
        q: Vector2::new(rng.random_range(-PI..PI), rng.random_range(-PI..PI)),
        dq: Vector2::new(v(rng), v(rng)),
        t0: rng.random_range(0.0..10.0),
        period,
        substeps: cfg.sim.substeps,
    }
}

/// One interval of a draw through the sims' own [`Interval::advance`] with `n` substeps: (q, q̇,
/// q̈) at its n + 1 nodes, and every substep's RK4 stages.
#[allow(clippy::type_complexity)]
fn integrate(d: &Draw, n: usize) -> (Vec<(Vector2<f64>, Vector2<f64>, Vector2<f64>)>, Vec<[Vector2<f64>; 4]>) {
    let interval = Interval { plant: &d.plant, disturbance: &d.disturbance, period: d.period, substeps: n };
    let mut nodes = Vec::with_capacity(n + 1);
    let mut stages = Vec::with_capacity(n);
    let mut grid = Vec::new();
    let torque = |v: Vector2<f64>| d.actuator.torque(d.input, v);
    let (q, dq) = interval.advance(d.t0, (d.q, d.dq), torque, &mut grid, |sub| {
        if sub.index == 0 {
            nodes.push((d.q, d.dq, sub.stages[0]));
        }
        stages.push(sub.stages);
        // q̈ at the end: the next substep's first stage (filled in below for the last).
        nodes.push((sub.q, sub.dq, Vector2::zeros()));
        if sub.index > 0 {
            let k = nodes.len() - 2;
            nodes[k].2 = sub.stages[0];
        }
    });
    let end = d.disturbance.eval(d.t0 + d.period);
    let tau = d.actuator.torque(d.input, dq);
    let last = nodes.len() - 1;
    nodes[last].2 = d.plant.acceleration(q, dq, Vector2::new(tau[0] - end[0], tau[1] - end[1]));
    (nodes, stages)
}

/// The bound on the simulated arm, through the sims' own integrator and substeps, against the
/// same interval integrated 1024 times finer: never above the true margin of the trajectory
/// through the simulation's nodes, on 1500 random intervals (the stick zone of the smooth Coulomb
/// friction in 30 % of them). This calibrates κ: with κ = 0 it fails on this seed's draws (the test
/// checks that it does), with κ = 1 it held on 6000 (seeds 11 to 14), and [`KAPPA`] = 8. Reported beside it: how far the stage
/// estimate of |q⁗| is from the fine run's (an estimate, not a bound), and RK4's own error at a
/// tick against the fine run, which the sampled margin shares (docs/model.md).
#[test]
fn never_above_the_true_margin_of_the_simulated_arm() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (mut worst_excess, mut worst_ratio, mut worst_node_error) = (f64::NEG_INFINITY, [0.0_f64; 2], [0.0_f64; 2]);
    let fine_steps = 1024;
    let mut misses_without_plant = 0;
    for case in 0..1500 {
        let d = draw(&mut rng);
        let (coarse, stages) = integrate(&d, d.substeps);
        let (fine, _) = integrate(&d, d.substeps * fine_steps);
        let hf = d.period / (d.substeps * fine_steps) as f64;
        let h = d.period / d.substeps as f64;
        for i in 0..2 {
            // The error against a constant reference at the interval's mean angle, so that e
            // moves across the funnel; a funnel about as wide as e's excursion.
            let q_mean = fine.iter().map(|n| n.0[i]).sum::<f64>() / fine.len() as f64;
            let offset = q_mean + rng.random_range(-0.3..0.3) * (fine[0].0[i] - q_mean).abs();
            let excursion = fine.iter().map(|n| (n.0[i] - offset).abs()).fold(0.0, f64::max);
            let rho_inf = (excursion * rng.random_range(0.9..1.1)).max(1e-9);
            let (rho0, decay) = (rho_inf * rng.random_range(1.0..3.0), rng.random_range(0.0..2.0));
            let f = |s: f64| {
                let x = (rho0 - rho_inf) * (-decay * (d.t0 + s)).exp();
                (x + rho_inf, -decay * x)
            };
            // The sims' sequence: the tick, then each substep's stages and end node.
            let end = coarse.len() - 1;
            let at = |k: usize| node(coarse[k].0[i] - offset, coarse[k].1[i], f(k as f64 * h));
            // `plant = false`: the same without the plant's term (zero stages), which must fail
            // somewhere for the test to mean anything.
            let dense = |plant: bool| {
                let mut pending = Pending::default();
                pending.close(at(0), d.t0, h, 0.0, f64::INFINITY);
                for (k, st) in stages.iter().enumerate() {
                    pending.stages(if plant { st.map(|a| a[i]) } else { [0.0; 4] });
                    if k + 1 < stages.len() {
                        pending.substep(at(k + 1), d.t0 + (k + 1) as f64 * h, h, 0.0, f64::INFINITY);
                    }
                }
                pending.close(at(end), d.t0 + d.period, h, 0.0, f64::INFINITY).unwrap().margin
            };
            let (bound, without_plant) = (dense(true), dense(false));
            let mismatch = stages.iter().map(|st| stage_mismatch(st.map(|a| a[i]))).fold(0.0, f64::max);
            // The true minimum: between two fine nodes (hf ≤ 2e-6 s) e is its cubic Hermite
            // interpolant to hf⁴ sup|e⁗|/384 < 1e-15 rad, so the minimum of (F − σe)/F is found
            // at the interpolant's critical points, with F exact there.
            //
            // The exact flow from the tick's state passes the substeps' ends where RK4 does not,
            // by RK4's own error δ (reported below; the sampled margin at a tick shares it). The
            // bound is about the trajectory *through the simulation's nodes*, so the truth is the
            // fine run carried onto every coarse node by the smooth Hermite blend of the δ at the
            // substep's two ends (δ = 0 at the tick the interval starts from).
            let delta = |k: usize| {
                let f = &fine[k * fine_steps];
                (coarse[k].0[i] - f.0[i], coarse[k].1[i] - f.1[i])
            };
            let corrected = |k: usize| {
                let sub = (k / fine_steps).min(stages.len() - 1);
                let th = (k - sub * fine_steps) as f64 / fine_steps as f64;
                let ((qa, va), (qb, vb)) = (delta(sub), delta(sub + 1));
                let (h00, h10, h01, h11) = (
                    2.0 * th.powi(3) - 3.0 * th * th + 1.0,
                    th.powi(3) - 2.0 * th * th + th,
                    3.0 * th * th - 2.0 * th.powi(3),
                    th.powi(3) - th * th,
                );
                let (d00, d10, d01, d11) = (
                    6.0 * th * th - 6.0 * th,
                    3.0 * th * th - 4.0 * th + 1.0,
                    6.0 * th - 6.0 * th * th,
                    3.0 * th * th - 2.0 * th,
                );
                let e = fine[k].0[i] - offset + qa * h00 + h * va * h10 + qb * h01 + h * vb * h11;
                let de = fine[k].1[i] + (qa * d00 + qb * d01) / h + va * d10 + vb * d11;
                (e, de)
            };
            let mut truth = f64::INFINITY;
            let mut q4 = 0.0_f64;
            for k in 0..fine.len() - 1 {
                let a = &fine[k];
                let (sa, sb) = (k as f64 * hf, (k + 1) as f64 * hf);
                let ((e0, de0), (e1, de1)) = (corrected(k), corrected(k + 1));
                let (s0, s1) = (de0 * hf, de1 * hf);
                let (fa, fb) = (f(sa), f(sb));
                for sigma in [1.0, -1.0] {
                    let d = |e: f64, fv: f64| fv - sigma * e;
                    let (d0, d1) = (d(e0, fa.0), d(e1, fb.0));
                    let (ds0, ds1) = (fa.1 * hf - sigma * s0, fb.1 * hf - sigma * s1);
                    // p_D'(θ) = 0.
                    let c2 = 3.0 * (d1 - d0) - 2.0 * ds0 - ds1;
                    let c3 = 2.0 * (d0 - d1) + ds0 + ds1;
                    let (qa, qb, qc) = (3.0 * c3, 2.0 * c2, ds0);
                    let disc = qb * qb - 4.0 * qa * qc;
                    let mut candidates = vec![0.0, 1.0];
                    if disc >= 0.0 {
                        candidates.extend([(-qb + disc.sqrt()) / (2.0 * qa), (-qb - disc.sqrt()) / (2.0 * qa)]);
                    }
                    for th in candidates.into_iter().filter(|th| (0.0..=1.0).contains(th)) {
                        let e = hermite(e0, s0, e1, s1, th);
                        let fv = f(sa + th * hf).0;
                        truth = truth.min((fv - sigma * e) / fv);
                    }
                }
                // q⁗ by second differences of q̈ 64 fine steps apart (closer, rounding shows).
                if k >= 64 && k + 64 < fine.len() {
                    let second = fine[k + 64].2[i] - 2.0 * a.2[i] + fine[k - 64].2[i];
                    q4 = q4.max(second.abs() / (64.0 * 64.0 * hf * hf));
                }
            }
            let (dq_end, dv_end) = delta(end);
            let node_error = dq_end.abs().max(d.period * dv_end.abs());
            let kind = usize::from(d.stick);
            worst_node_error[kind] = worst_node_error[kind].max(node_error);
            assert!(
                bound <= truth,
                "case {case} joint {i}: dense bound {bound} above the true margin {truth} (q̇ = {:?}, T = {}, {} substeps)",
                d.dq,
                d.period,
                d.substeps
            );
            worst_excess = worst_excess.max(bound - truth);
            misses_without_plant += usize::from(without_plant > truth);
            let estimate = 4.0 * mismatch / (h * h);
            if estimate > 0.0 {
                let k = usize::from(d.stick);
                worst_ratio[k] = worst_ratio[k].max(q4 / estimate);
            }
        }
    }
    eprintln!(
        "worst bound − truth {worst_excess:.3e}; worst sup|q⁗| / estimate {:.3} (moving), {:.3} (stick zone); \
         worst RK4 error at a tick {:.3e} rad (moving), {:.3e} rad (stick zone)",
        worst_ratio[0], worst_ratio[1], worst_node_error[0], worst_node_error[1]
    );
    assert!(misses_without_plant > 0, "without the plant's term the bound holds too: these draws test nothing of κ");
}

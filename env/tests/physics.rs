//! Property tests of the physics against the math of `docs/model.md`: the plant identities of
//! eq. (1), the funnels (8)-(13), the references and kinematics (53), the RBF layer (14)-(15) and
//! the Dormand–Prince integrator behind the continuous rollouts.
//!
//! Why one file: one fixture set (the plant presets, the tolerances and their reasons) serves
//! every identity; the checks are independent and each reads alone.
//!
//! Every tolerance is written next to its check, with the reason for its size. Finite
//! differences are central, so their truncation error is O(h²); the step sizes are chosen so
//! that truncation and round-off are both well below the tolerance.

use funnelbot_env::actuator::ActuatorConfig;
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::disturbance::DisturbanceConfig;
use funnelbot_env::funnel::{Envelope, Funnel, FunnelConfig};
use funnelbot_env::ode::Dopri5;
use funnelbot_env::plant::{Plant, PlantConfig, Trig};
use funnelbot_env::rbf::{Rbf, RbfLayout};
use funnelbot_env::reference::{Elbow, Reference, ReferenceConfig, forward_kinematics, inverse_kinematics};
use funnelbot_env::{Config, Mode, Resolved, simulate};
use nalgebra::{Matrix2, Vector2};
use proptest::array::uniform2;
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------------
// Strategies
// ---------------------------------------------------------------------------------------------

/// Plant parameters: the two presets as they are, or either preset with a random payload
/// (0-1 kg) and random perturbation factors (0.5-2) on masses, inertias and friction.
fn plant_config() -> impl Strategy<Value = PlantConfig> {
    let perturbed = (any::<bool>(), 0.0..1.0f64, uniform2(0.5..2.0f64), uniform2(0.5..2.0f64), uniform2(0.5..2.0f64))
        .prop_map(|(er4u, payload, mass, inertia, friction)| {
            let mut cfg = if er4u { PlantConfig::scorbot_er4u() } else { PlantConfig::scorbot_paper() };
            cfg.payload = payload;
            cfg.perturbation.mass = mass;
            cfg.perturbation.inertia = inertia;
            cfg.perturbation.friction = friction;
            cfg
        });
    prop_oneof![Just(PlantConfig::scorbot_paper()), Just(PlantConfig::scorbot_er4u()), perturbed]
}

/// Joint angles over (more than) the Scorbot range q1 ∈ [−0.63, 2.06], q2 ∈ [−2.46, 2.46] rad.
fn angles() -> impl Strategy<Value = Vector2<f64>> {
    (-3.2..3.2f64, -3.2..3.2f64).prop_map(|(a, b)| Vector2::new(a, b))
}

/// Joint velocities |q̇_i| ≤ 3 rad/s.
fn velocities() -> impl Strategy<Value = Vector2<f64>> {
    (-3.0..3.0f64, -3.0..3.0f64).prop_map(|(a, b)| Vector2::new(a, b))
}

/// Joint accelerations |q̈_i| ≤ 50 rad/s².
fn accelerations() -> impl Strategy<Value = Vector2<f64>> {
    (-50.0..50.0f64, -50.0..50.0f64).prop_map(|(a, b)| Vector2::new(a, b))
}

/// One exponential envelope with 0 < ρ∞ ≤ ρ0 and a > 0.
fn envelope() -> impl Strategy<Value = Envelope> {
    (1e-3..0.5f64, 0.0..1.0f64, 0.05..10.0f64).prop_map(|(rho_inf, extra, decay)| Envelope {
        rho0: rho_inf + extra,
        rho_inf,
        decay,
    })
}

fn frictionless(mut cfg: PlantConfig) -> PlantConfig {
    cfg.viscous_friction = [0.0; 2];
    cfg.coulomb_friction = [0.0; 2];
    cfg
}

/// Largest entry of |A|.
fn max_abs(a: &Matrix2<f64>) -> f64 {
    a.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

// ---------------------------------------------------------------------------------------------
// 1-4. Plant identities
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// M(q) = M(q)ᵀ and M(q) ≻ 0: exact symmetry, a Cholesky factor exists and the smallest
    /// eigenvalue exceeds 1e-6 of the largest (the physical ratio is ~1e-2 or more).
    #[test]
    fn mass_matrix_is_symmetric_positive_definite(cfg in plant_config(), q in angles()) {
        let m = Plant::actual(&cfg).mass_matrix(q);
        prop_assert!((m[(0, 1)] - m[(1, 0)]).abs() <= 0.0, "M not symmetric: {m}");
        prop_assert!(m.cholesky().is_some(), "no Cholesky factor: {m}");
        let eig = m.symmetric_eigenvalues();
        let (lo, hi) = (eig.min(), eig.max());
        prop_assert!(lo > 1e-6 * hi, "eigenvalues {lo}, {hi}");
    }

    /// Ṁ − 2C is skew-symmetric, with Ṁ = d/dt M(q + t q̇) at t = 0 by a central difference
    /// (h = 1e-6 s: truncation ~1e-12, round-off ~1e-10 kg·m²/s; tolerance 1e-8). Also
    /// `mass_matrix_rate` equals that finite difference to the same tolerance, and xᵀ(Ṁ − 2C)x = 0.
    #[test]
    fn mdot_minus_2c_is_skew_symmetric(
        cfg in plant_config(), q in angles(), dq in velocities(), x in velocities()
    ) {
        let plant = Plant::actual(&cfg);
        let h = 1e-6;
        let mdot = (plant.mass_matrix(q + h * dq) - plant.mass_matrix(q - h * dq)) / (2.0 * h);
        let tol = 1e-8;
        let rate = plant.mass_matrix_rate(q, dq);
        prop_assert!(max_abs(&(rate - mdot)) <= tol, "mass_matrix_rate {rate} vs finite difference {mdot}");
        let n = mdot - 2.0 * plant.coriolis(q, dq);
        prop_assert!(max_abs(&(n + n.transpose())) <= tol, "Ṁ − 2C = {n} is not skew-symmetric");
        let quad = x.dot(&(n * x));
        prop_assert!(quad.abs() <= tol * (1.0 + x.norm_squared()), "xᵀ(Ṁ − 2C)x = {quad}");
    }

    /// Forward ∘ inverse dynamics is the identity: acceleration(q, q̇, inverse_dynamics(q, q̇, q̈))
    /// = q̈ to a relative 1e-9, and the other way round on the torque.
    #[test]
    fn forward_after_inverse_dynamics_is_identity(
        cfg in plant_config(), q in angles(), dq in velocities(), ddq in accelerations()
    ) {
        let plant = Plant::actual(&cfg);
        let tau = plant.inverse_dynamics(q, dq, ddq);
        let back = plant.acceleration(q, dq, tau);
        prop_assert!((back - ddq).norm() <= 1e-9 * (1.0 + ddq.norm()), "q̈ {ddq} → τ {tau} → q̈ {back}");
        let again = plant.inverse_dynamics(q, dq, back);
        prop_assert!((again - tau).norm() <= 1e-9 * (1.0 + tau.norm()), "τ {tau} → {again}");
    }

    /// G(q) = ∂V/∂q, V the potential part of `energy` (energy at q̇ = 0), by central differences
    /// with h = 1e-6 rad (round-off ~1e-9 N·m); tolerance 1e-7 (g1 + g2).
    #[test]
    fn gravity_is_gradient_of_potential(cfg in plant_config(), q in angles()) {
        let plant = Plant::actual(&cfg);
        let [_, _, _, g1, g2] = plant.lumped();
        let v = |q: Vector2<f64>| plant.energy(q, Vector2::zeros());
        let h = 1e-6;
        let g = plant.gravity(q);
        for i in 0..2 {
            let mut e = Vector2::zeros();
            e[i] = h;
            let fd = (v(q + e) - v(q - e)) / (2.0 * h);
            prop_assert!((fd - g[i]).abs() <= 1e-7 * (g1 + g2), "joint {i}: G = {}, ∂V/∂q = {fd}", g[i]);
        }
    }

    /// `bias` = C q̇ + G + F_f and `inverse_dynamics` = M q̈ + bias, written out from the parts.
    #[test]
    fn inverse_dynamics_is_sum_of_terms(
        cfg in plant_config(), q in angles(), dq in velocities(), ddq in accelerations()
    ) {
        let plant = Plant::actual(&cfg);
        let sum = plant.mass_matrix(q) * ddq + plant.coriolis(q, dq) * dq + plant.gravity(q) + plant.friction(dq);
        let tau = plant.inverse_dynamics(q, dq, ddq);
        prop_assert!((sum - tau).norm() <= 1e-12 * (1.0 + tau.norm()), "{sum} vs {tau}");
    }
}

/// Classical RK4 of eq. (1) written from `Plant::acceleration` alone (one `sin_cos` per stage):
/// the independent reference for `Plant::rk4_step` and the integrator of the energy test.
/// `dist` is F_d at the step's start, middle and end; `torque(q̇)` the actuator's torque.
fn textbook_rk4(
    plant: &Plant,
    h: f64,
    q: Vector2<f64>,
    dq: Vector2<f64>,
    dist: [[f64; 2]; 3],
    torque: impl Fn(Vector2<f64>) -> Vector2<f64>,
) -> (Vector2<f64>, Vector2<f64>) {
    let accel = |d: [f64; 2], q: Vector2<f64>, v: Vector2<f64>| {
        let tau = torque(v);
        plant.acceleration(q, v, Vector2::new(tau[0] - d[0], tau[1] - d[1]))
    };
    let a1 = accel(dist[0], q, dq);
    let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
    let a2 = accel(dist[1], q2, v2);
    let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
    let a3 = accel(dist[1], q3, v3);
    let (q4, v4) = (q + h * v3, dq + h * a3);
    let a4 = accel(dist[2], q4, v4);
    (q + (h / 6.0) * (dq + 2.0 * v2 + 2.0 * v3 + v4), dq + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    /// The addition-theorem shift of the RK4 stages agrees with `sin_cos` at the shifted angle
    /// within 4.5e-16 (two ulps of 1): both carry libm's rounding (< 1 ulp each) and the
    /// shift adds about one more. Angles far beyond the arm's range, shifts up to and past
    /// `MAX_SHIFT` (past it, the exact path must be taken).
    #[test]
    fn shifted_trig_matches_sin_cos(
        q in uniform2(-20.0..20.0f64), frac in uniform2(-1.2..1.2f64)
    ) {
        let from = Vector2::new(q[0], q[1]);
        let to = from + Trig::MAX_SHIFT * Vector2::new(frac[0], frac[1]);
        let (shifted, exact) = (Trig::of(from).shifted(from, to), Trig::of(to));
        for i in 0..2 {
            prop_assert!((shifted.sin[i] - exact.sin[i]).abs() <= 4.5e-16, "sin, joint {i}: {shifted:?} vs {exact:?}");
            prop_assert!((shifted.cos[i] - exact.cos[i]).abs() <= 4.5e-16, "cos, joint {i}: {shifted:?} vs {exact:?}");
        }
        if frac.iter().any(|f| f.abs() > 1.0) {
            prop_assert_eq!(shifted, exact);
        }
    }

    /// `Plant::rk4_step` is the textbook RK4 of eq. (1) with a velocity-dependent actuator
    /// torque and a disturbance at the stage times (`textbook_rk4`, one `sin_cos` per stage).
    /// The two differ only by the shifted sines, a few 1e-16 in q̈'s
    /// gravity and Coriolis terms, times h: 1e-15 rad and 1e-12 rad/s are far above that and
    /// far below anything a step size changes.
    #[test]
    fn rk4_step_is_textbook_rk4(
        cfg in plant_config(), q in angles(), dq in velocities(),
        input in uniform2(-20.0..20.0f64), d in uniform2(uniform2(-1.0..1.0f64)), h in 1e-4..2e-3f64
    ) {
        let plant = Plant::actual(&cfg);
        let torque = |v: Vector2<f64>| Vector2::new(input[0] - 0.7 * v[0], input[1] - 0.3 * v[1]);
        let dist = [d[0], d[1], [0.5 * (d[0][0] + d[1][0]), 0.5 * (d[0][1] + d[1][1])]];
        let (q_ref, dq_ref) = textbook_rk4(&plant, h, q, dq, dist, torque);
        let (q_new, dq_new) = plant.rk4_step(h, q, dq, dist, torque);
        prop_assert!((q_new - q_ref).amax() <= 1e-15, "q: {q_new} vs {q_ref}");
        prop_assert!((dq_new - dq_ref).amax() <= 1e-12, "q̇: {dq_new} vs {dq_ref}");
    }
}

// ---------------------------------------------------------------------------------------------
// 5. Energy conservation
// ---------------------------------------------------------------------------------------------

/// Energy scale for relative drift: g1 + g2 (the largest |V|) plus the initial kinetic energy.
fn energy_scale(plant: &Plant, q: Vector2<f64>, dq: Vector2<f64>) -> f64 {
    let [_, _, _, g1, g2] = plant.lumped();
    let kinetic = plant.energy(q, dq) - plant.energy(q, Vector2::zeros());
    g1 + g2 + kinetic
}

/// max_t |E(t) − E(0)| / scale along a trajectory given as (q, q̇) samples.
fn energy_drift(plant: &Plant, states: impl Iterator<Item = (Vector2<f64>, Vector2<f64>)>) -> f64 {
    let mut e0 = None;
    let mut scale = 1.0;
    let mut worst = 0.0f64;
    for (q, dq) in states {
        let e = plant.energy(q, dq);
        match e0 {
            None => {
                e0 = Some(e);
                scale = energy_scale(plant, q, dq);
            }
            Some(e0) => worst = worst.max((e - e0).abs()),
        }
    }
    worst / scale
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Without friction, torque and disturbance E = ½ q̇ᵀM q̇ + V is conserved: a classical RK4
    /// written here (h = 0.5 ms, calling only `Plant::acceleration`) over 2 s drifts by less
    /// than 1e-6 of the energy scale (RK4's own error is ~1e-8 at this step).
    #[test]
    fn free_arm_conserves_energy_rk4(cfg in plant_config(), q0 in angles(), dq0 in velocities()) {
        let plant = Plant::actual(&frictionless(cfg));
        let h = 5e-4;
        let (mut q, mut dq) = (q0, dq0);
        let zero = Vector2::zeros();
        let mut states = vec![(q, dq)];
        for _ in 0..4000 {
            (q, dq) = textbook_rk4(&plant, h, q, dq, [[0.0; 2]; 3], |_| zero);
            states.push((q, dq));
        }
        let drift = energy_drift(&plant, states.into_iter());
        prop_assert!(drift < 1e-6, "relative energy drift {drift:e}");
    }
}

/// A passive-arm config: zero torque table, no friction, no disturbance, a funnel wide enough
/// (ρ0 = ρ∞ = 10 rad) never to matter, started at q(0) = q0, q̇(0) = dq0.
fn passive_arm(plant: PlantConfig, mode: Mode, q0: [f64; 2], dq0: [f64; 2]) -> Config {
    let mut cfg = Config::preset("paper-sim-pcc-k5").expect("preset builds").into_inner();
    cfg.plant = frictionless(plant);
    cfg.disturbance = DisturbanceConfig::default();
    cfg.actuator = ActuatorConfig::Ideal { torque_limit: [f64::INFINITY; 2] };
    // q_d ≡ 0, so initial.error is q(0).
    cfg.reference = ReferenceConfig::Sine { amplitude: [0.0; 2], omega: [1.0; 2], phase: [0.0; 2], offset: [0.0; 2] };
    cfg.funnel = FunnelConfig::Symmetric { rho0: [10.0; 2], rho_inf: [10.0; 2], decay: [1.0; 2] };
    cfg.controller = ControllerConfig::OpenLoop { torque_table: String::new(), samples: vec![[0.0, 0.0, 0.0]] };
    cfg.initial.error = q0;
    cfg.initial.velocity = dq0;
    cfg.sim.mode = mode;
    cfg.sim.duration = 2.0;
    cfg.sim.log_period = 0.01;
    cfg.sim.stop_on_breach = false;
    cfg
}

/// Initial states of the library energy checks: hanging, sideways, near upright, fast.
const STATES: [([f64; 2], [f64; 2]); 3] =
    [([0.5, -1.0], [0.0, 0.0]), ([1.5, 0.7], [2.0, -3.0]), ([0.1, 0.1], [-1.0, 2.5])];

/// Logged-trajectory energy drift of one passive rollout.
fn rollout_drift(cfg: &Config) -> f64 {
    let run = simulate(&Resolved::new(cfg.clone()).expect("passive arm is valid")).expect("passive rollout runs");
    assert!(run.metrics.completed, "rollout stopped early: {:?}", run.metrics);
    let traj = run.trajectory.expect("logged");
    assert!(traj.len() > 100, "only {} rows logged", traj.len());
    let plant = Plant::actual(&cfg.plant);
    energy_drift(
        &plant,
        (0..traj.len()).map(|k| (Vector2::new(traj.q[0][k], traj.q[1][k]), Vector2::new(traj.dq[0][k], traj.dq[1][k]))),
    )
}

/// Energy conservation through the library's continuous integrator (Dormand–Prince, rtol 1e-11,
/// atol 1e-13): the energy of the logged trajectory stays within 1e-6 of its scale over 2 s.
#[test]
fn free_arm_conserves_energy_continuous() {
    for plant in [PlantConfig::scorbot_paper(), PlantConfig::scorbot_er4u()] {
        for (q0, dq0) in STATES {
            let mut cfg = passive_arm(plant.clone(), Mode::Continuous, q0, dq0);
            cfg.sim.rtol = 1e-11;
            cfg.sim.atol = 1e-13;
            let drift = rollout_drift(&cfg);
            assert!(drift < 1e-6, "q0 {q0:?}, dq0 {dq0:?}: relative energy drift {drift:e}");
        }
    }
}

/// Energy conservation through the sampled loop with an ideal actuator and zero torque (RK4 at
/// the sample period): drift < 1e-6 of the scale at T_s = 0.5 ms, and it shrinks as T_s is
/// halved from 2 ms (RK4 is fourth order: at least 4× per halving, allowing for round-off).
#[test]
fn free_arm_conserves_energy_sampled() {
    for (q0, dq0) in STATES {
        let drifts: Vec<f64> = [2e-3, 1e-3, 5e-4]
            .iter()
            .map(|&ts| {
                let mut cfg = passive_arm(PlantConfig::scorbot_paper(), Mode::Sampled, q0, dq0);
                cfg.sim.sample_period = ts;
                rollout_drift(&cfg)
            })
            .collect();
        assert!(drifts[2] < 1e-6, "q0 {q0:?}: drift at 0.5 ms is {:e}", drifts[2]);
        for w in drifts.windows(2) {
            assert!(w[1] < w[0] / 4.0 || w[1] < 1e-10, "q0 {q0:?}: drift does not shrink with T_s: {drifts:?}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 6. Funnels
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Ḟ of `value_rate` = dF/dt by a central difference (h = 1e-6 s: error ≲ 1e-9 ρ0 a³);
    /// tolerance 1e-7 (ρ0 a + ρ∞); the F of `value_rate` equals `value`.
    #[test]
    fn envelope_rate_matches_finite_difference(env in envelope(), t in 0.0..5.0f64) {
        let h = 1e-6;
        let (f, df) = env.value_rate(t);
        prop_assert!((f - env.value(t)).abs() <= 1e-15 * env.rho0, "F {f} vs value {}", env.value(t));
        let fd = (env.value(t + h) - env.value(t - h)) / (2.0 * h);
        prop_assert!((fd - df).abs() <= 1e-7 * (env.rho0 * env.decay + env.rho_inf), "Ḟ {df} vs {fd}");
        prop_assert!(df <= 0.0, "a funnel never widens: Ḟ = {df}");
        prop_assert!((env.value(0.0) - env.rho0).abs() <= 1e-15 * env.rho0, "F(0) ≠ ρ0");
    }

    /// `Funnel::bound` returns (F_p, Ḟ_p) for e ≥ 0 (including e = 0) and (F_n, Ḟ_n) for e < 0;
    /// a symmetric funnel returns its one envelope on both sides.
    #[test]
    fn bound_picks_the_side_of_the_error(
        upper in envelope(), lower in envelope(), t in 0.0..5.0f64, e in 1e-9..1.0f64
    ) {
        let f = Funnel::Asymmetric { upper, lower };
        let same = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() <= 0.0 && (a.1 - b.1).abs() <= 0.0;
        prop_assert!(same(f.bound(t, e), upper.value_rate(t)));
        prop_assert!(same(f.bound(t, 0.0), upper.value_rate(t)));
        prop_assert!(same(f.bound(t, -e), lower.value_rate(t)));
        let s = Funnel::Symmetric { envelope: upper };
        prop_assert!(same(s.bound(t, e), upper.value_rate(t)));
        prop_assert!(same(s.bound(t, -e), upper.value_rate(t)));
    }

    /// `Envelope::inside` agrees with a brute-force check of F_outer(t) − F_self(t) ≥ 0 on a
    /// dense grid over [0, 40/min(a)] plus t → ∞. Cases whose minimum margin is within 1e-9 of
    /// zero (a tangency the grid cannot resolve) are skipped.
    #[test]
    fn envelope_inside_agrees_with_brute_force(inner in envelope(), outer in envelope()) {
        let min_d = brute_min_margin(&inner, &outer);
        prop_assume!(min_d.abs() > 1e-9);
        prop_assert_eq!(inner.inside(&outer), min_d > 0.0, "min margin {:e}", min_d);
    }
}

/// Pairs (inner, outer) that pass both end-point tests of `inside` (F_o(0) ≥ F_i(0) and
/// ρ∞,o ≥ ρ∞,i), so only the interior stationary point of F_o − F_i can decide.
fn endpoint_ordered_pair() -> impl Strategy<Value = (Envelope, Envelope)> {
    (envelope(), 0.0..0.3f64, 0.0..0.3f64, 0.05..10.0f64).prop_map(|(inner, d0, dinf, decay)| {
        let rho_inf = inner.rho_inf + dinf;
        let rho0 = (inner.rho0 + d0).max(rho_inf);
        (inner, Envelope { rho0, rho_inf, decay })
    })
}

/// Brute-force min over t ≥ 0 of F_outer(t) − F_inner(t): a dense grid over [0, 40/min(a)]
/// (quadratic spacing, dense near t = 0 where the envelopes change fastest) and t → ∞.
fn brute_min_margin(inner: &Envelope, outer: &Envelope) -> f64 {
    let horizon = 40.0 / inner.decay.min(outer.decay);
    let n = 20_000;
    let mut min_d = outer.rho_inf - inner.rho_inf;
    for k in 0..=n {
        let s = k as f64 / n as f64;
        let t = horizon * s * s;
        min_d = min_d.min(outer.value(t) - inner.value(t));
    }
    min_d
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// `Envelope::inside` agrees with the brute-force margin when the end points are ordered
    /// and only an interior dip of F_o − F_i can make it false. Near-tangent cases
    /// (|min margin| ≤ 1e-9) are skipped.
    #[test]
    fn envelope_inside_interior_dip(pair in endpoint_ordered_pair()) {
        let (inner, outer) = pair;
        let min_d = brute_min_margin(&inner, &outer);
        prop_assume!(min_d.abs() > 1e-9);
        prop_assert_eq!(inner.inside(&outer), min_d > 0.0, "min margin {:e}", min_d);
    }

    /// `Funnel::inside` is side by side: a symmetric funnel is inside an asymmetric one iff its
    /// envelope is inside both of the outer sides; every funnel is inside itself.
    #[test]
    fn funnel_inside_is_side_by_side(e in envelope(), upper in envelope(), lower in envelope()) {
        let sym = Funnel::Symmetric { envelope: e };
        let asym = Funnel::Asymmetric { upper, lower };
        prop_assert_eq!(sym.inside(&asym), e.inside(&upper) && e.inside(&lower));
        prop_assert_eq!(asym.inside(&sym), upper.inside(&e) && lower.inside(&e));
        prop_assert!(sym.inside(&sym) && asym.inside(&asym));
    }
}

/// A funnel with the same end points but a faster decay dips inside the slower one for t > 0:
/// the fast one is inside the slow one, not the other way round (only the interior check sees it).
#[test]
fn envelope_inside_detects_interior_dip() {
    let slow = Envelope { rho0: 0.2, rho_inf: 0.01, decay: 0.5 };
    let fast = Envelope { rho0: 0.2, rho_inf: 0.01, decay: 5.0 };
    assert!(fast.inside(&slow));
    assert!(!slow.inside(&fast));
    assert!(brute_min_margin(&slow, &fast) < -0.1);
}

// ---------------------------------------------------------------------------------------------
// 7. Kinematics and references
// ---------------------------------------------------------------------------------------------

/// Central difference of a function of t.
fn diff(f: impl Fn(f64) -> f64, t: f64, h: f64) -> f64 {
    (f(t + h) - f(t - h)) / (2.0 * h)
}

/// Checks q̇_d = dq_d/dt and q̈_d = dq̇_d/dt by central differences (h = 1e-5 s) to
/// `tol · (1 + |value|)`.
/// q̇_d and q̈_d of `r` at `t` against central differences of step `h`, to `tol` relative.
fn check_reference_derivatives(r: &Reference, t: f64, h: f64, tol: f64) -> Result<(), TestCaseError> {
    let now = r.eval(t);
    for i in 0..2 {
        let dq = diff(|s| r.eval(s)[i].q, t, h);
        let ddq = diff(|s| r.eval(s)[i].dq, t, h);
        prop_assert!(
            (dq - now[i].dq).abs() <= tol * (1.0 + now[i].dq.abs()),
            "joint {i} at t = {t}: q̇_d {} vs {dq}",
            now[i].dq
        );
        prop_assert!(
            (ddq - now[i].ddq).abs() <= tol * (1.0 + now[i].ddq.abs()),
            "joint {i} at t = {t}: q̈_d {} vs {ddq}",
            now[i].ddq
        );
    }
    Ok(())
}

/// A circle inside the reachable annulus of the paper's arm (L1 = L2 = 0.221 m), clear of the
/// singular centre and rim, and away from the ray x = 0, y < 0 where atan2 wraps q1.
fn circle() -> impl Strategy<Value = ReferenceConfig> {
    (0.08..0.38f64, 0.0..1.0f64, 0.0..1.0f64, 0.05..2.0f64, -3.2..3.2f64, any::<bool>()).prop_map(
        |(d, angle, r, omega, phase, positive)| {
            // Centre in the upper half plane at angle ∈ (20°, 160°) from the +x axis.
            let theta = (20.0 + 140.0 * angle).to_radians();
            let radius = 0.001 + r * 0.9 * (d - 0.04).min(0.40 - d).min(d * theta.sin() * 0.5);
            ReferenceConfig::Circle {
                centre: [d * theta.cos(), d * theta.sin()],
                radius,
                omega,
                phase,
                elbow: if positive { Elbow::Positive } else { Elbow::Negative },
            }
        },
    )
}

const PAPER_LENGTH: [f64; 2] = [0.221, 0.221];

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// FK(IK(p, elbow)) = p to 1e-12 m for reachable p and both branches, and sgn q2 follows the
    /// branch; points outside the annulus |L1 − L2| ≤ |p| ≤ L1 + L2 have no solution.
    #[test]
    fn inverse_kinematics_inverts_forward_kinematics(
        l1 in 0.1..0.4f64, l2 in 0.1..0.4f64, s in 0.01..0.99f64, angle in -3.2..3.2f64, positive in any::<bool>()
    ) {
        let length = [l1, l2];
        let (lo, hi) = ((l1 - l2).abs(), l1 + l2);
        let rad = lo + s * (hi - lo);
        let p = Vector2::new(rad * angle.cos(), rad * angle.sin());
        let elbow = if positive { Elbow::Positive } else { Elbow::Negative };
        let q = inverse_kinematics(length, p, elbow);
        prop_assert!(q.is_some(), "reachable p = {p} has no IK");
        let q = q.unwrap_or_else(Vector2::zeros);
        let back = forward_kinematics(length, q);
        prop_assert!((back - p).norm() <= 1e-12, "p {p} → q {q} → {back}");
        let on_branch = if positive { q[1] >= 0.0 } else { q[1] <= 0.0 };
        prop_assert!(on_branch, "branch {:?} gave q2 = {}", elbow, q[1]);
        let outside = Vector2::new(1.01 * hi * angle.cos(), 1.01 * hi * angle.sin());
        prop_assert!(inverse_kinematics(length, outside, elbow).is_none());
        if lo > 1e-3 {
            let inner = Vector2::new(0.99 * lo * angle.cos(), 0.99 * lo * angle.sin());
            prop_assert!(inverse_kinematics(length, inner, elbow).is_none());
        }
    }

    /// Circle reference: FK(q_d(t)) = Y_d(t) (to 1e-12 m), q̇_d and q̈_d match central
    /// differences of q_d and q̇_d (relative 1e-6), and q2 keeps the configured branch.
    #[test]
    fn circle_reference_is_consistent(cfg in circle(), t in 0.0..30.0f64) {
        let ReferenceConfig::Circle { centre, radius, omega, phase, elbow } = cfg.clone() else {
            unreachable!("circle strategy")
        };
        let r = Reference::new(&cfg, PAPER_LENGTH);
        let now = r.eval(t);
        let q = Vector2::new(now[0].q, now[1].q);
        let tip = forward_kinematics(PAPER_LENGTH, q);
        let want = Vector2::new(centre[0] + radius * (omega * t + phase).cos(), centre[1] + radius * (omega * t + phase).sin());
        prop_assert!((tip - want).norm() <= 1e-12, "FK(q_d) = {tip}, Y_d = {want}");
        let from_centre = (tip - Vector2::new(centre[0], centre[1])).norm();
        prop_assert!((from_centre - radius).abs() <= 1e-12, "tip is {from_centre} m from the centre, R = {radius}");
        let on_branch = if elbow == Elbow::Positive { q[1] >= 0.0 } else { q[1] <= 0.0 };
        prop_assert!(on_branch, "branch {:?} but q2 = {}", elbow, q[1]);
        check_reference_derivatives(&r, t, 1e-5, 1e-6)?;
    }

    /// Sine reference: q̇_d, q̈_d against central differences (relative 1e-6).
    #[test]
    fn sine_reference_derivatives(
        amplitude in uniform2(-1.0..1.0f64), omega in uniform2(0.0..10.0f64),
        phase in uniform2(-3.2..3.2f64), offset in uniform2(-1.0..1.0f64), t in 0.0..20.0f64
    ) {
        let cfg = ReferenceConfig::Sine { amplitude, omega, phase, offset };
        let r = Reference::new(&cfg, PAPER_LENGTH);
        check_reference_derivatives(&r, t, 1e-5, 1e-6)?;
        let q0 = r.eval(0.0);
        for i in 0..2 {
            prop_assert!((q0[i].q - (offset[i] + amplitude[i] * phase[i].sin())).abs() <= 1e-15 * (1.0 + offset[i].abs()));
        }
    }

    /// Point-to-point reference: inside the move q̇_d, q̈_d match central differences (relative
    /// 1e-6); before the move q_d = start, after it q_d = end, and q̇_d = q̈_d = 0 outside it;
    /// the quintic passes through the midpoint at half time.
    #[test]
    fn point_to_point_reference(
        start in uniform2(-2.0..2.0f64), end in uniform2(-2.0..2.0f64),
        t_start in 0.0..2.0f64, move_time in 0.2..5.0f64, s in 0.0..1.0f64
    ) {
        let cfg = ReferenceConfig::PointToPoint { start, end, t_start, move_time };
        let r = Reference::new(&cfg, PAPER_LENGTH);
        // Keep the difference stencil inside the move. The stencil's own error is h²/6 of the
        // next derivative: up to |Δq| 360/T⁴ ≈ 9e5 rad/s⁴ for q⁗ (a 4 rad move in 0.2 s), which
        // at h = 1e-5 is 1.5e-5 and fails the 1e-6 test by itself; h = 1e-6 gives 1.5e-7 (and
        // a rounding error of about ε |q̇| / h < 1e-8).
        let t = t_start + 1e-4 + s * (move_time - 2e-4);
        check_reference_derivatives(&r, t, 1e-6, 1e-6)?;
        let before = r.eval(0.5 * t_start - 1e-3);
        let after = r.eval(t_start + move_time + 1e-3 + s);
        let mid = r.eval(t_start + 0.5 * move_time);
        for i in 0..2 {
            prop_assert!((before[i].q - start[i]).abs() <= 1e-15);
            prop_assert!((after[i].q - end[i]).abs() <= 1e-15);
            for x in [before[i].dq, before[i].ddq, after[i].dq, after[i].ddq] {
                prop_assert!(x.abs() <= 0.0, "non-zero derivative {x} outside the move");
            }
            let half = 0.5 * (start[i] + end[i]);
            prop_assert!((mid[i].q - half).abs() <= 1e-12, "midpoint {} vs {half}", mid[i].q);
        }
    }
}

/// The hardest move the point-to-point test draws, 4 rad in 0.2 s, where q⁗ is largest (the
/// start and the end of the move): the derivatives still match the difference stencil. (With
/// h = 1e-5 the stencil's own error failed the test on a 1.85 rad move.)
#[test]
fn point_to_point_derivatives_of_a_short_long_move() {
    let cfg = ReferenceConfig::PointToPoint { start: [-2.0, 2.0], end: [2.0, -2.0], t_start: 0.0, move_time: 0.2 };
    let r = Reference::new(&cfg, PAPER_LENGTH);
    for t in [1e-4, 0.05, 0.1, 0.2 - 1e-4] {
        check_reference_derivatives(&r, t, 1e-6, 1e-6).unwrap();
    }
}

/// A circle that crosses the ray directly below the shoulder (x = 0, y < 0) is accepted by
/// validation; the joint reference along it should still be continuous in t (the arm can follow
/// it continuously), i.e. |q_d(t + δ) − q_d(t)| → 0.
#[test]
fn circle_reference_is_continuous_below_the_shoulder() {
    // Validation accepts this circle.
    let mut layers = funnelbot_env::Layers::preset("paper-exp-circle-pcc").expect("preset");
    layers.set("reference.centre=[0.0, -0.2]").and_then(|l| l.set("reference.radius=0.05")).expect("overrides");
    assert!(layers.build().is_ok(), "the circle below the shoulder is accepted");
    let cfg =
        ReferenceConfig::Circle { centre: [0.0, -0.2], radius: 0.05, omega: 1.0, phase: 0.0, elbow: Elbow::Positive };
    let r = Reference::new(&cfg, PAPER_LENGTH);
    let dt = 1e-3;
    let mut worst = 0.0f64;
    let mut prev = r.eval(0.0);
    for k in 1..=7000 {
        let now = r.eval(k as f64 * dt);
        for i in 0..2 {
            // |q̇_d| ≤ ~1 rad/s here, so a step of 1 ms moves q_d by ~1e-3 rad at most.
            worst = worst.max((now[i].q - prev[i].q).abs());
        }
        prev = now;
    }
    assert!(worst < 0.05, "q_d jumps by {worst} rad within 1 ms");
}

// ---------------------------------------------------------------------------------------------
// 8. RBF
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// On a grid layout the separable evaluation equals the direct Gaussian
    /// exp(−(q − c_q)²/2σ_q² − (q̇ − c_q̇)²/2σ_q̇²) for every unit j·n_q̇ + k (to 1e-14), and a
    /// `Points` layout with the same centres and widths gives the same Φ.
    #[test]
    fn rbf_grid_equals_direct_formula_and_points(
        nq in 1usize..8, ndq in 1usize..8, qlo in -2.0..0.0f64, qspan in 0.01..3.0f64,
        dqlo in -5.0..0.0f64, dqspan in 0.01..8.0f64, q in -3.0..3.0f64, dq in -8.0..8.0f64
    ) {
        let layout = RbfLayout::grid([nq, ndq], (qlo, qlo + qspan), (dqlo, dqlo + dqspan));
        let RbfLayout::Grid { centres_q, centres_dq, width_q, width_dq } = layout.clone() else {
            unreachable!("grid layout")
        };
        prop_assert_eq!(centres_q.len(), nq);
        prop_assert_eq!(centres_dq.len(), ndq);
        prop_assert_eq!(layout.len(), nq * ndq);
        let mut grid = Rbf::new(&layout);
        let mut phi = vec![f64::NAN; grid.len()];
        grid.eval(q, dq, &mut phi);
        let mut centres = Vec::new();
        for (j, cq) in centres_q.iter().enumerate() {
            for (k, cdq) in centres_dq.iter().enumerate() {
                let direct = (-(q - cq).powi(2) / (2.0 * width_q * width_q) - (dq - cdq).powi(2) / (2.0 * width_dq * width_dq)).exp();
                let got = phi[j * ndq + k];
                prop_assert!((got - direct).abs() <= 1e-14, "unit ({j}, {k}): {got} vs {direct}");
                centres.push([*cq, *cdq]);
            }
        }
        let widths = vec![[width_q, width_dq]; centres.len()];
        let points = RbfLayout::Points { centres, widths };
        let mut net = Rbf::new(&points);
        let mut phi2 = vec![f64::NAN; net.len()];
        net.eval(q, dq, &mut phi2);
        for (u, (a, b)) in phi.iter().zip(&phi2).enumerate() {
            prop_assert!((a - b).abs() <= 1e-14, "unit {u}: grid {a} vs points {b}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 9. Dormand–Prince
// ---------------------------------------------------------------------------------------------

type Rhs = fn(f64, &[f64], &mut [f64]) -> Result<(), ()>;

/// ẏ = −y, y(0) = 1: y(t) = e^{−t}.
fn decay(_t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()> {
    dy[0] = -y[0];
    Ok(())
}

const OMEGA: f64 = std::f64::consts::TAU;

/// ẍ = −ω² x with ω = 2π, x(0) = 1, ẋ(0) = 0: x = cos ωt, ẋ = −ω sin ωt.
fn oscillator(_t: f64, y: &[f64], dy: &mut [f64]) -> Result<(), ()> {
    dy[0] = y[1];
    dy[1] = -OMEGA * OMEGA * y[0];
    Ok(())
}

fn decay_exact(t: f64) -> Vec<f64> {
    vec![(-t).exp()]
}

fn oscillator_exact(t: f64) -> Vec<f64> {
    vec![(OMEGA * t).cos(), -OMEGA * (OMEGA * t).sin()]
}

/// Largest |a_i − b_i| / (1 + |b_i|).
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f64::max)
}

/// Integrate to t = 1 with (rtol, atol = rtol/100); returns the global error at t = 1 and the
/// worst dense-output error at θ ∈ {¼, ½, ¾} of every accepted step.
fn integrate(f: Rhs, exact: fn(f64) -> Vec<f64>, rtol: f64) -> (f64, f64) {
    let mut y = exact(0.0);
    let mut dp = Dopri5::new(y.len(), rtol, rtol * 1e-2, 1.0, 1e-14);
    let mut out = vec![0.0; y.len()];
    let (mut t, mut dense_err) = (0.0, 0.0f64);
    while t < 1.0 {
        let h = dp.step(t, &mut y, 1.0, f).expect("smooth problem");
        for theta in [0.25, 0.5, 0.75] {
            dp.dense(theta, h, &y, &mut out);
            dense_err = dense_err.max(rel_err(&out, &exact(t + theta * h)));
        }
        t += h;
    }
    assert!((t - 1.0).abs() <= 1e-14, "ended at t = {t}");
    (rel_err(&y, &exact(1.0)), dense_err)
}

/// Global error of Dormand–Prince at t = 1 on ẏ = −y and on a harmonic oscillator decreases
/// monotonically as rtol goes 1e-4 → 1e-10 (atol = rtol/100) and ends below 1e-8.
#[test]
fn dopri5_global_error_decreases_with_rtol() {
    for (name, f, exact) in
        [("decay", decay as Rhs, decay_exact as fn(f64) -> Vec<f64>), ("oscillator", oscillator, oscillator_exact)]
    {
        let errs: Vec<f64> = [1e-4, 1e-6, 1e-8, 1e-10].iter().map(|&rtol| integrate(f, exact, rtol).0).collect();
        for w in errs.windows(2) {
            assert!(w[1] < w[0], "{name}: error does not decrease with rtol: {errs:?}");
        }
        assert!(errs[3] < 1e-8, "{name}: error {:e} at rtol 1e-10", errs[3]);
    }
}

/// Dense output inside each accepted step (θ = ¼, ½, ¾) converges: its error against the exact
/// solution falls as rtol tightens 1e-4 → 1e-10, is within 10 × rtol at rtol ≤ 1e-6 ... 1e-4,
/// and below 1e-8 at rtol = 1e-10.
#[test]
fn dopri5_dense_output_converges() {
    for (name, f, exact) in
        [("decay", decay as Rhs, decay_exact as fn(f64) -> Vec<f64>), ("oscillator", oscillator, oscillator_exact)]
    {
        let dense: Vec<f64> = [1e-4, 1e-6, 1e-8, 1e-10].iter().map(|&rtol| integrate(f, exact, rtol).1).collect();
        for w in dense.windows(2) {
            assert!(w[1] < w[0], "{name}: dense error does not decrease with rtol: {dense:?}");
        }
        assert!(dense[0] <= 10.0 * 1e-4 && dense[1] <= 10.0 * 1e-6, "{name}: dense errors {dense:?}");
        assert!(dense[3] < 1e-8, "{name}: dense error {:e} at rtol 1e-10", dense[3]);
    }
}

/// Dense output is accurate "to the integration tolerance" (ode.rs docs of `dense`): within
/// 10 × rtol of the exact solution also at rtol = 1e-8 and 1e-10.
#[test]
fn dopri5_dense_output_within_tolerance_at_tight_rtol() {
    for (name, f, exact) in
        [("decay", decay as Rhs, decay_exact as fn(f64) -> Vec<f64>), ("oscillator", oscillator, oscillator_exact)]
    {
        for rtol in [1e-8, 1e-10] {
            let (global, dense) = integrate(f, exact, rtol);
            assert!(dense <= 10.0 * rtol, "{name}, rtol {rtol:e}: dense error {dense:e} (global error {global:e})");
        }
    }
}

/// The integrator honours `max_step`, steps exactly to t_end, and counts its steps.
#[test]
fn dopri5_respects_max_step_and_end_time() {
    let mut y = vec![1.0];
    let mut dp = Dopri5::new(1, 1e-6, 1e-8, 0.01, 1e-14);
    let mut t = 0.0;
    while t < 0.5 {
        let h = dp.step(t, &mut y, 0.5, decay).expect("smooth problem");
        assert!(h > 0.0 && h <= 0.01 * (1.0 + 1e-12), "step {h}");
        t += h;
    }
    assert!((t - 0.5).abs() <= 1e-12);
    assert!(dp.accepted >= 50, "{} steps", dp.accepted);
    assert!((y[0] - (-0.5f64).exp()).abs() <= 1e-8);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// `Reference::extent` (sine references evaluated eight instants at a time on SIMD lanes)
    /// gives the bits of the plain scan over `eval`, for grids of every length modulo the lane
    /// count, signed zeros included (a zero amplitude or frequency).
    #[test]
    fn reference_extent_is_the_scan_of_eval(
        amplitude in uniform2(prop_oneof![Just(0.0), Just(-0.0), -2.0..2.0f64]),
        omega in uniform2(prop_oneof![Just(0.0), -20.0..20.0f64]),
        phase in uniform2(-7.0..7.0f64),
        offset in uniform2(prop_oneof![Just(-0.0), -1.0..1.0f64]),
        duration in 0.01..40.0f64,
        n in 1usize..300,
    ) {
        let r = Reference::new(&ReferenceConfig::Sine { amplitude, omega, phase, offset }, PAPER_LENGTH);
        prop_assert_eq!(extent_bits(r.extent(duration, n)), extent_bits(scan_of_eval(&r, duration, n)));
    }

    /// Each thread keeps its last extent: asked for a reference that differs from the last one
    /// in a single parameter (by a signed zero or the next float; the elbow of a circle; the
    /// link lengths, the duration or the grid) and then for the first again, it answers each
    /// with its own scan. Sine, circle and point-to-point references alike.
    #[test]
    fn the_kept_reference_extent_is_the_one_asked_for(
        sine in (
            uniform2(prop_oneof![Just(0.0), -2.0..2.0f64]),
            uniform2(-20.0..20.0f64),
            uniform2(prop_oneof![Just(0.0), -7.0..7.0f64]),
            uniform2(prop_oneof![Just(0.0), -1.0..1.0f64]),
        ),
        circle in circle(),
        move_ in (uniform2(-2.0..2.0f64), uniform2(-2.0..2.0f64), 0.0..2.0f64, 0.2..5.0f64),
        kind in 0usize..3,
        duration in 0.01..40.0f64,
        n in 1usize..300,
        change in 0usize..8,
    ) {
        let flip = |x: f64| if x == 0.0 { -x } else { f64::from_bits(x.to_bits() + 1) };
        let flip_at = |mut v: [f64; 2], i: usize| {
            v[i] = flip(v[i]);
            v
        };
        let (amplitude, omega, phase, offset) = sine;
        let (start, end, t_start, move_time) = move_;
        let base = [
            ReferenceConfig::Sine { amplitude, omega, phase, offset },
            circle,
            ReferenceConfig::PointToPoint { start, end, t_start, move_time },
        ][kind]
            .clone();
        // One parameter of the reference changed, or None: the length, duration or grid is.
        let changed = match (&base, change) {
            (ReferenceConfig::Sine { amplitude, omega, phase, offset }, c) if c < 5 => {
                let (mut a, mut w, mut p, mut o) = (*amplitude, *omega, *phase, *offset);
                match c {
                    0 => a = flip_at(a, 0),
                    1 => w = flip_at(w, 1),
                    2 => p = flip_at(p, 0),
                    3 => o = flip_at(o, 1),
                    _ => a = flip_at(a, 1),
                }
                Some(ReferenceConfig::Sine { amplitude: a, omega: w, phase: p, offset: o })
            }
            (ReferenceConfig::Circle { centre, radius, omega, phase, elbow }, c) if c < 5 => {
                let (mut ce, mut r, mut w, mut p, mut e) = (*centre, *radius, *omega, *phase, *elbow);
                match c {
                    0 => ce = flip_at(ce, c),
                    1 => r = flip(r),
                    2 => w = flip(w),
                    3 => p = flip(p),
                    _ => e = if e == Elbow::Positive { Elbow::Negative } else { Elbow::Positive },
                }
                Some(ReferenceConfig::Circle { centre: ce, radius: r, omega: w, phase: p, elbow: e })
            }
            (ReferenceConfig::PointToPoint { start, end, t_start, move_time }, c) if c < 5 => {
                let (mut s, mut e, mut t0, mut m) = (*start, *end, *t_start, *move_time);
                match c {
                    0 => s = flip_at(s, 0),
                    1 => e = flip_at(e, 1),
                    2 => t0 = flip(t0),
                    3 => m = flip(m),
                    _ => e = flip_at(e, 0),
                }
                Some(ReferenceConfig::PointToPoint { start: s, end: e, t_start: t0, move_time: m })
            }
            _ => None,
        };
        let a = (Reference::new(&base, PAPER_LENGTH), duration, n);
        let b = match (changed, change) {
            (Some(cfg), _) => (Reference::new(&cfg, PAPER_LENGTH), duration, n),
            (None, 5) => (Reference::new(&base, flip_at(PAPER_LENGTH, 1)), duration, n),
            (None, 6) => (Reference::new(&base, PAPER_LENGTH), flip(duration), n),
            (None, _) => (Reference::new(&base, PAPER_LENGTH), duration, n + 1),
        };
        for (r, duration, n) in [&a, &b, &a, &a] {
            prop_assert_eq!(extent_bits(r.extent(*duration, *n)), extent_bits(scan_of_eval(r, *duration, *n)));
        }
    }
}

/// The least and greatest q_d, q̇_d over `eval` at T s / n, s = 0..=n, one instant at a time.
fn scan_of_eval(r: &Reference, duration: f64, n: usize) -> ([[f64; 2]; 2], [[f64; 2]; 2]) {
    let (mut lo, mut hi) = ([[f64::INFINITY; 2]; 2], [[f64::NEG_INFINITY; 2]; 2]);
    for s in 0..=n {
        let v = r.eval(duration * s as f64 / n as f64);
        for i in 0..2 {
            lo[i] = [lo[i][0].min(v[i].q), lo[i][1].min(v[i].dq)];
            hi[i] = [hi[i][0].max(v[i].q), hi[i][1].max(v[i].dq)];
        }
    }
    (lo, hi)
}

fn extent_bits(b: ([[f64; 2]; 2], [[f64; 2]; 2])) -> [[[u64; 2]; 2]; 2] {
    [b.0, b.1].map(|x| x.map(|j| j.map(f64::to_bits)))
}

//! Independent checks of the general serial chain (`funnelbot_env::chain`):
//!
//! - the `scorbot-2link` chain against the closed-form 2-link plant (M, C q̇, G, friction, and a
//!   10 s RK4 rollout), actual and nominal, with payload, perturbation and rotor inertia;
//! - a URDF of the same arm (joint axes along y, a fixed joint with a rotation in the middle of
//!   link 1) against the closed form;
//! - the identities every chain obeys: M symmetric positive definite, q̇ᵀ(Ṁ − 2C)q̇ = 0 with Ṁ by
//!   finite differences, inverse ∘ forward dynamics = identity (RNEA against CRBA + Cholesky),
//!   G = ∂V/∂q by finite differences, energy conserved without friction and torque;
//! - standard against modified DH (the same arm written both ways), the 5-axis Scorbot against
//!   the 2-link plant with its base still and wrist straight;
//! - a table of bad descriptions, each refused naming its field or element.
//!
//! Tolerances are written next to each check with their reason. Finite differences are
//! central (error O(h²)).

use std::f64::consts::FRAC_PI_2;

use funnelbot_env::Error;
use funnelbot_env::chain::{
    Chain, ChainConfig, Convention, Dh, JointMatrix, JointVector, LinkConfig, MAX_JOINTS, PRESET_NAMES, diagonal,
};
use funnelbot_env::plant::{Plant, PlantConfig};
use nalgebra::{Matrix2, Vector2};
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// The plant configs the chain must reproduce: both presets, and the paper preset with a
/// payload and every perturbation factor away from 1.
fn plant_configs() -> Vec<(&'static str, PlantConfig)> {
    let mut loaded = PlantConfig::scorbot_paper();
    loaded.payload = 0.7;
    loaded.perturbation.mass = [1.3, 0.8];
    loaded.perturbation.inertia = [0.6, 1.7];
    loaded.perturbation.friction = [1.9, 0.4];
    let mut loaded_er4u = PlantConfig::scorbot_er4u();
    loaded_er4u.payload = 1.0;
    loaded_er4u.perturbation.mass = [0.5, 2.0];
    vec![
        ("scorbot_paper", PlantConfig::scorbot_paper()),
        ("scorbot_er4u", PlantConfig::scorbot_er4u()),
        ("paper + payload + perturbation", loaded),
        ("er4u + payload + perturbation", loaded_er4u),
    ]
}

fn jv(v: &[f64]) -> JointVector {
    let mut out = JointVector::zeros();
    out.rows_mut(0, v.len()).copy_from_slice(v);
    out
}

fn v2(v: &JointVector) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

fn m2(m: &JointMatrix) -> Matrix2<f64> {
    Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)])
}

/// A deterministic pseudo-random sequence in [−1, 1) (a 64-bit LCG), for the non-proptest loops.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn vector(&mut self, n: usize, scale: f64) -> JointVector {
        let mut v = JointVector::zeros();
        for i in 0..n {
            v[i] = scale * self.next();
        }
        v
    }
}

/// The chains every identity is checked on: the presets, and the URDF arm of this file.
fn chains() -> Vec<(String, Chain)> {
    let mut out: Vec<(String, Chain)> =
        PRESET_NAMES.iter().map(|n| (n.to_string(), Chain::preset(n).unwrap())).collect();
    out.push(("2-link URDF".into(), Chain::actual(&ChainConfig::from_urdf(&two_link_urdf(), None).unwrap()).unwrap()));
    out.push((
        "3-axis URDF (skew axes)".into(),
        Chain::actual(&ChainConfig::from_urdf(SKEW_URDF, None).unwrap()).unwrap(),
    ));
    out
}

// ---------------------------------------------------------------------------------------------
// The 2-link chain against the closed form
// ---------------------------------------------------------------------------------------------

/// Absolute tolerance on M (entries 0.08-1.2 kg·m²), C q̇ and G (up to ~15 N·m, |q̇| ≤ 3 rad/s):
/// the two compute the same sums in different orders, a few ulps of the largest term.
const PLANT_TOL: f64 = 1e-12;

fn compare_with_plant(chain: &Chain, plant: &Plant, q: Vector2<f64>, dq: Vector2<f64>) -> Result<(), TestCaseError> {
    let (qc, dqc) = (jv(q.as_slice()), jv(dq.as_slice()));
    let dm = (m2(&chain.mass_matrix(&qc)) - plant.mass_matrix(q)).abs().max();
    prop_assert!(dm <= PLANT_TOL, "M differs by {dm:e}");
    let dc = (v2(&chain.coriolis_times_dq(&qc, &dqc)) - plant.coriolis(q, dq) * dq).abs().max();
    prop_assert!(dc <= PLANT_TOL, "C q̇ differs by {dc:e}");
    let dg = (v2(&chain.gravity(&qc)) - plant.gravity(q)).abs().max();
    prop_assert!(dg <= PLANT_TOL * 10.0, "G differs by {dg:e}");
    let db = (v2(&chain.bias(&qc, &dqc)) - plant.bias(q, dq)).abs().max();
    prop_assert!(db <= PLANT_TOL * 10.0, "bias differs by {db:e}");
    let de = (chain.energy(&qc, &dqc) - plant.energy(q, dq)).abs();
    prop_assert!(de <= PLANT_TOL * 10.0, "energy differs by {de:e}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn the_2link_chain_is_the_closed_form_plant(
        which in 0..4usize, q1 in -3.2..3.2f64, q2 in -3.2..3.2f64, dq1 in -3.0..3.0f64, dq2 in -3.0..3.0f64,
    ) {
        let (name, cfg) = &plant_configs()[which];
        let (q, dq) = (Vector2::new(q1, q2), Vector2::new(dq1, dq2));
        let chain_cfg = ChainConfig::from_plant(cfg);
        let actual = Chain::actual(&chain_cfg).unwrap();
        let nominal = Chain::nominal(&chain_cfg).unwrap();
        compare_with_plant(&actual, &Plant::actual(cfg), q, dq).map_err(|e| TestCaseError::fail(format!("{name} actual: {e}")))?;
        compare_with_plant(&nominal, &Plant::nominal(cfg), q, dq).map_err(|e| TestCaseError::fail(format!("{name} nominal: {e}")))?;
        // The one-function constructor is the true chain of the same mapping.
        prop_assert_eq!(Chain::from_plant_config(cfg).unwrap(), actual);
    }

    #[test]
    fn the_2link_urdf_is_the_closed_form_plant(q1 in -3.2..3.2f64, q2 in -3.2..3.2f64, dq1 in -3.0..3.0f64, dq2 in -3.0..3.0f64) {
        let chain = Chain::actual(&ChainConfig::from_urdf(&two_link_urdf(), None).unwrap()).unwrap();
        compare_with_plant(&chain, &Plant::actual(&PlantConfig::scorbot_paper()), Vector2::new(q1, q2), Vector2::new(dq1, dq2))?;
    }
}

/// The perturbation really reaches the chain (the comparison above would pass trivially if
/// actual and nominal were the same).
#[test]
fn perturbation_and_payload_change_the_true_chain_only() {
    let cfg = ChainConfig::from_plant(&plant_configs()[2].1);
    let (a, n) = (Chain::actual(&cfg).unwrap(), Chain::nominal(&cfg).unwrap());
    let q = jv(&[0.3, 0.9]);
    assert!((a.mass_matrix(&q) - n.mass_matrix(&q)).abs().max() > 1e-2);
    assert_eq!(n, Chain::actual(&ChainConfig::from_plant(&PlantConfig::scorbot_paper())).unwrap());
}

/// 10 s open loop under a PD torque toward a point (held over each step, as the sampled loop
/// holds its input), RK4 at h = 0.5 ms on both: within 1e-9 rad. Both integrate the same ODE
/// with the same stages; they differ only in rounding (the plant's stages take sin/cos by the
/// addition theorem, the chain's by `sin_cos`), which the damped motion does not amplify.
#[test]
fn a_10s_rk4_rollout_matches_the_closed_form() {
    for (name, cfg) in plant_configs() {
        let plant = Plant::actual(&cfg);
        let chain = Chain::from_plant_config(&cfg).unwrap();
        let target = Vector2::new(0.9, 1.1);
        let (kp, kd): (f64, f64) = (40.0, 4.0);
        let h = 5e-4;
        let (mut qp, mut dqp) = (Vector2::new(0.1, 0.2), Vector2::new(0.0, 0.0));
        let (mut qc, mut dqc) = (jv(&[0.1, 0.2]), JointVector::zeros());
        let mut worst: f64 = 0.0;
        for _ in 0..20_000 {
            let held: Vector2<f64> = (target - qp) * kp - dqp * kd;
            let tau = jv(held.as_slice());
            (qp, dqp) = plant.rk4_step(h, qp, dqp, [[0.0; 2]; 3], |_| held);
            (qc, dqc) = chain.rk4_step(h, &qc, &dqc, |_, _, _| tau);
            worst = worst.max((v2(&qc) - qp).abs().max());
        }
        assert!(worst <= 1e-9, "{name}: q differs by up to {worst:e} rad");
        // It moved: the check above is not two resting arms.
        assert!((qp - Vector2::new(0.1, 0.2)).abs().max() > 0.3, "{name}: {qp}");
    }
}

// ---------------------------------------------------------------------------------------------
// A URDF of the 2-link arm, and one with skew axes
// ---------------------------------------------------------------------------------------------

/// The `scorbot-paper` arm as URDF: z up, links along z at q = 0, joints about +y (so q from the
/// vertical turns z toward x, as the plant's q turns y toward x). Link 1 is two parts: part A in
/// `upper_a`, part B in `upper_b`, fixed to it 0.1 m up and yawed by 90° (through a massless spacer link: two fixed joints in a row) (so B's inertia is
/// written about its own x, which is the world y). Their masses, centres of mass and moments are
/// chosen to add up to the plant's m1, lc1, I1. A world link and a massless tool link at the
/// tip are fixed on; the forearm's inertial frame is yawed by 90° too.
fn two_link_urdf() -> String {
    let p = PlantConfig::scorbot_paper();
    let (m1, lc1, i1) = (p.mass[0], p.com[0], p.inertia[0]);
    let (ma, za) = (1.25, 0.08);
    let mb = m1 - ma;
    let zb = (m1 * lc1 - ma * za) / mb; // B's centre of mass height on link 1
    let spread = ma * (za - lc1).powi(2) + mb * (zb - lc1).powi(2);
    let ia = 0.008;
    let ib = i1 - spread - ia;
    let (l1, m2, lc2, i2) = (p.length[0], p.mass[1], p.com[1], p.inertia[1]);
    let b_local = zb - 0.1;
    format!(
        r#"<?xml version="1.0"?>
<robot name="two_link">
  <link name="world"/>
  <joint name="mount" type="fixed"><parent link="world"/><child link="base"/><origin xyz="0 0 0"/></joint>
  <link name="base"><inertial><mass value="3"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="shoulder" type="continuous">
    <parent link="base"/><child link="upper_a"/><axis xyz="0 1 0"/>
    <dynamics damping="0.1" friction="0.5"/>
  </joint>
  <link name="upper_a">
    <inertial><origin xyz="0 0 {za}"/><mass value="{ma}"/>
      <inertia ixx="{ia}" iyy="{ia}" izz="0.004" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="upper_split" type="fixed">
    <parent link="upper_a"/><child link="spacer"/><origin xyz="0 0 0.04" rpy="0 0 0.3"/>
  </joint>
  <link name="spacer"/>
  <joint name="spacer_split" type="fixed">
    <parent link="spacer"/><child link="upper_b"/><origin xyz="0 0 0.06" rpy="0 0 {yaw_rest}"/>
  </joint>
  <link name="upper_b">
    <inertial><origin xyz="0 0 {b_local}"/><mass value="{mb}"/>
      <inertia ixx="{ib}" iyy="{ib}" izz="0.003" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_b"/><child link="fore"/><origin xyz="0 0 {elbow_z}" rpy="0 0 {minus_yaw}"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="2"/>
    <dynamics damping="0.1" friction="0.5"/>
  </joint>
  <link name="fore">
    <inertial><origin xyz="0 0 {lc2}" rpy="0 0 {yaw}"/><mass value="{m2}"/>
      <inertia ixx="{i2}" iyy="{half2}" izz="{half2}" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="tool" type="fixed"><parent link="fore"/><child link="tip"/><origin xyz="0 0 0.221"/></joint>
  <link name="tip"/>
</robot>"#,
        yaw = FRAC_PI_2,
        yaw_rest = FRAC_PI_2 - 0.3,
        minus_yaw = -FRAC_PI_2,
        elbow_z = l1 - 0.1,
        half2 = 0.5 * i2,
    )
}

/// Three joints about skew axes with full inertia tensors and rotated origins.
const SKEW_URDF: &str = r#"<robot name="skew">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.01 -0.02 0.3" rpy="0.1 -0.2 0.3"/><axis xyz="0.2 0.3 0.93"/><limit lower="-3" upper="3"/></joint>
  <link name="l1"><inertial><origin xyz="0.05 0.01 0.1" rpy="0.3 0.2 0.1"/><mass value="3.1"/>
    <inertia ixx="0.04" ixy="0.002" ixz="-0.001" iyy="0.05" iyz="0.003" izz="0.03"/></inertial></link>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0.05 0.2" rpy="1.2 0.4 -0.7"/><axis xyz="1 -0.5 0.2"/></joint>
  <link name="l2"><inertial><origin xyz="0.2 -0.03 0.02" rpy="-0.5 0.1 0.9"/><mass value="2.2"/>
    <inertia ixx="0.02" ixy="-0.001" ixz="0.0005" iyy="0.06" iyz="0.0" izz="0.05"/></inertial></link>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0.0 -0.05" rpy="0 1.5707963267948966 0"/><axis xyz="0 0 -1"/><limit lower="-2" upper="2"/></joint>
  <link name="l3"><inertial><origin xyz="0.02 0.1 0.0"/><mass value="0.9"/>
    <inertia ixx="0.004" ixy="0.0" ixz="0.0" iyy="0.002" iyz="0.0" izz="0.005"/></inertial></link>
</robot>"#;

#[test]
fn urdf_joint_names_limits_and_friction_are_read() {
    let cfg = ChainConfig::from_urdf(&two_link_urdf(), None).unwrap();
    assert_eq!(cfg.convention, Convention::Origin);
    let names: Vec<&str> = cfg.links.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["shoulder", "elbow"]);
    assert_eq!(cfg.links[0].limits, None, "continuous");
    assert_eq!(cfg.links[1].limits, Some([-2.5, 2.5]));
    assert_eq!((cfg.links[1].viscous_friction, cfg.links[1].coulomb_friction), (0.1, 0.5));
    // The config round-trips through TOML to the same chain.
    let back = ChainConfig::from_toml(&cfg.to_toml()).unwrap();
    assert_eq!(Chain::actual(&back).unwrap(), Chain::actual(&cfg).unwrap());
}

#[test]
fn a_named_tip_drops_what_hangs_below_it() {
    // Tip "upper_b": a 1-joint chain, the elbow and forearm not modelled.
    let cfg = ChainConfig::from_urdf(&two_link_urdf(), Some("upper_b")).unwrap();
    assert_eq!(cfg.n_joints(), 1);
    assert!((cfg.links[0].mass - 2.25).abs() < 1e-12, "{}", cfg.links[0].mass);
    let err = ChainConfig::from_urdf(&two_link_urdf(), Some("nowhere")).unwrap_err();
    assert_eq!(err.field(), Some("URDF tip link"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// Identities of every chain
// ---------------------------------------------------------------------------------------------

#[test]
fn the_mass_matrix_is_symmetric_positive_definite() {
    let mut rng = Lcg(1);
    for (name, chain) in chains() {
        let n = chain.n_joints();
        for _ in 0..200 {
            let q = rng.vector(n, 3.2);
            let m = chain.mass_matrix(&q);
            assert!((m - m.transpose()).abs().max() == 0.0, "{name}: M not symmetric");
            let block = m.view((0, 0), (n, n)).into_owned();
            let eig = nalgebra::SymmetricEigen::new(block.clone()).eigenvalues;
            assert!(eig.min() > 0.0, "{name}: eigenvalues {eig} at {q}");
            // Zero outside the n × n block.
            let outside =
                (0..MAX_JOINTS).flat_map(|r| (0..MAX_JOINTS).map(move |c| (r, c))).filter(|&(r, c)| r >= n || c >= n);
            assert!(outside.into_iter().all(|rc| m[rc] == 0.0), "{name}: padding of M");
        }
    }
}

/// q̇ᵀ(Ṁ − 2C)q̇ = 0 with Ṁ = dM/dt along q̇ by central differences (h = 1e-5 s: truncation
/// ~h²|d³M/dt³| ~ 1e-9, round-off ~1e-16/h ~ 1e-11, relative to |q̇ᵀṀq̇|, which is O(1)).
#[test]
fn mdot_minus_2c_is_skew_along_the_motion() {
    let mut rng = Lcg(2);
    for (name, chain) in chains() {
        let n = chain.n_joints();
        for _ in 0..100 {
            let (q, dq) = (rng.vector(n, 3.0), rng.vector(n, 2.0));
            let h = 1e-5;
            let mdot = (chain.mass_matrix(&(q + h * dq)) - chain.mass_matrix(&(q - h * dq))) / (2.0 * h);
            let lhs = dq.dot(&(mdot * dq));
            let rhs = 2.0 * dq.dot(&chain.coriolis_times_dq(&q, &dq));
            let scale = lhs.abs().max(rhs.abs()).max(1e-3);
            assert!((lhs - rhs).abs() <= 1e-7 * scale, "{name}: q̇ᵀṀq̇ = {lhs}, 2q̇ᵀCq̇ = {rhs}");
        }
    }
}

/// RNEA ∘ (CRBA + Cholesky) = identity, friction included: relative 1e-11 (the Cholesky solve
/// of a matrix with condition number up to ~1e3 loses ~3 digits of 16).
#[test]
fn inverse_dynamics_undoes_forward_dynamics() {
    let mut rng = Lcg(3);
    for (name, chain) in chains() {
        let n = chain.n_joints();
        for _ in 0..200 {
            let (q, dq, tau) = (rng.vector(n, 3.0), rng.vector(n, 3.0), rng.vector(n, 20.0));
            let ddq = chain.forward_dynamics(&q, &dq, &tau);
            let back = chain.inverse_dynamics(&q, &dq, &ddq);
            let err = (back - tau).abs().max();
            assert!(err <= 1e-11 * tau.abs().max().max(1.0) * 10.0, "{name}: {err:e}");
            // And M q̈ + bias = τ, the same statement through the other two entry points.
            let err = (chain.mass_matrix(&q) * ddq + chain.bias(&q, &dq) - tau).abs().max();
            assert!(err <= 1e-10 * tau.abs().max().max(1.0), "{name}: {err:e}");
            assert!(ddq.rows(n, MAX_JOINTS - n).iter().all(|&x| x == 0.0), "{name}: padding {ddq}");
        }
    }
}

/// G = ∂V/∂q with V the potential part of `energy` (q̇ = 0), central differences h = 1e-6 rad
/// (truncation ~h² |V'''| ~ 1e-11 N·m, round-off ~|V| 1e-16 / h ~ 1e-9).
#[test]
fn gravity_is_the_gradient_of_the_potential() {
    let mut rng = Lcg(4);
    for (name, chain) in chains() {
        let n = chain.n_joints();
        let zero = JointVector::zeros();
        for _ in 0..50 {
            let q = rng.vector(n, 3.0);
            let g = chain.gravity(&q);
            for i in 0..n {
                let h = 1e-6;
                let mut e = JointVector::zeros();
                e[i] = h;
                let fd = (chain.energy(&(q + e), &zero) - chain.energy(&(q - e), &zero)) / (2.0 * h);
                assert!((fd - g[i]).abs() <= 1e-7 * g.abs().max().max(1.0), "{name} joint {}: {fd} vs {}", i + 1, g[i]);
            }
        }
    }
}

/// PUMA 560 without friction or input, 10 s of RK4 at h = 1e-4 s from a fast start (|q̇| up to 2
/// rad/s): total energy drifts by less than 1e-8 of the kinetic energy's peak.
#[test]
fn puma560_conserves_energy_without_friction() {
    let mut cfg = ChainConfig::preset("puma560").unwrap();
    for l in &mut cfg.links {
        l.viscous_friction = 0.0;
        l.coulomb_friction = 0.0;
    }
    let chain = Chain::actual(&cfg).unwrap();
    let (mut q, mut dq) = (jv(&[0.2, 0.7, -1.9, 0.4, 1.0, -0.3]), jv(&[1.5, -1.0, 2.0, -2.0, 1.5, 2.0]));
    let e0 = chain.energy(&q, &dq);
    let zero = JointVector::zeros();
    let (mut drift, mut peak_kinetic): (f64, f64) = (0.0, 0.0);
    for _ in 0..100_000 {
        (q, dq) = chain.rk4_step(1e-4, &q, &dq, |_, _, _| zero);
        drift = drift.max((chain.energy(&q, &dq) - e0).abs());
        peak_kinetic = peak_kinetic.max(0.5 * dq.dot(&(chain.mass_matrix(&q) * dq)));
    }
    assert!(peak_kinetic > 1.0, "the arm moved: peak kinetic energy {peak_kinetic} J");
    assert!(drift <= 1e-8 * peak_kinetic, "drift {drift:e} J of peak kinetic {peak_kinetic} J, E0 = {e0} J");
}

// ---------------------------------------------------------------------------------------------
// DH conventions and the 5-axis Scorbot
// ---------------------------------------------------------------------------------------------

/// A standard-DH table rewritten in modified DH: row i takes (a_{i−1}, α_{i−1}) of the standard
/// table, d_i and the offset; link i's DH frame moves from the far end (standard) to the joint
/// (modified), so its mass properties move by Tx(a_i) Rx(α_i). Both chains must agree.
#[test]
fn standard_and_modified_dh_describe_the_same_puma() {
    let std_cfg = ChainConfig::preset("puma560").unwrap();
    let mut mdh = std_cfg.clone();
    mdh.convention = Convention::Modified;
    for i in 0..std_cfg.links.len() {
        let s = std_cfg.links[i].dh.unwrap();
        let (a_prev, alpha_prev) = if i == 0 {
            (0.0, 0.0)
        } else {
            (std_cfg.links[i - 1].dh.unwrap().a, std_cfg.links[i - 1].dh.unwrap().alpha)
        };
        mdh.links[i].dh = Some(Dh { a: a_prev, alpha: alpha_prev, d: s.d, offset: s.offset });
        // Standard frame i in the modified frame i: Tx(a_i) Rx(α_i).
        let (sa, ca) = s.alpha.sin_cos();
        let rot = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, ca, -sa, 0.0, sa, ca);
        let c = nalgebra::Vector3::from(std_cfg.links[i].com);
        let com = rot * c + nalgebra::Vector3::new(s.a, 0.0, 0.0);
        let ic = nalgebra::Matrix3::from_fn(|r, k| std_cfg.links[i].inertia[r][k]);
        let ic = rot * ic * rot.transpose();
        mdh.links[i].com = com.into();
        mdh.links[i].inertia = [0, 1, 2].map(|r| [ic[(r, 0)], ic[(r, 1)], ic[(r, 2)]]);
    }
    let (a, b) = (Chain::actual(&std_cfg).unwrap(), Chain::actual(&mdh).unwrap());
    let mut rng = Lcg(5);
    for _ in 0..100 {
        let (q, dq) = (rng.vector(6, 3.0), rng.vector(6, 2.0));
        assert!((a.mass_matrix(&q) - b.mass_matrix(&q)).abs().max() <= 1e-12);
        assert!((a.bias(&q, &dq) - b.bias(&q, &dq)).abs().max() <= 1e-11);
        assert!((a.energy(&q, &dq) - b.energy(&q, &dq)).abs() <= 1e-11);
    }
}

/// With the base still and the wrist straight, joints 2-3 of the 5-axis Scorbot are the 2-link
/// `scorbot-er4u` plant (same N = 510 and reflected rotor inertia on the shoulder and elbow).
#[test]
fn the_5axis_scorbot_contains_the_2link_plant() {
    let chain = Chain::preset("scorbot-er4u-5axis").unwrap();
    let plant = Plant::actual(&PlantConfig::scorbot_er4u());
    let mut rng = Lcg(6);
    for _ in 0..200 {
        let (q, dq) =
            (Vector2::new(2.0 * rng.next(), 2.5 * rng.next()), Vector2::new(2.0 * rng.next(), 2.0 * rng.next()));
        let qc = jv(&[0.0, q[0], q[1], 0.0, 0.0]);
        let dqc = jv(&[0.0, dq[0], dq[1], 0.0, 0.0]);
        let m = chain.mass_matrix(&qc);
        let block = Matrix2::new(m[(1, 1)], m[(1, 2)], m[(2, 1)], m[(2, 2)]);
        assert!((block - plant.mass_matrix(q)).abs().max() <= 1e-12, "M {block} vs {}", plant.mass_matrix(q));
        let g = chain.gravity(&qc);
        assert!((Vector2::new(g[1], g[2]) - plant.gravity(q)).abs().max() <= 1e-11, "G");
        let b = chain.bias(&qc, &dqc);
        assert!((Vector2::new(b[1], b[2]) - plant.bias(q, dq)).abs().max() <= 1e-11, "bias");
    }
}

#[test]
fn presets_round_trip_through_toml_and_unknown_names_are_refused() {
    for name in PRESET_NAMES {
        let cfg = ChainConfig::preset(name).unwrap();
        let back = ChainConfig::from_toml(&cfg.to_toml()).unwrap();
        assert_eq!(back, cfg, "{name}");
    }
    let err = Chain::preset("puma561").unwrap_err();
    assert!(matches!(&err, Error::UnknownPreset { name, .. } if name == "puma561"), "{err}");
    assert!(err.to_string().contains("puma560"), "{err}");
}

/// The published PUMA tables break the triangle inequality (link 1 and link 3): with the
/// check on, the first is refused, by name.
#[test]
fn the_strict_inertia_check_catches_the_published_puma_tensors() {
    let mut cfg = ChainConfig::preset("puma560").unwrap();
    cfg.require_triangle_inequality = true;
    let err = Chain::actual(&cfg).unwrap_err();
    assert_eq!(err.field(), Some("links[1].inertia"), "{err}");
    cfg.links[0].inertia = diagonal(0.175, 0.35, 0.175);
    assert_eq!(Chain::actual(&cfg).unwrap_err().field(), Some("links[3].inertia"));
}

// ---------------------------------------------------------------------------------------------
// Bad input
// ---------------------------------------------------------------------------------------------

fn one_link() -> ChainConfig {
    let mut link = LinkConfig::new(1.0, [0.1, 0.0, 0.0], diagonal(0.01, 0.01, 0.01));
    link.dh = Some(Dh { a: 0.3, ..Dh::default() });
    ChainConfig {
        links: vec![link.clone(), link],
        ..ChainConfig::from_toml(
            "[[links]]\ndh = {}\nmass = 1.0\ncom = [0, 0, 0]\ninertia = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n",
        )
        .unwrap()
    }
}

fn refused(cfg: &ChainConfig) -> String {
    match Chain::actual(cfg) {
        Ok(_) => panic!("accepted: {cfg:?}"),
        Err(e) => {
            let s = e.to_string();
            e.field().map(str::to_string).unwrap_or(s)
        }
    }
}

#[test]
fn every_bad_field_is_refused_by_name() {
    type Edit = fn(&mut ChainConfig);
    let cases: Vec<(&str, Edit)> = vec![
        ("links", |c| c.links.clear()),
        ("links", |c| {
            let l = c.links[0].clone();
            c.links = vec![l; 8];
        }),
        ("gravity[2]", |c| c.gravity[1] = f64::NAN),
        ("coulomb_smoothing", |c| c.coulomb_smoothing = 0.0),
        ("links[2].dh.a", |c| c.links[1].dh.as_mut().unwrap().a = f64::INFINITY),
        ("links[1].dh.alpha", |c| c.links[0].dh.as_mut().unwrap().alpha = f64::NAN),
        ("links[2].dh.d", |c| c.links[1].dh.as_mut().unwrap().d = f64::NAN),
        ("links[1].dh.offset", |c| c.links[0].dh.as_mut().unwrap().offset = f64::NEG_INFINITY),
        ("links[2].dh", |c| c.links[1].dh = None),
        ("links[1].dh", |c| c.links[0].origin = Some(Default::default())),
        ("links[1].origin", |c| c.convention = Convention::Origin),
        ("links[2].mass", |c| c.links[1].mass = -1.0),
        ("links[1].com[3]", |c| c.links[0].com[2] = f64::NAN),
        ("links[2].inertia", |c| c.links[1].inertia[0][1] = 0.005), // not symmetric
        ("links[1].inertia", |c| c.links[0].inertia = diagonal(0.01, -0.01, 0.01)), // indefinite
        ("links[2].inertia", |c| c.links[1].inertia = diagonal(0.01, 0.01, 0.03)), // triangle
        ("links[1].inertia", |c| c.links[0].inertia[2][2] = f64::NAN),
        ("links[2].viscous_friction", |c| c.links[1].viscous_friction = -0.1),
        ("links[1].coulomb_friction", |c| c.links[0].coulomb_friction = f64::NAN),
        ("links[2].gear_ratio", |c| c.links[1].gear_ratio = 0.0),
        ("links[1].rotor_inertia", |c| c.links[0].rotor_inertia = -1e-6),
        ("links[2].limits", |c| c.links[1].limits = Some([1.0, -1.0])),
        ("links[1].limits[2]", |c| c.links[0].limits = Some([0.0, f64::INFINITY])),
        ("payload.mass", |c| c.payload.mass = -0.5),
        ("payload.point[1]", |c| c.payload.point[0] = f64::NAN),
        ("perturbation.mass", |c| c.perturbation.mass = vec![1.0]),
        ("perturbation.inertia", |c| c.perturbation.inertia = vec![1.0, 1.0, 1.0]),
        ("perturbation.friction[2]", |c| c.perturbation.friction = vec![1.0, -1.0]),
        ("perturbation.mass[1]", |c| c.perturbation.mass = vec![0.0, 1.0]),
    ];
    for (field, edit) in cases {
        let mut cfg = one_link();
        edit(&mut cfg);
        assert_eq!(refused(&cfg), field, "{cfg:?}");
    }
    // The messages say what was given and what is allowed.
    let mut cfg = one_link();
    cfg.links = vec![cfg.links[0].clone(); 8];
    let msg = Chain::actual(&cfg).unwrap_err().to_string();
    assert!(msg.contains("8 links") && msg.contains("1..=7"), "{msg}");
    let mut cfg = one_link();
    cfg.perturbation.mass = vec![1.0];
    let msg = Chain::actual(&cfg).unwrap_err().to_string();
    assert!(msg.contains("1 entries") && msg.contains("2 entries (one per link)"), "{msg}");
    let mut cfg = one_link();
    cfg.links[1].inertia = diagonal(0.01, 0.01, 0.03);
    let msg = Chain::actual(&cfg).unwrap_err().to_string();
    assert!(msg.contains("I_a + I_b ≥ I_c"), "{msg}");
}

#[test]
fn origin_links_are_checked_too() {
    let mut cfg = ChainConfig::from_urdf(SKEW_URDF, None).unwrap();
    cfg.links[1].origin.as_mut().unwrap().axis = [0.0; 3];
    assert_eq!(refused(&cfg), "links[2].origin.axis");
    let mut cfg = ChainConfig::from_urdf(SKEW_URDF, None).unwrap();
    cfg.links[0].origin.as_mut().unwrap().rpy = None;
    cfg.links[0].origin.as_mut().unwrap().rotation = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]);
    assert_eq!(refused(&cfg), "links[1].origin.rotation");
    let mut cfg = ChainConfig::from_urdf(SKEW_URDF, None).unwrap();
    cfg.links[2].origin.as_mut().unwrap().rotation = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(refused(&cfg), "links[3].origin");
}

#[test]
fn toml_refuses_unknown_and_missing_fields() {
    let base =
        "[[links]]\ndh = { a = 0.3 }\nmass = 1.0\ncom = [0, 0, 0]\ninertia = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n";
    assert!(ChainConfig::from_toml(base).is_ok());
    for (text, needle) in [
        (format!("{base}massx = 2\n"), "massx"),
        (format!("gravity_vector = [0, 0, -9.81]\n{base}"), "gravity_vector"),
        (base.replace("a = 0.3", "a = 0.3, theta = 1"), "theta"),
        (base.replace("mass = 1.0\n", ""), "mass"),
        (base.replace("inertia = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]", "inertia = [1, 1, 1]"), "inertia"),
        (format!("convention = \"craig\"\n{base}"), "craig"),
    ] {
        let err = ChainConfig::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains(needle), "{needle}: {err}");
    }
    let err = ChainConfig::from_toml("links = []\n").unwrap_err();
    assert_eq!(err.field(), Some("links"), "{err}");
}

const LINK: &str =
    r#"<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>"#;

fn arm(joints: &str, links: &[&str]) -> String {
    let mut s = String::from("<robot name=\"t\">\n");
    for l in links {
        s += &format!("<link name=\"{l}\">{LINK}</link>\n");
    }
    s + joints + "</robot>"
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        "<joint name=\"{name}\" type=\"{kind}\"><parent link=\"{parent}\"/><child link=\"{child}\"/><axis xyz=\"0 0 1\"/></joint>\n"
    )
}

/// Every malformed URDF is refused, its error naming the element (joint or link name) or, for
/// broken XML, the position.
#[test]
fn every_bad_urdf_is_refused_by_element() {
    let ok = arm(&(joint("j1", "revolute", "a", "b") + &joint("j2", "continuous", "b", "c")), &["a", "b", "c"]);
    assert_eq!(ChainConfig::from_urdf(&ok, None).unwrap().n_joints(), 2);
    let cases: Vec<(String, &str)> = vec![
        (arm(&(joint("j1", "revolute", "a", "b") + &joint("slide", "prismatic", "b", "c")), &["a", "b", "c"]), "joint \"slide\" type"),
        (arm(&joint("free", "floating", "a", "b"), &["a", "b"]), "joint \"free\" type"),
        (arm(&joint("flat", "planar", "a", "b"), &["a", "b"]), "joint \"flat\" type"),
        (arm(&joint("odd", "ball", "a", "b"), &["a", "b"]), "joint \"odd\" type"),
        (
            "<robot><link name=\"a\"/><link name=\"b\"/><joint name=\"j\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint></robot>".into(),
            "link \"b\"",
        ),
        (
            arm(&(joint("j1", "revolute", "a", "b") + &joint("j2", "revolute", "a", "c")), &["a", "b", "c"]),
            "joints \"j1\" and \"j2\"",
        ),
        (
            arm(&(joint("j1", "revolute", "a", "b") + &joint("j2", "revolute", "b", "c") + &joint("j3", "revolute", "a", "c")), &["a", "b", "c"]),
            "link \"c\"",
        ),
        (
            arm(&(joint("j1", "revolute", "a", "b") + &joint("j2", "revolute", "b", "c") + &joint("j3", "revolute", "c", "b")), &["a", "b", "c"]),
            "link \"b\"",
        ),
        (arm(&(joint("j1", "revolute", "a", "b") + &joint("j2", "revolute", "c", "d")), &["a", "b", "c", "d"]), "URDF robot"),
        (arm(&joint("j1", "revolute", "a", "nowhere"), &["a", "b"]), "joint \"j1\" <child>"),
        (arm(&joint("j1", "fixed", "a", "b"), &["a", "b"]), "URDF robot"),
        ("<robot><link name=\"a\"></robot>".into(), "XML"),
        ("<robt/>".into(), "URDF root element"),
        (ok.replace("axis xyz=\"0 0 1\"", "axis xyz=\"0 0\""), "<axis> xyz"),
        (ok.replace("mass value=\"1\"", "mass value=\"heavy\""), "<mass> value"),
        (ok.replace("ixx=\"0.01\"", "ixx=\"0.05\""), "joint \"j1\" link"),
        (ok.replace("axis xyz=\"0 0 1\"", "axis xyz=\"0 0 0\""), "joint \"j1\" link"),
    ];
    for (text, needle) in cases {
        let err = ChainConfig::from_urdf(&text, None).unwrap_err().to_string();
        assert!(err.contains(needle), "expected {needle:?} in: {err}\n{text}");
    }
    // 8 moving joints: refused as too many links.
    let names = ["a", "b", "c", "d", "e", "f", "g", "h", "i"];
    let joints: String = (0..8).map(|k| joint(&format!("j{k}"), "revolute", names[k], names[k + 1])).collect();
    let err = ChainConfig::from_urdf(&arm(&joints, &names), None).unwrap_err().to_string();
    assert!(err.contains("8 links") && err.contains("1..=7"), "{err}");
    // A named tip picks one branch of a tree; a moving joint off it is refused.
    let tree = arm(
        &(joint("j1", "revolute", "a", "b") + &joint("j2", "revolute", "b", "c") + &joint("j3", "revolute", "b", "d")),
        &["a", "b", "c", "d"],
    );
    assert_eq!(ChainConfig::from_urdf(&tree, Some("b")).unwrap().n_joints(), 1);
    let err = ChainConfig::from_urdf(&tree, Some("c")).unwrap_err().to_string();
    assert!(err.contains("joint \"j3\""), "{err}");
}

#[test]
fn urdf_files_are_read_with_a_bound() {
    let dir = std::env::temp_dir().join(format!("funnelbot-chain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("two_link.urdf");
    std::fs::write(&path, two_link_urdf()).unwrap();
    assert_eq!(Chain::from_urdf_file(&path, None).unwrap().n_joints(), 2);
    let err = Chain::from_urdf_file(&dir, None).unwrap_err().to_string();
    assert!(err.contains("not a regular file"), "{err}");
    let err = Chain::from_urdf_file(&dir.join("missing.urdf"), None).unwrap_err().to_string();
    assert!(err.contains("missing.urdf"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn slices_become_joint_vectors_only_at_the_right_length() {
    let chain = Chain::preset("puma560").unwrap();
    assert!(chain.vector("q", &[0.0; 6]).is_ok());
    let err = chain.vector("q", &[0.0; 5]).unwrap_err().to_string();
    assert!(err.contains("`q`") && err.contains("5 values") && err.contains("6 (one per joint)"), "{err}");
    let err = chain.vector("dq", &[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]).unwrap_err();
    assert_eq!(err.field(), Some("dq[3]"));
}

/// PUMA 560 at the zero pose against the Robotics Toolbox's printed results for the same
/// parameters (`p560.gravload(qz)` and the diagonal of `p560.inertia(qz)`, 4 decimals, rotor
/// inertia included).
#[test]
fn puma560_at_the_zero_pose_matches_the_toolbox_printout() {
    let chain = Chain::preset("puma560").unwrap();
    let qz = JointVector::zeros();
    let g = chain.gravity(&qz);
    let m = chain.mass_matrix(&qz);
    let want_g = [0.0, 37.4837, 0.2489, 0.0, 0.0, 0.0];
    let want_m = [3.9611, 4.4566, 0.9387, 0.1924, 0.1713, 0.1941];
    for i in 0..6 {
        assert!((g[i] - want_g[i]).abs() <= 5e-5, "G[{}] = {}", i + 1, g[i]);
        assert!((m[(i, i)] - want_m[i]).abs() <= 5e-5, "M[{0}][{0}] = {1}", i + 1, m[(i, i)]);
    }
}

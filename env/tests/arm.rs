//! The n-joint closed loop (`funnelbot_env::arm`): on the 2-link chain it is the 2-link loop
//! (every paper preset and hostile variants, to 1e-9 rad over whole rollouts), it runs the
//! 6- and 5-joint presets inside their funnels, and every length mismatch is refused naming the
//! field and the length expected.

use funnelbot_env::arm::{ARM_PRESET_NAMES, ArmConfig, ArmController, ArmSim, simulate_arm};
use funnelbot_env::{Layers, Resolved, simulate};

fn resolved(preset: &str, sets: &[&str]) -> Resolved {
    let mut l = Layers::preset(preset).unwrap();
    for s in sets {
        l.set(s).unwrap();
    }
    l.build().unwrap()
}

/// The 2-link loop and the arm loop on its chain: the same trajectory to 1e-9 rad at every
/// logged tick, the same breach (joint and tick) and torque metrics to 1e-9 relative.
fn agree(preset: &str, sets: &[&str]) {
    let cfg = resolved(preset, sets);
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

/// An arm of n identical links moving in a horizontal plane (joint axes along z and gravity: the
/// inertial coupling of n links, no weight to hold), as `arm.toml` text, with PCC on every joint.
fn planar_arm(n: usize, gear_ratio: f64, rotor_inertia: f64) -> ArmConfig {
    let list = |v: f64| format!("[{}]", vec![format!("{v:?}"); n].join(", "));
    let mut text = String::from("[chain]\ngravity = [0.0, 0.0, -9.81]\nreflect_rotor_inertia = true\n");
    for _ in 0..n {
        text += "[[chain.links]]\ndh = { a = 0.2 }\nmass = 1.0\ncom = [-0.1, 0.0, 0.0]\n\
                 inertia = [[0.002, 0.0, 0.0], [0.0, 0.004, 0.0], [0.0, 0.0, 0.004]]\n\
                 viscous_friction = 0.1\n";
        text += &format!("gear_ratio = {gear_ratio:?}\nrotor_inertia = {rotor_inertia:?}\n");
    }
    text += &format!(
        "[controller]\nkind = \"pcc\"\nc = {c}\nk = {k}\nadaptation = {{ gamma = 1.0, eta = 0.001, eta_sigma = 0.2, eta_sigma_prime = 0.1 }}\n\
         [funnel]\nkind = \"symmetric\"\nrho0 = {r0}\nrho_inf = {ri}\ndecay = {d}\n\
         [reference]\nkind = \"sine\"\namplitude = {a}\nomega = {w}\noffset = {o}\n\
         [initial]\nerror = {e}\n[sim]\nduration = 3.0\n",
        c = list(5.0),
        k = list(20.0),
        r0 = list(0.2),
        ri = list(0.02),
        d = list(1.0),
        a = list(0.2),
        w = list(2.0),
        o = list(0.3),
        e = list(0.05),
    );
    ArmConfig::from_toml(&text).unwrap()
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

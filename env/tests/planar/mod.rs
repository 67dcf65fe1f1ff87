//! A test arm shared by the arm loop's tests (`arm.rs`) and the batched engine's (`arm_batch.rs`):
//! n identical geared links in a horizontal plane, PCC on every joint.

use funnelbot_env::arm::ArmConfig;

/// An arm of n identical links moving in a horizontal plane (joint axes along z and gravity: the
/// inertial coupling of n links, no weight to hold), as `arm.toml` text, with PCC on every joint.
pub fn planar_arm(n: usize, gear_ratio: f64, rotor_inertia: f64) -> ArmConfig {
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

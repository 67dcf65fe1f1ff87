//! Bad input: one test per validation rule. Each starts from a valid preset, applies
//! `key.path=value` overrides as a user would (`--set`), and checks that `build()` fails with an
//! error whose `field()` names the offending field and whose message shows the value and the
//! allowed range. Schema errors (unknown keys, wrong types, unknown presets) are `Error::Parse`
//! or `Error::UnknownPreset` and name the culprit in the message.

use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::{Config, Error, Layers, Mode, Resolved, presets};

const PCC: &str = "paper-sim-pcc-k5";
const SMC: &str = "paper-sim-smc-k5";
const FSMC: &str = "paper-sim-fsmc-k5";
/// Sampled 1 kHz with the DC motor.
const SAMPLED: &str = "paper-exp-sine-pcc";
const CIRCLE: &str = "paper-exp-circle-pcc";
const ASYM: &str = "paper-exp-asym-pcc";

/// `preset` with the overrides applied, resolved and validated.
fn build(preset: &str, sets: &[&str]) -> Result<Resolved, Error> {
    let mut layers = Layers::preset(preset)?;
    for s in sets {
        layers.set(s)?;
    }
    layers.build()
}

/// The build fails with `InvalidField` on `field`, and the message reads
/// "invalid `field` = {value}: expected …{range}…".
fn expect_invalid(preset: &str, sets: &[&str], field: &str, value: &str, range: &str) {
    assert!(build(preset, &[]).is_ok(), "the base preset {preset} must build");
    let err = match build(preset, sets) {
        Ok(_) => panic!("{preset} with {sets:?} was accepted; expected an error on `{field}`"),
        Err(e) => e,
    };
    assert!(matches!(err, Error::InvalidField { .. }), "{sets:?}: expected InvalidField, got {err:?}");
    assert_eq!(err.field(), Some(field), "{sets:?}: {err}");
    let msg = err.to_string();
    assert!(msg.contains(&format!("`{field}` = {value}:")), "{sets:?}: message lacks the value {value}: {msg}");
    assert!(msg.contains(range), "{sets:?}: message lacks the allowed range `{range}`: {msg}");
}

/// The build fails with `Error::Parse` whose message contains every one of `needles`.
fn expect_parse(preset: &str, sets: &[&str], needles: &[&str]) {
    let err = match build(preset, sets) {
        Ok(_) => panic!("{preset} with {sets:?} was accepted; expected a parse error"),
        Err(e) => e,
    };
    assert!(matches!(err, Error::Parse { .. }), "{sets:?}: expected Error::Parse, got {err:?}");
    assert_eq!(err.field(), None);
    let msg = err.to_string();
    for n in needles {
        assert!(msg.contains(n), "{sets:?}: message does not mention `{n}`: {msg}");
    }
}

/// The build fails with `InitialErrorOutsideFunnel` for `joint` of `funnel`.
fn expect_outside(preset: &str, sets: &[&str], joint: usize, funnel: &str, error: &str, bound: &str) {
    let err = match build(preset, sets) {
        Ok(_) => panic!("{preset} with {sets:?} was accepted; expected InitialErrorOutsideFunnel"),
        Err(e) => e,
    };
    match &err {
        Error::InitialErrorOutsideFunnel { joint: j, funnel: f, .. } => {
            assert_eq!((*j, f.as_str()), (joint, funnel), "{err}");
        }
        other => panic!("{sets:?}: expected InitialErrorOutsideFunnel, got {other:?}"),
    }
    assert_eq!(err.field(), Some("initial.error"));
    let msg = err.to_string();
    for n in [format!("joint {joint} is {error} rad"), format!("`{funnel}`"), format!("bound {bound} rad")] {
        assert!(msg.contains(&n), "{sets:?}: message lacks `{n}`: {msg}");
    }
}

macro_rules! rejects {
    ($($(#[$m:meta])* $name:ident: $preset:expr, [$($set:expr),+ $(,)?] => $field:expr, $value:expr, $range:expr;)+) => {
        $(
            $(#[$m])*
            #[test]
            fn $name() {
                expect_invalid($preset, &[$($set),+], $field, $value, $range);
            }
        )+
    };
}

// ---------------------------------------------------------------------------------------------
// Funnels (funnel.rs): 0 < ρ∞ ≤ ρ0 < ∞, a > 0, for `[funnel]` and `controller.funnel`
// ---------------------------------------------------------------------------------------------

rejects! {
    /// ρ∞ = 0 is not a funnel (the error would have to vanish).
    funnel_rho_inf_zero: PCC, ["funnel.rho_inf=[0.0, 0.01]"] => "funnel.rho_inf[1]", "0", "> 0";
    /// ρ∞ < 0 on joint 2.
    funnel_rho_inf_negative: PCC, ["funnel.rho_inf=[0.01, -0.01]"] => "funnel.rho_inf[2]", "-0.01", "> 0";
    /// ρ∞ > ρ0: the error names ρ0 and the ρ∞ it must reach.
    funnel_rho_inf_above_rho0: PCC, ["funnel.rho_inf=[0.3, 0.01]"] => "funnel.rho0[1]", "0.25", "≥ rho_inf[1] = 0.3";
    /// ρ0 = ∞.
    funnel_rho0_infinite: PCC, ["funnel.rho0=[0.25, inf]"] => "funnel.rho0[2]", "inf", "finite";
    /// a = 0: the funnel never shrinks.
    funnel_decay_zero: PCC, ["funnel.decay=[1.0, 0.0]"] => "funnel.decay[2]", "0", "> 0";
    /// a < 0: the funnel would widen.
    funnel_decay_negative: PCC, ["funnel.decay=[-1.0, 1.0]"] => "funnel.decay[1]", "-1", "> 0";
    /// Asymmetric funnels name the side.
    funnel_asymmetric_lower_decay: ASYM, ["funnel.lower.decay=[1.0, -2.0]"] => "funnel.lower.decay[2]", "-2", "> 0";
    /// Asymmetric upper side, ρ∞ > ρ0.
    funnel_asymmetric_upper_rho_inf_above_rho0: ASYM, ["funnel.upper.rho_inf=[0.06, 0.008]"]
        => "funnel.upper.rho0[1]", "0.05", "≥ rho_inf[1] = 0.06";
    /// The PCC's own funnel is validated under its own path.
    controller_funnel_rho_inf_zero: PCC, [
        "controller.funnel={ kind = \"symmetric\", rho0 = [0.25, 0.25], rho_inf = [0.0, 0.01], decay = [1.0, 1.0] }"
    ] => "controller.funnel.rho_inf[1]", "0", "> 0";
    /// controller.funnel with a non-positive decay.
    controller_funnel_decay_zero: PCC, [
        "controller.funnel={ kind = \"symmetric\", rho0 = [0.25, 0.25], rho_inf = [0.01, 0.01], decay = [1.0, 0.0] }"
    ] => "controller.funnel.decay[2]", "0", "> 0";
}

/// |e(0)| ≥ F(0) for the spec funnel: the error variable is undefined there.
#[test]
fn initial_error_outside_spec_funnel() {
    expect_outside(PCC, &["initial.error=[-0.3, 0.05]"], 1, "funnel", "-0.3", "0.25");
}

/// |e(0)| = F(0) exactly is outside too (the requirement is strict).
#[test]
fn initial_error_on_spec_funnel_boundary() {
    expect_outside(PCC, &["initial.error=[0.0, 0.25]"], 2, "funnel", "0.25", "0.25");
}

/// Asymmetric spec funnel: e(0) ≥ 0 is checked against F_p(0), e(0) < 0 against F_n(0).
#[test]
fn initial_error_uses_the_side_of_the_asymmetric_funnel() {
    // Joint 1: F_p(0) = 0.05, F_n(0) = 0.2.
    expect_outside(ASYM, &["initial.error=[0.06, 0.0]"], 1, "funnel", "0.06", "0.05");
    assert!(build(ASYM, &["initial.error=[-0.15, 0.0]"]).is_ok(), "−0.15 lies inside F_n,1(0) = 0.2");
    // Joint 2: F_p(0) = 0.2, F_n(0) = 0.05.
    expect_outside(ASYM, &["initial.error=[0.0, -0.06]"], 2, "funnel", "-0.06", "0.05");
}

/// |e(0)| ≥ F(0) for a PCC `controller.funnel` narrower than the spec.
#[test]
fn initial_error_outside_controller_funnel() {
    let narrow =
        "controller.funnel={ kind = \"symmetric\", rho0 = [0.04, 0.25], rho_inf = [0.01, 0.01], decay = [1.0, 1.0] }";
    expect_outside(PCC, &[narrow], 1, "controller.funnel", "-0.05", "0.04");
}

// ---------------------------------------------------------------------------------------------
// Controllers (controller.rs)
// ---------------------------------------------------------------------------------------------

rejects! {
    /// PCC c ≤ 0.
    pcc_c_zero: PCC, ["controller.c=[0.0, 5.0]"] => "controller.c[1]", "0", "> 0";
    /// PCC k < 0.
    pcc_k_negative: PCC, ["controller.k=[5.0, -1.0]"] => "controller.k[2]", "-1", "> 0";
    /// SMC c < 0.
    smc_c_negative: SMC, ["controller.c=[-5.0, 5.0]"] => "controller.c[1]", "-5", "> 0";
    /// SMC k = 0.
    smc_k_zero: SMC, ["controller.k=[5.0, 0.0]"] => "controller.k[2]", "0", "> 0";
    /// SMC switching gain γ_s < 0.
    smc_switching_gain_negative: SMC, ["controller.switching_gain=[-0.1, 0.0]"]
        => "controller.switching_gain[1]", "-0.1", "≥ 0";
    /// SMC boundary layer φ = 0 (sat(r/φ) undefined).
    smc_boundary_layer_zero: SMC, ["controller.boundary_layer=[0.01, 0.0]"] => "controller.boundary_layer[2]", "0", "> 0";
    /// FSMC γ = 1 (needs 1 < γ < 2).
    fsmc_gamma_one: FSMC, ["controller.gamma=[1.0, 1.6666666666666667]"] => "controller.gamma[1]", "1", "in (1, 2)";
    /// FSMC γ = 2.
    fsmc_gamma_two: FSMC, ["controller.gamma=[1.6666666666666667, 2.0]"] => "controller.gamma[2]", "2", "in (1, 2)";
    /// FSMC γ below 1.
    fsmc_gamma_below_one: FSMC, ["controller.gamma=[0.5, 1.5]"] => "controller.gamma[1]", "0.5", "in (1, 2)";
    /// FSMC ζ = 0 (needs 0 < ζ < 1).
    fsmc_zeta_zero: FSMC, ["controller.zeta=[0.0, 0.5]"] => "controller.zeta[1]", "0", "in (0, 1)";
    /// FSMC ζ = 1.
    fsmc_zeta_one: FSMC, ["controller.zeta=[0.5, 1.0]"] => "controller.zeta[2]", "1", "in (0, 1)";
    /// FSMC ζ > 1.
    fsmc_zeta_above_one: FSMC, ["controller.zeta=[1.5, 0.5]"] => "controller.zeta[1]", "1.5", "in (0, 1)";
    /// FSMC β ≤ 0.
    fsmc_beta_zero: FSMC, ["controller.beta=[0.0, 1.0]"] => "controller.beta[1]", "0", "> 0";
    /// FSMC k1 ≤ 0.
    fsmc_k1_negative: FSMC, ["controller.k1=[5.0, -5.0]"] => "controller.k1[2]", "-5", "> 0";
    /// FSMC k2 < 0.
    fsmc_k2_negative: FSMC, ["controller.k2=[-1.0, 1.0]"] => "controller.k2[1]", "-1", "≥ 0";
    /// Adaptation Γ < 0.
    adaptation_gamma_negative: PCC, ["controller.adaptation.gamma=-0.1"] => "controller.adaptation.gamma", "-0.1", "≥ 0";
    /// Adaptation η′ < 0.
    adaptation_eta_negative: PCC, ["controller.adaptation.eta=-0.001"] => "controller.adaptation.eta", "-0.001", "≥ 0";
    /// Adaptation η_σ < 0.
    adaptation_eta_sigma_negative: SMC, ["controller.adaptation.eta_sigma=-1.0"]
        => "controller.adaptation.eta_sigma", "-1", "≥ 0";
    /// Adaptation η′_σ < 0.
    adaptation_eta_sigma_prime_negative: FSMC, ["controller.adaptation.eta_sigma_prime=-1.0"]
        => "controller.adaptation.eta_sigma_prime", "-1", "≥ 0";
    /// ς = 0 makes r/(|r| + ς) singular at r = 0.
    adaptation_varsigma_zero: PCC, ["controller.adaptation.varsigma=0.0"] => "controller.adaptation.varsigma", "0", "> 0";
    /// σ̂(0) < 0.
    adaptation_sigma_hat0_negative: PCC, ["controller.adaptation.sigma_hat0=-0.5"]
        => "controller.adaptation.sigma_hat0", "-0.5", "≥ 0";
    /// M_n ≤ 0.
    nominal_inertia_zero: PCC, ["controller.nominal_inertia=[0.0, 0.1]"] => "controller.nominal_inertia[1]", "0", "> 0";
    /// RBF grid larger than 64 per input.
    rbf_size_too_large: PCC, ["controller.rbf.size=[65, 5]"] => "controller.rbf.size", "[65, 5]", "1..=64";
    /// Explicit grid layout with a zero width.
    rbf_grid_width_zero: PCC, [
        "controller.rbf.joints=[{ kind = \"grid\", centres_q = [0.0], centres_dq = [0.0], width_q = 0.0, width_dq = 1.0 }, \
         { kind = \"grid\", centres_q = [0.0], centres_dq = [0.0], width_q = 1.0, width_dq = 1.0 }]"
    ] => "controller.rbf.joints[1].width_q", "0", "> 0";
    /// Explicit points layout with fewer widths than centres.
    rbf_points_width_count: PCC, [
        "controller.rbf.joints=[{ kind = \"grid\", centres_q = [0.0], centres_dq = [0.0], width_q = 1.0, width_dq = 1.0 }, \
         { kind = \"points\", centres = [[0.0, 0.0], [1.0, 0.0]], widths = [[1.0, 1.0]] }]"
    ] => "controller.rbf.joints[2].widths", "1 entries", "one [σ_q, σ_dq] per centre (2 centres";
}

/// A zero-sized RBF grid is reported as a config error (it must not panic in the resolver).
#[test]
fn rbf_size_zero() {
    let result = std::panic::catch_unwind(|| build(PCC, &["controller.rbf.size=[0, 5]"]));
    assert!(result.is_ok(), "building with controller.rbf.size = [0, 5] panicked");
    expect_invalid(PCC, &["controller.rbf.size=[0, 5]"], "controller.rbf.size", "[0, 5]", "1..=64");
}

/// open_loop without a torque table (the table is loaded by the caller, never from TOML).
#[test]
fn open_loop_without_table() {
    expect_invalid(PCC, &["controller.kind=open_loop"], "controller.torque_table", "\"\"", "at least one row");
    expect_invalid(
        PCC,
        &["controller={ kind = \"open_loop\", torque_table = \"tau.csv\" }"],
        "controller.torque_table",
        "\"tau.csv\"",
        "at least one row",
    );
}

/// open_loop tables set through the API: times strictly increasing and every entry finite.
#[test]
fn open_loop_table_rows() {
    let base = Config::preset(PCC).expect("preset builds");
    let with = |samples: Vec<[f64; 3]>| {
        base.edit(|c| c.controller = ControllerConfig::OpenLoop { torque_table: "tau.csv".into(), samples })
    };
    assert!(with(vec![[0.0, 0.1, -0.1], [0.5, 0.0, 0.0]]).is_ok());
    let err = with(vec![[0.0, 0.0, 0.0], [0.0, 1.0, 1.0]]).expect_err("repeated t");
    assert_eq!(err.field(), Some("controller.torque_table row 2 t"));
    assert!(err.to_string().contains("strictly greater than the previous t = 0"), "{err}");
    let err = with(vec![[0.0, f64::NAN, 0.0]]).expect_err("NaN torque");
    assert_eq!(err.field(), Some("controller.torque_table row 1[2]"));
    assert!(err.to_string().contains("= NaN:"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// `[sim]` and `[initial]` (config.rs)
// ---------------------------------------------------------------------------------------------

rejects! {
    /// duration = 0.
    duration_zero: PCC, ["sim.duration=0.0"] => "sim.duration", "0", "> 0";
    /// duration < 0.
    duration_negative: SAMPLED, ["sim.duration=-1.0"] => "sim.duration", "-1", "> 0";
    /// sample_period = 0 in sampled mode.
    sample_period_zero: SAMPLED, ["sim.sample_period=0.0"] => "sim.sample_period", "0", "> 0";
    /// sample_period < 0 (checked in continuous mode too).
    sample_period_negative: PCC, ["sim.sample_period=-0.001"] => "sim.sample_period", "-0.001", "> 0";
    /// sample_period longer than the run.
    sample_period_above_duration: SAMPLED, ["sim.sample_period=20.0"] => "sim.sample_period", "20", "≤ sim.duration = 10";
    /// substeps = 0.
    substeps_zero: SAMPLED, ["sim.substeps=0"] => "sim.substeps", "0", "1..=10000";
    /// substeps above 10 000.
    substeps_too_many: SAMPLED, ["sim.substeps=10001"] => "sim.substeps", "10001", "1..=10000";
    /// log_period < 0.
    log_period_negative: PCC, ["sim.log_period=-0.01"] => "sim.log_period", "-0.01", "≥ 0";
    /// log_period not a whole multiple of sample_period (1.5 T_s).
    log_period_not_multiple: SAMPLED, ["sim.log_period=0.0015"]
        => "sim.log_period", "0.0015", "0 or a whole multiple of sim.sample_period = 0.001";
    /// log_period shorter than sample_period.
    log_period_below_sample_period: SAMPLED, ["sim.log_period=0.0005"]
        => "sim.log_period", "0.0005", "whole multiple of sim.sample_period = 0.001";
    /// rtol = 0.
    rtol_zero: PCC, ["sim.rtol=0.0"] => "sim.rtol", "0", "> 0";
    /// atol < 0.
    atol_negative: PCC, ["sim.atol=-1e-10"] => "sim.atol", "-0.0000000001", "> 0";
    /// max_step = 0.
    max_step_zero: PCC, ["sim.max_step=0.0"] => "sim.max_step", "0", "> 0";
    /// min_step ≥ max_step.
    min_step_above_max_step: PCC, ["sim.min_step=0.1"] => "sim.min_step", "0.1", "in (0, 0.01)";
    /// min_step = 0.
    min_step_zero: PCC, ["sim.min_step=0.0"] => "sim.min_step", "0", "in (0, 0.01)";
    /// max_velocity ≤ 0.
    max_velocity_zero: PCC, ["sim.max_velocity=0.0"] => "sim.max_velocity", "0", "> 0";
    /// violation_margin = 1 (needs 0 ≤ m < 1).
    violation_margin_one: PCC, ["sim.violation_margin=1.0"] => "sim.violation_margin", "1", "in [0, 1)";
    /// violation_margin < 0.
    violation_margin_negative: PCC, ["sim.violation_margin=-0.1"] => "sim.violation_margin", "-0.1", "in [0, 1)";
    /// An encoder is a sampled device: not allowed in continuous mode.
    encoder_in_continuous_mode: PCC, ["sensor={ kind = \"encoder\", resolution = 0.0001, velocity_cutoff_hz = 50.0 }"]
        => "sensor.kind", "encoder", "`exact` in continuous mode";
    /// Non-finite initial error.
    initial_error_infinite: PCC, ["initial.error=[inf, 0.0]"] => "initial.error[1]", "inf", "a finite number";
    /// Non-finite initial velocity.
    initial_velocity_nan: PCC, ["initial.velocity=[0.0, nan]"] => "initial.velocity[2]", "NaN", "a finite number";
}

/// A log_period that is a whole multiple up to floating-point rounding (0.003 / 0.001 =
/// 2.9999999999999996) is accepted.
#[test]
fn log_period_multiple_up_to_rounding_is_accepted() {
    for lp in ["0.003", "0.007", "0.1", "0.0"] {
        let set = format!("sim.log_period={lp}");
        assert!(build(SAMPLED, &[&set]).is_ok(), "{set} rejected");
    }
}

// ---------------------------------------------------------------------------------------------
// Plant (plant.rs)
// ---------------------------------------------------------------------------------------------

rejects! {
    /// Negative link mass.
    plant_mass_negative: PCC, ["plant.mass=[-1.0, 2.27]"] => "plant.mass[1]", "-1", "> 0";
    /// Zero link mass.
    plant_mass_zero: PCC, ["plant.mass=[2.25, 0.0]"] => "plant.mass[2]", "0", "> 0";
    /// Zero link length.
    plant_length_zero: PCC, ["plant.length=[0.221, 0.0]"] => "plant.length[2]", "0", "> 0";
    /// Centre of mass beyond the link.
    plant_com_beyond_link: PCC, ["plant.com=[0.3, 0.152]"] => "plant.com[1]", "0.3", "in [0, 0.221]";
    /// Negative inertia.
    plant_inertia_negative: PCC, ["plant.inertia=[0.0172, -0.01]"] => "plant.inertia[2]", "-0.01", "≥ 0";
    /// Negative viscous friction.
    plant_viscous_friction_negative: PCC, ["plant.viscous_friction=[-0.1, 0.1]"] => "plant.viscous_friction[1]", "-0.1", "≥ 0";
    /// Negative Coulomb friction.
    plant_coulomb_friction_negative: PCC, ["plant.coulomb_friction=[0.5, -0.5]"] => "plant.coulomb_friction[2]", "-0.5", "≥ 0";
    /// Zero gear ratio.
    plant_gear_ratio_zero: PCC, ["plant.gear_ratio=[0.0, 65.5]"] => "plant.gear_ratio[1]", "0", "> 0";
    /// Negative mass perturbation factor.
    plant_perturbation_mass_negative: PCC, ["plant.perturbation.mass=[1.0, -0.5]"] => "plant.perturbation.mass[2]", "-0.5", "> 0";
    /// Zero inertia perturbation factor.
    plant_perturbation_inertia_zero: PCC, ["plant.perturbation.inertia=[0.0, 1.0]"] => "plant.perturbation.inertia[1]", "0", "> 0";
    /// Negative friction perturbation factor.
    plant_perturbation_friction_negative: PCC, ["plant.perturbation.friction=[1.0, -1.0]"]
        => "plant.perturbation.friction[2]", "-1", "≥ 0";
    /// Negative gravity.
    plant_gravity_negative: PCC, ["plant.gravity=-9.81"] => "plant.gravity", "-9.81", "≥ 0";
    /// Zero Coulomb smoothing (tanh(q̇/0)).
    plant_coulomb_smoothing_zero: PCC, ["plant.coulomb_smoothing=0.0"] => "plant.coulomb_smoothing", "0", "> 0";
    /// Negative payload.
    plant_payload_negative: PCC, ["plant.payload=-0.5"] => "plant.payload", "-0.5", "≥ 0";
    /// Negative rotor inertia.
    plant_rotor_inertia_negative: PCC, ["plant.rotor_inertia=-3e-6"] => "plant.rotor_inertia", "-0.000003", "≥ 0";
}

// ---------------------------------------------------------------------------------------------
// References (reference.rs)
// ---------------------------------------------------------------------------------------------

rejects! {
    /// Circle radius too large for the workspace (|Y| would exceed L1 + L2).
    circle_radius_too_large: CIRCLE, ["reference.radius=0.35"] => "reference.radius", "0.35", "reachable annulus";
    /// Circle passing (nearly) through the shoulder, where J is singular (L1 = L2).
    circle_through_the_shoulder: CIRCLE, ["reference.radius=0.1413"] => "reference.radius", "0.1413", "reachable annulus";
    /// Circle radius = 0.
    circle_radius_zero: CIRCLE, ["reference.radius=0.0"] => "reference.radius", "0", "> 0";
    /// Non-finite circle centre.
    circle_centre_nan: CIRCLE, ["reference.centre=[nan, -0.1]"] => "reference.centre[1]", "NaN", "a finite number";
    /// Non-finite sine amplitude.
    sine_amplitude_infinite: PCC, ["reference.amplitude=[0.1, inf]"] => "reference.amplitude[2]", "inf", "a finite number";
    /// Non-finite sine rate.
    sine_omega_nan: PCC, ["reference.omega=[nan, 1.0]"] => "reference.omega[1]", "NaN", "a finite number";
    /// Non-finite sine phase.
    sine_phase_nan: PCC, ["reference.phase=[0.0, nan]"] => "reference.phase[2]", "NaN", "a finite number";
    /// Non-finite sine offset.
    sine_offset_infinite: PCC, ["reference.offset=[-inf, 0.0]"] => "reference.offset[1]", "-inf", "a finite number";
    /// Point-to-point move of zero duration.
    point_to_point_move_time_zero: PCC, [
        "reference={ kind = \"point_to_point\", start = [0.0, 0.0], end = [0.1, 0.1], move_time = 0.0 }"
    ] => "reference.move_time", "0", "> 0";
    /// Point-to-point move starting before t = 0.
    point_to_point_t_start_negative: PCC, [
        "reference={ kind = \"point_to_point\", start = [0.0, 0.0], end = [0.1, 0.1], t_start = -1.0, move_time = 1.0 }"
    ] => "reference.t_start", "-1", "≥ 0";
    /// Point-to-point with a non-finite end pose.
    point_to_point_end_infinite: PCC, [
        "reference={ kind = \"point_to_point\", start = [0.0, 0.0], end = [inf, 0.1], move_time = 1.0 }"
    ] => "reference.end[1]", "inf", "a finite number";
}

/// A non-finite circle rate names `reference.omega` (the index the current code appends to
/// this scalar is tolerated here).
#[test]
fn circle_omega_nan() {
    let err = build(CIRCLE, &["reference.omega=nan"]).expect_err("NaN omega");
    let field = err.field().unwrap_or_default();
    assert!(field.starts_with("reference.omega"), "{err}");
    assert!(err.to_string().contains("NaN") && err.to_string().contains("a finite number"), "{err}");
}

/// A non-finite circle phase names `reference.phase`.
#[test]
fn circle_phase_nan() {
    expect_invalid(CIRCLE, &["reference.phase=nan"], "reference.phase", "NaN", "a finite number");
}

// ---------------------------------------------------------------------------------------------
// Actuators (actuator.rs), sensors (sensor.rs), disturbances (disturbance.rs)
// ---------------------------------------------------------------------------------------------

rejects! {
    /// Ideal actuator torque limit 0.
    ideal_torque_limit_zero: PCC, ["actuator.torque_limit=[0.0, inf]"] => "actuator.torque_limit[1]", "0", "> 0 (inf for none)";
    /// Ideal actuator torque limit NaN.
    ideal_torque_limit_nan: PCC, ["actuator.torque_limit=[5.0, nan]"] => "actuator.torque_limit[2]", "NaN", "> 0 (inf for none)";
    /// DC motor K_t = 0.
    motor_torque_constant_zero: SAMPLED, ["actuator.torque_constant=0.0"] => "actuator.torque_constant", "0", "> 0";
    /// DC motor K_b < 0.
    motor_back_emf_negative: SAMPLED, ["actuator.back_emf_constant=-0.0182"] => "actuator.back_emf_constant", "-0.0182", "≥ 0";
    /// DC motor R = 0.
    motor_resistance_zero: SAMPLED, ["actuator.resistance=0.0"] => "actuator.resistance", "0", "> 0";
    /// DC motor V_max < 0.
    motor_voltage_limit_negative: SAMPLED, ["actuator.voltage_limit=-12.0"] => "actuator.voltage_limit", "-12", "> 0";
    /// Encoder resolution 0.
    encoder_resolution_zero: SAMPLED, ["sensor={ kind = \"encoder\", resolution = 0.0, velocity_cutoff_hz = 50.0 }"]
        => "sensor.resolution", "0", "> 0";
    /// Encoder velocity cut-off < 0.
    encoder_cutoff_negative: SAMPLED, ["sensor={ kind = \"encoder\", resolution = 0.0001, velocity_cutoff_hz = -50.0 }"]
        => "sensor.velocity_cutoff_hz", "-50", "> 0";
    /// Encoder noise std < 0.
    encoder_noise_negative: SAMPLED, [
        "sensor={ kind = \"encoder\", resolution = 0.0001, velocity_cutoff_hz = 50.0, noise_std = -0.001 }"
    ] => "sensor.noise_std", "-0.001", "≥ 0";
    /// Non-finite disturbance scale.
    disturbance_scale_infinite: PCC, ["disturbance.scale=inf"] => "disturbance.scale", "inf", "a finite number";
    /// Disturbance on joint 3.
    disturbance_joint_three: PCC, ["disturbance.sines=[{ joint = 3, amplitude = 0.2, omega = 2.0 }]"]
        => "disturbance.sines[1].joint", "3", "1 or 2";
    /// Disturbance on joint 0 (joints are numbered from 1).
    disturbance_joint_zero: PCC, [
        "disturbance.sines=[{ joint = 1, amplitude = 0.2, omega = 2.0 }, { joint = 0, amplitude = 0.1, omega = 3.0 }]"
    ] => "disturbance.sines[2].joint", "0", "1 or 2";
    /// Negative noise std.
    disturbance_noise_std_negative: PCC, ["disturbance.noise={ std = [0.1, -0.1], bandwidth_hz = 10.0 }"]
        => "disturbance.noise.std[2]", "-0.1", "≥ 0";
    /// Zero noise bandwidth.
    disturbance_noise_bandwidth_zero: PCC, ["disturbance.noise={ std = [0.1, 0.1], bandwidth_hz = 0.0 }"]
        => "disturbance.noise.bandwidth_hz", "0", "> 0";
    /// Zero noise tones.
    disturbance_noise_tones_zero: PCC, ["disturbance.noise={ std = [0.1, 0.1], bandwidth_hz = 10.0, tones = 0 }"]
        => "disturbance.noise.tones", "0", "1..=4096";
}

/// A non-finite disturbance amplitude names the amplitude field of that sinusoid.
#[test]
fn disturbance_amplitude_nan() {
    expect_invalid(
        PCC,
        &["disturbance.sines=[{ joint = 1, amplitude = nan, omega = 2.0 }]"],
        "disturbance.sines[1].amplitude",
        "NaN",
        "a finite number",
    );
}

// ---------------------------------------------------------------------------------------------
// Schema: unknown keys, wrong types, unknown presets, malformed overrides
// ---------------------------------------------------------------------------------------------

/// An unknown top-level key is a parse error naming the key.
#[test]
fn unknown_top_level_key() {
    expect_parse(PCC, &["colour=1"], &["colour"]);
}

/// Unknown keys in nested tables, plain and `kind`-tagged, are parse errors naming the key.
#[test]
fn unknown_nested_keys() {
    for (set, key) in [
        ("sim.durration=5.0", "durration"),
        ("plant.masses=[1.0, 1.0]", "masses"),
        ("plant.perturbation.length=[1.0, 1.0]", "length"),
        ("initial.errors=[0.0, 0.0]", "errors"),
        ("funnel.rho_infinity=[0.01, 0.01]", "rho_infinity"),
        ("reference.amplitudes=[0.1, 0.1]", "amplitudes"),
        ("controller.gain=[5.0, 5.0]", "gain"),
        ("controller.adaptation.rate=0.1", "rate"),
        ("controller.rbf.sizes=[5, 5]", "sizes"),
        ("actuator.limit=[1.0, 1.0]", "limit"),
        ("disturbance.amplitude=1.0", "amplitude"),
        ("disturbance.sines=[{ joint = 1, amplitude = 0.2, omega = 2.0, freq = 1.0 }]", "freq"),
    ] {
        expect_parse(PCC, &[set], &[key]);
    }
    expect_parse(ASYM, &["funnel.upper.rate=[1.0, 1.0]"], &["rate"]);
    expect_parse(SAMPLED, &["actuator.inductance=0.001"], &["inductance"]);
}

/// An unknown `kind` names the bad variant.
#[test]
fn unknown_kind() {
    expect_parse(PCC, &["controller.kind=pid"], &["pid"]);
    expect_parse(PCC, &["funnel.kind=conical"], &["conical"]);
    expect_parse(PCC, &["sim.mode=realtime"], &["realtime"]);
}

/// A string where a number is expected, a number where an array is expected, a negative count.
#[test]
fn wrong_types() {
    expect_parse(PCC, &["sim.duration=ten"], &["duration", "ten"]);
    expect_parse(PCC, &["sim.duration=\"10\""], &["duration"]);
    expect_parse(PCC, &["plant.mass=2.0"], &["mass"]);
    expect_parse(SAMPLED, &["sim.substeps=-1"], &["substeps"]);
    expect_parse(PCC, &["controller.c=[5.0]"], &["c"]);
}

/// A missing required section is a parse error naming it.
#[test]
fn missing_required_section() {
    let mut layers = Layers::default();
    layers.push_toml("[sim]\nduration = 1.0\n").expect("valid TOML");
    let err = layers.build().expect_err("no reference, funnel or controller");
    assert!(matches!(err, Error::Parse { .. }), "{err:?}");
    assert!(err.to_string().contains("missing field"), "{err}");
}

/// A layer (a partial config under `layers/`) is not runnable on its own.
#[test]
fn layer_alone_does_not_build() {
    let err = Layers::preset("layers/paper-sim").expect("layer exists").build().expect_err("no controller");
    assert!(err.to_string().contains("controller"), "{err}");
    assert!(!presets::names().contains(&"layers/paper-sim"), "layers are not listed as presets");
}

/// An unknown preset is `UnknownPreset`, naming it and listing the known ones.
#[test]
fn unknown_preset() {
    for err in [
        Layers::preset("paper-sim-pid-k5").map(|_| ()).expect_err("unknown preset"),
        Config::preset("paper-sim-pid-k5").map(|_| ()).expect_err("unknown preset"),
    ] {
        assert!(matches!(err, Error::UnknownPreset { what: "preset", .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("`paper-sim-pid-k5`") && msg.contains("paper-sim-pcc-k5"), "{msg}");
    }
}

/// `extends` of an unknown preset is `UnknownPreset`; `extends` of a non-string is `InvalidField`.
#[test]
fn extends_unknown_preset() {
    let err = Config::from_toml("extends = \"no-such-preset\"\n").expect_err("unknown base");
    assert!(matches!(err, Error::UnknownPreset { what: "preset", .. }), "{err:?}");
    assert!(err.to_string().contains("no-such-preset"), "{err}");
    let err = Config::from_toml("extends = 5\n").expect_err("non-string base");
    assert_eq!(err.field(), Some("extends"), "{err}");
    assert!(err.to_string().contains("= 5:") && err.to_string().contains("the name of a preset"), "{err}");
}

/// `plant.preset` of an unknown plant is `UnknownPreset` (in a file and as an override).
#[test]
fn unknown_plant_preset() {
    let err = build(PCC, &["plant.preset=scorbot-er9"]).map(|_| ()).expect_err("unknown plant");
    assert!(matches!(err, Error::UnknownPreset { what: "plant preset", .. }), "{err:?}");
    assert!(err.to_string().contains("scorbot-er9") && err.to_string().contains("scorbot-er4u"), "{err}");
    let err =
        Config::from_toml("extends = \"paper-sim-pcc-k5\"\n[plant]\npreset = \"nope\"\n").expect_err("unknown plant");
    assert!(matches!(err, Error::UnknownPreset { .. }), "{err:?}");
    let er4u = build(PCC, &["plant.preset=scorbot-er4u"]).expect("known plant preset");
    assert_eq!(er4u.plant, funnelbot_env::plant::PlantConfig::scorbot_er4u());
}

/// Malformed overrides and malformed TOML are parse errors.
#[test]
fn malformed_overrides_and_toml() {
    let mut layers = Layers::preset(PCC).expect("preset");
    for bad in ["sim.duration", "sim..duration=1.0", "=1.0"] {
        let err = layers.set(bad).map(|_| ()).expect_err(bad);
        assert!(matches!(err, Error::Parse { .. }), "{bad}: {err:?}");
    }
    let err = Config::from_toml("[sim\nduration = 1").expect_err("bad TOML");
    assert!(matches!(err, Error::Parse { .. }), "{err:?}");
}

// ---------------------------------------------------------------------------------------------
// Presets
// ---------------------------------------------------------------------------------------------

/// Every listed preset builds, and it is listed sorted.
#[test]
fn every_preset_builds() {
    let names = presets::names();
    assert!(names.len() >= 17, "{names:?}");
    assert!(names.windows(2).all(|w| w[0] < w[1]), "not sorted: {names:?}");
    for name in names {
        if let Err(e) = Config::preset(name) {
            panic!("preset {name} does not build: {e}");
        }
    }
}

/// Every TOML file under `env/presets/` is a built-in preset or layer with the file's text: the
/// table is generated from the folder, so a new file cannot be forgotten.
#[test]
fn every_preset_file_is_embedded() {
    fn files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("env/presets is readable") {
            let path = entry.expect("directory entry").path();
            if path.is_dir() {
                files(&path, out);
            } else if path.extension().is_some_and(|e| e == "toml") {
                out.push(path);
            }
        }
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("presets");
    let mut found = Vec::new();
    files(&root, &mut found);
    assert_eq!(found.len(), presets::all_names().len(), "files {found:?} vs embedded {:?}", presets::all_names());
    for path in found {
        let rel = path.strip_prefix(&root).expect("under env/presets").with_extension("");
        let name = rel.to_string_lossy().replace(std::path::MAIN_SEPARATOR, "/");
        let text = std::fs::read_to_string(&path).expect("preset file is readable");
        assert_eq!(presets::text(&name), Some(text.as_str()), "{name} is not embedded with its file's text");
        assert!(name.starts_with("layers/") || presets::names().contains(&name.as_str()), "{name} not runnable");
    }
}

/// The only way to a `Resolved` is `Resolved::new`, which validates: an invalid edit of a valid
/// preset is refused with the field named, and the refused config is never handed out.
#[test]
fn resolved_config_is_refused_when_invalid() {
    let base = Config::preset(PCC).expect("preset builds");
    let err = base.edit(|c| c.sim.duration = -1.0).expect_err("negative duration");
    assert_eq!(err.field(), Some("sim.duration"));
    let mut cfg = base.clone().into_inner();
    cfg.sim.substeps = 0;
    let err = Resolved::new(cfg).expect_err("zero substeps");
    assert_eq!(err.field(), Some("sim.substeps"));
    assert!(err.to_string().contains("1..=10000"), "{err}");
    let err = base
        .edit(|c| {
            c.sim.mode = Mode::Sampled;
            c.sim.log_period = 1.5e-3;
        })
        .expect_err("sampled log period not a multiple of T_s");
    assert_eq!(err.field(), Some("sim.log_period"));
    // A valid edit re-resolves: the result equals building the same change from the layers.
    let edited = base.edit(|c| c.sim.seed = 7).expect("valid edit");
    assert_eq!(edited.sim.seed, 7);
    assert_eq!(edited, build(PCC, &["sim.seed=7"]).expect("same change through the layers"));
}

/// `to_toml` of every resolved preset reloads with `from_toml` to an equal config, and printing
/// that again gives the same text (resolution is idempotent).
#[test]
fn every_preset_round_trips_through_toml() {
    for name in presets::names() {
        let cfg = Config::preset(name).expect("preset builds");
        let text = cfg.to_toml();
        let back = Config::from_toml(&text).unwrap_or_else(|e| panic!("{name}: reloading to_toml fails: {e}\n{text}"));
        assert!(back == cfg, "{name}: round trip changed the config\n{text}");
        assert_eq!(back.to_toml(), text, "{name}: second print differs");
    }
}

/// One grammar of config paths: an override may end in a 1-based index and then sets that element
/// of an array the layers hold; an index out of range or a key that is not there is refused naming
/// the path, never turned into a new key.
#[test]
fn an_indexed_override_sets_one_array_element() {
    let mut layers = Layers::preset("paper-exp-sine-pcc").unwrap();
    layers.set("controller.k[2]=20").unwrap();
    let cfg = layers.build().unwrap();
    let ControllerConfig::Pcc { k, .. } = &cfg.controller else { panic!("a PCC preset") };
    assert!(k.map(f64::to_bits) == [10.0, 20.0].map(f64::to_bits), "{k:?}");
    for (bad, expected) in [
        ("controller.k[3]=1", "an index in 1..=2"),
        ("controller.k[0]=1", "1-based index"),
        ("controller.nope[1]=1", "it has no `nope` in `controller`"),
        ("controller.k[x]=1", "1-based index"),
    ] {
        let e = Layers::preset("paper-exp-sine-pcc").unwrap().set(bad).map(|_| ()).expect_err(bad).to_string();
        assert!(e.contains("`config path`") && e.contains(expected), "{bad}: {e}");
    }
}

/// The file an open-loop controller replays is named by the layers (the schema's knowledge stays
/// in env): the path when the kind is open loop, `Some("")` without one, `None` otherwise.
#[test]
fn the_torque_table_path_is_the_open_loop_controllers_only() {
    assert_eq!(Layers::preset("paper-exp-sine-pcc").unwrap().torque_table_path(), None);
    let mut l = Layers::preset("paper-exp-sine-pcc").unwrap();
    l.push_toml("[controller]\nkind = \"open_loop\"\ntorque_table = \"tau.csv\"\n").unwrap();
    assert_eq!(l.torque_table_path(), Some("tau.csv"));
    let mut l = Layers::default();
    l.push_toml("[controller]\nkind = \"open_loop\"\n").unwrap();
    assert_eq!(l.torque_table_path(), Some(""));
}

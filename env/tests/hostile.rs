//! Hostile input (issue 14): what a demanding user or an attacker hands the library. Each test
//! is one case of the issue; each expects a structured error naming the field, the value and the
//! bound, or a rollout whose outputs are all finite and whose metrics say why it ended. The
//! property tests at the end throw random dotted paths and values at the layers.

use funnelbot_env::config::path::MAX_PATH_DEPTH;
use funnelbot_env::config::{CONTINUOUS_STEPS_PER_SECOND, continuous_step_budget};
use funnelbot_env::step::{
    ActionMode, MAX_EPISODE_TICKS, MAX_TICKS_PER_STEP, MAX_TORQUE_SCALE, OBS_DIM, RewardWeights, StepRecord, StepSpec,
    Stepper,
};
use funnelbot_env::{Deviation, Error, Layers, Resolved, simulate};
use proptest::prelude::*;

const SAMPLED: &str = "paper-exp-sine-pcc";

fn build(sets: &[&str]) -> Result<Resolved, Error> {
    let mut layers = Layers::preset(SAMPLED)?;
    for s in sets {
        layers.set(s)?;
    }
    layers.build()
}

fn deep_path(n: usize) -> String {
    vec!["a"; n].join(".")
}

/// The error is a refused path depth: field `config path`, the bound in the message.
fn assert_too_deep(err: &Error) {
    assert_eq!(err.field(), Some("config path"), "{err}");
    assert!(err.to_string().contains(&format!("at most {MAX_PATH_DEPTH} keys")), "{err}");
}

// ---------------------------------------------------------------------------------------------
// Item 1: deep paths (on main each of these overflowed the stack and aborted the process)
// ---------------------------------------------------------------------------------------------

#[test]
fn a_set_path_of_50000_keys_is_refused() {
    let mut layers = Layers::preset(SAMPLED).expect("preset");
    let err = layers.set(&format!("{}=1", deep_path(50_000))).map(|_| ()).expect_err("deep path");
    assert_too_deep(&err);
    assert!(err.to_string().contains("`a.a.a.a.…` (50000 or more keys)"), "{err}");
}

/// The TOML parser bounds its own recursion; the message stays short (it quoted the 100 kB line).
#[test]
fn a_toml_file_with_a_50000_key_dotted_path_is_refused_briefly() {
    let mut layers = Layers::preset(SAMPLED).expect("preset");
    let err = layers.push_toml(&format!("{} = 1\n", deep_path(50_000))).map(|_| ()).expect_err("deep file");
    let msg = err.to_string();
    assert!(matches!(err, Error::Parse { .. }) && msg.contains("max recursion depth"), "{msg:.300}");
    assert!(msg.len() < 2000, "{} characters", msg.len());
    let err = layers.push_toml(&format!("{} = 1\n", deep_path(MAX_PATH_DEPTH + 1))).map(|_| ()).expect_err("33");
    assert_too_deep(&err);
}

#[test]
fn a_deep_table_is_refused_by_push_table() {
    let mut t = toml::Table::new();
    t.insert("x".into(), toml::Value::Integer(1));
    for _ in 0..MAX_PATH_DEPTH {
        let mut outer = toml::Table::new();
        outer.insert("a".into(), toml::Value::Table(t));
        t = outer;
    }
    let err = Layers::default().push_table(t).map(|_| ()).expect_err("33 levels");
    assert_too_deep(&err);
}

/// The bound is exact: a path of `MAX_PATH_DEPTH` keys reaches the schema (and is an unknown
/// key there), one more is refused as too deep.
#[test]
fn the_path_depth_bound_is_exact() {
    let err = build(&[&format!("{}=1", deep_path(MAX_PATH_DEPTH))]).expect_err("unknown key");
    assert!(matches!(err, Error::Parse { .. }), "{err:?}");
    assert!(err.to_string().contains("unknown field `a`"), "{err}");
    assert_too_deep(&build(&[&format!("{}=1", deep_path(MAX_PATH_DEPTH + 1))]).expect_err("too deep"));
}

// ---------------------------------------------------------------------------------------------
// Item 9: messages
// ---------------------------------------------------------------------------------------------

/// On main the rest of the value was parsed as more TOML and silently dropped.
#[test]
fn a_set_value_with_a_newline_is_refused() {
    let err = build(&["sim.duration=1\nsim.seed=5"]).expect_err("newline");
    assert_eq!(err.field(), Some("sim.duration"), "{err}");
    assert!(err.to_string().contains("no newline"), "{err}");
}

/// serde reads the tagged `controller` table without keys; the error names the full path.
#[test]
fn errors_inside_the_controller_name_the_full_path() {
    let msg = build(&["controller.k=[1,2,3]"]).expect_err("length 3").to_string();
    assert!(msg.contains("`controller.k`") && msg.contains("invalid length 3"), "{msg}");
    assert!(msg.contains("expected 2 elements"), "{msg}");

    let msg = build(&["controller.funnel.rho0=[0.1, 0.1]"]).expect_err("no kind").to_string();
    assert!(msg.contains("`controller.funnel`") && msg.contains("missing field `kind`"), "{msg}");

    let msg = build(&["controller.adaptation.gamma=\"fast\""]).expect_err("a string").to_string();
    assert!(msg.contains("`controller.adaptation.gamma`") && msg.contains("invalid type: string"), "{msg}");

    let msg = build(&["controller.kd=[1,2]"]).expect_err("unknown").to_string();
    assert!(msg.contains("`controller.kd`") && msg.contains("unknown field `kd`"), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// Item 4: a divergence ends the record; no NaN or infinity in any output
// ---------------------------------------------------------------------------------------------

fn assert_diverges_with_a_finite_trajectory(sets: &[&str]) {
    let mut all = vec!["sim.duration=1.0", "sim.log_period=0.001"];
    all.extend_from_slice(sets);
    let run = simulate(&build(&all).expect("a legal config")).expect("rollout");
    let d = run.metrics.divergence.as_ref().unwrap_or_else(|| panic!("{sets:?}: {:?}", run.metrics));
    assert!(d.t.is_finite(), "{d:?}");
    let tr = run.trajectory.expect("logged");
    assert!(!tr.t.is_empty(), "{sets:?}: the rows before the blow-up are kept");
    assert!(tr.t.iter().all(|t| t.is_finite() && *t <= d.t), "{sets:?}");
    for (name, cols) in tr.joint_columns() {
        for (j, col) in cols.iter().enumerate() {
            if name != "voltage" {
                assert_eq!(col.len(), tr.t.len(), "{name}");
            }
            assert!(col.iter().all(|x| x.is_finite()), "{sets:?}: {name}{} holds a non-finite value", j + 1);
        }
    }
}

/// A ω² overflows: the first command would be infinite, so the config is refused.
#[test]
fn a_reference_that_overflows_is_refused() {
    let err = build(&["reference.omega=[1e200,1e200]"]).expect_err("A ω² = inf");
    assert_eq!(err.field(), Some("reference"), "{err}");
    assert!(err.to_string().contains("lower the amplitude, frequency or offset"), "{err}");
}

#[test]
fn a_huge_adaptation_rate_diverges_with_a_finite_trajectory() {
    assert_diverges_with_a_finite_trajectory(&["controller.adaptation.gamma=1e300"]);
}

/// A gain of 10⁸ in continuous mode takes nanosecond steps: without the step budget this 0.2 s
/// rollout (a case a random search found) ran for hours. Now it stops at the budget, 10⁵ + 10⁶
/// steps per simulated second, with a divergence that says so, and its outputs stay finite.
#[test]
fn a_continuous_loop_too_stiff_to_integrate_stops_at_its_step_budget() {
    for duration in ["0.05", "0.2014433824722181"] {
        let mut layers = Layers::preset("paper-sim-pcc-k5").expect("preset");
        for s in [
            format!("sim.duration={duration}"),
            "sim.log_period=0.0".into(),
            "plant.payload=1.4206740992512825".into(),
            "disturbance.scale=50.024961362789355".into(),
            "controller.k=[100000000.0,1000.0]".into(),
        ] {
            layers.set(&s).expect("a legal override");
        }
        let cfg = layers.build().expect("a legal config");
        let budget = continuous_step_budget(cfg.sim.duration);
        let m = simulate(&cfg).expect("rollout").metrics;
        let d = m.divergence.as_ref().unwrap_or_else(|| panic!("{duration} s: {m:?}"));
        assert!(d.reason.contains("steps by t =") && d.reason.contains("sim.mode = \"sampled\""), "{d:?}");
        assert!(d.t.is_finite() && d.t > 0.0 && d.t < cfg.sim.duration, "{d:?}");
        assert!(m.steps as f64 <= budget, "{} accepted steps, budget {budget}", m.steps);
        assert!(m.rms_torque.iter().chain(&m.tracking_rmse).all(|x| x.is_finite()), "{m:?}");
    }
}

/// The §4.1 presets stay far inside the budget: each of them runs to its end.
#[test]
fn the_continuous_presets_run_well_inside_the_step_budget() {
    for p in ["paper-sim-pcc-k15", "paper-sim-smc-k15", "paper-sim-fsmc-k15"] {
        let cfg = Layers::preset(p).and_then(|mut l| {
            l.set("sim.log_period=0.0")?;
            l.build()
        });
        let m = simulate(&cfg.expect("preset")).expect("rollout").metrics;
        let budget = CONTINUOUS_STEPS_PER_SECOND * m.duration;
        assert!(m.completed && m.divergence.is_none(), "{p}: {m:?}");
        assert!((m.steps as f64) < budget / 100.0, "{p}: {} steps for {} s", m.steps, m.duration);
    }
}

fn spec(mode: ActionMode) -> StepSpec {
    StepSpec {
        mode,
        agent_period: 0.01,
        episode_duration: 0.5,
        torque_scale: [2.0; 2],
        c_bounds: None,
        k_bounds: None,
        weights: RewardWeights { track: 1.0, torque: 0.01, rate: 0.01, breach: 10.0 },
    }
}

fn assert_finite_record(rec: &StepRecord, obs: &[f32], what: &str) {
    let mut row = vec![0.0; funnelbot_env::step::INFO_DIM];
    rec.write_row(&mut row);
    let names = funnelbot_env::step::info_names();
    for (n, x) in names.iter().zip(&row) {
        assert!(x.is_finite(), "{what}: info `{n}` = {x}");
    }
    assert!(rec.reward.is_finite(), "{what}: reward {}", rec.reward);
    assert!(rec.q.iter().chain(&rec.dq).chain(&rec.e).all(|x| x.is_finite()), "{what}: {rec:?}");
    assert!(obs.iter().all(|x| x.is_finite()), "{what}: obs {obs:?}");
}

/// Step with `action` until the episode ends; every output finite, and the end a divergence.
fn run_episode(mode: ActionMode, spec: StepSpec, dev: &Deviation, action: f64, what: &str) {
    let cfg = build(&[]).expect("preset");
    let mut env = Stepper::new(&cfg, StepSpec { mode, ..spec }).expect("settings");
    let mut obs = [0.0f32; OBS_DIM];
    env.reset(dev, &mut obs).expect("reset");
    assert!(obs.iter().all(|x| x.is_finite()), "{what}: reset obs {obs:?}");
    let a = vec![action; env.action_dim()];
    let mut rec = StepRecord::default();
    while !env.is_done() {
        env.step(&a, &mut obs, &mut rec).expect("step");
        assert_finite_record(&rec, &obs, what);
    }
    assert!(rec.terminated && rec.diverged, "{what}: expected a divergence, got {rec:?}");
    assert!(env.divergence().is_some(), "{what}");
}

#[test]
fn absurd_episodes_end_as_a_divergence_with_finite_outputs() {
    let with = |name: &str, x: f64| {
        let mut d = Deviation::none();
        d.set(name, funnelbot_env::uncertainty::OptionValue::Numbers([x; 2])).expect("option");
        d
    };
    run_episode(ActionMode::Residual, spec(ActionMode::Residual), &with("disturbance_scale", 1e12), 0.0, "dist");
    run_episode(ActionMode::Residual, spec(ActionMode::Residual), &with("payload", 1e300), 0.0, "payload");
    let gains = StepSpec { c_bounds: Some([[1e200, 1e200]; 2]), ..spec(ActionMode::Gains) };
    run_episode(ActionMode::Gains, gains, &Deviation::none(), 0.0, "c 1e200");
}

/// The torque scale is bounded up front; at the bound, an ideal actuator diverges cleanly.
#[test]
fn torque_scale_is_bounded_and_a_huge_torque_ends_cleanly() {
    let cfg = build(&["actuator.kind=ideal"]).expect("ideal actuator");
    let s = StepSpec { torque_scale: [1e160, 1.0], ..spec(ActionMode::Torque) };
    let err = Stepper::new(&cfg, s).map(|_| ()).expect_err("1e160");
    assert_eq!(err.field(), Some("torque_scale[1]"), "{err}");
    assert!(err.to_string().contains(&format!("≤ {MAX_TORQUE_SCALE}")), "{err}");
    let mut env = Stepper::new(&cfg, StepSpec { torque_scale: [MAX_TORQUE_SCALE; 2], ..spec(ActionMode::Torque) })
        .expect("at the bound");
    let mut obs = [0.0f32; OBS_DIM];
    env.reset(&Deviation::none(), &mut obs).expect("reset");
    let mut rec = StepRecord::default();
    while !env.is_done() {
        env.step(&[1.0, -1.0], &mut obs, &mut rec).expect("step");
        assert_finite_record(&rec, &obs, "torque at the bound");
    }
}

// ---------------------------------------------------------------------------------------------
// Items 7 and 8: bounds on ticks and gain bounds
// ---------------------------------------------------------------------------------------------

#[test]
fn ticks_per_step_and_per_episode_are_bounded() {
    let cfg = build(&[]).expect("preset");
    let err = Stepper::new(&cfg, StepSpec { agent_period: 1e9, episode_duration: 1e9, ..spec(ActionMode::Residual) })
        .map(|_| ())
        .expect_err("1e12 ticks per step");
    assert_eq!(err.field(), Some("agent_period"), "{err}");
    let msg = err.to_string();
    assert!(msg.contains(&format!("at most {MAX_TICKS_PER_STEP} ticks")) && msg.contains("sim.sample_period"), "{msg}");
    let err = Stepper::new(&cfg, StepSpec { episode_duration: 1e9, ..spec(ActionMode::Residual) })
        .map(|_| ())
        .expect_err("1e12 ticks per episode");
    assert_eq!(err.field(), Some("episode_duration"), "{err}");
    assert!(err.to_string().contains(&format!("at most {MAX_EPISODE_TICKS} ticks")), "{err}");
}

/// lo · (hi/lo)^u overflows when hi/lo does: refused at construction, not mid-episode.
#[test]
fn gain_bounds_whose_ratio_overflows_are_refused() {
    let cfg = build(&[]).expect("preset");
    let s = StepSpec { c_bounds: Some([[1e-300, 1e300], [1.0, 2.0]]), ..spec(ActionMode::Gains) };
    let err = Stepper::new(&cfg, s).map(|_| ()).expect_err("ratio 1e600");
    assert_eq!(err.field(), Some("c_bounds[1]"), "{err}");
    assert!(err.to_string().contains("high / low finite"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// Fuzzing: random paths and values never panic; an error is always structured
// ---------------------------------------------------------------------------------------------

/// Keys of the schema and near misses, so random paths reach deep into real tables.
const KEYS: &[&str] = &[
    "sim",
    "plant",
    "actuator",
    "sensor",
    "disturbance",
    "reference",
    "funnel",
    "initial",
    "controller",
    "kind",
    "duration",
    "seed",
    "k",
    "c",
    "rho0",
    "rho_inf",
    "decay",
    "adaptation",
    "gamma",
    "rbf",
    "size",
    "joints",
    "preset",
    "extends",
    "payload",
    "omega",
    "a",
    "x",
];

const VALUES: &[&str] = &[
    "1",
    "0",
    "-1",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "-inf",
    "[1, 2]",
    "[1, 2, 3]",
    "[]",
    "true",
    "\"pcc\"",
    "smc",
    "{ kind = \"symmetric\" }",
    "[[1, 2], [3, 4]]",
    "\"scorbot-er4u\"",
    "open_loop",
    "1e-300",
    "{}",
    "=",
    "[",
];

fn assignment() -> impl Strategy<Value = String> {
    (prop::collection::vec(prop::sample::select(KEYS), 1..6), prop::sample::select(VALUES), prop::option::of(0usize..3))
        .prop_map(|(keys, value, index)| {
            let path = keys.join(".");
            match index {
                Some(i) => format!("{path}={value}{}", "]".repeat(i)),
                None => format!("{path}={value}"),
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Any sequence of overrides builds or fails with a structured error; never a panic.
    #[test]
    fn random_overrides_never_panic(sets in prop::collection::vec(assignment(), 1..4)) {
        let mut layers = Layers::preset(SAMPLED).expect("preset");
        let result = sets.iter().try_for_each(|s| layers.set(s).map(|_| ())).and_then(|()| layers.build().map(|_| ()));
        if let Err(e) = result {
            let msg = e.to_string();
            prop_assert!(!msg.is_empty());
            if let Some(f) = e.field() {
                prop_assert!(msg.contains(f), "{msg}");
            }
        }
    }

    /// Random TOML text built from the same pieces: parsed, merged and built, or refused.
    #[test]
    fn random_toml_layers_never_panic(sets in prop::collection::vec(assignment(), 1..4), depth in 0usize..80) {
        let text = sets.iter().map(|s| s.replacen('=', " = ", 1)).collect::<Vec<_>>().join("\n");
        let text = format!("{text}\n{} = 1\n", deep_path(depth.max(1)));
        let mut layers = Layers::preset(SAMPLED).expect("preset");
        let result = layers.push_toml(&text).map(|_| ()).and_then(|()| layers.build().map(|_| ()));
        if depth > MAX_PATH_DEPTH {
            prop_assert!(result.is_err());
        }
    }
}

/// A duration the machine cannot hold or finish is refused up front with the bound, not an abort
/// on a failed allocation (found by experiments/scripts/hostile.py: `--set sim.duration=1e12`).
#[test]
fn an_absurd_duration_or_log_is_refused_with_the_bound() {
    use funnelbot_env::config::{MAX_LOG_ROWS, MAX_SIM_TICKS};
    let e = build(&["sim.duration=1e12"]).unwrap_err().to_string();
    assert!(e.contains("sim.duration") && e.contains(&MAX_SIM_TICKS.to_string()), "{e}");
    // Within the tick bound but with a log of 10⁸ rows: the log period is named.
    let e = build(&["sim.duration=1e5", "sim.log_period=0.001"]).unwrap_err().to_string();
    assert!(e.contains("sim.log_period") && e.contains(&MAX_LOG_ROWS.to_string()), "{e}");
    // At the bounds themselves both are accepted.
    build(&["sim.duration=1e4", "sim.log_period=0.001"]).unwrap();
    build(&["sim.duration=1e6", "sim.log_period=0"]).unwrap();
}

/// A 100 kB hostile input is named in a short message (its head and its length), not echoed.
#[test]
fn a_huge_malformed_override_gives_a_short_message() {
    let huge = "a.".repeat(50_000);
    let e = Layers::preset(SAMPLED).unwrap().set(&huge).map(|_| ()).expect_err("refused").to_string();
    assert!(e.len() < 300 && e.contains("100000 characters") && e.contains("key.path=value"), "{e}");
}

/// A table wider than any of the schema's is refused at once, naming it (the error's location
/// used to take one trial deserialisation per key: minutes for 50,000 keys).
#[test]
fn a_table_with_thousands_of_unknown_keys_is_refused_at_once() {
    let mut text = String::from("[controller]\n");
    for i in 0..50_000 {
        text.push_str(&format!("unknown_{i} = {i}\n"));
    }
    let mut layers = Layers::preset("paper-exp-sine-pcc").unwrap();
    layers.push_toml(&text).unwrap();
    let err = layers.build().map(|_| ()).expect_err("refused").to_string();
    assert!(err.contains("`controller` = a table of 50") && err.contains("at most 256 keys"), "{err}");
    // At the limit the key is still located by name.
    let mut text = String::from("[sim]\n");
    for i in 0..200 {
        text.push_str(&format!("unknown_{i} = {i}\n"));
    }
    let mut layers = Layers::preset("paper-exp-sine-pcc").unwrap();
    layers.push_toml(&text).unwrap();
    let err = layers.build().map(|_| ()).expect_err("refused").to_string();
    assert!(err.contains("unknown field `unknown_"), "{err}");
}

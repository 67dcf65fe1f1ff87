//! Every field of `tune.toml` with a hostile value: refused up front by `Problem::new` (or the
//! TOML schema) with an error naming the field, never a panic, never a failure per scenario
//! after the whole run. One row per (field, bad value, substring the message must hold).

use std::time::{Duration, Instant};

use funnelbot_tuner::TunerError;
use funnelbot_tuner::problem::Problem;
use funnelbot_tuner::tune_config::TuneConfig;

/// The error `Problem::new` (or the parse) gives for `toml`; the table's rows expect one.
fn error_of(toml: &str) -> String {
    match toml::from_str::<TuneConfig>(toml) {
        Err(e) => format!("parse: {e}"),
        Ok(config) => match funnelbot_cli::benchmark::problem::<funnelbot_tuner::falsify::TwoLink>(config) {
            Ok(_) => "accepted".into(),
            Err(e) => {
                assert_eq!(e.exit_code(), 2, "{toml}: {e} is not an input error");
                e.to_string()
            }
        },
    }
}

const ROWS: &[(&str, &str, &str)] = &[
    ("margin", "margin = -0.1", "invalid `margin` = -0.1"),
    ("margin", "margin = nan", "invalid `margin` = NaN"),
    ("margin", "margin = 0.5", "0 ≤ margin < 0.5"),
    ("controller", "controller = \"lqr\"", "unknown variant `lqr`"),
    ("controller", "controller = \"smc\"\nbase = \"paper-exp-sine-pcc\"", "invalid `controller`"),
    ("base", "base = \"no-such-preset\"", "no-such-preset"),
    ("objective", "objective = \"speed\"", "unknown variant `speed`"),
    ("set", "set = [\"controler.k=[1, 2]\"]", "controler"),
    ("set", "set = [\"sim.duration=1e7\"]", "at most 1000000000 sample periods"),
    ("set", "set = [\"sim.duration=2e5\", \"sim.log_period=0\"]", "limits.rollout_steps"),
    ("set", "set = [\"sim.duration\"]", "key.path=value"),
    ("search.budget", "[search]\nbudget = 0", "invalid `search.budget` = 0"),
    ("search.budget", "[search]\nbudget = 100000000000", "limits.budget"),
    ("search.budget", "[search]\nbudget = -1", "parse"),
    ("search.sigma0", "[search]\nsigma0 = 0.0", "invalid `search.sigma0`"),
    ("search.sigma0", "[search]\nsigma0 = inf", "invalid `search.sigma0` = inf"),
    ("search.sigma0", "[search]\nsigma0 = 50.0", "the width of the search box"),
    ("search.population", "[search]\npopulation = 1", "invalid `search.population` = 1"),
    ("search.population", "[search]\npopulation = 1000000000", "limits.population"),
    ("search.restarts", "[search]\nrestarts = 31", "invalid `search.restarts` = 31"),
    ("search.restarts", "[search]\nrestarts = 20", "λ·2^restarts"),
    ("search.ranking", "[search]\nranking = \"best\"", "unknown variant `best`"),
    (
        "search.params",
        "[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0\nhi = 2.0\n[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0\nhi = 3.0",
        "given twice",
    ),
    ("search.params", "[[search.params]]\npath = \"controller.k[1]\"\nlo = 2.0\nhi = 1.0", "lo < hi"),
    ("search.params", "[[search.params]]\npath = \"controller.k[1]\"\nlo = 0.0\nhi = 1.0", "lo > 0 for log = true"),
    ("search.params", "[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0\nhi = inf", "both finite"),
    ("search.params", "[[search.params]]\npath = \"controler.k[1]\"\nlo = 1.0\nhi = 2.0", "it has no `controler`"),
    ("search.params", "[[search.params]]\npath = \"controller.kk[1]\"\nlo = 1.0\nhi = 2.0", "no `kk` in `controller`"),
    ("search.params", "[[search.params]]\npath = \"controller.k[0]\"\nlo = 1.0\nhi = 2.0", "1-based index"),
    ("search.params", "[[search.params]]\npath = \"controller.k[3]\"\nlo = 1.0\nhi = 2.0", "an index in 1..=2"),
    ("search.params", "[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0", "missing field `hi`"),
    ("scenarios.count", "[scenarios]\ncount = 100000000000", "limits.scenarios"),
    ("scenarios.count", "[scenarios]\ncount = 1e11", "parse"),
    ("scenarios.initial_error", "[scenarios]\ninitial_error = 1e308", "invalid `scenarios.initial_error` = 1e308"),
    ("scenarios.initial_error", "[scenarios]\ninitial_error = inf", "invalid `scenarios.initial_error` = inf"),
    ("scenarios.initial_error", "[scenarios]\ninitial_error = nan", "invalid `scenarios.initial_error` = NaN"),
    ("scenarios.initial_error", "[scenarios]\ninitial_error = -0.1", "invalid `scenarios.initial_error` = -0.1"),
    ("scenarios.initial_error", "[scenarios]\ninitial_error = 1.0", "corner on base"),
    (
        "scenarios.velocity_cutoff_hz",
        "[scenarios]\nvelocity_cutoff_hz = 0.0",
        "invalid `scenarios.velocity_cutoff_hz` = 0",
    ),
    (
        "scenarios.encoder_resolution",
        "[scenarios]\nencoder_resolution = -1.0",
        "invalid `scenarios.encoder_resolution` = -1",
    ),
    ("scenarios.encoder_noise", "[scenarios]\nencoder_noise = [0.1, 0.0]", "scenarios.encoder_noise"),
    ("scenarios.payload", "[scenarios]\npayload = [-1.0, 1.0]", "scenarios.payload"),
    ("scenarios.payload", "[scenarios]\npayload = [0.0, 1e300]", "the plant's dynamics are not finite"),
    ("scenarios.friction_scale", "[scenarios]\nfriction_scale = [0.0, 2.0]", "scenarios.friction_scale"),
    ("scenarios.mass_scale", "[scenarios]\nmass_scale = [2.0, 1.0]", "scenarios.mass_scale"),
    ("scenarios.inertia_scale", "[scenarios]\ninertia_scale = [nan, 1.0]", "scenarios.inertia_scale"),
    ("scenarios.disturbance_scale", "[scenarios]\ndisturbance_scale = [1.0, inf]", "scenarios.disturbance_scale"),
    ("scenarios.reference_offset", "[scenarios]\nreference_offset = [-1e308, 1e308]", "hi − lo finite"),
    (
        "scenarios.reference_amplitude_scale",
        "[scenarios]\nreference_amplitude_scale = [0.0, 1.0]",
        "scenarios.reference_amplitude_scale",
    ),
    (
        "scenarios.reference_frequency_scale",
        "[scenarios]\nreference_frequency_scale = [1.0, inf]",
        "scenarios.reference_frequency_scale",
    ),
    ("scenarios.substeps", "[scenarios]\nsubsteps = [0, 4]", "scenarios.substeps"),
    ("scenarios", "[scenarios]\npayloads = [0.0, 1.0]", "unknown field `payloads`"),
    ("validation.count", "[validation]\ncount = 100000000000", "limits.scenarios"),
    ("validation.seed", "[validation]\nseed = 7", "invalid `validation.seed` = 7"),
    ("validation.substeps", "[validation]\nsubsteps = 20000", "invalid `validation.substeps` = 20000"),
    ("validation.substeps", "[validation]\nsubsteps = 0", "invalid `validation.substeps` = 0"),
    ("benchmark.dt", "[benchmark]\ndt = -0.01", "benchmark.dt"),
    ("plant", "set = [\"plant.payload=1e300\"]", "the plant's dynamics are not finite"),
    ("benchmark.dt", "[benchmark]\ndt = 0.0015", "benchmark.dt"),
    ("search.x0", "[search]\nx0 = [11.0]", "invalid `search.x0[1]` = 11"),
    ("search.x0", "[search]\nx0 = [1.0, 2.0]", "invalid `search.x0` = 2 coordinates"),
    ("falsify.budget", "[falsify]\nbudget = 0", "invalid `falsify.budget` = 0"),
    ("falsify.local_sigma", "[falsify]\nlocal_sigma = 2.0", "falsify.local_sigma"),
    ("falsify.random_share", "[falsify]\nrandom_share = nan", "falsify.random_share"),
    ("rounds.max", "[rounds]\nmax = 101", "invalid `rounds.max` = 101"),
    ("rounds.add", "[rounds]\nadd = 0", "invalid `rounds.add` = 0"),
    ("rounds.sigma0", "[rounds]\nsigma0 = inf", "rounds.sigma0"),
    ("rounds", "[rounds]\nmaxx = 2", "unknown field `maxx`"),
    (
        "counterexamples",
        "[[counterexamples]]\nname = \"c\"\ndeviation = { payload = -1.0 }",
        "counterexamples[1].payload",
    ),
    ("counterexamples", "[[counterexamples]]\nname = \"c\"\npayload = 1.0", "unknown field `payload`"),
    (
        "counterexamples (at start-up)",
        "[[counterexamples]]\nname = \"c\"\ndeviation = { payload = 1e300 }",
        "invalid `counterexamples[1]` = `c`",
    ),
    ("counterexamples", "[[counterexamples]]\nname = \"c\"\ndeviation = { payloa = 1.0 }", "unknown field `payloa`"),
    ("limits", "[limits]\nthreads = 4", "unknown field `threads`"),
    (
        "limits.scenarios",
        "[limits]\nscenarios = 9223372036854775807\n[scenarios]\ncount = 9223372036854775806",
        "invalid `limits.scenarios` = 9223372036854775807: expected 1..=100000000",
    ),
    ("limits.budget", "[limits]\nbudget = 0", "invalid `limits.budget` = 0"),
    ("limits.scenarios", "[limits]\nscenarios = 1\n[scenarios]\ncount = 2", "at most 1 (`limits.scenarios`"),
];

/// Each row's value is refused, quickly, with the row's substring in the message.
#[test]
fn every_field_refuses_hostile_values_up_front() {
    let mut failures = Vec::new();
    for (field, toml, needle) in ROWS {
        let start = Instant::now();
        let e = error_of(toml);
        if !e.contains(needle) {
            failures.push(format!("{field}: `{toml}`\n    expected `{needle}` in: {e}"));
        }
        assert!(start.elapsed() < Duration::from_secs(20), "{field}: `{toml}` took {:?}", start.elapsed());
    }
    assert!(failures.is_empty(), "{} rows failed:\n{}", failures.len(), failures.join("\n"));
}

/// A `[limits]` table raises a ceiling where a large job is meant, and a default table is not
/// written out (so a default config hashes as before the table existed).
#[test]
fn limits_raise_the_ceiling_they_name_and_stay_out_of_default_configs() {
    let config: TuneConfig = toml::from_str("[limits]\nbudget = 200000000\n[search]\nbudget = 100000000").unwrap();
    assert!(config.validate().is_ok());
    let text = toml::to_string(&TuneConfig::default()).unwrap();
    assert!(!text.contains("limits"), "{text}");
    let raised = toml::to_string(&config).unwrap();
    assert!(raised.contains("[limits]"), "{raised}");
}

/// The shipped 2-link config (experiments/configs/tune-wide-reference.toml) is the default
/// problem with the wide reference family, and nothing else changed.
#[test]
fn the_shipped_wide_reference_config_is_the_default_with_the_wide_family() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments/configs/tune-wide-reference.toml");
    let cfg = TuneConfig::from_toml(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let u = &cfg.scenarios.uncertainty;
    assert_eq!(
        (u.reference_amplitude_scale, u.reference_offset, u.reference_frequency_scale),
        ([0.5, 2.0], [-0.2, 0.2], [0.5, 1.5])
    );
    let mut wide = TuneConfig::default();
    wide.scenarios.uncertainty.reference_amplitude_scale = [0.5, 2.0];
    wide.scenarios.uncertainty.reference_offset = [-0.2, 0.2];
    wide.scenarios.uncertainty.reference_frequency_scale = [0.5, 1.5];
    assert_eq!(cfg, wide);
    let p: Result<Problem, TunerError> = Problem::new(cfg);
    assert!(p.is_ok(), "{:?}", p.err());
}

/// The default problem passes every check (a regression guard for the checks themselves).
#[test]
fn the_default_problem_is_accepted() {
    let p: Result<Problem, TunerError> = Problem::new(TuneConfig::default());
    assert!(p.is_ok(), "{:?}", p.err());
}

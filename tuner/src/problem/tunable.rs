//! What a tuning problem needs of the arm it tunes, beyond what the falsifier needs
//! ([`Subject`]): its base config as a table the searched parameters are written into, its
//! scenarios (points of the box, drawn, nominal or stored), the checks a candidate must pass
//! before it runs, the default search space, and what its rollouts' metrics say about torque
//! and the funnel ([`TuneMetrics`]). Two arms implement it, as they implement [`Subject`]: the
//! 2-link arm ([`TwoLink`]) and any serial arm ([`AnyArm`]).

use funnelbot_env::arm::{ArmConfig, ArmController, ArmDeviation, ArmMetrics};
use funnelbot_env::controller::ControllerConfig;
use funnelbot_env::funnel::FunnelConfig;
use funnelbot_env::{Breach, Config, Deviation, Divergence, Layers, Metrics, Resolved, Uncertainty};
use rand::Rng;
use toml::{Table, Value};

use crate::error::TunerError;
use crate::falsify::{AnyArm, Subject, TwoLink};
use crate::tune_config::{Counterexample, Family, FunnelSearch, Param, ScenarioConfig, TuneConfig};

use super::INITIAL_ERROR_ROOM;

/// What a tuning problem reads of one rollout's metrics: the funnel (feasibility, the graded
/// violation) and the torque (the objective).
pub trait TuneMetrics {
    /// The run reached its end (no stop at a breach, a divergence or a joint limit).
    fn completed(&self) -> bool;
    /// Where the spec funnel was left, if it was.
    fn breach(&self) -> Option<&Breach>;
    /// Where the run diverged, if it did (or why its config was refused: [`TuneMetrics::refused`]).
    fn divergence(&self) -> Option<&Divergence>;
    /// min over t of (F_i − |e_i|)/F_i, per joint.
    fn min_margin(&self) -> &[f64];
    /// ‖(RMS τ_1, …, RMS τ_n)‖ (N·m): the one-number torque effort the reports compare.
    fn rms_norm(&self) -> f64;
    /// The graded funnel violation (0 when |e|/F stayed under 1 − margin).
    fn violation(&self) -> f64;
    /// max over t of |e_i|/F_i, per joint.
    fn max_error_ratio(&self) -> &[f64];
    /// Largest |τ_i| over the run, per joint (N·m).
    fn peak_torque(&self) -> &[f64];
    /// ∫‖τ‖² dt (N²·m²·s).
    fn torque_sq_integral(&self) -> f64;
    /// Simulated time (s).
    fn duration(&self) -> f64;
    /// ∫ΣV·I dt (J).
    fn electrical_energy(&self) -> f64;
    /// Every number finite.
    fn is_finite(&self) -> bool;
    /// The metrics of a scenario whose config was refused: a divergence at t = 0 naming why.
    fn refused(reason: String) -> Self;
}

/// The two metrics types have the same fields under the same names (the arm's per-joint ones
/// as vectors, the 2-link ones as pairs); only the torque norm and the refusal differ.
macro_rules! tune_metrics {
    ($metrics:ty, $rms_norm:expr) => {
        impl TuneMetrics for $metrics {
            fn completed(&self) -> bool {
                self.completed
            }
            fn breach(&self) -> Option<&Breach> {
                self.breach.as_ref()
            }
            fn divergence(&self) -> Option<&Divergence> {
                self.divergence.as_ref()
            }
            fn min_margin(&self) -> &[f64] {
                &self.min_margin
            }
            fn rms_norm(&self) -> f64 {
                $rms_norm(self)
            }
            fn violation(&self) -> f64 {
                self.violation
            }
            fn max_error_ratio(&self) -> &[f64] {
                &self.max_error_ratio
            }
            fn peak_torque(&self) -> &[f64] {
                &self.peak_torque
            }
            fn torque_sq_integral(&self) -> f64 {
                self.torque_sq_integral
            }
            fn duration(&self) -> f64 {
                self.duration
            }
            fn electrical_energy(&self) -> f64 {
                self.electrical_energy
            }
            fn is_finite(&self) -> bool {
                <$metrics>::is_finite(self)
            }
            fn refused(reason: String) -> Self {
                Self { divergence: Some(Divergence { t: 0.0, joint: 0, reason }), ..Self::default() }
            }
        }
    };
}

tune_metrics!(Metrics, Metrics::rms_norm);
tune_metrics!(ArmMetrics, |m: &ArmMetrics| m.rms_torque.iter().fold(0.0, |a: f64, r| a.hypot(*r)));

/// One kind of arm a tuning problem can be posed on (module docs).
pub trait Tunable: Subject<Metrics: TuneMetrics> {
    /// The job kind a worker rebuilds such a tuning problem from ([`crate::jobs`]).
    const TUNE_JOB: &'static str;

    /// The base config of `config` (its preset or its `[arm]` table, then its `set` overrides),
    /// as the table the candidates' parameters are written into and as the config it builds.
    fn base(config: &TuneConfig) -> Result<(Table, Self::Config), TunerError>;

    /// The config a table (the base with parameters written in) builds.
    fn from_table(table: Table) -> Result<Self::Config, TunerError>;

    /// The controller's family name (`pcc`, `smc`, `fsmc`; another law's name otherwise).
    fn controller_name(config: &Self::Config) -> &'static str;

    /// The joint count.
    fn joints(config: &Self::Config) -> usize;

    /// The config's own initial error e(0) per joint (rad).
    fn initial_error(config: &Self::Config) -> Vec<f64>;

    /// The open interval (lo, hi) of initial errors e(0) the config admits, per joint: inside
    /// the spec funnel at t = 0 and, for a PCC with a funnel of its own, inside that one.
    fn admissible_initial_error(config: &Self::Config) -> Vec<[f64; 2]>;

    /// (duration, sample period, substeps) of a rollout.
    fn timing(config: &Self::Config) -> (f64, f64, usize);

    /// Make the PCC's own funnel explicit in the base table when the config has one and the
    /// table does not give it (so that `controller.funnel.*` parameters have a table to go
    /// into); a no-op for an arm whose PCC enforces the spec funnel itself.
    fn explicit_funnel(table: &mut Table, config: &Self::Config) -> Result<(), TunerError>;

    /// A candidate's config against the base's spec funnel: its controller's own funnel (if
    /// it has one) must lie inside the spec for all t ≥ 0.
    fn check_inside_spec(candidate: &Self::Config, base: &Self::Config) -> Result<(), TunerError>;

    /// The point that only sets the initial error (the nominal scenario).
    fn nominal(config: &Self::Config, initial_error: &[f64]) -> Self::Point;

    /// A seeded draw from the box.
    fn draw(config: &Self::Config, uncertainty: &Uncertainty, rng: &mut impl Rng) -> Self::Point;

    /// The point with its RK4 substeps replaced.
    fn with_substeps(point: &mut Self::Point, substeps: usize);

    /// Whether `point` applied to `config` makes a config that runs; `Err` says why not.
    fn runs(config: &Self::Config, point: &Self::Point) -> Result<(), String>;

    /// A `[[counterexamples]]` entry's point for this kind of arm; `Err` names the entry's field.
    fn stored(counterexample: &Counterexample, k: usize) -> Result<Self::Point, TunerError>;

    /// A point as a `[[counterexamples]]` entry.
    fn store(name: String, point: &Self::Point) -> Counterexample;

    /// The default search space of a family (the gains of every joint; for the 2-link PCC also
    /// its own funnel when `search.funnel = "searched"`).
    fn default_params(
        family: Family,
        config: &Self::Config,
        scenarios: &ScenarioConfig,
        funnel: FunnelSearch,
    ) -> Result<Vec<Param>, TunerError>;
}

/// The family's per-joint gains, each a log-scaled parameter with the 2-link default bounds.
fn gain_params(family: Family, joints: usize) -> Vec<Param> {
    let p = |path: String, lo: f64, hi: f64| Param { path, lo, hi, log: true };
    let mut out = Vec::new();
    for j in 1..=joints {
        match family {
            Family::Pcc => {
                out.push(p(format!("controller.c[{j}]"), 0.01, 50.0));
                out.push(p(format!("controller.k[{j}]"), 0.1, 100.0));
            }
            Family::Smc => {
                out.push(p(format!("controller.c[{j}]"), 0.5, 500.0));
                out.push(p(format!("controller.k[{j}]"), 0.5, 500.0));
            }
            Family::Fsmc => {
                out.push(p(format!("controller.k1[{j}]"), 0.5, 500.0));
                out.push(p(format!("controller.k2[{j}]"), 0.01, 50.0));
                out.push(p(format!("controller.beta[{j}]"), 0.05, 20.0));
            }
        }
    }
    out
}

impl Tunable for TwoLink {
    const TUNE_JOB: &'static str = "tune";

    fn base(config: &TuneConfig) -> Result<(Table, Config), TunerError> {
        let name = config.base_label();
        if config.is_arm() {
            return Err(TunerError::invalid(
                if config.arm.is_some() { "arm" } else { "base" },
                format!("\"{name}\""),
                "a 2-link preset here (an arm is tuned as an arm: `tune` routes it by its base)",
            ));
        }
        let layers = Layers::from_sources(Some(&name), &[], &config.set)?;
        let config = layers.build()?.into_inner();
        Ok((layers.table().clone(), config))
    }

    fn from_table(table: Table) -> Result<Config, TunerError> {
        Ok(Config::from_table(table)?.into_inner())
    }

    fn controller_name(config: &Config) -> &'static str {
        config.controller.name()
    }

    fn joints(_: &Config) -> usize {
        2
    }

    fn initial_error(config: &Config) -> Vec<f64> {
        config.initial.error.to_vec()
    }

    fn admissible_initial_error(cfg: &Config) -> Vec<[f64; 2]> {
        let spec = cfg.funnel.joints();
        let own = match &cfg.controller {
            ControllerConfig::Pcc { funnel: Some(f), .. } => Some(f.joints()),
            _ => None,
        };
        (0..2)
            .map(|j| {
                let (p, n) = spec[j].sides(0.0);
                let (cp, cn) = own.map_or((p, n), |f| f[j].sides(0.0));
                [-n.min(cn), p.min(cp)]
            })
            .collect()
    }

    fn timing(config: &Config) -> (f64, f64, usize) {
        (config.sim.duration, config.sim.sample_period, config.sim.substeps)
    }

    fn explicit_funnel(table: &mut Table, config: &Config) -> Result<(), TunerError> {
        if matches!(config.controller, ControllerConfig::Pcc { .. })
            && let Some(Value::Table(ctrl)) = table.get_mut("controller")
            && !ctrl.contains_key("funnel")
        {
            let f = Table::try_from(&config.funnel).map_err(|e| TunerError::serialize("the spec funnel", e))?;
            ctrl.insert("funnel".into(), Value::Table(f));
        }
        Ok(())
    }

    fn check_inside_spec(candidate: &Config, base: &Config) -> Result<(), TunerError> {
        if let ControllerConfig::Pcc { funnel: Some(f), .. } = &candidate.controller {
            let (fc, fs) = (f.joints(), base.funnel.joints());
            if let Some(j) = (0..2).find(|&j| !fc[j].inside(&fs[j])) {
                return Err(TunerError::invalid(
                    "controller.funnel",
                    format!("joint {}'s funnel", j + 1),
                    "a funnel inside the spec funnel for all t ≥ 0",
                ));
            }
        }
        Ok(())
    }

    fn nominal(_: &Config, initial_error: &[f64]) -> Deviation {
        Deviation { initial_error: Some([initial_error[0], initial_error[1]]), ..Deviation::none() }
    }

    fn draw(_: &Config, uncertainty: &Uncertainty, rng: &mut impl Rng) -> Deviation {
        uncertainty.draw(rng)
    }

    fn with_substeps(point: &mut Deviation, substeps: usize) {
        point.substeps = Some(substeps);
    }

    fn runs(config: &Config, point: &Deviation) -> Result<(), String> {
        let resolved = Self::apply(config, point).and_then(Resolved::new).map_err(|e| e.to_string())?;
        finite_dynamics(&resolved)
    }

    fn stored(c: &Counterexample, k: usize) -> Result<Deviation, TunerError> {
        match (&c.deviation, &c.arm_deviation) {
            (Some(d), None) => Ok(d.clone()),
            _ => Err(TunerError::invalid(
                format!("counterexamples[{k}]"),
                format!("`{}`", c.name),
                "a 2-link `deviation` table (and no `arm_deviation`) on a 2-link base",
            )),
        }
    }

    fn store(name: String, point: &Deviation) -> Counterexample {
        Counterexample { name, deviation: Some(point.clone()), arm_deviation: None }
    }

    fn default_params(
        family: Family,
        paper: &Config,
        sc: &ScenarioConfig,
        funnel: FunnelSearch,
    ) -> Result<Vec<Param>, TunerError> {
        let mut out = gain_params(family, 2);
        if family != Family::Pcc || funnel == FunnelSearch::Spec {
            return Ok(out);
        }
        match &paper.funnel {
            FunnelConfig::Symmetric { rho0, rho_inf, decay } => {
                let p = |path: String, lo: f64, hi: f64| Param { path, lo, hi, log: true };
                let e0 = paper.initial.error.iter().fold(sc.uncertainty.initial_error, |a, e| a.max(e.abs()));
                for j in 1..=2 {
                    let i = j - 1;
                    if INITIAL_ERROR_ROOM * e0 < rho0[i] {
                        out.push(p(format!("controller.funnel.rho0[{j}]"), INITIAL_ERROR_ROOM * e0, rho0[i]));
                    }
                    out.push(p(format!("controller.funnel.rho_inf[{j}]"), rho_inf[i] / 20.0, rho_inf[i]));
                    out.push(p(format!("controller.funnel.decay[{j}]"), decay[i], 10.0 * decay[i]));
                }
            }
            // Asymmetric specs: only the gains are searched by default (give params to search
            // the controller's own upper/lower envelopes).
            FunnelConfig::Asymmetric { .. } => {}
        }
        Ok(out)
    }
}

/// The plant's dynamics are finite at the start of the reference: a valid but absurd arm (a
/// payload of 1e300 kg makes det M infinite) diverges on its first step, in every candidate.
fn finite_dynamics(cfg: &Config) -> Result<(), String> {
    use funnelbot_env::plant::Plant;
    use nalgebra::Vector2;
    let r = funnelbot_env::reference::Reference::new(&cfg.reference, cfg.plant.length).eval(0.0);
    let (q, dq) = (Vector2::new(r[0].q, r[1].q), Vector2::new(r[0].dq, r[1].dq));
    let plant = Plant::actual(&cfg.plant);
    let det = plant.mass_matrix(q).determinant();
    let ddq = plant.acceleration(q, dq, Vector2::zeros());
    if det.is_finite() && det > 0.0 && ddq.iter().all(|a| a.is_finite()) {
        Ok(())
    } else {
        Err("the plant's dynamics are not finite at t = 0 (masses, inertias, payload and friction of a physical arm)"
            .into())
    }
}

/// The joint count of an arm config (its chain builds: checked when the config was).
fn arm_joints(config: &ArmConfig) -> usize {
    config.chain_config().map_or(0, |c| c.n_joints())
}

impl Tunable for AnyArm {
    const TUNE_JOB: &'static str = "tune_arm";

    fn base(tune: &TuneConfig) -> Result<(Table, ArmConfig), TunerError> {
        let config = match (&tune.base, &tune.arm) {
            (Some(name), None) => ArmConfig::from_sources(Some(name), &[], &tune.set)?,
            (None, Some(table)) => {
                let text = toml::to_string(table).map_err(|e| TunerError::serialize("the [arm] table", e))?;
                let texts = [funnelbot_env::ConfigText { name: "the [arm] table", text: &text }];
                ArmConfig::from_sources(None, &texts, &tune.set)?
            }
            (Some(name), Some(_)) => {
                return Err(TunerError::invalid(
                    "base",
                    format!("\"{name}\" with an [arm] table"),
                    "either a preset in `base` or an arm in `[arm]`, not both",
                ));
            }
            (None, None) => return Err(TunerError::invalid("base", "missing", "an arm preset or an [arm] table")),
        };
        let table = Table::try_from(&config).map_err(|e| TunerError::serialize("the base arm config", e))?;
        Ok((table, config))
    }

    fn from_table(table: Table) -> Result<ArmConfig, TunerError> {
        Ok(ArmConfig::from_table(&table)?)
    }

    fn controller_name(config: &ArmConfig) -> &'static str {
        config.controller.name()
    }

    fn joints(config: &ArmConfig) -> usize {
        arm_joints(config)
    }

    fn initial_error(config: &ArmConfig) -> Vec<f64> {
        let e = &config.initial.error;
        if e.is_empty() { vec![0.0; arm_joints(config)] } else { e.clone() }
    }

    fn admissible_initial_error(config: &ArmConfig) -> Vec<[f64; 2]> {
        // The arm's PCC enforces the spec funnel itself: the spec's sides at t = 0.
        config
            .funnel
            .joints()
            .iter()
            .map(|f| {
                let (p, n) = f.sides(0.0);
                [-n, p]
            })
            .collect()
    }

    fn timing(config: &ArmConfig) -> (f64, f64, usize) {
        (config.sim.duration, config.sim.sample_period, config.sim.substeps)
    }

    fn explicit_funnel(_: &mut Table, _: &ArmConfig) -> Result<(), TunerError> {
        Ok(())
    }

    fn check_inside_spec(_: &ArmConfig, _: &ArmConfig) -> Result<(), TunerError> {
        Ok(())
    }

    fn nominal(config: &ArmConfig, initial_error: &[f64]) -> ArmDeviation {
        ArmDeviation { initial_error: Some(initial_error.to_vec()), ..ArmDeviation::none(arm_joints(config)) }
    }

    fn draw(config: &ArmConfig, uncertainty: &Uncertainty, rng: &mut impl Rng) -> ArmDeviation {
        uncertainty.draw_arm(arm_joints(config), rng)
    }

    fn with_substeps(point: &mut ArmDeviation, substeps: usize) {
        point.substeps = Some(substeps);
    }

    fn runs(config: &ArmConfig, point: &ArmDeviation) -> Result<(), String> {
        let cfg = Self::apply(config, point).map_err(|e| e.to_string())?;
        funnelbot_env::arm::ArmSim::new(&cfg).map(|_| ()).map_err(|e| e.to_string())
    }

    fn stored(c: &Counterexample, k: usize) -> Result<ArmDeviation, TunerError> {
        match (&c.deviation, &c.arm_deviation) {
            (None, Some(d)) => Ok(d.clone()),
            _ => Err(TunerError::invalid(
                format!("counterexamples[{k}]"),
                format!("`{}`", c.name),
                "an `arm_deviation` table (and no 2-link `deviation`) on an arm base",
            )),
        }
    }

    fn store(name: String, point: &ArmDeviation) -> Counterexample {
        Counterexample { name, deviation: None, arm_deviation: Some(point.clone()) }
    }

    fn default_params(
        family: Family,
        config: &ArmConfig,
        _: &ScenarioConfig,
        funnel: FunnelSearch,
    ) -> Result<Vec<Param>, TunerError> {
        if funnel == FunnelSearch::Searched {
            return Err(TunerError::invalid(
                "search.funnel",
                "\"searched\"",
                "\"spec\" on an arm base (an arm's PCC enforces the spec funnel itself: there is no funnel of its own to search)",
            ));
        }
        if !matches!(
            (family, &config.controller),
            (Family::Pcc, ArmController::Pcc { .. })
                | (Family::Smc, ArmController::Smc { .. })
                | (Family::Fsmc, ArmController::Fsmc { .. })
        ) {
            return Err(TunerError::invalid("controller", family.name(), "the controller.kind of the arm base"));
        }
        Ok(gain_params(family, arm_joints(config)))
    }
}

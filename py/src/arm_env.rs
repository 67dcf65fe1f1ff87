//! `funnelbot._core.ArmCore`: the native core of `funnelbot.ArmEnv` and `funnelbot.ArmVecEnv`,
//! `num_envs` sub-envs of an n-joint arm's closed loop (the episode logic: `funnelbot_env::arm::step`).
//! Conversions and error mapping only: the config is layered as `simulate_arm`'s, steps and
//! resets run with the GIL released (in parallel on a rayon pool when there are several
//! sub-envs), and every bad input is a `ValueError` naming the argument.

use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyReadwriteArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use funnelbot_env::chain::MAX_JOINTS;
use funnelbot_env::config::MAX_THREADS;
use funnelbot_env::step::{ActionMode, OBS_LIMIT, RewardWeights};
use funnelbot_env::{Error, FunnelKind};

use funnelbot_env::arm::ArmDeviation;
use funnelbot_env::arm::step::{ArmRecord, ArmSpec, ArmStepper, GainBounds, arm_spec, obs_names};

/// One sub-env's reset: (mask, sim seed, point of the uncertainty box).
type ResetItem<'a> = (bool, u64, Option<&'a ArmDeviation>);

/// One sub-env's share of a batch step: ((stepper, observation row), record), (action row, skip).
type StepItem<'a> = (((&'a mut ArmStepper, &'a mut [f32]), &'a mut ArmRecord), (&'a [f64], &'a bool));

fn value_error(e: Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn joints<'py>(py: Python<'py>, v: &[f64; MAX_JOINTS], n: usize) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, &v[..n])
}

/// The info dict of one step: scalars, per-joint arrays (n), and `breach`, `divergence`,
/// `joint_limit` dicts on the step that ends so.
fn info<'py>(py: Python<'py>, rec: &ArmRecord, n: usize) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in [
        ("reward_track", rec.reward_track),
        ("reward_torque", rec.reward_torque),
        ("reward_rate", rec.reward_rate),
        ("reward_breach", rec.reward_breach),
        ("cost", rec.cost),
    ] {
        d.set_item(k, v)?;
    }
    d.set_item("constraint_violation", i64::from(rec.constraint_violation))?;
    d.set_item("constraint_values", joints(py, &rec.constraint_values, n))?;
    d.set_item("t", rec.t)?;
    for (k, v) in [
        ("q", &rec.q),
        ("dq", &rec.dq),
        ("e", &rec.e),
        ("bound", &rec.bound),
        ("agent_torque", &rec.agent_torque),
        ("gain_c", &rec.gain_c),
        ("gain_k", &rec.gain_k),
        ("torque_rms", &rec.torque_rms),
    ] {
        d.set_item(k, joints(py, v, n))?;
    }
    if let Some(b) = &rec.breach {
        let s = PyDict::new(py);
        s.set_item("t", b.t)?;
        s.set_item("joint", b.joint)?;
        s.set_item("error", b.error)?;
        s.set_item("bound", b.bound)?;
        s.set_item("funnel", if b.funnel == FunnelKind::Spec { "spec" } else { "controller" })?;
        s.set_item("between_samples", b.between_samples)?;
        d.set_item("breach", s)?;
    }
    if let Some(v) = &rec.divergence {
        let s = PyDict::new(py);
        s.set_item("t", v.t)?;
        s.set_item("joint", v.joint)?;
        s.set_item("reason", &v.reason)?;
        d.set_item("divergence", s)?;
    }
    if let Some(l) = &rec.joint_limit {
        let s = PyDict::new(py);
        s.set_item("t", l.t)?;
        s.set_item("joint", l.joint)?;
        s.set_item("q", l.q)?;
        s.set_item("limit", l.limit)?;
        d.set_item("joint_limit", s)?;
    }
    Ok(d)
}

/// (observation, reward, terminated, truncated, info) of a single env's step.
type SingleOut<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>);

/// (rewards, terminated, truncated, per-env info dicts, None where skipped) of a batch step.
type BatchOut<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Vec<Option<Bound<'py, PyDict>>>,
);

fn check_shape(name: &str, got: &[usize], want: &[usize]) -> PyResult<()> {
    if got == want {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!("`{name}` has shape {got:?}: expected {want:?}")))
    }
}

/// `num_envs` sub-envs of one n-joint arm loop; batch calls step them in parallel on a rayon
/// pool of `threads` threads (results do not depend on the count).
#[pyclass(module = "funnelbot._core")]
pub struct ArmCore {
    spec: ArmSpec,
    envs: Vec<ArmStepper>,
    recs: Vec<ArmRecord>,
    pool: rayon::ThreadPool,
    threads: usize,
    config_toml: String,
}

#[pymethods]
impl ArmCore {
    /// Every argument is required and, after `mode`, keyword-only: the defaults live once, in
    /// `funnelbot.arm_env.ArmEnvSettings`. `torque_scale`, `c_bounds`, `k_bounds`: one entry for
    /// every joint or one per joint.
    #[new]
    #[pyo3(signature = (
        num_envs, mode, *, preset, config_toml, config_json, overrides, agent_period, episode_duration,
        torque_scale, c_bounds, k_bounds, weights, threads
    ))]
    #[allow(clippy::too_many_arguments)] // the resolved settings of `ArmEnvSettings`, one per argument
    fn new(
        py: Python<'_>,
        num_envs: usize,
        mode: &str,
        preset: Option<&str>,
        config_toml: Option<&str>,
        config_json: Option<&str>,
        overrides: Vec<String>,
        agent_period: f64,
        episode_duration: f64,
        torque_scale: Vec<f64>,
        c_bounds: Option<Vec<[f64; 2]>>,
        k_bounds: Option<Vec<[f64; 2]>>,
        weights: (f64, f64, f64, f64),
        threads: usize,
    ) -> PyResult<Self> {
        if !(1..=crate::MAX_NUM_ENVS).contains(&num_envs) {
            return Err(PyValueError::new_err(format!(
                "invalid `num_envs` = {num_envs}: expected 1..={}",
                crate::MAX_NUM_ENVS
            )));
        }
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(PyValueError::new_err(format!("invalid `threads` = {threads}: expected 1..={MAX_THREADS}")));
        }
        if preset.is_none() && config_toml.is_none() && config_json.is_none() {
            return Err(PyValueError::new_err(format!(
                "give a `preset` (one of {}) or a `config`",
                funnelbot_env::arm::ARM_PRESET_NAMES.join(", ")
            )));
        }
        let mode = ActionMode::parse(mode).map_err(value_error)?;
        let mut cfg = crate::arm::arm_config(preset, config_toml, config_json, &overrides).map_err(value_error)?;
        let weights = RewardWeights { track: weights.0, torque: weights.1, rate: weights.2, breach: weights.3 };
        let spec = arm_spec(
            &mut cfg,
            mode,
            agent_period,
            episode_duration,
            &torque_scale,
            c_bounds.as_deref(),
            k_bounds.as_deref(),
            weights,
        )
        .map_err(value_error)?;
        // One trial episode, so a config the loop refuses (an initial error outside the funnel)
        // fails here, naming the field, and not at the first reset.
        let mut trial = ArmStepper::new(cfg.clone());
        let mut obs = vec![0.0f32; spec.obs_dim()];
        py.detach(|| trial.reset(&spec, cfg.sim.seed, None, None, &mut obs)).map_err(value_error)?;
        let config_toml = toml::to_string(&cfg).map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
        let envs: Vec<ArmStepper> = (0..num_envs).map(|_| ArmStepper::new(cfg.clone())).collect();
        Ok(Self {
            spec,
            envs,
            recs: vec![ArmRecord::default(); num_envs],
            pool: crate::pool(threads)?,
            threads,
            config_toml,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    #[getter]
    fn n_joints(&self) -> usize {
        self.spec.n
    }

    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Entries of one action: 2n in gains mode ((c_1..c_n, k_1..k_n)), n otherwise.
    #[getter]
    fn action_dim(&self) -> usize {
        self.spec.action_dim()
    }

    /// Entries of one observation: 5n + 1.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.spec.obs_dim()
    }

    #[getter]
    fn ticks_per_step(&self) -> u64 {
        self.spec.ticks_per_step
    }

    #[getter]
    fn sample_period(&self) -> f64 {
        self.spec.sample_period
    }

    /// N·m per unit action, per joint.
    #[getter]
    fn torque_scale(&self) -> Vec<f64> {
        self.spec.torque_scale.clone()
    }

    /// Gains mode: ([c_lo, c_hi] per joint, [k_lo, k_hi] per joint); None in the other modes.
    fn gain_bounds(&self) -> Option<GainBounds> {
        self.spec.bounds.clone()
    }

    /// The observation's entry names (5n + 1).
    fn obs_names(&self) -> Vec<String> {
        obs_names(self.spec.n)
    }

    #[staticmethod]
    fn obs_limit() -> f32 {
        OBS_LIMIT
    }

    /// The base config of the episodes as `arm.toml` text (duration = episode_duration).
    fn config_toml(&self) -> String {
        self.config_toml.clone()
    }

    /// Reset the sub-envs where `mask` is true, sub-env i with sim seed `seeds[i]` (one per
    /// sub-env; unmasked ones ignored), the point `deviations[i]` of the uncertainty box (JSON of
    /// an `ArmDeviation`, from `arm_box_point`; `None` or no list: the base config) and, if
    /// given, `initial_error` (one value or n, rad); writes their rows of `obs` (num_envs ×
    /// obs_dim).
    #[pyo3(signature = (mask, seeds, obs, initial_error=None, deviations=None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        mask: PyReadonlyArray1<'_, bool>,
        seeds: Vec<u64>,
        mut obs: PyReadwriteArray2<'_, f32>,
        initial_error: Option<Vec<f64>>,
        deviations: Option<Vec<Option<String>>>,
    ) -> PyResult<()> {
        let n = self.envs.len();
        check_shape("mask", mask.shape(), &[n])?;
        check_shape("obs", obs.shape(), &[n, self.spec.obs_dim()])?;
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!("{} seeds for num_envs = {n}", seeds.len())));
        }
        let deviations: Vec<Option<ArmDeviation>> = match deviations {
            None => vec![None; n],
            Some(list) if list.len() == n => {
                list.iter().map(|d| d.as_deref().map(crate::arm::arm_deviation).transpose()).collect::<PyResult<_>>()?
            }
            Some(list) => {
                return Err(PyValueError::new_err(format!("{} deviations for num_envs = {n}", list.len())));
            }
        };
        let mask = mask.as_slice()?;
        let obs = obs.as_slice_mut()?;
        let (spec, envs, pool) = (&self.spec, &mut self.envs, &self.pool);
        let ie = initial_error.as_deref();
        let d = spec.obs_dim();
        let per_env: Vec<ResetItem<'_>> = (0..n).map(|i| (mask[i], seeds[i], deviations[i].as_ref())).collect();
        py.detach(|| {
            let work = |((env, o), (m, s, dev)): ((&mut ArmStepper, &mut [f32]), &ResetItem<'_>)| {
                if *m { env.reset(spec, *s, *dev, ie, o) } else { Ok(()) }
            };
            if n == 1 || self.threads == 1 {
                envs.iter_mut().zip(obs.chunks_mut(d)).zip(&per_env).try_for_each(work)
            } else {
                pool.install(|| envs.par_iter_mut().zip(obs.par_chunks_mut(d)).zip(&per_env).try_for_each(work))
            }
        })
        .map_err(value_error)
    }

    /// Step the sub-envs where `skip` is false with their rows of `actions` (num_envs ×
    /// action_dim, float64, finite), writing their rows of `obs`. Returns fresh arrays (rewards,
    /// terminated, truncated) and one info dict per sub-env (None where skipped; a skipped
    /// sub-env has reward 0 and both flags false). Everything is checked before any sub-env steps.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
        skip: PyReadonlyArray1<'py, bool>,
        mut obs: PyReadwriteArray2<'py, f32>,
    ) -> PyResult<BatchOut<'py>> {
        let n = self.envs.len();
        let (dim, d) = (self.spec.action_dim(), self.spec.obs_dim());
        check_shape("actions", actions.shape(), &[n, dim])?;
        check_shape("skip", skip.shape(), &[n])?;
        check_shape("obs", obs.shape(), &[n, d])?;
        let acts = actions.as_slice()?;
        let skip = skip.as_slice()?;
        for (i, env) in self.envs.iter().enumerate() {
            if !skip[i] {
                env.check_step(&self.spec, &acts[i * dim..(i + 1) * dim])
                    .map_err(|e| PyValueError::new_err(format!("env {i}: {e}")))?;
            }
        }
        let obs = obs.as_slice_mut()?;
        let (spec, envs, recs, pool) = (&self.spec, &mut self.envs, &mut self.recs, &self.pool);
        py.detach(|| {
            let work = |(((env, o), r), (a, s)): StepItem<'_>| {
                if *s {
                    *r = ArmRecord::default();
                    Ok(())
                } else {
                    env.step(spec, a, o, r)
                }
            };
            if n == 1 || self.threads == 1 {
                envs.iter_mut()
                    .zip(obs.chunks_mut(d))
                    .zip(recs.iter_mut())
                    .zip(acts.chunks(dim).zip(skip))
                    .try_for_each(work)
            } else {
                pool.install(|| {
                    envs.par_iter_mut()
                        .zip(obs.par_chunks_mut(d))
                        .zip(recs.par_iter_mut())
                        .zip(acts.par_chunks(dim).zip(skip))
                        .try_for_each(work)
                })
            }
        })
        .map_err(value_error)?;
        let rewards: Vec<f64> = self.recs.iter().map(|r| r.reward).collect();
        let terminated: Vec<bool> = self.recs.iter().map(|r| r.terminated).collect();
        let truncated: Vec<bool> = self.recs.iter().map(|r| r.truncated).collect();
        let infos = self
            .recs
            .iter()
            .zip(skip)
            .map(|(r, s)| if *s { Ok(None) } else { info(py, r, self.spec.n).map(Some) })
            .collect::<PyResult<Vec<_>>>()?;
        Ok((
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, terminated),
            PyArray1::from_vec(py, truncated),
            infos,
        ))
    }

    /// One step of a single env (num_envs = 1) with `action` (action_dim float64 entries,
    /// finite): Gymnasium's (observation, reward, terminated, truncated, info), fresh objects.
    fn step_single<'py>(&mut self, py: Python<'py>, action: PyReadonlyArray1<'py, f64>) -> PyResult<SingleOut<'py>> {
        let [env] = self.envs.as_mut_slice() else {
            return Err(PyValueError::new_err(format!(
                "step_single needs num_envs = 1, this core has {}",
                self.envs.len()
            )));
        };
        check_shape("action", action.shape(), &[self.spec.action_dim()])?;
        let a = action.as_slice()?;
        let spec = &self.spec;
        let mut obs = vec![0.0f32; spec.obs_dim()];
        let rec = &mut self.recs[0];
        py.detach(|| env.step(spec, a, &mut obs, rec)).map_err(value_error)?;
        let info = info(py, rec, spec.n)?;
        Ok((PyArray1::from_vec(py, obs), rec.reward, rec.terminated, rec.truncated, info))
    }

    /// The info dict of sub-env `i`'s last step.
    fn info<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let rec = self.recs.get(i).ok_or_else(|| PyValueError::new_err(format!("env index {i} out of range")))?;
        info(py, rec, self.spec.n)
    }

    /// Whether each sub-env's episode is over (terminal or truncated) or not started.
    fn done(&self) -> Vec<bool> {
        self.envs.iter().map(|e| e.done).collect()
    }
}

//! `funnelbot._core`: the Python binding of `funnelbot-env`. Conversions and error mapping only;
//! the physics, the stepping API and the validation live in the env crate. Every rollout and batch
//! step runs with the GIL released; arrays go to numpy without copying, and a step allocates no
//! Rust buffers (the actions, records and masks live in the `Core`).

mod arm;
mod arm_env;
mod chain;
mod cluster;
#[cfg(feature = "commands")]
mod driver;
mod episode;
mod info;

use numpy::ndarray::ArrayView2;
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadwriteArray2, PyUntypedArrayMethods, ToPyArray,
};
use pyo3::exceptions::PyValueError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use funnelbot_env::config::MAX_THREADS;

/// The most sub-envs one vector env may hold: each keeps a rollout of its own (some tens of kB),
/// so 65,536 of them take a few GB; more would exhaust memory before a single step.
const MAX_NUM_ENVS: usize = 65_536;
use funnelbot_env::step::{
    ActionMode, INFO_DIM, JointRanges, OBS_DIM, OBS_LIMIT, OBS_NAMES, REWARD_COLUMN, RewardWeights, StepRecord,
    StepSpec, Stepper, TERMINATED_COLUMN, TRUNCATED_COLUMN, info_names, step_many,
};
use funnelbot_env::{ConfigText, Deviation, Error, Layers, Resolved, Trajectory};

/// One sub-env's share of a batch step: (((stepper, observation row), record row), (action row, skip)).
/// One thread's share of a batch step: its envs, their rows of obs, of the records (as written
/// out and as stepped) and of the actions, and their skip flags.
type StepJob<'a> =
    (((&'a mut [Stepper], &'a mut [f32]), (&'a mut [f64], &'a mut [StepRecord])), (&'a [f64], &'a [bool]));

/// Every `funnelbot_env::Error` becomes a `ValueError` whose message names the field.
fn value_error(e: Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn parse_error(e: impl std::fmt::Display) -> Error {
    Error::Parse { message: e.to_string() }
}

/// A config dict (as JSON text) as TOML text, to be layered like a file's.
fn json_as_toml(json: &str) -> Result<String, Error> {
    let v: serde_json::Value = serde_json::from_str(json).map_err(parse_error)?;
    let t = toml::Value::try_from(v).map_err(parse_error)?;
    toml::to_string(&t).map_err(parse_error)
}

/// Preset, then a TOML file's text, then a JSON-encoded dict, then `key.path=value` overrides.
fn layers(
    preset: Option<&str>,
    config_toml: Option<&str>,
    config_json: Option<&str>,
    overrides: &[String],
) -> Result<Layers, Error> {
    let json_text = config_json.map(json_as_toml).transpose()?;
    let texts: Vec<ConfigText<'_>> = [("config", config_toml), ("config", json_text.as_deref())]
        .into_iter()
        .filter_map(|(name, text)| Some(ConfigText { name, text: text? }))
        .collect();
    Layers::from_sources(preset, &texts, overrides)
}

fn torque_rows(table: Option<PyReadonlyArray2<'_, f64>>) -> PyResult<Option<Vec<[f64; 3]>>> {
    let Some(table) = table else { return Ok(None) };
    let shape = table.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "torque_table has shape {shape:?}: expected (n, 3) with columns t, tau1, tau2"
        )));
    }
    let a = table.as_array();
    Ok(Some(a.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect()))
}

fn config_of(
    preset: Option<&str>,
    config_toml: Option<&str>,
    config_json: Option<&str>,
    overrides: &[String],
    torque_table: Option<Vec<[f64; 3]>>,
) -> Result<Resolved, Error> {
    layers(preset, config_toml, config_json, overrides)?.build_with_torque_table(torque_table)
}

/// A rayon pool of `threads` threads (0: rayon's default, one per core); more than
/// [`MAX_THREADS`] is refused, as by the CLIs' `--threads`.
pub(crate) fn pool(threads: usize) -> PyResult<rayon::ThreadPool> {
    if threads > MAX_THREADS {
        return Err(PyValueError::new_err(format!(
            "invalid `threads` = {threads}: expected 1..={MAX_THREADS} (0: one per core)"
        )));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PyValueError::new_err(format!("invalid `threads` = {threads}: {e}")))
}

/// Per-joint columns as a (2, n) array (row i: joint i + 1).
fn joint_array<'py>(py: Python<'py>, cols: [Vec<f64>; 2]) -> PyResult<Bound<'py, PyAny>> {
    let n = cols[0].len();
    let [mut a, b] = cols;
    a.extend_from_slice(&b);
    Ok(a.into_pyarray(py).reshape([2, n])?.into_any())
}

fn trajectory_dict<'py>(py: Python<'py>, tr: Trajectory) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (t, columns) = tr.into_columns();
    d.set_item("t", t.into_pyarray(py))?;
    for (name, joints) in columns {
        d.set_item(name, joint_array(py, joints)?)?;
    }
    Ok(d)
}

/// One rollout. Returns (metrics as JSON, trajectory dict or None, resolved config as TOML).
#[pyfunction]
#[pyo3(signature = (preset=None, config_toml=None, config_json=None, overrides=Vec::new(), torque_table=None))]
fn simulate<'py>(
    py: Python<'py>,
    preset: Option<&str>,
    config_toml: Option<&str>,
    config_json: Option<&str>,
    overrides: Vec<String>,
    torque_table: Option<PyReadonlyArray2<'py, f64>>,
) -> PyResult<(String, Option<Bound<'py, PyDict>>, String)> {
    let rows = torque_rows(torque_table)?;
    let cfg = config_of(preset, config_toml, config_json, &overrides, rows).map_err(value_error)?;
    let rollout = py.detach(|| funnelbot_env::simulate(&cfg)).map_err(value_error)?;
    let metrics = serde_json::to_string(&rollout.metrics).map_err(|e| value_error(parse_error(e)))?;
    let traj = rollout.trajectory.map(|t| trajectory_dict(py, t)).transpose()?;
    Ok((metrics, traj, cfg.to_toml()))
}

/// One config of a batch: (preset, config TOML text, config JSON, overrides).
pub(crate) type BatchItem = (Option<String>, Option<String>, Option<String>, Vec<String>);

/// The configs of a batch, resolved and checked (trajectories off), in parallel in the current
/// rayon pool; the error names the first config (in order) that fails.
fn batch_configs(configs: &[BatchItem]) -> PyResult<Vec<Resolved>> {
    let resolved: Vec<Result<Resolved, Error>> = configs
        .par_iter()
        .map(|(p, t, j, o)| {
            let mut l = layers(p.as_deref(), t.as_deref(), j.as_deref(), o)?;
            l.set("sim.log_period=0.0")?;
            l.build()
        })
        .collect();
    resolved
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.map_err(|e| PyValueError::new_err(format!("config {i}: {e}"))))
        .collect()
}

/// Check a batch as [`rollout_batch`] would, without running it (a cluster's driver refuses bad
/// input before any work is sent).
#[pyfunction]
fn check_batch(configs: Vec<BatchItem>) -> PyResult<()> {
    batch_configs(&configs).map(|_| ())
}

/// Many rollouts in parallel (metrics only), each thread's share on the SIMD lanes of the
/// lockstep engine (the same bits as one `rollout` each). Returns one metrics JSON per config,
/// in order.
#[pyfunction]
#[pyo3(signature = (configs, threads=0))]
fn rollout_batch(py: Python<'_>, configs: Vec<BatchItem>, threads: usize) -> PyResult<Vec<String>> {
    let pool = pool(threads)?;
    let cfgs = py.detach(|| pool.install(|| batch_configs(&configs)))?;
    let results = py.detach(|| batched(&pool, &cfgs, funnelbot_env::simulate_batch));
    metrics_texts(results.into_iter().map(|r| r.map(|r| r.metrics)))
}

/// `cfgs` in the pool's threads, each thread's share one call of `run` (a batched engine: eight
/// lanes at a time), the results in order.
pub(crate) fn batched<C: Sync, R: Send>(pool: &rayon::ThreadPool, cfgs: &[C], run: fn(&[C]) -> Vec<R>) -> Vec<R> {
    pool.install(|| {
        let chunk = funnelbot_env::batch::chunk_len(cfgs.len(), rayon::current_num_threads());
        let chunks: Vec<Vec<R>> = cfgs.par_chunks(chunk).map(run).collect();
        chunks.into_iter().flatten().collect()
    })
}

/// One metrics JSON per rollout, in order; the error names the first config (in order) that failed.
pub(crate) fn metrics_texts<M: serde::Serialize>(
    results: impl IntoIterator<Item = Result<M, Error>>,
) -> PyResult<Vec<String>> {
    results
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            let m = r.map_err(|e| PyValueError::new_err(format!("config {i}: {e}")))?;
            serde_json::to_string(&m).map_err(|e| value_error(parse_error(e)))
        })
        .collect()
}

/// `a` has shape `expected` and is C-contiguous: the buffer is read or written as flat rows, and
/// numpy's `as_slice` accepts a Fortran-ordered array too, whose flat order is by column (its rows
/// would be scrambled). A buffer is not copied: `obs` is written in place.
fn check_buffer<'py>(name: &str, a: &impl PyUntypedArrayMethods<'py>, expected: &[usize]) -> PyResult<()> {
    let shape = a.shape();
    if shape != expected {
        return Err(PyValueError::new_err(format!(
            "`{name}` has shape {}, expected {}",
            tuple(shape),
            tuple(expected)
        )));
    }
    if !a.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "`{name}` is not C-contiguous (a Fortran-ordered or strided view): pass numpy.ascontiguousarray({name})"
        )));
    }
    Ok(())
}

/// A shape as Python prints it: `(2,)`, `(4, 2)`.
fn tuple(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// Copy `a` (shape `shape`, rows of `shape.last()` entries) into `out` as f64, refusing
/// non-finite entries by the action's index (and the env's, for a batch).
fn copy_finite<T: Element + Copy + Into<f64>>(
    a: &Bound<'_, PyArrayDyn<T>>,
    shape: &[usize],
    out: &mut [f64],
) -> PyResult<()> {
    if a.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "invalid action shape {}: expected {}",
            tuple(a.shape()),
            tuple(shape)
        )));
    }
    let a = a.try_readonly().map_err(|e| PyValueError::new_err(format!("invalid action: {e}")))?;
    let dim = shape.last().copied().unwrap_or(1).max(1);
    for (k, (dst, src)) in out.iter_mut().zip(a.as_array().iter()).enumerate() {
        let x: f64 = (*src).into();
        if !x.is_finite() {
            let env = if shape.len() > 1 { format!(" (env {})", k / dim) } else { String::new() };
            return Err(PyValueError::new_err(format!(
                "invalid `action[{}]` = {x}{env}: expected a finite number in [-1, 1]",
                k % dim + 1
            )));
        }
        *dst = x;
    }
    Ok(())
}

/// Read actions of `shape` into `out`: a float32 or float64 array is read in place; anything else
/// goes through `numpy.asarray(actions, float64)` first. Bad input is a `ValueError`.
fn read_actions(actions: &Bound<'_, PyAny>, shape: &[usize], out: &mut [f64]) -> PyResult<()> {
    if let Ok(a) = actions.cast::<PyArrayDyn<f32>>() {
        return copy_finite(a, shape, out);
    }
    if let Ok(a) = actions.cast::<PyArrayDyn<f64>>() {
        return copy_finite(a, shape, out);
    }
    let py = actions.py();
    let bad = || {
        let shown = actions.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
        PyValueError::new_err(format!("invalid action {shown}: expected numbers of shape {}", tuple(shape)))
    };
    let converted = py
        .import(intern!(py, "numpy"))?
        .call_method1(intern!(py, "asarray"), (actions, intern!(py, "float64")))
        .map_err(|_| bad())?;
    let a = converted.cast::<PyArrayDyn<f64>>().map_err(|_| bad())?;
    copy_finite(a, shape, out)
}

/// (rewards, terminated, truncated, infos) of a batch step.
type BatchOut<'py> =
    (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyDict>);

/// (observation, reward, terminated, truncated, info) of a single env's step.
type SingleOut<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>);

/// `num_envs` stepped environments sharing one base config; batch calls step them in parallel
/// on a dedicated rayon pool of `threads` threads (results do not depend on the thread count).
#[pyclass(module = "funnelbot._core")]
struct Core {
    envs: Vec<Stepper>,
    pool: rayon::ThreadPool,
    threads: usize,
    /// The last step's record of every env (num_envs × INFO_DIM, row-major); zeros for an env
    /// that did not step.
    recs: Vec<f64>,
    /// The last step's records as `step_many` wrote them.
    step_recs: Vec<StepRecord>,
    /// The last step's actions (num_envs × action_dim), as f64.
    acts: Vec<f64>,
    /// Per-env flags of the last step: stepped, terminated, truncated.
    stepped: Vec<bool>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

impl Core {
    fn record_view(&self) -> PyResult<ArrayView2<'_, f64>> {
        ArrayView2::from_shape((self.envs.len(), INFO_DIM), &self.recs)
            .map_err(|e| PyValueError::new_err(format!("record buffer: {e}")))
    }

    fn reason(&self, i: usize) -> Option<String> {
        self.envs.get(i).and_then(Stepper::divergence).map(|d| d.reason.clone())
    }
}

#[pymethods]
impl Core {
    /// Every argument is required and, after `mode`, keyword-only: the defaults live once, in
    /// the Python package's `EnvSettings` (`funnelbot/_common.py`), which fills them in.
    #[new]
    #[pyo3(signature = (
        num_envs, mode, *, preset, config_toml, config_json, overrides, agent_period, episode_duration,
        torque_scale, c_bounds, k_bounds, weights, threads
    ))]
    #[allow(clippy::too_many_arguments)] // the resolved settings of `EnvSettings`, one per argument
    fn new(
        num_envs: usize,
        mode: &str,
        preset: Option<&str>,
        config_toml: Option<&str>,
        config_json: Option<&str>,
        overrides: Vec<String>,
        agent_period: f64,
        episode_duration: f64,
        torque_scale: (f64, f64),
        c_bounds: Option<[[f64; 2]; 2]>,
        k_bounds: Option<[[f64; 2]; 2]>,
        weights: (f64, f64, f64, f64),
        threads: usize,
    ) -> PyResult<Self> {
        if !(1..=MAX_NUM_ENVS).contains(&num_envs) {
            return Err(PyValueError::new_err(format!("invalid `num_envs` = {num_envs}: expected 1..={MAX_NUM_ENVS}")));
        }
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(PyValueError::new_err(format!("invalid `threads` = {threads}: expected 1..={MAX_THREADS}")));
        }
        let mode = ActionMode::parse(mode).map_err(value_error)?;
        let cfg = config_of(preset, config_toml, config_json, &overrides, None).map_err(value_error)?;
        let spec = StepSpec {
            mode,
            agent_period,
            episode_duration,
            torque_scale: [torque_scale.0, torque_scale.1],
            c_bounds,
            k_bounds,
            weights: RewardWeights { track: weights.0, torque: weights.1, rate: weights.2, breach: weights.3 },
        };
        let first = Stepper::new(&cfg, spec.clone()).map_err(value_error)?;
        let dim = first.action_dim();
        let mut envs = Vec::with_capacity(num_envs);
        envs.push(first);
        for _ in 1..num_envs {
            envs.push(Stepper::new(&cfg, spec.clone()).map_err(value_error)?);
        }
        Ok(Self {
            envs,
            pool: pool(threads)?,
            threads,
            recs: vec![0.0; num_envs * INFO_DIM],
            step_recs: vec![StepRecord::default(); num_envs],
            acts: vec![0.0; num_envs * dim],
            stepped: vec![false; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Rebuild the thread pool with `threads` threads.
    fn set_threads(&mut self, threads: usize) -> PyResult<()> {
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(PyValueError::new_err(format!("invalid `threads` = {threads}: expected 1..={MAX_THREADS}")));
        }
        self.pool = pool(threads)?;
        self.threads = threads;
        Ok(())
    }

    /// Entries of one action: 4 in gains mode (c_1, c_2, k_1, k_2), 2 otherwise.
    #[getter]
    fn action_dim(&self) -> usize {
        self.envs[0].action_dim()
    }

    /// Gains mode: ((c_lo, c_hi) per joint, (k_lo, k_hi) per joint); None in the other modes.
    fn gain_bounds(&self) -> Option<(JointRanges, JointRanges)> {
        self.envs[0].gain_bounds()
    }

    #[getter]
    fn ticks_per_step(&self) -> u64 {
        self.envs[0].ticks_per_step()
    }

    #[getter]
    fn sample_period(&self) -> f64 {
        self.envs[0].config().sim.sample_period
    }

    #[staticmethod]
    fn obs_names() -> Vec<&'static str> {
        OBS_NAMES.to_vec()
    }

    #[staticmethod]
    fn info_names() -> Vec<String> {
        info_names()
    }

    #[staticmethod]
    fn obs_limit() -> f32 {
        OBS_LIMIT
    }

    /// The resolved base config as TOML.
    fn config_toml(&self) -> String {
        self.envs[0].config().to_toml()
    }

    /// Link lengths (m), for rendering.
    fn link_lengths(&self) -> (f64, f64) {
        let l = self.envs[0].config().plant.length;
        (l[0], l[1])
    }

    /// Reset the envs where `mask` is true, with one episode dict each (in index order); writes
    /// their rows of `obs` (num_envs × OBS_DIM). On an error the other masked envs may have been reset.
    fn reset(
        &mut self,
        py: Python<'_>,
        mask: PyReadonlyArray1<'_, bool>,
        episodes: Vec<Bound<'_, PyDict>>,
        mut obs: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let n = self.envs.len();
        check_buffer("mask", &*mask, &[n])?;
        check_buffer("obs", &**obs, &[n, OBS_DIM])?;
        let mask = mask.as_slice()?;
        let count = mask.iter().filter(|m| **m).count();
        if episodes.len() != count {
            return Err(PyValueError::new_err(format!("{} episode dicts for {count} envs to reset", episodes.len())));
        }
        let mut eps = episodes.iter().map(episode::deviation).collect::<PyResult<Vec<_>>>()?.into_iter();
        let jobs: Vec<Option<Deviation>> = mask.iter().map(|m| if *m { eps.next() } else { None }).collect();
        let obs = obs.as_slice_mut()?;
        let envs = &mut self.envs;
        let results: Vec<Result<(), Error>> = py.detach(|| {
            self.pool.install(|| {
                envs.par_iter_mut()
                    .zip(obs.par_chunks_mut(OBS_DIM))
                    .zip(jobs.par_iter())
                    .map(|((env, o), job)| match job {
                        Some(ep) => env.reset(ep, o),
                        None => Ok(()),
                    })
                    .collect()
            })
        });
        results.into_iter().collect::<Result<(), Error>>().map_err(value_error)
    }

    /// Step the envs where `skip` is false with their rows of `actions` (num_envs × action_dim,
    /// float32 or float64, every entry finite; other array-likes are converted with
    /// `numpy.asarray`), writing their rows of `obs` (num_envs × OBS_DIM; skipped rows are left
    /// as they are). Returns fresh arrays (rewards, terminated, truncated) and Gymnasium's vector
    /// info dict (arrays over the envs, each key `k` with its mask `_k`: the envs that stepped);
    /// a skipped env has reward 0, both flags false and a zero record. Everything is validated
    /// before any env steps.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        skip: PyReadonlyArray1<'py, bool>,
        mut obs: PyReadwriteArray2<'py, f32>,
    ) -> PyResult<BatchOut<'py>> {
        let n = self.envs.len();
        let dim = self.envs[0].action_dim();
        check_buffer("skip", &*skip, &[n])?;
        check_buffer("obs", &**obs, &[n, OBS_DIM])?;
        read_actions(actions, &[n, dim], &mut self.acts)?;
        let skip = skip.as_slice()?;
        if let Some(i) = (0..n).find(|&i| !skip[i] && self.envs[i].is_done()) {
            return Err(PyValueError::new_err(format!(
                "env {i}: the episode is over (or never started): call reset() before step()"
            )));
        }
        let obs = obs.as_slice_mut()?;
        let (envs, recs, acts, out) = (&mut self.envs, &mut self.recs, &self.acts, &mut self.step_recs);
        // Each thread steps its share of the envs with `step_many`: the sub-envs as lanes of the
        // batched engine, in lockstep.
        let work = |(((envs, o), (r, out)), (a, skip)): StepJob<'_>| -> Result<(), Error> {
            step_many(envs, a, skip, o, out)?;
            for ((row, rec), skipped) in r.chunks_mut(INFO_DIM).zip(out.iter()).zip(skip) {
                if *skipped {
                    row.fill(0.0);
                } else {
                    rec.write_row(row);
                }
            }
            Ok(())
        };
        // One thread: step inline; handing the work to the pool costs more than it saves.
        let threads = if n == 1 { 1 } else { self.threads };
        let chunk = funnelbot_env::batch::chunk_len(n, threads);
        let pool = &self.pool;
        py.detach(|| {
            let jobs: Vec<StepJob<'_>> = envs
                .chunks_mut(chunk)
                .zip(obs.chunks_mut(chunk * OBS_DIM))
                .zip(recs.chunks_mut(chunk * INFO_DIM).zip(out.chunks_mut(chunk)))
                .zip(acts.chunks(chunk * dim).zip(skip.chunks(chunk)))
                .collect();
            if threads == 1 {
                jobs.into_iter().try_for_each(work)
            } else {
                pool.install(|| jobs.into_par_iter().try_for_each(work))
            }
        })
        .map_err(value_error)?;
        for (i, r) in self.recs.chunks(INFO_DIM).enumerate() {
            self.stepped[i] = !skip[i];
            self.terminated[i] = r[TERMINATED_COLUMN] > 0.5;
            self.truncated[i] = r[TRUNCATED_COLUMN] > 0.5;
        }
        let recs = self.record_view()?;
        let infos = info::vector_info(py, recs, &self.stepped, |i| self.reason(i))?;
        Ok((
            recs.column(REWARD_COLUMN).to_pyarray(py),
            PyArray1::from_slice(py, &self.terminated),
            PyArray1::from_slice(py, &self.truncated),
            infos,
        ))
    }

    /// One step of a single env (num_envs = 1) with `action` (action_dim entries, float32 or
    /// float64, finite; other array-likes go through `numpy.asarray`). Returns Gymnasium's
    /// (observation, reward, terminated, truncated, info), all fresh objects.
    fn step_single<'py>(&mut self, py: Python<'py>, action: &Bound<'py, PyAny>) -> PyResult<SingleOut<'py>> {
        let [env] = self.envs.as_mut_slice() else {
            return Err(PyValueError::new_err(format!(
                "step_single needs num_envs = 1, this core has {}",
                self.envs.len()
            )));
        };
        let dim = env.action_dim();
        read_actions(action, &[dim], &mut self.acts)?;
        if env.is_done() {
            return Err(PyValueError::new_err("the episode is over (or never started): call reset() before step()"));
        }
        let mut obs = [0.0f32; OBS_DIM];
        let mut rec = StepRecord::default();
        let a = &self.acts[..dim];
        py.detach(|| env.step(a, &mut obs, &mut rec)).map_err(value_error)?;
        rec.write_row(&mut self.recs);
        let info = info::env_info(py, &self.recs, env.divergence().map(|d| d.reason.as_str()))?;
        Ok((PyArray1::from_slice(py, &obs), rec.reward, rec.terminated, rec.truncated, info))
    }

    /// The info dict of env `i`'s last step, in the single env's layout.
    fn info<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let rec = self
            .recs
            .get(i * INFO_DIM..(i + 1) * INFO_DIM)
            .ok_or_else(|| PyValueError::new_err(format!("env index {i} out of range")))?;
        info::env_info(py, rec, self.reason(i).as_deref())
    }

    /// The last step's records (num_envs × INFO_DIM, columns `info_names()`), a copy.
    fn records<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(self.record_view()?.to_pyarray(py))
    }

    /// Whether each env's episode is over (terminal or truncated) or not started.
    fn done(&self) -> Vec<bool> {
        self.envs.iter().map(Stepper::is_done).collect()
    }

    /// The divergence reason of env `i`'s last episode, if it diverged.
    fn divergence_reason(&self, i: usize) -> PyResult<Option<String>> {
        let env = self.envs.get(i).ok_or_else(|| PyValueError::new_err(format!("env index {i} out of range")))?;
        Ok(env.divergence().map(|d| d.reason.clone()))
    }
}

/// The vector instructions the batched engine's lanes use on this CPU: "avx512", "avx2" or
/// "scalar" (detected at run time; the results are the same bits on all).
#[pyfunction]
fn lane_instructions() -> &'static str {
    funnelbot_env::batch::Instructions::detected().name()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(rollout_batch, m)?)?;
    m.add_function(wrap_pyfunction!(check_batch, m)?)?;
    m.add_function(wrap_pyfunction!(lane_instructions, m)?)?;
    m.add_function(wrap_pyfunction!(episode::episode_options, m)?)?;
    m.add_function(wrap_pyfunction!(episode::check_renamed_option, m)?)?;
    m.add_function(wrap_pyfunction!(episode::default_box_json, m)?)?;
    m.add_function(wrap_pyfunction!(episode::box_dimensions, m)?)?;
    m.add_function(wrap_pyfunction!(episode::box_point, m)?)?;
    m.add_function(wrap_pyfunction!(episode::arm_box_point, m)?)?;
    m.add_class::<Core>()?;
    #[cfg(feature = "commands")]
    m.add_function(wrap_pyfunction!(driver::tune_main, m)?)?;
    #[cfg(feature = "commands")]
    m.add_function(wrap_pyfunction!(driver::falsify_main, m)?)?;
    m.add_class::<cluster::CellWorker>()?;
    m.add_class::<chain::PyChain>()?;
    m.add_function(wrap_pyfunction!(arm::simulate_arm, m)?)?;
    m.add_function(wrap_pyfunction!(arm::rollout_arm_batch, m)?)?;
    m.add_function(wrap_pyfunction!(arm::arm_preset_names, m)?)?;
    m.add_class::<arm_env::ArmCore>()?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("INFO_DIM", INFO_DIM)?;
    m.add("MAX_THREADS", MAX_THREADS)?;
    m.add("MAX_NUM_ENVS", MAX_NUM_ENVS)?;
    Ok(())
}

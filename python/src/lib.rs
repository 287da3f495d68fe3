//! `cyclesafe._native`: the crate's value functions, comfort model and navigation simulator
//! for Python (docs/python.md). Every number comes from the crate's own functions, the ones
//! the server and the command line call; this module converts arrays and errors only.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use cyclesafe::app::{Context, LoadedValue};
use cyclesafe::config::Config;
use cyclesafe::nav::env::{EpisodeState, Scenario, scenarios};
use cyclesafe::nav::{Ending, Episode, NavSettings, PolicyName};
use cyclesafe::reach::{Encounter, StateError, TimeToUnsafe, ValueFunctionName};
use cyclesafe::store::events;
use cyclesafe::store::splits::Split;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayLike1, PyArrayLike2};
use pyo3::exceptions::{PyFileNotFoundError, PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn runtime_error(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}

fn anyhow_error(e: anyhow::Error) -> PyErr {
    PyRuntimeError::new_err(format!("{e:#}"))
}

/// The rows of an `(n, 3)` array of `(dx [m], dv [m/s], dy [m])` states, or `(n, 4)` with
/// the vehicle's speed [m/s] last (the game with speed needs it); a row with a non-finite
/// entry is an error naming it (the server refuses such a state too).
fn rows_of(a: &PyArrayLike2<'_, f64, AllowTypeChange>) -> PyResult<Vec<Encounter>> {
    let a = a.as_array();
    if !(a.ncols() == 3 || a.ncols() == 4) {
        return Err(PyValueError::new_err(format!(
            "states must have shape (n, 3), columns dx [m], dv [m/s], dy [m], or (n, 4) with the vehicle's speed [m/s] \
             last; got {:?}",
            a.shape()
        )));
    }
    a.rows()
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            if r.iter().all(|v| v.is_finite()) {
                Ok(Encounter { dx: r[0], dv: r[1], dy: r[2], speed: r.get(3).copied(), yaw: 0.0 })
            } else {
                Err(PyValueError::new_err(format!("states row {i} is not finite: {:?}", r.to_vec())))
            }
        })
        .collect()
}

/// The error of row `i` a value function cannot value.
fn state_error(i: usize, e: StateError) -> PyErr {
    let hint = match e {
        StateError::MissingSpeed => " (give states of shape (n, 4): dx, dv, dy, speed)",
        _ => "",
    };
    PyValueError::new_err(format!("states row {i}: {e}{hint}"))
}

/// One number per query, as a NumPy vector.
fn column<'py, T: numpy::Element>(
    py: Python<'py>,
    q: &[cyclesafe::reach::TimedQuery],
    f: impl Fn(&cyclesafe::reach::TimedQuery) -> T,
) -> Bound<'py, PyArray1<T>> {
    Array1::from_iter(q.iter().map(f)).into_pyarray(py)
}

/// `k` numbers per query (the first `k` of what `f` gives), as an `(n, k)` NumPy array.
fn matrix<'py, const K: usize>(
    py: Python<'py>,
    q: &[cyclesafe::reach::TimedQuery],
    k: usize,
    f: impl Fn(&cyclesafe::reach::TimedQuery) -> [f64; K],
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((q.len(), k), |(i, d)| f(&q[i])[d]).into_pyarray(py)
}

/// The control as `(accel, lateral velocity, yaw)`, the yaw `nan` in the paper's game.
fn control(t: &cyclesafe::reach::TimedQuery) -> [f64; 3] {
    let c = t.query.optimal_control;
    [c.accel, c.lateral_velocity, c.yaw.unwrap_or(f64::NAN)]
}

/// A time to unsafe as a number: `inf` beyond the horizon, `nan` without the times.
fn seconds(t: Option<TimeToUnsafe>) -> f64 {
    match t {
        Some(TimeToUnsafe::Within(s)) => s,
        Some(TimeToUnsafe::Beyond) => f64::INFINITY,
        None => f64::NAN,
    }
}

/// A value function artifact and its directory: `path` is the artifacts folder (with
/// `name`, default `nominal`) or a `value_<name>.npy` file in it.
fn value_location(path: &Path, name: Option<&str>) -> PyResult<(PathBuf, ValueFunctionName)> {
    let parse = |n: &str| n.parse::<ValueFunctionName>().map_err(|e| PyValueError::new_err(format!("name {n:?}: {e}")));
    if path.is_dir() {
        return Ok((path.to_owned(), parse(name.unwrap_or("nominal"))?));
    }
    let file = path.file_name().and_then(|f| f.to_str()).unwrap_or_default();
    let Some(stem) = file.strip_prefix("value_").and_then(|f| f.strip_suffix(".npy")) else {
        return Err(PyFileNotFoundError::new_err(format!(
            "{}: give an artifacts folder or its value_<name>.npy file",
            path.display()
        )));
    };
    let found = parse(stem)?;
    if let Some(n) = name
        && parse(n)? != found
    {
        return Err(PyValueError::new_err(format!("name {n:?} does not match the file {file}")));
    }
    Ok((path.parent().unwrap_or(Path::new(".")).to_owned(), found))
}

/// The configuration an artifact records in its sidecar (what it was computed with).
fn recorded_config(recorded: &serde_json::Value, what: &Path) -> PyResult<Config> {
    serde_json::from_value(recorded.clone()).map_err(|e| {
        PyRuntimeError::new_err(format!("{}: the configuration in its sidecar is not readable: {e}", what.display()))
    })
}

/// A safety value function [m] of the cyclist-vehicle game: over `(dx, v_c, dy, v)` in the
/// game with the vehicle's speed (the default), over `(dx, dv, dy)` in the paper's; with its
/// tube of horizons and its times to unsafe (docs/model.md sections 2 and 7).
#[pyclass(frozen, module = "cyclesafe._native")]
struct ValueFunction {
    inner: cyclesafe::reach::ValueFunction,
    name: ValueFunctionName,
    path: PathBuf,
    /// The configuration it records (the safety filter of a scene's conflict flag).
    config: Config,
}

impl ValueFunction {
    /// The value answer of every row, the GIL released while they are computed.
    fn queries(
        &self,
        py: Python<'_>,
        states: &PyArrayLike2<'_, f64, AllowTypeChange>,
        horizon: Option<f64>,
    ) -> PyResult<Vec<cyclesafe::reach::TimedQuery>> {
        if let Some(tau) = horizon {
            let top = self.inner.horizon();
            if !(tau.is_finite() && tau >= 0.0 && tau <= top + 1e-12) {
                return Err(PyValueError::new_err(format!("horizon {tau}: must be in [0, {top}] s")));
            }
        }
        let rows = rows_of(states)?;
        let answers: Vec<Result<Option<cyclesafe::reach::TimedQuery>, StateError>> =
            py.detach(|| rows.iter().map(|s| self.inner.query_timed(s, horizon)).collect());
        answers
            .into_iter()
            .enumerate()
            .map(|(i, a)| {
                a.map_err(|e| state_error(i, e))?
                    .ok_or_else(|| PyValueError::new_err(format!("states row {i}: no value at horizon {horizon:?}")))
            })
            .collect()
    }
}

#[pymethods]
impl ValueFunction {
    /// Loads a value function: `path` is an artifacts folder (then `name` is `"nominal"`
    /// or `"comfort"`, default nominal) or its `value_<name>.npy`. The artifact is checked
    /// as the server checks it (hashes, sidecar, tube, times), against the configuration it
    /// records.
    #[staticmethod]
    #[pyo3(signature = (path, name = None))]
    fn load(py: Python<'_>, path: PathBuf, name: Option<&str>) -> PyResult<Self> {
        let (dir, name) = value_location(&path, name)?;
        py.detach(|| {
            let meta = cyclesafe::artifact::read_meta(&dir, name).map_err(runtime_error)?;
            let config = recorded_config(&meta.config, &dir)?;
            let (inner, _) = cyclesafe::artifact::load_value_function(&dir, name, &config).map_err(runtime_error)?;
            Ok(Self { inner, name, path: dir, config })
        })
    }

    /// `V(s)` [m] of each row of `states` (shape `(n, 4)`: dx [m], dv = v_c - v [m/s], dy [m],
    /// the vehicle's speed v [m/s]; `(n, 3)` without the speed for the paper's game) at
    /// `horizon` [s] (default: the full horizon T); `V <= 0` is unsafe. Off the grid, the one
    /// off-grid rule (first-order extrapolation, clamped).
    #[pyo3(signature = (states, horizon = None))]
    fn value<'py>(
        &self,
        py: Python<'py>,
        states: PyArrayLike2<'py, f64, AllowTypeChange>,
        horizon: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(column(py, &self.queries(py, &states, horizon)?, |t| t.query.value))
    }

    /// `D_s V(s)` of each row over the game's axes ([`ValueFunction::axes`]: shape `(n, 4)`
    /// per unit of dx [m], v_c [m/s], dy [m], v [m/s] in the game with speed, `(n, 3)` over
    /// dx, dv, dy in the paper's), at `horizon` [s] (default T). Off the grid, the nearest grid
    /// point's.
    #[pyo3(signature = (states, horizon = None))]
    fn gradient<'py>(
        &self,
        py: Python<'py>,
        states: PyArrayLike2<'py, f64, AllowTypeChange>,
        horizon: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(matrix(py, &self.queries(py, &states, horizon)?, self.inner.grid().dim(), |t| t.query.gradient))
    }

    /// The HJ optimal safe control of each row, shape `(n, 3)`: acceleration [m/s^2],
    /// lateral velocity [m/s] and yaw angle [rad] of the vehicle (`nan` in the paper's game,
    /// whose vehicle has no yaw), at `horizon` [s] (default T).
    #[pyo3(signature = (states, horizon = None))]
    fn optimal_control<'py>(
        &self,
        py: Python<'py>,
        states: PyArrayLike2<'py, f64, AllowTypeChange>,
        horizon: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(matrix(py, &self.queries(py, &states, horizon)?, 3, control))
    }

    /// Time to unsafe [s] of each row: the smallest horizon at which the cyclist can force a
    /// collision (0 inside the collision disc), `inf` where the state stays safe for the
    /// whole horizon T (for a converged value function: at any time).
    fn time_to_unsafe<'py>(
        &self,
        py: Python<'py>,
        states: PyArrayLike2<'py, f64, AllowTypeChange>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let rows = rows_of(&states)?;
        let t: Vec<Result<Option<TimeToUnsafe>, StateError>> =
            py.detach(|| rows.iter().map(|s| self.inner.time_to_unsafe(s)).collect());
        let t: Vec<f64> = t
            .into_iter()
            .enumerate()
            .map(|(i, t)| t.map(seconds).map_err(|e| state_error(i, e)))
            .collect::<PyResult<_>>()?;
        Ok(Array1::from(t).into_pyarray(py))
    }

    /// Everything a value answer holds, for each row at `horizon` [s] (default T), as a dict
    /// of arrays: `value` [m], `gradient` (n, axes), `optimal_control` (n, 3), `unsafe`
    /// (bool), `inside` (bool: on the grid), `time_to_unsafe` [s] (`inf`: safe for the whole
    /// horizon; `nan` without the times).
    #[pyo3(signature = (states, horizon = None))]
    fn query<'py>(
        &self,
        py: Python<'py>,
        states: PyArrayLike2<'py, f64, AllowTypeChange>,
        horizon: Option<f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let q = self.queries(py, &states, horizon)?;
        let out = PyDict::new(py);
        out.set_item("value", column(py, &q, |t| t.query.value))?;
        out.set_item("gradient", matrix(py, &q, self.inner.grid().dim(), |t| t.query.gradient))?;
        out.set_item("optimal_control", matrix(py, &q, 3, control))?;
        out.set_item("unsafe", column(py, &q, |t| t.query.unsafe_))?;
        out.set_item("inside", column(py, &q, |t| t.query.inside()))?;
        out.set_item("time_to_unsafe", column(py, &q, |t| seconds(t.time_to_unsafe)))?;
        Ok(out)
    }

    /// The value of a scene of several cyclists (docs/model.md section 5a), as `cyclesafe
    /// scene` and `POST /v1/scenes/value` give it: `cyclists` of shape `(k, 3)` (dx [m],
    /// dv [m/s], dy [m] of each, relative to the one vehicle; 1 to 64, no two alike), the
    /// vehicle's `speed` [m/s] (the game with speed needs it) at `horizon` [s] (default T).
    /// A dict: `values` and `time_to_unsafe` per cyclist, `critical` (the index of the
    /// smallest value), `value` (the scene's: the smallest, an upper bound on the joint
    /// value), `conflict` (with `conflict=True`: whether no action keeps every cyclist above
    /// the filter's margin although each is above it, with the road open; `None` when not
    /// asked and without the speed; it costs a filter decision) and
    /// `conflict_scope` (what the flag covers: its absence is no certificate).
    #[pyo3(signature = (cyclists, speed = None, horizon = None, conflict = false))]
    fn scene<'py>(
        &self,
        py: Python<'py>,
        cyclists: PyArrayLike2<'py, f64, AllowTypeChange>,
        speed: Option<f64>,
        horizon: Option<f64>,
        conflict: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let a = cyclists.as_array();
        let most = self.config.service.max_scene_cyclists;
        if a.ncols() != 3 || a.nrows() == 0 || a.nrows() > most {
            return Err(PyValueError::new_err(format!(
                "cyclists must have shape (k, 3) with 1 <= k <= {most}, columns dx [m], dv [m/s], dy [m]; got {:?}",
                a.shape()
            )));
        }
        if let Some(tau) =
            horizon.filter(|tau| !(tau.is_finite() && *tau > 0.0 && *tau <= self.inner.horizon() + 1e-12))
        {
            return Err(PyValueError::new_err(format!("horizon {tau}: must be in (0, {}] s", self.inner.horizon())));
        }
        let mut states = Vec::with_capacity(a.nrows());
        for (i, r) in a.rows().into_iter().enumerate() {
            let state = cyclesafe::app::inputs::RelativeState { dx: r[0], dv: r[1], dy: r[2], speed };
            let checked = cyclesafe::app::inputs::Quantity::check(&state, &format!("cyclists row {i}"))
                .map_err(|e| PyValueError::new_err(format!("{}: {}", e.field, e.message)))?;
            if let Some(j) = states.iter().position(|s: &Encounter| (s.dx, s.dv, s.dy) == (r[0], r[1], r[2])) {
                return Err(PyValueError::new_err(format!("cyclists row {i}: the same state as row {j}")));
            }
            states.push(checked);
        }
        let scene = py
            .detach(|| cyclesafe::app::scenes::value_scene(&self.config, &self.inner, &states, horizon, conflict))
            .map_err(|(i, e)| state_error(i, e))?;
        let out = PyDict::new(py);
        out.set_item("values", column(py, &scene.answers, |t| t.query.value))?;
        out.set_item("time_to_unsafe", column(py, &scene.answers, |t| seconds(t.time_to_unsafe)))?;
        out.set_item("critical", scene.critical)?;
        out.set_item("value", scene.value)?;
        out.set_item("conflict", scene.conflict)?;
        out.set_item("conflict_scope", cyclesafe::app::scenes::CONFLICT_SCOPE)?;
        Ok(out)
    }

    /// `"nominal"` or `"comfort"`.
    #[getter]
    fn name(&self) -> &'static str {
        self.name.as_str()
    }

    /// The horizon T of its values [s]: where the solve converged (the game with speed), or
    /// the paper's game's fixed one.
    #[getter]
    fn horizon(&self) -> f64 {
        self.inner.horizon()
    }

    /// Whether the solve converged (None: solved to a fixed horizon).
    #[getter]
    fn converged(&self) -> Option<bool> {
        self.inner.converged()
    }

    /// The game: `"speed-4d"` or `"paper-3d"`.
    #[getter]
    fn game(&self) -> &'static str {
        self.inner.model().game_name()
    }

    /// The grid's axes by name, in the array's order: `("dx", "vc", "dy", "v")` or
    /// `("dx", "dv", "dy")`.
    #[getter]
    fn axes(&self) -> Vec<&'static str> {
        self.inner.model().axis_names().to_vec()
    }

    /// The stored horizons of the tube [s], ascending (empty without a tube).
    #[getter]
    fn horizons(&self) -> Vec<f64> {
        self.inner.tube().map(|t| t.horizons.clone()).unwrap_or_default()
    }

    /// The collision radius r [m] (V >= -r; V = -r at the cyclist's centre).
    #[getter]
    fn collision_radius(&self) -> f64 {
        self.inner.collision_radius()
    }

    /// The grid: per axis ([`ValueFunction::axes`]), `(min, max, nodes)`.
    #[getter]
    fn grid(&self) -> Vec<(f64, f64, usize)> {
        self.inner.grid().axes.iter().map(|a| (a.min, a.max, a.nodes)).collect()
    }

    /// The node values, shaped like the grid (one dimension per axis), float32 [m].
    #[getter]
    fn values<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        self.inner.values().to_owned().into_pyarray(py)
    }

    fn __repr__(&self) -> String {
        let shape: Vec<String> = self.inner.grid().shape().iter().map(usize::to_string).collect();
        format!(
            "ValueFunction(name={:?}, path={:?}, game={:?}, grid={}, horizon={})",
            self.name.as_str(),
            self.path.display().to_string(),
            self.inner.model().game_name(),
            shape.join("x"),
            self.inner.horizon()
        )
    }
}

/// The cyclist-comfort autoencoder (docs/model.md section 3): a sample is comfortable
/// (`target`) when its reconstruction error is at most the threshold.
#[pyclass(frozen, module = "cyclesafe._native")]
struct ComfortModel {
    inner: cyclesafe::comfort::ComfortModel,
}

#[pymethods]
impl ComfortModel {
    /// Loads `comfort_model.onnx` and its sidecar from an artifacts folder, checked against
    /// the configuration the sidecar records. Needs ONNX Runtime (the `onnxruntime` wheel).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        py.detach(|| {
            let meta = cyclesafe::artifact::read_comfort_meta(&path).map_err(runtime_error)?;
            let config = recorded_config(&meta.config, &path)?;
            let (inner, _) = cyclesafe::artifact::load_comfort_model(&path, &config).map_err(runtime_error)?;
            Ok(Self { inner })
        })
    }

    /// Reconstruction error and label of each row of `samples`, shape `(n, 4)`: dx [m],
    /// dv [m/s], dy [m], da (the cyclist's acceleration) [m/s^2]. Returns `(errors, labels)`:
    /// float32 errors and a list of `"target"` / `"outlier"`.
    fn classify<'py>(
        &self,
        py: Python<'py>,
        samples: PyArrayLike2<'py, f32, AllowTypeChange>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Vec<&'static str>)> {
        let a = samples.as_array();
        if a.ncols() != 4 {
            return Err(PyValueError::new_err(format!(
                "samples must have shape (n, 4), columns dx, dv, dy, da; got {:?}",
                a.shape()
            )));
        }
        let rows: Vec<[f32; 4]> = a.rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
        if let Some(i) = rows.iter().position(|r| r.iter().any(|v| !v.is_finite())) {
            return Err(PyValueError::new_err(format!("samples row {i} is not finite: {:?}", rows[i])));
        }
        let out = py.detach(|| self.inner.classify(&rows)).map_err(runtime_error)?;
        let errors = Array1::from_iter(out.iter().map(|c| c.error)).into_pyarray(py);
        let labels = out
            .iter()
            .map(|c| match c.label {
                cyclesafe::comfort::ComfortLabel::Target => "target",
                cyclesafe::comfort::ComfortLabel::Outlier => "outlier",
            })
            .collect();
        Ok((errors, labels))
    }

    /// Errors above this are outliers.
    #[getter]
    fn threshold(&self) -> f32 {
        self.inner.threshold
    }
}

/// One environment of a [`Simulator`]: its scenario and episode state; `None` before the
/// first reset, and ended episodes wait for the next step to reset them.
#[derive(Clone, Copy)]
struct Slot {
    scenario: usize,
    state: Option<EpisodeState>,
}

/// The navigation simulator behind `cyclesafe.envs`: `num_envs` episodes of the events of
/// a split, stepped together (docs/python.md).
#[pyclass(module = "cyclesafe._native")]
struct Simulator {
    scenarios: Arc<Vec<Scenario>>,
    nav: Arc<NavSettings>,
    value: Arc<cyclesafe::reach::ValueFunction>,
    slots: Vec<Slot>,
    /// Cyclists observed: the critical one, then `nearest - 1` more.
    nearest: usize,
}

impl Simulator {
    fn slot(&self, i: usize) -> PyResult<&Slot> {
        self.slots.get(i).ok_or_else(|| PyIndexError::new_err(format!("environment {i} of {}", self.slots.len())))
    }

    fn episode(&self, slot: &Slot) -> PyResult<Episode<'_>> {
        let state = slot
            .state
            .ok_or_else(|| PyRuntimeError::new_err("the environment has not been reset yet: reset it first"))?;
        Ok(Episode::resume(&self.scenarios[slot.scenario], &self.nav, &self.value, state))
    }

    fn start(&mut self, i: usize, scenario: usize) -> PyResult<Vec<f32>> {
        if scenario >= self.scenarios.len() {
            return Err(PyIndexError::new_err(format!("event index {scenario} of {}", self.scenarios.len())));
        }
        let e = Episode::new(&self.scenarios[scenario], &self.nav, &self.value);
        let obs = e.observation_with_nearest(self.nearest);
        self.slots[i] = Slot { scenario, state: Some(e.state()) };
        Ok(obs)
    }
}

fn split_of(name: &str) -> PyResult<Split> {
    Split::ALL
        .into_iter()
        .find(|s| s.as_str() == name)
        .ok_or_else(|| PyValueError::new_err(format!("split {name:?}: train, validation or test")))
}

/// The most cyclists an observation holds.
const MAX_NEAREST: usize = 8;

#[pymethods]
impl Simulator {
    /// `num_envs` environments on the events of `split` (`train`, `validation`, `test`) of
    /// the store, rewarded with the value function of `reward` (`fisac19`: V_nominal,
    /// `ours`: V_comfort), as the configuration (`profile`, `config` file, `overrides`
    /// `key=value` as for `--set`) says, relative to the working directory. With `scenes`,
    /// each of the split's scenes is one episode with all its cyclists (docs/model.md
    /// section 8): the observation is the critical cyclist's, followed, with `nearest` > 1,
    /// by the `nearest - 1` nearest others as `(seen, dx, dv, dy)`.
    #[new]
    #[pyo3(signature = (num_envs = 1, split = "train", reward = "ours", profile = None, config = None, overrides = Vec::new(), scenes = false, nearest = 1))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        split: &str,
        reward: &str,
        profile: Option<String>,
        config: Option<PathBuf>,
        overrides: Vec<String>,
        scenes: bool,
        nearest: usize,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        if !(1..=MAX_NEAREST).contains(&nearest) {
            return Err(PyValueError::new_err(format!("nearest must be 1 to {MAX_NEAREST} (cyclists observed)")));
        }
        let split = split_of(split)?;
        let reward = match reward {
            "fisac19" => PolicyName::Fisac19,
            "ours" => PolicyName::Ours,
            other => return Err(PyValueError::new_err(format!("reward {other:?}: fisac19 or ours"))),
        };
        py.detach(|| {
            let config = Config::load(profile.as_deref(), config.as_deref(), &overrides)
                .map_err(|e| PyValueError::new_err(format!("configuration: {e}")))?;
            let nav = NavSettings::from_config(&config);
            let value = LoadedValue::load(&config, reward.value_function()).map_err(anyhow_error)?.value;
            let url = config.store.url.to_string();
            let ctx = Context::new(config).map_err(anyhow_error)?;
            // The one split asked for, not all three.
            let loaded = ctx.block_on(async { anyhow::Ok(events::load_split(ctx.store().await?, split).await?) });
            ctx.close(std::time::Duration::from_secs(5));
            let events = loaded.map_err(anyhow_error)?;
            let scenarios: Vec<Scenario> = if scenes {
                cyclesafe::app::split_scenes(&events, &nav).into_iter().map(|(s, _)| s).collect()
            } else {
                scenarios(events.iter().map(|e| (&e.event, e.id)), &nav)
            };
            if scenarios.is_empty() {
                return Err(PyRuntimeError::new_err(format!(
                    "the store {url} holds no events in that split; run `cyclesafe data ensure` with the same configuration"
                )));
            }
            Ok(Self {
                scenarios: Arc::new(scenarios),
                nav: Arc::new(nav),
                value: Arc::new(value),
                slots: vec![Slot { scenario: 0, state: None }; num_envs],
                nearest,
            })
        })
    }

    /// The step [s].
    #[getter]
    fn dt(&self) -> f64 {
        self.nav.dt
    }

    /// Environments stepped together.
    #[getter]
    fn num_envs(&self) -> usize {
        self.slots.len()
    }

    /// Entries of an observation: 7, and 4 more per cyclist observed beyond the critical one.
    #[getter]
    fn observation_size(&self) -> usize {
        cyclesafe::nav::env::OBSERVATION + 4 * (self.nearest - 1)
    }

    /// The store's ids of the split's events, in order (an event's index is its place here;
    /// of a scene: its first event's id).
    #[getter]
    fn event_ids(&self) -> Vec<i64> {
        self.scenarios.iter().map(|s| s.event_id.unwrap_or(-1)).collect()
    }

    /// The discrete actions, by index: `(acceleration [m/s^2], yaw angle to the road [rad])`.
    #[getter]
    fn actions(&self) -> Vec<(f64, f64)> {
        self.nav.actions.all().map(|a| (a.accel, a.yaw)).collect()
    }

    /// What each observation entry is divided by: dx [m], dv [m/s], dy [m], speed [m/s],
    /// distance to the left and right lane lines [m], distance to the goal [m].
    #[getter]
    fn observation_scale(&self) -> Vec<f64> {
        cyclesafe::nav::env::OBSERVATION_SCALE.to_vec()
    }

    /// Starts environment `i` on the event at `event` (an index into `event_ids`); returns
    /// its observation.
    fn reset<'py>(&mut self, py: Python<'py>, i: usize, event: usize) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.slot(i)?;
        let obs = self.start(i, event)?;
        Ok(Array1::from_iter(obs).into_pyarray(py))
    }

    /// Steps every environment with its action (`actions`, shape `(num_envs,)`); an
    /// environment whose episode ended at the previous step starts the event at its entry
    /// of `next_events` instead, with reward 0 and neither flag set (Gymnasium's next-step
    /// autoreset). Returns observations `(num_envs, observation_size)` float32, rewards, `terminated` (the
    /// goal, a collision, off the road), `truncated` (the time limit), how each episode
    /// ended at this step (uint8: 0 it goes on, then the index in `ENDINGS` plus one) and
    /// whether each environment was reset by this call.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyArrayLike1<'py, i64, AllowTypeChange>,
        next_events: PyArrayLike1<'py, i64, AllowTypeChange>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<u8>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let (actions, next) = (actions.as_array().to_vec(), next_events.as_array().to_vec());
        let n = self.slots.len();
        if actions.len() != n || next.len() != n {
            return Err(PyValueError::new_err(format!(
                "give one action and one next event per environment ({n}); got {} and {}",
                actions.len(),
                next.len()
            )));
        }
        // Everything is checked before any environment moves: an error changes nothing.
        if let Some(i) = self.slots.iter().position(|s| s.state.is_none()) {
            return Err(PyRuntimeError::new_err(format!("environment {i} has not been reset yet: reset first")));
        }
        let count = self.nav.actions.len();
        if let Some(a) = actions.iter().find(|a| !(0..count as i64).contains(a)) {
            return Err(PyValueError::new_err(format!("action {a}: actions are 0 to {}", count - 1)));
        }
        let events = self.scenarios.len() as i64;
        if let Some(e) = next.iter().find(|e| !(0..events).contains(e)) {
            return Err(PyValueError::new_err(format!("next event {e}: event indices are 0 to {}", events - 1)));
        }
        let mut obs = Array2::<f32>::zeros((n, self.observation_size()));
        let (mut reward, mut terminated, mut truncated, mut ending, mut reset) =
            (vec![0.0; n], vec![false; n], vec![false; n], vec![0u8; n], vec![false; n]);
        py.detach(|| {
            for i in 0..n {
                let slot = self.slots[i];
                let state = slot.state.expect("checked above");
                let o = if state.ending().is_some() {
                    reset[i] = true;
                    let e = Episode::new(&self.scenarios[next[i] as usize], &self.nav, &self.value);
                    self.slots[i] = Slot { scenario: next[i] as usize, state: Some(e.state()) };
                    e.observation_with_nearest(self.nearest)
                } else {
                    let mut e = Episode::resume(&self.scenarios[slot.scenario], &self.nav, &self.value, state);
                    let record = e.step(self.nav.actions.get(actions[i] as usize));
                    reward[i] = record.reward.total();
                    match e.ending() {
                        Some(Ending::TimeLimit) => truncated[i] = true,
                        Some(_) => terminated[i] = true,
                        None => {}
                    }
                    ending[i] =
                        e.ending().map_or(0, |end| 1 + Ending::ALL.iter().position(|x| *x == end).unwrap_or(0) as u8);
                    self.slots[i].state = Some(e.state());
                    e.observation_with_nearest(self.nearest)
                };
                obs.row_mut(i).assign(&Array1::from_iter(o));
            }
        });
        Ok((
            obs.into_pyarray(py),
            Array1::from(reward).into_pyarray(py),
            Array1::from(terminated).into_pyarray(py),
            Array1::from(truncated).into_pyarray(py),
            Array1::from(ending).into_pyarray(py),
            Array1::from(reset).into_pyarray(py),
        ))
    }

    /// What environment `i` is doing: `event_id`, `time` [s], `steps`, `ending` (None while
    /// it runs; `goal`, `collision`, `off-road`, `time-limit`), `relative_state` (dx, dv,
    /// dy), `speed` (the vehicle's [m/s]), `value` (V of its reward's value function at that
    /// state [m]), `cyclists` (how many it sees: one for an event, those seen so far of a
    /// scene; `relative_state` and `value` are the critical one's).
    fn info<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let slot = *self.slot(i)?;
        let e = self.episode(&slot)?;
        let out = PyDict::new(py);
        out.set_item("event_id", self.scenarios[slot.scenario].event_id.unwrap_or(-1))?;
        out.set_item("time", e.time())?;
        out.set_item("steps", e.steps())?;
        out.set_item("ending", e.ending().map(Ending::as_str))?;
        out.set_item("relative_state", e.relative().to_vec())?;
        out.set_item("speed", e.av().v)?;
        out.set_item("value", self.value.at(&e.encounter()).ok().map(|v| v.value))?;
        out.set_item("cyclists", e.cyclists().len())?;
        Ok(out)
    }

    /// A picture of environment `i` seen from above, shape `(height, width, 3)` uint8.
    #[pyo3(signature = (i, width = 640, height = 240))]
    fn render<'py>(&self, py: Python<'py>, i: usize, width: u32, height: u32) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let slot = *self.slot(i)?;
        let e = self.episode(&slot)?;
        let scenario = &self.scenarios[slot.scenario];
        let scene = cyclesafe::plot::scene::Scene {
            road: scenario.road,
            goal_x: scenario.goal_x,
            av: e.av(),
            cyclists: e.cyclists().iter().map(|c| [c[0], c[1]]).collect(),
            collision_radius: self.nav.collision_radius,
            time: e.time(),
            value: self.value.at(&e.encounter()).ok().map(|v| v.value),
            note: match (scenario.event_id, e.ending()) {
                (Some(id), Some(end)) => format!("event {id}: {}", end.as_str()),
                (Some(id), None) => format!("event {id}"),
                (None, _) => String::new(),
            },
        };
        let rgb = py.detach(|| cyclesafe::plot::scene::render_rgb(&scene, width, height)).map_err(anyhow_error)?;
        let img = Array3::from_shape_vec((height as usize, width as usize, 3), rgb).map_err(runtime_error)?;
        Ok(img.into_pyarray(py))
    }
}

/// The native part of the `cyclesafe` package.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<ValueFunction>()?;
    m.add_class::<ComfortModel>()?;
    m.add_class::<Simulator>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("ENDINGS", Ending::ALL.map(Ending::as_str).to_vec())?;
    Ok(())
}

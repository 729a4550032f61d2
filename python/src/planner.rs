//! SMBS from Python: the core's planner over the user's batched callables, the seeded
//! generator it lends them, and native stand-ins (`TrueModel`, `TableQ`) for the same
//! interfaces.

use std::sync::{Arc, Mutex};

use delayrl::env::{AugmentedState, Obs};
use delayrl::error::Error;
use delayrl::model::{Model, ModelStep, PathStates, Paths, TrueModel};
use delayrl::policy::{QFunction, Scratch, Smbs, SmbsConfig, TableQ};
use delayrl::rng::{Rng, RngExt, SeedableRng, Stream, seeded};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{obs_guess, type_name};
use crate::{chain_err, guard};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Generator>()?;
    m.add_class::<Planner>()?;
    m.add_class::<NativeModel>()?;
    m.add_class::<NativeQ>()
}

// --- The generator lent to Python callables -------------------------------------------

/// The planner's seeded generator, lent to a model callable for the length of one call.
/// Its draws are the Rust ChaCha stream's own, so a plan is reproducible from its seed;
/// kept past the call it refuses to draw.
#[pyclass(module = "delayrl._core")]
pub struct Generator {
    rng: Mutex<Option<Rng>>,
}

impl Generator {
    fn with<T>(&self, f: impl FnOnce(&mut Rng) -> T) -> PyResult<T> {
        let mut slot = self.rng.lock().expect("not poisoned");
        let rng = slot.as_mut().ok_or_else(|| {
            PyRuntimeError::new_err("this generator was lent for one model call and that call has returned")
        })?;
        Ok(f(rng))
    }
}

#[pymethods]
impl Generator {
    /// A standalone generator seeded with `seed` (for tests and for calling a
    /// `TrueModel` directly).
    #[new]
    #[pyo3(signature = (seed=0))]
    fn new(seed: u64) -> Self {
        Self { rng: Mutex::new(Some(seeded(seed, Stream::Planning))) }
    }

    /// `size` uniform floats in `[0, 1)` (one float without `size`).
    #[pyo3(signature = (size=None))]
    fn random<'py>(&self, py: Python<'py>, size: Option<usize>) -> PyResult<Bound<'py, PyAny>> {
        match size {
            None => Ok(self.with(|r| r.random::<f64>())?.into_pyobject(py)?.into_any()),
            Some(n) => {
                Ok(PyArray1::from_vec(py, self.with(|r| (0..n).map(|_| r.random::<f64>()).collect::<Vec<_>>())?)
                    .into_any())
            }
        }
    }

    /// `size` standard normal floats.
    fn normal<'py>(&self, py: Python<'py>, size: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        use rand_distr::{Distribution, StandardNormal};
        let v = self.with(|r| (0..size).map(|_| StandardNormal.sample(r)).collect::<Vec<f64>>())?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// `size` integers in `0..high`.
    fn integers<'py>(&self, py: Python<'py>, high: u64, size: usize) -> PyResult<Bound<'py, PyArray1<u64>>> {
        if high == 0 {
            return Err(PyValueError::new_err("integers: high must be >= 1"));
        }
        let v = self.with(|r| (0..size).map(|_| r.random_range(0..high)).collect::<Vec<_>>())?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// A `numpy.random.Generator` seeded by one draw of this one, for numpy's full API.
    fn numpy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let seed = self.with(|r| r.random::<u64>())?;
        py.import("numpy.random")?.call_method1("default_rng", (seed,))
    }
}

/// Lends `rng` to Python as a [`Generator`] for one call of `f`, then takes it back.
fn lend<'py, T>(py: Python<'py>, rng: &mut Rng, f: impl FnOnce(&Bound<'py, Generator>) -> PyResult<T>) -> PyResult<T> {
    let taken = std::mem::replace(rng, Rng::seed_from_u64(0));
    let handle = Bound::new(py, Generator { rng: Mutex::new(Some(taken)) })?;
    let result = f(&handle);
    *rng = handle.borrow().rng.lock().expect("not poisoned").take().expect("lent generator returned once");
    result
}

// --- SMBS over Python callables -------------------------------------------------------

/// Where the Python exception of a failed callback waits to be re-raised.
#[derive(Default)]
struct Raised(Mutex<Option<PyErr>>);

impl Raised {
    fn keep(&self, e: PyErr) -> Error {
        let text = e.to_string();
        *self.0.lock().expect("not poisoned") = Some(e);
        Error::Mismatch(text)
    }
    fn take(&self) -> Option<PyErr> {
        self.0.lock().expect("not poisoned").take()
    }
}

/// A model from a Python callable `model(states, actions, rng) -> (next_states,
/// terminated)`, called once per delay step with the paths not yet terminated.
struct CallableModel {
    f: Py<PyAny>,
    raised: Arc<Raised>,
}

/// Live paths' states as the numpy array a callable receives: `int64 (k,)` for
/// discrete states, `float32 (k, dim)` for vectors.
fn live_states<'py>(py: Python<'py>, states: &PathStates, live: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(match states {
        PathStates::Discrete(s) => {
            PyArray1::from_vec(py, live.iter().map(|&i| s[i] as i64).collect::<Vec<_>>()).into_any()
        }
        PathStates::Vector { dim, data } => {
            let rows: Vec<f32> = live.iter().flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied()).collect();
            PyArray1::from_vec(py, rows).reshape([live.len(), *dim])?.into_any()
        }
        PathStates::Images(_) => return Err(PyValueError::new_err("Python models take discrete or vector states")),
    })
}

/// A callable's 1-D result as `n` values of `dtype`, or an error naming `what` it is and
/// what it must be.
fn column<T: numpy::Element + Copy>(
    obj: &Bound<'_, PyAny>,
    dtype: &str,
    n: usize,
    what: &str,
    must: &str,
) -> PyResult<Vec<T>> {
    let arr = obj.py().import("numpy")?.call_method1("asarray", (obj, dtype))?;
    let arr: numpy::PyReadonlyArray1<'_, T> =
        arr.extract().map_err(|_| PyValueError::new_err(format!("model: the {what} must be {must}")))?;
    let v = arr.as_slice()?.to_vec();
    if v.len() != n {
        return Err(PyValueError::new_err(format!("model: {} {what} returned for {n} states", v.len())));
    }
    Ok(v)
}

/// Writes a callable's next states back into the live paths.
fn store_states(states: &mut PathStates, live: &[usize], next: &Bound<'_, PyAny>) -> PyResult<()> {
    let np = next.py().import("numpy")?;
    match states {
        PathStates::Discrete(s) => {
            let v: Vec<i64> = column(next, "int64", live.len(), "next states", "a 1-D int array")?;
            for (&i, &x) in live.iter().zip(&v) {
                s[i] = usize::try_from(x)
                    .map_err(|_| PyValueError::new_err(format!("model: next state {x} is negative")))?;
            }
        }
        PathStates::Vector { dim, data } => {
            let arr = np.call_method1("asarray", (next, "float32"))?;
            let arr: PyReadonlyArray2<'_, f32> = arr.extract().map_err(|_| {
                PyValueError::new_err(format!(
                    "model: next_states must be a 2-D array of shape ({}, {dim})",
                    live.len()
                ))
            })?;
            if arr.shape() != [live.len(), *dim] {
                return Err(PyValueError::new_err(format!(
                    "model: next_states has shape {:?}; expected ({}, {dim})",
                    arr.shape(),
                    live.len()
                )));
            }
            let v = arr.as_array();
            for (k, &i) in live.iter().enumerate() {
                for j in 0..*dim {
                    data[i * *dim + j] = v[[k, j]];
                }
            }
        }
        PathStates::Images(_) => unreachable!("refused in live_states"),
    }
    Ok(())
}

impl Model for CallableModel {
    fn sample(&self, _: &Obs, _: usize, _: &mut Rng) -> delayrl::error::Result<ModelStep> {
        Err(Error::Mismatch("a Python model is called in batches (sample_batch)".into()))
    }
    fn most_likely(&self, _: &Obs, _: usize) -> delayrl::error::Result<ModelStep> {
        Err(Error::Mismatch("a Python model has no most-likely step; Delayed-Q needs one".into()))
    }
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> delayrl::error::Result<()> {
        let live: Vec<usize> = (0..paths.len()).filter(|&i| !paths.terminated[i]).collect();
        if live.is_empty() {
            return Ok(());
        }
        Python::attach(|py| {
            let states = live_states(py, &paths.states, &live)?;
            let acts = PyArray1::from_vec(py, live.iter().map(|&i| actions[i] as i64).collect::<Vec<_>>());
            let out = lend(py, rng, |g| self.f.bind(py).call1((states, acts, g)))?;
            let (next, terminated): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out
                .extract()
                .map_err(|_| PyTypeError::new_err("model: must return a pair (next_states, terminated)"))?;
            store_states(&mut paths.states, &live, &next)?;
            let term: Vec<bool> = column(&terminated, "bool", live.len(), "terminated flags", "a 1-D bool array")?;
            for (&i, &t) in live.iter().zip(&term) {
                paths.terminated[i] = t;
            }
            Ok(())
        })
        .map_err(|e| self.raised.keep(e))
    }
}

/// A Q-function from a Python callable `q(states) -> values` of shape `(M, A)`.
struct CallableQ {
    f: Py<PyAny>,
    n_actions: Mutex<usize>,
    raised: Arc<Raised>,
}

impl QFunction for CallableQ {
    fn num_actions(&self) -> usize {
        *self.n_actions.lock().expect("not poisoned")
    }
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, _: &mut Scratch) -> delayrl::error::Result<()> {
        let m = match states {
            PathStates::Discrete(s) => s.len(),
            PathStates::Vector { dim, data } => data.len() / (*dim).max(1),
            PathStates::Images(f) => f.len(),
        };
        let all: Vec<usize> = (0..m).collect();
        Python::attach(|py| {
            let x = live_states(py, states, &all)?;
            let values = self.f.bind(py).call1((x,))?;
            let arr = py.import("numpy")?.call_method1("asarray", (values, "float32"))?;
            let arr: PyReadonlyArray2<'_, f32> = arr
                .extract()
                .map_err(|_| PyValueError::new_err(format!("q: must return a 2-D array of shape ({m}, n_actions)")))?;
            let shape = arr.shape();
            if shape[0] != m || shape[1] == 0 {
                return Err(PyValueError::new_err(format!("q: returned shape {shape:?}; expected ({m}, n_actions)")));
            }
            *self.n_actions.lock().expect("not poisoned") = shape[1];
            out.clear();
            out.extend(arr.as_array().iter().copied());
            Ok(())
        })
        .map_err(|e| self.raised.keep(e))
    }
}

/// A Rust model callable from Python: the true dynamics of one of delayrl's tasks.
#[pyclass(module = "delayrl._core", frozen)]
pub struct NativeModel {
    model: TrueModel,
    discrete: bool,
}

#[pymethods]
impl NativeModel {
    /// The true model of task `name` with parameter `r`.
    #[new]
    #[pyo3(signature = (name, r=None))]
    fn new(name: &str, r: Option<f64>) -> PyResult<Self> {
        let task = delayrl::envs::make_task(name, r).map_err(crate::env_err)?;
        let discrete = task.observation_space().discrete_n().is_some();
        Ok(Self { model: TrueModel::new(task), discrete })
    }

    /// `(next_states, terminated)` for `states` under `actions`, drawing from `rng`:
    /// the callable interface SMBS calls Python models through.
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        states: &Bound<'py, PyAny>,
        actions: Vec<usize>,
        rng: &Bound<'py, Generator>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyArray1<bool>>)> {
        guard(|| {
            let k = actions.len();
            let states = if self.discrete {
                let s: Vec<usize> = states.extract()?;
                PathStates::Discrete(s)
            } else {
                let a: PyReadonlyArray2<'_, f32> =
                    py.import("numpy")?.call_method1("asarray", (states, "float32"))?.extract()?;
                PathStates::Vector { dim: a.shape()[1], data: a.as_array().iter().copied().collect() }
            };
            let mut paths = Paths { states, terminated: vec![false; k] };
            if paths.len() != k {
                return Err(PyValueError::new_err(format!("{} states for {k} actions", paths.len())));
            }
            rng.borrow().with(|r| self.model.sample_batch(&mut paths, &actions, r))?.map_err(chain_err)?;
            let all: Vec<usize> = (0..k).collect();
            Ok((live_states(py, &paths.states, &all)?, PyArray1::from_vec(py, paths.terminated)))
        })
    }
}

/// A tabular `q(s, a)` from an `S × A` array, callable as `q(states)`.
#[pyclass(module = "delayrl._core", frozen)]
pub struct NativeQ {
    q: TableQ,
}

#[pymethods]
impl NativeQ {
    /// From an `S × A` array of values.
    #[new]
    fn new(table: PyReadonlyArray2<'_, f64>) -> PyResult<Self> {
        let shape = table.shape();
        if shape[1] == 0 {
            return Err(PyValueError::new_err("q table: needs at least one action column"));
        }
        Ok(Self { q: TableQ { n_actions: shape[1], q: table.as_array().iter().copied().collect() } })
    }

    /// `q(states, ·)` as a `(len(states), A)` array.
    fn __call__<'py>(&self, py: Python<'py>, states: Vec<usize>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut out = vec![];
        self.q.q_batch(&PathStates::Discrete(states.clone()), &mut out, &mut Scratch::default()).map_err(chain_err)?;
        PyArray1::from_vec(py, out).reshape([states.len(), self.q.n_actions])
    }
}

/// SMBS(M, α): the core's planner, with the model and Q given from Python.
#[pyclass(module = "delayrl._core")]
pub struct Planner {
    inner: Mutex<(Smbs, Rng)>,
}

impl Planner {
    /// The core planner's statistics for `I_t`, with a Python exception from a callable
    /// re-raised as itself.
    fn run(
        &self,
        state: &Bound<'_, PyAny>,
        pending_actions: Vec<usize>,
        model: &Bound<'_, PyAny>,
        q: &Bound<'_, PyAny>,
        age: Option<usize>,
    ) -> PyResult<delayrl::policy::SmbsScores> {
        let mut info = AugmentedState::new(obs_guess(state)?, pending_actions);
        if age.is_some() {
            info.age = age;
        }
        if !model.is_callable() {
            return Err(PyTypeError::new_err(format!("model: expected a callable, got {}", type_name(model))));
        }
        if !q.is_callable() {
            return Err(PyTypeError::new_err(format!("q: expected a callable, got {}", type_name(q))));
        }
        let raised = Arc::new(Raised::default());
        let callable_model;
        let model_ref: &dyn Model = match model.cast::<NativeModel>() {
            Ok(native) => &native.get().model,
            Err(_) => {
                callable_model = CallableModel { f: model.clone().unbind(), raised: raised.clone() };
                &callable_model
            }
        };
        let callable_q;
        let q_ref: &dyn QFunction = match q.cast::<NativeQ>() {
            Ok(native) => &native.get().q,
            Err(_) => {
                callable_q = CallableQ { f: q.clone().unbind(), n_actions: Mutex::new(0), raised: raised.clone() };
                &callable_q
            }
        };
        let mut inner = crate::lock(&self.inner)?;
        let (smbs, rng) = &mut *inner;
        smbs.scores(&info, model_ref, q_ref, rng).map_err(|e| raised.take().unwrap_or_else(|| chain_err(e)))
    }
}

#[pymethods]
impl Planner {
    /// `M` paths, risk aversion `α`, and the seed of the planning stream.
    #[new]
    #[pyo3(signature = (m=50, alpha=0.01, seed=0))]
    fn new(m: usize, alpha: f64, seed: u64) -> PyResult<Self> {
        guard(|| {
            let smbs = Smbs::new(SmbsConfig { m, alpha }).map_err(chain_err)?;
            Ok(Self { inner: Mutex::new((smbs, seeded(seed, Stream::Planning))) })
        })
    }

    /// `{mean, std, score}` per action for `I_t = (state, pending_actions)`, sampling
    /// with `model` and evaluating with `q` (Python callables, or a `TrueModel` and a
    /// `TableQ` run natively).
    #[pyo3(signature = (state, pending_actions, model, q, age=None))]
    fn scores<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        pending_actions: Vec<usize>,
        model: &Bound<'py, PyAny>,
        q: &Bound<'py, PyAny>,
        age: Option<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        guard(|| {
            let scores = self.run(state, pending_actions, model, q, age)?;
            let d = PyDict::new(py);
            d.set_item("mean", PyArray1::from_vec(py, scores.mean))?;
            d.set_item("std", PyArray1::from_vec(py, scores.std))?;
            d.set_item("score", PyArray1::from_vec(py, scores.score))?;
            Ok(d)
        })
    }

    /// The action of Eq. 1: the best score (the core's tie rule).
    #[pyo3(signature = (state, pending_actions, model, q, age=None))]
    fn act(
        &self,
        state: &Bound<'_, PyAny>,
        pending_actions: Vec<usize>,
        model: &Bound<'_, PyAny>,
        q: &Bound<'_, PyAny>,
        age: Option<usize>,
    ) -> PyResult<usize> {
        guard(|| Ok(delayrl::stats::argmax(&self.run(state, pending_actions, model, q, age)?.score)))
    }
}

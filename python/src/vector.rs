//! `delayrl.vector`'s core: the library's [`DelayedVectorEnv`] (`N` delayed tasks stepped
//! in Rust, spread over threads, seeded `seed + i`, Gymnasium's `NEXT_STEP` autoreset),
//! with its steps gathered into numpy arrays.

use std::sync::Mutex;

use delayrl::env::{AugmentedState, DelayedVectorEnv, Env, Obs, Space};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::convert::space_to_py;
use crate::env::{build, delay_config};
use crate::{chain_err, env_err, guard};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CoreVectorEnv>()
}

struct Inner {
    vec: DelayedVectorEnv<Box<dyn Env>>,
    space: Space,
    n_actions: usize,
}

/// An error of the vector: `NeedsReset` as Python's `RuntimeError`, as a single env
/// raises it, anything else as `ValueError`.
fn vec_err(e: delayrl::error::Error) -> PyErr {
    match e {
        delayrl::error::Error::Env(e) => env_err(e),
        e => chain_err(e),
    }
}

/// The batch a step or reset returns, filled per sub-environment.
struct Batch {
    obs: Vec<f64>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// `N × max d`, `-1` past each row's pending actions.
    pending: Vec<i64>,
    age: Vec<i64>,
}

impl Inner {
    fn dim(&self) -> usize {
        match &self.space {
            Space::Discrete { .. } => 1,
            s => s.feature_dim(),
        }
    }

    fn batch(&self) -> Batch {
        let (n, dim, d) = (self.vec.len(), self.dim(), self.vec.delay());
        let mut b = Batch {
            obs: Vec::with_capacity(n * dim),
            reward: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            pending: vec![-1; n * d],
            age: Vec::with_capacity(n),
        };
        for (i, sub) in self.vec.steps().enumerate() {
            let s: &AugmentedState = &sub.step.state;
            match &s.state {
                Obs::Discrete(k) => b.obs.push(*k as f64),
                Obs::Vector(v) => b.obs.extend_from_slice(v),
                Obs::Image(_) => unreachable!("vector envs refuse image tasks"),
            }
            b.reward.push(sub.step.reward);
            b.terminated.push(sub.step.terminated);
            b.truncated.push(sub.step.truncated);
            for (k, &a) in s.pending_actions.iter().take(d).enumerate() {
                b.pending[i * d + k] = a as i64;
            }
            b.age.push(s.age.map_or(-1, |a| a as i64));
        }
        b
    }

    fn to_py<'py>(&self, py: Python<'py>, b: Batch) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.vec.len();
        let obs = match &self.space {
            Space::Discrete { .. } => {
                PyArray1::from_vec(py, b.obs.iter().map(|&x| x as i64).collect::<Vec<_>>()).into_any()
            }
            Space::Box { dtype: delayrl::env::Dtype::F32, .. } => {
                PyArray1::from_vec(py, b.obs.iter().map(|&x| x as f32).collect::<Vec<_>>())
                    .reshape([n, self.dim()])?
                    .into_any()
            }
            _ => PyArray1::from_vec(py, b.obs).reshape([n, self.dim()])?.into_any(),
        };
        let d = self.vec.delay();
        let info = PyDict::new(py);
        info.set_item("pending_actions", PyArray1::from_vec(py, b.pending).reshape([n, d])?)?;
        info.set_item("age", PyArray1::from_vec(py, b.age))?;
        (
            obs,
            PyArray1::from_vec(py, b.reward),
            PyArray1::from_vec(py, b.terminated),
            PyArray1::from_vec(py, b.truncated),
            info,
        )
            .into_pyobject(py)
    }
}

/// `N` delayrl tasks behind the delay wrapper; `delayrl.vector.DelayedVectorEnv` gives
/// it Gymnasium's `VectorEnv` interface.
#[pyclass(module = "delayrl._core")]
pub struct CoreVectorEnv {
    inner: Mutex<Inner>,
}

#[pymethods]
impl CoreVectorEnv {
    #[new]
    #[pyo3(signature = (name, num_envs, r=None, delay=None, action_delay=None, fill=None, timestamps="revealed", max_episode_steps=None, threads=1))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        name: &str,
        num_envs: usize,
        r: Option<f64>,
        delay: Option<&Bound<'_, PyAny>>,
        action_delay: Option<&Bound<'_, PyAny>>,
        fill: Option<&Bound<'_, PyAny>>,
        timestamps: &str,
        max_episode_steps: Option<usize>,
        threads: usize,
    ) -> PyResult<Self> {
        guard(|| {
            if num_envs == 0 {
                return Err(PyValueError::new_err("num_envs: must be >= 1"));
            }
            if threads == 0 {
                return Err(PyValueError::new_err("threads: must be >= 1"));
            }
            delayrl::limits::at_most("num_envs", num_envs, 1 << 16).map_err(crate::chain_err)?;
            let cfg = delay_config(delay, action_delay, fill, timestamps)?;
            let envs =
                (0..num_envs).map(|_| build(name, r, cfg.clone(), max_episode_steps)).collect::<PyResult<Vec<_>>>()?;
            let space = envs[0].inner().observation_space();
            if matches!(space, Space::Image { .. }) {
                return Err(PyValueError::new_err(format!(
                    "{name}: the vector env serves tasks with discrete or box states"
                )));
            }
            let n_actions = envs[0].num_actions();
            let vec = DelayedVectorEnv::new(envs, threads).map_err(vec_err)?;
            Ok(Self { inner: Mutex::new(Inner { vec, space, n_actions }) })
        })
    }

    /// `(single observation space, number of actions, max delay)`.
    fn spaces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let inner = crate::lock(&self.inner)?;
        (space_to_py(py, &inner.space)?, inner.n_actions, inner.vec.delay()).into_pyobject(py)
    }

    /// Resets every sub-environment, sub-environment `i` with `seed + i` when a seed is
    /// given: `(observations, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        guard(|| {
            let mut guard = crate::lock(&self.inner)?;
            let inner: &mut Inner = &mut guard;
            py.detach(|| inner.vec.reset(seed));
            let b = inner.batch();
            let t = inner.to_py(py, b)?;
            Ok((t.get_item(0)?, t.get_item(4)?))
        })
    }

    /// Steps every sub-environment with its action: `(observations, rewards, terminated,
    /// truncated, info)`.
    fn step<'py>(&self, py: Python<'py>, actions: PyReadonlyArray1<'py, i64>) -> PyResult<Bound<'py, PyTuple>> {
        guard(|| {
            let mut guard = crate::lock(&self.inner)?;
            let inner: &mut Inner = &mut guard;
            let actions = actions.as_slice()?.to_vec();
            if actions.len() != inner.vec.len() {
                return Err(PyValueError::new_err(format!(
                    "actions: {} given for {} sub-environments",
                    actions.len(),
                    inner.vec.len()
                )));
            }
            let n_actions = inner.n_actions;
            if let Some((i, a)) = actions.iter().enumerate().find(|&(_, &a)| a < 0 || a as usize >= n_actions) {
                return Err(PyValueError::new_err(format!(
                    "actions[{i}] = {a} is out of range: the task has {n_actions} actions (0..={})",
                    n_actions - 1
                )));
            }
            let actions: Vec<usize> = actions.iter().map(|&a| a as usize).collect();
            py.detach(|| inner.vec.step(&actions)).map_err(vec_err)?;
            let b = inner.batch();
            inner.to_py(py, b)
        })
    }
}

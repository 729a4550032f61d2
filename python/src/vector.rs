//! `delayrl.vector`'s core: `N` delayed tasks stepped in Rust, spread over threads.
//!
//! Each sub-environment is its own [`Delayed`] with its own seed (`seed + i`, as
//! Gymnasium seeds a vector env), and a thread only ever steps whole sub-environments,
//! so the results do not depend on the thread count. Episodes restart in Gymnasium's
//! `NEXT_STEP` autoreset mode: the step after an episode ends resets that
//! sub-environment, ignores its action, and reports reward 0 and no flags.

use std::sync::Mutex;

use delayrl::env::{AugmentedState, Delayed, DelayedStep, Env, Obs, Space};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::convert::space_to_py;
use crate::env::{build, delay_config};
use crate::{env_err, guard};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CoreVectorEnv>()
}

struct Sub {
    env: Delayed<Box<dyn Env>>,
    out: DelayedStep,
    /// The episode ended on the last step: the next one resets.
    ended: bool,
}

struct Inner {
    subs: Vec<Sub>,
    space: Space,
    n_actions: usize,
    threads: usize,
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

    /// Runs `f` on every sub-environment, `threads` of them at a time.
    fn each(&mut self, f: impl Fn(usize, &mut Sub) -> Result<(), delayrl::env::EnvError> + Sync) -> PyResult<()> {
        let chunk = self.subs.len().div_ceil(self.threads.max(1)).max(1);
        let results: Vec<Result<(), delayrl::env::EnvError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .subs
                .chunks_mut(chunk)
                .enumerate()
                .map(|(c, subs)| {
                    let f = &f;
                    scope.spawn(move || subs.iter_mut().enumerate().try_for_each(|(j, sub)| f(c * chunk + j, sub)))
                })
                .collect();
            handles.into_iter().map(|h| h.join().expect("a sub-environment step panicked")).collect()
        });
        results.into_iter().collect::<Result<(), _>>().map_err(env_err)
    }

    fn batch(&self) -> Batch {
        let (n, dim, d) = (self.subs.len(), self.dim(), self.subs[0].env.delay());
        let mut b = Batch {
            obs: Vec::with_capacity(n * dim),
            reward: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            pending: vec![-1; n * d],
            age: Vec::with_capacity(n),
        };
        for (i, sub) in self.subs.iter().enumerate() {
            let s: &AugmentedState = &sub.out.state;
            match &s.state {
                Obs::Discrete(k) => b.obs.push(*k as f64),
                Obs::Vector(v) => b.obs.extend_from_slice(v),
                Obs::Image(_) => unreachable!("vector envs refuse image tasks"),
            }
            b.reward.push(sub.out.reward);
            b.terminated.push(sub.out.terminated);
            b.truncated.push(sub.out.truncated);
            for (k, &a) in s.pending_actions.iter().take(d).enumerate() {
                b.pending[i * d + k] = a as i64;
            }
            b.age.push(s.age.map_or(-1, |a| a as i64));
        }
        b
    }

    fn to_py<'py>(&self, py: Python<'py>, b: Batch) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.subs.len();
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
        let d = self.subs[0].env.delay();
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
            let subs = (0..num_envs)
                .map(|_| {
                    Ok(Sub {
                        env: build(name, r, cfg.clone(), max_episode_steps)?,
                        out: DelayedStep::default(),
                        ended: false,
                    })
                })
                .collect::<PyResult<Vec<_>>>()?;
            let space = subs[0].env.inner().observation_space();
            if matches!(space, Space::Image { .. }) {
                return Err(PyValueError::new_err(format!(
                    "{name}: the vector env serves tasks with discrete or box states"
                )));
            }
            let n_actions = subs[0].env.num_actions();
            Ok(Self { inner: Mutex::new(Inner { subs, space, n_actions, threads }) })
        })
    }

    /// `(single observation space, number of actions, max delay)`.
    fn spaces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let inner = crate::lock(&self.inner)?;
        (space_to_py(py, &inner.space)?, inner.n_actions, inner.subs[0].env.delay()).into_pyobject(py)
    }

    /// Resets every sub-environment, sub-environment `i` with `seed + i` when a seed is
    /// given: `(observations, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        guard(|| {
            let mut guard = crate::lock(&self.inner)?;
            let inner: &mut Inner = &mut guard;
            py.detach(|| {
                inner.each(|i, sub| {
                    sub.out.state = sub.env.reset(seed.map(|s| s.wrapping_add(i as u64)));
                    (sub.out.reward, sub.out.terminated, sub.out.truncated, sub.ended) = (0.0, false, false, false);
                    Ok(())
                })
            })?;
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
            if actions.len() != inner.subs.len() {
                return Err(PyValueError::new_err(format!(
                    "actions: {} given for {} sub-environments",
                    actions.len(),
                    inner.subs.len()
                )));
            }
            let n_actions = inner.n_actions;
            if let Some((i, a)) = actions.iter().enumerate().find(|&(_, &a)| a < 0 || a as usize >= n_actions) {
                return Err(PyValueError::new_err(format!(
                    "actions[{i}] = {a} is out of range: the task has {n_actions} actions (0..={})",
                    n_actions - 1
                )));
            }
            py.detach(|| {
                inner.each(|i, sub| {
                    if sub.ended {
                        sub.out.state = sub.env.reset(None);
                        sub.out.transitions.clear();
                        (sub.out.reward, sub.out.terminated, sub.out.truncated, sub.ended) = (0.0, false, false, false);
                        return Ok(());
                    }
                    sub.env.step_into(actions[i] as usize, &mut sub.out)?;
                    sub.ended = sub.out.terminated || sub.out.truncated;
                    Ok(())
                })
            })?;
            let b = inner.batch();
            inner.to_py(py, b)
        })
    }
}

//! `delayrl.make`'s core: one of delayrl's tasks behind its time limit and the delay
//! wrapper, stepped entirely in Rust.

use std::sync::Mutex;

use delayrl::env::{
    AugmentedState, DelayConfig, DelayProcess, Delayed, DelayedStep, Env, QueueFill, Space, TaskEnv, TimeLimit,
    Timestamps,
};
use delayrl::policy::{AmdpActions, amdp_features};
use numpy::PyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::convert::{delay_from_py, fill_from_py, info_dict, obs_to_py, space_to_py, timestamps_from_py};
use crate::{env_err, guard};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CoreEnv>()?;
    m.add_function(wrap_pyfunction!(env_names, m)?)?;
    Ok(())
}

/// The registry's classic task names, in the paper's order.
#[pyfunction]
fn env_names() -> Vec<&'static str> {
    delayrl::envs::TASKS.iter().map(|t| t.name).collect()
}

/// Builds task `name` as an environment with its time limit (`max_episode_steps`
/// overrides the task's own) and the delay wrapper.
pub fn build(
    name: &str,
    r: Option<f64>,
    cfg: DelayConfig,
    max_episode_steps: Option<usize>,
) -> PyResult<Delayed<Box<dyn Env>>> {
    let task = delayrl::envs::make_task(name, r).map_err(env_err)?;
    let limit = match max_episode_steps {
        Some(0) => return Err(PyValueError::new_err("max_episode_steps: must be >= 1")),
        Some(n) => n,
        None => task.max_episode_steps(),
    };
    let env: Box<dyn Env> = Box::new(TimeLimit::new(TaskEnv::new(task), limit));
    Delayed::new(env, cfg).map_err(env_err)
}

/// The delay settings from Python's arguments: a missing delay is 0, a missing fill
/// `"random"`.
pub fn delay_config(
    delay: Option<&Bound<'_, PyAny>>,
    action_delay: Option<&Bound<'_, PyAny>>,
    fill: Option<&Bound<'_, PyAny>>,
    timestamps: &str,
) -> PyResult<DelayConfig> {
    let or_zero =
        |d: Option<&Bound<'_, PyAny>>, what| d.map_or(Ok(DelayProcess::Constant(0)), |d| delay_from_py(d, what));
    let (observation, action) = (or_zero(delay, "delay")?, or_zero(action_delay, "action_delay")?);
    let timestamps: Timestamps = timestamps_from_py(timestamps)?;
    let fill = fill.map_or(Ok(QueueFill::Random), fill_from_py)?;
    Ok(DelayConfig::of(observation, action, timestamps).with_fill(fill))
}

struct Inner {
    env: Delayed<Box<dyn Env>>,
    space: Space,
    n_actions: usize,
    augmented: bool,
    out: DelayedStep,
    features: Vec<f32>,
}

impl Inner {
    /// What the agent gets as its observation: `s_{t-d}`, or with `observation =
    /// "augmented"` the AMDP vector `[features(s_{t-d}), onehot(a) per pending slot]`.
    fn observation<'py>(&mut self, py: Python<'py>, state: &AugmentedState) -> PyResult<Bound<'py, PyAny>> {
        if !self.augmented {
            return obs_to_py(py, &state.state, &self.space);
        }
        amdp_features(state, self.space.feature_dim(), self.n_actions, AmdpActions::OneHot, &mut self.features)
            .map_err(crate::chain_err)?;
        Ok(PyArray1::from_slice(py, &self.features).into_any())
    }
}

/// One delayrl task behind the delay wrapper. The Python class `delayrl.DelayedEnv`
/// gives it Gymnasium's interface.
#[pyclass(module = "delayrl._core")]
pub struct CoreEnv {
    inner: Mutex<Inner>,
    name: String,
}

#[pymethods]
impl CoreEnv {
    #[new]
    #[pyo3(signature = (name, r=None, delay=None, action_delay=None, fill=None, timestamps="revealed", max_episode_steps=None, observation="delayed"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        name: &str,
        r: Option<f64>,
        delay: Option<&Bound<'_, PyAny>>,
        action_delay: Option<&Bound<'_, PyAny>>,
        fill: Option<&Bound<'_, PyAny>>,
        timestamps: &str,
        max_episode_steps: Option<usize>,
        observation: &str,
    ) -> PyResult<Self> {
        guard(|| {
            let cfg = delay_config(delay, action_delay, fill, timestamps)?;
            let augmented = match observation {
                "delayed" => false,
                "augmented" => true,
                other => {
                    return Err(PyValueError::new_err(format!(
                        "observation: '{other}' is not a mode; use 'delayed' (s_(t-d)) or 'augmented' (s_(t-d) with one-hot pending actions)"
                    )));
                }
            };
            let env = build(name, r, cfg, max_episode_steps)?;
            let space = env.inner().observation_space();
            let n_actions = env.num_actions();
            if augmented && matches!(space, Space::Image { .. }) {
                return Err(PyValueError::new_err(
                    "observation: 'augmented' needs a discrete or box state, not images",
                ));
            }
            let features = vec![0.0; space.feature_dim() + env.delay() * n_actions];
            let inner = Inner { env, space, n_actions, augmented, out: DelayedStep::default(), features };
            Ok(Self { inner: Mutex::new(inner), name: name.to_string() })
        })
    }

    /// `(observation space, agent observation space or None, number of actions, max delay)`.
    /// The second is the augmented box's size when `observation = "augmented"`.
    fn spaces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let inner = crate::lock(&self.inner)?;
        let augmented = inner.augmented.then(|| inner.features.len());
        (space_to_py(py, &inner.space)?, augmented, inner.n_actions, inner.env.delay()).into_pyobject(py)
    }

    /// The delay in the command line's words (`5`, `uniform:3:7+action=1,hidden`).
    fn describe_delay(&self) -> PyResult<String> {
        Ok(crate::lock(&self.inner)?.env.config().describe())
    }

    /// The task's name.
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// The task's discount factor.
    fn gamma(&self) -> PyResult<f64> {
        Ok(crate::lock(&self.inner)?.env.inner().task().gamma())
    }

    /// Starts an episode: `(observation, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        guard(|| {
            let mut inner = crate::lock(&self.inner)?;
            let state = inner.env.reset(seed);
            let info = info_dict(py, &state, &[], &inner.space)?;
            Ok((inner.observation(py, &state)?, info))
        })
    }

    /// Sends `action`: `(observation, reward, terminated, truncated, info)`.
    fn step<'py>(&self, py: Python<'py>, action: usize) -> PyResult<Bound<'py, PyTuple>> {
        guard(|| {
            let mut guard = crate::lock(&self.inner)?;
            let inner = &mut *guard;
            inner.env.step_into(action, &mut inner.out).map_err(env_err)?;
            let out = std::mem::take(&mut inner.out);
            let info = info_dict(py, &out.state, &out.transitions, &inner.space)?;
            let obs = inner.observation(py, &out.state)?;
            let result = (obs, out.reward, out.terminated, out.truncated, info).into_pyobject(py);
            inner.out = out;
            result
        })
    }

    /// A text picture of the true current state, for grid tasks (the agent does not see it).
    fn render(&self) -> PyResult<Option<String>> {
        Ok(crate::lock(&self.inner)?.env.inner().render())
    }
}

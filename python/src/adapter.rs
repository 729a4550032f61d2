//! The delay wrapper around any Python (Gymnasium) environment.
//!
//! The core's [`Delayed`] runs unchanged; only the values it moves are stand-ins. An
//! [`Adapter`] is an [`Env`] whose observations are *tokens*, `Obs::Discrete(k)`, each
//! naming a Python `(observation, info)` pair it stores, and whose actions are tokens too:
//!
//! - a `Discrete(n, start)` action space keeps its own indices (`a - start`), so the fill
//!   and every stream are exactly the Rust wrapper's;
//! - any other space (Box, MultiDiscrete, Dict …) uses tokens: below [`FILL_TOKENS`] a
//!   token is a fill action, sampled from a private copy of the action space seeded by
//!   the token itself, which the core's seeded fill generator drew; above it, a token
//!   names an action the agent sent.
//!
//! The stores keep a window of recent tokens, longer than anything the wrapper can still
//! hold, so memory stays bounded over any number of steps.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};

use delayrl::env::{
    AugmentedState, DelayConfig, Delayed, DelayedStep, Env, EnvError, Obs, Outcome, Space, Step, Task, Transition,
};
use delayrl::rng::Rng;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use crate::env::delay_config;
use crate::{env_err, guard};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<DelayedAdapter>()
}

/// Tokens below this are fill actions of a non-discrete action space.
const FILL_TOKENS: usize = 1 << 31;

/// A window of Python objects addressed by increasing tokens.
struct Window {
    base: usize,
    items: VecDeque<Py<PyAny>>,
    capacity: usize,
}

impl Window {
    fn new(base: usize, capacity: usize) -> Self {
        Self { base, items: VecDeque::new(), capacity }
    }
    fn push(&mut self, item: Py<PyAny>) -> usize {
        self.items.push_back(item);
        if self.items.len() > self.capacity {
            self.items.pop_front();
            self.base += 1;
        }
        self.base + self.items.len() - 1
    }
    fn get(&self, token: usize) -> Option<&Py<PyAny>> {
        token.checked_sub(self.base).and_then(|i| self.items.get(i))
    }
}

/// How actions become tokens.
enum Actions {
    /// `Discrete(n, start)`: the token is `a - start`.
    Discrete { n: usize, start: i64 },
    /// Any other space.
    Tokens {
        /// The agent's actions, from `FILL_TOKENS` up.
        sent: Window,
        /// The episode's fill actions by token.
        fill: HashMap<usize, Py<PyAny>>,
        /// A fixed fill action (token 0), or `None` to sample.
        fixed: Option<Py<PyAny>>,
        /// A private copy of the action space to sample fill actions from.
        space: Py<PyAny>,
    },
}

/// The task an adapter reports: only its action check is ever asked.
struct External {
    n: Option<usize>,
}

impl Task for External {
    fn name(&self) -> &'static str {
        "the wrapped environment"
    }
    fn observation_space(&self) -> Space {
        Space::Discrete { n: usize::MAX }
    }
    fn num_actions(&self) -> usize {
        self.n.unwrap_or(FILL_TOKENS)
    }
    fn action_names(&self) -> &'static [&'static str] {
        &[]
    }
    fn initial_state(&self, _: &mut Rng) -> Obs {
        Obs::Discrete(0)
    }
    fn transition(&self, _: &Obs, _: usize, _: &mut Rng) -> Result<Outcome, EnvError> {
        Err(EnvError::NoTable { task: self.name(), needed: "a model of a Python environment" })
    }
    fn max_episode_steps(&self) -> usize {
        usize::MAX
    }
    fn gamma(&self) -> f64 {
        1.0
    }
    fn check_action(&self, action: usize) -> Result<(), EnvError> {
        match self.n {
            Some(n) if action >= n => Err(EnvError::ActionOutOfRange { task: self.name(), action, n }),
            _ => Ok(()),
        }
    }
}

/// A Python environment as a core [`Env`] over tokens.
struct Adapter {
    env: Py<PyAny>,
    task: Arc<dyn Task>,
    actions: Actions,
    /// `(observation, info)` pairs.
    observations: Window,
    current: Obs,
    /// The Python exception behind the last failed call, re-raised by the wrapper.
    error: Option<PyErr>,
    /// The `options` of the next `reset`, passed on to the wrapped env.
    options: Option<Py<PyAny>>,
}

impl Adapter {
    fn register(&mut self, py: Python<'_>, obs: Bound<'_, PyAny>, info: Bound<'_, PyAny>) -> Obs {
        let pair = PyTuple::new(py, [obs, info]).expect("a pair").into_any().unbind();
        Obs::Discrete(self.observations.push(pair))
    }

    fn fail(&mut self, e: PyErr) -> EnvError {
        let text = e.to_string();
        self.error = Some(e);
        EnvError::Emulator(text)
    }

    /// The Python action behind a token.
    fn action<'py>(&mut self, py: Python<'py>, token: usize) -> PyResult<Bound<'py, PyAny>> {
        match &mut self.actions {
            Actions::Discrete { start, .. } => Ok((token as i64 + *start).into_pyobject(py)?.into_any()),
            Actions::Tokens { sent, fill, fixed, space } => {
                if token >= FILL_TOKENS {
                    return sent
                        .get(token)
                        .map(|a| a.bind(py).clone())
                        .ok_or_else(|| PyRuntimeError::new_err(format!("action token {token} has left the window")));
                }
                if let Some(a) = fixed {
                    return Ok(a.bind(py).clone());
                }
                if let Some(a) = fill.get(&token) {
                    return Ok(a.bind(py).clone());
                }
                let space = space.bind(py);
                space.call_method1("seed", (token,))?;
                let a = space.call_method0("sample")?;
                fill.insert(token, a.clone().unbind());
                Ok(a)
            }
        }
    }

    /// The token of an action the agent sends.
    fn send(&mut self, action: &Bound<'_, PyAny>) -> PyResult<usize> {
        match &mut self.actions {
            Actions::Discrete { n, start } => {
                let a: i64 = action.extract().map_err(|_| {
                    pyo3::exceptions::PyTypeError::new_err(format!(
                        "action {action}: this environment's actions are ints in {start}..{}",
                        *start + *n as i64
                    ))
                })?;
                let k = a - *start;
                if k < 0 || k >= *n as i64 {
                    return Err(crate::value_err(format!(
                        "action {a} is out of range: the action space is Discrete({n}, start={start})"
                    )));
                }
                Ok(k as usize)
            }
            Actions::Tokens { sent, .. } => Ok(sent.push(action.clone().unbind())),
        }
    }
}

impl Env for Adapter {
    fn observation_space(&self) -> Space {
        Space::Discrete { n: usize::MAX }
    }
    fn num_actions(&self) -> usize {
        self.task.num_actions()
    }
    fn reset(&mut self, seed: Option<u64>) -> Obs {
        Python::attach(|py| {
            if let Actions::Tokens { fill, .. } = &mut self.actions {
                fill.clear();
            }
            let kwargs = PyDict::new(py);
            let options = self.options.take();
            let result = kwargs.set_item("seed", seed).and_then(|_| {
                if let Some(o) = &options {
                    kwargs.set_item("options", o.bind(py))?;
                }
                let out = self.env.bind(py).call_method("reset", (), Some(&kwargs))?;
                let (obs, info): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out.extract()?;
                Ok((obs, info))
            });
            match result {
                Ok((obs, info)) => self.current = self.register(py, obs, info),
                Err(e) => {
                    self.fail(e);
                }
            }
            self.current.clone()
        })
    }
    fn step_into(&mut self, action: usize, out: &mut Step) -> Result<(), EnvError> {
        Python::attach(|py| {
            let result = self.action(py, action).and_then(|a| {
                let r = self.env.bind(py).call_method1("step", (a,))?;
                let (obs, reward, terminated, truncated, info): (Bound<'_, PyAny>, f64, bool, bool, Bound<'_, PyAny>) =
                    r.extract()?;
                Ok((obs, reward, terminated, truncated, info))
            });
            match result {
                Ok((obs, reward, terminated, truncated, info)) => {
                    self.current = self.register(py, obs, info);
                    out.obs.clone_from(&self.current);
                    (out.reward, out.terminated, out.truncated) = (reward, terminated, truncated);
                    Ok(())
                }
                Err(e) => Err(self.fail(e)),
            }
        })
    }
    fn obs(&self) -> &Obs {
        &self.current
    }
    fn render(&self) -> Option<String> {
        None
    }
    fn task(&self) -> &Arc<dyn Task> {
        &self.task
    }
}

struct Inner {
    delayed: Delayed<Adapter>,
    out: DelayedStep,
}

/// The core of `delayrl.wrappers.Delayed`: the delay wrapper around a Python environment.
#[pyclass(module = "delayrl._core")]
pub struct DelayedAdapter {
    inner: Mutex<Inner>,
}

impl Inner {
    fn adapter(&mut self) -> &mut Adapter {
        self.delayed.inner_mut()
    }

    /// Raises the Python exception behind a core error, if one was stored.
    fn raise(&mut self, e: EnvError) -> PyErr {
        match self.adapter().error.take() {
            Some(py_err) => py_err,
            None => env_err(e),
        }
    }

    fn observation<'py>(&mut self, py: Python<'py>, obs: &Obs) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let token = obs.index().expect("adapter observations are tokens");
        let pair = self
            .adapter()
            .observations
            .get(token)
            .ok_or_else(|| PyRuntimeError::new_err(format!("observation token {token} has left the window")))?
            .bind(py)
            .clone();
        let (obs, info): (Bound<'py, PyAny>, Bound<'py, PyAny>) = pair.extract()?;
        Ok((obs, info))
    }

    fn info<'py>(
        &mut self,
        py: Python<'py>,
        state: &AugmentedState,
        transitions: &[Transition],
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let (obs, _) = self.observation(py, &state.state)?;
        let info = PyDict::new(py);
        info.set_item("delayed_obs", &obs)?;
        let pending = PyList::empty(py);
        for &a in &state.pending_actions {
            pending.append(self.adapter().action(py, a)?)?;
        }
        info.set_item("pending_actions", pending)?;
        info.set_item("age", state.age)?;
        info.set_item("episode_step", state.episode_step)?;
        let list = PyList::empty(py);
        for t in transitions {
            let d = PyDict::new(py);
            d.set_item("state", self.observation(py, &t.state)?.0)?;
            d.set_item("action", self.adapter().action(py, t.action)?)?;
            d.set_item("reward", t.reward)?;
            let (next, next_info) = self.observation(py, &t.next_state)?;
            d.set_item("next_state", next)?;
            d.set_item("terminated", t.terminated)?;
            d.set_item("truncated", t.truncated)?;
            d.set_item("info", next_info)?;
            list.append(d)?;
        }
        info.set_item("transitions", list)?;
        Ok((obs, info))
    }
}

#[pymethods]
impl DelayedAdapter {
    /// Wraps `env`. `discrete` is `(n, start)` for a `Discrete` action space, else `None`;
    /// `fill_action` is the given fill action of a non-discrete space, else `None`.
    #[new]
    #[pyo3(signature = (env, obs_delay, action_delay, fill, timestamps, discrete, fill_action=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        env: Bound<'_, PyAny>,
        obs_delay: &Bound<'_, PyAny>,
        action_delay: &Bound<'_, PyAny>,
        fill: &Bound<'_, PyAny>,
        timestamps: &str,
        discrete: Option<(usize, i64)>,
        fill_action: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        guard(|| {
            let mut cfg: DelayConfig = delay_config(Some(obs_delay), Some(action_delay), Some(fill), timestamps)?;
            let window = 4 * (cfg.total() + 2) + 64;
            let (actions, n) = match discrete {
                Some((n, start)) => {
                    if n == 0 {
                        return Err(crate::value_err("the action space Discrete(0) has no actions"));
                    }
                    (Actions::Discrete { n, start }, Some(n))
                }
                None => {
                    let copy = py.import("copy")?.call_method1("deepcopy", (env.getattr("action_space")?,))?;
                    if fill_action.is_some() {
                        // Token 0 stands for the given action.
                        cfg = cfg.with_fill(delayrl::env::QueueFill::Fixed(0));
                    }
                    let actions = Actions::Tokens {
                        sent: Window::new(FILL_TOKENS, window),
                        fill: HashMap::new(),
                        fixed: fill_action.map(|a| a.unbind()),
                        space: copy.unbind(),
                    };
                    (actions, None)
                }
            };
            let adapter = Adapter {
                env: env.unbind(),
                task: Arc::new(External { n }),
                actions,
                observations: Window::new(0, window),
                current: Obs::Discrete(usize::MAX),
                error: None,
                options: None,
            };
            let delayed = Delayed::new(adapter, cfg).map_err(env_err)?;
            Ok(Self { inner: Mutex::new(Inner { delayed, out: DelayedStep::default() }) })
        })
    }

    /// The largest total delay.
    fn delay(&self) -> PyResult<usize> {
        Ok(crate::lock(&self.inner)?.delayed.delay())
    }

    /// The delay in the command line's words.
    fn describe_delay(&self) -> PyResult<String> {
        Ok(crate::lock(&self.inner)?.delayed.config().describe())
    }

    /// Resets the wrapped environment with `seed` (and `options`, passed on) and fills the
    /// pending actions: `(observation, info)`.
    #[pyo3(signature = (seed=None, options=None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        seed: Option<u64>,
        options: Option<Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        guard(|| {
            let mut inner = crate::lock(&self.inner)?;
            inner.adapter().options = options.map(Bound::unbind);
            let state = inner.delayed.reset(seed);
            if let Some(e) = inner.adapter().error.take() {
                return Err(e);
            }
            inner.info(py, &state, &[])
        })
    }

    /// Sends `action`: `(observation, reward, terminated, truncated, info)`.
    fn step<'py>(&self, py: Python<'py>, action: Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        guard(|| {
            let mut guard = crate::lock(&self.inner)?;
            let inner = &mut *guard;
            let token = inner.adapter().send(&action)?;
            let mut out = std::mem::take(&mut inner.out);
            let stepped = inner.delayed.step_into(token, &mut out);
            if let Err(e) = stepped {
                inner.out = out;
                return Err(inner.raise(e));
            }
            let (obs, info) = inner.info(py, &out.state, &out.transitions)?;
            let result = (obs, out.reward, out.terminated, out.truncated, info).into_pyobject(py);
            inner.out = out;
            result
        })
    }
}

//! The environment core, after Gymnasium's `Env`: a small stateful interface with exact
//! semantics, and wrappers around it that add behaviour.
//!
//! - A [`Task`] is a task's *pure dynamics*: its spaces, its initial-state distribution and
//!   a transition `(state, action, rng) -> (next, reward, terminated)` that mutates nothing.
//!   That function is what a "true model" of the task runs.
//! - An [`Env`] is something you `reset(seed)` and `step(action)`. [`TaskEnv`] turns a
//!   task into one; [`TimeLimit`] adds truncation; [`Delayed`] adds the feedback delay.
//!   A task never knows it is delayed or time-limited.

mod delay;
pub mod delay_process;
pub mod space;
mod table;
mod time_limit;
mod varying;
pub mod vector;
mod window;

use std::sync::Arc;

pub use delay::{
    ActionLanding, AugmentedState, DelayConfig, Delayed, DelayedStep, DelayedView, PendingLanding, QueueFill,
    Transition,
};
pub use delay_process::{DelayProcess, DelaySampler, Timestamps};
pub use space::{Dtype, Frames, Obs, Space, scale_pixels};
pub use table::{TableEntry, TransitionTable};
pub use time_limit::TimeLimit;
pub use vector::{DelayedVectorEnv, SubStep};

use crate::rng::{Rng, Stream, seeded};

/// Errors from environments and their wrappers. All of them stem from input a caller can
/// get wrong, so they are values, never panics.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EnvError {
    /// The action is not in `0..n`.
    #[error("action {action} is out of range: {task} has {n} actions (0..={max})", max = n.saturating_sub(1))]
    ActionOutOfRange {
        /// The task's name.
        task: &'static str,
        /// The offending action.
        action: usize,
        /// Number of actions.
        n: usize,
    },
    /// The state does not belong to the task's observation space.
    #[error("state {state} is not in {task}'s observation space {space}")]
    StateOutOfSpace {
        /// The task's name.
        task: &'static str,
        /// The offending state, printed.
        state: String,
        /// The space, printed.
        space: String,
    },
    /// `step` was called before the first `reset`, or after the episode ended.
    #[error("the episode is over (or never started): call reset before step")]
    NeedsReset,
    /// A parameter is outside its allowed range.
    #[error("{task}: parameter {name} = {value} is out of range; allowed: {allowed}")]
    BadParameter {
        /// The task's name.
        task: &'static str,
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        allowed: &'static str,
    },
    /// The pending-action fill names an action the task does not have.
    #[error("queue fill action {action} is out of range: the task has {n} actions (0..={max})", max = n.saturating_sub(1))]
    FillOutOfRange {
        /// The fill action.
        action: usize,
        /// Number of actions.
        n: usize,
    },
    /// The greedy fill ([`QueueFill::Greedy`]) was asked where no undelayed `q*` exists.
    #[error("fill: 'greedy' needs an undelayed q*, and {what} has none; use 'random' or 'fixed:K'")]
    NoQForGreedyFill {
        /// What was asked to fill greedily.
        what: &'static str,
    },
    /// The delay is above [`MAX_DELAY`](crate::limits::MAX_DELAY).
    #[error("delay: the largest total delay (observation + action) {d} is above the limit of {max} steps")]
    DelayTooLarge {
        /// The delay asked for.
        d: usize,
        /// The limit.
        max: usize,
    },
    /// No task has this name.
    #[error("unknown env '{name}'; known: {known}")]
    UnknownEnv {
        /// The name asked for.
        name: String,
        /// The registry's names, comma-separated.
        known: String,
    },
    /// The task needs a feature this binary was built without.
    #[error("env '{name}' needs {feature}, and this binary was built without it: {fix}")]
    NotInBuild {
        /// The env asked for.
        name: String,
        /// The missing feature.
        feature: &'static str,
        /// The command that builds it.
        fix: &'static str,
    },
    /// The task has no transition table (a continuous task) but one was needed.
    #[error("{task} has no transition table: {needed}")]
    NoTable {
        /// The task.
        task: &'static str,
        /// What needed it.
        needed: &'static str,
    },
    /// The emulator behind a task failed (feature `atari`).
    #[error("{0}")]
    Emulator(String),
}

/// The result of one transition of a task's dynamics.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The state after the step.
    pub next: Obs,
    /// The reward for the step.
    pub reward: f64,
    /// Whether `next` ends the episode (a terminal state, not a time limit).
    pub terminated: bool,
}

/// A task's pure dynamics: everything a true model of it needs, and nothing stateful.
///
/// Implementations document their state, action and reward in the module head.
pub trait Task: Send + Sync {
    /// Short registry name, e.g. `"frozen-lake"`.
    fn name(&self) -> &'static str;
    /// The observation (= state) space.
    fn observation_space(&self) -> Space;
    /// Number of discrete actions.
    fn num_actions(&self) -> usize;
    /// Human names of the actions, in index order.
    fn action_names(&self) -> &'static [&'static str];
    /// Draws an initial state.
    fn initial_state(&self, rng: &mut Rng) -> Obs;
    /// One step of the dynamics from `state` under `action`, drawing any noise from `rng`.
    /// Pure: it reads `self` and mutates only `rng`.
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<Outcome, EnvError>;
    /// [`Task::transition`] into a caller's `next`, reusing its buffer; returns
    /// `(reward, terminated)`. Identical draws and results; the default calls
    /// `transition`, and a vector task overrides it to allocate nothing.
    fn transition_into(
        &self,
        state: &Obs,
        action: usize,
        rng: &mut Rng,
        next: &mut Obs,
    ) -> Result<(f64, bool), EnvError> {
        let out = self.transition(state, action, rng)?;
        *next = out.next;
        Ok((out.reward, out.terminated))
    }
    /// The episode step limit this task is run with.
    fn max_episode_steps(&self) -> usize;
    /// The discount factor this task is evaluated with.
    fn gamma(&self) -> f64;
    /// A text picture of `state`, for grid-like tasks.
    fn render(&self, _state: &Obs) -> Option<String> {
        None
    }
    /// The full transition table, for tabular tasks.
    fn table(&self) -> Option<TransitionTable> {
        None
    }
    /// The most likely outcome of `(state, action)`. Tabular tasks take the argmax of the
    /// table row (summing duplicate entries, lowest state index on ties); continuous tasks
    /// override it with their noise-free step.
    fn most_likely(&self, state: &Obs, action: usize) -> Result<Outcome, EnvError> {
        let table = self.table().ok_or(EnvError::NoTable { task: self.name(), needed: "its most-likely step" })?;
        let s = self.state_index(state)?;
        self.check_action(action)?;
        let row = table.row(s, action);
        let best = row
            .iter()
            .map(|e| (table.prob(s, action, e.next), e))
            .fold(None::<(f64, &TableEntry)>, |best, (p, e)| match best {
                Some((bp, be)) if bp > p || (bp == p && be.next <= e.next) => Some((bp, be)),
                _ => Some((p, e)),
            })
            .expect("rows are non-empty")
            .1;
        Ok(Outcome { next: Obs::Discrete(best.next), reward: best.reward, terminated: best.terminated })
    }
    /// Checks `action` against [`Task::num_actions`].
    fn check_action(&self, action: usize) -> Result<(), EnvError> {
        if action < self.num_actions() {
            Ok(())
        } else {
            Err(EnvError::ActionOutOfRange { task: self.name(), action, n: self.num_actions() })
        }
    }
    /// The state index of a discrete-state task, checked against its space.
    fn state_index(&self, state: &Obs) -> Result<usize, EnvError> {
        match (state, self.observation_space()) {
            (Obs::Discrete(i), Space::Discrete { n }) if *i < n => Ok(*i),
            (_, space) => Err(self.out_of_space(state, &space)),
        }
    }
    /// The length of a state vector, for a vector (box) task; `None` for others. The
    /// default reads the observation space; a task overrides it with a constant, because
    /// [`Task::state_vector`] asks on every step and a box space allocates its bounds.
    fn vector_dim(&self) -> Option<usize> {
        match self.observation_space() {
            Space::Box { low, .. } => Some(low.len()),
            _ => None,
        }
    }
    /// The coordinates of a continuous-state task, checked for length.
    fn state_vector<'a>(&self, state: &'a Obs) -> Result<&'a [f64], EnvError> {
        match (state, self.vector_dim()) {
            (Obs::Vector(v), Some(n)) if v.len() == n => Ok(v),
            _ => Err(self.out_of_space(state, &self.observation_space())),
        }
    }
    #[doc(hidden)]
    fn out_of_space(&self, state: &Obs, space: &Space) -> EnvError {
        EnvError::StateOutOfSpace { task: self.name(), state: state.to_string(), space: space.to_string() }
    }
}

/// One step of an [`Env`], as Gymnasium returns it (without `info`). The default is an
/// empty buffer for [`Env::step_into`].
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub obs: Obs,
    /// The reward for the step.
    pub reward: f64,
    /// The episode reached a terminal state.
    pub terminated: bool,
    /// The episode was cut short (a time limit), not by the task.
    pub truncated: bool,
}

/// A stateful environment with Gymnasium semantics.
///
/// `reset(Some(seed))` reseeds the environment's own generator; `reset(None)` continues
/// its stream. A new environment is seeded with 0, so even an unseeded run is reproducible.
/// After `terminated` or `truncated`, `step` is an error until the next `reset`.
pub trait Env: Send {
    /// The observation space.
    fn observation_space(&self) -> Space;
    /// Number of discrete actions.
    fn num_actions(&self) -> usize;
    /// Starts an episode and returns its first observation.
    fn reset(&mut self, seed: Option<u64>) -> Obs;
    /// Applies `action`, writing the step into a caller's `out` and reusing its
    /// observation's buffer: a layer's one implementation of a step.
    fn step_into(&mut self, action: usize, out: &mut Step) -> Result<(), EnvError>;
    /// Applies `action`: [`Env::step_into`] on a fresh buffer.
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let mut out = Step::default();
        self.step_into(action, &mut out)?;
        Ok(out)
    }
    /// The current observation (the last one returned).
    fn obs(&self) -> &Obs;
    /// A text picture of the current state, for grid-like tasks.
    fn render(&self) -> Option<String>;
    /// The underlying task's dynamics.
    fn task(&self) -> &Arc<dyn Task>;
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn observation_space(&self) -> Space {
        (**self).observation_space()
    }
    fn num_actions(&self) -> usize {
        (**self).num_actions()
    }
    fn reset(&mut self, seed: Option<u64>) -> Obs {
        (**self).reset(seed)
    }
    fn step_into(&mut self, action: usize, out: &mut Step) -> Result<(), EnvError> {
        (**self).step_into(action, out)
    }
    fn obs(&self) -> &Obs {
        (**self).obs()
    }
    fn render(&self) -> Option<String> {
        (**self).render()
    }
    fn task(&self) -> &Arc<dyn Task> {
        (**self).task()
    }
}

impl Default for Step {
    fn default() -> Self {
        Self { obs: Obs::Discrete(0), reward: 0.0, terminated: false, truncated: false }
    }
}

/// [`Task::transition`] for a task whose dynamics live in [`Task::transition_into`].
pub fn transition_by_into<T: Task + ?Sized>(
    task: &T,
    state: &Obs,
    action: usize,
    rng: &mut Rng,
) -> Result<Outcome, EnvError> {
    let mut next = Obs::Vector(Vec::new());
    let (reward, terminated) = task.transition_into(state, action, rng, &mut next)?;
    Ok(Outcome { next, reward, terminated })
}

/// Writes `values` into `next` as a state vector, reusing its buffer.
pub fn write_vector(next: &mut Obs, values: &[f64]) {
    match next {
        Obs::Vector(v) => {
            v.clear();
            v.extend_from_slice(values);
        }
        other => *other = Obs::Vector(values.to_vec()),
    }
}

/// A [`Task`] run as an [`Env`]: holds the current state and the seeded generator.
pub struct TaskEnv {
    task: Arc<dyn Task>,
    state: Obs,
    rng: Rng,
    live: bool,
}

impl TaskEnv {
    /// Wraps `task`; call [`Env::reset`] before the first step.
    pub fn new(task: Arc<dyn Task>) -> Self {
        let mut rng = seeded(0, Stream::Env);
        let state = task.initial_state(&mut rng);
        Self { task, state, rng: seeded(0, Stream::Env), live: false }
    }
}

impl Env for TaskEnv {
    fn observation_space(&self) -> Space {
        self.task.observation_space()
    }
    fn num_actions(&self) -> usize {
        self.task.num_actions()
    }
    fn reset(&mut self, seed: Option<u64>) -> Obs {
        if let Some(seed) = seed {
            self.rng = seeded(seed, Stream::Env);
        }
        self.state = self.task.initial_state(&mut self.rng);
        self.live = true;
        self.state.clone()
    }
    fn step_into(&mut self, action: usize, out: &mut Step) -> Result<(), EnvError> {
        if !self.live {
            return Err(EnvError::NeedsReset);
        }
        // The next state goes into `out.obs`, then is copied back into our state.
        let (reward, terminated) = self.task.transition_into(&self.state, action, &mut self.rng, &mut out.obs)?;
        self.state.clone_from(&out.obs);
        self.live = !terminated;
        (out.reward, out.terminated, out.truncated) = (reward, terminated, false);
        Ok(())
    }
    fn obs(&self) -> &Obs {
        &self.state
    }
    fn render(&self) -> Option<String> {
        self.task.render(&self.state)
    }
    fn task(&self) -> &Arc<dyn Task> {
        &self.task
    }
}

/// Runs `task` as an environment with its own time limit, as `gym.make` gives it.
pub fn wrap(task: Arc<dyn Task>) -> Box<dyn Env> {
    let limit = task.max_episode_steps();
    Box::new(TimeLimit::new(TaskEnv::new(task), limit))
}

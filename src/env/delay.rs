//! The delay wrapper (docs/design.md §1).
//!
//! With a total delay `d`, at decision time `t` the agent holds the augmented state
//! `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`: the latest state it has seen and the `d` actions
//! it has sent whose effect it has not seen yet. The reward `r_{t-d}` and the termination
//! flag arrive together with `s_{t-d+1}`. When the underlying episode ends, the agent learns
//! of it `d` steps late and the actions still queued are dropped.
//!
//! The delay is split into an *action* delay (actions wait in a queue before they reach the
//! environment) and an *observation* delay (results wait in a queue before they reach the
//! agent). Katsikopoulos & Engelbrecht (2003) show the two are equivalent for the agent, and
//! so they are here: for the same seed, fill and actions, every split of the same `d` gives
//! the agent the identical stream (a property test checks it). [`DelayConfig::constant`]
//! puts the whole delay on the action side.
//!
//! Each arrival carries the undelayed transition `(s, a, r, s', terminated)` it reveals,
//! which is exactly what Algorithm 2 learns from.
//!
//! Delays may also vary from step to step: [`DelayConfig`] holds a [`DelayProcess`] for
//! each side. When either varies, the wrapper runs the engine of the `varying` module
//! (in-order delivery of observations, newest-landed-wins with hold for actions; its docs
//! and docs/design.md §1.4 give the exact rules); with both constant it runs the two fixed
//! queues below, which that engine reproduces bit for bit.

use std::collections::VecDeque;

use rand::RngExt;

use super::delay_process::{DelayProcess, Timestamps};
use super::varying::Varying;
use super::window::ActionWindow;
use super::{Env, EnvError, Obs};
use crate::rng::{Rng, Stream, seeded};

mod view;
pub use view::DelayedView;

/// How the action queue is filled at reset, before the agent has chosen anything; also a
/// blind policy (`delayrl rollout --policy`), which chooses the same way at every step.
/// Written `random` or `fixed:K` on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QueueFill {
    /// Uniformly random actions (the default, as in Derman et al.'s Atari code).
    Random,
    /// One fixed action.
    Fixed(usize),
    /// Each fill action is the undelayed greedy `argmax_a q*(s_j, a)` on the true state it
    /// meets, as in Derman et al.'s code: the agent's first decision then comes after `d`
    /// sensible actions instead of `d` random ones. The `q*` comes from the learner, through
    /// [`Delayed::reset_with`]; a plain [`Delayed::reset`] has none and fills at random.
    Greedy,
}

impl QueueFill {
    /// The next action among `n_actions`.
    pub fn act(&self, n_actions: usize, rng: &mut Rng) -> usize {
        match self {
            Self::Random | Self::Greedy => rng.random_range(0..n_actions),
            Self::Fixed(k) => *k,
        }
    }
}

impl std::str::FromStr for QueueFill {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.split_once(':') {
            None if s == "random" => Ok(Self::Random),
            None if s == "greedy" => Ok(Self::Greedy),
            Some(("fixed", k)) => {
                k.parse().map(Self::Fixed).map_err(|_| format!("'{k}' in '{s}' is not an action index"))
            }
            _ => Err(format!("'{s}' is not a fill; use 'random', 'fixed:K' or 'greedy'")),
        }
    }
}

impl std::fmt::Display for QueueFill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Random => write!(f, "random"),
            Self::Fixed(k) => write!(f, "fixed:{k}"),
            Self::Greedy => write!(f, "greedy"),
        }
    }
}

/// Delay settings: how long actions and observations spend in flight, the fill, and what
/// the agent is told. With both processes constant the agent-visible delay is their sum.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DelayConfig {
    /// Steps an action waits before it reaches the environment.
    pub action: DelayProcess,
    /// Steps a result waits before it reaches the agent.
    pub observation: DelayProcess,
    /// How the pending actions are chosen at reset.
    pub fill: QueueFill,
    /// Whether the agent is told each observation's timestamp (only random delays hide
    /// anything: a constant delay is known).
    pub timestamps: Timestamps,
}

impl DelayConfig {
    /// A constant delay of `d` steps with a random queue fill.
    pub fn constant(d: usize) -> Self {
        Self::new(DelayProcess::Constant(0), DelayProcess::Constant(d))
    }
    /// Observation and action delays from their processes, with a random fill and revealed
    /// timestamps.
    pub fn new(observation: DelayProcess, action: DelayProcess) -> Self {
        Self { action, observation, fill: QueueFill::Random, timestamps: Timestamps::Revealed }
    }
    /// The delay of `observation` and `action` processes as the agent meets it: when both
    /// are constant, their sum on the action side (the fast path; every split of a constant
    /// delay gives the agent the same stream), otherwise the two processes as given.
    pub fn of(observation: DelayProcess, action: DelayProcess, timestamps: Timestamps) -> Self {
        match (&observation, &action) {
            (DelayProcess::Constant(o), DelayProcess::Constant(a)) => Self::constant(o.saturating_add(*a)),
            _ => Self::new(observation, action).with_timestamps(timestamps),
        }
    }
    /// The same delay with another queue fill.
    pub fn with_fill(self, fill: QueueFill) -> Self {
        Self { fill, ..self }
    }
    /// The same delay with another timestamp mode.
    pub fn with_timestamps(self, timestamps: Timestamps) -> Self {
        Self { timestamps, ..self }
    }
    /// The total delay `d`; under random delays its largest value, the most pending
    /// actions the agent can hold.
    pub fn total(&self) -> usize {
        self.action.max().saturating_add(self.observation.max())
    }
    /// The delay in the command line's words: the total `d` when constant, else the
    /// observation delay, then `+action=…` and `,hidden` where they apply.
    pub fn describe(&self) -> String {
        if let Some((a, o)) = self.constant_split() {
            return (a + o).to_string();
        }
        let mut out = self.observation.to_string();
        if self.action != DelayProcess::Constant(0) {
            out.push_str(&format!("+action={}", self.action));
        }
        if self.timestamps == Timestamps::Hidden {
            out.push_str(",hidden");
        }
        out
    }
    /// `(action, observation)` delays when both are declared [`DelayProcess::Constant`]:
    /// the wrapper's fixed-queue path. A random process of zero variance (`uniform:5:5`)
    /// runs the varying engine, which must then give the same stream.
    pub fn constant_split(&self) -> Option<(usize, usize)> {
        match (&self.action, &self.observation) {
            (DelayProcess::Constant(a), DelayProcess::Constant(o)) => Some((*a, *o)),
            _ => None,
        }
    }
    /// Whether the agent is not told the age of what it holds: hidden timestamps under a
    /// random delay (a constant one reveals itself).
    pub fn hides_age(&self) -> bool {
        self.timestamps == Timestamps::Hidden && self.constant_split().is_none()
    }
}

/// An undelayed transition of the underlying environment, as it becomes observable. The
/// default is an empty buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// `s`.
    pub state: Obs,
    /// `a`, the action the environment applied.
    pub action: usize,
    /// `r(s, a)`.
    pub reward: f64,
    /// `s'`. At a time-out this is the true next state, so a learner can bootstrap from it.
    pub next_state: Obs,
    /// `s'` is terminal.
    pub terminated: bool,
    /// The episode was truncated at `s'`.
    pub truncated: bool,
}

/// The agent's information `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`.
#[derive(Clone, Debug, PartialEq)]
pub struct AugmentedState {
    /// `s_{t-d}`, the latest observed state.
    pub state: Obs,
    /// `a_{t-d}, …, a_{t-1}`, oldest first: the actions sent after the one last seen
    /// applied. `d` long under a constant delay; under a random one its length is the age,
    /// or, with hidden timestamps, a window of the last `max d` actions sent.
    pub pending_actions: Vec<usize>,
    /// The effective delay `d_t` of this step: the number of pending actions, when the
    /// agent knows it (always under a constant delay; under a random one, when timestamps
    /// are revealed). `None` with hidden timestamps.
    pub age: Option<usize>,
    /// `t`, the agent steps since the episode's reset (0 for the reset's information
    /// state), where known: every [`Delayed`] sets it, a hand-made state
    /// ([`AugmentedState::new`]) has none. Only a policy that filters over the episode
    /// reads it: the hidden-timestamp exact belief ([`crate::policy::HiddenBeliefPolicy`]).
    pub episode_step: Option<usize>,
    /// Under a random action delay with revealed timestamps, what the agent knows of when
    /// its pending actions land ([`ActionLanding`]); `None` otherwise.
    pub landing: Option<Box<ActionLanding>>,
}

impl AugmentedState {
    /// `(s, pending)` with its age known: `pending.len()`, and no episode step.
    pub fn new(state: Obs, pending_actions: Vec<usize>) -> Self {
        Self { state, age: Some(pending_actions.len()), pending_actions, episode_step: None, landing: None }
    }
}

/// What the agent knows, under a random action delay with revealed timestamps, of when its
/// pending actions take effect (docs/design.md §1.4). Ticks count environment steps from
/// the held state `x_k`: tick 0 is the first step after it, not yet seen. The environment
/// applies at each tick the newest-sent action that has landed, else holds the last one.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionLanding {
    /// The action the environment applied into the held state: it holds until a pending
    /// action lands.
    pub held_action: usize,
    /// Ticks from the held state to the one at which the action being chosen is sent: that
    /// action, delayed `E`, applies at tick `ticks_behind + E`.
    pub ticks_behind: usize,
    /// When each pending action (oldest first, as `pending_actions`) may land.
    pub pending: Vec<PendingLanding>,
}

/// When one pending action lands, as the agent knows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PendingLanding {
    /// Sent `ago` agent steps before the action being chosen, with a delay `E` drawn from
    /// the action process: it lands at tick `ticks_behind − ago + E`, and it has not landed
    /// before tick 0 (else it would have been applied), so `E ≥ ago − ticks_behind`.
    Sent {
        /// Agent steps since it was sent (1 for the last one).
        ago: usize,
    },
    /// A fill action, which lands at a fixed tick.
    Fixed {
        /// Its tick.
        tick: usize,
    },
}

/// One agent step of a [`Delayed`] environment. The default is an empty buffer for
/// [`Delayed::step_into`].
#[derive(Clone, Debug, PartialEq, Default)]
pub struct DelayedStep {
    /// `I_{t+1}`.
    pub state: AugmentedState,
    /// `r_{t-d}`, arriving with `s_{t-d+1}`.
    pub reward: f64,
    /// The underlying episode terminated (seen `d` steps late).
    pub terminated: bool,
    /// The underlying episode was truncated (seen `d` steps late).
    pub truncated: bool,
    /// The undelayed transitions this step revealed, oldest first: under a constant delay
    /// exactly one, `(s_{t-d}, a_{t-d}, r_{t-d}, s_{t-d+1})`; under a random one none, one
    /// or several (in-order delivery releases a late packet's successors with it).
    /// `reward` is the sum of theirs.
    pub transitions: Vec<Transition>,
}

impl Default for Transition {
    fn default() -> Self {
        let empty = Obs::Discrete(0);
        Self { state: empty.clone(), action: 0, reward: 0.0, next_state: empty, terminated: false, truncated: false }
    }
}

impl Default for AugmentedState {
    fn default() -> Self {
        Self { state: Obs::Discrete(0), pending_actions: vec![], age: Some(0), episode_step: None, landing: None }
    }
}

/// An environment whose feedback arrives `d` steps late. See the module docs.
pub struct Delayed<E> {
    env: E,
    cfg: DelayConfig,
    fill_rng: Rng,
    /// Sent, not yet applied by the environment.
    action_queue: VecDeque<usize>,
    /// Applied, not yet seen by the agent.
    arrivals: VecDeque<Transition>,
    /// Sent, effect not yet seen: the action part of `I_t`.
    pending: ActionWindow,
    /// The latest state the agent has seen.
    observed: Obs,
    env_done: bool,
    live: bool,
    /// Environment steps applied since reset: the first `d` are the fill's.
    env_steps: usize,
    /// Transition buffers to reuse, and the inner environment's step buffer.
    spare: Vec<Transition>,
    /// The action count, read once: asking the task is three dynamic calls a step.
    n_actions: usize,
    scratch: super::Step,
    /// The engine for delays that vary, when one does; the fields above serve constant
    /// delays.
    varying: Option<Box<Varying>>,
    /// A constant delay with no observation part: the one-queue fast path.
    action_side_only: bool,
    /// Agent steps since reset: [`AugmentedState::episode_step`].
    agent_steps: usize,
    /// [`Delayed::step_view`]'s buffers: the action-side path's revealed transition, and
    /// every other path's whole step.
    last: Transition,
    view_step: DelayedStep,
}

impl<E: Env> Delayed<E> {
    /// Wraps `env`. A fixed fill action must be a valid action.
    pub fn new(env: E, cfg: DelayConfig) -> Result<Self, EnvError> {
        let d = cfg.total();
        if d > crate::limits::MAX_DELAY {
            return Err(EnvError::DelayTooLarge { d, max: crate::limits::MAX_DELAY });
        }
        if let QueueFill::Fixed(k) = cfg.fill
            && k >= env.num_actions()
        {
            return Err(EnvError::FillOutOfRange { action: k, n: env.num_actions() });
        }
        let (observed, n_actions) = (env.obs().clone(), env.num_actions());
        let varying = cfg.constant_split().is_none().then(|| Box::new(Varying::new(&cfg, observed.clone())));
        // The greedy fill runs the environment ahead at reset, so its transitions queue on
        // the observation side: the general path.
        let action_side_only = cfg.constant_split().is_some_and(|(_, o)| o == 0) && cfg.fill != QueueFill::Greedy;
        Ok(Self {
            env,
            cfg,
            fill_rng: seeded(0, Stream::QueueFill),
            action_queue: VecDeque::new(),
            arrivals: VecDeque::new(),
            pending: ActionWindow::default(),
            observed,
            env_done: true,
            live: false,
            env_steps: 0,
            spare: vec![],
            n_actions,
            scratch: super::Step::default(),
            action_side_only,
            varying,
            agent_steps: 0,
            last: Transition::default(),
            view_step: DelayedStep::default(),
        })
    }

    /// The total delay `d` (under random delays, its largest value).
    pub fn delay(&self) -> usize {
        self.cfg.total()
    }
    /// The delay settings.
    pub fn config(&self) -> &DelayConfig {
        &self.cfg
    }
    /// Number of actions.
    pub fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    /// The wrapped (undelayed) environment. Its current state is the *true* `s_t`, which
    /// the agent must not use; it is here for references and tests.
    pub fn inner(&self) -> &E {
        &self.env
    }
    /// The wrapped environment, mutably: for an adapter's own bookkeeping (the Python
    /// bindings keep their object stores there). Stepping or resetting it directly
    /// desynchronises the wrapper.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.env
    }

    /// Starts an episode: resets the environment, fills the `d` pending actions, and returns
    /// `I_d = (s_0, a_0, …, a_{d-1})` (Algorithm 2, line 5).
    pub fn reset(&mut self, seed: Option<u64>) -> AugmentedState {
        if let Some(seed) = seed {
            self.fill_rng = seeded(seed, Stream::QueueFill);
        }
        self.agent_steps = 0;
        self.observed = self.env.reset(seed);
        let n = self.env.num_actions();
        // Both engines fill `max E + max D` actions (the varying one's window).
        let d = self.cfg.total();
        if let Some(v) = &mut self.varying {
            let fill: Vec<usize> = (0..d).map(|_| self.cfg.fill.act(n, &mut self.fill_rng)).collect();
            let mut fill = fill.into_iter();
            let mut choose = |_: &Obs| Ok(fill.next().unwrap_or(0));
            // Cannot fail: the environment was just reset and the fill actions are in range.
            let mut info =
                v.reset(&mut self.env, self.observed.clone(), &mut choose, seed).unwrap_or_else(|_| v.state());
            info.episode_step = Some(0);
            return info;
        }
        let (action_delay, observation_delay) = self.cfg.constant_split().expect("constant without the varying engine");
        // Drawn straight into the window, in the same order: a reset allocates nothing.
        self.pending.reset(d);
        for _ in 0..d {
            self.pending.push(self.cfg.fill.act(n, &mut self.fill_rng));
        }
        self.arrivals.clear();
        self.env_done = false;
        self.live = true;
        self.env_steps = 0;
        // The observation delay means the first `observation_delay` fill actions have
        // already reached the environment; their results are still on their way.
        for i in 0..observation_delay {
            if !self.env_done {
                // Cannot fail: the environment was just reset and fill actions are in range.
                let _ = self.apply(self.pending.as_slice()[i]);
            }
        }
        let queued = &self.pending.as_slice()[observation_delay..];
        debug_assert_eq!(queued.len(), action_delay);
        self.action_queue.clear();
        self.action_queue.extend(queued.iter().copied());
        self.augmented_state()
    }

    /// Starts an episode under the greedy fill ([`QueueFill::Greedy`]): `choose(s_j)` picks
    /// each of the `d` fill actions from the true state it meets, so the environment runs
    /// them at once and the agent starts from `x_0` with the environment `d` steps ahead
    /// (the observation-side view of the same delay, which the agent cannot tell apart,
    /// §1). Under a varying delay the fill actions that land after the environment's lead
    /// are chosen on the newest true state at reset. Other fills ignore `choose` and reset as [`Delayed::reset`] does. An action out
    /// of range, or an error of `choose`, is returned and leaves the episode unstarted.
    pub fn reset_with(
        &mut self,
        seed: Option<u64>,
        choose: &mut dyn FnMut(&Obs) -> crate::error::Result<usize>,
    ) -> crate::error::Result<AugmentedState> {
        if self.cfg.fill != QueueFill::Greedy {
            return Ok(self.reset(seed));
        }
        if let Some(seed) = seed {
            self.fill_rng = seeded(seed, Stream::QueueFill);
        }
        (self.live, self.agent_steps) = (false, 0);
        self.observed = self.env.reset(seed);
        let (n, task) = (self.n_actions, self.env.task().clone());
        let mut choose = |obs: &Obs| {
            let a = choose(obs)?;
            if a >= n {
                task.check_action(a)?;
            }
            Ok(a)
        };
        if let Some(v) = &mut self.varying {
            let mut info = v.reset(&mut self.env, self.observed.clone(), &mut choose, seed)?;
            info.episode_step = Some(0);
            return Ok(info);
        }
        self.pending.reset(self.cfg.total());
        self.arrivals.clear();
        self.action_queue.clear();
        (self.env_done, self.env_steps) = (false, 0);
        let mut last = 0;
        for _ in 0..self.cfg.total() {
            // After the environment's end the rest of the fill is never applied; it
            // repeats the last choice.
            if !self.env_done {
                last = choose(self.env.obs())?;
                self.apply(last)?;
            }
            self.pending.push(last);
        }
        self.live = true;
        Ok(self.augmented_state())
    }

    /// Sends `a_t` and returns what arrives: `I_{t+1}`, `r_{t-d}` and the flags.
    pub fn step(&mut self, action: usize) -> Result<DelayedStep, EnvError> {
        let mut out = DelayedStep::default();
        self.step_into(action, &mut out)?;
        Ok(out)
    }

    /// [`Delayed::step`] into a caller's `out`: the same result, reusing `out`'s buffers
    /// and recycling the queue's, so that a step allocates nothing once warm.
    pub fn step_into(&mut self, action: usize, out: &mut DelayedStep) -> Result<(), EnvError> {
        self.begin_step(action)?;
        out.state.episode_step = Some(self.agent_steps);
        if let Some(v) = &mut self.varying {
            return v.step_into(&mut self.env, action, out);
        }
        if self.action_side_only {
            return self.step_action_side(action, out);
        }
        self.action_queue.push_back(action);
        let reaching_env = self.action_queue.pop_front().expect("queue holds the sent action");
        if !self.env_done {
            self.apply(reaching_env)?;
        }
        // An action sent after the episode ended is dropped with the rest of the queue.
        let mut transition = self.arrivals.pop_front().expect("one arrival per step while the episode is live");
        self.pending.rotate(action);
        self.observed.clone_from(&transition.next_state);
        if transition.terminated || transition.truncated {
            self.live = false;
        }
        self.write_augmented_state(&mut out.state);
        (out.reward, out.terminated, out.truncated) = (transition.reward, transition.terminated, transition.truncated);
        out.transitions.truncate(1);
        match out.transitions.first_mut() {
            Some(slot) => std::mem::swap(slot, &mut transition),
            None => {
                out.transitions.push(transition);
                return Ok(());
            }
        }
        // `out`'s old transition becomes a spare buffer for a later arrival; a caller that
        // passes fresh buffers would grow the pool without the bound.
        if self.spare.len() <= self.cfg.total() {
            self.spare.push(transition);
        }
        Ok(())
    }

    /// What every step path checks and counts first: a live episode and an action in
    /// range, then one more agent step.
    fn begin_step(&mut self, action: usize) -> Result<(), EnvError> {
        if !self.varying.as_ref().map_or(self.live, |v| v.live()) {
            return Err(EnvError::NeedsReset);
        }
        if action >= self.n_actions {
            // The task names itself in the error; only this cold path asks it.
            self.env.task().check_action(action)?;
        }
        self.agent_steps += 1;
        Ok(())
    }

    /// A constant delay entirely on the action side (what [`DelayConfig::constant`] builds):
    /// the action reaching the environment is the oldest pending one, and its transition is
    /// seen at once, so there is no arrival queue. It writes the transition straight into
    /// `out`'s buffer; the stream is the general path's, bit for bit (the split-equivalence
    /// property test compares them).
    fn step_action_side(&mut self, action: usize, out: &mut DelayedStep) -> Result<(), EnvError> {
        out.transitions.truncate(1);
        if out.transitions.is_empty() {
            out.transitions.push(Transition::default());
        }
        (out.reward, out.terminated, out.truncated) =
            self.advance_action_side(action, Some(&mut out.transitions[0]))?;
        self.write_augmented_state(&mut out.state);
        Ok(())
    }

    /// The action-side step itself, its revealed transition written into `out` (or, for
    /// [`Delayed::step_view`], into the wrapper's own): the oldest pending action reaches
    /// the environment, and `observed` becomes its result. Returns the reward and the flags.
    #[inline(always)]
    fn advance_action_side(
        &mut self,
        action: usize,
        out: Option<&mut Transition>,
    ) -> Result<(f64, bool, bool), EnvError> {
        let t = match out {
            Some(t) => t,
            None => &mut self.last,
        };
        let reaching_env = self.pending.rotate(action);
        // Without an observation delay the environment is where the agent last saw it, so
        // `s` is the observed state; `observed` takes the next one below.
        let swapped = t.state.take_from(&mut self.observed);
        if let Err(e) = self.env.step_into(reaching_env, &mut self.scratch) {
            if swapped {
                std::mem::swap(&mut t.state, &mut self.observed);
            }
            return Err(e);
        }
        t.action = reaching_env;
        self.env_steps += 1;
        // The environment rewrites its step buffer every step, so the buffers can trade.
        t.next_state.take_from(&mut self.scratch.obs);
        // Kept in locals for `out` too: read back from `t` after the state copy, the load
        // waited on the stores before it (measured: 40% of this function's time).
        let ends = (self.scratch.reward, self.scratch.terminated, self.scratch.truncated);
        (t.reward, t.terminated, t.truncated) = ends;
        self.live = !(ends.1 || ends.2);
        self.observed.clone_from(&t.next_state);
        Ok(ends)
    }

    /// Whether the fill alone decided the episode: the environment's episode ended before
    /// any action the agent chose had acted (within the `d` fill actions of a constant
    /// delay; before the first chosen action landed under a varying one). Meaningful once
    /// the agent has seen the end; an evaluation counts such episodes
    /// ([`crate::eval::EvalResult::fill_decided`]), since no policy could change them.
    pub fn fill_decided(&self) -> bool {
        match &self.varying {
            Some(v) => v.fill_decided(),
            None => self.env_steps <= self.cfg.total(),
        }
    }

    /// The agent's current information `I_t`.
    pub fn augmented_state(&self) -> AugmentedState {
        let mut out = AugmentedState::default();
        match &self.varying {
            Some(v) => v.write_state(&mut out),
            None => self.write_augmented_state(&mut out),
        }
        out.episode_step = Some(self.agent_steps);
        out
    }

    /// The constant path's `I_t` into a caller's buffer.
    fn write_augmented_state(&self, out: &mut AugmentedState) {
        out.state.clone_from(&self.observed);
        let pending = self.pending.as_slice();
        out.age = Some(pending.len());
        if out.pending_actions.len() == pending.len() {
            // The usual step: the same length as last time, one contiguous copy.
            out.pending_actions.copy_from_slice(pending);
        } else {
            out.pending_actions.clear();
            out.pending_actions.extend_from_slice(pending);
        }
    }

    fn apply(&mut self, action: usize) -> Result<(), EnvError> {
        let mut t = self.spare.pop().unwrap_or_default();
        t.state.clone_from(self.env.obs());
        self.env.step_into(action, &mut self.scratch)?;
        self.env_steps += 1;
        self.env_done = self.scratch.terminated || self.scratch.truncated;
        t.action = action;
        t.next_state.clone_from(&self.scratch.obs);
        (t.reward, t.terminated, t.truncated) = (self.scratch.reward, self.scratch.terminated, self.scratch.truncated);
        self.arrivals.push_back(t);
        Ok(())
    }
}

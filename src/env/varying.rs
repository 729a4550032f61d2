//! The delay wrapper's engine for delays that vary from step to step (docs/design.md §1.4).
//!
//! Two clocks: the environment's `c` (steps applied so far) and the agent's `w` (steps it has
//! taken since reset). At reset the environment has already run `H` steps, `H` the largest
//! observation delay, under the fill actions; so `c = w + H`.
//!
//! - **Observations.** `x_k` is sent when the environment produces it, at `c = k`, with a
//!   delay `D_k` from the observation process, and is released in order: at
//!   `A_k = max(A_{k-1}, k + D_k, H + 1)`, the TCP rule, so a late packet holds back the ones
//!   behind it and nothing arrives out of order or is dropped. Nothing is released before
//!   the agent's first step (`H + 1`); `x_0` is known at reset. The agent holds the newest
//!   released observation; every released transition is revealed, oldest first, with its
//!   reward and flags, so no reward is lost when several arrive at once.
//! - **Actions.** `a_w`, sent at `c = w + H`, lands at `c + E_w` (`E_w` from the action
//!   process). The environment applies at step `c` the *newest-sent* action that has landed
//!   by `c`: when two land together the later one overrides, an older one landing after a
//!   newer one is stale and never applied, and when nothing new lands the previous action
//!   repeats (hold). The `H + max E` fill actions land one per step from `c = 0`, so some
//!   action has always landed.
//! - **What the agent holds.** The newest observation `x_k`, and the actions it sent after
//!   the one it has seen applied (the action of the transition into `x_k`), oldest first.
//!   With revealed timestamps their number is the age the agent is told. With hidden ones the
//!   agent is told no age and holds its last `H + max E` sent actions, a window that always
//!   contains the pending ones.
//!
//! With both delays constant this is the constant wrapper exactly (a test checks it bit for
//! bit); [`super::Delayed`] then takes its own faster path.

use std::collections::VecDeque;

use super::delay_process::{DelaySampler, Timestamps};
use super::{ActionLanding, AugmentedState, DelayConfig, DelayedStep, Env, EnvError, Obs, PendingLanding, Transition};
use crate::rng::Stream;

/// An action on its way to the environment.
#[derive(Clone, Copy, Debug)]
struct Landing {
    /// Its place in the send order (fill actions first).
    sent: usize,
    /// The environment step from which it applies.
    lands: usize,
    action: usize,
}

/// A transition on its way to the agent.
#[derive(Debug)]
struct InFlight {
    release: usize,
    /// The send index of the action the environment applied.
    applied: usize,
    /// The tick that produced it: its next state is `x_{tick + 1}`.
    tick: usize,
    transition: Transition,
}

/// The state of the varying engine. See the module docs.
pub(super) struct Varying {
    obs_delay: DelaySampler,
    action_delay: DelaySampler,
    timestamps: Timestamps,
    /// `H`, the largest observation delay.
    lead: usize,
    /// `H + max E`: the fill length, and the hidden window.
    window: usize,
    /// The environment clock `c`.
    clock: usize,
    /// Actions sent, not yet superseded by a newer one that landed.
    landing: VecDeque<Landing>,
    /// The action the environment applied last: `(send index, action)`.
    held: (usize, usize),
    /// The last `window` actions sent, with their send indices.
    sent: VecDeque<(usize, usize)>,
    n_sent: usize,
    in_flight: VecDeque<InFlight>,
    last_release: usize,
    observed: Obs,
    /// The send index of the action seen applied (the newest revealed transition's).
    seen_applied: Option<usize>,
    /// That transition's action, and `k`, the tick count of the held state `x_k`.
    seen_action: usize,
    observed_tick: usize,
    /// Whether the action delay varies: the agent is then told what it knows of landings.
    random_action: bool,
    env_done: bool,
    live: bool,
    /// Whether an action the agent chose (send index `window` on) has been applied.
    chosen_applied: bool,
    scratch: super::Step,
}

impl Varying {
    pub(super) fn new(cfg: &DelayConfig, observed: Obs) -> Self {
        let lead = cfg.observation.max();
        Self {
            obs_delay: DelaySampler::new(cfg.observation.clone(), Stream::ObservationDelay),
            action_delay: DelaySampler::new(cfg.action.clone(), Stream::ActionDelay),
            timestamps: cfg.timestamps,
            lead,
            window: lead + cfg.action.max(),
            clock: 0,
            landing: VecDeque::new(),
            held: (0, 0),
            sent: VecDeque::new(),
            n_sent: 0,
            in_flight: VecDeque::new(),
            last_release: 0,
            observed,
            seen_applied: None,
            seen_action: 0,
            observed_tick: 0,
            random_action: cfg.action.constant().is_none(),
            env_done: true,
            live: false,
            chosen_applied: false,
            scratch: super::Step::default(),
        }
    }

    /// Whether the agent's episode is still running.
    pub(super) fn live(&self) -> bool {
        self.live
    }

    /// Starts an episode from `x_0 = first`, running the environment `H` steps ahead under
    /// the fill: `choose(s)` picks fill action `j` on the true state `x_j` it meets (the
    /// ones landing after the lead, on `x_H`); a random or fixed fill ignores the state.
    pub(super) fn reset<E: Env>(
        &mut self,
        env: &mut E,
        first: Obs,
        choose: &mut dyn FnMut(&Obs) -> crate::error::Result<usize>,
        seed: Option<u64>,
    ) -> crate::error::Result<AugmentedState> {
        self.obs_delay.reset(seed);
        self.action_delay.reset(seed);
        (self.clock, self.n_sent, self.last_release, self.seen_applied) = (0, 0, 0, None);
        (self.seen_action, self.observed_tick) = (0, 0);
        self.landing.clear();
        self.sent.clear();
        self.in_flight.clear();
        self.observed = first;
        (self.env_done, self.live, self.chosen_applied) = (false, true, false);
        // Fill action `j` lands at `c = j`; sending each just before its tick gives the
        // stream of sending them all first, since none lands before its own tick.
        for j in 0..self.window {
            let a = choose(env.obs())?;
            self.send(a, j);
            if j < self.lead {
                self.advance(env)?;
            }
        }
        Ok(self.state())
    }

    /// The agent's current information.
    pub(super) fn state(&self) -> AugmentedState {
        let mut out = AugmentedState::default();
        self.write_state(&mut out);
        out
    }

    /// One agent step: send `action`, run the environment one step, deliver what is due.
    pub(super) fn step_into<E: Env>(
        &mut self,
        env: &mut E,
        action: usize,
        out: &mut DelayedStep,
    ) -> Result<(), EnvError> {
        if !self.live {
            return Err(EnvError::NeedsReset);
        }
        let lands = self.clock + self.action_delay.draw();
        self.send(action, lands);
        self.advance(env)?;
        out.transitions.clear();
        (out.reward, out.terminated, out.truncated) = (0.0, false, false);
        while self.in_flight.front().is_some_and(|f| f.release <= self.clock) {
            let f = self.in_flight.pop_front().expect("checked above");
            out.reward += f.transition.reward;
            (out.terminated, out.truncated) = (f.transition.terminated, f.transition.truncated);
            self.observed.clone_from(&f.transition.next_state);
            self.seen_applied = Some(f.applied);
            (self.seen_action, self.observed_tick) = (f.transition.action, f.tick + 1);
            out.transitions.push(f.transition);
            if out.terminated || out.truncated {
                // The episode is over for the agent; what follows the end is never produced.
                self.live = false;
                break;
            }
        }
        self.write_state(&mut out.state);
        Ok(())
    }

    fn send(&mut self, action: usize, lands: usize) {
        let sent = self.n_sent;
        self.n_sent += 1;
        self.landing.push_back(Landing { sent, lands, action });
        self.sent.push_back((sent, action));
        if self.sent.len() > self.window {
            self.sent.pop_front();
        }
    }

    /// One tick of the environment clock: applies the newest-sent action that has landed by
    /// `c` (or holds the last one) and puts the transition in flight. After the episode's
    /// end the clock still runs, in the warm-up as in a step, so the last packets arrive on
    /// time.
    fn advance<E: Env>(&mut self, env: &mut E) -> Result<(), EnvError> {
        if self.env_done {
            self.clock += 1;
            return Ok(());
        }
        if let Some(newest) = self.landing.iter().rposition(|l| l.lands <= self.clock) {
            let l = self.landing[newest];
            self.held = (l.sent, l.action);
            // Everything sent before it can no longer apply: a newer action has landed.
            self.landing.drain(..=newest);
        }
        let (applied, action) = self.held;
        self.chosen_applied |= applied >= self.window;
        let (state, tick) = (env.obs().clone(), self.clock);
        env.step_into(action, &mut self.scratch)?;
        self.clock += 1;
        let s = &self.scratch;
        self.env_done = s.terminated || s.truncated;
        let delay = self.obs_delay.draw();
        // Delivery is checked from the agent's first step on (`c = H + 1`), so a release
        // due earlier lands there: that is the `H + 1` of the rule.
        self.last_release = self.last_release.max(self.clock + delay);
        self.in_flight.push_back(InFlight {
            release: self.last_release,
            applied,
            tick,
            transition: Transition {
                state,
                action,
                reward: s.reward,
                next_state: s.obs.clone(),
                terminated: s.terminated,
                truncated: s.truncated,
            },
        });
        Ok(())
    }

    /// Whether the environment's episode ended with only fill actions applied.
    pub(super) fn fill_decided(&self) -> bool {
        !self.chosen_applied
    }

    pub(super) fn write_state(&self, out: &mut AugmentedState) {
        out.state.clone_from(&self.observed);
        out.pending_actions.clear();
        match self.timestamps {
            Timestamps::Revealed => {
                let after = |&&(i, _): &&(usize, usize)| self.seen_applied.is_none_or(|seen| i > seen);
                out.pending_actions.extend(self.sent.iter().filter(after).map(|&(_, a)| a));
                out.age = Some(out.pending_actions.len());
                out.landing = self.random_action.then(|| Box::new(self.landing_info(after)));
            }
            Timestamps::Hidden => {
                out.pending_actions.extend(self.sent.iter().map(|&(_, a)| a));
                out.age = None;
                out.landing = None;
            }
        }
    }

    /// What the agent knows of when the pending actions (those `after` selects) land: fill
    /// action `j` lands at tick `j`; chosen action `i` was sent at `c = H + i − window`.
    fn landing_info(&self, after: impl Fn(&&(usize, usize)) -> bool) -> ActionLanding {
        let k = self.observed_tick;
        let pending = self
            .sent
            .iter()
            .filter(after)
            .map(|&(i, _)| match i.checked_sub(self.window) {
                None => PendingLanding::Fixed { tick: i.saturating_sub(k) },
                Some(chosen) => PendingLanding::Sent { ago: self.clock - (self.lead + chosen) },
            })
            .collect();
        ActionLanding { held_action: self.seen_action, ticks_behind: self.clock - k, pending }
    }
}

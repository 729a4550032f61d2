//! A delayed step borrowed from the wrapper instead of copied out: [`Delayed::step_view`]
//! and the [`DelayedView`] it returns (docs/design.md §5.51).

use super::{ActionLanding, AugmentedState, Delayed, DelayedStep, Obs, Transition};
use crate::env::{Env, EnvError};

impl<E: Env> Delayed<E> {
    /// [`Delayed::step`] without copying `I_{t+1}` out: the result borrows the wrapper.
    ///
    /// Under a constant delay on the action side (what [`DelayConfig::constant`](super::DelayConfig::constant) builds,
    /// with a random or fixed fill) a step is then the environment's step, a rotation of the
    /// pending actions and the revealed transition written in place: no state or action
    /// copy for the caller. Every other delay steps as [`Delayed::step_into`] does, into a
    /// buffer of the wrapper's, and lends that. The stream is [`Delayed::step`]'s, bit for
    /// bit, and the two may be mixed.
    pub fn step_view(&mut self, action: usize) -> Result<DelayedView<'_, E>, EnvError> {
        if self.action_side_only {
            self.begin_step(action)?;
            self.advance_action_side(action, None)?;
        } else {
            let mut out = std::mem::take(&mut self.view_step);
            let stepped = self.step_into(action, &mut out);
            self.view_step = out;
            stepped?;
        }
        Ok(DelayedView { env: self })
    }
}

/// One agent step of a [`Delayed`] environment borrowed from it ([`Delayed::step_view`]):
/// what a [`DelayedStep`] holds, read in place, valid until the wrapper next changes.
pub struct DelayedView<'a, E> {
    env: &'a Delayed<E>,
}

impl<E> Clone for DelayedView<'_, E> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<E> Copy for DelayedView<'_, E> {}

impl<E> std::fmt::Debug for DelayedView<'_, E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DelayedView")
            .field("state", self.state())
            .field("pending_actions", &self.pending_actions())
            .field("reward", &self.reward())
            .field("terminated", &self.terminated())
            .field("truncated", &self.truncated())
            .field("transitions", &self.transitions())
            .finish_non_exhaustive()
    }
}

impl<'a, E> DelayedView<'a, E> {
    /// The wrapper's whole-step buffer, where the step went through it: every path but the
    /// action-side fast one, which a wrapper takes or not for its whole life (a constant
    /// action-side delay never has the varying engine).
    fn buffered(&self) -> Option<&'a DelayedStep> {
        (!self.env.action_side_only).then_some(&self.env.view_step)
    }
    /// `s_{t-d+1}`, the latest observed state of `I_{t+1}` ([`AugmentedState::state`]).
    pub fn state(&self) -> &'a Obs {
        self.buffered().map_or(&self.env.observed, |s| &s.state.state)
    }
    /// `I_{t+1}`'s pending actions, oldest first ([`AugmentedState::pending_actions`]).
    pub fn pending_actions(&self) -> &'a [usize] {
        self.buffered().map_or(self.env.pending.as_slice(), |s| &s.state.pending_actions)
    }
    /// [`AugmentedState::age`].
    pub fn age(&self) -> Option<usize> {
        self.buffered().map_or(Some(self.env.pending.as_slice().len()), |s| s.state.age)
    }
    /// [`AugmentedState::episode_step`]: the agent steps since the reset.
    pub fn episode_step(&self) -> usize {
        self.env.agent_steps
    }
    /// [`AugmentedState::landing`], under a random action delay with revealed timestamps.
    pub fn landing(&self) -> Option<&'a ActionLanding> {
        self.buffered().and_then(|s| s.state.landing.as_deref())
    }
    /// `r_{t-d}` (under a random delay, the sum of the revealed transitions' rewards).
    pub fn reward(&self) -> f64 {
        self.buffered().map_or(self.env.last.reward, |s| s.reward)
    }
    /// The underlying episode terminated (seen `d` steps late).
    pub fn terminated(&self) -> bool {
        self.buffered().map_or(self.env.last.terminated, |s| s.terminated)
    }
    /// The underlying episode was truncated (seen `d` steps late).
    pub fn truncated(&self) -> bool {
        self.buffered().map_or(self.env.last.truncated, |s| s.truncated)
    }
    /// The undelayed transitions this step revealed ([`DelayedStep::transitions`]).
    pub fn transitions(&self) -> &'a [Transition] {
        self.buffered().map_or(std::slice::from_ref(&self.env.last), |s| &s.transitions)
    }
    /// An owned copy: what [`Delayed::step`] returns for the same step.
    pub fn to_step(&self) -> DelayedStep {
        DelayedStep {
            state: AugmentedState {
                state: self.state().clone(),
                pending_actions: self.pending_actions().to_vec(),
                age: self.age(),
                episode_step: Some(self.episode_step()),
                landing: self.landing().map(|l| Box::new(l.clone())),
            },
            reward: self.reward(),
            terminated: self.terminated(),
            truncated: self.truncated(),
            transitions: self.transitions().to_vec(),
        }
    }
}

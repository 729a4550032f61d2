//! Deterministic planning: Delayed-Q (Derman et al. 2021) and the oblivious reference.

use super::{DelayedPolicy, Learned, Method, QFunction, Scratch};
use crate::env::AugmentedState;
use crate::error::Result;
use crate::model::{Model, Paths};
use crate::rng::Rng;
use crate::stats::argmax;

/// Delayed-Q, the paper's Eq. 4: propagate the most likely state through the pending
/// actions, `ŝ_{k+1} = argmax_s' μ(s' | ŝ_k, a_k)`, then take `argmax_a q*(ŝ_t, a)`. If the
/// propagation reaches a terminal state every action is worth 0 and action 0 is taken.
pub fn delayed_q_action(
    info: &AugmentedState,
    model: &dyn Model,
    q: &dyn QFunction,
    scratch: &mut Scratch,
) -> Result<usize> {
    most_likely_along(info, super::rollout_actions(info, Method::DelayedQ)?, model, q, scratch)
}

/// Propagates the most likely state from `info.state` through `actions`, then acts
/// greedily on it (action 0 if the propagation ends).
fn most_likely_along(
    info: &AugmentedState,
    actions: &[usize],
    model: &dyn Model,
    q: &dyn QFunction,
    scratch: &mut Scratch,
) -> Result<usize> {
    let mut state = info.state.clone();
    for &a in actions {
        let step = model.most_likely(&state, a)?;
        if step.terminated {
            return Ok(0);
        }
        state = step.next;
    }
    greedy(&Paths::replicate(&state, 1), q, scratch)
}

/// The oblivious reference: act on `s_{t-d}` as if it were current, `argmax_a q*(s_{t-d}, a)`.
pub fn oblivious_action(info: &AugmentedState, q: &dyn QFunction, scratch: &mut Scratch) -> Result<usize> {
    greedy(&Paths::replicate(&info.state, 1), q, scratch)
}

fn greedy(paths: &Paths, q: &dyn QFunction, scratch: &mut Scratch) -> Result<usize> {
    let mut values = std::mem::take(&mut scratch.q);
    q.q_batch(&paths.states, &mut values, scratch)?;
    let best = argmax(&values);
    scratch.q = values;
    Ok(best)
}

/// Delayed-Q as a [`DelayedPolicy`]: [`delayed_q_action`] through the lent model and `q*`.
/// Under an i.i.d. random action delay it propagates along the most likely landings
/// ([`super::LandingLaw::most_likely_ticks`]) instead of one step per pending action.
#[derive(Clone, Debug, Default)]
pub struct DelayedQ {
    scratch: Scratch,
    landing: Option<super::LandingLaw>,
    ticks: Vec<usize>,
}

impl DelayedQ {
    /// Delayed-Q for an action delay `process` (see [`DelayedQ`]).
    pub fn with_action_delay(process: &crate::env::DelayProcess) -> Self {
        Self { landing: super::LandingLaw::new(process), ..Self::default() }
    }
}

impl DelayedPolicy for DelayedQ {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        let (model, q) = (learned.model(Method::DelayedQ)?, learned.q(Method::DelayedQ)?);
        match (&self.landing, &info.landing) {
            (Some(law), Some(landing)) => {
                law.most_likely_ticks(landing, super::rollout_actions(info, Method::DelayedQ)?, &mut self.ticks)?;
                most_likely_along(info, &self.ticks, model, q, &mut self.scratch)
            }
            _ => delayed_q_action(info, model, q, &mut self.scratch),
        }
    }
}

/// The oblivious reference as a [`DelayedPolicy`]: [`oblivious_action`] on the lent `q*`.
#[derive(Clone, Debug, Default)]
pub struct Oblivious {
    scratch: Scratch,
}

impl DelayedPolicy for Oblivious {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        oblivious_action(info, learned.q(Method::Oblivious)?, &mut self.scratch)
    }
}

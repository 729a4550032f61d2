//! The learned AMDP policy (Katsikopoulos & Engelbrecht 2003, learned by Double DQN): greedy
//! on a network of the augmented state `[features(s_{t-d}), code(a_{t-d}), …, code(a_{t-1})]`,
//! each pending action in one of two codes ([`AmdpActions`]): one-hot (the default), or its
//! index in one input.
//!
//! The network's input has a fixed number of action slots, the largest delay it is built
//! for. Under a random delay fewer actions may be pending: they fill the first slots,
//! oldest first, and the rest stay all-zero. An all-zero slot is the mask: neither code
//! writes an action as zeros, so the network can tell a padded slot from an action.

use serde::{Deserialize, Serialize};

use super::{DelayedPolicy, Learned, Method};
use crate::env::AugmentedState;
use crate::error::{Result, config_err};
use crate::nn::Workspace;
use crate::rng::Rng;
use crate::stats::argmax;

/// How AMDP's network reads a pending action (ours: the paper does not say; issue 10 §3
/// asks the baseline's tuning sweep to try more than one code).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AmdpActions {
    /// A block of `n_actions` entries, 1 at the action (the AMDP literature's code).
    #[default]
    OneHot,
    /// One entry, `(a + 1) / n_actions`: the index in `(0, 1]`, so that 0 stays the mask.
    /// `n_actions` times fewer inputs, at the price of an order between actions that the
    /// task may not have.
    Index,
}

impl AmdpActions {
    /// Inputs per action slot.
    pub fn width(self, n_actions: usize) -> usize {
        match self {
            Self::OneHot => n_actions,
            Self::Index => 1,
        }
    }

    /// The name configs and rows use (`one-hot`, `index`).
    pub fn name(self) -> &'static str {
        match self {
            Self::OneHot => "one-hot",
            Self::Index => "index",
        }
    }
}

/// Writes AMDP's input for `info` into `out`: the state's features in the first
/// `state_dim` entries, then one slot per pending action in `code`'s
/// [`AmdpActions::width`] entries, oldest first, and zero slots after them (the mask).
/// `out` is `state_dim + slots × width` long; more pending actions than slots is an error.
pub fn amdp_features(
    info: &AugmentedState,
    state_dim: usize,
    n_actions: usize,
    code: AmdpActions,
    out: &mut [f32],
) -> Result<()> {
    let width = code.width(n_actions).max(1);
    let slots = out.len().saturating_sub(state_dim) / width;
    if info.pending_actions.len() > slots || info.pending_actions.iter().any(|&a| a >= n_actions) {
        return Err(config_err(
            "delay",
            format!(
                "{} pending actions do not fit AMDP's {slots} action slots of {n_actions} actions; build it for the largest delay (amdp_slots)",
                info.pending_actions.len()
            ),
        ));
    }
    info.state.write_features(&mut out[..state_dim]);
    let rest = &mut out[state_dim..];
    rest.fill(0.0);
    match code {
        AmdpActions::OneHot => {
            for (k, &a) in info.pending_actions.iter().enumerate() {
                rest[k * n_actions + a] = 1.0;
            }
        }
        AmdpActions::Index => {
            for (k, &a) in info.pending_actions.iter().enumerate() {
                rest[k] = (a + 1) as f32 / n_actions as f32;
            }
        }
    }
    Ok(())
}

/// Greedy on the lent augmented network; its buffers.
#[derive(Clone, Debug, Default)]
pub struct Amdp {
    /// The width of the state's features, ahead of the action slots.
    state_dim: usize,
    /// The code of the pending actions.
    code: AmdpActions,
    x: Vec<f32>,
    q: Vec<f32>,
    ws: Workspace,
}

impl Amdp {
    /// A policy for states of `state_dim` features and pending actions in `code`.
    pub fn new(state_dim: usize, code: AmdpActions) -> Self {
        Self { state_dim, code, ..Self::default() }
    }
}

impl DelayedPolicy for Amdp {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        let net = learned
            .augmented
            .ok_or_else(|| config_err("method", format!("{} needs its augmented network", Method::Amdp)))?;
        let (width, n) = (net.input_dim(), net.output_dim());
        if width < self.state_dim {
            return Err(config_err(
                "delay",
                format!("AMDP's network takes {width} inputs, fewer than the state's {}", self.state_dim),
            ));
        }
        self.x.resize(width, 0.0);
        amdp_features(info, self.state_dim, n, self.code, &mut self.x)?;
        net.predict(&self.x, 1, &mut self.q, &mut self.ws);
        Ok(argmax(&self.q))
    }
}

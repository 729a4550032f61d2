//! The learned AMDP policy (Katsikopoulos & Engelbrecht 2003, learned by Double DQN): greedy
//! on a network of the augmented state `[features(s_{t-d}), onehot(a_{t-d}), …, onehot(a_{t-1})]`.
//!
//! The network's input has a fixed number of action slots, the largest delay it is built
//! for. Under a random delay fewer actions may be pending: they fill the first slots,
//! oldest first, and the rest stay all-zero. An all-zero block is the mask: no one-hot
//! block is ever zero, so the network can tell a padded slot from an action.

use super::{DelayedPolicy, Learned, Method};
use crate::env::AugmentedState;
use crate::error::{Result, config_err};
use crate::nn::Workspace;
use crate::rng::Rng;
use crate::stats::argmax;

/// Writes AMDP's input for `info` into `out`: the state's features in the first
/// `state_dim` entries, then one block of `n_actions` one-hot entries per action slot,
/// the pending actions oldest first and zero blocks after them (the mask). `out` is
/// `state_dim + slots × n_actions` long; more pending actions than slots is an error.
pub fn amdp_features(info: &AugmentedState, state_dim: usize, n_actions: usize, out: &mut [f32]) -> Result<()> {
    let slots = out.len().saturating_sub(state_dim) / n_actions.max(1);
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
    for (k, &a) in info.pending_actions.iter().enumerate() {
        rest[k * n_actions + a] = 1.0;
    }
    Ok(())
}

/// Greedy on the lent augmented network; its buffers.
#[derive(Clone, Debug, Default)]
pub struct Amdp {
    /// The width of the state's features, ahead of the action slots.
    state_dim: usize,
    x: Vec<f32>,
    q: Vec<f32>,
    ws: Workspace,
}

impl Amdp {
    /// A policy for states of `state_dim` features.
    pub fn new(state_dim: usize) -> Self {
        Self { state_dim, ..Self::default() }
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
        amdp_features(info, self.state_dim, n, &mut self.x)?;
        net.predict(&self.x, 1, &mut self.q, &mut self.ws);
        Ok(argmax(&self.q))
    }
}

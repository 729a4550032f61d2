//! The learned AMDP policy (Katsikopoulos & Engelbrecht 2003, learned by Double DQN): greedy
//! on a network of the augmented state `[features(s_{t-d}), onehot(a_{t-d}), …, onehot(a_{t-1})]`.

use super::{DelayedPolicy, Learned, Method};
use crate::env::AugmentedState;
use crate::error::{Result, config_err};
use crate::nn::Workspace;
use crate::rng::Rng;
use crate::stats::argmax;

/// Writes AMDP's input for `info` into `out`: the state's features in the first
/// `state_dim` entries, then one block of `n_actions` one-hot entries per pending action,
/// oldest first. `out` is `state_dim + d × n_actions` long.
pub fn amdp_features(info: &AugmentedState, state_dim: usize, n_actions: usize, out: &mut [f32]) {
    info.state.write_features(&mut out[..state_dim]);
    let rest = &mut out[state_dim..];
    rest.fill(0.0);
    for (k, &a) in info.pending_actions.iter().enumerate() {
        rest[k * n_actions + a] = 1.0;
    }
}

/// Greedy on the lent augmented network; its buffers.
#[derive(Clone, Debug, Default)]
pub struct Amdp {
    x: Vec<f32>,
    q: Vec<f32>,
    ws: Workspace,
}

impl DelayedPolicy for Amdp {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        let net = learned
            .augmented
            .ok_or_else(|| config_err("method", format!("{} needs its augmented network", Method::Amdp)))?;
        let (width, n) = (net.input_dim(), net.output_dim());
        let state_dim = width.checked_sub(info.pending_actions.len() * n).ok_or_else(|| {
            config_err(
                "delay",
                format!("{} pending actions do not fit a network of {width} inputs", info.pending_actions.len()),
            )
        })?;
        self.x.resize(width, 0.0);
        amdp_features(info, state_dim, n, &mut self.x);
        net.predict(&self.x, 1, &mut self.q, &mut self.ws);
        Ok(argmax(&self.q))
    }
}

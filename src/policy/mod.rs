//! Acting under delay: every policy chooses `a_t` from the augmented state
//! `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`.
//!
//! - [`smbs`]: the paper's SMBS(M, α), Eq. 1 / Algorithm 1.
//! - [`delayed_q`]: Delayed-Q (Derman et al.) and the oblivious reference.
//! - [`exact`]: the exact references for tabular tasks — the exact-belief policy, the
//!   undelayed `q*` and the optimal AMDP policy by value iteration.
//!
//! Ties in an argmax go to the lowest action index everywhere, so choices are
//! deterministic.

pub mod delayed_q;
pub mod exact;
pub mod smbs;

use crate::env::Space;
use crate::error::Result;
use crate::model::PathStates;
use crate::nn::cnn::PIXELS;
use crate::nn::{Mlp, NatureCnn, Network, Workspace};

pub use delayed_q::{delayed_q_action, oblivious_action};
pub use exact::{AmdpSolution, ExactBelief, TableQ, solve_amdp, value_iteration};
pub use smbs::{Smbs, SmbsConfig};

/// An undelayed action-value function `q(s, ·)`, evaluated on a batch of states.
pub trait QFunction: Send + Sync {
    /// Number of actions.
    fn num_actions(&self) -> usize;
    /// Writes `q(s_i, a)` for every state `i` and action `a` to `out` (`M × A`).
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, scratch: &mut Scratch) -> Result<()>;
}

/// Reusable buffers for planning; keep one per thread.
#[derive(Default, Debug, Clone)]
pub struct Scratch {
    /// Network workspace.
    pub ws: Workspace,
    /// Feature buffer.
    pub x: Vec<f32>,
    /// Q-value buffer.
    pub q: Vec<f32>,
}

/// A Q-network over a task's features: one-hot for discrete states, coordinates otherwise.
pub struct MlpQ<'a> {
    /// The network, `feature_dim -> n_actions`.
    pub net: &'a Mlp,
}

impl QFunction for MlpQ<'_> {
    fn num_actions(&self) -> usize {
        self.net.output_dim()
    }
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, scratch: &mut Scratch) -> Result<()> {
        let dim = self.net.input_dim();
        let x = &mut scratch.x;
        x.clear();
        let rows = match states {
            PathStates::Discrete(s) => {
                x.resize(s.len() * dim, 0.0);
                for (i, &si) in s.iter().enumerate() {
                    if si >= dim {
                        return Err(crate::env::EnvError::StateOutOfSpace {
                            task: "q-network",
                            state: si.to_string(),
                            space: Space::Discrete { n: dim }.to_string(),
                        }
                        .into());
                    }
                    x[i * dim + si] = 1.0;
                }
                s.len()
            }
            PathStates::Vector { dim: d, data } => {
                if *d != dim {
                    return Err(crate::env::EnvError::BadConfig(format!(
                        "states have {d} coordinates, the network takes {dim}"
                    ))
                    .into());
                }
                x.extend_from_slice(data);
                data.len() / d
            }
            PathStates::Images(_) => {
                return Err(crate::env::EnvError::BadConfig(
                    "image states need a convolutional Q-network, not an MLP".into(),
                )
                .into());
            }
        };
        self.net.predict(x, rows, out, &mut scratch.ws);
        Ok(())
    }
}

/// The undelayed Q-function `q*` on image paths, for SMBS and Delayed-Q.
pub struct CnnQ<'a> {
    /// The network; it must have no extra features.
    pub net: &'a NatureCnn,
}

impl QFunction for CnnQ<'_> {
    fn num_actions(&self) -> usize {
        self.net.output_dim()
    }
    fn q_batch(
        &self,
        states: &crate::model::PathStates,
        out: &mut Vec<f32>,
        scratch: &mut Scratch,
    ) -> crate::error::Result<()> {
        let crate::model::PathStates::Images(frames) = states else {
            return Err(crate::error::Error::Config("the Nature CNN takes image states only".into()));
        };
        if self.net.extra() > 0 {
            return Err(crate::error::Error::Config(
                "an AMDP network needs pending actions, not image paths alone".into(),
            ));
        }
        if let Some(f) = frames.iter().find(|f| f.pixels.len() != PIXELS) {
            return Err(crate::error::Error::Config(format!("the Nature CNN takes 4x84x84 stacks, not {:?}", f.shape)));
        }
        let x = &mut scratch.x;
        x.clear();
        x.resize(frames.len() * PIXELS, 0.0);
        for (row, f) in x.chunks_exact_mut(PIXELS).zip(frames) {
            crate::env::scale_pixels(&f.pixels, row);
        }
        self.net.predict(x, frames.len(), out, &mut scratch.ws);
        Ok(())
    }
}

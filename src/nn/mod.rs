//! Neural networks: two small traits of ours, an MLP and the Nature CNN, on candle.
//!
//! [`Network`] is what planning needs: batched inference into a caller's buffer, with no
//! allocation per row (nor per call, once the [`Workspace`] has grown), and checkpoints.
//! [`Trainable`] is what the Double DQN learner needs: the variables, a differentiable
//! forward pass, target updates and checkpoints.
//!
//! [`Mlp`] and [`NatureCnn`] implement both, and train by default through [`Fused`]:
//! forward, backward, clipping and Adam on plain `f32` buffers ([`fused`] for the MLP, on
//! our own kernel; [`cnn`]'s on the `gemm` crate), because candle's per-op overhead is
//! several times the arithmetic of a 2×64 network and dominated the CNN's update. candle
//! stays the reference backend ([`crate::q::Backend::Candle`]); the tests check the fused
//! gradients and steps against its autograd and `AdamW`. Another backend (burn, tch, CUDA)
//! implements the same traits.
//!
//! ```
//! use delayrl::nn::{Mlp, Network, Workspace};
//! use delayrl::rng::{seeded, Stream};
//! let net = Mlp::new(4, &[64, 64], 2, &mut seeded(0, Stream::Init)).unwrap();
//! let (x, mut out, mut ws) = (vec![0.1f32; 3 * 4], Vec::new(), Workspace::default());
//! net.predict(&x, 3, &mut out, &mut ws); // 3 rows in, 3 × 2 values out
//! assert_eq!(out.len(), 6);
//! ```

pub mod cnn;
pub mod fused;
pub(crate) mod gemm;
pub(crate) mod kernel;
pub mod math;
mod mlp;
pub mod tiles;

pub use cnn::{CnnTape, NatureCnn};
pub use fused::{Adam, Tape};
pub use mlp::{Mlp, Workspace};
pub use tiles::TileCode;

use std::path::Path;

use candle_core::{Tensor, Var};

/// A network `f: R^in -> R^out` that planning can evaluate in batches.
pub trait Network: Send + Sync {
    /// Input width.
    fn input_dim(&self) -> usize;
    /// Output width.
    fn output_dim(&self) -> usize;
    /// Evaluates `rows` inputs laid out row-major in `x` (`rows × input_dim`) and writes
    /// `rows × output_dim` values to `out`, reusing its capacity and that of `ws`.
    fn predict(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, ws: &mut Workspace);
}

/// A network trained without candle's graph: a forward pass that records its activations
/// on a tape, the backward pass into flat gradients, and the master weights an optimiser
/// ([`Adam`]) steps.
pub trait Fused {
    /// What a forward pass keeps for its backward pass; reused from update to update.
    type Tape: Default + Send;
    /// The forward pass of `rows` row-major inputs (`rows × input_dim`), recorded in
    /// `tape`; returns the output, `rows × output_dim`.
    fn forward_tape<'t>(&self, x: &[f32], rows: usize, tape: &'t mut Self::Tape) -> &'t [f32];
    /// Back-propagates `dout = ∂L/∂output` through the pass recorded in `tape`, writing
    /// `∂L/∂θ` into `grads` in [`Fused::theta`]'s layout (overwritten).
    fn backward(&self, tape: &mut Self::Tape, dout: &[f32], grads: &mut Vec<f32>);
    /// The master weights, flat.
    fn theta(&self) -> &[f32];
    /// Changes the master weights through `f` (an optimiser step), keeping every other
    /// view of them consistent.
    fn update_theta(&mut self, f: impl FnOnce(&mut [f32]));
    /// The threads this network's passes are split over, if any; the optimiser's step
    /// splits over them too. None by default (one thread).
    fn workers(&self) -> Option<&crate::par::Workers> {
        None
    }
}

/// A network that a gradient learner can train: its variables, a forward pass in candle's
/// graph, a fused trainer, target-network updates and checkpoints.
pub trait Trainable: Network + Fused + Sized {
    /// The trainable variables, in a fixed order.
    fn vars(&self) -> Vec<Var>;
    /// The differentiable forward pass of `rows` row-major inputs (`rows × input_dim`),
    /// `[rows, output_dim]`.
    fn forward_rows(&self, x: &[f32], rows: usize) -> candle_core::Result<Tensor>;
    /// Called whenever the variables changed (an optimiser step, a copy, a restore); the
    /// MLP refreshes its inference copy here.
    fn after_update(&mut self) -> Result<(), NnError> {
        Ok(())
    }
    /// Writes the weights to a safetensors file.
    fn save(&self, path: &Path) -> Result<(), NnError>;
    /// Reads weights written by [`Trainable::save`] for a network of the same shape; a
    /// missing or misshapen tensor is an error naming it.
    fn load(&mut self, path: &Path) -> Result<(), NnError>;

    /// `θ ← τ·θ_other + (1 − τ)·θ` (a soft target-network update; τ = 1 copies exactly).
    fn polyak_from(&mut self, other: &Self, tau: f64) -> Result<(), NnError> {
        for (mine, theirs) in self.vars().iter().zip(other.vars()) {
            if tau == 1.0 {
                mine.set(&theirs.as_tensor().copy()?)?;
            } else {
                mine.set(&((theirs.as_tensor() * tau)? + (mine.as_tensor() * (1.0 - tau))?)?)?;
            }
        }
        self.after_update()
    }
    /// Makes `self` an exact copy of `other`'s weights (a hard target-network update).
    fn copy_from(&mut self, other: &Self) -> Result<(), NnError> {
        self.polyak_from(other, 1.0)
    }
    /// Whether every weight is finite (a diverged network has NaN or infinite ones).
    fn all_finite(&self) -> Result<bool, NnError> {
        for v in self.vars() {
            if !v.as_tensor().abs()?.sum_all()?.to_scalar::<f32>()?.is_finite() {
                return Ok(false);
            }
        }
        Ok(true)
    }
    /// A deep copy of the weights, to keep the best policy.
    fn weights(&self) -> Result<Weights, NnError> {
        Ok(Weights(self.vars().iter().map(|v| v.as_tensor().copy()).collect::<candle_core::Result<_>>()?))
    }
    /// Restores [`Trainable::weights`] taken from a network of the same shape.
    fn set_weights(&mut self, w: &Weights) -> Result<(), NnError> {
        for (v, t) in self.vars().iter().zip(&w.0) {
            v.set(t)?;
        }
        self.after_update()
    }
}

/// A deep copy of a network's variables, in [`Trainable::vars`] order.
#[derive(Clone, Debug)]
pub struct Weights(Vec<Tensor>);

/// Errors from networks and checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// A candle operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// A checkpoint could not be read, or does not fit the network.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong with it.
        why: String,
    },
    /// A network or input code cannot have this shape.
    #[error("{0}")]
    Shape(String),
}

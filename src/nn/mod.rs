//! Neural networks: a small trait of ours, and an MLP on candle.
//!
//! [`Network`] is what planning needs: batched inference into a caller's buffer, with no
//! allocation per row (nor per call, once the [`Workspace`] has grown), and checkpoints.
//! [`Mlp`] implements it. Training runs through candle (autograd and Adam); after every
//! optimiser step the weights are mirrored into plain `f32` buffers, and inference runs on
//! those with a cache-friendly loop, because for 2×64 networks candle's per-op overhead
//! dominates the arithmetic. Another backend (burn, tch, CUDA) implements the same trait.
//!
//! ```
//! use delayrl::nn::{Mlp, Network, Workspace};
//! use delayrl::rng::{seeded, Stream};
//! let net = Mlp::new(4, &[64, 64], 2, &mut seeded(0, Stream::Init)).unwrap();
//! let (x, mut out, mut ws) = (vec![0.1f32; 3 * 4], Vec::new(), Workspace::default());
//! net.predict(&x, 3, &mut out, &mut ws); // 3 rows in, 3 × 2 values out
//! assert_eq!(out.len(), 6);
//! ```

mod mlp;

pub use mlp::{Mlp, Workspace};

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
}

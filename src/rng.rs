//! Seeded random number generation.
//!
//! Every random draw in delayrl goes through a [`Rng`] that the caller seeds and passes
//! explicitly; there is no global or thread-local generator. ChaCha8 is portable and
//! reproducible across platforms, so the same seed gives bit-identical runs everywhere.
//!
//! Independent consumers of one user seed (the environment, the delay wrapper's queue fill,
//! a random policy) take separate ChaCha *streams* of that seed, so adding draws to one
//! never shifts the numbers another sees.
//!
//! ```
//! use delayrl::rng::{seeded, Stream};
//! use rand::RngExt;
//! let mut a = seeded(7, Stream::Env);
//! let mut b = seeded(7, Stream::Env);
//! assert_eq!(a.random::<u64>(), b.random::<u64>());
//! ```

pub use rand::{Rng as RngCore, RngExt, SeedableRng};

/// The generator used throughout the crate.
pub type Rng = rand_chacha::ChaCha8Rng;

/// Named ChaCha streams, one per independent consumer of a seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// The environment's own dynamics and resets.
    Env = 0,
    /// The delay wrapper's action-queue fill at reset.
    QueueFill = 1,
    /// An acting policy (random actions, ε-greedy).
    Policy = 2,
    /// Network initialisation.
    Init = 3,
    /// Replay sampling and minibatches.
    Replay = 4,
    /// Model sampling at planning time.
    Planning = 5,
    /// Evaluation episodes.
    Eval = 6,
    /// A random observation delay (`env::DelayProcess`).
    ObservationDelay = 7,
    /// A random action delay.
    ActionDelay = 8,
}

/// A generator for `seed` on the given stream.
pub fn seeded(seed: u64, stream: Stream) -> Rng {
    let mut rng = Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

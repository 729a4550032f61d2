//! One-step system models `μ(s' | s, a)`: what SMBS samples futures from and what
//! Delayed-Q propagates the most likely state through.
//!
//! - [`TabularModel`]: maximum-likelihood transition counts.
//! - [`GaussianModel`]: a probabilistic MLP predicting the mean and log-variance of the
//!   state change, with a termination head.
//! - [`TrueModel`]: a task's own pure transition function, for oracles and tests.
//! - `atari::EmulatorModel` (feature `atari`): the emulator itself, restored from a
//!   snapshot, with the paths spread over worker threads.
//!
//! A model predicts the next state and whether it is terminal, not the reward: SMBS and
//! Delayed-Q only need where the pending actions lead.

mod gaussian;
mod tabular;
mod true_model;

pub use gaussian::{GaussianConfig, GaussianModel};
pub use tabular::TabularModel;
pub use true_model::TrueModel;

use std::sync::Arc;

use crate::env::{Frames, Obs, TransitionTable};
use crate::error::Result;
use crate::rng::Rng;

/// A predicted step: the next state and whether it ends the episode.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelStep {
    /// The next state.
    pub next: Obs,
    /// Whether it is terminal.
    pub terminated: bool,
}

/// States of `M` paths advanced together, in the layout each model computes in.
#[derive(Clone, Debug, PartialEq)]
pub enum PathStates {
    /// Discrete state indices, one per path.
    Discrete(Vec<usize>),
    /// Row-major `M × dim` coordinates.
    Vector {
        /// Coordinates per state.
        dim: usize,
        /// The coordinates.
        data: Vec<f32>,
    },
    /// Image states (Atari), shared with the observations they came from.
    Images(Vec<Arc<Frames>>),
}

/// `M` sampled futures: their current states and which have hit a terminal state.
#[derive(Clone, Debug, PartialEq)]
pub struct Paths {
    /// Current state of each path.
    pub states: PathStates,
    /// Paths frozen at a terminal state.
    pub terminated: Vec<bool>,
}

impl Paths {
    /// `m` copies of `state`, none terminated.
    pub fn replicate(state: &Obs, m: usize) -> Self {
        let states = match state {
            Obs::Discrete(i) => PathStates::Discrete(vec![*i; m]),
            Obs::Vector(v) => {
                PathStates::Vector { dim: v.len(), data: (0..m).flat_map(|_| v.iter().map(|&x| x as f32)).collect() }
            }
            Obs::Image(f) => PathStates::Images(vec![f.clone(); m]),
        };
        Self { states, terminated: vec![false; m] }
    }
    /// Number of paths.
    pub fn len(&self) -> usize {
        self.terminated.len()
    }
    /// Whether there are no paths.
    pub fn is_empty(&self) -> bool {
        self.terminated.is_empty()
    }
    /// The state of path `i`.
    pub fn state(&self, i: usize) -> Obs {
        match &self.states {
            PathStates::Discrete(s) => Obs::Discrete(s[i]),
            PathStates::Vector { dim, data } => {
                Obs::Vector(data[i * dim..(i + 1) * dim].iter().map(|&x| x as f64).collect())
            }
            PathStates::Images(f) => Obs::Image(f[i].clone()),
        }
    }
}

/// A one-step model of a task's dynamics.
pub trait Model: Send + Sync {
    /// Draws `s' ~ μ(· | s, a)`.
    fn sample(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<ModelStep>;
    /// The most likely next state (what Delayed-Q propagates).
    fn most_likely(&self, state: &Obs, action: usize) -> Result<ModelStep>;
    /// Advances every path not yet terminated by one sampled step under its own action
    /// (`actions[i]` for path `i`); terminated paths stay frozen where they are. One call
    /// per delay step is all SMBS needs.
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> Result<()>;
    /// The model as a full transition table, where it has one (the tabular estimate, or a
    /// tabular task's true table): what the exact belief propagates.
    fn table(&self) -> Option<TransitionTable> {
        None
    }
}

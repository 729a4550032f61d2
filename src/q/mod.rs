//! Undelayed Q-functions `q*`: Double DQN on an MLP, the replay buffer it learns
//! from, and the undelayed training loop.

pub mod ddqn;
pub mod replay;
pub mod train;

pub use ddqn::{Ddqn, DdqnConfig, TargetUpdate};
pub use replay::{Batch, Replay, Ring};

//! Undelayed Q-functions `q*`: Double DQN on an MLP, tabular double Q-learning, the replay
//! buffer they learn from, and the undelayed training loop.

pub mod ddqn;
pub mod replay;
pub mod tabular;
pub mod train;

pub use ddqn::{Ddqn, DdqnConfig, TargetUpdate, argmax};
pub use replay::{Batch, Replay, Ring};
pub use tabular::{DoubleQTable, TabularQConfig};

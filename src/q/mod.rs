//! Undelayed Q-functions `q*`: Double DQN on any trainable network, the replay buffers it learns
//! from (feature vectors, and `u8` Atari frames), and the undelayed training loop.

pub mod ddqn;
pub mod frame_replay;
pub mod replay;
pub mod train;

pub use ddqn::{Ddqn, DdqnConfig, TargetUpdate};
pub use frame_replay::{FrameReplay, FrameSample};
pub use replay::{Batch, Replay, Ring};

//! Undelayed Q-functions `q*`: Double DQN on any trainable network, the replay buffers it learns
//! from (feature vectors, and `u8` Atari frames).

pub mod ddqn;
pub mod frame_replay;
pub mod replay;

pub use ddqn::{Backend, Ddqn, DdqnConfig, QFeatures, TargetUpdate, q_network};
pub use frame_replay::{FrameReplay, FrameSample};
pub use replay::{Batch, Replay, Ring};

//! # delayrl
//!
//! Control of systems whose feedback arrives late. At decision time `t` a delayed agent
//! sees the state `s_{t-d}` and the `d` actions it has sent since; delayrl provides the
//! environments, the delay wrapper, the SMBS planner of Yao,
//! Florescu & Lee (ICAPS 2024) with its baselines.
//!
//! ```
//! use delayrl::env::{DelayConfig, Delayed};
//! use delayrl::envs;
//!
//! let env = envs::make("stormy-road", Some(0.1)).unwrap();
//! let mut delayed = Delayed::new(env, DelayConfig::constant(5)).unwrap();
//! let info = delayed.reset(Some(42));
//! assert_eq!(info.pending_actions.len(), 5); // I_t = (s_{t-5}, a_{t-5..t-1})
//! let step = delayed.step(2).unwrap();
//! // What arrived is the undelayed transition of the oldest pending action.
//! assert_eq!(step.transitions[0].action, info.pending_actions[0]);
//! ```

#![warn(missing_docs)]

pub mod agent;
#[cfg(feature = "atari")]
pub mod atari;
pub mod bench;
pub mod config;
pub mod env;
pub mod envs;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod io;
pub mod limits;
pub mod model;
pub mod nn;
pub mod par;
pub mod policy;
pub mod progress;
pub mod q;
pub mod rng;
pub mod rollout;
mod simd;
pub mod slurm;
pub mod stats;
pub mod sweep;
pub mod train;

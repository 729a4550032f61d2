//! Atari 2600 games through the Arcade Learning Environment (feature `atari`).
//!
//! - [`ale`]: a safe handle on one emulator, over our `extern "C"` shim.
//! - [`preprocess`]: max of the last two frames, 84 × 84 area resize, stacks of 4, all `u8`.
//! - [`game`]: a game as a pure [`Task`](crate::env::Task) over emulator snapshots, with
//!   sticky actions drawn from our own generator, so it runs through the ordinary
//!   [`TaskEnv`](crate::env::TaskEnv), [`TimeLimit`](crate::env::TimeLimit) and
//!   [`Delayed`](crate::env::Delayed) wrappers.
//! - [`emulator_model`]: the emulator as SMBS's model, M rollouts in parallel.
//!
//! ALE is GPL-2.0: a binary built with this feature is a combined work under the GPL.

pub mod ale;
pub mod emulator_model;
pub mod game;
pub mod preprocess;

pub use emulator_model::EmulatorModel;
pub use game::{AtariConfig, AtariGame, PAPER_GAMES, StepTrace, rom_dir, rom_path};

use std::sync::Arc;

use crate::env::Env;
use crate::error::Result;

/// `game` as a time-limited environment, ready for [`Delayed`](crate::env::Delayed).
pub fn make(game: &str, cfg: AtariConfig) -> Result<(Arc<AtariGame>, Box<dyn Env>)> {
    let task = Arc::new(AtariGame::new(game, cfg)?);
    Ok((task.clone(), crate::env::wrap(task)))
}

//! The tasks, one file each, and a registry to build them by name.
//!
//! ```
//! use delayrl::envs;
//! use delayrl::env::Env;
//! let mut env = envs::make("frozen-lake", Some(0.1)).unwrap();
//! assert_eq!(env.reset(Some(0)).index(), Some(0));
//! assert!(env.step(4).is_err()); // 4 actions: 0..=3
//! ```

pub mod cartpole;
pub mod cliff;
pub mod frozen_lake;
pub mod puddle_world;
pub mod stormy_road;

use std::sync::Arc;

pub use cartpole::CartPole;
pub use cliff::Cliff;
pub use frozen_lake::FrozenLake;
pub use puddle_world::PuddleWorld;
pub use stormy_road::StormyRoad;

use crate::env::{Env, EnvError, Task};

/// What the registry knows about a task, for listings and validation.
#[derive(Clone, Copy, Debug)]
pub struct TaskInfo {
    /// Registry name.
    pub name: &'static str,
    /// One line on what it is.
    pub summary: &'static str,
    /// Name of its randomness parameter.
    pub param: &'static str,
    /// The parameter's default.
    pub default: f64,
    /// The paper's grid of parameter values.
    pub grid: &'static [f64],
    /// Allowed range, in words.
    pub range: &'static str,
    /// Where the definition comes from.
    pub source: &'static str,
    /// The Q-networks' default input code (`ddqn.features`): `Some((tilings, bins))` for
    /// a tile code of the state's box, `None` for the raw features.
    pub q_tiles: Option<(usize, usize)>,
}

/// Every task, in the paper's order.
pub const TASKS: &[TaskInfo] = &[
    TaskInfo {
        name: "stormy-road",
        summary: "1-D car on a road through a swamp, pushed by a storm",
        param: "r",
        default: 0.1,
        grid: &[0.05, 0.10, 0.15],
        range: "[0, 1/3]",
        source: "paper's description; every number ours",
        q_tiles: None,
    },
    TaskInfo {
        name: "frozen-lake",
        summary: "Gymnasium's 8x8 lake; holes send back to start",
        param: "r",
        default: 0.1,
        grid: &[0.05, 0.10, 0.15],
        range: "[0, 0.5]",
        source: "Gymnasium FrozenLake-v1 + paper's hole rule",
        q_tiles: None,
    },
    TaskInfo {
        name: "cartpole",
        summary: "Gymnasium CartPole-v1 with Gaussian force noise",
        param: "r",
        default: 0.1,
        grid: &[0.1, 0.2, 0.3],
        range: "[0, inf)",
        source: "Gymnasium CartPole-v1; noise scale ours",
        q_tiles: None,
    },
    TaskInfo {
        name: "puddle-world",
        summary: "Degris et al.'s 2-D puddle world with Gaussian move noise",
        param: "r",
        default: 0.01,
        grid: &[0.005, 0.01, 0.02],
        range: "[0, inf)",
        source: "Degris et al. 2012 / RLPark; noise ours",
        // Raw coordinates never find the goal (docs/design.md §5.41).
        q_tiles: Some((4, 10)),
    },
    TaskInfo {
        name: "cliff",
        summary: "Sutton & Barto's 4x12 cliff; slips move toward the cliff",
        param: "slip",
        default: 0.05,
        grid: &[0.05, 0.2],
        range: "[0, 1]",
        source: "Sutton & Barto 6.6; slip rule ours",
        q_tiles: None,
    },
];

/// The registry entry of `name`.
pub fn info(name: &str) -> Result<&'static TaskInfo, EnvError> {
    TASKS.iter().find(|t| t.name == name).ok_or_else(|| {
        let names: Vec<_> = TASKS.iter().map(|t| t.name).collect();
        EnvError::UnknownEnv { name: name.to_string(), known: names.join(", ") }
    })
}

/// Prefix of Atari games in the registry: `atari-freeway`, `atari-ms-pacman`, …, whose
/// parameter `r` is the sticky-action probability (default 0.2).
pub const ATARI_PREFIX: &str = "atari-";

/// The pure dynamics of task `name` with parameter `r` (its default when `None`).
pub fn make_task(name: &str, r: Option<f64>) -> Result<Arc<dyn Task>, EnvError> {
    if let Some(game) = name.strip_prefix(ATARI_PREFIX) {
        return atari_task(game, r);
    }
    let info = info(name)?;
    let r = r.unwrap_or(info.default);
    Ok(match name {
        "stormy-road" => Arc::new(StormyRoad::new(r)?),
        "frozen-lake" => Arc::new(FrozenLake::new(r)?),
        "cartpole" => Arc::new(CartPole::new(r)?),
        "puddle-world" => Arc::new(PuddleWorld::new(r)?),
        "cliff" => Arc::new(Cliff::new(r)?),
        _ => unreachable!("every registry name is matched above"),
    })
}

/// The name and default of task `name`'s parameter (`sticky`, 0.2 for an Atari game).
pub fn param(name: &str) -> Result<(&'static str, f64), EnvError> {
    if name.starts_with(ATARI_PREFIX) {
        return Ok(("sticky", 0.2));
    }
    let info = info(name)?;
    Ok((info.param, info.default))
}

#[cfg(feature = "atari")]
fn atari_task(game: &str, r: Option<f64>) -> Result<Arc<dyn Task>, EnvError> {
    use crate::atari::{AtariConfig, AtariGame};
    let cfg = AtariConfig {
        repeat_action_probability: r.unwrap_or(crate::atari::game::DEFAULT_STICKY),
        ..AtariConfig::default()
    };
    Ok(Arc::new(AtariGame::new(game, cfg).map_err(|e| EnvError::Emulator(e.to_string()))?))
}

#[cfg(not(feature = "atari"))]
fn atari_task(game: &str, _: Option<f64>) -> Result<Arc<dyn Task>, EnvError> {
    Err(EnvError::NotInBuild {
        name: format!("{ATARI_PREFIX}{game}"),
        feature: "Atari",
        fix: "use `bash scripts/atari.sh ARGS`",
    })
}

/// The Atari entry of `delayrl envs`: what the games are and whether this build has them.
pub fn atari_summary() -> String {
    format!(
        "{ATARI_PREFIX}GAME    Atari through ALE (feature `atari`{}): param sticky, default 0.2, [0, 1]; obs Image(4x84x84, U8); \
         minimal action set; γ 0.99; 27000 steps. The paper's games: freeway, ms-pacman, name-this-game, qbert, \
         road-runner, star-gunner, time-pilot.",
        if cfg!(feature = "atari") { ", built in" } else { ", not in this build: bash scripts/atari.sh envs" }
    )
}

/// A ready environment: the task with its time limit, as `gym.make` gives it.
pub fn make(name: &str, r: Option<f64>) -> Result<Box<dyn Env>, EnvError> {
    Ok(crate::env::wrap(make_task(name, r)?))
}

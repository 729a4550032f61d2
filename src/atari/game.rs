//! An Atari game as a [`Task`]: pure dynamics over emulator snapshots.
//!
//! A state is an [`Obs::Image`]: the 4 × 84 × 84 frame stack the agent sees, and a snapshot
//! of the emulator (plus the action applied on the last frame, which sticky actions repeat).
//! [`Task::transition`] restores the snapshot into an emulator from a pool, plays one agent
//! step and snapshots again, so the same function is the live environment (through
//! [`TaskEnv`](crate::env::TaskEnv) and the [`Delayed`](crate::env::Delayed) wrapper) and the
//! model SMBS samples from. Every step restores, even on the emulator that has just
//! produced the state: an emulator that continues differs from a restored one in state the
//! snapshot does not hold (measured: right after a reset, the RIOT timer of a continuing
//! emulator ran one count apart from restored ones, and their frames parted a step later).
//! Restoring every time makes a step a function of the snapshot alone, whichever emulator
//! of the pool runs it; it costs one deserialisation per step.
//!
//! One agent step is `frameskip` emulator frames. On each frame, with probability
//! `repeat_action_probability` the previous frame's action is repeated instead of the chosen
//! one (Machado et al. 2018's sticky actions), drawn from the caller's generator. The
//! observation is the maximum of the last two frames, resized to 84 × 84. The reward is the
//! sum over the frames, unclipped (clipping is the learner's business).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::ale::{ACTION_NAMES, Emulator};
use super::preprocess::{FRAME, FRAME_LEN, Resizer, STACK, max_pool_gray, push_frame_with, repeat_frame};
use crate::env::{EnvError, Frames, Obs, Outcome, Space, Task};
use crate::error::{Error, Result, config_err};
use crate::rng::Rng;

/// The paper's seven games, by our name (ALE's ROM file without `.bin`, with dashes).
pub const PAPER_GAMES: [&str; 7] =
    ["freeway", "ms-pacman", "name-this-game", "qbert", "road-runner", "star-gunner", "time-pilot"];

/// Settings of the Atari environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtariConfig {
    /// Probability that a frame repeats the previous frame's action (the paper: 0.2).
    pub repeat_action_probability: f64,
    /// Emulator frames per agent step.
    pub frameskip: usize,
    /// At reset, up to this many no-op steps (uniform in `0..=noop_max`) vary the start.
    pub noop_max: usize,
    /// Agent steps per episode before truncation (27,000 = 108,000 frames, 30 minutes of play).
    pub max_episode_steps: usize,
}

/// The paper's sticky-action probability.
pub const DEFAULT_STICKY: f64 = 0.2;

impl Default for AtariConfig {
    fn default() -> Self {
        Self { repeat_action_probability: DEFAULT_STICKY, frameskip: 4, noop_max: 30, max_episode_steps: 27_000 }
    }
}

impl AtariConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.repeat_action_probability) {
            return Err(config_err("atari.repeat_action_probability", "must be in [0, 1]"));
        }
        if !(2..=16).contains(&self.frameskip) {
            return Err(config_err("atari.frameskip", "must be in 2..=16 (the max-pool takes the last two frames)"));
        }
        if self.max_episode_steps == 0 {
            return Err(config_err("atari.max_episode_steps", "must be >= 1"));
        }
        Ok(())
    }
}

/// Where the ROMs are: `$DELAYRL_ALE_ROMS`, else where `scripts/setup-ale.sh` put them when
/// this binary was built.
pub fn rom_dir() -> PathBuf {
    std::env::var_os("DELAYRL_ALE_ROMS").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("DELAYRL_ALE_ROMS")))
}

/// The ROM file of `game` (`ms-pacman` → `ms_pacman.bin`), which must exist.
pub fn rom_path(game: &str) -> Result<PathBuf> {
    let dir = rom_dir();
    let file = dir.join(format!("{}.bin", game.replace('-', "_")));
    if file.is_file() {
        return Ok(file);
    }
    let hint = if dir.is_dir() {
        format!("no such ROM in {}; the paper's games are {}", dir.display(), PAPER_GAMES.join(", "))
    } else {
        format!("{} does not exist: run `bash scripts/setup-ale.sh`", dir.display())
    };
    Err(config_err("env", format!("unknown Atari game {game:?}: {hint}")))
}

/// A game's task name and action names.
type Names = (&'static str, &'static [&'static str]);

/// Names leaked once per game, since [`Task`] hands out `&'static` names.
fn static_names(game: &str, actions: &[i32]) -> Names {
    static CACHE: OnceLock<Mutex<HashMap<String, Names>>> = OnceLock::new();
    let mut cache = CACHE.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    *cache.entry(game.to_string()).or_insert_with(|| {
        let name: &'static str = Box::leak(format!("atari-{game}").into_boxed_str());
        let names: Vec<&'static str> = actions.iter().map(|&a| ACTION_NAMES[a as usize]).collect();
        (name, Box::leak(names.into_boxed_slice()))
    })
}

/// What one agent step did, frame by frame (for diagnostics and tests).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepTrace {
    /// Index (into the minimal action set) of the action applied on each emulator frame.
    pub executed: Vec<usize>,
    /// The previous frame's action before the step's first frame.
    pub previous: usize,
}

/// An Atari game's dynamics.
pub struct AtariGame {
    game: String,
    name: &'static str,
    rom: PathBuf,
    cfg: AtariConfig,
    actions: Vec<i32>,
    action_names: &'static [&'static str],
    noop: usize,
    screen: (usize, usize),
    resizer: Resizer,
    pool: Mutex<Vec<Emulator>>,
}

impl std::fmt::Debug for AtariGame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AtariGame").field("game", &self.game).field("cfg", &self.cfg).finish()
    }
}

/// A pooled emulator, returned to the pool on drop.
struct Lease<'a> {
    game: &'a AtariGame,
    emu: Option<Emulator>,
}

impl Lease<'_> {
    fn emu(&mut self) -> &mut Emulator {
        self.emu.as_mut().expect("a lease holds its emulator until dropped")
    }
}

impl Drop for Lease<'_> {
    fn drop(&mut self) {
        if let Some(emu) = self.emu.take() {
            self.game.pool.lock().unwrap_or_else(|e| e.into_inner()).push(emu);
        }
    }
}

impl AtariGame {
    /// Loads `game` (see [`PAPER_GAMES`]; any ROM the set-up installed works) with `cfg`.
    pub fn new(game: &str, cfg: AtariConfig) -> Result<Self> {
        cfg.validate()?;
        let rom = rom_path(game)?;
        let emu = Emulator::load(&rom)?;
        let actions = emu.minimal_actions();
        if actions.is_empty() {
            return Err(Error::Emulator(format!("{}: ALE reports no actions", rom.display())));
        }
        let (name, action_names) = static_names(game, &actions);
        let noop = actions.iter().position(|&a| a == 0).unwrap_or(0);
        let screen = emu.screen_size();
        let resizer = Resizer::new(screen.0, screen.1);
        let pool = Mutex::new(vec![emu]);
        Ok(Self { game: game.to_string(), name, rom, cfg, actions, action_names, noop, screen, resizer, pool })
    }
    /// The game's name, as given.
    pub fn game(&self) -> &str {
        &self.game
    }
    /// Its settings.
    pub fn config(&self) -> &AtariConfig {
        &self.cfg
    }
    /// The ROM file.
    pub fn rom(&self) -> &Path {
        &self.rom
    }
    /// The ALE action ids of the minimal action set, in our index order.
    pub fn ale_actions(&self) -> &[i32] {
        &self.actions
    }
    /// Loads emulators until the pool holds `n`, so parallel rollouts need not wait on a
    /// ROM load.
    pub fn warm_pool(&self, n: usize) -> Result<()> {
        let have = self.pool.lock().unwrap_or_else(|e| e.into_inner()).len();
        let mut fresh = Vec::new();
        for _ in have..n {
            fresh.push(Emulator::load(&self.rom)?);
        }
        self.pool.lock().unwrap_or_else(|e| e.into_inner()).extend(fresh);
        Ok(())
    }

    /// An emulator from the pool, or a new one.
    fn lease(&self) -> Result<Lease<'_>> {
        let found = self.pool.lock().unwrap_or_else(|e| e.into_inner()).pop();
        let emu = match found {
            Some(e) => e,
            None => Emulator::load(&self.rom)?,
        };
        Ok(Lease { game: self, emu: Some(emu) })
    }

    fn frames_of(&self, state: &Obs) -> std::result::Result<Arc<Frames>, EnvError> {
        match state {
            Obs::Image(f) if f.shape == [STACK, FRAME, FRAME] && f.snapshot.len() > 1 => Ok(f.clone()),
            _ => Err(self.out_of_space(state, &self.observation_space())),
        }
    }

    /// Snapshots the emulator into a new state with `pixels`, remembering `previous`.
    fn snapshot(&self, emu: &mut Emulator, pixels: Vec<u8>, previous: usize) -> Obs {
        let mut snapshot = Vec::with_capacity(4096);
        emu.clone_into(&mut snapshot);
        snapshot.push(previous as u8);
        Obs::Image(Arc::new(Frames { shape: [STACK, FRAME, FRAME], pixels, snapshot }))
    }

    /// The preprocessed current screen.
    fn observe(&self, emu: &Emulator) -> Vec<u8> {
        let (h, w) = self.screen;
        let mut screen = vec![0u8; h * w];
        emu.screen_gray(&mut screen);
        let mut frame = vec![0u8; FRAME_LEN];
        self.resizer.resize(&screen, &mut frame);
        frame
    }

    /// One agent step from `state`. `sticky` draws the sticky actions; `None` turns them off
    /// (the most likely outcome, since the probability is below 1/2). `trace`, when given,
    /// records the action applied on each frame.
    pub fn advance(
        &self,
        state: &Obs,
        action: usize,
        sticky: Option<&mut Rng>,
        trace: Option<&mut StepTrace>,
    ) -> std::result::Result<Outcome, EnvError> {
        self.check_action(action)?;
        let frames = self.frames_of(state)?;
        let (emu_state, previous) = frames.snapshot.split_at(frames.snapshot.len() - 1);
        let previous = (previous[0] as usize).min(self.actions.len() - 1);
        let mut lease = self.lease().map_err(|e| EnvError::Emulator(e.to_string()))?;
        let emu = lease.emu();
        emu.restore(emu_state).map_err(|e| EnvError::Emulator(e.to_string()))?;
        let mut trace = trace;
        if let Some(t) = trace.as_deref_mut() {
            t.executed.clear();
            t.previous = previous;
        }
        SCRATCH.with_borrow_mut(|scratch| {
            let pixels = &frames.pixels;
            self.frames_and_pool(emu, action, previous, sticky, trace, pixels, scratch)
        })
    }

    /// The frame-skip loop of [`AtariGame::advance`] from the restored emulator, then the
    /// max-pool, resize, stack and snapshot, through the thread's `scratch` buffers.
    #[allow(clippy::too_many_arguments)]
    fn frames_and_pool(
        &self,
        emu: &mut Emulator,
        action: usize,
        mut previous: usize,
        mut sticky: Option<&mut Rng>,
        mut trace: Option<&mut StepTrace>,
        stack: &[u8],
        scratch: &mut Scratch,
    ) -> std::result::Result<Outcome, EnvError> {
        let (h, w) = self.screen;
        let Scratch { shots, pooled, resize } = scratch;
        for shot in shots.iter_mut().chain([&mut *pooled]) {
            shot.resize(h * w, 0);
        }
        // The screens grabbed so far this step (the last two frames, or the one the game
        // ended on), newest in `shots[1]`.
        let mut grabbed = 0;
        let mut reward = 0.0;
        let n = self.cfg.frameskip;
        let p = self.cfg.repeat_action_probability;
        for k in 0..n {
            let repeat = match sticky.as_deref_mut() {
                Some(rng) => rng.random::<f64>() < p,
                None => false,
            };
            if !repeat {
                previous = action;
            }
            if let Some(t) = trace.as_deref_mut() {
                t.executed.push(previous);
            }
            reward += emu.act(self.actions[previous]) as f64;
            let over = emu.game_over();
            if k + 2 >= n || over {
                shots.swap(0, 1);
                emu.screen_raw(&mut shots[1]);
                grabbed += 1;
            }
            if over {
                break;
            }
        }
        let terminated = emu.game_over();
        // The last frame is always grabbed (a frame skip is at least 2: `validate`), so
        // `shots[1]` is this step's screen, never a stale one from the thread's last step.
        debug_assert!(grabbed > 0, "no screen grabbed in a step");
        let older = (grabbed >= 2).then_some(&shots[0][..]);
        max_pool_gray(emu.gray_table(), &shots[1], older, pooled);
        let pixels = push_frame_with(stack, |newest| self.resizer.resize_with(pooled, newest, resize));
        let next = self.snapshot(emu, pixels, previous);
        Ok(Outcome { next, reward, terminated })
    }
}

/// One thread's buffers for [`AtariGame::advance`], reused from step to step: allocating
/// and zeroing them at every step was about 2% of it.
#[derive(Default)]
struct Scratch {
    /// The last two grabbed screens, as palette indices.
    shots: [Vec<u8>; 2],
    /// Their grayscale max-pool.
    pooled: Vec<u8>,
    /// The resize's column pass.
    resize: Vec<f32>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

impl Task for AtariGame {
    fn name(&self) -> &'static str {
        self.name
    }
    fn observation_space(&self) -> Space {
        Space::Image { shape: [STACK, FRAME, FRAME] }
    }
    fn num_actions(&self) -> usize {
        self.actions.len()
    }
    fn action_names(&self) -> &'static [&'static str] {
        self.action_names
    }
    fn initial_state(&self, rng: &mut Rng) -> Obs {
        let noops = rng.random_range(0..=self.cfg.noop_max);
        let mut lease = match self.lease() {
            Ok(l) => l,
            // The ROM loaded when the game was made; a later load of the same file failing
            // means the machine is out of memory, which no caller can handle.
            Err(e) => panic!("{e}"),
        };
        let emu = lease.emu();
        emu.reset();
        for _ in 0..noops * self.cfg.frameskip {
            emu.act(self.actions[self.noop]);
            if emu.game_over() {
                emu.reset();
            }
        }
        let frame = self.observe(emu);
        self.snapshot(emu, repeat_frame(&frame), self.noop)
    }
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> std::result::Result<Outcome, EnvError> {
        self.advance(state, action, Some(rng), None)
    }
    fn most_likely(&self, state: &Obs, action: usize) -> std::result::Result<Outcome, EnvError> {
        self.advance(state, action, None, None)
    }
    fn max_episode_steps(&self) -> usize {
        self.cfg.max_episode_steps
    }
    fn gamma(&self) -> f64 {
        0.99
    }
}

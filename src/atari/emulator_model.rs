//! The emulator as SMBS's model (docs/design.md §3, after Derman et al.'s Atari code).
//!
//! A path is an emulator snapshot; one model step restores it and plays one agent step with
//! sticky actions drawn from the path's own generator, so the M paths from one snapshot
//! are M different futures. The most likely step, which Delayed-Q propagates, is the same
//! step with sticky actions off: with a repeat probability below 1/2 the chosen action is
//! the most likely one on every frame.
//!
//! [`EmulatorModel::sample_batch`] spreads the paths over `workers` persistent threads
//! ([`crate::par::Workers`]). Each path gets
//! a generator seeded from the caller's, in path order, so the futures do not depend on the
//! number of workers. Every step restores its path's snapshot into whichever emulator of
//! the game's pool is free, so no path depends on which emulator ran it (tested).

use std::sync::Arc;

use super::AtariGame;
use crate::env::Task;
use crate::error::{Result, mismatch};
use crate::model::{Model, ModelStep, PathStates, Paths};
use crate::rng::{Rng, RngExt, SeedableRng};

/// The emulator of one game, as a [`Model`].
#[derive(Clone)]
pub struct EmulatorModel {
    game: Arc<AtariGame>,
    workers: crate::par::Workers,
}

impl EmulatorModel {
    /// The model of `game`, rolling paths out on `workers` threads (at least 1).
    pub fn new(game: Arc<AtariGame>, workers: usize) -> Self {
        Self { game, workers: crate::par::Workers::new(workers) }
    }
    /// Loads emulators so that `paths` rollouts have one each.
    pub fn warm(&self, paths: usize) -> Result<()> {
        self.game.warm_pool(paths + 1)
    }
}

impl Model for EmulatorModel {
    fn sample(&self, state: &crate::env::Obs, action: usize, rng: &mut Rng) -> Result<ModelStep> {
        let o = self.game.transition(state, action, rng)?;
        Ok(ModelStep { next: o.next, terminated: o.terminated })
    }
    fn most_likely(&self, state: &crate::env::Obs, action: usize) -> Result<ModelStep> {
        let o = self.game.most_likely(state, action)?;
        Ok(ModelStep { next: o.next, terminated: o.terminated })
    }
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> Result<()> {
        let PathStates::Images(states) = &mut paths.states else {
            return Err(mismatch("the emulator model steps Atari states only"));
        };
        let seeds: Vec<u64> = (0..states.len()).map(|_| rng.random()).collect();
        // One job per live path: its index, then its step once taken.
        let mut jobs: Vec<(usize, Option<ModelStep>)> =
            (0..states.len()).filter(|&i| !paths.terminated[i]).map(|i| (i, None)).collect();
        let (game, states_ref) = (&self.game, &*states);
        self.workers.for_each(&mut jobs, |_, (i, step)| {
            let mut r = Rng::seed_from_u64(seeds[*i]);
            let o = game.transition(&crate::env::Obs::Image(states_ref[*i].clone()), actions[*i], &mut r)?;
            *step = Some(ModelStep { next: o.next, terminated: o.terminated });
            Ok::<(), crate::error::Error>(())
        })?;
        for (i, step) in jobs {
            let step = step.expect("every job ran");
            if let crate::env::Obs::Image(f) = step.next {
                states[i] = f;
            }
            paths.terminated[i] = step.terminated;
        }
        Ok(())
    }
}

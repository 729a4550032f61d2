//! Time-limit truncation, as Gymnasium's `TimeLimit` wrapper.

use std::sync::Arc;

use super::{Env, EnvError, Obs, Space, Step, Task};

/// Truncates episodes after `max_steps` steps.
///
/// As in Gymnasium, the step that reaches the limit reports `truncated = true` even if it
/// also terminates; a learner should bootstrap through truncation but not termination.
pub struct TimeLimit<E> {
    env: E,
    max_steps: usize,
    elapsed: usize,
    live: bool,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `env` with a limit of `max_steps` steps per episode.
    pub fn new(env: E, max_steps: usize) -> Self {
        Self { env, max_steps, elapsed: 0, live: false }
    }
    /// Steps taken in the current episode.
    pub fn elapsed(&self) -> usize {
        self.elapsed
    }
    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.env
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn observation_space(&self) -> Space {
        self.env.observation_space()
    }
    fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    fn reset(&mut self, seed: Option<u64>) -> Obs {
        self.elapsed = 0;
        self.live = true;
        self.env.reset(seed)
    }
    fn step_into(&mut self, action: usize, out: &mut Step) -> Result<(), EnvError> {
        if !self.live {
            return Err(EnvError::NeedsReset);
        }
        self.env.step_into(action, out)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_steps {
            out.truncated = true;
        }
        self.live = !(out.terminated || out.truncated);
        Ok(())
    }
    fn obs(&self) -> &Obs {
        self.env.obs()
    }
    fn render(&self) -> Option<String> {
        self.env.render()
    }
    fn task(&self) -> &Arc<dyn Task> {
        self.env.task()
    }
}

//! `N` delayed environments stepped together, spread over threads: Gymnasium's vector
//! environment, for any task (Atari included).
//!
//! Each sub-environment is its own [`Delayed`] with its own seed (`seed + i`, as Gymnasium
//! seeds a vector env), and a thread only ever steps whole sub-environments, each from its
//! own state and generators, so the results do not depend on the thread count. Episodes
//! restart in Gymnasium's `NEXT_STEP` autoreset mode: the step after an episode ends
//! resets that sub-environment, ignores its action, and reports reward 0, no flags and no
//! transitions ([`SubStep::autoreset`] says which steps these were).
//!
//! ```
//! use delayrl::env::{DelayConfig, Delayed, DelayedVectorEnv};
//! let envs = (0..4)
//!     .map(|_| Delayed::new(delayrl::envs::make("cartpole", None)?, DelayConfig::constant(3)))
//!     .collect::<Result<Vec<_>, _>>()
//!     .unwrap();
//! let mut vec = DelayedVectorEnv::new(envs, 2).unwrap(); // 4 sub-environments, 2 threads
//! vec.reset(Some(7)); // sub-environment i seeded with 7 + i
//! vec.step(&[0, 1, 0, 1]).unwrap();
//! assert_eq!(vec.get(2).step.state.pending_actions.len(), 3);
//! ```

use super::{Delayed, DelayedStep, Env};
use crate::error::{Result, config_err};

/// One sub-environment and what its last step returned.
struct Sub<E: Env> {
    env: Delayed<E>,
    out: DelayedStep,
    /// The episode ended on the last step: the next one resets.
    ended: bool,
    /// The last step was an autoreset.
    autoreset: bool,
}

impl<E: Env> Sub<E> {
    /// Starts a new episode (seeded when `seed` is given): the step it returns holds the
    /// first augmented state, reward 0, no flags and no transitions.
    fn restart(&mut self, seed: Option<u64>, autoreset: bool) {
        self.out.state = self.env.reset(seed);
        self.out.transitions.clear();
        (self.out.reward, self.out.terminated, self.out.truncated) = (0.0, false, false);
        (self.ended, self.autoreset) = (false, autoreset);
    }
}

/// What sub-environment `i`'s last reset or step returned.
#[derive(Clone, Copy, Debug)]
pub struct SubStep<'a> {
    /// The step (after a reset: the first augmented state, reward 0, no flags).
    pub step: &'a DelayedStep,
    /// This step reset the sub-environment after its episode ended, ignoring the action:
    /// it is no transition of the episode.
    pub autoreset: bool,
}

/// `N` delayed environments with one action space, stepped together on up to `threads`
/// threads.
pub struct DelayedVectorEnv<E: Env> {
    subs: Vec<Sub<E>>,
    workers: crate::par::Workers,
}

impl<E: Env> DelayedVectorEnv<E> {
    /// A vector of `envs`, stepped on up to `threads` threads. They must agree on the number
    /// of actions and the delay.
    pub fn new(envs: Vec<Delayed<E>>, threads: usize) -> Result<Self> {
        if envs.is_empty() {
            return Err(config_err("num_envs", "must be >= 1"));
        }
        if threads == 0 {
            return Err(config_err("threads", "must be >= 1"));
        }
        let (n, d) = (envs[0].num_actions(), envs[0].delay());
        if let Some(i) = envs.iter().position(|e| (e.num_actions(), e.delay()) != (n, d)) {
            return Err(config_err(
                "envs",
                format!(
                    "sub-environment {i} has {} actions and delay {}, sub-environment 0 {n} and {d}: a vector's must agree",
                    envs[i].num_actions(),
                    envs[i].delay()
                ),
            ));
        }
        let subs = envs
            .into_iter()
            .map(|env| Sub { env, out: DelayedStep::default(), ended: false, autoreset: false })
            .collect();
        Ok(Self { subs, workers: crate::par::Workers::new(threads) })
    }
    /// Number of sub-environments.
    pub fn len(&self) -> usize {
        self.subs.len()
    }
    /// Whether there are none (never: [`DelayedVectorEnv::new`] refuses an empty vector).
    pub fn is_empty(&self) -> bool {
        self.subs.is_empty()
    }
    /// Number of actions of each sub-environment.
    pub fn num_actions(&self) -> usize {
        self.subs[0].env.num_actions()
    }
    /// The delay of each sub-environment.
    pub fn delay(&self) -> usize {
        self.subs[0].env.delay()
    }
    /// Sub-environment `i` itself.
    pub fn env(&self, i: usize) -> &Delayed<E> {
        &self.subs[i].env
    }
    /// What sub-environment `i`'s last reset or step returned.
    pub fn get(&self, i: usize) -> SubStep<'_> {
        let sub = &self.subs[i];
        SubStep { step: &sub.out, autoreset: sub.autoreset }
    }
    /// Every sub-environment's last step, in order.
    pub fn steps(&self) -> impl Iterator<Item = SubStep<'_>> {
        (0..self.subs.len()).map(|i| self.get(i))
    }

    /// Runs `f` on every sub-environment, a contiguous slice of them per worker thread; the
    /// first error in sub-environment order is returned.
    fn each(&mut self, f: impl Fn(usize, &mut Sub<E>) -> Result<()> + Sync) -> Result<()> {
        self.workers.for_each(&mut self.subs, f)
    }

    /// Resets every sub-environment, sub-environment `i` with `seed + i` when a seed is
    /// given (else each continues its own generators).
    pub fn reset(&mut self, seed: Option<u64>) {
        // Resets cannot fail.
        let _ = self.each(|i, sub| {
            sub.restart(seed.map(|s| s.wrapping_add(i as u64)), false);
            Ok(())
        });
    }

    /// Steps sub-environment `i` with `actions[i]`, or autoresets it if its episode ended
    /// on the last step. An action out of range is refused before any sub-environment
    /// moves.
    pub fn step(&mut self, actions: &[usize]) -> Result<()> {
        if actions.len() != self.subs.len() {
            return Err(config_err(
                "actions",
                format!("{} given for {} sub-environments", actions.len(), self.subs.len()),
            ));
        }
        let n = self.num_actions();
        if let Some((i, &a)) = actions.iter().enumerate().find(|&(_, &a)| a >= n) {
            return Err(config_err(&format!("actions[{i}]"), format!("{a} is out of range: the task has {n} actions")));
        }
        self.each(|i, sub| {
            if sub.ended {
                sub.restart(None, true);
                return Ok(());
            }
            sub.env.step_into(actions[i], &mut sub.out)?;
            sub.ended = sub.out.terminated || sub.out.truncated;
            sub.autoreset = false;
            Ok(())
        })
    }
}

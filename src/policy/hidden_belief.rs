//! The exact belief under a random delay with hidden timestamps (issue 15;
//! docs/design.md §1.4): a filter over the age of the held observation.
//!
//! With hidden timestamps the policy sees, each step, the held state `y_t` and the window of
//! its last `W = max D + E` sent actions, but not how many of them are pending. The number
//! pending, `L_t`, is a hidden Markov chain: with `L` pending before a step and the new
//! action appended, `m` packets arrive with the law of [`ArrivalLaw::arrival_distribution`]
//! and `L' = L + 1 − m`. Its emission is the held state: `y_{t+1}` is `y_t` carried through
//! the first `m` of those `L + 1` actions (`y_t` itself when `m = 0`). So the forward filter
//! `P(L_t | y_1..y_t, actions)` is exact on a tabular task, and the belief over the state the
//! next action meets is the mixture over `L` of the exact belief along the last `L` actions.
//!
//! The filter starts from the certainty of reset (`L = W`: every fill action pending) and is
//! stepped with each following information state of the episode, in order.

use super::ExactBelief;
use super::random_amdp::ArrivalLaw;
use crate::env::{AugmentedState, DelayConfig, TransitionTable};
use crate::error::{Result, mismatch};

/// The age filter and the mixed belief. See the module docs.
#[derive(Clone, Debug)]
pub struct HiddenBelief {
    exact: ExactBelief,
    law: ArrivalLaw,
    /// `W`, the window's length.
    window: usize,
    /// `P(L_t = L)` for `L = 0..=W`.
    ages: Vec<f64>,
    held: usize,
    last_window: Vec<usize>,
}

impl HiddenBelief {
    /// A filter for `table` under `delays` (an i.i.d. observation delay and a constant
    /// action delay), with the exact belief's risk aversion `alpha`.
    pub fn new(table: TransitionTable, delays: &DelayConfig, alpha: f64) -> Result<Self> {
        let law = ArrivalLaw::new(delays)?;
        let window = law.longest();
        Ok(Self { exact: ExactBelief::new(table, alpha), law, window, ages: vec![], held: 0, last_window: vec![] })
    }

    fn read(&self, info: &AugmentedState) -> Result<usize> {
        if info.pending_actions.len() != self.window {
            return Err(mismatch(format!(
                "a hidden-timestamp window of {} actions, not {}",
                self.window,
                info.pending_actions.len()
            )));
        }
        let n = self.exact_states();
        info.state
            .index()
            .filter(|&s| s < n)
            .ok_or_else(|| mismatch(format!("state {} is not in the table", info.state)))
    }
    fn exact_states(&self) -> usize {
        self.exact.table().n_states()
    }

    /// Starts an episode from its first information state: every action is pending.
    pub fn reset(&mut self, info: &AugmentedState) -> Result<()> {
        self.held = self.read(info)?;
        self.ages = vec![0.0; self.window + 1];
        self.ages[self.window] = 1.0;
        self.last_window = info.pending_actions.clone();
        Ok(())
    }

    /// Takes the next information state of the episode (after one agent step).
    pub fn update(&mut self, info: &AugmentedState) -> Result<()> {
        let y = self.read(info)?;
        if self.ages.is_empty() {
            return Err(mismatch("the hidden-timestamp filter was not reset at the episode's start"));
        }
        let sent = *info.pending_actions.last().expect("the window is not empty");
        let mut next = vec![0.0; self.window + 1];
        for (len, &p) in self.ages.iter().enumerate().filter(|(_, p)| **p > 0.0) {
            // The actions pending before this step's arrivals: the last `len` of the old
            // window, then the one just sent.
            let mut pending = self.last_window[self.window - len..].to_vec();
            pending.push(sent);
            let (mut here, mut ended) = (vec![0.0; self.exact_states()], 0.0);
            here[self.held] = 1.0;
            for (m, q) in self.law.arrival_distribution(len).into_iter().enumerate() {
                if m > 0 {
                    // Ended paths cannot be the held state of a live episode.
                    here = self.exact.step_distribution(&here, pending[m - 1], &mut ended);
                }
                let likelihood = if m == 0 { if y == self.held { 1.0 } else { 0.0 } } else { here[y] };
                if q > 0.0 && likelihood > 0.0 {
                    next[len + 1 - m] += p * q * likelihood;
                }
            }
        }
        let total: f64 = next.iter().sum();
        if total <= 0.0 {
            return Err(mismatch(format!(
                "held state {y} is impossible under the delay and the table from {}: was the filter reset with this episode?",
                self.held
            )));
        }
        next.iter_mut().for_each(|x| *x /= total);
        (self.ages, self.held, self.last_window) = (next, y, info.pending_actions.clone());
        Ok(())
    }

    /// `P(L_t = L)`: the posterior of the number of pending actions.
    pub fn ages(&self) -> &[f64] {
        &self.ages
    }

    /// The belief over the state the next action meets: the mixture over `L` of the exact
    /// belief along the last `L` actions of the window. `(P(s), P(ended))`.
    pub fn belief(&self) -> Result<(Vec<f64>, f64)> {
        let mut probs = vec![0.0; self.exact_states()];
        let mut ended = 0.0;
        for (len, &w) in self.ages.iter().enumerate().filter(|(_, w)| **w > 0.0) {
            let info = AugmentedState::new(
                crate::env::Obs::Discrete(self.held),
                self.last_window[self.window - len..].to_vec(),
            );
            let b = self.exact.belief(&info)?;
            probs.iter_mut().zip(&b.probs).for_each(|(acc, p)| *acc += w * p);
            ended += w * b.ended;
        }
        Ok((probs, ended))
    }
}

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
//!
//! [`HiddenBeliefPolicy`] is `--method exact-belief` under hidden timestamps: it steps the
//! filter with every information state of the episode (the ones it acts on, and the
//! exploration steps it is shown through [`DelayedPolicy::track`]), reading the episode's
//! start from [`AugmentedState::episode_step`], and maximises the exact mean minus α·std of
//! `q*` under the mixed belief.

use super::exact::Belief;
use super::random_amdp::ArrivalLaw;
use super::{DelayedPolicy, ExactBelief, Learned, Method, Scratch};
use crate::env::{AugmentedState, DelayConfig, TransitionTable};
use crate::error::{Result, config_err, mismatch};
use crate::rng::Rng;
use crate::stats::argmax;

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

    /// Replaces the table it propagates with (a learned one changes as training goes on);
    /// the posterior so far is kept, and later steps use the new table.
    pub fn set_table(&mut self, table: TransitionTable) {
        self.exact = ExactBelief::new(table, self.exact.alpha());
    }

    /// Takes the next information state of the episode (after one agent step). Returns
    /// whether the held state was possible under the table. When it was not (a learned
    /// table that has not yet seen the transition), the evidence is dropped for this step:
    /// the ages move by the arrival law alone, so the filter stays a distribution.
    pub fn update(&mut self, info: &AugmentedState) -> Result<bool> {
        let y = self.read(info)?;
        if self.ages.is_empty() {
            return Err(mismatch("the hidden-timestamp filter was not reset at the episode's start"));
        }
        let sent = *info.pending_actions.last().expect("the window is not empty");
        // The posterior, and the prediction without this step's evidence.
        let (mut next, mut prior) = (vec![0.0; self.window + 1], vec![0.0; self.window + 1]);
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
                if q > 0.0 {
                    next[len + 1 - m] += p * q * likelihood;
                    prior[len + 1 - m] += p * q;
                }
            }
        }
        let total: f64 = next.iter().sum();
        let possible = total > 0.0;
        let (next, total) = if possible { (next, total) } else { (prior, 1.0) };
        let next = next.into_iter().map(|x| x / total).collect();
        (self.ages, self.held, self.last_window) = (next, y, info.pending_actions.clone());
        Ok(possible)
    }

    /// `P(L_t = L)`: the posterior of the number of pending actions.
    pub fn ages(&self) -> &[f64] {
        &self.ages
    }

    /// The belief over the state the next action meets: the mixture over `L` of the exact
    /// belief along the last `L` actions of the window.
    pub fn belief(&self) -> Result<Belief> {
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
        Ok(Belief { probs, ended })
    }

    /// `(mean, std, mean − α·std)` of `q*` under [`HiddenBelief::belief`], per action.
    pub fn scores(&self, q: &dyn super::QFunction, scratch: &mut Scratch) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        self.exact.scores_of(&self.belief()?, q, scratch)
    }
}

/// The exact belief under hidden timestamps as a [`DelayedPolicy`]. See the module docs.
pub struct HiddenBeliefPolicy {
    alpha: f64,
    delays: DelayConfig,
    /// Built from the lent model's table on [`DelayedPolicy::refresh`].
    filter: Option<HiddenBelief>,
    /// The episode step the filter last took.
    seen: Option<usize>,
    scratch: Scratch,
}

impl HiddenBeliefPolicy {
    /// The policy under `delays` (an i.i.d. observation delay and a constant action delay:
    /// others are refused), weighting the std by `alpha`; it acts once refreshed.
    pub fn new(alpha: f64, delays: &DelayConfig) -> Result<Self> {
        ArrivalLaw::new(delays)?;
        Ok(Self { alpha, delays: delays.clone(), filter: None, seen: None, scratch: Scratch::default() })
    }

    /// Steps the filter with `info`: a reset at episode step 0, an update at the step after
    /// the last one taken, nothing when the step was already taken.
    fn take(&mut self, info: &AugmentedState) -> Result<&HiddenBelief> {
        let filter = self
            .filter
            .as_mut()
            .ok_or_else(|| config_err("model", "the exact belief needs a model with a transition table"))?;
        let t = info.episode_step.ok_or_else(|| {
            mismatch(
                "the hidden-timestamp exact belief filters over the episode, so it needs each information state's episode step (AugmentedState::episode_step, which Delayed sets)",
            )
        })?;
        match self.seen {
            _ if t == 0 => filter.reset(info)?,
            Some(last) if t == last + 1 => {
                filter.update(info)?;
            }
            Some(last) if t == last => {}
            seen => {
                let had = seen.map_or("no step of the episode".into(), |s| format!("episode step {s}"));
                return Err(mismatch(format!(
                    "the hidden-timestamp exact belief took {had} and was then given step {t}: give it every information state of the episode in order (DelayedPolicy::track for those it does not act on)"
                )));
            }
        }
        self.seen = Some(t);
        Ok(filter)
    }
}

impl DelayedPolicy for HiddenBeliefPolicy {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        let q = learned.q(Method::ExactBelief)?;
        let mut scratch = std::mem::take(&mut self.scratch);
        let scores = self.take(info).and_then(|filter| filter.scores(q, &mut scratch));
        self.scratch = scratch;
        Ok(argmax(&scores?.2))
    }
    fn track(&mut self, info: &AugmentedState) -> Result<()> {
        self.take(info).map(|_| ())
    }
    fn refresh(&mut self, learned: Learned<'_>) -> Result<()> {
        match (learned.model.and_then(|m| m.table()), &mut self.filter) {
            (Some(table), Some(filter)) => filter.set_table(table),
            (Some(table), None) => self.filter = Some(HiddenBelief::new(table, &self.delays, self.alpha)?),
            (None, _) => self.filter = None,
        }
        Ok(())
    }
    fn suspend_episode(&mut self) -> Option<Box<dyn std::any::Any + Send>> {
        Some(Box::new((self.filter.clone(), self.seen.take())))
    }
    fn resume_episode(&mut self, saved: Box<dyn std::any::Any + Send>) {
        if let Ok(saved) = saved.downcast::<(Option<HiddenBelief>, Option<usize>)>() {
            (self.filter, self.seen) = *saved;
        }
    }
}

//! Exact references for tabular tasks, computed from a transition table (the true one or
//! a learned estimate):
//!
//! - [`value_iteration`]: the undelayed optimum `q*`.
//! - [`ExactBelief`]: propagate the distribution of `s_t` given `I_t` through the
//!   transition matrices, then maximise the exact mean minus α·std of `q*(s_t, a)` — the
//!   limit of SMBS as `M → ∞` (Agarwal & Aggarwal 2021 for α = 0).
//! - [`solve_amdp`]: value iteration over the augmented states `(s, a_1, …, a_d)`, the
//!   exact optimum any delayed policy can reach (Katsikopoulos & Engelbrecht 2003).

use super::{DelayedPolicy, Learned, Method, QFunction, Scratch};
use crate::env::{AugmentedState, TransitionTable};
use crate::error::{Result, config_err, mismatch};
use crate::model::PathStates;
use crate::rng::Rng;
use crate::stats::argmax;

/// A tabular Q-function `q[s · A + a]`.
#[derive(Clone, Debug, PartialEq)]
pub struct TableQ {
    /// Number of actions.
    pub n_actions: usize,
    /// Values, row-major by state.
    pub q: Vec<f64>,
}

impl TableQ {
    /// `q(s, ·)`.
    pub fn row(&self, s: usize) -> &[f64] {
        &self.q[s * self.n_actions..(s + 1) * self.n_actions]
    }
}

impl QFunction for TableQ {
    fn num_actions(&self) -> usize {
        self.n_actions
    }
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, _: &mut Scratch) -> Result<()> {
        let PathStates::Discrete(states) = states else {
            return Err(mismatch("a tabular Q-function needs discrete states"));
        };
        out.clear();
        for &s in states {
            if s * self.n_actions >= self.q.len() {
                return Err(mismatch(format!("state {s} is outside the Q table")));
            }
            out.extend(self.row(s).iter().map(|&v| v as f32));
        }
        Ok(())
    }
}

/// Bellman backup of `(s, a)` against state values `v`.
fn backup(table: &TransitionTable, gamma: f64, s: usize, a: usize, v: impl Fn(usize) -> f64) -> f64 {
    table.row(s, a).iter().map(|e| e.prob * (e.reward + if e.terminated { 0.0 } else { gamma * v(e.next) })).sum()
}

/// The undelayed optimal `q*` of a table, by value iteration to `tol` (sup norm).
pub fn value_iteration(table: &TransitionTable, gamma: f64, tol: f64) -> TableQ {
    let (ns, na) = (table.n_states(), table.n_actions());
    let mut v = vec![0.0; ns];
    loop {
        let mut change = 0.0f64;
        for s in 0..ns {
            let best = (0..na).map(|a| backup(table, gamma, s, a, |n| v[n])).fold(f64::MIN, f64::max);
            change = change.max((best - v[s]).abs());
            v[s] = best;
        }
        if change < tol {
            break;
        }
    }
    let q =
        (0..ns).flat_map(|s| (0..na).map(move |a| (s, a))).map(|(s, a)| backup(table, gamma, s, a, |n| v[n])).collect();
    TableQ { n_actions: na, q }
}

/// The exact-belief policy: SMBS with the sample replaced by the exact distribution.
#[derive(Clone, Debug)]
pub struct ExactBelief {
    table: TransitionTable,
    alpha: f64,
}

/// The distribution of `s_t` given `I_t`: probabilities over states, and the mass of
/// paths that already ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Belief {
    /// `P(s_t = s, not ended)`.
    pub probs: Vec<f64>,
    /// `P(ended before t)`.
    pub ended: f64,
}

impl ExactBelief {
    /// The policy for `table` with risk aversion `alpha`.
    pub fn new(table: TransitionTable, alpha: f64) -> Self {
        Self { table, alpha }
    }

    /// Its risk aversion α.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The table it propagates with.
    pub fn table(&self) -> &TransitionTable {
        &self.table
    }

    /// One step of a state distribution under action `a`: the mass that terminates is
    /// added to `ended`, the rest is the next distribution.
    pub fn step_distribution(&self, probs: &[f64], a: usize, ended: &mut f64) -> Vec<f64> {
        let mut next = vec![0.0; probs.len()];
        for (s, &p) in probs.iter().enumerate().filter(|(_, p)| **p > 0.0) {
            for e in self.table.row(s, a) {
                if e.terminated {
                    *ended += p * e.prob;
                } else {
                    next[e.next] += p * e.prob;
                }
            }
        }
        next
    }

    /// Propagates `I_t`'s observed state through its pending actions.
    pub fn belief(&self, info: &AugmentedState) -> Result<Belief> {
        let n = self.table.n_states();
        let s0 = info
            .state
            .index()
            .filter(|&s| s < n)
            .ok_or_else(|| mismatch(format!("state {} is not a state of this {n}-state table", info.state)))?;
        let mut probs = vec![0.0; n];
        probs[s0] = 1.0;
        let mut ended = 0.0;
        for &a in super::rollout_actions(info, super::Method::ExactBelief)? {
            probs = self.step_distribution(&probs, a, &mut ended);
        }
        Ok(Belief { probs, ended })
    }

    /// `(mean, std, mean − α·std)` of `q(s_t, a)` under the belief, per action; ended
    /// paths count as `q = 0`.
    pub fn scores(
        &self,
        info: &AugmentedState,
        q: &dyn QFunction,
        scratch: &mut Scratch,
    ) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        self.scores_of(&self.belief(info)?, q, scratch)
    }

    /// [`ExactBelief::scores`] under a given belief `b` (the hidden-timestamp filter's
    /// mixture, for one).
    pub fn scores_of(
        &self,
        b: &Belief,
        q: &dyn QFunction,
        scratch: &mut Scratch,
    ) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let support: Vec<usize> = (0..b.probs.len()).filter(|&s| b.probs[s] > 0.0).collect();
        let mut values = std::mem::take(&mut scratch.q);
        q.q_batch(&PathStates::Discrete(support.clone()), &mut values, scratch)?;
        let na = q.num_actions();
        let mut mean = vec![0.0; na];
        for (k, &s) in support.iter().enumerate() {
            for a in 0..na {
                mean[a] += b.probs[s] * values[k * na + a] as f64;
            }
        }
        let std: Vec<f64> = (0..na)
            .map(|a| {
                let spread: f64 = support
                    .iter()
                    .enumerate()
                    .map(|(k, &s)| b.probs[s] * (values[k * na + a] as f64 - mean[a]).powi(2))
                    .sum();
                (spread + b.ended * mean[a].powi(2)).max(0.0).sqrt()
            })
            .collect();
        scratch.q = values;
        let score = mean.iter().zip(&std).map(|(m, s)| m - self.alpha * s).collect();
        Ok((mean, std, score))
    }

    /// The action maximising the exact mean minus α·std.
    pub fn act(&self, info: &AugmentedState, q: &dyn QFunction, scratch: &mut Scratch) -> Result<usize> {
        Ok(argmax(&self.scores(info, q, scratch)?.2))
    }
}

/// The exact belief as a [`DelayedPolicy`]: rebuilt from the lent model's table on every
/// [`DelayedPolicy::refresh`] (the learned counts change as training goes on).
#[derive(Clone, Debug)]
pub struct BeliefPolicy {
    alpha: f64,
    belief: Option<ExactBelief>,
    scratch: Scratch,
    /// Under an i.i.d. random action delay, its law: the belief is taken at the tick the
    /// chosen action applies ([`super::landing`]).
    landing: Option<super::LandingLaw>,
}

impl BeliefPolicy {
    /// A policy weighting the exact std by `alpha`; it acts once refreshed.
    pub fn new(alpha: f64) -> Self {
        Self { alpha, belief: None, scratch: Scratch::default(), landing: None }
    }
    /// The policy for an action delay `process`: under an i.i.d. random one the belief
    /// accounts for when the pending actions land; otherwise each acts for one step.
    pub fn with_action_delay(mut self, process: &crate::env::DelayProcess) -> Self {
        self.landing = super::LandingLaw::new(process);
        self
    }
}

impl DelayedPolicy for BeliefPolicy {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, _: &mut Rng) -> Result<usize> {
        let belief = self.belief.as_ref().ok_or_else(|| {
            crate::error::config_err("model", "the exact belief needs a model with a transition table")
        })?;
        let q = learned.q(Method::ExactBelief)?;
        if let (Some(law), Some(landing)) = (&self.landing, &info.landing) {
            let n = belief.table().n_states();
            let s = info
                .state
                .index()
                .filter(|&s| s < n)
                .ok_or_else(|| mismatch(format!("state {} is not a state of this {n}-state table", info.state)))?;
            let pending = super::rollout_actions(info, Method::ExactBelief)?;
            let b = law.belief(belief, s, pending, landing)?;
            return Ok(argmax(&belief.scores_of(&b, q, &mut self.scratch)?.2));
        }
        belief.act(info, q, &mut self.scratch)
    }
    fn refresh(&mut self, learned: Learned<'_>) -> Result<()> {
        self.belief = learned.model.and_then(|m| m.table()).map(|t| ExactBelief::new(t, self.alpha));
        Ok(())
    }
}

/// The optimal AMDP: state values over every augmented state `(s, a_1, …, a_d)`.
#[derive(Clone, Debug)]
pub struct AmdpSolution {
    table: TransitionTable,
    gamma: f64,
    delay: usize,
    /// `A^d`, the number of pending-action queues.
    queues: usize,
    v: Vec<f64>,
}

/// Encodes a queue `a_1..a_d` (oldest first, most significant) as an index.
pub(super) fn queue_index(actions: &[usize], na: usize) -> usize {
    actions.iter().fold(0, |acc, &a| acc * na + a)
}

impl AmdpSolution {
    /// The delay `d` solved for.
    pub fn delay(&self) -> usize {
        self.delay
    }
    fn value(&self, s: usize, queue: usize) -> f64 {
        self.v[s * self.queues + queue]
    }
    /// `Q̃*(s, queue, a)`: the reward of the oldest pending action, then `V*` of the
    /// shifted queue with `a` appended.
    fn q_at(&self, s: usize, queue: usize, a: usize) -> f64 {
        let na = self.table.n_actions();
        if self.delay == 0 {
            return backup(&self.table, self.gamma, s, a, |n| self.value(n, 0));
        }
        let oldest = queue / (self.queues / na);
        let shifted = (queue % (self.queues / na)) * na + a;
        backup(&self.table, self.gamma, s, oldest, |n| self.value(n, shifted))
    }
    /// `Q̃*(I_t, ·)`.
    pub fn q_values(&self, info: &AugmentedState) -> Result<Vec<f64>> {
        let (ns, na) = (self.table.n_states(), self.table.n_actions());
        let s = info
            .state
            .index()
            .filter(|&s| s < ns)
            .ok_or_else(|| mismatch(format!("state {} is not in the table", info.state)))?;
        if info.pending_actions.len() != self.delay || info.pending_actions.iter().any(|&a| a >= na) {
            return Err(config_err(
                "delay",
                format!(
                    "{} pending actions do not fit the constant delay {} this optimal policy was solved for: evaluate it under that delay (--delay/--action-delay)",
                    info.pending_actions.len(),
                    self.delay
                ),
            ));
        }
        let queue = queue_index(&info.pending_actions, na);
        Ok((0..na).map(|a| self.q_at(s, queue, a)).collect())
    }
    /// `V*(I_t) = max_a Q̃*(I_t, a)`.
    pub fn value_of(&self, info: &AugmentedState) -> Result<f64> {
        Ok(self.q_values(info)?.into_iter().fold(f64::MIN, f64::max))
    }
    /// The optimal action.
    pub fn act(&self, info: &AugmentedState) -> Result<usize> {
        Ok(argmax(&self.q_values(info)?))
    }
}

/// Solves the AMDP of `table` with delay `delay` by Gauss–Seidel value iteration to `tol`.
/// Refuses when `|S|·|A|^d` exceeds `max_states`, naming the size.
pub fn solve_amdp(
    table: &TransitionTable,
    gamma: f64,
    delay: usize,
    tol: f64,
    max_states: usize,
) -> Result<AmdpSolution> {
    let (ns, na) = (table.n_states(), table.n_actions());
    let queues = (0..delay).try_fold(1usize, |acc, _| acc.checked_mul(na));
    let total = queues.and_then(|q| q.checked_mul(ns));
    let (Some(queues), Some(total)) = (queues, total) else {
        return Err(config_err("delay", format!("the AMDP with d = {delay} is too large to count")));
    };
    if total > max_states {
        return Err(config_err(
            "max_amdp_states",
            format!(
                "the optimal AMDP needs {total} augmented states (|S| = {ns}, |A|^d = {na}^{delay}), above the limit of {max_states}; raise max_amdp_states or lower the delay"
            ),
        ));
    }
    let mut sol = AmdpSolution { table: table.clone(), gamma, delay, queues, v: vec![0.0; total] };
    loop {
        let mut change = 0.0f64;
        for s in 0..ns {
            for queue in 0..queues {
                let best = (0..na).map(|a| sol.q_at(s, queue, a)).fold(f64::MIN, f64::max);
                let slot = &mut sol.v[s * queues + queue];
                change = change.max((best - *slot).abs());
                *slot = best;
            }
        }
        if change < tol {
            return Ok(sol);
        }
    }
}

//! The optimal policy under a random i.i.d. action delay with observations on time (issue
//! 15; docs/design.md §1.4): value iteration over the information state.
//!
//! With no observation delay the agent holds the current state `s`, the action `h` the
//! environment applied last (it holds until a newer one lands), and the actions sent after
//! `h`, oldest first. Those are the fill actions still pending (fill `j` lands at tick `j`,
//! so the oldest of them lands at the next tick) and the chosen ones, the one sent `g` steps
//! ago not landed yet, so its delay is `E ≥ g`. The delays are independent, so
//! `(s, h, pending)` is a Markov state: at each tick the newest pending action landing then
//! applies (a chosen one sent `g` ago lands with hazard `P(E = g)/P(E ≥ g)`), else `h` holds.
//! Every chosen action sent more than `max E` steps ago has landed, so the lists are short:
//! the table has `S · A · Σ_{L ≤ max E} (L + 1) A^L` states.

use std::collections::HashMap;

use super::{DelayedPolicy, Learned};
use crate::env::{AugmentedState, DelayConfig, DelayProcess, PendingLanding, TransitionTable};
use crate::error::{Result, config_err, mismatch};
use crate::rng::Rng;
use crate::stats::argmax;

/// One pending action: its action and whether it is a fill action.
type Entry = (usize, bool);

/// `(s, h, pending)`: the information state.
type Key = (usize, usize, Vec<Entry>);

/// The solved table. See the module docs.
#[derive(Clone, Debug)]
pub struct LandingAmdpSolution {
    table: TransitionTable,
    gamma: f64,
    /// `P(E = e)`.
    probs: Vec<f64>,
    index: HashMap<Key, usize>,
    v: Vec<f64>,
    /// Per state and action, its outcomes: `(probability, reward, next state or ended)`.
    outcomes: Vec<Vec<Outcome>>,
}

/// One outcome of an action: its probability, reward and next state (`None`: ended).
type Outcome = (f64, f64, Option<usize>);

/// The number of information states for `n_states`, `n_actions` and the largest delay,
/// or an error when it is above `max_states`: the one size check of the config and the
/// solver.
pub fn landing_amdp_size(n_states: usize, n_actions: usize, max_delay: usize, max_states: usize) -> Result<f64> {
    let lists: f64 = (0..=max_delay).map(|l| (l + 1) as f64 * (n_actions as f64).powi(l as i32)).sum();
    let size = n_states as f64 * n_actions as f64 * lists;
    if size > max_states as f64 {
        return Err(config_err(
            "max_amdp_states",
            format!("the optimal policy needs {size} information states, above the limit of {max_states}"),
        ));
    }
    Ok(size)
}

/// Whether this solver applies: an i.i.d. random action delay and no observation delay.
pub fn solves(delays: &DelayConfig) -> bool {
    delays.observation.constant() == Some(0)
        && delays.action.constant().is_none()
        && matches!(delays.action, DelayProcess::Uniform { .. } | DelayProcess::Table(_))
}

impl LandingAmdpSolution {
    /// The probability that the newest landing this tick is entry `j` of `entries` (the
    /// last entry is the action just sent), or none (`None`).
    fn landings(&self, entries: &[Entry]) -> Vec<(Option<usize>, f64)> {
        let n = entries.len();
        let hazard = |j: usize| -> f64 {
            let (_, fill) = entries[j];
            if fill {
                // The oldest pending fill action is due now; the others later.
                return if j == 0 { 1.0 } else { 0.0 };
            }
            let g = n - 1 - j;
            let tail: f64 = self.probs.iter().skip(g).sum();
            if tail > 0.0 { self.probs.get(g).copied().unwrap_or(0.0) / tail } else { 1.0 }
        };
        let mut out = vec![];
        let mut none_later = 1.0;
        for j in (0..n).rev() {
            let p = hazard(j) * none_later;
            if p > 0.0 {
                out.push((Some(j), p));
            }
            none_later *= 1.0 - hazard(j);
        }
        if none_later > 0.0 {
            out.push((None, none_later));
        }
        out
    }

    /// The outcomes of `a` from `(s, h, pending)`: which pending action applies this tick,
    /// then the environment's step.
    fn outcomes_of(&self, s: usize, h: usize, pending: &[Entry], a: usize) -> Vec<Outcome> {
        let mut entries = pending.to_vec();
        entries.push((a, false));
        let mut out = vec![];
        for (lands, p) in self.landings(&entries) {
            let (applied, rest) = match lands {
                Some(j) => (entries[j].0, &entries[j + 1..]),
                None => (h, &entries[..]),
            };
            for e in self.table.row(s, applied) {
                let next = if e.terminated { None } else { self.index.get(&(e.next, applied, rest.to_vec())).copied() };
                out.push((p * e.prob, e.reward, next));
            }
        }
        out
    }

    /// `Q` of state `i` and action `a` against the state values.
    fn q_at(&self, i: usize, a: usize) -> f64 {
        self.outcomes[i * self.table.n_actions() + a]
            .iter()
            .map(|&(p, r, next)| p * (r + self.gamma * next.map_or(0.0, |n| self.v[n])))
            .sum()
    }

    /// `Q(I_t, ·)`: `info` must come from a delay this table was solved for.
    pub fn q_values(&self, info: &AugmentedState) -> Result<Vec<f64>> {
        let i = self.index[&self.key(info)?];
        Ok((0..self.table.n_actions()).map(|a| self.q_at(i, a)).collect())
    }

    /// `V(I_t)`, the optimal expected discounted return from `I_t`.
    pub fn value_of(&self, info: &AugmentedState) -> Result<f64> {
        Ok(self.q_values(info)?.into_iter().fold(f64::MIN, f64::max))
    }

    fn key(&self, info: &AugmentedState) -> Result<Key> {
        let wrong = || {
            config_err(
                "delay",
                "this optimal policy was solved for a random action delay with no observation delay: evaluate it under that delay (--delay/--action-delay)",
            )
        };
        let landing = info.landing.as_deref().ok_or_else(wrong)?;
        if landing.ticks_behind != 0 || landing.pending.len() != info.pending_actions.len() {
            return Err(wrong());
        }
        let s = info
            .state
            .index()
            .filter(|&s| s < self.table.n_states())
            .ok_or_else(|| mismatch(format!("state {} is not in the table", info.state)))?;
        // The chosen actions were sent one a step, the last one a step ago.
        let len = landing.pending.len();
        let in_order = landing.pending.iter().enumerate().all(|(i, l)| match l {
            PendingLanding::Sent { ago } => *ago == len - i,
            PendingLanding::Fixed { tick } => *tick == i,
        });
        if !in_order {
            return Err(wrong());
        }
        let entries: Vec<Entry> = info
            .pending_actions
            .iter()
            .zip(&landing.pending)
            .map(|(&a, l)| (a, matches!(l, PendingLanding::Fixed { .. })))
            .collect();
        let key = (s, landing.held_action, entries);
        if self.index.contains_key(&key) { Ok(key) } else { Err(wrong()) }
    }

    /// The optimal action.
    pub fn act(&self, info: &AugmentedState) -> Result<usize> {
        Ok(argmax(&self.q_values(info)?))
    }
}

/// Value iteration to `tol` (sup norm) over every information state; refused above
/// `max_states`, or for a delay it does not solve ([`solves`]).
pub fn solve_landing_amdp(
    table: &TransitionTable,
    gamma: f64,
    delays: &DelayConfig,
    tol: f64,
    max_states: usize,
) -> Result<LandingAmdpSolution> {
    if !solves(delays) {
        return Err(config_err(
            "action_delay",
            "the optimal policy under a random action delay is solved for an i.i.d. one (uniform or table) with no observation delay",
        ));
    }
    let (ns, na, max_e) = (table.n_states(), table.n_actions(), delays.action.max());
    landing_amdp_size(ns, na, max_e, max_states)?;
    // Every list of at most `max E` actions, the first `F` of them fill actions.
    let mut lists: Vec<Vec<Entry>> = vec![vec![]];
    for len in 1..=max_e {
        for code in 0..na.pow(len as u32) {
            let actions: Vec<usize> = (0..len).map(|i| code / na.pow((len - 1 - i) as u32) % na).collect();
            for fills in 0..=len {
                lists.push(actions.iter().enumerate().map(|(i, &a)| (a, i < fills)).collect());
            }
        }
    }
    let mut index = HashMap::new();
    let mut keys = vec![];
    for s in 0..ns {
        for h in 0..na {
            for l in &lists {
                index.insert((s, h, l.clone()), keys.len());
                keys.push((s, h, l.clone()));
            }
        }
    }
    let mut sol = LandingAmdpSolution {
        table: table.clone(),
        gamma,
        probs: delays.action.probabilities(),
        index,
        v: vec![0.0; keys.len()],
        outcomes: vec![],
    };
    sol.outcomes = keys.iter().flat_map(|(s, h, l)| (0..na).map(|a| sol.outcomes_of(*s, *h, l, a))).collect();
    loop {
        let mut change = 0.0f64;
        for i in 0..keys.len() {
            let best = (0..na).map(|a| sol.q_at(i, a)).fold(f64::MIN, f64::max);
            change = change.max((best - sol.v[i]).abs());
            sol.v[i] = best;
        }
        if change < tol {
            return Ok(sol);
        }
    }
}

impl DelayedPolicy for LandingAmdpSolution {
    fn act(&mut self, info: &AugmentedState, _: Learned<'_>, _: &mut Rng) -> Result<usize> {
        LandingAmdpSolution::act(self, info)
    }
}

//! Full transition tables of tabular tasks.

use crate::rng::{Rng, RngExt};

/// One possible outcome of `(s, a)`: Gymnasium's `(prob, next, reward, terminated)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableEntry {
    /// Probability of this outcome.
    pub prob: f64,
    /// Next state index.
    pub next: usize,
    /// Reward received.
    pub reward: f64,
    /// Whether `next` ends the episode.
    pub terminated: bool,
}

/// `P[s][a]`: the outcomes of every `(state, action)` pair, as in Gymnasium's `env.P`.
///
/// A row may list the same next state more than once (Frozen Lake does, at walls), exactly
/// as the reference does; [`TransitionTable::prob`] sums them.
#[derive(Clone, Debug, PartialEq)]
pub struct TransitionTable {
    n_states: usize,
    n_actions: usize,
    rows: Vec<Vec<TableEntry>>,
}

impl TransitionTable {
    /// Builds a table from `rows[s * n_actions + a]`.
    pub fn new(n_states: usize, n_actions: usize, rows: Vec<Vec<TableEntry>>) -> Self {
        assert_eq!(rows.len(), n_states * n_actions, "one row per (state, action)");
        Self { n_states, n_actions, rows }
    }
    /// Builds a table by calling `row(s, a)` for every pair.
    pub fn from_fn(n_states: usize, n_actions: usize, mut row: impl FnMut(usize, usize) -> Vec<TableEntry>) -> Self {
        let rows = (0..n_states).flat_map(|s| (0..n_actions).map(move |a| (s, a))).map(|(s, a)| row(s, a)).collect();
        Self::new(n_states, n_actions, rows)
    }
    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }
    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }
    /// The outcomes of `(s, a)`.
    pub fn row(&self, s: usize, a: usize) -> &[TableEntry] {
        &self.rows[s * self.n_actions + a]
    }
    /// `P(next | s, a)`, summing duplicate entries.
    pub fn prob(&self, s: usize, a: usize, next: usize) -> f64 {
        self.row(s, a).iter().filter(|e| e.next == next).map(|e| e.prob).sum()
    }
    /// Expected immediate reward of `(s, a)`.
    pub fn expected_reward(&self, s: usize, a: usize) -> f64 {
        self.row(s, a).iter().map(|e| e.prob * e.reward).sum()
    }
    /// Draws one outcome of `(s, a)` by inverse CDF.
    pub fn sample(&self, s: usize, a: usize, rng: &mut Rng) -> TableEntry {
        let row = self.row(s, a);
        let u: f64 = rng.random();
        let mut acc = 0.0;
        for e in row {
            acc += e.prob;
            if u < acc {
                return *e;
            }
        }
        // Rounding can leave the cumulative sum a hair under 1.
        *row.iter().rev().find(|e| e.prob > 0.0).unwrap_or(&row[row.len() - 1])
    }
}

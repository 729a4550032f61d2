//! How far a run's learned `q*` is from the exact one (issue 10 §3): on a tabular task,
//! the learned `q(s, ·)` against value iteration's `q*(s, ·)`, weighted by where the
//! final evaluation's decisions were. Two weightings:
//!
//! - **visited**: the states the agent observed at its decisions (`s_{t−d}`), the states
//!   its `q*` was trained on and Delayed-Q/the oblivious policy act on;
//! - **belief**: the true belief over the current state `s_t` at each decision, the exact
//!   propagation of `s_{t−d}` along the pending actions through the true table. SMBS's
//!   samples converge to it as M grows with the true model, so it is where SMBS reads `q*`.
//!
//! The greedy action agrees when the learned argmax is one of the exact argmaxes (within
//! 1e-9: the exact `q*` ties on states where every action is worth the same, such as a
//! goal).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::agent::Agent;
use crate::env::{AugmentedState, DelayConfig, Task, TransitionTable};
use crate::error::Result;
use crate::eval::EvalResult;
use crate::policy::{ExactBelief, TableQ, value_iteration};
use crate::stats::argmax;

/// [`Agent::evaluate`], also measuring the learned `q*`'s error over the evaluation's
/// decisions where it can be: on a tabular task, for a method with an undelayed `q*`
/// ([`Agent::q_table`]), and where the belief can be propagated (not under hidden
/// timestamps). Returns the evaluation, its own wall time in seconds (the decisions are
/// only recorded while it runs; their beliefs are propagated after it, so the measured
/// decision rate is the policy's), and the error.
pub fn evaluate_measuring(
    agent: &mut Agent,
    task: &Arc<dyn Task>,
    delay: &DelayConfig,
    steps: usize,
    seed: u64,
) -> Result<(EvalResult, f64, Option<QError>)> {
    // The learned q* does not change while it is evaluated.
    let learned = agent.q_table().filter(|_| task.table().is_some());
    let mut decisions: Vec<AugmentedState> = vec![];
    let mut record = |info: &AugmentedState| {
        if learned.is_some() {
            decisions.push(info.clone());
        }
    };
    let start = std::time::Instant::now();
    let eval = agent.evaluate_observing(task, delay, steps, seed, &mut record)?;
    let seconds = start.elapsed().as_secs_f64();
    let error = learned.and_then(|learned| {
        let table = task.table()?;
        let exact = value_iteration(&table, task.gamma(), 1e-10);
        let mut weights = Weights::new(table);
        decisions.iter().try_for_each(|info| weights.record(info)).ok()?;
        weights.error(&learned, &exact)
    });
    Ok((eval, seconds, error))
}

/// The learned `q*`'s error against the exact one. See the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QError {
    /// The largest `|q − q*|` over the visited states and every action.
    pub max_abs: f64,
    /// The mean over actions of `|q − q*|`, averaged over the visited-state distribution.
    pub mean_abs_visited: f64,
    /// The share of the visited-state distribution where the greedy actions agree.
    pub agree_visited: f64,
    /// The same mean `|q − q*|`, averaged over the belief distribution.
    pub mean_abs_belief: f64,
    /// The share of the belief distribution where the greedy actions agree.
    pub agree_belief: f64,
}

/// Accumulates the two state distributions over an evaluation's decisions.
pub struct Weights {
    belief: ExactBelief,
    visited: Vec<f64>,
    believed: Vec<f64>,
}

impl Weights {
    /// Empty distributions over `table`'s states.
    pub fn new(table: TransitionTable) -> Self {
        let n = table.n_states();
        Self { belief: ExactBelief::new(table, 0.0), visited: vec![0.0; n], believed: vec![0.0; n] }
    }

    /// Records one decision's information state.
    pub fn record(&mut self, info: &AugmentedState) -> Result<()> {
        let b = self.belief.belief(info)?;
        if let Some(s) = info.state.index() {
            self.visited[s] += 1.0;
        }
        // Paths that ended before `t` have no current state; the rest is renormalised.
        let live = 1.0 - b.ended;
        if live > 0.0 {
            for (w, p) in self.believed.iter_mut().zip(&b.probs) {
                *w += p / live;
            }
        }
        Ok(())
    }

    /// The error of `learned` (one row of `q(s, ·)` per state) against `exact` under the
    /// recorded distributions; `None` before any decision was recorded.
    pub fn error(&self, learned: &[Vec<f32>], exact: &TableQ) -> Option<QError> {
        let abs = |s: usize| -> Vec<f64> {
            learned[s].iter().zip(exact.row(s)).map(|(&q, &e)| (q as f64 - e).abs()).collect()
        };
        let agrees = |s: usize| {
            let (row, best) = (exact.row(s), argmax(&learned[s]));
            let top = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            row[best] >= top - 1e-9
        };
        let weighted = |w: &[f64], f: &dyn Fn(usize) -> f64| -> Option<f64> {
            let total: f64 = w.iter().sum();
            (total > 0.0).then(|| w.iter().enumerate().map(|(s, &x)| x * f(s)).sum::<f64>() / total)
        };
        let mean_abs = |s: usize| abs(s).iter().sum::<f64>() / exact.n_actions as f64;
        let agree = |s: usize| f64::from(u8::from(agrees(s)));
        let max_abs = (0..self.visited.len()).filter(|&s| self.visited[s] > 0.0).flat_map(abs).fold(0.0, f64::max);
        Some(QError {
            max_abs,
            mean_abs_visited: weighted(&self.visited, &mean_abs)?,
            agree_visited: weighted(&self.visited, &agree)?,
            mean_abs_belief: weighted(&self.believed, &mean_abs)?,
            agree_belief: weighted(&self.believed, &agree)?,
        })
    }
}

//! The maximum-likelihood tabular model: transition counts `n(s, a, s')`.
//!
//! `μ̂(s' | s, a) = n(s, a, s') / n(s, a)`. A pair never seen stays in place (ours, per
//! docs/design.md §3). A next state is predicted terminal when most of its observed arrivals
//! from `(s, a)` were terminal.

use super::{Model, ModelStep, PathStates, Paths};
use crate::env::{EnvError, Obs, TableEntry, TransitionTable};
use crate::error::{Result, mismatch};
use crate::rng::{Rng, RngExt};

/// Transition counts for `n_states × n_actions`.
#[derive(Clone, Debug)]
pub struct TabularModel {
    n_states: usize,
    n_actions: usize,
    counts: Vec<u32>,
    terminal: Vec<u32>,
    totals: Vec<u32>,
}

impl TabularModel {
    /// An empty model.
    pub fn new(n_states: usize, n_actions: usize) -> Self {
        let cells = n_states * n_actions * n_states;
        Self {
            n_states,
            n_actions,
            counts: vec![0; cells],
            terminal: vec![0; cells],
            totals: vec![0; n_states * n_actions],
        }
    }
    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }
    fn check(&self, s: usize, a: usize) -> Result<()> {
        if s >= self.n_states {
            return Err(EnvError::StateOutOfSpace {
                task: "tabular model",
                state: s.to_string(),
                space: format!("Discrete({})", self.n_states),
            }
            .into());
        }
        if a >= self.n_actions {
            return Err(EnvError::ActionOutOfRange { task: "tabular model", action: a, n: self.n_actions }.into());
        }
        Ok(())
    }
    fn row(&self, s: usize, a: usize) -> &[u32] {
        let base = (s * self.n_actions + a) * self.n_states;
        &self.counts[base..base + self.n_states]
    }
    /// Counts one observed transition.
    pub fn observe(&mut self, s: usize, a: usize, next: usize, terminated: bool) -> Result<()> {
        self.check(s, a)?;
        self.check(next, a)?;
        let cell = (s * self.n_actions + a) * self.n_states + next;
        self.counts[cell] += 1;
        self.terminal[cell] += terminated as u32;
        self.totals[s * self.n_actions + a] += 1;
        Ok(())
    }
    /// Times `(s, a)` was seen.
    pub fn visits(&self, s: usize, a: usize) -> u32 {
        self.totals[s * self.n_actions + a]
    }
    /// `μ̂(next | s, a)`; an unseen pair puts probability 1 on staying.
    pub fn prob(&self, s: usize, a: usize, next: usize) -> f64 {
        match self.visits(s, a) {
            0 => (next == s) as u8 as f64,
            n => self.row(s, a)[next] as f64 / n as f64,
        }
    }
    /// The estimated transition matrix of action `a`, `n_states × n_states`, row-major.
    pub fn matrix(&self, a: usize) -> Vec<f64> {
        (0..self.n_states)
            .flat_map(|s| (0..self.n_states).map(move |n| (s, n)))
            .map(|(s, n)| self.prob(s, a, n))
            .collect()
    }
    fn is_terminal(&self, s: usize, a: usize, next: usize) -> bool {
        let cell = (s * self.n_actions + a) * self.n_states + next;
        2 * self.terminal[cell] > self.counts[cell]
    }
    /// The estimate as a transition table (rewards 0: the model does not learn them).
    pub fn to_table(&self) -> TransitionTable {
        TransitionTable::from_fn(self.n_states, self.n_actions, |s, a| {
            (0..self.n_states)
                .filter(|&n| self.prob(s, a, n) > 0.0)
                .map(|n| TableEntry {
                    prob: self.prob(s, a, n),
                    next: n,
                    reward: 0.0,
                    terminated: self.is_terminal(s, a, n),
                })
                .collect()
        })
    }
    /// Writes the counts to a safetensors file.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let dev = &candle_core::Device::Cpu;
        let cells = (self.n_states, self.n_actions, self.n_states);
        let t: std::collections::HashMap<String, candle_core::Tensor> = [
            ("counts".to_string(), candle_core::Tensor::from_slice(&self.counts, cells, dev)?),
            ("terminal".to_string(), candle_core::Tensor::from_slice(&self.terminal, cells, dev)?),
        ]
        .into_iter()
        .collect();
        candle_core::safetensors::save(&t, path)?;
        Ok(())
    }

    /// Reads counts written by [`TabularModel::save`] for a model of the same size.
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        let bad = |why: String| crate::nn::NnError::Checkpoint { path: path.display().to_string(), why };
        let t = candle_core::safetensors::load(path, &candle_core::Device::Cpu)
            .map_err(|e| bad(format!("unreadable ({e})")))?;
        let dims = [self.n_states, self.n_actions, self.n_states];
        let get = |name: &str| -> Result<Vec<u32>> {
            let v = t
                .get(name)
                .filter(|v| v.dims() == dims)
                .ok_or_else(|| bad(format!("missing or misshapen {name}, need {dims:?}")))?;
            Ok(v.flatten_all()?.to_vec1::<u32>()?)
        };
        self.counts = get("counts")?;
        self.terminal = get("terminal")?;
        self.totals = self.counts.chunks(self.n_states).map(|row| row.iter().sum()).collect();
        Ok(())
    }

    fn sample_index(&self, s: usize, a: usize, rng: &mut Rng) -> (usize, bool) {
        let total = self.visits(s, a);
        if total == 0 {
            return (s, false);
        }
        let mut u = rng.random_range(0..total);
        for (next, &c) in self.row(s, a).iter().enumerate() {
            if u < c {
                return (next, self.is_terminal(s, a, next));
            }
            u -= c;
        }
        unreachable!("counts sum to the total")
    }
}

fn index(state: &Obs) -> Result<usize> {
    state.index().ok_or_else(|| {
        EnvError::StateOutOfSpace { task: "tabular model", state: state.to_string(), space: "Discrete".into() }.into()
    })
}

impl Model for TabularModel {
    fn sample(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<ModelStep> {
        let s = index(state)?;
        self.check(s, action)?;
        let (next, terminated) = self.sample_index(s, action, rng);
        Ok(ModelStep { next: Obs::Discrete(next), terminated })
    }
    fn most_likely(&self, state: &Obs, action: usize) -> Result<ModelStep> {
        let s = index(state)?;
        self.check(s, action)?;
        if self.visits(s, action) == 0 {
            return Ok(ModelStep { next: Obs::Discrete(s), terminated: false });
        }
        // Ties go to the lowest state index, so Delayed-Q is deterministic.
        let row = self.row(s, action);
        let next = crate::stats::argmax(row);
        Ok(ModelStep { next: Obs::Discrete(next), terminated: self.is_terminal(s, action, next) })
    }
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> Result<()> {
        let PathStates::Discrete(states) = &mut paths.states else {
            return Err(mismatch("the tabular model needs discrete paths"));
        };
        for (i, s) in states.iter_mut().enumerate() {
            if !paths.terminated[i] {
                self.check(*s, actions[i])?;
                let (next, terminated) = self.sample_index(*s, actions[i], rng);
                *s = next;
                paths.terminated[i] = terminated;
            }
        }
        Ok(())
    }
    fn table(&self) -> Option<crate::env::TransitionTable> {
        Some(self.to_table())
    }
}

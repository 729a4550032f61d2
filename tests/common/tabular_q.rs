//! Tabular double Q-learning (van Hasselt 2010), a reference learner for the tests.
//!
//! Two tables `Q_A`, `Q_B`; each update picks one at random, say A, and moves
//! `Q_A(s, a)` toward `r + γ (1 − terminated) Q_B(s', argmax_a' Q_A(s', a'))`. Acting uses
//! `Q_A + Q_B`.

use serde::{Deserialize, Serialize};

use delayrl::error::{Result, config_err};
use delayrl::rng::{Rng, RngExt};
use delayrl::stats::argmax;

/// Tabular double Q-learning hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TabularQConfig {
    /// Step size α.
    pub learning_rate: f64,
    /// Discount γ; `None` takes the task's.
    pub gamma: Option<f64>,
}

impl Default for TabularQConfig {
    fn default() -> Self {
        Self { learning_rate: 0.1, gamma: None }
    }
}

/// The two Q tables, `n_states × n_actions` each.
#[derive(Clone, Debug)]
pub struct DoubleQTable {
    n_actions: usize,
    gamma: f64,
    alpha: f64,
    a: Vec<f64>,
    b: Vec<f64>,
}

impl DoubleQTable {
    /// Zero-initialised tables.
    pub fn new(n_states: usize, n_actions: usize, gamma: f64, cfg: &TabularQConfig) -> Result<Self> {
        if !(cfg.learning_rate > 0.0 && cfg.learning_rate <= 1.0) {
            return Err(config_err("tabular.learning_rate", "must be in (0, 1]"));
        }
        let gamma = cfg.gamma.unwrap_or(gamma);
        Ok(Self {
            n_actions,
            gamma,
            alpha: cfg.learning_rate,
            a: vec![0.0; n_states * n_actions],
            b: vec![0.0; n_states * n_actions],
        })
    }
    /// `Q(s, ·) = (Q_A + Q_B)/2`.
    pub fn q(&self, s: usize) -> Vec<f64> {
        let r = s * self.n_actions..(s + 1) * self.n_actions;
        self.a[r.clone()].iter().zip(&self.b[r]).map(|(x, y)| 0.5 * (x + y)).collect()
    }
    /// The greedy action at `s` (lowest index on ties).
    pub fn greedy(&self, s: usize) -> usize {
        argmax(&self.q(s))
    }
    /// One double-Q update.
    pub fn update(&mut self, s: usize, a: usize, r: f64, next: usize, terminated: bool, rng: &mut Rng) {
        let n = self.n_actions;
        let (learn, judge) = if rng.random_bool(0.5) { (&mut self.a, &self.b) } else { (&mut self.b, &self.a) };
        let row = &learn[next * n..(next + 1) * n];
        let a_star = argmax(row);
        let target = r + if terminated { 0.0 } else { self.gamma * judge[next * n + a_star] };
        let q = &mut learn[s * n + a];
        *q += self.alpha * (target - *q);
    }
}

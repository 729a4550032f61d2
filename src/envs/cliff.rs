//! Cliff walking (Sutton & Barto, Example 6.6), with a slip toward the cliff.
//!
//! - **State**: the cell index `row * 12 + col` of a 4×12 grid. Start (3, 0) = 36, goal
//!   (3, 11) = 47, the cliff is (3, 1..=10).
//! - **Actions**: 0 up, 1 right, 2 down, 3 left (Gymnasium's `CliffWalking` order); moves
//!   clamp at the walls.
//! - **Slip (ours)**, after the paper's "a chance to slip towards the cliff": with
//!   probability `slip` the move is replaced by a move down.
//! - **Reward**: −1 per step; stepping into the cliff gives −100 and sends the agent back
//!   to the start, and the episode goes on. Reaching the goal costs −1 and terminates.
//! - Truncated at 200 steps and γ = 0.99 (both ours). The risk study uses `slip ∈ {0.05,
//!   0.2}` with a delay of 5 (ours); `slip ∈ [0, 1]`.

use crate::env::{EnvError, Obs, Outcome, Space, TableEntry, Task, TransitionTable};
use crate::rng::{Rng, RngExt};

/// Grid rows.
pub const ROWS: usize = 4;
/// Grid columns.
pub const COLS: usize = 12;
/// Start cell.
pub const START: usize = 3 * COLS;
/// Goal cell.
pub const GOAL: usize = 3 * COLS + COLS - 1;
const DOWN: usize = 2;

/// Cliff walking with slip probability `slip`.
#[derive(Clone, Debug)]
pub struct Cliff {
    slip: f64,
}

impl Cliff {
    /// A cliff with slip probability `slip ∈ [0, 1]`.
    pub fn new(slip: f64) -> Result<Self, EnvError> {
        if !(0.0..=1.0).contains(&slip) {
            return Err(EnvError::BadParameter { task: "cliff", name: "slip", value: slip, allowed: "[0, 1]" });
        }
        Ok(Self { slip })
    }
    /// Whether cell `s` is part of the cliff.
    pub fn is_cliff(s: usize) -> bool {
        s / COLS == ROWS - 1 && (1..COLS - 1).contains(&(s % COLS))
    }
    fn landing(s: usize, dir: usize) -> TableEntry {
        let (row, col) = (s / COLS, s % COLS);
        let (row, col) = match dir {
            0 => (row.saturating_sub(1), col),
            1 => (row, (col + 1).min(COLS - 1)),
            2 => ((row + 1).min(ROWS - 1), col),
            _ => (row, col.saturating_sub(1)),
        };
        let next = row * COLS + col;
        if Self::is_cliff(next) {
            TableEntry { prob: 1.0, next: START, reward: -100.0, terminated: false }
        } else {
            TableEntry { prob: 1.0, next, reward: -1.0, terminated: next == GOAL }
        }
    }
    fn outcomes(&self, s: usize, a: usize) -> Vec<TableEntry> {
        if s == GOAL || Self::is_cliff(s) {
            return vec![TableEntry { prob: 1.0, next: s, reward: 0.0, terminated: true }];
        }
        if a == DOWN || self.slip == 0.0 {
            return vec![Self::landing(s, a)];
        }
        let mut row = vec![TableEntry { prob: 1.0 - self.slip, ..Self::landing(s, a) }];
        row.push(TableEntry { prob: self.slip, ..Self::landing(s, DOWN) });
        row.retain(|e| e.prob > 0.0);
        row
    }
}

impl Task for Cliff {
    fn name(&self) -> &'static str {
        "cliff"
    }
    fn observation_space(&self) -> Space {
        Space::Discrete { n: ROWS * COLS }
    }
    fn num_actions(&self) -> usize {
        4
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["up", "right", "down", "left"]
    }
    fn initial_state(&self, _rng: &mut Rng) -> Obs {
        Obs::Discrete(START)
    }
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<Outcome, EnvError> {
        let s = self.state_index(state)?;
        self.check_action(action)?;
        let e = if s == GOAL || Self::is_cliff(s) {
            TableEntry { prob: 1.0, next: s, reward: 0.0, terminated: true }
        } else {
            let dir = if self.slip > 0.0 && rng.random_bool(self.slip) { DOWN } else { action };
            Self::landing(s, dir)
        };
        Ok(Outcome { next: Obs::Discrete(e.next), reward: e.reward, terminated: e.terminated })
    }
    fn max_episode_steps(&self) -> usize {
        200
    }
    fn gamma(&self) -> f64 {
        0.99
    }
    fn render(&self, state: &Obs) -> Option<String> {
        let s = state.index()?;
        let mut out = String::new();
        for row in 0..ROWS {
            for col in 0..COLS {
                let c = row * COLS + col;
                out.push(match c {
                    _ if c == s => '@',
                    START => 'S',
                    GOAL => 'G',
                    _ if Self::is_cliff(c) => 'C',
                    _ => '.',
                });
            }
            out.push('\n');
        }
        Some(out)
    }
    fn table(&self) -> Option<TransitionTable> {
        Some(TransitionTable::from_fn(ROWS * COLS, 4, |s, a| self.outcomes(s, a)))
    }
}

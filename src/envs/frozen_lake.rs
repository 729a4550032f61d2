//! Frozen Lake 8×8, after Gymnasium's `FrozenLake-v1` (`map_name="8x8"`).
//!
//! - **State**: the cell index `row * 8 + col`, start at 0 (top left), goal at 63.
//! - **Actions**: Gymnasium's order, 0 LEFT, 1 DOWN, 2 RIGHT, 3 UP; moves clamp at walls.
//! - **Slip**: the intended move happens with probability `1 − 2r`, each perpendicular one
//!   with probability `r` (the paper's `r = (1 − p)/2`). Computed as Gymnasium does, with
//!   `success_rate = 1 − 2r` and `(1 − success_rate)/2` for each side, so the numbers
//!   match bit for bit. At `r = 0` only the intended move is listed, like
//!   `is_slippery=False`.
//! - **Holes** (the paper's rule): stepping into a hole sends the agent back to the start
//!   with reward 0, and the episode goes on. [`FrozenLake::gymnasium`] makes holes terminal
//!   instead, which is Gymnasium's rule and gives exactly its `env.unwrapped.P`.
//! - **Goal**: reward 1 and the episode terminates. Terminal cells (goal, and holes in
//!   Gymnasium mode) are absorbing rows `(1.0, s, 0, True)`, as in Gymnasium.
//! - Truncated at 200 steps; γ = 0.99. Grid: `r ∈ {0.05, 0.10, 0.15}`; `r ∈ [0, 0.5]`.

use crate::env::{EnvError, Obs, Outcome, Space, TableEntry, Task, TransitionTable};
use crate::rng::Rng;

/// Gymnasium's 8×8 map.
pub const MAP: [&str; 8] =
    ["SFFFFFFF", "FFFFFFFF", "FFFHFFFF", "FFFFFHFF", "FFFHFFFF", "FHHFFFHF", "FHFFHFHF", "FFFHFFFG"];
const SIZE: usize = 8;
const N_STATES: usize = SIZE * SIZE;
const START: usize = 0;

/// Frozen Lake 8×8 with slip `r`.
#[derive(Clone, Debug)]
pub struct FrozenLake {
    r: f64,
    holes_terminal: bool,
    table: TransitionTable,
}

impl FrozenLake {
    /// The paper's variant: holes send the agent back to the start.
    pub fn new(r: f64) -> Result<Self, EnvError> {
        Self::build(r, false)
    }
    /// Gymnasium's variant: holes end the episode.
    pub fn gymnasium(r: f64) -> Result<Self, EnvError> {
        Self::build(r, true)
    }
    fn build(r: f64, holes_terminal: bool) -> Result<Self, EnvError> {
        if !(0.0..=0.5).contains(&r) {
            return Err(EnvError::BadParameter { task: "frozen-lake", name: "r", value: r, allowed: "[0, 0.5]" });
        }
        let mut lake = Self { r, holes_terminal, table: TransitionTable::new(0, 4, vec![]) };
        lake.table = TransitionTable::from_fn(N_STATES, 4, |s, a| lake.outcomes(s, a));
        Ok(lake)
    }
    /// The map letter of cell `s`.
    pub fn cell(s: usize) -> u8 {
        MAP[s / SIZE].as_bytes()[s % SIZE]
    }
    fn moved(s: usize, dir: usize) -> usize {
        let (row, col) = (s / SIZE, s % SIZE);
        let (row, col) = match dir {
            0 => (row, col.saturating_sub(1)),
            1 => ((row + 1).min(SIZE - 1), col),
            2 => (row, (col + 1).min(SIZE - 1)),
            _ => (row.saturating_sub(1), col),
        };
        row * SIZE + col
    }
    fn landing(&self, s: usize, dir: usize) -> TableEntry {
        let next = Self::moved(s, dir);
        match Self::cell(next) {
            b'G' => TableEntry { prob: 1.0, next, reward: 1.0, terminated: true },
            b'H' if self.holes_terminal => TableEntry { prob: 1.0, next, reward: 0.0, terminated: true },
            b'H' => TableEntry { prob: 1.0, next: START, reward: 0.0, terminated: false },
            _ => TableEntry { prob: 1.0, next, reward: 0.0, terminated: false },
        }
    }
    /// The directions `[left of a, a, right of a]` and their probabilities, as Gymnasium
    /// lists them.
    fn directions(&self, a: usize) -> Vec<(usize, f64)> {
        if self.r == 0.0 {
            return vec![(a, 1.0)];
        }
        let success = 1.0 - 2.0 * self.r;
        let fail = (1.0 - success) / 2.0;
        vec![((a + 3) % 4, fail), (a, success), ((a + 1) % 4, fail)]
    }
    fn outcomes(&self, s: usize, a: usize) -> Vec<TableEntry> {
        let terminal = Self::cell(s) == b'G' || (self.holes_terminal && Self::cell(s) == b'H');
        if terminal {
            return vec![TableEntry { prob: 1.0, next: s, reward: 0.0, terminated: true }];
        }
        self.directions(a).into_iter().map(|(dir, prob)| TableEntry { prob, ..self.landing(s, dir) }).collect()
    }
}

impl Task for FrozenLake {
    fn name(&self) -> &'static str {
        "frozen-lake"
    }
    fn observation_space(&self) -> Space {
        Space::Discrete { n: N_STATES }
    }
    fn num_actions(&self) -> usize {
        4
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["left", "down", "right", "up"]
    }
    fn initial_state(&self, _rng: &mut Rng) -> Obs {
        Obs::Discrete(START)
    }
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<Outcome, EnvError> {
        let s = self.state_index(state)?;
        self.check_action(action)?;
        let e = if Self::cell(s) == b'G' || (self.holes_terminal && Self::cell(s) == b'H') {
            TableEntry { prob: 1.0, next: s, reward: 0.0, terminated: true }
        } else {
            // Pick the direction first (the slip), then apply the map's rules to it.
            let dir = if self.r == 0.0 {
                action
            } else {
                let u: f64 = rand::RngExt::random(rng);
                let fail = self.r;
                if u < fail {
                    (action + 3) % 4
                } else if u < 2.0 * fail {
                    (action + 1) % 4
                } else {
                    action
                }
            };
            self.landing(s, dir)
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
        for (row, line) in MAP.iter().enumerate() {
            for (col, c) in line.chars().enumerate() {
                out.push(if row * SIZE + col == s { '@' } else { c });
            }
            out.push('\n');
        }
        Some(out)
    }
    fn table(&self) -> Option<TransitionTable> {
        Some(self.table.clone())
    }
}

//! Stormy and Swampy Road: a car on a narrow road through a swamp, pushed by a storm.
//!
//! The paper describes a 1-D state, four steering actions, storm pushes scaled by `r`,
//! swamps on both sides and a large penalty for not getting back on the road at once, but
//! gives no numbers. **Every number here is ours** (docs/design.md §2):
//!
//! - **State**: integer position `x ∈ {-10..10}`, exposed as the index `x + 10 ∈ 0..21`.
//!   The road is `|x| <= 3`, the swamp `4 <= |x| <= 10`; positions clamp at ±10.
//! - **Actions**: 0 hard left (−2), 1 mild left (−1), 2 mild right (+1), 3 hard right (+2).
//! - **On the road**: `x' = clamp(x + Δ(a) + w)`, with the storm push `w = ±1` with
//!   probability `r` each, `±2` with probability `r/2` each, and 0 otherwise.
//! - **In the swamp** the car is stuck: steering toward the road frees it with probability
//!   0.8 (hard) or 0.4 (mild), and it then moves by `Δ(a)`, with no storm; otherwise, and
//!   always when steering away, it stays put.
//! - **Reward**: +1 for ending a step on the road; −1 for ending it in the swamp after
//!   starting on the road; −10 for ending it in the swamp after starting in the swamp.
//! - Initial `x` uniform in {−1, 0, 1}; no terminal state; truncated at 200 steps; γ = 0.95.
//! - **At `r = 0` the swamp is deterministic too (ours, beyond the original contract; docs/design.md §5)**: a hard steer
//!   always frees the car and a mild one never does, each escape probability rounded to its
//!   more likely outcome. The original contract asks that a step at `r = 0` be deterministic, which the
//!   fixed 0.8/0.4 would contradict, and Theorem 1's test needs a deterministic task.
//!
//! Grid: `r ∈ {0.05, 0.10, 0.15}`; `r` must lie in `[0, 1/3]` so that `P(w = 0) >= 0`.

use crate::env::{EnvError, Obs, Outcome, Space, TableEntry, Task, TransitionTable};
use crate::rng::{Rng, RngExt};

/// Largest |x|.
pub const X_MAX: i64 = 10;
/// Largest |x| still on the road.
pub const ROAD: i64 = 3;
const N_STATES: usize = (2 * X_MAX + 1) as usize;
const DELTA: [i64; 4] = [-2, -1, 1, 2];

/// Stormy and Swampy Road with storm strength `r`.
#[derive(Clone, Debug)]
pub struct StormyRoad {
    r: f64,
    escape_hard: f64,
    escape_mild: f64,
}

impl StormyRoad {
    /// A road with storm strength `r ∈ [0, 1/3]`.
    pub fn new(r: f64) -> Result<Self, EnvError> {
        if !(0.0..=1.0 / 3.0).contains(&r) {
            return Err(EnvError::BadParameter { task: "stormy-road", name: "r", value: r, allowed: "[0, 1/3]" });
        }
        let (escape_hard, escape_mild) = if r == 0.0 { (1.0, 0.0) } else { (0.8, 0.4) };
        Ok(Self { r, escape_hard, escape_mild })
    }
    /// Position `x` of a state index.
    pub fn position(index: usize) -> i64 {
        index as i64 - X_MAX
    }
    /// State index of a position `x`.
    pub fn index(x: i64) -> usize {
        (x + X_MAX) as usize
    }
    /// Whether `x` is on the road.
    pub fn on_road(x: i64) -> bool {
        x.abs() <= ROAD
    }

    /// The storm push distribution `(w, P(w))`.
    fn storm(&self) -> [(i64, f64); 5] {
        let r = self.r;
        [(-2, r / 2.0), (-1, r), (0, 1.0 - 3.0 * r), (1, r), (2, r / 2.0)]
    }
    /// Probability that `a` frees a car stuck at `x`.
    fn escape_prob(&self, x: i64, a: usize) -> f64 {
        let toward_road = (x > 0 && DELTA[a] < 0) || (x < 0 && DELTA[a] > 0);
        match (toward_road, DELTA[a].abs()) {
            (false, _) => 0.0,
            (true, 2) => self.escape_hard,
            (true, _) => self.escape_mild,
        }
    }
    fn outcome(x: i64, x_next: i64) -> TableEntry {
        let reward = match (Self::on_road(x), Self::on_road(x_next)) {
            (_, true) => 1.0,
            (true, false) => -1.0,
            (false, false) => -10.0,
        };
        TableEntry { prob: 1.0, next: Self::index(x_next), reward, terminated: false }
    }
    /// Every outcome of `(x, a)`, each storm push or escape case listed once.
    fn outcomes(&self, x: i64, a: usize) -> Vec<TableEntry> {
        if Self::on_road(x) {
            self.storm()
                .iter()
                .filter(|(_, p)| *p > 0.0)
                .map(|&(w, p)| TableEntry { prob: p, ..Self::outcome(x, (x + DELTA[a] + w).clamp(-X_MAX, X_MAX)) })
                .collect()
        } else {
            let p = self.escape_prob(x, a);
            let freed = TableEntry { prob: p, ..Self::outcome(x, (x + DELTA[a]).clamp(-X_MAX, X_MAX)) };
            let stuck = TableEntry { prob: 1.0 - p, ..Self::outcome(x, x) };
            [freed, stuck].into_iter().filter(|e| e.prob > 0.0).collect()
        }
    }
}

impl Task for StormyRoad {
    fn name(&self) -> &'static str {
        "stormy-road"
    }
    fn observation_space(&self) -> Space {
        Space::Discrete { n: N_STATES }
    }
    fn num_actions(&self) -> usize {
        4
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["hard-left", "mild-left", "mild-right", "hard-right"]
    }
    fn initial_state(&self, rng: &mut Rng) -> Obs {
        Obs::Discrete(Self::index(rng.random_range(-1..=1)))
    }
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<Outcome, EnvError> {
        let x = Self::position(self.state_index(state)?);
        self.check_action(action)?;
        let x_next = if Self::on_road(x) {
            // Inverse CDF over w = -2, -1, +1, +2, with the remaining mass on w = 0.
            let u: f64 = rng.random();
            let r = self.r;
            let w = if u < r / 2.0 {
                -2
            } else if u < 1.5 * r {
                -1
            } else if u < 2.5 * r {
                1
            } else if u < 3.0 * r {
                2
            } else {
                0
            };
            (x + DELTA[action] + w).clamp(-X_MAX, X_MAX)
        } else if rng.random_bool(self.escape_prob(x, action)) {
            (x + DELTA[action]).clamp(-X_MAX, X_MAX)
        } else {
            x
        };
        let e = Self::outcome(x, x_next);
        Ok(Outcome { next: Obs::Discrete(e.next), reward: e.reward, terminated: false })
    }
    fn max_episode_steps(&self) -> usize {
        200
    }
    fn gamma(&self) -> f64 {
        0.95
    }
    fn render(&self, state: &Obs) -> Option<String> {
        let x = Self::position(state.index()?);
        let line: String = (-X_MAX..=X_MAX)
            .map(|p| {
                if p == x {
                    'C'
                } else if Self::on_road(p) {
                    '='
                } else {
                    '~'
                }
            })
            .collect();
        Some(format!("{line}  x = {x:+}"))
    }
    fn table(&self) -> Option<TransitionTable> {
        Some(TransitionTable::from_fn(N_STATES, 4, |s, a| self.outcomes(Self::position(s), a)))
    }
}

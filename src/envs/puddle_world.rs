//! Puddle World, after Degris, White & Sutton (2012) as in RLPark's OffPAC demo.
//!
//! - **State**: `(x, y) ∈ [0, 1]²`, start `(0.2, 0.4)`.
//! - **Actions** (order ours): 0 `x − 0.05`, 1 `x + 0.05`, 2 `y − 0.05`, 3 `y + 0.05`,
//!   4 no-op.
//! - **Noise (ours)**: every step adds `N(0, r²)` per axis (no-op included), then clips to
//!   the square.
//! - **Reward** at the state reached: `−1 − 2·Σ_k N(x; μ_kx, σ_kx)·N(y; μ_ky, σ_ky)`
//!   with Gaussian densities, μ = (.3,.6), (.4,.5), (.8,.9) and σ = (.1,.03), (.03,.1),
//!   (.03,.1).
//! - **Termination** when the L1 distance to (1, 1) is below 0.1.
//! - Truncated at 1000 steps; γ = 0.99. Grid: `r ∈ {0.005, 0.01, 0.02}`; `r >= 0`.

use rand_distr::{Distribution, StandardNormal};

use crate::env::{Dtype, EnvError, Obs, Outcome, Space, Task};
use crate::rng::Rng;

/// Puddle centres `(μx, μy)`.
pub const PUDDLE_MEANS: [(f64, f64); 3] = [(0.3, 0.6), (0.4, 0.5), (0.8, 0.9)];
/// Puddle widths `(σx, σy)`.
pub const PUDDLE_STDS: [(f64, f64); 3] = [(0.1, 0.03), (0.03, 0.1), (0.03, 0.1)];
/// Step size of a move.
pub const STEP: f64 = 0.05;
/// Start position.
pub const START: [f64; 2] = [0.2, 0.4];

/// Puddle World with movement noise `r`.
#[derive(Clone, Debug)]
pub struct PuddleWorld {
    r: f64,
}

fn normal_pdf(x: f64, mu: f64, sigma: f64) -> f64 {
    let z = (x - mu) / sigma;
    (-0.5 * z * z).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt())
}

impl PuddleWorld {
    /// Puddle World with noise std `r >= 0`.
    pub fn new(r: f64) -> Result<Self, EnvError> {
        if !(r >= 0.0 && r.is_finite()) {
            return Err(EnvError::BadParameter { task: "puddle-world", name: "r", value: r, allowed: "[0, inf)" });
        }
        Ok(Self { r })
    }
    /// The reward for ending a step at `(x, y)`.
    pub fn reward_at(x: f64, y: f64) -> f64 {
        let puddles: f64 = PUDDLE_MEANS
            .iter()
            .zip(PUDDLE_STDS)
            .map(|(&(mx, my), (sx, sy))| normal_pdf(x, mx, sx) * normal_pdf(y, my, sy))
            .sum();
        -1.0 - 2.0 * puddles
    }
    /// Whether `(x, y)` is in the goal region.
    pub fn at_goal(x: f64, y: f64) -> bool {
        (1.0 - x).abs() + (1.0 - y).abs() < 0.1
    }
}

impl Task for PuddleWorld {
    fn name(&self) -> &'static str {
        "puddle-world"
    }
    fn observation_space(&self) -> Space {
        Space::Box { low: vec![0.0, 0.0], high: vec![1.0, 1.0], dtype: Dtype::F64 }
    }
    fn num_actions(&self) -> usize {
        5
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["left", "right", "down", "up", "noop"]
    }
    fn initial_state(&self, _rng: &mut Rng) -> Obs {
        Obs::Vector(START.to_vec())
    }
    fn transition(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<Outcome, EnvError> {
        crate::env::transition_by_into(self, state, action, rng)
    }
    fn transition_into(
        &self,
        state: &Obs,
        action: usize,
        rng: &mut Rng,
        next: &mut Obs,
    ) -> Result<(f64, bool), EnvError> {
        let s = self.state_vector(state)?;
        self.check_action(action)?;
        let (dx, dy) = [(-STEP, 0.0), (STEP, 0.0), (0.0, -STEP), (0.0, STEP), (0.0, 0.0)][action];
        let (mut x, mut y) = (s[0] + dx, s[1] + dy);
        if self.r > 0.0 {
            let nx: f64 = StandardNormal.sample(rng);
            let ny: f64 = StandardNormal.sample(rng);
            x += self.r * nx;
            y += self.r * ny;
        }
        let (x, y) = (x.clamp(0.0, 1.0), y.clamp(0.0, 1.0));
        crate::env::write_vector(next, &[x, y]);
        Ok((Self::reward_at(x, y), Self::at_goal(x, y)))
    }
    fn vector_dim(&self) -> Option<usize> {
        Some(2)
    }
    fn most_likely(&self, state: &Obs, action: usize) -> Result<Outcome, EnvError> {
        // The noise is zero-mean: the nominal move is the most likely one.
        PuddleWorld::new(0.0)?.transition(state, action, &mut crate::rng::seeded(0, crate::rng::Stream::Env))
    }
    fn max_episode_steps(&self) -> usize {
        1000
    }
    fn gamma(&self) -> f64 {
        0.99
    }
}

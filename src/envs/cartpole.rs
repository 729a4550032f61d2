//! CartPole with force noise, after Gymnasium's `CartPole-v1`.
//!
//! - **State**: `[x, ẋ, θ, θ̇]` as `f64`, exactly Gymnasium's internal `self.state`
//!   (Gymnasium hands out an `f32` copy; cast to match its observation bit for bit).
//! - **Actions**: 0 push left, 1 push right, with `force_mag = 10`.
//! - **Noise (ours)**: each step adds Gaussian noise of standard deviation `r · force_mag`
//!   to the force. The paper adds zero-mean noise to the force with "standard deviation
//!   r"; we scale it by the force so that `r` is a fraction of the push.
//! - Physics, Euler integration, termination (`|x| > 2.4` or `|θ| > 12°`), reward +1 on
//!   every step including the last, and the 500-step truncation are Gymnasium's; at `r = 0`
//!   the trajectories are Gymnasium's to rounding (a golden-file test checks 1e-6).
//! - Initial state uniform in `[-0.05, 0.05]⁴`; γ = 0.99 (ours: the paper does not say).
//!   Grid: `r ∈ {0.1, 0.2, 0.3}`; `r >= 0`.

use rand_distr::{Distribution, StandardNormal};

use crate::env::{Dtype, EnvError, Obs, Outcome, Space, Task};
use crate::rng::{Rng, RngExt};

const GRAVITY: f64 = 9.8;
const MASSCART: f64 = 1.0;
const MASSPOLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASSPOLE + MASSCART;
const LENGTH: f64 = 0.5;
const POLEMASS_LENGTH: f64 = MASSPOLE * LENGTH;
/// Magnitude of a push, in newtons.
pub const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
/// Pole angle beyond which the episode terminates (12°, in radians).
pub const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
/// Cart position beyond which the episode terminates.
pub const X_THRESHOLD: f64 = 2.4;

/// CartPole with force noise `r`.
#[derive(Clone, Debug)]
pub struct CartPole {
    r: f64,
}

impl CartPole {
    /// CartPole with force-noise scale `r >= 0`.
    pub fn new(r: f64) -> Result<Self, EnvError> {
        if !(r >= 0.0 && r.is_finite()) {
            return Err(EnvError::BadParameter { task: "cartpole", name: "r", value: r, allowed: "[0, inf)" });
        }
        Ok(Self { r })
    }

    /// Gymnasium's Euler step under a given force. Operation order follows Gymnasium's
    /// source so that rounding matches.
    pub fn integrate(s: [f64; 4], force: f64) -> [f64; 4] {
        let [x, x_dot, theta, theta_dot] = s;
        let costheta = theta.cos();
        let sintheta = theta.sin();
        let temp = (force + POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASSPOLE * (costheta * costheta) / TOTAL_MASS));
        let xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
        [x + TAU * x_dot, x_dot + TAU * xacc, theta + TAU * theta_dot, theta_dot + TAU * thetaacc]
    }
    /// Whether a state is terminal.
    pub fn is_terminal(s: &[f64]) -> bool {
        s[0] < -X_THRESHOLD || s[0] > X_THRESHOLD || s[2] < -THETA_THRESHOLD || s[2] > THETA_THRESHOLD
    }
}

impl Task for CartPole {
    fn name(&self) -> &'static str {
        "cartpole"
    }
    fn observation_space(&self) -> Space {
        let inf = f64::INFINITY;
        let high = vec![X_THRESHOLD * 2.0, inf, THETA_THRESHOLD * 2.0, inf];
        Space::Box { low: high.iter().map(|h| -h).collect(), high, dtype: Dtype::F32 }
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["push-left", "push-right"]
    }
    fn initial_state(&self, rng: &mut Rng) -> Obs {
        Obs::Vector((0..4).map(|_| rng.random_range(-0.05..0.05)).collect())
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
        let mut force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        if self.r > 0.0 {
            let z: f64 = StandardNormal.sample(rng);
            force += self.r * FORCE_MAG * z;
        }
        let s1 = Self::integrate([s[0], s[1], s[2], s[3]], force);
        crate::env::write_vector(next, &s1);
        Ok((1.0, Self::is_terminal(&s1)))
    }
    fn vector_dim(&self) -> Option<usize> {
        Some(4)
    }
    fn most_likely(&self, state: &Obs, action: usize) -> Result<Outcome, EnvError> {
        // The noise is zero-mean: the nominal push is the most likely one.
        CartPole::new(0.0)?.transition(state, action, &mut crate::rng::seeded(0, crate::rng::Stream::Env))
    }
    fn max_episode_steps(&self) -> usize {
        500
    }
    fn gamma(&self) -> f64 {
        0.99
    }
}

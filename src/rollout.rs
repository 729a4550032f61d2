//! Running fixed, non-learning policies through a delayed environment: the `rollout`
//! command, the demo table, and the environment benchmark.

use crate::env::{DelayConfig, Delayed, Env, EnvError, QueueFill};
use crate::envs;
use crate::rng::{Stream, seeded};

/// What one episode gave the agent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeStats {
    /// Sum of rewards.
    pub ret: f64,
    /// `Σ γ^k r_k`, with the task's γ.
    pub discounted: f64,
    /// Agent steps until the end of the episode was seen.
    pub length: usize,
    /// Whether it ended by termination (not truncation).
    pub terminated: bool,
}

/// Runs `episodes` episodes of `policy` on task `name` with delay `delay`. Episode `i` is
/// reset with seed `seed + i`; the policy draws from its own stream of `seed`.
pub fn rollout(
    name: &str,
    r: Option<f64>,
    delay: DelayConfig,
    policy: QueueFill,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeStats>, EnvError> {
    let env = envs::make(name, r)?;
    let gamma = env.task().gamma();
    let n = env.num_actions();
    if let QueueFill::Fixed(k) = policy {
        env.task().check_action(k)?;
    }
    if policy == QueueFill::Greedy || delay.fill == QueueFill::Greedy {
        return Err(EnvError::NoQForGreedyFill { what: "a blind rollout" });
    }
    let mut env = Delayed::new(env, delay)?;
    let mut rng = seeded(seed, Stream::Policy);
    (0..episodes as u64)
        .map(|i| {
            env.reset(Some(seed.wrapping_add(i)));
            let mut stats = EpisodeStats { ret: 0.0, discounted: 0.0, length: 0, terminated: false };
            let mut discount = 1.0;
            loop {
                let step = env.step(policy.act(n, &mut rng))?;
                for tr in &step.transitions {
                    stats.ret += tr.reward;
                    stats.discounted += discount * tr.reward;
                    discount *= gamma;
                }
                stats.length += 1;
                if step.terminated || step.truncated {
                    stats.terminated = step.terminated;
                    return Ok(stats);
                }
            }
        })
        .collect()
}

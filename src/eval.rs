//! The evaluation protocol (docs/design.md §4): run a policy in the delayed task for a number
//! of agent steps and record three returns.

use serde::{Deserialize, Serialize};

use crate::env::{AugmentedState, Delayed, Env, Obs};
use crate::error::Result;
use crate::rng::{Rng, RngExt, Stream, seeded};

/// What an evaluation measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Mean undiscounted return over the episodes finished within the steps (the paper's
    /// "average reward"). If none finished, the partial episode counts as one.
    pub mean_return: f64,
    /// Mean discounted return with the task's γ, over the same episodes.
    pub mean_discounted: f64,
    /// Total reward divided by the steps.
    pub reward_per_step: f64,
    /// Episodes counted.
    pub episodes: usize,
    /// Agent steps run.
    pub steps: usize,
    /// Of the episodes counted, those the fill alone decided: the environment's episode
    /// ended before any action the policy chose had acted ([`Delayed::fill_decided`]).
    /// Their returns say nothing about the policy.
    #[serde(default)]
    pub fill_decided: usize,
}

/// The protocol on any delayed environment and any policy `act`: `steps` agent steps from
/// episodes seeded from `seed`, the policy drawing from its own `seed`-derived stream.
/// Under the greedy fill, `fill(s)` picks each fill action on the true state
/// ([`Delayed::reset_with`]); other fills never call it.
pub fn evaluate_env<E: Env>(
    mut env: Delayed<E>,
    gamma: f64,
    steps: usize,
    seed: u64,
    act: &mut dyn FnMut(&AugmentedState, &mut Rng) -> Result<usize>,
    fill: &mut dyn FnMut(&Obs) -> Result<usize>,
) -> Result<EvalResult> {
    let mut seeds = seeded(seed, Stream::Eval);
    let mut plan_rng = seeded(seed, Stream::Planning);
    let mut info = env.reset_with(Some(seeds.random()), fill)?;
    let (mut total, mut ret, mut disc, mut discount) = (0.0, 0.0, 0.0, 1.0);
    let (mut rets, mut discs, mut fill_decided) = (vec![], vec![], 0);
    for _ in 0..steps {
        let a = act(&info, &mut plan_rng)?;
        let out = env.step(a)?;
        // Discount in the environment's time: one factor per revealed transition, so a
        // random delay that releases several at once (or none) does not skew the return.
        for tr in &out.transitions {
            total += tr.reward;
            ret += tr.reward;
            disc += discount * tr.reward;
            discount *= gamma;
        }
        info = if out.terminated || out.truncated {
            rets.push(ret);
            discs.push(disc);
            fill_decided += usize::from(env.fill_decided());
            (ret, disc, discount) = (0.0, 0.0, 1.0);
            env.reset_with(Some(seeds.random()), fill)?
        } else {
            out.state
        };
    }
    if rets.is_empty() {
        rets.push(ret);
        discs.push(disc);
    }
    let n = rets.len() as f64;
    Ok(EvalResult {
        mean_return: rets.iter().sum::<f64>() / n,
        mean_discounted: discs.iter().sum::<f64>() / n,
        reward_per_step: total / steps.max(1) as f64,
        episodes: rets.len(),
        steps,
        fill_decided,
    })
}

/// The `fill` of a policy with no undelayed `q*`: the greedy fill is refused.
pub fn no_greedy_fill(what: &'static str) -> impl FnMut(&Obs) -> Result<usize> {
    move |_| Err(crate::env::EnvError::NoQForGreedyFill { what }.into())
}

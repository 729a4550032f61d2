//! The evaluation protocol (docs/design.md §4): run a policy in the delayed task for a number
//! of agent steps and record three returns.

use serde::{Deserialize, Serialize};

use crate::env::{AugmentedState, Delayed, Env, Obs};
use crate::error::Result;
use crate::rng::{Rng, RngExt, Stream, seeded};

/// What an evaluation measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Mean undiscounted return over the complete episodes (the paper's "average
    /// reward"): every episode that starts within the step budget runs to its end.
    pub mean_return: f64,
    /// Mean discounted return with the task's γ, over the same episodes.
    pub mean_discounted: f64,
    /// Total reward divided by the steps run.
    pub reward_per_step: f64,
    /// Episodes counted.
    pub episodes: usize,
    /// Agent steps run: the budget, plus the rest of the episode under way when it ran out.
    pub steps: usize,
    /// Of the episodes counted, those the fill alone decided: the environment's episode
    /// ended before any action the policy chose had acted ([`Delayed::fill_decided`]).
    /// Their returns say nothing about the policy.
    #[serde(default)]
    pub fill_decided: usize,
}

/// The protocol on any delayed environment and any policy `act`: a budget of `steps` agent
/// steps, every episode begun within it run to its end, from episodes seeded from `seed`, the policy drawing from its own `seed`-derived stream.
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
    // Every episode that starts within the budget runs to its end (its time limit bounds
    // it), so an episode's inclusion depends only on the episodes before it, never on its
    // own length: dropping the unfinished last one would favour short episodes.
    let (mut run, mut in_episode) = (0, 0);
    while run < steps || in_episode > 0 {
        // Every task here has a time limit; an environment without one would never end
        // the episode under way, so stop it with an error instead of looping.
        if in_episode >= crate::limits::MAX_EPISODE_STEPS {
            return Err(crate::error::config_err(
                "evaluation",
                format!(
                    "an episode ran {in_episode} steps without ending: wrap the task in a time limit of at most {}",
                    crate::limits::MAX_EPISODE_STEPS
                ),
            ));
        }
        let a = act(&info, &mut plan_rng)?;
        let out = env.step(a)?;
        (run, in_episode) = (run + 1, in_episode + 1);
        // Discount in the environment's time: one factor per revealed transition, so a
        // random delay that releases several at once (or none) does not skew the return.
        for tr in &out.transitions {
            total += tr.reward;
            ret += tr.reward;
            disc += discount * tr.reward;
            discount *= gamma;
        }
        if out.terminated || out.truncated {
            rets.push(ret);
            discs.push(disc);
            fill_decided += usize::from(env.fill_decided());
            (ret, disc, discount, in_episode) = (0.0, 0.0, 1.0, 0);
            if run < steps {
                info = env.reset_with(Some(seeds.random()), fill)?;
            }
        } else {
            info = out.state;
        }
    }
    let n = rets.len().max(1) as f64;
    Ok(EvalResult {
        mean_return: rets.iter().sum::<f64>() / n,
        mean_discounted: discs.iter().sum::<f64>() / n,
        reward_per_step: total / run.max(1) as f64,
        episodes: rets.len(),
        steps: run,
        fill_decided,
    })
}

/// The `fill` of a policy with no undelayed `q*`: the greedy fill is refused.
pub fn no_greedy_fill(what: &'static str) -> impl FnMut(&Obs) -> Result<usize> {
    move |_| Err(crate::env::EnvError::NoQForGreedyFill { what }.into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::DelayConfig;

    /// CartPole pays 1 per step, so an evaluation that counts only complete episodes has
    /// `episodes × mean_return` equal to the steps it ran; one that dropped (or kept) a
    /// partial last episode would not.
    #[test]
    fn every_episode_begun_within_the_budget_runs_to_its_end() {
        let task = crate::envs::make_task("cartpole", None).unwrap();
        for (budget, d) in [(25, 0), (101, 3), (7, 2)] {
            let env = Delayed::new(crate::env::wrap(task.clone()), DelayConfig::constant(d)).unwrap();
            // Always push left: episodes of about 10 steps that rarely end on the budget.
            let e = evaluate_env(env, 1.0, budget, 3, &mut |_, _| Ok(0), &mut no_greedy_fill("test")).unwrap();
            assert!(e.steps >= budget && e.steps < budget + 500, "ran {} steps for a budget of {budget}", e.steps);
            assert!(e.episodes >= 1);
            let counted = e.mean_return * e.episodes as f64;
            assert!(
                (counted - e.steps as f64).abs() < 1e-9,
                "budget {budget}, d {d}: {counted} of reward in the counted episodes, {} steps run",
                e.steps
            );
            assert_eq!(e.reward_per_step, 1.0);
        }
    }

    /// The budget's last episode ends past it, and the next episode is not begun.
    #[test]
    fn no_episode_begins_once_the_budget_is_spent() {
        let task = crate::envs::make_task("cartpole", None).unwrap();
        let env = || Delayed::new(crate::env::wrap(task.clone()), DelayConfig::constant(0)).unwrap();
        let short = evaluate_env(env(), 1.0, 1, 5, &mut |_, _| Ok(0), &mut no_greedy_fill("test")).unwrap();
        assert_eq!(short.episodes, 1);
        // A budget ending exactly where the first episode ends begins no second one.
        let exact = evaluate_env(env(), 1.0, short.steps, 5, &mut |_, _| Ok(0), &mut no_greedy_fill("test")).unwrap();
        assert_eq!((exact.episodes, exact.steps), (1, short.steps));
        let more =
            evaluate_env(env(), 1.0, short.steps + 1, 5, &mut |_, _| Ok(0), &mut no_greedy_fill("test")).unwrap();
        assert_eq!(more.episodes, 2);
    }
}

//! The one training loop, Algorithm 2 line by line, for every learner: the delayed agents,
//! the undelayed `q*` (`train-q` is this loop at d = 0), and the Atari networks.
//!
//! Each agent step: act with the learner's own policy plus ε-greedy exploration (line 7);
//! step the delayed environment, and store the undelayed transition that just became
//! observable (lines 8–9); update `q` (and the model) on the [`Schedule`]; evaluate every
//! `eval_every` steps and keep the best weights. The loop owns the order; a [`Learner`]
//! owns what is learned, and the caller's evaluator owns the evaluation protocol.

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use super::RunDir;
use crate::env::{AugmentedState, Delayed, DelayedStep, Env};
use crate::error::Result;
use crate::eval::EvalResult;
use crate::q::DdqnConfig;
use crate::rng::{Rng, RngExt, Stream, seeded};

/// What the loop trains: a delayed agent, or a bare Double DQN.
pub trait Learner {
    /// A deep copy of what is learned, to keep the best policy.
    type Snapshot;
    /// The learner's own choice of `a_t` (no exploration).
    fn act(&mut self, info: &AugmentedState, rng: &mut Rng) -> Result<usize>;
    /// Stores what one agent step revealed (Algorithm 2, line 9).
    fn observe(&mut self, info: &AugmentedState, action: usize, step: &DelayedStep) -> Result<()>;
    /// Shows the learner's policy an information state it does not act on (an exploration
    /// step), for a policy that filters over the episode; nothing by default.
    fn track(&mut self, _info: &AugmentedState) -> Result<()> {
        Ok(())
    }
    /// One gradient update of the Q-network from replay.
    fn train_q(&mut self, rng: &mut Rng) -> Result<()>;
    /// Gradient updates so far.
    fn updates(&self) -> usize;
    /// See [`Learner::Snapshot`].
    fn snapshot(&self) -> Result<Self::Snapshot>;
    /// Restores a snapshot.
    fn restore(&mut self, snap: &Self::Snapshot) -> Result<()>;
    /// Writes the checkpoint files into `dir`.
    fn save(&self, dir: &RunDir) -> Result<()>;
    /// One update of a learned model (none by default: counts learn as they observe).
    fn train_model(&mut self, _rng: &mut Rng) -> Result<()> {
        Ok(())
    }
    /// The greedy fill's action on the true state `obs` ([`crate::env::QueueFill::Greedy`]):
    /// `argmax q*(obs, ·)` for learners with an undelayed `q*`; an error for the others.
    fn fill_action(&mut self, _obs: &crate::env::Obs) -> Result<usize> {
        crate::eval::no_greedy_fill("this learner")(_obs)
    }
    /// Rebuilds what is derived from the learned parts (the exact belief's table).
    fn refresh(&mut self) -> Result<()> {
        Ok(())
    }
    /// Checks that the learned weights are finite ([`Error::Diverged`](crate::error::Error::Diverged)
    /// if not); run before every evaluation, so a diverged network is never kept.
    fn check_finite(&self) -> Result<()> {
        Ok(())
    }
}

/// Which evaluation statistic picks the best checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectBy {
    /// Mean undiscounted episode return (the paper's "highest average reward").
    Return,
    /// Mean discounted episode return.
    Discounted,
}

/// When the loop acts, learns and evaluates.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// Agent steps.
    pub steps: usize,
    /// The Q-learner's settings: ε schedule, `learning_starts`, `train_freq`, `gradient_steps`.
    pub ddqn: DdqnConfig,
    /// Steps between model updates (from `learning_starts` on).
    pub model_train_freq: usize,
    /// Steps between [`Learner::refresh`] calls (evaluations refresh too).
    pub refresh_every: usize,
    /// Steps between evaluations, and one at the last step; 0: none, and the final
    /// weights are kept.
    pub eval_every: usize,
    /// The statistic that picks the best checkpoint.
    pub select_by: SelectBy,
}

impl Schedule {
    /// The schedule of a learner with no model and nothing to refresh (the undelayed
    /// `q*`, the Atari networks), picking the best checkpoint by its return.
    pub fn q_only(steps: usize, ddqn: DdqnConfig, eval_every: usize) -> Self {
        Self { steps, ddqn, model_train_freq: 1, refresh_every: usize::MAX, eval_every, select_by: SelectBy::Return }
    }
}

/// One periodic evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    /// Training steps so far.
    pub step: usize,
    /// Mean undiscounted episode return.
    pub mean_return: f64,
    /// Mean discounted episode return.
    pub mean_discounted: f64,
    /// Reward per step.
    pub reward_per_step: f64,
    /// Episodes in the evaluation.
    pub episodes: usize,
    /// ε at this step.
    pub epsilon: f64,
    /// Gradient updates so far.
    pub updates: usize,
}

/// What the loop did.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopOutcome {
    /// Every periodic evaluation.
    pub curve: Vec<CurveRow>,
    /// The evaluation of the kept weights (none without evaluations: the final weights).
    pub best: Option<CurveRow>,
    /// Episodes finished while training.
    pub episodes: usize,
    /// Seconds spent in the loop.
    pub seconds: f64,
}

/// Whether `a` beats `b`; ties on the chosen statistic fall to the other one, so on Frozen
/// Lake, where many checkpoints reach the goal every time, the faster one is kept.
fn better(a: &CurveRow, b: &CurveRow, by: SelectBy) -> bool {
    let (ka, kb) = match by {
        SelectBy::Return => ((a.mean_return, a.mean_discounted), (b.mean_return, b.mean_discounted)),
        SelectBy::Discounted => ((a.mean_discounted, a.mean_return), (b.mean_discounted, b.mean_return)),
    };
    ka > kb
}

/// The best checkpoint so far: its evaluation and its weights.
type Best<L> = Option<(CurveRow, <L as Learner>::Snapshot)>;

/// Evaluates the learner after `step` steps and keeps its weights (and saves them into
/// `dir`) when they beat the best so far. Returns the evaluation's curve row.
fn evaluate_and_keep<L: Learner>(
    learner: &mut L,
    step: usize,
    epsilon: f64,
    select_by: SelectBy,
    evaluate: &mut dyn FnMut(&mut L, usize) -> Result<EvalResult>,
    best: &mut Best<L>,
    dir: Option<&RunDir>,
) -> Result<CurveRow> {
    learner.check_finite().map_err(|e| e.at_step(step))?;
    learner.refresh()?;
    let e = evaluate(learner, step)?;
    let row = CurveRow {
        step,
        mean_return: e.mean_return,
        mean_discounted: e.mean_discounted,
        reward_per_step: e.reward_per_step,
        episodes: e.episodes,
        epsilon,
        updates: learner.updates(),
    };
    if best.as_ref().is_none_or(|(b, _)| better(&row, b, select_by)) {
        *best = Some((row.clone(), learner.snapshot()?));
        if let Some(dir) = dir {
            learner.save(dir)?;
        }
    }
    Ok(row)
}

/// Trains `learner` in `env` on `schedule`, seeded by `seed`. `evaluate(learner, step)`
/// runs the caller's protocol; `on_eval(step, learner)` is called after each evaluation,
/// before the best weights are restored. With `dir`, the best checkpoint is saved whenever
/// it improves and `curve.csv` after every evaluation. On return the learner holds the best
/// weights.
#[allow(clippy::too_many_arguments)]
pub fn run<L: Learner, E: Env>(
    learner: &mut L,
    env: &mut Delayed<E>,
    schedule: &Schedule,
    seed: u64,
    dir: Option<&RunDir>,
    progress: &ProgressBar,
    evaluate: &mut dyn FnMut(&mut L, usize) -> Result<EvalResult>,
    on_eval: &mut dyn FnMut(usize, &L) -> Result<()>,
) -> Result<LoopOutcome> {
    let start = std::time::Instant::now();
    let (ddqn, n_actions) = (&schedule.ddqn, env.num_actions());
    let mut explore_rng = seeded(seed, Stream::Policy);
    let mut plan_rng = seeded(seed, Stream::Planning);
    let mut replay_rng = seeded(seed, Stream::Replay);
    let (mut curve, mut best, mut episodes): (Vec<CurveRow>, Best<L>, usize) = (vec![], None, 0);
    // A greedy fill explores as the agent does (ε-greedy): a fill that only ever took its
    // own greedy actions would teach its q* nothing about the others.
    let fill = |learner: &mut L, rng: &mut Rng, epsilon: f64, s: &crate::env::Obs| {
        if rng.random::<f64>() < epsilon { Ok(rng.random_range(0..n_actions)) } else { learner.fill_action(s) }
    };
    let mut info =
        env.reset_with(Some(seed), &mut |s| fill(learner, &mut explore_rng, ddqn.epsilon(0, schedule.steps), s))?;
    for step in 0..schedule.steps {
        // Act with the learner's own policy, plus ε-greedy (line 7).
        let epsilon = ddqn.epsilon(step, schedule.steps);
        let action = if explore_rng.random::<f64>() < epsilon {
            learner.track(&info)?;
            explore_rng.random_range(0..n_actions)
        } else {
            learner.act(&info, &mut plan_rng)?
        };
        // Step; the undelayed transition (s_{t-d}, a_{t-d}, r_{t-d}, s_{t-d+1}) arrives now
        // (lines 8–9). A time-out keeps its true next state; only termination cuts bootstrapping.
        let out = env.step(action)?;
        learner.observe(&info, action, &out)?;
        info = if out.terminated || out.truncated {
            episodes += 1;
            env.reset_with(None, &mut |s| fill(learner, &mut explore_rng, epsilon, s))?
        } else {
            out.state
        };

        // Interleaved updates of q and μ.
        if step >= ddqn.learning_starts {
            if step % ddqn.train_freq == 0 {
                for _ in 0..ddqn.gradient_steps {
                    learner.train_q(&mut replay_rng).map_err(|e| e.at_step(step))?;
                }
            }
            if step % schedule.model_train_freq == 0 {
                learner.train_model(&mut replay_rng).map_err(|e| e.at_step(step))?;
            }
        }
        if (step + 1) % schedule.refresh_every == 0 {
            learner.refresh()?;
        }

        // Evaluate periodically and keep the best policy.
        let last = step + 1 == schedule.steps;
        if schedule.eval_every > 0 && ((step + 1) % schedule.eval_every == 0 || last) {
            let row = evaluate_and_keep(learner, step + 1, epsilon, schedule.select_by, evaluate, &mut best, dir)?;
            progress.set_message(format!(
                "eval {:.2}, best {:.2}",
                row.mean_return,
                best.as_ref().map_or(f64::NAN, |b| b.0.mean_return)
            ));
            curve.push(row);
            if let Some(dir) = dir {
                dir.write_curve(&curve)?;
            }
            on_eval(step + 1, learner)?;
        }
        progress.inc(1);
    }
    let best = match best {
        Some((row, snap)) => {
            learner.restore(&snap)?;
            Some(row)
        }
        None => {
            if let Some(dir) = dir {
                learner.save(dir)?;
            }
            None
        }
    };
    if let Some(dir) = dir {
        dir.write_curve(&curve)?;
    }
    Ok(LoopOutcome { curve, best, episodes, seconds: start.elapsed().as_secs_f64() })
}

//! Training an undelayed Double DQN on a task (the `train-q` command), CleanRL style:
//! act ε-greedily, step, store, train, sync the target, evaluate, keep the best.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{Batch, Ddqn, DdqnConfig, Replay};
use crate::env::{Env, Obs, Task};
use crate::envs;
use crate::error::{Result, config_err};
use crate::io;
use crate::nn::{Mlp, Network, Trainable, Workspace};
use crate::rng::{RngExt, Stream, seeded};
use crate::stats::argmax;

/// One `train-q` run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainQConfig {
    /// Task name.
    pub env: String,
    /// The task's randomness parameter.
    pub r: f64,
    /// Environment steps.
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// Environment steps between evaluations.
    pub eval_every: usize,
    /// Greedy episodes per evaluation.
    pub eval_episodes: usize,
    /// The learner.
    pub ddqn: DdqnConfig,
}

impl TrainQConfig {
    /// Checks every value, naming the offending key.
    pub fn validate(&self) -> Result<()> {
        envs::make_task(&self.env, Some(self.r))?;
        if self.steps == 0 {
            return Err(config_err("steps", "must be >= 1"));
        }
        if self.eval_every == 0 {
            return Err(config_err("eval_every", "must be >= 1"));
        }
        if self.eval_episodes == 0 {
            return Err(config_err("eval_episodes", "must be >= 1"));
        }
        self.ddqn.validate()
    }
}

/// One evaluation during training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Environment steps so far.
    pub step: usize,
    /// Mean undiscounted return of the greedy policy.
    pub mean_return: f64,
    /// Mean discounted return.
    pub mean_discounted: f64,
    /// ε at this step.
    pub epsilon: f64,
    /// Gradient updates so far.
    pub updates: usize,
    /// Seconds since the start.
    pub wall_s: f64,
}

/// The result of a run.
pub struct TrainQOutcome {
    /// The learner, with the best evaluated weights loaded.
    pub ddqn: Ddqn,
    /// Every evaluation.
    pub curve: Vec<CurvePoint>,
    /// The best evaluation.
    pub best: CurvePoint,
    /// Environment steps per second, training included.
    pub steps_per_sec: f64,
}

/// What `summary.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainQSummary {
    /// The best evaluation.
    pub best: CurvePoint,
    /// The last evaluation.
    pub last: CurvePoint,
    /// Environment steps per second.
    pub steps_per_sec: f64,
    /// Wall time in seconds.
    pub wall_s: f64,
}

/// Greedy evaluation statistics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalStats {
    /// Mean undiscounted episode return.
    pub mean_return: f64,
    /// Sample std of the return.
    pub std_return: f64,
    /// Mean discounted return.
    pub mean_discounted: f64,
    /// Episodes run.
    pub episodes: usize,
}

/// Runs `episodes` greedy episodes of `q` on `task` (undelayed), seeded from `seed`.
pub fn evaluate_greedy(q: &Mlp, task: &Arc<dyn Task>, episodes: usize, seed: u64) -> Result<EvalStats> {
    let mut env = crate::env::wrap(task.clone());
    let gamma = task.gamma();
    let dim = task.observation_space().feature_dim();
    let (mut x, mut out, mut ws) = (vec![0.0; dim], vec![], Workspace::default());
    let mut rets = Vec::with_capacity(episodes);
    let mut discs = Vec::with_capacity(episodes);
    let mut seeds = seeded(seed, Stream::Eval);
    for _ in 0..episodes {
        let mut obs = env.reset(Some(seeds.random()));
        let (mut ret, mut disc, mut discount) = (0.0, 0.0, 1.0);
        loop {
            obs.write_features(&mut x);
            q.predict(&x, 1, &mut out, &mut ws);
            let step = env.step(argmax(&out))?;
            ret += step.reward;
            disc += discount * step.reward;
            discount *= gamma;
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        rets.push(ret);
        discs.push(disc);
    }
    let (mean_return, std_return) = crate::stats::mean_std(rets);
    let (mean_discounted, _) = crate::stats::mean_std(discs);
    Ok(EvalStats { mean_return, std_return, mean_discounted, episodes })
}

fn features(obs: &Obs, buf: &mut [f32]) -> Vec<f32> {
    obs.write_features(buf);
    buf.to_vec()
}

/// Trains a Double DQN on the undelayed task. With `out`, writes the best checkpoint
/// (`q.safetensors`) and the curve (`curve.csv`) after every evaluation, atomically, so a
/// crash loses at most the work since the last evaluation.
pub fn train_q(cfg: &TrainQConfig, out: Option<&Path>, progress: &indicatif::ProgressBar) -> Result<TrainQOutcome> {
    cfg.validate()?;
    train_q_on(envs::make_task(&cfg.env, Some(cfg.r))?, cfg, out, progress)
}

/// [`train_q`] on any task; `cfg.env` and `cfg.r` are only recorded.
pub fn train_q_on(
    task: Arc<dyn Task>,
    cfg: &TrainQConfig,
    out: Option<&Path>,
    progress: &indicatif::ProgressBar,
) -> Result<TrainQOutcome> {
    cfg.ddqn.validate()?;
    let start = Instant::now();
    let (dim, n_actions) = (task.observation_space().feature_dim(), task.num_actions());
    let mut env = crate::env::wrap(task.clone());
    let mut policy_rng = seeded(cfg.seed, Stream::Policy);
    let mut replay_rng = seeded(cfg.seed, Stream::Replay);
    let mut ddqn = Ddqn::new(dim, n_actions, task.gamma(), cfg.ddqn.clone(), &mut seeded(cfg.seed, Stream::Init))?;
    let mut replay = Replay::new(dim, cfg.ddqn.buffer_size);
    let mut batch = Batch::default();
    let (mut buf, mut qbuf, mut ws) = (vec![0.0; dim], vec![], Workspace::default());

    let mut curve: Vec<CurvePoint> = vec![];
    let mut best: Option<(CurvePoint, Vec<(String, Tensor)>)> = None;
    let mut obs = env.reset(Some(cfg.seed));
    for step in 0..cfg.steps {
        // Act ε-greedily.
        let epsilon = cfg.ddqn.epsilon(step, cfg.steps);
        let x = features(&obs, &mut buf);
        let action = if policy_rng.random::<f64>() < epsilon {
            policy_rng.random_range(0..n_actions)
        } else {
            ddqn.q().predict(&x, 1, &mut qbuf, &mut ws);
            argmax(&qbuf)
        };
        let s = env.step(action)?;
        // Store the true next state even at a time-out; only termination stops bootstrapping.
        let next = features(&s.obs, &mut buf);
        replay.push(&x, action, s.reward, &next, s.terminated);
        obs = if s.terminated || s.truncated { env.reset(None) } else { s.obs };

        // Train.
        if step >= cfg.ddqn.learning_starts && step % cfg.ddqn.train_freq == 0 {
            for _ in 0..cfg.ddqn.gradient_steps {
                replay.sample_into(cfg.ddqn.batch_size, &mut replay_rng, &mut batch);
                ddqn.update(&batch)?;
            }
        }

        // Evaluate and keep the best.
        if (step + 1) % cfg.eval_every == 0 || step + 1 == cfg.steps {
            let eval = evaluate_greedy(ddqn.q(), &task, cfg.eval_episodes, cfg.seed)?;
            let point = CurvePoint {
                step: step + 1,
                mean_return: eval.mean_return,
                mean_discounted: eval.mean_discounted,
                epsilon,
                updates: ddqn.updates(),
                wall_s: start.elapsed().as_secs_f64(),
            };
            progress.set_message(format!(
                "eval {:.1} (best {:.1})",
                eval.mean_return,
                best.as_ref().map_or(f64::NAN, |b| b.0.mean_return)
            ));
            let improved = best.as_ref().is_none_or(|(b, _)| point.mean_return > b.mean_return);
            if improved {
                let weights =
                    ddqn.q().tensors("").into_iter().map(|(n, t)| Ok((n, t.copy()?))).collect::<Result<Vec<_>>>()?;
                best = Some((point.clone(), weights));
                if let Some(dir) = out {
                    let tmp = dir.join("q.safetensors.tmp");
                    ddqn.q().save(&tmp)?;
                    std::fs::rename(&tmp, dir.join("q.safetensors"))
                        .map_err(|e| crate::error::Error::Io { path: dir.display().to_string(), err: e })?;
                }
            }
            curve.push(point);
            if let Some(dir) = out {
                io::write_csv(&dir.join("curve.csv"), &curve)?;
            }
        }
        progress.inc(1);
    }
    let (best, weights) = best.expect("at least one evaluation runs");
    ddqn.q_mut().set_tensors(&weights.into_iter().collect(), "")?;
    let steps_per_sec = cfg.steps as f64 / start.elapsed().as_secs_f64();
    Ok(TrainQOutcome { ddqn, curve, best, steps_per_sec })
}

//! Training and evaluating the Atari agents.
//!
//! - [`train`] is DDQN on the Nature CNN in a delayed game: ε-greedy acting, each
//!   transition stored as it is observed, an update every `train_freq` steps, a periodic
//!   greedy evaluation and the best weights kept. With `amdp` the network's input is the
//!   augmented state (frames + one-hot pending actions) and the transitions are augmented
//!   ones; without, the delay should be 0 and the result is the undelayed `q*` that SMBS and
//!   Delayed-Q plan with.
//! - [`evaluate`] runs a method's [`DelayedPolicy`](crate::policy::DelayedPolicy) by the
//!   evaluation protocol.
//!
//! Departure from Algorithm 2, for compute (ours): `q*` is trained once per game without
//! delay, by ε-greedy DDQN, and shared by SMBS and Delayed-Q at every delay, rather than
//! trained while acting with each planner. Algorithm 2 learns from the undelayed transitions
//! either way; what differs is only which policy collects them. With the emulator as the
//! model there is no model to learn.

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::preprocess::FRAME_LEN;
use super::{AtariGame, EmulatorModel};
use crate::env::{AugmentedState, DelayConfig, Delayed, Obs, Task};
use crate::error::{Error, Result};
use crate::eval::EvalResult;
use crate::model::Model;
use crate::nn::cnn::PIXELS;
use crate::nn::{NatureCnn, Trainable, Weights};
use crate::policy::{self, CnnQ, Learned, Method, PolicySpec, SmbsConfig};
use crate::q::{Batch, Ddqn, DdqnConfig, FrameReplay, FrameSample};
use crate::rng::{Rng, RngExt, Stream, seeded};

/// One training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtariTrainConfig {
    /// Agent steps in the (delayed) game.
    pub steps: usize,
    /// The delay `d` of the environment trained in.
    pub delay: usize,
    /// Train AMDP (augmented input) rather than the undelayed `q*`.
    pub amdp: bool,
    /// Steps between greedy evaluations (0: only the final weights are kept).
    pub eval_every: usize,
    /// Agent steps of each periodic evaluation.
    pub eval_steps: usize,
    /// Seed of everything in the run.
    pub seed: u64,
    /// The learner ([`DdqnConfig::atari`] by default).
    pub ddqn: DdqnConfig,
}

impl Default for AtariTrainConfig {
    fn default() -> Self {
        Self {
            steps: 1_000_000,
            delay: 0,
            amdp: false,
            eval_every: 100_000,
            eval_steps: 5_000,
            seed: 0,
            ddqn: DdqnConfig::atari(),
        }
    }
}

/// What a run produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// `(step, mean episode return)` of each periodic evaluation.
    pub curve: Vec<(usize, f64)>,
    /// The return of the kept weights' evaluation (none without periodic evaluations).
    pub best_return: Option<f64>,
    /// Updates done.
    pub updates: usize,
    /// Episodes finished while training.
    pub episodes: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Trains a network on `game`; `tick` is called once per agent step.
pub fn train(
    game: &Arc<AtariGame>,
    cfg: &AtariTrainConfig,
    mut tick: impl FnMut(),
) -> Result<(NatureCnn, TrainSummary)> {
    cfg.ddqn.validate()?;
    if !cfg.amdp && cfg.delay != 0 {
        return Err(Error::Config("q* is trained without delay: set delay = 0 or amdp = true".into()));
    }
    let start = std::time::Instant::now();
    let n = game.num_actions();
    let d = if cfg.amdp { cfg.delay } else { 0 };
    let mut env = Delayed::new(crate::env::wrap(game.clone()), DelayConfig::constant(cfg.delay))?;
    let mut init = seeded(cfg.seed, Stream::Init);
    let (online, target) = (NatureCnn::new(n, d * n, &mut init)?, NatureCnn::new(n, d * n, &mut init)?);
    let mut dqn = Ddqn::from_networks(online, target, game.gamma(), cfg.ddqn.clone())?;
    let mut replay = FrameReplay::new(cfg.ddqn.buffer_size.min(cfg.steps.max(1)), d);
    let mut rng = seeded(cfg.seed, Stream::Policy);
    let mut replay_rng = seeded(cfg.seed, Stream::Replay);
    let mut eval_seed = seeded(cfg.seed, Stream::Eval);
    // Acting greedily: AMDP on its augmented input, q* on the state.
    let method = if cfg.amdp { Method::Amdp } else { Method::Oblivious };
    let mut greedy = policy::build(
        method,
        &PolicySpec { delay: d, smbs: SmbsConfig::default(), max_amdp_states: 0 },
        game.as_ref(),
    )?;
    let mut batch = Batch::default();
    let mut info = env.reset(Some(cfg.seed));
    let (mut curve, mut best, mut kept, mut episodes) = (vec![], f64::NEG_INFINITY, None::<Weights>, 0);
    for t in 0..cfg.steps {
        let eps = cfg.ddqn.epsilon(t, cfg.steps);
        let a = if rng.random::<f64>() < eps {
            rng.random_range(0..n)
        } else {
            let q = CnnQ { net: dqn.q() };
            greedy.act(&info, Learned { q: Some(&q), model: None, augmented: Some(dqn.q()) }, &mut rng)?
        };
        let step = env.step(a)?;
        let (Obs::Image(s), Obs::Image(next)) = (&info.state, &step.state.state) else {
            return Err(Error::Config("Atari agents need image states".into()));
        };
        let reward = if cfg.ddqn.clip_rewards { step.reward.signum() } else { step.reward };
        let pending: &[usize] = if cfg.amdp { &info.pending_actions } else { &[] };
        let next_pending: &[usize] = if cfg.amdp { &step.state.pending_actions } else { &[] };
        replay.push(&FrameSample {
            pixels: &s.pixels,
            pending,
            action: a,
            reward,
            next_frame: &next.pixels[PIXELS - FRAME_LEN..],
            next_pending,
            terminated: step.terminated,
        });
        info = if step.terminated || step.truncated {
            episodes += 1;
            env.reset(None)
        } else {
            step.state
        };
        if t >= cfg.ddqn.learning_starts && t % cfg.ddqn.train_freq == 0 {
            replay.sample_into(cfg.ddqn.batch_size, n, &mut replay_rng, &mut batch);
            dqn.update(&batch)?;
        }
        if cfg.eval_every > 0 && (t + 1) % cfg.eval_every == 0 {
            let r = evaluate(
                game,
                method,
                dqn.q(),
                None,
                SmbsConfig::default(),
                cfg.delay,
                cfg.eval_steps,
                eval_seed.random(),
            )?
            .mean_return;
            curve.push((t + 1, r));
            if r > best {
                best = r;
                kept = Some(dqn.q().weights()?);
            }
        }
        tick();
    }
    if let Some(w) = &kept {
        dqn.q_mut().set_weights(w)?;
    }
    let summary = TrainSummary {
        curve,
        best_return: kept.is_some().then_some(best),
        updates: dqn.updates(),
        episodes,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((dqn.into_q(), summary))
}

/// Runs `method` in `game` delayed by `delay` for `steps` agent steps and records the
/// protocol's three returns (raw game score, γ = 0.99). `net` is `q*` for SMBS, Delayed-Q
/// and the oblivious (greedy) policy, and AMDP's own network for AMDP; the planners roll
/// their futures through `model`.
pub fn evaluate(
    game: &Arc<AtariGame>,
    method: Method,
    net: &NatureCnn,
    model: Option<&EmulatorModel>,
    smbs: SmbsConfig,
    delay: usize,
    steps: usize,
    seed: u64,
) -> Result<EvalResult> {
    if let (Method::Smbs, Some(model)) = (method, model) {
        model.warm(smbs.m)?;
    }
    let mut policy = policy::build(method, &PolicySpec { delay, smbs, max_amdp_states: 0 }, game.as_ref())?;
    let q = CnnQ { net };
    let learned = Learned { q: Some(&q), model: model.map(|m| m as &dyn Model), augmented: Some(net) };
    let mut act = |info: &AugmentedState, rng: &mut Rng| policy.act(info, learned, rng);
    let env = Delayed::new(crate::env::wrap(game.clone()), DelayConfig::constant(delay))?;
    crate::eval::evaluate_env(env, 0.99, steps, seed, &mut act)
}

/// Saves a trained network and its summary into `dir` (`q.safetensors`, `summary.json`,
/// the summary written last so that its presence marks a finished run).
pub fn save_run(dir: &Path, net: &NatureCnn, summary: &TrainSummary) -> Result<()> {
    crate::io::create_dir(dir)?;
    let tmp = dir.join("q.safetensors.tmp");
    net.save(&tmp)?;
    std::fs::rename(&tmp, dir.join("q.safetensors"))
        .map_err(|err| Error::Io { path: dir.display().to_string(), err })?;
    crate::io::write_json(&dir.join("summary.json"), summary)
}

/// Loads a finished run saved by [`save_run`], if there is one.
pub fn load_run(dir: &Path, actions: usize, extra: usize) -> Result<Option<(NatureCnn, TrainSummary)>> {
    let summary = dir.join("summary.json");
    if !summary.exists() {
        return Ok(None);
    }
    let s: TrainSummary = crate::io::read_json(&summary)?;
    let mut net = NatureCnn::new(actions, extra, &mut seeded(0, Stream::Init))?;
    net.load(&dir.join("q.safetensors"))?;
    Ok(Some((net, s)))
}

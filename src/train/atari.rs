//! Training and evaluating the Atari agents.
//!
//! - [`train`] is the training loop with the [`AtariLearner`], DDQN on the Nature CNN in a
//!   delayed game: ε-greedy acting, each transition stored as it is observed, an update
//!   every `train_freq` steps, a periodic greedy evaluation and the best weights kept. With `amdp` the network's input is the
//!   augmented state (frames + one-hot pending actions) and the transitions are augmented
//!   ones; without, the delay should be 0 and the result is the undelayed `q*` that SMBS and
//!   Delayed-Q plan with.
//! - [`evaluate`] runs a method's [`DelayedPolicy`] by the
//!   evaluation protocol.
//!
//! Departure from Algorithm 2, for compute (ours): `q*` is trained once per game without
//! delay, by ε-greedy DDQN, and shared by SMBS and Delayed-Q at every delay, rather than
//! trained while acting with each planner. Algorithm 2 learns from the undelayed transitions
//! either way; what differs is only which policy collects them. With the emulator as the
//! model there is no model to learn.

use std::sync::Arc;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use super::{Learner, RunDir, RunSummary, Schedule, training_loop};
use crate::atari::preprocess::FRAME_LEN;
use crate::atari::{AtariGame, EmulatorModel};
use crate::env::{AugmentedState, DelayConfig, Delayed, DelayedStep, Obs, Task};
use crate::error::{Result, check_finite, config_err, mismatch};
use crate::eval::EvalResult;
use crate::model::Model;
use crate::nn::cnn::PIXELS;
use crate::nn::{NatureCnn, Network, Trainable, Weights};
use crate::par::Workers;
use crate::policy::{self, AmdpActions, CnnQ, DelayedPolicy, Learned, Method, PolicySpec, SmbsConfig};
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
    /// The game's cap on agent steps per episode, recorded so that a cached network is
    /// reused only for the game it was trained in; [`train`] checks it against the game.
    pub max_episode_steps: usize,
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
            max_episode_steps: crate::atari::AtariConfig::default().max_episode_steps,
        }
    }
}

/// The Atari learner: Double DQN on the Nature CNN with a `u8` frame replay, acting
/// greedily (AMDP on its augmented input, `q*` on the state it sees).
pub struct AtariLearner {
    dqn: Ddqn<NatureCnn>,
    replay: FrameReplay,
    greedy: Box<dyn DelayedPolicy>,
    amdp: bool,
    batch: Batch,
}

impl AtariLearner {
    /// A learner for `game` by `cfg`, its weights drawn from the run's init stream, its
    /// networks' passes split over `workers` (the weights do not depend on how many).
    pub fn new(game: &Arc<AtariGame>, cfg: &AtariTrainConfig, workers: &Workers) -> Result<Self> {
        cfg.ddqn.validate()?;
        if matches!(cfg.ddqn.features, Some(crate::q::QFeatures::Tiles { .. })) {
            return Err(config_err(
                "ddqn.features",
                "tiles code an MLP's vector state; the Nature CNN reads frames (use \"raw\")",
            ));
        }
        if !cfg.amdp && cfg.delay != 0 {
            return Err(config_err("delay", "q* is trained without delay: set delay = 0 or amdp = true"));
        }
        let (n, d) = (game.num_actions(), if cfg.amdp { cfg.delay } else { 0 });
        let mut init = seeded(cfg.seed, Stream::Init);
        let (mut online, mut target) = (NatureCnn::new(n, d * n, &mut init)?, NatureCnn::new(n, d * n, &mut init)?);
        online.set_workers(workers.clone());
        target.set_workers(workers.clone());
        let method = if cfg.amdp { Method::Amdp } else { Method::Oblivious };
        let spec = PolicySpec {
            delay: d,
            smbs: SmbsConfig::default(),
            max_amdp_states: 0,
            delays: crate::env::DelayConfig::constant(d),
            amdp_actions: AmdpActions::OneHot,
        };
        Ok(Self {
            dqn: Ddqn::from_networks(online, target, game.gamma(), cfg.ddqn.clone())?,
            replay: FrameReplay::new(cfg.ddqn.buffer_size.min(cfg.steps.max(1)), d),
            greedy: policy::build(method, &spec, game.as_ref())?,
            amdp: cfg.amdp,
            batch: Batch::default(),
        })
    }
    /// The online network.
    pub fn q(&self) -> &NatureCnn {
        self.dqn.q()
    }
    /// The online network, keeping it when training is done.
    pub fn into_q(self) -> NatureCnn {
        self.dqn.into_q()
    }
}

impl Learner for AtariLearner {
    type Snapshot = Weights;
    fn act(&mut self, info: &AugmentedState, rng: &mut Rng) -> Result<usize> {
        let q = CnnQ { net: self.dqn.q() };
        self.greedy.act(info, Learned { q: Some(&q), model: None, augmented: Some(self.dqn.q()) }, rng)
    }
    /// Stores the observed transition `(I_t, a_t, r, I_{t+1})`: frames, and for AMDP the
    /// pending actions; the reward clipped to its sign when the config says so.
    fn observe(&mut self, info: &AugmentedState, action: usize, step: &DelayedStep) -> Result<()> {
        let (Obs::Image(s), Obs::Image(next)) = (&info.state, &step.state.state) else {
            return Err(mismatch("Atari agents need image states"));
        };
        let reward = if self.dqn.config().clip_rewards { step.reward.signum() } else { step.reward };
        let (pending, next_pending): (&[usize], &[usize]) =
            if self.amdp { (&info.pending_actions, &step.state.pending_actions) } else { (&[], &[]) };
        self.replay.push(&FrameSample {
            pixels: &s.pixels,
            pending,
            action,
            reward,
            next_frame: &next.pixels[PIXELS - FRAME_LEN..],
            next_pending,
            terminated: step.terminated,
        });
        Ok(())
    }
    fn train_q(&mut self, rng: &mut Rng) -> Result<()> {
        let n = self.dqn.q().output_dim();
        self.replay.sample_into(self.dqn.config().batch_size, n, rng, &mut self.batch);
        self.dqn.update(&self.batch)?;
        Ok(())
    }
    fn updates(&self) -> usize {
        self.dqn.updates()
    }
    fn snapshot(&self) -> Result<Weights> {
        Ok(self.dqn.q().weights()?)
    }
    fn restore(&mut self, w: &Weights) -> Result<()> {
        Ok(self.dqn.q_mut().set_weights(w)?)
    }
    fn check_finite(&self) -> Result<()> {
        if self.dqn.q().all_finite()? { Ok(()) } else { Err(check_finite(f64::NAN, "q", "its weights").unwrap_err()) }
    }
    fn save(&self, dir: &RunDir) -> Result<()> {
        dir.write_checkpoint("q.safetensors", |p| Ok(self.dqn.q().save(p)?))
    }
}

/// Trains a network on `game` through the training loop, into `dir` when given; `progress`
/// advances once per agent step. Periodic evaluations run `eval_steps` agent steps, each
/// from a fresh seed of the run's evaluation stream. The network's updates and forward
/// passes run on `workers`, which changes their speed, never their bits.
pub fn train(
    game: &Arc<AtariGame>,
    cfg: &AtariTrainConfig,
    dir: Option<&RunDir>,
    progress: &ProgressBar,
    workers: &Workers,
) -> Result<(NatureCnn, RunSummary)> {
    let start = std::time::Instant::now();
    if cfg.max_episode_steps != game.config().max_episode_steps {
        return Err(config_err(
            "max_episode_steps",
            format!("is {} but the game caps episodes at {}", cfg.max_episode_steps, game.config().max_episode_steps),
        ));
    }
    let mut learner = AtariLearner::new(game, cfg, workers)?;
    let mut env = Delayed::new(crate::env::wrap(game.clone()), DelayConfig::constant(cfg.delay))?;
    let mut eval_seed = seeded(cfg.seed, Stream::Eval);
    let method = if cfg.amdp { Method::Amdp } else { Method::Oblivious };
    let spec = PolicySpec {
        delay: cfg.delay,
        smbs: SmbsConfig::default(),
        max_amdp_states: 0,
        delays: crate::env::DelayConfig::constant(cfg.delay),
        amdp_actions: AmdpActions::OneHot,
    };
    let mut evaluate =
        |l: &mut AtariLearner, _: usize| evaluate(game, method, l.q(), None, &spec, cfg.eval_steps, eval_seed.random());
    let schedule = Schedule::q_only(cfg.steps, cfg.ddqn.clone(), cfg.eval_every);
    let outcome =
        training_loop::run(&mut learner, &mut env, &schedule, cfg.seed, dir, progress, &mut evaluate, &mut |_, _| {
            Ok(())
        })?;
    let summary = RunSummary::of_run(game.game(), game.config().repeat_action_probability, cfg.delay, method, cfg.seed)
        .with_loop(cfg.steps, &outcome, learner.updates(), start);
    if let Some(dir) = dir {
        dir.write_summary(&summary)?;
    }
    Ok((learner.into_q(), summary))
}

/// Runs `method` in `game` delayed by `delay` for `steps` agent steps and records the
/// protocol's three returns (raw game score, γ = 0.99). `net` is `q*` for SMBS, Delayed-Q
/// and the oblivious (greedy) policy, and AMDP's own network for AMDP; the planners roll
/// their futures through `model`; `spec` holds the delay and SMBS's settings.
pub fn evaluate(
    game: &Arc<AtariGame>,
    method: Method,
    net: &NatureCnn,
    model: Option<&EmulatorModel>,
    spec: &PolicySpec,
    steps: usize,
    seed: u64,
) -> Result<EvalResult> {
    if let (Method::Smbs, Some(model)) = (method, model) {
        model.warm(spec.smbs.m)?;
    }
    let mut policy = policy::build(method, spec, game.as_ref())?;
    let q = CnnQ { net };
    let learned = Learned { q: Some(&q), model: model.map(|m| m as &dyn Model), augmented: Some(net) };
    let mut act = |info: &AugmentedState, rng: &mut Rng| policy.act(info, learned, rng);
    let env = Delayed::new(crate::env::wrap(game.clone()), DelayConfig::constant(spec.delay))?;
    crate::eval::evaluate_env(env, 0.99, steps, seed, &mut act, &mut crate::eval::no_greedy_fill("the Atari pipeline"))
}

/// Loads a finished run written by [`train`], if there is one: its network and summary.
pub fn load_run(dir: &RunDir, actions: usize, extra: usize) -> Result<Option<(NatureCnn, RunSummary)>> {
    if !dir.is_finished() {
        return Ok(None);
    }
    let summary = dir.read_summary()?;
    let mut net = NatureCnn::new(actions, extra, &mut seeded(0, Stream::Init))?;
    net.load(&dir.file("q.safetensors"))?;
    Ok(Some((net, summary)))
}

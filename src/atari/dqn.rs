//! Double DQN on the Nature CNN, with a `u8` replay buffer, CleanRL style: every
//! hyperparameter in [`AtariDqnConfig`] with its default, one update that reads top to bottom.
//!
//! Defaults are Derman et al.'s Atari settings: Adam at lr 1e-4, batch 32, a hard target
//! update every 1,000 updates, ε linear from 1 to 0.01 over 10% of the steps, γ = 0.99,
//! rewards clipped to their sign, Huber loss. The buffer (10,000 transitions), the first
//! update at 10,000 steps and an update every 4 steps are OpenAI Baselines' `deepq` Atari
//! values (ours: the issue leaves them open).
//!
//! The buffer keeps pixels as `u8` and stores each transition's next state as the one new
//! frame it adds to the stack (the other three are the current stack's newest three), so a
//! transition costs 35 KB rather than 226 KB of `f32`. Floats appear only in the minibatch.

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::{Deserialize, Serialize};

use super::cnn::{NatureCnn, PIXELS};
use super::preprocess::FRAME_LEN;
use crate::env::scale_pixels;
use crate::error::{Result, config_err};
use crate::nn::{Network, Workspace};
use crate::q::ddqn::{clip_grad_norm, double_q_targets};
use crate::q::replay::Ring;
use crate::rng::Rng;

/// DDQN hyperparameters for Atari.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AtariDqnConfig {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Replay capacity, in transitions.
    pub buffer_size: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Discount.
    pub gamma: f64,
    /// Steps of acting before the first update.
    pub learning_starts: usize,
    /// Steps between updates.
    pub train_freq: usize,
    /// Updates between hard copies into the target network.
    pub target_update_every: usize,
    /// Initial ε.
    pub start_epsilon: f64,
    /// Final ε.
    pub end_epsilon: f64,
    /// Fraction of the steps over which ε decays linearly.
    pub exploration_fraction: f64,
    /// Clip rewards to their sign for learning (evaluation reports the raw score).
    pub clip_rewards: bool,
    /// Global gradient-norm clip.
    pub max_grad_norm: Option<f64>,
}

impl Default for AtariDqnConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-4,
            buffer_size: 10_000,
            batch_size: 32,
            gamma: 0.99,
            learning_starts: 10_000,
            train_freq: 4,
            target_update_every: 1_000,
            start_epsilon: 1.0,
            end_epsilon: 0.01,
            exploration_fraction: 0.1,
            clip_rewards: true,
            max_grad_norm: Some(10.0),
        }
    }
}

impl AtariDqnConfig {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<()> {
        let check = |ok: bool, key: &str, allowed: &str| if ok { Ok(()) } else { Err(config_err(key, allowed)) };
        check(self.learning_rate > 0.0 && self.learning_rate.is_finite(), "dqn.learning_rate", "must be > 0")?;
        check(self.buffer_size >= 1, "dqn.buffer_size", "must be >= 1")?;
        check(self.batch_size >= 1, "dqn.batch_size", "must be >= 1")?;
        check((0.0..=1.0).contains(&self.gamma), "dqn.gamma", "must be in [0, 1]")?;
        check(self.train_freq >= 1, "dqn.train_freq", "must be >= 1")?;
        check(self.target_update_every >= 1, "dqn.target_update_every", "must be >= 1")?;
        crate::q::ddqn::check_exploration("dqn", self.start_epsilon, self.end_epsilon, self.exploration_fraction)?;
        check(self.max_grad_norm.is_none_or(|g| g > 0.0), "dqn.max_grad_norm", "must be > 0")
    }
    /// ε after `step` of `total` steps.
    pub fn epsilon(&self, step: usize, total: usize) -> f64 {
        crate::q::ddqn::linear_epsilon(self.start_epsilon, self.end_epsilon, self.exploration_fraction, step, total)
    }
}

/// One stored transition's inputs, as the agent saw them.
pub struct Sample<'a> {
    /// The 4-frame stack of `s`.
    pub pixels: &'a [u8],
    /// AMDP's pending actions at `s` (empty for the undelayed Q-function).
    pub pending: &'a [usize],
    /// The action taken.
    pub action: usize,
    /// The raw reward.
    pub reward: f64,
    /// The frame `s'` adds to the stack.
    pub next_frame: &'a [u8],
    /// AMDP's pending actions at `s'`.
    pub next_pending: &'a [usize],
    /// `s'` is terminal.
    pub terminated: bool,
}

/// A ring buffer of `u8` transitions.
pub struct AtariReplay {
    ring: Ring,
    d: usize,
    pixels: Vec<u8>,
    next_frame: Vec<u8>,
    pending: Vec<u8>,
    next_pending: Vec<u8>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
}

impl AtariReplay {
    /// Room for `cap` transitions with `d` pending actions each.
    pub fn new(cap: usize, d: usize) -> Self {
        let ring = Ring::new(cap);
        let cap = ring.capacity();
        Self {
            ring,
            d,
            pixels: vec![0; cap * PIXELS],
            next_frame: vec![0; cap * FRAME_LEN],
            pending: vec![0; cap * d],
            next_pending: vec![0; cap * d],
            actions: vec![0; cap],
            rewards: vec![0.0; cap],
            terminated: vec![0.0; cap],
        }
    }
    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.ring.len()
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }
    /// Stores one transition; `reward` is stored as given (clip before, if clipping).
    pub fn push(&mut self, s: &Sample<'_>) {
        let (i, d) = (self.ring.claim(), self.d);
        self.pixels[i * PIXELS..(i + 1) * PIXELS].copy_from_slice(s.pixels);
        self.next_frame[i * FRAME_LEN..(i + 1) * FRAME_LEN].copy_from_slice(s.next_frame);
        for (dst, &a) in self.pending[i * d..(i + 1) * d].iter_mut().zip(s.pending) {
            *dst = a as u8;
        }
        for (dst, &a) in self.next_pending[i * d..(i + 1) * d].iter_mut().zip(s.next_pending) {
            *dst = a as u8;
        }
        self.actions[i] = s.action as u32;
        self.rewards[i] = s.reward as f32;
        self.terminated[i] = s.terminated as u8 as f32;
    }
    /// Draws `size` transitions uniformly with replacement into `batch`.
    pub fn sample_into(&self, size: usize, n_actions: usize, rng: &mut Rng, batch: &mut AtariBatch) {
        let (d, width) = (self.d, PIXELS + self.d * n_actions);
        batch.size = size;
        batch.obs.clear();
        batch.obs.resize(size * width, 0.0);
        batch.next.clear();
        batch.next.resize(size * width, 0.0);
        batch.actions.clear();
        batch.rewards.clear();
        batch.terminated.clear();
        for row in 0..size {
            let i = self.ring.draw(rng);
            let px = &self.pixels[i * PIXELS..(i + 1) * PIXELS];
            let (obs, next) =
                (&mut batch.obs[row * width..(row + 1) * width], &mut batch.next[row * width..(row + 1) * width]);
            scale_pixels(px, &mut obs[..PIXELS]);
            scale_pixels(&px[FRAME_LEN..], &mut next[..PIXELS - FRAME_LEN]);
            scale_pixels(&self.next_frame[i * FRAME_LEN..(i + 1) * FRAME_LEN], &mut next[PIXELS - FRAME_LEN..PIXELS]);
            for k in 0..d {
                obs[PIXELS + k * n_actions + self.pending[i * d + k] as usize] = 1.0;
                next[PIXELS + k * n_actions + self.next_pending[i * d + k] as usize] = 1.0;
            }
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
        }
    }
}

/// A minibatch in network layout: rows of `PIXELS` scaled pixels then the one-hot pending.
#[derive(Clone, Debug, Default)]
pub struct AtariBatch {
    /// Rows.
    pub size: usize,
    /// Inputs of `s`.
    pub obs: Vec<f32>,
    /// Actions.
    pub actions: Vec<u32>,
    /// Rewards (as stored).
    pub rewards: Vec<f32>,
    /// Inputs of `s'`.
    pub next: Vec<f32>,
    /// 1 where `s'` is terminal.
    pub terminated: Vec<f32>,
}

/// The learner: online and target networks and Adam.
pub struct AtariDqn {
    cfg: AtariDqnConfig,
    online: NatureCnn,
    target: NatureCnn,
    opt: AdamW,
    updates: usize,
    ws: Workspace,
    next_online: Vec<f32>,
    next_target: Vec<f32>,
}

impl AtariDqn {
    /// A learner for `actions` actions with `extra` appended features, initialised from `rng`.
    pub fn new(actions: usize, extra: usize, cfg: AtariDqnConfig, rng: &mut Rng) -> Result<Self> {
        cfg.validate()?;
        let online = NatureCnn::new(actions, extra, rng)?;
        let mut target = NatureCnn::new(actions, extra, rng)?;
        target.copy_from(&online)?;
        let opt = AdamW::new(
            online.vars(),
            ParamsAdamW { lr: cfg.learning_rate, weight_decay: 0.0, ..ParamsAdamW::default() },
        )?;
        Ok(Self {
            cfg,
            online,
            target,
            opt,
            updates: 0,
            ws: Workspace::default(),
            next_online: vec![],
            next_target: vec![],
        })
    }
    /// The settings.
    pub fn config(&self) -> &AtariDqnConfig {
        &self.cfg
    }
    /// The online network.
    pub fn q(&self) -> &NatureCnn {
        &self.online
    }
    /// The online network, keeping it when the learner is done.
    pub fn into_q(self) -> NatureCnn {
        self.online
    }
    /// The online network, mutably (to load a checkpoint).
    pub fn q_mut(&mut self) -> &mut NatureCnn {
        &mut self.online
    }
    /// Updates done.
    pub fn updates(&self) -> usize {
        self.updates
    }
    /// One DDQN step on `batch`; the Huber loss.
    pub fn update(&mut self, batch: &AtariBatch) -> Result<f32> {
        let (b, n) = (batch.size, self.online.output_dim());
        // Double-Q target, outside the graph: online picks a', target values it.
        self.online.predict(&batch.next, b, &mut self.next_online, &mut self.ws);
        self.target.predict(&batch.next, b, &mut self.next_target, &mut self.ws);
        let y = double_q_targets(
            &self.next_online,
            &self.next_target,
            &batch.rewards,
            &batch.terminated,
            self.cfg.gamma,
            n,
        );

        let (pixels, extra) = self.online.inputs(&batch.obs, b)?;
        let actions = Tensor::from_slice(&batch.actions, (b, 1), &Device::Cpu)?;
        let y = Tensor::from_vec(y, b, &Device::Cpu)?;
        let q_sa = self.online.forward_t(&pixels, extra.as_ref())?.gather(&actions, 1)?.squeeze(1)?;
        let loss = candle_nn::loss::huber(&q_sa, &y, 1.0)?;
        let mut grads = loss.backward()?;
        if let Some(max_norm) = self.cfg.max_grad_norm {
            clip_grad_norm(&mut grads, &self.online.vars(), max_norm)?;
        }
        self.opt.step(&grads)?;
        self.updates += 1;
        if self.updates.is_multiple_of(self.cfg.target_update_every) {
            self.target.copy_from(&self.online)?;
        }
        Ok(loss.to_scalar::<f32>()?)
    }
}

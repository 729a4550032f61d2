//! Double DQN (van Hasselt, Guez & Silver 2016), CleanRL style: every hyperparameter in
//! [`DdqnConfig`] with its default, one update that reads top to bottom. One learner for
//! every network ([`Trainable`]): the MLP of the classic tasks and the Nature CNN of Atari.
//!
//! The target of a transition `(s, a, r, s', terminated)` is
//! `y = r + γ (1 − terminated) · Q_target(s', argmax_a' Q_online(s', a'))`:
//! the online network picks the next action, the target network values it. A truncated
//! transition keeps its true `s'` and bootstraps; only termination cuts the return.

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::{Deserialize, Serialize};

use super::replay::Batch;
use crate::env::Space;
use crate::error::{Result, check_finite, config_err};
use crate::limits;
use crate::nn::{Adam, Fused, Mlp, TileCode, Trainable, Workspace, fused};
use crate::rng::Rng;
use crate::stats::argmax;

/// How the target network follows the online one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum TargetUpdate {
    /// Copy the online weights every `every` gradient updates.
    Hard {
        /// Updates between copies.
        every: usize,
    },
    /// Polyak averaging `θ' ← τ θ + (1 − τ) θ'` after every update.
    Polyak {
        /// The mixing weight τ ∈ (0, 1].
        tau: f64,
    },
}

/// Double DQN hyperparameters. The defaults reached a greedy return of 500 on undelayed
/// CartPole within 1e5 steps for 5 of 5 seeds (see the README); [`DdqnConfig::atari`] holds
/// the Atari defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdqnConfig {
    /// Hidden layer widths of the MLP Q-network (the Nature CNN's layout is fixed).
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Replay buffer capacity, in transitions.
    pub buffer_size: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Discount factor γ; `None` takes the task's.
    pub gamma: Option<f64>,
    /// Environment steps before learning starts (actions are ε-greedy from the start).
    pub learning_starts: usize,
    /// Environment steps between gradient updates.
    pub train_freq: usize,
    /// Gradient updates each time training runs.
    pub gradient_steps: usize,
    /// Target network schedule.
    pub target_update: TargetUpdate,
    /// Huber loss threshold δ (1.0 is PyTorch's `smooth_l1_loss`).
    pub huber_delta: f64,
    /// Clip the global gradient norm to this value (`None`: no clipping).
    pub max_grad_norm: Option<f64>,
    /// ε at the first step.
    pub start_epsilon: f64,
    /// ε after the decay.
    pub end_epsilon: f64,
    /// Fraction of the training steps over which ε decays linearly.
    pub exploration_fraction: f64,
    /// Learn from rewards clipped to their sign (evaluations report the raw return).
    pub clip_rewards: bool,
    /// How the MLP Q-network reads a vector state (`None`: the task's default,
    /// [`QFeatures::default_for`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<QFeatures>,
}

/// How an MLP Q-network reads the state: `"raw"` or `"tiles:T:B"` in a config.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum QFeatures {
    /// The state's own features: the coordinates of a vector, one-hot for a discrete state.
    Raw,
    /// A tile code of a bounded vector state ([`crate::nn::tiles`]).
    Tiles {
        /// Grids, each shifted by `1/tilings` of a cell.
        tilings: usize,
        /// Cells per axis of each grid.
        bins: usize,
    },
}

impl QFeatures {
    /// The registry's default for task `name` (raw for a task it does not list).
    pub fn default_for(name: &str) -> Self {
        match crate::envs::info(name).ok().and_then(|i| i.q_tiles) {
            Some((tilings, bins)) => Self::Tiles { tilings, bins },
            None => Self::Raw,
        }
    }

    /// The input code for states of `space`, followed by `rest` inputs passed through
    /// (AMDP's pending actions); `None` for raw features. Tiles need a box with finite
    /// bounds.
    pub fn code(self, space: &Space, rest: usize) -> Result<Option<TileCode>> {
        let Self::Tiles { tilings, bins } = self else { return Ok(None) };
        let Space::Box { low, high, .. } = space else {
            return Err(config_err(
                "ddqn.features",
                format!("tiles need a vector state; this task's is {space} (use \"raw\")"),
            ));
        };
        TileCode::new(low, high, tilings, bins, rest).map(Some).map_err(|e| config_err("ddqn.features", e))
    }
}

impl std::str::FromStr for QFeatures {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let bad = || {
            format!(
                "ddqn.features = '{s}' is not a Q-network input: use \"raw\" or \"tiles:TILINGS:BINS\" (e.g. \"tiles:4:10\")"
            )
        };
        if s == "raw" {
            return Ok(Self::Raw);
        }
        let rest = s.strip_prefix("tiles:").ok_or_else(bad)?;
        let (t, b) = rest.split_once(':').ok_or_else(bad)?;
        match (t.parse::<usize>(), b.parse::<usize>()) {
            (Ok(tilings), Ok(bins)) if tilings >= 1 && bins >= 1 => Ok(Self::Tiles { tilings, bins }),
            _ => Err(bad()),
        }
    }
}

impl TryFrom<String> for QFeatures {
    type Error = String;
    fn try_from(s: String) -> std::result::Result<Self, String> {
        s.parse()
    }
}

impl From<QFeatures> for String {
    fn from(f: QFeatures) -> String {
        f.to_string()
    }
}

impl std::fmt::Display for QFeatures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Raw => write!(f, "raw"),
            Self::Tiles { tilings, bins } => write!(f, "tiles:{tilings}:{bins}"),
        }
    }
}

impl Default for DdqnConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            learning_rate: 5e-4,
            buffer_size: 50_000,
            batch_size: 64,
            gamma: None,
            learning_starts: 1_000,
            train_freq: 1,
            gradient_steps: 1,
            target_update: TargetUpdate::Polyak { tau: 0.005 },
            huber_delta: 1.0,
            max_grad_norm: Some(10.0),
            start_epsilon: 1.0,
            end_epsilon: 0.02,
            exploration_fraction: 0.1,
            clip_rewards: false,
            features: None,
        }
    }
}

impl DdqnConfig {
    /// The Atari defaults. Derman et al.'s Atari settings: Adam at lr 1e-4, batch 32, a hard
    /// target update every 1,000 updates, ε linear from 1 to 0.01 over 10% of the steps,
    /// γ = 0.99, rewards clipped to their sign, Huber loss (δ = 1). The buffer (10,000
    /// transitions), the first update at 10,000 steps and an update every 4 steps are OpenAI
    /// Baselines' `deepq` Atari values (ours: the paper leaves them open).
    pub fn atari() -> Self {
        Self {
            learning_rate: 1e-4,
            buffer_size: 10_000,
            batch_size: 32,
            gamma: Some(0.99),
            learning_starts: 10_000,
            train_freq: 4,
            gradient_steps: 1,
            target_update: TargetUpdate::Hard { every: 1_000 },
            end_epsilon: 0.01,
            clip_rewards: true,
            ..Self::default()
        }
    }

    /// Checks every value's range, naming the offending key.
    pub fn validate(&self) -> Result<()> {
        let check = |ok: bool, key: &str, allowed: &str| if ok { Ok(()) } else { Err(config_err(key, allowed)) };
        check(
            !self.hidden.is_empty() && self.hidden.iter().all(|&h| h > 0),
            "ddqn.hidden",
            "must be non-empty widths > 0",
        )?;
        limits::check_widths("ddqn.hidden", &self.hidden)?;
        check(
            self.learning_rate > 0.0 && self.learning_rate.is_finite(),
            "ddqn.learning_rate",
            "must be finite and > 0",
        )?;
        check(self.buffer_size >= 1, "ddqn.buffer_size", "must be >= 1")?;
        limits::at_most("ddqn.buffer_size", self.buffer_size, limits::MAX_BUFFER)?;
        check(self.batch_size >= 1, "ddqn.batch_size", "must be >= 1")?;
        limits::at_most("ddqn.batch_size", self.batch_size, limits::MAX_BATCH)?;
        limits::at_most("ddqn.gradient_steps", self.gradient_steps, 10_000)?;
        check(self.gamma.is_none_or(|g| (0.0..=1.0).contains(&g)), "ddqn.gamma", "must be in [0, 1]")?;
        check(self.train_freq >= 1, "ddqn.train_freq", "must be >= 1")?;
        check(self.gradient_steps >= 1, "ddqn.gradient_steps", "must be >= 1")?;
        match self.target_update {
            TargetUpdate::Hard { every } => check(every >= 1, "ddqn.target_update.hard.every", "must be >= 1")?,
            TargetUpdate::Polyak { tau } => {
                check(tau > 0.0 && tau <= 1.0, "ddqn.target_update.polyak.tau", "must be in (0, 1]")?
            }
        }
        check(self.huber_delta > 0.0 && self.huber_delta.is_finite(), "ddqn.huber_delta", "must be finite and > 0")?;
        check(
            self.max_grad_norm.is_none_or(|g| g > 0.0 && g.is_finite()),
            "ddqn.max_grad_norm",
            "must be finite and > 0",
        )?;
        check_exploration("ddqn", self.start_epsilon, self.end_epsilon, self.exploration_fraction)
    }

    /// How the Q-network reads task `env`'s state: `features`, else the task's default.
    pub fn features_for(&self, env: &str) -> QFeatures {
        self.features.unwrap_or_else(|| QFeatures::default_for(env))
    }

    /// The linear ε schedule at environment step `step` of `total`.
    pub fn epsilon(&self, step: usize, total: usize) -> f64 {
        linear_epsilon(self.start_epsilon, self.end_epsilon, self.exploration_fraction, step, total)
    }
}

/// Which code trains the online network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// The network's fused trainer ([`crate::nn::Fused`]); the default.
    Fused,
    /// candle's autograd and `AdamW`: the reference the fused trainer is checked against.
    Candle,
}

/// The optimiser of one backend, with its buffers (`T`: the fused trainer's tape).
enum Optimiser<T> {
    Candle(AdamW),
    Fused { adam: Adam, tape: T, dout: Vec<f32>, grads: Vec<f32> },
}

/// A Double DQN learner: online and target Q-networks and their optimiser.
pub struct Ddqn<N: Fused = Mlp> {
    cfg: DdqnConfig,
    gamma: f64,
    online: N,
    target: N,
    opt: Optimiser<N::Tape>,
    updates: usize,
    ws: Workspace,
    next_online: Vec<f32>,
    next_target: Vec<f32>,
}

impl Ddqn<Mlp> {
    /// A learner on MLPs of `cfg.hidden` widths for `input_dim` features and `n_actions`
    /// actions, discounting by `gamma` unless the config overrides it. Weights are drawn
    /// from `rng`, the online network's first.
    pub fn new(input_dim: usize, n_actions: usize, gamma: f64, cfg: DdqnConfig, rng: &mut Rng) -> Result<Self> {
        Self::coded(input_dim, None, n_actions, gamma, cfg, rng)
    }

    /// [`Ddqn::new`] on networks that read their input through `code` (raw when `None`;
    /// then its input width must be `input_dim`).
    pub fn coded(
        input_dim: usize,
        code: Option<TileCode>,
        n_actions: usize,
        gamma: f64,
        cfg: DdqnConfig,
        rng: &mut Rng,
    ) -> Result<Self> {
        cfg.validate()?;
        let online = q_network(input_dim, code.clone(), &cfg.hidden, n_actions, rng)?;
        let target = q_network(input_dim, code, &cfg.hidden, n_actions, rng)?;
        Self::from_networks(online, target, gamma, cfg)
    }
}

/// An MLP Q-network of `hidden` widths, on `input_dim` raw inputs or on their `code`.
pub fn q_network(
    input_dim: usize,
    code: Option<TileCode>,
    hidden: &[usize],
    n_actions: usize,
    rng: &mut Rng,
) -> Result<Mlp> {
    match code {
        Some(code) if code.input_dim() != input_dim => Err(config_err(
            "ddqn.features",
            format!("the tile code takes {} inputs, the network {input_dim}", code.input_dim()),
        )),
        Some(code) => Ok(Mlp::coded(code, hidden, n_actions, rng)?),
        None => Ok(Mlp::new(input_dim, hidden, n_actions, rng)?),
    }
}

impl<N: Trainable> Ddqn<N> {
    /// A learner over two networks of one shape; the target starts as a copy of `online`.
    /// It trains on the fused backend where the network has one.
    pub fn from_networks(online: N, target: N, gamma: f64, cfg: DdqnConfig) -> Result<Self> {
        Self::with_backend(online, target, gamma, cfg, Backend::Fused)
    }

    /// [`Ddqn::from_networks`] on a chosen backend.
    pub fn with_backend(online: N, mut target: N, gamma: f64, cfg: DdqnConfig, backend: Backend) -> Result<Self> {
        cfg.validate()?;
        target.copy_from(&online)?;
        let opt = match backend {
            Backend::Fused => Optimiser::Fused {
                adam: Adam::new(cfg.learning_rate, Fused::theta(&online).len()),
                tape: N::Tape::default(),
                dout: vec![],
                grads: vec![],
            },
            Backend::Candle => Optimiser::Candle(AdamW::new(
                online.vars(),
                ParamsAdamW { lr: cfg.learning_rate, weight_decay: 0.0, ..ParamsAdamW::default() },
            )?),
        };
        let gamma = cfg.gamma.unwrap_or(gamma);
        Ok(Self {
            cfg,
            gamma,
            online,
            target,
            opt,
            updates: 0,
            ws: Workspace::default(),
            next_online: vec![],
            next_target: vec![],
        })
    }

    /// The hyperparameters.
    pub fn config(&self) -> &DdqnConfig {
        &self.cfg
    }
    /// The discount in use.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }
    /// The online Q-network, `q(s, ·)`.
    pub fn q(&self) -> &N {
        &self.online
    }
    /// Mutable access to the online network (to load a checkpoint).
    pub fn q_mut(&mut self) -> &mut N {
        &mut self.online
    }
    /// The online network, keeping it when the learner is done.
    pub fn into_q(self) -> N {
        self.online
    }
    /// Gradient updates done so far.
    pub fn updates(&self) -> usize {
        self.updates
    }
    /// The backend that trains the online network.
    pub fn backend(&self) -> Backend {
        match self.opt {
            Optimiser::Candle(_) => Backend::Candle,
            Optimiser::Fused { .. } => Backend::Fused,
        }
    }

    /// One gradient step on a minibatch; returns the Huber loss before the step.
    pub fn update(&mut self, batch: &Batch) -> Result<f32> {
        let (b, n_actions) = (batch.size, self.online.output_dim());
        // Double-Q target, computed outside the graph: online picks, target evaluates.
        self.online.predict(&batch.next, b, &mut self.next_online, &mut self.ws);
        self.target.predict(&batch.next, b, &mut self.next_target, &mut self.ws);
        let y = double_q_targets(
            &self.next_online,
            &self.next_target,
            &batch.rewards,
            &batch.terminated,
            self.gamma,
            n_actions,
        );

        let value = match &mut self.opt {
            Optimiser::Candle(opt) => candle_step(&mut self.online, opt, batch, y, &self.cfg)?,
            Optimiser::Fused { adam, tape, dout, grads } => {
                let net = &mut self.online;
                let q = Fused::forward_tape(net, &batch.obs, b, tape);
                let value = huber_grad(q, &batch.actions, &y, n_actions, self.cfg.huber_delta, dout);
                check_finite(value as f64, "q", "the Huber loss")?;
                Fused::backward(net, tape, dout, grads);
                if let Some(max_norm) = self.cfg.max_grad_norm {
                    fused::clip_global_norm(grads, max_norm);
                }
                // A clone of the pool's handle (an `Arc`), since the step borrows `net`.
                let workers = Fused::workers(net).cloned();
                Fused::update_theta(net, |theta| adam.step_on(workers.as_ref(), theta, grads));
                value
            }
        };

        self.updates += 1;
        match self.cfg.target_update {
            TargetUpdate::Hard { every } if self.updates.is_multiple_of(every) => {
                self.target.copy_from(&self.online)?
            }
            TargetUpdate::Hard { .. } => {}
            TargetUpdate::Polyak { tau } => self.target.polyak_from(&self.online, tau)?,
        }
        Ok(value)
    }
}

/// One step through candle's graph: `q(s, a)`, the Huber loss, autograd, clipping, AdamW.
fn candle_step<N: Trainable>(
    online: &mut N,
    opt: &mut AdamW,
    batch: &Batch,
    y: Vec<f32>,
    cfg: &DdqnConfig,
) -> Result<f32> {
    let b = batch.size;
    let actions = Tensor::from_slice(&batch.actions, (b, 1), &Device::Cpu)?;
    let y = Tensor::from_vec(y, b, &Device::Cpu)?;
    let q_sa = online.forward_rows(&batch.obs, b)?.gather(&actions, 1)?.squeeze(1)?;
    let loss = candle_nn::loss::huber(&q_sa, &y, cfg.huber_delta)?;
    // A non-finite loss poisons every weight at the next step: stop here, named.
    let value = loss.to_scalar::<f32>()?;
    check_finite(value as f64, "q", "the Huber loss")?;
    let mut grads = loss.backward()?;
    if let Some(max_norm) = cfg.max_grad_norm {
        clip_grad_norm(&mut grads, &online.vars(), max_norm)?;
    }
    opt.step(&grads)?;
    online.after_update()?;
    Ok(value)
}

/// The mean Huber loss of `q(s_i, a_i)` against `y_i`, as `candle_nn::loss::huber`
/// computes it, and its gradient with respect to every output of `q` (`rows × n_actions`,
/// zero off the taken actions) in `dout`.
pub fn huber_grad(q: &[f32], actions: &[u32], y: &[f32], n_actions: usize, delta: f64, dout: &mut Vec<f32>) -> f32 {
    let (rows, delta) = (y.len(), delta as f32);
    dout.clear();
    dout.resize(q.len(), 0.0);
    let mut loss = 0.0f32;
    for (i, (&a, &y)) in actions.iter().zip(y).enumerate() {
        let k = i * n_actions + a as usize;
        let d = q[k] - y;
        let (l, g) = if d.abs() <= delta {
            (0.5 * d * d, d)
        } else {
            (delta * d.abs() - 0.5 * delta * delta, delta * d.signum())
        };
        loss += l;
        dout[k] = g / rows as f32;
    }
    loss / rows as f32
}

/// The double-Q targets `y_i = r_i + γ (1 − terminated_i) Q_target(s'_i, argmax_a Q_online(s'_i, a))`
/// from both networks' rows of `n_actions` values at the next states.
pub fn double_q_targets(
    next_online: &[f32],
    next_target: &[f32],
    rewards: &[f32],
    terminated: &[f32],
    gamma: f64,
    n_actions: usize,
) -> Vec<f32> {
    next_online
        .chunks_exact(n_actions)
        .zip(next_target.chunks_exact(n_actions))
        .zip(rewards.iter().zip(terminated))
        .map(|((online, target), (&r, &done))| r + gamma as f32 * (1.0 - done) * target[argmax(online)])
        .collect()
}

/// Checks an ε schedule's settings, naming the keys under `prefix`.
pub fn check_exploration(prefix: &str, start: f64, end: f64, fraction: f64) -> Result<()> {
    for (key, v) in [("start_epsilon", start), ("end_epsilon", end)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(config_err(&format!("{prefix}.{key}"), "must be in [0, 1]"));
        }
    }
    if !(fraction > 0.0 && fraction <= 1.0) {
        return Err(config_err(&format!("{prefix}.exploration_fraction"), "must be in (0, 1]"));
    }
    Ok(())
}

/// ε after `step` of `total` steps: linear from `start` to `end` over the first `fraction`
/// of the steps, then `end`.
pub fn linear_epsilon(start: f64, end: f64, fraction: f64, step: usize, total: usize) -> f64 {
    let horizon = (fraction * total as f64).max(1.0);
    let frac = (step as f64 / horizon).min(1.0);
    start + frac * (end - start)
}

/// Scales the gradients of `vars` so their global L2 norm is at most `max_norm`.
pub fn clip_grad_norm(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    max_norm: f64,
) -> Result<()> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(())
}

//! The undelayed `q*` (the `train-q` command): the one training loop at d = 0, evaluated
//! by greedy episodes without delay.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{CurveRow, RunDir, RunSummary, Schedule, training_loop};
use crate::agent::{Agent, AgentSpec, ModelKind};
use crate::env::{DelayConfig, Delayed, Env, Task};
use crate::envs;
use crate::error::{Result, config_err};
use crate::eval::EvalResult;
use crate::model::GaussianConfig;
use crate::nn::{Mlp, Network, Trainable, Workspace};
use crate::policy::{Method, SmbsConfig};
use crate::q::DdqnConfig;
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
    /// The config with the Q-network's input made explicit, as [`super::TrainConfig::resolved`]
    /// does: what `train-q` writes, so a reader never guesses it from today's default.
    pub fn resolved(&self) -> Self {
        let mut cfg = self.clone();
        cfg.ddqn.features = Some(self.ddqn.features_for(&self.env));
        cfg
    }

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
        crate::limits::at_most("steps", self.steps, crate::limits::MAX_STEPS)?;
        if i64::try_from(self.seed).is_err() {
            return Err(config_err(
                "seed",
                format!("{} is above {} (a config file's integers are 64-bit signed)", self.seed, i64::MAX),
            ));
        }
        crate::limits::at_most("eval_episodes", self.eval_episodes, crate::limits::MAX_EPISODES)?;
        self.ddqn.validate()?;
        let task = envs::make_task(&self.env, Some(self.r))?;
        self.ddqn.features_for(&self.env).code(&task.observation_space(), 0)?;
        let as_run = super::TrainConfig {
            env: self.env.clone(),
            r: Some(self.r),
            delay: crate::env::DelayProcess::Constant(0),
            method: Method::Oblivious,
            ddqn: self.ddqn.clone(),
            ..super::TrainConfig::default()
        };
        let (bytes, key) = as_run.memory_estimate(task.as_ref());
        crate::limits::check_memory(bytes, key)
    }
}

/// The result of a run.
pub struct TrainQOutcome {
    /// The learner (an oblivious agent at delay 0), with the best evaluated weights loaded.
    pub agent: Agent,
    /// Every evaluation.
    pub curve: Vec<CurveRow>,
    /// What `summary.json` holds.
    pub summary: RunSummary,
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
    /// Steps run, over all episodes.
    pub steps: usize,
    /// Total reward over the steps.
    pub total_reward: f64,
}

impl From<EvalStats> for EvalResult {
    fn from(e: EvalStats) -> Self {
        EvalResult {
            mean_return: e.mean_return,
            mean_discounted: e.mean_discounted,
            reward_per_step: e.total_reward / e.steps.max(1) as f64,
            episodes: e.episodes,
            steps: e.steps,
            // Undelayed: there is no fill.
            fill_decided: 0,
        }
    }
}

/// Runs `episodes` greedy episodes of `q` on `task` (undelayed), seeded from `seed`.
pub fn evaluate_greedy(q: &Mlp, task: &Arc<dyn Task>, episodes: usize, seed: u64) -> Result<EvalStats> {
    let mut env = crate::env::wrap(task.clone());
    let (gamma, mut steps, mut total_reward) = (task.gamma(), 0, 0.0);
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
            (steps, total_reward) = (steps + 1, total_reward + step.reward);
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
    Ok(EvalStats { mean_return, std_return, mean_discounted, episodes, steps, total_reward })
}

/// Trains a Double DQN on the undelayed task: the training loop at d = 0 with the oblivious
/// agent (greedy on the state it sees, which at d = 0 is the current one) and no model.
/// With `out`, writes the run directory's best checkpoint (`q.safetensors`) and
/// `curve.csv` after every evaluation, then `summary.json`.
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
    let spec = AgentSpec {
        method: Method::Oblivious,
        delay: 0,
        amdp_slots: 0,
        amdp_actions: crate::policy::AmdpActions::OneHot,
        delays: DelayConfig::constant(0),
        model: ModelKind::Auto,
        smbs: SmbsConfig::default(),
        ddqn: cfg.ddqn.clone(),
        gaussian: GaussianConfig::default(),
        max_amdp_states: 0,
        model_batch_size: 1,
    };
    let mut agent = Agent::new(task.clone(), spec, &mut seeded(cfg.seed, Stream::Init))?;
    let mut env = Delayed::new(crate::env::wrap(task.clone()), DelayConfig::constant(0))?;
    let schedule = Schedule::q_only(cfg.steps, cfg.ddqn.clone(), cfg.eval_every);
    let mut evaluate = |agent: &mut Agent, _: usize| -> Result<EvalResult> {
        let q = agent.ddqn().ok_or_else(|| config_err("method", "train-q needs a Q-network"))?.q();
        Ok(evaluate_greedy(q, &task, cfg.eval_episodes, cfg.seed)?.into())
    };
    let dir = out.map(RunDir::open);
    let outcome = training_loop::run(
        &mut agent,
        &mut env,
        &schedule,
        cfg.seed,
        dir.as_ref(),
        progress,
        &mut evaluate,
        &mut |_, _| Ok(()),
    )?;
    let updates = agent.ddqn().map_or(0, |q| q.updates());
    let summary = RunSummary::of_run(&cfg.env, cfg.r, 0, Method::Oblivious, cfg.seed)
        .with_loop(cfg.steps, &outcome, updates, start);
    if let Some(dir) = &dir {
        dir.write_summary(&summary)?;
    }
    Ok(TrainQOutcome { agent, curve: outcome.curve, summary })
}

/// Reads a `train-q` run directory: its config and the best `q*` network.
pub fn load_q(dir: &Path) -> Result<(TrainQConfig, Mlp)> {
    if RunDir::open(dir).finished_summary()?.eval.is_some() {
        return Err(config_err(
            "dir",
            format!("{} is a run of `delayrl train`: evaluate it with `delayrl eval`", dir.display()),
        ));
    }
    let mut cfg: TrainQConfig = RunDir::open(dir).read_config()?;
    // As in `load_run`: a config written without `ddqn.features` trained raw networks.
    let features = *cfg.ddqn.features.get_or_insert(crate::q::QFeatures::Raw);
    cfg.validate()?;
    let task = envs::make_task(&cfg.env, Some(cfg.r))?;
    let space = task.observation_space();
    let mut q = crate::q::q_network(
        space.feature_dim(),
        features.code(&space, 0)?,
        &cfg.ddqn.hidden,
        task.num_actions(),
        &mut seeded(0, Stream::Init),
    )?;
    q.load(&RunDir::open(dir).file("q.safetensors"))?;
    Ok((cfg, q))
}

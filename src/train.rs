//! Algorithm 2: training a delayed agent in the delayed environment, with periodic
//! evaluation and the best policy kept, then the protocol's final evaluation.
//!
//! The loop, line by line as in the paper's Algorithm 2 (with DESIGN.md's interleaving):
//! act with the method's own policy plus ε-greedy; step the delayed environment; store
//! the undelayed transition that just became observable; update `q*` (and the Gaussian
//! model) on the configured schedule; evaluate every `eval_every` steps and keep the best.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::agent::{Agent, AgentSpec, Method, ModelKind};
use crate::env::{DelayConfig, Delayed, QueueFill, Task};
use crate::envs;
use crate::error::{Result, config_err};
use crate::eval::{EvalResult, evaluate};
use crate::io;
use crate::model::GaussianConfig;
use crate::policy::SmbsConfig;
use crate::q::DdqnConfig;
use crate::rng::{RngExt, Stream, seeded};

/// Which evaluation statistic picks the best checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectBy {
    /// Mean undiscounted episode return (the paper's "highest average reward").
    Return,
    /// Mean discounted episode return.
    Discounted,
}

/// One training run. Every key has a default; a TOML file sets any of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Task name.
    pub env: String,
    /// The task's randomness parameter (`None`: the task's default).
    pub r: Option<f64>,
    /// Delay `d` in steps.
    pub delay: usize,
    /// How the pending actions are filled at reset.
    pub fill: QueueFill,
    /// The method.
    pub method: Method,
    /// Seed.
    pub seed: u64,
    /// Agent steps of training in the delayed environment.
    pub steps: usize,
    /// Steps between evaluations.
    pub eval_every: usize,
    /// Agent steps per periodic evaluation.
    pub eval_steps: usize,
    /// Agent steps of the final evaluation of the best policy.
    pub final_eval_steps: usize,
    /// The statistic that picks the best checkpoint.
    pub select_by: SelectBy,
    /// The model `μ`.
    pub model: ModelKind,
    /// Steps between Gaussian-model updates.
    pub model_train_freq: usize,
    /// Minibatch of a Gaussian-model update.
    pub model_batch_size: usize,
    /// Steps between exact-belief table refreshes from the learned counts.
    pub belief_refresh: usize,
    /// Refuse the optimal AMDP above this many augmented states.
    pub max_amdp_states: usize,
    /// SMBS.
    pub smbs: SmbsConfig,
    /// The Q-learner (undelayed `q*`, or the AMDP's network).
    pub ddqn: DdqnConfig,
    /// The Gaussian model.
    pub gaussian: GaussianConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            env: "frozen-lake".into(),
            r: None,
            delay: 5,
            fill: QueueFill::Random,
            method: Method::Smbs,
            seed: 0,
            steps: 100_000,
            eval_every: 10_000,
            eval_steps: 2_000,
            final_eval_steps: 10_000,
            select_by: SelectBy::Return,
            model: ModelKind::Auto,
            model_train_freq: 1,
            model_batch_size: 64,
            belief_refresh: 1_000,
            max_amdp_states: 5_000_000,
            smbs: SmbsConfig::default(),
            ddqn: DdqnConfig::default(),
            gaussian: GaussianConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Parses a TOML config; unknown keys are errors naming the key.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        toml::from_str(text)
            .map_err(|e| crate::error::Error::Config(format!("{origin}: {}", e.message().replace('\n', " "))))
    }

    /// The task, with `r` resolved.
    pub fn task(&self) -> Result<Arc<dyn Task>> {
        Ok(envs::make_task(&self.env, self.r)?)
    }

    /// The config with `r` made explicit.
    pub fn resolved(&self) -> Result<Self> {
        let r = self.r.unwrap_or(envs::info(&self.env)?.default);
        Ok(Self { r: Some(r), ..self.clone() })
    }

    /// The delay settings.
    pub fn delay_config(&self) -> DelayConfig {
        DelayConfig::constant(self.delay).with_fill(self.fill)
    }

    /// The agent this config builds.
    pub fn agent_spec(&self) -> AgentSpec {
        AgentSpec {
            method: self.method,
            delay: self.delay,
            model: self.model,
            smbs: self.smbs.clone(),
            ddqn: self.ddqn.clone(),
            gaussian: self.gaussian.clone(),
            max_amdp_states: self.max_amdp_states,
        }
    }

    /// Checks every value, naming the offending key and the allowed range. Builds the agent
    /// once so model/task mismatches surface here too.
    pub fn validate(&self) -> Result<()> {
        let task = self.task()?;
        if matches!(task.observation_space(), crate::env::Space::Image { .. }) {
            return Err(config_err(
                "env",
                "Atari games train with the Nature CNN: use `delayrl reproduce --only atari` (this command's networks are MLPs)",
            ));
        }
        if self.delay > 1000 {
            return Err(config_err("delay", "must be in 0..=1000"));
        }
        if let QueueFill::Fixed(k) = self.fill {
            if k >= task.num_actions() {
                return Err(config_err(
                    "fill",
                    format!("fixed action {k} is out of range 0..={}", task.num_actions() - 1),
                ));
            }
        }
        for (key, v) in [
            ("steps", self.steps),
            ("eval_every", self.eval_every),
            ("eval_steps", self.eval_steps),
            ("final_eval_steps", self.final_eval_steps),
            ("model_train_freq", self.model_train_freq),
            ("model_batch_size", self.model_batch_size),
            ("belief_refresh", self.belief_refresh),
        ] {
            if v == 0 {
                return Err(config_err(key, "must be >= 1"));
            }
        }
        // Building the agent checks the method against the task (and solves nothing big:
        // the optimal AMDP's size is checked before it is solved).
        if self.method != Method::OptimalAmdp {
            Agent::new(task, self.agent_spec(), &mut seeded(0, Stream::Init))?;
        } else {
            let table = task.table().ok_or_else(|| config_err("method", "optimal-amdp needs a tabular task"))?;
            let size = (table.n_actions() as f64).powi(self.delay as i32) * table.n_states() as f64;
            if size > self.max_amdp_states as f64 {
                return Err(config_err(
                    "max_amdp_states",
                    format!(
                        "the optimal AMDP needs {size} augmented states, above the limit of {}",
                        self.max_amdp_states
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One evaluation during training.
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
}

/// What `summary.json` holds: the protocol's numbers for one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Task.
    pub env: String,
    /// Its randomness parameter.
    pub r: f64,
    /// Delay.
    pub delay: usize,
    /// Method.
    pub method: Method,
    /// Seed.
    pub seed: u64,
    /// Training steps.
    pub steps: usize,
    /// Step of the best checkpoint (0 for methods that do not learn).
    pub best_step: usize,
    /// The final evaluation of the best policy.
    pub eval: EvalResult,
    /// Wall time of the run in seconds.
    pub wall_s: f64,
    /// Training steps per second.
    pub train_steps_per_sec: f64,
    /// Decisions per second during the final evaluation.
    pub decisions_per_sec: f64,
}

/// The outcome of [`train`].
pub struct TrainOutcome {
    /// The agent, with the best policy loaded.
    pub agent: Agent,
    /// Every periodic evaluation.
    pub curve: Vec<CurveRow>,
    /// The summary.
    pub summary: RunSummary,
}

/// Whether `a` beats `b`; ties on the chosen statistic fall to the other one, so on Frozen
/// Lake, where many checkpoints reach the goal every time, the faster one is kept.
fn better(a: &EvalResult, b: &EvalResult, by: SelectBy) -> bool {
    let (ka, kb) = match by {
        SelectBy::Return => ((a.mean_return, a.mean_discounted), (b.mean_return, b.mean_discounted)),
        SelectBy::Discounted => ((a.mean_discounted, a.mean_return), (b.mean_discounted, b.mean_return)),
    };
    ka > kb
}

/// Trains one run. With `out`, writes `curve.csv` after every evaluation, the best
/// checkpoint whenever it improves, and `summary.json` last — so a run directory with a
/// summary is complete, and one without is redone by a sweep.
pub fn train(cfg: &TrainConfig, out: Option<&Path>, progress: &indicatif::ProgressBar) -> Result<TrainOutcome> {
    train_with(cfg, out, progress, &mut |_, _| Ok(()))
}

/// [`train`], calling `on_eval(step, &agent)` after every periodic evaluation (before the
/// best policy is restored), e.g. to record Q snapshots.
pub fn train_with(
    cfg: &TrainConfig,
    out: Option<&Path>,
    progress: &indicatif::ProgressBar,
    on_eval: &mut dyn FnMut(usize, &Agent) -> Result<()>,
) -> Result<TrainOutcome> {
    cfg.validate()?;
    let cfg = cfg.resolved()?;
    let start = Instant::now();
    let task = cfg.task()?;
    let n_actions = task.num_actions();
    let mut agent = Agent::new(task.clone(), cfg.agent_spec(), &mut seeded(cfg.seed, Stream::Init))?;
    let mut env = Delayed::new(crate::env::wrap(task.clone()), cfg.delay_config())?;
    let mut explore_rng = seeded(cfg.seed, Stream::Policy);
    let mut plan_rng = seeded(cfg.seed, Stream::Planning);
    let mut replay_rng = seeded(cfg.seed, Stream::Replay);
    // Evaluation episodes come from their own seed, the same for every checkpoint.
    let eval_seed = cfg.seed.wrapping_add(1_000_003);

    let mut curve: Vec<CurveRow> = vec![];
    let mut best: Option<(EvalResult, usize, crate::agent::Snapshot)> = None;
    let train_steps = if cfg.method.learns() { cfg.steps } else { 0 };
    let train_start = Instant::now();
    let mut info = env.reset(Some(cfg.seed));
    for step in 0..train_steps {
        // Act with the method's own policy, plus ε-greedy (Algorithm 2, line 7).
        let epsilon = cfg.ddqn.epsilon(step, cfg.steps);
        let action = if explore_rng.random::<f64>() < epsilon {
            explore_rng.random_range(0..n_actions)
        } else {
            agent.act(&info, &mut plan_rng)?
        };
        // Step; the undelayed transition (s_{t-d}, a_{t-d}, r_{t-d}, s_{t-d+1}) arrives now (line 8-9).
        let out_step = env.step(action)?;
        agent.observe(&info, action, &out_step.state, &out_step.transition)?;
        info = if out_step.terminated || out_step.truncated { env.reset(None) } else { out_step.state };

        // Interleaved updates of q and μ.
        if step >= cfg.ddqn.learning_starts {
            if step % cfg.ddqn.train_freq == 0 {
                for _ in 0..cfg.ddqn.gradient_steps {
                    agent.train_q(&mut replay_rng)?;
                }
            }
            if step % cfg.model_train_freq == 0 {
                agent.train_model(cfg.model_batch_size, &mut replay_rng)?;
            }
        }
        if (step + 1) % cfg.belief_refresh == 0 {
            agent.refresh_belief()?;
        }

        // Evaluate periodically and keep the best policy.
        if (step + 1) % cfg.eval_every == 0 || step + 1 == train_steps {
            agent.refresh_belief()?;
            let eval = evaluate(&mut agent, &task, cfg.delay_config(), cfg.eval_steps, eval_seed)?;
            curve.push(CurveRow {
                step: step + 1,
                mean_return: eval.mean_return,
                mean_discounted: eval.mean_discounted,
                reward_per_step: eval.reward_per_step,
                episodes: eval.episodes,
                epsilon,
            });
            if best.as_ref().is_none_or(|(b, _, _)| better(&eval, b, cfg.select_by)) {
                best = Some((eval, step + 1, agent.snapshot()?));
                if let Some(dir) = out {
                    agent.save(dir)?;
                }
            }
            if let Some(dir) = out {
                io::write_csv(&dir.join("curve.csv"), &curve)?;
            }
            on_eval(step + 1, &agent)?;
            progress.set_message(format!(
                "eval {:.2}, best {:.2}",
                eval.mean_return,
                best.as_ref().map_or(f64::NAN, |b| b.0.mean_return)
            ));
        }
        progress.inc(1);
    }
    let train_s = train_start.elapsed().as_secs_f64();
    let best_step = match &best {
        Some((_, step, snap)) => {
            agent.restore(snap)?;
            *step
        }
        None => 0,
    };

    // The protocol's final evaluation of the best policy.
    let final_start = Instant::now();
    let eval = evaluate(&mut agent, &task, cfg.delay_config(), cfg.final_eval_steps, eval_seed.wrapping_add(1))?;
    let final_s = final_start.elapsed().as_secs_f64();
    let summary = RunSummary {
        env: cfg.env.clone(),
        r: cfg.r.expect("resolved"),
        delay: cfg.delay,
        method: cfg.method,
        seed: cfg.seed,
        steps: train_steps,
        best_step,
        eval,
        wall_s: start.elapsed().as_secs_f64(),
        train_steps_per_sec: if train_steps > 0 { train_steps as f64 / train_s } else { 0.0 },
        decisions_per_sec: cfg.final_eval_steps as f64 / final_s,
    };
    if let Some(dir) = out {
        if curve.is_empty() {
            io::write_csv::<CurveRow>(&dir.join("curve.csv"), &[])?;
        }
        io::write_json(&dir.join("summary.json"), &summary)?;
    }
    Ok(TrainOutcome { agent, curve, summary })
}

/// Rebuilds a run's agent from its directory (config and best checkpoint).
pub fn load_run(dir: &Path) -> Result<(TrainConfig, Agent)> {
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| crate::error::Error::Io { path: path.display().to_string(), err: e })?;
    let cfg = TrainConfig::from_toml(&text, &path.display().to_string())?;
    cfg.validate()?;
    let mut agent = Agent::new(cfg.task()?, cfg.agent_spec(), &mut seeded(cfg.seed, Stream::Init))?;
    agent.load(dir)?;
    Ok((cfg, agent))
}

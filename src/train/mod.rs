//! Training: Algorithm 2 for a delayed agent ([`train`]), the undelayed `q*`
//! ([`q_star`], the `train-q` command) and the Atari networks (`atari`, feature `atari`),
//! all through the one [`training_loop`] and into one [`RunDir`] layout.
//!
//! [`train`] runs the loop with the delayed agent of a [`TrainConfig`], evaluating by the
//! protocol (docs/design.md §4) every `eval_every` steps and keeping the best policy, then
//! evaluates the best policy once more for `final_eval_steps` steps.

#[cfg(feature = "atari")]
pub mod atari;
pub mod q_error;
pub mod q_star;
mod run_dir;
pub mod training_loop;

pub use run_dir::RunDir;
pub use training_loop::{CurveRow, Learner, LoopOutcome, Schedule, SelectBy};

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::agent::{Agent, AgentSpec, ModelKind, Snapshot};
use crate::env::{AugmentedState, DelayConfig, DelayProcess, Delayed, DelayedStep, QueueFill, Task, Timestamps};
use crate::envs;
use crate::error::{Result, config_err};
use crate::eval::EvalResult;
use crate::limits;
use crate::model::GaussianConfig;
use crate::policy::{AmdpActions, Method, SmbsConfig};
use crate::q::DdqnConfig;
use crate::rng::{Rng, Stream, seeded};

/// One training run. Every key has a default; a TOML file sets any of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Task name.
    pub env: String,
    /// The task's randomness parameter (`None`: the task's default).
    pub r: Option<f64>,
    /// Delay `d` in steps (`delay = 5`), or a random observation delay as a string
    /// (`delay = "uniform:3:7"`; the forms are in `env::delay_process`). A constant delay is
    /// the same whichever side it is on, so a constant one goes on the action side as
    /// before.
    pub delay: DelayProcess,
    /// A delay of the actions on their way to the environment (default 0), in the same
    /// forms.
    #[serde(skip_serializing_if = "is_zero_delay")]
    pub action_delay: DelayProcess,
    /// Whether the agent is told each observation's timestamp under a random delay.
    #[serde(skip_serializing_if = "is_revealed")]
    pub timestamps: Timestamps,
    /// AMDP's action slots: the largest number of pending actions its network takes
    /// (default: the largest delay of this config). Set it above the training delay to
    /// evaluate the network under longer delays.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub amdp_slots: Option<usize>,
    /// How AMDP's network reads each pending action: `one-hot` (default) or `index`
    /// ([`AmdpActions`]). Left out of a written config at its default, so that the runs
    /// made before the key existed keep their hashes.
    #[serde(skip_serializing_if = "is_one_hot")]
    pub amdp_actions: AmdpActions,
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
            delay: DelayProcess::Constant(5),
            action_delay: DelayProcess::Constant(0),
            timestamps: Timestamps::Revealed,
            amdp_slots: None,
            amdp_actions: AmdpActions::OneHot,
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
        toml::from_str(text).map_err(|e| {
            let message = e.message().replace('\n', " ");
            match e.span().and_then(|span| key_at(text, span.start)) {
                // A bad value (an unknown name, a wrong type) names its key; toml's message
                // alone does not.
                Some(key) if !message.contains(&format!("`{key}`")) => config_err(origin, format!("{key}: {message}")),
                _ => config_err(origin, message),
            }
        })
    }

    /// The task, with `r` resolved.
    pub fn task(&self) -> Result<Arc<dyn Task>> {
        Ok(envs::make_task(&self.env, self.r)?)
    }

    /// The config with `r` made explicit, and the Q-networks' input where the task's
    /// default is not the raw state (so a run's hash changes with that default; the raw
    /// default stays implicit, as configs written before `ddqn.features` existed have it).
    pub fn resolved(&self) -> Result<Self> {
        let info = envs::info(&self.env)?;
        let r = self.r.unwrap_or(info.default);
        let mut ddqn = self.ddqn.clone();
        if info.q_tiles.is_some() {
            ddqn.features = Some(ddqn.features_for(&self.env));
        }
        Ok(Self { r: Some(r), ddqn, ..self.clone() })
    }

    /// The delay settings.
    pub fn delay_config(&self) -> DelayConfig {
        DelayConfig::of(self.delay.clone(), self.action_delay.clone(), self.timestamps).with_fill(self.fill)
    }

    /// The largest total delay, the most pending actions an agent can hold; the `delay`
    /// of the run's summary.
    pub fn max_delay(&self) -> usize {
        self.delay_config().total()
    }

    /// AMDP's action slots.
    pub fn slots(&self) -> usize {
        self.amdp_slots.unwrap_or(0).max(self.max_delay())
    }

    /// The agent this config builds.
    pub fn agent_spec(&self) -> AgentSpec {
        AgentSpec {
            method: self.method,
            delay: self.max_delay(),
            amdp_slots: self.slots(),
            amdp_actions: self.amdp_actions,
            delays: self.delay_config(),
            model: self.model,
            smbs: self.smbs.clone(),
            ddqn: self.ddqn.clone(),
            gaussian: self.gaussian.clone(),
            max_amdp_states: self.max_amdp_states,
            model_batch_size: self.model_batch_size,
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
        limits::at_most("delay", self.max_delay(), limits::MAX_DELAY)?;
        if let Some(slots) = self.amdp_slots {
            limits::at_most("amdp_slots", slots, limits::MAX_DELAY)?;
            if self.method != Method::Amdp {
                return Err(config_err("amdp_slots", format!("applies to method amdp only, not {}", self.method)));
            }
            if slots < self.max_delay() {
                return Err(config_err(
                    "amdp_slots",
                    format!(
                        "{slots} is below the largest delay {}: AMDP needs a slot for every pending action",
                        self.max_delay()
                    ),
                ));
            }
        }
        if self.amdp_actions != AmdpActions::OneHot && self.method != Method::Amdp {
            return Err(config_err("amdp_actions", format!("applies to method amdp only, not {}", self.method)));
        }
        for (key, v) in [
            ("steps", self.steps),
            ("eval_every", self.eval_every),
            ("eval_steps", self.eval_steps),
            ("final_eval_steps", self.final_eval_steps),
        ] {
            limits::at_most(key, v, limits::MAX_STEPS)?;
        }
        limits::at_most("model_batch_size", self.model_batch_size, limits::MAX_BATCH)?;
        if let QueueFill::Fixed(k) = self.fill
            && k >= task.num_actions()
        {
            return Err(config_err("fill", format!("fixed action {k} is out of range 0..={}", task.num_actions() - 1)));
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
        self.agent_spec().validate(task.as_ref())?;
        let (bytes, key) = self.memory_estimate(task.as_ref());
        limits::check_memory(bytes, key)
    }

    /// Estimated peak memory of the run in bytes, and the key of its largest part: the
    /// replay buffer, the Q-networks (online, target, Adam's two moments, the inference
    /// copy), the Gaussian model, a minibatch's activations, and SMBS's paths.
    pub fn memory_estimate(&self, task: &dyn Task) -> (f64, &'static str) {
        let space = task.observation_space();
        let (dim, n) = (space.feature_dim() as f64, task.num_actions() as f64);
        let q_dim = self.agent_spec().q_dim(task) as f64;
        // The stored transitions are raw; the first layer is as wide as the input code.
        let code = self.agent_spec().q_code(task).ok().flatten();
        let net_dim = code.map_or(q_dim, |c| c.feature_dim() as f64);
        let learns = self.method.learns();
        let q = &self.ddqn;
        let widest = |h: &[usize]| h.iter().copied().max().unwrap_or(0) as f64;
        let f = 4.0; // bytes per f32
        let parts = [
            (if learns { q.buffer_size as f64 * (2.0 * q_dim + 3.0) * f } else { 0.0 }, "ddqn.buffer_size"),
            (
                if learns { 5.0 * f * limits::mlp_params(net_dim as usize, &q.hidden, n as usize) } else { 0.0 },
                "ddqn.hidden",
            ),
            (
                if learns {
                    6.0 * f * q.batch_size as f64 * (q_dim + q.hidden.iter().sum::<usize>() as f64)
                } else {
                    0.0
                },
                "ddqn.batch_size",
            ),
            (
                if self.method.uses_model() && dim > 0.0 {
                    let g = &self.gaussian;
                    5.0 * f * limits::mlp_params(dim as usize + n as usize, &g.hidden, 2 * dim as usize + 1)
                        + 6.0 * f * self.model_batch_size as f64 * (dim + n + g.hidden.iter().sum::<usize>() as f64)
                } else {
                    0.0
                },
                "gaussian.hidden",
            ),
            (
                if self.method == Method::Smbs {
                    3.0 * f * self.smbs.m as f64 * (q_dim + widest(&q.hidden).max(widest(&self.gaussian.hidden)))
                } else {
                    0.0
                },
                "smbs.m",
            ),
        ];
        let total = parts.iter().map(|p| p.0).sum();
        let key = parts.iter().max_by(|a, b| a.0.total_cmp(&b.0)).map_or("ddqn", |p| p.1);
        (total, key)
    }

    /// A short hash of the fully resolved config (FNV-1a of its TOML), naming the config a
    /// result came from in `runs.csv`.
    pub fn hash(&self) -> Result<String> {
        let text = toml::to_string(&self.resolved()?).map_err(|e| config_err("config", e))?;
        Ok(crate::io::short_hash(&text))
    }

    /// The seed of every periodic evaluation's episodes (the same for every checkpoint).
    pub fn eval_seed(&self) -> u64 {
        self.seed.wrapping_add(1_000_003)
    }

    /// The seed of the final evaluation of the best policy (`delayrl eval`'s default).
    pub fn final_eval_seed(&self) -> u64 {
        self.eval_seed().wrapping_add(1)
    }

    /// The loop's schedule for this run (no steps for methods that do not learn).
    pub fn schedule(&self) -> Schedule {
        Schedule {
            steps: if self.method.learns() { self.steps } else { 0 },
            ddqn: self.ddqn.clone(),
            model_train_freq: self.model_train_freq,
            refresh_every: self.belief_refresh,
            eval_every: self.eval_every,
            select_by: self.select_by,
        }
    }
}

/// What `summary.json` holds: the outcome of one training run of any kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Task.
    pub env: String,
    /// Its randomness parameter.
    pub r: f64,
    /// Delay.
    pub delay: usize,
    /// Method (the undelayed `q*` is `oblivious` at delay 0: greedy on the state it sees).
    pub method: Method,
    /// Seed.
    pub seed: u64,
    /// Training steps.
    pub steps: usize,
    /// Step of the best checkpoint (0 for methods that do not learn, or without evaluations).
    pub best_step: usize,
    /// The periodic evaluation of the kept checkpoint.
    pub best: Option<CurveRow>,
    /// The protocol's final evaluation of the best policy (runs of `train` and sweeps).
    pub eval: Option<EvalResult>,
    /// Gradient updates of the Q-network.
    pub updates: usize,
    /// Episodes finished while training.
    pub episodes: usize,
    /// Wall time of the run in seconds.
    pub wall_s: f64,
    /// Training steps per second.
    pub train_steps_per_sec: f64,
    /// Decisions per second during the final evaluation (0 without one).
    pub decisions_per_sec: f64,
    /// Whether the run finished or diverged (a diverged run keeps no checkpoint).
    #[serde(default)]
    pub status: RunStatus,
    /// On a tabular task, the learned `q*`'s error against the exact one over the final
    /// evaluation's decisions ([`q_error`]); absent for methods without an undelayed `q*`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_error: Option<q_error::QError>,
    /// The layout version of the files that wrote it ([`FORMAT`]); a run of another
    /// version is redone rather than read as if it were current (0: before versions).
    #[serde(default)]
    pub format: u32,
}

/// The version of every cached result's layout (run directories, experiment caches); a
/// cache of another version is redone. 2: evaluations count the episodes the fill decided
/// (a version-1 evaluation would read as none). 3: tabular summaries measure the learned
/// `q*`'s error (a version-2 one has none). 4: evaluations run every episode begun within
/// the budget to its end (a version-3 one dropped the unfinished last episode).
pub const FORMAT: u32 = 4;

/// How a run ended.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// Trained and evaluated.
    #[default]
    Finished,
    /// Stopped by a non-finite loss or weights; the message names the learner, the step and
    /// the quantity.
    Diverged(String),
}

impl RunSummary {
    /// The summary of a run identified by task, `r`, delay, method and seed, with nothing
    /// trained or evaluated yet: the base every summary is built from.
    pub fn of_run(env: &str, r: f64, delay: usize, method: Method, seed: u64) -> Self {
        Self {
            env: env.to_string(),
            r,
            delay,
            method,
            seed,
            steps: 0,
            best_step: 0,
            best: None,
            eval: None,
            updates: 0,
            episodes: 0,
            wall_s: 0.0,
            train_steps_per_sec: 0.0,
            decisions_per_sec: 0.0,
            status: RunStatus::Finished,
            q_error: None,
            format: FORMAT,
        }
    }

    /// The same summary with what a training loop of `steps` steps and `updates` gradient
    /// updates did, started at `start`.
    pub fn with_loop(self, steps: usize, outcome: &LoopOutcome, updates: usize, start: Instant) -> Self {
        Self {
            steps,
            best_step: outcome.best.as_ref().map_or(0, |b| b.step),
            best: outcome.best.clone(),
            updates,
            episodes: outcome.episodes,
            wall_s: start.elapsed().as_secs_f64(),
            train_steps_per_sec: if steps > 0 { steps as f64 / outcome.seconds } else { 0.0 },
            ..self
        }
    }

    /// The final evaluation, or an error naming the run that lacks one.
    pub fn final_eval(&self) -> Result<&EvalResult> {
        self.eval.as_ref().ok_or_else(|| {
            config_err("summary", format!("the {} run on {} has no final evaluation", self.method, self.env))
        })
    }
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
    let dir = out.map(RunDir::open);
    let mut agent = Agent::new(task.clone(), cfg.agent_spec(), &mut seeded(cfg.seed, Stream::Init))?;
    let mut env = Delayed::new(crate::env::wrap(task.clone()), cfg.delay_config())?;
    // Evaluation episodes come from their own seed, the same for every checkpoint.
    let eval_seed = cfg.eval_seed();
    let (delay, eval_steps) = (cfg.delay_config(), cfg.eval_steps);
    let mut evaluate = |agent: &mut Agent, _: usize| agent.evaluate(&task, &delay, eval_steps, eval_seed);
    let schedule = cfg.schedule();
    let outcome =
        training_loop::run(&mut agent, &mut env, &schedule, cfg.seed, dir.as_ref(), progress, &mut evaluate, on_eval);
    let outcome = match outcome {
        Err(e @ crate::error::Error::Diverged { .. }) => {
            if let Some(dir) = &dir {
                record_divergence(dir, &cfg, &e)?;
            }
            return Err(e);
        }
        other => other?,
    };

    // The protocol's final evaluation of the best policy.
    let (eval, final_s, q_error) = q_error::evaluate_measuring(
        &mut agent,
        &task,
        &cfg.delay_config(),
        cfg.final_eval_steps,
        cfg.final_eval_seed(),
    )?;
    let updates = agent.ddqn().map_or(0, |q| q.updates());
    let summary = RunSummary {
        eval: Some(eval),
        q_error,
        decisions_per_sec: eval.steps as f64 / final_s,
        ..RunSummary::of_run(&cfg.env, cfg.r.expect("resolved"), cfg.max_delay(), cfg.method, cfg.seed).with_loop(
            schedule.steps,
            &outcome,
            updates,
            start,
        )
    };
    if let Some(dir) = &dir {
        dir.write_summary(&summary)?;
    }
    Ok(TrainOutcome { agent, curve: outcome.curve, summary })
}

/// Marks a diverged run in `dir`: its checkpoints are removed, so none that looks valid is
/// left, and its summary says `diverged` with the error, so a sweep counts it apart and does
/// not redo it.
fn record_divergence(dir: &RunDir, cfg: &TrainConfig, e: &crate::error::Error) -> Result<()> {
    for name in ["q.safetensors", "fill-q.safetensors", "model.safetensors"] {
        let path = dir.file(name);
        if path.exists() {
            std::fs::remove_file(&path)
                .map_err(|err| crate::error::Error::Io { path: path.display().to_string(), err })?;
        }
    }
    dir.write_summary(&RunSummary {
        steps: cfg.steps,
        status: RunStatus::Diverged(e.to_string()),
        ..RunSummary::of_run(&cfg.env, cfg.r.unwrap_or(f64::NAN), cfg.max_delay(), cfg.method, cfg.seed)
    })
}

/// Rebuilds a finished run's agent from its directory (config and best checkpoint). The
/// config must be complete and agree with the summary; a run without a summary (killed) is
/// refused, naming what to do.
pub fn load_run(dir: &Path) -> Result<(TrainConfig, Agent)> {
    let run = RunDir::open(dir);
    let summary = run.finished_summary()?;
    if summary.eval.is_none() && summary.status == RunStatus::Finished {
        return Err(crate::error::config_err(
            "dir",
            format!("{} is a train-q run (an undelayed q*): evaluate it with `delayrl eval-q`", dir.display()),
        ));
    }
    if let RunStatus::Diverged(why) = &summary.status {
        return Err(crate::error::Error::Missing {
            what: format!("a checkpoint: the run diverged ({why}); train it again with other settings"),
            dir: dir.display().to_string(),
        });
    }
    let mut cfg: TrainConfig = run.read_complete_config()?;
    // Every run since `ddqn.features` existed writes a non-raw input out (`resolved`), so
    // a config without it trained raw networks, whatever the task's default is now.
    cfg.ddqn.features.get_or_insert(crate::q::QFeatures::Raw);
    let (cfg_r, path) = (cfg.r.unwrap_or(f64::NAN), run.file(RunDir::CONFIG));
    if (cfg.env.as_str(), cfg_r.to_bits(), cfg.max_delay(), cfg.method, cfg.seed)
        != (summary.env.as_str(), summary.r.to_bits(), summary.delay, summary.method, summary.seed)
    {
        return Err(crate::error::format_err(
            &path,
            format!(
                "says {} {} r={} d={} seed={}, but summary.json says {} {} r={} d={} seed={}",
                cfg.method,
                cfg.env,
                cfg_r,
                cfg.max_delay(),
                cfg.seed,
                summary.method,
                summary.env,
                summary.r,
                summary.delay,
                summary.seed
            ),
        ));
    }
    cfg.validate()?;
    let mut agent = Agent::new(cfg.task()?, cfg.agent_spec(), &mut seeded(cfg.seed, Stream::Init))?;
    agent.load(dir)?;
    Ok((cfg, agent))
}

/// The delayed agent is what Algorithm 2 trains.
impl Learner for Agent {
    type Snapshot = Snapshot;
    fn act(&mut self, info: &AugmentedState, rng: &mut Rng) -> Result<usize> {
        Agent::act(self, info, rng)
    }
    fn observe(&mut self, info: &AugmentedState, action: usize, step: &DelayedStep) -> Result<()> {
        Agent::observe(self, info, action, step)
    }
    fn track(&mut self, info: &AugmentedState) -> Result<()> {
        Agent::track(self, info)
    }
    fn train_q(&mut self, rng: &mut Rng) -> Result<()> {
        Agent::train_q(self, rng)
    }
    fn train_model(&mut self, rng: &mut Rng) -> Result<()> {
        Agent::train_model(self, rng)
    }
    fn refresh(&mut self) -> Result<()> {
        self.refresh_belief()
    }
    fn fill_action(&mut self, obs: &crate::env::Obs) -> Result<usize> {
        Agent::fill_action(self, obs)
    }
    fn check_finite(&self) -> Result<()> {
        self.check_finite()
    }
    fn updates(&self) -> usize {
        self.ddqn().map_or(0, |q| q.updates())
    }
    fn snapshot(&self) -> Result<Snapshot> {
        Agent::snapshot(self)
    }
    fn restore(&mut self, snap: &Snapshot) -> Result<()> {
        Agent::restore(self, snap)
    }
    fn save(&self, dir: &RunDir) -> Result<()> {
        Agent::save(self, dir.path())
    }
}

fn is_zero_delay(d: &DelayProcess) -> bool {
    *d == DelayProcess::Constant(0)
}

/// The dotted key of the `key = value` line holding byte `at` of a TOML text (a
/// `[table]` header above it gives the prefix); `None` off such a line.
fn key_at(text: &str, at: usize) -> Option<String> {
    let start = text.get(..at)?.rfind('\n').map_or(0, |i| i + 1);
    let line = text[start..].lines().next()?;
    let key = line.split_once('=')?.0.trim().trim_matches('"');
    if key.is_empty() || key.starts_with('[') {
        return None;
    }
    // The nearest header above: `[table]` or `[[array]]`, a comment after it dropped.
    let table = text[..start].lines().rev().find_map(|l| {
        let l = l.split('#').next().unwrap_or("").trim();
        let h = l.strip_prefix('[').and_then(|h| h.strip_suffix(']'))?;
        let h = h.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(h);
        (!h.contains(',')).then(|| h.trim().to_string())
    });
    Some(table.map_or_else(|| key.to_string(), |t| format!("{t}.{key}")))
}

fn is_one_hot(code: &AmdpActions) -> bool {
    *code == AmdpActions::OneHot
}

fn is_revealed(t: &Timestamps) -> bool {
    *t == Timestamps::Revealed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_value_is_named_by_its_dotted_key() {
        let text = "env = \"cartpole\"\nseed = 3\n\n[smbs]  # the planner\nm = 4\nalpha = \"x\"\n";
        let at = text.find("\"x\"").unwrap();
        assert_eq!(key_at(text, at).as_deref(), Some("smbs.alpha"));
        assert_eq!(key_at(text, text.find('3').unwrap()).as_deref(), Some("seed"));
        assert_eq!(key_at("[[runs]]\nsteps = -1\n", 17).as_deref(), Some("runs.steps"));
        // Off a `key = value` line, past the end, or inside a character: no key.
        assert_eq!(key_at(text, text.find("[smbs]").unwrap()), None);
        assert_eq!(key_at(text, text.len() + 5), None);
        assert_eq!(key_at("é = 1", 1), None);
        let e = TrainConfig::from_toml("r = \"abc\"", "config").unwrap_err().to_string();
        assert!(e.contains("config: r: invalid type"), "{e}");
        // An unknown key is named by toml itself, once.
        let e = TrainConfig::from_toml("stepz = 3", "config").unwrap_err().to_string();
        assert!(e.contains("unknown field `stepz`") && !e.contains("stepz: "), "{e}");
    }

    #[test]
    fn index_actions_pass_through_a_tile_code_one_input_a_slot() {
        let cfg = TrainConfig {
            env: "puddle-world".into(),
            method: Method::Amdp,
            amdp_actions: AmdpActions::Index,
            ..TrainConfig::default()
        };
        let task = cfg.task().unwrap();
        let spec = cfg.resolved().unwrap().agent_spec();
        let code = spec.q_code(task.as_ref()).unwrap().expect("Puddle World's Q-networks read a tile code");
        assert_eq!(code.input_dim(), spec.q_dim(task.as_ref()));
        assert_eq!(spec.q_dim(task.as_ref()), task.observation_space().feature_dim() + cfg.slots());
        let one_hot = TrainConfig { amdp_actions: AmdpActions::OneHot, ..cfg.clone() }.resolved().unwrap().agent_spec();
        let wide = one_hot.q_code(task.as_ref()).unwrap().unwrap();
        assert_eq!(wide.feature_dim() - code.feature_dim(), cfg.slots() * (task.num_actions() - 1));
        cfg.validate().unwrap();
    }
}

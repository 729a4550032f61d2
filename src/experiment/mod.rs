//! The paper's experiments, reproduced as data, figures and a report (`delayrl reproduce`).
//!
//! | experiment | what it runs |
//! |---|---|
//! | `results` | 4 tasks × 3 `r` × d ∈ {5, 10, 20} × {SMBS, Delayed-Q, AMDP} × seeds |
//! | `q-robustness` | two consecutive Q snapshots on Stormy Road, SMBS vs Delayed-Q |
//! | `cliff-paths`, `cliff-risk` | SMBS with the exact `q*` on Cliff, α ∈ [0, 1]; one run of both slips, rows at slip 0.2 belong to `cliff-paths`, at 0.05 to `cliff-risk` |
//! | `optimum-gap` (ours) | normalised scores against the optimal AMDP, d ∈ {1, 3, 5} |
//! | `atari` (feature `atari`, only when named) | 7 games × d ∈ {5, 25} × {SMBS, Delayed-Q, AMDP} |
//!
//! Every experiment is resumable: sweeps skip finished runs, and the others cache their
//! results in their own directory.

pub mod amdp_tuning;
#[cfg(feature = "atari")]
pub mod atari;
pub mod claims;
mod cliff;
pub mod delay_robustness;
pub mod ledger;
pub mod plot;
mod report;
mod results;
mod robustness;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::env::QueueFill;
use crate::error::{Result, config_err, format_err};
use crate::io;
use crate::policy::{Method, SmbsConfig};
use crate::train::TrainConfig;

pub use claims::{Claim, Verdict, claims};

/// How big a reproduction to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// Seconds: the smallest grid that still makes every file (for tests).
    Tiny,
    /// About 10 minutes on 2 cores: the same grid, shrunk (see [`ScaleParams`]).
    Quick,
    /// The paper's protocol: 1e5 training steps, 1e4 evaluation steps, 5 seeds.
    Paper,
}

impl std::fmt::Display for Scale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Scale::Tiny => "tiny",
            Scale::Quick => "quick",
            Scale::Paper => "paper",
        })
    }
}

impl std::str::FromStr for Scale {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "tiny" => Ok(Scale::Tiny),
            "quick" => Ok(Scale::Quick),
            "paper" => Ok(Scale::Paper),
            _ => Err(format!("'{s}' is not a scale; use quick, paper or tiny")),
        }
    }
}

/// The numbers a scale sets.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScaleParams {
    /// The scale.
    pub scale: Scale,
    /// Seeds per setting.
    pub seeds: u64,
    /// Training steps per run.
    pub steps: usize,
    /// Steps between periodic evaluations.
    pub eval_every: usize,
    /// Steps per periodic evaluation.
    pub eval_steps: usize,
    /// Steps of the final evaluation.
    pub final_eval_steps: usize,
    /// Steps before learning starts.
    pub learning_starts: usize,
    /// Environment steps between Q and model updates.
    pub train_freq: usize,
    /// SMBS paths M.
    pub m: usize,
    /// How many of each task's `r` values to run (from the paper's grid, in order).
    pub r_values: usize,
    /// Delays of the results experiment.
    pub delays: Vec<usize>,
    /// Delays of the optimum-gap experiment.
    pub gap_delays: Vec<usize>,
    /// Episodes per (slip, α) in the Cliff experiments.
    pub cliff_episodes: usize,
}

impl ScaleParams {
    /// The parameters of `scale`.
    pub fn of(scale: Scale) -> Self {
        match scale {
            Scale::Paper => Self {
                scale,
                seeds: 5,
                steps: 100_000,
                eval_every: 10_000,
                eval_steps: 2_000,
                final_eval_steps: 10_000,
                learning_starts: 1_000,
                train_freq: 4,
                m: 50,
                r_values: 3,
                delays: vec![5, 10, 20],
                gap_delays: vec![1, 3, 5],
                cliff_episodes: 1_000,
            },
            Scale::Quick => Self {
                scale,
                seeds: 5,
                steps: 10_000,
                eval_every: 2_000,
                eval_steps: 500,
                final_eval_steps: 2_000,
                learning_starts: 500,
                train_freq: 4,
                m: 50,
                r_values: 3,
                delays: vec![5, 10, 20],
                gap_delays: vec![1, 3, 5],
                cliff_episodes: 300,
            },
            Scale::Tiny => Self {
                scale,
                seeds: 2,
                steps: 300,
                eval_every: 150,
                eval_steps: 100,
                final_eval_steps: 200,
                learning_starts: 100,
                train_freq: 4,
                m: 8,
                r_values: 1,
                delays: vec![5],
                gap_delays: vec![1],
                cliff_episodes: 4,
            },
        }
    }

    /// What this scale shrinks relative to the paper's protocol, in words.
    /// The keys [`ScaleParams::set`] takes.
    pub const KEYS: [&str; 10] = [
        "seeds",
        "steps",
        "eval_every",
        "eval_steps",
        "final_eval_steps",
        "learning_starts",
        "train_freq",
        "m",
        "r_values",
        "cliff_episodes",
    ];

    /// Sets one integer parameter from `reproduce --set KEY=VALUE`, checking its range;
    /// an unknown key or a bad value is a config error naming the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let name = format!("--set {key}");
        let v: usize =
            value.parse().map_err(|_| config_err(&name, format!("'{value}' is not a non-negative integer")))?;
        let within = |min: usize, max: usize| -> Result<usize> {
            if v < min {
                return Err(config_err(&name, format!("must be >= {min}")));
            }
            crate::limits::at_most(&name, v, max)?;
            Ok(v)
        };
        let steps = crate::limits::MAX_STEPS;
        match key {
            "seeds" => self.seeds = within(1, 1_000)? as u64,
            "steps" => self.steps = within(1, steps)?,
            "eval_every" => self.eval_every = within(1, steps)?,
            "eval_steps" => self.eval_steps = within(1, steps)?,
            "final_eval_steps" => self.final_eval_steps = within(1, steps)?,
            "learning_starts" => self.learning_starts = within(0, steps)?,
            "train_freq" => self.train_freq = within(1, steps)?,
            "m" => self.m = within(1, crate::limits::MAX_PATHS)?,
            "r_values" => self.r_values = within(1, 3)?,
            "cliff_episodes" => self.cliff_episodes = within(1, crate::limits::MAX_EPISODES)?,
            _ => {
                return Err(config_err(&name, format!("is not a scale parameter; keys: {}", Self::KEYS.join(", "))));
            }
        }
        Ok(())
    }

    /// What differs from the paper's protocol, in words.
    pub fn shrunk(&self) -> String {
        let paper = Self::of(Scale::Paper);
        if *self == paper {
            return "nothing: the paper's protocol (1e5 training steps, periodic evaluations of 2,000 steps every 1e4, \
                    the best policy evaluated for 1e4 steps, 5 seeds, M = 50; Q and model updates every 4 steps, ours, \
                    as SB3's DQN default)"
                .into();
        }
        format!(
            "seeds {} (paper 5); training steps {} (1e5); evaluation every {} steps for {} steps (1e4 / 2,000); final \
             evaluation {} steps (1e4); learning starts at {} (1,000); Q and model updates every {} steps (4); M = {} (50); \
             r values per task {} of 3; results delays {:?} ([5, 10, 20]); optimum-gap delays {:?} ([1, 3, 5]); Cliff \
             episodes per (slip, α) {} (1,000)",
            self.seeds,
            self.steps,
            self.eval_every,
            self.eval_steps,
            self.final_eval_steps,
            self.learning_starts,
            self.train_freq,
            self.m,
            self.r_values,
            self.delays,
            self.gap_delays,
            self.cliff_episodes
        )
    }

    /// The run settings every training run of this scale shares.
    pub fn base(&self) -> TrainConfig {
        let mut cfg = TrainConfig {
            steps: self.steps,
            eval_every: self.eval_every,
            eval_steps: self.eval_steps,
            final_eval_steps: self.final_eval_steps,
            model_train_freq: self.train_freq,
            smbs: SmbsConfig { m: self.m, alpha: 0.01 },
            ..TrainConfig::default()
        };
        cfg.ddqn.learning_starts = self.learning_starts;
        cfg.ddqn.train_freq = self.train_freq;
        cfg
    }

    /// [`ScaleParams::base`] for task `env`, with its declared Q learning rate
    /// ([`q_learning_rate`]).
    pub fn base_for(&self, env: &str) -> TrainConfig {
        let mut cfg = TrainConfig { env: env.into(), ..self.base() };
        cfg.ddqn.learning_rate = q_learning_rate(env);
        cfg
    }
}

/// The Adam learning rate of a task's learned Q-networks in the reproduction (ours, issue
/// 10 §3): the Double DQN default, 5e-4, except on Puddle World. There, with updates every
/// 4 steps, the undelayed `q*` at 5e-4 never found the goal in 1e5 steps (seed 0; 1e-3:
/// 1 of 2 seeds), and at 2e-3 it reached −36 to −39 in 5 of 5 seeds (docs/design.md §5.41).
/// Chosen on the undelayed task before any delayed run; AMDP's own sweep
/// ([`amdp_tuning`]) overrides it for AMDP.
pub fn q_learning_rate(env: &str) -> f64 {
    if env == "puddle-world" { 2e-3 } else { crate::q::DdqnConfig::default().learning_rate }
}

/// The pending-action fill each task's runs use, chosen so that no method's return is
/// decided before its first action (the report measures it: "Episodes decided by the
/// fill"). CartPole fills greedily from the run's `q*`, as Derman et al.'s code does: a
/// random fill of 20 actions drops the pole before the agent acts in about 60% of
/// episodes. The other tasks keep the random fill: Stormy Road never ends, Puddle World's
/// goal is about 26 moves from its start, more than the largest delay, and Frozen
/// Lake's is 14 moves away, which 20 random actions almost never make (the measured share
/// in the report is the check).
pub fn default_fill(env: &str) -> QueueFill {
    if env == "cartpole" { QueueFill::Greedy } else { QueueFill::Random }
}

/// An experiment of `reproduce`: what `--only` names and the `experiment` column of
/// `runs.csv` holds (kebab-case, as [`Experiment::name`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Experiment {
    /// The results grid: 4 tasks × `r` × d × {SMBS, Delayed-Q, AMDP} × seeds.
    Results,
    /// The references the results' equivalence margins are computed from (ours): per task
    /// and `r`, random and the best computable return (run with the results).
    ReturnScale,
    /// AMDP's Double DQN settings per results task (ours; run with the results).
    AmdpTuning,
    /// Two consecutive Q snapshots on Stormy Road, SMBS vs Delayed-Q.
    QRobustness,
    /// Cliff: the paths SMBS takes for each α (the rows at slip 0.2; see `cliff.rs`).
    CliffPaths,
    /// Cliff: the returns, and their spread, for each α (the rows at slip 0.05).
    CliffRisk,
    /// Normalised scores against the optimal AMDP (ours).
    OptimumGap,
    /// Trained at d = 5, evaluated under random delays (ours).
    DelayRobustness,
    /// The Atari games (feature `atari`, only when named).
    Atari,
}

impl Experiment {
    /// Every experiment, in report order.
    pub const ALL: [Experiment; 9] = [
        Experiment::Results,
        Experiment::ReturnScale,
        Experiment::AmdpTuning,
        Experiment::QRobustness,
        Experiment::CliffPaths,
        Experiment::CliffRisk,
        Experiment::OptimumGap,
        Experiment::DelayRobustness,
        Experiment::Atari,
    ];
    /// The name used by `--only` and in `runs.csv`.
    pub fn name(&self) -> &'static str {
        match self {
            Experiment::Results => "results",
            Experiment::ReturnScale => "return-scale",
            Experiment::AmdpTuning => "amdp-tuning",
            Experiment::QRobustness => "q-robustness",
            Experiment::CliffPaths => "cliff-paths",
            Experiment::CliffRisk => "cliff-risk",
            Experiment::OptimumGap => "optimum-gap",
            Experiment::DelayRobustness => "delay-robustness",
            Experiment::Atari => "atari",
        }
    }
}

impl std::fmt::Display for Experiment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Experiment {
    type Err = String;
    /// One of [`Experiment::ALL`] by name; the error lists the known names.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Experiment::ALL.into_iter().find(|e| e.name() == s).ok_or_else(|| {
            let known: Vec<&str> = Experiment::ALL.iter().map(Experiment::name).collect();
            format!("unknown experiment '{s}'; known: {}", known.join(", "))
        })
    }
}

/// One row of the reproduction's `runs.csv`: one training run, or one evaluated setting
/// of an experiment that does not train.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReproRow {
    /// Experiment.
    pub experiment: Experiment,
    /// Run id within the experiment.
    pub id: String,
    /// Task.
    pub env: String,
    /// Randomness parameter (the slip for Cliff).
    pub r: f64,
    /// Delay.
    pub delay: usize,
    /// Method (its kebab-case name in the CSV).
    pub method: Method,
    /// SMBS α.
    pub alpha: f64,
    /// Seed.
    pub seed: u64,
    /// Training steps of the run behind the row (0 where nothing was trained).
    pub steps: usize,
    /// Agent steps of each periodic evaluation (0 where there was none).
    pub eval_steps: usize,
    /// Agent steps of the final evaluation (Cliff: episodes).
    pub final_eval_steps: usize,
    /// SMBS paths M of the run (the scale's M where SMBS did not plan).
    pub m: usize,
    /// How the pending actions were filled at reset.
    pub fill: String,
    /// A short hash of the config the row came from.
    pub config: String,
    /// A variant tag (e.g. the Q snapshot "Q1"/"Q2"); empty if none.
    pub variant: String,
    /// Mean undiscounted episode return.
    pub mean_return: f64,
    /// Sample std of the episode return within the evaluation (NaN if not recorded).
    pub std_return: f64,
    /// Mean discounted episode return.
    pub mean_discounted: f64,
    /// Reward per step.
    pub reward_per_step: f64,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Of those, the episodes the pending-action fill alone decided: they ended before any
    /// action the method chose had acted.
    pub fill_decided: usize,
    /// The largest |q − q*| over visited states (tabular runs with an undelayed q*; NaN elsewhere).
    pub q_err_max: f64,
    /// Mean |q − q*| under the visited-state distribution.
    pub q_err_visited: f64,
    /// Mean |q − q*| under the true belief over the current state.
    pub q_err_belief: f64,
    /// Share of the visited-state distribution where the greedy actions of q and q* agree.
    pub q_agree_visited: f64,
    /// The same share under the belief distribution.
    pub q_agree_belief: f64,
    /// Cliff: mean distance from the cliff row over visited states (NaN elsewhere).
    pub cliff_distance: f64,
    /// Seconds the training run behind the row took, its final evaluation included, on one
    /// thread (0 for a row derived from another run's checkpoint, or that trained nothing).
    /// The report's compute lines sum it; it is not in `runs.csv`, which must not depend
    /// on the clock (a Slurm reproduction writes the same file as a local one).
    #[serde(skip)]
    pub wall_s: f64,
}

/// An empty row: no identity, NaN measurements. Rows are built from it by struct update,
/// `ReproRow { id, env, .., ..ReproRow::default().with_eval(&e) }`.
impl Default for ReproRow {
    fn default() -> Self {
        Self {
            experiment: Experiment::Results,
            id: String::new(),
            env: String::new(),
            r: f64::NAN,
            delay: 0,
            method: Method::Random,
            alpha: f64::NAN,
            seed: 0,
            steps: 0,
            eval_steps: 0,
            final_eval_steps: 0,
            m: 0,
            fill: String::new(),
            config: String::new(),
            variant: String::new(),
            mean_return: f64::NAN,
            std_return: f64::NAN,
            mean_discounted: f64::NAN,
            reward_per_step: f64::NAN,
            episodes: 0,
            fill_decided: 0,
            q_err_max: f64::NAN,
            q_err_visited: f64::NAN,
            q_err_belief: f64::NAN,
            q_agree_visited: f64::NAN,
            q_agree_belief: f64::NAN,
            cliff_distance: f64::NAN,
            wall_s: 0.0,
        }
    }
}

impl ReproRow {
    /// The same run with evaluation `e`'s measurements in place of its own: the returns,
    /// episodes and fill-decided count come from `e`, and what one evaluation does not
    /// measure (the return's spread, the q* errors, Cliff's distance, training time) is
    /// NaN or 0. A row derived from another run's checkpoint, or evaluated under another
    /// setting, starts here and sets its own id and variant.
    pub fn with_eval(self, e: &crate::eval::EvalResult) -> Self {
        Self {
            mean_return: e.mean_return,
            std_return: f64::NAN,
            mean_discounted: e.mean_discounted,
            reward_per_step: e.reward_per_step,
            episodes: e.episodes,
            fill_decided: e.fill_decided,
            q_err_max: f64::NAN,
            q_err_visited: f64::NAN,
            q_err_belief: f64::NAN,
            q_agree_visited: f64::NAN,
            q_agree_belief: f64::NAN,
            cliff_distance: f64::NAN,
            wall_s: 0.0,
            ..self
        }
    }

    /// The same row with the q* error `error` in its five `q_*` columns (unchanged without
    /// one).
    pub fn with_q_error(self, error: Option<&crate::train::q_error::QError>) -> Self {
        let Some(e) = error else { return self };
        Self {
            q_err_max: e.max_abs,
            q_err_visited: e.mean_abs_visited,
            q_err_belief: e.mean_abs_belief,
            q_agree_visited: e.agree_visited,
            q_agree_belief: e.agree_belief,
            ..self
        }
    }
}

/// What `reproduce` is asked to do.
#[derive(Clone, Debug)]
pub struct ReproOptions {
    /// The scale.
    pub scale: Scale,
    /// Experiments to run (all when empty).
    pub only: Vec<String>,
    /// Output directory.
    pub out: PathBuf,
    /// Runs at a time.
    pub jobs: usize,
    /// Tasks of the results experiment (all four when empty).
    pub tasks: Vec<String>,
    /// `key=value` changes to the scale's parameters ([`ScaleParams::set`]).
    pub set: Vec<String>,
}

impl ReproOptions {
    /// Every experiment but Atari at `scale` into `out`, two runs at a time, as the CLI's
    /// defaults.
    pub fn new(scale: Scale, out: impl Into<PathBuf>) -> Self {
        Self { scale, only: vec![], out: out.into(), jobs: 2, tasks: vec![], set: vec![] }
    }

    /// The scale's parameters with every `set` applied, in order.
    pub fn params(&self) -> Result<ScaleParams> {
        let mut params = ScaleParams::of(self.scale);
        for kv in &self.set {
            let (key, value) = kv.split_once('=').ok_or_else(|| {
                config_err("--set", format!("'{kv}' is not KEY=VALUE; keys: {}", ScaleParams::KEYS.join(", ")))
            })?;
            params.set(key.trim(), value.trim())?;
        }
        Ok(params)
    }

    /// The command line that reproduces this run, for the report.
    pub fn command(&self) -> String {
        let mut cmd = format!("delayrl reproduce --scale {}", self.scale);
        for kv in &self.set {
            cmd.push_str(&format!(" --set {kv}"));
        }
        cmd
    }

    /// [`Self::command`] with the experiments and tasks it was limited to, as the ledger
    /// records it.
    pub fn full_command(&self) -> String {
        let mut cmd = self.command();
        for e in &self.only {
            cmd.push_str(&format!(" --only {e}"));
        }
        for t in &self.tasks {
            cmd.push_str(&format!(" --tasks {t}"));
        }
        cmd
    }
}

/// Reads a reproduction's `runs.csv`.
pub fn read_rows(path: &Path) -> Result<Vec<ReproRow>> {
    let mut r = csv::Reader::from_path(path).map_err(|e| format_err(path, e))?;
    r.deserialize().map(|row| row.map_err(|e| format_err(path, e))).collect()
}

fn progress(total: u64, name: &str) -> indicatif::ProgressBar {
    crate::progress::bar(total, &format!("{name:>13} {{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} (eta {{eta}})"))
}

/// Runs the chosen experiments at `opts.scale` into `opts.out`, then writes `runs.csv`,
/// the figures under `figures/`, and `report.md`. Returns the claims whose experiments ran.
pub fn reproduce(opts: &ReproOptions) -> Result<Vec<Claim>> {
    check_options(opts)?;
    reproduce_checked(opts)
}

/// Checks `--only`, `--tasks` and `--set` against the known names and ranges.
pub fn check_options(opts: &ReproOptions) -> Result<()> {
    opts.params()?;
    for t in &opts.tasks {
        if !results::RESULT_TASKS.contains(&t.as_str()) {
            return Err(config_err(
                "--tasks",
                format!("'{t}' is not a results task; known: {}", results::RESULT_TASKS.join(", ")),
            ));
        }
    }
    for name in &opts.only {
        let experiment: Experiment = name.parse().map_err(|e| config_err("--only", e))?;
        if experiment == Experiment::Atari && !cfg!(feature = "atari") {
            return Err(config_err(
                "--only",
                "this binary was built without Atari: run `bash scripts/atari.sh reproduce --only atari` \
                 (it sets ALE up and builds with --features atari)",
            ));
        }
    }
    Ok(())
}

/// Whether `--only` asks for experiment `e`. Atari takes hours at paper scale and needs the
/// feature, so it runs only when named.
fn wanted_by(opts: &ReproOptions) -> Result<impl Fn(Experiment) -> bool> {
    let only: Vec<Experiment> = opts
        .only
        .iter()
        .map(|o| o.parse())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| config_err("--only", e))?;
    // The results' margins need their return scale, and their AMDP its tuning check, so
    // both run with them.
    Ok(move |e: Experiment| {
        (only.is_empty() && e != Experiment::Atari)
            || only.contains(&e)
            || (matches!(e, Experiment::ReturnScale | Experiment::AmdpTuning) && only.contains(&Experiment::Results))
    })
}

/// The chosen experiments whose training is a sweep of runs, each with its directory (the
/// `--out` of its sweep) and its runs: what `reproduce --slurm` submits as job arrays.
pub fn sweep_parts(opts: &ReproOptions) -> Result<Vec<(Experiment, PathBuf, Vec<crate::sweep::Run>)>> {
    check_options(opts)?;
    let wanted = wanted_by(opts)?;
    let params = opts.params()?;
    let mut parts = vec![];
    if wanted(Experiment::Results) {
        parts.push((Experiment::Results, opts.out.join("results"), results::result_runs(&params, &opts.tasks)?));
    }
    if wanted(Experiment::ReturnScale) {
        parts.push((
            Experiment::ReturnScale,
            opts.out.join("return-scale"),
            results::scale_runs(&params, &opts.tasks)?,
        ));
    }
    if wanted(Experiment::AmdpTuning) {
        parts.push((Experiment::AmdpTuning, opts.out.join("amdp-tuning"), amdp_tuning::runs(&params, &opts.tasks)?));
    }
    if wanted(Experiment::OptimumGap) {
        parts.push((Experiment::OptimumGap, opts.out.join("optimum-gap"), results::gap_runs(&params)?));
    }
    if wanted(Experiment::DelayRobustness) {
        parts.push((Experiment::DelayRobustness, opts.out.join("delay-robustness"), delay_robustness::runs(&params)?));
    }
    Ok(parts)
}

fn reproduce_checked(opts: &ReproOptions) -> Result<Vec<Claim>> {
    let wanted = wanted_by(opts)?;
    let params = opts.params()?;
    let start = Instant::now();
    let fresh = ledger::is_fresh(&opts.out);
    let _lock = io::lock_dir(&opts.out)?;
    let mut ledger = ledger::Ledger::start(&opts.out, opts.full_command(), fresh, opts.jobs)?;
    io::create_dir(&opts.out.join("figures"))?;
    let mut rows: Vec<ReproRow> = vec![];
    let mut timings: Vec<(String, f64)> = vec![];
    let mut timed = |name: &str, f: &mut dyn FnMut() -> Result<Vec<ReproRow>>| -> Result<()> {
        let t = Instant::now();
        rows.extend(f()?);
        timings.push((name.to_string(), t.elapsed().as_secs_f64()));
        Ok(())
    };
    if wanted(Experiment::Results) {
        timed("results", &mut || results::run_results(&params, &opts.out, opts.jobs, &opts.tasks))?;
    }
    if wanted(Experiment::ReturnScale) {
        timed("return-scale", &mut || results::run_scale(&params, &opts.out, opts.jobs, &opts.tasks))?;
    }
    if wanted(Experiment::AmdpTuning) {
        timed("amdp-tuning", &mut || amdp_tuning::run(&params, &opts.out, opts.jobs, &opts.tasks))?;
    }
    if wanted(Experiment::QRobustness) {
        timed("q-robustness", &mut || robustness::run(&params, &opts.out, opts.jobs))?;
    }
    // One run makes the rows and figures of both Cliff experiments.
    if wanted(Experiment::CliffPaths) || wanted(Experiment::CliffRisk) {
        timed("cliff", &mut || cliff::run(&params, &opts.out, opts.jobs))?;
    }
    if wanted(Experiment::OptimumGap) {
        timed("optimum-gap", &mut || results::run_gap(&params, &opts.out, opts.jobs))?;
    }
    if wanted(Experiment::DelayRobustness) {
        timed("delay-robustness", &mut || delay_robustness::run(&params, &opts.out, opts.jobs))?;
    }
    #[cfg(feature = "atari")]
    if wanted(Experiment::Atari) {
        timed("atari", &mut || atari::run(opts.scale, &opts.out, opts.jobs))?;
    }
    io::write_csv(&opts.out.join("runs.csv"), &rows)?;
    let found = claims(&rows);
    let wall_s = start.elapsed().as_secs_f64();
    let this = report::Header {
        command: &opts.command(),
        timings: &timings,
        wall_s,
        ledger: &ledger::summary(ledger.entries(), wall_s),
    };
    report::write(&opts.out, &this, &params, &rows, &found)?;
    // The time the report states, so the two never round apart.
    ledger.finish(wall_s, &timings)?;
    Ok(found.into_iter().filter(|c| c.was_run(&rows)).collect())
}

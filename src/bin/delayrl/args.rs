//! The command line's arguments: one struct per command, with clap.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use delayrl::env::{DelayProcess, QueueFill, Timestamps};

/// Control under delayed feedback: SMBS, Delayed-Q and AMDP on delayed tasks.
#[derive(Parser)]
#[command(
    name = "delayrl",
    version,
    about,
    long_about = None,
    after_help = "Exit codes: 0 success; 1 a failure at run time (I/O, a diverged or failed run, an output directory in use); 2 a usage or config error (one line on stderr names the flag, key or file)."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Subcommand)]
pub enum Command {
    /// List the tasks with their parameters and defaults.
    Envs,
    /// Run a blind policy (random or fixed) on a delayed task and print each episode.
    Rollout(RolloutArgs),
    /// The built-in demo: every delayed task under random and fixed-action policies.
    Demo(DemoArgs),
    /// Train an undelayed Double DQN q* on a task, with a progress bar.
    ///
    /// Writes DIR/config.toml, DIR/q.safetensors (the best evaluated weights), DIR/curve.csv
    /// (step, mean eval return, ...) and DIR/summary.json.
    TrainQ(TrainQArgs),
    /// Evaluate a `train-q` checkpoint greedily on its task.
    EvalQ(EvalQArgs),
    /// Train one delayed agent (Algorithm 2) into a run directory.
    ///
    /// Writes DIR/config.toml (resolved), the best checkpoint (q.safetensors,
    /// model.safetensors), DIR/curve.csv and, last, DIR/summary.json.
    Train(TrainArgs),
    /// Evaluate a run directory's best policy by the protocol.
    Eval(EvalArgs),
    /// Run a grid of runs, N at a time, resumably.
    ///
    /// The grid file is TOML: `[base]` holds any `train` keys shared by every run, `[grid]`
    /// maps keys (quoted and dotted for nested ones) to lists of values, e.g.
    ///
    ///     [base]
    ///     env = "frozen-lake"
    ///     steps = 100000
    ///     [grid]
    ///     method = ["smbs", "delayed-q", "amdp"]
    ///     "smbs.alpha" = [0.0, 0.5]
    ///     seed = [0, 1, 2, 3, 4]
    ///
    /// Each run goes to OUT/runs/<id>/; finished runs (with a summary.json) are skipped on a
    /// rerun and unfinished ones redone. OUT/runs.csv (one row per finished run, grid order)
    /// and OUT/settings.csv (top-4 mean and mean ± std over seeds per setting) are written
    /// at the end.
    ///
    /// On a Slurm cluster, --slurm submits the grid as a job array instead (one task per
    /// --runs-per-task runs; OUT must be on a filesystem every node sees), and --collect
    /// builds the CSVs from whatever has finished and prints the command that resubmits
    /// the rest (--only-missing).
    #[command(verbatim_doc_comment)]
    Sweep(SweepArgs),
    /// One array task of `sweep --slurm`: trains its runs of the grid into OUT/runs/.
    ///
    /// Task INDEX trains runs [N·INDEX, N·(INDEX+1)) of the grid in grid order, with N =
    /// --runs-per-task; finished runs are skipped, each run is locked while it trains, and a
    /// failure is recorded in OUT/slurm/failed/<id>.txt. The sbatch script of `sweep --slurm`
    /// calls it; run it by hand to redo one task.
    SweepTask(SweepTaskArgs),
    /// One item of the Atari experiment (feature `atari`), as an array task of
    /// `reproduce --slurm --only atari` runs it: stage `train` item i is a game's `q*` or
    /// AMDP network, stage `eval` item i one (game, delay, method) evaluation.
    AtariTask(AtariTaskArgs),
    /// Reproduce the paper: every experiment as data (runs.csv), figures (PNG and SVG) and
    /// report.md, resumably.
    Reproduce(ReproduceArgs),
    /// Costs of the learning core: DDQN and Gaussian-model updates, and the batched forward
    /// of 50 rows against candle's in the same process.
    BenchLearn(BenchLearnArgs),
    /// SMBS decisions per second with the Gaussian model on CartPole-shaped networks.
    BenchSmbs(BenchSmbsArgs),
    /// Raw environment throughput (steps/s, one thread), bare and through the delay wrapper.
    BenchEnvs(BenchEnvsArgs),
    /// Atari throughput (feature `atari`): emulator frames/s raw and through our env, SMBS
    /// decisions/s with 1 and 2 workers, and one Nature-CNN update.
    BenchAtari(BenchAtariArgs),
}

/// The arguments of `delayrl rollout`.
#[derive(Args)]
pub struct RolloutArgs {
    /// Task name (see `delayrl envs`).
    #[arg(long)]
    pub env: String,
    /// The task's randomness parameter (its default when omitted).
    #[arg(long, allow_negative_numbers = true)]
    pub r: Option<f64>,
    /// Delay of the observations: `N` steps, or random: `uniform:A:B`, `table:P0,P1,...`,
    /// `markov:MEAN:P`, `markov:START:P:LO:HI`.
    #[arg(long, default_value = "5")]
    pub delay: DelayProcess,
    /// Delay of the actions on their way to the environment, in the same forms.
    #[arg(long, default_value = "0")]
    pub action_delay: DelayProcess,
    /// Under a random delay, whether the agent is told each observation's time:
    /// `revealed` or `hidden`.
    #[arg(long, default_value = "revealed")]
    pub timestamps: Timestamps,
    /// `random` or `fixed:K`.
    #[arg(long, default_value = "random")]
    pub policy: QueueFill,
    /// How the d pending actions are filled at reset: `random` or `fixed:K`.
    #[arg(long, default_value = "random")]
    pub fill: QueueFill,
    /// Number of episodes.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub episodes: u64,
    /// Seed; episode i is reset with seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The arguments of `delayrl demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Delay d in steps.
    #[arg(long, default_value_t = 5)]
    pub delay: usize,
    /// Episodes per row.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub episodes: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The arguments of `delayrl train-q`.
#[derive(Args)]
pub struct TrainQArgs {
    /// Task name (see `delayrl envs`).
    #[arg(long)]
    pub env: String,
    /// The task's randomness parameter (its default when omitted).
    #[arg(long, allow_negative_numbers = true)]
    pub r: Option<f64>,
    /// Environment steps.
    #[arg(long, default_value_t = 100_000)]
    pub steps: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory; must not exist yet or be empty.
    #[arg(long)]
    pub out: PathBuf,
    /// Environment steps between evaluations.
    #[arg(long, default_value_t = 5_000)]
    pub eval_every: usize,
    /// Greedy episodes per evaluation.
    #[arg(long, default_value_t = 20)]
    pub eval_episodes: usize,
    /// A TOML file of Double DQN hyperparameters (keys of `DdqnConfig`).
    #[arg(long)]
    pub ddqn: Option<PathBuf>,
}

/// The arguments of `delayrl eval-q`.
#[derive(Args)]
pub struct EvalQArgs {
    /// A directory written by `train-q`.
    pub dir: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
}

/// The arguments of `delayrl train`.
#[derive(Args)]
pub struct TrainArgs {
    /// A TOML file of run keys (see `TrainConfig`); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Task.
    #[arg(long)]
    pub env: Option<String>,
    /// The task's randomness parameter.
    #[arg(long, allow_negative_numbers = true)]
    pub r: Option<f64>,
    /// The delay.
    #[command(flatten)]
    pub delays: DelayFlags,
    /// smbs, delayed-q, amdp, exact-belief, oblivious, optimal-amdp or random.
    #[arg(long)]
    pub method: Option<String>,
    /// Seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Training steps.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Any key, dotted for nested ones: `--set smbs.alpha=0.5 --set ddqn.hidden=[32,32]`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory; must not exist yet or be empty (see --force and --resume).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the run directory at --out (it must hold a run: a config.toml).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Redo the unfinished run at --out (killed before its summary.json) from its own
    /// config.toml; no other run settings may be given.
    #[arg(long, conflicts_with_all = ["config", "env", "r", "delay", "action_delay", "timestamps", "method", "seed", "steps", "set"])]
    pub resume: bool,
}

/// The arguments of `delayrl eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// A directory written by `train` or `sweep`.
    pub dir: PathBuf,
    /// Agent steps (default: the run's final_eval_steps).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Evaluation seed (default: the seed of the run's own final evaluation, so the numbers
    /// `train` printed are reproduced).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Evaluate under another delay than the run's own.
    #[command(flatten)]
    pub delays: DelayFlags,
}

/// The delay flags of `train` and `eval` (for `eval`, replacing the run's own).
#[derive(Args)]
pub struct DelayFlags {
    /// Delay d: `N` steps, or a random observation delay (`uniform:A:B`,
    /// `table:P0,P1,...`, `markov:MEAN:P`, `markov:START:P:LO:HI`).
    #[arg(long)]
    pub delay: Option<DelayProcess>,
    /// Delay of the actions on their way to the environment, in the same forms.
    #[arg(long)]
    pub action_delay: Option<DelayProcess>,
    /// Under a random delay, whether the agent is told each observation's time:
    /// `revealed` or `hidden`.
    #[arg(long)]
    pub timestamps: Option<Timestamps>,
}

/// The arguments of `delayrl sweep`.
#[derive(Args)]
pub struct SweepArgs {
    /// The grid file.
    pub grid: PathBuf,
    /// Output directory (runs/, runs.csv, settings.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Runs at a time, each on one thread.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub jobs: u64,
    /// Override a base key for every run: `--set steps=20000`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Submit the grid to Slurm as a job array (with `sbatch`) instead of running it here.
    #[arg(long, conflicts_with = "collect")]
    pub slurm: bool,
    /// Write the sbatch script (OUT/slurm/sweep.sbatch) without submitting it.
    #[arg(long, conflicts_with = "collect")]
    pub slurm_dry_run: bool,
    /// Runs per array task.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub runs_per_task: u64,
    /// Options for sbatch, e.g. `--slurm-opt "--partition=cpu --time=02:00:00 --mem=4G"`.
    #[arg(long, value_name = "OPTIONS", allow_hyphen_values = true)]
    pub slurm_opt: Vec<String>,
    /// With --slurm: submit only the array tasks that have an unfinished run.
    #[arg(long)]
    pub only_missing: bool,
    /// Build runs.csv and settings.csv from the finished runs of a Slurm sweep, and list
    /// what is missing or failed.
    #[arg(long)]
    pub collect: bool,
}

/// The arguments of `delayrl sweep-task`.
#[derive(Args)]
pub struct SweepTaskArgs {
    /// The runs: the snapshot `sweep --slurm` wrote (OUT/slurm/runs-<hash>.json), or a
    /// grid file (.toml).
    pub grid: PathBuf,
    /// The sweep's output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// The array task's index ($SLURM_ARRAY_TASK_ID).
    #[arg(long)]
    pub index: u64,
    /// Runs per array task, as submitted.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub runs_per_task: u64,
}

/// The arguments of `delayrl atari-task`.
#[derive(Args)]
pub struct AtariTaskArgs {
    /// The scale of the reproduction.
    #[arg(long, default_value = "quick")]
    pub scale: delayrl::experiment::Scale,
    /// The reproduction's output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// `train` or `eval`.
    #[arg(long)]
    pub stage: String,
    /// The item's index ($SLURM_ARRAY_TASK_ID).
    #[arg(long)]
    pub index: u64,
}

/// The arguments of `delayrl reproduce`.
#[derive(Args)]
pub struct ReproduceArgs {
    /// quick (about 12 min on 2 cores), paper (the full protocol; hours) or tiny (seconds).
    #[arg(long, default_value = "quick")]
    pub scale: delayrl::experiment::Scale,
    /// Only these experiments: results, return-scale, amdp-tuning, q-robustness, cliff-paths, cliff-risk, optimum-gap, delay-robustness, atari (atari runs only when named; results brings return-scale and amdp-tuning with it).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Output directory.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Runs at a time, each on one thread.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub jobs: u64,
    /// Restrict the results experiment to these tasks (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Change one of the scale's parameters, KEY=VALUE (repeatable): seeds, steps, eval_every,
    /// eval_steps, final_eval_steps, learning_starts, train_freq, m, r_values, cliff_episodes.
    /// Cached results made under other values are redone.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Submit to Slurm instead: each experiment's runs as a job array, then the
    /// reproduction itself as a job after them (OUT on a filesystem every node sees).
    #[arg(long)]
    pub slurm: bool,
    /// Write the sbatch scripts (OUT/*/slurm/sweep.sbatch, OUT/slurm/reproduce.sbatch)
    /// without submitting them.
    #[arg(long)]
    pub slurm_dry_run: bool,
    /// Runs per array task.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub runs_per_task: u64,
    /// Options for sbatch, e.g. `--slurm-opt "--partition=cpu --time=12:00:00"`.
    #[arg(long, value_name = "OPTIONS", allow_hyphen_values = true)]
    pub slurm_opt: Vec<String>,
}

/// The arguments of `delayrl bench-learn`.
#[derive(Args)]
pub struct BenchLearnArgs {
    /// Iterations per measurement.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
    pub iters: u64,
    /// Print one JSON object instead of the table, to compare figures across commits.
    #[arg(long)]
    pub json: bool,
}

/// The arguments of `delayrl bench-smbs`.
#[derive(Args)]
pub struct BenchSmbsArgs {
    /// Paths M.
    #[arg(long, default_value_t = 50)]
    pub m: usize,
    /// Risk aversion α (the peers' benchmark uses 1.0).
    #[arg(long, default_value_t = 1.0)]
    pub alpha: f64,
    /// Delays, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5,20,25")]
    pub delays: Vec<usize>,
    /// Decisions per timed block (5 blocks; the median is printed).
    #[arg(long, default_value_t = 2000)]
    pub decisions: usize,
    /// Print one JSON object instead of the table, to compare figures across commits.
    #[arg(long)]
    pub json: bool,
}

/// The arguments of `delayrl bench-envs`.
#[derive(Args)]
pub struct BenchEnvsArgs {
    /// Steps per task (at most 1e8: the random actions are drawn up front).
    #[arg(long, default_value_t = 2_000_000, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
    pub steps: u64,
    /// Delay of the wrapped run.
    #[arg(long, default_value_t = 5)]
    pub delay: usize,
    /// Rounds in which the layers take turns; each figure is the layer's median round.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub rounds: u64,
    /// Print one JSON object instead of the table, to compare figures across commits.
    #[arg(long)]
    pub json: bool,
}

/// The arguments of `delayrl bench-atari`.
#[derive(Args)]
pub struct BenchAtariArgs {
    /// Game.
    #[arg(long, default_value = "ms-pacman")]
    pub game: String,
    /// Emulator frames per throughput run.
    #[arg(long, default_value_t = 40_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// SMBS paths M.
    #[arg(long, default_value_t = 20)]
    pub m: usize,
    /// Decisions per SMBS measurement.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    pub decisions: u64,
    /// Measure the emulator throughput only (what `scripts/bench-peers.sh ale` compares).
    #[arg(long)]
    pub frames_only: bool,
    /// Print one JSON object instead of the table, to compare figures across commits.
    #[arg(long)]
    pub json: bool,
}

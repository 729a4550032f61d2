//! The `delayrl` command line: a thin layer over the library.

use std::process::ExitCode;

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use clap::{Parser, Subcommand};
use delayrl::config::{apply_sets, int_value, train_config};
use delayrl::io;
use delayrl::q::DdqnConfig;
use delayrl::sweep;
use delayrl::train::q_star::{TrainQConfig, evaluate_greedy, load_q, train_q};
use delayrl::train::{RunDir, load_run, train};

use delayrl::env::{DelayConfig, QueueFill};
use delayrl::envs::{self, TASKS};
use delayrl::rollout::{self, BlindPolicy};
use delayrl::stats::mean_std;

/// Control under delayed feedback: SMBS, Delayed-Q and AMDP on delayed tasks.
#[derive(Parser)]
#[command(name = "delayrl", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the tasks with their parameters and defaults.
    Envs,
    /// Run a blind policy (random or fixed) on a delayed task and print each episode.
    Rollout {
        /// Task name (see `delayrl envs`).
        #[arg(long)]
        env: String,
        /// The task's randomness parameter (its default when omitted).
        #[arg(long)]
        r: Option<f64>,
        /// Delay d in steps.
        #[arg(long, default_value_t = 5)]
        delay: usize,
        /// `random` or `fixed:K`.
        #[arg(long, default_value = "random")]
        policy: BlindPolicy,
        /// How the d pending actions are filled at reset: `random` or `fixed:K`.
        #[arg(long, default_value = "random")]
        fill: BlindPolicy,
        /// Number of episodes.
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        episodes: u64,
        /// Seed; episode i is reset with seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// The built-in demo: every delayed task under random and fixed-action policies.
    Demo {
        /// Delay d in steps.
        #[arg(long, default_value_t = 5)]
        delay: usize,
        /// Episodes per row.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        episodes: u64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Train an undelayed Double DQN q* on a task, with a progress bar.
    ///
    /// Writes DIR/config.json, DIR/q.safetensors (the best evaluated weights), DIR/curve.csv
    /// (step, mean eval return, ...) and DIR/summary.json.
    TrainQ {
        /// Task name (see `delayrl envs`).
        #[arg(long)]
        env: String,
        /// The task's randomness parameter (its default when omitted).
        #[arg(long)]
        r: Option<f64>,
        /// Environment steps.
        #[arg(long, default_value_t = 100_000)]
        steps: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output directory; must not exist yet or be empty.
        #[arg(long)]
        out: PathBuf,
        /// Environment steps between evaluations.
        #[arg(long, default_value_t = 5_000)]
        eval_every: usize,
        /// Greedy episodes per evaluation.
        #[arg(long, default_value_t = 20)]
        eval_episodes: usize,
        /// A TOML file of Double DQN hyperparameters (keys of `DdqnConfig`).
        #[arg(long)]
        ddqn: Option<PathBuf>,
    },
    /// Evaluate a `train-q` checkpoint greedily on its task.
    EvalQ {
        /// A directory written by `train-q`.
        dir: PathBuf,
        /// Episodes.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
        episodes: u64,
        /// Seed of the evaluation episodes.
        #[arg(long, default_value_t = 12345)]
        seed: u64,
    },
    /// Train one delayed agent (Algorithm 2) into a run directory.
    ///
    /// Writes DIR/config.toml (resolved), the best checkpoint (q.safetensors,
    /// model.safetensors), DIR/curve.csv and, last, DIR/summary.json.
    Train {
        /// A TOML file of run keys (see `TrainConfig`); flags override it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Task.
        #[arg(long)]
        env: Option<String>,
        /// The task's randomness parameter.
        #[arg(long)]
        r: Option<f64>,
        /// Delay d.
        #[arg(long)]
        delay: Option<usize>,
        /// smbs, delayed-q, amdp, exact-belief, oblivious, optimal-amdp or random.
        #[arg(long)]
        method: Option<String>,
        /// Seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Training steps.
        #[arg(long)]
        steps: Option<usize>,
        /// Any key, dotted for nested ones: `--set smbs.alpha=0.5 --set ddqn.hidden=[32,32]`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Output directory; must not exist yet or be empty.
        #[arg(long)]
        out: PathBuf,
    },
    /// Evaluate a run directory's best policy by the protocol.
    Eval {
        /// A directory written by `train` or `sweep`.
        dir: PathBuf,
        /// Agent steps (default: the run's final_eval_steps).
        #[arg(long)]
        steps: Option<usize>,
        /// Evaluation seed.
        #[arg(long, default_value_t = 777)]
        seed: u64,
    },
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
    #[command(verbatim_doc_comment)]
    Sweep {
        /// The grid file.
        grid: PathBuf,
        /// Output directory (runs/, runs.csv, settings.csv).
        #[arg(long)]
        out: PathBuf,
        /// Runs at a time, each on one thread.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
        jobs: u64,
        /// Override a base key for every run: `--set steps=20000`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Reproduce the paper: every experiment as data (runs.csv), figures (PNG and SVG) and
    /// report.md, resumably.
    Reproduce {
        /// quick (about 10 minutes on 2 cores), paper (the full protocol) or tiny (seconds).
        #[arg(long, default_value = "quick")]
        scale: delayrl::experiment::Scale,
        /// Only these experiments: results, q-robustness, cliff-paths, cliff-risk, optimum-gap.
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Output directory.
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// Runs at a time, each on one thread.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
        jobs: u64,
        /// Restrict the results experiment to these tasks (comma-separated).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
    },
    /// Costs of the learning core: DDQN and Gaussian-model updates, and the batched forward
    /// of 50 rows against candle's in the same process.
    BenchLearn {
        /// Iterations per measurement.
        #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
        iters: u64,
    },
    /// SMBS decisions per second with the Gaussian model on CartPole-shaped networks.
    BenchSmbs {
        /// Paths M.
        #[arg(long, default_value_t = 50)]
        m: usize,
        /// Risk aversion α (the peers' benchmark uses 1.0).
        #[arg(long, default_value_t = 1.0)]
        alpha: f64,
        /// Delays, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "5,20,25")]
        delays: Vec<usize>,
        /// Decisions per timed block (5 blocks; the median is printed).
        #[arg(long, default_value_t = 2000)]
        decisions: usize,
    },
    /// Raw environment throughput (steps/s, one thread), bare and through the delay wrapper.
    BenchEnvs {
        /// Steps per task.
        #[arg(long, default_value_t = 2_000_000, value_parser = clap::value_parser!(u64).range(1..))]
        steps: u64,
        /// Delay of the wrapped run.
        #[arg(long, default_value_t = 5)]
        delay: usize,
    },
    /// Atari throughput (feature `atari`): emulator frames/s raw and through our env, SMBS
    /// decisions/s with 1 and 2 workers, and one Nature-CNN update.
    BenchAtari {
        /// Game.
        #[arg(long, default_value = "ms-pacman")]
        game: String,
        /// Emulator frames per throughput run.
        #[arg(long, default_value_t = 40_000, value_parser = clap::value_parser!(u64).range(1..))]
        frames: u64,
        /// SMBS paths M.
        #[arg(long, default_value_t = 20)]
        m: usize,
        /// Decisions per SMBS measurement.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
        decisions: u64,
        /// Measure the emulator throughput only (what `scripts/bench-peers.sh ale` compares).
        #[arg(long)]
        frames_only: bool,
    },
}

fn delay_config(delay: usize, fill: BlindPolicy) -> DelayConfig {
    DelayConfig::constant(delay).with_fill(match fill {
        BlindPolicy::Random => QueueFill::Random,
        BlindPolicy::Fixed(k) => QueueFill::Fixed(k),
    })
}

fn progress_bar(len: u64) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Envs => {
            println!(
                "{:<13} {:<5} {:>7}  {:<18} {:<9} {:<10} {:>4} {:>5}  {}",
                "name", "param", "default", "grid", "range", "obs", "acts", "γ", "steps"
            );
            for t in TASKS {
                let task = envs::make_task(t.name, None)?;
                let grid: Vec<String> = t.grid.iter().map(|g| g.to_string()).collect();
                println!(
                    "{:<13} {:<5} {:>7}  {:<18} {:<9} {:<10} {:>4} {:>5}  {}",
                    t.name,
                    t.param,
                    t.default,
                    grid.join("/"),
                    t.range,
                    task.observation_space().to_string(),
                    task.num_actions(),
                    task.gamma(),
                    task.max_episode_steps()
                );
            }
            println!();
            for t in TASKS {
                let task = envs::make_task(t.name, None)?;
                println!(
                    "{:<13} {}. Actions: {}. Source: {}.",
                    t.name,
                    t.summary,
                    task.action_names().join(", "),
                    t.source
                );
            }
            println!(
                "\n{}GAME    Atari through ALE (feature `atari`{}): param sticky, default 0.2, [0, 1]; obs Image(4x84x84, U8); \
                 minimal action set; γ 0.99; 27000 steps. The paper's games: freeway, ms-pacman, name-this-game, qbert, \
                 road-runner, star-gunner, time-pilot.",
                envs::ATARI_PREFIX,
                if cfg!(feature = "atari") { ", built in" } else { ", not in this build: bash scripts/atari.sh envs" }
            );
        }
        Command::Rollout { env, r, delay, policy, fill, episodes, seed } => {
            let stats = rollout::rollout(&env, r, delay_config(delay, fill), policy, episodes as usize, seed)?;
            let (param, default) = envs::param(&env)?;
            println!(
                "env={env} {param}={} delay={delay} policy={policy} fill={fill} seed={seed}",
                r.unwrap_or(default)
            );
            println!("{:>7} {:>10} {:>11} {:>7}  end", "episode", "return", "discounted", "length");
            for (i, s) in stats.iter().enumerate() {
                let end = if s.terminated { "terminated" } else { "truncated" };
                println!("{i:>7} {:>10.3} {:>11.4} {:>7}  {end}", s.ret, s.discounted, s.length);
            }
            let (m, sd) = mean_std(stats.iter().map(|s| s.ret));
            let (ml, _) = mean_std(stats.iter().map(|s| s.length as f64));
            println!("mean return {m:.3} ± {sd:.3} (std over {} episodes), mean length {ml:.1}", stats.len());
        }
        Command::Demo { delay, episodes, seed } => {
            println!(
                "Blind policies on every task at its default randomness, delay d = {delay}, {episodes} episodes each."
            );
            println!(
                "{:<13} {:>6} {:>3}  {:<8} {:>18} {:>11} {:>8}",
                "env", "param", "d", "policy", "return (mean±std)", "discounted", "length"
            );
            for t in TASKS {
                let n = envs::make_task(t.name, None)?.num_actions();
                let policies = std::iter::once(BlindPolicy::Random).chain((0..n).map(BlindPolicy::Fixed));
                for policy in policies {
                    let stats =
                        rollout::rollout(t.name, None, DelayConfig::constant(delay), policy, episodes as usize, seed)?;
                    let (m, sd) = mean_std(stats.iter().map(|s| s.ret));
                    let (disc, _) = mean_std(stats.iter().map(|s| s.discounted));
                    let (len, _) = mean_std(stats.iter().map(|s| s.length as f64));
                    let param = format!("{}={}", t.param, t.default);
                    println!(
                        "{:<13} {:>6} {:>3}  {:<8} {:>18} {:>11.3} {:>8.1}",
                        t.name,
                        param,
                        delay,
                        policy.to_string(),
                        format!("{m:.2} ± {sd:.2}"),
                        disc,
                        len
                    );
                }
            }
        }
        Command::TrainQ { env, r, steps, seed, out, eval_every, eval_episodes, ddqn } => {
            let ddqn = match ddqn {
                Some(path) => delayrl::config::read_table(&path)?
                    .try_into::<DdqnConfig>()
                    .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message().replace('\n', " ")))?,
                None => DdqnConfig::default(),
            };
            let r = r.unwrap_or(envs::info(&env)?.default);
            let cfg = TrainQConfig { env, r, steps, seed, eval_every, eval_episodes, ddqn };
            cfg.validate()?;
            let dir = RunDir::create(&out)?;
            dir.write_config(&cfg)?;
            let bar = progress_bar(steps as u64);
            let summary = train_q(&cfg, Some(&out), &bar)?.summary;
            bar.finish_and_clear();
            let best = summary.best.as_ref().context("train-q evaluates at least once")?;
            println!(
                "best mean return {:.2} at step {} (discounted {:.3}); {:.0} steps/s; wrote {}",
                best.mean_return,
                best.step,
                best.mean_discounted,
                summary.train_steps_per_sec,
                out.display()
            );
        }
        Command::EvalQ { dir, episodes, seed } => {
            let (cfg, q) = load_q(&dir)?;
            let task = envs::make_task(&cfg.env, Some(cfg.r))?;
            let stats = evaluate_greedy(&q, &task, episodes as usize, seed)?;
            println!(
                "env={} r={} episodes={}: mean return {:.2} ± {:.2} (std), mean discounted {:.4}",
                cfg.env, cfg.r, stats.episodes, stats.mean_return, stats.std_return, stats.mean_discounted
            );
        }
        Command::Train { config, env, r, delay, method, seed, steps, set, out } => {
            let mut flags: Vec<(&str, toml::Value)> = vec![];
            if let Some(v) = env {
                flags.push(("env", toml::Value::String(v)));
            }
            if let Some(v) = r {
                flags.push(("r", toml::Value::Float(v)));
            }
            if let Some(v) = delay {
                flags.push(("delay", int_value("--delay", v as u64)?));
            }
            if let Some(v) = method {
                flags.push(("method", toml::Value::String(v)));
            }
            if let Some(v) = seed {
                flags.push(("seed", int_value("--seed", v)?));
            }
            if let Some(v) = steps {
                flags.push(("steps", int_value("--steps", v as u64)?));
            }
            let cfg = train_config(config.as_deref(), &flags, &set)?;
            RunDir::create(&out)?.write_config(&cfg.resolved()?)?;
            let bar = progress_bar(cfg.steps as u64);
            let result = train(&cfg, Some(&out), &bar)?;
            bar.finish_and_clear();
            let s = &result.summary;
            let e = s.final_eval()?;
            println!(
                "{} {} r={} d={} seed={}: best at step {}; final eval over {} steps: return {:.3}, discounted {:.4}, per step {:.4} ({} episodes); {:.1}s, {:.0} train steps/s, {:.0} decisions/s",
                s.method,
                s.env,
                s.r,
                s.delay,
                s.seed,
                s.best_step,
                e.steps,
                e.mean_return,
                e.mean_discounted,
                e.reward_per_step,
                e.episodes,
                s.wall_s,
                s.train_steps_per_sec,
                s.decisions_per_sec
            );
        }
        Command::Eval { dir, steps, seed } => {
            let (cfg, mut agent) = load_run(&dir)?;
            let steps = steps.unwrap_or(cfg.final_eval_steps);
            let e = agent.evaluate(&cfg.task()?, cfg.delay_config(), steps, seed)?;
            println!(
                "{} {} d={}: {} steps, {} episodes: return {:.3}, discounted {:.4}, per step {:.4}",
                cfg.method,
                cfg.env,
                cfg.delay,
                e.steps,
                e.episodes,
                e.mean_return,
                e.mean_discounted,
                e.reward_per_step
            );
        }
        Command::Sweep { grid, out, jobs, set } => {
            let mut file = sweep::GridFile::read(&grid)?;
            apply_sets(&mut file.base, &set)?;
            let runs = file.expand()?;
            let bar = ProgressBar::new(runs.len() as u64);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs (eta {eta})")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            let rows = sweep::run_sweep(&runs, &out, jobs as usize, &bar)?;
            bar.finish_and_clear();
            let stats = sweep::setting_stats(&rows);
            io::write_csv(&out.join("settings.csv"), &stats)?;
            println!("{} runs finished; wrote {}/runs.csv and settings.csv", rows.len(), out.display());
            println!(
                "{:<13} {:>6} {:>3} {:<13} {:>5} {:>10} {:>18} {:>10} {:>18}",
                "env", "r", "d", "method", "seeds", "top4 ret", "mean ± std ret", "top4 disc", "mean ± std disc"
            );
            for s in &stats {
                println!(
                    "{:<13} {:>6} {:>3} {:<13} {:>5} {:>10.3} {:>18} {:>10.4} {:>18}",
                    s.env,
                    s.r,
                    s.delay,
                    s.method,
                    s.seeds,
                    s.top4_return,
                    format!("{:.3} ± {:.3}", s.mean_return, s.std_return),
                    s.top4_discounted,
                    format!("{:.4} ± {:.4}", s.mean_discounted, s.std_discounted)
                );
            }
        }
        Command::Reproduce { scale, only, out, jobs, tasks } => {
            let params = delayrl::experiment::ScaleParams::of(scale);
            let opts = delayrl::experiment::ReproOptions { scale, only, out: out.clone(), jobs: jobs as usize, tasks };
            delayrl::experiment::check_options(&opts)?;
            if opts.only.iter().any(|o| o != "atari") || opts.only.is_empty() {
                eprintln!("reproducing at scale {scale:?} into {}; shrunk: {}", out.display(), params.shrunk());
            } else {
                eprintln!("reproducing Atari at scale {scale:?} into {}", out.display());
            }
            let t = std::time::Instant::now();
            let claims = delayrl::experiment::reproduce(&opts)?;
            for c in &claims {
                println!("{:<14} {}", c.verdict.to_string(), c.text);
            }
            println!("wrote {}/report.md, runs.csv and figures/ in {:.0} s", out.display(), t.elapsed().as_secs_f64());
        }
        Command::BenchLearn { iters } => {
            let c = delayrl::bench::bench_learning(iters as usize)?;
            println!("one thread, CartPole-sized 2x64 networks, batch 64");
            println!("DDQN update             {:>9.1} us", c.ddqn_update_us);
            println!("Gaussian-model update   {:>9.1} us", c.gaussian_update_us);
            println!("forward, 50 rows (ours) {:>9.2} us", c.forward50_us);
            println!(
                "forward, 50 rows candle {:>9.2} us  -> ours is {:.1}x faster",
                c.forward50_candle_us,
                c.forward50_candle_us / c.forward50_us
            );
        }
        Command::BenchSmbs { m, alpha, delays, decisions } => {
            println!("SMBS M={m} alpha={alpha}, Gaussian model 6-64-64-9 and Q 4-64-64-2, one thread");
            for (d, rate) in delayrl::bench::bench_smbs(m, alpha, &delays, decisions.max(1))? {
                println!("  d={d:2} M={m}: {rate:9.0} decisions/s = {:7.1} us/decision", 1e6 / rate);
            }
        }
        Command::BenchAtari { game, frames, m, decisions, frames_only } => {
            bench_atari(&game, frames as usize, m, decisions as usize, frames_only)?
        }
        Command::BenchEnvs { steps, delay } => {
            println!("steps={steps} per task, random actions, one thread; delayed run uses d={delay}");
            println!("{:<13} {:>14} {:>16} {:>8}", "env", "bare steps/s", "delayed steps/s", "ratio");
            for t in TASKS {
                let (bare, delayed) = delayrl::bench::bench_env(t.name, steps as usize, delay)?;
                println!("{:<13} {:>14.0} {:>16.0} {:>8.2}", t.name, bare, delayed, delayed / bare);
            }
        }
    }
    Ok(())
}

#[cfg(feature = "atari")]
fn bench_atari(game: &str, frames: usize, m: usize, decisions: usize, frames_only: bool) -> Result<()> {
    let b = delayrl::bench::atari::bench_all(game, frames, m, decisions, frames_only)?;
    println!("{game}: sticky 0.2, frameskip 4, one thread unless workers say otherwise");
    let (raw, wrapped) = (b.raw_frames_per_sec, b.wrapped_frames_per_sec);
    println!(
        "  emulator frames/s: bare ALE {raw:.0}, through AtariGame+TimeLimit+Delayed(5) {wrapped:.0} (ratio {:.2}; {:.0} agent steps/s)",
        wrapped / raw,
        wrapped / 4.0
    );
    for (d, one, two) in b.smbs {
        println!(
            "  SMBS M={m} d={d:2}: 1 worker {one:7.2} decisions/s ({:6.1} ms), 2 workers {two:7.2} decisions/s ({:6.1} ms), speed-up {:.2}",
            1e3 / one,
            1e3 / two,
            two / one
        );
    }
    if let Some((update, forward)) = b.cnn_us {
        println!(
            "  Nature CNN: one DDQN update (batch 32) {:.1} ms; Q of {m} states {:.2} ms",
            update / 1e3,
            forward / 1e3
        );
    }
    Ok(())
}

#[cfg(not(feature = "atari"))]
fn bench_atari(_: &str, _: usize, _: usize, _: usize, _: bool) -> Result<()> {
    Err(anyhow::anyhow!(ATARI_MISSING))
}

/// What a build without the `atari` feature says when asked for Atari.
#[cfg(not(feature = "atari"))]
const ATARI_MISSING: &str = "this binary was built without Atari: run `bash scripts/atari.sh ARGS` (it sets ALE up and builds with --features atari)";

fn main() -> ExitCode {
    // Die quietly when stdout is closed early (`delayrl demo | head`), as Unix tools do,
    // instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Keep freed tensor buffers in the heap instead of returning each to the kernel: candle
    // allocates megabyte buffers per op, and re-faulting their pages cost the Nature-CNN
    // update 160 ms instead of 115 ms (measured with bench-atari's update loop).
    #[cfg(target_os = "linux")]
    // SAFETY: mallopt only changes allocator thresholds; nothing has been allocated yet.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Small networks are fastest on one thread. SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            print!("{e}");
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            eprint!("{}", e.render());
            return ExitCode::from(2);
        }
        Err(e) => {
            let text = e.render().to_string();
            let line = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("error: bad arguments");
            eprintln!("{line}");
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::from(2)
        }
    }
}

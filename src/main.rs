//! The `delayrl` command line: a thin layer over the library.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use delayrl::env::{DelayConfig, QueueFill};
use delayrl::envs::{self, TASKS};
use delayrl::rollout::{self, BlindPolicy, mean_std};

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
    /// Raw environment throughput (steps/s, one thread), bare and through the delay wrapper.
    BenchEnvs {
        /// Steps per task.
        #[arg(long, default_value_t = 2_000_000, value_parser = clap::value_parser!(u64).range(1..))]
        steps: u64,
        /// Delay of the wrapped run.
        #[arg(long, default_value_t = 5)]
        delay: usize,
    },
}

fn delay_config(delay: usize, fill: BlindPolicy) -> DelayConfig {
    DelayConfig::constant(delay).with_fill(match fill {
        BlindPolicy::Random => QueueFill::Random,
        BlindPolicy::Fixed(k) => QueueFill::Fixed(k),
    })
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
        }
        Command::Rollout { env, r, delay, policy, fill, episodes, seed } => {
            let stats = rollout::rollout(&env, r, delay_config(delay, fill), policy, episodes as usize, seed)?;
            let info = envs::info(&env)?;
            println!(
                "env={env} {}={} delay={delay} policy={policy} fill={fill} seed={seed}",
                info.param,
                r.unwrap_or(info.default)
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
        Command::BenchEnvs { steps, delay } => {
            println!("steps={steps} per task, random actions, one thread; delayed run uses d={delay}");
            println!("{:<13} {:>14} {:>16} {:>8}", "env", "bare steps/s", "delayed steps/s", "ratio");
            for t in TASKS {
                let (bare, delayed) = rollout::bench_env(t.name, steps as usize, delay)?;
                println!("{:<13} {:>14.0} {:>16.0} {:>8.2}", t.name, bare, delayed, delayed / bare);
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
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

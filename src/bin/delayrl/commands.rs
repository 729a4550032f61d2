//! One function per command: each turns its arguments into library calls and prints the
//! result.

use anyhow::{Context, Result};
use indicatif::ProgressBar;

use delayrl::config::{apply_sets, int_value, train_config};
use delayrl::io;
use delayrl::q::DdqnConfig;
use delayrl::sweep;
use delayrl::train::q_star::{TrainQConfig, evaluate_greedy, load_q};
use delayrl::train::{RunDir, load_run};

use delayrl::env::{DelayConfig, QueueFill};
use delayrl::envs::{self, TASKS};
use delayrl::rollout;
use delayrl::stats::mean_std;

use crate::args::*;

/// Runs the parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Envs => envs(),
        Command::Rollout(a) => rollout(a),
        Command::Demo(a) => demo(a),
        Command::TrainQ(a) => train_q(a),
        Command::EvalQ(a) => eval_q(a),
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Sweep(a) => sweep(a),
        Command::SweepTask(a) => sweep_task(a),
        Command::AtariTask(a) => atari_task(a),
        Command::Reproduce(a) => reproduce(a),
        Command::BenchLearn(a) => bench_learn(a),
        Command::BenchSmbs(a) => bench_smbs(a),
        Command::BenchEnvs(a) => bench_envs(a),
        Command::BenchAtari(a) => bench_atari(a),
    }
}

fn envs() -> Result<()> {
    println!(
        "{:<13} {:<5} {:>7}  {:<18} {:<9} {:<14} {:>4} {:>5}  steps",
        "name", "param", "default", "grid", "range", "obs", "acts", "γ"
    );
    for t in TASKS {
        let task = envs::make_task(t.name, None)?;
        let grid: Vec<String> = t.grid.iter().map(|g| g.to_string()).collect();
        println!(
            "{:<13} {:<5} {:>7}  {:<18} {:<9} {:<14} {:>4} {:>5}  {}",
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
        println!("{:<13} {}. Actions: {}. Source: {}.", t.name, t.summary, task.action_names().join(", "), t.source);
    }
    println!("\n{}", envs::atari_summary());
    Ok(())
}

fn rollout(a: RolloutArgs) -> Result<()> {
    let RolloutArgs { env, r, delay, action_delay, timestamps, policy, fill, episodes, seed } = a;
    let cfg = DelayConfig::of(delay, action_delay, timestamps).with_fill(fill);
    let label = cfg.describe();
    let stats = rollout::rollout(&env, r, cfg, policy, episodes as usize, seed)?;
    let (param, default) = envs::param(&env)?;
    println!("env={env} {param}={} delay={label} policy={policy} fill={fill} seed={seed}", r.unwrap_or(default));
    println!("{:>7} {:>10} {:>11} {:>7}  end", "episode", "return", "discounted", "length");
    for (i, s) in stats.iter().enumerate() {
        let end = if s.terminated { "terminated" } else { "truncated" };
        println!("{i:>7} {:>10.3} {:>11.4} {:>7}  {end}", s.ret, s.discounted, s.length);
    }
    let (m, sd) = mean_std(stats.iter().map(|s| s.ret));
    let (ml, _) = mean_std(stats.iter().map(|s| s.length as f64));
    println!("mean return {m:.3} ± {sd:.3} (std over {} episodes), mean length {ml:.1}", stats.len());
    Ok(())
}

fn demo(a: DemoArgs) -> Result<()> {
    let DemoArgs { delay, episodes, seed } = a;
    println!("Blind policies on every task at its default randomness, delay d = {delay}, {episodes} episodes each.");
    println!(
        "{:<13} {:>6} {:>3}  {:<8} {:>18} {:>11} {:>8}",
        "env", "param", "d", "policy", "return (mean±std)", "discounted", "length"
    );
    for t in TASKS {
        let n = envs::make_task(t.name, None)?.num_actions();
        let policies = std::iter::once(QueueFill::Random).chain((0..n).map(QueueFill::Fixed));
        for policy in policies {
            let stats = rollout::rollout(t.name, None, DelayConfig::constant(delay), policy, episodes as usize, seed)?;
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
    Ok(())
}

fn train_q(a: TrainQArgs) -> Result<()> {
    let TrainQArgs { env, r, steps, seed, out, eval_every, eval_episodes, ddqn } = a;
    let ddqn = match ddqn {
        Some(path) => delayrl::config::read_table(&path)?
            .try_into::<DdqnConfig>()
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message().replace('\n', " ")))?,
        None => DdqnConfig::default(),
    };
    let r = r.unwrap_or(envs::info(&env)?.default);
    let cfg = TrainQConfig { env, r, steps, seed, eval_every, eval_episodes, ddqn }.resolved();
    cfg.validate()?;
    let dir = RunDir::create(&out)?;
    dir.write_config(&cfg)?;
    let bar = progress_bar(steps as u64);
    let summary = delayrl::train::q_star::train_q(&cfg, Some(&out), &bar)?.summary;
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
    Ok(())
}

fn eval_q(a: EvalQArgs) -> Result<()> {
    let EvalQArgs { dir, episodes, seed } = a;
    let (cfg, q) = load_q(&dir)?;
    let task = envs::make_task(&cfg.env, Some(cfg.r))?;
    let stats = evaluate_greedy(&q, &task, episodes as usize, seed)?;
    println!(
        "env={} r={} episodes={}: mean return {:.2} ± {:.2} (std), mean discounted {:.4}",
        cfg.env, cfg.r, stats.episodes, stats.mean_return, stats.std_return, stats.mean_discounted
    );
    Ok(())
}

fn train(a: TrainArgs) -> Result<()> {
    let TrainArgs { config, env, r, delays, method, seed, steps, set, out, force, resume } = a;
    let cfg = if resume {
        RunDir::resume(&out)?
    } else {
        let cfg = train_settings(config.as_deref(), env, r, delays, method, seed, steps, &set)?;
        let dir = if force { RunDir::replace(&out)? } else { RunDir::create(&out)? };
        dir.write_config(&cfg.resolved()?)?;
        cfg
    };
    let bar = progress_bar(cfg.steps as u64);
    let result = delayrl::train::train(&cfg, Some(&out), &bar)?;
    bar.finish_and_clear();
    let s = &result.summary;
    let e = s.final_eval()?;
    println!(
        "{} {} r={} d={} seed={}: best at step {}; final eval over {} steps: return {:.3}, discounted {:.4}, per step {:.4} ({} episodes); {:.1}s, {:.0} train steps/s, {:.0} decisions/s",
        s.method,
        s.env,
        s.r,
        cfg.delay_config().describe(),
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
    Ok(())
}

/// A flag's value as the config value `TrainConfig` itself would write (a constant delay as
/// an integer, any other form as its string, timestamps by name).
fn config_value(flag: &str, v: &impl serde::Serialize) -> Result<toml::Value> {
    toml::Value::try_from(v).map_err(|e| anyhow::anyhow!("{flag}: {e}"))
}

/// The run config from the TOML file, the flags and the `--set`s, validated.
#[allow(clippy::too_many_arguments)]
fn train_settings(
    config: Option<&std::path::Path>,
    env: Option<String>,
    r: Option<f64>,
    delays: DelayFlags,
    method: Option<String>,
    seed: Option<u64>,
    steps: Option<usize>,
    set: &[String],
) -> Result<delayrl::train::TrainConfig> {
    let mut flags: Vec<(&str, toml::Value)> = vec![];
    if let Some(v) = env {
        flags.push(("env", toml::Value::String(v)));
    }
    if let Some(v) = r {
        flags.push(("r", toml::Value::Float(v)));
    }
    if let Some(v) = &delays.delay {
        flags.push(("delay", config_value("--delay", v)?));
    }
    if let Some(v) = &delays.action_delay {
        flags.push(("action_delay", config_value("--action-delay", v)?));
    }
    if let Some(v) = &delays.timestamps {
        flags.push(("timestamps", config_value("--timestamps", v)?));
    }
    if let Some(v) = method {
        // Named here, so an unknown method is an error about --method, not about a config key.
        let m: delayrl::policy::Method = v.parse().map_err(|e: String| anyhow::anyhow!("--method: {e}"))?;
        flags.push(("method", toml::Value::String(m.name().into())));
    }
    if let Some(v) = seed {
        flags.push(("seed", int_value("--seed", v)?));
    }
    if let Some(v) = steps {
        flags.push(("steps", int_value("--steps", v as u64)?));
    }
    Ok(train_config(config, &flags, set)?)
}

fn eval(a: EvalArgs) -> Result<()> {
    let EvalArgs { dir, steps, seed, delays: DelayFlags { delay, action_delay, timestamps } } = a;
    let (mut cfg, mut agent) = load_run(&dir)?;
    let steps = steps.unwrap_or(cfg.final_eval_steps);
    let seed = seed.unwrap_or(cfg.final_eval_seed());
    cfg.delay = delay.unwrap_or(cfg.delay);
    cfg.action_delay = action_delay.unwrap_or(cfg.action_delay);
    cfg.timestamps = timestamps.unwrap_or(cfg.timestamps);
    let e = agent.evaluate(&cfg.task()?, &cfg.delay_config(), steps, seed)?;
    println!(
        "{} {} d={}: {} steps, {} episodes: return {:.3}, discounted {:.4}, per step {:.4}",
        cfg.method,
        cfg.env,
        cfg.delay_config().describe(),
        e.steps,
        e.episodes,
        e.mean_return,
        e.mean_discounted,
        e.reward_per_step
    );
    Ok(())
}

fn sweep(a: SweepArgs) -> Result<()> {
    let SweepArgs { grid, out, jobs, set, slurm, slurm_dry_run, runs_per_task, slurm_opt, only_missing, collect } = a;
    // A run snapshot that `sweep --slurm` wrote (.json) stands for its grid.
    let runs = if grid.extension().is_some_and(|e| e == "json") {
        if !set.is_empty() {
            anyhow::bail!(
                "--set: {} is a run snapshot, whose configs are complete; --set goes with a grid file",
                grid.display()
            );
        }
        delayrl::slurm::read_runs(&grid)?
    } else {
        let mut file = sweep::GridFile::read(&grid)?;
        apply_sets(&mut file.base, &set)?;
        file.expand()?
    };
    if collect {
        return sweep_collect(&runs, &grid, &set, &out);
    }
    if slurm || slurm_dry_run {
        let opts = delayrl::slurm::SlurmOptions::new(runs_per_task as usize, &slurm_opt)?;
        let s = delayrl::slurm::submit(&runs, &out, &opts, only_missing, slurm_dry_run, true)?;
        match (&s.job, s.indices.is_empty()) {
            (_, true) => println!("all {} runs are finished: nothing to submit", runs.len()),
            (None, false) => {
                let collect = s.script.with_file_name("collect.sbatch");
                println!(
                    "wrote {} ({} array tasks) and {}; submit them with: job=$(sbatch --parsable {}) && sbatch --dependency=afterany:$job {}",
                    s.script.display(),
                    s.indices.len(),
                    collect.display(),
                    s.script.display(),
                    collect.display()
                )
            }
            (Some(job), false) => println!(
                "submitted job {job}: {} array tasks for {} runs ({}); job {} writes runs.csv after it; any time: delayrl sweep {} --out {} --collect",
                s.indices.len(),
                runs.len(),
                s.script.display(),
                s.collect_job.as_deref().unwrap_or("-"),
                grid.display(),
                out.display()
            ),
        }
        return Ok(());
    }
    if only_missing || !slurm_opt.is_empty() || runs_per_task != 1 {
        anyhow::bail!("--only-missing, --slurm-opt and --runs-per-task go with --slurm (or --slurm-dry-run)");
    }
    let bar = delayrl::progress::bar(runs.len() as u64, "{elapsed_precise} [{bar:30}] {pos}/{len} runs (eta {eta})");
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
    Ok(())
}

/// `sweep --collect`: the CSVs from what has finished, and what has not.
fn sweep_collect(runs: &[sweep::Run], grid: &std::path::Path, set: &[String], out: &std::path::Path) -> Result<()> {
    let c = delayrl::slurm::collect(runs, out)?;
    io::write_csv(&out.join("settings.csv"), &sweep::setting_stats(&c.rows))?;
    println!("{} of {} runs finished; wrote {}/runs.csv and settings.csv", c.rows.len(), runs.len(), out.display());
    for (id, why) in &c.failed {
        println!("failed: {id}: {why}");
    }
    match &c.sacct {
        Some(states) => states.iter().for_each(|s| println!("sacct: {s}")),
        None => println!("(sacct has no accounting here; failures come from {}/slurm/failed/)", out.display()),
    }
    if c.missing.is_empty() {
        return Ok(());
    }
    println!("missing: {}", c.missing.join(" "));
    println!("resubmit them with: {}", delayrl::slurm::resubmit_command(grid, set, out, c.options.as_ref()));
    Err(delayrl::error::Error::Incomplete {
        missing: c.missing.len(),
        total: runs.len(),
        dir: out.display().to_string(),
    }
    .into())
}

fn sweep_task(a: SweepTaskArgs) -> Result<()> {
    let SweepTaskArgs { grid, out, index, runs_per_task } = a;
    let runs = delayrl::slurm::read_runs(&grid)?;
    let r = delayrl::slurm::run_task(&runs, &out, index as usize, runs_per_task as usize)?;
    println!(
        "task {index}: trained {} [{}], cached {} [{}], left to another task {} [{}]",
        r.trained.len(),
        r.trained.join(" "),
        r.cached.len(),
        r.cached.join(" "),
        r.busy.len(),
        r.busy.join(" ")
    );
    Ok(())
}

#[cfg(feature = "atari")]
fn atari_task(a: AtariTaskArgs) -> Result<()> {
    use delayrl::experiment::atari::{Stage, run_item};
    let stage: Stage = a.stage.parse().map_err(|e| delayrl::error::config_err("--stage", e))?;
    run_item(a.scale, &a.out, stage, a.index as usize)?;
    println!("atari {} item {}: done", a.stage, a.index);
    Ok(())
}

#[cfg(not(feature = "atari"))]
fn atari_task(_: AtariTaskArgs) -> Result<()> {
    Err(delayrl::error::config_err(
        "atari-task",
        "this binary was built without Atari: build it with --features atari (bash scripts/atari.sh)",
    )
    .into())
}

fn reproduce(a: ReproduceArgs) -> Result<()> {
    let ReproduceArgs { scale, only, out, jobs, tasks, set, slurm, slurm_dry_run, runs_per_task, slurm_opt } = a;
    let opts = delayrl::experiment::ReproOptions { scale, only, out: out.clone(), jobs: jobs as usize, tasks, set };
    delayrl::experiment::check_options(&opts)?;
    if slurm || slurm_dry_run {
        let slurm_opts = delayrl::slurm::SlurmOptions::new(runs_per_task as usize, &slurm_opt)?;
        let s = delayrl::slurm::submit_reproduce(&opts, &slurm_opts, slurm_dry_run)?;
        for (name, a) in &s.arrays {
            match (&a.job, a.indices.is_empty()) {
                (_, true) => println!("{name}: every run finished, no array"),
                (Some(job), false) => println!("{name}: job {job}, {} array tasks", a.indices.len()),
                (None, false) => println!("{name}: {} ({} array tasks)", a.script.display(), a.indices.len()),
            }
        }
        match &s.job {
            Some(job) => println!("reproduction: job {job} after them; its report: {}/report.md", out.display()),
            None => println!("reproduction: {} (after the arrays)", s.script.display()),
        }
        return Ok(());
    }
    if runs_per_task != 1 || !slurm_opt.is_empty() {
        anyhow::bail!("--slurm-opt and --runs-per-task go with --slurm (or --slurm-dry-run)");
    }
    let params = opts.params()?;
    if opts.only.iter().any(|o| o != "atari") || opts.only.is_empty() {
        eprintln!("reproducing at scale {scale} into {}; shrunk: {}", out.display(), params.shrunk());
    } else {
        eprintln!("reproducing Atari at scale {scale} into {}", out.display());
    }
    let t = std::time::Instant::now();
    let claims = delayrl::experiment::reproduce(&opts)?;
    for c in &claims {
        println!("{:<14} {}", c.verdict.to_string(), c.text);
    }
    println!("wrote {}/report.md, runs.csv and figures/ in {:.0} s", out.display(), t.elapsed().as_secs_f64());
    Ok(())
}

fn bench_learn(a: BenchLearnArgs) -> Result<()> {
    let BenchLearnArgs { iters, json } = a;
    let c = delayrl::bench::bench_learning(iters as usize)?;
    if json {
        println!("{}", serde_json::json!({ "bench": "learn", "iters": iters, "us": c }));
        return Ok(());
    }
    println!("one thread, CartPole-sized 2x64 networks, batch 64");
    println!("DDQN update             {:>9.1} us", c.ddqn_update_us);
    println!("Gaussian-model update   {:>9.1} us", c.gaussian_update_us);
    println!("forward, 50 rows (ours) {:>9.2} us", c.forward50_us);
    println!(
        "forward, 50 rows candle {:>9.2} us  -> ours is {:.1}x faster",
        c.forward50_candle_us,
        c.forward50_candle_us / c.forward50_us
    );
    Ok(())
}

fn bench_smbs(a: BenchSmbsArgs) -> Result<()> {
    let BenchSmbsArgs { m, alpha, delays, decisions, json } = a;
    let rates = delayrl::bench::bench_smbs(m, alpha, &delays, decisions.max(1))?;
    let peak = delayrl::bench::peak_gflops();
    let flops = |d| delayrl::bench::smbs_flops(&[6, 64, 64, 9], &[4, 64, 64, 2], m, d);
    if json {
        let rows: Vec<_> = rates
            .iter()
            .map(|&(d, rate)| {
                serde_json::json!({ "d": d, "m": m, "alpha": alpha, "decisions_per_sec": rate,
                    "gflops": rate * flops(d) / 1e9 })
            })
            .collect();
        println!("{}", serde_json::json!({ "bench": "smbs", "peak_gflops": peak, "rows": rows }));
        return Ok(());
    }
    println!("SMBS M={m} alpha={alpha}, Gaussian model 6-64-64-9 and Q 4-64-64-2, one thread");
    println!("f32 peak of our matrix kernel on this core (256^3 product): {peak:.1} GFLOP/s");
    println!(
        "(FLOP counts are of the dense products; the kernels skip zero inputs and the paths' shared first step, so the rate is an effective one)"
    );
    for (d, rate) in rates {
        let gflops = rate * flops(d) / 1e9;
        println!(
            "  d={d:2} M={m}: {rate:9.0} decisions/s = {:7.1} us/decision; {:.2} MFLOP each, {gflops:.1} GFLOP/s effective = {:.0}% of peak",
            1e6 / rate,
            flops(d) / 1e6,
            100.0 * gflops / peak
        );
    }
    Ok(())
}

fn bench_envs(a: BenchEnvsArgs) -> Result<()> {
    let BenchEnvsArgs { steps, delay, rounds, json } = a;
    let mut rows = vec![];
    if !json {
        println!("steps={steps} per task and round, random actions, one thread; delayed run uses d={delay}");
        println!("the layers take turns for {rounds} rounds; each figure is the layer's median round");
        println!("'make' is TimeLimit(TaskEnv(task)), what envs::make and gymnasium.make return");
        println!("'delayed' copies each step out (step_into); 'view' borrows it from the wrapper (step_view)");
        println!(
            "{:<13} {:>14} {:>12} {:>12} {:>12} {:>14} {:>12} {:>11}",
            "env", "make steps/s", "task", "TaskEnv", "delayed", "delayed/make", "view", "view/make"
        );
    }
    for t in TASKS {
        let r = delayrl::bench::bench_env(t.name, steps as usize, delay, rounds as usize)?;
        if json {
            rows.push(serde_json::json!({ "env": t.name, "delay": delay, "steps": steps, "rounds": rounds, "steps_per_sec": r }));
        } else {
            println!(
                "{:<13} {:>14.0} {:>12.0} {:>12.0} {:>12.0} {:>14.2} {:>12.0} {:>11.2}",
                t.name,
                r.time_limit,
                r.task,
                r.task_env,
                r.delayed,
                r.delayed / r.time_limit,
                r.delayed_view,
                r.delayed_view / r.time_limit
            );
        }
    }
    if json {
        println!("{}", serde_json::json!({ "bench": "envs", "rows": rows }));
    }
    Ok(())
}

fn bench_atari(a: BenchAtariArgs) -> Result<()> {
    let BenchAtariArgs { game, frames, m, decisions, frames_only, json } = a;
    atari_bench(&game, frames as usize, m, decisions as usize, frames_only, json)?;
    Ok(())
}

fn progress_bar(len: u64) -> ProgressBar {
    delayrl::progress::bar(len, "{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}")
}

#[cfg(feature = "atari")]
fn atari_bench(game: &str, frames: usize, m: usize, decisions: usize, frames_only: bool, json: bool) -> Result<()> {
    use delayrl::experiment::Scale;
    let b = delayrl::bench::atari::bench_all(game, frames, m, decisions, frames_only)?;
    let cpu = if frames_only {
        None
    } else {
        Some(delayrl::experiment::atari::projected_cpu_seconds(&[Scale::Quick, Scale::Paper])?)
    };
    if json {
        let smbs: Vec<_> = b
            .smbs
            .iter()
            .map(|&(d, one, two)| serde_json::json!({ "d": d, "m": m, "decisions_per_sec": [one, two] }))
            .collect();
        let cnn = b.cnn.map(|c| {
            serde_json::json!({ "update_us": c.update_us, "update_us_2_threads": c.update_us_2, "candle_update_us": c.candle_update_us, "q_us": c.q_us, "q_states": m, "update_gflops": c.gflops, "gemm_peak_gflops": c.peak_gflops })
        });
        let projected = cpu.map(|c| serde_json::json!({ "quick": c[0] / 3600.0, "paper": c[1] / 3600.0 }));
        println!(
            "{}",
            serde_json::json!({
                "bench": "atari",
                "game": game,
                "raw_frames_per_sec": b.raw_frames_per_sec,
                "wrapped_frames_per_sec": b.wrapped_frames_per_sec,
                "vector_agent_steps_per_sec": b.vector.map(|(one, two)| [one, two]),
                "smbs": smbs,
                "cnn": cnn,
                "projected_cpu_hours": projected,
            })
        );
        return Ok(());
    }
    println!("{game}: sticky 0.2, frameskip 4, one thread unless workers say otherwise");
    let (raw, wrapped) = (b.raw_frames_per_sec, b.wrapped_frames_per_sec);
    println!(
        "  emulator frames/s: bare ALE {raw:.0}, through AtariGame+TimeLimit+Delayed(5) {wrapped:.0} (ratio {:.2}; {:.0} agent steps/s)",
        wrapped / raw,
        wrapped / 4.0
    );
    if let Some((one, two)) = b.vector {
        println!(
            "  vector of 2 delayed games: {one:.0} agent steps/s on 1 thread, {two:.0} on 2 (speed-up {:.2})",
            two / one
        );
    }
    for (d, one, two) in b.smbs {
        println!(
            "  SMBS M={m} d={d:2}: 1 worker {one:7.2} decisions/s ({:6.1} ms), 2 workers {two:7.2} decisions/s ({:6.1} ms), speed-up {:.2}",
            1e3 / one,
            1e3 / two,
            two / one
        );
    }
    if let Some(c) = b.cnn {
        let candle = c.candle_update_us.unwrap_or(f64::NAN);
        println!(
            "  Nature CNN: one DDQN update (batch 32) {:.1} ms fused ({:.1} ms on 2 threads, speed-up {:.2}), {:.1} ms through candle's graph (ratio {:.2}); Q of {m} states {:.2} ms",
            c.update_us / 1e3,
            c.update_us_2 / 1e3,
            c.update_us / c.update_us_2,
            candle / 1e3,
            candle / c.update_us,
            c.q_us / 1e3
        );
        println!(
            "  Nature CNN update: {:.1} GFLOP/s, against gemm's measured peak here of {:.1} GFLOP/s on one thread ({:.0}%); {:.1} GFLOP/s on 2 threads",
            c.gflops,
            c.peak_gflops,
            100.0 * c.gflops / c.peak_gflops,
            c.gflops * c.update_us / c.update_us_2
        );
    }
    if let Some(cpu) = cpu {
        println!(
            "  reproduce --only atari, projected from costs measured here: quick {:.1} CPU-hours, paper {:.0} CPU-hours",
            cpu[0] / 3600.0,
            cpu[1] / 3600.0
        );
    }
    Ok(())
}

#[cfg(not(feature = "atari"))]
fn atari_bench(_: &str, _: usize, _: usize, _: usize, _: bool, _: bool) -> Result<()> {
    Err(anyhow::anyhow!(ATARI_MISSING))
}

/// What a build without the `atari` feature says when asked for Atari.
#[cfg(not(feature = "atari"))]
const ATARI_MISSING: &str = "this binary was built without Atari: run `bash scripts/atari.sh ARGS` (it sets ALE up and builds with --features atari)";

//! Sweeps: a grid of runs (task × r × d × method × seed, or any config keys), run `jobs` at
//! a time, resumable, with one `runs.csv` row per finished run and the protocol's
//! per-setting statistics.
//!
//! A grid file is TOML: `[base]` holds any [`TrainConfig`] keys, `[grid]` maps config keys
//! (dotted for nested ones, e.g. `"smbs.alpha"`) to lists of values.
//!
//! ```toml
//! [base]
//! steps = 100000
//! [grid]
//! env = ["frozen-lake"]
//! r = [0.1]
//! delay = [5]
//! method = ["smbs", "delayed-q", "amdp"]
//! seed = [0, 1, 2, 3, 4]
//! ```
//!
//! Each run lives in `OUT/runs/<id>/`; its `summary.json` is written last, so a run with a
//! summary is finished and is skipped on a rerun, and one without is redone from scratch.
//! `runs.csv` is rebuilt from the summaries in grid order, so an interrupted and resumed
//! sweep writes the same file as an uninterrupted one.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{config_from_table, set_key};
use crate::error::{Error, Result, config_err, format_err};
use crate::io;
use crate::policy::Method;
use crate::train::{RunDir, RunStatus, RunSummary, TrainConfig, train};

/// A parsed grid file.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridFile {
    /// Keys shared by every run.
    #[serde(default)]
    pub base: toml::Table,
    /// Keys to vary, each with its list of values.
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
}

/// One run of a sweep.
#[derive(Clone, Debug)]
pub struct Run {
    /// Directory name, from the grid values.
    pub id: String,
    /// Its config.
    pub config: TrainConfig,
}

fn value_label(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string().replace(['[', ']', ' ', '"'], "").replace(',', "-"),
    }
}

impl GridFile {
    /// Reads a grid file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io { path: path.display().to_string(), err: e })?;
        toml::from_str(&text).map_err(|e| format_err(path, e.message()))
    }

    /// Every run of the grid, in order (the last key varies fastest), each config
    /// validated — so a bad grid fails before anything is written.
    pub fn expand(&self) -> Result<Vec<Run>> {
        let keys: Vec<&String> = self.grid.keys().collect();
        for (k, vs) in &self.grid {
            if vs.is_empty() {
                return Err(config_err(&format!("grid.{k}"), "needs at least one value"));
            }
        }
        let total: usize = self.grid.values().map(|v| v.len()).product();
        let mut runs = Vec::with_capacity(total);
        let mut seen = std::collections::HashSet::new();
        // A quoted dotted key in [base] ("ddqn.lr" = ...) means the nested key, as in [grid].
        let mut base = toml::Table::new();
        for (k, v) in &self.base {
            set_key(&mut base, k, v.clone())?;
        }
        for n in 0..total {
            let mut table = base.clone();
            let mut rest = n;
            let mut labels = vec![];
            for k in keys.iter().rev() {
                let vs = &self.grid[*k];
                let v = &vs[rest % vs.len()];
                rest /= vs.len();
                set_key(&mut table, k, v.clone())?;
                labels.push(format!("{}={}", k, value_label(v)));
            }
            labels.reverse();
            let id = if labels.is_empty() { "run".to_string() } else { labels.join(",") };
            let id: String =
                id.chars().map(|c| if c.is_ascii_alphanumeric() || "=.,-_".contains(c) { c } else { '_' }).collect();
            if !seen.insert(id.clone()) {
                return Err(config_err("grid", format!("two runs share the id {id}")));
            }
            let config = config_from_table(table, &format!("run {id}"))?;
            if config.delay_config().constant_split().is_none() {
                // Its rows and settings key on the integer delay, which would merge processes.
                return Err(config_err(
                    &format!("run {id}"),
                    "sweep grids take constant delays; train a random delay with `delayrl train --delay ...` and compare with `delayrl eval RUN --delay ...`",
                ));
            }
            runs.push(Run { id, config });
        }
        Ok(runs)
    }
}

/// One row of `runs.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    /// Run id.
    pub id: String,
    /// Task.
    pub env: String,
    /// Randomness parameter.
    pub r: f64,
    /// Delay.
    pub delay: usize,
    /// Method.
    pub method: Method,
    /// Seed.
    pub seed: u64,
    /// SMBS paths.
    pub m: usize,
    /// SMBS α.
    pub alpha: f64,
    /// Training steps.
    pub steps: usize,
    /// Agent steps of each periodic evaluation.
    pub eval_steps: usize,
    /// Agent steps of the final evaluation.
    pub final_eval_steps: usize,
    /// How the pending actions are filled at reset.
    pub fill: String,
    /// A short hash of the run's fully resolved config.
    pub config: String,
    /// Best checkpoint step.
    pub best_step: usize,
    /// Final evaluation: mean undiscounted return.
    pub mean_return: f64,
    /// Final evaluation: mean discounted return.
    pub mean_discounted: f64,
    /// Final evaluation: reward per step.
    pub reward_per_step: f64,
    /// Final evaluation: episodes.
    pub episodes: usize,
    /// Final evaluation: episodes that ended before any chosen action acted.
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
    /// Seconds the run took (training and its final evaluation, one thread). Not in
    /// `runs.csv`, which must not depend on the clock: a resumed or Slurm sweep writes the
    /// same file as an uninterrupted local one.
    #[serde(skip)]
    pub wall_s: f64,
}

impl RunRow {
    fn new(run: &Run, s: &RunSummary) -> Result<Self> {
        let eval = s.final_eval()?;
        let q = s.q_error.as_ref();
        Ok(Self {
            id: run.id.clone(),
            env: s.env.clone(),
            r: s.r,
            delay: s.delay,
            method: s.method,
            seed: s.seed,
            m: run.config.smbs.m,
            alpha: run.config.smbs.alpha,
            steps: s.steps,
            eval_steps: run.config.eval_steps,
            final_eval_steps: run.config.final_eval_steps,
            fill: run.config.fill.to_string(),
            config: run.config.hash()?,
            best_step: s.best_step,
            mean_return: eval.mean_return,
            mean_discounted: eval.mean_discounted,
            reward_per_step: eval.reward_per_step,
            episodes: eval.episodes,
            fill_decided: eval.fill_decided,
            q_err_max: q.map_or(f64::NAN, |q| q.max_abs),
            q_err_visited: q.map_or(f64::NAN, |q| q.mean_abs_visited),
            q_err_belief: q.map_or(f64::NAN, |q| q.mean_abs_belief),
            q_agree_visited: q.map_or(f64::NAN, |q| q.agree_visited),
            q_agree_belief: q.map_or(f64::NAN, |q| q.agree_belief),
            wall_s: s.wall_s,
        })
    }
}

/// Runs every unfinished run of `runs` into `out/runs/`, `jobs` at a time, then writes
/// `out/runs.csv`. Returns the rows of the finished runs, in grid order.
pub fn run_sweep(runs: &[Run], out: &Path, jobs: usize, progress: &indicatif::ProgressBar) -> Result<Vec<RunRow>> {
    let _lock = io::lock_dir(out)?;
    io::create_dir(&out.join("runs"))?;
    // A finished run is reused only for the config that made it; any other is (re)done.
    let (mut pending, mut changed) = (vec![], 0);
    for run in runs {
        match run_state(run, out)? {
            RunState::Finished => {}
            RunState::Changed => {
                changed += 1;
                pending.push(run);
            }
            RunState::Missing => pending.push(run),
        }
    }
    eprintln!("{}", cache_line(out, "runs", runs.len(), pending.len(), changed));
    progress.set_length(runs.len() as u64);
    progress.set_position((runs.len() - pending.len()) as u64);
    let outcomes = crate::par::map(&pending, jobs, |run| train_run(run, out), || progress.inc(1));
    let failures: Vec<String> =
        pending.iter().zip(outcomes).filter_map(|(run, r)| r.err().map(|e| format!("{}: {e}", run.id))).collect();
    let rows = collect_rows(runs, out)?;
    if !failures.is_empty() {
        return Err(Error::RunsFailed { failures });
    }
    Ok(rows)
}

/// The one line an experiment prints about its cache on every invocation: `DIR: N UNIT
/// cached[, K redone: config changed], M new to run`, of `total` items of which `pending`
/// run now, `changed` of those because their cache was made under another config.
pub fn cache_line(dir: &Path, unit: &str, total: usize, pending: usize, changed: usize) -> String {
    // The redone clause only when some item's config changed: on a fresh directory "0
    // redone: config changed" read as if something had been wrong.
    let redone = if changed > 0 { format!(", {changed} redone: config changed") } else { String::new() };
    format!("{}: {} {unit} cached{redone}, {} new to run", dir.display(), total - pending, pending - changed)
}

/// Where a run of a sweep stands in `out/runs/<id>/`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    /// Finished, by the config it has now.
    Finished,
    /// Finished, but by another config: to be redone.
    Changed,
    /// Not run, or killed midway (no summary).
    Missing,
}

/// The state of `run` in the sweep directory `out`.
pub fn run_state(run: &Run, out: &Path) -> Result<RunState> {
    let run_dir = RunDir::open(&out.join("runs").join(&run.id));
    Ok(if !run_dir.is_finished() {
        RunState::Missing
    } else if run_dir.config_matches(&run.config.resolved()?) {
        RunState::Finished
    } else {
        RunState::Changed
    })
}

/// Trains `run` into `out/runs/<id>/` from scratch (a directory without a summary is a run
/// killed midway), writing its resolved config first and its summary last.
pub fn train_run(run: &Run, out: &Path) -> Result<()> {
    let run_dir = RunDir::recreate(&out.join("runs").join(&run.id))?;
    run_dir.write_config(&run.config.resolved()?)?;
    train(&run.config, Some(run_dir.path()), &indicatif::ProgressBar::hidden())?;
    Ok(())
}

/// Every run's [`RunState`], in grid order.
pub fn run_states(runs: &[Run], out: &Path) -> Result<Vec<RunState>> {
    runs.iter().map(|run| run_state(run, out)).collect()
}

/// Reads the summaries of the runs finished by their current config and writes
/// `out/runs.csv` in grid order.
pub fn collect_rows(runs: &[Run], out: &Path) -> Result<Vec<RunRow>> {
    rows_of(runs, &run_states(runs, out)?, out)
}

/// [`collect_rows`] with the runs' states already read (`states[i]` is `runs[i]`'s).
pub fn rows_of(runs: &[Run], states: &[RunState], out: &Path) -> Result<Vec<RunRow>> {
    let (mut rows, mut diverged) = (vec![], vec![]);
    for (run, &state) in runs.iter().zip(states) {
        let run_dir = RunDir::open(&out.join("runs").join(&run.id));
        if state == RunState::Finished {
            let summary = run_dir.read_summary()?;
            match summary.status {
                RunStatus::Finished => rows.push(RunRow::new(run, &summary)?),
                RunStatus::Diverged(_) => diverged.push(run.id.as_str()),
            }
        }
    }
    if !diverged.is_empty() {
        eprintln!(
            "warning: {} run(s) diverged and are left out of runs.csv (their summary.json says why): {}",
            diverged.len(),
            diverged.join(", ")
        );
    }
    io::write_csv(&out.join("runs.csv"), &rows)?;
    Ok(rows)
}

/// The protocol's statistics for one setting (all keys but the seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SettingStats {
    /// Task.
    pub env: String,
    /// Randomness.
    pub r: f64,
    /// Delay.
    pub delay: usize,
    /// Method.
    pub method: Method,
    /// SMBS α.
    pub alpha: f64,
    /// Seeds finished.
    pub seeds: usize,
    /// The paper's statistic: mean return of the top 4 seeds (all, if fewer).
    pub top4_return: f64,
    /// Mean return over all seeds.
    pub mean_return: f64,
    /// Sample std of the return over seeds.
    pub std_return: f64,
    /// Mean discounted return of the top 4 seeds (ranked by discounted return).
    pub top4_discounted: f64,
    /// Mean discounted return over all seeds.
    pub mean_discounted: f64,
    /// Sample std of the discounted return over seeds.
    pub std_discounted: f64,
    /// Mean reward per step over all seeds.
    pub reward_per_step: f64,
}

/// Groups rows by setting, in first-appearance order, with the paper's statistic (the mean
/// of the top 4 seeds) and the mean ± std over all seeds.
pub fn setting_stats(rows: &[RunRow]) -> Vec<SettingStats> {
    let mut order: Vec<(String, u64, usize, Method, u64)> = vec![];
    let mut groups: BTreeMap<(String, u64, usize, Method, u64), Vec<&RunRow>> = BTreeMap::new();
    for r in rows {
        let key = (r.env.clone(), r.r.to_bits(), r.delay, r.method, r.alpha.to_bits());
        if !groups.contains_key(&key) {
            order.push(key.clone());
        }
        groups.entry(key).or_default().push(r);
    }
    order
        .into_iter()
        .map(|key| {
            let g = &groups[&key];
            let rets: Vec<f64> = g.iter().map(|r| r.mean_return).collect();
            let discs: Vec<f64> = g.iter().map(|r| r.mean_discounted).collect();
            let (mean_return, std_return) = crate::stats::mean_std(rets.clone());
            let (mean_discounted, std_discounted) = crate::stats::mean_std(discs.clone());
            SettingStats {
                env: g[0].env.clone(),
                r: g[0].r,
                delay: g[0].delay,
                method: g[0].method,
                alpha: g[0].alpha,
                seeds: g.len(),
                top4_return: crate::stats::top_k_mean(&rets, 4),
                mean_return,
                std_return,
                top4_discounted: crate::stats::top_k_mean(&discs, 4),
                mean_discounted,
                std_discounted,
                reward_per_step: g.iter().map(|r| r.reward_per_step).sum::<f64>() / g.len() as f64,
            }
        })
        .collect()
}

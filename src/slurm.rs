//! Sweeps on a Slurm cluster: a grid becomes a job array, one array task per chunk of runs,
//! each training into the same `OUT/runs/<id>/` layout as a local sweep.
//!
//! - [`submit`] snapshots the runs (`OUT/slurm/runs-<hash>.json`: each run's id and full
//!   config), writes the sbatch script (`OUT/slurm/sweep.sbatch`) and submits it with
//!   `sbatch`, unless asked for a dry run. `reproduce --slurm` submits each experiment's
//!   runs the same way ([`submit_reproduce`]).
//! - [`run_task`] is what an array task runs (`delayrl sweep-task`): its runs, each skipped
//!   when finished by its current config, each under its own lock, so a requeued or
//!   duplicated task never trains a run twice at once.
//! - [`collect`] builds `runs.csv` from whatever has finished, and names what is missing,
//!   what failed and the command that resubmits only those.
//!
//! The assumption is Slurm's usual one: `OUT` is on a filesystem that every node sees.
//! Failures are recorded in `OUT/slurm/failed/<id>.txt` by the task itself, so `collect`
//! needs no accounting database; `sacct` adds the array tasks' states where it has them.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, config_err};
use crate::experiment::ReproOptions;
use crate::io;
use crate::sweep::{GridFile, Run, RunRow, RunState, run_state, run_states, train_run};
use crate::train::TrainConfig;

/// Slurm's default `MaxArraySize` allows indices up to 1000.
const MAX_ARRAY_TASKS: usize = 1001;

/// How a sweep is cut into array tasks and what Slurm is told.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SlurmOptions {
    /// Runs per array task (>= 1).
    pub runs_per_task: usize,
    /// Options passed to `sbatch` as they are (`--partition=cpu`, `--time=02:00:00`).
    pub sbatch_options: Vec<String>,
}

impl SlurmOptions {
    /// Options from `--runs-per-task` and the `--slurm-opt` strings (split on whitespace;
    /// each piece must be an option).
    pub fn new(runs_per_task: usize, slurm_opts: &[String]) -> Result<Self> {
        if runs_per_task == 0 {
            return Err(config_err("--runs-per-task", "must be >= 1"));
        }
        let sbatch_options: Vec<String> =
            slurm_opts.iter().flat_map(|s| s.split_whitespace()).map(String::from).collect();
        if let Some(bad) = sbatch_options.iter().find(|o| !o.starts_with('-')) {
            return Err(config_err(
                "--slurm-opt",
                format!(
                    "'{bad}' is not an sbatch option; write options as --name=value, e.g. --slurm-opt \"--partition=cpu --time=02:00:00\""
                ),
            ));
        }
        if let Some(bad) = sbatch_options.iter().find(|o| o.starts_with("--array") || o.starts_with("--output")) {
            return Err(config_err("--slurm-opt", format!("{bad}: delayrl sets the array and the log files itself")));
        }
        Ok(Self { runs_per_task, sbatch_options })
    }
}

/// What [`submit`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct Submission {
    /// The sbatch script written.
    pub script: PathBuf,
    /// The array indices submitted (empty: nothing left to run).
    pub indices: Vec<usize>,
    /// The job id, when submitted.
    pub job: Option<String>,
    /// The dependent job that builds the CSVs once the array is done, when submitted.
    pub collect_job: Option<String>,
}

/// The array task indices of `runs` cut into chunks of `runs_per_task` that hold a run not
/// finished by its current config.
pub fn unfinished_tasks(runs: &[Run], out: &Path, runs_per_task: usize) -> Result<Vec<usize>> {
    let states = run_states(runs, out)?;
    Ok(states
        .chunks(runs_per_task)
        .enumerate()
        .filter(|(_, chunk)| chunk.iter().any(|&s| s != RunState::Finished))
        .map(|(i, _)| i)
        .collect())
}

/// `a-b` ranges of sorted indices, as `--array` takes them.
fn array_spec(indices: &[usize]) -> String {
    let mut parts: Vec<String> = vec![];
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        parts.push(if i == j { indices[i].to_string() } else { format!("{}-{}", indices[i], indices[j]) });
        i = j + 1;
    }
    parts.join(",")
}

/// A word for a POSIX shell: single-quoted unless it is plainly safe.
fn shell_word(text: &str) -> String {
    if !text.is_empty() && text.chars().all(|c| c.is_ascii_alphanumeric() || "/._-=:,+@%".contains(c)) {
        text.to_string()
    } else {
        format!("'{}'", text.replace('\'', r"'\''"))
    }
}

/// One run of a snapshot: what an array task trains.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct RunEntry {
    id: String,
    config: TrainConfig,
}

/// The runs an array task reads: a snapshot `submit` wrote (JSON), or a grid file (TOML),
/// expanded as `sweep` expands it.
pub fn read_runs(path: &Path) -> Result<Vec<Run>> {
    if path.extension().is_some_and(|e| e == "toml") {
        return GridFile::read(path)?.expand();
    }
    let entries: Vec<RunEntry> = io::read_json(path)?;
    entries
        .into_iter()
        .map(|e| {
            e.config.validate().map_err(|why| config_err(&format!("{}: run {}", path.display(), e.id), why))?;
            Ok(Run { id: e.id, config: e.config })
        })
        .collect()
}

/// Writes the run snapshot for `runs` into `slurm_dir`; its name carries its hash, so a
/// later submission never changes what a running task reads.
fn write_runs(runs: &[Run], slurm_dir: &Path) -> Result<PathBuf> {
    let entries: Vec<RunEntry> = runs.iter().map(|r| RunEntry { id: r.id.clone(), config: r.config.clone() }).collect();
    let text = serde_json::to_string_pretty(&entries).map_err(|e| config_err("runs", e))?;
    let path = slurm_dir.join(format!("runs-{}.json", io::short_hash(&text)));
    io::write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

/// `sbatch --parsable script`: the job id.
fn sbatch(script: &Path) -> Result<String> {
    let output = Command::new("sbatch").arg("--parsable").arg(script).output().map_err(|err| {
        config_err(
            "--slurm",
            format!("cannot run sbatch ({err}): is Slurm installed here? --slurm-dry-run writes the script without submitting"),
        )
    })?;
    if !output.status.success() {
        let why = String::from_utf8_lossy(&output.stderr).trim().replace('\n', " ");
        return Err(Error::Io {
            path: script.display().to_string(),
            err: std::io::Error::other(format!("sbatch refused it: {why}")),
        });
    }
    Ok(String::from_utf8_lossy(&output.stdout).trim().split(';').next().unwrap_or_default().to_string())
}

/// The running `delayrl` binary as a shell word: array tasks run the same one.
fn exe_word() -> Result<String> {
    let exe = std::env::current_exe().map_err(|err| Error::Io { path: "the delayrl executable".into(), err })?;
    Ok(shell_word(&exe.display().to_string()))
}

/// One sbatch script: a job array or a single job.
struct Job<'a> {
    name: &'a str,
    /// What it does, for the script's comment.
    about: &'a str,
    /// The array indices, or `None` for a single job.
    array: Option<&'a [usize]>,
    cpus: usize,
    /// Where its logs go.
    logs: &'a Path,
    /// Jobs it starts after (`afterany`).
    after: &'a [String],
    command: String,
}

impl Job<'_> {
    fn script(&self, opts: &SlurmOptions) -> String {
        let mut body =
            format!("#!/bin/bash\n# Written by delayrl (`sweep --slurm`, `reproduce --slurm`): {}.\n", self.about);
        body.push_str(&format!("#SBATCH --job-name={}\n", self.name));
        match self.array {
            Some(indices) => {
                let spec = if indices.is_empty() { "0".into() } else { array_spec(indices) };
                body.push_str(&format!("#SBATCH --array={spec}\n"));
                body.push_str(&format!("#SBATCH --output={}/%A_%a.out\n", self.logs.display()));
            }
            None => body.push_str(&format!(
                "#SBATCH --output={}/{}_%j.out\n",
                self.logs.display(),
                self.name.trim_start_matches("delayrl-")
            )),
        }
        body.push_str(&format!("#SBATCH --cpus-per-task={}\n", self.cpus));
        if !self.after.is_empty() {
            body.push_str(&format!("#SBATCH --dependency=afterany:{}\n", self.after.join(":")));
        }
        for o in &opts.sbatch_options {
            body.push_str(&format!("#SBATCH {o}\n"));
        }
        body.push_str(&format!("export RAYON_NUM_THREADS=1\nexec {}\n", self.command));
        body
    }
}

/// Writes the run snapshot and the sbatch script for `runs`, and submits it unless
/// `dry_run`. Finished runs are never redone; when every run is finished nothing is
/// submitted (resubmitting a finished array is a no-op).
///
/// With `collect`, a job that runs `delayrl sweep SNAPSHOT --out OUT --collect` after the
/// array (`afterany`) is written (`slurm/collect.sbatch`) and submitted with it, so the
/// CSVs appear without anyone waiting for the array.
pub fn submit(
    runs: &[Run],
    out: &Path,
    opts: &SlurmOptions,
    only_missing: bool,
    dry_run: bool,
    collect: bool,
) -> Result<Submission> {
    let slurm = out.join("slurm");
    io::create_dir(&slurm.join("logs"))?;
    let out_abs = std::fs::canonicalize(out).map_err(|err| Error::Io { path: out.display().to_string(), err })?;
    let snapshot = write_runs(runs, &out_abs.join("slurm"))?;
    io::write_json(&slurm.join("submit.json"), opts)?;
    let script = slurm.join("sweep.sbatch");
    // Nothing is submitted once every run is finished; otherwise every task, or with
    // `only_missing` the unfinished ones.
    let unfinished = unfinished_tasks(runs, out, opts.runs_per_task)?;
    let indices = if unfinished.is_empty() || only_missing {
        unfinished
    } else {
        (0..runs.len().div_ceil(opts.runs_per_task)).collect()
    };
    if indices.len() > MAX_ARRAY_TASKS || indices.last().is_some_and(|&i| i >= MAX_ARRAY_TASKS) {
        return Err(config_err(
            "--runs-per-task",
            format!(
                "{} runs in chunks of {} make array indices up to {}, above Slurm's default MaxArraySize ({MAX_ARRAY_TASKS}); raise --runs-per-task to {}",
                runs.len(),
                opts.runs_per_task,
                runs.len().div_ceil(opts.runs_per_task) - 1,
                runs.len().div_ceil(MAX_ARRAY_TASKS)
            ),
        ));
    }
    let command = format!(
        "{} sweep-task {} --out {} --index \"$SLURM_ARRAY_TASK_ID\" --runs-per-task {}",
        exe_word()?,
        shell_word(&snapshot.display().to_string()),
        shell_word(&out_abs.display().to_string()),
        opts.runs_per_task
    );
    let about = format!(
        "array task i trains runs [{n}·i, {n}·(i+1)) of {runs},\n# into {out}/runs/<id>/",
        n = opts.runs_per_task,
        runs = snapshot.display(),
        out = out_abs.display()
    );
    // Each run trains on one thread.
    let job = Job {
        name: "delayrl-sweep",
        about: &about,
        array: Some(&indices),
        cpus: 1,
        logs: &out_abs.join("slurm").join("logs"),
        after: &[],
        command,
    };
    let body = job.script(opts);
    io::write_atomic(&script, body.as_bytes())?;
    let collect_script = slurm.join("collect.sbatch");
    let write_collect = |after: &[String]| -> Result<()> {
        let command = format!(
            "{} sweep {} --out {} --collect",
            exe_word()?,
            shell_word(&snapshot.display().to_string()),
            shell_word(&out_abs.display().to_string())
        );
        let logs = out_abs.join("slurm").join("logs");
        let about = "runs.csv and settings.csv, once the array is done";
        let job = Job { name: "delayrl-collect", about, array: None, cpus: 1, logs: &logs, after, command };
        io::write_atomic(&collect_script, job.script(opts).as_bytes())
    };
    if dry_run || indices.is_empty() {
        if collect && !indices.is_empty() {
            // Its dependency is the array's job id, known once that is submitted.
            write_collect(&[])?;
        }
        return Ok(Submission { script, indices, job: None, collect_job: None });
    }
    let job = sbatch(&script)?;
    let mut jobs = std::fs::read_to_string(slurm.join("jobs.txt")).unwrap_or_default();
    jobs.push_str(&format!("{job} {} {}\n", opts.runs_per_task, array_spec(&indices)));
    io::write_atomic(&slurm.join("jobs.txt"), jobs.as_bytes())?;
    let collect_job = if collect {
        write_collect(std::slice::from_ref(&job))?;
        Some(sbatch(&collect_script)?)
    } else {
        None
    };
    Ok(Submission { script, indices, job: Some(job), collect_job })
}

/// What `reproduce --slurm` submitted: one array per experiment that trains a sweep, then
/// the reproduction itself as a job that waits for them.
#[derive(Clone, Debug, PartialEq)]
pub struct ReproSubmission {
    /// Each sweep experiment's name and array.
    pub arrays: Vec<(String, Submission)>,
    /// The final job's script.
    pub script: PathBuf,
    /// The final job's id, when submitted.
    pub job: Option<String>,
}

/// Submits the reproduction: each chosen experiment that trains a sweep (results,
/// return-scale, amdp-tuning, optimum-gap, delay-robustness) as a job array of its unfinished runs into its own
/// directory, then `delayrl reproduce` with the same options as a job that starts after
/// them (`afterany`). That job finds their runs finished and cached, runs the rest (the
/// q-robustness, Cliff and Atari experiments, and any run an array task could not
/// finish), and writes the report, on `opts.jobs` CPUs.
pub fn submit_reproduce(opts: &ReproOptions, slurm: &SlurmOptions, dry_run: bool) -> Result<ReproSubmission> {
    let parts = crate::experiment::sweep_parts(opts)?;
    io::create_dir(&opts.out.join("slurm").join("logs"))?;
    let out_abs =
        std::fs::canonicalize(&opts.out).map_err(|err| Error::Io { path: opts.out.display().to_string(), err })?;
    let mut arrays = vec![];
    for (experiment, dir, runs) in parts {
        io::create_dir(&dir)?;
        // The final job collects them.
        arrays.push((experiment.name().to_string(), submit(&runs, &dir, slurm, true, dry_run, false)?));
    }
    #[cfg(feature = "atari")]
    if opts.only.iter().any(|o| o == "atari") {
        arrays.extend(submit_atari(opts, slurm, dry_run, &out_abs)?);
    }
    let mut cmd = format!(
        "{} reproduce --scale {} --out {} --jobs {}",
        exe_word()?,
        opts.scale,
        shell_word(&out_abs.display().to_string()),
        opts.jobs
    );
    if !opts.only.is_empty() {
        cmd.push_str(&format!(" --only {}", shell_word(&opts.only.join(","))));
    }
    if !opts.tasks.is_empty() {
        cmd.push_str(&format!(" --tasks {}", shell_word(&opts.tasks.join(","))));
    }
    for kv in &opts.set {
        cmd.push_str(&format!(" --set {}", shell_word(kv)));
    }
    let after: Vec<String> = arrays.iter().filter_map(|(_, s)| s.job.clone()).collect();
    let logs = out_abs.join("slurm").join("logs");
    let about = "the reproduction, after the experiments' arrays";
    let job = Job {
        name: "delayrl-reproduce",
        about,
        array: None,
        cpus: opts.jobs,
        logs: &logs,
        after: &after,
        command: cmd,
    };
    let script = opts.out.join("slurm").join("reproduce.sbatch");
    io::write_atomic(&script, job.script(slurm).as_bytes())?;
    let job = if dry_run { None } else { Some(sbatch(&script)?) };
    Ok(ReproSubmission { arrays, script, job })
}

/// The Atari experiment's two arrays: its networks (one task per game's `q*` and AMDP at each
/// delay), then its evaluations (one per game, delay and method) after them; each only for
/// the items not done yet.
#[cfg(feature = "atari")]
fn submit_atari(
    opts: &ReproOptions,
    slurm: &SlurmOptions,
    dry_run: bool,
    out_abs: &Path,
) -> Result<Vec<(String, Submission)>> {
    use crate::experiment::atari::{Stage, pending_items};
    let dir = out_abs.join("atari").join("slurm");
    io::create_dir(&dir.join("logs"))?;
    let mut arrays: Vec<(String, Submission)> = vec![];
    for (stage, name) in [(Stage::Train, "train"), (Stage::Eval, "eval")] {
        let indices = pending_items(opts.scale, &opts.out, stage)?;
        let command = format!(
            "{} atari-task --scale {} --out {} --stage {name} --index \"$SLURM_ARRAY_TASK_ID\"",
            exe_word()?,
            opts.scale,
            shell_word(&out_abs.display().to_string())
        );
        // The evaluations wait for the networks.
        let after: Vec<String> = arrays.iter().filter_map(|(_, s)| s.job.clone()).collect();
        let about = format!("the Atari experiment's {name} stage, one item per array task");
        let job = Job {
            name: "delayrl-atari",
            about: &about,
            array: Some(&indices),
            cpus: 1,
            logs: &dir.join("logs"),
            after: &after,
            command,
        };
        let script = dir.join(format!("{name}.sbatch"));
        io::write_atomic(&script, job.script(slurm).as_bytes())?;
        let id = if dry_run || indices.is_empty() { None } else { Some(sbatch(&script)?) };
        arrays.push((format!("atari-{name}"), Submission { script, indices, job: id, collect_job: None }));
    }
    Ok(arrays)
}

/// What one array task did with each of its runs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TaskReport {
    /// Trained now.
    pub trained: Vec<String>,
    /// Already finished by their config.
    pub cached: Vec<String>,
    /// Held by another task (a duplicate or requeued one), left to it.
    pub busy: Vec<String>,
}

/// Array task `index`: trains its chunk of `runs` into `out`. Each run's failure is written
/// to `out/slurm/failed/<id>.txt` (and cleared when the run later succeeds); any failure
/// makes the task fail, after its other runs.
pub fn run_task(runs: &[Run], out: &Path, index: usize, runs_per_task: usize) -> Result<TaskReport> {
    if runs_per_task == 0 {
        return Err(config_err("--runs-per-task", "must be >= 1"));
    }
    let tasks = runs.len().div_ceil(runs_per_task);
    let chunk = runs.chunks(runs_per_task).nth(index).ok_or_else(|| {
        config_err(
            "--index",
            format!(
                "{index} is past the last array task: {} runs in chunks of {runs_per_task} make {tasks} tasks (0..={})",
                runs.len(),
                tasks.saturating_sub(1)
            ),
        )
    })?;
    // Shared with the other tasks; a local `sweep` on the same directory takes it exclusively.
    let _shared = io::lock_dir_shared(out)?;
    let (failed_dir, locks) = (out.join("slurm").join("failed"), out.join("slurm").join("locks"));
    io::create_dir(&failed_dir)?;
    let (mut report, mut failures) = (TaskReport::default(), vec![]);
    for run in chunk {
        if run_state(run, out)? == RunState::Finished {
            report.cached.push(run.id.clone());
            continue;
        }
        let _lock = match io::lock_dir(&locks.join(&run.id)) {
            Ok(lock) => lock,
            Err(Error::Locked { .. }) => {
                report.busy.push(run.id.clone());
                continue;
            }
            Err(e) => return Err(e),
        };
        // Another task may have finished it between the check and the lock.
        if run_state(run, out)? == RunState::Finished {
            report.cached.push(run.id.clone());
            continue;
        }
        let failed = failed_dir.join(format!("{}.txt", run.id));
        match train_run(run, out) {
            Ok(()) => {
                let _ = std::fs::remove_file(&failed);
                report.trained.push(run.id.clone());
            }
            Err(e) => {
                io::write_atomic(&failed, format!("{e}\n").as_bytes())?;
                failures.push(format!("{}: {e}", run.id));
            }
        }
    }
    if failures.is_empty() { Ok(report) } else { Err(Error::RunsFailed { failures }) }
}

/// What [`collect`] found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Collection {
    /// `runs.csv`'s rows: the runs finished by their config, in grid order.
    pub rows: Vec<RunRow>,
    /// Runs without a finished result, in grid order.
    pub missing: Vec<String>,
    /// Of those, the ones whose last attempt failed, with its error.
    pub failed: Vec<(String, String)>,
    /// Array task states from `sacct` that did not complete (`id: STATE`), where
    /// accounting is available; `None` when it is not.
    pub sacct: Option<Vec<String>>,
    /// The options of the last submission (for the resubmit command).
    pub options: Option<SlurmOptions>,
}

/// Builds `out/runs.csv` from the finished runs and names the missing and failed ones.
pub fn collect(runs: &[Run], out: &Path) -> Result<Collection> {
    let states = run_states(runs, out)?;
    let rows = crate::sweep::rows_of(runs, &states, out)?;
    let mut c = Collection { rows, ..Collection::default() };
    for (run, &state) in runs.iter().zip(&states) {
        if state != RunState::Finished {
            c.missing.push(run.id.clone());
            let failed = out.join("slurm").join("failed").join(format!("{}.txt", run.id));
            if let Ok(why) = std::fs::read_to_string(&failed) {
                c.failed.push((run.id.clone(), why.trim().to_string()));
            }
        }
    }
    c.options = io::read_json(&out.join("slurm").join("submit.json")).ok();
    c.sacct = sacct_states(runs, out);
    Ok(c)
}

/// The array tasks `sacct` reports as not completed, mapped to their runs; `None` without
/// accounting (or without `sacct`).
fn sacct_states(runs: &[Run], out: &Path) -> Option<Vec<String>> {
    let jobs = std::fs::read_to_string(out.join("slurm").join("jobs.txt")).ok()?;
    let mut states = vec![];
    for line in jobs.lines() {
        let mut parts = line.split_whitespace();
        let (Some(job), Some(per_task)) = (parts.next(), parts.next().and_then(|n| n.parse::<usize>().ok())) else {
            continue;
        };
        let output = Command::new("sacct").args(["-n", "-P", "-X", "--format=JobID,State", "-j", job]).output().ok()?;
        if !output.status.success() {
            return None;
        }
        for row in String::from_utf8_lossy(&output.stdout).lines() {
            let Some((id, state)) = row.split_once('|') else { continue };
            let Some(index) = id.split_once('_').and_then(|(_, i)| i.parse::<usize>().ok()) else { continue };
            if state.starts_with("COMPLETED") || state.starts_with("RUNNING") || state.starts_with("PENDING") {
                continue;
            }
            for run in runs.chunks(per_task.max(1)).nth(index).unwrap_or_default() {
                states.push(format!("{}: {state} (job {id})", run.id));
            }
        }
    }
    Some(states)
}

/// The command that submits only the unfinished runs again, with the last submission's
/// options; `grid` and `sets` as the user gave them.
pub fn resubmit_command(grid: &Path, sets: &[String], out: &Path, options: Option<&SlurmOptions>) -> String {
    let mut cmd = format!(
        "delayrl sweep {} --out {}",
        shell_word(&grid.display().to_string()),
        shell_word(&out.display().to_string())
    );
    for s in sets {
        cmd.push_str(&format!(" --set {}", shell_word(s)));
    }
    cmd.push_str(" --slurm --only-missing");
    if let Some(o) = options {
        cmd.push_str(&format!(" --runs-per-task {}", o.runs_per_task));
        if !o.sbatch_options.is_empty() {
            cmd.push_str(&format!(" --slurm-opt {}", shell_word(&o.sbatch_options.join(" "))));
        }
    }
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_specs_join_consecutive_indices() {
        assert_eq!(array_spec(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        assert_eq!(array_spec(&[3]), "3");
    }

    #[test]
    fn shell_words_quote_what_needs_it() {
        assert_eq!(shell_word("/tmp/out-1"), "/tmp/out-1");
        assert_eq!(shell_word("a b"), "'a b'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("delayrl-slurm-unit-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn tiny(id: &str, method: crate::policy::Method) -> Run {
        let config = TrainConfig {
            env: "stormy-road".into(),
            delay: crate::env::DelayProcess::Constant(2),
            method,
            steps: 300,
            eval_every: 150,
            eval_steps: 50,
            final_eval_steps: 50,
            ..TrainConfig::default()
        };
        Run { id: id.into(), config }
    }

    #[test]
    fn a_failing_run_is_recorded_collected_and_cleared_once_it_succeeds() {
        let out = scratch("failing");
        let good = tiny("good", crate::policy::Method::DelayedQ);
        // Valid to look at, refused when it trains: the task does not exist.
        let mut bad = tiny("bad", crate::policy::Method::DelayedQ);
        bad.config.env = "no-such-task".into();
        let runs = vec![good.clone(), bad.clone()];
        let err = run_task(&runs, &out, 0, 2).unwrap_err();
        assert!(
            matches!(err, Error::RunsFailed { ref failures } if failures.len() == 1 && failures[0].starts_with("bad: ")),
            "{err}"
        );
        let c = collect(&runs, &out).unwrap();
        assert_eq!(c.rows.len(), 1);
        assert_eq!(c.missing, vec!["bad".to_string()]);
        assert!(c.failed.len() == 1 && c.failed[0].1.contains("no-such-task"), "{:?}", c.failed);
        // The resubmission trains only what is missing; a fixed run clears its record.
        let fixed = vec![good, tiny("bad", crate::policy::Method::Smbs)];
        assert_eq!(unfinished_tasks(&fixed, &out, 1).unwrap(), vec![1]);
        let report = run_task(&fixed, &out, 0, 2).unwrap();
        assert_eq!((report.cached, report.trained), (vec!["good".to_string()], vec!["bad".to_string()]));
        let c = collect(&fixed, &out).unwrap();
        assert!(c.missing.is_empty() && c.failed.is_empty() && c.rows.len() == 2);
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_task_leaves_a_run_another_task_holds_and_a_local_sweep_is_refused_beside_tasks() {
        let out = scratch("busy");
        let runs = vec![tiny("a", crate::policy::Method::DelayedQ)];
        // Another task holds run a's lock (as a requeued duplicate would).
        let held = io::lock_dir(&out.join("slurm").join("locks").join("a")).unwrap();
        let report = run_task(&runs, &out, 0, 1).unwrap();
        assert_eq!(report.busy, vec!["a".to_string()]);
        assert!(report.trained.is_empty());
        drop(held);
        // A task holds the directory shared: a local sweep's exclusive lock is refused.
        let shared = io::lock_dir_shared(&out).unwrap();
        assert!(matches!(io::lock_dir(&out), Err(Error::Locked { .. })));
        assert!(io::lock_dir_shared(&out).is_ok(), "tasks share the directory");
        drop(shared);
        assert_eq!(run_task(&runs, &out, 0, 1).unwrap().trained, vec!["a".to_string()]);
        assert!(matches!(run_task(&runs, &out, 1, 1), Err(Error::Config { .. })), "index past the last task");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn slurm_options_refuse_non_options_and_the_array() {
        assert!(SlurmOptions::new(1, &["--partition=cpu --time=01:00:00".into()]).is_ok());
        assert!(SlurmOptions::new(1, &["cpu".into()]).unwrap_err().to_string().contains("not an sbatch option"));
        assert!(SlurmOptions::new(1, &["--array=0-3".into()]).is_err());
        assert!(SlurmOptions::new(0, &[]).is_err());
    }
}

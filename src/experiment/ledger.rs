//! The record of `reproduce`'s invocations into one directory (`invocations.jsonl`), so that
//! a report written over cached runs can still state the wall time that made them (issue
//! 10 §4): this invocation's own time counts only the runs it did not find finished.
//!
//! An invocation is recorded when it starts, unfinished, and again when it finishes, each
//! time by rewriting the whole file atomically: a killed invocation stays in the record as
//! unfinished, with its start, and never leaves a half-written line.

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::error::{Result, format_err};
use crate::io;

/// The ledger's file name in the output directory.
pub const FILE: &str = "invocations.jsonl";

/// One invocation of `reproduce`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Invocation {
    /// The command, with `--only` and `--tasks` when given.
    pub command: String,
    /// When it started, in seconds since the Unix epoch.
    pub started_unix_s: u64,
    /// Whether the output directory held nothing when it started: then its wall time is
    /// the end-to-end time of everything it made.
    pub fresh: bool,
    /// CPUs available to it.
    pub cpus: usize,
    /// Runs it ran at once (`--jobs`); `None` in a ledger written before it was recorded.
    #[serde(default)]
    pub jobs: Option<usize>,
    /// Its wall time; `None` while it runs, or if it was killed or failed.
    pub wall_s: Option<f64>,
    /// Each experiment's wall time in it, once finished.
    #[serde(default)]
    pub timings: Vec<(String, f64)>,
}

/// The ledger of one output directory, held by the invocation that writes it.
#[derive(Debug)]
pub struct Ledger {
    path: PathBuf,
    entries: Vec<Invocation>,
}

impl Ledger {
    /// Reads `out`'s ledger (empty if it has none) and records a new invocation as started.
    /// `fresh` says whether `out` held nothing before this invocation made it.
    pub fn start(out: &Path, command: String, fresh: bool, jobs: usize) -> Result<Self> {
        let path = out.join(FILE);
        let mut entries = read(&path)?;
        let started_unix_s = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        entries.push(Invocation {
            command,
            started_unix_s,
            fresh,
            cpus: crate::par::cores(),
            jobs: Some(jobs),
            wall_s: None,
            timings: vec![],
        });
        let ledger = Self { path, entries };
        ledger.save()?;
        Ok(ledger)
    }

    /// Records this invocation as finished after `wall_s` seconds, with each experiment's
    /// share.
    pub fn finish(&mut self, wall_s: f64, timings: &[(String, f64)]) -> Result<()> {
        if let Some(last) = self.entries.last_mut() {
            last.wall_s = Some(wall_s);
            last.timings = timings.to_vec();
        }
        self.save()
    }

    /// Every invocation recorded, this one last.
    pub fn entries(&self) -> &[Invocation] {
        &self.entries
    }

    fn save(&self) -> Result<()> {
        let mut text = String::new();
        for e in &self.entries {
            let _ = writeln!(text, "{}", serde_json::to_string(e).expect("an invocation serialises"));
        }
        io::write_atomic(&self.path, text.as_bytes())
    }
}

/// Whether `out` is missing or empty: an invocation into it starts from nothing. A
/// directory that cannot be listed is not taken for empty.
pub fn is_fresh(out: &Path) -> bool {
    match std::fs::read_dir(out) {
        Ok(mut d) => d.next().is_none(),
        Err(e) => e.kind() == std::io::ErrorKind::NotFound,
    }
}

fn read(path: &Path) -> Result<Vec<Invocation>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(crate::error::Error::Io { path: path.display().to_string(), err: e }),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| format_err(path, format!("line {}: {e} (delete the file to start a new record)", i + 1)))
        })
        .collect()
}

/// The report's line on the ledger: how many invocations made this directory, their wall
/// time, and, when the first started from nothing, what that one took. The current
/// invocation (the last entry) is counted as finished at `now_s`.
pub fn summary(entries: &[Invocation], now_s: f64) -> String {
    let n = entries.len();
    let finished = |i: usize, e: &Invocation| if i + 1 == n { Some(now_s) } else { e.wall_s };
    let total: f64 = entries.iter().enumerate().filter_map(|(i, e)| finished(i, e)).sum();
    let unfinished = entries.iter().enumerate().filter(|(i, e)| finished(*i, e).is_none()).count();
    let mut line = format!(
        "- **Wall time across invocations** into this directory (`{FILE}`): {n} invocation{}, {total:.0} s in all",
        if n == 1 { "" } else { "s" }
    );
    if unfinished > 0 {
        let _ = write!(line, ", besides {unfinished} that did not finish (killed or failed; their time is not known)");
    }
    match entries.first() {
        Some(first) if first.fresh => {
            let t = finished(0, first)
                .map_or_else(|| "an unknown time (it did not finish)".into(), |t| format!("{t:.0} s"));
            let jobs = first.jobs.map_or_else(String::new, |j| format!(" with {j} jobs"));
            let _ = write!(
                line,
                ". The first, `{}`, started in an empty directory and took {t}{jobs} on {} CPUs",
                first.command, first.cpus
            );
        }
        Some(_) => line.push_str(
            ". The first did not start in an empty directory: runs made before the record began are not in it",
        ),
        None => {}
    }
    line.push('.');
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(fresh: bool, wall_s: Option<f64>) -> Invocation {
        Invocation {
            command: "delayrl reproduce --scale tiny".into(),
            started_unix_s: 1,
            fresh,
            cpus: 2,
            jobs: Some(2),
            wall_s,
            timings: vec![],
        }
    }

    #[test]
    fn a_killed_invocation_stays_recorded_as_unfinished_and_the_next_appends() {
        let dir = std::env::temp_dir().join(format!("delayrl-ledger-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(is_fresh(&dir));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(is_fresh(&dir));
        // Started and never finished: what a kill leaves.
        drop(Ledger::start(&dir, "first".into(), true, 2).unwrap());
        assert!(!is_fresh(&dir));
        let mut second = Ledger::start(&dir, "second".into(), false, 1).unwrap();
        second.finish(12.5, &[("results".into(), 10.0)]).unwrap();
        let back = read(&dir.join(FILE)).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!((back[0].command.as_str(), back[0].fresh, back[0].wall_s), ("first", true, None));
        assert_eq!((back[1].command.as_str(), back[1].fresh, back[1].wall_s), ("second", false, Some(12.5)));
        assert_eq!((back[1].jobs, back[1].timings.clone()), (Some(1), vec![("results".to_string(), 10.0)]));
        // A ledger written before `jobs` and `timings` were recorded still reads.
        std::fs::write(
            dir.join(FILE),
            "{\"command\":\"old\",\"started_unix_s\":1,\"fresh\":true,\"cpus\":2,\"wall_s\":3.0}\n",
        )
        .unwrap();
        assert_eq!(read(&dir.join(FILE)).unwrap()[0].jobs, None);
        // A corrupt record is an error naming the file, the line and the fix.
        std::fs::write(dir.join(FILE), "{\"command\": 3}\n").unwrap();
        let err = Ledger::start(&dir, "third".into(), false, 2).unwrap_err().to_string();
        assert!(err.contains(FILE) && err.contains("line 1") && err.contains("delete"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_summary_states_the_first_fresh_invocations_time_and_what_is_unknown() {
        let one = summary(&[entry(true, None)], 42.0);
        assert!(
            one.contains("1 invocation, 42 s in all") && one.contains("started in an empty directory and took 42 s"),
            "{one}"
        );
        let three = summary(&[entry(true, Some(100.0)), entry(false, None), entry(false, None)], 5.0);
        assert!(three.contains("3 invocations, 105 s in all, besides 1 that did not finish"), "{three}");
        assert!(three.contains("took 100 s with 2 jobs on 2 CPUs"), "{three}");
        let killed_first = summary(&[entry(true, None), entry(false, None)], 5.0);
        assert!(killed_first.contains("an unknown time"), "{killed_first}");
        let cached = summary(&[entry(false, None)], 5.0);
        assert!(cached.contains("did not start in an empty directory"), "{cached}");
    }
}

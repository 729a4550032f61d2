//! A run directory's layout, owned in one place: every training run (a delayed agent, an
//! undelayed `q*`, an Atari network) writes the same files.
//!
//! | file | written | holds |
//! |---|---|---|
//! | `config.toml` | first | the fully resolved config |
//! | `q.safetensors`, `model.safetensors` | whenever the best policy improves | the checkpoint |
//! | `curve.csv` | after every evaluation | one [`CurveRow`] per evaluation |
//! | `summary.json` | last | the [`RunSummary`] |
//!
//! Every file is written atomically (a temporary file, then a rename), and the summary
//! last, so a directory with a summary is a finished run and one without is a run that
//! was killed, to be redone.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{CurveRow, RunSummary, TrainConfig};
use crate::error::{Error, Result, config_err, format_err};
use crate::io;

/// A run directory. See the module docs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// The resolved config.
    pub const CONFIG: &'static str = "config.toml";
    /// The evaluations.
    pub const CURVE: &'static str = "curve.csv";
    /// The outcome, written last.
    pub const SUMMARY: &'static str = "summary.json";

    /// A new run directory at `path`; refuses one that exists and is not empty.
    pub fn create(path: &Path) -> Result<Self> {
        if path.exists() && path.read_dir().map(|mut d| d.next().is_some()).unwrap_or(true) {
            return Err(config_err(
                "--out",
                format!(
                    "{} already exists and is not empty; choose a new directory (train: --force replaces a run, --resume redoes a killed one)",
                    path.display()
                ),
            ));
        }
        io::create_dir(path)?;
        Ok(Self { path: path.to_path_buf() })
    }

    /// `delayrl train --force`: the run directory at `path` emptied for a new run. Only a
    /// directory that holds a run (a `config.toml`), or an empty one, is replaced, so a
    /// mistyped `--out` cannot delete anything else.
    pub fn replace(path: &Path) -> Result<Self> {
        let is_run = path.join(Self::CONFIG).is_file();
        let is_empty = path.read_dir().map(|mut d| d.next().is_none()).unwrap_or(true);
        if path.exists() && !is_run && !is_empty {
            return Err(config_err(
                "--force",
                format!("{} holds no run (no config.toml), so it is not replaced; choose a new --out", path.display()),
            ));
        }
        Self::recreate(path)
    }

    /// `delayrl train --resume`: the config of the unfinished run at `path`, which is then
    /// trained afresh into the same directory (what a killed run wrote is removed; its
    /// config.toml is kept). A finished run is refused.
    pub fn resume(path: &Path) -> Result<TrainConfig> {
        let dir = Self::open(path);
        if !path.join("config.toml").is_file() {
            return Err(config_err(
                "--resume",
                format!(
                    "{} holds no run to resume (no config.toml); start one with `delayrl train --out`",
                    path.display()
                ),
            ));
        }
        if dir.is_finished() {
            return Err(config_err(
                "--resume",
                format!("{} is a finished run (it has a summary.json); use --force to replace it", path.display()),
            ));
        }
        let cfg: TrainConfig = dir.read_complete_config()?;
        cfg.validate()?;
        Self::recreate(path)?.write_config(&cfg)?;
        Ok(cfg)
    }

    /// A run directory at `path` to train into afresh: whatever a killed run left there
    /// is removed first.
    pub fn recreate(path: &Path) -> Result<Self> {
        if path.exists() {
            std::fs::remove_dir_all(path).map_err(|err| Error::Io { path: path.display().to_string(), err })?;
        }
        io::create_dir(path)?;
        Ok(Self { path: path.to_path_buf() })
    }

    /// An existing run directory (nothing is checked until a file is read).
    pub fn open(path: &Path) -> Self {
        Self { path: path.to_path_buf() }
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of one of its files.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Whether the run finished: its summary exists and reads. A summary that does not read
    /// (what a power loss can leave) counts as unfinished, with a warning, so the run is redone.
    pub fn is_finished(&self) -> bool {
        let path = self.file(Self::SUMMARY);
        if !path.is_file() {
            return false;
        }
        match self.read_summary() {
            Ok(s) if s.format == super::FORMAT => true,
            Ok(s) => {
                eprintln!(
                    "warning: {} was written by layout version {} (now {}); the run will be redone",
                    self.path.display(),
                    s.format,
                    super::FORMAT
                );
                false
            }
            Err(e) => {
                eprintln!("warning: {e}; the run in {} will be redone", self.path.display());
                false
            }
        }
    }

    /// The summary of a finished run, or an error naming what is missing and what to do:
    /// a directory without one is a run that was killed.
    pub fn finished_summary(&self) -> Result<RunSummary> {
        if !self.file(Self::SUMMARY).is_file() {
            return Err(Error::Missing {
                what: format!(
                    "{} (the run did not finish; rerun it with `delayrl train --resume {}`, or replace it with --force)",
                    Self::SUMMARY,
                    self.path.display()
                ),
                dir: self.path.display().to_string(),
            });
        }
        self.read_summary()
    }

    /// Reads the config, requiring every key the default config has: a config with keys
    /// missing (an empty file, say) would silently take defaults for them.
    pub fn read_complete_config<T: DeserializeOwned + Serialize + Default>(&self) -> Result<T> {
        let path = self.file(Self::CONFIG);
        let text = std::fs::read_to_string(&path).map_err(|err| Error::Io { path: path.display().to_string(), err })?;
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| format_err(&path, e.message()))?;
        let full = toml::Table::try_from(T::default()).map_err(|e| format_err(&path, e))?;
        if let Some(key) = missing_key(&full, &table, "") {
            return Err(format_err(&path, format!("key {key} is missing; a run's config.toml lists every key")));
        }
        table.try_into().map_err(|e: toml::de::Error| format_err(&path, e.message()))
    }

    /// Writes the resolved config as TOML.
    pub fn write_config<T: Serialize>(&self, cfg: &T) -> Result<()> {
        let path = self.file(Self::CONFIG);
        let text = toml::to_string(cfg).map_err(|e| format_err(&path, e))?;
        io::write_atomic(&path, text.as_bytes())
    }

    /// Reads the config, naming the file in any error (unknown keys included).
    pub fn read_config<T: DeserializeOwned>(&self) -> Result<T> {
        let path = self.file(Self::CONFIG);
        let text = std::fs::read_to_string(&path).map_err(|err| Error::Io { path: path.display().to_string(), err })?;
        toml::from_str(&text).map_err(|e| format_err(&path, e.message()))
    }

    /// Whether the config recorded here is `cfg` (a cache is reused only for the config that
    /// made it); a missing or unreadable config is no match.
    pub fn config_matches<T: DeserializeOwned + PartialEq>(&self, cfg: &T) -> bool {
        self.read_config::<T>().is_ok_and(|saved| saved == *cfg)
    }

    /// Writes the evaluations so far.
    pub fn write_curve(&self, rows: &[CurveRow]) -> Result<()> {
        io::write_csv(&self.file(Self::CURVE), rows)
    }

    /// Writes the summary, which marks the run finished.
    pub fn write_summary(&self, summary: &RunSummary) -> Result<()> {
        io::write_json(&self.file(Self::SUMMARY), summary)
    }

    /// Reads the summary.
    pub fn read_summary(&self) -> Result<RunSummary> {
        io::read_json(&self.file(Self::SUMMARY))
    }

    /// Writes one checkpoint file through `save` into a temporary file, then renames it
    /// into place, so a crash never leaves a half-written checkpoint.
    pub fn write_checkpoint(&self, name: &str, save: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        io::write_via_temp(&self.file(name), save)
    }
}

/// The first key of `full` (dotted) that `given` lacks. Keys whose default is absent from
/// `full` (`None` values are not written) may be absent from `given` too.
fn missing_key(full: &toml::Table, given: &toml::Table, prefix: &str) -> Option<String> {
    for (k, v) in full {
        let key = format!("{prefix}{k}");
        match (v, given.get(k)) {
            (_, None) => return Some(key),
            (toml::Value::Table(f), Some(toml::Value::Table(g))) => {
                // Enum tables (`target_update.polyak`) may name another variant.
                if f.len() == 1 && g.len() == 1 && f.keys().ne(g.keys()) {
                    continue;
                }
                if let Some(m) = missing_key(f, g, &format!("{key}.")) {
                    return Some(m);
                }
            }
            _ => {}
        }
    }
    None
}

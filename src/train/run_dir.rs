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

use super::{CurveRow, RunSummary};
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
                format!("{} already exists and is not empty; choose a new directory", path.display()),
            ));
        }
        io::create_dir(path)?;
        Ok(Self { path: path.to_path_buf() })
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

    /// Whether the run finished (its summary exists).
    pub fn is_finished(&self) -> bool {
        self.file(Self::SUMMARY).is_file()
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

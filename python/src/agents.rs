//! Agents from Python: training a run into the CLI's run directory, and loading one.

use std::path::PathBuf;
use std::sync::Mutex;

use delayrl::env::AugmentedState;
use delayrl::rng::{Rng, Stream, seeded};
use delayrl::train::{RunDir, TrainConfig};
use pyo3::prelude::*;

use crate::{chain_err, guard, value_err};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(train_json, m)?)?;
    m.add_function(wrap_pyfunction!(train_toml, m)?)?;
    m.add_class::<Policy>()
}

// --- Training and loading -------------------------------------------------------------

fn run_training(py: Python<'_>, cfg: TrainConfig, out: Option<PathBuf>, force: bool) -> PyResult<String> {
    let result = py.detach(|| -> delayrl::error::Result<String> {
        if let Some(out) = &out {
            let dir = if force { RunDir::replace(out)? } else { RunDir::create(out)? };
            dir.write_config(&cfg.resolved()?)?;
        }
        let outcome = delayrl::train::train(&cfg, out.as_deref(), &indicatif::ProgressBar::hidden())?;
        serde_json::to_string(&outcome.summary).map_err(|e| delayrl::error::config_err("summary", e))
    });
    result.map_err(chain_err)
}

/// Trains a run from a JSON object of config keys (the TOML keys of `delayrl train
/// --config`), writing the CLI's run directory to `out` when given. Returns the summary
/// as JSON.
#[pyfunction]
#[pyo3(signature = (config, out=None, force=false))]
fn train_json(py: Python<'_>, config: &str, out: Option<PathBuf>, force: bool) -> PyResult<String> {
    guard(|| {
        let value: serde_json::Value = serde_json::from_str(config).map_err(value_err)?;
        let table: toml::Table = toml::Table::try_from(&value)
            .map_err(|e| value_err(format!("config: {e} (TOML has no null: leave a key out for its default)")))?;
        let cfg = delayrl::config::config_from_table(table, "config").map_err(chain_err)?;
        run_training(py, cfg, out, force)
    })
}

/// [`train_json`] from a TOML file.
#[pyfunction]
#[pyo3(signature = (path, out=None, force=false))]
fn train_toml(py: Python<'_>, path: PathBuf, out: Option<PathBuf>, force: bool) -> PyResult<String> {
    guard(|| {
        let cfg = delayrl::config::train_config(Some(&path), &[], &[]).map_err(chain_err)?;
        run_training(py, cfg, out, force)
    })
}

/// A finished run's agent, acting greedily (no exploration) on `I_t`.
#[pyclass(module = "delayrl._core")]
pub struct Policy {
    inner: Mutex<(delayrl::agent::Agent, Rng)>,
    config: String,
    space: delayrl::env::Space,
}

#[pymethods]
impl Policy {
    /// Loads the run in `run_dir`; `seed` seeds the policy's own draws (SMBS's paths).
    #[new]
    #[pyo3(signature = (run_dir, seed=0))]
    fn new(run_dir: PathBuf, seed: u64) -> PyResult<Self> {
        guard(|| {
            let (cfg, agent) = delayrl::train::load_run(&run_dir).map_err(chain_err)?;
            let space = cfg.task().map_err(chain_err)?.observation_space();
            let config = serde_json::to_string(&cfg).map_err(value_err)?;
            Ok(Self { inner: Mutex::new((agent, seeded(seed, Stream::Policy))), config, space })
        })
    }

    /// The run's config as JSON.
    #[getter]
    fn config(&self) -> &str {
        &self.config
    }

    /// `a_t` from the observed state `s_{t-d}`, the pending actions, their number, and the
    /// agent steps since reset (which the hidden-timestamp exact belief filters over).
    #[pyo3(signature = (state, pending_actions, age=None, episode_step=None))]
    fn act(
        &self,
        state: &Bound<'_, PyAny>,
        pending_actions: Vec<usize>,
        age: Option<usize>,
        episode_step: Option<usize>,
    ) -> PyResult<usize> {
        guard(|| {
            let state = crate::convert::obs_from_py(state, &self.space)?;
            let mut info = AugmentedState::new(state, pending_actions);
            if age.is_some() {
                info.age = age;
            }
            info.episode_step = episode_step;
            let mut inner = crate::lock(&self.inner)?;
            let (agent, rng) = &mut *inner;
            agent.act(&info, rng).map_err(chain_err)
        })
    }
}

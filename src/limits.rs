//! Upper bounds on every size-like setting, and the memory check that runs before anything
//! is allocated or written. A value past its bound is refused with an error naming the key,
//! the value and the bound, so no input can make the process abort on an allocation.

use crate::error::{Result, config_err};

/// Largest delay `d` (steps) of any wrapper, run or benchmark.
pub const MAX_DELAY: usize = 1_000;
/// Largest number of SMBS paths `M`.
pub const MAX_PATHS: usize = 100_000;
/// Largest width of a hidden layer.
pub const MAX_WIDTH: usize = 65_536;
/// Largest number of hidden layers.
pub const MAX_LAYERS: usize = 16;
/// Largest replay capacity, in transitions.
pub const MAX_BUFFER: usize = 100_000_000;
/// Largest minibatch.
pub const MAX_BATCH: usize = 1_000_000;
/// Largest number of agent steps of one run or evaluation.
pub const MAX_STEPS: usize = 10_000_000_000;
/// Longest evaluation episode, in agent steps: far above every task's time limit (Atari's
/// is 27,000), so only an environment without one reaches it.
pub const MAX_EPISODE_STEPS: usize = 10_000_000;
/// Largest number of episodes of a rollout or evaluation.
pub const MAX_EPISODES: usize = 1_000_000;

/// `Ok` when `value <= max`, else an error naming `key`, the value and the bound.
pub fn at_most(key: &str, value: usize, max: usize) -> Result<()> {
    if value > max { Err(config_err(key, format!("{value} is above the limit of {max}"))) } else { Ok(()) }
}

/// Checks a list of hidden widths: at most [`MAX_LAYERS`] layers of at most [`MAX_WIDTH`].
pub fn check_widths(key: &str, widths: &[usize]) -> Result<()> {
    at_most(&format!("{key} (layers)"), widths.len(), MAX_LAYERS)?;
    widths.iter().try_for_each(|&w| at_most(key, w, MAX_WIDTH))
}

/// The machine's memory in bytes (`MemTotal` of `/proc/meminfo`), if it can be read.
pub fn machine_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb.saturating_mul(1024))
}

/// Refuses a run whose estimated memory, `bytes`, exceeds 80% of the machine's memory; the
/// error names the estimate, the memory and `what` dominates it.
pub fn check_memory(bytes: f64, what: &str) -> Result<()> {
    let Some(total) = machine_memory() else { return Ok(()) };
    if bytes > 0.8 * total as f64 {
        return Err(config_err(
            what,
            format!(
                "the run needs about {:.1} GiB, above 80% of this machine's {:.1} GiB; lower it",
                bytes / (1u64 << 30) as f64,
                total as f64 / (1u64 << 30) as f64
            ),
        ));
    }
    Ok(())
}

/// Parameters of an MLP `input → hidden… → output` (weights and biases).
pub fn mlp_params(input: usize, hidden: &[usize], output: usize) -> f64 {
    let dims: Vec<f64> =
        std::iter::once(input).chain(hidden.iter().copied()).chain([output]).map(|x| x as f64).collect();
    dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
}

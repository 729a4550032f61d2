//! Delay processes: how many steps each observation (or action) spends in flight.
//!
//! A [`DelayProcess`] is a declared distribution of per-step delays; a [`DelaySampler`]
//! draws from it on its own seeded ChaCha stream, so the same seed gives the same delays
//! whatever the policy does. The forms, as written on the command line and in configs:
//!
//! | form | meaning |
//! |---|---|
//! | `N` or `constant:N` | always `N` steps |
//! | `uniform:A:B` | i.i.d., uniform on the integers `A..=B` |
//! | `table:P0,P1,…` | i.i.d., `P(D = k) = Pk`; the probabilities sum to 1 |
//! | `markov:M:P` | starts at `M`; each step it moves by ±1 with probability `P` (`P/2` each way) and stays otherwise, within `0..=2M` (a move past a bound stays) |
//! | `markov:M:P:LO:HI` | the same within `LO..=HI` |
//!
//! The Markov walk is the stochastic execution delay of Delayed-EZ (Valensi et al., ICLR
//! 2024). It is symmetric and stays at a bound instead of crossing it, so its transition
//! matrix is doubly stochastic and its stationary distribution is uniform on `LO..=HI`:
//! `markov:5:0.2` has stationary mean 5.

use std::fmt;
use std::str::FromStr;

use rand::RngExt;

use crate::rng::{Rng, Stream, seeded};

/// A declared distribution of per-step delays. See the module docs for the forms.
#[derive(Clone, Debug, PartialEq)]
pub enum DelayProcess {
    /// Always this many steps.
    Constant(usize),
    /// Uniform on `lo..=hi`, i.i.d. per step.
    Uniform {
        /// Smallest delay.
        lo: usize,
        /// Largest delay.
        hi: usize,
    },
    /// `P(D = k) = probs[k]`, i.i.d. per step.
    Table(Vec<f64>),
    /// A lazy ±1 random walk on `lo..=hi`, starting at `start`.
    Markov {
        /// The delay at reset.
        start: usize,
        /// Probability of a move each step (half up, half down).
        p: f64,
        /// Smallest delay.
        lo: usize,
        /// Largest delay.
        hi: usize,
    },
}

/// What the agent is told about each observation's send time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Timestamps {
    /// Each observation carries its timestamp (packets usually do): the agent knows the
    /// age of what it holds and exactly which of its actions are still pending.
    #[default]
    Revealed,
    /// The agent holds the newest observation without its time; it sees a window of its
    /// last sent actions, as many as the largest possible delay.
    Hidden,
}

impl FromStr for Timestamps {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "revealed" => Ok(Self::Revealed),
            "hidden" => Ok(Self::Hidden),
            _ => Err(format!("'{s}' is not a timestamp mode; use 'revealed' or 'hidden'")),
        }
    }
}

const FORMS: &str = "use N, uniform:A:B, table:P0,P1,..., markov:MEAN:P or markov:START:P:LO:HI";

impl DelayProcess {
    /// The smallest delay it can draw.
    pub fn min(&self) -> usize {
        match self {
            Self::Constant(d) | Self::Markov { start: d, p: 0.0, .. } => *d,
            Self::Uniform { lo, .. } | Self::Markov { lo, .. } => *lo,
            Self::Table(p) => p.iter().position(|&x| x > 0.0).unwrap_or(0),
        }
    }
    /// The largest delay it can draw.
    pub fn max(&self) -> usize {
        match self {
            Self::Constant(d) | Self::Markov { start: d, p: 0.0, .. } => *d,
            Self::Uniform { hi, .. } | Self::Markov { hi, .. } => *hi,
            Self::Table(p) => p.iter().rposition(|&x| x > 0.0).unwrap_or(0),
        }
    }
    /// `Some(d)` when every draw is `d` (zero variance), else `None`.
    pub fn constant(&self) -> Option<usize> {
        (self.min() == self.max()).then(|| self.min())
    }
    /// The distribution of one draw (for the Markov walk, its stationary distribution),
    /// as `P(D = k)` for `k = 0..=max`.
    pub fn probabilities(&self) -> Vec<f64> {
        let mut p = vec![0.0; self.max() + 1];
        match self {
            Self::Table(t) => p.copy_from_slice(&t[..=self.max()]),
            _ => {
                let (lo, hi) = (self.min(), self.max());
                p[lo..=hi].fill(1.0 / (hi - lo + 1) as f64);
            }
        }
        p
    }
    /// The mean of [`DelayProcess::probabilities`].
    pub fn mean(&self) -> f64 {
        self.probabilities().iter().enumerate().map(|(k, p)| k as f64 * p).sum()
    }

    fn check(self) -> Result<Self, String> {
        let max = crate::limits::MAX_DELAY;
        match &self {
            Self::Uniform { lo, hi } if lo > hi => return Err(format!("uniform:{lo}:{hi} has its bounds reversed")),
            Self::Table(p) => {
                if p.is_empty() || p.iter().any(|x| !x.is_finite() || *x < 0.0) {
                    return Err("a delay table needs probabilities that are finite and >= 0".into());
                }
                let sum: f64 = p.iter().sum();
                if (sum - 1.0).abs() > 1e-3 {
                    return Err(format!("the delay table's probabilities sum to {sum:.6}, not 1 (within 0.001)"));
                }
            }
            Self::Markov { start, p, lo, hi } => {
                if lo > hi {
                    return Err(format!("the Markov delay's range {lo}..={hi} has its bounds reversed"));
                }
                if !(0.0..=1.0).contains(p) {
                    return Err(format!("the Markov delay's move probability {p} is outside [0, 1]"));
                }
                if !(lo..=hi).contains(&start) {
                    return Err(format!("the Markov delay starts at {start}, outside its range {lo}..={hi}"));
                }
            }
            _ => {}
        }
        if self.max() > max {
            return Err(format!("delay {} is above the limit of {max}", self.max()));
        }
        Ok(self)
    }
}

impl FromStr for DelayProcess {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        let bad = || format!("'{s}' is not a delay; {FORMS}");
        let int = |x: &str| x.trim().parse::<usize>().map_err(|_| bad());
        let parts: Vec<&str> = s.split(':').collect();
        let process = match parts.as_slice() {
            [n] | ["constant", n] => Self::Constant(int(n)?),
            ["uniform", a, b] => Self::Uniform { lo: int(a)?, hi: int(b)? },
            ["table", probs] => Self::Table(
                probs
                    .split(',')
                    .map(|x| x.trim().parse::<f64>().map(|v| v + 0.0).map_err(|_| bad()))
                    .collect::<Result<Vec<f64>, _>>()
                    .map(normalised)?,
            ),
            ["markov", m, p] => {
                let m = int(m)?;
                let hi = m.checked_mul(2).ok_or_else(bad)?;
                Self::Markov { start: m, p: p.trim().parse().map_err(|_| bad())?, lo: 0, hi }
            }
            ["markov", m, p, lo, hi] => {
                Self::Markov { start: int(m)?, p: p.trim().parse().map_err(|_| bad())?, lo: int(lo)?, hi: int(hi)? }
            }
            _ => return Err(bad()),
        };
        process.check()
    }
}

/// A table that sums to 1 within the parse tolerance, scaled to sum to 1 exactly (a
/// table that sums to anything else is left for `check` to refuse).
fn normalised(p: Vec<f64>) -> Vec<f64> {
    let sum: f64 = p.iter().sum();
    if (sum - 1.0).abs() <= 1e-3 && sum > 0.0 { p.into_iter().map(|x| x / sum).collect() } else { p }
}

impl fmt::Display for DelayProcess {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Constant(d) => write!(f, "{d}"),
            Self::Uniform { lo, hi } => write!(f, "uniform:{lo}:{hi}"),
            Self::Table(p) => {
                let p: Vec<String> = p.iter().map(|x| x.to_string()).collect();
                write!(f, "table:{}", p.join(","))
            }
            Self::Markov { start, p, lo, hi } if *lo == 0 && Some(*hi) == start.checked_mul(2) => {
                write!(f, "markov:{start}:{p}")
            }
            Self::Markov { start, p, lo, hi } => write!(f, "markov:{start}:{p}:{lo}:{hi}"),
        }
    }
}

impl Default for DelayProcess {
    fn default() -> Self {
        Self::Constant(0)
    }
}

/// A constant is written as an integer (`delay = 5`), so configs and their cache keys stay
/// as they were before random delays; any other process as its string form.
impl serde::Serialize for DelayProcess {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Constant(d) => s.serialize_u64(*d as u64),
            other => s.serialize_str(&other.to_string()),
        }
    }
}

impl<'de> serde::Deserialize<'de> for DelayProcess {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl serde::de::Visitor<'_> for Visit {
            type Value = DelayProcess;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a delay: a non-negative integer, or a string ({FORMS})")
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<DelayProcess, E> {
                usize::try_from(n)
                    .map_err(|_| format!("delay {n} is too large"))
                    .and_then(|n| DelayProcess::Constant(n).check())
                    .map_err(E::custom)
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<DelayProcess, E> {
                match u64::try_from(n) {
                    Ok(n) => self.visit_u64(n),
                    Err(_) => Err(E::custom(format!("delay {n} is negative; {FORMS}"))),
                }
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<DelayProcess, E> {
                s.parse().map_err(E::custom)
            }
        }
        d.deserialize_any(Visit)
    }
}

/// Draws a [`DelayProcess`] step by step from its own stream.
#[derive(Clone, Debug)]
pub struct DelaySampler {
    process: DelayProcess,
    stream: Stream,
    rng: Rng,
    current: usize,
    /// Cumulative table probabilities, for the inverse-CDF draw.
    cdf: Vec<f64>,
}

impl DelaySampler {
    /// A sampler of `process` on `stream`, seeded with 0 until [`DelaySampler::reset`].
    pub fn new(process: DelayProcess, stream: Stream) -> Self {
        let cdf = match &process {
            DelayProcess::Table(p) => p
                .iter()
                .scan(0.0, |acc, x| {
                    *acc += x;
                    Some(*acc)
                })
                .collect(),
            _ => vec![],
        };
        let current = if let DelayProcess::Markov { start, .. } = process { start } else { 0 };
        Self { process, stream, rng: seeded(0, stream), current, cdf }
    }
    /// The process it draws from.
    pub fn process(&self) -> &DelayProcess {
        &self.process
    }
    /// Starts an episode: the Markov walk returns to its start; with a seed, the stream is
    /// reseeded.
    pub fn reset(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.rng = seeded(seed, self.stream);
        }
        if let DelayProcess::Markov { start, .. } = self.process {
            self.current = start;
        }
    }
    /// The next delay.
    pub fn draw(&mut self) -> usize {
        match &self.process {
            DelayProcess::Constant(d) => *d,
            DelayProcess::Uniform { lo, hi } => self.rng.random_range(*lo..=*hi),
            DelayProcess::Table(_) => {
                let u: f64 = self.rng.random();
                // The last positive entry catches the rounding of the cumulative sum.
                self.cdf.iter().position(|&c| u < c).unwrap_or(self.process.max()).min(self.process.max())
            }
            DelayProcess::Markov { p, lo, hi, .. } => {
                let (u, now) = (self.rng.random::<f64>(), self.current);
                self.current = if u < p / 2.0 {
                    if now > *lo { now - 1 } else { now }
                } else if u < *p {
                    if now < *hi { now + 1 } else { now }
                } else {
                    now
                };
                now
            }
        }
    }
}

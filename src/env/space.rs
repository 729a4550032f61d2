//! Observation spaces and observations.

use serde::{Deserialize, Serialize};

/// Element type of a [`Space::Box`], as the task's reference implementation declares it.
///
/// delayrl always hands out `f64` values; `F32` records that the reference (e.g. Gymnasium's
/// CartPole) casts its observation to `f32`, so a user matching it bit for bit knows to cast.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    /// 32-bit float.
    F32,
    /// 64-bit float.
    F64,
}

/// What an environment's observations look like.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Space {
    /// An index in `0..n`.
    Discrete {
        /// Number of states.
        n: usize,
    },
    /// A vector with per-coordinate bounds (`±inf` allowed).
    Box {
        /// Lower bounds, one per coordinate.
        low: Vec<f64>,
        /// Upper bounds, one per coordinate.
        high: Vec<f64>,
        /// The reference implementation's element type.
        dtype: Dtype,
    },
}

impl Space {
    /// Length of the feature vector a network sees: `n` for a one-hot discrete state,
    /// the vector length for a box.
    pub fn feature_dim(&self) -> usize {
        match self {
            Space::Discrete { n } => *n,
            Space::Box { low, .. } => low.len(),
        }
    }

    /// Number of states of a discrete space.
    pub fn discrete_n(&self) -> Option<usize> {
        match self {
            Space::Discrete { n } => Some(*n),
            Space::Box { .. } => None,
        }
    }

    /// Whether `obs` is a member of the space.
    pub fn contains(&self, obs: &Obs) -> bool {
        match (self, obs) {
            (Space::Discrete { n }, Obs::Discrete(i)) => i < n,
            (Space::Box { low, high, .. }, Obs::Vector(v)) => {
                v.len() == low.len() && v.iter().zip(low.iter().zip(high)).all(|(x, (lo, hi))| x >= lo && x <= hi)
            }
            _ => false,
        }
    }
}

impl std::fmt::Display for Space {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Space::Discrete { n } => write!(f, "Discrete({n})"),
            Space::Box { low, dtype, .. } => write!(f, "Box({}, {dtype:?})", low.len()),
        }
    }
}

/// One observation. Every task here is fully observable, so this is also the task's state:
/// the true model can be run from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Obs {
    /// A discrete state index.
    Discrete(usize),
    /// A continuous state vector.
    Vector(Vec<f64>),
}

impl Obs {
    /// The index of a discrete observation.
    pub fn index(&self) -> Option<usize> {
        match self {
            Obs::Discrete(i) => Some(*i),
            Obs::Vector(_) => None,
        }
    }

    /// The coordinates of a vector observation.
    pub fn as_slice(&self) -> Option<&[f64]> {
        match self {
            Obs::Discrete(_) => None,
            Obs::Vector(v) => Some(v),
        }
    }

    /// Writes the network features of this observation into `out` (`space.feature_dim()`
    /// values): one-hot for a discrete state, the coordinates as `f32` for a vector.
    pub fn write_features(&self, out: &mut [f32]) {
        match self {
            Obs::Discrete(i) => {
                out.fill(0.0);
                out[*i] = 1.0;
            }
            Obs::Vector(v) => {
                for (o, x) in out.iter_mut().zip(v) {
                    *o = *x as f32;
                }
            }
        }
    }
}

impl std::fmt::Display for Obs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Obs::Discrete(i) => write!(f, "{i}"),
            Obs::Vector(v) => {
                write!(f, "[")?;
                for (k, x) in v.iter().enumerate() {
                    if k > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{x:.4}")?;
                }
                write!(f, "]")
            }
        }
    }
}

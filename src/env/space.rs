//! Observation spaces and observations.

use std::sync::Arc;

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
    /// Stacked `u8` frames, `[channels, height, width]` (Atari: `[4, 84, 84]`).
    Image {
        /// `[channels, height, width]`.
        shape: [usize; 3],
    },
}

impl Space {
    /// Length of the feature vector a network sees: `n` for a one-hot discrete state,
    /// the vector length for a box.
    pub fn feature_dim(&self) -> usize {
        match self {
            Space::Discrete { n } => *n,
            Space::Box { low, .. } => low.len(),
            Space::Image { shape } => shape.iter().product(),
        }
    }

    /// Number of states of a discrete space.
    pub fn discrete_n(&self) -> Option<usize> {
        match self {
            Space::Discrete { n } => Some(*n),
            Space::Box { .. } | Space::Image { .. } => None,
        }
    }

    /// Whether `obs` is a member of the space.
    pub fn contains(&self, obs: &Obs) -> bool {
        match (self, obs) {
            (Space::Discrete { n }, Obs::Discrete(i)) => i < n,
            (Space::Box { low, high, .. }, Obs::Vector(v)) => {
                v.len() == low.len() && v.iter().zip(low.iter().zip(high)).all(|(x, (lo, hi))| x >= lo && x <= hi)
            }
            (Space::Image { shape }, Obs::Image(f)) => f.shape == *shape,
            _ => false,
        }
    }
}

impl std::fmt::Display for Space {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Space::Discrete { n } => write!(f, "Discrete({n})"),
            Space::Box { low, dtype, .. } => write!(f, "Box({}, {dtype:?})", low.len()),
            Space::Image { shape: [c, h, w] } => write!(f, "Image({c}x{h}x{w}, U8)"),
        }
    }
}

/// One observation. Every task here is fully observable, so this is also the task's state:
/// the true model can be run from it.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Obs {
    /// A discrete state index.
    Discrete(usize),
    /// A continuous state vector.
    Vector(Vec<f64>),
    /// Stacked frames with the simulator snapshot that produced them (Atari). Shared, since
    /// a snapshot is kilobytes and planning copies states around.
    #[serde(skip)]
    Image(Arc<Frames>),
}

impl Clone for Obs {
    fn clone(&self) -> Self {
        match self {
            Self::Discrete(i) => Self::Discrete(*i),
            Self::Vector(v) => Self::Vector(v.clone()),
            Self::Image(f) => Self::Image(f.clone()),
        }
    }
    /// Reuses a vector's buffer: the environments' allocation-free step paths copy
    /// states with it.
    #[inline(always)]
    fn clone_from(&mut self, source: &Self) {
        match (self, source) {
            // In place, without the general arm's out-of-line clone and drop: a tabular
            // task's whole step is a few nanoseconds, and the wrapper copies states twice.
            (Self::Discrete(mine), Self::Discrete(theirs)) => *mine = *theirs,
            (Self::Vector(mine), Self::Vector(theirs)) if mine.len() == theirs.len() => mine.copy_from_slice(theirs),
            (Self::Vector(mine), Self::Vector(theirs)) => mine.clone_from(theirs),
            (me, source) => *me = source.clone(),
        }
    }
}

impl Obs {
    /// Moves `source`'s value into `self` the cheap way, leaving `source` unspecified:
    /// another tabular index is copied (`source` keeps its own), any other value trades
    /// buffers with `self`. Returns whether they traded, so that a caller can trade back.
    ///
    /// Not a plain swap for indices: a swap reads the whole enum, and on a hot path that
    /// read often comes right after a step stored only the index, a load the store buffer
    /// cannot forward (perf put a third of a delayed tabular step there, design §5.52).
    #[inline(always)]
    pub(crate) fn take_from(&mut self, source: &mut Self) -> bool {
        match (&mut *self, &*source) {
            (Self::Discrete(mine), Self::Discrete(theirs)) => {
                *mine = *theirs;
                false
            }
            _ => {
                std::mem::swap(self, source);
                true
            }
        }
    }
}

/// An image observation and the simulator state behind it.
///
/// The agent sees only `pixels`; `snapshot` is opaque to everything but the task that wrote
/// it, which can restore it to continue from exactly this state (the emulator as model).
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// `[channels, height, width]`.
    pub shape: [usize; 3],
    /// The pixels, channel-major, newest frame last.
    pub pixels: Vec<u8>,
    /// The simulator state, as the task serialised it.
    pub snapshot: Vec<u8>,
}

/// Writes `pixels` scaled to `[0, 1]` into `out` (equal lengths): the one conversion from
/// stored `u8` frames to network input.
pub fn scale_pixels(pixels: &[u8], out: &mut [f32]) {
    debug_assert_eq!(pixels.len(), out.len());
    for (o, &p) in out.iter_mut().zip(pixels) {
        *o = p as f32 * (1.0 / 255.0);
    }
}

impl Obs {
    /// The index of a discrete observation.
    pub fn index(&self) -> Option<usize> {
        match self {
            Obs::Discrete(i) => Some(*i),
            Obs::Vector(_) | Obs::Image(_) => None,
        }
    }

    /// The coordinates of a vector observation.
    pub fn as_slice(&self) -> Option<&[f64]> {
        match self {
            Obs::Discrete(_) | Obs::Image(_) => None,
            Obs::Vector(v) => Some(v),
        }
    }

    /// Writes the network features of this observation into `out` (`space.feature_dim()`
    /// values): one-hot for a discrete state, the coordinates as `f32` for a vector, the
    /// pixels scaled to `[0, 1]` for an image.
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
            Obs::Image(f) => scale_pixels(&f.pixels, &mut out[..f.pixels.len()]),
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
            Obs::Image(img) => {
                let [c, h, w] = img.shape;
                write!(f, "<{c}x{h}x{w} frames, {}-byte snapshot>", img.snapshot.len())
            }
        }
    }
}

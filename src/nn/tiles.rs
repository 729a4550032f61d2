//! Tile coding (Sutton & Barto 2018, §9.5.4) of a bounded vector state, as a Q-network's
//! input: `tilings` grids of `bins` cells per axis over the state's box, each grid shifted
//! by `1/tilings` of a cell along every axis, and one active feature per grid.
//!
//! Why: an MLP on the raw coordinates generalises a value across the whole square, so an
//! optimistic value (every untried action looks as good as 0) is lost after a few updates,
//! and ε-greedy exploration cannot find Puddle World's goal (docs/design.md §5.41). Tile
//! features keep an update local to a few cells, the representation Degris et al. (2012)
//! used on Puddle World through RLPark.
//!
//! The code is the network's first, fixed, layer ([`super::Mlp::coded`]): the network
//! still takes the raw state, so replays, models and planners are unchanged. Inputs after
//! the coded ones (AMDP's pending actions, one-hot or as indices) pass through unchanged,
//! after the tiles.
//! Only the active features are visited ([`TileCode::active`]): a 4 × 10 × 10 code has 484
//! features, 4 of them non-zero.

use super::NnError;

/// The tile code of the first `low.len()` inputs, and `rest` inputs passed through.
#[derive(Clone, Debug, PartialEq)]
pub struct TileCode {
    low: Vec<f64>,
    /// `1 / (high − low)` per coded axis.
    inv_width: Vec<f64>,
    tilings: usize,
    bins: usize,
    rest: usize,
    /// Cells per grid, `(bins + 1)^axes`: a shifted grid needs one more cell per axis.
    cells: usize,
}

/// The largest number of features a tile code may have.
pub const MAX_TILE_FEATURES: usize = 1 << 22;

impl TileCode {
    /// A code over the box `[low, high]` (finite, `low < high` per axis) with `tilings`
    /// grids of `bins` cells per axis, followed by `rest` inputs passed through.
    pub fn new(low: &[f64], high: &[f64], tilings: usize, bins: usize, rest: usize) -> Result<Self, NnError> {
        let bad = |why: String| NnError::Shape(format!("tile code: {why}"));
        if low.is_empty() || low.len() != high.len() {
            return Err(bad(format!("{} lower and {} upper bounds", low.len(), high.len())));
        }
        if let Some(k) = (0..low.len()).find(|&k| !(low[k].is_finite() && high[k].is_finite() && low[k] < high[k])) {
            return Err(bad(format!(
                "axis {k} is [{}, {}]; tiles need finite bounds with low < high (use raw features)",
                low[k], high[k]
            )));
        }
        if tilings == 0 || bins == 0 {
            return Err(bad(format!("{tilings} tilings of {bins} bins; both must be >= 1")));
        }
        let cells = (0..low.len()).try_fold(1usize, |c, _| c.checked_mul(bins.checked_add(1)?));
        let features = cells.and_then(|c| c.checked_mul(tilings)).and_then(|f| f.checked_add(rest));
        let cells = match (cells, features) {
            (Some(c), Some(f)) if f <= MAX_TILE_FEATURES => c,
            _ => {
                return Err(bad(format!(
                    "{tilings} tilings of {bins} bins over {} axes exceed {MAX_TILE_FEATURES} features; use fewer tilings or bins",
                    low.len()
                )));
            }
        };
        let inv_width = low.iter().zip(high).map(|(l, h)| 1.0 / (h - l)).collect();
        Ok(Self { low: low.to_vec(), inv_width, tilings, bins, rest, cells })
    }

    /// The raw input width: coded axes, then the passed-through inputs.
    pub fn input_dim(&self) -> usize {
        self.low.len() + self.rest
    }

    /// The feature width: every grid's cells, then the passed-through inputs.
    pub fn feature_dim(&self) -> usize {
        self.tilings * self.cells + self.rest
    }

    /// The non-zero features of one raw input `x` (`input_dim` values), in ascending index
    /// order: one cell per grid (value 1), then each non-zero passed-through input.
    /// Coordinates outside the box count as its edge; a NaN counts as the lower edge.
    pub fn active(&self, x: &[f32], idx: &mut Vec<u32>, val: &mut Vec<f32>) {
        debug_assert_eq!(x.len(), self.input_dim());
        let axes = self.low.len();
        for t in 0..self.tilings {
            let shift = t as f64 / self.tilings as f64;
            let mut cell = 0;
            for ((&xk, &low), &inv) in x[..axes].iter().zip(&self.low).zip(&self.inv_width) {
                let u = ((xk as f64 - low) * inv).clamp(0.0, 1.0);
                // `as` saturates (NaN gives 0), so the bin is always in 0..=bins.
                let bin = ((u * self.bins as f64 + shift) as usize).min(self.bins);
                cell = cell * (self.bins + 1) + bin;
            }
            idx.push((t * self.cells + cell) as u32);
            val.push(1.0);
        }
        let base = self.tilings * self.cells;
        for (j, &v) in x[axes..].iter().enumerate() {
            if v != 0.0 {
                idx.push((base + j) as u32);
                val.push(v);
            }
        }
    }

    /// The features of `rows` raw inputs as dense rows (`rows × feature_dim`), for the
    /// reference path.
    pub fn dense(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let (din, dout) = (self.input_dim(), self.feature_dim());
        let mut out = vec![0.0; rows * dout];
        let (mut idx, mut val) = (vec![], vec![]);
        for (r, row) in x.chunks_exact(din).take(rows).enumerate() {
            idx.clear();
            val.clear();
            self.active(row, &mut idx, &mut val);
            for (&i, &v) in idx.iter().zip(&val) {
                out[r * dout + i as usize] = v;
            }
        }
        out
    }
}

//! A Gaussian probabilistic MLP model (as in PETS, Chua et al. 2018) with a termination
//! head.
//!
//! Input: the normalised state and the one-hot action, `[dim + n_actions]`. Output
//! `[2·dim + 1]`: the mean and raw log-variance of the normalised state change
//! `Δ = s' − s`, and a termination logit. The log-variance is softly bounded,
//! `lv = max − softplus(max − raw)`, then `lv = min + softplus(lv − min)`, with learned
//! bounds pulled together by a small penalty, as in PETS. Training minimises the Gaussian
//! negative log-likelihood `mean((μ − Δ)² e^{−lv} + lv)` plus the binary cross-entropy of
//! the termination head. Inputs and targets are standardised with running statistics of
//! the training data, so the variance floor is relative to each coordinate's scale.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{D, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::{Model, ModelStep, PathStates, Paths};
use crate::env::{EnvError, Obs, Space};
use crate::error::{Result, check_finite, config_err, mismatch};
use crate::nn::{Adam, Mlp, Network, NnError, Tape, Trainable, Workspace};
use crate::q::Backend;
use crate::q::Batch;
use crate::rng::{Rng, RngExt};

/// Gaussian model hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaussianConfig {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Initial upper log-variance bound (normalised units).
    pub max_logvar: f64,
    /// Initial lower log-variance bound (normalised units).
    pub min_logvar: f64,
    /// Weight of the penalty `Σ max − Σ min` that keeps the bounds tight.
    pub bound_penalty: f64,
}

impl Default for GaussianConfig {
    fn default() -> Self {
        Self { hidden: vec![64, 64], learning_rate: 1e-3, max_logvar: 0.5, min_logvar: -10.0, bound_penalty: 0.01 }
    }
}

impl GaussianConfig {
    /// Checks every value, naming the offending key.
    pub fn validate(&self) -> Result<()> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(config_err("gaussian.hidden", "must be non-empty widths > 0"));
        }
        crate::limits::check_widths("gaussian.hidden", &self.hidden)?;
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(config_err("gaussian.learning_rate", "must be finite and > 0"));
        }
        if !(self.min_logvar.is_finite() && self.max_logvar.is_finite()) {
            return Err(config_err("gaussian.min_logvar", "gaussian.min_logvar and max_logvar must be finite"));
        }
        if !(self.min_logvar < self.max_logvar) {
            return Err(config_err("gaussian.min_logvar", "must be below gaussian.max_logvar"));
        }
        if !(self.bound_penalty >= 0.0 && self.bound_penalty.is_finite()) {
            return Err(config_err("gaussian.bound_penalty", "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// Running mean and variance per coordinate (Chan et al.'s parallel update).
#[derive(Clone, Debug)]
struct Standardiser {
    count: f64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl Standardiser {
    fn new(dim: usize) -> Self {
        Self { count: 0.0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }
    fn update(&mut self, rows: &[f32], dim: usize) {
        let n = (rows.len() / dim) as f64;
        for k in 0..dim {
            let col = rows.iter().skip(k).step_by(dim).map(|&x| x as f64);
            let mean_b = col.clone().sum::<f64>() / n;
            let m2_b: f64 = col.map(|x| (x - mean_b).powi(2)).sum();
            let delta = mean_b - self.mean[k];
            let total = self.count + n;
            self.mean[k] += delta * n / total;
            self.m2[k] += m2_b + delta * delta * self.count * n / total;
        }
        self.count += n;
    }
    fn std(&self, k: usize) -> f64 {
        if self.count < 2.0 { 1.0 } else { (self.m2[k] / self.count).sqrt().max(1e-6) }
    }
    fn as_f32(&self) -> (Vec<f32>, Vec<f32>) {
        (
            (0..self.mean.len()).map(|k| self.mean[k] as f32).collect(),
            (0..self.mean.len()).map(|k| self.std(k) as f32).collect(),
        )
    }
}

/// The Gaussian probabilistic MLP model of a continuous task.
pub struct GaussianModel {
    cfg: GaussianConfig,
    dim: usize,
    n_actions: usize,
    low: Vec<f32>,
    high: Vec<f32>,
    net: Mlp,
    max_lv: Var,
    min_lv: Var,
    opt: Optimiser,
    inputs: Standardiser,
    deltas: Standardiser,
    fast: Fast,
    updates: usize,
    /// Planning buffers, reused across calls (uncontended: one agent per thread).
    scratch: std::sync::Mutex<Scratch>,
}

/// `sample_batch`'s buffers: the network's inputs and outputs, one coordinate's raw
/// log-variances over the paths, and every path's standard deviations (coordinate-major).
#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    out: Vec<f32>,
    ws: Workspace,
    raw: Vec<f32>,
    std: Vec<f32>,
}

/// The optimiser of one backend, with its buffers.
enum Optimiser {
    Candle(AdamW),
    /// Adam over the network's master weights, and a second (elementwise, so equivalent to
    /// one over both) over the bounds `[max_lv; min_lv]`.
    Fused(Box<FusedState>),
}

/// The fused backend's optimisers and buffers.
struct FusedState {
    net: Adam,
    bounds: Adam,
    tape: Tape,
    dout: Vec<f32>,
    dbounds: Vec<f32>,
    grads: Vec<f32>,
}

/// Plain-`f32` copies of everything prediction needs.
#[derive(Clone, Debug, Default)]
struct Fast {
    max_lv: Vec<f32>,
    min_lv: Vec<f32>,
    in_mean: Vec<f32>,
    in_std: Vec<f32>,
    d_mean: Vec<f32>,
    d_std: Vec<f32>,
}

fn softplus_t(x: &Tensor) -> candle_core::Result<Tensor> {
    // relu(x) + log(1 + exp(-|x|)): no overflow for large |x|.
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

impl GaussianModel {
    /// A model of a task with observation space `space` (a box) and `n_actions` actions,
    /// trained by the fused backend.
    pub fn new(space: &Space, n_actions: usize, cfg: GaussianConfig, rng: &mut Rng) -> Result<Self> {
        Self::with_backend(space, n_actions, cfg, rng, Backend::Fused)
    }

    /// [`GaussianModel::new`] on a chosen backend ([`Backend::Candle`] is the reference).
    pub fn with_backend(
        space: &Space,
        n_actions: usize,
        cfg: GaussianConfig,
        rng: &mut Rng,
        backend: Backend,
    ) -> Result<Self> {
        cfg.validate()?;
        let Space::Box { low, high, .. } = space else {
            return Err(mismatch("the Gaussian model needs a continuous (box) state space"));
        };
        let dim = low.len();
        let net = Mlp::new(dim + n_actions, &cfg.hidden, 2 * dim + 1, rng)?;
        let max_lv = Var::from_tensor(&Tensor::full(cfg.max_logvar as f32, dim, &Device::Cpu)?)?;
        let min_lv = Var::from_tensor(&Tensor::full(cfg.min_logvar as f32, dim, &Device::Cpu)?)?;
        let opt = match backend {
            Backend::Fused => Optimiser::Fused(Box::new(FusedState {
                net: Adam::new(cfg.learning_rate, net.theta().len()),
                bounds: Adam::new(cfg.learning_rate, 2 * dim),
                tape: Tape::default(),
                dout: vec![],
                dbounds: vec![],
                grads: vec![],
            })),
            Backend::Candle => {
                let mut vars = net.vars();
                vars.extend([max_lv.clone(), min_lv.clone()]);
                Optimiser::Candle(AdamW::new(
                    vars,
                    ParamsAdamW { lr: cfg.learning_rate, weight_decay: 0.0, ..ParamsAdamW::default() },
                )?)
            }
        };
        let mut model = Self {
            cfg,
            dim,
            n_actions,
            low: low.iter().map(|&x| x as f32).collect(),
            high: high.iter().map(|&x| x as f32).collect(),
            net,
            max_lv,
            min_lv,
            opt,
            inputs: Standardiser::new(dim),
            deltas: Standardiser::new(dim),
            fast: Fast::default(),
            updates: 0,
            scratch: Default::default(),
        };
        model.sync()?;
        Ok(model)
    }

    /// Gradient updates so far.
    pub fn updates(&self) -> usize {
        self.updates
    }

    fn sync(&mut self) -> Result<()> {
        let (in_mean, in_std) = self.inputs.as_f32();
        let (d_mean, d_std) = self.deltas.as_f32();
        self.fast = Fast {
            max_lv: self.max_lv.as_tensor().to_vec1()?,
            min_lv: self.min_lv.as_tensor().to_vec1()?,
            in_mean,
            in_std,
            d_mean,
            d_std,
        };
        Ok(())
    }

    /// One gradient step on a minibatch of transitions (`obs`/`next` are the raw state
    /// coordinates). Returns the loss before the step.
    pub fn update(&mut self, batch: &Batch) -> Result<f32> {
        let (b, dim) = (batch.size, self.dim);
        let delta: Vec<f32> = batch.obs.iter().zip(&batch.next).map(|(s, n)| n - s).collect();
        self.inputs.update(&batch.obs, dim);
        self.deltas.update(&delta, dim);
        self.sync()?;
        let x = self.inputs_of(&batch.obs, &batch.actions.iter().map(|&a| a as usize).collect::<Vec<_>>());
        let y: Vec<f32> =
            delta.iter().enumerate().map(|(i, d)| (d - self.fast.d_mean[i % dim]) / self.fast.d_std[i % dim]).collect();

        let value = match &mut self.opt {
            Optimiser::Candle(opt) => {
                let loss = candle_loss(&self.net, &self.max_lv, &self.min_lv, &x, &y, batch, &self.cfg)?;
                let value = loss.to_scalar::<f32>()?;
                check_finite(value as f64, "the Gaussian model", "its loss")?;
                opt.backward_step(&loss)?;
                self.net.sync()?;
                value
            }
            Optimiser::Fused(state) => {
                let FusedState { net, bounds, tape, dout, dbounds, grads } = &mut **state;
                let out = self.net.forward_tape(&x, b, tape);
                let (max_lv, min_lv) = (&self.fast.max_lv, &self.fast.min_lv);
                let value =
                    loss_grad(out, &y, &batch.terminated, max_lv, min_lv, self.cfg.bound_penalty, dout, dbounds);
                check_finite(value as f64, "the Gaussian model", "its loss")?;
                self.net.backward(tape, dout, grads);
                self.net.update_theta(|theta| net.step(theta, grads));
                let mut lv: Vec<f32> = max_lv.iter().chain(min_lv).copied().collect();
                bounds.step(&mut lv, dbounds);
                self.max_lv.set(&Tensor::from_slice(&lv[..dim], dim, &Device::Cpu)?)?;
                self.min_lv.set(&Tensor::from_slice(&lv[dim..], dim, &Device::Cpu)?)?;
                value
            }
        };
        self.sync()?;
        self.updates += 1;
        Ok(value)
    }

    /// Standardised states with one-hot actions appended, row-major.
    fn inputs_of(&self, states: &[f32], actions: &[usize]) -> Vec<f32> {
        let mut x = vec![];
        self.write_inputs(states, actions, &mut x);
        x
    }

    fn write_inputs(&self, states: &[f32], actions: &[usize], x: &mut Vec<f32>) {
        let (dim, na) = (self.dim, self.n_actions);
        let rows = (states.len() / dim.max(1)).min(actions.len());
        // Sized once and written in place: two `extend`s per row cost more than the
        // arithmetic (about 3% of an SMBS decision).
        x.clear();
        x.resize(rows * (dim + na), 0.0);
        let (mean, std) = (&self.fast.in_mean[..dim], &self.fast.in_std[..dim]);
        for ((dst, row), &a) in x.chunks_exact_mut(dim + na).zip(states.chunks_exact(dim)).zip(actions) {
            let (coords, onehot) = dst.split_at_mut(dim);
            for (((c, &v), &m), &s) in coords.iter_mut().zip(row).zip(mean).zip(std) {
                *c = (v - m) / s;
            }
            if let Some(slot) = onehot.get_mut(a) {
                *slot = 1.0;
            }
        }
    }

    /// Predicted mean and standard deviation of `s' − s`, and `P(terminated)`, in the
    /// task's units, for each row of `states` under `actions`.
    pub fn predict_delta(&self, states: &[f32], actions: &[usize]) -> Vec<(Vec<f32>, Vec<f32>, f32)> {
        let mut out = vec![];
        self.net.predict(&self.inputs_of(states, actions), actions.len(), &mut out, &mut Workspace::default());
        out.chunks_exact(2 * self.dim + 1).map(|row| self.decode(row)).collect()
    }

    fn decode(&self, row: &[f32]) -> (Vec<f32>, Vec<f32>, f32) {
        let (dim, f) = (self.dim, &self.fast);
        let mean = (0..dim).map(|k| row[k] * f.d_std[k] + f.d_mean[k]).collect();
        // The same arithmetic as `sample_batch`'s.
        let std = (0..dim)
            .map(|k| {
                let mut s = [0.0];
                crate::nn::math::soft_bounded_std(&[row[dim + k]], f.max_lv[k], f.min_lv[k], &mut s);
                s[0] * f.d_std[k]
            })
            .collect();
        let p_done = termination_probability(row[2 * dim]);
        (mean, std, p_done)
    }

    fn coords(&self, state: &Obs, action: usize) -> Result<Vec<f32>> {
        match state {
            Obs::Vector(v) if v.len() == self.dim && action < self.n_actions => {
                Ok(v.iter().map(|&x| x as f32).collect())
            }
            Obs::Vector(v) if v.len() == self.dim => {
                Err(EnvError::ActionOutOfRange { task: "gaussian model", action, n: self.n_actions }.into())
            }
            _ => Err(EnvError::StateOutOfSpace {
                task: "gaussian model",
                state: state.to_string(),
                space: format!("Box({})", self.dim),
            }
            .into()),
        }
    }

    /// Writes the network, log-variance bounds and standardisation statistics.
    pub fn save(&self, path: &Path) -> Result<()> {
        candle_core::safetensors::save(&self.snapshot()?, path)?;
        Ok(())
    }

    /// Reads a file written by [`GaussianModel::save`] for a model of the same shape.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let bad = |why: String| NnError::Checkpoint { path: path.display().to_string(), why };
        let t = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| bad(format!("unreadable ({e})")))?;
        self.restore(&t).map_err(|e| match e {
            crate::error::Error::Nn(NnError::Checkpoint { why, .. }) => bad(why).into(),
            e => e,
        })
    }

    /// Whether the network and the log-variance bounds are finite.
    pub fn all_finite(&self) -> Result<bool> {
        let bounds = [&self.max_lv, &self.min_lv]
            .iter()
            .map(|v| Ok(v.as_tensor().abs()?.sum_all()?.to_scalar::<f32>()?.is_finite()))
            .collect::<Result<Vec<bool>>>()?;
        Ok(self.net.all_finite()? && bounds.iter().all(|&b| b))
    }

    /// A deep copy of every parameter and statistic, as named tensors.
    pub fn snapshot(&self) -> Result<HashMap<String, Tensor>> {
        let mut t: HashMap<String, Tensor> = self.net.tensors("net.").into_iter().collect();
        t.insert("max_logvar".into(), self.max_lv.as_tensor().clone());
        t.insert("min_logvar".into(), self.min_lv.as_tensor().clone());
        for (name, s) in [("inputs", &self.inputs), ("deltas", &self.deltas)] {
            let mut v: Vec<f64> = vec![s.count];
            v.extend(&s.mean);
            v.extend(&s.m2);
            t.insert(format!("{name}.stats"), Tensor::from_vec(v, 1 + 2 * self.dim, &Device::Cpu)?);
        }
        t.into_iter().map(|(k, v)| Ok((k, v.copy()?))).collect()
    }

    /// Restores a [`GaussianModel::snapshot`].
    pub fn restore(&mut self, t: &HashMap<String, Tensor>) -> Result<()> {
        let bad = |why: String| NnError::Checkpoint { path: String::new(), why };
        self.net.set_tensors(t, "net.")?;
        for (name, var) in [("max_logvar", &self.max_lv), ("min_logvar", &self.min_lv)] {
            let v = t
                .get(name)
                .filter(|v| v.dims() == [self.dim])
                .ok_or_else(|| bad(format!("missing or misshapen {name}")))?;
            var.set(v)?;
        }
        for name in ["inputs", "deltas"] {
            let v: Vec<f64> = t
                .get(&format!("{name}.stats"))
                .filter(|v| v.dims() == [1 + 2 * self.dim])
                .ok_or_else(|| bad(format!("missing or misshapen {name}.stats")))?
                .to_vec1()?;
            let s = Standardiser { count: v[0], mean: v[1..1 + self.dim].to_vec(), m2: v[1 + self.dim..].to_vec() };
            if name == "inputs" { self.inputs = s } else { self.deltas = s }
        }
        self.sync()
    }
}

/// The loss of the module doc in candle's graph (the reference backend): `x` the
/// standardised inputs, `y` the standardised state changes.
fn candle_loss(
    net: &Mlp,
    max_lv: &Var,
    min_lv: &Var,
    x: &[f32],
    y: &[f32],
    batch: &Batch,
    cfg: &GaussianConfig,
) -> Result<Tensor> {
    let (b, dim) = (batch.size, max_lv.dims()[0]);
    let x = Tensor::from_slice(x, (b, net.input_dim()), &Device::Cpu)?;
    let y = Tensor::from_slice(y, (b, dim), &Device::Cpu)?;
    let done = Tensor::from_slice(&batch.terminated, b, &Device::Cpu)?;
    let out = net.forward_t(&x)?;
    let mu = out.narrow(1, 0, dim)?;
    let raw = out.narrow(1, dim, dim)?;
    let logit = out.narrow(1, 2 * dim, 1)?.squeeze(1)?;
    let (max_lv, min_lv) = (max_lv.as_tensor(), min_lv.as_tensor());
    let lv = max_lv.broadcast_sub(&softplus_t(&max_lv.broadcast_sub(&raw)?)?)?;
    let lv = min_lv.broadcast_add(&softplus_t(&lv.broadcast_sub(min_lv)?)?)?;
    let nll = ((mu - &y)?.sqr()? * lv.neg()?.exp()?)?.add(&lv)?.mean_all()?;
    let bounds = ((max_lv.sum_all()? - min_lv.sum_all()?)? * cfg.bound_penalty)?;
    // Stable BCE with logits: max(z, 0) − z·t + log(1 + e^{−|z|}).
    let bce = (logit.relu()? - (&logit * &done)?)?.add(&(logit.abs()?.neg()?.exp()? + 1.0)?.log()?)?.mean(D::Minus1)?;
    Ok(((nll + bounds)? + bce)?)
}

/// `P(terminated)` from the termination head's logit, as planning decodes it (the
/// vectorisable `exp` of [`crate::nn::math`]).
fn termination_probability(logit: f32) -> f32 {
    1.0 / (1.0 + crate::nn::math::exp(-logit))
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The loss of the module doc and its gradients, by hand: with respect to every output of
/// the network (`dout`, `rows × (2·dim + 1)`) and to the bounds (`dbounds`,
/// `[∂max_lv; ∂min_lv]`). `out` is the network's output, `y` the standardised state
/// changes, `done` the termination flags. `softplus′ = σ`, so through the two soft bounds
/// `∂lv/∂raw = σ(lv₁ − min)·σ(max − raw)` where `lv₁ = max − softplus(max − raw)`.
#[allow(clippy::too_many_arguments)]
pub fn loss_grad(
    out: &[f32],
    y: &[f32],
    done: &[f32],
    max_lv: &[f32],
    min_lv: &[f32],
    bound_penalty: f64,
    dout: &mut Vec<f32>,
    dbounds: &mut Vec<f32>,
) -> f32 {
    let dim = max_lv.len();
    let (rows, width) = (done.len(), 2 * dim + 1);
    let (n, nb) = ((rows * dim) as f32, rows as f32);
    dout.clear();
    dout.resize(out.len(), 0.0);
    dbounds.clear();
    dbounds.resize(2 * dim, 0.0);
    let (mut nll, mut bce) = (0.0f32, 0.0f32);
    for (r, row) in out.chunks_exact(width).enumerate() {
        let d = &mut dout[r * width..(r + 1) * width];
        for k in 0..dim {
            let (mu, raw, target) = (row[k], row[dim + k], y[r * dim + k]);
            let lv1 = max_lv[k] - softplus(max_lv[k] - raw);
            let lv = min_lv[k] + softplus(lv1 - min_lv[k]);
            let (err, inv_var) = (mu - target, (-lv).exp());
            nll += err * err * inv_var + lv;
            // ∂nll/∂lv, then through both soft bounds.
            let g = (1.0 - err * err * inv_var) / n;
            let (s_min, s_max) = (sigmoid(lv1 - min_lv[k]), sigmoid(max_lv[k] - raw));
            d[k] = 2.0 * err * inv_var / n;
            d[dim + k] = g * s_min * s_max;
            dbounds[k] += g * s_min * (1.0 - s_max);
            dbounds[dim + k] += g * (1.0 - s_min);
        }
        let (z, t) = (row[2 * dim], done[r]);
        bce += z.max(0.0) - z * t + (-z.abs()).exp().ln_1p();
        d[2 * dim] = (sigmoid(z) - t) / nb;
    }
    let p = bound_penalty as f32;
    for k in 0..dim {
        dbounds[k] += p;
        dbounds[dim + k] -= p;
    }
    let bounds: f32 = (max_lv.iter().sum::<f32>() - min_lv.iter().sum::<f32>()) * p;
    nll / n + bounds + bce / nb
}

impl Model for GaussianModel {
    fn sample(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<ModelStep> {
        let mut paths = Paths::replicate(state, 1);
        self.coords(state, action)?;
        self.sample_batch(&mut paths, &[action], rng)?;
        Ok(ModelStep { next: paths.state(0), terminated: paths.terminated[0] })
    }
    fn most_likely(&self, state: &Obs, action: usize) -> Result<ModelStep> {
        let s = self.coords(state, action)?;
        let (mean, _, p_done) = self.predict_delta(&s, &[action]).remove(0);
        let next = s
            .iter()
            .zip(&mean)
            .enumerate()
            .map(|(k, (x, d))| (x + d).clamp(self.low[k], self.high[k]) as f64)
            .collect();
        Ok(ModelStep { next: Obs::Vector(next), terminated: p_done > 0.5 })
    }
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> Result<()> {
        let PathStates::Vector { dim, data } = &mut paths.states else {
            return Err(mismatch("the Gaussian model needs vector paths"));
        };
        if *dim != self.dim {
            return Err(mismatch(format!("paths have {dim} coordinates, the model {}", self.dim)));
        }
        if let Some(&a) = actions.iter().find(|&&a| a >= self.n_actions) {
            return Err(EnvError::ActionOutOfRange { task: "gaussian model", action: a, n: self.n_actions }.into());
        }
        // One network call for all paths; decoding reads the output rows in place.
        let mut guard = self.scratch.lock().unwrap_or_else(|p| p.into_inner());
        let Scratch { x, out, ws, raw, std } = &mut *guard;
        self.write_inputs(data, actions, x);
        let n = actions.len();
        let (f, dim, width) = (&self.fast, self.dim, 2 * self.dim + 1);
        // SMBS's first step starts all M paths from one state under one action: then one
        // row through the network and its decoding serve them all (a row's output does not
        // depend on the rows beside it), a 1/d share of the decision saved.
        let w_in = dim + self.n_actions;
        let first = &x[..w_in.min(x.len())];
        let shared =
            n > 1 && x.chunks_exact(w_in).all(|row| row.iter().zip(first).all(|(a, b)| a.to_bits() == b.to_bits()));
        let rows = if shared { 1 } else { n };
        self.net.predict(&x[..rows * w_in], rows, out, ws);
        // Every row's standard deviations first, one contiguous (so vectorised) pass per
        // coordinate; the draws below keep their order: per path, per coordinate.
        // Padded to whole vectors, so that no row takes the slow scalar remainder loop.
        let n8 = rows.div_ceil(8) * 8;
        raw.resize(n8, 0.0);
        std.resize(dim * n8, 0.0);
        for k in 0..dim {
            for (r, row) in raw.iter_mut().zip(out.chunks_exact(width)) {
                *r = row[dim + k];
            }
            crate::nn::math::soft_bounded_std(raw, f.max_lv[k], f.min_lv[k], &mut std[k * n8..(k + 1) * n8]);
        }
        for i in 0..n {
            if paths.terminated[i] {
                continue;
            }
            let j = if shared { 0 } else { i };
            let row = &out[j * width..(j + 1) * width];
            for k in 0..dim {
                let z: f32 = StandardNormal.sample(rng);
                let delta = (row[k] + std[k * n8 + j] * z) * f.d_std[k] + f.d_mean[k];
                let x = &mut data[i * dim + k];
                *x = (*x + delta).clamp(self.low[k], self.high[k]);
            }
            let p_done = termination_probability(row[2 * dim]);
            paths.terminated[i] = rng.random::<f32>() < p_done;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, seeded};

    fn batch(dim: usize, na: usize, rows: usize, seed: u64) -> Batch {
        let mut rng = seeded(seed, Stream::Replay);
        let mut u = |n: usize, s: f32| (0..n).map(|_| rng.random_range(-s..s)).collect::<Vec<f32>>();
        let (obs, next) = (u(rows * dim, 2.0), u(rows * dim, 2.0));
        let actions = u(rows, 1.0).iter().map(|&v| ((v + 1.0) * na as f32 / 2.0) as u32 % na as u32).collect();
        let terminated = u(rows, 1.0).iter().map(|&v| (v > 0.6) as u8 as f32).collect();
        Batch { size: rows, obs, actions, rewards: vec![0.0; rows], next, terminated }
    }

    #[test]
    fn paths_from_one_state_draw_what_each_path_alone_draws() {
        // The batched call sends identical rows through the network once; one path at a
        // time never does. The draws run per path in the same order, so both must agree
        // bit for bit, from one start (the shared first step) and from spread states.
        let space = Space::Box { low: vec![-5.0; 3], high: vec![5.0; 3], dtype: crate::env::Dtype::F32 };
        let mut model = GaussianModel::new(&space, 2, GaussianConfig::default(), &mut seeded(1, Stream::Init)).unwrap();
        model.update(&batch(3, 2, 64, 2)).unwrap();
        let (m, start) = (7, Obs::Vector(vec![0.3, -0.2, 1.1]));
        // One action for all paths (the first step is shared), or one per path from the
        // start (identical states, different rows: not shared).
        let plans: [&dyn Fn(usize, usize) -> usize; 2] = [&|step, _| step % 2, &|step, i| (step + i) % 2];
        for (p, plan) in plans.iter().enumerate() {
            let mut paths = Paths::replicate(&start, m);
            let mut singles: Vec<Paths> = (0..m).map(|_| Paths::replicate(&start, 1)).collect();
            let (mut rng_batch, mut rng_single) = (seeded(5, Stream::Planning), seeded(5, Stream::Planning));
            for step in 0..4 {
                let actions: Vec<usize> = (0..m).map(|i| plan(step, i)).collect();
                model.sample_batch(&mut paths, &actions, &mut rng_batch).unwrap();
                for (single, &a) in singles.iter_mut().zip(&actions) {
                    model.sample_batch(single, &[a], &mut rng_single).unwrap();
                }
                let PathStates::Vector { data, .. } = &paths.states else { unreachable!() };
                for (i, single) in singles.iter().enumerate() {
                    let PathStates::Vector { data: one, .. } = &single.states else { unreachable!() };
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&data[i * 3..(i + 1) * 3]), bits(one), "plan {p}, step {step}, path {i}");
                    assert_eq!(paths.terminated[i], single.terminated[0], "plan {p}, step {step}, path {i}");
                }
            }
        }
    }

    #[test]
    fn the_hand_written_gradient_matches_candle_autograd() {
        let space = Space::Box { low: vec![-5.0; 3], high: vec![5.0; 3], dtype: crate::env::Dtype::F32 };
        // A raw log-variance spread across both soft bounds, so every branch carries weight.
        let cfg = GaussianConfig { max_logvar: 0.2, min_logvar: -1.5, bound_penalty: 0.05, ..Default::default() };
        let mut model =
            GaussianModel::with_backend(&space, 2, cfg.clone(), &mut seeded(1, Stream::Init), Backend::Candle).unwrap();
        let b = batch(3, 2, 40, 2);
        model.update(&b).unwrap(); // fits the standardisers, moves the weights off their draw
        let x = model.inputs_of(&b.obs, &b.actions.iter().map(|&a| a as usize).collect::<Vec<_>>());
        let y: Vec<f32> = b
            .obs
            .iter()
            .zip(&b.next)
            .enumerate()
            .map(|(i, (s, n))| (n - s - model.fast.d_mean[i % 3]) / model.fast.d_std[i % 3])
            .collect();
        let loss = candle_loss(&model.net, &model.max_lv, &model.min_lv, &x, &y, &b, &cfg).unwrap();
        let reference = loss.backward().unwrap();
        let flat = |v: &Var| reference.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want_net: Vec<f32> = model.net.vars().iter().flat_map(flat).collect();
        let want_bounds: Vec<f32> = flat(&model.max_lv).into_iter().chain(flat(&model.min_lv)).collect();

        let (mut tape, mut dout, mut dbounds, mut grads) = (Tape::default(), vec![], vec![], vec![]);
        let out = model.net.forward_tape(&x, 40, &mut tape).to_vec();
        let value =
            loss_grad(&out, &y, &b.terminated, &model.fast.max_lv, &model.fast.min_lv, 0.05, &mut dout, &mut dbounds);
        model.net.backward(&mut tape, &dout, &mut grads);
        assert!((value - loss.to_scalar::<f32>().unwrap()).abs() < 1e-5, "loss {value} vs candle's");
        for (what, got, want) in [("network", &grads, &want_net), ("bounds", &dbounds, &want_bounds)] {
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(scale > 0.0, "{what}: a vacuous gradient");
            for (i, (g, w)) in got.iter().zip(want.iter()).enumerate() {
                assert!((g - w).abs() <= 1e-5 * scale, "{what}[{i}]: fused {g} vs candle {w}");
            }
        }
    }

    #[test]
    fn fused_and_candle_models_train_alike() {
        let space = Space::Box { low: vec![-5.0; 4], high: vec![5.0; 4], dtype: crate::env::Dtype::F32 };
        let make = |backend| {
            GaussianModel::with_backend(&space, 2, GaussianConfig::default(), &mut seeded(3, Stream::Init), backend)
                .unwrap()
        };
        let (mut fused, mut reference) = (make(Backend::Fused), make(Backend::Candle));
        for step in 0..30 {
            let b = batch(4, 2, 64, 10 + step);
            let (a, c) = (fused.update(&b).unwrap(), reference.update(&b).unwrap());
            assert!((a - c).abs() <= 1e-4 * c.abs().max(1.0), "loss at step {step}: {a} vs {c}");
        }
        let scale = reference.net.theta().iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (g, w) in fused.net.theta().iter().zip(reference.net.theta()) {
            assert!((g - w).abs() <= 1e-4 * scale, "weights: fused {g} vs candle {w}");
        }
        assert_ne!(fused.net.theta(), make(Backend::Fused).net.theta(), "the weights never moved");
    }
}

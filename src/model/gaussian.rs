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
use crate::nn::{Mlp, Network, NnError, Trainable, Workspace};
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
    opt: AdamW,
    inputs: Standardiser,
    deltas: Standardiser,
    fast: Fast,
    updates: usize,
    /// Planning buffers, reused across calls (uncontended: one agent per thread).
    scratch: std::sync::Mutex<(Vec<f32>, Vec<f32>, Workspace)>,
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
    /// A model of a task with observation space `space` (a box) and `n_actions` actions.
    pub fn new(space: &Space, n_actions: usize, cfg: GaussianConfig, rng: &mut Rng) -> Result<Self> {
        cfg.validate()?;
        let Space::Box { low, high, .. } = space else {
            return Err(mismatch("the Gaussian model needs a continuous (box) state space"));
        };
        let dim = low.len();
        let net = Mlp::new(dim + n_actions, &cfg.hidden, 2 * dim + 1, rng)?;
        let max_lv = Var::from_tensor(&Tensor::full(cfg.max_logvar as f32, dim, &Device::Cpu)?)?;
        let min_lv = Var::from_tensor(&Tensor::full(cfg.min_logvar as f32, dim, &Device::Cpu)?)?;
        let mut vars = net.vars();
        vars.extend([max_lv.clone(), min_lv.clone()]);
        let opt = AdamW::new(vars, ParamsAdamW { lr: cfg.learning_rate, weight_decay: 0.0, ..ParamsAdamW::default() })?;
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
        let (b, dim, na) = (batch.size, self.dim, self.n_actions);
        let delta: Vec<f32> = batch.obs.iter().zip(&batch.next).map(|(s, n)| n - s).collect();
        self.inputs.update(&batch.obs, dim);
        self.deltas.update(&delta, dim);
        self.sync()?;
        let x = self.inputs_of(&batch.obs, &batch.actions.iter().map(|&a| a as usize).collect::<Vec<_>>());
        let y: Vec<f32> =
            delta.iter().enumerate().map(|(i, d)| (d - self.fast.d_mean[i % dim]) / self.fast.d_std[i % dim]).collect();

        let x = Tensor::from_vec(x, (b, dim + na), &Device::Cpu)?;
        let y = Tensor::from_vec(y, (b, dim), &Device::Cpu)?;
        let done = Tensor::from_slice(&batch.terminated, b, &Device::Cpu)?;
        let out = self.net.forward_t(&x)?;
        let mu = out.narrow(1, 0, dim)?;
        let raw = out.narrow(1, dim, dim)?;
        let logit = out.narrow(1, 2 * dim, 1)?.squeeze(1)?;
        let (max_lv, min_lv) = (self.max_lv.as_tensor(), self.min_lv.as_tensor());
        let lv = max_lv.broadcast_sub(&softplus_t(&max_lv.broadcast_sub(&raw)?)?)?;
        let lv = min_lv.broadcast_add(&softplus_t(&lv.broadcast_sub(min_lv)?)?)?;
        let nll = ((mu - &y)?.sqr()? * lv.neg()?.exp()?)?.add(&lv)?.mean_all()?;
        let bounds = ((max_lv.sum_all()? - min_lv.sum_all()?)? * self.cfg.bound_penalty)?;
        // Stable BCE with logits: max(z, 0) − z·t + log(1 + e^{−|z|}).
        let bce =
            (logit.relu()? - (&logit * &done)?)?.add(&(logit.abs()?.neg()?.exp()? + 1.0)?.log()?)?.mean(D::Minus1)?;
        let loss = ((nll + bounds)? + bce)?;
        let value = loss.to_scalar::<f32>()?;
        check_finite(value as f64, "the Gaussian model", "its loss")?;
        self.opt.backward_step(&loss)?;
        self.net.sync()?;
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
        x.clear();
        for (row, &a) in states.chunks_exact(dim).zip(actions) {
            x.extend(row.iter().enumerate().map(|(k, v)| (v - self.fast.in_mean[k]) / self.fast.in_std[k]));
            x.extend((0..na).map(|j| (j == a) as u8 as f32));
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
        let std = (0..dim)
            .map(|k| {
                let lv = f.max_lv[k] - softplus(f.max_lv[k] - row[dim + k]);
                let lv = f.min_lv[k] + softplus(lv - f.min_lv[k]);
                (0.5 * lv).exp() * f.d_std[k]
            })
            .collect();
        let p_done = 1.0 / (1.0 + (-row[2 * dim]).exp());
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
        let (x, out, ws) = &mut *guard;
        self.write_inputs(data, actions, x);
        self.net.predict(x, actions.len(), out, ws);
        let f = &self.fast;
        for (i, row) in out.chunks_exact(2 * self.dim + 1).enumerate() {
            if paths.terminated[i] {
                continue;
            }
            for k in 0..self.dim {
                let lv = f.max_lv[k] - softplus(f.max_lv[k] - row[self.dim + k]);
                let lv = f.min_lv[k] + softplus(lv - f.min_lv[k]);
                let z: f32 = StandardNormal.sample(rng);
                let delta = (row[k] + (0.5 * lv).exp() * z) * f.d_std[k] + f.d_mean[k];
                let x = &mut data[i * self.dim + k];
                *x = (*x + delta).clamp(self.low[k], self.high[k]);
            }
            let p_done = 1.0 / (1.0 + (-row[2 * self.dim]).exp());
            paths.terminated[i] = rng.random::<f32>() < p_done;
        }
        Ok(())
    }
}

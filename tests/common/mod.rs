//! Small MDPs shared by the tests.
#![allow(dead_code)]

use delayrl::env::{EnvError, Obs, Outcome, Space, TableEntry, Task, TransitionTable};
use delayrl::rng::{Rng, RngExt};

/// A corridor of 8 cells. Action 0 steps left, 1 right. Cell 0 pays 0.8 and cell 7 pays 1,
/// both terminal; γ = 0.9. Optimal: left from cells 1–2, right from 3–6. Episodes start
/// in a uniformly random inner cell, so every state is visited.
pub struct Chain;

pub const CHAIN_OPTIMAL: [usize; 6] = [0, 0, 1, 1, 1, 1];

impl Chain {
    fn outcome(s: usize, a: usize) -> TableEntry {
        let next = if a == 0 { s - 1 } else { s + 1 };
        let reward = match next {
            0 => 0.8,
            7 => 1.0,
            _ => 0.0,
        };
        TableEntry { prob: 1.0, next, reward, terminated: next == 0 || next == 7 }
    }
}

impl Task for Chain {
    fn name(&self) -> &'static str {
        "chain"
    }
    fn observation_space(&self) -> Space {
        Space::Discrete { n: 8 }
    }
    fn num_actions(&self) -> usize {
        2
    }
    fn action_names(&self) -> &'static [&'static str] {
        &["left", "right"]
    }
    fn initial_state(&self, rng: &mut Rng) -> Obs {
        Obs::Discrete(rng.random_range(1..7))
    }
    fn transition(&self, state: &Obs, action: usize, _rng: &mut Rng) -> Result<Outcome, EnvError> {
        let s = self.state_index(state)?;
        self.check_action(action)?;
        if s == 0 || s == 7 {
            return Ok(Outcome { next: state.clone(), reward: 0.0, terminated: true });
        }
        let e = Self::outcome(s, action);
        Ok(Outcome { next: Obs::Discrete(e.next), reward: e.reward, terminated: e.terminated })
    }
    fn max_episode_steps(&self) -> usize {
        50
    }
    fn gamma(&self) -> f64 {
        0.9
    }
    fn table(&self) -> Option<TransitionTable> {
        Some(TransitionTable::from_fn(8, 2, |s, a| {
            if s == 0 || s == 7 {
                vec![TableEntry { prob: 1.0, next: s, reward: 0.0, terminated: true }]
            } else {
                vec![Self::outcome(s, a)]
            }
        }))
    }
}

/// `V*` of the chain by value iteration.
pub fn chain_values() -> [f64; 8] {
    let mut v = [0.0; 8];
    for _ in 0..200 {
        for s in 1..7 {
            v[s] = (0..2)
                .map(|a| {
                    let e = Chain::outcome(s, a);
                    e.reward + if e.terminated { 0.0 } else { 0.9 * v[e.next] }
                })
                .fold(f64::MIN, f64::max);
        }
    }
    v
}

/// `(path, modification time)` of every cached result under `dir` (run summaries and
/// checkpoints, experiment caches), sorted: equal before and after a resumed run proves
/// that nothing finished was redone.
pub fn cache_mtimes(dir: &std::path::Path) -> Vec<(std::path::PathBuf, std::time::SystemTime)> {
    let mut out = vec![];
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                stack.push(p);
            } else if name.ends_with(".json") || name.ends_with(".safetensors") {
                out.push((p.clone(), std::fs::metadata(&p).unwrap().modified().unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// `(run id, modification time)` of the finished runs of a sweep in `out` (those with a
/// summary), sorted by id.
pub fn finished_runs(out: &std::path::Path) -> Vec<(String, std::time::SystemTime)> {
    let mut v: Vec<_> = std::fs::read_dir(out.join("runs"))
        .map(|d| {
            d.filter_map(|e| {
                let p = e.unwrap().path();
                let t = std::fs::metadata(p.join("summary.json")).ok()?.modified().ok()?;
                Some((p.file_name().unwrap().to_string_lossy().into_owned(), t))
            })
            .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Runs one episode of `env` from its information state `info` under `act`, and returns the
/// discounted return: one factor `γ` per revealed transition, as the evaluation discounts.
pub fn discounted_episode<E: delayrl::env::Env>(
    env: &mut delayrl::env::Delayed<E>,
    mut info: delayrl::env::AugmentedState,
    gamma: f64,
    act: &mut dyn FnMut(&delayrl::env::AugmentedState) -> usize,
) -> f64 {
    let (mut ret, mut discount) = (0.0, 1.0);
    loop {
        let s = env.step(act(&info)).unwrap();
        for tr in &s.transitions {
            ret += discount * tr.reward;
            discount *= gamma;
        }
        if s.terminated || s.truncated {
            return ret;
        }
        info = s.state;
    }
}

/// candle's gradient of `Σ out ⊙ dout` with respect to every variable of `net`, i.e.
/// `∂L/∂θ` for an upstream gradient `dout`, flattened in `Trainable::vars` order (which is
/// the fused trainers' `theta` order): the reference the fused backward passes are
/// checked against.
pub fn candle_grads<N: delayrl::nn::Trainable>(net: &N, x: &[f32], rows: usize, dout: &[f32]) -> Vec<f32> {
    use candle_core::{Device, Tensor};
    let g = Tensor::from_slice(dout, (rows, net.output_dim()), &Device::Cpu).unwrap();
    let loss = (net.forward_rows(x, rows).unwrap() * g).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    net.vars()
        .iter()
        .flat_map(|v| grads.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .collect()
}

//! Benchmarks: each returns its figure next to a baseline measured in the same process; the
//! command line prints them.

use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::RngExt;

use crate::env::{DelayConfig, Delayed, Env, EnvError};
use crate::envs;
use crate::error::Result;
use crate::model::{GaussianConfig, GaussianModel};
use crate::nn::{Mlp, Network, Workspace};
use crate::q::{Batch, Ddqn, DdqnConfig, Replay};
use crate::rng::{Stream, seeded};

#[cfg(feature = "atari")]
pub mod atari;

/// The middle of `rates` (the upper middle of an even count): a round's figure that one
/// noisy round cannot move.
fn median(mut rates: Vec<f64>) -> f64 {
    rates.sort_by(f64::total_cmp);
    rates.get(rates.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Calls `step` on every action and returns the rate.
fn steps_per_sec(
    actions: &[usize],
    mut step: impl FnMut(usize) -> std::result::Result<(), EnvError>,
) -> std::result::Result<f64, EnvError> {
    let t = Instant::now();
    for &a in actions {
        step(a)?;
    }
    Ok(actions.len() as f64 / t.elapsed().as_secs_f64())
}

/// Steps/s of one task through each layer of the environment stack, on the calling thread.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct EnvRates {
    /// The task's pure transition on its own (no episode bookkeeping).
    pub task: f64,
    /// [`crate::env::TaskEnv`]: the transition plus state and seeding.
    pub task_env: f64,
    /// [`crate::env::TimeLimit`] over it: what `envs::make` returns, and what
    /// `gymnasium.make` gives (the figure to compare with Gymnasium).
    pub time_limit: f64,
    /// [`Delayed`] over that, at the requested delay, through [`Delayed::step_into`] (the
    /// step copied into the caller's buffer).
    pub delayed: f64,
    /// The same through [`Delayed::step_view`] (the step borrowed from the wrapper).
    pub delayed_view: f64,
}

/// Raw throughput of task `name` over `steps` random actions, resetting at episode ends,
/// through every layer ([`EnvRates`]), each on an allocation-free path (`step_into`; the
/// delayed layer also `step_view`).
///
/// The layers take turns for `rounds` rounds, each round stepping every layer through the
/// same actions from the same seed, and each figure is the layer's median round: one pass
/// of a few tens of milliseconds per layer swung by up to 1.5x on the shared VM, and a
/// layer measured only before or only after another took whatever the machine did then.
pub fn bench_env(name: &str, steps: usize, delay: usize, rounds: usize) -> std::result::Result<EnvRates, EnvError> {
    use crate::env::{DelayedStep, Obs, Step, TaskEnv};
    let mut rng = seeded(0, Stream::Policy);
    let task = envs::make_task(name, None)?;
    let n = task.num_actions();
    let actions: Vec<usize> = (0..steps).map(|_| rng.random_range(0..n)).collect();

    let bare_task = |actions: &[usize]| {
        let mut env_rng = seeded(0, Stream::Env);
        let start = task.initial_state(&mut env_rng);
        let (mut state, mut next) = (start.clone(), Obs::Discrete(0));
        steps_per_sec(actions, |a| {
            let (_, terminated) = task.transition_into(&state, a, &mut env_rng, &mut next)?;
            if terminated {
                state.clone_from(&start);
            } else {
                std::mem::swap(&mut state, &mut next);
            }
            Ok(())
        })
    };
    let mut out = Step::default();
    let mut layer = |env: &mut dyn Env, actions: &[usize]| {
        env.reset(Some(0));
        steps_per_sec(actions, |a| {
            env.step_into(a, &mut out)?;
            if out.terminated || out.truncated {
                env.reset(None);
            }
            Ok(())
        })
    };
    let mut task_env = TaskEnv::new(task.clone());
    let mut time_limit = envs::make(name, None)?;
    let mut env = Delayed::new(envs::make(name, None)?, DelayConfig::constant(delay))?;
    let mut delayed_out = DelayedStep::default();

    let mut rates: [Vec<f64>; 5] = Default::default();
    for _ in 0..rounds.max(1) {
        rates[0].push(bare_task(&actions)?);
        rates[1].push(layer(&mut task_env, &actions)?);
        rates[2].push(layer(&mut time_limit, &actions)?);
        env.reset(Some(0));
        rates[3].push(steps_per_sec(&actions, |a| {
            env.step_into(a, &mut delayed_out)?;
            if delayed_out.terminated || delayed_out.truncated {
                env.reset(None);
            }
            Ok(())
        })?);
        env.reset(Some(0));
        rates[4].push(steps_per_sec(&actions, |a| {
            let view = env.step_view(a)?;
            if view.terminated() || view.truncated() {
                env.reset(None);
            }
            Ok(())
        })?);
    }
    let [task, task_env, time_limit, delayed, delayed_view] = rates.map(median);
    Ok(EnvRates { task, task_env, time_limit, delayed, delayed_view })
}

/// A replay buffer of `n` random-action CartPole (r = 0.1) transitions.
fn cartpole_replay(n: usize) -> Result<(std::sync::Arc<dyn crate::env::Task>, Replay)> {
    let task = envs::make_task("cartpole", Some(0.1))?;
    let mut rng = seeded(0, Stream::Policy);
    let mut replay = Replay::new(4, n);
    let mut env = crate::env::wrap(task.clone());
    let mut obs = env.reset(Some(0));
    let (mut x, mut y) = (vec![0.0; 4], vec![0.0; 4]);
    for _ in 0..n {
        let a = rng.random_range(0..2);
        let s = env.step(a)?;
        obs.write_features(&mut x);
        s.obs.write_features(&mut y);
        replay.push(&x, a, s.reward, &y, s.terminated);
        obs = if s.terminated || s.truncated { env.reset(None) } else { s.obs };
    }
    Ok((task, replay))
}

/// Costs of the learning core, in microseconds.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct LearnCosts {
    /// One Double DQN update, batch 64, CartPole-sized 2×64 network.
    pub ddqn_update_us: f64,
    /// One Gaussian-model update, batch 64.
    pub gaussian_update_us: f64,
    /// Our batched forward of 50 rows through a 2×64 MLP.
    pub forward50_us: f64,
    /// The same forward through candle's tensors (the baseline).
    pub forward50_candle_us: f64,
}

fn time_us(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let t = Instant::now();
    for _ in 0..iters {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() * 1e6 / iters as f64)
}

/// Measures the learning core on CartPole-shaped data.
pub fn bench_learning(iters: usize) -> Result<LearnCosts> {
    let (dim, na) = (4, 2);
    let (task, replay) = cartpole_replay(10_000)?;
    let mut rng = seeded(0, Stream::Replay);
    let mut batch = Batch::default();
    let mut ddqn = Ddqn::new(dim, na, 0.99, DdqnConfig::default(), &mut seeded(0, Stream::Init))?;
    let ddqn_update_us = time_us(iters, || {
        replay.sample_into(64, &mut rng, &mut batch);
        ddqn.update(&batch).map(|_| ())
    })?;
    let mut model =
        GaussianModel::new(&task.observation_space(), na, GaussianConfig::default(), &mut seeded(0, Stream::Init))?;
    let gaussian_update_us = time_us(iters, || {
        replay.sample_into(64, &mut rng, &mut batch);
        model.update(&batch).map(|_| ())
    })?;
    let net = Mlp::new(dim, &[64, 64], na, &mut seeded(0, Stream::Init))?;
    let input: Vec<f32> = (0..50 * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (mut out, mut ws) = (vec![], Workspace::default());
    let forward50_us = time_us(iters * 10, || {
        net.predict(&input, 50, &mut out, &mut ws);
        Ok(())
    })?;
    let forward50_candle_us = time_us(iters * 10, || {
        let t = Tensor::from_slice(&input, (50, dim), &Device::Cpu)?;
        out = net.forward_t(&t)?.flatten_all()?.to_vec1()?;
        Ok(())
    })?;
    Ok(LearnCosts { ddqn_update_us, gaussian_update_us, forward50_us, forward50_candle_us })
}

/// SMBS decisions per second on CartPole-shaped networks (a Gaussian model 6→64→64→9 and
/// a Q-network 4→64→64→2, random weights), `M` paths, for each delay in `delays`. Each
/// figure is the median of 5 timed blocks of `decisions` decisions.
pub fn bench_smbs(m: usize, alpha: f64, delays: &[usize], decisions: usize) -> Result<Vec<(usize, f64)>> {
    use crate::env::{AugmentedState, Obs};
    use crate::policy::{MlpQ, Smbs, SmbsConfig};
    for &d in delays {
        crate::limits::at_most("--delays", d, crate::limits::MAX_DELAY)?;
    }
    // A model fitted briefly to random CartPole play, so that (as in a real run) paths
    // rarely terminate and every decision rolls all d steps.
    let (task, replay) = cartpole_replay(10_000)?;
    let mut model =
        GaussianModel::new(&task.observation_space(), 2, GaussianConfig::default(), &mut seeded(1, Stream::Init))?;
    let (mut batch, mut fit_rng) = (Batch::default(), seeded(1, Stream::Replay));
    for _ in 0..300 {
        replay.sample_into(64, &mut fit_rng, &mut batch);
        model.update(&batch)?;
    }
    let net = Mlp::new(4, &[64, 64], 2, &mut seeded(2, Stream::Init))?;
    let q = MlpQ { net: &net };
    let mut smbs = Smbs::new(SmbsConfig { m, alpha })?;
    let mut rng = seeded(3, Stream::Planning);
    let mut out = vec![];
    for &d in delays {
        let infos: Vec<AugmentedState> = (0..256)
            .map(|_| {
                let state = Obs::Vector((0..4).map(|_| rng.random_range(-0.1..0.1)).collect());
                AugmentedState::new(state, (0..d).map(|_| rng.random_range(0..2)).collect())
            })
            .collect();
        let mut rates = vec![];
        for _ in 0..5 {
            let t = Instant::now();
            for i in 0..decisions {
                smbs.act(&infos[i % 256], &model, &q, &mut rng)?;
            }
            rates.push(decisions as f64 / t.elapsed().as_secs_f64());
        }
        out.push((d, median(rates)));
    }
    Ok(out)
}

/// Floating-point operations of one SMBS decision: `M` paths through the model for each
/// of the `d` pending actions, then the Q-network once on every path's end state; a
/// layer of `i` inputs and `o` outputs costs `2·i·o` per row (biases and decoding not
/// counted). The count of the dense products: the kernels skip zero inputs and the
/// first step that all paths share, so a rate from it is an effective one.
pub fn smbs_flops(model_dims: &[usize], q_dims: &[usize], m: usize, d: usize) -> f64 {
    let macs = |dims: &[usize]| dims.windows(2).map(|w| w[0] * w[1]).sum::<usize>() as f64;
    2.0 * m as f64 * (d as f64 * macs(model_dims) + macs(q_dims))
}

/// The machine's f32 rate through the `gemm` crate on one thread (the Nature CNN's kernel),
/// in GFLOP/s: the best of ten 512×512×512 products.
pub fn gemm_peak_gflops() -> f64 {
    use crate::nn::gemm::{View, matmul};
    best_product_rate(512, 10, |a, n, y| matmul(View::new(a, n, n), View::new(a, n, n), y, false))
}

/// The machine's f32 rate through our matrix kernel on one core, in GFLOP/s: the best of
/// twenty 256×256×256 products, which fit in cache, so the figure is the kernel's peak here.
pub fn peak_gflops() -> f64 {
    best_product_rate(256, 20, |a, n, y| crate::nn::kernel::matmul(a, n, n, a, n, n, y))
}

/// GFLOP/s of the fastest of `reps` products `y = a · a` of `n × n` matrices by `product`.
/// The data has no zeros (our kernel skips them, and a peak is of the full product), and
/// the best run is kept because a shared machine's noise only ever slows a run down.
fn best_product_rate(n: usize, reps: usize, product: impl Fn(&[f32], usize, &mut [f32])) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7 + 1) as f32 * 0.1).collect();
    let mut y = vec![0.0f32; n * n];
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        product(&a, n, &mut y);
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(&y);
    2.0 * (n * n * n) as f64 / best / 1e9
}

//! Atari throughput: the emulator raw and through our environment, SMBS decisions, and one
//! CNN update. Each figure sits beside its baseline measured in the same process: the
//! wrapper against the bare emulator, 2 workers against 1.

use std::sync::Arc;
use std::time::Instant;

use crate::atari::preprocess::FRAME_LEN;
use crate::atari::{AtariConfig, AtariGame, EmulatorModel, ale::Emulator};
use crate::env::{AugmentedState, DelayConfig, Delayed, DelayedVectorEnv, Obs, Task};
use crate::error::Result;
use crate::nn::NatureCnn;
use crate::nn::cnn::PIXELS;
use crate::par::Workers;
use crate::policy::{CnnQ, Smbs, SmbsConfig};
use crate::q::{Backend, Batch, Ddqn, DdqnConfig, FrameReplay, FrameSample};
use crate::rng::{RngExt, Stream, seeded};

/// Emulator frames per second: `(bare ALE, through AtariGame + TimeLimit + Delayed(5))`,
/// random actions, on the calling thread.
pub fn bench_frames(game: &str, frames: usize) -> Result<(f64, f64)> {
    let task = AtariGame::new(game, AtariConfig::default())?;
    let ids = task.ale_actions().to_vec();
    let mut rng = seeded(0, Stream::Policy);
    let mut emu = Emulator::load(task.rom())?;
    let t = Instant::now();
    for _ in 0..frames {
        emu.act(ids[rng.random_range(0..ids.len())]);
        if emu.game_over() {
            emu.reset();
        }
    }
    let raw = frames as f64 / t.elapsed().as_secs_f64();
    let (_, env) = crate::atari::make(game, AtariConfig::default())?;
    let mut env = Delayed::new(env, DelayConfig::constant(5))?;
    env.reset(Some(0));
    let steps = frames / task.config().frameskip;
    let t = Instant::now();
    for _ in 0..steps {
        let s = env.step(rng.random_range(0..ids.len()))?;
        if s.terminated || s.truncated {
            env.reset(None);
        }
    }
    let wrapped = (steps * task.config().frameskip) as f64 / t.elapsed().as_secs_f64();
    Ok((raw, wrapped))
}

/// Agent steps per second of a vector of `n` delayed games (d = 5), random actions: on one
/// thread, then on two (the vector's results are the same either way).
pub fn bench_vector(game: &str, n: usize, rounds: usize) -> Result<(f64, f64)> {
    let mut rates = [0.0; 2];
    for (threads, rate) in [1, 2].into_iter().zip(&mut rates) {
        let envs = (0..n)
            .map(|_| Ok(Delayed::new(crate::atari::make(game, AtariConfig::default())?.1, DelayConfig::constant(5))?))
            .collect::<Result<Vec<_>>>()?;
        let mut v = DelayedVectorEnv::new(envs, threads)?;
        v.reset(Some(0));
        let mut rng = seeded(0, Stream::Policy);
        let t = Instant::now();
        for _ in 0..rounds {
            let actions: Vec<usize> = (0..n).map(|_| rng.random_range(0..v.num_actions())).collect();
            v.step(&actions)?;
        }
        *rate = (rounds * n) as f64 / t.elapsed().as_secs_f64();
    }
    Ok((rates[0], rates[1]))
}

/// SMBS decisions per second with `m` paths at delay `d` on `workers` threads, over
/// `decisions` decisions from states along one random trajectory (an untrained CNN: the
/// cost does not depend on the weights).
pub fn bench_smbs(game: &str, m: usize, d: usize, workers: usize, decisions: usize) -> Result<f64> {
    let task = Arc::new(AtariGame::new(game, AtariConfig::default())?);
    let model = EmulatorModel::new(task.clone(), workers);
    model.warm(m)?;
    let net = NatureCnn::new(task.num_actions(), 0, &mut seeded(0, Stream::Init))?;
    let q = CnnQ { net: &net };
    let mut smbs = Smbs::new(SmbsConfig { m, alpha: 0.0 })?;
    let mut rng = seeded(1, Stream::Planning);
    let mut env_rng = seeded(1, Stream::Env);
    let mut state = task.initial_state(&mut env_rng);
    let pending: Vec<usize> = (0..d).map(|k| k % task.num_actions()).collect();
    let t = Instant::now();
    for _ in 0..decisions {
        let info = AugmentedState::new(state.clone(), pending.clone());
        let a = smbs.act(&info, &model, &q, &mut rng)?;
        let out = task.transition(&state, a, &mut env_rng)?;
        state = if out.terminated { task.initial_state(&mut env_rng) } else { out.next };
    }
    Ok(decisions as f64 / t.elapsed().as_secs_f64())
}

/// Microseconds per DDQN update (batch 32) on the fused trainer and, with `reference`, in
/// the same process on candle's graph (the reference backend), and per Q evaluation of
/// `m` states.
pub fn bench_cnn(game: &str, updates: usize, m: usize, reference: bool) -> Result<CnnBench> {
    let task = AtariGame::new(game, AtariConfig::default())?;
    let n = task.num_actions();
    let mut rng = seeded(0, Stream::Policy);
    let mut replay = FrameReplay::new(256, 0);
    let mut state = task.initial_state(&mut rng);
    for _ in 0..256 {
        let a = rng.random_range(0..n);
        let out = task.transition(&state, a, &mut rng)?;
        let (Obs::Image(s), Obs::Image(next)) = (&state, &out.next) else { unreachable!("Atari states are images") };
        let frame = &next.pixels[next.pixels.len() - FRAME_LEN..];
        replay.push(&FrameSample {
            pixels: &s.pixels,
            pending: &[],
            action: a,
            reward: out.reward.signum(),
            next_frame: frame,
            next_pending: &[],
            terminated: out.terminated,
        });
        state = if out.terminated { task.initial_state(&mut rng) } else { out.next };
    }
    let mut batch = Batch::default();
    let mut time_updates = |backend, threads: usize| -> Result<(f64, Ddqn<NatureCnn>)> {
        let mut init = seeded(0, Stream::Init);
        let (mut online, mut target) = (NatureCnn::new(n, 0, &mut init)?, NatureCnn::new(n, 0, &mut init)?);
        let workers = Workers::new(threads);
        online.set_workers(workers.clone());
        target.set_workers(workers);
        let mut dqn = Ddqn::with_backend(online, target, task.gamma(), DdqnConfig::atari(), backend)?;
        let mut rng = seeded(1, Stream::Replay);
        // One update first, so that buffers have grown.
        replay.sample_into(32, n, &mut rng, &mut batch);
        dqn.update(&batch)?;
        let t = Instant::now();
        for _ in 0..updates {
            replay.sample_into(32, n, &mut rng, &mut batch);
            dqn.update(&batch)?;
        }
        Ok((t.elapsed().as_secs_f64() * 1e6 / updates as f64, dqn))
    };
    let (update_us, dqn) = time_updates(Backend::Fused, 1)?;
    let (update_us_2, dqn_2) = time_updates(Backend::Fused, 2)?;
    // Same seeds, same batches: the two-thread update must land on the same weights.
    if dqn.q().theta() != dqn_2.q().theta() {
        return Err(crate::error::Error::Mismatch(
            "bench-atari: the CNN's update on 2 threads gave other weights than on 1".into(),
        ));
    }
    let candle_update_us = if reference { Some(time_updates(Backend::Candle, 1)?.0) } else { None };
    let x: Vec<f32> = batch.obs[..].iter().copied().cycle().take(m * PIXELS).collect();
    let (mut out, mut ws) = (vec![], crate::nn::Workspace::default());
    crate::nn::Network::predict(dqn.q(), &x, m, &mut out, &mut ws);
    let t = Instant::now();
    let reps = 20;
    for _ in 0..reps {
        crate::nn::Network::predict(dqn.q(), &x, m, &mut out, &mut ws);
    }
    let q_us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
    let gflops = cnn_update_flops(32, n) / update_us / 1e3;
    Ok(CnnBench { update_us, update_us_2, candle_update_us, q_us, gflops, peak_gflops: super::gemm_peak_gflops() })
}

/// The arithmetic of one DDQN update of the Nature CNN on `batch` rows: three forward
/// passes (the online and target networks at the next states, the online network with its
/// tape), the weight gradients (a forward's worth) and the input gradients of every layer
/// but conv1, each product `2·rows·in·out`.
pub fn cnn_update_flops(batch: usize, actions: usize) -> f64 {
    // (rows per image, inputs, outputs) of conv1..3, fc1, fc2.
    let layers = [(400, 256, 32), (81, 512, 64), (49, 576, 64), (1, 3136, 512), (1, 512, actions)];
    let product = |&(r, i, o): &(usize, usize, usize)| 2.0 * (batch * r * i * o) as f64;
    let forward: f64 = layers.iter().map(product).sum();
    let input_grads: f64 = layers[1..].iter().map(product).sum();
    4.0 * forward + input_grads
}

/// What [`bench_cnn`] measured, in microseconds.
#[derive(Clone, Copy, Debug)]
pub struct CnnBench {
    /// One DDQN update (batch 32) on the fused trainer, one thread.
    pub update_us: f64,
    /// The same update with the products split over two threads
    /// ([`NatureCnn::set_workers`]).
    pub update_us_2: f64,
    /// The same update through candle's graph and `AdamW`, when asked for.
    pub candle_update_us: Option<f64>,
    /// Q of `m` states.
    pub q_us: f64,
    /// The fused update's rate, GFLOP/s ([`cnn_update_flops`]).
    pub gflops: f64,
    /// `gemm`'s peak on this machine, one thread ([`super::gemm_peak_gflops`]).
    pub peak_gflops: f64,
}

/// What `delayrl bench-atari` measured.
#[derive(Clone, Debug)]
pub struct AtariBench {
    /// Emulator frames per second, bare ALE.
    pub raw_frames_per_sec: f64,
    /// Emulator frames per second through AtariGame + TimeLimit + Delayed(5).
    pub wrapped_frames_per_sec: f64,
    /// Agent steps/s of a vector of 2 delayed games on 1 thread and on 2 (`None` with
    /// `frames_only`).
    pub vector: Option<(f64, f64)>,
    /// `(d, decisions/s with 1 worker, with 2 workers)` (empty with `frames_only`).
    pub smbs: Vec<(usize, f64, f64)>,
    /// The CNN's update and Q evaluation.
    pub cnn: Option<CnnBench>,
}

/// Runs every Atari benchmark (`delayrl bench-atari`); SMBS and the CNN are skipped with
/// `frames_only`.
pub fn bench_all(game: &str, frames: usize, m: usize, decisions: usize, frames_only: bool) -> Result<AtariBench> {
    let (raw, wrapped) = bench_frames(game, frames)?;
    let mut out =
        AtariBench { raw_frames_per_sec: raw, wrapped_frames_per_sec: wrapped, vector: None, smbs: vec![], cnn: None };
    if frames_only {
        return Ok(out);
    }
    out.vector = Some(bench_vector(game, 2, frames / 8)?);
    for d in [5, 25] {
        out.smbs.push((d, bench_smbs(game, m, d, 1, decisions)?, bench_smbs(game, m, d, 2, decisions)?));
    }
    out.cnn = Some(bench_cnn(game, 20, m, true)?);
    Ok(out)
}

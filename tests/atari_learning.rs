//! The Atari learner (feature `atari`): the Nature CNN against a reference convolution,
//! checkpoints, the `u8` replay, DDQN updates, determinism, and the emulator model.
#![cfg(feature = "atari")]

use std::sync::Arc;

use candle_core::{Device, Tensor};
use delayrl::atari::preprocess::FRAME_LEN;
use delayrl::atari::{AtariConfig, AtariGame, EmulatorModel};
use delayrl::env::{AugmentedState, Obs, Task};
use delayrl::model::{Model, Paths};
use delayrl::nn::cnn::PIXELS;
use delayrl::nn::{NatureCnn, Network, Trainable, Workspace};
use delayrl::policy::{CnnQ, Smbs, SmbsConfig, delayed_q_action};
use delayrl::q::{Batch, Ddqn, DdqnConfig, FrameReplay, FrameSample};
use delayrl::rng::{RngExt, Stream, seeded};
use delayrl::train::atari::{AtariTrainConfig, train};

fn random_input(rows: usize, extra: usize, seed: u64) -> Vec<f32> {
    let mut r = seeded(seed, Stream::Policy);
    (0..rows * (PIXELS + extra)).map(|_| r.random::<f32>()).collect()
}

/// The Nature CNN written with candle's own conv2d, NCHW, flattened as NHWC before fc1.
fn reference(net: &NatureCnn, x: &[f32], rows: usize) -> Vec<f32> {
    let vars = net.vars();
    let mut h = Tensor::from_slice(&x[..rows * PIXELS], (rows, 4, 84, 84), &Device::Cpu).unwrap();
    for (k, stride) in [(0, 4), (1, 2), (2, 1)] {
        let (w, b) = (vars[2 * k].as_tensor(), vars[2 * k + 1].as_tensor());
        h = h
            .conv2d(w, 0, stride, 1, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, (), 1, 1)).unwrap())
            .unwrap()
            .relu()
            .unwrap();
    }
    let h = h.permute((0, 2, 3, 1)).unwrap().contiguous().unwrap().flatten_from(1).unwrap();
    let h = h
        .matmul(&vars[6].as_tensor().t().unwrap())
        .unwrap()
        .broadcast_add(vars[7].as_tensor())
        .unwrap()
        .relu()
        .unwrap();
    let q = h.matmul(&vars[8].as_tensor().t().unwrap()).unwrap().broadcast_add(vars[9].as_tensor()).unwrap();
    q.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn im2col_cnn_matches_candles_convolution() {
    let net = NatureCnn::new(6, 0, &mut seeded(1, Stream::Init)).unwrap();
    assert_eq!(net.input_dim(), 4 * 84 * 84);
    let x = random_input(3, 0, 2);
    let (mut out, mut ws) = (vec![], Workspace::default());
    net.predict(&x, 3, &mut out, &mut ws);
    let want = reference(&net, &x, 3);
    assert_eq!(out.len(), 18);
    for (a, b) in out.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

#[test]
fn amdp_features_enter_after_the_convolutions() {
    let (n, d) = (4, 5);
    let net = NatureCnn::new(n, d * n, &mut seeded(1, Stream::Init)).unwrap();
    assert_eq!(net.input_dim(), PIXELS + d * n);
    let mut x = random_input(1, d * n, 3);
    let (mut a, mut b, mut ws) = (vec![], vec![], Workspace::default());
    net.predict(&x, 1, &mut a, &mut ws);
    x[PIXELS + 2] = 7.0;
    net.predict(&x, 1, &mut b, &mut ws);
    assert_ne!(a, b, "the pending-action features must reach the output");
    // SMBS's image paths carry no pending actions, so an AMDP network refuses them.
    let paths = delayrl::model::PathStates::Images(vec![]);
    assert!(
        delayrl::policy::QFunction::q_batch(&CnnQ { net: &net }, &paths, &mut vec![], &mut Default::default()).is_err()
    );
}

#[test]
fn checkpoints_round_trip_and_refuse_the_wrong_shape() {
    let dir = std::env::temp_dir().join(format!("delayrl-cnn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q.safetensors");
    let net = NatureCnn::new(5, 0, &mut seeded(4, Stream::Init)).unwrap();
    net.save(&path).unwrap();
    let mut other = NatureCnn::new(5, 0, &mut seeded(9, Stream::Init)).unwrap();
    other.load(&path).unwrap();
    let x = random_input(2, 0, 5);
    let (mut a, mut b, mut ws) = (vec![], vec![], Workspace::default());
    net.predict(&x, 2, &mut a, &mut ws);
    other.predict(&x, 2, &mut b, &mut ws);
    assert_eq!(a, b);
    let mut amdp = NatureCnn::new(5, 10, &mut seeded(4, Stream::Init)).unwrap();
    let err = amdp.load(&path).unwrap_err().to_string();
    assert!(err.contains("fc1.weight"), "{err}");
    std::fs::write(&path, b"not a checkpoint").unwrap();
    assert!(other.load(&path).unwrap_err().to_string().contains("unreadable"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `steps` real transitions of `game` as replay samples: (stack, action, reward, next stack).
fn transitions(game: &AtariGame, steps: usize) -> Vec<(Vec<u8>, usize, f64, Vec<u8>, bool)> {
    let mut rng = seeded(0, Stream::Env);
    let mut s = game.initial_state(&mut rng);
    let mut out = vec![];
    for k in 0..steps {
        let a = k % game.num_actions();
        let o = game.transition(&s, a, &mut rng).unwrap();
        let (Obs::Image(x), Obs::Image(y)) = (&s, &o.next) else { unreachable!() };
        out.push((x.pixels.clone(), a, o.reward, y.pixels.clone(), o.terminated));
        s = if o.terminated { game.initial_state(&mut rng) } else { o.next };
    }
    out
}

#[test]
fn replay_rebuilds_the_next_stack_from_one_frame() {
    let game = AtariGame::new("ms-pacman", AtariConfig::default()).unwrap();
    let n = game.num_actions();
    let data = transitions(&game, 40);
    let mut replay = FrameReplay::new(1, 2);
    let (s, a, r, next, t) = &data[39];
    replay.push(&FrameSample {
        pixels: s,
        pending: &[1, 3],
        action: *a,
        reward: *r,
        next_frame: &next[PIXELS - FRAME_LEN..],
        next_pending: &[3, *a],
        terminated: *t,
    });
    let mut batch = Batch::default();
    replay.sample_into(2, n, &mut seeded(0, Stream::Replay), &mut batch);
    let width = PIXELS + 2 * n;
    let scaled = |p: &[u8]| -> Vec<f32> { p.iter().map(|&v| v as f32 * (1.0 / 255.0)).collect() };
    assert!(batch.next[..PIXELS] == scaled(next)[..], "the rebuilt next stack differs");
    assert!(batch.obs[..PIXELS] == scaled(s)[..], "the stored stack differs");
    let mut one_hot = vec![0.0; 2 * n];
    one_hot[1] = 1.0;
    one_hot[n + 3] = 1.0;
    assert_eq!(&batch.obs[PIXELS..width], &one_hot[..]);
    assert_eq!(batch.actions[0] as usize, *a);
    // The batch's buffers are reused: a second draw, from another replay with other pending
    // actions, keeps none of the first draw's one-hot entries.
    let mut other = FrameReplay::new(1, 2);
    let (s2, a2, r2, next2, t2) = &data[20];
    assert!(s2 != s, "the second draw needs other pixels to show that none are stale");
    other.push(&FrameSample { pending: &[0, 2], next_pending: &[2, 0], ..replay_sample(s2, *a2, *r2, next2, *t2) });
    other.sample_into(2, n, &mut seeded(1, Stream::Replay), &mut batch);
    let mut one_hot = vec![0.0; 2 * n];
    (one_hot[0], one_hot[n + 2]) = (1.0, 1.0);
    assert_eq!(&batch.obs[PIXELS..width], &one_hot[..], "a stale one-hot entry survived in obs");
    let mut next_hot = vec![0.0; 2 * n];
    (next_hot[2], next_hot[n]) = (1.0, 1.0);
    assert_eq!(&batch.next[width + PIXELS..2 * width], &next_hot[..], "a stale one-hot entry survived in next");
    assert!(batch.obs[..PIXELS] == scaled(s2)[..], "the reused buffer's pixels differ");
    assert!(batch.next[..PIXELS] == scaled(next2)[..], "the reused buffer's next pixels differ");
}

/// A replay sample of one transition with no pending actions.
fn replay_sample<'a>(s: &'a [u8], action: usize, reward: f64, next: &'a [u8], terminated: bool) -> FrameSample<'a> {
    FrameSample {
        pixels: s,
        pending: &[],
        action,
        reward,
        next_frame: &next[PIXELS - FRAME_LEN..],
        next_pending: &[],
        terminated,
    }
}

#[test]
fn ddqn_updates_fit_a_fixed_batch() {
    let game = AtariGame::new("ms-pacman", AtariConfig::default()).unwrap();
    let n = game.num_actions();
    let mut replay = FrameReplay::new(64, 0);
    for (s, a, _, next, t) in transitions(&game, 64) {
        // A reward the network can learn from the action alone.
        let r = if a == 0 { 1.0 } else { 0.0 };
        replay.push(&FrameSample {
            pixels: &s,
            pending: &[],
            action: a,
            reward: r,
            next_frame: &next[PIXELS - FRAME_LEN..],
            next_pending: &[],
            terminated: t,
        });
    }
    let cfg = DdqnConfig { learning_rate: 1e-3, gamma: Some(0.0), ..DdqnConfig::atari() };
    let mut init = seeded(0, Stream::Init);
    let (online, target) = (NatureCnn::new(n, 0, &mut init).unwrap(), NatureCnn::new(n, 0, &mut init).unwrap());
    let mut dqn = Ddqn::from_networks(online, target, 0.99, cfg).unwrap();
    let mut batch = Batch::default();
    replay.sample_into(32, n, &mut seeded(0, Stream::Replay), &mut batch);
    let first = dqn.update(&batch).unwrap();
    let mut last = first;
    for _ in 0..15 {
        last = dqn.update(&batch).unwrap();
    }
    assert!(last < 0.5 * first, "loss {first} -> {last}");
}

#[test]
fn training_is_deterministic_for_a_seed_on_one_thread_or_two() {
    let game = Arc::new(AtariGame::new("freeway", AtariConfig::default()).unwrap());
    let mut cfg =
        AtariTrainConfig { steps: 48, delay: 3, amdp: true, eval_every: 0, seed: 3, ..AtariTrainConfig::default() };
    cfg.ddqn.learning_starts = 24;
    let run = |threads: usize| {
        let workers = delayrl::par::Workers::new(threads);
        let (net, summary) = train(&game, &cfg, None, &indicatif::ProgressBar::hidden(), &workers).unwrap();
        let x = random_input(1, 3 * game.num_actions(), 1);
        let (mut q, mut ws) = (vec![], Workspace::default());
        net.predict(&x, 1, &mut q, &mut ws);
        (q, summary.updates)
    };
    let (a, updates) = run(1);
    // Updates at steps 24, 28, …, 44: from learning_starts on, every train_freq steps.
    assert_eq!(updates, 6);
    assert_eq!(a, run(1).0);
    // The products and patch copies split over two threads give the same bits.
    let b = run(2).0;
    assert!(a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits()), "{a:?} on one thread, {b:?} on two");
    // q* is trained without delay; asking otherwise is an error, not a silent change.
    let bad = AtariTrainConfig { amdp: false, delay: 5, ..cfg.clone() };
    assert!(train(&game, &bad, None, &indicatif::ProgressBar::hidden(), &delayrl::par::Workers::new(1)).is_err());
}

#[test]
fn emulator_model_paths_do_not_depend_on_the_worker_count() {
    let game = Arc::new(AtariGame::new("time-pilot", AtariConfig::default()).unwrap());
    let mut rng = seeded(1, Stream::Env);
    let mut root = game.initial_state(&mut rng);
    for _ in 0..30 {
        root = game.transition(&root, 1, &mut rng).unwrap().next;
    }
    let roll = |workers: usize| {
        let model = EmulatorModel::new(game.clone(), workers);
        let mut paths = Paths::replicate(&root, 6);
        let mut r = seeded(7, Stream::Planning);
        for k in 0..8 {
            model.sample_batch(&mut paths, &[k % game.num_actions(); 6], &mut r).unwrap();
        }
        (0..6)
            .map(|i| match paths.state(i) {
                Obs::Image(f) => f.pixels.clone(),
                _ => unreachable!(),
            })
            .collect::<Vec<_>>()
    };
    let one = roll(1);
    assert_eq!(one, roll(2));
    assert!(one.iter().any(|p| p != &one[0]), "sticky paths should differ");
}

#[test]
fn without_sticky_actions_smbs_values_the_delayed_q_state() {
    // Deterministic dynamics: every SMBS path is Delayed-Q's most-likely rollout, so SMBS's
    // mean Q is Q at that state and both pick the same action (Theorem 1's setting).
    let cfg = AtariConfig { repeat_action_probability: 0.0, ..AtariConfig::default() };
    let game = Arc::new(AtariGame::new("qbert", cfg).unwrap());
    let model = EmulatorModel::new(game.clone(), 2);
    let net = NatureCnn::new(game.num_actions(), 0, &mut seeded(2, Stream::Init)).unwrap();
    let q = CnnQ { net: &net };
    let state = game.initial_state(&mut seeded(0, Stream::Env));
    let info = AugmentedState::new(state.clone(), vec![2, 3, 2, 4, 1]);
    let scores = Smbs::new(SmbsConfig { m: 5, alpha: 0.0 })
        .unwrap()
        .scores(&info, &model, &q, &mut seeded(0, Stream::Planning))
        .unwrap();
    assert!(scores.std.iter().all(|&s| s < 1e-6), "{:?}", scores.std);
    let mut s = state;
    for &a in &info.pending_actions {
        s = model.most_likely(&s, a).unwrap().next;
    }
    let (mut v, mut ws) = (vec![], Workspace::default());
    let Obs::Image(f) = &s else { unreachable!() };
    let x: Vec<f32> = f.pixels.iter().map(|&p| p as f32 / 255.0).collect();
    net.predict(&x, 1, &mut v, &mut ws);
    for (m, want) in scores.mean.iter().zip(&v) {
        assert!((m - *want as f64).abs() < 1e-5, "{m} vs {want}");
    }
    let dq = delayed_q_action(&info, &model, &q, &mut Default::default()).unwrap();
    assert_eq!(dq, delayrl::stats::argmax(&scores.score));
}

#[test]
fn without_sticky_actions_every_path_is_the_same_future() {
    // The emulators of a pool must be interchangeable: a path's future may not depend on
    // which emulator ran it (fresh ones, or the one that made the root). This caught a
    // divergence two steps after a restore into a freshly loaded emulator.
    let cfg = AtariConfig { repeat_action_probability: 0.0, ..AtariConfig::default() };
    let game = Arc::new(AtariGame::new("qbert", cfg).unwrap());
    let model = EmulatorModel::new(game.clone(), 2);
    let root = game.initial_state(&mut seeded(0, Stream::Env));
    for decision in 0..4 {
        let mut paths = Paths::replicate(&root, 6);
        let mut r = seeded(decision, Stream::Planning);
        for (k, &a) in [2, 3, 2, 4, 1, 5].iter().enumerate() {
            model.sample_batch(&mut paths, &[a; 6], &mut r).unwrap();
            let states: Vec<Obs> = (0..6).map(|i| paths.state(i)).collect();
            assert!(states.iter().all(|s| s == &states[0]), "decision {decision}, step {k}: paths differ");
        }
    }
}

//! The fused MLP trainer against candle, its reference: gradients from candle's autograd,
//! and whole Double DQN updates (Huber loss, clipping, Adam, Polyak) on both backends.

mod common;

use candle_core::{Device, Tensor};
use common::candle_grads;
use delayrl::nn::{Adam, Mlp, Network, Tape, Trainable, Workspace};
use delayrl::q::{Backend, Batch, Ddqn, DdqnConfig, Replay, TargetUpdate};
use delayrl::rng::{RngExt, Stream, seeded};

/// Every element of `a` is within `rel` of `b`'s, relative to the largest `|b|` of the
/// buffer (an elementwise relative bound is meaningless for entries that cancel to ~0).
fn assert_close(a: &[f32], b: &[f32], rel: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= rel * scale, "{what}[{i}]: fused {x} vs candle {y} (scale {scale})");
    }
}

#[test]
fn backward_matches_candle_autograd_on_random_networks() {
    let mut rng = seeded(7, Stream::Replay);
    for (case, (input, hidden, output, rows)) in [
        (4, vec![64, 64], 2, 64),
        (6, vec![64, 64], 9, 32),
        (5, vec![17, 9], 3, 7),
        (3, vec![1], 1, 1),
        (40, vec![33], 5, 13),
    ]
    .into_iter()
    .enumerate()
    {
        let net = Mlp::new(input, &hidden, output, &mut seeded(case as u64, Stream::Init)).unwrap();
        let x: Vec<f32> = (0..rows * input).map(|_| rng.random_range(-2.0..2.0)).collect();
        let dout: Vec<f32> = (0..rows * output).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut tape, mut grads) = (Tape::default(), vec![]);
        net.forward_tape(&x, rows, &mut tape);
        net.backward(&mut tape, &dout, &mut grads);
        let reference = candle_grads(&net, &x, rows, &dout);
        assert!(reference.iter().any(|&g| g != 0.0), "case {case}: a vacuous gradient");
        assert_close(&grads, &reference, 1e-5, &format!("case {case} gradient"));
    }
}

#[test]
fn forward_tape_output_is_predict_bit_for_bit() {
    let net = Mlp::new(4, &[64, 64], 2, &mut seeded(3, Stream::Init)).unwrap();
    let mut rng = seeded(3, Stream::Replay);
    let x: Vec<f32> = (0..50 * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (mut out, mut ws, mut tape) = (vec![], Workspace::default(), Tape::default());
    net.predict(&x, 50, &mut out, &mut ws);
    assert_eq!(net.forward_tape(&x, 50, &mut tape), out.as_slice());
}

#[test]
fn adam_matches_candle_adamw_without_decay() {
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};
    let mut net = Mlp::new(5, &[8], 3, &mut seeded(4, Stream::Init)).unwrap();
    let reference = Mlp::new(5, &[8], 3, &mut seeded(4, Stream::Init)).unwrap();
    let mut ours = Adam::new(1e-2, net.theta().len());
    let mut theirs =
        AdamW::new(reference.vars(), ParamsAdamW { lr: 1e-2, weight_decay: 0.0, ..Default::default() }).unwrap();
    let mut rng = seeded(4, Stream::Replay);
    let (mut tape, mut grads) = (Tape::default(), vec![]);
    for step in 0..25 {
        let x: Vec<f32> = (0..6 * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let dout: Vec<f32> = (0..6 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        // Both step along the same (candle) gradient, so only the optimisers are compared.
        let xt = Tensor::from_slice(&x, (6, 5), &Device::Cpu).unwrap();
        let g = Tensor::from_slice(&dout, (6, 3), &Device::Cpu).unwrap();
        let loss = (reference.forward_t(&xt).unwrap() * g).unwrap().sum_all().unwrap();
        net.forward_tape(&x, 6, &mut tape);
        net.backward(&mut tape, &dout, &mut grads);
        theirs.step(&loss.backward().unwrap()).unwrap();
        net.update_theta(|theta| ours.step(theta, &grads));
        let theirs_theta: Vec<f32> = reference
            .vars()
            .iter()
            .flat_map(|v| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect();
        assert_close(net.theta(), &theirs_theta, 1e-5, &format!("weights after step {step}"));
    }
}

fn replay(dim: usize, n_actions: usize, n: usize) -> Replay {
    let mut rng = seeded(5, Stream::Policy);
    let mut replay = Replay::new(dim, n);
    for _ in 0..n {
        let s: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s2: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        // Rewards big enough that some errors pass the Huber threshold and the gradient clip.
        let r = rng.random_range(-5.0..5.0);
        replay.push(&s, rng.random_range(0..n_actions), r, &s2, rng.random_bool(0.1));
    }
    replay
}

#[test]
fn ddqn_updates_on_both_backends_agree() {
    for target_update in [TargetUpdate::Polyak { tau: 0.05 }, TargetUpdate::Hard { every: 7 }] {
        for max_grad_norm in [Some(0.5), None] {
            let cfg = DdqnConfig { learning_rate: 1e-3, target_update, max_grad_norm, ..DdqnConfig::default() };
            let make = |backend| {
                let mut rng = seeded(6, Stream::Init);
                let online = Mlp::new(4, &[32, 32], 3, &mut rng).unwrap();
                let target = Mlp::new(4, &[32, 32], 3, &mut rng).unwrap();
                Ddqn::with_backend(online, target, 0.99, cfg.clone(), backend).unwrap()
            };
            let (mut fused, mut reference) = (make(Backend::Fused), make(Backend::Candle));
            assert_eq!((fused.backend(), reference.backend()), (Backend::Fused, Backend::Candle));
            let replay = replay(4, 3, 500);
            let (mut rng, mut batch) = (seeded(6, Stream::Replay), Batch::default());
            for step in 0..30 {
                replay.sample_into(64, &mut rng, &mut batch);
                let (a, b) = (fused.update(&batch).unwrap(), reference.update(&batch).unwrap());
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1e-3), "loss at step {step}: {a} vs {b}");
            }
            let theta = |n: &Mlp| -> Vec<f32> {
                n.vars().iter().flat_map(|v| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect()
            };
            // The candle variables of the fused learner follow its master weights.
            assert_eq!(theta(fused.q()), fused.q().theta());
            assert_close(fused.q().theta(), reference.q().theta(), 1e-4, &format!("{target_update:?} weights"));
            assert_ne!(fused.q().theta(), Mlp::new(4, &[32, 32], 3, &mut seeded(6, Stream::Init)).unwrap().theta());
        }
    }
}

#[test]
fn a_fused_network_saves_and_loads_its_current_weights() {
    let cfg = DdqnConfig::default();
    let mut rng = seeded(8, Stream::Init);
    let mut ddqn = Ddqn::new(4, 2, 0.99, cfg, &mut rng).unwrap();
    let replay = replay(4, 2, 200);
    let (mut rng, mut batch) = (seeded(8, Stream::Replay), Batch::default());
    for _ in 0..5 {
        replay.sample_into(32, &mut rng, &mut batch);
        ddqn.update(&batch).unwrap();
    }
    let dir = std::env::temp_dir().join(format!("delayrl-fused-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("q.safetensors");
    ddqn.q().save(&path).unwrap();
    let mut loaded = Mlp::new(4, &[64, 64], 2, &mut seeded(99, Stream::Init)).unwrap();
    loaded.load(&path).unwrap();
    assert_eq!(loaded.theta(), ddqn.q().theta());
    std::fs::remove_dir_all(&dir).unwrap();
}

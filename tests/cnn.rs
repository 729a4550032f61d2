//! The Nature CNN's fused trainer against candle, its reference: the forward pass against
//! candle's graph, gradients from candle's autograd, and whole Double DQN updates on both
//! backends. No emulator is needed: the inputs are random frames.

mod common;

use common::candle_grads;
use delayrl::nn::cnn::PIXELS;
use delayrl::nn::{CnnTape, Fused, NatureCnn, Network, Trainable, Workspace};
use delayrl::q::{Backend, Batch, Ddqn, DdqnConfig, TargetUpdate};
use delayrl::rng::{RngExt, Stream, seeded};

/// `rows` inputs: frames in `[0, 1)`, then `extra` one-hot-like features.
fn inputs(rows: usize, extra: usize, seed: u64) -> Vec<f32> {
    let mut r = seeded(seed, Stream::Policy);
    let mut x = Vec::with_capacity(rows * (PIXELS + extra));
    for _ in 0..rows {
        x.extend((0..PIXELS).map(|_| r.random::<f32>()));
        x.extend((0..extra).map(|_| if r.random_bool(0.3) { 1.0 } else { 0.0 }));
    }
    x
}

/// Each tensor's values within `rel` of the reference's, relative to that tensor's largest
/// `|value|` (so that a small layer's error is not hidden by a large one's scale).
fn assert_close_per_tensor(net: &NatureCnn, a: &[f32], b: &[f32], rel: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let mut at = 0;
    for (k, v) in net.vars().iter().enumerate() {
        let n = v.as_tensor().elem_count();
        let (x, y) = (&a[at..at + n], &b[at..at + n]);
        let scale = y.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.0, "{what}: tensor {k} of the reference is all zero, a vacuous comparison");
        for (i, (p, q)) in x.iter().zip(y).enumerate() {
            assert!((p - q).abs() <= rel * scale, "{what}: tensor {k}[{i}]: fused {p} vs candle {q} (scale {scale})");
        }
        at += n;
    }
}

#[test]
fn fused_forward_matches_candles_graph_and_predict_bit_for_bit_on_one_thread_or_two() {
    // Predict runs conv1 two images at a time, the training pass on the whole batch; two
    // threads split both. Every combination must give the one-thread training pass's bits.
    for (actions, extra, rows) in [(6, 0, 3), (4, 12, 2), (5, 0, 7), (6, 0, 1)] {
        let mut net = NatureCnn::new(actions, extra, &mut seeded(1, Stream::Init)).unwrap();
        let x = inputs(rows, extra, 2);
        let (mut tape, mut out, mut ws) = (CnnTape::default(), vec![], Workspace::default());
        let q = net.forward_tape(&x, rows, &mut tape).to_vec();
        for threads in [1, 2] {
            net.set_workers(delayrl::par::Workers::new(threads));
            net.predict(&x, rows, &mut out, &mut ws);
            assert_eq!(q, out, "predict on {threads} thread(s) and the training forward pass differ");
            assert_eq!(q, net.forward_tape(&x, rows, &mut tape), "the training pass on {threads} thread(s)");
        }
        let want = net.forward_rows(&x, rows).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in q.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs candle's {b}");
        }
    }
}

#[test]
fn predict_in_slices_gives_each_rows_values() {
    // More rows than one forward slice: the slices' outputs line up with the rows.
    let net = NatureCnn::new(3, 0, &mut seeded(2, Stream::Init)).unwrap();
    let rows = 37;
    let x = inputs(rows, 0, 3);
    let (mut all, mut one, mut ws) = (vec![], vec![], Workspace::default());
    net.predict(&x, rows, &mut all, &mut ws);
    assert_eq!(all.len(), rows * 3);
    for r in [0, 31, 32, 36] {
        net.predict(&x[r * PIXELS..(r + 1) * PIXELS], 1, &mut one, &mut ws);
        for (a, b) in all[r * 3..(r + 1) * 3].iter().zip(&one) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "row {r}: {a} vs {b}");
        }
    }
}

#[test]
fn backward_matches_candle_autograd() {
    let mut rng = seeded(7, Stream::Replay);
    for (case, (actions, extra, rows)) in [(6, 0, 3), (4, 12, 2), (9, 0, 1)].into_iter().enumerate() {
        let net = NatureCnn::new(actions, extra, &mut seeded(case as u64, Stream::Init)).unwrap();
        let x = inputs(rows, extra, 10 + case as u64);
        let dout: Vec<f32> = (0..rows * actions).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut tape, mut grads) = (CnnTape::default(), vec![]);
        net.forward_tape(&x, rows, &mut tape);
        net.backward(&mut tape, &dout, &mut grads);
        let reference = candle_grads(&net, &x, rows, &dout);
        assert_close_per_tensor(&net, &grads, &reference, 1e-5, &format!("case {case} gradient"));
        // A tape reused for a second, smaller pass gives that pass's gradient.
        if rows > 1 {
            net.forward_tape(&x[..PIXELS + extra], 1, &mut tape);
            net.backward(&mut tape, &dout[..actions], &mut grads);
            let reference = candle_grads(&net, &x[..PIXELS + extra], 1, &dout[..actions]);
            assert_close_per_tensor(&net, &grads, &reference, 1e-5, &format!("case {case} reused tape"));
        }
    }
}

/// `size` transitions of random frames, with rewards large enough to pass the Huber
/// threshold and the gradient clip.
fn batch(size: usize, actions: usize, extra: usize, seed: u64) -> Batch {
    let mut r = seeded(seed, Stream::Replay);
    Batch {
        size,
        obs: inputs(size, extra, seed),
        actions: (0..size).map(|_| r.random_range(0..actions as u32)).collect(),
        rewards: (0..size).map(|_| r.random_range(-5.0..5.0)).collect(),
        next: inputs(size, extra, seed + 1000),
        terminated: (0..size).map(|_| if r.random_bool(0.2) { 1.0 } else { 0.0 }).collect(),
    }
}

#[test]
fn ddqn_updates_on_both_backends_agree() {
    for (target_update, max_grad_norm, extra) in
        [(TargetUpdate::Hard { every: 3 }, Some(10.0), 0), (TargetUpdate::Polyak { tau: 0.1 }, None, 8)]
    {
        let cfg = DdqnConfig { learning_rate: 1e-4, target_update, max_grad_norm, ..DdqnConfig::atari() };
        let make = |backend| {
            let mut init = seeded(5, Stream::Init);
            let online = NatureCnn::new(4, extra, &mut init).unwrap();
            let target = NatureCnn::new(4, extra, &mut init).unwrap();
            Ddqn::with_backend(online, target, 0.99, cfg.clone(), backend).unwrap()
        };
        let (mut fused, mut reference) = (make(Backend::Fused), make(Backend::Candle));
        assert_eq!((fused.backend(), reference.backend()), (Backend::Fused, Backend::Candle));
        for step in 0..6 {
            let b = batch(4, 4, extra, step);
            let (a, c) = (fused.update(&b).unwrap(), reference.update(&b).unwrap());
            assert!((a - c).abs() <= 1e-4 * c.abs().max(1e-3), "loss at step {step}: {a} vs {c}");
        }
        let theta = |n: &NatureCnn| -> Vec<f32> {
            n.vars().iter().flat_map(|v| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect()
        };
        // The fused learner's candle variables follow its master weights.
        assert_eq!(theta(fused.q()), Fused::theta(fused.q()));
        let start = NatureCnn::new(4, extra, &mut seeded(5, Stream::Init)).unwrap();
        // Compare the steps taken, not the weights, whose scale hides a wrong step, and in
        // L2 per tensor: Adam divides each gradient by its own running scale, so a rounding
        // difference in a tiny gradient becomes a visible difference in its step, while a
        // wrong gradient moves a whole tensor's steps by their size.
        let moved = |n: &NatureCnn| -> Vec<f32> {
            Fused::theta(n).iter().zip(Fused::theta(&start)).map(|(a, b)| a - b).collect()
        };
        assert!(moved(fused.q()).iter().any(|&d| d != 0.0), "the weights never moved");
        let (ours, theirs) = (moved(fused.q()), moved(reference.q()));
        let mut at = 0;
        for (k, v) in start.vars().iter().enumerate() {
            let n = v.as_tensor().elem_count();
            let norm = |x: &[f32]| x.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let diff: Vec<f32> = ours[at..at + n].iter().zip(&theirs[at..at + n]).map(|(a, b)| a - b).collect();
            let rel = norm(&diff) / norm(&theirs[at..at + n]);
            assert!(rel < 1e-2, "{target_update:?}: tensor {k}'s steps differ by {rel:.2e} of their norm");
            at += n;
        }
    }
}

#[test]
fn fused_updates_on_two_threads_land_on_the_one_thread_weights() {
    let cfg = DdqnConfig { learning_rate: 1e-4, ..DdqnConfig::atari() };
    let run = |threads: usize| {
        let mut init = seeded(6, Stream::Init);
        let (mut online, mut target) =
            (NatureCnn::new(4, 8, &mut init).unwrap(), NatureCnn::new(4, 8, &mut init).unwrap());
        let workers = delayrl::par::Workers::new(threads);
        online.set_workers(workers.clone());
        target.set_workers(workers);
        let mut dqn = Ddqn::with_backend(online, target, 0.99, cfg.clone(), Backend::Fused).unwrap();
        let losses: Vec<u32> = (0..3).map(|step| dqn.update(&batch(8, 4, 8, step)).unwrap().to_bits()).collect();
        (losses, Fused::theta(dqn.q()).to_vec())
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.0, two.0, "losses");
    assert!(one.1.iter().zip(&two.1).all(|(a, b)| a.to_bits() == b.to_bits()), "weights differ");
}

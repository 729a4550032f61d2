//! The learning core: Double DQN, tabular double Q-learning, and the three models.

mod common;
#[path = "common/tabular_q.rs"]
mod tabular_q;

use std::sync::Arc;

use delayrl::env::{Obs, Space, Task};
use delayrl::envs::{self, FrozenLake, StormyRoad};
use delayrl::model::{GaussianConfig, GaussianModel, Model, PathStates, Paths, TabularModel, TrueModel};
use delayrl::nn::{Mlp, Network, Trainable, Workspace};
use delayrl::q::{Batch, DdqnConfig};
use delayrl::rng::{RngExt, Stream, seeded};
use delayrl::stats::argmax;
use delayrl::train::q_star::{TrainQConfig, train_q, train_q_on};
use rand_distr::{Distribution, StandardNormal};
use tabular_q::{DoubleQTable, TabularQConfig};

use common::{CHAIN_OPTIMAL, Chain, chain_values};

fn quiet() -> indicatif::ProgressBar {
    indicatif::ProgressBar::hidden()
}

fn chain_run(seed: u64) -> TrainQConfig {
    TrainQConfig {
        env: "chain".into(),
        r: 0.0,
        steps: 6000,
        seed,
        eval_every: 1000,
        eval_episodes: 20,
        ddqn: DdqnConfig { learning_starts: 200, ..DdqnConfig::default() },
    }
}

#[test]
fn ddqn_learns_the_optimal_policy_of_a_chain() {
    let out = train_q_on(Arc::new(Chain), &chain_run(0), None, &quiet()).unwrap();
    let v = chain_values();
    let (mut q, mut ws, mut x) = (vec![], Workspace::default(), vec![0.0f32; 8]);
    for s in 1..7 {
        Obs::Discrete(s).write_features(&mut x);
        out.agent.ddqn().unwrap().q().predict(&x, 1, &mut q, &mut ws);
        assert_eq!(argmax(&q), CHAIN_OPTIMAL[s - 1], "state {s}: Q = {q:?}");
        let best = q.iter().copied().fold(f32::MIN, f32::max) as f64;
        assert!((best - v[s]).abs() < 0.1, "state {s}: max Q {best:.3} vs V* {:.3}", v[s]);
    }
}

#[test]
fn tabular_double_q_learns_the_chain() {
    let chain = Chain;
    let mut q = DoubleQTable::new(8, 2, 0.9, &TabularQConfig::default()).unwrap();
    let mut rng = seeded(1, Stream::Policy);
    for _ in 0..3000 {
        let mut s = chain.initial_state(&mut rng).index().unwrap();
        loop {
            let a = rng.random_range(0..2);
            let o = chain.transition(&Obs::Discrete(s), a, &mut rng).unwrap();
            let next = o.next.index().unwrap();
            q.update(s, a, o.reward, next, o.terminated, &mut rng);
            if o.terminated {
                break;
            }
            s = next;
        }
    }
    let v = chain_values();
    for s in 1..7 {
        assert_eq!(q.greedy(s), CHAIN_OPTIMAL[s - 1], "state {s}");
        assert!((q.q(s).iter().copied().fold(f64::MIN, f64::max) - v[s]).abs() < 0.02);
    }
}

#[test]
fn tabular_mle_converges_to_the_true_table() {
    // Stormy Road at r = 0.15, 1e5 draws of every (s, a) from the pure step function.
    let road = StormyRoad::new(0.15).unwrap();
    let truth = road.table().unwrap();
    let mut model = TabularModel::new(21, 4);
    let mut rng = seeded(3, Stream::Env);
    for s in 0..21 {
        for a in 0..4 {
            for _ in 0..100_000 {
                let o = road.transition(&Obs::Discrete(s), a, &mut rng).unwrap();
                model.observe(s, a, o.next.index().unwrap(), o.terminated).unwrap();
            }
        }
    }
    let mut worst = 0.0f64;
    for a in 0..4 {
        let m = model.matrix(a);
        for s in 0..21 {
            for n in 0..21 {
                worst = worst.max((m[s * 21 + n] - truth.prob(s, a, n)).abs());
            }
        }
    }
    assert!(worst < 0.02, "max abs error {worst}");
    // The most likely next state is the argmax of the counts: no storm from the road.
    let i = StormyRoad::index;
    assert_eq!(model.most_likely(&Obs::Discrete(i(0)), 2).unwrap().next, Obs::Discrete(i(1)));
}

#[test]
fn tabular_model_unseen_pairs_stay_and_samples_follow_counts() {
    let mut m = TabularModel::new(5, 2);
    let mut rng = seeded(0, Stream::Planning);
    assert_eq!(m.sample(&Obs::Discrete(3), 1, &mut rng).unwrap().next, Obs::Discrete(3));
    assert_eq!(m.most_likely(&Obs::Discrete(3), 1).unwrap().next, Obs::Discrete(3));
    for _ in 0..3 {
        m.observe(1, 0, 2, false).unwrap();
    }
    m.observe(1, 0, 4, true).unwrap();
    let mut paths = Paths::replicate(&Obs::Discrete(1), 4000);
    m.sample_batch(&mut paths, &[0; 4000], &mut rng).unwrap();
    let PathStates::Discrete(s) = &paths.states else { panic!() };
    let fours = s.iter().filter(|&&x| x == 4).count();
    assert!((fours as f64 / 4000.0 - 0.25).abs() < 0.03, "{fours}");
    assert!(s.iter().zip(&paths.terminated).all(|(&x, &t)| t == (x == 4)));
    // A second step leaves the terminated paths frozen.
    let frozen: Vec<_> = paths.terminated.clone();
    m.sample_batch(&mut paths, &[0; 4000], &mut rng).unwrap();
    let PathStates::Discrete(s2) = &paths.states else { panic!() };
    assert!(frozen.iter().zip(s2).all(|(&t, &x)| !t || x == 4));
    assert!(m.observe(9, 0, 0, false).is_err() && m.sample(&Obs::Discrete(0), 5, &mut rng).is_err());
}

/// `s' = s + A s + b_a + ε` on `[-1, 1]²`, `ε ~ N(0, diag(σ²))`.
const A: [[f32; 2]; 2] = [[-0.1, 0.2], [0.05, -0.2]];
const B: [[f32; 2]; 2] = [[0.3, -0.1], [-0.2, 0.15]];
const SIGMA: [f32; 2] = [0.05, 0.02];

fn linear_mean_delta(s: &[f32], a: usize) -> [f32; 2] {
    [A[0][0] * s[0] + A[0][1] * s[1] + B[a][0], A[1][0] * s[0] + A[1][1] * s[1] + B[a][1]]
}

fn box_space() -> Space {
    Space::Box { low: vec![-3.0, -3.0], high: vec![3.0, 3.0], dtype: delayrl::env::Dtype::F32 }
}

fn linear_batch(rng: &mut delayrl::rng::Rng, size: usize, done_rule: bool) -> Batch {
    let mut b = Batch { size, ..Batch::default() };
    for _ in 0..size {
        let s = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0)];
        let a = rng.random_range(0..2usize);
        let m = linear_mean_delta(&s, a);
        for k in 0..2 {
            let z: f32 = StandardNormal.sample(rng);
            b.obs.push(s[k]);
            b.next.push(s[k] + m[k] + SIGMA[k] * z);
        }
        b.actions.push(a as u32);
        b.rewards.push(0.0);
        b.terminated.push(if done_rule { (s[0] > 0.5) as u8 as f32 } else { 0.0 });
    }
    b
}

#[test]
fn gaussian_model_recovers_a_linear_gaussian_system() {
    let mut rng = seeded(5, Stream::Replay);
    let mut model =
        GaussianModel::new(&box_space(), 2, GaussianConfig::default(), &mut seeded(5, Stream::Init)).unwrap();
    for _ in 0..4000 {
        model.update(&linear_batch(&mut rng, 128, false)).unwrap();
    }
    let (mut err2, mut scale2, mut std_sum, mut n) = (0.0f64, 0.0f64, [0.0f64; 2], 0);
    for _ in 0..500 {
        let s = [rng.random_range(-0.9f32..0.9), rng.random_range(-0.9f32..0.9)];
        let a = rng.random_range(0..2usize);
        let (mean, std, _) = model.predict_delta(&s, &[a]).remove(0);
        let truth = linear_mean_delta(&s, a);
        for k in 0..2 {
            err2 += ((mean[k] - truth[k]) as f64).powi(2);
            scale2 += (truth[k] as f64).powi(2);
            std_sum[k] += std[k] as f64;
        }
        n += 1;
    }
    let rel = (err2 / scale2).sqrt();
    assert!(rel < 0.1, "mean map relative RMS error {rel:.3}");
    for k in 0..2 {
        let std = std_sum[k] / n as f64;
        assert!((std / SIGMA[k] as f64 - 1.0).abs() < 0.1, "noise std {k}: {std:.4} vs {}", SIGMA[k]);
    }
}

#[test]
fn gaussian_termination_head_learns_a_known_rule() {
    let mut rng = seeded(6, Stream::Replay);
    let mut model =
        GaussianModel::new(&box_space(), 2, GaussianConfig::default(), &mut seeded(6, Stream::Init)).unwrap();
    for _ in 0..1500 {
        model.update(&linear_batch(&mut rng, 128, true)).unwrap();
    }
    let (mut right, mut total) = (0, 0);
    for _ in 0..400 {
        let s = [rng.random_range(-1.0f64..1.0), rng.random_range(-1.0f64..1.0)];
        if (s[0] - 0.5).abs() < 0.1 {
            continue;
        }
        let step = model.most_likely(&Obs::Vector(s.to_vec()), rng.random_range(0..2)).unwrap();
        right += (step.terminated == (s[0] > 0.5)) as usize;
        total += 1;
    }
    assert!(right as f64 >= 0.97 * total as f64, "{right}/{total}");
}

#[test]
fn checkpoints_round_trip_bit_identically_and_bad_ones_are_errors() {
    let dir = std::env::temp_dir().join(format!("delayrl-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let net = Mlp::new(6, &[64, 64], 3, &mut seeded(1, Stream::Init)).unwrap();
    let path = dir.join("q.safetensors");
    net.save(&path).unwrap();
    let mut other = Mlp::new(6, &[64, 64], 3, &mut seeded(2, Stream::Init)).unwrap();
    other.load(&path).unwrap();
    let x: Vec<f32> = (0..6 * 50).map(|i| (i as f32 * 0.37).sin()).collect();
    let (mut a, mut b, mut ws) = (vec![], vec![], Workspace::default());
    net.predict(&x, 50, &mut a, &mut ws);
    other.predict(&x, 50, &mut b, &mut ws);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));

    let mut wrong = Mlp::new(6, &[32, 64], 3, &mut seeded(2, Stream::Init)).unwrap();
    let err = wrong.load(&path).unwrap_err().to_string();
    assert!(err.contains("l0.weight") && err.contains("[32, 6]"), "{err}");
    std::fs::write(dir.join("bad.safetensors"), b"not a checkpoint").unwrap();
    let err = other.load(&dir.join("bad.safetensors")).unwrap_err().to_string();
    assert!(err.contains("bad.safetensors") && err.contains("unreadable"), "{err}");

    // The Gaussian model too, standardisation statistics included.
    let mut rng = seeded(7, Stream::Replay);
    let mut g = GaussianModel::new(&box_space(), 2, GaussianConfig::default(), &mut seeded(7, Stream::Init)).unwrap();
    for _ in 0..20 {
        g.update(&linear_batch(&mut rng, 64, true)).unwrap();
    }
    g.save(&dir.join("model.safetensors")).unwrap();
    let mut h = GaussianModel::new(&box_space(), 2, GaussianConfig::default(), &mut seeded(8, Stream::Init)).unwrap();
    h.load(&dir.join("model.safetensors")).unwrap();
    let s = [0.3f32, -0.2];
    assert_eq!(g.predict_delta(&s, &[1]), h.predict_delta(&s, &[1]));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn batched_forward_matches_rows_and_candle() {
    let net = Mlp::new(5, &[64, 64], 3, &mut seeded(4, Stream::Init)).unwrap();
    let rows = 37;
    let x: Vec<f32> = (0..5 * rows).map(|i| ((i * 7919) % 13) as f32 / 6.0 - 1.0).collect();
    let (mut all, mut one, mut ws) = (vec![], vec![], Workspace::default());
    net.predict(&x, rows, &mut all, &mut ws);
    for r in 0..rows {
        net.predict(&x[r * 5..(r + 1) * 5], 1, &mut one, &mut ws);
        assert_eq!(&all[r * 3..(r + 1) * 3], &one[..], "row {r}");
    }
    let t = candle_core::Tensor::from_slice(&x, (rows, 5), &candle_core::Device::Cpu).unwrap();
    let reference: Vec<f32> = net.forward_t(&t).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    assert!(all.iter().zip(&reference).all(|(a, b)| (a - b).abs() < 1e-5));
}

#[test]
fn the_same_seed_gives_bit_identical_learning_curves() {
    let cfg = TrainQConfig {
        env: "cartpole".into(),
        r: 0.1,
        steps: 3000,
        seed: 11,
        eval_every: 1000,
        eval_episodes: 3,
        ddqn: DdqnConfig { learning_starts: 500, ..DdqnConfig::default() },
    };
    let key = |c: &TrainQConfig| -> Vec<(usize, u64, u64)> {
        train_q(c, None, &quiet())
            .unwrap()
            .curve
            .iter()
            .map(|p| (p.step, p.mean_return.to_bits(), p.mean_discounted.to_bits()))
            .collect()
    };
    let first = key(&cfg);
    assert_eq!(first, key(&cfg));
    assert_ne!(first, key(&TrainQConfig { seed: 12, ..cfg.clone() }), "another seed learns differently");
}

#[test]
fn true_model_is_the_task_and_its_most_likely_step() {
    let lake: Arc<dyn Task> = Arc::new(FrozenLake::new(0.1).unwrap());
    let model = TrueModel::new(lake.clone());
    // The intended move is the most likely one.
    assert_eq!(model.most_likely(&Obs::Discrete(9), 2).unwrap().next, Obs::Discrete(10));
    let mut paths = Paths::replicate(&Obs::Discrete(9), 10_000);
    model.sample_batch(&mut paths, &vec![2; 10_000], &mut seeded(0, Stream::Planning)).unwrap();
    let PathStates::Discrete(s) = &paths.states else { panic!() };
    let right = s.iter().filter(|&&x| x == 10).count() as f64 / 1e4;
    assert!((right - 0.8).abs() < 0.02, "{right}");
    let cart = TrueModel::new(envs::make_task("cartpole", Some(0.2)).unwrap());
    let s0 = Obs::Vector(vec![0.0, 0.0, 0.0, 0.0]);
    let nominal = envs::CartPole::integrate([0.0; 4], 10.0);
    assert_eq!(cart.most_likely(&s0, 1).unwrap().next, Obs::Vector(nominal.to_vec()));
}

//! Delayed policies against the exact references: Theorem 1, the exact belief, the AMDP
//! value iteration, and Delayed-Q.

mod common;

use std::sync::Arc;

use delayrl::env::{AugmentedState, Obs, TableEntry, Task, TransitionTable};
use delayrl::envs::{FrozenLake, StormyRoad};
use delayrl::model::{Model, TabularModel, TrueModel};
use delayrl::policy::{ExactBelief, Scratch, Smbs, SmbsConfig, TableQ, delayed_q_action, solve_amdp, value_iteration};
use delayrl::rng::{RngExt, Stream, seeded};

fn all_augmented(n_states: usize, n_actions: usize, d: usize) -> impl Iterator<Item = AugmentedState> {
    let queues = n_actions.pow(d as u32);
    (0..n_states).flat_map(move |s| {
        (0..queues).map(move |q| {
            let pending = (0..d).map(|k| (q / n_actions.pow((d - 1 - k) as u32)) % n_actions).collect();
            AugmentedState::new(Obs::Discrete(s), pending)
        })
    })
}

#[test]
fn theorem_1_smbs_with_the_true_model_is_amdp_optimal_in_deterministic_tasks() {
    let tasks: Vec<Arc<dyn Task>> =
        vec![Arc::new(FrozenLake::new(0.0).unwrap()), Arc::new(StormyRoad::new(0.0).unwrap())];
    for task in tasks {
        let table = task.table().unwrap();
        let q_star = value_iteration(&table, task.gamma(), 1e-12);
        let model = TrueModel::new(task.clone());
        for d in 1..=3 {
            let amdp = solve_amdp(&table, task.gamma(), d, 1e-11, 1_000_000).unwrap();
            for alpha in [0.0, 0.5] {
                let mut smbs = Smbs::new(SmbsConfig { m: 3, alpha }).unwrap();
                let mut rng = seeded(0, Stream::Planning);
                let mut checked = 0;
                for info in all_augmented(table.n_states(), table.n_actions(), d) {
                    let a = smbs.act(&info, &model, &q_star, &mut rng).unwrap();
                    let q = amdp.q_values(&info).unwrap();
                    let best = q.iter().copied().fold(f64::MIN, f64::max);
                    assert!(
                        q[a] >= best - 1e-7,
                        "{} d={d} α={alpha} {info:?}: SMBS picks {a} ({}) but the optimum is {best}",
                        task.name(),
                        q[a]
                    );
                    checked += 1;
                }
                assert_eq!(checked, table.n_states() * table.n_actions().pow(d as u32));
            }
        }
    }
}

#[test]
fn smbs_mean_q_converges_to_the_exact_belief() {
    let lake = Arc::new(FrozenLake::new(0.1).unwrap());
    let table = lake.table().unwrap();
    let q_star = value_iteration(&table, lake.gamma(), 1e-12);
    let exact = ExactBelief::new(table, 0.0);
    let model = TrueModel::new(lake);
    let mut smbs = Smbs::new(SmbsConfig { m: 20_000, alpha: 0.0 }).unwrap();
    let mut rng = seeded(3, Stream::Planning);
    let mut scratch = Scratch::default();
    for trial in 0..12 {
        let info = AugmentedState::new(
            Obs::Discrete([0, 9, 27, 44, 50, 58][trial % 6]),
            (0..5).map(|_| rng.random_range(0..4)).collect(),
        );
        let sampled = smbs.scores(&info, &model, &q_star, &mut rng).unwrap();
        let (mean, std, _) = exact.scores(&info, &q_star, &mut scratch).unwrap();
        for a in 0..4 {
            let rel = (sampled.mean[a] - mean[a]).abs() / mean[a].abs().max(1e-3);
            assert!(rel < 0.01, "{info:?} a={a}: SMBS {} vs exact {} ({rel:.4})", sampled.mean[a], mean[a]);
            assert!(
                (sampled.std[a] - std[a]).abs() < 0.02 * std[a].max(0.05),
                "std a={a}: {} vs {}",
                sampled.std[a],
                std[a]
            );
        }
    }
}

/// A tiny stochastic MDP: 2 states, 2 actions.
fn tiny() -> TransitionTable {
    let e = |prob, next, reward, terminated| TableEntry { prob, next, reward, terminated };
    TransitionTable::new(
        2,
        2,
        vec![
            vec![e(0.7, 0, 1.0, false), e(0.3, 1, 0.0, false)],
            vec![e(0.2, 0, 0.0, false), e(0.8, 1, 2.0, false)],
            vec![e(0.5, 0, -1.0, false), e(0.4, 1, 3.0, false), e(0.1, 1, 0.0, true)],
            vec![e(1.0, 1, 0.5, false)],
        ],
    )
}

/// Solves `(I − γ P_π) V = R_π` by Gaussian elimination.
fn evaluate(p: &[Vec<f64>], r: &[f64], gamma: f64) -> Vec<f64> {
    let n = r.len();
    let mut m: Vec<Vec<f64>> =
        (0..n).map(|i| (0..n).map(|j| (i == j) as u8 as f64 - gamma * p[i][j]).chain([r[i]]).collect()).collect();
    for c in 0..n {
        let piv = (c..n).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs())).unwrap();
        m.swap(c, piv);
        for r2 in 0..n {
            if r2 != c {
                let f = m[r2][c] / m[c][c];
                for k in c..=n {
                    m[r2][k] -= f * m[c][k];
                }
            }
        }
    }
    (0..n).map(|i| m[i][n] / m[i][i]).collect()
}

#[test]
fn amdp_value_iteration_matches_brute_force_policy_evaluation() {
    let (table, gamma, d) = (tiny(), 0.8, 2);
    let sol = solve_amdp(&table, gamma, d, 1e-13, 1000).unwrap();
    let states: Vec<AugmentedState> = all_augmented(2, 2, d).collect();
    let n = states.len();
    let index = |s: usize, q: &[usize]| s * 4 + q[0] * 2 + q[1];
    // Every deterministic stationary policy over the 8 augmented states, evaluated exactly.
    let mut best = vec![f64::MIN; n];
    for pol in 0..(1u32 << n) {
        let mut p = vec![vec![0.0; n]; n];
        let mut r = vec![0.0; n];
        for (i, info) in states.iter().enumerate() {
            let a = ((pol >> i) & 1) as usize;
            let s = info.state.index().unwrap();
            let q = &info.pending_actions;
            for e in table.row(s, q[0]) {
                r[i] += e.prob * e.reward;
                if !e.terminated {
                    p[i][index(e.next, &[q[1], a])] += e.prob;
                }
            }
        }
        for (b, v) in best.iter_mut().zip(evaluate(&p, &r, gamma)) {
            *b = b.max(v);
        }
    }
    for (i, info) in states.iter().enumerate() {
        let v = sol.value_of(info).unwrap();
        assert!((v - best[i]).abs() < 1e-9, "{info:?}: VI {v} vs brute force {}", best[i]);
    }
    let big = solve_amdp(&FrozenLake::new(0.1).unwrap().table().unwrap(), 0.99, 10, 1e-9, 1_000_000);
    let err = big.unwrap_err().to_string();
    assert!(err.contains("67108864") && err.contains("limit"), "{err}");
}

#[test]
fn smbs_at_alpha_zero_and_delayed_q_coincide_on_a_deterministic_model() {
    // A learned model that has only seen deterministic transitions, and the true r = 0 model.
    let road = Arc::new(StormyRoad::new(0.0).unwrap());
    let table = road.table().unwrap();
    let q_star = value_iteration(&table, road.gamma(), 1e-12);
    let mut learned = TabularModel::new(21, 4);
    let mut rng = seeded(9, Stream::Env);
    for s in 0..21 {
        for a in 0..4 {
            let o = road.transition(&Obs::Discrete(s), a, &mut rng).unwrap();
            learned.observe(s, a, o.next.index().unwrap(), o.terminated).unwrap();
        }
    }
    let models: Vec<Box<dyn Model>> = vec![Box::new(learned), Box::new(TrueModel::new(road))];
    let mut scratch = Scratch::default();
    for model in &models {
        let mut smbs = Smbs::new(SmbsConfig { m: 4, alpha: 0.0 }).unwrap();
        for info in all_augmented(21, 4, 3) {
            let a = smbs.act(&info, model.as_ref(), &q_star, &mut rng).unwrap();
            assert_eq!(a, delayed_q_action(&info, model.as_ref(), &q_star, &mut scratch).unwrap(), "{info:?}");
        }
    }
}

#[test]
fn smbs_rejects_alpha_without_a_sample_std() {
    let err = Smbs::new(SmbsConfig { m: 1, alpha: 0.1 }).unwrap_err().to_string();
    assert!(err.contains("smbs.alpha") && err.contains("smbs.m >= 2"), "{err}");
    assert!(Smbs::new(SmbsConfig { m: 1, alpha: 0.0 }).is_ok());
    assert!(Smbs::new(SmbsConfig { m: 0, alpha: 0.0 }).is_err());
}

#[test]
fn smbs_freezes_terminated_paths_at_q_zero() {
    // From the cell left of the goal, moving right always ends the episode at r = 0: every
    // path is frozen, so every action scores 0 and the tie goes to action 0.
    let lake = Arc::new(FrozenLake::new(0.0).unwrap());
    let q = TableQ { n_actions: 4, q: vec![1.0; 64 * 4] };
    let mut smbs = Smbs::new(SmbsConfig { m: 5, alpha: 0.3 }).unwrap();
    let info = AugmentedState::new(Obs::Discrete(62), vec![2, 1]);
    let scores = smbs.scores(&info, &TrueModel::new(lake), &q, &mut seeded(0, Stream::Planning)).unwrap();
    assert_eq!(scores.mean, vec![0.0; 4]);
    assert_eq!(scores.std, vec![0.0; 4]);
}

#[test]
fn the_q_error_is_zero_for_the_exact_q_and_counts_each_wrong_greedy_state_by_its_weight() {
    use delayrl::train::q_error::Weights;
    let task = StormyRoad::new(0.1).unwrap();
    let table = task.table().unwrap();
    let exact = value_iteration(&table, task.gamma(), 1e-10);
    let n = table.n_states();
    let rows = |q: &TableQ| -> Vec<Vec<f32>> { (0..n).map(|s| q.row(s).iter().map(|&v| v as f32).collect()).collect() };
    let at = |s: usize, pending: Vec<usize>| AugmentedState::new(Obs::Discrete(s), pending);
    let mut w = Weights::new(table.clone());
    for info in [at(10, vec![]), at(10, vec![]), at(11, vec![])] {
        w.record(&info).unwrap();
    }
    let e = w.error(&rows(&exact), &exact).unwrap();
    assert!(e.max_abs < 1e-5 && e.mean_abs_visited < 1e-5 && e.mean_abs_belief < 1e-5, "{e:?}");
    assert_eq!((e.agree_visited, e.agree_belief), (1.0, 1.0));

    // Make the worst action of state 11 the learned argmax, by `delta` above the best.
    let mut learned = rows(&exact);
    let row = exact.row(11);
    let worst = (0..row.len()).min_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap();
    let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    learned[11][worst] = (best + 1.0) as f32;
    let delta = best + 1.0 - row[worst];
    let e = w.error(&learned, &exact).unwrap();
    // Without pending actions the belief is the observed state, so both weightings agree:
    // state 11 carries a third of the decisions.
    assert!((e.agree_visited - 2.0 / 3.0).abs() < 1e-12 && (e.agree_belief - 2.0 / 3.0).abs() < 1e-12, "{e:?}");
    assert!((e.max_abs - delta).abs() < 1e-4, "{e:?} vs {delta}");
    assert!((e.mean_abs_visited - delta / 3.0 / row.len() as f64).abs() < 1e-4, "{e:?}");

    // With pending actions the belief spreads over the states the storm can reach; it is
    // the exact propagation's distribution, whose weight on state 11 decides the agreement.
    let mut w = Weights::new(table.clone());
    let info = at(10, vec![2, 2]);
    w.record(&info).unwrap();
    let b = ExactBelief::new(table, 0.0).belief(&info).unwrap();
    let e = w.error(&learned, &exact).unwrap();
    assert!((e.agree_belief - (1.0 - b.probs[11] / (1.0 - b.ended))).abs() < 1e-12, "{e:?}");
    assert_eq!(e.agree_visited, 1.0, "the observed state 10 is right");
    // Nothing recorded: nothing to measure.
    assert!(Weights::new(task.table().unwrap()).error(&learned, &exact).is_none());
}

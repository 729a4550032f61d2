//! Transition tables, the pure step functions, determinism at r = 0, and each task's rules.

use std::collections::HashMap;
use std::sync::Arc;

use delayrl::env::{Obs, Task};
use delayrl::envs::{self, Cliff, FrozenLake, PuddleWorld, StormyRoad, TASKS};
use delayrl::rng::{Rng, RngExt, Stream, seeded};

fn tabular() -> Vec<(String, Arc<dyn Task>)> {
    let mut out = vec![];
    for t in TASKS {
        for &r in t.grid.iter().chain([0.0, 0.3].iter()) {
            if let Ok(task) = envs::make_task(t.name, Some(r))
                && task.table().is_some()
            {
                out.push((format!("{} r={r}", t.name), task));
            }
        }
    }
    out.push(("frozen-lake(gym) r=0.1".into(), Arc::new(FrozenLake::gymnasium(0.1).unwrap())));
    out
}

type Key = (usize, u64, bool);

fn key(next: usize, reward: f64, terminated: bool) -> Key {
    (next, reward.to_bits(), terminated)
}

/// Upper 1e-4 quantile of chi-square with `k` degrees of freedom (Wilson–Hilferty).
fn chi2_critical(k: usize) -> f64 {
    let k = k as f64;
    let z = 3.719;
    k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) + 3.0
}

#[test]
fn every_table_row_sums_to_one() {
    for (name, task) in tabular() {
        let table = task.table().unwrap();
        for s in 0..table.n_states() {
            for a in 0..table.n_actions() {
                let sum: f64 = table.row(s, a).iter().map(|e| e.prob).sum();
                assert!((sum - 1.0).abs() < 1e-12, "{name}: row ({s},{a}) sums to {sum}");
                assert!(table.row(s, a).iter().all(|e| e.prob >= 0.0), "{name}: negative probability");
            }
        }
    }
}

#[test]
fn sampling_the_step_function_reproduces_the_table() {
    const N: usize = 4000;
    let mut rng = seeded(12345, Stream::Env);
    for (name, task) in tabular() {
        let table = task.table().unwrap();
        for s in 0..table.n_states() {
            for a in 0..table.n_actions() {
                let mut expected: HashMap<Key, f64> = HashMap::new();
                for e in table.row(s, a) {
                    *expected.entry(key(e.next, e.reward, e.terminated)).or_default() += e.prob;
                }
                let mut seen: HashMap<Key, usize> = HashMap::new();
                for _ in 0..N {
                    let o = task.transition(&Obs::Discrete(s), a, &mut rng).unwrap();
                    *seen.entry(key(o.next.index().unwrap(), o.reward, o.terminated)).or_default() += 1;
                }
                for k in seen.keys() {
                    assert!(expected.get(k).is_some_and(|p| *p > 0.0), "{name} ({s},{a}): sampled {k:?}, not in table");
                }
                let support: Vec<_> = expected.iter().filter(|(_, p)| **p > 0.0).collect();
                let chi2: f64 = support
                    .iter()
                    .map(|(k, p)| {
                        let e = *p * N as f64;
                        let o = *seen.get(k).unwrap_or(&0) as f64;
                        (o - e).powi(2) / e
                    })
                    .sum();
                if support.len() > 1 {
                    let crit = chi2_critical(support.len() - 1);
                    assert!(chi2 < crit, "{name} ({s},{a}): chi2 {chi2:.2} >= {crit:.2}");
                }
            }
        }
    }
}

#[test]
fn r_zero_steps_are_deterministic() {
    for t in TASKS {
        let task = envs::make_task(t.name, Some(0.0)).unwrap();
        let mut state_rng = seeded(7, Stream::Env);
        let mut states: Vec<Obs> = match task.observation_space().discrete_n() {
            Some(n) => (0..n).map(Obs::Discrete).collect(),
            None => (0..200)
                .map(|_| {
                    let dim = task.observation_space().feature_dim();
                    Obs::Vector((0..dim).map(|_| state_rng.random_range(0.0..0.2) + 0.4).collect())
                })
                .collect(),
        };
        states.push(task.initial_state(&mut state_rng));
        for s in &states {
            for a in 0..task.num_actions() {
                let outcomes: Vec<_> =
                    (0..20).map(|seed| task.transition(s, a, &mut seeded(seed, Stream::Env)).unwrap()).collect();
                assert!(outcomes.windows(2).all(|w| w[0] == w[1]), "{} at r=0: {s} a={a} is random", t.name);
            }
        }
        if let Some(table) = task.table() {
            for s in 0..table.n_states() {
                for a in 0..table.n_actions() {
                    let support = table.row(s, a).iter().filter(|e| e.prob > 0.0).count();
                    let distinct: std::collections::HashSet<_> =
                        table.row(s, a).iter().filter(|e| e.prob > 0.0).map(|e| e.next).collect();
                    assert!(support >= 1 && distinct.len() == 1, "{} r=0 table row ({s},{a})", t.name);
                }
            }
        }
    }
}

fn step(task: &dyn Task, s: Obs, a: usize) -> (Obs, f64, bool) {
    let mut rng: Rng = seeded(0, Stream::Env);
    let o = task.transition(&s, a, &mut rng).unwrap();
    (o.next, o.reward, o.terminated)
}

#[test]
fn frozen_lake_hole_sends_back_to_start_and_goal_ends() {
    let lake = FrozenLake::new(0.0).unwrap();
    // Row 2 holds a hole at column 3: moving right from (2, 2) falls in.
    assert_eq!(FrozenLake::cell(19), b'H');
    assert_eq!(step(&lake, Obs::Discrete(18), 2), (Obs::Discrete(0), 0.0, false));
    assert_eq!(step(&lake, Obs::Discrete(62), 2), (Obs::Discrete(63), 1.0, true));
    assert_eq!(step(&lake, Obs::Discrete(0), 0), (Obs::Discrete(0), 0.0, false), "walls clamp");
    let gym = FrozenLake::gymnasium(0.0).unwrap();
    assert_eq!(step(&gym, Obs::Discrete(18), 2), (Obs::Discrete(19), 0.0, true), "gym mode: holes end");
    // Slip: intended with 1 - 2r, each side r.
    let t = FrozenLake::new(0.1).unwrap().table().unwrap();
    assert!((t.prob(9, 2, 10) - 0.8).abs() < 1e-12);
    assert!((t.prob(9, 2, 1) - 0.1).abs() < 1e-12 && (t.prob(9, 2, 17) - 0.1).abs() < 1e-12);
    assert!(FrozenLake::new(0.6).is_err());
}

#[test]
fn cliff_fall_costs_100_and_returns_to_start() {
    let cliff = Cliff::new(0.0).unwrap();
    let start = delayrl::envs::cliff::START;
    assert_eq!(step(&cliff, Obs::Discrete(start), 1), (Obs::Discrete(start), -100.0, false));
    assert_eq!(step(&cliff, Obs::Discrete(start), 0), (Obs::Discrete(24), -1.0, false));
    assert_eq!(step(&cliff, Obs::Discrete(35), 2), (Obs::Discrete(47), -1.0, true), "goal ends");
    // A certain slip turns a move up above the cliff into a fall.
    let slippery = Cliff::new(1.0).unwrap();
    assert_eq!(step(&slippery, Obs::Discrete(29), 0), (Obs::Discrete(start), -100.0, false));
    let t = Cliff::new(0.2).unwrap().table().unwrap();
    assert!((t.prob(29, 0, 17) - 0.8).abs() < 1e-12 && (t.prob(29, 0, start) - 0.2).abs() < 1e-12);
}

#[test]
fn stormy_road_three_reward_cases() {
    let road = StormyRoad::new(0.0).unwrap();
    let i = StormyRoad::index;
    assert_eq!(step(&road, Obs::Discrete(i(0)), 2), (Obs::Discrete(i(1)), 1.0, false), "road to road");
    assert_eq!(step(&road, Obs::Discrete(i(3)), 3), (Obs::Discrete(i(5)), -1.0, false), "road to swamp");
    assert_eq!(step(&road, Obs::Discrete(i(5)), 3), (Obs::Discrete(i(5)), -10.0, false), "stuck in swamp");
    assert_eq!(step(&road, Obs::Discrete(i(-5)), 3), (Obs::Discrete(i(-3)), 1.0, false), "swamp to road");
    assert_eq!(step(&road, Obs::Discrete(i(10)), 3), (Obs::Discrete(i(10)), -10.0, false), "clamped, stuck");
    // At r > 0: escape 0.8 hard / 0.4 mild toward the road, never away; storm ±1 w.p. r, ±2 w.p. r/2.
    let t = StormyRoad::new(0.1).unwrap().table().unwrap();
    assert!((t.prob(i(5), 0, i(3)) - 0.8).abs() < 1e-12 && (t.prob(i(5), 0, i(5)) - 0.2).abs() < 1e-12);
    assert!((t.prob(i(5), 1, i(4)) - 0.4).abs() < 1e-12);
    assert_eq!(t.prob(i(5), 3, i(5)), 1.0);
    let probs: Vec<f64> = (-2..=2).map(|w| t.prob(i(0), 2, i(1 + w))).collect();
    let want = [0.05, 0.1, 0.7, 0.1, 0.05];
    assert!(probs.iter().zip(want).all(|(p, w)| (p - w).abs() < 1e-12), "{probs:?}");
    // From x = 3 a mild right lands on 4 + w: back on the road only for w <= -1.
    assert!((t.expected_reward(i(3), 2) - (0.05 + 0.1 - 0.7 - 0.1 - 0.05)).abs() < 1e-12);
    assert!(StormyRoad::new(0.4).is_err());
}

#[test]
fn puddle_world_reward_at_the_centres_and_goal() {
    // Puddles 1 and 2 overlap, so their centres share a value; the third stands alone.
    for (x, y, want) in
        [(0.3, 0.6, -107.35208630535905), (0.4, 0.5, -107.35208630535905), (0.8, 0.9, -107.10329539459691)]
    {
        assert!((PuddleWorld::reward_at(x, y) - want).abs() < 1e-9, "({x},{y})");
    }
    assert!((PuddleWorld::reward_at(0.0, 0.0) + 1.0).abs() < 1e-12, "far from puddles: -1");
    let pw = PuddleWorld::new(0.0).unwrap();
    let (next, reward, done) = step(&pw, Obs::Vector(vec![0.25, 0.6]), 1);
    assert_eq!(next, Obs::Vector(vec![0.3, 0.6]));
    assert!((reward + 107.352).abs() < 1e-3 && !done);
    let (next, _, done) = step(&pw, Obs::Vector(vec![0.9, 0.96]), 1);
    assert!(done, "L1 distance {next} to (1,1) < 0.1 ends the episode");
    let (next, _, _) = step(&pw, Obs::Vector(vec![1.0, 0.0]), 1);
    assert_eq!(next, Obs::Vector(vec![1.0, 0.0]), "moves clip to the square");
}

#[test]
fn bad_actions_and_states_are_errors_not_panics() {
    for t in TASKS {
        let task = envs::make_task(t.name, None).unwrap();
        let mut rng = seeded(0, Stream::Env);
        let s = task.initial_state(&mut rng);
        assert!(task.transition(&s, task.num_actions(), &mut rng).is_err(), "{}", t.name);
        assert!(task.transition(&Obs::Discrete(10_000), 0, &mut rng).is_err(), "{}", t.name);
        assert!(task.transition(&Obs::Vector(vec![0.0; 17]), 0, &mut rng).is_err(), "{}", t.name);
    }
}

#[test]
fn grid_tasks_render_as_text() {
    let lake = FrozenLake::new(0.1).unwrap();
    let pic = lake.render(&Obs::Discrete(9)).unwrap();
    assert_eq!(pic.lines().nth(1).unwrap(), "F@FFFFFF");
    let cliff = Cliff::new(0.1).unwrap();
    assert_eq!(cliff.render(&Obs::Discrete(36)).unwrap().lines().nth(3).unwrap(), "@CCCCCCCCCCG");
    let road = StormyRoad::new(0.1).unwrap();
    assert!(road.render(&Obs::Discrete(StormyRoad::index(-4))).unwrap().starts_with("~~~~~~C======="));
}

//! The vector of delayed environments (`env::DelayedVectorEnv`): thread-count independence,
//! per-environment seeding, `NEXT_STEP` autoreset, and its refusals.

use delayrl::env::{DelayConfig, Delayed, DelayedStep, DelayedVectorEnv, Env};
use delayrl::envs;
use delayrl::rng::{RngExt, Stream, seeded};

fn vector(name: &str, n: usize, d: usize, threads: usize) -> DelayedVectorEnv<Box<dyn Env>> {
    let envs =
        (0..n).map(|_| Delayed::new(envs::make(name, None).unwrap(), DelayConfig::constant(d)).unwrap()).collect();
    DelayedVectorEnv::new(envs, threads).unwrap()
}

/// Every sub-environment's steps over `steps` rounds of seeded random actions, with the
/// autoreset flag.
fn run(v: &mut DelayedVectorEnv<Box<dyn Env>>, seed: u64, steps: usize) -> Vec<Vec<(DelayedStep, bool)>> {
    let mut rng = seeded(seed, Stream::Policy);
    v.reset(Some(seed));
    let mut out = vec![v.steps().map(|s| (s.step.clone(), s.autoreset)).collect::<Vec<_>>()];
    for _ in 0..steps {
        let actions: Vec<usize> = (0..v.len()).map(|_| rng.random_range(0..v.num_actions())).collect();
        v.step(&actions).unwrap();
        out.push(v.steps().map(|s| (s.step.clone(), s.autoreset)).collect());
    }
    out
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    for name in ["cartpole", "stormy-road"] {
        let one = run(&mut vector(name, 5, 3, 1), 11, 300);
        for threads in [2, 3, 8] {
            assert!(one == run(&mut vector(name, 5, 3, threads), 11, 300), "{name}: {threads} threads differ from 1");
        }
        // The run covers episode ends, so autoresets are part of what was compared.
        assert!(one.iter().flatten().any(|(_, autoreset)| *autoreset), "{name}: no episode ended");
    }
}

#[test]
fn sub_environment_i_is_the_lone_environment_seeded_seed_plus_i() {
    let mut v = vector("cartpole", 4, 2, 2);
    v.reset(Some(20));
    let mut lone: Vec<_> = (0..4)
        .map(|i| {
            let mut env = Delayed::new(envs::make("cartpole", None).unwrap(), DelayConfig::constant(2)).unwrap();
            assert_eq!(env.reset(Some(20 + i)), v.get(i as usize).step.state, "sub-environment {i}'s reset");
            env
        })
        .collect();
    // Through its first episode, each sub-environment steps as its lone twin does.
    let mut live = [true; 4];
    let mut compared = 0;
    for t in 0..15 {
        let actions = [t % 2, 1, 0, (t / 3) % 2];
        v.step(&actions).unwrap();
        for (i, env) in lone.iter_mut().enumerate() {
            if !live[i] {
                continue;
            }
            let s = env.step(actions[i]).unwrap();
            assert_eq!(s, *v.get(i).step, "sub-environment {i} at step {t}");
            live[i] = !(s.terminated || s.truncated);
            compared += 1;
        }
    }
    assert!(compared > 30, "too few steps compared ({compared})");
    // Different seeds, different episodes.
    assert_ne!(v.get(0).step.state, v.get(1).step.state);
}

#[test]
fn an_ended_episode_restarts_on_the_next_step_and_ignores_its_action() {
    let mut v = vector("cartpole", 2, 3, 2);
    v.reset(Some(5));
    // Always pushing right ends a CartPole episode within a few dozen steps.
    let mut ended = None;
    for t in 0..200 {
        v.step(&[1, 0]).unwrap();
        assert!(!v.get(0).autoreset, "no autoreset before an episode ends");
        if v.get(0).step.terminated || v.get(0).step.truncated {
            ended = Some(t);
            break;
        }
    }
    assert!(ended.is_some(), "the episode never ended");
    v.step(&[1, 1]).unwrap();
    let s = v.get(0);
    assert!(s.autoreset);
    assert_eq!((s.step.reward, s.step.terminated, s.step.truncated), (0.0, false, false));
    assert!(s.step.transitions.is_empty(), "an autoreset reveals no transition");
    assert_eq!(s.step.state.pending_actions.len(), 3, "a fresh episode starts with d pending actions");
    // The next step is an ordinary one of the new episode.
    v.step(&[0, 0]).unwrap();
    assert!(!v.get(0).autoreset);
    assert_eq!(v.get(0).step.transitions.len(), 1);
}

#[test]
fn bad_vectors_and_actions_are_refused_and_move_nothing() {
    let make = |d| Delayed::new(envs::make("cartpole", None).unwrap(), DelayConfig::constant(d)).unwrap();
    let err = |r: delayrl::error::Result<DelayedVectorEnv<Box<dyn Env>>>| r.err().expect("refused").to_string();
    assert!(err(DelayedVectorEnv::new(vec![], 1)).contains("num_envs"));
    assert!(err(DelayedVectorEnv::new(vec![make(1)], 0)).contains("threads"));
    assert!(err(DelayedVectorEnv::new(vec![make(1), make(2)], 1)).contains("sub-environment 1"));
    let mut v = vector("cartpole", 3, 2, 2);
    v.reset(Some(1));
    let before: Vec<_> = v.steps().map(|s| s.step.clone()).collect();
    assert!(v.step(&[0, 1]).unwrap_err().to_string().contains("2 given for 3"));
    let e = v.step(&[0, 2, 1]).unwrap_err().to_string();
    assert!(e.contains("actions[1]") && e.contains("out of range"), "{e}");
    let after: Vec<_> = v.steps().map(|s| s.step.clone()).collect();
    assert_eq!(before, after, "a refused step moved a sub-environment");
}

//! Delay-wrapper invariants (docs/design.md §1), as property tests against the bare environment.

use delayrl::env::{DelayConfig, DelayProcess, Delayed, Env, Obs, QueueFill, Transition};
use delayrl::envs::{self, TASKS};
use proptest::prelude::*;

/// What the agent sees at one step.
#[derive(Debug, PartialEq)]
struct Seen {
    obs: Obs,
    pending: Vec<usize>,
    reward: f64,
    terminated: bool,
    truncated: bool,
    transition: Transition,
}

/// The one transition a step under a constant delay reveals.
fn one(transitions: &[Transition]) -> Transition {
    assert_eq!(transitions.len(), 1, "a constant delay reveals one transition a step");
    transitions[0].clone()
}

/// Runs the agent's `actions` through a delayed env until the episode ends (or the actions
/// run out). Returns the reset's pending actions and what each step showed.
fn delayed_run(name: &str, r: f64, cfg: DelayConfig, seed: u64, actions: &[usize]) -> (Obs, Vec<usize>, Vec<Seen>) {
    let mut env = Delayed::new(envs::make(name, Some(r)).unwrap(), cfg).unwrap();
    let first = env.reset(Some(seed));
    let mut seen = vec![];
    for &a in actions {
        let s = env.step(a).unwrap();
        let end = s.terminated || s.truncated;
        seen.push(Seen {
            obs: s.state.state,
            pending: s.state.pending_actions,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
            transition: one(&s.transitions),
        });
        if end {
            assert!(env.step(0).is_err(), "no step after the end is seen");
            break;
        }
    }
    (first.state, first.pending_actions, seen)
}

/// The bare environment's own trajectory under `actions`: states `s_0..`, and the
/// transitions until the episode ends.
fn bare_run(name: &str, r: f64, seed: u64, actions: &[usize]) -> (Vec<Obs>, Vec<Transition>) {
    let mut env = envs::make(name, Some(r)).unwrap();
    let mut states = vec![env.reset(Some(seed))];
    let mut transitions = vec![];
    for &a in actions {
        let s = env.step(a).unwrap();
        transitions.push(Transition {
            state: states.last().unwrap().clone(),
            action: a,
            reward: s.reward,
            next_state: s.obs.clone(),
            terminated: s.terminated,
            truncated: s.truncated,
        });
        states.push(s.obs);
        if s.terminated || s.truncated {
            break;
        }
    }
    (states, transitions)
}

fn task_and_actions() -> impl Strategy<Value = (usize, f64, Vec<usize>)> {
    (0..TASKS.len(), 0..3usize, prop::collection::vec(0..5usize, 1..700)).prop_map(|(t, g, actions)| {
        let info = &TASKS[t];
        let n = envs::make_task(info.name, None).unwrap().num_actions();
        (t, info.grid[g % info.grid.len()], actions.into_iter().map(|a| a % n).collect())
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn zero_delay_is_the_bare_environment((t, r, actions) in task_and_actions(), seed in 0..1000u64) {
        let name = TASKS[t].name;
        let (first, pending, seen) = delayed_run(name, r, DelayConfig::constant(0), seed, &actions);
        let (states, transitions) = bare_run(name, r, seed, &actions);
        prop_assert!(pending.is_empty());
        prop_assert_eq!(&first, &states[0]);
        prop_assert_eq!(seen.len(), transitions.len());
        for (k, (s, tr)) in seen.iter().zip(&transitions).enumerate() {
            prop_assert!(s.pending.is_empty(), "no pending actions without delay");
            prop_assert_eq!(&s.obs, &states[k + 1]);
            prop_assert_eq!(s.reward, tr.reward);
            prop_assert_eq!((s.terminated, s.truncated), (tr.terminated, tr.truncated));
            prop_assert_eq!(&s.transition, tr);
        }
    }

    #[test]
    fn delayed_stream_is_the_bare_stream_shifted_by_d(
        (t, r, actions) in task_and_actions(), d in 1..12usize, seed in 0..1000u64, fixed in prop::option::of(0..2usize)
    ) {
        let name = TASKS[t].name;
        let fill = fixed.map_or(QueueFill::Random, QueueFill::Fixed);
        let (first, fill_actions, seen) = delayed_run(name, r, DelayConfig::constant(d).with_fill(fill), seed, &actions);
        prop_assert_eq!(fill_actions.len(), d);
        if let QueueFill::Fixed(k) = fill {
            prop_assert!(fill_actions.iter().all(|&a| a == k));
        }
        // The environment runs the fill first, then the agent's actions in order.
        let sent: Vec<usize> = fill_actions.iter().chain(&actions).copied().collect();
        let (states, transitions) = bare_run(name, r, seed, &sent);
        prop_assert_eq!(&first, &states[0]);
        // The agent's k-th step happens at time t = k + d and shows s_{t-d+1} = s_{k+1}.
        let live = transitions.len().min(actions.len());
        prop_assert_eq!(seen.len(), live);
        for (k, s) in seen.iter().enumerate() {
            prop_assert_eq!(&s.obs, &states[k + 1], "step {}: obs is s_(t-d)", k);
            prop_assert_eq!(s.reward, transitions[k].reward, "step {}: reward shifted by d", k);
            prop_assert_eq!(&s.transition, &transitions[k], "step {}: undelayed transition", k);
            prop_assert_eq!(&s.pending[..], &sent[k + 1..k + 1 + d], "step {}: pending actions", k);
        }
        // The end is seen exactly d agent steps after the action that caused it was sent.
        if let Some(end) = transitions.iter().position(|tr| tr.terminated || tr.truncated)
            && end < actions.len() {
                prop_assert!(seen[end].terminated == transitions[end].terminated);
                prop_assert!(seen[end].truncated == transitions[end].truncated);
                prop_assert_eq!(seen.len(), end + 1);
                // The agent's action that caused it was sent at its step end - d (if it was
                // the agent's and not the fill's): it learns d steps after sending it.
            }
        prop_assert!(seen[..seen.len().saturating_sub(1)].iter().all(|s| !s.terminated && !s.truncated));
    }

    #[test]
    fn splitting_the_delay_between_action_and_observation_changes_nothing(
        (t, r, actions) in task_and_actions(), d in 1..10usize, split in 0..10usize, seed in 0..1000u64
    ) {
        let name = TASKS[t].name;
        let obs_delay = split % (d + 1);
        let all_action = DelayConfig::constant(d);
        let split_cfg = DelayConfig::new(DelayProcess::Constant(obs_delay), DelayProcess::Constant(d - obs_delay));
        prop_assert_eq!(delayed_run(name, r, all_action, seed, &actions), delayed_run(name, r, split_cfg, seed, &actions));
    }
}

#[test]
fn termination_is_seen_exactly_d_steps_after_it_happens() {
    // CartPole under a constant push falls over quickly; count wall-clock steps.
    for d in [0usize, 1, 5, 20] {
        let mut bare = envs::make("cartpole", Some(0.0)).unwrap();
        bare.reset(Some(3));
        let mut fall = 0;
        loop {
            fall += 1;
            if bare.step(1).unwrap().terminated {
                break;
            }
        }
        let mut env = Delayed::new(
            envs::make("cartpole", Some(0.0)).unwrap(),
            DelayConfig::constant(d).with_fill(QueueFill::Fixed(1)),
        )
        .unwrap();
        env.reset(Some(3));
        // Wall-clock time t counts every action sent; the fall happens at t = fall (after
        // the fall-th action reached the cart) and the agent must see it at t = fall + d.
        let mut t = d; // the fill already occupies times 0..d
        loop {
            t += 1;
            if env.step(1).unwrap().terminated {
                break;
            }
        }
        assert_eq!(t, fall + d, "d = {d}");
    }
}

#[test]
fn a_bad_fill_or_action_is_an_error() {
    let env = envs::make("cliff", None).unwrap();
    assert!(Delayed::new(env, DelayConfig::constant(3).with_fill(QueueFill::Fixed(4))).is_err());
    let mut env = Delayed::new(envs::make("cliff", None).unwrap(), DelayConfig::constant(3)).unwrap();
    assert!(env.step(0).is_err(), "step before reset");
    env.reset(Some(0));
    assert!(env.step(4).is_err());
    assert_eq!(env.augmented_state().pending_actions.len(), 3, "a rejected action changes nothing");
    assert!(env.step(3).is_ok());
}

/// The same invariants on Atari games (feature `atari`): few cases, since each loads ROMs.
#[cfg(feature = "atari")]
mod atari {
    use super::*;

    fn game_and_actions() -> impl Strategy<Value = (&'static str, Vec<usize>)> {
        (0..2usize, prop::collection::vec(0..3usize, 1..40))
            .prop_map(|(g, actions)| (["atari-freeway", "atari-ms-pacman"][g], actions))
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

        #[test]
        fn atari_delayed_stream_is_the_bare_stream_shifted_by_d(
            (name, actions) in game_and_actions(), d in 0..8usize, seed in 0..1000u64
        ) {
            let (first, fill_actions, seen) = delayed_run(name, 0.2, DelayConfig::constant(d), seed, &actions);
            let sent: Vec<usize> = fill_actions.iter().chain(&actions).copied().collect();
            let (states, transitions) = bare_run(name, 0.2, seed, &sent);
            prop_assert_eq!(&first, &states[0]);
            prop_assert_eq!(seen.len(), actions.len());
            for (k, s) in seen.iter().enumerate() {
                prop_assert_eq!(&s.obs, &states[k + 1], "step {}: obs is s_(t-d)", k);
                prop_assert_eq!(s.reward, transitions[k].reward, "step {}: reward shifted by d", k);
                prop_assert_eq!(&s.transition, &transitions[k], "step {}: undelayed transition", k);
                prop_assert_eq!(&s.pending[..], &sent[k + 1..k + 1 + d], "step {}: pending actions", k);
            }
        }

        #[test]
        fn atari_delay_splits_are_equivalent(
            (name, actions) in game_and_actions(), d in 1..8usize, split in 0..8usize, seed in 0..1000u64
        ) {
            let obs_delay = split % (d + 1);
            let split_cfg = DelayConfig::new(DelayProcess::Constant(obs_delay), DelayProcess::Constant(d - obs_delay));
            prop_assert_eq!(
                delayed_run(name, 0.2, DelayConfig::constant(d), seed, &actions),
                delayed_run(name, 0.2, split_cfg, seed, &actions)
            );
        }
    }
}

/// `step_view` is `step` without the copy: on the action-side fast path (a constant delay,
/// random or fixed fill, and d = 0) and on the fallback paths (an observation-side part, a
/// random delay of either side, hidden timestamps), every view equals the step a second
/// wrapper returns, also when the calls are mixed with `step_into`, and a bad action or a
/// step after the end is refused without changing the stream.
#[test]
fn step_view_borrows_the_stream_of_step_on_every_delay() {
    use delayrl::env::{DelayedStep, EnvError, Timestamps};
    let configs = [
        DelayConfig::constant(0),
        DelayConfig::constant(4),
        DelayConfig::constant(4).with_fill(QueueFill::Fixed(1)),
        DelayConfig::new(DelayProcess::Constant(2), DelayProcess::Constant(2)),
        DelayConfig::new(DelayProcess::Uniform { lo: 1, hi: 4 }, DelayProcess::Constant(0)),
        DelayConfig::new(DelayProcess::Constant(0), DelayProcess::Uniform { lo: 1, hi: 3 }),
        DelayConfig::new(DelayProcess::Uniform { lo: 0, hi: 3 }, DelayProcess::Constant(1))
            .with_timestamps(Timestamps::Hidden),
    ];
    for t in TASKS {
        for cfg in &configs {
            let mut rng = delayrl::rng::seeded(12, delayrl::rng::Stream::Policy);
            let mut a = Delayed::new(envs::make(t.name, None).unwrap(), cfg.clone()).unwrap();
            let mut b = Delayed::new(envs::make(t.name, None).unwrap(), cfg.clone()).unwrap();
            assert_eq!(a.reset(Some(5)), b.reset(Some(5)));
            let mut out = DelayedStep::default();
            let n = a.num_actions();
            let mut episodes = 0;
            for i in 0..2_000 {
                if i % 97 == 0 {
                    assert!(b.step_view(n).is_err(), "{} {cfg:?}: an action out of range", t.name);
                }
                let act = delayrl::rng::RngExt::random_range(&mut rng, 0..n);
                let want = a.step(act).unwrap();
                let got = if i % 5 == 0 {
                    b.step_into(act, &mut out).unwrap();
                    out.clone()
                } else {
                    b.step_view(act).unwrap().to_step()
                };
                assert_eq!(got, want, "{} {cfg:?}: step {i}", t.name);
                if want.terminated || want.truncated {
                    assert!(matches!(b.step_view(0), Err(EnvError::NeedsReset)), "{}: a step after the end", t.name);
                    assert_eq!(a.reset(None), b.reset(None));
                    episodes += 1;
                }
            }
            assert!(episodes > 0 || t.name == "puddle-world", "{} {cfg:?}: no episode ended", t.name);
        }
    }
}

/// Reused buffers change nothing: on every task, across episode ends, `step_into` into one
/// buffer gives the stream that `step` (`step_into` on a fresh buffer each time) gives,
/// bare and delayed. What the stream is, the tests above check against the bare tasks, and
/// the golden and Gymnasium parity tests against recorded outputs.
#[test]
fn step_into_with_reused_buffers_gives_the_stream_of_fresh_ones() {
    use delayrl::env::{DelayedStep, Step};
    for t in delayrl::envs::TASKS {
        let mut rng = delayrl::rng::seeded(11, delayrl::rng::Stream::Policy);
        let (mut a, mut b) = (delayrl::envs::make(t.name, None).unwrap(), delayrl::envs::make(t.name, None).unwrap());
        assert_eq!(a.reset(Some(3)), b.reset(Some(3)));
        let mut out = Step::default();
        for _ in 0..3_000 {
            let act = delayrl::rng::RngExt::random_range(&mut rng, 0..a.num_actions());
            let want = a.step(act).unwrap();
            b.step_into(act, &mut out).unwrap();
            assert_eq!(out, want, "{}: bare step", t.name);
            if want.terminated || want.truncated {
                assert_eq!(a.reset(None), b.reset(None));
            }
        }
        for (d, obs_delay) in [(0, 0), (4, 0), (4, 2)] {
            let cfg = DelayConfig::new(DelayProcess::Constant(obs_delay), DelayProcess::Constant(d - obs_delay));
            let mut a = Delayed::new(delayrl::envs::make(t.name, None).unwrap(), cfg.clone()).unwrap();
            let mut b = Delayed::new(delayrl::envs::make(t.name, None).unwrap(), cfg).unwrap();
            assert_eq!(a.reset(Some(5)), b.reset(Some(5)));
            let mut out = DelayedStep::default();
            for i in 0..3_000 {
                let act = delayrl::rng::RngExt::random_range(&mut rng, 0..a.num_actions());
                let want = a.step(act).unwrap();
                if i % 7 == 0 {
                    out = DelayedStep::default(); // a fresh buffer now and then
                }
                b.step_into(act, &mut out).unwrap();
                assert_eq!(out, want, "{} d={d}: delayed step {i}", t.name);
                if want.terminated || want.truncated {
                    assert_eq!(a.reset(None), b.reset(None));
                }
            }
        }
    }
}

#[test]
fn fill_decided_marks_exactly_the_episodes_that_end_within_the_fill() {
    // CartPole at d = 20 under a random fill: the pole often falls before the agent's first
    // action reaches the cart. Each engine must flag exactly the episodes whose environment
    // ran at most d steps, and all of them must agree on every episode.
    let d = 20;
    let configs = [
        DelayConfig::constant(d),
        DelayConfig::new(DelayProcess::Constant(d), DelayProcess::Constant(0)),
        DelayConfig::new(DelayProcess::Uniform { lo: d, hi: d }, DelayProcess::Constant(0)),
        DelayConfig::new(DelayProcess::Constant(0), DelayProcess::Uniform { lo: d, hi: d }),
    ];
    let mut flags: Vec<Vec<bool>> = vec![];
    for cfg in configs {
        let mut env = Delayed::new(envs::make("cartpole", Some(0.1)).unwrap(), cfg.clone()).unwrap();
        let mut of_cfg = vec![];
        for seed in 0..200u64 {
            env.reset(Some(seed));
            let mut env_steps = 0;
            for t in 0.. {
                let out = env.step(t % 2).unwrap();
                env_steps += out.transitions.len();
                if out.terminated || out.truncated {
                    break;
                }
            }
            assert_eq!(env.fill_decided(), env_steps <= d, "{cfg:?}, seed {seed}: {env_steps} environment steps");
            of_cfg.push(env.fill_decided());
        }
        flags.push(of_cfg);
    }
    let decided = flags[0].iter().filter(|&&f| f).count();
    assert!(decided > 20 && decided < 180, "both kinds of episode occur: {decided} of 200 decided by the fill");
    assert!(flags.iter().all(|f| *f == flags[0]), "every engine flags the same episodes");
}

#[test]
fn a_greedy_fill_chooses_on_the_true_states_and_a_constant_choice_is_the_fixed_fill() {
    // `choose` sees exactly the bare environment's states x_0, x_1, … under its own choices,
    // and a chooser that always answers K gives the agent the stream of the `fixed:K` fill,
    // under a constant delay and under a varying one.
    let d = 6;
    let configs =
        [DelayConfig::constant(d), DelayConfig::new(DelayProcess::Uniform { lo: 2, hi: 4 }, DelayProcess::Constant(2))];
    for base in configs {
        let seed = 11;
        let mut greedy =
            Delayed::new(envs::make("cartpole", Some(0.1)).unwrap(), base.clone().with_fill(QueueFill::Greedy))
                .unwrap();
        let mut fixed =
            Delayed::new(envs::make("cartpole", Some(0.1)).unwrap(), base.clone().with_fill(QueueFill::Fixed(1)))
                .unwrap();
        let mut seen = vec![];
        let first = greedy
            .reset_with(Some(seed), &mut |s| {
                seen.push(s.clone());
                Ok(1)
            })
            .unwrap();
        assert_eq!(first, fixed.reset(Some(seed)), "{base:?}: the reset");
        let mut bare = envs::make("cartpole", Some(0.1)).unwrap();
        let mut x = bare.reset(Some(seed));
        for (j, s) in seen.iter().enumerate().take(base.observation.max()) {
            assert_eq!(*s, x, "{base:?}: fill action {j} was chosen on the true x_{j}");
            x = bare.step(1).unwrap().obs;
        }
        for t in 0.. {
            let (a, b) = (greedy.step(t % 2).unwrap(), fixed.step(t % 2).unwrap());
            assert_eq!(a, b, "{base:?}: step {t}");
            if a.terminated || a.truncated {
                break;
            }
        }
    }
    // Under a constant delay every one of the d fill actions meets its true state.
    let mut env = Delayed::new(
        envs::make("frozen-lake", Some(0.1)).unwrap(),
        DelayConfig::constant(d).with_fill(QueueFill::Greedy),
    )
    .unwrap();
    let mut calls = 0;
    env.reset_with(Some(3), &mut |_| {
        calls += 1;
        Ok(2)
    })
    .unwrap();
    assert_eq!(calls, d);
    // A choice out of range is an error, not a panic.
    let err = env.reset_with(Some(3), &mut |_| Ok(9)).unwrap_err().to_string();
    assert!(err.contains('9'), "{err}");
}

#[test]
fn a_greedy_fill_keeps_cartpole_up_until_the_first_chosen_action() {
    // The purpose of the greedy fill: at d = 20 a random fill decides many CartPole
    // episodes before the agent acts; a fill that balances on the true state decides none.
    // A two-line controller stands in for q* here.
    let d = 20;
    let balance = |s: &Obs| match s {
        Obs::Vector(x) => Ok(usize::from(x[2] + 0.5 * x[3] > 0.0)),
        _ => unreachable!("cartpole states are vectors"),
    };
    let decided = |fill: QueueFill| {
        let mut env =
            Delayed::new(envs::make("cartpole", Some(0.1)).unwrap(), DelayConfig::constant(d).with_fill(fill)).unwrap();
        (0..100u64)
            .filter(|&seed| {
                env.reset_with(Some(seed), &mut |s| balance(s)).unwrap();
                for t in 0.. {
                    let out = env.step(t % 2).unwrap();
                    if out.terminated || out.truncated {
                        break;
                    }
                }
                env.fill_decided()
            })
            .count()
    };
    let (random, greedy) = (decided(QueueFill::Random), decided(QueueFill::Greedy));
    assert!(random >= 20, "a random fill decides many episodes: {random} of 100");
    assert_eq!(greedy, 0, "a balancing fill decides none");
}

//! Random delays (docs/design.md §1.4): the delay processes, the varying engine of the delay
//! wrapper against the bare environment, and the planners under it.

mod common;

use std::process::Command;
use std::sync::Arc;

use delayrl::env::{
    AugmentedState, DelayConfig, DelayProcess, DelaySampler, Delayed, DelayedStep, Env, Obs, Task, Timestamps,
    Transition,
};
use delayrl::envs::{self, FrozenLake};
use delayrl::model::TrueModel;
use delayrl::policy::{AmdpActions, ExactBelief, Scratch, Smbs, SmbsConfig, amdp_features, value_iteration};
use delayrl::rng::{RngExt, Stream, seeded};
use proptest::prelude::*;

fn p(s: &str) -> DelayProcess {
    s.parse().unwrap()
}

/// Pearson's chi-square of `counts` against `probs` (cells of zero probability must be
/// empty, else the statistic is infinite).
fn chi_square(counts: &[usize], probs: &[f64]) -> f64 {
    let n: usize = counts.iter().sum();
    counts
        .iter()
        .zip(probs)
        .map(|(&c, &q)| {
            let want = q * n as f64;
            if want == 0.0 { if c == 0 { 0.0 } else { f64::INFINITY } } else { (c as f64 - want).powi(2) / want }
        })
        .sum()
}

/// The 0.999 quantile of chi-square with `df` degrees of freedom (Wilson–Hilferty), so a
/// correct sampler fails one seed in a thousand and these fixed seeds pass for good.
fn chi_square_critical(df: usize) -> f64 {
    let (k, z) = (df as f64, 3.090_232);
    k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3)
}

#[test]
fn the_forms_parse_print_and_refuse_with_one_line_naming_them() {
    for s in ["5", "uniform:3:7", "table:0.25,0.5,0.25", "markov:5:0.2", "markov:4:0.1:2:9"] {
        assert_eq!(p(s).to_string(), s);
    }
    assert_eq!(p("constant:4"), DelayProcess::Constant(4));
    assert_eq!(p("markov:5:0.2"), DelayProcess::Markov { start: 5, p: 0.2, lo: 0, hi: 10 });
    assert_eq!((p("uniform:3:7").min(), p("uniform:3:7").max()), (3, 7));
    assert!((p("uniform:3:7").mean() - 5.0).abs() < 1e-12);
    assert!((p("markov:5:0.2").mean() - 5.0).abs() < 1e-12, "the walk's stationary law is uniform on 0..=10");
    assert_eq!(p("uniform:4:4").constant(), Some(4));
    assert_eq!(p("uniform:3:4").constant(), None);
    for bad in [
        "",
        "x",
        "uniform:7:3",
        "uniform:3",
        "table:0.5,0.4",
        "table:-1,2",
        "markov:5:1.5",
        "markov:5:0.2:6:9",
        "1001",
        "-1",
    ] {
        let e = bad.parse::<DelayProcess>().unwrap_err();
        assert!(!e.contains('\n'), "{bad}: {e}");
        assert!(
            e.contains(bad)
                || e.contains("sum")
                || e.contains("reversed")
                || e.contains("limit")
                || e.contains("outside")
                || e.contains("finite"),
            "{bad}: {e}"
        );
    }
    assert!("x".parse::<DelayProcess>().unwrap_err().contains("uniform:A:B"), "the error names the forms");
}

#[test]
fn the_empirical_distribution_of_delays_matches_the_declared_one() {
    for (spec, thin) in
        [("uniform:3:7", 1), ("table:0.1,0,0.2,0.3,0.4", 1), ("markov:5:0.2", 40), ("markov:3:0.5:1:6", 20)]
    {
        let process = p(spec);
        let mut sampler = DelaySampler::new(process.clone(), Stream::ObservationDelay);
        sampler.reset(Some(11));
        let mut counts = vec![0; process.max() + 1];
        // The Markov walk's draws are correlated; every `thin`-th one is nearly independent.
        for i in 0..40_000 * thin {
            let d = sampler.draw();
            assert!((process.min()..=process.max()).contains(&d), "{spec}: {d}");
            if i % thin == 0 {
                counts[d] += 1;
            }
        }
        let probs = process.probabilities();
        let df = probs.iter().filter(|&&q| q > 0.0).count() - 1;
        let stat = chi_square(&counts, &probs);
        assert!(stat < chi_square_critical(df), "{spec}: chi-square {stat:.1} on {df} df; counts {counts:?}");
    }
    // The walk tries a move with the declared probability, by one step; at a bound (1/11 of
    // the time each, under the uniform stationary law) half the tries stay, so it moves on
    // p · (1 − 1/11) of the steps.
    let mut walk = DelaySampler::new(p("markov:5:0.2"), Stream::ActionDelay);
    walk.reset(Some(3));
    let draws: Vec<usize> = (0..50_000).map(|_| walk.draw()).collect();
    assert_eq!(draws[0], 5, "the walk starts at its start");
    let moves = draws.windows(2).filter(|w| w[0] != w[1]).count() as f64 / 49_999.0;
    assert!(draws.windows(2).all(|w| w[0].abs_diff(w[1]) <= 1));
    assert!((moves - 0.2 * 10.0 / 11.0).abs() < 0.006, "moved on {moves:.4} of the steps");
}

/// Every step of two wrappers under the same seed and actions.
fn same_stream(task: &str, a: DelayConfig, b: DelayConfig, seed: u64, actions: &[usize]) -> Result<(), TestCaseError> {
    let mut x = Delayed::new(envs::make(task, None).unwrap(), a).unwrap();
    let mut y = Delayed::new(envs::make(task, None).unwrap(), b).unwrap();
    prop_assert_eq!(x.reset(Some(seed)), y.reset(Some(seed)));
    for (i, &act) in actions.iter().enumerate() {
        let (sx, sy) = (x.step(act).unwrap(), y.step(act).unwrap());
        prop_assert_eq!(&sx, &sy, "{} step {}", task, i);
        if sx.terminated || sx.truncated {
            prop_assert_eq!(x.reset(None), y.reset(None));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// A process of zero variance runs the varying engine; it must give the constant
    /// wrapper's stream bit for bit, on either side and split any way.
    #[test]
    fn a_zero_variance_process_equals_the_constant_wrapper_bit_for_bit(
        task in prop::sample::select(vec!["frozen-lake", "stormy-road", "cartpole", "cliff", "puddle-world"]),
        obs in 0usize..4, act in 0usize..4, seed in 0u64..1000,
        form in 0usize..3,
        actions in prop::collection::vec(0usize..2, 300),
    ) {
        let zero = |d: usize| match form {
            0 => DelayProcess::Uniform { lo: d, hi: d },
            1 => DelayProcess::Markov { start: d, p: 0.0, lo: 0, hi: 2 * d },
            _ => DelayProcess::Table((0..=d).map(|k| if k == d { 1.0 } else { 0.0 }).collect()),
        };
        same_stream(task, DelayConfig::new(zero(obs), zero(act)), DelayConfig::constant(obs + act), seed, &actions)?;
    }

    /// Under random delays with revealed timestamps, against the bare environment: the
    /// revealed transitions chain from `x_0` and are the bare environment's own under the
    /// applied actions; the held observation is the newest revealed state (the true state
    /// of its timestamp); the age is the number of pending actions, within the process's
    /// bounds; the pending actions are exactly those sent after the observed state.
    #[test]
    fn every_observation_the_agent_holds_is_the_true_state_of_its_timestamp(
        task in prop::sample::select(vec!["frozen-lake", "stormy-road", "cartpole", "cliff"]),
        obs in prop::sample::select(vec!["uniform:0:4", "uniform:2:6", "markov:3:0.3", "table:0.5,0,0,0.5"]),
        e in 0usize..3, seed in 0u64..1000,
        actions in prop::collection::vec(0usize..4, 400),
    ) {
        let n = envs::make(task, None).unwrap().num_actions();
        let process = p(obs);
        let cfg = DelayConfig::new(process.clone(), DelayProcess::Constant(e));
        let mut env = Delayed::new(envs::make(task, None).unwrap(), cfg).unwrap();
        let first = env.reset(Some(seed));
        // Sent so far, fill first; with a constant action delay each applies once, in order.
        let mut sent = first.pending_actions.clone();
        prop_assert_eq!(sent.len(), process.max() + e);
        let mut revealed: Vec<Transition> = vec![];
        let mut held = first.state.clone();
        for &a in &actions {
            let a = a % n;
            let s = env.step(a).unwrap();
            sent.push(a);
            for tr in &s.transitions {
                prop_assert_eq!(&tr.state, &held, "transitions chain from x_0");
                prop_assert_eq!(tr.action, sent[revealed.len()], "applied in the order sent");
                held = tr.next_state.clone();
                revealed.push(tr.clone());
            }
            prop_assert_eq!(&s.state.state, &held, "the agent holds the newest revealed state");
            prop_assert_eq!(s.reward, s.transitions.iter().map(|t| t.reward).sum::<f64>());
            let age = s.state.age.unwrap();
            prop_assert_eq!(age, s.state.pending_actions.len());
            prop_assert!((process.min() + e..=process.max() + e).contains(&age), "age {} outside the bounds", age);
            prop_assert_eq!(&s.state.pending_actions[..], &sent[revealed.len()..], "pending: sent after the observed state");
            if s.terminated || s.truncated {
                break;
            }
        }
        // The bare environment under the applied actions gives the same transitions.
        let mut bare = envs::make(task, None).unwrap();
        let mut state = bare.reset(Some(seed));
        prop_assert_eq!(&state, &first.state);
        for tr in &revealed {
            let step = bare.step(tr.action).unwrap();
            prop_assert_eq!(&tr.state, &state);
            prop_assert_eq!((&tr.next_state, tr.reward, tr.terminated, tr.truncated), (&step.obs, step.reward, step.terminated, step.truncated));
            state = step.obs;
        }
    }

    /// The wrapper against the reference model of its declared rules, both sides random.
    #[test]
    fn the_wrapper_follows_the_declared_rules_step_by_step(
        task in prop::sample::select(vec!["frozen-lake", "stormy-road", "cartpole"]),
        obs in prop::sample::select(vec!["0", "uniform:0:4", "markov:3:0.4", "table:0.2,0,0.5,0.3"]),
        act in prop::sample::select(vec!["0", "2", "uniform:0:3", "markov:2:0.5"]),
        seed in 0u64..1000,
        actions in prop::collection::vec(0usize..4, 300),
    ) {
        reference_matches(task, p(obs), p(act), seed, &actions)?;
    }

    /// Random action delays: the environment applies the newest-sent action that has
    /// landed. Action `a_v` (send index `n + v`, after `n = H + max E` fills) lands within
    /// `[v + H + min E, v + H + max E]`, so the action applied at step `τ` has a send index
    /// in `[τ, τ + max E − min E]`, never older than the one before (hold repeats it).
    #[test]
    fn random_action_delays_apply_the_newest_landed_action_in_order(
        spec in prop::sample::select(vec!["uniform:0:3", "uniform:1:2", "markov:2:0.5"]),
        obs in 0usize..3, seed in 0u64..1000,
        actions in prop::collection::vec(0usize..4, 300),
    ) {
        let process = p(spec);
        let cfg = DelayConfig::new(DelayProcess::Constant(obs), process.clone());
        let mut env = Delayed::new(envs::make("frozen-lake", Some(0.0)).unwrap(), cfg).unwrap();
        let first = env.reset(Some(seed));
        let mut sent = first.pending_actions.clone();
        let mut applied = vec![];
        for &a in &actions {
            let s = env.step(a).unwrap();
            sent.push(a);
            applied.extend(s.transitions.iter().map(|t| t.action));
            if s.terminated || s.truncated {
                break;
            }
        }
        // Is there a non-decreasing choice of send indices j_τ in the windows with
        // sent[j_τ] = applied[τ]? Track the smallest feasible j at each step.
        let spread = process.max() - process.min();
        let mut low = 0;
        for (tau, &u) in applied.iter().enumerate() {
            let j = (tau.max(low)..=tau + spread).find(|&j| j < sent.len() && sent[j] == u);
            prop_assert!(j.is_some(), "step {}: {} is not the newest landed action; sent {:?}, applied {:?}", tau, u, sent, applied);
            low = j.unwrap();
        }
    }
}

/// The declared rules, written out independently: delays drawn from each side's own stream
/// (one observation delay per environment step, one action delay per agent step), actions
/// applied newest-landed-first with hold, observations released in order at
/// `A_k = max(A_{k-1}, k + D_k, H + 1)`. The wrapper must match it step by step: which
/// action each transition applied, and how many transitions each agent step revealed.
fn reference_matches(
    task: &str,
    obs: DelayProcess,
    act: DelayProcess,
    seed: u64,
    actions: &[usize],
) -> Result<(), TestCaseError> {
    let mut env = Delayed::new(envs::make(task, None).unwrap(), DelayConfig::new(obs.clone(), act.clone())).unwrap();
    let n_actions = env.num_actions();
    let first = env.reset(Some(seed));
    // The wrapper: the actions applied, in environment time, and the count revealed by
    // the end of each agent step.
    let (mut applied, mut revealed_by, mut sent_actions) = (vec![], vec![], vec![]);
    for &a in actions {
        let a = a % n_actions;
        sent_actions.push(a);
        let s = env.step(a).unwrap();
        applied.extend(s.transitions.iter().map(|t| t.action));
        revealed_by.push(applied.len());
        if s.terminated || s.truncated {
            break;
        }
    }
    // The reference.
    let h = obs.max();
    let mut obs_d = DelaySampler::new(obs.clone(), Stream::ObservationDelay);
    let mut act_d = DelaySampler::new(act.clone(), Stream::ActionDelay);
    obs_d.reset(Some(seed));
    act_d.reset(Some(seed));
    let n_fill = first.pending_actions.len();
    prop_assert_eq!(n_fill, h + act.max());
    // (action, lands) in send order: the fills land one per step from 0; a_w, sent at
    // clock w + H, lands E_w later.
    let mut sent: Vec<(usize, usize)> = first.pending_actions.iter().enumerate().map(|(j, &a)| (a, j)).collect();
    sent.extend(sent_actions.iter().enumerate().map(|(w, &a)| (a, w + h + act_d.draw())));
    let mut release = vec![0usize];
    for (tau, &u) in applied.iter().enumerate() {
        let sent_by_then = n_fill + (tau + 1).saturating_sub(h);
        let newest = sent[..sent_by_then].iter().rposition(|&(_, lands)| lands <= tau).expect("some action has landed");
        prop_assert_eq!(u, sent[newest].0, "environment step {}: not the newest landed action", tau);
        let k = tau + 1;
        release.push(release[k - 1].max(k + obs_d.draw()).max(h + 1));
    }
    for (w, &count) in revealed_by.iter().enumerate() {
        let due = release[1..].iter().filter(|&&r| r <= w + h + 1).count();
        prop_assert_eq!(count, due, "agent step {}: transitions revealed so far", w);
    }
    Ok(())
}

#[test]
fn hidden_timestamps_show_a_window_and_no_age_and_planners_say_they_need_them() {
    let cfg = DelayConfig::new(p("uniform:1:4"), DelayProcess::Constant(1)).with_timestamps(Timestamps::Hidden);
    let mut env = Delayed::new(envs::make("frozen-lake", None).unwrap(), cfg).unwrap();
    let mut info = env.reset(Some(2));
    for k in 0..50 {
        assert_eq!((info.age, info.pending_actions.len()), (None, 5), "step {k}");
        let s = env.step(k % 4).unwrap();
        assert_eq!(s.state.pending_actions, [&info.pending_actions[1..], &[k % 4][..]].concat(), "the window slides");
        if s.terminated || s.truncated {
            break;
        }
        info = s.state;
    }
    let lake: Arc<dyn Task> = Arc::new(FrozenLake::new(0.1).unwrap());
    let q = value_iteration(&lake.table().unwrap(), lake.gamma(), 1e-9);
    let mut smbs = Smbs::new(SmbsConfig { m: 4, alpha: 0.0 }).unwrap();
    let e = smbs.act(&info, &TrueModel::new(lake), &q, &mut seeded(0, Stream::Planning)).unwrap_err().to_string();
    assert!(e.contains("timestamps") && e.contains("revealed"), "{e}");
}

#[test]
fn amdp_pads_fewer_pending_actions_with_a_zero_mask_and_refuses_more_than_its_slots() {
    let info = AugmentedState::new(Obs::Discrete(2), vec![1, 0]);
    let mut x = vec![9.0; 4 + 3 * 2];
    amdp_features(&info, 4, 2, AmdpActions::OneHot, &mut x).unwrap();
    assert_eq!(x, [0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    let long = AugmentedState::new(Obs::Discrete(2), vec![1, 0, 1, 1]);
    let e = amdp_features(&long, 4, 2, AmdpActions::OneHot, &mut x).unwrap_err().to_string();
    assert!(e.contains("4 pending actions") && e.contains("3 action slots"), "{e}");
    // The index code: one input a slot, (a + 1) / n, so that no action reads as the mask.
    let mut y = vec![9.0; 4 + 3];
    amdp_features(&info, 4, 2, AmdpActions::Index, &mut y).unwrap();
    assert_eq!(y, [0.0, 0.0, 1.0, 0.0, 1.0, 0.5, 0.0]);
    let e = amdp_features(&long, 4, 2, AmdpActions::Index, &mut y).unwrap_err().to_string();
    assert!(e.contains("4 pending actions") && e.contains("3 action slots"), "{e}");
}

/// SMBS's sample mean converges to the exact belief's, over the variable-length pending
/// actions a random delay gives (the exact belief propagates the same actions exactly).
#[test]
fn smbs_with_large_m_matches_the_exact_belief_under_random_delays() {
    let lake = Arc::new(FrozenLake::new(0.1).unwrap());
    let table = lake.table().unwrap();
    let q_star = value_iteration(&table, lake.gamma(), 1e-12);
    let exact = ExactBelief::new(table, 0.0);
    let model = TrueModel::new(lake);
    let mut smbs = Smbs::new(SmbsConfig { m: 20_000, alpha: 0.0 }).unwrap();
    let (mut rng, mut scratch) = (seeded(5, Stream::Planning), Scratch::default());
    let cfg = DelayConfig::new(p("uniform:1:7"), DelayProcess::Constant(0));
    let mut env = Delayed::new(envs::make("frozen-lake", Some(0.1)).unwrap(), cfg).unwrap();
    let mut info = env.reset(Some(4));
    let (mut lengths, mut agree) = (std::collections::BTreeSet::new(), 0);
    for step in 0..40 {
        lengths.insert(info.pending_actions.len());
        let sampled = smbs.scores(&info, &model, &q_star, &mut rng).unwrap();
        let (mean, std, _) = exact.scores(&info, &q_star, &mut scratch).unwrap();
        // Four standard errors of a mean of M = 20,000 futures.
        let se: Vec<f64> = std.iter().map(|s| 4.0 * s / (20_000f64).sqrt() + 1e-9).collect();
        for a in 0..4 {
            let err = (sampled.mean[a] - mean[a]).abs();
            assert!(err < se[a], "step {step} {info:?} a={a}: {} vs {} (4 s.e. {})", sampled.mean[a], mean[a], se[a]);
        }
        let best = delayrl::stats::argmax(&mean);
        let clear = (0..4).filter(|&a| a != best).all(|a| mean[best] - mean[a] > se[a] + se[best]);
        if clear {
            assert_eq!(delayrl::stats::argmax(&sampled.score), best, "step {step}: the action, where the gap is clear");
            agree += 1;
        }
        let out: DelayedStep = env.step(rng.random_range(0..4)).unwrap();
        info = if out.terminated || out.truncated { env.reset(None) } else { out.state };
    }
    assert!(lengths.len() >= 4, "the random delay gave pending lengths {lengths:?}");
    assert!(agree >= 10, "only {agree} decisions had a clear gap");
}

fn delayrl_cli(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_delayrl")).args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8(out.stdout).unwrap(), String::from_utf8(out.stderr).unwrap())
}

#[test]
fn the_cli_takes_random_delays_and_refuses_bad_specs_in_one_line() {
    for flags in [
        &["--delay", "uniform:3:7"][..],
        &["--delay", "markov:5:0.2", "--action-delay", "uniform:0:2"],
        &["--delay", "table:0.5,0.5", "--timestamps", "hidden"],
    ] {
        let mut args = vec!["rollout", "--env", "frozen-lake", "--episodes", "3"];
        args.extend_from_slice(flags);
        let (code, out, err) = delayrl_cli(&args);
        assert_eq!(code, 0, "{args:?}: {err}");
        assert!(out.contains(&format!("delay={}", flags[1])), "{out}");
        assert!(out.contains("mean return"), "{out}");
    }
    for bad in [
        &["--delay", "uniform:7:3"][..],
        &["--delay", "gauss:5"],
        &["--action-delay", "markov:5"],
        &["--timestamps", "sometimes"],
    ] {
        let mut args = vec!["rollout", "--env", "frozen-lake"];
        args.extend_from_slice(bad);
        let (code, out, err) = delayrl_cli(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty());
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    }
    let (_, _, err) = delayrl_cli(&["rollout", "--env", "frozen-lake", "--delay", "gauss:5"]);
    assert!(err.contains("uniform:A:B") && err.contains("markov:MEAN:P"), "the error names the forms: {err}");
}

/// Under a zero-variance delay the information-state solver is the constant AMDP's value
/// iteration: the same Q-values on every augmented state.
#[test]
fn the_optimal_policy_under_a_zero_variance_delay_is_the_constant_amdp() {
    use delayrl::policy::{solve_amdp, solve_random_amdp};
    for (task, d) in [("stormy-road", 2), ("frozen-lake", 2), ("stormy-road", 0)] {
        let t = envs::make_task(task, Some(0.1)).unwrap();
        let table = t.table().unwrap();
        let constant = solve_amdp(&table, t.gamma(), d, 1e-11, 1_000_000).unwrap();
        let cfg = DelayConfig::new(DelayProcess::Uniform { lo: d, hi: d }, DelayProcess::Constant(0));
        let random = solve_random_amdp(&table, t.gamma(), &cfg, 1e-11, 1_000_000).unwrap();
        let na = table.n_actions();
        for s in 0..table.n_states() {
            for code in 0..na.pow(d as u32) {
                let pending = (0..d).map(|k| (code / na.pow((d - 1 - k) as u32)) % na).collect();
                let info = AugmentedState::new(Obs::Discrete(s), pending);
                let (a, b) = (constant.q_values(&info).unwrap(), random.q_values(&info).unwrap());
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() < 1e-8, "{task} d={d} {info:?}: {a:?} vs {b:?}");
                }
            }
        }
    }
}

/// The solver's value of each episode's first information state is what following its
/// policy in the real wrapper returns (discounted in environment time): the wrapper's
/// in-order delivery and the solver's arrival hazards describe the same process.
#[test]
fn the_optimal_policys_value_is_what_it_earns_in_the_wrapper_under_random_delays() {
    use delayrl::policy::solve_random_amdp;
    for (task, obs, act) in
        [("stormy-road", "uniform:1:3", 0), ("stormy-road", "table:0.5,0,0.5", 1), ("frozen-lake", "uniform:0:2", 0)]
    {
        let t = envs::make_task(task, Some(0.1)).unwrap();
        let table = t.table().unwrap();
        let cfg = DelayConfig::new(p(obs), DelayProcess::Constant(act));
        let sol = solve_random_amdp(&table, t.gamma(), &cfg, 1e-10, 5_000_000).unwrap();
        let mut env = Delayed::new(envs::make(task, Some(0.1)).unwrap(), cfg).unwrap();
        let mut diffs = vec![];
        for episode in 0..1_500u64 {
            let info = env.reset(Some(episode));
            let predicted = sol.q_values(&info).unwrap().into_iter().fold(f64::MIN, f64::max);
            let ret = common::discounted_episode(&mut env, info, t.gamma(), &mut |i| sol.act(i).unwrap());
            diffs.push(ret - predicted);
        }
        let n = diffs.len() as f64;
        let mean = diffs.iter().sum::<f64>() / n;
        let se = (diffs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
        assert!(mean.abs() < 4.0 * se + 1e-3, "{task} {obs} E={act}: earned − predicted = {mean:.4} ± {se:.4}");
    }
}

#[test]
fn the_optimal_policy_refuses_what_it_cannot_solve_in_one_line() {
    use delayrl::policy::solve_random_amdp;
    let t = envs::make_task("frozen-lake", Some(0.1)).unwrap();
    let table = t.table().unwrap();
    for (cfg, needle) in [
        (DelayConfig::new(p("markov:3:0.2"), DelayProcess::Constant(0)), "i.i.d."),
        (DelayConfig::new(p("uniform:1:3"), p("uniform:0:1")), "constant action delay"),
        (DelayConfig::new(p("uniform:1:3"), DelayProcess::Constant(0)).with_timestamps(Timestamps::Hidden), "revealed"),
        (DelayConfig::new(p("uniform:1:9"), DelayProcess::Constant(0)), "max_amdp_states"),
    ] {
        let e = solve_random_amdp(&table, t.gamma(), &cfg, 1e-9, 5_000_000).unwrap_err().to_string();
        assert!(e.contains(needle) && !e.contains('\n'), "{e}");
    }
}

/// The solver's arrival hazards against the wrapper: how many transitions a step reveals,
/// given how many actions were pending, follows the law the solver plans with (chi-square
/// per pending length, Holm-free: every length must pass at 0.999).
#[test]
fn the_solvers_arrival_law_is_the_wrappers() {
    use delayrl::policy::solve_random_amdp;
    let t = envs::make_task("stormy-road", Some(0.1)).unwrap();
    let table = t.table().unwrap();
    for (obs, act) in [("uniform:1:3", 0), ("table:0.5,0,0.5", 1), ("uniform:0:4", 0), ("table:0.1,0.2,0.3,0.4", 2)] {
        let cfg = DelayConfig::new(p(obs), DelayProcess::Constant(act));
        let sol = solve_random_amdp(&table, t.gamma(), &cfg, 1e-6, 5_000_000).unwrap();
        let mut env = Delayed::new(envs::make("stormy-road", Some(0.1)).unwrap(), cfg).unwrap();
        let longest = p(obs).max() + act;
        let mut counts = vec![vec![0usize; longest + 2]; longest + 1];
        let mut rng = seeded(9, Stream::Policy);
        let mut info = env.reset(Some(1));
        for _ in 0..60_000 {
            let s = env.step(rng.random_range(0..4)).unwrap();
            counts[info.pending_actions.len()][s.transitions.len()] += 1;
            info = if s.terminated || s.truncated { env.reset(None) } else { s.state };
        }
        for (len, row) in counts.iter().enumerate().filter(|(_, r)| r.iter().sum::<usize>() >= 500) {
            let law = sol.arrival_distribution(len);
            let df = law.iter().filter(|&&q| q > 0.0).count().saturating_sub(1).max(1);
            let stat = chi_square(row, &law);
            assert!(
                stat < chi_square_critical(df),
                "{obs} E={act}, {len} pending: counts {row:?} vs law {law:?} (chi-square {stat:.1})"
            );
        }
    }
}

/// The hidden-timestamp filter is calibrated: over many steps, the posterior mass it puts on
/// each pending count adds up to how often that count is the true one (read from a twin
/// wrapper with revealed timestamps, which sees the identical stream), and its belief over
/// the state the next action meets adds up to how often each state is the true one.
#[test]
fn the_hidden_timestamp_filter_is_calibrated_against_the_true_age_and_state() {
    use delayrl::policy::HiddenBelief;
    for (task, obs, act) in [
        ("frozen-lake", "uniform:0:3", 0),
        ("stormy-road", "table:0.3,0.3,0,0.4", 0),
        ("frozen-lake", "uniform:1:3", 1),
    ] {
        let t = envs::make_task(task, Some(0.1)).unwrap();
        let cfg = DelayConfig::new(p(obs), DelayProcess::Constant(act));
        let mut hidden =
            Delayed::new(envs::make(task, Some(0.1)).unwrap(), cfg.clone().with_timestamps(Timestamps::Hidden))
                .unwrap();
        let mut revealed = Delayed::new(envs::make(task, Some(0.1)).unwrap(), cfg.clone()).unwrap();
        let mut filter = HiddenBelief::new(t.table().unwrap(), &cfg, 0.0).unwrap();
        let window = p(obs).max() + act;
        let (mut mass, mut count, mut var) = (vec![0.0; window + 1], vec![0.0; window + 1], vec![0.0; window + 1]);
        let n_states = t.table().unwrap().n_states();
        let (mut s_mass, mut s_count, mut s_var) = (vec![0.0; n_states], vec![0.0; n_states], vec![0.0; n_states]);
        let mut rng = seeded(4, Stream::Policy);
        let (mut info, mut truth) = (hidden.reset(Some(2)), revealed.reset(Some(2)));
        filter.reset(&info).unwrap();
        let mut sharp = 0.0;
        for _ in 0..20_000 {
            let l = truth.age.unwrap();
            for (k, &a) in filter.ages().iter().enumerate() {
                (mass[k], var[k]) = (mass[k] + a, var[k] + a * (1.0 - a));
            }
            count[l] += 1.0;
            sharp += filter.ages()[l];
            let delayrl::policy::Belief { probs: belief, ended } = filter.belief().unwrap();
            if act == 0 && ended == 0.0 {
                // With no action delay the next action meets the environment's state now.
                let now = hidden.inner().obs().index().unwrap();
                for (s, &b) in belief.iter().enumerate() {
                    (s_mass[s], s_var[s]) = (s_mass[s] + b, s_var[s] + b * (1.0 - b));
                }
                s_count[now] += 1.0;
            }
            let a = rng.random_range(0..4);
            let (h, r) = (hidden.step(a).unwrap(), revealed.step(a).unwrap());
            assert_eq!((&h.state.state, &h.transitions), (&r.state.state, &r.transitions), "the twins see one stream");
            if h.terminated || h.truncated {
                (info, truth) = (hidden.reset(None), revealed.reset(None));
                filter.reset(&info).unwrap();
            } else {
                (info, truth) = (h.state, r.state);
                filter.update(&info).unwrap();
            }
        }
        for k in 0..=window {
            assert!(
                (mass[k] - count[k]).abs() <= 4.0 * var[k].sqrt() + 2.0,
                "{task} {obs} E={act}: L={k}: posterior mass {:.1}, true {}",
                mass[k],
                count[k]
            );
        }
        for s in 0..n_states {
            assert!(
                (s_mass[s] - s_count[s]).abs() <= 4.0 * s_var[s].sqrt() + 2.0,
                "{task} {obs}: state {s}: belief mass {:.1}, true {}",
                s_mass[s],
                s_count[s]
            );
        }
        // The emissions inform it: the true count gets more than its prior share.
        let prior_sharpness: f64 = {
            let total: f64 = count.iter().sum();
            count.iter().map(|c| (c / total).powi(2)).sum::<f64>() * total
        };
        assert!(
            sharp > prior_sharpness,
            "{task} {obs}: the filter is no sharper ({sharp:.0}) than the marginal ({prior_sharpness:.0})"
        );
    }
}

/// An episode that ends during the reset's warm-up (CartPole under random fill actions ends
/// within 30 steps) is seen as late under `uniform:30:30` as under the constant 30: the
/// clock runs on through the warm-up.
#[test]
fn an_episode_ending_in_the_warm_up_is_seen_on_time() {
    let actions = vec![0usize; 100];
    let mut ended_in_warm_up = 0;
    for seed in 0..20 {
        let run = |cfg: DelayConfig| {
            let mut env = Delayed::new(envs::make("cartpole", None).unwrap(), cfg).unwrap();
            env.reset(Some(seed));
            actions.iter().position(|&a| {
                let s = env.step(a).unwrap();
                s.terminated || s.truncated
            })
        };
        let constant = run(DelayConfig::constant(30));
        assert_eq!(run(DelayConfig::new(p("uniform:30:30"), DelayProcess::Constant(0))), constant, "seed {seed}");
        ended_in_warm_up += usize::from(constant.is_some_and(|l| l < 30));
    }
    assert!(ended_in_warm_up >= 10, "only {ended_in_warm_up} of 20 episodes ended during the fill");
}

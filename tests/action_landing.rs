//! A random action delay (docs/design.md §1.4): what the wrapper tells the agent of when
//! its pending actions land, and SMBS sampling those landings instead of letting each
//! pending action act for one step.

mod common;

use std::collections::HashMap;
use std::sync::Arc;

use delayrl::env::{ActionLanding, AugmentedState, DelayConfig, DelayProcess, Delayed, PendingLanding, Task};
use delayrl::envs;
use delayrl::eval::{evaluate_env, no_greedy_fill};
use delayrl::model::TrueModel;
use delayrl::policy::{
    AmdpActions, BeliefPolicy, DelayedPolicy, DelayedQ, LandingLaw, Learned, Smbs, SmbsConfig, value_iteration,
};
use delayrl::rng::{Rng, RngExt, Stream, seeded};

fn p(s: &str) -> DelayProcess {
    s.parse().unwrap()
}

/// The tick-by-tick actions of one set of landing ticks, by the rule read plainly: at each
/// tick the newest-sent action landed so far applies, else the held one.
fn replay(held: usize, pending: &[usize], lands: &[usize], applies_at: usize) -> Vec<usize> {
    (0..applies_at)
        .map(|tick| (0..pending.len()).filter(|&j| lands[j] <= tick).max().map_or(held, |j| pending[j]))
        .collect()
}

/// Every future the sampler draws is one the rule gives, as often as the law says:
/// enumerated over every delay the law allows each pending action (conditioned on not
/// having landed) and the chosen one (conditioned on applying), against 40,000 draws
/// (chi-square, 0.999).
#[test]
fn sampled_landings_follow_the_declared_law_by_enumeration() {
    let law_probs = [0.1, 0.4, 0.2, 0.3];
    let law = LandingLaw::new(&p("table:0.1,0.4,0.2,0.3")).unwrap();
    let landing = ActionLanding {
        held_action: 7,
        ticks_behind: 2,
        pending: vec![
            PendingLanding::Fixed { tick: 1 },
            PendingLanding::Sent { ago: 3 },
            PendingLanding::Sent { ago: 1 },
        ],
    };
    let pending = [0, 1, 2];
    // Exact: the Fixed one lands at 1; `ago = 3` means E ≥ 1 (lands at E − 1); `ago = 1`
    // lands at E + 1 (any E); the chosen one applies at 2 + E.
    // The chosen one is drawn given that it applies: no later action lands first, which for
    // a delay `e` has probability `∏_{j<e} P(E > j)`.
    let above = |j: usize| law_probs[j + 1..].iter().sum::<f64>();
    let applies: Vec<f64> = (0..4).map(|e| law_probs[e] * (0..e).map(above).product::<f64>()).collect();
    let applies_total: f64 = applies.iter().sum();
    let mut exact: HashMap<Vec<usize>, f64> = HashMap::new();
    let tail: f64 = law_probs[1..].iter().sum();
    for e1 in 1..4 {
        for e2 in 0..4 {
            for et in 0..4 {
                let pr = law_probs[e1] / tail * law_probs[e2] * applies[et] / applies_total;
                *exact.entry(replay(7, &pending, &[1, e1 - 1, e2 + 1], 2 + et)).or_default() += pr;
            }
        }
    }
    let n = 40_000;
    let mut counts: HashMap<Vec<usize>, usize> = HashMap::new();
    let (mut rng, mut out) = (seeded(3, Stream::Planning), vec![]);
    for _ in 0..n {
        law.sample_ticks(&landing, &pending, &mut rng, &mut out).unwrap();
        *counts.entry(out.clone()).or_default() += 1;
    }
    for seq in counts.keys() {
        assert!(exact.contains_key(seq), "{seq:?} is not a future the rule gives");
    }
    let stat: f64 = exact
        .iter()
        .map(|(seq, &q)| {
            let (c, want) = (*counts.get(seq).unwrap_or(&0) as f64, q * n as f64);
            (c - want).powi(2) / want
        })
        .sum();
    let df = (exact.len() - 1) as f64;
    // Wilson–Hilferty 0.999 quantile.
    let critical = df * (1.0 - 2.0 / (9.0 * df) + 3.090_232 * (2.0 / (9.0 * df)).sqrt()).powi(3);
    assert!(exact.len() >= 6 && stat < critical, "{} futures, chi-square {stat:.1} ≥ {critical:.1}", exact.len());
}

/// The wrapper's landing information is calibrated against what the environment then
/// applies. At each decision, the sampler's predicted action at the first unseen tick, and
/// at the tick the new action is sent, are compared with the actions the later transitions
/// reveal there (summed probabilities against counts per action, within 4 standard
/// deviations). The one-step approximation (each pending action acts for one tick) is not.
#[test]
fn the_landing_information_is_calibrated_against_what_the_environment_applies() {
    let cfg = DelayConfig::new(p("uniform:0:2"), p("uniform:0:3"));
    let law = LandingLaw::new(&cfg.action).unwrap();
    let mut env = Delayed::new(envs::make("stormy-road", Some(0.1)).unwrap(), cfg).unwrap();
    let mut rng = seeded(6, Stream::Policy);
    let mut plan = seeded(7, Stream::Planning);
    // (absolute tick, predicted P(action), one-step guess) per prediction, per episode.
    type Prediction = (usize, [f64; 4], usize);
    let (mut predicted, mut applied): (Vec<Prediction>, Vec<usize>) = (vec![], vec![]);
    let (mut mass, mut var, mut count) = ([0.0; 4], [0.0; 4], [0.0; 4]);
    // The probability each predictor gave the action that applied, summed.
    let (mut sampled_hit, mut one_step_hit) = (0.0, 0.0);
    let mut settle = |predicted: &mut Vec<Prediction>, applied: &[usize]| {
        for (tick, probs, guess) in predicted.drain(..) {
            let Some(&truth) = applied.get(tick) else { continue };
            for a in 0..4 {
                (mass[a], var[a]) = (mass[a] + probs[a], var[a] + probs[a] * (1.0 - probs[a]));
            }
            count[truth] += 1.0;
            sampled_hit += probs[truth];
            one_step_hit += f64::from(u8::from(guess == truth));
        }
    };
    let mut info = env.reset(Some(2));
    let mut last_k = usize::MAX;
    for _ in 0..30_000 {
        let landing = info.landing.as_deref().expect("a random action delay reveals landings").clone();
        let k = applied.len();
        let action = rng.random_range(0..4);
        // The ticks before the one the new action is sent at: only actions already sent
        // act there. The first unseen tick once per held state, and the last such tick.
        let behind = landing.ticks_behind;
        let mut targets = vec![];
        if behind > 0 && k != last_k {
            targets.push(0);
        }
        if behind > 1 {
            targets.push(behind - 1);
        }
        last_k = k;
        for &tau in &targets {
            let mut probs = [0.0; 4];
            let mut out = vec![];
            for _ in 0..200 {
                law.sample_ticks(&landing, &info.pending_actions, &mut plan, &mut out).unwrap();
                probs[out[tau]] += 1.0 / 200.0;
            }
            let guess = info.pending_actions.get(tau).copied().unwrap_or(action);
            let _ = action;
            predicted.push((k + tau, probs, guess));
        }
        let s = env.step(action).unwrap();
        applied.extend(s.transitions.iter().map(|t| t.action));
        if s.terminated || s.truncated {
            settle(&mut predicted, &applied);
            applied.clear();
            (info, last_k) = (env.reset(None), usize::MAX);
        } else {
            info = s.state;
        }
    }
    let total: f64 = count.iter().sum();
    assert!(total > 20_000.0, "only {total} predictions settled");
    for a in 0..4 {
        let bound = 4.0 * var[a].sqrt() + 2.0;
        assert!((mass[a] - count[a]).abs() <= bound, "action {a}: predicted {:.0}, applied {}", mass[a], count[a]);
    }
    println!("P(truth): sampled {:.3}, one step {:.3}", sampled_hit / total, one_step_hit / total);
    assert!(
        sampled_hit > one_step_hit + 0.05 * total,
        "the sampled landings put {sampled_hit:.0} on what applied, the one-step guess {one_step_hit:.0}, of {total}"
    );
}

/// The action delay of the value tests: uniform on 0..=6, no observation delay.
fn wide_action_delay() -> DelayConfig {
    DelayConfig::new(DelayProcess::Constant(0), p("uniform:0:6"))
}

/// `policy`'s mean return on Stormy Road (r = 0.1) under `cfg`, with the true model and
/// the exact q*, over 30,000 steps of the same episodes for every policy.
fn stormy_road_return(mut policy: impl DelayedPolicy, cfg: &DelayConfig) -> f64 {
    let t: Arc<dyn Task> = envs::make_task("stormy-road", Some(0.1)).unwrap();
    let (model, q) = (TrueModel::new(t.clone()), value_iteration(&t.table().unwrap(), t.gamma(), 1e-9));
    let learned = Learned { q: Some(&q), model: Some(&model), augmented: None };
    policy.refresh(learned).unwrap();
    let env = Delayed::new(envs::make("stormy-road", Some(0.1)).unwrap(), cfg.clone()).unwrap();
    let mut act = |info: &AugmentedState, rng: &mut Rng| policy.act(info, learned, rng);
    evaluate_env(env, t.gamma(), 30_000, 5, &mut act, &mut no_greedy_fill("test")).unwrap().mean_return
}

/// On Stormy Road under an action delay uniform on 0..=6, SMBS with the true model and the
/// exact q* earns more when it samples the landings than when each pending action acts for
/// one step (the same episodes; measured −249 against −363, 30,000 steps). Without the
/// conditioning on the chosen action applying it earned −410: worse than the approximation.
#[test]
fn smbs_sampling_landings_beats_the_one_step_approximation() {
    let (cfg, smbs) = (wide_action_delay(), || Smbs::new(SmbsConfig { m: 50, alpha: 0.0 }).unwrap());
    let sampled = stormy_road_return(smbs().with_action_delay(&cfg.action), &cfg);
    let one_step = stormy_road_return(smbs(), &cfg);
    println!("sampled landings {sampled:.1}, one step each {one_step:.1}");
    assert!(sampled > one_step + 50.0, "sampled {sampled:.1} vs one step {one_step:.1}");
}

/// SMBS's sample mean of `q*` converges to the exact belief's under a random action delay:
/// the sampler and the forward pass over `(s, applied)` are written independently, and
/// agree within 4 standard errors on every action at 40 information states of Frozen Lake
/// (random observation delay too, M = 20,000).
#[test]
fn smbs_with_large_m_matches_the_exact_belief_under_a_random_action_delay() {
    use delayrl::policy::{ExactBelief, Scratch};
    let cfg = DelayConfig::new(p("uniform:0:2"), p("uniform:0:3"));
    let law = LandingLaw::new(&cfg.action).unwrap();
    let lake: Arc<dyn Task> = envs::make_task("frozen-lake", Some(0.1)).unwrap();
    let table = lake.table().unwrap();
    let q = value_iteration(&table, lake.gamma(), 1e-12);
    let exact = ExactBelief::new(table, 0.0);
    let model = TrueModel::new(lake);
    let mut smbs = Smbs::new(SmbsConfig { m: 20_000, alpha: 0.0 }).unwrap().with_action_delay(&cfg.action);
    let mut env = Delayed::new(envs::make("frozen-lake", Some(0.1)).unwrap(), cfg).unwrap();
    let (mut rng, mut plan, mut scratch) = (seeded(8, Stream::Policy), seeded(9, Stream::Planning), Scratch::default());
    let mut info = env.reset(Some(4));
    let mut checked = 0;
    for step in 0..400 {
        if step % 10 == 3 {
            let landing = info.landing.as_deref().unwrap();
            let b = law.belief(&exact, info.state.index().unwrap(), &info.pending_actions, landing).unwrap();
            let total: f64 = b.probs.iter().sum::<f64>() + b.ended;
            assert!((total - 1.0).abs() < 1e-9, "step {step}: the belief sums to {total}");
            let (want, _, _) = exact.scores_of(&b, &q, &mut scratch).unwrap();
            let got = smbs.scores(&info, &model, &q, &mut plan).unwrap();
            for a in 0..4 {
                let se = got.std[a] / (20_000f64).sqrt();
                assert!(
                    (got.mean[a] - want[a]).abs() <= 4.0 * se + 1e-9,
                    "step {step}, action {a}: SMBS {:.5} ± {se:.5}, exact {:.5}",
                    got.mean[a],
                    want[a]
                );
            }
            checked += 1;
        }
        let s = env.step(rng.random_range(0..4)).unwrap();
        info = if s.terminated || s.truncated { env.reset(None) } else { s.state };
    }
    assert_eq!(checked, 40);
}

/// The exact belief gains from the landings as SMBS does: on Stormy Road under an action
/// delay uniform on 0..=6 (true model, exact q*, the same episodes as SMBS's test).
#[test]
fn the_exact_belief_at_the_landing_tick_beats_the_one_step_approximation() {
    let cfg = wide_action_delay();
    let landed = stormy_road_return(BeliefPolicy::new(0.0).with_action_delay(&cfg.action), &cfg);
    let one_step = stormy_road_return(BeliefPolicy::new(0.0), &cfg);
    println!("exact belief at the landing tick {landed:.1}, one step each {one_step:.1}");
    assert!(landed > one_step + 50.0, "landing {landed:.1} vs one step {one_step:.1}");
}

/// Delayed-Q along the most likely landings, against one step per pending action, on the
/// same task and episodes as the SMBS test.
#[test]
fn delayed_q_along_the_most_likely_landings_beats_the_one_step_approximation() {
    let cfg = wide_action_delay();
    let landed = stormy_road_return(DelayedQ::with_action_delay(&cfg.action), &cfg);
    let one_step = stormy_road_return(DelayedQ::default(), &cfg);
    println!("Delayed-Q along the most likely landings {landed:.1}, one step each {one_step:.1}");
    assert!(landed > one_step + 50.0, "landings {landed:.1} vs one step {one_step:.1}");
}

/// The optimal policy under a random action delay with observations on time: the solved
/// value of each episode's first information state is what the policy earns in the wrapper
/// (1,500 episodes, within 4 standard errors), and no planner earns more discounted return
/// on the same episodes (within 3 standard errors).
#[test]
fn the_optimal_policy_under_a_random_action_delay_earns_its_value_and_bounds_the_planners() {
    use delayrl::policy::{PolicySpec, build, solve_landing_amdp};
    let cfg = DelayConfig::new(DelayProcess::Constant(0), p("uniform:0:3"));
    let t: Arc<dyn Task> = envs::make_task("stormy-road", Some(0.1)).unwrap();
    let sol = solve_landing_amdp(&t.table().unwrap(), t.gamma(), &cfg, 1e-9, 1_000_000).unwrap();
    let mut env = Delayed::new(envs::make("stormy-road", Some(0.1)).unwrap(), cfg.clone()).unwrap();
    let (mut values, mut returns) = (vec![], vec![]);
    let mut info = env.reset(Some(12));
    for _ in 0..1500 {
        values.push(sol.value_of(&info).unwrap());
        returns.push(common::discounted_episode(&mut env, info, t.gamma(), &mut |i| sol.act(i).unwrap()));
        info = env.reset(None);
    }
    let diffs: Vec<f64> = returns.iter().zip(&values).map(|(r, v)| r - v).collect();
    let ((diff, se), value, earned) = (mean_se(&diffs), mean_se(&values).0, mean_se(&returns).0);
    println!("value {value:.2}, earned {earned:.2} ± {se:.2}");
    assert!(diff.abs() <= 4.0 * se, "earned {earned:.3} against the solved {value:.3} (se {se:.3})");
    // The bound: the optimum against the planners with the landings, on the same episodes.
    let spec = PolicySpec {
        delay: 3,
        smbs: SmbsConfig { m: 50, alpha: 0.0 },
        max_amdp_states: 1_000_000,
        delays: cfg.clone(),
        amdp_actions: AmdpActions::OneHot,
    };
    let optimal = stormy_road_discounted(Box::new(sol), &cfg);
    for method in
        [delayrl::policy::Method::Smbs, delayrl::policy::Method::ExactBelief, delayrl::policy::Method::DelayedQ]
    {
        let other = stormy_road_discounted(build(method, &spec, t.as_ref()).unwrap(), &cfg);
        println!("optimal {:.2} ± {:.2}, {method} {:.2}", optimal.0, optimal.1, other.0);
        assert!(other.0 <= optimal.0 + 3.0 * (optimal.1 + other.1), "{method} {other:?} above the optimum {optimal:?}");
    }
}

/// Mean discounted return and its standard error, as [`stormy_road_return`] runs it.
fn stormy_road_discounted(mut policy: Box<dyn DelayedPolicy>, cfg: &DelayConfig) -> (f64, f64) {
    let t: Arc<dyn Task> = envs::make_task("stormy-road", Some(0.1)).unwrap();
    let (model, q) = (TrueModel::new(t.clone()), value_iteration(&t.table().unwrap(), t.gamma(), 1e-9));
    let learned = Learned { q: Some(&q), model: Some(&model), augmented: None };
    policy.refresh(learned).unwrap();
    let mut env = Delayed::new(envs::make("stormy-road", Some(0.1)).unwrap(), cfg.clone()).unwrap();
    let mut rng = seeded(5, Stream::Planning);
    let mut returns = vec![];
    let mut info = env.reset(Some(21));
    for _ in 0..400 {
        let mut act = |i: &AugmentedState| policy.act(i, learned, &mut rng).unwrap();
        returns.push(common::discounted_episode(&mut env, info, t.gamma(), &mut act));
        info = env.reset(None);
    }
    mean_se(&returns)
}

/// The sample mean and its standard error.
fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    (mean, sd / n.sqrt())
}

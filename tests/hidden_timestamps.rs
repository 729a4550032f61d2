//! The exact belief under hidden timestamps as a method (`--method exact-belief
//! --timestamps hidden`, docs/design.md §1.4): the policy steps the age filter with every
//! information state of the episode, acts on its mixture, and earns what that information
//! is worth: more than ignoring the delay, no more than knowing the age.

use std::process::Command;
use std::sync::Arc;

use delayrl::env::{AugmentedState, DelayConfig, DelayProcess, Delayed, Task, Timestamps};
use delayrl::envs;
use delayrl::eval::{EvalResult, evaluate_env, no_greedy_fill};
use delayrl::model::TrueModel;
use delayrl::policy::{
    self, AmdpActions, DelayedPolicy, HiddenBelief, Learned, Method, PolicySpec, Scratch, SmbsConfig, TableQ,
    value_iteration,
};
use delayrl::rng::{Rng, RngExt, Stream, seeded};
use delayrl::stats::argmax;

const TASK: &str = "stormy-road";

fn delays(spec: &str, timestamps: Timestamps) -> DelayConfig {
    DelayConfig::new(spec.parse().unwrap(), DelayProcess::Constant(0)).with_timestamps(timestamps)
}

fn task() -> Arc<dyn Task> {
    envs::make_task(TASK, Some(0.1)).unwrap()
}

/// The true model and the exact `q*` of the task.
fn references() -> (TrueModel, TableQ) {
    let t = task();
    (TrueModel::new(t.clone()), value_iteration(&t.table().unwrap(), t.gamma(), 1e-9))
}

/// `method`'s policy under `cfg`, refreshed from the true model.
fn built(method: Method, cfg: &DelayConfig, model: &TrueModel, q: &TableQ) -> Box<dyn DelayedPolicy> {
    let spec = PolicySpec {
        delay: cfg.total(),
        smbs: SmbsConfig { m: 50, alpha: 0.0 },
        max_amdp_states: 1_000_000,
        delays: cfg.clone(),
        amdp_actions: AmdpActions::OneHot,
    };
    let mut p = policy::build(method, &spec, task().as_ref()).unwrap();
    p.refresh(Learned { q: Some(q), model: Some(model), augmented: None }).unwrap();
    p
}

/// The information states and true-model references of one hidden-timestamp stream under
/// random actions: `(episode, I_t)` for 400 agent steps over several episodes.
fn stream(cfg: &DelayConfig) -> Vec<AugmentedState> {
    let mut env = Delayed::new(envs::make(TASK, Some(0.1)).unwrap(), cfg.clone()).unwrap();
    let mut rng = seeded(5, Stream::Policy);
    let mut info = env.reset(Some(3));
    let mut out = vec![];
    for _ in 0..400 {
        out.push(info.clone());
        let s = env.step(rng.random_range(0..4)).unwrap();
        info = if s.terminated || s.truncated { env.reset(None) } else { s.state };
    }
    out
}

/// At every step the policy's action is the argmax of the filter's scores, with the filter
/// stepped by hand over the same stream (reset at each episode's start); a policy shown
/// every other state through `track` acts identically on the states it is asked about; and
/// an interruption (another episode, between `suspend_episode` and `resume_episode`) changes
/// nothing.
#[test]
fn the_policy_acts_on_the_filters_mixture_whether_it_acts_or_only_tracks() {
    let cfg = delays("table:0.3,0.3,0,0.4", Timestamps::Hidden);
    let t = task();
    let (model, q) = references();
    let learned = Learned { q: Some(&q), model: Some(&model), augmented: None };
    let infos = stream(&cfg);
    assert!(infos.iter().filter(|i| i.episode_step == Some(0)).count() >= 2, "the stream spans episodes");
    let mut filter = HiddenBelief::new(t.table().unwrap(), &cfg, 0.0).unwrap();
    let (mut every, mut alternate, mut interrupted) = (
        built(Method::ExactBelief, &cfg, &model, &q),
        built(Method::ExactBelief, &cfg, &model, &q),
        built(Method::ExactBelief, &cfg, &model, &q),
    );
    let rng = &mut seeded(0, Stream::Planning);
    let mut scratch = Scratch::default();
    let mut informative = 0;
    for (k, info) in infos.iter().enumerate() {
        if info.episode_step == Some(0) {
            filter.reset(info).unwrap();
        } else {
            assert!(filter.update(info).unwrap(), "step {k}: the true table explains every held state");
        }
        informative += usize::from(filter.ages().iter().all(|&p| p < 0.99));
        let want = argmax(&filter.scores(&q, &mut scratch).unwrap().2);
        assert_eq!(every.act(info, learned, rng).unwrap(), want, "step {k}");
        if k % 2 == 0 {
            assert_eq!(alternate.act(info, learned, rng).unwrap(), want, "step {k}, acting every other step");
        } else {
            alternate.track(info).unwrap();
        }
        if k == 150 {
            let saved = interrupted.suspend_episode().expect("the filter is episode memory");
            for other in &stream(&delays("table:0.3,0.3,0,0.4", Timestamps::Hidden))[..40] {
                interrupted.act(other, learned, rng).unwrap();
            }
            interrupted.resume_episode(saved);
        }
        assert_eq!(interrupted.act(info, learned, rng).unwrap(), want, "step {k}, after an interruption at 150");
    }
    assert!(
        informative > 100,
        "the age was uncertain on only {informative} steps: the test would not tell mixtures apart"
    );
}

/// A step the policy was not shown, and a hand-made state without its episode step, are
/// refused with one line that says what to give it.
#[test]
fn a_skipped_step_or_a_state_without_its_episode_step_is_refused() {
    let cfg = delays("uniform:0:3", Timestamps::Hidden);
    let t = task();
    let (model, q) = references();
    let learned = Learned { q: Some(&q), model: Some(&model), augmented: None };
    let infos = stream(&cfg);
    let mut p = built(Method::ExactBelief, &cfg, &model, &q);
    let rng = &mut seeded(0, Stream::Planning);
    p.act(&infos[0], learned, rng).unwrap();
    assert_eq!(infos[2].episode_step, Some(2));
    let e = p.act(&infos[2], learned, rng).unwrap_err().to_string();
    assert!(e.contains("step 0") && e.contains("step 2") && e.contains("in order") && !e.contains('\n'), "{e}");
    let mut bare = infos[0].clone();
    bare.episode_step = None;
    let e = p.act(&bare, learned, rng).unwrap_err().to_string();
    assert!(e.contains("episode step"), "{e}");
    // The filter needs an i.i.d. delay: a Markov one is refused when the policy is built.
    let markov = delays("markov:2:0.2", Timestamps::Hidden);
    let spec = PolicySpec {
        delay: 4,
        smbs: SmbsConfig { m: 1, alpha: 0.0 },
        max_amdp_states: 1,
        delays: markov,
        amdp_actions: AmdpActions::OneHot,
    };
    let e = policy::build(Method::ExactBelief, &spec, t.as_ref()).err().expect("refused").to_string();
    assert!(e.contains("i.i.d."), "{e}");
}

fn evaluate(method: Method, cfg: &DelayConfig) -> EvalResult {
    let t = task();
    let (model, q) = references();
    let learned = Learned { q: Some(&q), model: Some(&model), augmented: None };
    let mut p = built(method, cfg, &model, &q);
    let env = Delayed::new(envs::make(TASK, Some(0.1)).unwrap(), cfg.clone()).unwrap();
    let mut act = |info: &AugmentedState, rng: &mut Rng| p.act(info, learned, rng);
    evaluate_env(env, t.gamma(), 40_000, 11, &mut act, &mut no_greedy_fill("test")).unwrap()
}

/// On Stormy Road under a delay of 0 to 8 steps, the exact belief that is not told the age
/// earns more than the policy that ignores the delay, and not more than the exact belief
/// that is told it (the same episodes for all three). Margins are three standard errors of
/// the difference's order (returns here spread by about 100 per episode over about 200
/// episodes).
#[test]
fn knowing_the_age_is_worth_more_than_filtering_it_which_beats_ignoring_it() {
    let hidden = evaluate(Method::ExactBelief, &delays("uniform:0:8", Timestamps::Hidden));
    let revealed = evaluate(Method::ExactBelief, &delays("uniform:0:8", Timestamps::Revealed));
    let oblivious = evaluate(Method::Oblivious, &delays("uniform:0:8", Timestamps::Hidden));
    println!(
        "revealed {:.1} ({} episodes), hidden {:.1} ({}), oblivious {:.1} ({})",
        revealed.mean_return,
        revealed.episodes,
        hidden.mean_return,
        hidden.episodes,
        oblivious.mean_return,
        oblivious.episodes
    );
    assert!(hidden.mean_return > oblivious.mean_return + 20.0, "hidden {hidden:?} vs oblivious {oblivious:?}");
    assert!(revealed.mean_return > hidden.mean_return - 20.0, "revealed {revealed:?} vs hidden {hidden:?}");
}

/// `delayrl train --method exact-belief --timestamps hidden` trains and evaluates end to end:
/// the exploration steps reach the filter through `track`, and the periodic evaluations,
/// which interrupt training episodes, leave it intact (either would be refused otherwise).
#[test]
fn the_cli_trains_the_hidden_timestamp_exact_belief() {
    let dir = std::env::temp_dir().join(format!("delayrl-hidden-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["train", "--env", "frozen-lake", "--method", "exact-belief", "--delay", "uniform:1:4"])
        .args(["--timestamps", "hidden", "--steps", "3000", "--set", "eval_every=700", "--set", "eval_steps=300"])
        .args(["--set", "final_eval_steps=300", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(dir.join("summary.json").exists());
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    assert!(curve.lines().count() >= 5, "{curve}");
    let _ = std::fs::remove_dir_all(&dir);
}

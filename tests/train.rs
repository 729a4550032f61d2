//! Algorithm 2, the protocol and sweeps.

mod common;

use std::path::Path;
use std::process::Command;

use delayrl::env::{DelayProcess, Obs};
use delayrl::policy::Method;
use delayrl::sweep::{GridFile, RunRow, setting_stats};
use delayrl::train::{TrainConfig, train};

fn quick(method: Method, seed: u64) -> TrainConfig {
    TrainConfig {
        env: "stormy-road".into(),
        r: Some(0.05),
        delay: DelayProcess::Constant(3),
        method,
        seed,
        steps: 6000,
        eval_every: 2000,
        eval_steps: 1000,
        final_eval_steps: 2000,
        ddqn: delayrl::q::DdqnConfig { learning_starts: 500, ..Default::default() },
        ..TrainConfig::default()
    }
}

#[test]
fn delayed_training_really_improves_on_random() {
    let random =
        train(&quick(Method::Random, 0), None, &indicatif::ProgressBar::hidden()).unwrap().summary.eval.unwrap();
    for method in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
        let learned = train(&quick(method, 0), None, &indicatif::ProgressBar::hidden()).unwrap().summary.eval.unwrap();
        // Random steering on the road earns about -3 per step; a learned policy stays on it.
        assert!(
            learned.reward_per_step > random.reward_per_step + 2.0,
            "{method}: {:.3} per step vs random {:.3}",
            learned.reward_per_step,
            random.reward_per_step
        );
    }
}

#[test]
fn training_is_bit_identical_for_the_same_seed() {
    let a = train(&quick(Method::Smbs, 4), None, &indicatif::ProgressBar::hidden()).unwrap();
    let b = train(&quick(Method::Smbs, 4), None, &indicatif::ProgressBar::hidden()).unwrap();
    assert_eq!(a.curve, b.curve);
    assert_eq!(a.summary.eval, b.summary.eval);
}

#[test]
fn config_errors_name_the_key() {
    let err = |cfg: TrainConfig| cfg.validate().unwrap_err().to_string();
    let mut c = quick(Method::Smbs, 0);
    c.smbs.m = 1;
    c.smbs.alpha = 0.1;
    assert!(err(c).contains("smbs.alpha"));
    assert!(err(TrainConfig { r: Some(0.9), ..quick(Method::Smbs, 0) }).contains("r = 0.9"));
    assert!(err(TrainConfig { eval_steps: 0, ..quick(Method::Smbs, 0) }).contains("eval_steps"));
    assert!(
        err(TrainConfig { env: "cartpole".into(), r: None, method: Method::OptimalAmdp, ..quick(Method::Smbs, 0) })
            .contains("optimal-amdp")
    );
    assert!(
        err(TrainConfig { method: Method::OptimalAmdp, delay: DelayProcess::Constant(12), ..quick(Method::Smbs, 0) })
            .contains("max_amdp_states")
    );
    let unknown = TrainConfig::from_toml("stepz = 3\n", "run.toml").unwrap_err().to_string();
    assert!(unknown.contains("stepz") && unknown.contains("run.toml"), "{unknown}");
}

#[test]
fn grids_expand_in_order_and_the_statistics_follow_the_protocol() {
    let grid: GridFile = toml::from_str(
        "[base]\nenv = \"cliff\"\nsteps = 10\n[grid]\nmethod = [\"smbs\", \"amdp\"]\nseed = [0, 1, 2]\n\"smbs.alpha\" = [0.0, 0.5]\n",
    )
    .unwrap();
    let runs = grid.expand().unwrap();
    assert_eq!(runs.len(), 12);
    assert_eq!(runs[0].id, "method=smbs,seed=0,smbs.alpha=0.0");
    assert_eq!(runs[1].id, "method=smbs,seed=0,smbs.alpha=0.5");
    assert_eq!(runs[11].config.method, Method::Amdp);
    assert!((runs[11].config.smbs.alpha - 0.5).abs() < 1e-12);
    let bad: GridFile = toml::from_str("[grid]\n\"smbs.m\" = [1]\n\"smbs.alpha\" = [0.3]\n").unwrap();
    assert!(bad.expand().unwrap_err().to_string().contains("smbs.alpha"));

    let row = |seed: u64, ret: f64| RunRow {
        id: format!("s{seed}"),
        env: "cliff".into(),
        r: 0.05,
        delay: 5,
        method: Method::Smbs,
        seed,
        m: 50,
        alpha: 0.01,
        steps: 1,
        eval_steps: 1,
        final_eval_steps: 1,
        fill: "random".into(),
        config: "0".into(),
        best_step: 1,
        mean_return: ret,
        mean_discounted: ret / 10.0,
        reward_per_step: 0.0,
        episodes: 1,
        fill_decided: 0,
        q_err_max: f64::NAN,
        q_err_visited: f64::NAN,
        q_err_belief: f64::NAN,
        q_agree_visited: f64::NAN,
        q_agree_belief: f64::NAN,
        wall_s: 0.0,
    };
    let stats = setting_stats(&[row(0, 1.0), row(1, 5.0), row(2, 3.0), row(3, 4.0), row(4, 2.0)]);
    assert_eq!(stats.len(), 1);
    assert_eq!(stats[0].top4_return, 3.5, "mean of the best 4 of 5 seeds");
    assert_eq!(stats[0].mean_return, 3.0);
    assert!((stats[0].std_return - 2.5f64.sqrt()).abs() < 1e-12);
}

fn sweep(grid: &Path, out: &Path, jobs: &str) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["sweep", grid.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", jobs])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn a_sweep_killed_after_k_runs_resumes_skipping_them_and_writes_the_same_runs_csv() {
    let dir = std::env::temp_dir().join(format!("delayrl-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let grid = dir.join("grid.toml");
    std::fs::write(
        &grid,
        "[base]\nenv = \"stormy-road\"\ndelay = 2\nsteps = 2500\neval_every = 500\neval_steps = 300\nfinal_eval_steps = 500\n\"ddqn.learning_starts\" = 200\n\
         [grid]\nmethod = [\"smbs\", \"delayed-q\", \"amdp\"]\nseed = [0, 1, 2]\n",
    )
    .unwrap();
    let whole = dir.join("whole");
    assert!(sweep(&grid, &whole, "2").wait().unwrap().success());
    let a = std::fs::read_to_string(whole.join("runs.csv")).unwrap();
    assert_eq!(a.lines().count(), 10, "header + 9 runs");

    for k in [1, 4] {
        // One run at a time, killed as soon as the k-th summary appears: the next run's
        // directory is then half-written.
        let cut = dir.join(format!("cut{k}"));
        let mut child = sweep(&grid, &cut, "1");
        while common::finished_runs(&cut).len() < k {
            if child.try_wait().unwrap().is_some() {
                break; // finished before the kill: the assertion below says so
            }
            std::thread::yield_now();
        }
        child.kill().unwrap();
        child.wait().unwrap();
        let before = common::finished_runs(&cut);
        assert!((k..9).contains(&before.len()), "killed after {} runs, wanted {k}..9", before.len());
        assert!(sweep(&grid, &cut, "2").wait().unwrap().success());
        let after = common::finished_runs(&cut);
        assert_eq!(after.len(), 9);
        for (id, t) in &before {
            let again = after.iter().find(|(i, _)| i == id).unwrap();
            assert_eq!(&again.1, t, "{id} was finished before the kill and must not be retrained");
        }
        assert_eq!(std::fs::read_to_string(cut.join("runs.csv")).unwrap(), a, "k = {k}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_greedy_fill_trains_every_method_reloads_and_is_refused_without_a_q() {
    use delayrl::env::QueueFill;
    let dir = std::env::temp_dir().join(format!("delayrl-greedy-fill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cartpole = |method| TrainConfig {
        env: "cartpole".into(),
        delay: DelayProcess::Constant(10),
        fill: QueueFill::Greedy,
        steps: 1200,
        eval_every: 600,
        eval_steps: 300,
        final_eval_steps: 400,
        smbs: delayrl::policy::SmbsConfig { m: 4, ..Default::default() },
        ddqn: delayrl::q::DdqnConfig { learning_starts: 300, ..Default::default() },
        ..quick(method, 0)
    };
    for method in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
        let out = dir.join(method.name());
        let cfg = cartpole(method);
        delayrl::train::RunDir::create(&out).unwrap().write_config(&cfg.resolved().unwrap()).unwrap();
        let mut done = train(&cfg, Some(&out), &indicatif::ProgressBar::hidden()).unwrap();
        let eval = done.summary.eval.unwrap();
        assert!(eval.episodes > 0, "{method}");
        // AMDP learns its fill's q* beside its augmented network, and checkpoints it.
        assert_eq!(out.join("fill-q.safetensors").exists(), method == Method::Amdp, "{method}");
        // The reloaded agent, fill included, evaluates to the same numbers.
        let (cfg, mut agent) = delayrl::train::load_run(&out).unwrap();
        let again =
            agent.evaluate(&cfg.task().unwrap(), &cfg.delay_config(), cfg.final_eval_steps, cfg.final_eval_seed());
        assert_eq!(again.unwrap(), eval, "{method}");
        // The fill's q* itself came back: the reloaded agent fills as the trained one on
        // states where an untrained one would not.
        let mut fresh = delayrl::agent::Agent::new(
            cfg.task().unwrap(),
            cfg.agent_spec(),
            &mut delayrl::rng::seeded(cfg.seed, delayrl::rng::Stream::Init),
        )
        .unwrap();
        let states: Vec<Obs> = (0..200)
            .map(|i| {
                let f = i as f64 / 200.0;
                Obs::Vector(vec![0.1 - 0.2 * f, 0.5 * (f * 7.0).sin(), 0.2 * (f * 13.0).cos(), (f * 3.0).sin()])
            })
            .collect();
        let fills = |a: &mut delayrl::agent::Agent| -> Vec<usize> {
            states.iter().map(|s| a.fill_action(s).unwrap()).collect()
        };
        let trained = fills(&mut done.agent);
        assert_eq!(fills(&mut agent), trained, "{method}: the reloaded fill");
        assert_ne!(fills(&mut fresh), trained, "{method}: training changed the fill's choices");
    }
    // A method with no q* fills from the exact q* of a tabular task, and is refused on
    // a continuous one.
    let random_fl = TrainConfig { env: "frozen-lake".into(), fill: QueueFill::Greedy, ..quick(Method::Random, 0) };
    assert!(train(&random_fl, None, &indicatif::ProgressBar::hidden()).is_ok());
    let err = cartpole(Method::Random).validate().unwrap_err().to_string();
    assert!(err.contains("fill") && err.contains("greedy") && err.contains("cartpole"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_tabular_run_records_its_q_error_and_learning_lowers_it() {
    let short = |method, steps| TrainConfig { steps, eval_every: steps / 2, ..quick(method, 0) };
    let q_error = |cfg: &TrainConfig| train(cfg, None, &indicatif::ProgressBar::hidden()).unwrap().summary.q_error;
    let early = q_error(&short(Method::DelayedQ, 600)).expect("a tabular run with a q*");
    let late = q_error(&short(Method::DelayedQ, 6000)).expect("a tabular run with a q*");
    assert!(late.mean_abs_visited < early.mean_abs_visited, "{early:?} then {late:?}");
    for e in [&early, &late] {
        assert!((0.0..=1.0).contains(&e.agree_visited) && (0.0..=1.0).contains(&e.agree_belief), "{e:?}");
        assert!(e.max_abs >= e.mean_abs_visited, "{e:?}");
    }
    // AMDP's network is not an undelayed q*, and CartPole has no exact one.
    assert!(q_error(&short(Method::Amdp, 600)).is_none());
    let cartpole = TrainConfig { env: "cartpole".into(), r: None, ..short(Method::DelayedQ, 600) };
    assert!(q_error(&cartpole).is_none());
}

/// AMDP with its pending actions as indices (one input a slot) learns the road, writes the
/// code into its config, and its reloaded network evaluates to the same numbers; the
/// default code stays out of a written config, so the runs made before the key keep their
/// hashes.
#[test]
fn amdp_with_index_actions_learns_reloads_and_leaves_the_one_hot_hash_alone() {
    use delayrl::policy::AmdpActions;
    let dir = std::env::temp_dir().join(format!("delayrl-amdp-index-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let random =
        train(&quick(Method::Random, 0), None, &indicatif::ProgressBar::hidden()).unwrap().summary.eval.unwrap();
    let cfg = TrainConfig { amdp_actions: AmdpActions::Index, ..quick(Method::Amdp, 0) };
    let text = toml::to_string(&cfg.resolved().unwrap()).unwrap();
    assert!(text.contains("amdp_actions = \"index\""), "{text}");
    let one_hot = toml::to_string(&quick(Method::Amdp, 0).resolved().unwrap()).unwrap();
    assert!(!one_hot.contains("amdp_actions"), "{one_hot}");
    delayrl::train::RunDir::create(&dir).unwrap().write_config(&cfg.resolved().unwrap()).unwrap();
    let done = train(&cfg, Some(&dir), &indicatif::ProgressBar::hidden()).unwrap();
    let eval = done.summary.eval.unwrap();
    assert!(
        eval.reward_per_step > random.reward_per_step + 2.0,
        "{:.3} per step vs random {:.3}",
        eval.reward_per_step,
        random.reward_per_step
    );
    let (loaded, mut agent) = delayrl::train::load_run(&dir).unwrap();
    assert_eq!(loaded.amdp_actions, AmdpActions::Index);
    let task = loaded.task().unwrap();
    // One input a pending action after the state's features, not one block of |A|.
    assert_eq!(loaded.agent_spec().q_dim(task.as_ref()), task.observation_space().feature_dim() + 3);
    let again = agent.evaluate(&task, &loaded.delay_config(), loaded.final_eval_steps, loaded.final_eval_seed());
    assert_eq!(again.unwrap(), eval);
    let _ = std::fs::remove_dir_all(&dir);
}

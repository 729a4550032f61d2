//! The `results` and `optimum-gap` experiments: sweeps of training runs.

use std::path::Path;

use super::plot::{BarPanel, BarSeries, Bars, method_color, save};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::env::DelayProcess;
use crate::envs;
use crate::error::{Result, config_err};
use crate::policy::Method;
use crate::rng::{Stream, seeded};
use crate::stats::{mean_std, top_k_mean};
use crate::sweep::{Run, RunRow, run_sweep};
use crate::train::TrainConfig;

/// The results tasks, in the paper's figure order.
pub const RESULT_TASKS: [&str; 4] = ["stormy-road", "cartpole", "frozen-lake", "puddle-world"];
/// The three compared methods.
pub const METHODS: [Method; 3] = [Method::Smbs, Method::DelayedQ, Method::Amdp];
/// Methods of the optimum-gap experiment.
pub const GAP_METHODS: [Method; 7] = Method::ALL;
/// The optimum-gap methods that are trained (or solved) as runs of their own.
const GAP_TRAINED: [Method; 4] = [Method::Smbs, Method::Amdp, Method::OptimalAmdp, Method::Random];
/// The optimum-gap methods evaluated on each SMBS run's checkpoint, its `q*` and model, on
/// the same episodes: their gaps to SMBS are then the method alone, not another training run.
const GAP_FROM_SMBS: [Method; 3] = [Method::ExactBelief, Method::DelayedQ, Method::Oblivious];
/// The methods of the reference block: the exact `q*` and the true model.
pub const GAP_TRUE: [Method; 4] = [Method::Smbs, Method::ExactBelief, Method::DelayedQ, Method::Oblivious];
/// The `variant` of the reference block's rows.
pub const TRUE_VARIANT: &str = "exact q*, true model";
/// The mixed cells of the 2×2 ablation {learned, exact} `q*` × {learned, true} model
/// (issue 10 §3), whose diagonal is the learned block and the exact one: the variants of
/// their rows, each SMBS run's checkpoint with one part replaced.
pub const ABLATION_VARIANTS: [&str; 2] = ["learned q*, true model", "exact q*, learned model"];
/// The methods of the ablation.
pub const ABLATION_METHODS: [Method; 2] = [Method::Smbs, Method::DelayedQ];
/// Tasks of the optimum-gap experiment, each at r = 0.1 (ours).
pub const GAP_TASKS: [&str; 2] = ["frozen-lake", "stormy-road"];

fn grid_runs(params: &ScaleParams, env: &str, rs: &[f64], delays: &[usize], methods: &[Method]) -> Result<Vec<Run>> {
    // In grid order, the seed varying fastest; ids read env, d, method, r, seed.
    let mut runs = vec![];
    for &delay in delays {
        for &method in methods {
            for &r in rs {
                for seed in 0..params.seeds {
                    let id = format!("env={env},delay={delay},method={method},r={},seed={seed}", toml::Value::Float(r));
                    let config = super::amdp_tuning::tuned(TrainConfig {
                        env: env.into(),
                        r: Some(r),
                        delay: DelayProcess::Constant(delay),
                        method,
                        seed,
                        fill: super::default_fill(env),
                        ..params.base_for(env)
                    });
                    config.validate().map_err(|e| config_err(&format!("run {id}"), e))?;
                    runs.push(Run { id, config });
                }
            }
        }
    }
    Ok(runs)
}

fn to_rows(experiment: Experiment, rows: Vec<RunRow>) -> Vec<ReproRow> {
    rows.into_iter().map(|r| to_row(experiment, r)).collect()
}

/// A sweep's row as a row of `experiment`.
pub fn to_row(experiment: Experiment, r: RunRow) -> ReproRow {
    ReproRow {
        experiment,
        id: r.id,
        env: r.env,
        r: r.r,
        delay: r.delay,
        method: r.method,
        alpha: r.alpha,
        seed: r.seed,
        steps: r.steps,
        eval_steps: r.eval_steps,
        final_eval_steps: r.final_eval_steps,
        m: r.m,
        fill: r.fill,
        config: r.config,
        variant: String::new(),
        mean_return: r.mean_return,
        std_return: f64::NAN,
        mean_discounted: r.mean_discounted,
        reward_per_step: r.reward_per_step,
        episodes: r.episodes,
        fill_decided: r.fill_decided,
        q_err_max: r.q_err_max,
        q_err_visited: r.q_err_visited,
        q_err_belief: r.q_err_belief,
        q_agree_visited: r.q_agree_visited,
        q_agree_belief: r.q_agree_belief,
        cliff_distance: f64::NAN,
        wall_s: r.wall_s,
    }
}

/// The `r` values a scale runs for `task`.
pub fn task_rs(params: &ScaleParams, task: &str) -> Result<Vec<f64>> {
    Ok(envs::info(task)?.grid.iter().copied().take(params.r_values).collect())
}

/// The results tasks `--tasks` keeps (all of them when it is empty).
pub(super) fn result_tasks(only_tasks: &[String]) -> Vec<&'static str> {
    RESULT_TASKS.iter().copied().filter(|t| only_tasks.is_empty() || only_tasks.iter().any(|o| o == t)).collect()
}

/// The results grid's runs (into `OUT/results/`).
pub fn result_runs(params: &ScaleParams, only_tasks: &[String]) -> Result<Vec<Run>> {
    let mut runs = vec![];
    for task in result_tasks(only_tasks) {
        runs.extend(grid_runs(params, task, &task_rs(params, task)?, &params.delays, &METHODS)?);
    }
    Ok(runs)
}

/// The return-scale runs (into `OUT/return-scale/`): per results task and `r`, the
/// references its equivalence margins are 5% of (docs/design.md §4.5). Random at d = 0
/// (a random policy's return does not depend on the delay). On a tabular task, the optimal
/// AMDP at d = 0 and at each results delay small enough to solve (at most
/// `max_amdp_states` augmented states); on a continuous one, the undelayed `q*` (the
/// oblivious policy at d = 0, trained).
pub fn scale_runs(params: &ScaleParams, only_tasks: &[String]) -> Result<Vec<Run>> {
    let mut runs = vec![];
    for task in result_tasks(only_tasks) {
        let rs = task_rs(params, task)?;
        runs.extend(grid_runs(params, task, &rs, &[0], &[Method::Random])?);
        let base = params.base_for(task);
        match base.task()?.table() {
            Some(table) => {
                let solvable = |d: usize| {
                    (table.n_actions() as f64).powi(d as i32) * table.n_states() as f64 <= base.max_amdp_states as f64
                };
                let delays: Vec<usize> =
                    std::iter::once(0).chain(params.delays.iter().copied().filter(|&d| d > 0 && solvable(d))).collect();
                runs.extend(grid_runs(params, task, &rs, &delays, &[Method::OptimalAmdp])?);
            }
            None => runs.extend(grid_runs(params, task, &rs, &[0], &[Method::Oblivious])?),
        }
    }
    Ok(runs)
}

/// Runs the return-scale references (no figure: the report tabulates them).
pub fn run_scale(params: &ScaleParams, out: &Path, jobs: usize, only_tasks: &[String]) -> Result<Vec<ReproRow>> {
    let runs = scale_runs(params, only_tasks)?;
    let bar = progress(runs.len() as u64, "return-scale");
    let rows = to_rows(Experiment::ReturnScale, run_sweep(&runs, &out.join("return-scale"), jobs, &bar)?);
    bar.finish_and_clear();
    Ok(rows)
}

/// The optimum-gap grid's runs (into `OUT/optimum-gap/`).
pub fn gap_runs(params: &ScaleParams) -> Result<Vec<Run>> {
    let mut runs = vec![];
    for task in GAP_TASKS {
        runs.extend(grid_runs(params, task, &[0.1], &params.gap_delays, &GAP_TRAINED)?);
    }
    Ok(runs)
}

/// Runs the results grid and draws its figure.
pub fn run_results(params: &ScaleParams, out: &Path, jobs: usize, only_tasks: &[String]) -> Result<Vec<ReproRow>> {
    let tasks = result_tasks(only_tasks);
    let runs = result_runs(params, only_tasks)?;
    let bar = progress(runs.len() as u64, "results");
    let rows = to_rows(Experiment::Results, run_sweep(&runs, &out.join("results"), jobs, &bar)?);
    bar.finish_and_clear();
    let mut panels = vec![];
    for &task in &tasks {
        let rs = task_rs(params, task)?;
        let settings: Vec<(f64, usize)> = rs.iter().flat_map(|&r| params.delays.iter().map(move |&d| (r, d))).collect();
        let series = METHODS
            .iter()
            .map(|&m| BarSeries {
                label: m.name().into(),
                color: method_color(m),
                values: settings
                    .iter()
                    .map(|&(r, d)| {
                        let v: Vec<f64> = rows
                            .iter()
                            .filter(|x| x.env == task && x.r == r && x.delay == d && x.method == m)
                            .map(|x| x.mean_return)
                            .collect();
                        (top_k_mean(&v, 4), mean_std(v.clone()).1)
                    })
                    .collect(),
            })
            .collect();
        panels.push(BarPanel {
            title: format!("{task}: mean episode return (top-4 seeds; error bar: std over seeds)"),
            groups: settings.iter().map(|(r, d)| format!("r={r} d={d}")).collect(),
            x_label: "randomness r, delay d".into(),
            y_label: "return".into(),
            series,
        });
    }
    save(&Bars { title: "Results: SMBS vs Delayed-Q vs AMDP".into(), panels }, &out.join("figures").join("results"))?;
    Ok(rows)
}

/// The (task, delay) settings of the optimum-gap rows, in first-appearance order.
pub fn gap_settings(rows: &[ReproRow]) -> Vec<(String, usize)> {
    let mut keys: Vec<(String, usize)> = vec![];
    for x in rows.iter().filter(|x| x.experiment == Experiment::OptimumGap) {
        if !keys.contains(&(x.env.clone(), x.delay)) {
            keys.push((x.env.clone(), x.delay));
        }
    }
    keys
}

/// Per-seed mean discounted returns of one optimum-gap setting and method, in the block
/// `variant` names (empty: the learned one; [`TRUE_VARIANT`]: the exact references).
pub fn gap_values(rows: &[ReproRow], env: &str, d: usize, method: Method, variant: &str) -> Vec<f64> {
    rows.iter()
        .filter(|x| {
            x.experiment == Experiment::OptimumGap
                && x.env == env
                && x.delay == d
                && x.method == method
                && x.variant == variant
        })
        .map(|x| x.mean_discounted)
        .collect()
}

/// Normalised score `(R − R_oblivious) / (R_optimal − R_oblivious)` of discounted returns:
/// 0 is acting on `s_{t−d}` as if it were current, 1 the optimal AMDP. (Normalising by the
/// random policy instead, as before, put every method above 0.95 on Stormy Road, where random
/// is far worse than anything that looks at the state.)
pub fn normalised(r: f64, oblivious: f64, optimal: f64) -> f64 {
    (r - oblivious) / (optimal - oblivious)
}

/// The two ends of the normalised score of a setting in a block: the mean discounted
/// returns of the block's oblivious policy and of the optimal AMDP.
pub fn gap_bounds(rows: &[ReproRow], env: &str, d: usize, variant: &str) -> (f64, f64) {
    let mean = |m: Method, v: &str| mean_std(gap_values(rows, env, d, m, v)).0;
    (mean(Method::Oblivious, variant), mean(Method::OptimalAmdp, ""))
}

/// The rows of the methods evaluated on one SMBS run's checkpoint (`smbs` is its row), and
/// of the reference block with the exact `q*` and the true model, each on the SMBS run's
/// final-evaluation episodes.
fn from_checkpoint(dir: &Path, smbs: &ReproRow) -> Result<Vec<ReproRow>> {
    let (cfg, _) = crate::train::load_run(dir)?;
    let task = cfg.task()?;
    let derived = |method: Method, variant: &str, e: crate::eval::EvalResult| ReproRow {
        id: match variant {
            "" => format!("{}/{method}", smbs.id),
            // `…/delayed-q/exact-q-true-model`: the variant as a slug.
            v => {
                let words: Vec<&str> =
                    v.split(|c: char| !c.is_ascii_alphanumeric()).filter(|w| !w.is_empty()).collect();
                format!("{}/{method}/{}", smbs.id, words.join("-"))
            }
        },
        method,
        variant: variant.into(),
        ..smbs.clone().with_eval(&e)
    };
    let mut rows = vec![];
    // The checkpoint's own q*, with its own model or the true one.
    for (methods, model, variant) in [
        (&GAP_FROM_SMBS[..], cfg.model, ""),
        (&ABLATION_METHODS[..], crate::agent::ModelKind::True, ABLATION_VARIANTS[0]),
    ] {
        for &method in methods {
            let spec = crate::agent::AgentSpec { method, model, ..cfg.agent_spec() };
            let mut agent = crate::agent::Agent::new(task.clone(), spec, &mut seeded(cfg.seed, Stream::Init))?;
            agent.load(dir)?;
            let e = agent.evaluate(&task, &cfg.delay_config(), cfg.final_eval_steps, cfg.final_eval_seed())?;
            rows.push(derived(method, variant, e));
        }
    }
    // Value iteration's q*, with the true model or the checkpoint's.
    let table = task.table().ok_or_else(|| config_err("optimum-gap", format!("{} has no table", cfg.env)))?;
    let exact_q = crate::policy::value_iteration(&table, task.gamma(), 1e-10);
    let true_model = crate::model::TrueModel::new(task.clone());
    let mut learned_model = crate::model::TabularModel::new(table.n_states(), table.n_actions());
    learned_model.load(&dir.join("model.safetensors"))?;
    let spec = crate::policy::PolicySpec {
        delay: cfg.max_delay(),
        smbs: cfg.smbs.clone(),
        max_amdp_states: cfg.max_amdp_states,
        delays: cfg.delay_config(),
        amdp_actions: cfg.amdp_actions,
    };
    let cells: [(&[Method], &dyn crate::model::Model, &str); 2] =
        [(&GAP_TRUE, &true_model, TRUE_VARIANT), (&ABLATION_METHODS, &learned_model, ABLATION_VARIANTS[1])];
    for (methods, model, variant) in cells {
        let learned = || crate::policy::Learned { q: Some(&exact_q), model: Some(model), augmented: None };
        for &method in methods {
            let mut policy = crate::policy::build(method, &spec, task.as_ref())?;
            policy.refresh(learned())?;
            let env = crate::env::Delayed::new(crate::env::wrap(task.clone()), cfg.delay_config())?;
            let mut act =
                |info: &crate::env::AugmentedState, rng: &mut crate::rng::Rng| policy.act(info, learned(), rng);
            let mut fill = crate::eval::no_greedy_fill("the exact references");
            let (steps, seed) = (cfg.final_eval_steps, cfg.final_eval_seed());
            let e = crate::eval::evaluate_env(env, task.gamma(), steps, seed, &mut act, &mut fill)?;
            rows.push(derived(method, variant, e));
        }
    }
    Ok(rows)
}

/// Runs the optimum-gap grid and draws its figure.
pub fn run_gap(params: &ScaleParams, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let runs = gap_runs(params)?;
    let bar = progress(runs.len() as u64, "optimum-gap");
    let mut rows = to_rows(Experiment::OptimumGap, run_sweep(&runs, &out.join("optimum-gap"), jobs, &bar)?);
    bar.finish_and_clear();
    // The other planners on each SMBS checkpoint, and the exact references, on its episodes.
    let smbs: Vec<ReproRow> = rows.iter().filter(|r| r.method == Method::Smbs).cloned().collect();
    let bar = progress(smbs.len() as u64, "optimum-gap checkpoints");
    let dir = out.join("optimum-gap").join("runs");
    let derived: Vec<Vec<ReproRow>> =
        crate::par::map(&smbs, jobs, |r| from_checkpoint(&dir.join(&r.id), r), || bar.inc(1))
            .into_iter()
            .collect::<Result<_>>()?;
    bar.finish_and_clear();
    rows.extend(derived.into_iter().flatten());
    let mut panels = vec![];
    for task in GAP_TASKS {
        let series = GAP_METHODS
            .iter()
            .filter(|m| !matches!(m, Method::Random | Method::OptimalAmdp | Method::Oblivious))
            .map(|&m| BarSeries {
                label: m.name().into(),
                color: method_color(m),
                values: params
                    .gap_delays
                    .iter()
                    .map(|&d| {
                        let (lo, hi) = gap_bounds(&rows, task, d, "");
                        let scores: Vec<f64> =
                            gap_values(&rows, task, d, m, "").into_iter().map(|v| normalised(v, lo, hi)).collect();
                        mean_std(scores)
                    })
                    .collect(),
            })
            .collect();
        panels.push(BarPanel {
            title: format!("{task} (r = 0.1): normalised discounted return, 0 = oblivious, 1 = optimal AMDP"),
            groups: params.gap_delays.iter().map(|d| format!("d={d}")).collect(),
            x_label: "delay d".into(),
            y_label: "normalised score".into(),
            series,
        });
    }
    save(&Bars { title: "Optimum gap (ours)".into(), panels }, &out.join("figures").join("optimum_gap"))?;
    Ok(rows)
}

//! The `delay-robustness` experiment (ours, issue 15): train each method at a constant
//! delay d = 5, then evaluate it under delays that vary around 5 — constant 5, uniform on
//! [3, 7], uniform on [1, 9], and a Markov walk on [1, 9] that starts at 5 and moves with
//! probability 0.2 a step (Delayed-EZ's process; its stationary mean is 5) — all on the
//! observation side with revealed timestamps, so SMBS and Delayed-Q roll exactly the
//! actions sent since the observed state, and AMDP reads them in its 9 padded slots.
//!
//! On the tabular tasks the report also gives each method's gap to the optimal AMDP at the
//! constant d = 5, evaluated by the same protocol (a gap, not a ratio: Stormy Road's
//! returns change sign). The optimum under the random delays
//! themselves is not computed: with in-order delivery the age of the held observation is
//! not Markov in `(s, age, pending)` (it depends on the arrival times still in flight), so
//! its value iteration needs those times in the state (docs/design.md §5).

use std::path::Path;

use super::plot::{BarPanel, BarSeries, Bars, method_color, save};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::env::DelayProcess;
use crate::error::{Result, config_err};
use crate::policy::Method;
use crate::stats::mean_std;
use crate::sweep::{Run, run_sweep};
use crate::train::{TrainConfig, load_run};

/// The tasks and their `r`.
pub const TASKS: [(&str, f64); 3] = [("stormy-road", 0.1), ("frozen-lake", 0.1), ("cartpole", 0.1)];
/// The compared methods.
pub const METHODS: [Method; 3] = [Method::Smbs, Method::DelayedQ, Method::Amdp];
/// The training delay.
pub const TRAIN_DELAY: usize = 5;
/// AMDP's action slots: the largest evaluation delay.
pub const SLOTS: usize = 9;
/// The evaluation delays, by growing variance: `(label, spec)`.
pub const SETTINGS: [(&str, &str); 4] =
    [("d=5", "5"), ("U[3,7]", "uniform:3:7"), ("U[1,9]", "uniform:1:9"), ("Markov[1,9]", "markov:5:0.2:1:9")];

/// The tasks with an exact optimum to normalise by.
pub fn tabular(env: &str) -> bool {
    env != "cartpole"
}

/// Per-seed values of one (task, method, setting), in seed order: the compared statistic
/// (`claims::compared`).
pub fn values(rows: &[ReproRow], env: &str, method: Method, spec: &str) -> Vec<f64> {
    let mut v: Vec<&ReproRow> = rows
        .iter()
        .filter(|x| x.experiment == Experiment::DelayRobustness && x.env == env && x.method == method && x.variant == spec)
        .collect();
    v.sort_by_key(|x| x.seed);
    v.into_iter().map(super::claims::compared).collect()
}

/// The optimal AMDP's compared statistic at the constant training delay (tabular tasks).
pub fn optimum(rows: &[ReproRow], env: &str) -> Option<f64> {
    let v = values(rows, env, Method::OptimalAmdp, SETTINGS[0].1);
    (!v.is_empty()).then(|| mean_std(v).0)
}

/// Trains the grid (cached by config), evaluates every run under every setting, and draws
/// the figure.
pub fn run(params: &ScaleParams, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let mut runs = vec![];
    for (env, r) in TASKS {
        let methods: Vec<Method> =
            METHODS.iter().copied().chain(tabular(env).then_some(Method::OptimalAmdp)).collect();
        for method in methods {
            for seed in 0..if method.learns() { params.seeds } else { 1 } {
                let id = format!("env={env},method={method},seed={seed}");
                let config = TrainConfig {
                    env: env.into(),
                    r: Some(r),
                    delay: DelayProcess::Constant(TRAIN_DELAY),
                    amdp_slots: (method == Method::Amdp).then_some(SLOTS),
                    method,
                    seed,
                    ..params.base()
                };
                config.validate().map_err(|e| config_err(&format!("run {id}"), e))?;
                runs.push(Run { id, config });
            }
        }
    }
    let dir = out.join("delay-robustness");
    let bar = progress(runs.len() as u64, "delay-robust");
    let trained = run_sweep(&runs, &dir, jobs, &bar)?;
    bar.finish_and_clear();
    // Each finished run, evaluated under each setting; the optimal AMDP only at the
    // constant delay it is solved for.
    let jobs_list: Vec<(&crate::sweep::RunRow, &str)> = trained
        .iter()
        .flat_map(|row| {
            let n = if row.method == Method::OptimalAmdp { 1 } else { SETTINGS.len() };
            SETTINGS[..n].iter().map(move |&(_, spec)| (row, spec))
        })
        .collect();
    let bar = progress(jobs_list.len() as u64, "evaluations");
    let rows = crate::par::map(
        &jobs_list,
        jobs,
        |&(row, spec)| -> Result<ReproRow> {
            let (mut cfg, mut agent) = load_run(&dir.join("runs").join(&row.id))?;
            cfg.delay = spec.parse().map_err(|e: String| config_err("delay", e))?;
            let e = agent.evaluate(&cfg.task()?, &cfg.delay_config(), cfg.final_eval_steps, cfg.final_eval_seed())?;
            Ok(ReproRow {
                experiment: Experiment::DelayRobustness,
                id: format!("{},eval={spec}", row.id),
                env: row.env.clone(),
                r: row.r,
                delay: TRAIN_DELAY,
                method: row.method,
                alpha: row.alpha,
                seed: row.seed,
                steps: row.steps,
                eval_steps: row.eval_steps,
                final_eval_steps: row.final_eval_steps,
                m: row.m,
                fill: row.fill.clone(),
                config: row.config.clone(),
                variant: spec.into(),
                mean_return: e.mean_return,
                std_return: f64::NAN,
                mean_discounted: e.mean_discounted,
                reward_per_step: e.reward_per_step,
                episodes: e.episodes,
                cliff_distance: f64::NAN,
            })
        },
        || bar.inc(1),
    )
    .into_iter()
    .collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    figure(&rows, out)?;
    Ok(rows)
}

/// One panel per task: the compared statistic per setting and method, mean ± std over
/// seeds.
fn figure(rows: &[ReproRow], out: &Path) -> Result<()> {
    let panels = TASKS
        .iter()
        .map(|&(env, _)| {
            let series = METHODS
                .iter()
                .map(|&m| BarSeries {
                    label: m.name().into(),
                    color: method_color(m),
                    values: SETTINGS
                        .iter()
                        .map(|&(_, spec)| mean_std(values(rows, env, m, spec)))
                        .collect(),
                })
                .collect();
            let what = if env == "frozen-lake" { "discounted return" } else { "return" };
            BarPanel {
                title: format!("{env}: trained at d = 5, evaluated under random delays ({what})"),
                groups: SETTINGS.iter().map(|(label, _)| label.to_string()).collect(),
                x_label: "evaluation delay".into(),
                y_label: what.into(),
                series,
            }
        })
        .collect();
    save(
        &Bars { title: "Robustness to the delay distribution (ours)".into(), panels },
        &out.join("figures").join("delay_robustness"),
    )
}

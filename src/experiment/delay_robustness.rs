//! The `delay-robustness` experiment (ours, issue 15): train each method at a constant
//! delay d = 5, then evaluate it under delays that vary around 5 — constant 5, uniform on
//! [3, 7], uniform on [1, 9], and a Markov walk on [1, 9] that starts at 5 and moves with
//! probability 0.2 a step (Delayed-EZ's process; its stationary mean is 5) — all on the
//! observation side with revealed timestamps, so SMBS and Delayed-Q roll exactly the
//! actions sent since the observed state, and AMDP reads them in its 9 padded slots.
//!
//! On the tabular tasks the report also gives each method's gap to the optimal policy
//! under the same delay, evaluated by the same protocol (a gap, not a ratio: Stormy Road's
//! returns change sign), where it is computed: at d = 5 (`solve_amdp`) and under U[3, 7]
//! (`solve_random_amdp`, i.i.d. delays). Under U[1, 9] its table would exceed
//! `max_amdp_states`, and the Markov walk is not i.i.d., so those columns have no optimum.

use std::path::Path;

use super::plot::{BarPanel, BarSeries, Bars, method_color, save};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::env::DelayProcess;
use crate::error::{Result, config_err};
use crate::eval::EvalResult;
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
/// The evaluation delays under which the optimal policy is solved (tabular tasks).
pub const SOLVED: [&str; 2] = ["5", "uniform:3:7"];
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
        .filter(|x| {
            x.experiment == Experiment::DelayRobustness && x.env == env && x.method == method && x.variant == spec
        })
        .collect();
    v.sort_by_key(|x| x.seed);
    v.into_iter().map(super::claims::compared).collect()
}

/// The optimal policy's compared statistic under the delay `spec`, where it was solved.
pub fn optimum(rows: &[ReproRow], env: &str, spec: &str) -> Option<f64> {
    let v = values(rows, env, Method::OptimalAmdp, spec);
    (!v.is_empty()).then(|| mean_std(v).0)
}

/// The runs this experiment trains (into `OUT/delay-robustness/`): the learners at d = 5,
/// and the optimal policy under each delay it is solved for.
pub fn runs(params: &ScaleParams) -> Result<Vec<Run>> {
    let mut runs = vec![];
    let parse = |spec: &str| spec.parse::<DelayProcess>().map_err(|e| config_err("delay", e));
    for (env, r) in TASKS {
        // The learners at d = 5, then the optimal policy under each delay it is solved for.
        let mut grid: Vec<(Method, &str, u64)> =
            METHODS.iter().flat_map(|&m| (0..params.seeds).map(move |seed| (m, SETTINGS[0].1, seed))).collect();
        // The tiny scale (the tests') solves d = 5 only: the U[3,7] tables take a minute.
        let solved = if params.scale == super::Scale::Tiny { &SOLVED[..1] } else { &SOLVED[..] };
        if tabular(env) {
            grid.extend(solved.iter().map(|&spec| (Method::OptimalAmdp, spec, 0)));
        }
        for (method, spec, seed) in grid {
            // The first optimal run keeps the id it had before U[3,7] was solved, so its
            // cached directory stays valid.
            let id = match method {
                Method::OptimalAmdp if spec != SETTINGS[0].1 => format!("env={env},method={method},delay={spec}"),
                _ => format!("env={env},method={method},seed={seed}"),
            };
            let config = super::amdp_tuning::tuned(TrainConfig {
                env: env.into(),
                r: Some(r),
                delay: parse(spec)?,
                amdp_slots: (method == Method::Amdp).then_some(SLOTS),
                method,
                seed,
                fill: super::default_fill(env),
                ..params.base_for(env)
            });
            config.validate().map_err(|e| config_err(&format!("run {id}"), e))?;
            runs.push(Run { id, config });
        }
    }
    Ok(runs)
}

/// Trains the grid (cached by config), evaluates every run under every setting, and draws
/// the figure.
pub fn run(params: &ScaleParams, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let parse = |spec: &str| spec.parse::<DelayProcess>().map_err(|e| config_err("delay", e));
    let runs = runs(params)?;
    let dir = out.join("delay-robustness");
    let bar = progress(runs.len() as u64, "delay-robust");
    let trained = run_sweep(&runs, &dir, jobs, &bar)?;
    bar.finish_and_clear();
    // A run's own final evaluation is its row under the delay it was trained at (the same
    // delay, steps and seed): its returns, and on a tabular task the q* error measured on
    // it, come from its summary. Each learner is then loaded once and evaluated under the
    // other settings; the optimal policy has only its own row (loading it would solve its
    // table again).
    let bar = progress(runs.len() as u64, "evaluations");
    let evaluated = crate::par::map(
        &trained,
        jobs,
        |row| -> Result<Vec<ReproRow>> {
            let own_row = |spec: &str| ReproRow {
                experiment: Experiment::DelayRobustness,
                id: format!("{},eval={spec}", row.id),
                delay: TRAIN_DELAY,
                variant: spec.into(),
                ..super::results::to_row(Experiment::DelayRobustness, row.clone())
            };
            // The run's own time goes on its own row, so that a sum over rows counts it once.
            let as_row = |spec: &str, e: EvalResult| ReproRow { wall_s: 0.0, ..own_row(spec).with_eval(&e) };
            if row.method == Method::OptimalAmdp {
                let own = runs.iter().find(|r| r.id == row.id).map(|r| r.config.delay.to_string());
                let own = own.ok_or_else(|| config_err("delay-robustness", format!("no run {}", row.id)))?;
                return Ok(vec![own_row(&own)]);
            }
            let (mut cfg, mut agent) = load_run(&dir.join("runs").join(&row.id))?;
            let task = cfg.task()?;
            let mut rows = vec![own_row(SETTINGS[0].1)];
            for &(_, spec) in &SETTINGS[1..] {
                cfg.delay = parse(spec)?;
                let e = agent.evaluate(&task, &cfg.delay_config(), cfg.final_eval_steps, cfg.final_eval_seed())?;
                rows.push(as_row(spec, e));
            }
            Ok(rows)
        },
        || bar.inc(1),
    );
    let rows: Vec<ReproRow> = evaluated.into_iter().collect::<Result<Vec<_>>>()?.into_iter().flatten().collect();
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
                    values: SETTINGS.iter().map(|&(_, spec)| mean_std(values(rows, env, m, spec))).collect(),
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

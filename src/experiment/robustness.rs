//! `q-robustness`: the paper's robustness figure. On Stormy Road, record consecutive Q
//! snapshots during an SMBS training run, take the last two (a rule fixed before any return
//! is seen: picking the pair whose greedy policies differ most would favour SMBS by
//! construction; Q1 is the one closer to the exact `q*`), and evaluate SMBS and Delayed-Q
//! with each snapshot and the same model (the run's last one).
//!
//! Ours: r = 0.15 and d = 5 (the paper states neither).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::plot::{BarPanel, BarSeries, Bars, Line, LinePanel, Lines, method_color, save, series_color};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::agent::{Agent, Snapshot};
use crate::envs::StormyRoad;
use crate::error::{Result, config_err};
use crate::eval::EvalResult;
use crate::io;
use crate::policy::Method;
use crate::policy::value_iteration;
use crate::rng::{Stream, seeded};
use crate::stats::mean_std;
use crate::train::TrainConfig;
use crate::train::q_error::{QError, evaluate_measuring};

/// Storm strength of the experiment (ours).
pub const R: f64 = 0.15;
/// Delay of the experiment (ours).
pub const DELAY: usize = 5;

/// One seed's outcome, cached as JSON.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct SeedResult {
    /// The layout version ([`FORMAT`](crate::train::FORMAT)) and the fully resolved config
    /// that produced it: the cache is reused for those only.
    #[serde(default)]
    format: u32,
    config: TrainConfig,
    seed: u64,
    q1_step: usize,
    q2_step: usize,
    q1: Vec<Vec<f32>>,
    q2: Vec<Vec<f32>>,
    disagreements: usize,
    /// `(method, "Q1"|"Q2", result, the snapshot's error against the exact q* over the
    /// evaluation's decisions)`.
    evals: Vec<(Method, String, EvalResult, Option<QError>)>,
}

fn greedy(q: &[f32]) -> usize {
    crate::stats::argmax(q)
}

/// The config of one seed's training run.
fn seed_config(params: &ScaleParams, seed: u64) -> Result<TrainConfig> {
    let cfg = TrainConfig {
        env: "stormy-road".into(),
        method: Method::Smbs,
        r: Some(R),
        delay: crate::env::DelayProcess::Constant(DELAY),
        seed,
        ..params.base_for("stormy-road")
    };
    cfg.validate()?;
    cfg.resolved()
}

fn run_seed(params: &ScaleParams, seed: u64) -> Result<SeedResult> {
    let cfg = seed_config(params, seed)?;
    let mut snaps: Vec<(usize, Snapshot, Vec<Vec<f32>>)> = vec![];
    crate::train::train_with(&cfg, None, &indicatif::ProgressBar::hidden(), &mut |step, agent| {
        snaps.push((step, agent.snapshot()?, agent.q_table().expect("Stormy Road is tabular")));
        Ok(())
    })?;
    if snaps.len() < 2 {
        return Err(config_err("steps", "q-robustness needs at least two evaluations (steps >= 2 × eval_every)"));
    }
    let task = cfg.task()?;
    let exact = value_iteration(&task.table().expect("tabular"), task.gamma(), 1e-10);
    let exact = &exact;
    let error = |q: &[Vec<f32>]| -> f64 {
        q.iter()
            .enumerate()
            .flat_map(|(s, row)| row.iter().enumerate().map(move |(a, &v)| (v as f64 - exact.row(s)[a]).powi(2)))
            .sum()
    };
    let disagree = |a: &[Vec<f32>], b: &[Vec<f32>]| a.iter().zip(b).filter(|(x, y)| greedy(x) != greedy(y)).count();
    let errors: Vec<f64> = snaps.iter().map(|(_, _, q)| error(q)).collect();
    let (i1, i2) = chosen_pair(&errors).expect("two snapshots at least");
    let last = &snaps[snaps.len() - 1].1;
    let mut evals = vec![];
    for method in [Method::Smbs, Method::DelayedQ] {
        let spec = crate::agent::AgentSpec { method, ..cfg.agent_spec() };
        let mut agent = Agent::new(task.clone(), spec, &mut seeded(seed, Stream::Init))?;
        for (label, idx) in [("Q1", i1), ("Q2", i2)] {
            agent.restore(last)?;
            agent.restore_q(&snaps[idx].1)?;
            // The same evaluation as `Agent::evaluate`, recording its decisions, so each
            // row carries its snapshot's q* error as a results row does (issue 10 §3).
            let (e, _, error) = evaluate_measuring(
                &mut agent,
                &task,
                &cfg.delay_config(),
                cfg.final_eval_steps,
                seed.wrapping_add(77),
            )?;
            evals.push((method, label.to_string(), e, error));
        }
    }
    Ok(SeedResult {
        format: crate::train::FORMAT,
        config: cfg.clone(),
        seed,
        q1_step: snaps[i1].0,
        q2_step: snaps[i2].0,
        q1: snaps[i1].2.clone(),
        q2: snaps[i2].2.clone(),
        disagreements: disagree(&snaps[i1].2, &snaps[i2].2),
        evals,
    })
}

/// The snapshots compared, `(Q1, Q2)`, from each snapshot's squared error against the
/// exact `q*`: the last two, a rule declared before any return is seen (the pair whose
/// greedy actions disagree most would favour SMBS by construction), Q1 the one with the
/// smaller error (the earlier one on a tie). `None` with fewer than two.
fn chosen_pair(errors: &[f64]) -> Option<(usize, usize)> {
    let k = errors.len().checked_sub(2)?;
    Some(if errors[k + 1] < errors[k] { (k + 1, k) } else { (k, k + 1) })
}

/// Runs (or reloads) every seed and draws the figures.
pub fn run(params: &ScaleParams, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let dir = out.join("q-robustness");
    io::create_dir(&dir)?;
    let results = run_seeds(params, &dir, jobs)?;
    let rows = to_rows(&results)?;
    let figures = out.join("figures");
    let first = results.first().ok_or_else(|| config_err("seeds", "q-robustness needs at least one seed"))?;
    plot_snapshots(first, &figures)?;
    plot_returns(&rows, results.len(), &figures)?;
    Ok(rows)
}

/// Every seed's result, each from its cache in `dir` or run and cached there.
fn run_seeds(params: &ScaleParams, dir: &Path, jobs: usize) -> Result<Vec<SeedResult>> {
    let seeds: Vec<u64> = (0..params.seeds).collect();
    let bar = progress(seeds.len() as u64, "q-robustness");
    // A cached seed is reused only for the config that made it (an unreadable or older
    // cache is redone too, and counted as changed).
    let path = |seed: u64| dir.join(format!("seed{seed}.json"));
    let mut cached: Vec<Option<SeedResult>> = vec![];
    let mut changed = 0;
    for &seed in &seeds {
        let want = seed_config(params, seed)?;
        let found = path(seed).is_file();
        let fresh = found.then(|| io::read_json::<SeedResult>(&path(seed)).ok()).flatten();
        let fresh = fresh.filter(|c| c.config == want && c.format == crate::train::FORMAT);
        changed += (found && fresh.is_none()) as usize;
        cached.push(fresh);
    }
    let pending = cached.iter().filter(|c| c.is_none()).count();
    eprintln!("{}", crate::sweep::cache_line(dir, "seeds", seeds.len(), pending, changed));
    let todo: Vec<(u64, Option<SeedResult>)> = seeds.iter().copied().zip(cached).collect();
    let results = crate::par::map(
        &todo,
        jobs,
        |(seed, cached)| match cached {
            Some(c) => Ok(c.clone()),
            None => run_seed(params, *seed).and_then(|r| io::write_json(&path(*seed), &r).map(|_| r)),
        },
        || bar.inc(1),
    );
    bar.finish_and_clear();
    results.into_iter().collect()
}

/// One row per (seed, method, snapshot) evaluation.
fn to_rows(results: &[SeedResult]) -> Result<Vec<ReproRow>> {
    let mut rows = vec![];
    for r in results {
        let config = r.config.hash()?;
        rows.extend(r.evals.iter().map(|(m, q, e, error)| ReproRow {
            experiment: Experiment::QRobustness,
            id: format!("seed={},method={m},q={q}", r.seed),
            env: "stormy-road".into(),
            r: R,
            delay: DELAY,
            method: *m,
            alpha: if *m == Method::Smbs { 0.01 } else { 0.0 },
            seed: r.seed,
            steps: r.config.steps,
            eval_steps: r.config.eval_steps,
            final_eval_steps: r.config.final_eval_steps,
            m: r.config.smbs.m,
            fill: r.config.fill.to_string(),
            config: config.clone(),
            variant: q.clone(),
            ..ReproRow::default().with_eval(e).with_q_error(error.as_ref())
        }));
    }
    Ok(rows)
}

/// Panels (a) Q1, (b) Q2 and (d) Q1 − Q2 of one seed (the first).
fn plot_snapshots(first: &SeedResult, figures: &Path) -> Result<()> {
    let names = ["hard-left", "mild-left", "mild-right", "hard-right"];
    let xs: Vec<f64> = (0..21).map(|s| StormyRoad::position(s) as f64).collect();
    let lines = |q: &[Vec<f32>], f: &dyn Fn(usize, usize) -> f64| -> Vec<Line> {
        (0..4)
            .map(|a| Line {
                label: names[a].into(),
                color: series_color(a + 1),
                points: (0..q.len()).map(|s| (xs[s], f(s, a))).collect(),
                dashed: false,
            })
            .collect()
    };
    let panel = |title: String, y: &str, l: Vec<Line>| LinePanel {
        title,
        x_label: "position x".into(),
        y_label: y.into(),
        lines: l,
    };
    save(
        &Lines {
            title: format!("Q-robustness on Stormy Road (r = {R}, d = {DELAY}), seed {}", first.seed),
            per_row: 3,
            panels: vec![
                panel(
                    format!("(a) Q1 (step {})", first.q1_step),
                    "Q1(x, a)",
                    lines(&first.q1, &|s, a| first.q1[s][a] as f64),
                ),
                panel(
                    format!("(b) Q2 (step {})", first.q2_step),
                    "Q2(x, a)",
                    lines(&first.q2, &|s, a| first.q2[s][a] as f64),
                ),
                panel(
                    "(d) Q1 − Q2".into(),
                    "difference",
                    lines(&first.q1, &|s, a| (first.q1[s][a] - first.q2[s][a]) as f64),
                ),
            ],
        },
        &figures.join("q_robustness"),
    )
}

/// Panel (c): the mean return with each snapshot over the `seeds` seeds, per method.
fn plot_returns(rows: &[ReproRow], seeds: usize, figures: &Path) -> Result<()> {
    let series = [Method::Smbs, Method::DelayedQ]
        .iter()
        .map(|&m| BarSeries {
            label: m.name().into(),
            color: method_color(m),
            values: ["Q1", "Q2"]
                .iter()
                .map(|&q| mean_std(rows.iter().filter(|r| r.method == m && r.variant == q).map(|r| r.mean_return)))
                .collect(),
        })
        .collect();
    save(
        &Bars {
            title: "(c) Q-robustness: the same model, two consecutive Q snapshots".into(),
            panels: vec![BarPanel {
                title: format!("mean episode return over {seeds} seeds (error bar: std)"),
                groups: vec!["Q1".into(), "Q2".into()],
                x_label: "Q snapshot".into(),
                y_label: "return".into(),
                series,
            }],
        },
        &figures.join("q_robustness_returns"),
    )
}

#[cfg(test)]
mod tests {
    use super::chosen_pair;

    #[test]
    fn the_pair_is_the_last_two_snapshots_whatever_the_others_are() {
        // The first snapshots are the farthest apart and the nearest to q*: neither counts.
        assert_eq!(chosen_pair(&[0.1, 90.0, 5.0, 7.0]), Some((2, 3)));
        // Q1 is the nearer to q* of the two.
        assert_eq!(chosen_pair(&[0.1, 90.0, 7.0, 5.0]), Some((3, 2)));
        assert_eq!(chosen_pair(&[4.0, 4.0]), Some((0, 1)));
        assert_eq!(chosen_pair(&[1.0]), None);
    }
}

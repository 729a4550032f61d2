//! The `amdp-tuning` experiment (issue 10 §3, ours): a small sweep of AMDP's Double DQN
//! settings per results task, so that the reproduction compares SMBS with a tuned baseline,
//! not with AMDP at settings chosen for another method.
//!
//! Each results task is tuned at one setting: its grid's middle `r` (`rs[len.min(2) / 2]`:
//! the second of two, the only one of one) at the scale's first delay, with the scale's
//! budget and `min(seeds, 3)` seeds of their own (from [`SEED_BASE`]): the results' seeds
//! would make the check test the very runs the choice is then judged on.
//! The candidates are the learning rate × the hidden width, with the pending actions
//! one-hot and the protocol's update schedule (an update every `train_freq` = 4 steps,
//! Polyak τ = 0.005); then each task's declared setting with one thing changed, so each
//! is compared at the task's own rate and width: the pending actions as indices
//! ([`AmdpActions::Index`]), an update every step, and two other target networks (Polyak
//! τ = 0.05, and a hard copy every 1,000 updates). The results use the per-task setting declared in [`DECLARED`], chosen from
//! a paper-scale run of this sweep; the report checks the declaration against the sweep
//! that ran with it (the declared setting is the best, or not significantly below it by
//! Welch's t-test at the claims' level), so a stale choice shows.

use std::fmt::Write;
use std::path::Path;

use super::claims::{LEVEL, compared};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::env::DelayProcess;
use crate::error::{Result, config_err};
use crate::policy::{AmdpActions, Method};
use crate::q::TargetUpdate;
use crate::stats::{mean_std, welch};
use crate::sweep::{Run, RunRow, run_sweep};
use crate::train::TrainConfig;

/// The tuning runs' first seed, far from the results' `0..seeds`.
pub const SEED_BASE: u64 = 1_000;

/// A candidate setting: the Adam learning rate, the width of both hidden layers, the code
/// of the pending actions, and optionally an update schedule other than the protocol's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Units in each of the two hidden layers.
    pub width: usize,
    /// How the network reads the pending actions.
    pub actions: AmdpActions,
    /// Environment steps between updates; `None` keeps the scale's (`train_freq`).
    pub train_freq: Option<usize>,
    /// The target network's schedule; `None` keeps the protocol's (Polyak τ = 0.005).
    pub target: Option<TargetUpdate>,
}

impl Candidate {
    /// A candidate with the pending actions one-hot and the protocol's schedule.
    const fn one_hot(learning_rate: f64, width: usize) -> Self {
        Self { learning_rate, width, actions: AmdpActions::OneHot, train_freq: None, target: None }
    }

    /// The label of its rows (`variant`) and of the report's table; a candidate with the
    /// one-hot code and the protocol's schedule keeps the label it had before either was a
    /// candidate's.
    pub fn label(&self) -> String {
        let mut label = format!("lr {:e}, 2×{}", self.learning_rate, self.width);
        for (words, _) in self.departures() {
            let _ = write!(label, ", {words}");
        }
        label
    }

    /// The run id's part after the task's; the runs of a candidate with the one-hot code and
    /// the protocol's schedule keep the ids (and cached directories) they had before.
    fn id_part(&self) -> String {
        let mut id = format!("lr={},width={}", toml::Value::Float(self.learning_rate), self.width);
        for (_, key) in self.departures() {
            let _ = write!(id, ",{key}");
        }
        id
    }

    /// What the candidate changes beyond its rate and width, each as `(the label's words,
    /// the id's key=value)`: the one place both are spelt, so the two cannot drift apart.
    fn departures(&self) -> Vec<(String, String)> {
        let mut out = vec![];
        if self.actions != AmdpActions::OneHot {
            let name = self.actions.name();
            out.push((format!("{name} actions"), format!("actions={name}")));
        }
        if let Some(f) = self.train_freq {
            let words = if f == 1 { "an update every step".to_string() } else { format!("an update every {f} steps") };
            out.push((words, format!("train_freq={f}")));
        }
        match self.target {
            None => {}
            Some(TargetUpdate::Polyak { tau }) => {
                out.push((format!("target τ {tau}"), format!("target=polyak:{}", toml::Value::Float(tau))));
            }
            Some(TargetUpdate::Hard { every }) => {
                out.push((format!("target copied every {every} updates"), format!("target=hard:{every}")));
            }
        }
        out
    }

    fn apply(&self, config: &mut TrainConfig) {
        config.ddqn.learning_rate = self.learning_rate;
        config.ddqn.hidden = vec![self.width; 2];
        config.amdp_actions = self.actions;
        if let Some(f) = self.train_freq {
            config.ddqn.train_freq = f;
        }
        if let Some(t) = self.target {
            config.ddqn.target_update = t;
        }
    }
}

/// The sweep: learning rates {2.5e-4, 5e-4 (the DDQN default), 1e-3} × widths {64 (the
/// paper's), 128}, and 2e-3 at 64, the rate Puddle World's `q*` needs
/// ([`super::q_learning_rate`]), so that AMDP may have it too. 256 units made a Stormy Road
/// run at d = 5 ten times slower than 64 (677 against 7,000 steps/s), too slow for a sweep
/// that runs with every reproduction.
pub const CANDIDATES: [Candidate; 7] = [
    Candidate::one_hot(2.5e-4, 64),
    Candidate::one_hot(5e-4, 64),
    Candidate::one_hot(1e-3, 64),
    Candidate::one_hot(2.5e-4, 128),
    Candidate::one_hot(5e-4, 128),
    Candidate::one_hot(1e-3, 128),
    Candidate::one_hot(2e-3, 64),
];

/// The update schedules tried at each declared setting besides the protocol's: an update
/// every step (4 times the updates of `train_freq` 4), a target that follows 10 times
/// faster (Polyak τ = 0.05), and a hard copy every 1,000 updates (Derman et al.'s Atari
/// schedule; about 4,000 steps at `train_freq` 4).
pub const SCHEDULES: [(Option<usize>, Option<TargetUpdate>); 3] = [
    (Some(1), None),
    (None, Some(TargetUpdate::Polyak { tau: 0.05 })),
    (None, Some(TargetUpdate::Hard { every: 1_000 })),
];

/// `env`'s candidates: [`CANDIDATES`], then its declared setting with one thing changed:
/// the pending actions in the other code, then each of [`SCHEDULES`] (none for a task
/// without a declaration). Each counts in the declaration's check like any candidate: if
/// one is significantly better, the declaration is reported stale.
pub fn candidates(env: &str) -> Vec<Candidate> {
    let mut all = CANDIDATES.to_vec();
    if let Some(c) = declared(env) {
        let other = match c.actions {
            AmdpActions::OneHot => AmdpActions::Index,
            AmdpActions::Index => AmdpActions::OneHot,
        };
        let variants =
            std::iter::once(Candidate { actions: other, ..c }).chain(SCHEDULES.iter().map(|&(train_freq, target)| {
                Candidate { train_freq: train_freq.or(c.train_freq), target: target.or(c.target), ..c }
            }));
        for v in variants {
            if !all.contains(&v) {
                all.push(v);
            }
        }
    }
    all
}

/// The setting AMDP trains with in the reproduction, per results task, from the sweep at
/// paper scale on 2026-12-16 (docs/design.md §5.40 has its numbers): CartPole's best by far
/// (500 in 3 of 3 seeds against 140 at the default), Stormy Road's best mean, and on Frozen
/// Lake, where all six candidates score 0.68–0.72, the cheaper of the two best. Puddle World
/// takes its best mean from the sweep of 2026-12-17, after its Q-networks read a tile code
/// (lr 5e-4 at 2×128: −348 ± 479 over 3 seeds; every candidate −1,028 to −348, none
/// significantly apart).
pub const DECLARED: [(&str, Candidate); 4] = [
    ("stormy-road", Candidate::one_hot(2.5e-4, 128)),
    ("cartpole", Candidate::one_hot(1e-3, 128)),
    ("frozen-lake", Candidate::one_hot(2.5e-4, 64)),
    ("puddle-world", Candidate::one_hot(5e-4, 128)),
];

/// The declared setting of `env`, if it is a results task.
pub fn declared(env: &str) -> Option<Candidate> {
    DECLARED.iter().find(|(e, _)| *e == env).map(|(_, c)| *c)
}

/// `config` with AMDP's declared setting for its task; other methods unchanged.
pub fn tuned(mut config: TrainConfig) -> TrainConfig {
    if config.method == Method::Amdp
        && let Some(c) = declared(&config.env)
    {
        c.apply(&mut config);
    }
    config
}

/// The `(r, d)` a task is tuned at under `params`.
fn setting(params: &ScaleParams, env: &str) -> Result<(f64, usize)> {
    let rs = super::results::task_rs(params, env)?;
    let r = rs[rs.len().min(2) / 2];
    let d = *params.delays.first().ok_or_else(|| config_err("delays", "the scale has no delay"))?;
    Ok((r, d))
}

/// The sweep's runs (into `OUT/amdp-tuning/`), candidate by candidate, the seed fastest,
/// each with its candidate. A candidate whose config equals an earlier one's under
/// `params` (an update every step when the scale's `train_freq` is 1) is not run twice.
fn candidate_runs(params: &ScaleParams, only_tasks: &[String]) -> Result<Vec<(Candidate, Run)>> {
    let mut runs: Vec<(Candidate, Run)> = vec![];
    for env in super::results::result_tasks(only_tasks) {
        let (r, d) = setting(params, env)?;
        for c in candidates(env) {
            for seed in (0..params.seeds.min(3)).map(|k| SEED_BASE + k) {
                let id = format!("env={env},delay={d},r={},{},seed={seed}", toml::Value::Float(r), c.id_part());
                let mut config = TrainConfig {
                    env: env.into(),
                    r: Some(r),
                    delay: DelayProcess::Constant(d),
                    method: Method::Amdp,
                    seed,
                    fill: super::default_fill(env),
                    ..params.base_for(env)
                };
                c.apply(&mut config);
                if runs.iter().any(|(_, run)| run.config == config) {
                    continue;
                }
                config.validate().map_err(|e| config_err(&format!("run {id}"), e))?;
                runs.push((c, Run { id, config }));
            }
        }
    }
    Ok(runs)
}

/// The sweep's runs (into `OUT/amdp-tuning/`), candidate by candidate, the seed fastest.
pub fn runs(params: &ScaleParams, only_tasks: &[String]) -> Result<Vec<Run>> {
    Ok(candidate_runs(params, only_tasks)?.into_iter().map(|(_, run)| run).collect())
}

/// Runs the sweep; each row's `variant` is its candidate's label.
pub fn run(params: &ScaleParams, out: &Path, jobs: usize, only_tasks: &[String]) -> Result<Vec<ReproRow>> {
    let (candidates, runs): (Vec<Candidate>, Vec<Run>) = candidate_runs(params, only_tasks)?.into_iter().unzip();
    let bar = progress(runs.len() as u64, "amdp-tuning");
    let rows: Vec<RunRow> = run_sweep(&runs, &out.join("amdp-tuning"), jobs, &bar)?;
    bar.finish_and_clear();
    // By id: a run that failed has no row, so the rows need not line up with the runs.
    Ok(rows
        .into_iter()
        .map(|row| {
            let candidate = runs.iter().position(|run| run.id == row.id).map(|i| candidates[i]);
            let mut r = super::results::to_row(Experiment::AmdpTuning, row);
            r.variant = candidate.as_ref().map_or_else(String::new, Candidate::label);
            r
        })
        .collect())
}

/// What the sweep says of a task's declared setting.
#[derive(Clone, Debug, PartialEq)]
pub enum Check {
    /// The declared candidate has the best mean.
    Best,
    /// Another has a higher mean, but not significantly (Welch's p at [`LEVEL`]).
    NotBelow {
        /// The best candidate's label.
        best: String,
        /// Welch's two-sided p of the best against the declared.
        p: f64,
    },
    /// The declared candidate is significantly below the best: the declaration is stale.
    Below {
        /// The best candidate's label.
        best: String,
        /// Welch's two-sided p of the best against the declared.
        p: f64,
    },
    /// Too few seeds to test (fewer than 2 in the declared or the best candidate).
    Untested {
        /// The best candidate's label.
        best: String,
    },
    /// The declared candidate has no rows (its runs failed, or it is not a candidate).
    Missing {
        /// The best candidate's label.
        best: String,
    },
}

/// The compared statistic per candidate label for `env`, in [`candidates`] order.
fn values(rows: &[ReproRow], env: &str) -> Vec<(String, Vec<f64>)> {
    candidates(env)
        .iter()
        .map(|c| {
            let label = c.label();
            let v = rows
                .iter()
                .filter(|x| x.experiment == Experiment::AmdpTuning && x.env == env && x.variant == label)
                .map(compared)
                .collect();
            (label, v)
        })
        .filter(|(_, v): &(String, Vec<f64>)| !v.is_empty())
        .collect()
}

/// Checks `env`'s declared setting against the sweep's rows; `None` if the sweep did not
/// run for it.
pub fn check(rows: &[ReproRow], env: &str) -> Option<Check> {
    let values = values(rows, env);
    let declared = declared(env)?.label();
    let mean = |v: &[f64]| mean_std(v.iter().copied()).0;
    let best = values.iter().max_by(|a, b| mean(&a.1).total_cmp(&mean(&b.1)))?;
    let best_label = best.0.clone();
    let Some(own) = values.iter().find(|(l, _)| *l == declared) else {
        return Some(Check::Missing { best: best_label });
    };
    if mean(&own.1) >= mean(&best.1) {
        return Some(Check::Best);
    }
    if own.1.len() < 2 || best.1.len() < 2 {
        return Some(Check::Untested { best: best_label });
    }
    // Two constant samples with different means: Welch has no variance to test with, but
    // the declared setting is below the best in every seed.
    Some(match welch(&best.1, &own.1) {
        None => Check::Below { best: best_label, p: 0.0 },
        Some(t) if t.p < LEVEL => Check::Below { best: best_label, p: t.p },
        Some(t) => Check::NotBelow { best: best_label, p: t.p },
    })
}

/// The report's section: per task, each candidate's compared statistic (mean ± std over
/// seeds), the declared one marked, and the check.
pub fn section(w: &mut String, rows: &[ReproRow]) {
    let tasks: Vec<&str> =
        super::results::RESULT_TASKS.iter().copied().filter(|t| !values(rows, t).is_empty()).collect();
    if tasks.is_empty() {
        return;
    }
    let _ = writeln!(w, "## AMDP tuning (ours)\n");
    let _ = writeln!(
        w,
        "AMDP's Double DQN at each candidate learning rate × hidden width with the pending actions one-hot and the protocol's update schedule (an update every `train_freq` steps, Polyak τ = 0.005), and at the declared setting with one thing changed: the actions as indices ((a + 1) / |A| in one input a slot), an update every step, or another target network (τ = 0.05, or a hard copy every 1,000 updates); per results task at its middle `r` and the first delay, with this scale's budget; the statistic is the one the task's claims compare (the discounted return on Frozen Lake, the return elsewhere), mean ± std over seeds. The results train AMDP with the setting marked **declared**, chosen from a paper-scale run of this sweep; the check says whether this run agrees (the declared setting is the best, or not significantly below it by Welch's t-test at {LEVEL}).\n"
    );
    let _ = writeln!(w, "| task | r | d | candidate | statistic | seeds |");
    let _ = writeln!(w, "|---|---|---|---|---|---|");
    for &env in &tasks {
        let declared = declared(env).map(|c| c.label());
        let any = rows.iter().find(|x| x.experiment == Experiment::AmdpTuning && x.env == env);
        let (r, d) = any.map_or((f64::NAN, 0), |x| (x.r, x.delay));
        for (label, v) in values(rows, env) {
            let (m, s) = mean_std(v.iter().copied());
            let mark = if declared.as_deref() == Some(label.as_str()) { " (**declared**)" } else { "" };
            let _ = writeln!(w, "| {env} | {r} | {d} | {label}{mark} | {m:.3} ± {s:.3} | {} |", v.len());
        }
    }
    let _ = writeln!(w);
    for &env in &tasks {
        let text = match check(rows, env) {
            Some(Check::Best) => "the declared setting has the best mean".to_string(),
            Some(Check::NotBelow { best, p }) => format!("{best} has a higher mean, not significantly (p = {p:.3})"),
            Some(Check::Below { best, p }) => {
                format!("the declared setting is significantly below {best} (p = {p:.3}): the declaration is stale")
            }
            Some(Check::Untested { best }) => format!("{best} has the best mean; too few seeds to test"),
            Some(Check::Missing { best }) => {
                format!("the declared setting has no finished runs; {best} has the best mean")
            }
            None => "not checked".to_string(),
        };
        let _ = writeln!(w, "- {env}: {text}.");
    }
    let _ = writeln!(w);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(env: &str, c: Candidate, v: f64) -> ReproRow {
        ReproRow {
            experiment: Experiment::AmdpTuning,
            id: String::new(),
            env: env.into(),
            r: 0.2,
            delay: 5,
            method: Method::Amdp,
            alpha: 0.01,
            seed: 0,
            steps: 100,
            eval_steps: 10,
            final_eval_steps: 10,
            m: 8,
            fill: "greedy".into(),
            config: "0".into(),
            variant: c.label(),
            mean_return: v,
            mean_discounted: v,
            reward_per_step: 0.0,
            episodes: 10,
            ..ReproRow::default()
        }
    }

    #[test]
    fn the_check_flags_a_declared_setting_significantly_below_the_best() {
        let own = declared("cartpole").unwrap();
        let other = *CANDIDATES.iter().find(|c| **c != own).unwrap();
        let mut rows: Vec<ReproRow> = [100.0, 101.0, 99.0].iter().map(|&v| row("cartpole", own, v)).collect();
        rows.extend([200.0, 201.0, 199.0].iter().map(|&v| row("cartpole", other, v)));
        assert!(matches!(check(&rows, "cartpole"), Some(Check::Below { .. })));
        // Overlapping noise: a higher mean that is not significant.
        let mut noisy: Vec<ReproRow> = [100.0, 150.0, 50.0].iter().map(|&v| row("cartpole", own, v)).collect();
        noisy.extend([110.0, 160.0, 60.0].iter().map(|&v| row("cartpole", other, v)));
        assert!(matches!(check(&noisy, "cartpole"), Some(Check::NotBelow { .. })));
        // The declared one best.
        let best: Vec<ReproRow> = [(own, 5.0), (other, 1.0)].iter().map(|&(c, v)| row("cartpole", c, v)).collect();
        assert_eq!(check(&best, "cartpole"), Some(Check::Best));
        assert_eq!(check(&best, "frozen-lake"), None);
        // One seed each: nothing to test with.
        let single: Vec<ReproRow> = [(own, 1.0), (other, 5.0)].iter().map(|&(c, v)| row("cartpole", c, v)).collect();
        assert!(matches!(check(&single, "cartpole"), Some(Check::Untested { .. })));
        // Constant samples, the declared below in every seed: below, though Welch has no variance.
        let constant: Vec<ReproRow> =
            [(own, 1.0), (own, 1.0), (other, 5.0), (other, 5.0)].iter().map(|&(c, v)| row("cartpole", c, v)).collect();
        assert!(matches!(check(&constant, "cartpole"), Some(Check::Below { .. })));
        // The declared setting's runs are missing.
        let missing: Vec<ReproRow> = [(other, 5.0), (other, 4.0)].iter().map(|&(c, v)| row("cartpole", c, v)).collect();
        assert!(matches!(check(&missing, "cartpole"), Some(Check::Missing { .. })));
    }

    #[test]
    fn only_amdp_takes_the_declared_setting() {
        let base = TrainConfig { env: "cartpole".into(), method: Method::Smbs, ..TrainConfig::default() };
        assert_eq!(tuned(base.clone()).ddqn, base.ddqn);
        let amdp = tuned(TrainConfig { method: Method::Amdp, ..base });
        let c = declared("cartpole").unwrap();
        assert_eq!((amdp.ddqn.learning_rate, amdp.ddqn.hidden), (c.learning_rate, vec![c.width; 2]));
        assert_eq!(amdp.amdp_actions, AmdpActions::OneHot);
    }

    #[test]
    fn each_task_also_tries_its_declared_setting_with_index_actions_under_its_own_ids() {
        let params = ScaleParams::of(super::super::Scale::Tiny);
        let runs = candidate_runs(&params, &["cartpole".into()]).unwrap();
        let per_seed = params.seeds.min(3) as usize;
        assert_eq!(runs.len(), (CANDIDATES.len() + 1 + SCHEDULES.len()) * per_seed);
        let index: Vec<&(Candidate, Run)> =
            runs.iter().filter(|(_, r)| r.config.amdp_actions == AmdpActions::Index).collect();
        assert_eq!(index.len(), per_seed);
        let own = declared("cartpole").unwrap();
        for (c, run) in index {
            assert_eq!(*c, Candidate { actions: AmdpActions::Index, ..own });
            assert!(run.id.contains(",actions=index,"), "{}", run.id);
            // The network reads one input a slot: fewer inputs than the one-hot runs'.
            let task = run.config.task().unwrap();
            let spec = run.config.agent_spec();
            assert_eq!(spec.q_dim(task.as_ref()), 4 + run.config.slots());
        }
        // The one-hot runs keep the ids and labels they had before the code was a candidate's.
        let (_, one_hot) = runs.iter().find(|(_, r)| r.config.amdp_actions == AmdpActions::OneHot).unwrap();
        assert!(!one_hot.id.contains("actions"), "{}", one_hot.id);
        assert_eq!(CANDIDATES[0].label(), "lr 2.5e-4, 2×64");
        assert!(Candidate { actions: AmdpActions::Index, ..own }.label().ends_with(", index actions"));
    }

    #[test]
    fn the_declared_setting_is_also_tried_with_each_other_schedule_and_only_that_changed() {
        let params = ScaleParams::of(super::super::Scale::Tiny);
        let runs = candidate_runs(&params, &["stormy-road".into()]).unwrap();
        let own = declared("stormy-road").unwrap();
        let base = runs.iter().find(|(c, _)| *c == own).map(|(_, r)| r.config.clone()).unwrap();
        let protocol = base.ddqn.clone();
        assert_eq!((protocol.train_freq, protocol.target_update), (4, TargetUpdate::Polyak { tau: 0.005 }));
        for (train_freq, target) in SCHEDULES {
            let c = Candidate { train_freq, target, ..own };
            let mine: Vec<&Run> = runs.iter().filter(|(k, _)| *k == c).map(|(_, r)| r).collect();
            assert_eq!(mine.len(), params.seeds.min(3) as usize, "{}", c.label());
            for run in mine {
                // Only the schedule differs from the declared run of the same seed.
                let declared_run = &runs.iter().find(|(k, r)| *k == own && r.config.seed == run.config.seed).unwrap().1;
                let mut expect = declared_run.config.clone();
                expect.ddqn.train_freq = train_freq.unwrap_or(protocol.train_freq);
                expect.ddqn.target_update = target.unwrap_or(protocol.target_update);
                assert_eq!(run.config, expect, "{}", run.id);
                assert!(run.id.contains(&c.id_part()) && run.id != declared_run.id, "{}", run.id);
            }
        }
        // Distinct ids, and a schedule equal to the scale's is not run twice.
        let mut ids: Vec<&str> = runs.iter().map(|(_, r)| r.id.as_str()).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), runs.len());
        let every_step = ScaleParams { train_freq: 1, ..params };
        let fewer = candidate_runs(&every_step, &["stormy-road".into()]).unwrap();
        assert_eq!(fewer.len(), runs.len() - params.seeds.min(3) as usize);
    }
}

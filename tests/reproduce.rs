//! `reproduce`: every file at tiny scale, and verdicts computed from the data.

mod common;

use delayrl::experiment::{Experiment, ReproOptions, ReproRow, Scale, Verdict, claims, read_rows, reproduce};
use delayrl::policy::Method;

#[test]
fn tiny_reproduce_writes_every_file_well_formed() {
    let out = std::env::temp_dir().join(format!("delayrl-repro-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let found = reproduce(&ReproOptions::new(Scale::Tiny, &out)).unwrap();
    assert_eq!(found.len(), 18);
    let rows = read_rows(&out.join("runs.csv")).unwrap();
    for exp in [
        Experiment::Results,
        Experiment::ReturnScale,
        Experiment::AmdpTuning,
        Experiment::QRobustness,
        Experiment::CliffPaths,
        Experiment::CliffRisk,
        Experiment::OptimumGap,
        Experiment::DelayRobustness,
    ] {
        assert!(rows.iter().any(|r| r.experiment == exp), "no {exp} rows");
    }
    // Each Cliff setting's row is in one experiment, by its slip (see src/experiment/cliff.rs).
    let cliff_of = |slip: f64| if slip == 0.05 { Experiment::CliffRisk } else { Experiment::CliffPaths };
    assert!(rows.iter().filter(|r| r.env == "cliff").all(|r| r.experiment == cliff_of(r.r)));
    // Every q-robustness row carries its snapshot's q* error (only its presence and range
    // are checked: Q1 is the nearer in squared error over all states, which says nothing
    // of these weighted means).
    let rob: Vec<&ReproRow> = rows.iter().filter(|r| r.experiment == Experiment::QRobustness).collect();
    assert!(!rob.is_empty());
    for r in &rob {
        assert!(r.q_err_max >= r.q_err_visited && r.q_err_visited >= 0.0, "{}", r.id);
        assert!((0.0..=1.0).contains(&r.q_agree_visited) && (0.0..=1.0).contains(&r.q_agree_belief), "{}", r.id);
        assert!(r.q_err_belief.is_finite(), "{}", r.id);
    }
    // 4 tasks × 1 r × 1 d × 3 methods × 2 seeds.
    assert_eq!(rows.iter().filter(|r| r.experiment == Experiment::Results).count(), 24);
    // 4 tasks × (7 one-hot candidates + the declared one with index actions and with each
    // of 3 other update schedules) × 2 seeds, each row named by its candidate, and the
    // results' AMDP runs trained with the declared setting, not the DDQN default.
    let tuning: Vec<&ReproRow> = rows.iter().filter(|r| r.experiment == Experiment::AmdpTuning).collect();
    use delayrl::experiment::amdp_tuning::{CANDIDATES, SCHEDULES};
    let per_task = CANDIDATES.len() + 1 + SCHEDULES.len();
    assert_eq!(tuning.len(), 4 * per_task * 2);
    assert_eq!(tuning.iter().filter(|r| r.variant.ends_with(", index actions")).count(), 4 * 2);
    assert_eq!(tuning.iter().filter(|r| r.variant.ends_with(", an update every step")).count(), 4 * 2);
    assert_eq!(tuning.iter().filter(|r| r.variant.contains(", target ")).count(), 4 * 2 * 2);
    assert!(tuning.iter().all(|r| r.method == Method::Amdp && r.variant.starts_with("lr ")));
    // Every AMDP run the reproduction trains outside the sweep takes its task's declared
    // setting; the sweep's own runs use seeds apart from the results'.
    let mut amdp_runs = 0;
    for exp in ["results", "optimum-gap", "delay-robustness", "amdp-tuning"] {
        for entry in std::fs::read_dir(out.join(exp).join("runs")).unwrap() {
            let dir = entry.unwrap().path();
            let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
            let cfg: delayrl::train::TrainConfig = toml::from_str(&text).unwrap();
            if cfg.method != Method::Amdp {
                continue;
            }
            if exp == "amdp-tuning" {
                assert!(cfg.seed >= delayrl::experiment::amdp_tuning::SEED_BASE, "{}", dir.display());
                continue;
            }
            let c = delayrl::experiment::amdp_tuning::declared(&cfg.env).unwrap();
            let got = (cfg.ddqn.learning_rate, cfg.ddqn.hidden.clone(), cfg.amdp_actions);
            assert_eq!(got, (c.learning_rate, vec![c.width; 2], c.actions), "{}", dir.display());
            // The protocol's schedule unless the declaration names another.
            let protocol = delayrl::q::DdqnConfig::default().target_update;
            assert_eq!(cfg.ddqn.target_update, c.target.unwrap_or(protocol), "{}", dir.display());
            let scale_freq = delayrl::experiment::ScaleParams::of(Scale::Tiny).train_freq;
            assert_eq!(cfg.ddqn.train_freq, c.train_freq.unwrap_or(scale_freq), "{}", dir.display());
            amdp_runs += 1;
        }
    }
    // 8 in the results, 4 in the optimum gap, 6 in delay robustness.
    assert_eq!(amdp_runs, 18);
    // 3 tasks × 3 methods × 2 seeds × 4 evaluation delays, and the optimal AMDP once per
    // tabular task.
    assert_eq!(rows.iter().filter(|r| r.experiment == Experiment::DelayRobustness).count(), 74);
    // A tabular run's q* error rides on its own final evaluation, the constant d = 5 row,
    // and on no row evaluated under another delay (a different visited distribution).
    for r in rows.iter().filter(|r| r.experiment == Experiment::DelayRobustness && r.method != Method::OptimalAmdp) {
        let tabular = r.env != "cartpole" && r.method != Method::Amdp; // AMDP learns no undelayed q*
        let own = r.variant == "5";
        assert_eq!(r.q_err_visited.is_finite(), tabular && own, "{} {}", r.id, r.q_err_visited);
    }
    // The optimum gap trains SMBS, AMDP, the optimal AMDP and random only; the exact belief,
    // Delayed-Q and the oblivious policy are each SMBS run's checkpoint, evaluated again (the
    // same config, so the same q*, model and episodes), and the exact block repeats the
    // planners with the exact q* and the true model.
    let trained: Vec<String> = std::fs::read_dir(out.join("optimum-gap").join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(
        trained
            .iter()
            .all(|id| ["smbs", "amdp", "optimal-amdp", "random"].iter().any(|m| id.contains(&format!("method={m},")))),
        "{trained:?}"
    );
    let gap: Vec<&ReproRow> = rows.iter().filter(|r| r.experiment == Experiment::OptimumGap).collect();
    for smbs in gap.iter().filter(|r| r.method == Method::Smbs && r.variant.is_empty()) {
        for (m, variant) in [
            (Method::ExactBelief, ""),
            (Method::DelayedQ, ""),
            (Method::Oblivious, ""),
            (Method::Smbs, "exact q*, true model"),
            (Method::ExactBelief, "exact q*, true model"),
            (Method::Smbs, "learned q*, true model"),
            (Method::DelayedQ, "exact q*, learned model"),
        ] {
            let twin = gap
                .iter()
                .find(|r| r.method == m && r.variant == variant && r.id.starts_with(&format!("{}/", smbs.id)));
            let twin = twin.unwrap_or_else(|| panic!("no {m} ({variant}) row from {}", smbs.id));
            assert_eq!((twin.config.as_str(), twin.seed, twin.delay), (smbs.config.as_str(), smbs.seed, smbs.delay));
        }
    }
    assert!(rows.iter().all(|r| r.mean_return.is_finite() && r.episodes >= 1));
    for fig in [
        "results",
        "q_robustness",
        "q_robustness_returns",
        "cliff_paths",
        "cliff_risk",
        "optimum_gap",
        "delay_robustness",
    ] {
        let png = std::fs::read(out.join("figures").join(format!("{fig}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{fig}.png is a PNG");
        assert!(png.len() > 5_000, "{fig}.png has content");
        let svg = std::fs::read_to_string(out.join("figures").join(format!("{fig}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("</svg>") && svg.contains("<text"), "{fig}.svg has text");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "## Claims and verdicts",
        "### How the verdicts are computed",
        "Holm–Bonferroni",
        "Scale**: Tiny",
        "Wall time",
        "![results](figures/results.png)",
        "## Cliff",
        "## Optimum gap",
        "## AMDP tuning (ours)",
        "(**declared**)",
    ] {
        assert!(report.contains(needle), "report lacks {needle}");
    }
    // Rerunning resumes: nothing is retrained (no cached file is rewritten) and the rows
    // are identical.
    let cached = common::cache_mtimes(&out);
    assert!(cached.len() > 40, "summaries, checkpoints and caches: {}", cached.len());
    // The first invocation is recorded as fresh and finished; the report says so.
    let ledger = |out: &std::path::Path| -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(out.join("invocations.jsonl")).unwrap();
        text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    };
    let first = ledger(&out);
    assert_eq!(first.len(), 1);
    assert_eq!(first[0]["fresh"], true);
    assert!(first[0]["wall_s"].as_f64().unwrap() > 0.0);
    assert!(report.contains("1 invocation, ") && report.contains("started in an empty directory"), "{report}");
    let again = reproduce(&ReproOptions::new(Scale::Tiny, &out)).unwrap();
    assert_eq!(again.len(), found.len());
    let second = ledger(&out);
    assert_eq!(second.len(), 2);
    assert_eq!((second[0].clone(), &second[1]["fresh"]), (first[0].clone(), &serde_json::Value::Bool(false)));
    let report_again = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report_again.contains("2 invocations, "), "{report_again}");
    assert_eq!(common::cache_mtimes(&out), cached, "a resumed reproduce rewrote a finished result");
    let rows_again = read_rows(&out.join("runs.csv")).unwrap();
    assert_eq!(rows.len(), rows_again.len());
    for (a, b) in rows.iter().zip(&rows_again) {
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "a resumed reproduce changed a row");
    }
    assert!(
        reproduce(&ReproOptions { only: vec!["nope".into()], jobs: 1, ..ReproOptions::new(Scale::Tiny, &out) })
            .is_err()
    );
    std::fs::remove_dir_all(&out).unwrap();
}

fn row(env: &str, r: f64, d: usize, method: Method, seed: u64, ret: f64) -> ReproRow {
    ReproRow {
        experiment: Experiment::Results,
        id: format!("{env}-{r}-{d}-{method}-{seed}"),
        env: env.into(),
        r,
        delay: d,
        method,
        alpha: 0.01,
        seed,
        steps: 100,
        eval_steps: 10,
        final_eval_steps: 10,
        m: 8,
        fill: "random".into(),
        config: "0".into(),
        variant: String::new(),
        mean_return: ret,
        mean_discounted: ret / 10.0,
        reward_per_step: 0.0,
        episodes: 10,
        ..ReproRow::default()
    }
}

/// Return-scale rows for `(env, r)`: random at d = 0 returning `random`, and `top` for
/// `method` at delay `d` (5 seeds each, no noise).
fn scale_rows(env: &str, r: f64, method: Method, d: usize, top: f64, random: f64) -> Vec<ReproRow> {
    let mut rows = vec![];
    for seed in 0..5 {
        rows.push(ReproRow { experiment: Experiment::ReturnScale, ..row(env, r, 0, Method::Random, seed, random) });
        rows.push(ReproRow { experiment: Experiment::ReturnScale, ..row(env, r, d, method, seed, top) });
    }
    rows
}

fn verdict(rows: &[ReproRow], id: &str) -> Verdict {
    claims(rows).into_iter().find(|c| c.id == id).unwrap().verdict
}

/// Stormy Road rows where each method's seeds are `base + noise` around the given means.
fn stormy(smbs: f64, amdp: f64, dq: f64, noise: f64) -> Vec<ReproRow> {
    let mut rows = vec![];
    for (r, d) in [(0.05, 5), (0.15, 20)] {
        for seed in 0..5 {
            let wiggle = noise * (seed as f64 - 2.0);
            rows.push(row("stormy-road", r, d, Method::Smbs, seed, smbs + wiggle));
            rows.push(row("stormy-road", r, d, Method::Amdp, seed, amdp + wiggle));
            rows.push(row("stormy-road", r, d, Method::DelayedQ, seed, dq + wiggle));
        }
    }
    rows
}

#[test]
fn verdicts_follow_the_numbers() {
    // Clear separation: SMBS and AMDP above Delayed-Q, SMBS above AMDP.
    let clear = stormy(100.0, 90.0, 50.0, 1.0);
    assert_eq!(verdict(&clear, "sr-both-beat-dq"), Verdict::Holds);
    assert_eq!(verdict(&clear, "sr-smbs-beats-amdp"), Verdict::Holds);
    // Reversed: Delayed-Q on top.
    let reversed = stormy(50.0, 60.0, 100.0, 1.0);
    assert_eq!(verdict(&reversed, "sr-both-beat-dq"), Verdict::DoesNotHold);
    assert_eq!(verdict(&reversed, "sr-smbs-beats-amdp"), Verdict::DoesNotHold);
    // Differences buried in noise.
    let noisy = stormy(51.0, 50.5, 50.0, 20.0);
    assert_eq!(verdict(&noisy, "sr-both-beat-dq"), Verdict::Inconclusive);
    assert_eq!(verdict(&noisy, "sr-smbs-beats-amdp"), Verdict::Inconclusive);
    // A task that was not run is inconclusive, never "holds".
    assert_eq!(verdict(&clear, "cp-smbs-best"), Verdict::Inconclusive);

    // Frozen Lake: SMBS ≈ Delayed-Q, both above AMDP.
    let mut fl = vec![];
    for seed in 0..5 {
        let w = 0.01 * (seed as f64 - 2.0);
        fl.push(row("frozen-lake", 0.1, 5, Method::Smbs, seed, 0.9 + w));
        fl.push(row("frozen-lake", 0.1, 5, Method::DelayedQ, seed, 0.9 - w));
        fl.push(row("frozen-lake", 0.1, 5, Method::Amdp, seed, 0.5 + w));
    }
    // Margin: 5% of the optimal AMDP's 0.1 (discounted) above random's 0.
    fl.extend(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 5, 1.0, 0.0));
    assert_eq!(verdict(&fl, "frozen-lake-smbs-like-dq"), Verdict::Holds);
    assert_eq!(verdict(&fl, "frozen-lake-beat-amdp"), Verdict::Holds);
    for r in fl.iter_mut().filter(|r| r.method == Method::DelayedQ) {
        r.mean_return -= 0.6;
        r.mean_discounted -= 0.06; // Frozen Lake claims compare the discounted return
    }
    assert_eq!(verdict(&fl, "frozen-lake-smbs-like-dq"), Verdict::DoesNotHold);
    assert_eq!(verdict(&fl, "frozen-lake-beat-amdp"), Verdict::DoesNotHold);

    // Cliff: the distance from the cliff rises with α, the spread falls.
    let cliff = |alpha: f64, dist: f64, std: f64| ReproRow {
        experiment: Experiment::CliffPaths,
        env: "cliff".into(),
        r: 0.2,
        alpha,
        std_return: std,
        cliff_distance: dist,
        episodes: 100,
        ..row("cliff", 0.2, 5, Method::Smbs, 0, -30.0)
    };
    // The five α settings, the k-th with distance `d0 + dd·k` and std `s0 + ds·k`; both
    // high-slip claims' verdicts.
    let sweep = |(d0, dd): (f64, f64), (s0, ds): (f64, f64)| -> (Verdict, Verdict) {
        let rows: Vec<ReproRow> = [0.0, 0.25, 0.5, 0.75, 1.0]
            .iter()
            .enumerate()
            .map(|(k, &a)| cliff(a, d0 + dd * k as f64, s0 + ds * k as f64))
            .collect();
        (verdict(&rows, "cliff-high-slip-farther"), verdict(&rows, "cliff-high-slip-less-variable"))
    };
    assert_eq!(sweep((1.0, 0.2), (40.0, -5.0)), (Verdict::Holds, Verdict::Holds));
    assert_eq!(sweep((2.0, -0.2), (20.0, 5.0)), (Verdict::DoesNotHold, Verdict::DoesNotHold));
    // Inside the thresholds (distance within ±0.05, std within ±10%): neither.
    assert_eq!(sweep((2.0, 0.01), (30.0, -0.5)), (Verdict::Inconclusive, Verdict::Inconclusive));

    // Cliff, slip 0.05: TOST over the two α rows' episodes, with the df of their counts. The
    // paper run's numbers (1,000 episodes each, 1.96 apart, margin ±5) show equivalence; a
    // test on two points a row would have had df ≈ 2 and left it open (p = 0.09).
    let low_slip = |alpha: f64, mean: f64, std: f64, episodes: usize| ReproRow {
        experiment: Experiment::CliffRisk,
        r: 0.05,
        mean_return: mean,
        episodes,
        ..cliff(alpha, 2.5, std)
    };
    let risk = |a: (f64, f64, usize), b: (f64, f64, usize)| {
        verdict(&[low_slip(0.0, a.0, a.1, a.2), low_slip(1.0, b.0, b.1, b.2)], "cliff-low-slip-alpha-irrelevant")
    };
    assert_eq!(risk((-27.589, 36.47, 1000), (-29.544, 29.69, 1000)), Verdict::Holds);
    // The same means over 20 episodes: too noisy to show either.
    assert_eq!(risk((-27.589, 36.47, 20), (-29.544, 29.69, 20)), Verdict::Inconclusive);
    // 15 apart over 1,000 episodes: α matters.
    assert_eq!(risk((-15.0, 36.47, 1000), (-30.0, 29.69, 1000)), Verdict::DoesNotHold);
    // One episode a row: no test.
    assert_eq!(risk((-27.0, 0.0, 1), (-29.0, 0.0, 1)), Verdict::Inconclusive);
}

#[test]
fn the_equivalence_margin_is_five_percent_of_the_measured_return_scale() {
    use delayrl::experiment::claims::return_scale;
    // SMBS 0.003 above Delayed-Q in discounted return (Frozen Lake's statistic), tightly.
    let mut fl = vec![];
    for seed in 0..5 {
        let w = 0.0005 * (seed as f64 - 2.0);
        fl.push(row("frozen-lake", 0.1, 5, Method::Smbs, seed, 0.93 + w));
        fl.push(row("frozen-lake", 0.1, 5, Method::DelayedQ, seed, 0.90 - w));
    }
    let with = |scale: Vec<ReproRow>| fl.iter().cloned().chain(scale).collect::<Vec<_>>();
    // No references: no margin, so no verdict either way.
    let claim = claims(&fl).into_iter().find(|c| c.id == "frozen-lake-smbs-like-dq").unwrap();
    assert_eq!(claim.verdict, Verdict::Inconclusive);
    assert!(claim.evidence.contains("no return-scale rows"), "{}", claim.evidence);
    // A scale of 0.1 gives ±0.005, wide enough for 0.003: equivalent.
    let wide = with(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 5, 1.0, 0.0));
    assert_eq!(return_scale(&wide, "frozen-lake", 0.1, 5).unwrap().margin(), 0.05 * 0.1);
    assert_eq!(verdict(&wide, "frozen-lake-smbs-like-dq"), Verdict::Holds);
    // A scale of 0.04 gives ±0.002: the same 0.003 is now a real difference.
    let narrow = with(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 5, 0.5, 0.1));
    assert!((return_scale(&narrow, "frozen-lake", 0.1, 5).unwrap().margin() - 0.002).abs() < 1e-12);
    assert_eq!(verdict(&narrow, "frozen-lake-smbs-like-dq"), Verdict::DoesNotHold);
    // Where the optimal AMDP was not solved at this d, the undelayed optimum stands in; on
    // a continuous task, the undelayed q*.
    let at_zero = with(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 0, 1.0, 0.0));
    assert_eq!(return_scale(&at_zero, "frozen-lake", 0.1, 5).unwrap().source, "optimal AMDP at d = 0");
    let pw = scale_rows("puddle-world", 0.01, Method::Oblivious, 0, -100.0, -1000.0);
    let s = return_scale(&pw, "puddle-world", 0.01, 20).unwrap();
    assert_eq!((s.source, s.margin()), ("undelayed q*", 45.0));
    // A best return not above random's gives no margin.
    let flat = with(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 5, 0.0, 0.0));
    assert_eq!(verdict(&flat, "frozen-lake-smbs-like-dq"), Verdict::Inconclusive);
}

#[test]
fn the_declared_rules_hold_fail_and_stay_open_as_the_statistics_say() {
    let wiggle = |seed: u64, noise: f64| noise * (seed as f64 - 2.0);
    // "Similar" with equal means and large noise is open, not "holds".
    let mut fl = vec![];
    for seed in 0..5 {
        fl.push(row("frozen-lake", 0.1, 5, Method::Smbs, seed, 0.5 + wiggle(seed, 0.3)));
        fl.push(row("frozen-lake", 0.1, 5, Method::DelayedQ, seed, 0.5 - wiggle(seed, 0.3)));
    }
    fl.extend(scale_rows("frozen-lake", 0.1, Method::OptimalAmdp, 5, 1.0, 0.0));
    assert_eq!(verdict(&fl, "frozen-lake-smbs-like-dq"), Verdict::Inconclusive, "no power is no equivalence");
    // One seed per group: no variance estimate, no test.
    let one: Vec<ReproRow> = stormy(100.0, 90.0, 50.0, 1.0).into_iter().filter(|r| r.seed == 0).collect();
    assert_eq!(verdict(&one, "sr-smbs-beats-amdp"), Verdict::Inconclusive);
    assert_eq!(verdict(&one, "sr-both-beat-dq"), Verdict::Inconclusive);

    // 18 settings (9 (r, d) × SMBS and AMDP against Delayed-Q), all clearly in the claimed
    // direction but one, where AMDP is below Delayed-Q with p ≈ 0.03 alone: not significant
    // after Holm (0.03 > 0.05 / 18), so the claim still holds.
    let mut rows = vec![];
    for (k, (r, d)) in [0.05, 0.1, 0.15].iter().flat_map(|&r| [5, 10, 20].map(move |d| (r, d))).enumerate() {
        for seed in 0..5 {
            let w = wiggle(seed, 1.0);
            rows.push(row("stormy-road", r, d, Method::DelayedQ, seed, 50.0 + w));
            rows.push(row("stormy-road", r, d, Method::Smbs, seed, 60.0 + w));
            let amdp = if k == 4 { 50.0 - 2.6 } else { 60.0 };
            rows.push(row("stormy-road", r, d, Method::Amdp, seed, amdp - w));
        }
    }
    let p = delayrl::stats::welch(&[47.4 - 2.0, 46.4, 47.4, 48.4, 49.4], &[48.0, 49.0, 50.0, 51.0, 52.0]).unwrap().p;
    assert!(p < 0.05 && p > 0.05 / 18.0, "the reversal is significant alone only: p = {p}");
    assert_eq!(verdict(&rows, "sr-both-beat-dq"), Verdict::Holds);
    // A reversal strong enough to survive the correction rejects the claim.
    for x in rows.iter_mut().filter(|x| x.method == Method::Amdp && x.r == 0.1 && x.delay == 10) {
        x.mean_return -= 30.0;
    }
    assert_eq!(verdict(&rows, "sr-both-beat-dq"), Verdict::DoesNotHold);
}

/// A reproduction into a directory made at another scale redoes exactly the runs whose
/// config changed, and its rows and report carry the new values; the same command again
/// redoes nothing (the summaries keep their modification times).
#[test]
fn a_changed_scale_parameter_redoes_the_runs_and_a_repeat_skips_them() {
    let out = std::env::temp_dir().join(format!("delayrl-repro-set-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = |set: &[&str]| ReproOptions {
        only: vec!["results".into()],
        tasks: vec!["frozen-lake".into()],
        set: set.iter().map(|s| s.to_string()).collect(),
        ..ReproOptions::new(Scale::Tiny, &out)
    };
    // The results rows (the return-scale references that learn nothing train 0 steps).
    let steps_of = || -> Vec<usize> {
        let rows = read_rows(&out.join("runs.csv")).unwrap();
        rows.iter().filter(|r| r.experiment == Experiment::Results).map(|r| r.steps).collect()
    };
    reproduce(&opts(&[])).unwrap();
    assert!(steps_of().iter().all(|&s| s == 300), "tiny trains 300 steps: {:?}", steps_of());
    let runs = out.join("results");
    let tiny = common::finished_runs(&runs);
    assert!(!tiny.is_empty());

    reproduce(&opts(&["steps=400"])).unwrap();
    let changed = common::finished_runs(&runs);
    assert!(steps_of().iter().all(|&s| s == 400), "every row from the new config: {:?}", steps_of());
    let learning: Vec<_> = tiny.iter().zip(&changed).filter(|(a, b)| a != b).collect();
    assert!(!learning.is_empty(), "the changed config redid no run");
    for (id, _) in &changed {
        let summary = std::fs::read_to_string(runs.join("runs").join(id).join("summary.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
        assert_eq!(v["steps"], 400, "{id} still holds a 300-step run");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("delayrl reproduce --scale tiny --set steps=400"), "the report names the command");
    assert!(report.contains("training steps 400"), "the report states the scale of its rows");

    reproduce(&opts(&["steps=400"])).unwrap();
    assert_eq!(common::finished_runs(&runs), changed, "the repeated command redid a finished run");
    assert!(reproduce(&opts(&["stepz=1"])).unwrap_err().to_string().contains("keys: seeds, steps"));
    assert!(reproduce(&opts(&["steps=0"])).is_err());
    std::fs::remove_dir_all(&out).unwrap();
}

/// Delay-robustness rows: per seed, each method's statistic at d = 5 is `base`, and under
/// every wider setting `base − drop(method) + noise`.
fn robustness_rows(drop: impl Fn(Method) -> f64) -> Vec<ReproRow> {
    robustness_rows_noisy(drop, |_, seed| [0.3, -0.2, 0.1, -0.4, 0.2][seed as usize])
}

/// [`robustness_rows`] with the noise of each (method, seed) given.
fn robustness_rows_noisy(drop: impl Fn(Method) -> f64, noise: impl Fn(Method, u64) -> f64) -> Vec<ReproRow> {
    use delayrl::experiment::delay_robustness::{METHODS, SETTINGS, TASKS};
    let mut rows = vec![];
    for (env, r) in TASKS {
        for m in METHODS {
            for seed in 0..5u64 {
                let noise = noise(m, seed);
                for (k, (_, spec)) in SETTINGS.iter().enumerate() {
                    let v = if k == 0 { 100.0 + noise } else { 100.0 - drop(m) + noise * (k as f64) };
                    let mut x = row(env, r, 5, m, seed, v);
                    (x.experiment, x.variant, x.mean_discounted) = (Experiment::DelayRobustness, spec.to_string(), v);
                    rows.push(x);
                }
            }
        }
    }
    rows
}

#[test]
fn delay_robustness_verdicts_follow_the_drops_both_ways() {
    let smbs_robust = robustness_rows(|m| if m == Method::Smbs { 1.0 } else { 20.0 });
    for id in ["dr-smbs-degrades-less-than-dq", "dr-smbs-degrades-less-than-amdp", "dr-variance-costs-every-method"] {
        assert_eq!(verdict(&smbs_robust, id), Verdict::Holds, "{id}");
    }
    let smbs_fragile = robustness_rows(|m| if m == Method::Smbs { 20.0 } else { 1.0 });
    assert_eq!(verdict(&smbs_fragile, "dr-smbs-degrades-less-than-dq"), Verdict::DoesNotHold);
    assert_eq!(verdict(&smbs_fragile, "dr-smbs-degrades-less-than-amdp"), Verdict::DoesNotHold);
    let no_cost = robustness_rows(|_| -5.0);
    assert_eq!(verdict(&no_cost, "dr-variance-costs-every-method"), Verdict::DoesNotHold, "a gain is a reversal");
    // Equal mean drops under noise as large as the drops: neither direction is shown.
    let pattern = |m: Method, seed: u64| {
        let k = seed as usize
            + if m == Method::Smbs {
                0
            } else if m == Method::DelayedQ {
                2
            } else {
                4
            };
        [6.0, -4.0, 2.0, -8.0, 4.0][k % 5]
    };
    let unclear = robustness_rows_noisy(|_| 5.0, pattern);
    for id in ["dr-smbs-degrades-less-than-dq", "dr-smbs-degrades-less-than-amdp"] {
        assert_eq!(verdict(&unclear, id), Verdict::Inconclusive, "{id}");
    }
}

/// The q-robustness and Cliff caches say on every invocation what they reuse and what they
/// redo: a repeat reuses every cached file untouched, a changed `m` redoes q-robustness's
/// seeds (their configs changed) and writes Cliff a cache of its own, and a Cliff cache in
/// an older layout is redone, not read.
#[test]
fn the_q_robustness_and_cliff_caches_are_reused_by_config_and_say_so() {
    let out = std::env::temp_dir().join(format!("delayrl-repro-caches-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = |set: &[&str]| -> String {
        let mut args = vec!["reproduce", "--scale", "tiny", "--only", "q-robustness,cliff-paths", "--out"];
        args.push(out.to_str().unwrap());
        for s in set {
            args.extend(["--set", s]);
        }
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl")).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "{err}");
        err
    };
    let (q, cliff) = (out.join("q-robustness"), out.join("cliff"));
    let line = |err: &str, dir: &std::path::Path| -> String {
        let head = format!("{}: ", dir.display());
        err.lines().find(|l| l.starts_with(&head)).unwrap_or_else(|| panic!("no line for {head} in {err}")).to_string()
    };
    let first = run(&[]);
    assert!(line(&first, &q).ends_with(": 0 seeds cached, 2 new to run"), "{first}");
    assert!(line(&first, &cliff).ends_with(": 0 settings cached, 10 new to run"), "{first}");
    let before = common::cache_mtimes(&out);
    let again = run(&[]);
    assert!(line(&again, &q).ends_with(": 2 seeds cached, 0 new to run"), "{again}");
    assert!(line(&again, &cliff).ends_with(": 10 settings cached, 0 new to run"), "{again}");
    assert_eq!(common::cache_mtimes(&out), before, "a repeat rewrote a cache");
    let changed = run(&["m=6"]);
    assert!(line(&changed, &q).ends_with(": 0 seeds cached, 2 redone: config changed, 0 new to run"), "{changed}");
    assert!(line(&changed, &cliff).ends_with(": 0 settings cached, 10 new to run"), "{changed}");
    assert!(cliff.join("settings-4-m6-fill-up.json").is_file());
    // The earlier layout (a bare list of settings) is redone.
    let old = cliff.join("settings-4-m6-fill-up.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&old).unwrap()).unwrap();
    std::fs::write(&old, serde_json::to_string(&v["settings"]).unwrap()).unwrap();
    let redone = run(&["m=6"]);
    assert!(
        line(&redone, &cliff).ends_with(": 0 settings cached, 10 redone: config changed, 0 new to run"),
        "{redone}"
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&old).unwrap()).unwrap();
    assert!(v["key"].as_str().unwrap().contains("m=6"), "rewritten in the current layout");
    std::fs::remove_dir_all(&out).unwrap();
}

/// Every claim names the statistic it compares, as the report's column shows: Frozen
/// Lake's the discounted return, Cliff's one run's episodes, the optimum gap's a
/// normalised score.
#[test]
fn each_claim_names_the_statistic_it_compares() {
    let all = claims(&[]);
    let of = |id: &str| all.iter().find(|c| c.id == id).unwrap_or_else(|| panic!("no claim {id}")).statistic();
    assert_eq!(of("frozen-lake-smbs-like-dq"), "discounted return, mean over seeds");
    assert_eq!(of("sr-both-beat-dq"), "return, mean over seeds");
    assert!(of("cliff-low-slip-alpha-irrelevant").contains("episodes"));
    assert!(of("gap-smbs-near-exact").starts_with("normalised score"));
    assert!(of("dr-smbs-degrades-less-than-dq").starts_with("per seed: drop"));
    assert!(of("atari-smbs-ge-dq").contains("one seed"));
}

/// CartPole's two claims and q-robustness are one-sample tests of per-setting (or per-seed)
/// differences: each goes through holds, does not hold and inconclusive (differences of
/// both signs, centred near 0).
#[test]
fn the_one_sample_claims_hold_fail_and_stay_open() {
    let settings: Vec<(f64, usize)> = [0.1, 0.2, 0.3].iter().flat_map(|&r| [(r, 5), (r, 20)]).collect();
    // CartPole rows: `ret(method, k, d)` for the k-th setting, three equal seeds.
    let cartpole = |ret: &dyn Fn(Method, usize, usize) -> f64| -> Vec<ReproRow> {
        let mut rows = vec![];
        for (k, &(r, d)) in settings.iter().enumerate() {
            for m in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
                rows.extend((0..3).map(|seed| row("cartpole", r, d, m, seed, ret(m, k, d))));
            }
        }
        rows
    };
    let base = |k: usize| 100.0 + 37.0 * k as f64;
    let lead = [50.0, 57.0, 64.0, 52.0, 59.0, 61.0];
    let mixed = [40.0, -40.0, 35.0, -45.0, 30.0, -20.0];
    let best = |shift: &dyn Fn(usize) -> f64| {
        cartpole(&|m, k, _| match m {
            Method::Smbs => base(k) + shift(k),
            _ => base(k),
        })
    };
    assert_eq!(verdict(&best(&|k| lead[k]), "cp-smbs-best"), Verdict::Holds);
    assert_eq!(verdict(&best(&|k| -lead[k]), "cp-smbs-best"), Verdict::DoesNotHold);
    assert_eq!(verdict(&best(&|k| mixed[k]), "cp-smbs-best"), Verdict::Inconclusive);
    // Degradation from d = 5 to 20, per r: the others drop by 100 + extra, SMBS by 100.
    let degrade = |extra: [f64; 3]| {
        cartpole(&|m, k, d| {
            let fall = if d == 20 { 100.0 + if m == Method::Smbs { 0.0 } else { extra[k / 2] } } else { 0.0 };
            400.0 - fall
        })
    };
    assert_eq!(verdict(&degrade([60.0, 71.0, 66.0]), "cp-smbs-degrades-least"), Verdict::Holds);
    assert_eq!(verdict(&degrade([-60.0, -71.0, -66.0]), "cp-smbs-degrades-least"), Verdict::DoesNotHold);
    assert_eq!(verdict(&degrade([50.0, -60.0, 5.0]), "cp-smbs-degrades-least"), Verdict::Inconclusive);
    // Q-robustness: per seed, |Q1 − Q2| of Delayed-Q minus SMBS's.
    let robust = |smbs_change: &[f64], dq_change: &[f64]| -> Vec<ReproRow> {
        let mut rows = vec![];
        for (seed, (&s, &q)) in smbs_change.iter().zip(dq_change).enumerate() {
            for (m, c) in [(Method::Smbs, s), (Method::DelayedQ, q)] {
                for (variant, v) in [("Q1", 10.0), ("Q2", 10.0 + c)] {
                    rows.push(ReproRow {
                        experiment: Experiment::QRobustness,
                        variant: variant.into(),
                        ..row("stormy-road", 0.15, 5, m, seed as u64, v)
                    });
                }
            }
        }
        rows
    };
    let small = [1.0, 2.0, 1.5, 3.0, 2.5];
    let large = [40.0, 55.0, 48.0, 61.0, 44.0];
    assert_eq!(verdict(&robust(&small, &large), "q-robust"), Verdict::Holds);
    assert_eq!(verdict(&robust(&large, &small), "q-robust"), Verdict::DoesNotHold);
    assert_eq!(
        verdict(&robust(&[30.0, 1.0, 25.0, 2.0, 20.0], &[1.0, 28.0, 3.0, 26.0, 19.0]), "q-robust"),
        Verdict::Inconclusive
    );
}

/// The degradation claims (lowest r, d = 5 against 20; shortest d, lowest r against the
/// highest), over every task and method by Holm: holds, does not hold and inconclusive.
#[test]
fn the_degradation_claims_hold_fail_and_stay_open() {
    // `fall_d` from d = 5 to 20 and `fall_r` from r lo to hi, with seed noise `noise`.
    let grid = |fall_d: f64, fall_r: f64, noise: f64| -> Vec<ReproRow> {
        let mut rows = vec![];
        for env in ["stormy-road", "cartpole", "frozen-lake", "puddle-world"] {
            for (ri, r) in [0.1, 0.3].into_iter().enumerate() {
                for d in [5, 20] {
                    for m in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
                        for seed in 0..5 {
                            let wiggle = noise * (seed as f64 - 2.0) * if seed % 2 == 0 { 1.0 } else { -1.3 };
                            let v = 500.0 - fall_d * (d == 20) as u8 as f64 - fall_r * ri as f64 + wiggle;
                            rows.push(row(env, r, d, m, seed, v));
                        }
                    }
                }
            }
        }
        rows
    };
    let (d, r) = ("degrades-with-delay", "degrades-with-randomness");
    let clear = grid(100.0, 80.0, 2.0);
    assert_eq!((verdict(&clear, d), verdict(&clear, r)), (Verdict::Holds, Verdict::Holds));
    let reversed = grid(-100.0, -80.0, 2.0);
    assert_eq!((verdict(&reversed, d), verdict(&reversed, r)), (Verdict::DoesNotHold, Verdict::DoesNotHold));
    let noisy = grid(1.0, 1.0, 60.0);
    assert_eq!((verdict(&noisy, d), verdict(&noisy, r)), (Verdict::Inconclusive, Verdict::Inconclusive));
}

/// The optimum gap: SMBS against the exact belief in normalised score (oblivious 0, the
/// optimal AMDP 1), equivalent within ±0.1 by TOST over settings (Holm): holds, does not
/// hold and inconclusive.
#[test]
fn the_optimum_gap_claim_holds_fails_and_stays_open() {
    // Discounted returns per seed; the oblivious policy scores 0 and the optimal AMDP 10.
    let gap = |smbs: &dyn Fn(u64) -> f64, exact: &dyn Fn(u64) -> f64| -> Vec<ReproRow> {
        let mut rows = vec![];
        for env in ["stormy-road", "frozen-lake"] {
            for d in [1, 3, 5] {
                for seed in 0..5 {
                    for (m, v) in [
                        (Method::Oblivious, 0.0),
                        (Method::OptimalAmdp, 10.0),
                        (Method::Smbs, smbs(seed)),
                        (Method::ExactBelief, exact(seed)),
                    ] {
                        let r = row(env, 0.1, d, m, seed, 0.0);
                        rows.push(ReproRow { experiment: Experiment::OptimumGap, mean_discounted: v, ..r });
                    }
                }
            }
        }
        rows
    };
    let wiggle = |seed: u64| 0.05 * (seed as f64 - 2.0);
    let id = "gap-smbs-near-exact";
    // 0.01 normalised apart, with little noise: equivalent.
    assert_eq!(verdict(&gap(&|s| 8.0 + wiggle(s), &|s| 8.1 - wiggle(s)), id), Verdict::Holds);
    // 0.4 normalised apart: SMBS is far from its limit.
    assert_eq!(verdict(&gap(&|s| 4.0 + wiggle(s), &|s| 8.0 - wiggle(s)), id), Verdict::DoesNotHold);
    // Equal means, large noise: neither shown.
    let loud = |s: u64| 4.0 * (s as f64 - 2.0) * if s % 2 == 0 { 1.0 } else { -1.0 };
    assert_eq!(verdict(&gap(&|s| 6.0 + loud(s), &|s| 6.0 - loud(s)), id), Verdict::Inconclusive);
}

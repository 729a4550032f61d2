//! The paper's claims, each with a verdict computed from `runs.csv` rows: holds, does not
//! hold, or inconclusive at this scale, with the margins behind it.
//!
//! Every test is two-sided at [`LEVEL`]. "A above B" is Welch's t-test (a mean over settings,
//! or a paired difference, the one-sample t-test against 0); n = 1 in a group, or no
//! variance at all, is always inconclusive. "Similar" is TOST equivalence within 5% of a
//! return scale ([`return_scale`]: the best computable return minus random's, from the
//! return-scale rows), and fails on a significant difference. A claim over several settings applies
//! Holm–Bonferroni: it holds when more than half of the settings are significant after
//! correction and none is significantly reversed, and fails when one is.

use serde::Serialize;

use super::{Experiment, ReproRow};
use crate::policy::Method;
use crate::stats::{TTest, holm, mean_std, one_sample, tost_p, welch, welch_summary};

/// A verdict on a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Verdict {
    /// Our numbers support it beyond the noise.
    Holds,
    /// Our numbers contradict it beyond the noise.
    DoesNotHold,
    /// The noise, or missing settings, leave it open.
    Inconclusive,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Holds => "holds",
            Verdict::DoesNotHold => "does not hold",
            Verdict::Inconclusive => "inconclusive",
        })
    }
}

/// One claim with its verdict.
#[derive(Clone, Debug, Serialize)]
pub struct Claim {
    /// The experiment whose rows decide the claim.
    pub experiment: Experiment,
    /// Short id.
    pub id: String,
    /// Where it comes from: "paper" or "ours".
    pub source: &'static str,
    /// The claim, in words.
    pub text: String,
    /// The verdict.
    pub verdict: Verdict,
    /// The numbers behind it.
    pub evidence: String,
}

impl Claim {
    /// The experiment whose rows decide the claim.
    pub fn experiment(&self) -> Experiment {
        self.experiment
    }
    /// The statistic the claim compares, in words (the report's `statistic` column).
    pub fn statistic(&self) -> &'static str {
        let id = self.id.as_str();
        match id {
            _ if id.starts_with("frozen-lake-") => "discounted return, mean over seeds",
            "degrades-with-delay" | "degrades-with-randomness" => "return (discounted on Frozen Lake), mean over seeds",
            "cp-smbs-best" | "cp-smbs-degrades-least" => "return, mean over seeds; differences averaged over settings",
            "q-robust" => "per seed: |return at Q1 − return at Q2|, Delayed-Q's minus SMBS's",
            "cliff-low-slip-alpha-irrelevant" => "return over each α's episodes (mean, std, count)",
            "cliff-high-slip-farther" => "mean distance from the cliff row over each α's steps",
            "cliff-high-slip-less-variable" => "std of the return over each α's episodes",
            "gap-smbs-near-exact" => "normalised score (oblivious 0, optimal AMDP 1), mean over seeds",
            _ if id.starts_with("dr-") => {
                "per seed: drop of the return (discounted on Frozen Lake) from d = 5 to the varying delay"
            }
            _ if id.starts_with("atari-") => "return of one seed's evaluation, per (game, d)",
            _ => "return, mean over seeds",
        }
    }

    /// Whether `rows` hold any row of the claim's experiment.
    pub fn was_run(&self, rows: &[ReproRow]) -> bool {
        rows.iter().any(|r| r.experiment == self.experiment())
    }
}

/// The level of every test (two-sided), and the family-wise level of a claim over settings.
pub const LEVEL: f64 = 0.05;

/// One setting's test: p-values for and against the claim (1 where there is no test),
/// and the numbers behind them.
#[derive(Clone, Debug)]
struct Part {
    support: f64,
    against: f64,
    evidence: String,
}

impl Part {
    fn untested(why: &str) -> Self {
        Part { support: 1.0, against: 1.0, evidence: why.into() }
    }
    /// The verdict of this test alone, at [`LEVEL`].
    fn verdict(&self) -> (Verdict, String) {
        let v = if self.support < LEVEL {
            Verdict::Holds
        } else if self.against < LEVEL {
            Verdict::DoesNotHold
        } else {
            Verdict::Inconclusive
        };
        (v, self.evidence.clone())
    }
}

/// A directional t-test: the claim is `diff > 0`; two-sided p at [`LEVEL`].
fn directional(t: Option<TTest>) -> Part {
    match t {
        None => Part::untested("n < 2 in a group, or no variance: no test"),
        Some(t) => Part {
            support: if t.diff > 0.0 { t.p } else { 1.0 },
            against: if t.diff < 0.0 { t.p } else { 1.0 },
            evidence: format!("{:+.3} ± {:.3} (Welch/Student p = {:.3})", t.diff, t.se, t.p),
        },
    }
}

/// "A above B": Welch's t-test of the means.
fn above(a: &[f64], b: &[f64]) -> Part {
    if a.is_empty() || b.is_empty() {
        return Part::untested("not run");
    }
    directional(welch(a, b))
}

/// "The mean of `x` is above 0": the one-sample t-test.
fn above_zero(x: &[f64]) -> Part {
    if x.is_empty() {
        return Part::untested("not run");
    }
    directional(one_sample(x))
}

/// "A similar to B": equivalence within `±margin` by TOST (holds), else a significant Welch
/// difference (does not hold), else neither (inconclusive). Equivalence comes first: a
/// difference that is real but inside the margin is what "similar" means.
fn similar(a: &[f64], b: &[f64], margin: f64) -> Part {
    if a.is_empty() || b.is_empty() {
        return Part::untested("not run");
    }
    similar_by(welch(a, b), margin)
}

/// [`similar`] on a test already made.
fn similar_by(test: Option<TTest>, margin: f64) -> Part {
    match test {
        None => Part::untested("n < 2 in a group, or no variance: no test"),
        Some(t) => Part {
            support: tost_p(&t, margin),
            against: if tost_p(&t, margin) < LEVEL { 1.0 } else { t.p },
            evidence: format!(
                "{:+.3} ± {:.3}, margin ±{margin:.3} (TOST p = {:.3}, difference p = {:.3})",
                t.diff,
                t.se,
                tost_p(&t, margin),
                t.p
            ),
        },
    }
}

/// Combines per-setting tests with Holm–Bonferroni at family-wise [`LEVEL`]: holds when the
/// claim is significant in more than half of the settings and significantly reversed in
/// none; does not hold when any setting is significantly reversed; else inconclusive.
fn all(parts: &[(String, Part)]) -> (Verdict, String) {
    if parts.is_empty() {
        return (Verdict::Inconclusive, "no settings at this scale".into());
    }
    let support = holm(&parts.iter().map(|p| p.1.support).collect::<Vec<_>>(), LEVEL);
    let against = holm(&parts.iter().map(|p| p.1.against).collect::<Vec<_>>(), LEVEL);
    let (n_for, n_against) = (support.iter().filter(|&&x| x).count(), against.iter().filter(|&&x| x).count());
    let verdict = if n_against > 0 {
        Verdict::DoesNotHold
    } else if 2 * n_for > parts.len() {
        Verdict::Holds
    } else {
        Verdict::Inconclusive
    };
    let detail: Vec<String> = parts
        .iter()
        .zip(support.iter().zip(&against))
        .map(|((k, p), (&f, &a))| {
            let tag = if a {
                "reversed"
            } else if f {
                "significant"
            } else {
                "not significant"
            };
            format!("{k}: {} ({tag})", p.evidence)
        })
        .collect();
    (
        verdict,
        format!(
            "{n_for} of {} settings significant after Holm, {n_against} significantly reversed. {}",
            parts.len(),
            detail.join("; ")
        ),
    )
}

/// Cliff's return scale (ours, declared): its returns span the cliff's −100. The Cliff
/// experiment runs SMBS alone, with no references to compute a scale from.
const CLIFF_SCALE: f64 = 100.0;

/// The equivalence margins are this share of a return scale.
pub const MARGIN_SHARE: f64 = 0.05;

/// The equivalence margin of the Cliff claim: 5% of [`CLIFF_SCALE`].
pub fn cliff_margin() -> f64 {
    MARGIN_SHARE * CLIFF_SCALE
}

/// A results setting's return scale: the best computable return minus random's, each the
/// mean over seeds of the compared statistic ([`compared`]) in the return-scale rows.
#[derive(Clone, Debug, PartialEq)]
pub struct ReturnScale {
    /// The best computable return.
    pub top: f64,
    /// What `top` is: the optimal AMDP at the setting's delay, the optimal AMDP at d = 0, or
    /// the undelayed `q*`.
    pub source: &'static str,
    /// The random policy's return.
    pub random: f64,
}

impl ReturnScale {
    /// `MARGIN_SHARE × (top − random)`; NaN when the scale is not positive.
    pub fn margin(&self) -> f64 {
        let scale = self.top - self.random;
        if scale > 0.0 { MARGIN_SHARE * scale } else { f64::NAN }
    }
}

/// The return scale of the results setting `(env, r, d)` from the return-scale rows
/// (docs/design.md §4.5): the optimal AMDP at `(r, d)` where it was solved, else the
/// undelayed optimum (the optimal AMDP at d = 0 on a tabular task, the undelayed `q*` on a
/// continuous one), minus random at `r`. `None` when the references were not run.
pub fn return_scale(rows: &[ReproRow], env: &str, r: f64, d: usize) -> Option<ReturnScale> {
    let mean = |method: Method, delay: usize| {
        let v: Vec<f64> = rows
            .iter()
            .filter(|x| {
                x.experiment == Experiment::ReturnScale
                    && x.env == env
                    && x.r == r
                    && x.delay == delay
                    && x.method == method
            })
            .map(compared)
            .collect();
        (!v.is_empty()).then(|| mean_std(v).0)
    };
    let random = mean(Method::Random, 0)?;
    let (top, source) = if let Some(t) = mean(Method::OptimalAmdp, d) {
        (t, "optimal AMDP at this d")
    } else if let Some(t) = mean(Method::OptimalAmdp, 0) {
        (t, "optimal AMDP at d = 0")
    } else {
        (mean(Method::Oblivious, 0)?, "undelayed q*")
    };
    Some(ReturnScale { top, source, random })
}

/// The statistic a results claim compares for a row: the discounted return on Frozen Lake,
/// where the success rate (its undiscounted return) barely separates the methods, and the
/// undiscounted return elsewhere.
pub fn compared(x: &ReproRow) -> f64 {
    if x.env == "frozen-lake" { x.mean_discounted } else { x.mean_return }
}

struct Data<'a> {
    rows: &'a [ReproRow],
}

impl Data<'_> {
    fn results(&self, env: &str, r: f64, d: usize, method: Method) -> Vec<f64> {
        self.rows
            .iter()
            .filter(|x| {
                x.experiment == Experiment::Results && x.env == env && x.r == r && x.delay == d && x.method == method
            })
            .map(compared)
            .collect()
    }
    fn settings(&self, env: &str) -> Vec<(f64, usize)> {
        let mut s: Vec<(f64, usize)> = vec![];
        for x in self.rows.iter().filter(|x| x.experiment == Experiment::Results && x.env == env) {
            if !s.contains(&(x.r, x.delay)) {
                s.push((x.r, x.delay));
            }
        }
        s.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        s
    }
    fn setting_mean(&self, env: &str, r: f64, d: usize, m: Method) -> Option<f64> {
        let v = self.results(env, r, d, m);
        (!v.is_empty()).then(|| mean_std(v).0)
    }
}

fn claim(
    experiment: Experiment,
    id: &str,
    source: &'static str,
    text: &str,
    (verdict, evidence): (Verdict, String),
) -> Claim {
    Claim { experiment, id: id.into(), source, text: text.into(), verdict, evidence }
}

/// Every claim's verdict from the rows of a reproduction, in report order.
pub fn claims(rows: &[ReproRow]) -> Vec<Claim> {
    let data = Data { rows };
    let mut out = vec![];
    out.extend(stormy_road(&data));
    out.extend(cartpole(&data));
    out.extend(like_dq_above_amdp(&data, "frozen-lake", "Frozen Lake"));
    out.extend(like_dq_above_amdp(&data, "puddle-world", "Puddle World"));
    out.extend(degradation(&data));
    out.push(q_robustness(rows));
    out.extend(cliff(rows));
    out.push(optimum_gap(rows));
    out.extend(delay_robustness(rows));
    out.extend(atari(rows));
    out
}

fn label(r: f64, d: usize) -> String {
    format!("r={r} d={d}")
}

/// Stormy Road: SMBS and AMDP above Delayed-Q everywhere; SMBS above AMDP at d = 20, r = 0.15.
fn stormy_road(data: &Data) -> Vec<Claim> {
    let sr = "stormy-road";
    let mut parts = vec![];
    for (r, d) in data.settings(sr) {
        let dq = data.results(sr, r, d, Method::DelayedQ);
        for m in [Method::Smbs, Method::Amdp] {
            parts.push((format!("{m}−dq {}", label(r, d)), above(&data.results(sr, r, d, m), &dq)));
        }
    }
    vec![
        claim(
            Experiment::Results,
            "sr-both-beat-dq",
            "paper",
            "Stormy Road: SMBS and AMDP both score above Delayed-Q in all settings",
            all(&parts),
        ),
        claim(
            Experiment::Results,
            "sr-smbs-beats-amdp",
            "paper",
            "Stormy Road: SMBS outperforms AMDP at d = 20, r = 0.15",
            above(&data.results(sr, 0.15, 20, Method::Smbs), &data.results(sr, 0.15, 20, Method::Amdp)).verdict(),
        ),
    ]
}

/// CartPole: SMBS best overall, and least degradation with the delay.
fn cartpole(data: &Data) -> Vec<Claim> {
    vec![cartpole_best(data), cartpole_degrades_least(data)]
}

fn cartpole_best(data: &Data) -> Claim {
    let cp = "cartpole";
    let settings = data.settings(cp);
    let mut parts = vec![];
    for other in [Method::DelayedQ, Method::Amdp] {
        let diffs: Vec<f64> = settings
            .iter()
            .filter_map(|&(r, d)| {
                Some(data.setting_mean(cp, r, d, Method::Smbs)? - data.setting_mean(cp, r, d, other)?)
            })
            .collect();
        parts.push((format!("mean over settings smbs−{other}"), above_zero(&diffs)));
    }
    claim(
        Experiment::Results,
        "cp-smbs-best",
        "paper",
        "CartPole: SMBS has the best overall performance of the three methods",
        all(&parts),
    )
}

fn cartpole_degrades_least(data: &Data) -> Claim {
    let cp = "cartpole";
    let settings = data.settings(cp);
    let rs: Vec<f64> = settings.iter().map(|s| s.0).fold(vec![], |mut v, r| {
        if !v.contains(&r) {
            v.push(r);
        }
        v
    });
    let (dmin, dmax) = (settings.iter().map(|s| s.1).min(), settings.iter().map(|s| s.1).max());
    let mut parts = vec![];
    if let (Some(dmin), Some(dmax)) = (dmin, dmax)
        && dmax > dmin
    {
        for other in [Method::DelayedQ, Method::Amdp] {
            let gaps: Vec<f64> = rs
                .iter()
                .filter_map(|&r| {
                    let drop =
                        |m: Method| Some(data.setting_mean(cp, r, dmin, m)? - data.setting_mean(cp, r, dmax, m)?);
                    Some(drop(other)? - drop(Method::Smbs)?)
                })
                .collect();
            parts.push((format!("drop d={dmin}→{dmax}: {other} minus smbs"), above_zero(&gaps)));
        }
    }
    claim(
        Experiment::Results,
        "cp-smbs-degrades-least",
        "paper",
        "CartPole: SMBS's return degrades least as the delay grows",
        all(&parts),
    )
}

/// Frozen Lake and Puddle World (`env`, called `name` in the text): SMBS ≈ Delayed-Q, both
/// above AMDP.
fn like_dq_above_amdp(data: &Data, env: &str, name: &str) -> Vec<Claim> {
    let settings = data.settings(env);
    let sim: Vec<_> = settings
        .iter()
        .map(|&(r, d)| {
            let (smbs, dq) = (data.results(env, r, d, Method::Smbs), data.results(env, r, d, Method::DelayedQ));
            let part = match return_scale(data.rows, env, r, d).map(|s| s.margin()) {
                Some(margin) if margin.is_finite() => similar(&smbs, &dq, margin),
                Some(_) => Part::untested("the best computable return is not above random's: no margin"),
                None => Part::untested("no return-scale rows for this setting: no margin"),
            };
            (label(r, d), part)
        })
        .collect();
    let mut parts = vec![];
    for &(r, d) in &settings {
        for m in [Method::Smbs, Method::DelayedQ] {
            parts.push((
                format!("{m}−amdp {}", label(r, d)),
                above(&data.results(env, r, d, m), &data.results(env, r, d, Method::Amdp)),
            ));
        }
    }
    vec![
        claim(
            Experiment::Results,
            &format!("{env}-smbs-like-dq"),
            "paper",
            &format!("{name}: SMBS and Delayed-Q perform similarly"),
            all(&sim),
        ),
        claim(
            Experiment::Results,
            &format!("{env}-beat-amdp"),
            "paper",
            &format!("{name}: SMBS and Delayed-Q are consistently better than AMDP"),
            all(&parts),
        ),
    ]
}

/// Degradation with delay and with randomness, over every results task and method.
fn degradation(data: &Data) -> Vec<Claim> {
    let (mut by_d, mut by_r) = (vec![], vec![]);
    for env in ["stormy-road", "cartpole", "frozen-lake", "puddle-world"] {
        let settings = data.settings(env);
        let ds: Vec<usize> = settings.iter().map(|s| s.1).collect();
        let rs: Vec<f64> = settings.iter().map(|s| s.0).collect();
        let (Some(&d0), Some(&d1)) = (ds.iter().min(), ds.iter().max()) else { continue };
        let r0 = rs.iter().copied().fold(f64::MAX, f64::min);
        let r1 = rs.iter().copied().fold(f64::MIN, f64::max);
        for m in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
            if d1 > d0 {
                by_d.push((
                    format!("{env} {m} r={r0} d{d0}−d{d1}"),
                    above(&data.results(env, r0, d0, m), &data.results(env, r0, d1, m)),
                ));
            }
            if r1 > r0 {
                by_r.push((
                    format!("{env} {m} d={d0} r{r0}−r{r1}"),
                    above(&data.results(env, r0, d0, m), &data.results(env, r1, d0, m)),
                ));
            }
        }
    }
    vec![
        claim(
            Experiment::Results,
            "degrades-with-delay",
            "paper",
            "Returns degrade as the delay grows (lowest r, shortest vs longest delay)",
            all(&by_d),
        ),
        claim(
            Experiment::Results,
            "degrades-with-randomness",
            "paper",
            "Returns degrade as randomness grows (shortest delay, lowest vs highest r)",
            all(&by_r),
        ),
    ]
}

/// Q-robustness: the change between Q1 and Q2, paired over seeds.
fn q_robustness(rows: &[ReproRow]) -> Claim {
    let rob: Vec<&ReproRow> = rows.iter().filter(|x| x.experiment == Experiment::QRobustness).collect();
    let change = |m: Method, seed: u64| -> Option<f64> {
        let get =
            |q: &str| rob.iter().find(|x| x.method == m && x.seed == seed && x.variant == q).map(|x| x.mean_return);
        Some((get("Q1")? - get("Q2")?).abs())
    };
    let seeds: Vec<u64> = rob.iter().map(|x| x.seed).fold(vec![], |mut v, s| {
        if !v.contains(&s) {
            v.push(s);
        }
        v
    });
    let paired: Vec<f64> =
        seeds.iter().filter_map(|&s| Some(change(Method::DelayedQ, s)? - change(Method::Smbs, s)?)).collect();
    claim(
        Experiment::QRobustness,
        "q-robust",
        "paper",
        "Q-robustness: between two consecutive Q snapshots, SMBS's return changes less than Delayed-Q's",
        above_zero(&paired).verdict(),
    )
}

/// The row of one (slip, α) setting of a Cliff experiment.
fn cliff_row(rows: &[ReproRow], experiment: Experiment, slip: f64, alpha: f64) -> Option<&ReproRow> {
    rows.iter().find(|x| x.experiment == experiment && x.r == slip && x.alpha == alpha)
}

/// Cliff: α matters little at slip 0.05 (`cliff-risk`); at slip 0.2 (`cliff-paths`) a
/// higher α keeps farther from the cliff and gives less variable returns. Each claim reads
/// the rows of its own experiment (see `cliff.rs` for which rows those are).
fn cliff(rows: &[ReproRow]) -> Vec<Claim> {
    vec![cliff_alpha_irrelevant(rows), cliff_farther(rows), cliff_less_variable(rows)]
}

/// Welch's test over two Cliff rows' episodes, from the mean, std and count each row
/// records (its episodes are the samples; Welch–Satterthwaite df from their counts).
fn cliff_welch(a: &ReproRow, b: &ReproRow) -> Option<TTest> {
    welch_summary((a.mean_return, a.std_return, a.episodes), (b.mean_return, b.std_return, b.episodes))
}

fn cliff_alpha_irrelevant(rows: &[ReproRow]) -> Claim {
    claim(
        Experiment::CliffRisk,
        "cliff-low-slip-alpha-irrelevant",
        "paper",
        "Cliff, slip 0.05: α has little effect on the return (α = 0 vs α = 1)",
        match (cliff_row(rows, Experiment::CliffRisk, 0.05, 0.0), cliff_row(rows, Experiment::CliffRisk, 0.05, 1.0)) {
            (Some(a), Some(b)) => similar_by(cliff_welch(a, b), cliff_margin()).verdict(),
            _ => (Verdict::Inconclusive, "not run".into()),
        },
    )
}

fn cliff_farther(rows: &[ReproRow]) -> Claim {
    let alphas = [0.0, 0.25, 0.5, 0.75, 1.0];
    let dist: Vec<f64> = alphas
        .iter()
        .filter_map(|&a| cliff_row(rows, Experiment::CliffPaths, 0.2, a).map(|x| x.cliff_distance))
        .collect();
    let verdict = if dist.len() < 2 {
        (Verdict::Inconclusive, "not run".into())
    } else {
        let rising = dist.windows(2).filter(|w| w[1] >= w[0] - 1e-9).count();
        let gain = dist[dist.len() - 1] - dist[0];
        let v = if gain > 0.05 && rising * 2 >= dist.len() - 1 {
            Verdict::Holds
        } else if gain < -0.05 {
            Verdict::DoesNotHold
        } else {
            Verdict::Inconclusive
        };
        (
            v,
            format!(
                "mean distance from the cliff row by α: {}; change {gain:+.3}",
                dist.iter().map(|d| format!("{d:.3}")).collect::<Vec<_>>().join(", ")
            ),
        )
    };
    claim(
        Experiment::CliffPaths,
        "cliff-high-slip-farther",
        "paper",
        "Cliff, slip 0.2: a higher α keeps the path farther from the cliff",
        verdict,
    )
}

fn cliff_less_variable(rows: &[ReproRow]) -> Claim {
    let verdict =
        match (cliff_row(rows, Experiment::CliffPaths, 0.2, 0.0), cliff_row(rows, Experiment::CliffPaths, 0.2, 1.0)) {
            (Some(a), Some(b)) => {
                let rel = (b.std_return - a.std_return) / a.std_return.abs().max(1e-9);
                let v = if rel < -0.1 {
                    Verdict::Holds
                } else if rel > 0.1 {
                    Verdict::DoesNotHold
                } else {
                    Verdict::Inconclusive
                };
                (
                    v,
                    format!(
                        "std of the return {:.2} at α = 0, {:.2} at α = 1 ({:+.0}%)",
                        a.std_return,
                        b.std_return,
                        100.0 * rel
                    ),
                )
            }
            _ => (Verdict::Inconclusive, "not run".into()),
        };
    claim(
        Experiment::CliffPaths,
        "cliff-high-slip-less-variable",
        "paper",
        "Cliff, slip 0.2: a higher α gives less variable returns",
        verdict,
    )
}

/// Optimum gap (ours): SMBS near its M → ∞ limit, in normalised score.
fn optimum_gap(rows: &[ReproRow]) -> Claim {
    let mut parts = vec![];
    for (env, d) in super::results::gap_settings(rows) {
        let pick = |m: Method| super::results::gap_values(rows, &env, d, m, "");
        let (lo, hi) = super::results::gap_bounds(rows, &env, d, "");
        if !(hi > lo) {
            continue;
        }
        let norm =
            |m: Method| -> Vec<f64> { pick(m).into_iter().map(|v| super::results::normalised(v, lo, hi)).collect() };
        let (smbs, exact) = (norm(Method::Smbs), norm(Method::ExactBelief));
        // Equivalence within 0.1 normalised score (the claim's own margin), by TOST.
        parts.push((format!("{env} d={d} exact−smbs"), similar(&exact, &smbs, 0.1)));
    }
    claim(
        Experiment::OptimumGap,
        "gap-smbs-near-exact",
        "ours",
        "Optimum gap: SMBS is within 0.1 normalised score of the exact belief, its M → ∞ limit",
        all(&parts),
    )
}

/// Atari: one seed per setting. One seed gives no variance to test with, so, as every n = 1
/// comparison, these claims are always inconclusive (issue 10 §2); the evidence is the
/// count over (game, d) of settings that agree, for a reader to weigh.
fn atari(rows: &[ReproRow]) -> Vec<Claim> {
    let atari: Vec<&ReproRow> = rows.iter().filter(|r| r.experiment == Experiment::Atari).collect();
    let mut settings: Vec<(String, usize)> = vec![];
    for r in &atari {
        if !settings.contains(&(r.env.clone(), r.delay)) {
            settings.push((r.env.clone(), r.delay));
        }
    }
    let score = |g: &str, d: usize, m: Method| {
        atari.iter().find(|x| x.env == g && x.delay == d && x.method == m).map(|x| x.mean_return)
    };
    let (mut amdp_worst, mut smbs_ge, mut ties, mut n) = (0, 0, 0, 0);
    for (g, d) in &settings {
        let (s, q, a) = (score(g, *d, Method::Smbs), score(g, *d, Method::DelayedQ), score(g, *d, Method::Amdp));
        if let (Some(s), Some(q), Some(a)) = (s, q, a) {
            n += 1;
            amdp_worst += (a < s && a < q) as usize;
            smbs_ge += (s >= q) as usize;
            ties += (s == q) as usize;
        }
    }
    let majority = |k: usize| -> (Verdict, String) {
        if n == 0 {
            (Verdict::Inconclusive, "not run".into())
        } else {
            let evidence = format!("{k} of {n} (game, d) settings agree, one seed each: n = 1 is always inconclusive");
            (Verdict::Inconclusive, evidence)
        }
    };
    let (verdict, evidence) = majority(smbs_ge);
    let evidence = if n > 0 { format!("{evidence}; {ties} of them ties") } else { evidence };
    vec![
        claim(
            Experiment::Atari,
            "atari-amdp-worst",
            "paper",
            "Atari: AMDP scores below SMBS and Delayed-Q in most (game, d) settings",
            majority(amdp_worst),
        ),
        claim(
            Experiment::Atari,
            "atari-smbs-ge-dq",
            "paper",
            "Atari: SMBS scores no less than Delayed-Q in most (game, d) settings",
            (verdict, evidence),
        ),
    ]
}

/// Per-seed drops of the compared statistic from the constant training delay to `spec`:
/// the same trained run evaluated twice, so the drop is paired by seed.
fn drops(rows: &[ReproRow], env: &str, m: Method, spec: &str) -> Vec<f64> {
    use super::delay_robustness::{SETTINGS, values};
    let (base, wide) = (values(rows, env, m, SETTINGS[0].1), values(rows, env, m, spec));
    if base.len() != wide.len() {
        return vec![];
    }
    base.iter().zip(&wide).map(|(b, w)| b - w).collect()
}

/// Delay robustness (ours): SMBS's return drops less than Delayed-Q's and AMDP's when the
/// delay varies widely around the training delay; and a widely varying delay costs every
/// method something.
fn delay_robustness(rows: &[ReproRow]) -> Vec<Claim> {
    use super::delay_robustness::{METHODS, SETTINGS, TASKS};
    let wide = [SETTINGS[2], SETTINGS[3]];
    let less_than = |other: Method| {
        let mut parts = vec![];
        for (env, _) in TASKS {
            for (label, spec) in wide {
                let part = above(&drops(rows, env, other, spec), &drops(rows, env, Method::Smbs, spec));
                parts.push((format!("{env} {label}: {other} drop − smbs drop"), part));
            }
        }
        all(&parts)
    };
    let mut hurts = vec![];
    for (env, _) in TASKS {
        for m in METHODS {
            let (label, spec) = SETTINGS[2];
            hurts.push((format!("{env} {m} {label}"), above_zero(&drops(rows, env, m, spec))));
        }
    }
    let e = Experiment::DelayRobustness;
    vec![
        claim(
            e,
            "dr-smbs-degrades-less-than-dq",
            "ours",
            "Trained at d = 5, SMBS loses less than Delayed-Q when the delay varies over [1, 9] (uniform or Markov)",
            less_than(Method::DelayedQ),
        ),
        claim(
            e,
            "dr-smbs-degrades-less-than-amdp",
            "ours",
            "Trained at d = 5, SMBS loses less than AMDP when the delay varies over [1, 9] (uniform or Markov)",
            less_than(Method::Amdp),
        ),
        claim(
            e,
            "dr-variance-costs-every-method",
            "ours",
            "Every method trained at d = 5 scores lower under a delay uniform on [1, 9] than at the constant d = 5",
            all(&hurts),
        ),
    ]
}

//! The Atari experiment: 7 games × d ∈ {5, 25} × {SMBS, Delayed-Q, AMDP}, sticky actions 0.2
//! (`delayrl reproduce --only atari`, feature `atari`).
//!
//! Per game: `q*` is trained once without delay and shared by SMBS (M = 20, α = 0, the
//! emulator as model) and Delayed-Q (the sticky-free emulator rollout); AMDP is trained at
//! each delay with the same number of steps. Every trained network is then evaluated in the
//! delayed game by the protocol. Stage one (the trainings) and stage two (the evaluations)
//! each run their items `jobs` at a time, and every item is cached in `atari/`, so a killed
//! run resumes where it stopped.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use super::plot::{BarPanel, BarSeries, Bars, method_color, save};
use super::{Experiment, ReproRow, Scale, progress};
use crate::atari::{AtariConfig, AtariGame, EmulatorModel, PAPER_GAMES};
use crate::env::Task;
use crate::error::{Error, Result, config_err};
use crate::eval::EvalResult;
use crate::policy::Method;
use crate::policy::{AmdpActions, PolicySpec, SmbsConfig};
use crate::train::RunDir;
use crate::train::atari::{AtariTrainConfig, evaluate, load_run, train};

/// The methods compared, in the paper's order.
pub const ATARI_METHODS: [Method; 3] = [Method::Smbs, Method::DelayedQ, Method::Amdp];

/// The Atari protocol at one scale.
#[derive(Clone, Debug, PartialEq)]
pub struct AtariScale {
    /// Games.
    pub games: Vec<&'static str>,
    /// Delays.
    pub delays: Vec<usize>,
    /// Agent steps of every training run (`q*` and each AMDP).
    pub steps: usize,
    /// Steps before the first update.
    pub learning_starts: usize,
    /// Steps between periodic evaluations (0: keep the final weights).
    pub eval_every: usize,
    /// Steps of each periodic evaluation.
    pub eval_steps: usize,
    /// Steps of the final evaluation of each (game, d, method).
    pub final_eval_steps: usize,
    /// SMBS paths.
    pub m: usize,
    /// The cap on agent steps per episode: ALE's usual 27,000, and 100 at tiny scale, since
    /// an evaluation runs its last episode to the end and a Freeway episode is 2,048 steps.
    pub max_episode_steps: usize,
}

impl AtariScale {
    /// The settings of `scale`.
    pub fn of(scale: Scale) -> Self {
        let games = PAPER_GAMES.to_vec();
        match scale {
            Scale::Paper => Self {
                games,
                delays: vec![5, 25],
                steps: 1_000_000,
                learning_starts: 10_000,
                eval_every: 100_000,
                eval_steps: 5_000,
                final_eval_steps: 10_000,
                m: 20,
                max_episode_steps: 27_000,
            },
            Scale::Quick => Self {
                games,
                delays: vec![5, 25],
                steps: 3_000,
                learning_starts: 500,
                eval_every: 0,
                eval_steps: 0,
                final_eval_steps: 300,
                m: 20,
                max_episode_steps: 27_000,
            },
            Scale::Tiny => Self {
                games: vec!["freeway"],
                delays: vec![5, 25],
                steps: 120,
                learning_starts: 60,
                eval_every: 0,
                eval_steps: 0,
                final_eval_steps: 30,
                m: 4,
                max_episode_steps: 100,
            },
        }
    }
    /// What the scale changes against the paper-scale budget, in words.
    pub fn describe(&self) -> String {
        format!(
            "{} games; {} agent steps per training run (paper scale: 1,000,000 — the paper does not state its budget, so that is ours), \
             learning starts at {}, {}; final evaluation {} agent steps per (game, d, method); SMBS M = {}, α = 0; sticky actions 0.2, \
             frameskip 4, one seed",
            self.games.len(),
            self.steps,
            self.learning_starts,
            if self.eval_every > 0 {
                format!(
                    "greedy evaluation of {} steps every {} steps with the best weights kept",
                    self.eval_steps, self.eval_every
                )
            } else {
                "the final weights kept (no periodic evaluation)".into()
            },
            self.final_eval_steps,
            self.m
        )
    }
    fn train_config(&self, delay: usize, amdp: bool) -> AtariTrainConfig {
        let mut cfg = AtariTrainConfig {
            steps: self.steps,
            delay,
            amdp,
            eval_every: self.eval_every,
            eval_steps: self.eval_steps,
            seed: 0,
            max_episode_steps: self.max_episode_steps,
            ..AtariTrainConfig::default()
        };
        cfg.ddqn.learning_starts = self.learning_starts;
        cfg
    }
    /// The games' settings: the defaults, with this scale's episode cap.
    fn game_config(&self) -> AtariConfig {
        AtariConfig { max_episode_steps: self.max_episode_steps, ..AtariConfig::default() }
    }
}

/// A training item: `q*` (delay `None`) or AMDP at a delay.
#[derive(Clone, Debug)]
struct TrainItem {
    game: &'static str,
    amdp_delay: Option<usize>,
}

impl TrainItem {
    fn dir(&self, out: &Path) -> RunDir {
        let name = match self.amdp_delay {
            None => "q-star".to_string(),
            Some(d) => format!("amdp-d{d}"),
        };
        RunDir::open(&out.join("atari").join(self.game).join(name))
    }
}

/// Measured costs, for the projection printed before the run.
struct Costs {
    env_step: f64,
    update: f64,
    /// The Q pass of one state (a greedy action) and of SMBS's `M` final states.
    q_one: f64,
    q_paths: f64,
}

fn measure_costs(game: &Arc<AtariGame>, m: usize) -> Result<Costs> {
    let cnn = crate::bench::atari::bench_cnn(game.game(), 3, m, false)?;
    let one = crate::bench::atari::bench_cnn(game.game(), 1, 1, false)?;
    let t = Instant::now();
    let mut rng = crate::rng::seeded(0, crate::rng::Stream::Env);
    let mut s = game.initial_state(&mut rng);
    for k in 0..200 {
        let out = game.transition(&s, k % game.num_actions(), &mut rng)?;
        s = if out.terminated { game.initial_state(&mut rng) } else { out.next };
    }
    let env_step = t.elapsed().as_secs_f64() / 200.0;
    Ok(Costs { env_step, update: cnn.update_us / 1e6, q_one: one.q_us / 1e6, q_paths: cnn.q_us / 1e6 })
}

/// Projected single-core seconds of the whole experiment. Every training step is charged a
/// greedy Q pass (an upper bound: ε-random steps skip it).
fn projection(sc: &AtariScale, c: &Costs) -> f64 {
    let runs = (sc.games.len() * (1 + sc.delays.len())) as f64;
    let updates = sc.steps.saturating_sub(sc.learning_starts) as f64 / 4.0;
    let periodic = sc.steps.checked_div(sc.eval_every).map_or(0.0, |n| (n * sc.eval_steps) as f64);
    let step = c.env_step + c.q_one;
    let train = runs * (sc.steps as f64 * step + updates * c.update + periodic * step);
    let evals: f64 = sc
        .delays
        .iter()
        .map(|&d| {
            // Each method steps the game once per decision. SMBS rolls M paths of d model
            // steps (each an env step) and values their M final states; Delayed-Q rolls one
            // path and values one state; AMDP values its augmented state.
            let smbs = sc.m as f64 * d as f64 * c.env_step + c.q_paths;
            let dq = d as f64 * c.env_step + c.q_one;
            sc.final_eval_steps as f64 * (smbs + dq + c.q_one + 3.0 * c.env_step)
        })
        .sum::<f64>()
        * sc.games.len() as f64;
    train + evals
}

/// The projected CPU seconds of the Atari experiment at each of `scales`, from costs
/// measured here on the first game (what `reproduce` prints before it runs, and
/// `bench-atari` after its figures).
pub fn projected_cpu_seconds(scales: &[Scale]) -> Result<Vec<f64>> {
    let Some(first) = scales.first() else { return Ok(vec![]) };
    let sc = AtariScale::of(*first);
    let game = Arc::new(AtariGame::new(sc.games[0], sc.game_config())?);
    let costs = measure_costs(&game, sc.m)?;
    Ok(scales.iter().map(|&s| projection(&AtariScale::of(s), &costs)).collect())
}

/// Runs the experiment into `out/atari` and returns its rows.
pub fn run(scale: Scale, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let sc = AtariScale::of(scale);
    let games: Vec<Arc<AtariGame>> =
        sc.games.iter().map(|g| AtariGame::new(g, sc.game_config()).map(Arc::new)).collect::<Result<_>>()?;
    let jobs = jobs.max(1);
    print_projection(&sc, &games[0], jobs)?;
    train_stage(&sc, &games, out, jobs)?;
    let rows = eval_stage(&sc, &games, out, jobs)?;
    plot(&sc, &rows, out)?;
    Ok(rows)
}

/// Prints the projected time of the whole experiment, from costs measured here.
fn print_projection(sc: &AtariScale, game: &Arc<AtariGame>, jobs: usize) -> Result<()> {
    let costs = measure_costs(game, sc.m)?;
    let cpu = projection(sc, &costs);
    let human =
        |secs: f64| if secs > 7200.0 { format!("{:.1} h", secs / 3600.0) } else { format!("{:.1} min", secs / 60.0) };
    eprintln!(
        "atari: projected CPU time {} ({} wall on {jobs} jobs, if the machine has {jobs} cores); measured here: {:.2} ms per env step, {:.0} ms per CNN update, {:.1} ms per Q of 1 state and {:.1} ms of {} states",
        human(cpu),
        human(cpu / jobs as f64),
        costs.env_step * 1e3,
        costs.update * 1e3,
        costs.q_one * 1e3,
        costs.q_paths * 1e3,
        sc.m
    );
    Ok(())
}

fn game_of(games: &[Arc<AtariGame>], name: &str) -> Result<Arc<AtariGame>> {
    games.iter().find(|g| g.game() == name).cloned().ok_or_else(|| config_err("game", format!("{name} was not loaded")))
}

/// Stage one's items: per game `q*`, then AMDP at each delay.
fn train_items(sc: &AtariScale) -> Vec<TrainItem> {
    let mut items = vec![];
    for &g in &sc.games {
        items.push(TrainItem { game: g, amdp_delay: None });
        for &d in &sc.delays {
            items.push(TrainItem { game: g, amdp_delay: Some(d) });
        }
    }
    items
}

/// The indices of `items` whose networks are not trained by their current config, and how
/// many of those hold a finished network of another config (redone).
fn train_pending(sc: &AtariScale, out: &Path, items: &[TrainItem]) -> (Vec<usize>, usize) {
    let pending: Vec<usize> = (0..items.len()).filter(|&i| !trained(sc, out, &items[i])).collect();
    let changed = pending.iter().filter(|&&i| items[i].dir(out).is_finished()).count();
    (pending, changed)
}

/// The indices of `evals` not evaluated by their current settings and networks, and how
/// many of those hold an evaluation made otherwise (redone).
fn eval_pending(sc: &AtariScale, out: &Path, evals: &[(&str, usize, Method)]) -> Result<(Vec<usize>, usize)> {
    let (mut pending, mut changed) = (vec![], 0);
    for (i, &(g, d, m)) in evals.iter().enumerate() {
        if cached_eval(sc, out, g, d, m)?.is_none() {
            pending.push(i);
            changed += eval_path(out, g, d, m).is_file() as usize;
        }
    }
    Ok((pending, changed))
}

/// Whether `item`'s network is trained by its current config.
fn trained(sc: &AtariScale, out: &Path, item: &TrainItem) -> bool {
    let dir = item.dir(out);
    dir.is_finished() && dir.config_matches(&sc.train_config(item.amdp_delay.unwrap_or(0), item.amdp_delay.is_some()))
}

/// Trains one item's network unless it is trained by its config already.
fn train_one(
    sc: &AtariScale,
    game: &Arc<AtariGame>,
    out: &Path,
    item: &TrainItem,
    bar: &indicatif::ProgressBar,
    workers: &crate::par::Workers,
) -> Result<()> {
    // A trained network is reused only for the config that trained it.
    if trained(sc, out, item) {
        bar.inc(sc.steps as u64);
        return Ok(());
    }
    let cfg = sc.train_config(item.amdp_delay.unwrap_or(0), item.amdp_delay.is_some());
    let dir = RunDir::recreate(item.dir(out).path())?;
    dir.write_config(&cfg)?;
    train(game, &cfg, Some(&dir), bar, workers)?;
    Ok(())
}

/// Stage one: every `q*` and AMDP network, `jobs` at a time; finished runs are kept.
fn train_stage(sc: &AtariScale, games: &[Arc<AtariGame>], out: &Path, jobs: usize) -> Result<()> {
    let items = train_items(sc);
    let (pending, changed) = train_pending(sc, out, &items);
    eprintln!("{}", crate::sweep::cache_line(&out.join("atari"), "networks", items.len(), pending.len(), changed));
    let bar = progress((items.len() * sc.steps) as u64, "atari train");
    // Each run's CNN passes take the cores the parallel runs leave, on a pool of its own
    // (one shared pool would queue every run's products on the same threads), and at most
    // two threads, since the passes split in halves. The bits do not depend on it.
    let threads = (crate::par::cores() / jobs).clamp(1, 2);
    let trained = crate::par::map(
        &items,
        jobs,
        |item| {
            let workers = crate::par::Workers::new(threads);
            train_one(sc, &game_of(games, item.game)?, out, item, &bar, &workers)
        },
        || {},
    );
    bar.finish_and_clear();
    trained.into_iter().collect::<Result<Vec<()>>>()?;
    Ok(())
}

/// Stage two's items: each (game, d, method).
fn eval_items(sc: &AtariScale) -> Vec<(&'static str, usize, Method)> {
    let mut evals = vec![];
    for &g in &sc.games {
        for &d in &sc.delays {
            for m in ATARI_METHODS {
                evals.push((g, d, m));
            }
        }
    }
    evals
}

fn eval_path(out: &Path, g: &str, d: usize, method: Method) -> std::path::PathBuf {
    out.join("atari").join(g).join(format!("eval-{method}-d{d}.json"))
}

/// The cached evaluation of `(g, d, method)` when the settings and networks that made it
/// are the current ones.
fn cached_eval(sc: &AtariScale, out: &Path, g: &str, d: usize, method: Method) -> Result<Option<EvalResult>> {
    let key = eval_key(sc, d, method)?;
    Ok(match crate::io::read_json::<EvalCache>(&eval_path(out, g, d, method)) {
        Ok(c) if c.key == key => Some(c.result),
        _ => None,
    })
}

/// Stage two: each (game, d, method) evaluated by the protocol, cached as JSON.
fn eval_stage(sc: &AtariScale, games: &[Arc<AtariGame>], out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let evals = eval_items(sc);
    let (pending, changed) = eval_pending(sc, out, &evals)?;
    eprintln!("{}", crate::sweep::cache_line(&out.join("atari"), "evaluations", evals.len(), pending.len(), changed));
    // SMBS's rollouts take the cores the parallel evaluations leave.
    let workers = (crate::par::cores() / jobs).max(1);
    let bar = progress(evals.len() as u64, "atari eval");
    let results = crate::par::map(
        &evals,
        jobs,
        |&(g, d, method)| -> Result<ReproRow> {
            let game = game_of(games, g)?;
            let key = eval_key(sc, d, method)?;
            let res = eval_one(sc, &game, out, d, method, workers)?;
            Ok(ReproRow {
                experiment: Experiment::Atari,
                id: format!("game={g},delay={d},method={method}"),
                env: g.into(),
                r: game.config().repeat_action_probability,
                delay: d,
                method,
                alpha: 0.0,
                seed: 0,
                steps: sc.steps,
                eval_steps: sc.eval_steps,
                final_eval_steps: sc.final_eval_steps,
                m: sc.m,
                fill: "random".into(),
                config: crate::io::short_hash(&key),
                variant: String::new(),
                ..ReproRow::default().with_eval(&res)
            })
        },
        || bar.inc(1),
    );
    bar.finish_and_clear();
    results.into_iter().collect()
}

/// Evaluates `(game, d, method)` unless its evaluation is cached; an evaluation is reused
/// only for the settings and the networks that made it.
fn eval_one(
    sc: &AtariScale,
    game: &Arc<AtariGame>,
    out: &Path,
    d: usize,
    method: Method,
    workers: usize,
) -> Result<EvalResult> {
    if let Some(res) = cached_eval(sc, out, game.game(), d, method)? {
        return Ok(res);
    }
    let result = evaluate_item(sc, game, out, d, method, workers)?;
    crate::io::write_json(
        &eval_path(out, game.game(), d, method),
        &EvalCache { key: eval_key(sc, d, method)?, result },
    )?;
    Ok(result)
}

/// A stage of the Atari experiment, as Slurm runs it: one array task per item.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The networks: per game `q*`, then AMDP at each delay.
    Train,
    /// The evaluations: per game, delay and method.
    Eval,
}

impl std::str::FromStr for Stage {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "train" => Ok(Self::Train),
            "eval" => Ok(Self::Eval),
            _ => Err(format!("'{s}' is not a stage; use 'train' or 'eval'")),
        }
    }
}

/// The indices of `stage`'s items at `scale` that are not done (trained, or evaluated, by
/// their current settings).
pub fn pending_items(scale: Scale, out: &Path, stage: Stage) -> Result<Vec<usize>> {
    let sc = AtariScale::of(scale);
    Ok(match stage {
        Stage::Train => train_pending(&sc, out, &train_items(&sc)).0,
        Stage::Eval => eval_pending(&sc, out, &eval_items(&sc))?.0,
    })
}

/// One item of `stage` (a Slurm array task): trains or evaluates it into `out/atari/`,
/// under the item's own lock, so a duplicated task leaves it to the first. Single-threaded.
pub fn run_item(scale: Scale, out: &Path, stage: Stage, index: usize) -> Result<()> {
    let sc = AtariScale::of(scale);
    // The item's lock, or `None` while another task holds it; then its game.
    let start = |name: String, game: &str| -> Result<Option<(crate::io::DirLock, Arc<AtariGame>)>> {
        match crate::io::lock_dir(&out.join("atari").join("slurm").join("locks").join(name)) {
            Err(Error::Locked { .. }) => Ok(None),
            lock => Ok(Some((lock?, Arc::new(AtariGame::new(game, sc.game_config())?)))),
        }
    };
    match stage {
        Stage::Train => {
            let items = train_items(&sc);
            let item = items.get(index).ok_or_else(|| past_last(index, items.len()))?;
            let Some((_lock, game)) = start(format!("train-{index}"), item.game)? else { return Ok(()) };
            train_one(&sc, &game, out, item, &indicatif::ProgressBar::hidden(), &crate::par::Workers::new(1))
        }
        Stage::Eval => {
            let items = eval_items(&sc);
            let &(g, d, method) = items.get(index).ok_or_else(|| past_last(index, items.len()))?;
            let Some((_lock, game)) = start(format!("eval-{index}"), g)? else { return Ok(()) };
            eval_one(&sc, &game, out, d, method, 1).map(|_| ())
        }
    }
}

fn past_last(index: usize, n: usize) -> Error {
    config_err("--index", format!("{index} is past the last item: this stage has {n} (0..={})", n.saturating_sub(1)))
}

/// A cached evaluation and the key of what made it.
#[derive(serde::Serialize, serde::Deserialize)]
struct EvalCache {
    key: String,
    result: EvalResult,
}

/// What an evaluation depends on: M, the evaluation steps, and the config of the network it
/// evaluates (AMDP's at `d`, or `q*`).
fn eval_key(sc: &AtariScale, d: usize, method: Method) -> Result<String> {
    let net = if method == Method::Amdp { sc.train_config(d, true) } else { sc.train_config(0, false) };
    let net = toml::to_string(&net).map_err(|e| config_err("atari", e))?;
    Ok(format!(
        "format={} m={} final_eval_steps={} network: {}",
        crate::train::FORMAT,
        sc.m,
        sc.final_eval_steps,
        net.replace('\n', "; ")
    ))
}

/// Evaluates `method` at delay `d` with its trained network: AMDP's own, or `q*` with the
/// emulator as the planners' model.
fn evaluate_item(
    sc: &AtariScale,
    game: &Arc<AtariGame>,
    out: &Path,
    d: usize,
    method: Method,
    workers: usize,
) -> Result<EvalResult> {
    let (g, n) = (game.game(), game.num_actions());
    let missing = || Error::Missing { what: format!("{g}: a trained network"), dir: out.display().to_string() };
    let spec = PolicySpec {
        delay: d,
        smbs: SmbsConfig { m: sc.m, alpha: 0.0 },
        max_amdp_states: 0,
        delays: crate::env::DelayConfig::constant(d),
        amdp_actions: AmdpActions::OneHot,
    };
    let g = sc.games.iter().copied().find(|x| *x == g).ok_or_else(missing)?;
    if method == Method::Amdp {
        let (net, _) = load_run(&TrainItem { game: g, amdp_delay: Some(d) }.dir(out), n, d * n)?.ok_or_else(missing)?;
        return evaluate(game, Method::Amdp, &net, None, &spec, sc.final_eval_steps, 1);
    }
    let (q, _) = load_run(&TrainItem { game: g, amdp_delay: None }.dir(out), n, 0)?.ok_or_else(missing)?;
    let model = EmulatorModel::new(game.clone(), workers);
    evaluate(game, method, &q, Some(&model), &spec, sc.final_eval_steps, 1)
}

fn plot(sc: &AtariScale, rows: &[ReproRow], out: &Path) -> Result<()> {
    let panels = sc
        .games
        .iter()
        .map(|&g| BarPanel {
            title: format!("{g}: score per episode (sticky actions 0.2)"),
            groups: sc.delays.iter().map(|d| format!("d={d}")).collect(),
            x_label: "delay d".into(),
            y_label: "score".into(),
            series: ATARI_METHODS
                .iter()
                .map(|&m| BarSeries {
                    label: m.name().into(),
                    color: method_color(m),
                    values: sc
                        .delays
                        .iter()
                        .map(|&d| {
                            let v = rows
                                .iter()
                                .find(|x| x.env == g && x.delay == d && x.method == m)
                                .map_or(f64::NAN, |x| x.mean_return);
                            (v, 0.0)
                        })
                        .collect(),
                })
                .collect(),
        })
        .collect();
    save(&Bars { title: "Atari: SMBS vs Delayed-Q vs AMDP".into(), panels }, &out.join("figures").join("atari"))
}

//! `cliff-paths` and `cliff-risk`: SMBS with the exact undelayed `q*` and the true model on
//! Cliff, for α ∈ {0, 0.25, 0.5, 0.75, 1} at slip 0.05 and 0.2, delay 5 (ours), the pending
//! actions filled with "up" at reset (ours). Records each episode's return and which cells
//! it visits.
//!
//! One run makes both experiments, whichever of the two `--only` names: the heat maps of
//! `cliff_paths` and the box plots of `cliff_risk` each draw all ten (slip, α) settings.
//! In `runs.csv`, though, each setting's row belongs to exactly one experiment, the one
//! whose claims read it, so that a claim and its rows name the same experiment:
//!
//! - slip 0.05 → `cliff-risk`. Its only claim, that α has little effect on the return,
//!   reads the return distributions, the risk figure's quantity.
//! - slip 0.2 → `cliff-paths`. It feeds both kinds of claim: that a higher α keeps the path
//!   farther from the cliff (the distances in the paths figure's titles) and that it gives
//!   less variable returns (the risk figure). We give it to the paths, the effect α acts
//!   through, so the spread claim, which reads the same rows, is a `cliff-paths` claim too.

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::plot::{BoxStat, Boxes, Heat, Heats, save};
use super::{Experiment, ReproRow, ScaleParams, progress};
use crate::env::{DelayConfig, Delayed, Env, QueueFill, Task};
use crate::envs::{self, Cliff};
use crate::error::{Result, config_err};
use crate::io;
use crate::model::TrueModel;
use crate::policy::Method;
use crate::policy::{Smbs, SmbsConfig, value_iteration};
use crate::rng::{RngExt, Stream, seeded};
use crate::stats::mean_std;

/// The slips of the study.
pub const SLIPS: [f64; 2] = [0.05, 0.2];
/// The experiment the rows of each of [`SLIPS`] belong to (see the module doc).
pub const SLIP_EXPERIMENTS: [Experiment; 2] = [Experiment::CliffRisk, Experiment::CliffPaths];
/// The α values of the study.
pub const ALPHAS: [f64; 5] = [0.0, 0.25, 0.5, 0.75, 1.0];
/// The delay (ours).
pub const DELAY: usize = 5;

/// One (slip, α) setting's episodes.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Setting {
    slip: f64,
    alpha: f64,
    returns: Vec<f64>,
    discounted: Vec<f64>,
    /// Fraction of episodes that visit each cell.
    visit_frac: Vec<f64>,
    /// Mean of `3 − row` over every visited state.
    distance: f64,
    steps: usize,
    total_reward: f64,
}

fn run_setting(slip: f64, alpha: f64, m: usize, episodes: usize) -> Result<Setting> {
    let task: Arc<dyn Task> = Arc::new(Cliff::new(slip)?);
    let q = value_iteration(&task.table().expect("tabular"), task.gamma(), 1e-10);
    let model = TrueModel::new(task.clone());
    let mut smbs = Smbs::new(SmbsConfig { m: if alpha > 0.0 { m.max(2) } else { m }, alpha })?;
    // The pending actions at reset are "up" (ours): a random fill walks into the cliff from
    // the start a quarter of the time per action, which would drown the effect of α.
    let mut env =
        Delayed::new(crate::env::wrap(task.clone()), DelayConfig::constant(DELAY).with_fill(QueueFill::Fixed(0)))?;
    let mut seeds = seeded((slip * 1000.0) as u64, Stream::Eval);
    let mut rng = seeded((slip * 1000.0) as u64, Stream::Planning);
    let n = task.observation_space().discrete_n().expect("tabular");
    let (mut returns, mut discounted, mut visits) = (vec![], vec![], vec![0usize; n]);
    let (mut dist_sum, mut dist_n, mut steps, mut total) = (0.0, 0usize, 0usize, 0.0);
    for _ in 0..episodes {
        let mut info = env.reset(Some(seeds.random()));
        let mut seen = vec![false; n];
        let (mut ret, mut disc, mut discount) = (0.0, 0.0, 1.0);
        loop {
            let s = env.inner().obs().index().expect("tabular");
            seen[s] = true;
            dist_sum += (3 - s / envs::cliff::COLS) as f64;
            dist_n += 1;
            let a = smbs.act(&info, &model, &q, &mut rng)?;
            let out = env.step(a)?;
            steps += 1;
            total += out.reward;
            ret += out.reward;
            disc += discount * out.reward;
            discount *= task.gamma();
            if out.terminated || out.truncated {
                break;
            }
            info = out.state;
        }
        returns.push(ret);
        discounted.push(disc);
        for (v, s) in visits.iter_mut().zip(seen) {
            *v += s as usize;
        }
    }
    Ok(Setting {
        slip,
        alpha,
        returns,
        discounted,
        visit_frac: visits.iter().map(|&v| v as f64 / episodes as f64).collect(),
        distance: dist_sum / dist_n.max(1) as f64,
        steps,
        total_reward: total,
    })
}

/// Runs (or reloads) every setting and draws both figures.
pub fn run(params: &ScaleParams, out: &Path, jobs: usize) -> Result<Vec<ReproRow>> {
    let dir = out.join("cliff");
    io::create_dir(&dir)?;
    let settings = run_settings(params, &dir, jobs)?;
    write_episodes(&settings, &dir)?;
    let figures = out.join("figures");
    plot_paths(&settings, &figures)?;
    plot_risk(&settings, &figures)?;
    to_rows(&settings, params)
}

/// The Cliff cache: the settings' results, with the layout version and everything that
/// made them, so that a cache made under other settings is redone, never reused.
#[derive(Serialize, Deserialize)]
struct Cache {
    format: u32,
    key: String,
    settings: Vec<Setting>,
}

/// The scale's settings of the experiment, in words: the rows' `config` hash is of this.
fn settings_text(params: &ScaleParams) -> String {
    format!("cliff episodes={} m={} fill=fixed:0 delay={DELAY}", params.cliff_episodes, params.m)
}

/// What the settings' results depend on, in words (the cache's key).
fn cache_key(params: &ScaleParams) -> String {
    format!("{} slips={SLIPS:?} alphas={ALPHAS:?}", settings_text(params))
}

/// Every (slip, α) setting, from the cache in `dir` or run and cached there.
fn run_settings(params: &ScaleParams, dir: &Path, jobs: usize) -> Result<Vec<Setting>> {
    let cache = dir.join(format!("settings-{}-m{}-fill-up.json", params.cliff_episodes, params.m));
    let key = cache_key(params);
    let total = SLIPS.len() * ALPHAS.len();
    let found = cache.is_file();
    // An older layout, or another key, is redone.
    let fresh = found.then(|| io::read_json::<Cache>(&cache).ok()).flatten();
    let fresh = fresh.filter(|c| c.format == crate::train::FORMAT && c.key == key);
    let (pending, changed) = match (&fresh, found) {
        (Some(_), _) => (0, 0),
        (None, true) => (total, total),
        (None, false) => (total, 0),
    };
    eprintln!("{}", crate::sweep::cache_line(dir, "settings", total, pending, changed));
    if let Some(c) = fresh {
        return Ok(c.settings);
    }
    let todo: Vec<(f64, f64)> = SLIPS.iter().flat_map(|&s| ALPHAS.iter().map(move |&a| (s, a))).collect();
    let bar = progress(todo.len() as u64, "cliff");
    let s = crate::par::map(
        &todo,
        jobs,
        |&(slip, alpha)| run_setting(slip, alpha, params.m, params.cliff_episodes),
        || bar.inc(1),
    );
    bar.finish_and_clear();
    let settings = s.into_iter().collect::<Result<Vec<_>>>()?;
    let c = Cache { format: crate::train::FORMAT, key, settings };
    io::write_json(&cache, &c)?;
    Ok(c.settings)
}

/// `dir/episodes.csv`: every episode's return, undiscounted and discounted.
fn write_episodes(settings: &[Setting], dir: &Path) -> Result<()> {
    #[derive(Serialize)]
    struct EpisodeRow {
        slip: f64,
        alpha: f64,
        episode: usize,
        r#return: f64,
        discounted: f64,
    }
    let episodes: Vec<EpisodeRow> = settings
        .iter()
        .flat_map(|s| {
            s.returns.iter().zip(&s.discounted).enumerate().map(|(i, (&r, &d))| EpisodeRow {
                slip: s.slip,
                alpha: s.alpha,
                episode: i,
                r#return: r,
                discounted: d,
            })
        })
        .collect();
    io::write_csv(&dir.join("episodes.csv"), &episodes)
}

/// The experiment a slip's rows belong to (see the module doc).
fn experiment_of(slip: f64) -> Result<Experiment> {
    let k = SLIPS.iter().position(|&s| s == slip);
    k.map(|k| SLIP_EXPERIMENTS[k]).ok_or_else(|| config_err("cliff", format!("slip {slip} is not one of {SLIPS:?}")))
}

/// One row per (slip, α) setting, each in the experiment of its slip.
fn to_rows(settings: &[Setting], params: &ScaleParams) -> Result<Vec<ReproRow>> {
    // The rows' hash keeps its text from before the cache had a key, so the committed rows
    // keep their `config` column.
    let config = io::short_hash(&settings_text(params));
    settings
        .iter()
        .map(|s| {
            let (mean, std) = mean_std(s.returns.iter().copied());
            Ok(ReproRow {
                experiment: experiment_of(s.slip)?,
                id: format!("slip={},alpha={}", s.slip, s.alpha),
                env: "cliff".into(),
                r: s.slip,
                delay: DELAY,
                method: Method::Smbs,
                alpha: s.alpha,
                seed: 0,
                steps: 0,
                eval_steps: 0,
                final_eval_steps: params.cliff_episodes,
                m: params.m,
                fill: "fixed:0".into(),
                config: config.clone(),
                variant: String::new(),
                mean_return: mean,
                std_return: std,
                mean_discounted: mean_std(s.discounted.iter().copied()).0,
                reward_per_step: s.total_reward / s.steps.max(1) as f64,
                episodes: s.returns.len(),
                // The fill ("up") cannot end a Cliff episode: only the goal, 11 moves
                // from the start, or the 200-step limit ends one.
                fill_decided: 0,
                cliff_distance: s.distance,
                ..ReproRow::default()
            })
        })
        .collect()
}

/// Heat maps of the cells each setting's episodes visit.
fn plot_paths(settings: &[Setting], figures: &Path) -> Result<()> {
    let cliff_cells: Vec<usize> = (0..envs::cliff::ROWS * envs::cliff::COLS).filter(|&c| Cliff::is_cliff(c)).collect();
    save(
        &Heats {
            title: format!(
                "Cliff: fraction of episodes visiting each cell (SMBS, exact q*, d = {DELAY}); cliff in brown"
            ),
            per_row: ALPHAS.len(),
            maps: settings
                .iter()
                .map(|s| Heat {
                    title: format!("slip {} α = {} (dist {:.2})", s.slip, s.alpha, s.distance),
                    rows: envs::cliff::ROWS,
                    cols: envs::cliff::COLS,
                    values: s.visit_frac.clone(),
                    marked: cliff_cells.clone(),
                })
                .collect(),
        },
        &figures.join("cliff_paths"),
    )
}

/// Box plots of the episode returns against α, one panel per slip.
fn plot_risk(settings: &[Setting], figures: &Path) -> Result<()> {
    save(
        &Boxes {
            title: "Cliff: episode return against α (box: quartiles; red dot: mean)".into(),
            x_label: "risk aversion α".into(),
            panels: SLIPS
                .iter()
                .map(|&slip| {
                    let boxes = settings
                        .iter()
                        .filter(|s| s.slip == slip)
                        .map(|s| BoxStat { label: format!("{}", s.alpha), values: s.returns.clone() })
                        .collect();
                    (format!("slip {slip}"), "episode return".to_string(), boxes)
                })
                .collect(),
        },
        &figures.join("cliff_risk"),
    )
}

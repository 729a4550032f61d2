//! Stochastic Model Based Simulation, SMBS(M, α): the paper's Eq. 1 and Algorithm 1.
//!
//! From `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`, sample `M` target states `s_t^{(i)}` by
//! rolling the pending actions through the model `μ`, then choose
//!
//! ```text
//! a_t = argmax_a  Q̄_M(a) − α·Q̂_M(a),
//! Q̄_M(a) = (1/M) Σ_i q*(s_t^{(i)}, a),   Q̂_M(a) = sqrt( Σ_i (q*(s_t^{(i)}, a) − Q̄_M(a))² / (M − 1) ).
//! ```
//!
//! The `M` paths advance together: one model call per delay step, one Q call at the end.
//! A path that reaches a terminal state is frozen there and contributes `q = 0`.

use serde::{Deserialize, Serialize};

use super::landing::LandingLaw;
use super::{QFunction, Scratch};
use crate::env::AugmentedState;
use crate::error::{Result, config_err};
use crate::model::{Model, Paths};
use crate::rng::Rng;
use crate::stats::argmax;

/// SMBS hyperparameters (the paper's defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmbsConfig {
    /// Number of sampled paths `M`.
    pub m: usize,
    /// Risk aversion α: the weight of the sample standard deviation.
    pub alpha: f64,
}

impl Default for SmbsConfig {
    fn default() -> Self {
        Self { m: 50, alpha: 0.01 }
    }
}

impl SmbsConfig {
    /// Checks the values: `M >= 1`, `α >= 0`, and `α > 0` needs `M >= 2` (a sample std).
    pub fn validate(&self) -> Result<()> {
        if self.m == 0 {
            return Err(config_err("smbs.m", "must be >= 1"));
        }
        crate::limits::at_most("smbs.m", self.m, crate::limits::MAX_PATHS)?;
        if !(self.alpha >= 0.0 && self.alpha.is_finite()) {
            return Err(config_err("smbs.alpha", "must be >= 0"));
        }
        if self.alpha > 0.0 && self.m < 2 {
            return Err(config_err(
                "smbs.alpha",
                format!("alpha = {} > 0 needs smbs.m >= 2 for a sample std (m = {})", self.alpha, self.m),
            ));
        }
        Ok(())
    }
}

/// The SMBS planner: its config and reusable buffers.
#[derive(Clone, Debug)]
pub struct Smbs {
    cfg: SmbsConfig,
    scratch: Scratch,
    actions: Vec<usize>,
    /// Under an i.i.d. random action delay, its law: each path samples when its pending
    /// actions land ([`super::landing`]).
    landing: Option<LandingLaw>,
    /// Each path's actions, tick by tick, when landings are sampled.
    ticks: Vec<Vec<usize>>,
}

/// `Q̄_M(a)`, `Q̂_M(a)` and the score `Q̄ − α·Q̂` of every action.
#[derive(Clone, Debug, PartialEq)]
pub struct SmbsScores {
    /// Sample mean of `q*(s_t^{(i)}, a)`.
    pub mean: Vec<f64>,
    /// Sample standard deviation (denominator `M − 1`; 0 when `M = 1`).
    pub std: Vec<f64>,
    /// `mean − α·std`.
    pub score: Vec<f64>,
}

impl Smbs {
    /// A planner; the config is validated.
    pub fn new(cfg: SmbsConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self { cfg, scratch: Scratch::default(), actions: vec![], landing: None, ticks: vec![] })
    }
    /// The planner for an action delay `process`: under an i.i.d. random one, each path
    /// samples when the pending actions land; otherwise (constant, or a Markov walk, an
    /// approximation docs/design.md §1.4 records) each pending action acts for one step.
    pub fn with_action_delay(mut self, process: &crate::env::DelayProcess) -> Self {
        self.landing = LandingLaw::new(process);
        self
    }
    /// The config.
    pub fn config(&self) -> &SmbsConfig {
        &self.cfg
    }

    /// The action of Eq. 1.
    pub fn act(&mut self, info: &AugmentedState, model: &dyn Model, q: &dyn QFunction, rng: &mut Rng) -> Result<usize> {
        Ok(argmax(&self.scores(info, model, q, rng)?.score))
    }

    /// The per-action statistics behind the choice.
    pub fn scores(
        &mut self,
        info: &AugmentedState,
        model: &dyn Model,
        q: &dyn QFunction,
        rng: &mut Rng,
    ) -> Result<SmbsScores> {
        let m = self.cfg.m;
        // Planning: roll the pending actions through μ, all M paths at once.
        let mut paths = Paths::replicate(&info.state, m);
        let pending = super::rollout_actions(info, super::Method::Smbs)?;
        // The law is lent out of `self` for the roll (a move, not a copy), and put back.
        match (self.landing.take(), &info.landing) {
            (Some(law), Some(landing)) => {
                let rolled = self.roll_sampled_landings(&law, landing, pending, &mut paths, model, rng);
                self.landing = Some(law);
                rolled?
            }
            (law, _) => {
                self.landing = law;
                for &a in pending {
                    if paths.terminated.iter().all(|&t| t) {
                        break;
                    }
                    self.actions.clear();
                    self.actions.resize(m, a);
                    model.sample_batch(&mut paths, &self.actions, rng)?;
                }
            }
        }
        // Evaluating: one Q call for the M target states.
        let mut values = std::mem::take(&mut self.scratch.q);
        q.q_batch(&paths.states, &mut values, &mut self.scratch)?;
        let n_actions = q.num_actions();
        let mut mean = vec![0.0; n_actions];
        for (i, row) in values.chunks_exact(n_actions).enumerate() {
            if !paths.terminated[i] {
                for (acc, &v) in mean.iter_mut().zip(row) {
                    *acc += v as f64;
                }
            }
        }
        mean.iter_mut().for_each(|x| *x /= m as f64);
        let mut std = vec![0.0; n_actions];
        if m > 1 {
            for (i, row) in values.chunks_exact(n_actions).enumerate() {
                for (a, acc) in std.iter_mut().enumerate() {
                    let v = if paths.terminated[i] { 0.0 } else { row[a] as f64 };
                    *acc += (v - mean[a]).powi(2);
                }
            }
            std.iter_mut().for_each(|x| *x = (*x / (m - 1) as f64).sqrt());
        }
        self.scratch.q = values;
        let score = mean.iter().zip(&std).map(|(mu, sd)| mu - self.cfg.alpha * sd).collect();
        Ok(SmbsScores { mean, std, score })
    }

    /// Each path draws when the pending actions land and rolls the actions the environment
    /// would apply tick by tick; a path whose chosen action has applied waits (held as if
    /// ended for the model, then released) while the longer ones roll on.
    fn roll_sampled_landings(
        &mut self,
        law: &LandingLaw,
        landing: &crate::env::ActionLanding,
        pending: &[usize],
        paths: &mut Paths,
        model: &dyn Model,
        rng: &mut Rng,
    ) -> Result<()> {
        let m = self.cfg.m;
        self.ticks.resize_with(m, Vec::new);
        for ticks in &mut self.ticks {
            law.sample_ticks(landing, pending, rng, ticks)?;
        }
        let longest = self.ticks.iter().map(Vec::len).max().unwrap_or(0);
        let mut waiting = vec![false; m];
        for tick in 0..longest {
            for (i, ticks) in self.ticks.iter().enumerate() {
                if ticks.len() == tick && !paths.terminated[i] {
                    (waiting[i], paths.terminated[i]) = (true, true);
                }
            }
            if paths.terminated.iter().all(|&t| t) {
                break;
            }
            self.actions.clear();
            self.actions.extend(self.ticks.iter().map(|t| t.get(tick).copied().unwrap_or(0)));
            model.sample_batch(paths, &self.actions, rng)?;
        }
        for (t, w) in paths.terminated.iter_mut().zip(waiting) {
            *t &= !w;
        }
        Ok(())
    }
}

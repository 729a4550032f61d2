//! A delayed agent: one method (SMBS, Delayed-Q, AMDP or a reference) with what it learns
//! — the undelayed `q*`, the model `μ`, or the AMDP's augmented Q-network.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::env::{AugmentedState, Obs, Space, Task, Transition};
use crate::error::{Error, Result, config_err};
use crate::model::{GaussianConfig, GaussianModel, Model, TabularModel, TrueModel};
use crate::nn::{Network, Trainable};
use crate::policy::{
    AmdpSolution, ExactBelief, MlpQ, Scratch, Smbs, SmbsConfig, delayed_q_action, oblivious_action, solve_amdp,
};
use crate::q::{Batch, Ddqn, DdqnConfig, Replay};
use crate::rng::{Rng, RngExt};
use crate::stats::argmax;

/// How a delayed agent chooses its action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SMBS(M, α) over the learned model and `q*` (the paper's method).
    Smbs,
    /// Most-likely propagation through the learned model, then `argmax q*`.
    DelayedQ,
    /// Double DQN on the augmented state `[s_{t-d}, onehot(a_{t-d}), …]`.
    Amdp,
    /// SMBS's `M → ∞` limit: the exact belief over the learned (or true) table.
    ExactBelief,
    /// `argmax q*(s_{t-d}, ·)`, ignoring the delay.
    Oblivious,
    /// The optimal AMDP policy, by value iteration on the true table (no learning).
    OptimalAmdp,
    /// Uniformly random actions (no learning).
    Random,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 7] = [
        Method::Smbs,
        Method::DelayedQ,
        Method::Amdp,
        Method::ExactBelief,
        Method::Oblivious,
        Method::OptimalAmdp,
        Method::Random,
    ];
    /// The name used in configs and files.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Smbs => "smbs",
            Method::DelayedQ => "delayed-q",
            Method::Amdp => "amdp",
            Method::ExactBelief => "exact-belief",
            Method::Oblivious => "oblivious",
            Method::OptimalAmdp => "optimal-amdp",
            Method::Random => "random",
        }
    }
    /// Whether the method learns anything (the others skip training).
    pub fn learns(&self) -> bool {
        !matches!(self, Method::OptimalAmdp | Method::Random)
    }
    /// Whether it plans through a model `μ`.
    pub fn uses_model(&self) -> bool {
        matches!(self, Method::Smbs | Method::DelayedQ | Method::ExactBelief)
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which model `μ` to learn or use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Tabular MLE for discrete tasks, the Gaussian MLP for continuous ones (the paper's).
    Auto,
    /// Tabular MLE counts.
    Tabular,
    /// Gaussian probabilistic MLP.
    Gaussian,
    /// The task's true dynamics (an oracle; nothing is learned).
    True,
}

/// The model an agent holds.
pub enum LearnedModel {
    /// Counts.
    Tabular(TabularModel),
    /// Gaussian MLP.
    Gaussian(GaussianModel),
    /// The oracle.
    True(TrueModel),
}

impl LearnedModel {
    /// The model, as a [`Model`].
    pub fn as_model(&self) -> &dyn Model {
        match self {
            LearnedModel::Tabular(m) => m,
            LearnedModel::Gaussian(m) => m,
            LearnedModel::True(m) => m,
        }
    }
}

/// A deep copy of what an agent has learned, to keep the best policy.
pub struct Snapshot {
    q: Option<Vec<(String, Tensor)>>,
    tabular: Option<TabularModel>,
    gaussian: Option<HashMap<String, Tensor>>,
}

/// Everything an agent needs to be built.
#[derive(Clone, Debug)]
pub struct AgentSpec {
    /// The method.
    pub method: Method,
    /// The delay `d`.
    pub delay: usize,
    /// The model kind.
    pub model: ModelKind,
    /// SMBS settings (α also weights the exact belief's std).
    pub smbs: SmbsConfig,
    /// The Q-learner's settings.
    pub ddqn: DdqnConfig,
    /// The Gaussian model's settings.
    pub gaussian: GaussianConfig,
    /// Refuse the optimal AMDP above this many augmented states.
    pub max_amdp_states: usize,
}

/// A delayed agent. See the module docs.
pub struct Agent {
    spec: AgentSpec,
    task: Arc<dyn Task>,
    space: Space,
    n_actions: usize,
    q: Option<Ddqn>,
    model: Option<LearnedModel>,
    smbs: Option<Smbs>,
    belief: Option<ExactBelief>,
    optimal: Option<AmdpSolution>,
    replay: Replay,
    scratch: Scratch,
    feat: Vec<f32>,
    next_feat: Vec<f32>,
    batch: Batch,
}

impl Agent {
    /// Builds the agent for `task`, drawing initial weights from `rng`.
    pub fn new(task: Arc<dyn Task>, spec: AgentSpec, rng: &mut Rng) -> Result<Self> {
        spec.smbs.validate()?;
        spec.ddqn.validate()?;
        spec.gaussian.validate()?;
        let space = task.observation_space();
        let n_actions = task.num_actions();
        let state_dim = space.feature_dim();
        let q_dim = if spec.method == Method::Amdp { state_dim + spec.delay * n_actions } else { state_dim };
        let q = if spec.method.learns() {
            Some(Ddqn::new(q_dim, n_actions, task.gamma(), spec.ddqn.clone(), rng)?)
        } else {
            None
        };
        let model = if spec.method.uses_model() {
            Some(Self::build_model(&task, &space, spec.model, &spec.gaussian, rng)?)
        } else {
            None
        };
        let smbs = if spec.method == Method::Smbs { Some(Smbs::new(spec.smbs.clone())?) } else { None };
        let optimal = if spec.method == Method::OptimalAmdp {
            let table = task.table().ok_or_else(|| {
                config_err("method", format!("optimal-amdp needs a tabular task; {} is continuous", task.name()))
            })?;
            Some(solve_amdp(&table, task.gamma(), spec.delay, 1e-9, spec.max_amdp_states)?)
        } else {
            None
        };
        if spec.method == Method::ExactBelief && space.discrete_n().is_none() {
            return Err(config_err(
                "method",
                format!("exact-belief needs a tabular task; {} is continuous", task.name()),
            ));
        }
        let mut agent = Self {
            replay: Replay::new(q_dim, if q.is_some() { spec.ddqn.buffer_size } else { 1 }),
            spec,
            task,
            space,
            n_actions,
            q,
            model,
            smbs,
            belief: None,
            optimal,
            scratch: Scratch::default(),
            feat: vec![0.0; q_dim],
            next_feat: vec![0.0; q_dim],
            batch: Batch::default(),
        };
        agent.refresh_belief();
        Ok(agent)
    }

    fn build_model(
        task: &Arc<dyn Task>,
        space: &Space,
        kind: ModelKind,
        gaussian: &GaussianConfig,
        rng: &mut Rng,
    ) -> Result<LearnedModel> {
        let kind = match (kind, space) {
            (ModelKind::Auto, Space::Discrete { .. }) => ModelKind::Tabular,
            (ModelKind::Auto, Space::Box { .. }) => ModelKind::Gaussian,
            (k, _) => k,
        };
        Ok(match (kind, space) {
            (ModelKind::Tabular, Space::Discrete { n }) => {
                LearnedModel::Tabular(TabularModel::new(*n, task.num_actions()))
            }
            (ModelKind::Gaussian, Space::Box { .. }) => {
                LearnedModel::Gaussian(GaussianModel::new(space, task.num_actions(), gaussian.clone(), rng)?)
            }
            (ModelKind::True, _) => LearnedModel::True(TrueModel::new(task.clone())),
            (k, _) => {
                return Err(config_err(
                    "model",
                    format!("{k:?} does not fit {}'s {space} states", task.name()).to_lowercase(),
                ));
            }
        })
    }

    /// The method.
    pub fn method(&self) -> Method {
        self.spec.method
    }
    /// The learned Q-learner, if the method has one.
    pub fn ddqn(&self) -> Option<&Ddqn> {
        self.q.as_ref()
    }
    /// The model, if the method plans through one.
    pub fn model(&self) -> Option<&LearnedModel> {
        self.model.as_ref()
    }

    /// Rebuilds the exact-belief table from the current model (the true table for the
    /// oracle). Cheap for the small tabular tasks; training calls it periodically.
    pub fn refresh_belief(&mut self) {
        if self.spec.method != Method::ExactBelief {
            return;
        }
        let table = match &self.model {
            Some(LearnedModel::Tabular(m)) => Some(m.to_table()),
            Some(LearnedModel::True(_)) => self.task.table(),
            _ => None,
        };
        self.belief = table.map(|t| ExactBelief::new(t, self.spec.smbs.alpha));
    }

    /// The AMDP's features `[features(s_{t-d}), onehot(a_{t-d}), …, onehot(a_{t-1})]`.
    fn augmented_features(info: &AugmentedState, space_dim: usize, n_actions: usize, out: &mut [f32]) {
        info.state.write_features(&mut out[..space_dim]);
        let rest = &mut out[space_dim..];
        rest.fill(0.0);
        for (k, &a) in info.pending_actions.iter().enumerate() {
            rest[k * n_actions + a] = 1.0;
        }
    }

    /// Chooses `a_t` from `I_t` (no exploration).
    pub fn act(&mut self, info: &AugmentedState, rng: &mut Rng) -> Result<usize> {
        let n = self.n_actions;
        Ok(match self.spec.method {
            Method::Random => rng.random_range(0..n),
            Method::OptimalAmdp => self.optimal.as_ref().expect("built with the method").act(info)?,
            Method::Amdp => {
                Self::augmented_features(info, self.space.feature_dim(), n, &mut self.feat);
                let q = self.q.as_ref().expect("AMDP learns");
                q.q().predict(&self.feat, 1, &mut self.scratch.q, &mut self.scratch.ws);
                argmax(&self.scratch.q)
            }
            method => {
                let q = MlpQ { net: self.q.as_ref().expect("learns q*").q() };
                let model = self.model.as_ref().map(|m| m.as_model());
                match method {
                    Method::Smbs => {
                        self.smbs.as_mut().expect("built").act(info, model.expect("uses a model"), &q, rng)?
                    }
                    Method::DelayedQ => delayed_q_action(info, model.expect("uses a model"), &q, &mut self.scratch)?,
                    Method::Oblivious => oblivious_action(info, &q, &mut self.scratch)?,
                    Method::ExactBelief => self.belief.as_ref().expect("refreshed").act(info, &q, &mut self.scratch)?,
                    _ => unreachable!("handled above"),
                }
            }
        })
    }

    /// Stores what one agent step revealed (Algorithm 2, line 9): the undelayed transition
    /// for `q*` and the model, or the augmented one `(I_t, a_t, r_{t-d}, I_{t+1})` for AMDP.
    pub fn observe(
        &mut self,
        info: &AugmentedState,
        action: usize,
        next_info: &AugmentedState,
        tr: &Transition,
    ) -> Result<()> {
        if self.q.is_none() {
            return Ok(());
        }
        if self.spec.method == Method::Amdp {
            let (dim, n) = (self.space.feature_dim(), self.n_actions);
            Self::augmented_features(info, dim, n, &mut self.feat);
            Self::augmented_features(next_info, dim, n, &mut self.next_feat);
            self.replay.push(&self.feat, action, tr.reward, &self.next_feat, tr.terminated);
            return Ok(());
        }
        tr.state.write_features(&mut self.feat);
        tr.next_state.write_features(&mut self.next_feat);
        self.replay.push(&self.feat, tr.action, tr.reward, &self.next_feat, tr.terminated);
        if let Some(LearnedModel::Tabular(m)) = &mut self.model {
            let (s, n) = (index(&tr.state)?, index(&tr.next_state)?);
            m.observe(s, tr.action, n, tr.terminated)?;
        }
        Ok(())
    }

    /// One Q update from replay (skipped while the buffer is empty).
    pub fn train_q(&mut self, rng: &mut Rng) -> Result<()> {
        if let Some(q) = &mut self.q {
            if !self.replay.is_empty() {
                self.replay.sample_into(self.spec.ddqn.batch_size, rng, &mut self.batch);
                q.update(&self.batch)?;
            }
        }
        Ok(())
    }

    /// One Gaussian-model update from the undelayed replay (other models learn by counting).
    pub fn train_model(&mut self, batch_size: usize, rng: &mut Rng) -> Result<()> {
        if let Some(LearnedModel::Gaussian(m)) = &mut self.model {
            if !self.replay.is_empty() {
                self.replay.sample_into(batch_size, rng, &mut self.batch);
                m.update(&self.batch)?;
            }
        }
        Ok(())
    }

    /// A deep copy of the learned parts.
    pub fn snapshot(&self) -> Result<Snapshot> {
        let q = match &self.q {
            Some(q) => {
                Some(q.q().tensors("").into_iter().map(|(n, t)| Ok((n, t.copy()?))).collect::<Result<Vec<_>>>()?)
            }
            None => None,
        };
        let (tabular, gaussian) = match &self.model {
            Some(LearnedModel::Tabular(m)) => (Some(m.clone()), None),
            Some(LearnedModel::Gaussian(m)) => (None, Some(m.snapshot()?)),
            _ => (None, None),
        };
        Ok(Snapshot { q, tabular, gaussian })
    }

    /// Restores a [`Agent::snapshot`].
    pub fn restore(&mut self, snap: &Snapshot) -> Result<()> {
        if let (Some(q), Some(w)) = (&mut self.q, &snap.q) {
            q.q_mut().set_tensors(&w.iter().cloned().collect(), "")?;
        }
        match (&mut self.model, &snap.tabular, &snap.gaussian) {
            (Some(LearnedModel::Tabular(m)), Some(t), _) => *m = t.clone(),
            (Some(LearnedModel::Gaussian(m)), _, Some(g)) => m.restore(g)?,
            _ => {}
        }
        self.refresh_belief();
        Ok(())
    }

    /// Restores only the Q-network of a snapshot, keeping the current model.
    pub fn restore_q(&mut self, snap: &Snapshot) -> Result<()> {
        if let (Some(q), Some(w)) = (&mut self.q, &snap.q) {
            q.q_mut().set_tensors(&w.iter().cloned().collect(), "")?;
        }
        Ok(())
    }

    /// `q(s, ·)` of every state of a discrete task, from the agent's Q-network.
    pub fn q_table(&self) -> Option<Vec<Vec<f32>>> {
        let n = self.space.discrete_n()?;
        let q = self.q.as_ref()?.q();
        let (mut x, mut out, mut ws) = (vec![0.0; n], vec![], crate::nn::Workspace::default());
        Some(
            (0..n)
                .map(|s| {
                    Obs::Discrete(s).write_features(&mut x);
                    q.predict(&x, 1, &mut out, &mut ws);
                    out.clone()
                })
                .collect(),
        )
    }

    /// Writes the learned parts to `dir` (`q.safetensors`, `model.safetensors`).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let write = |name: &str, f: &dyn Fn(&Path) -> Result<()>| -> Result<()> {
            let tmp = dir.join(format!("{name}.tmp"));
            f(&tmp)?;
            std::fs::rename(&tmp, dir.join(name))
                .map_err(|e| Error::Io { path: dir.join(name).display().to_string(), err: e })
        };
        if let Some(q) = &self.q {
            write("q.safetensors", &|p| Ok(q.q().save(p)?))?;
        }
        match &self.model {
            Some(LearnedModel::Tabular(m)) => write("model.safetensors", &|p| m.save(p))?,
            Some(LearnedModel::Gaussian(m)) => write("model.safetensors", &|p| m.save(p))?,
            _ => {}
        }
        Ok(())
    }

    /// Reads what [`Agent::save`] wrote.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        if let Some(q) = &mut self.q {
            q.q_mut().load(&dir.join("q.safetensors"))?;
        }
        match &mut self.model {
            Some(LearnedModel::Tabular(m)) => m.load(&dir.join("model.safetensors"))?,
            Some(LearnedModel::Gaussian(m)) => m.load(&dir.join("model.safetensors"))?,
            _ => {}
        }
        self.refresh_belief();
        Ok(())
    }
}

fn index(obs: &Obs) -> Result<usize> {
    obs.index().ok_or_else(|| config_err("model", "the tabular model needs discrete states"))
}

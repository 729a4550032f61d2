//! A delayed agent: one method (SMBS, Delayed-Q, AMDP or a reference) with what it learns
//! — the undelayed `q*`, the model `μ`, or the AMDP's augmented Q-network.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::env::{AugmentedState, DelayConfig, Delayed, DelayedStep, Obs, QueueFill, Space, Task, Transition};
use crate::error::{Error, Result, config_err};
use crate::eval::{EvalResult, evaluate_env};
use crate::io;
use crate::model::{GaussianConfig, GaussianModel, Model, TabularModel, TrueModel};
use crate::nn::{Network, TileCode, Trainable, Weights};
use crate::policy::{AmdpActions, DelayedPolicy, Learned, Method, MlpQ, PolicySpec, SmbsConfig, amdp_features};
use crate::q::{Batch, Ddqn, DdqnConfig, Replay};
use crate::rng::Rng;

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
    q: Option<Weights>,
    fill_q: Option<Weights>,
    tabular: Option<TabularModel>,
    gaussian: Option<HashMap<String, Tensor>>,
}

/// Everything an agent needs to be built.
#[derive(Clone, Debug)]
pub struct AgentSpec {
    /// The method.
    pub method: Method,
    /// The delay `d` (under a random delay, its largest value).
    pub delay: usize,
    /// AMDP's action slots (at least `delay`).
    pub amdp_slots: usize,
    /// How AMDP's network reads each slot.
    pub amdp_actions: AmdpActions,
    /// The delay itself (the optimal AMDP is solved for it).
    pub delays: DelayConfig,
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
    /// Minibatch of a Gaussian-model update.
    pub model_batch_size: usize,
}

impl AgentSpec {
    /// The input code of the method's Q-network (`ddqn.features`, else the task's
    /// default; AMDP's passes its pending actions through); `None` for raw features.
    pub fn q_code(&self, task: &dyn Task) -> Result<Option<TileCode>> {
        let rest = self.q_dim(task) - task.observation_space().feature_dim();
        self.ddqn.features_for(task.name()).code(&task.observation_space(), rest)
    }

    /// The width of the method's Q-network's raw input: the state's features, and AMDP's
    /// action slots after them.
    pub fn q_dim(&self, task: &dyn Task) -> usize {
        let state_dim = task.observation_space().feature_dim();
        if self.method == Method::Amdp {
            state_dim + self.amdp_slots * self.amdp_actions.width(task.num_actions())
        } else {
            state_dim
        }
    }

    /// Checks the spec against `task` without building anything: every setting's range,
    /// the model against the state space, and the exact references against the task (the
    /// optimal AMDP's size is counted, not solved).
    pub fn validate(&self, task: &dyn Task) -> Result<()> {
        self.smbs.validate()?;
        self.ddqn.validate()?;
        self.gaussian.validate()?;
        let space = task.observation_space();
        if self.method.learns() {
            self.q_code(task)?;
        }
        if self.method.uses_model() {
            resolve_model(self.model, &space, task)?;
        }
        let tabular =
            |what: &str| config_err("method", format!("{what} needs a tabular task; {} is continuous", task.name()));
        // Without a delay there is no fill to choose.
        let greedy = self.delays.fill == QueueFill::Greedy && self.delays.total() > 0;
        if greedy && !self.method.learns() && task.table().is_none() {
            return Err(config_err(
                "fill",
                format!(
                    "'greedy' needs an undelayed q*: {} learns none, and {} has no table for the exact one; use 'random' or 'fixed:K'",
                    self.method,
                    task.name()
                ),
            ));
        }
        let hidden = self.delays.hides_age();
        if hidden && crate::policy::plans_on_age(self.method) {
            return Err(crate::policy::hidden_timestamps_refusal(self.method));
        }
        if hidden && self.method == Method::ExactBelief {
            // The age filter needs the arrival law: an i.i.d. delay, a constant action delay.
            crate::policy::ArrivalLaw::new(&self.delays)?;
        }
        match self.method {
            Method::ExactBelief if space.discrete_n().is_none() => Err(tabular("exact-belief")),
            Method::OptimalAmdp if crate::policy::landing_amdp::solves(&self.delays) => {
                let table = task.table().ok_or_else(|| tabular("optimal-amdp"))?;
                let (ns, na, max_e) = (table.n_states(), table.n_actions(), self.delays.action.max());
                crate::policy::landing_amdp_size(ns, na, max_e, self.max_amdp_states).map(|_| ())
            }
            Method::OptimalAmdp if self.delays.constant_split().is_none() => {
                let table = task.table().ok_or_else(|| tabular("optimal-amdp"))?;
                crate::policy::random_amdp_size(table.n_states(), table.n_actions(), &self.delays, self.max_amdp_states)
                    .map(|_| ())
            }
            Method::OptimalAmdp => {
                let table = task.table().ok_or_else(|| tabular("optimal-amdp"))?;
                let size = (table.n_actions() as f64).powi(self.delay as i32) * table.n_states() as f64;
                if size > self.max_amdp_states as f64 {
                    return Err(config_err(
                        "max_amdp_states",
                        format!(
                            "the optimal AMDP needs {size} augmented states, above the limit of {}",
                            self.max_amdp_states
                        ),
                    ));
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// The model kind `kind` stands for on `space` (`auto`: counts for discrete states, the
/// Gaussian MLP for continuous ones), or an error when it does not fit.
fn resolve_model(kind: ModelKind, space: &Space, task: &dyn Task) -> Result<ModelKind> {
    let resolved = match (kind, space) {
        (ModelKind::Auto, Space::Discrete { .. }) => ModelKind::Tabular,
        (ModelKind::Auto, Space::Box { .. }) => ModelKind::Gaussian,
        (k, _) => k,
    };
    match (resolved, space) {
        (ModelKind::Tabular, Space::Discrete { .. })
        | (ModelKind::Gaussian, Space::Box { .. })
        | (ModelKind::True, _) => Ok(resolved),
        (k, _) => {
            Err(config_err("model", format!("{k:?} does not fit {}'s {space} states", task.name()).to_lowercase()))
        }
    }
}

/// The undelayed `q*` behind the greedy fill ([`QueueFill::Greedy`]).
enum FillQ {
    /// The method's own `q*` (SMBS, Delayed-Q, the exact belief, the oblivious policy).
    Own,
    /// AMDP's Q-network reads augmented states, so AMDP learns an undelayed `q*` beside it
    /// for the fill alone: from the same revealed transitions, with the same settings and
    /// update schedule as the other methods' `q*`, so every method's fill is as good.
    Beside(Box<Ddqn>, Replay),
    /// A method that learns nothing fills from the exact `q*` of the task's table.
    Exact(crate::policy::TableQ),
}

/// A delayed agent. See the module docs.
pub struct Agent {
    spec: AgentSpec,
    space: Space,
    n_actions: usize,
    q: Option<Ddqn>,
    /// The greedy fill's `q*`; `None` under other fills.
    fill_q: Option<FillQ>,
    model: Option<LearnedModel>,
    policy: Box<dyn DelayedPolicy>,
    replay: Replay,
    feat: Vec<f32>,
    next_feat: Vec<f32>,
    batch: Batch,
}

/// The learned parts of an agent, lent to its policy. A macro rather than a method so the
/// borrow of `q` and `model` stays apart from the mutable borrow of the policy.
macro_rules! learned {
    ($agent:expr, $mlp:ident) => {{
        $mlp = $agent.q.as_ref().map(|q| MlpQ { net: q.q() });
        Learned {
            q: $mlp.as_ref().map(|q| q as &dyn crate::policy::QFunction),
            model: $agent.model.as_ref().map(|m| m.as_model()),
            augmented: $agent.q.as_ref().map(|q| q.q() as &dyn Network),
        }
    }};
}

impl Agent {
    /// Builds the agent for `task`, drawing initial weights from `rng`.
    pub fn new(task: Arc<dyn Task>, spec: AgentSpec, rng: &mut Rng) -> Result<Self> {
        spec.validate(task.as_ref())?;
        let space = task.observation_space();
        let n_actions = task.num_actions();
        let state_dim = space.feature_dim();
        let q_dim = spec.q_dim(task.as_ref());
        let q = if spec.method.learns() {
            let code = spec.q_code(task.as_ref())?;
            Some(Ddqn::coded(q_dim, code, n_actions, task.gamma(), spec.ddqn.clone(), rng)?)
        } else {
            None
        };
        let model = if spec.method.uses_model() {
            Some(Self::build_model(&task, &space, spec.model, &spec.gaussian, rng)?)
        } else {
            None
        };
        let policy_spec = PolicySpec {
            delay: spec.delay,
            smbs: spec.smbs.clone(),
            max_amdp_states: spec.max_amdp_states,
            delays: spec.delays.clone(),
            amdp_actions: spec.amdp_actions,
        };
        let policy = crate::policy::build(spec.method, &policy_spec, task.as_ref())?;
        let fill = if spec.delays.total() > 0 { spec.delays.fill } else { QueueFill::Random };
        let fill_q = match (fill, spec.method) {
            (QueueFill::Greedy, Method::Amdp) => Some(FillQ::Beside(
                Box::new(Ddqn::coded(
                    state_dim,
                    spec.ddqn.features_for(task.name()).code(&space, 0)?,
                    n_actions,
                    task.gamma(),
                    spec.ddqn.clone(),
                    rng,
                )?),
                Replay::new(state_dim, spec.ddqn.buffer_size),
            )),
            (QueueFill::Greedy, m) if m.learns() => Some(FillQ::Own),
            (QueueFill::Greedy, _) => {
                let table = task.table().ok_or_else(|| config_err("fill", "'greedy' needs a q*"))?;
                Some(FillQ::Exact(crate::policy::value_iteration(&table, task.gamma(), 1e-10)))
            }
            _ => None,
        };
        let mut agent = Self {
            fill_q,
            replay: Replay::new(q_dim, if q.is_some() { spec.ddqn.buffer_size } else { 1 }),
            spec,
            space,
            n_actions,
            q,
            model,
            policy,
            feat: vec![0.0; q_dim],
            next_feat: vec![0.0; q_dim],
            batch: Batch::default(),
        };
        agent.refresh_belief()?;
        Ok(agent)
    }

    fn build_model(
        task: &Arc<dyn Task>,
        space: &Space,
        kind: ModelKind,
        gaussian: &GaussianConfig,
        rng: &mut Rng,
    ) -> Result<LearnedModel> {
        Ok(match (resolve_model(kind, space, task.as_ref())?, space) {
            (ModelKind::Tabular, Space::Discrete { n }) => {
                LearnedModel::Tabular(TabularModel::new(*n, task.num_actions()))
            }
            (ModelKind::Gaussian, _) => {
                LearnedModel::Gaussian(GaussianModel::new(space, task.num_actions(), gaussian.clone(), rng)?)
            }
            _ => LearnedModel::True(TrueModel::new(task.clone())),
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

    /// Lets the policy rebuild what it derives from the learned parts (the exact belief's
    /// table from the current counts). Cheap for the small tabular tasks; training calls it
    /// periodically.
    pub fn refresh_belief(&mut self) -> Result<()> {
        let mlp;
        let learned = learned!(self, mlp);
        self.policy.refresh(learned)
    }

    /// Chooses `a_t` from `I_t` (no exploration).
    pub fn act(&mut self, info: &AugmentedState, rng: &mut Rng) -> Result<usize> {
        let mlp;
        let learned = learned!(self, mlp);
        self.policy.act(info, learned, rng)
    }

    /// Shows the policy an information state it does not act on (an exploration step).
    pub fn track(&mut self, info: &AugmentedState) -> Result<()> {
        self.policy.track(info)
    }

    /// Stores what one agent step revealed (Algorithm 2, line 9): each undelayed transition
    /// for `q*` and the model, or the augmented one `(I_t, a_t, r, I_{t+1})` for AMDP.
    pub fn observe(&mut self, info: &AugmentedState, action: usize, step: &DelayedStep) -> Result<()> {
        if self.q.is_none() {
            return Ok(());
        }
        if self.spec.method == Method::Amdp {
            let (dim, n) = (self.space.feature_dim(), self.n_actions);
            let code = self.spec.amdp_actions;
            amdp_features(info, dim, n, code, &mut self.feat)?;
            amdp_features(&step.state, dim, n, code, &mut self.next_feat)?;
            self.replay.push(&self.feat, action, step.reward, &self.next_feat, step.terminated);
            if let Some(FillQ::Beside(_, replay)) = &mut self.fill_q {
                for tr in &step.transitions {
                    let (x, x2) = (&mut self.feat[..dim], &mut self.next_feat[..dim]);
                    tr.state.write_features(x);
                    tr.next_state.write_features(x2);
                    replay.push(x, tr.action, tr.reward, x2, tr.terminated);
                }
            }
            return Ok(());
        }
        step.transitions.iter().try_for_each(|tr| self.observe_transition(tr))
    }

    /// Stores one undelayed transition.
    fn observe_transition(&mut self, tr: &Transition) -> Result<()> {
        tr.state.write_features(&mut self.feat);
        tr.next_state.write_features(&mut self.next_feat);
        self.replay.push(&self.feat, tr.action, tr.reward, &self.next_feat, tr.terminated);
        if let Some(LearnedModel::Tabular(m)) = &mut self.model {
            let (s, n) = (index(&tr.state)?, index(&tr.next_state)?);
            m.observe(s, tr.action, n, tr.terminated)?;
        }
        Ok(())
    }

    /// Checks that the Q-network and the Gaussian model hold finite weights, naming the one
    /// that diverged.
    pub fn check_finite(&self) -> Result<()> {
        let diverged =
            |learner: &str| Error::Diverged { learner: learner.into(), step: 0, quantity: "its weights".into() };
        if let Some(q) = &self.q
            && !q.q().all_finite()?
        {
            return Err(diverged("q"));
        }
        if let Some(LearnedModel::Gaussian(m)) = &self.model
            && !m.all_finite()?
        {
            return Err(diverged("the Gaussian model"));
        }
        if let Some(FillQ::Beside(q, _)) = &self.fill_q
            && !q.q().all_finite()?
        {
            return Err(diverged("the fill's q"));
        }
        Ok(())
    }

    /// One Q update from replay (skipped while the buffer is empty).
    pub fn train_q(&mut self, rng: &mut Rng) -> Result<()> {
        if let Some(q) = &mut self.q
            && !self.replay.is_empty()
        {
            self.replay.sample_into(self.spec.ddqn.batch_size, rng, &mut self.batch);
            q.update(&self.batch)?;
        }
        if let Some(FillQ::Beside(q, replay)) = &mut self.fill_q
            && !replay.is_empty()
        {
            replay.sample_into(self.spec.ddqn.batch_size, rng, &mut self.batch);
            q.update(&self.batch)?;
        }
        Ok(())
    }

    /// The greedy fill's action on the true state `obs`: `argmax_a q*(obs, a)` of the fill's
    /// `q*` (see [`FillQ`]); an error when the agent was built for another fill.
    pub fn fill_action(&mut self, obs: &Obs) -> Result<usize> {
        let net = match &self.fill_q {
            Some(FillQ::Own) => self.q.as_ref().map(|q| q.q()),
            Some(FillQ::Beside(q, _)) => Some(q.q()),
            Some(FillQ::Exact(table)) => return Ok(crate::stats::argmax(table.row(index(obs)?))),
            None => None,
        };
        let net = net.ok_or_else(|| config_err("fill", "the agent was not built for the greedy fill"))?;
        let mut x = vec![0.0; self.space.feature_dim()];
        obs.write_features(&mut x);
        let mut out = vec![];
        net.predict(&x, 1, &mut out, &mut crate::nn::Workspace::default());
        Ok(crate::stats::argmax(&out))
    }

    /// One Gaussian-model update from the undelayed replay (other models learn by counting).
    pub fn train_model(&mut self, rng: &mut Rng) -> Result<()> {
        if let Some(LearnedModel::Gaussian(m)) = &mut self.model
            && !self.replay.is_empty()
        {
            self.replay.sample_into(self.spec.model_batch_size, rng, &mut self.batch);
            m.update(&self.batch)?;
        }
        Ok(())
    }

    /// A deep copy of the learned parts.
    pub fn snapshot(&self) -> Result<Snapshot> {
        let q = self.q.as_ref().map(|q| q.q().weights()).transpose()?;
        let (tabular, gaussian) = match &self.model {
            Some(LearnedModel::Tabular(m)) => (Some(m.clone()), None),
            Some(LearnedModel::Gaussian(m)) => (None, Some(m.snapshot()?)),
            _ => (None, None),
        };
        let fill_q = match &self.fill_q {
            Some(FillQ::Beside(q, _)) => Some(q.q().weights()?),
            _ => None,
        };
        Ok(Snapshot { q, fill_q, tabular, gaussian })
    }

    /// Restores a [`Agent::snapshot`].
    pub fn restore(&mut self, snap: &Snapshot) -> Result<()> {
        self.restore_q(snap)?;
        match (&mut self.model, &snap.tabular, &snap.gaussian) {
            (Some(LearnedModel::Tabular(m)), Some(t), _) => *m = t.clone(),
            (Some(LearnedModel::Gaussian(m)), _, Some(g)) => m.restore(g)?,
            _ => {}
        }
        self.refresh_belief()
    }

    /// Restores only the Q-network of a snapshot, keeping the current model.
    pub fn restore_q(&mut self, snap: &Snapshot) -> Result<()> {
        if let (Some(q), Some(w)) = (&mut self.q, &snap.q) {
            q.q_mut().set_weights(w)?;
        }
        if let (Some(FillQ::Beside(q, _)), Some(w)) = (&mut self.fill_q, &snap.fill_q) {
            q.q_mut().set_weights(w)?;
        }
        Ok(())
    }

    /// `q(s, ·)` of every state of a discrete task, from the agent's Q-network.
    /// `None` when the network is not an undelayed `q*` (AMDP's reads augmented states).
    pub fn q_table(&self) -> Option<Vec<Vec<f32>>> {
        if self.spec.method == Method::Amdp {
            return None;
        }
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

    /// Writes the learned parts into `dir` (`q.safetensors`, `model.safetensors`), each
    /// through a temporary file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        if let Some(q) = &self.q {
            io::write_via_temp(&dir.join("q.safetensors"), |p| Ok(q.q().save(p)?))?;
        }
        if let Some(FillQ::Beside(q, _)) = &self.fill_q {
            io::write_via_temp(&dir.join("fill-q.safetensors"), |p| Ok(q.q().save(p)?))?;
        }
        let model = dir.join("model.safetensors");
        match &self.model {
            Some(LearnedModel::Tabular(m)) => io::write_via_temp(&model, |p| m.save(p))?,
            Some(LearnedModel::Gaussian(m)) => io::write_via_temp(&model, |p| m.save(p))?,
            _ => {}
        }
        Ok(())
    }

    /// Evaluates the agent by the protocol ([`evaluate_env`]) for `steps` agent steps on
    /// `task` delayed by `delay`. Episode `k` is reset from the evaluation stream of
    /// `seed`, so every checkpoint of a run meets the same episodes.
    pub fn evaluate(
        &mut self,
        task: &Arc<dyn Task>,
        delay: &DelayConfig,
        steps: usize,
        seed: u64,
    ) -> Result<EvalResult> {
        self.evaluate_observing(task, delay, steps, seed, &mut |_| {})
    }

    /// [`Agent::evaluate`], showing `observe` the information state of every decision.
    pub fn evaluate_observing(
        &mut self,
        task: &Arc<dyn Task>,
        delay: &DelayConfig,
        steps: usize,
        seed: u64,
        observe: &mut dyn FnMut(&AugmentedState),
    ) -> Result<EvalResult> {
        let env = Delayed::new(crate::env::wrap(task.clone()), delay.clone())?;
        // An evaluation can interrupt a training episode: what the policy carries through
        // that episode waits aside until the evaluation is over.
        let training_episode = self.policy.suspend_episode();
        // The policy and the fill both consult the agent, one at a time.
        let agent = std::cell::RefCell::new(&mut *self);
        let mut act = |info: &AugmentedState, rng: &mut Rng| {
            observe(info);
            agent.borrow_mut().act(info, rng)
        };
        let mut fill = |s: &Obs| agent.borrow_mut().fill_action(s);
        let result = evaluate_env(env, task.gamma(), steps, seed, &mut act, &mut fill);
        if let Some(saved) = training_episode {
            self.policy.resume_episode(saved);
        }
        result
    }

    /// Reads what [`Agent::save`] wrote.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        if let Some(q) = &mut self.q {
            q.q_mut().load(&dir.join("q.safetensors"))?;
        }
        if let Some(FillQ::Beside(q, _)) = &mut self.fill_q {
            q.q_mut().load(&dir.join("fill-q.safetensors"))?;
        }
        match &mut self.model {
            Some(LearnedModel::Tabular(m)) => m.load(&dir.join("model.safetensors"))?,
            Some(LearnedModel::Gaussian(m)) => m.load(&dir.join("model.safetensors"))?,
            _ => {}
        }
        self.refresh_belief()
    }
}

fn index(obs: &Obs) -> Result<usize> {
    obs.index().ok_or_else(|| config_err("model", "the tabular model needs discrete states"))
}

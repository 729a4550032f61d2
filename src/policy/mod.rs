//! Acting under delay: every policy chooses `a_t` from the augmented state
//! `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`.
//!
//! - [`smbs`]: the paper's SMBS(M, α), Eq. 1 / Algorithm 1.
//! - [`delayed_q`]: Delayed-Q (Derman et al.) and the oblivious reference.
//! - [`exact`]: the exact references for tabular tasks — the exact-belief policy, the
//!   undelayed `q*` and the optimal AMDP policy by value iteration.
//! - [`amdp`]: the learned AMDP policy, greedy on a network of the augmented state.
//!
//! Every method is a [`DelayedPolicy`], built once by [`build`]: the training loop, the
//! evaluation protocol and the Atari agents all act through it. A policy owns its settings
//! and buffers; what it consults but does not own — `q*`, the model, AMDP's network — comes
//! with each call as [`Learned`], because the learner keeps updating those.
//!
//! Ties in an argmax go to the lowest action index everywhere, so choices are
//! deterministic.

pub mod amdp;
pub mod delayed_q;
pub mod exact;
pub mod hidden_belief;
pub mod landing;
pub mod landing_amdp;
pub mod random_amdp;
pub mod smbs;

use serde::{Deserialize, Serialize};

use crate::env::{AugmentedState, Space, Task};
use crate::error::{Result, config_err, mismatch};
use crate::model::{Model, PathStates};
use crate::nn::cnn::PIXELS;
use crate::nn::{Mlp, NatureCnn, Network, Workspace};
use crate::rng::{Rng, RngExt};

pub use amdp::{Amdp, AmdpActions, amdp_features};
pub use delayed_q::{DelayedQ, Oblivious, delayed_q_action, oblivious_action};
pub use exact::{AmdpSolution, Belief, BeliefPolicy, ExactBelief, TableQ, solve_amdp, value_iteration};
pub use hidden_belief::{HiddenBelief, HiddenBeliefPolicy};
pub use landing::LandingLaw;
pub use landing_amdp::{LandingAmdpSolution, landing_amdp_size, solve_landing_amdp};
pub use random_amdp::{ArrivalLaw, RandomAmdpSolution, random_amdp_size, solve_random_amdp};
pub use smbs::{Smbs, SmbsConfig, SmbsScores};

/// How a delayed agent chooses its action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SMBS(M, α) over the learned model and `q*` (the paper's method).
    Smbs,
    /// Most-likely propagation through the learned model, then `argmax q*`.
    DelayedQ,
    /// Double DQN on the augmented state `[s_{t-d}, onehot(a_{t-d}), …]` (or the actions as
    /// indices, [`AmdpActions`]).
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

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| {
            let known: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
            format!("unknown method '{s}'; known: {}", known.join(", "))
        })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // `pad` honours width and alignment, so methods line up in tables.
        f.pad(self.name())
    }
}

/// What a policy consults and does not own, lent for one call: the undelayed `q*`, the
/// model `μ`, and AMDP's network of the augmented state. A method that needs a part the
/// caller lacks fails with an error naming it.
#[derive(Clone, Copy, Default)]
pub struct Learned<'a> {
    /// The undelayed action values `q*(s, ·)`.
    pub q: Option<&'a dyn QFunction>,
    /// The one-step model.
    pub model: Option<&'a dyn Model>,
    /// AMDP's network, on [`amdp_features`] of the augmented state.
    pub augmented: Option<&'a dyn Network>,
}

impl<'a> Learned<'a> {
    /// `q*`, or an error naming the method that needs it.
    pub fn q(&self, method: Method) -> Result<&'a dyn QFunction> {
        self.q.ok_or_else(|| config_err("method", format!("{method} needs a Q-function q*")))
    }
    /// The model, or an error naming the method that needs it.
    pub fn model(&self, method: Method) -> Result<&'a dyn Model> {
        self.model.ok_or_else(|| config_err("method", format!("{method} needs a model")))
    }
}

/// The pending actions to roll from `info.state`, or an error naming `method` when the
/// agent was not told which they are (hidden timestamps under a random delay): planners
/// roll exactly the actions sent since the observed state, so they need its age.
pub fn rollout_actions(info: &AugmentedState, method: Method) -> Result<&[usize]> {
    match info.age {
        Some(age) if age == info.pending_actions.len() => Ok(&info.pending_actions),
        Some(age) => Err(mismatch(format!("age {age} disagrees with {} pending actions", info.pending_actions.len()))),
        None => Err(hidden_timestamps_refusal(method)),
    }
}

/// Whether `method` needs revealed timestamps under a random delay: every method that
/// plans along the pending actions or over their number. The exact belief does not: under
/// hidden timestamps it filters over the number pending ([`HiddenBeliefPolicy`]).
pub fn plans_on_age(method: Method) -> bool {
    matches!(method, Method::Smbs | Method::DelayedQ | Method::OptimalAmdp)
}

/// The one-line refusal of `method` under hidden timestamps, when the config is checked
/// and when a policy meets an information state without its age.
pub fn hidden_timestamps_refusal(method: Method) -> crate::error::Error {
    let why = if method == Method::OptimalAmdp {
        "is solved over the age of the held observation"
    } else {
        "rolls the actions sent since the observed state"
    };
    config_err(
        "timestamps",
        format!(
            "{method} {why} and needs revealed timestamps; amdp, oblivious, random and exact-belief act without them"
        ),
    )
}

/// A delayed policy: chooses `a_t` from `I_t = (s_{t-d}, a_{t-d}, …, a_{t-1})`, without
/// exploration, drawing any randomness it needs from `rng`.
pub trait DelayedPolicy: Send {
    /// The action.
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, rng: &mut Rng) -> Result<usize>;
    /// The learned parts changed (an update, a restore, a load): rebuild whatever the
    /// policy derives from them. Only the exact belief derives anything.
    fn refresh(&mut self, _learned: Learned<'_>) -> Result<()> {
        Ok(())
    }
    /// Shows the policy an information state it does not act on (the training loop's
    /// exploration steps). Only a policy that filters over the episode takes it in.
    fn track(&mut self, _info: &AugmentedState) -> Result<()> {
        Ok(())
    }
    /// Sets aside what the policy carries from step to step of an episode, leaving it
    /// ready for a new one, and returns it for [`DelayedPolicy::resume_episode`]: an
    /// evaluation that interrupts a training episode runs between the two, so that the
    /// episodes' states never mix. `None` for the policies that carry nothing (all but the
    /// hidden-timestamp exact belief).
    fn suspend_episode(&mut self) -> Option<Box<dyn std::any::Any + Send>> {
        None
    }
    /// Puts back what [`DelayedPolicy::suspend_episode`] set aside.
    fn resume_episode(&mut self, _saved: Box<dyn std::any::Any + Send>) {}
}

/// Uniformly random actions.
#[derive(Clone, Copy, Debug)]
pub struct RandomPolicy {
    /// Number of actions.
    pub n_actions: usize,
}

impl DelayedPolicy for RandomPolicy {
    fn act(&mut self, _: &AugmentedState, _: Learned<'_>, rng: &mut Rng) -> Result<usize> {
        Ok(rng.random_range(0..self.n_actions))
    }
}

impl DelayedPolicy for Smbs {
    fn act(&mut self, info: &AugmentedState, learned: Learned<'_>, rng: &mut Rng) -> Result<usize> {
        Smbs::act(self, info, learned.model(Method::Smbs)?, learned.q(Method::Smbs)?, rng)
    }
}

impl DelayedPolicy for AmdpSolution {
    fn act(&mut self, info: &AugmentedState, _: Learned<'_>, _: &mut Rng) -> Result<usize> {
        AmdpSolution::act(self, info)
    }
}

/// The settings a method's policy is built from.
#[derive(Clone, Debug)]
pub struct PolicySpec {
    /// The delay `d`.
    pub delay: usize,
    /// SMBS's `M` and `α` (α also weights the exact belief's std).
    pub smbs: SmbsConfig,
    /// Refuse the optimal AMDP above this many augmented states.
    pub max_amdp_states: usize,
    /// The delay the optimal AMDP is solved for: a constant `delay`, or a random one.
    pub delays: crate::env::DelayConfig,
    /// How the learned AMDP's network reads the pending actions.
    pub amdp_actions: AmdpActions,
}

/// The policy of `method` on `task`: the one place methods are dispatched. The optimal
/// AMDP is solved here, from the task's true table.
pub fn build(method: Method, spec: &PolicySpec, task: &dyn Task) -> Result<Box<dyn DelayedPolicy>> {
    let tabular =
        |what: &str| config_err("method", format!("{what} needs a tabular task; {} is continuous", task.name()));
    Ok(match method {
        Method::Smbs => Box::new(Smbs::new(spec.smbs.clone())?.with_action_delay(&spec.delays.action)),
        Method::DelayedQ => Box::new(DelayedQ::with_action_delay(&spec.delays.action)),
        Method::Amdp => Box::new(Amdp::new(task.observation_space().feature_dim(), spec.amdp_actions)),
        Method::Oblivious => Box::new(Oblivious::default()),
        Method::Random => Box::new(RandomPolicy { n_actions: task.num_actions() }),
        Method::ExactBelief => {
            if task.observation_space().discrete_n().is_none() {
                return Err(tabular("exact-belief"));
            }
            if spec.delays.hides_age() {
                Box::new(HiddenBeliefPolicy::new(spec.smbs.alpha, &spec.delays)?)
            } else {
                Box::new(BeliefPolicy::new(spec.smbs.alpha).with_action_delay(&spec.delays.action))
            }
        }
        Method::OptimalAmdp => {
            let table = task.table().ok_or_else(|| tabular("optimal-amdp"))?;
            if spec.delays.constant_split().is_some() {
                Box::new(solve_amdp(&table, task.gamma(), spec.delay, 1e-9, spec.max_amdp_states)?)
            } else if landing_amdp::solves(&spec.delays) {
                Box::new(solve_landing_amdp(&table, task.gamma(), &spec.delays, 1e-9, spec.max_amdp_states)?)
            } else {
                Box::new(solve_random_amdp(&table, task.gamma(), &spec.delays, 1e-9, spec.max_amdp_states)?)
            }
        }
    })
}

/// An undelayed action-value function `q(s, ·)`, evaluated on a batch of states.
pub trait QFunction: Send + Sync {
    /// Number of actions.
    fn num_actions(&self) -> usize;
    /// Writes `q(s_i, a)` for every state `i` and action `a` to `out` (`M × A`).
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, scratch: &mut Scratch) -> Result<()>;
}

/// Reusable buffers for planning; keep one per thread.
#[derive(Default, Debug, Clone)]
pub struct Scratch {
    /// Network workspace.
    pub ws: Workspace,
    /// Feature buffer.
    pub x: Vec<f32>,
    /// Q-value buffer.
    pub q: Vec<f32>,
}

/// A Q-network over a task's features: one-hot for discrete states, coordinates otherwise.
pub struct MlpQ<'a> {
    /// The network, `feature_dim -> n_actions`.
    pub net: &'a Mlp,
}

impl QFunction for MlpQ<'_> {
    fn num_actions(&self) -> usize {
        self.net.output_dim()
    }
    fn q_batch(&self, states: &PathStates, out: &mut Vec<f32>, scratch: &mut Scratch) -> Result<()> {
        let dim = self.net.input_dim();
        let x = &mut scratch.x;
        x.clear();
        let rows = match states {
            PathStates::Discrete(s) => {
                x.resize(s.len() * dim, 0.0);
                for (i, &si) in s.iter().enumerate() {
                    if si >= dim {
                        return Err(crate::env::EnvError::StateOutOfSpace {
                            task: "q-network",
                            state: si.to_string(),
                            space: Space::Discrete { n: dim }.to_string(),
                        }
                        .into());
                    }
                    x[i * dim + si] = 1.0;
                }
                s.len()
            }
            PathStates::Vector { dim: d, data } => {
                if *d != dim {
                    return Err(mismatch(format!("states have {d} coordinates, the network takes {dim}")));
                }
                x.extend_from_slice(data);
                data.len() / d
            }
            PathStates::Images(_) => {
                return Err(mismatch("image states need a convolutional Q-network, not an MLP"));
            }
        };
        self.net.predict(x, rows, out, &mut scratch.ws);
        Ok(())
    }
}

/// The undelayed Q-function `q*` on image paths, for SMBS and Delayed-Q.
pub struct CnnQ<'a> {
    /// The network; it must have no extra features.
    pub net: &'a NatureCnn,
}

impl QFunction for CnnQ<'_> {
    fn num_actions(&self) -> usize {
        self.net.output_dim()
    }
    fn q_batch(
        &self,
        states: &crate::model::PathStates,
        out: &mut Vec<f32>,
        scratch: &mut Scratch,
    ) -> crate::error::Result<()> {
        let crate::model::PathStates::Images(frames) = states else {
            return Err(mismatch("the Nature CNN takes image states only"));
        };
        if self.net.extra() > 0 {
            return Err(mismatch("an AMDP network needs pending actions, not image paths alone"));
        }
        if let Some(f) = frames.iter().find(|f| f.pixels.len() != PIXELS) {
            return Err(mismatch(format!("the Nature CNN takes 4x84x84 stacks, not {:?}", f.shape)));
        }
        let x = &mut scratch.x;
        x.clear();
        x.resize(frames.len() * PIXELS, 0.0);
        for (row, f) in x.chunks_exact_mut(PIXELS).zip(frames) {
            crate::env::scale_pixels(&f.pixels, row);
        }
        self.net.predict(x, frames.len(), out, &mut scratch.ws);
        Ok(())
    }
}

//! The optimal policy under a random observation delay (issue 15; docs/design.md §1.4), by
//! value iteration on the true table.
//!
//! With i.i.d. observation delays `D` (uniform or a table), in-order delivery and revealed
//! timestamps, the agent's information `(s_k, pending)` is a Markov state: given that
//! `x_{k+1}` has not arrived by clock `c`, only its own delay is constrained
//! (`D_{k+1} ≥ age`), and the packets behind it are unconstrained. So within a step the
//! packets arrive one after another: the first pending one with probability
//! `P(D = a) / P(D ≥ a)`, each later one with `P(D ≤ a')`, where `a` is the observation's
//! age (`pending − E`, `E` the constant action delay) when that packet is next in line. Each
//! arrival reveals one environment step: its reward counts undiscounted and what follows is
//! discounted by γ (environment time, as the evaluation discounts).
//!
//! Two tables over `(s, pending)` of every length up to `max D + E`: `V`, the value when
//! the agent decides, and `U`, the value in the middle of a step after at least one
//! arrival. A Markov delay is not i.i.d., and its state would have to enter the table; it
//! is refused, as is a random action delay.

use super::{DelayedPolicy, Learned};
use crate::env::{AugmentedState, DelayConfig, DelayProcess, Timestamps, TransitionTable};
use crate::error::{Result, config_err, mismatch};
use crate::rng::Rng;
use crate::stats::argmax;

/// How packets arrive under an i.i.d. observation delay with in-order delivery and a
/// constant action delay: the hazards of the module docs. The solver plans with it and the
/// hidden-timestamp filter (`policy::hidden_belief`) infers the age with it.
#[derive(Clone, Debug)]
pub struct ArrivalLaw {
    /// `P(D = k)`.
    probs: Vec<f64>,
    action_delay: usize,
}

impl ArrivalLaw {
    /// The law of `delays`, or an error naming what it does not cover (a Markov delay, a
    /// random action delay).
    pub fn new(delays: &DelayConfig) -> Result<Self> {
        let Some(action_delay) = delays.action.constant() else {
            return Err(config_err(
                "action_delay",
                "the exact references under a random delay are solved for a constant action delay, or for a random i.i.d. one with no observation delay (optimal-amdp with --delay 0); otherwise the landing times would have to enter their state",
            ));
        };
        let observation = &delays.observation;
        if matches!(observation, DelayProcess::Markov { .. }) && observation.constant().is_none() {
            return Err(config_err(
                "delay",
                "the exact references are solved for i.i.d. delays (constant, uniform, table); a Markov delay's state would have to enter their table",
            ));
        }
        Ok(Self { probs: observation.probabilities(), action_delay })
    }
    /// The most pending actions, `max D + E`.
    pub fn longest(&self) -> usize {
        self.probs.len() - 1 + self.action_delay
    }
    /// The probability that the next packet in line arrives now, with `len` actions
    /// pending behind the held state, when it is the step's first (`first`) or a later one.
    ///
    /// The packet in line, `x_{k+1}`, was sent `len − 1 − E` clock steps before now (the
    /// last `E` pending actions have not reached the environment); with fewer than `E + 1`
    /// pending it does not exist yet.
    pub fn hazard(&self, len: usize, first: bool) -> f64 {
        let Some(age) = len.checked_sub(1 + self.action_delay) else {
            return 0.0;
        };
        let p = |k: usize| self.probs.get(k).copied().unwrap_or(0.0);
        if first {
            let tail: f64 = self.probs.iter().skip(age).sum();
            if tail <= 0.0 { 1.0 } else { p(age) / tail }
        } else {
            self.probs.iter().take(age + 1).sum()
        }
    }
    /// The model's law of the number of transitions one agent step reveals when `len`
    /// actions are pending before it: `P(m)` for `m = 0..=len + 1`. A test holds it against
    /// what the wrapper does.
    pub fn arrival_distribution(&self, len: usize) -> Vec<f64> {
        let longer = len + 1;
        let mut out = vec![0.0; longer + 1];
        let mut reach = self.hazard(longer, true); // P(m ≥ 1)
        out[0] = 1.0 - reach;
        for (j, slot) in out.iter_mut().enumerate().skip(1) {
            let more = self.hazard(longer - j, false);
            *slot = reach * (1.0 - more);
            reach *= more;
        }
        out
    }
}

/// The solved information-state MDP. See the module docs.
#[derive(Clone, Debug)]
pub struct RandomAmdpSolution {
    table: TransitionTable,
    gamma: f64,
    law: ArrivalLaw,
    /// Where each length's block starts.
    offsets: Vec<usize>,
    /// `|A|^len` for every length, read on every backup.
    powers: Vec<usize>,
    /// The hazards of every length, first and later: `(first, next)`.
    hazards: Vec<(f64, f64)>,
    v: Vec<f64>,
    u: Vec<f64>,
}

/// The number of `(s, pending)` states of every length up to `longest`, if it fits a usize.
fn count(ns: usize, na: usize, longest: usize) -> Option<Vec<usize>> {
    let mut offsets = vec![0usize];
    let mut block = ns;
    for _ in 0..=longest {
        let next = offsets.last()?.checked_add(block)?;
        offsets.push(next);
        block = block.checked_mul(na)?;
    }
    Some(offsets)
}

impl RandomAmdpSolution {
    fn na(&self) -> usize {
        self.table.n_actions()
    }
    fn index(&self, len: usize, s: usize, code: usize) -> usize {
        self.offsets[len] + s * self.powers[len] + code
    }
    /// One arrival from `s` with pending `code` of length `len`: the oldest action's reward,
    /// then γ·U of the shorter list.
    fn arrive(&self, len: usize, s: usize, code: usize) -> f64 {
        let rest = self.powers[len - 1];
        let (oldest, tail) = (code / rest, code % rest);
        self.table
            .row(s, oldest)
            .iter()
            .map(|e| {
                e.prob
                    * (e.reward
                        + if e.terminated { 0.0 } else { self.gamma * self.u[self.index(len - 1, e.next, tail)] })
            })
            .sum()
    }
    /// `Q(s, pending, a)`: append `a`; the first packet arrives with its hazard, else the
    /// agent decides again with the longer list.
    fn q_at(&self, len: usize, s: usize, code: usize, a: usize) -> f64 {
        let (longer, longer_code) = (len + 1, code * self.na() + a);
        let h = self.hazards[longer].0;
        let wait =
            if h < 1.0 && longer <= self.law.longest() { self.v[self.index(longer, s, longer_code)] } else { 0.0 };
        h * self.arrive(longer, s, longer_code) + (1.0 - h) * wait
    }

    /// The model's law of the number of transitions one agent step reveals when `len`
    /// actions are pending before it ([`ArrivalLaw::arrival_distribution`]).
    pub fn arrival_distribution(&self, len: usize) -> Vec<f64> {
        self.law.arrival_distribution(len)
    }

    /// `Q(I_t, ·)` for revealed timestamps.
    pub fn q_values(&self, info: &AugmentedState) -> Result<Vec<f64>> {
        let (ns, na, len) = (self.table.n_states(), self.na(), info.pending_actions.len());
        let s = info
            .state
            .index()
            .filter(|&s| s < ns)
            .ok_or_else(|| mismatch(format!("state {} is not in the table", info.state)))?;
        if info.age.is_none() {
            return Err(super::hidden_timestamps_refusal(super::Method::OptimalAmdp));
        }
        let (fewest, most) = (self.law.action_delay, self.law.longest());
        if len > most || len < fewest || info.pending_actions.iter().any(|&a| a >= na) {
            return Err(config_err(
                "delay",
                format!(
                    "{} pending actions do not fit the delay this optimal policy was solved for (between {} and {} pending): evaluate it under that delay (--delay/--action-delay)",
                    info.pending_actions.len(),
                    fewest,
                    most
                ),
            ));
        }
        let code = super::exact::queue_index(&info.pending_actions, na);
        Ok((0..na).map(|a| self.q_at(len, s, code, a)).collect())
    }
    /// The optimal action.
    pub fn act(&self, info: &AugmentedState) -> Result<usize> {
        Ok(argmax(&self.q_values(info)?))
    }
}

impl DelayedPolicy for RandomAmdpSolution {
    fn act(&mut self, info: &AugmentedState, _: Learned<'_>, _: &mut Rng) -> Result<usize> {
        RandomAmdpSolution::act(self, info)
    }
}

/// The arrival law the solver takes from `delays` and the number of states it would need;
/// an error naming what it cannot solve (hidden timestamps, or what [`ArrivalLaw::new`]
/// refuses) or the count over `max_states`.
pub fn random_amdp_size(
    n_states: usize,
    n_actions: usize,
    delays: &DelayConfig,
    max_states: usize,
) -> Result<(ArrivalLaw, usize)> {
    if delays.timestamps == Timestamps::Hidden {
        return Err(config_err(
            "timestamps",
            "the optimal policy under a random delay is solved for revealed timestamps",
        ));
    }
    let law = ArrivalLaw::new(delays)?;
    let longest = law.longest();
    let total = count(n_states, n_actions, longest).map(|o| o[longest + 1]);
    match total {
        Some(total) if total <= max_states => Ok((law, total)),
        Some(total) => Err(config_err(
            "max_amdp_states",
            format!(
                "the optimal policy under this delay needs {total} information states (|S| = {n_states}, up to {n_actions}^{longest} pending lists), above the limit of {max_states}; raise max_amdp_states or narrow the delay"
            ),
        )),
        None => Err(config_err(
            "delay",
            format!("the optimal policy with up to {longest} pending actions is too large to count"),
        )),
    }
}

/// Solves the information-state MDP of `table` under `delays` (an i.i.d. observation delay,
/// a constant action delay, revealed timestamps), by Gauss–Seidel value iteration to `tol`.
/// Refuses anything else, and more than `max_states` states (naming the count).
pub fn solve_random_amdp(
    table: &TransitionTable,
    gamma: f64,
    delays: &DelayConfig,
    tol: f64,
    max_states: usize,
) -> Result<RandomAmdpSolution> {
    let (ns, na) = (table.n_states(), table.n_actions());
    let (law, total) = random_amdp_size(ns, na, delays, max_states)?;
    let longest = law.longest();
    let offsets = count(ns, na, longest).expect("counted above");
    let mut sol = RandomAmdpSolution {
        table: table.clone(),
        gamma,
        law,
        offsets,
        powers: (0..=longest + 1).map(|l| na.pow(l as u32)).collect(),
        hazards: vec![],
        v: vec![0.0; total],
        u: vec![0.0; total],
    };
    sol.hazards = (0..=longest + 1).map(|l| (sol.law.hazard(l, true), sol.law.hazard(l, false))).collect();
    loop {
        let mut change = 0.0f64;
        for len in 0..=longest {
            let hazard = sol.hazards[len].1;
            for s in 0..ns {
                for code in 0..na.pow(len as u32) {
                    let i = sol.index(len, s, code);
                    let arrive = if hazard > 0.0 { sol.arrive(len, s, code) } else { 0.0 };
                    let u = hazard * arrive + (1.0 - hazard) * sol.v[i];
                    change = change.max((u - sol.u[i]).abs());
                    sol.u[i] = u;
                    let best = (0..na).map(|a| sol.q_at(len, s, code, a)).fold(f64::MIN, f64::max);
                    change = change.max((best - sol.v[i]).abs());
                    sol.v[i] = best;
                }
            }
        }
        if change < tol {
            return Ok(sol);
        }
    }
}

//! The exact references of the tabular tasks, for ground truth from Python.

use std::sync::Arc;

use delayrl::env::{AugmentedState, Obs, Task};
use delayrl::policy::{ExactBelief, solve_amdp, value_iteration};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

use crate::{chain_err, guard, value_err};

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<OptimalAmdp>()?;
    m.add_function(wrap_pyfunction!(q_star, m)?)?;
    m.add_function(wrap_pyfunction!(exact_belief, m)?)
}

fn tabular(name: &str, r: Option<f64>) -> PyResult<(Arc<dyn Task>, delayrl::env::TransitionTable)> {
    let task = delayrl::envs::make_task(name, r).map_err(crate::env_err)?;
    let table = task
        .table()
        .ok_or_else(|| value_err(format!("{name} has no transition table: exact references need a tabular task")))?;
    Ok((task, table))
}

/// The undelayed optimal `q*` of a tabular task, `S × A`, by value iteration.
#[pyfunction]
#[pyo3(signature = (name, r=None, tol=1e-10))]
fn q_star<'py>(py: Python<'py>, name: &str, r: Option<f64>, tol: f64) -> PyResult<Bound<'py, PyArray2<f64>>> {
    guard(|| {
        let (task, table) = tabular(name, r)?;
        let q = value_iteration(&table, task.gamma(), tol);
        let n = q.q.len() / q.n_actions;
        PyArray1::from_vec(py, q.q).reshape([n, q.n_actions])
    })
}

/// The exact distribution of `s_t` given `I_t` on a tabular task: `(probs, ended)`.
#[pyfunction]
#[pyo3(signature = (name, state, pending_actions, r=None))]
fn exact_belief<'py>(
    py: Python<'py>,
    name: &str,
    state: usize,
    pending_actions: Vec<usize>,
    r: Option<f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
    guard(|| {
        let (_, table) = tabular(name, r)?;
        let belief = ExactBelief::new(table, 0.0)
            .belief(&AugmentedState::new(Obs::Discrete(state), pending_actions))
            .map_err(chain_err)?;
        Ok((PyArray1::from_vec(py, belief.probs), belief.ended))
    })
}

/// The optimal policy of a tabular task under a constant delay, solved exactly.
#[pyclass(module = "delayrl._core")]
pub struct OptimalAmdp {
    solution: delayrl::policy::AmdpSolution,
}

#[pymethods]
impl OptimalAmdp {
    /// Solves the AMDP of task `name` at delay `delay` (refused above `max_states`).
    #[new]
    #[pyo3(signature = (name, delay, r=None, max_states=5_000_000))]
    fn new(py: Python<'_>, name: &str, delay: usize, r: Option<f64>, max_states: usize) -> PyResult<Self> {
        guard(|| {
            let (task, table) = tabular(name, r)?;
            let gamma = task.gamma();
            let solution = py.detach(|| solve_amdp(&table, gamma, delay, 1e-9, max_states)).map_err(chain_err)?;
            Ok(Self { solution })
        })
    }

    /// `Q̃*(I_t, ·)`.
    fn q_values<'py>(
        &self,
        py: Python<'py>,
        state: usize,
        pending_actions: Vec<usize>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let q =
            self.solution.q_values(&AugmentedState::new(Obs::Discrete(state), pending_actions)).map_err(chain_err)?;
        Ok(PyArray1::from_vec(py, q))
    }

    /// The optimal action.
    fn act(&self, state: usize, pending_actions: Vec<usize>) -> PyResult<usize> {
        self.solution.act(&AugmentedState::new(Obs::Discrete(state), pending_actions)).map_err(chain_err)
    }

    /// `V*(I_t)`.
    fn value(&self, state: usize, pending_actions: Vec<usize>) -> PyResult<f64> {
        self.solution.value_of(&AugmentedState::new(Obs::Discrete(state), pending_actions)).map_err(chain_err)
    }
}

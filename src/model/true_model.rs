//! The true model: a task's own pure transition function.

use std::sync::Arc;

use super::{Model, ModelStep, PathStates, Paths};
use crate::env::{Obs, Task};
use crate::error::Result;
use crate::rng::Rng;

/// Samples from the task's dynamics itself; `most_likely` is the task's most likely outcome
/// ([`Task::most_likely`]).
#[derive(Clone)]
pub struct TrueModel {
    task: Arc<dyn Task>,
}

impl TrueModel {
    /// The true model of `task`.
    pub fn new(task: Arc<dyn Task>) -> Self {
        Self { task }
    }
}

impl Model for TrueModel {
    fn sample(&self, state: &Obs, action: usize, rng: &mut Rng) -> Result<ModelStep> {
        let o = self.task.transition(state, action, rng)?;
        Ok(ModelStep { next: o.next, terminated: o.terminated })
    }
    fn most_likely(&self, state: &Obs, action: usize) -> Result<ModelStep> {
        let o = self.task.most_likely(state, action)?;
        Ok(ModelStep { next: o.next, terminated: o.terminated })
    }
    fn sample_batch(&self, paths: &mut Paths, actions: &[usize], rng: &mut Rng) -> Result<()> {
        for i in 0..paths.len() {
            if paths.terminated[i] {
                continue;
            }
            let o = self.task.transition(&paths.state(i), actions[i], rng)?;
            paths.terminated[i] = o.terminated;
            match (&mut paths.states, o.next) {
                (PathStates::Discrete(s), Obs::Discrete(n)) => s[i] = n,
                (PathStates::Vector { dim, data }, Obs::Vector(v)) => {
                    for (d, x) in data[i * *dim..(i + 1) * *dim].iter_mut().zip(v) {
                        *d = x as f32;
                    }
                }
                (PathStates::Images(f), Obs::Image(n)) => f[i] = n,
                _ => unreachable!("a task's transition keeps its state kind"),
            }
        }
        Ok(())
    }
    fn table(&self) -> Option<crate::env::TransitionTable> {
        self.task.table()
    }
}

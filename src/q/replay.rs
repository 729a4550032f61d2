//! A ring replay buffer of feature-vector transitions.

use crate::rng::{Rng, RngExt};

/// A minibatch, row-major: `obs` and `next` are `size × dim`.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Rows in the batch.
    pub size: usize,
    /// Features of `s`.
    pub obs: Vec<f32>,
    /// Actions `a`.
    pub actions: Vec<u32>,
    /// Rewards `r`.
    pub rewards: Vec<f32>,
    /// Features of `s'`.
    pub next: Vec<f32>,
    /// 1.0 where `s'` is terminal (not merely truncated), else 0.0.
    pub terminated: Vec<f32>,
}

/// The write cursor of a fixed-capacity ring: where the next entry goes, how many are
/// stored, and a uniform draw of a stored slot. Shared by every replay buffer here.
#[derive(Clone, Copy, Debug)]
pub struct Ring {
    capacity: usize,
    len: usize,
    pos: usize,
}

impl Ring {
    /// A ring of `capacity` slots (at least 1).
    pub fn new(capacity: usize) -> Self {
        Self { capacity: capacity.max(1), len: 0, pos: 0 }
    }
    /// Slots in all.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Slots filled.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The slot to write next; the oldest is overwritten once full.
    pub fn claim(&mut self) -> usize {
        let i = self.pos;
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        i
    }
    /// A filled slot, uniformly.
    pub fn draw(&self, rng: &mut Rng) -> usize {
        assert!(!self.is_empty(), "sample from an empty replay buffer");
        rng.random_range(0..self.len)
    }
}

/// Fixed-capacity storage of `(s, a, r, s', terminated)`; the oldest entry is overwritten
/// once full. All storage is allocated up front.
#[derive(Clone, Debug)]
pub struct Replay {
    dim: usize,
    ring: Ring,
    obs: Vec<f32>,
    next: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
}

impl Replay {
    /// A buffer for `capacity` transitions of `dim` features each.
    pub fn new(dim: usize, capacity: usize) -> Self {
        let ring = Ring::new(capacity);
        let capacity = ring.capacity();
        Self {
            dim,
            ring,
            obs: vec![0.0; dim * capacity],
            next: vec![0.0; dim * capacity],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
        }
    }
    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.ring.len()
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }
    /// Stores one transition.
    pub fn push(&mut self, obs: &[f32], action: usize, reward: f64, next: &[f32], terminated: bool) {
        let (d, i) = (self.dim, self.ring.claim());
        self.obs[i * d..(i + 1) * d].copy_from_slice(obs);
        self.next[i * d..(i + 1) * d].copy_from_slice(next);
        self.actions[i] = action as u32;
        self.rewards[i] = reward as f32;
        self.terminated[i] = terminated as u8 as f32;
    }
    /// Fills `batch` with `size` transitions drawn uniformly with replacement.
    pub fn sample_into(&self, size: usize, rng: &mut Rng, batch: &mut Batch) {
        let d = self.dim;
        batch.size = size;
        for v in [&mut batch.obs, &mut batch.next, &mut batch.rewards, &mut batch.terminated] {
            v.clear();
        }
        batch.actions.clear();
        for _ in 0..size {
            let i = self.ring.draw(rng);
            batch.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            batch.next.extend_from_slice(&self.next[i * d..(i + 1) * d]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
        }
    }
}

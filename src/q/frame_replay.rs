//! A replay buffer of Atari frame stacks, kept as `u8`.
//!
//! It stores each transition's next state as the one new frame it adds to the stack (the
//! other three are the current stack's newest three), so a transition costs 35 KB rather
//! than 226 KB of `f32`. Floats appear only in the minibatch, which has the layout of
//! [`Batch`]: rows of [`PIXELS`] scaled pixels, then AMDP's one-hot pending actions.

use super::replay::{Batch, Ring};
use crate::env::scale_pixels;
use crate::nn::cnn::{FRAME_PIXELS, PIXELS};
use crate::rng::Rng;

/// One stored transition's inputs, as the agent saw them.
pub struct FrameSample<'a> {
    /// The 4-frame stack of `s`.
    pub pixels: &'a [u8],
    /// AMDP's pending actions at `s` (empty for the undelayed Q-function).
    pub pending: &'a [usize],
    /// The action taken.
    pub action: usize,
    /// The raw reward.
    pub reward: f64,
    /// The frame `s'` adds to the stack.
    pub next_frame: &'a [u8],
    /// AMDP's pending actions at `s'`.
    pub next_pending: &'a [usize],
    /// `s'` is terminal.
    pub terminated: bool,
}

/// A ring buffer of `u8` transitions.
pub struct FrameReplay {
    ring: Ring,
    d: usize,
    pixels: Vec<u8>,
    next_frame: Vec<u8>,
    pending: Vec<u8>,
    next_pending: Vec<u8>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
}

impl FrameReplay {
    /// Room for `cap` transitions with `d` pending actions each.
    pub fn new(cap: usize, d: usize) -> Self {
        let ring = Ring::new(cap);
        let cap = ring.capacity();
        Self {
            ring,
            d,
            pixels: vec![0; cap * PIXELS],
            next_frame: vec![0; cap * FRAME_PIXELS],
            pending: vec![0; cap * d],
            next_pending: vec![0; cap * d],
            actions: vec![0; cap],
            rewards: vec![0.0; cap],
            terminated: vec![0.0; cap],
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
    /// Stores one transition; `reward` is stored as given (clip before, if clipping).
    pub fn push(&mut self, s: &FrameSample<'_>) {
        let (i, d) = (self.ring.claim(), self.d);
        self.pixels[i * PIXELS..(i + 1) * PIXELS].copy_from_slice(s.pixels);
        self.next_frame[i * FRAME_PIXELS..(i + 1) * FRAME_PIXELS].copy_from_slice(s.next_frame);
        for (dst, &a) in self.pending[i * d..(i + 1) * d].iter_mut().zip(s.pending) {
            *dst = a as u8;
        }
        for (dst, &a) in self.next_pending[i * d..(i + 1) * d].iter_mut().zip(s.next_pending) {
            *dst = a as u8;
        }
        self.actions[i] = s.action as u32;
        self.rewards[i] = s.reward as f32;
        self.terminated[i] = s.terminated as u8 as f32;
    }
    /// Draws `size` transitions uniformly with replacement into `batch`.
    pub fn sample_into(&self, size: usize, n_actions: usize, rng: &mut Rng, batch: &mut Batch) {
        let (d, width) = (self.d, PIXELS + self.d * n_actions);
        batch.size = size;
        // Every pixel is written below and every one-hot block zeroed first, so a buffer of
        // the right length is reused as it is: zeroing a batch's 7 MB first cost about 1 ms
        // an update.
        for buf in [&mut batch.obs, &mut batch.next] {
            if buf.len() != size * width {
                buf.clear();
                buf.resize(size * width, 0.0);
            }
        }
        batch.actions.clear();
        batch.rewards.clear();
        batch.terminated.clear();
        for row in 0..size {
            let i = self.ring.draw(rng);
            let px = &self.pixels[i * PIXELS..(i + 1) * PIXELS];
            let (obs, next) =
                (&mut batch.obs[row * width..(row + 1) * width], &mut batch.next[row * width..(row + 1) * width]);
            scale_pixels(px, &mut obs[..PIXELS]);
            scale_pixels(&px[FRAME_PIXELS..], &mut next[..PIXELS - FRAME_PIXELS]);
            scale_pixels(
                &self.next_frame[i * FRAME_PIXELS..(i + 1) * FRAME_PIXELS],
                &mut next[PIXELS - FRAME_PIXELS..PIXELS],
            );
            obs[PIXELS..].fill(0.0);
            next[PIXELS..].fill(0.0);
            for k in 0..d {
                obs[PIXELS + k * n_actions + self.pending[i * d + k] as usize] = 1.0;
                next[PIXELS + k * n_actions + self.next_pending[i * d + k] as usize] = 1.0;
            }
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
        }
    }
}

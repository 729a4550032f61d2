//! The pending actions of a constant delay as one contiguous slice.
//!
//! A delayed step hands the agent `a_{t-d}, …, a_{t-1}` afresh every step. Kept in a
//! `VecDeque`, copying them out walked the deque's two halves element by element: 100 of a
//! Frozen Lake step's 600 instructions (callgrind). Here every action is written twice,
//! `d` apart, in a buffer of `2d`, so the window of the last `d` never wraps: it is
//! `buf[head..head + d]`, one slice, and a rotation is two stores.

/// Up to `capacity` actions, oldest first; see the module doc.
#[derive(Clone, Debug, Default)]
pub(super) struct ActionWindow {
    buf: Vec<usize>,
    head: usize,
    len: usize,
    capacity: usize,
}

impl ActionWindow {
    /// Empties the window and sets its capacity (the delay `d`), reusing its buffer.
    pub(super) fn reset(&mut self, capacity: usize) {
        if self.buf.len() != 2 * capacity {
            self.buf.clear();
            self.buf.resize(2 * capacity, 0);
        }
        (self.head, self.len, self.capacity) = (0, 0, capacity);
    }

    /// Appends `action` while the window is filling; ignored once it is full (a fill never
    /// sends more than `capacity` actions).
    pub(super) fn push(&mut self, action: usize) {
        debug_assert!(self.len < self.capacity, "ActionWindow::push past its capacity");
        if self.len < self.capacity {
            let i = self.head + self.len;
            let i = if i >= self.capacity { i - self.capacity } else { i };
            self.buf[i] = action;
            self.buf[i + self.capacity] = action;
            self.len += 1;
        }
    }

    /// Sends `action` through a full window: returns the oldest action, which leaves it,
    /// and appends `action`. An empty window (no delay) passes `action` straight through.
    pub(super) fn rotate(&mut self, action: usize) -> usize {
        if self.capacity == 0 {
            return action;
        }
        debug_assert_eq!(self.len, self.capacity, "ActionWindow::rotate before the fill completed");
        let oldest = self.buf[self.head];
        self.buf[self.head] = action;
        self.buf[self.head + self.capacity] = action;
        self.head = if self.head + 1 == self.capacity { 0 } else { self.head + 1 };
        oldest
    }

    /// The actions, oldest first.
    pub(super) fn as_slice(&self) -> &[usize] {
        &self.buf[self.head..self.head + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    #[test]
    fn the_window_is_the_queue_it_replaces() {
        // Against a VecDeque doing the same fill and rotations, at every delay up to 7.
        for d in 0..8 {
            let (mut w, mut q) = (ActionWindow::default(), VecDeque::new());
            for episode in 0..3 {
                w.reset(d);
                q.clear();
                for k in 0..d {
                    w.push(100 * episode + k);
                    q.push_back(100 * episode + k);
                }
                for step in 0..(3 * d + 5) {
                    let a = 1000 + step;
                    let want = match q.pop_front() {
                        Some(oldest) => {
                            q.push_back(a);
                            oldest
                        }
                        None => a,
                    };
                    assert_eq!(w.rotate(a), want, "d = {d}, step {step}");
                    assert_eq!(w.as_slice(), q.iter().copied().collect::<Vec<_>>(), "d = {d}, step {step}");
                }
            }
        }
    }
}

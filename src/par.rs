//! Running independent jobs on a few threads: each run stays single-threaded, and the
//! cores are used by running several at once.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Applies `f` to every item on up to `jobs` threads and returns the results in item order.
/// `done` is called after each item (e.g. to advance a progress bar).
pub fn map<T: Sync, R: Send>(items: &[T], jobs: usize, f: impl Fn(&T) -> R + Sync, done: impl Fn() + Sync) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, R)>> = Mutex::new(Vec::with_capacity(items.len()));
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(item) = items.get(i) else { break };
                    let r = f(item);
                    results.lock().unwrap_or_else(|p| p.into_inner()).push((i, r));
                    done();
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

/// The cores this process may use (1 when the system cannot say).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A fixed set of worker threads for work that runs many times a second (a vector env's
/// step, a model's batch of paths): each call splits a batch into contiguous slices, one
/// per thread, and waits for them.
///
/// Why persistent threads: spawning threads per call (as `std::thread::scope` does) maps and
/// unmaps a stack per thread per call, and on a 2-vCPU VM that made two threads of one
/// process no faster than one (design §5.44). With one thread, or a pool that could not be
/// built, every call runs on the caller's thread; results are the same either way, since a
/// slice's items run in order and each item's work depends on that item alone.
/// Clones share the threads.
#[derive(Clone)]
pub struct Workers {
    threads: usize,
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Workers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workers").field("threads", &self.threads).field("pooled", &self.pool.is_some()).finish()
    }
}

impl Workers {
    /// `threads` workers (at least 1; 1 runs every call on the caller's thread).
    pub fn new(threads: usize) -> Self {
        let threads = threads.max(1);
        let pool = if threads > 1 {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().ok().map(std::sync::Arc::new)
        } else {
            None
        };
        Self { threads, pool }
    }
    /// The number of workers asked for.
    pub fn threads(&self) -> usize {
        self.threads
    }
    /// [`Workers::for_each`] for work that cannot fail.
    pub fn each<T: Send>(&self, items: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
        let done: Result<(), std::convert::Infallible> = self.for_each(items, |i, t| {
            f(i, t);
            Ok(())
        });
        let Ok(()) = done;
    }
    /// Applies `f(i, &mut items[i])` to every item, a contiguous slice of `items` per worker,
    /// each slice in order; returns the first error in item order.
    pub fn for_each<T: Send, E: Send>(
        &self,
        items: &mut [T],
        f: impl Fn(usize, &mut T) -> Result<(), E> + Sync,
    ) -> Result<(), E> {
        let chunk = items.len().div_ceil(self.threads).max(1);
        let Some(pool) = self.pool.as_ref().filter(|_| chunk < items.len()) else {
            return items.iter_mut().enumerate().try_for_each(|(i, t)| f(i, t));
        };
        let mut results: Vec<Result<(), E>> = (0..items.len().div_ceil(chunk)).map(|_| Ok(())).collect();
        pool.scope(|s| {
            for ((c, part), res) in items.chunks_mut(chunk).enumerate().zip(results.iter_mut()) {
                let f = &f;
                s.spawn(move |_| *res = part.iter_mut().enumerate().try_for_each(|(j, t)| f(c * chunk + j, t)));
            }
        });
        results.into_iter().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workers_visit_every_item_once_with_its_index_and_report_the_first_error() {
        for threads in [1, 2, 3, 8] {
            let w = Workers::new(threads);
            let mut items: Vec<usize> = vec![0; 11];
            w.for_each(&mut items, |i, x| {
                *x += i + 1;
                Ok::<(), ()>(())
            })
            .unwrap();
            assert_eq!(items, (1..=11).collect::<Vec<_>>(), "{threads} threads");
            let err = w.for_each(&mut items, |i, _| if i == 4 || i == 9 { Err(i) } else { Ok(()) });
            assert_eq!(err, Err(4), "{threads} threads: the first error in item order");
        }
    }
}

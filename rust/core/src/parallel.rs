//! Thread-count setting and a dedicated rayon pool (never rayon's global pool).
//!
//! The pool lives in a process-wide slot. A forked child inherits the slot but not the pool's
//! threads, so the slot remembers the process id that built the pool: in any other process the
//! inherited pool is abandoned (leaked, never joined) and a fresh one is built on first use.
//! [`reset_after_fork`] does the same eagerly and is meant for an at-fork hook.
//!
//! Callers that can be forked concurrently (Python) must only touch the slot while holding a
//! lock that `fork()` also holds (the GIL), so the slot's mutex is never inherited locked.

use std::sync::{Arc, Mutex, MutexGuard};

use rayon::prelude::*;

use crate::error::{Error, Result};

/// Largest accepted thread count.
pub const MAX_THREADS: usize = 1024;

/// Below this many output pixels a kernel runs serially even with a pool (the fan-out would
/// cost more than it saves). Results do not depend on it.
pub const MIN_PIXELS_FOR_PARALLEL: usize = 1 << 14;

struct Slot {
    threads: usize,
    pool: Option<(u32, Arc<rayon::ThreadPool>)>,
}

static SLOT: Mutex<Slot> = Mutex::new(Slot {
    threads: 0,
    pool: None,
});

fn slot() -> MutexGuard<'static, Slot> {
    SLOT.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn abandon(pool: Option<(u32, Arc<rayon::ThreadPool>)>) {
    if let Some(stale) = pool {
        // Its threads do not exist in this process: dropping could wait on them.
        std::mem::forget(stale);
    }
}

/// Sets the number of worker threads (1 = serial in the calling thread).
pub fn set_num_threads(threads: usize) -> Result<()> {
    if threads == 0 || threads > MAX_THREADS {
        return Err(Error::invalid(
            "n",
            format!("thread count must be in [1, {MAX_THREADS}], got {threads}"),
        ));
    }
    let mut guard = slot();
    if guard.threads != threads {
        guard.threads = threads;
        let old = guard.pool.take();
        match old {
            Some((pid, pool)) if pid == std::process::id() => drop(pool),
            other => abandon(other),
        }
    }
    Ok(())
}

/// The configured number of worker threads (default: the available parallelism).
pub fn num_threads() -> usize {
    let guard = slot();
    if guard.threads == 0 {
        default_threads()
    } else {
        guard.threads
    }
}

/// Forgets the inherited pool; call in a freshly forked child.
pub fn reset_after_fork() {
    let mut guard = slot();
    let old = guard.pool.take();
    abandon(old);
}

/// How a kernel runs its independent rows.
#[derive(Clone)]
pub enum Executor {
    /// In the calling thread.
    Serial,
    /// On a dedicated pool.
    Pool(Arc<rayon::ThreadPool>),
}

impl Executor {
    /// The executor of the process-wide setting (builds the pool lazily).
    pub fn configured() -> Result<Self> {
        let mut guard = slot();
        let threads = if guard.threads == 0 {
            default_threads()
        } else {
            guard.threads
        };
        if threads <= 1 {
            return Ok(Executor::Serial);
        }
        let pid = std::process::id();
        if let Some((owner, pool)) = &guard.pool {
            if *owner == pid {
                return Ok(Executor::Pool(Arc::clone(pool)));
            }
        }
        let old = guard.pool.take();
        abandon(old);
        let pool = Arc::new(build_pool(threads)?);
        guard.pool = Some((pid, Arc::clone(&pool)));
        Ok(Executor::Pool(pool))
    }

    /// A private pool of `threads` workers (tests, embedding).
    pub fn with_threads(threads: usize) -> Result<Self> {
        if threads <= 1 {
            Ok(Executor::Serial)
        } else {
            Ok(Executor::Pool(Arc::new(build_pool(threads)?)))
        }
    }

    /// Calls `work(row, chunk)` for every `row_len`-long chunk of `out`; rows are independent,
    /// so the result is the same serially and in parallel.
    pub fn for_each_row<T, F>(&self, out: &mut [T], row_len: usize, work: F)
    where
        T: Send,
        F: Fn(usize, &mut [T]) + Sync + Send,
    {
        if row_len == 0 {
            return;
        }
        match self {
            Executor::Pool(pool) if out.len() >= MIN_PIXELS_FOR_PARALLEL => pool.install(|| {
                out.par_chunks_mut(row_len)
                    .enumerate()
                    .for_each(|(row, chunk)| work(row, chunk))
            }),
            _ => out
                .chunks_mut(row_len)
                .enumerate()
                .for_each(|(row, chunk)| work(row, chunk)),
        }
    }

    /// Maps `items` through `work`, keeping the order.
    pub fn map<I, O, F>(&self, items: &[I], work: F) -> Vec<O>
    where
        I: Sync,
        O: Send,
        F: Fn(&I) -> O + Sync + Send,
    {
        match self {
            Executor::Pool(pool) if items.len() > 1 => {
                pool.install(|| items.par_iter().map(&work).collect())
            }
            _ => items.iter().map(work).collect(),
        }
    }
}

fn build_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("elasticwarp-{i}"))
        .build()
        .map_err(|e| Error::ThreadPool(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_visited_once_in_both_modes() {
        for executor in [Executor::Serial, Executor::with_threads(3).unwrap()] {
            let mut out = vec![0usize; MIN_PIXELS_FOR_PARALLEL * 2];
            executor.for_each_row(&mut out, 64, |row, chunk| {
                for (i, v) in chunk.iter_mut().enumerate() {
                    *v += row * 64 + i;
                }
            });
            assert!(out.iter().enumerate().all(|(i, &v)| v == i));
        }
    }

    #[test]
    fn thread_count_is_validated() {
        assert!(set_num_threads(0).is_err());
        assert!(set_num_threads(MAX_THREADS + 1).is_err());
    }
}

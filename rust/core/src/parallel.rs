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

/// Estimated single-thread time (ns) below which a job runs in the calling thread even when a
/// pool is configured. Handing a job to the pool wakes its sleeping workers and joins them:
/// tens of microseconds on an idle machine, up to milliseconds on a loaded one (a woken worker
/// waits for a core), while two workers save at most half the job. Each kernel estimates its
/// work from its size (see the `NS_PER_*` constants beside the kernels); results never depend
/// on the choice.
pub const MIN_PARALLEL_NS: f64 = 1.0e6;

struct Slot {
    /// The thread count set, 0 for the default.
    threads: usize,
    pool: Option<(u32, Arc<rayon::ThreadPool>)>,
    /// The default thread count and the process id it was read in.
    default: Option<(u32, usize)>,
}

static SLOT: Mutex<Slot> = Mutex::new(Slot {
    threads: 0,
    pool: None,
    default: None,
});

fn slot() -> MutexGuard<'static, Slot> {
    SLOT.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Slot {
    /// The thread count in effect: the one set, else the available parallelism, read once per
    /// process (reading it opens the cgroup files, tens of microseconds: more than a small
    /// kernel's work).
    fn threads(&mut self) -> usize {
        if self.threads != 0 {
            return self.threads;
        }
        let pid = std::process::id();
        match self.default {
            Some((owner, threads)) if owner == pid => threads,
            _ => {
                let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
                self.default = Some((pid, threads));
                threads
            }
        }
    }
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
    slot().threads()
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
    /// On a dedicated pool, for jobs of at least `min_work_ns` estimated single-thread time
    /// (smaller ones run in the calling thread).
    Pool {
        /// The workers.
        pool: Arc<rayon::ThreadPool>,
        /// [`MIN_PARALLEL_NS`] unless changed with [`Executor::with_min_work`].
        min_work_ns: f64,
    },
}

impl Executor {
    /// The executor of the process-wide setting (builds the pool lazily).
    pub fn configured() -> Result<Self> {
        let mut guard = slot();
        let threads = guard.threads();
        if threads <= 1 {
            return Ok(Executor::Serial);
        }
        let pid = std::process::id();
        if let Some((owner, pool)) = &guard.pool {
            if *owner == pid {
                return Ok(Executor::pool(Arc::clone(pool)));
            }
        }
        let old = guard.pool.take();
        abandon(old);
        let pool = Arc::new(build_pool(threads)?);
        guard.pool = Some((pid, Arc::clone(&pool)));
        Ok(Executor::pool(pool))
    }

    fn pool(pool: Arc<rayon::ThreadPool>) -> Self {
        Executor::Pool {
            pool,
            min_work_ns: MIN_PARALLEL_NS,
        }
    }

    /// The same workers with another threshold (tests use 0 to run every job in parallel).
    pub fn with_min_work(self, min_work_ns: f64) -> Self {
        match self {
            Executor::Serial => Executor::Serial,
            Executor::Pool { pool, .. } => Executor::Pool { pool, min_work_ns },
        }
    }

    /// A private pool of `threads` workers (tests, embedding).
    pub fn with_threads(threads: usize) -> Result<Self> {
        if threads <= 1 {
            Ok(Executor::Serial)
        } else {
            Ok(Executor::pool(Arc::new(build_pool(threads)?)))
        }
    }

    /// Whether a job of `work_ns` estimated single-thread nanoseconds goes to the pool.
    pub fn parallel_for(&self, work_ns: f64) -> bool {
        match self {
            Executor::Serial => false,
            Executor::Pool { min_work_ns, .. } => work_ns >= *min_work_ns,
        }
    }

    /// Calls `work(row, chunk)` for every `row_len`-long chunk of `out`; rows are independent,
    /// so the result is the same serially and in parallel. `work_ns` is the job's estimated
    /// single-thread time: below the threshold ([`MIN_PARALLEL_NS`]) it runs in the calling
    /// thread.
    pub fn for_each_row<T, F>(&self, out: &mut [T], row_len: usize, work_ns: f64, work: F)
    where
        T: Send,
        F: Fn(usize, &mut [T]) + Sync + Send,
    {
        if row_len == 0 {
            return;
        }
        match self {
            Executor::Pool { pool, .. } if self.parallel_for(work_ns) => pool.install(|| {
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

    /// [`Self::for_each_row`] with a scratch value per worker: `work(scratch, row, chunk)`,
    /// `scratch` made by `init` once per worker (rows must not depend on what earlier rows
    /// left in it).
    pub fn for_each_row_with<T, S, I, F>(
        &self,
        out: &mut [T],
        row_len: usize,
        work_ns: f64,
        init: I,
        work: F,
    ) where
        T: Send,
        I: Fn() -> S + Sync + Send,
        F: Fn(&mut S, usize, &mut [T]) + Sync + Send,
    {
        if row_len == 0 {
            return;
        }
        match self {
            Executor::Pool { pool, .. } if self.parallel_for(work_ns) => pool.install(|| {
                out.par_chunks_mut(row_len)
                    .enumerate()
                    .for_each_init(&init, |scratch, (row, chunk)| work(scratch, row, chunk))
            }),
            _ => {
                let mut scratch = init();
                out.chunks_mut(row_len)
                    .enumerate()
                    .for_each(|(row, chunk)| work(&mut scratch, row, chunk))
            }
        }
    }

    /// Maps `items` through `work`, keeping the order; `work_ns` as in [`Self::for_each_row`].
    pub fn map<I, O, F>(&self, items: &[I], work_ns: f64, work: F) -> Vec<O>
    where
        I: Sync,
        O: Send,
        F: Fn(&I) -> O + Sync + Send,
    {
        match self {
            Executor::Pool { pool, .. } if items.len() > 1 && self.parallel_for(work_ns) => {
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
        for (executor, work_ns) in [
            (Executor::Serial, MIN_PARALLEL_NS),
            (Executor::with_threads(3).unwrap(), 0.0),
            (Executor::with_threads(3).unwrap().with_min_work(0.0), 0.0),
        ] {
            let mut out = vec![0usize; 1 << 15];
            executor.for_each_row(&mut out, 64, work_ns, |row, chunk| {
                for (i, v) in chunk.iter_mut().enumerate() {
                    *v += row * 64 + i;
                }
            });
            assert!(out.iter().enumerate().all(|(i, &v)| v == i));
            let items: Vec<usize> = (0..100).collect();
            let doubled = executor.map(&items, work_ns, |&i| 2 * i);
            assert!(doubled.iter().enumerate().all(|(i, &v)| v == 2 * i));
        }
    }

    #[test]
    fn small_jobs_stay_serial() {
        let pool = Executor::with_threads(2).unwrap();
        assert!(!pool.parallel_for(MIN_PARALLEL_NS / 2.0));
        assert!(pool.parallel_for(MIN_PARALLEL_NS));
        assert!(!Executor::Serial.parallel_for(1e12));
    }

    #[test]
    fn thread_count_is_validated() {
        assert!(set_num_threads(0).is_err());
        assert!(set_num_threads(MAX_THREADS + 1).is_err());
    }

    fn on_a_pool_worker() -> bool {
        std::thread::current()
            .name()
            .is_some_and(|name| name.starts_with("elasticwarp-"))
    }

    #[test]
    fn jobs_from_the_threshold_up_run_on_the_pool_workers_smaller_ones_here() {
        // Kills the dispatch mutants (a guard forced to true or false, `len() > 1` loosened, the
        // workers' names lost): the results are the same either way, the threads are not.
        let pool = Executor::with_threads(2).unwrap();
        let eager = Executor::with_threads(2).unwrap().with_min_work(0.0);
        for (executor, work_ns, on_pool) in [
            (&pool, MIN_PARALLEL_NS, true),
            (&pool, MIN_PARALLEL_NS / 2.0, false),
            (&eager, 0.0, true),
            (&Executor::Serial, 1e12, false),
        ] {
            let mut rows = vec![None; 8];
            executor.for_each_row(&mut rows, 1, work_ns, |_, row| {
                row[0] = Some(on_a_pool_worker())
            });
            assert_eq!(rows, vec![Some(on_pool); 8], "for_each_row at {work_ns} ns");
            let mut rows = vec![None; 8];
            executor.for_each_row_with(
                &mut rows,
                1,
                work_ns,
                || 7,
                |seven, _, row| row[0] = Some(*seven == 7 && on_a_pool_worker()),
            );
            assert_eq!(
                rows,
                vec![Some(on_pool); 8],
                "for_each_row_with at {work_ns} ns"
            );
            let mapped = executor.map(&[0; 8], work_ns, |_| on_a_pool_worker());
            assert_eq!(mapped, vec![on_pool; 8], "map at {work_ns} ns");
            // A single item never goes to the pool.
            assert_eq!(executor.map(&[0], work_ns, |_| on_a_pool_worker()), [false]);
        }
        assert!(matches!(Executor::with_threads(1), Ok(Executor::Serial)));
        assert!(matches!(
            Executor::Serial.with_min_work(0.0),
            Executor::Serial
        ));
    }

    fn shared_pool(executor: &Executor) -> Arc<rayon::ThreadPool> {
        match executor {
            Executor::Pool { pool, min_work_ns } => {
                assert_eq!(*min_work_ns, MIN_PARALLEL_NS);
                Arc::clone(pool)
            }
            Executor::Serial => panic!("expected a pool"),
        }
    }

    #[test]
    fn the_default_thread_count_is_read_once_per_process() {
        // On a local slot (not the process-wide one): a default read in this process is kept,
        // one inherited from another process is read again, a count set wins.
        let available = std::thread::available_parallelism().map_or(1, |n| n.get());
        let pid = std::process::id();
        let mut local = Slot {
            threads: 0,
            pool: None,
            default: None,
        };
        assert_eq!(local.threads(), available);
        assert_eq!(local.default, Some((pid, available)));
        local.default = Some((pid, available + 5));
        assert_eq!(local.threads(), available + 5);
        local.default = Some((pid.wrapping_add(1), available + 5));
        assert_eq!(local.threads(), available);
        local.threads = 3;
        assert_eq!(local.threads(), 3);
    }

    #[test]
    fn the_thread_setting_reads_back_and_its_pool_is_shared_until_reset() {
        // The only Rust test of the process-wide slot (no other one touches it).
        let available = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(num_threads(), available);
        set_num_threads(3).unwrap();
        assert_eq!(num_threads(), 3);
        let first = shared_pool(&Executor::configured().unwrap());
        assert_eq!(first.current_num_threads(), 3);
        assert!(Arc::ptr_eq(
            &first,
            &shared_pool(&Executor::configured().unwrap())
        ));
        // Setting the same count keeps the pool.
        set_num_threads(3).unwrap();
        assert!(Arc::ptr_eq(
            &first,
            &shared_pool(&Executor::configured().unwrap())
        ));
        // A fork reset abandons the pool (never dropped: in a child its threads do not exist,
        // so dropping could wait for them) and the next use builds a fresh one.
        reset_after_fork();
        assert_eq!(Arc::strong_count(&first), 2);
        let second = shared_pool(&Executor::configured().unwrap());
        assert!(!Arc::ptr_eq(&first, &second));
        // A new count drops this process's own pool (no leak) and builds one of that size.
        set_num_threads(2).unwrap();
        assert_eq!(num_threads(), 2);
        assert_eq!(Arc::strong_count(&second), 1);
        assert_eq!(
            shared_pool(&Executor::configured().unwrap()).current_num_threads(),
            2
        );
        set_num_threads(MAX_THREADS).unwrap();
        assert_eq!(num_threads(), MAX_THREADS);
        set_num_threads(1).unwrap();
        assert_eq!(num_threads(), 1);
        assert!(matches!(Executor::configured(), Ok(Executor::Serial)));
        let error = set_num_threads(MAX_THREADS + 1).unwrap_err();
        assert!(error.to_string().starts_with("n: "), "{error}");
        assert_eq!(num_threads(), 1);
    }
}

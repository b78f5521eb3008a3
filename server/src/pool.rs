//! The bounded pool for CPU work (detection, pose): `size` worker threads
//! of its own, off tokio's async threads, so that a burst cannot starve
//! the async I/O threads and busy I/O threads cannot starve the pool.
//!
//! Jobs wait in one FIFO queue; a worker takes the next job as soon as it
//! is done with one, without a round trip through the async scheduler (with
//! a semaphore handing out slots, each slot had to wait for the waiting
//! task to be polled, and under load the pool stood idle while the I/O
//! threads were busy). A worker sleeps only when the queue is empty and is
//! woken only if one sleeps. The queue holds at most one job per session
//! (a session has one observation in flight and keeps the newest one
//! waiting itself), so it is bounded by the sessions.

use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Condvar, Mutex};

use tokio::sync::oneshot;

type Job = Box<dyn FnOnce() + Send>;

#[derive(Default)]
struct Queue {
    jobs: VecDeque<Job>,
    /// Workers waiting on the condition variable.
    idle: usize,
    /// Set when the last handle of the pool is gone: workers finish the
    /// queue and exit.
    closed: bool,
}

#[derive(Default)]
struct Shared {
    queue: Mutex<Queue>,
    ready: Condvar,
}

impl Shared {
    fn work(&self) {
        loop {
            let job = {
                let Ok(mut q) = self.queue.lock() else {
                    return;
                };
                loop {
                    if let Some(job) = q.jobs.pop_front() {
                        break job;
                    }
                    if q.closed {
                        return;
                    }
                    q.idle += 1;
                    q = match self.ready.wait(q) {
                        Ok(q) => q,
                        Err(_) => return,
                    };
                    q.idle -= 1;
                }
            };
            job();
        }
    }
}

/// Closes the queue when the last [`Pool`] handle goes.
struct Handle {
    shared: Arc<Shared>,
    size: usize,
}

impl Drop for Handle {
    fn drop(&mut self) {
        if let Ok(mut q) = self.shared.queue.lock() {
            q.closed = true;
        }
        self.shared.ready.notify_all();
    }
}

/// The pool.
#[derive(Clone)]
pub struct Pool {
    handle: Arc<Handle>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("size", &self.handle.size)
            .finish()
    }
}

/// A pool job that could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoolError {
    /// The pool was closed (shutdown), or its workers could not start.
    #[error("the compute pool is closed")]
    Closed,
    /// The job panicked.
    #[error("a compute job panicked")]
    Panicked,
}

impl Pool {
    /// A pool of `size` worker threads (at least 1).
    pub fn new(size: usize) -> Self {
        let size = size.max(1);
        let shared = Arc::new(Shared::default());
        for i in 0..size {
            let s = Arc::clone(&shared);
            let spawned = std::thread::Builder::new()
                .name(format!("retroloc-pool-{i}"))
                .spawn(move || s.work());
            if let Err(e) = spawned {
                tracing::error!(error = %e, "cannot start a compute pool worker");
            }
        }
        Pool {
            handle: Arc::new(Handle { shared, size }),
        }
    }

    /// How many jobs may run at once.
    pub fn size(&self) -> usize {
        self.handle.size
    }

    /// Runs `f` on a worker once the jobs queued before it have started;
    /// waits (asynchronously) for its result.
    pub async fn run<T, F>(&self, f: F) -> Result<T, PoolError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let job: Job = Box::new(move || {
            // The job owns everything it touches; a panic leaves nothing
            // half-updated behind for anyone else.
            let out = catch_unwind(AssertUnwindSafe(f)).map_err(|_| PoolError::Panicked);
            let _ = tx.send(out);
        });
        let shared = &self.handle.shared;
        {
            let mut q = shared.queue.lock().map_err(|_| PoolError::Closed)?;
            q.jobs.push_back(job);
            if q.idle > 0 {
                shared.ready.notify_one();
            }
        }
        rx.await.map_err(|_| PoolError::Closed)?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn never_more_than_size_at_once() {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let pool = Pool::new(2);
        let running = Arc::new(AtomicUsize::new(0));
        let peak = Arc::new(AtomicUsize::new(0));
        let jobs = (0..8).map(|_| {
            let (pool, running, peak) = (pool.clone(), running.clone(), peak.clone());
            tokio::spawn(async move {
                pool.run(move || {
                    let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                    peak.fetch_max(now, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(10));
                    running.fetch_sub(1, Ordering::SeqCst);
                })
                .await
            })
        });
        for j in jobs.collect::<Vec<_>>() {
            j.await.unwrap().unwrap();
        }
        assert!(peak.load(Ordering::SeqCst) <= 2);
    }

    #[tokio::test]
    async fn a_panicking_job_is_reported_and_the_pool_goes_on() {
        let pool = Pool::new(1);
        let r: Result<(), _> = pool.run(|| panic!("boom")).await;
        assert_eq!(r, Err(PoolError::Panicked));
        assert_eq!(pool.run(|| 42).await, Ok(42));
    }
}

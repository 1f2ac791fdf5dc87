//! Runs independent jobs on all cores: the suite's runs, `dataset dagger`'s drives.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Result;

/// Runs `f` on every job, on as many threads as there are cores; the results in job order,
/// or the first error in job order.
pub fn map<J: Sync, R: Send>(jobs: &[J], f: impl Fn(&J) -> Result<R> + Sync) -> Result<Vec<R>> {
    let next = AtomicUsize::new(0);
    let out = Mutex::new(Vec::with_capacity(jobs.len()));
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    std::thread::scope(|scope| {
        for _ in 0..workers.min(jobs.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = f(job);
                    out.lock().expect("no panics").push((i, r));
                }
            });
        }
    });
    let mut out = out.into_inner().expect("no panics");
    out.sort_by_key(|r| r.0);
    out.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn results_come_back_in_job_order_and_errors_are_reported() {
        let jobs: Vec<u32> = (0..100).collect();
        assert_eq!(super::map(&jobs, |&j| Ok(j * 2)).unwrap()[57], 114);
        let err = super::map(&jobs, |&j| {
            if j % 40 == 39 {
                anyhow::bail!("job {j}")
            }
            Ok(j)
        });
        assert_eq!(err.unwrap_err().to_string(), "job 39");
    }
}

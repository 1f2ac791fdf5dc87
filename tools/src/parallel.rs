//! Independent jobs on all cores (rayon's pool): the suite's runs, `dataset synth`'s tracks,
//! `dataset dagger`'s drives.

use anyhow::Result;
use rayon::prelude::*;

/// Runs `f` on every job in parallel; the results in job order, or the first error in job
/// order.
pub fn map<J: Sync, R: Send>(
    jobs: &[J],
    f: impl Fn(&J) -> Result<R> + Sync + Send,
) -> Result<Vec<R>> {
    let results: Vec<Result<R>> = jobs.par_iter().map(f).collect();
    results.into_iter().collect()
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

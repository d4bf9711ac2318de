//! The local executor: the tasks without a result, on this machine's cores (rayon), each
//! through [`execute`] in this process.
//!
//! A signal (SIGINT, SIGTERM, SIGUSR1) makes the running tasks save their checkpoints and
//! stop (a task that cannot checkpoint stops and starts over next time); tasks not yet
//! started are left pending. Running it again resumes them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use rayon::prelude::*;

use crate::store::{Meta, Store};
use crate::task::{execute_task, Outcome, Runner};
use crate::CampaignError;

/// What one local run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LocalReport {
    /// Tasks that finished in this run.
    pub done: usize,
    /// Tasks that had a result already.
    pub already_done: usize,
    /// Tasks stopped with a checkpoint.
    pub interrupted: usize,
    /// Tasks stopped without one (they start over when run again).
    pub stopped: usize,
    /// Tasks not started because of a stop.
    pub not_started: usize,
    /// Failed tasks: (id, reason).
    pub failed: Vec<(usize, String)>,
}

/// Run every task of `store` that has no result, `jobs` at a time (default: the cores).
/// `progress` is called after each task with its id and outcome.
pub fn run_local(
    store: &Store,
    meta: &Meta,
    runner: &dyn Runner,
    jobs: Option<usize>,
    stop: &AtomicBool,
    progress: &(dyn Fn(usize, &Outcome) + Sync),
) -> Result<LocalReport, CampaignError> {
    let done: std::collections::BTreeSet<usize> = store.done_ids()?.into_iter().collect();
    let all = store.tasks()?;
    if all.len() != meta.tasks {
        return Err(CampaignError::store(
            &store.tasks_path(),
            format!(
                "holds {} tasks, campaign.json says {}: truncated?",
                all.len(),
                meta.tasks
            ),
        ));
    }
    let pending: Vec<crate::task::Task> =
        all.into_iter().filter(|t| !done.contains(&t.id)).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.unwrap_or(0))
        .thread_name(|i| format!("campaign-{i}"))
        .build()
        .map_err(|e| CampaignError::Other(format!("starting the worker threads: {e}")))?;
    let report = Mutex::new(LocalReport {
        already_done: done.len(),
        ..LocalReport::default()
    });
    pool.install(|| {
        pending.into_par_iter().with_max_len(1).for_each(|task| {
            let id = task.id;
            if stop.load(Ordering::Relaxed) {
                report.lock().map(|mut r| r.not_started += 1).ok();
                return;
            }
            match execute_task(store, meta, task, runner, stop) {
                Ok(outcome) => {
                    progress(id, &outcome);
                    if let Ok(mut r) = report.lock() {
                        match outcome {
                            Outcome::Done { .. } => r.done += 1,
                            Outcome::AlreadyDone => r.already_done += 1,
                            Outcome::Interrupted { .. } => r.interrupted += 1,
                            Outcome::Stopped => r.stopped += 1,
                            Outcome::Failed(m) => r.failed.push((id, m)),
                        }
                    }
                }
                // The campaign directory itself is unusable for this task (a foreign
                // result file, an unreadable table): reported as that task's failure.
                Err(e) => {
                    if let Ok(mut r) = report.lock() {
                        r.failed.push((id, e.to_string()));
                    }
                }
            }
        });
    });
    let mut report = report
        .into_inner()
        .map_err(|_| CampaignError::Other("a worker panicked".into()))?;
    report.failed.sort();
    Ok(report)
}

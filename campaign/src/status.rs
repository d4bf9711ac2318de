//! What became of every task: done, failed, pending, queued or running, from the campaign
//! directory and, where jobs were submitted, from Slurm.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::slurm::{self, SlurmTask};
use crate::store::{Meta, Store};
use crate::CampaignError;

/// The state of one task.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "state")]
pub enum TaskState {
    /// It has a result.
    Done,
    /// Queued in Slurm (pending, requeued).
    Queued {
        /// The array task.
        job: String,
        /// Slurm's reason.
        reason: String,
    },
    /// Running in Slurm.
    Running {
        /// The array task.
        job: String,
    },
    /// The last attempt failed.
    Failed {
        /// Why.
        reason: String,
    },
    /// Not started, or stopped with a checkpoint and not queued.
    Pending {
        /// Progress of its checkpoint (periods), if it has one.
        checkpoint: Option<u64>,
    },
}

/// The whole campaign's state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// Campaign name.
    pub name: String,
    /// Tasks in all.
    pub tasks: usize,
    /// Tasks with a result.
    pub done: usize,
    /// Tasks whose last attempt failed (and that are not queued again).
    pub failed: usize,
    /// Tasks queued in Slurm.
    pub queued: usize,
    /// Tasks running in Slurm.
    pub running: usize,
    /// Tasks neither done, failed, queued nor running.
    pub pending: usize,
    /// Every task that is not done, by id.
    pub not_done: BTreeMap<usize, TaskState>,
}

/// The status of the campaign in `store`; with `ask_slurm`, what Slurm says of submitted jobs.
pub fn status(store: &Store, meta: &Meta, ask_slurm: bool) -> Result<Status, CampaignError> {
    let done: std::collections::BTreeSet<usize> = store.done_ids()?.into_iter().collect();
    let failed: std::collections::BTreeSet<usize> = store.failed_ids()?.into_iter().collect();
    let ckpt: std::collections::BTreeSet<usize> = store.checkpointed_ids()?.into_iter().collect();
    let sl: BTreeMap<usize, SlurmTask> = if ask_slurm && !slurm::jobs(store)?.is_empty() {
        slurm::query(store, meta)?
    } else {
        BTreeMap::new()
    };
    let mut st = Status {
        name: meta.name.clone(),
        tasks: meta.tasks,
        done: 0,
        failed: 0,
        queued: 0,
        running: 0,
        pending: 0,
        not_done: BTreeMap::new(),
    };
    for id in 0..meta.tasks {
        if done.contains(&id) {
            st.done += 1;
            continue;
        }
        let s = match sl.get(&id) {
            Some(t) if t.state == "RUNNING" || t.state == "COMPLETING" => {
                TaskState::Running { job: t.job.clone() }
            }
            Some(t) if t.active() => TaskState::Queued {
                job: t.job.clone(),
                reason: t.reason.clone(),
            },
            other => {
                if failed.contains(&id) {
                    let reason = store
                        .failure(id)
                        .map(|f| f.error)
                        .unwrap_or_else(|| "unreadable error record".into());
                    TaskState::Failed { reason }
                } else if let Some(t) = other.filter(|t| t.state != "COMPLETED") {
                    // Ended in Slurm without a record of ours: killed from outside.
                    TaskState::Failed {
                        reason: format!(
                            "Slurm {} {} ({}, exit {})",
                            t.job,
                            t.state,
                            t.reason,
                            t.exit_code.as_deref().unwrap_or("?")
                        ),
                    }
                } else {
                    let checkpoint = if ckpt.contains(&id) {
                        store.checkpoint_progress(id)
                    } else {
                        None
                    };
                    TaskState::Pending { checkpoint }
                }
            }
        };
        match &s {
            TaskState::Done => st.done += 1,
            TaskState::Queued { .. } => st.queued += 1,
            TaskState::Running { .. } => st.running += 1,
            TaskState::Failed { .. } => st.failed += 1,
            TaskState::Pending { .. } => st.pending += 1,
        }
        st.not_done.insert(id, s);
    }
    Ok(st)
}

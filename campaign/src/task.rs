//! One task: what it is, the program's runner, and its execution with checkpoints, signals
//! and an atomic result.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::spec::Protocol;
use crate::store::{CheckpointHeader, Meta, Provenance, Store, TaskFailure, TaskResult, FORMAT};
use crate::CampaignError;

/// One row of the task table: a realization at a grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Index in the table, from 0.
    pub id: usize,
    /// The grid point: key → value as in the campaign file.
    pub point: BTreeMap<String, toml::Value>,
    /// Realization index at this point, from 0.
    pub realization: usize,
    /// Seed of the realization.
    pub seed: u64,
    /// The protocol's settings with defaults filled in.
    pub settings: BTreeMap<String, f64>,
    /// The fully resolved parameters.
    pub params: toml::Table,
}

impl Task {
    /// A setting the protocol declares with a default (or the campaign gave).
    pub fn setting(&self, name: &str) -> Result<f64, TaskError> {
        self.settings
            .get(name)
            .copied()
            .ok_or_else(|| TaskError::Failed(format!("task {} has no setting `{name}`", self.id)))
    }
}

/// How a task's run ended other than with an output.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskError {
    /// Stopped by a signal after saving a checkpoint at this progress (periods).
    Interrupted {
        /// Progress saved.
        progress: u64,
    },
    /// Stopped by a signal with nothing to resume from (a run that cannot be checkpointed,
    /// such as a `shakerd` run): the next attempt starts the task over.
    Stopped,
    /// Failed, with the reason.
    Failed(String),
}

impl<E: std::fmt::Display> From<E> for TaskError {
    fn from(e: E) -> Self {
        TaskError::Failed(e.to_string())
    }
}

/// The program side of a campaign: resolves parameters and runs one task.
pub trait Runner: Sync {
    /// The program's name (`cellsim`): written into results and checkpoints.
    fn program(&self) -> &'static str;

    /// The fully resolved parameter table of `base` (a named set or a file path) for
    /// `protocol`: every key the protocol's parameters have, defaults filled in, so that a
    /// grid key can be checked against it.
    fn resolve_params(&self, protocol: Protocol, base: &str) -> Result<toml::Table, String>;

    /// Whether `params` (after the grid's overrides) are valid for `protocol`.
    fn check_params(&self, protocol: Protocol, params: &toml::Table) -> Result<(), String>;

    /// Run `task` to its end, or until `ctx` says stop (then save a checkpoint with
    /// [`TaskContext::save`] and return [`TaskError::Interrupted`]). Returns the
    /// protocol's output.
    fn run(&self, task: &Task, ctx: &TaskContext<'_>) -> Result<serde_json::Value, TaskError>;
}

/// What a running task may use: its checkpoint to resume from, the checkpoint interval, the
/// stop flag, its folder.
pub struct TaskContext<'a> {
    store: &'a Store,
    meta: &'a Meta,
    task: usize,
    program: &'static str,
    stop: &'a AtomicBool,
    resume: Option<(u64, Vec<u8>)>,
    saved: std::cell::Cell<Option<u64>>,
}

impl TaskContext<'_> {
    /// The campaign's protocol.
    pub fn protocol(&self) -> Protocol {
        self.meta.protocol
    }

    /// Periods between two checkpoints (`resources.checkpoint_every`, default 1000).
    pub fn checkpoint_every(&self) -> u64 {
        self.meta.resources.checkpoint_every.unwrap_or(1000)
    }

    /// Whether SIGTERM, SIGUSR1 or SIGINT asked the task to stop.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The state saved by an earlier attempt: (progress, bytes).
    pub fn resume(&self) -> Option<(u64, &[u8])> {
        self.resume.as_ref().map(|(p, b)| (*p, &b[..]))
    }

    /// Save the task's state at `progress` periods.
    pub fn save(&self, progress: u64, payload: &[u8]) -> Result<(), TaskError> {
        let header = CheckpointHeader {
            format: FORMAT,
            campaign: self.meta.fingerprint.clone(),
            task: self.task,
            program: self.program.to_string(),
            version: crate::VERSION.to_string(),
            commit: crate::COMMIT.to_string(),
            progress,
        };
        self.store
            .write_checkpoint(&header, payload)
            .map_err(|e| TaskError::Failed(format!("saving the checkpoint: {e}")))?;
        self.saved.set(Some(progress));
        Ok(())
    }

    /// A folder for files the task writes besides its result (created on demand).
    pub fn run_dir(&self) -> Result<PathBuf, TaskError> {
        let d = self.store.run_dir(self.task);
        std::fs::create_dir_all(&d)
            .map_err(|e| TaskError::Failed(format!("creating {}: {e}", d.display())))?;
        Ok(d)
    }
}

/// How [`execute`] ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The result is written.
    Done {
        /// Wall time of this attempt, s.
        wall_s: f64,
    },
    /// A result existed already; nothing was run.
    AlreadyDone,
    /// Stopped by a signal with a checkpoint at this progress.
    Interrupted {
        /// Periods saved.
        progress: u64,
    },
    /// Stopped by a signal without a checkpoint: run again, the task starts over.
    Stopped,
    /// Failed; the error record says why.
    Failed(String),
}

impl Outcome {
    /// The exit status of `campaign task`: 0 done, 75 (EX_TEMPFAIL) stopped by a signal —
    /// run it again to resume from the checkpoint or start over —, 1 failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            Outcome::Done { .. } | Outcome::AlreadyDone => 0,
            Outcome::Interrupted { .. } | Outcome::Stopped => 75,
            Outcome::Failed(_) => 1,
        }
    }
}

/// A flag set by SIGTERM, SIGUSR1 (what Slurm sends before a time limit or on preemption)
/// and SIGINT; a second SIGINT ends the process at once.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, CampaignError> {
    use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
    let flag = Arc::new(AtomicBool::new(false));
    let reg = |f: &dyn Fn() -> std::io::Result<signal_hook::SigId>| {
        f().map(|_| ())
            .map_err(|e| CampaignError::Other(format!("installing signal handlers: {e}")))
    };
    reg(&|| signal_hook::flag::register_conditional_shutdown(SIGINT, 130, Arc::clone(&flag)))?;
    for sig in [SIGTERM, SIGUSR1, SIGINT] {
        reg(&|| signal_hook::flag::register(sig, Arc::clone(&flag)))?;
    }
    Ok(flag)
}

/// Run task `id` of the campaign in `store` with `runner`: resume from its checkpoint if
/// there is one, write its result (or its error record) atomically, remove the checkpoint
/// once the result is safe.
///
/// A task that has a result is not run again. Errors are returned only for a campaign
/// directory that cannot be used (no such task, unreadable table, a result file that is not
/// this task's); everything that goes wrong in the task itself is an [`Outcome::Failed`]
/// with its error record.
pub fn execute(
    store: &Store,
    meta: &Meta,
    id: usize,
    runner: &dyn Runner,
    stop: &AtomicBool,
) -> Result<Outcome, CampaignError> {
    let task = store.task(meta, id)?;
    execute_task(store, meta, task, runner, stop)
}

/// [`execute`] for a task already read from the table (the local executor reads the
/// table once for all its tasks).
pub fn execute_task(
    store: &Store,
    meta: &Meta,
    task: Task,
    runner: &dyn Runner,
    stop: &AtomicBool,
) -> Result<Outcome, CampaignError> {
    let id = task.id;
    if store.result(meta, id)?.is_some() {
        return Ok(Outcome::AlreadyDone);
    }
    let started = Instant::now();
    let cpu0 = thread_cpu_s();
    let started_unix = unix_now();
    let protocol_s = std::cell::Cell::new(0.0);
    let provenance = |resumed_from: Option<u64>| Provenance {
        program: runner.program().to_string(),
        version: crate::VERSION.to_string(),
        commit: crate::COMMIT.to_string(),
        host: host_name(),
        wall_s: started.elapsed().as_secs_f64(),
        cpu_s: (thread_cpu_s() - cpu0).max(0.0),
        protocol_s: protocol_s.get(),
        started_unix,
        resumed_from,
        slurm_job: slurm_job(),
    };
    let fail = |msg: String, resumed: Option<u64>| -> Result<Outcome, CampaignError> {
        store.write_failure(&TaskFailure {
            format: FORMAT,
            campaign: meta.fingerprint.clone(),
            task: id,
            error: msg.clone(),
            provenance: provenance(resumed),
        })?;
        Ok(Outcome::Failed(msg))
    };
    let resume = match store.checkpoint(meta, id, runner.program()) {
        Ok(c) => c.map(|(h, p)| (h.progress, p)),
        Err(e) => return fail(e.to_string(), None),
    };
    let resumed_from = resume.as_ref().map(|(p, _)| *p);
    let ctx = TaskContext {
        store,
        meta,
        task: id,
        program: runner.program(),
        stop,
        resume,
        saved: std::cell::Cell::new(None),
    };
    let t_run = Instant::now();
    let ran = catch_unwind(AssertUnwindSafe(|| runner.run(&task, &ctx)));
    protocol_s.set(t_run.elapsed().as_secs_f64());
    match ran {
        Ok(Ok(output)) => {
            let result = TaskResult {
                format: FORMAT,
                campaign: meta.fingerprint.clone(),
                task,
                protocol: meta.protocol,
                output,
                provenance: provenance(resumed_from),
            };
            let wall_s = result.provenance.wall_s;
            store.write_result(&result)?;
            store.remove_checkpoint(id);
            Ok(Outcome::Done { wall_s })
        }
        Ok(Err(TaskError::Interrupted { progress })) => {
            if ctx.saved.get() != Some(progress) {
                return fail(
                    format!("interrupted at {progress} periods without a checkpoint"),
                    resumed_from,
                );
            }
            Ok(Outcome::Interrupted { progress })
        }
        Ok(Err(TaskError::Stopped)) => Ok(Outcome::Stopped),
        Ok(Err(TaskError::Failed(msg))) => fail(msg, resumed_from),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            fail(format!("the task panicked: {msg}"), resumed_from)
        }
    }
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// This machine's host name.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// `JOB_TASK` of the Slurm array task this process runs in, if any.
fn slurm_job() -> Option<String> {
    let job = std::env::var("SLURM_ARRAY_JOB_ID")
        .or_else(|_| std::env::var("SLURM_JOB_ID"))
        .ok()?;
    Some(match std::env::var("SLURM_ARRAY_TASK_ID") {
        Ok(t) => format!("{job}_{t}"),
        Err(_) => job,
    })
}

/// CPU time (user + system) of the calling thread, s (Linux; 0 elsewhere).
pub fn thread_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/thread-self/stat") else {
        return 0.0;
    };
    let Some(rest) = stat.rsplit_once(')').map(|r| r.1) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // utime and stime are fields 14 and 15 of stat(5), in clock ticks of 100 Hz on Linux.
    (ticks(11) + ticks(12)) / 100.0
}

//! The Slurm executor: the tasks without a result as job arrays, each array task running
//! `PROGRAM campaign task D ID`; and what Slurm says of them.
//!
//! Every submission writes an sbatch script to `D/slurm/` and records the job in
//! `D/slurm/jobs.jsonl`. Array indices are limited by the cluster's MaxArraySize (1001 by
//! default), so the pending ids are cut into blocks of at most [`BLOCK`] consecutive ids, one
//! array job per block, the script adding the block's offset to `SLURM_ARRAY_TASK_ID`.
//!
//! Time limits and preemption: the script asks for USR1 120 s before the time limit
//! (`--signal=B:USR1@120`) and passes USR1 and TERM on to the task, which saves its
//! checkpoint and exits with 75; the script then requeues its own array task
//! (`scontrol requeue`), and the next run of the task resumes from the checkpoint.
//! `--requeue` lets Slurm requeue it too after a node failure or a preemption.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::store::{short, Meta, Store};
use crate::CampaignError;

/// Most ids in one array job (indices 0 … BLOCK − 1).
pub const BLOCK: usize = 1000;

/// Options of a submission (`campaign run --executor slurm`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SubmitOptions {
    /// Array throttle: at most this many tasks of one array run at once (`%M`).
    pub array_limit: Option<usize>,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (default: the campaign's `resources.time_limit`).
    pub time: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// `--qos`.
    pub qos: Option<String>,
    /// Write the scripts but do not submit them.
    pub dry_run: bool,
}

/// A submitted array job, as recorded in `D/slurm/jobs.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Slurm's job id of the array.
    pub job_id: String,
    /// The sbatch script.
    pub script: PathBuf,
    /// Campaign task id = array index + offset.
    pub offset: usize,
    /// The campaign task ids submitted.
    pub tasks: Vec<usize>,
    /// When, s since the Unix epoch.
    pub submitted_unix: f64,
}

/// What Slurm says of one campaign task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmTask {
    /// `JOB_INDEX` of the array task.
    pub job: String,
    /// Slurm's state (PENDING, RUNNING, COMPLETED, FAILED, TIMEOUT, …).
    pub state: String,
    /// Slurm's reason (pending reason or why it ended).
    pub reason: String,
    /// `ExitCode=status:signal`, for finished tasks.
    pub exit_code: Option<String>,
}

impl SlurmTask {
    /// Whether the task is queued or running (not finished).
    pub fn active(&self) -> bool {
        matches!(
            self.state.as_str(),
            "PENDING"
                | "RUNNING"
                | "REQUEUED"
                | "REQUEUE_HOLD"
                | "REQUEUE_FED"
                | "CONFIGURING"
                | "COMPLETING"
                | "SUSPENDED"
                | "RESIZING"
                | "SIGNALING"
                | "STAGE_OUT"
        )
    }
}

/// The Slurm job name of a campaign: its name and the start of its fingerprint, so that
/// two campaigns of the same name never share jobs.
pub fn job_name(meta: &Meta) -> String {
    format!("{}-{}", meta.name, &short(&meta.fingerprint)[..8])
}

/// `0-3,7,9-12`: consecutive runs of sorted indices as ranges.
pub fn array_spec(indices: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        if !out.is_empty() {
            out.push(',');
        }
        if j > i {
            let _ = write!(out, "{}-{}", indices[i], indices[j]);
        } else {
            let _ = write!(out, "{}", indices[i]);
        }
        i = j + 1;
    }
    out
}

fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The sbatch script of one array job.
pub fn script(
    meta: &Meta,
    store: &Store,
    program: &Path,
    indices: &[usize],
    offset: usize,
    opts: &SubmitOptions,
) -> String {
    let d = store.dir();
    let slurm = store.slurm_dir();
    let mut s = String::from("#!/bin/bash\n");
    let mut opt = |k: &str, v: &str| {
        let _ = writeln!(s, "#SBATCH --{k}={v}");
    };
    opt("job-name", &job_name(meta));
    let mut array = array_spec(indices);
    if let Some(m) = opts.array_limit {
        let _ = write!(array, "%{m}");
    }
    opt("array", &array);
    opt("output", &format!("{}/%A_%a.out", slurm.display()));
    opt("error", &format!("{}/%A_%a.err", slurm.display()));
    opt("open-mode", "append");
    opt("ntasks", "1");
    opt("cpus-per-task", "1");
    if let Some(t) = opts.time.as_ref().or(meta.resources.time_limit.as_ref()) {
        opt("time", t);
        // To the batch shell (B:), which passes it on; only meaningful with a time limit.
        opt("signal", "B:USR1@120");
    }
    if let Some(m) = &meta.resources.memory {
        opt("mem", m);
    }
    if let Some(p) = &opts.partition {
        opt("partition", p);
    }
    if let Some(a) = &opts.account {
        opt("account", a);
    }
    if let Some(q) = &opts.qos {
        opt("qos", q);
    }
    s.push_str("#SBATCH --requeue\n");
    let _ = write!(
        s,
        r#"
# Campaign {name} ({fp}), written by `{prog} campaign run --executor slurm`.
# Array index k runs campaign task k + {offset}. The task saves a checkpoint and exits with
# 75 on USR1 (sent 120 s before the time limit, or by `scancel --batch --signal=USR1`) and
# on TERM (preemption, time limit, scancel). After USR1 this script requeues its array
# task and the next run resumes from the checkpoint; after TERM it does not (Slurm requeues
# a preempted job itself, and a cancelled one stays cancelled).
set -u
id=$(( SLURM_ARRAY_TASK_ID + {offset} ))
self="${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
echo "campaign task $id as $self (job $SLURM_JOB_ID), restart ${{SLURM_RESTART_COUNT:-0}}, on $(hostname)" >&2
why=""
trap 'why=${{why:-USR1}}; kill -USR1 "$child" 2>/dev/null' USR1
trap 'why=TERM; kill -TERM "$child" 2>/dev/null' TERM
{prog_q} campaign task {dir_q} "$id" &
child=$!
# A trapped signal interrupts `wait` (status > 128): wait again until the task has ended.
while :; do
  wait "$child"
  rc=$?
  kill -0 "$child" 2>/dev/null || break
done
if [ "$rc" -eq 75 ] && [ "$why" = USR1 ]; then
  echo "campaign task $id checkpointed: requeueing $self" >&2
  # Exit at once: the requeued task's begin time counts from the end of this run.
  scontrol requeue "$self" && exit 0
fi
exit "$rc"
"#,
        name = meta.name,
        fp = short(&meta.fingerprint),
        prog = program.display(),
        prog_q = sh_quote(&program.to_string_lossy()),
        dir_q = sh_quote(&d.to_string_lossy()),
    );
    s
}

fn run_tool(cmd: &mut Command, what: &str) -> Result<String, CampaignError> {
    let out = cmd.output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            CampaignError::Slurm(format!(
                "`{what}` not found: is this a Slurm login node (and is it on PATH)?"
            ))
        } else {
            CampaignError::Slurm(format!("running `{what}`: {e}"))
        }
    })?;
    if !out.status.success() {
        return Err(CampaignError::Slurm(format!(
            "`{what}` failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The jobs submitted so far.
pub fn jobs(store: &Store) -> Result<Vec<Job>, CampaignError> {
    let path = store.slurm_dir().join("jobs.jsonl");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CampaignError::io(&path, e)),
    };
    text.lines()
        .enumerate()
        .map(|(k, l)| {
            serde_json::from_str(l).map_err(|e| {
                CampaignError::store(&path, format!("line {}: not a job record: {e}", k + 1))
            })
        })
        .collect()
}

fn append_job(store: &Store, job: &Job) -> Result<(), CampaignError> {
    use std::io::Write;
    let path = store.slurm_dir().join("jobs.jsonl");
    let mut line = serde_json::to_vec(job)
        .map_err(|e| CampaignError::Other(format!("encoding the job record: {e}")))?;
    line.push(b'\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| CampaignError::io(&path, e))?;
    f.write_all(&line)
        .and_then(|_| f.sync_all())
        .map_err(|e| CampaignError::io(&path, e))
}

/// What Slurm says of every campaign task it still knows, by task id: `squeue` for queued
/// and running tasks, `scontrol show job` for finished ones (kept for MinJobAge after
/// they end). Works without Slurm accounting.
pub fn query(store: &Store, meta: &Meta) -> Result<BTreeMap<usize, SlurmTask>, CampaignError> {
    let jobs = jobs(store)?;
    let mut out = BTreeMap::new();
    if jobs.is_empty() {
        return Ok(out);
    }
    let offsets: BTreeMap<&str, usize> =
        jobs.iter().map(|j| (j.job_id.as_str(), j.offset)).collect();
    // Finished (and running) array tasks, one record a line.
    for job in &jobs {
        let text = match run_tool(
            Command::new("scontrol").args(["-o", "show", "job", &job.job_id]),
            "scontrol show job",
        ) {
            Ok(t) => t,
            // Purged after MinJobAge: Slurm has forgotten the job.
            Err(CampaignError::Slurm(m)) if m.contains("Invalid job id") => continue,
            Err(e) => return Err(e),
        };
        for line in text.lines() {
            let f = fields(line);
            let (Some(array), Some(index)) = (f.get("ArrayJobId"), f.get("ArrayTaskId")) else {
                continue;
            };
            let Some(&offset) = offsets.get(array.as_str()) else {
                continue;
            };
            // A pending array's record covers a range of indices ("3-5%2").
            for k in expand_indices(index) {
                out.insert(
                    k + offset,
                    SlurmTask {
                        job: format!("{array}_{k}"),
                        state: f.get("JobState").cloned().unwrap_or_default(),
                        reason: f.get("Reason").cloned().unwrap_or_default(),
                        exit_code: f.get("ExitCode").cloned(),
                    },
                );
            }
        }
    }
    // squeue has the freshest state of what is queued or running.
    let text = run_tool(
        Command::new("squeue").args(["-h", "-r", "-n", &job_name(meta), "-o", "%F|%K|%T|%r"]),
        "squeue",
    )?;
    for line in text.lines() {
        let parts: Vec<&str> = line.trim().split('|').collect();
        let [array, index, state, reason] = parts[..] else {
            continue;
        };
        let (Some(&offset), Ok(k)) = (offsets.get(array), index.parse::<usize>()) else {
            continue;
        };
        out.insert(
            k + offset,
            SlurmTask {
                job: format!("{array}_{k}"),
                state: state.to_string(),
                reason: reason.to_string(),
                exit_code: None,
            },
        );
    }
    Ok(out)
}

/// `key=value` fields of a one-line `scontrol -o` record.
fn fields(line: &str) -> BTreeMap<String, String> {
    line.split_whitespace()
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// `3`, `3-5`, `1,4-6%2` → the indices.
fn expand_indices(s: &str) -> Vec<usize> {
    let s = s.split('%').next().unwrap_or("");
    let mut out = Vec::new();
    for part in s.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    out.extend(a..=b.min(a + 100_000));
                }
            }
            None => out.extend(part.parse::<usize>().ok()),
        }
    }
    out
}

/// What [`submit`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct Submission {
    /// The jobs submitted (none with `dry_run`).
    pub jobs: Vec<Job>,
    /// The scripts written.
    pub scripts: Vec<PathBuf>,
    /// Tasks with a result, not submitted.
    pub done: usize,
    /// Tasks queued or running in an earlier submission, not submitted again.
    pub active: usize,
    /// Tasks submitted now.
    pub submitted: usize,
}

/// Submit every task that has no result and is not queued or running already.
pub fn submit(
    store: &Store,
    meta: &Meta,
    program: &Path,
    opts: &SubmitOptions,
) -> Result<Submission, CampaignError> {
    if !program.is_absolute() {
        return Err(CampaignError::Slurm(format!(
            "the program path {} must be absolute (the array tasks start elsewhere)",
            program.display()
        )));
    }
    let done: BTreeSet<usize> = store.done_ids()?.into_iter().collect();
    let known = if jobs(store)?.is_empty() {
        BTreeMap::new()
    } else {
        query(store, meta)?
    };
    let active: BTreeSet<usize> = known
        .iter()
        .filter(|(_, t)| t.active())
        .map(|(id, _)| *id)
        .collect();
    let pending: Vec<usize> = (0..meta.tasks)
        .filter(|id| !done.contains(id) && !active.contains(id))
        .collect();
    let mut sub = Submission {
        jobs: Vec::new(),
        scripts: Vec::new(),
        done: done.len(),
        active: active.len(),
        submitted: pending.len(),
    };
    if pending.is_empty() {
        return Ok(sub);
    }
    let stamp = crate::task::unix_now() as u64;
    let mut blocks: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for id in pending {
        blocks
            .entry(id / BLOCK * BLOCK)
            .or_default()
            .push(id - id / BLOCK * BLOCK);
    }
    for (n, (offset, indices)) in blocks.into_iter().enumerate() {
        let text = script(meta, store, program, &indices, offset, opts);
        let path = store.slurm_dir().join(format!("submit-{stamp}-{n}.sbatch"));
        crate::store::write_atomic(&path, text.as_bytes())?;
        sub.scripts.push(path.clone());
        if opts.dry_run {
            continue;
        }
        let out = run_tool(
            Command::new("sbatch")
                .arg("--parsable")
                .arg(&path)
                .current_dir(store.dir()),
            "sbatch",
        )?;
        // `--parsable` prints "jobid" or "jobid;cluster".
        let job_id = out.trim().split(';').next().unwrap_or("").to_string();
        if job_id.is_empty() || !job_id.chars().all(|c| c.is_ascii_digit()) {
            return Err(CampaignError::Slurm(format!(
                "sbatch printed {:?}, not a job id",
                out.trim()
            )));
        }
        let job = Job {
            job_id,
            script: path,
            offset,
            tasks: indices.iter().map(|k| k + offset).collect(),
            submitted_unix: crate::task::unix_now(),
        };
        append_job(store, &job)?;
        sub.jobs.push(job);
    }
    Ok(sub)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_specs_compress_runs() {
        assert_eq!(array_spec(&[0, 1, 2, 3, 7, 9, 10, 11, 12]), "0-3,7,9-12");
        assert_eq!(array_spec(&[5]), "5");
        assert_eq!(expand_indices("1,4-6%2"), vec![1, 4, 5, 6]);
    }

    #[test]
    fn scontrol_records_split_into_fields() {
        let f = fields("JobId=12 ArrayJobId=10 ArrayTaskId=2 JobState=FAILED Reason=NonZeroExitCode ExitCode=1:0");
        assert_eq!(f["ArrayTaskId"], "2");
        assert_eq!(f["ExitCode"], "1:0");
    }
}

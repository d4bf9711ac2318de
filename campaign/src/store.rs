//! The campaign directory and everything written to it.
//!
//! ```text
//! D/campaign.json        what was planned: name, protocol, fingerprint, task count, grid
//! D/campaign.toml        the campaign file as given
//! D/tasks.jsonl          the task table, one task a line (id, point, realization, seed,
//!                        settings, fully resolved params)
//! D/results/task-N.json  a finished task's result (written once, atomically)
//! D/errors/task-N.json   why the last attempt of task N failed
//! D/checkpoints/task-N.ckpt  a long realization's saved state
//! D/runs/task-N/         files a task writes besides its result (closed-loop logs)
//! D/slurm/               sbatch scripts, the jobs submitted, Slurm's output and error files
//! ```
//!
//! Every file is written to a temporary name in the same folder, synced and renamed into
//! place, so a crash leaves the old file or the new one, never half of one. Results and
//! checkpoints carry the campaign's fingerprint and the task's id and are checked on every
//! read: a file of another campaign or task is an error, never silently used or replaced.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::spec::{Protocol, Resources};
use crate::task::Task;
use crate::CampaignError;

/// Version of the files' layout.
pub const FORMAT: u32 = 1;

/// What `plan` wrote to `campaign.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    /// Layout version ([`FORMAT`]).
    pub format: u32,
    /// Campaign name.
    pub name: String,
    /// The protocol of every task.
    pub protocol: Protocol,
    /// SHA-256 of the task table: the campaign's identity.
    pub fingerprint: String,
    /// Number of tasks.
    pub tasks: usize,
    /// Realizations per point.
    pub realizations: usize,
    /// Base seed.
    pub seed: u64,
    /// The base parameters as named in the campaign file (resolved path).
    pub base_params: String,
    /// Grid axes in order.
    pub axes: Vec<(String, Vec<toml::Value>)>,
    /// Resource hints.
    pub resources: Resources,
    /// The campaign file it came from.
    pub source: PathBuf,
}

/// Who produced a result, where, and at what cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The program (`cellsim`, …).
    pub program: String,
    /// Its version.
    pub version: String,
    /// The git commit it was built from.
    pub commit: String,
    /// Host name.
    pub host: String,
    /// Wall time of this attempt, s.
    pub wall_s: f64,
    /// CPU time of this attempt (the thread that ran it), s.
    pub cpu_s: f64,
    /// Wall time spent in the protocol itself (the runner), s: `wall_s` minus this is the
    /// engine's overhead (reading the table, checkpoints, writing the result).
    pub protocol_s: f64,
    /// Start of this attempt, s since the Unix epoch.
    pub started_unix: f64,
    /// Progress (periods) of the checkpoint this attempt resumed from, if any.
    pub resumed_from: Option<u64>,
    /// Slurm job and array task, if it ran under Slurm.
    pub slurm_job: Option<String>,
}

/// A finished task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// Layout version.
    pub format: u32,
    /// Fingerprint of the campaign.
    pub campaign: String,
    /// The task, as planned.
    pub task: Task,
    /// The protocol.
    pub protocol: Protocol,
    /// The protocol's per-realization output.
    pub output: serde_json::Value,
    /// Who, where, how long.
    pub provenance: Provenance,
}

/// Why a task's last attempt failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskFailure {
    /// Layout version.
    pub format: u32,
    /// Fingerprint of the campaign.
    pub campaign: String,
    /// Task id.
    pub task: usize,
    /// The reason.
    pub error: String,
    /// Who, where, how long.
    pub provenance: Provenance,
}

/// The header of a checkpoint file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointHeader {
    /// Layout version.
    pub format: u32,
    /// Fingerprint of the campaign.
    pub campaign: String,
    /// Task id.
    pub task: usize,
    /// Program, version and commit that wrote it: a checkpoint is the memory image of one
    /// build's data structures and is resumed only by the same build.
    pub program: String,
    /// Version of the program.
    pub version: String,
    /// Commit of the program.
    pub commit: String,
    /// Protocol progress (periods done).
    pub progress: u64,
}

const CHECKPOINT_MAGIC: &[u8; 8] = b"SHKDCKPT";

/// A campaign directory.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

/// Write `bytes` to `path` atomically: a temporary file in the same folder, fsync, rename,
/// fsync of the folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CampaignError> {
    let parent = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent.join(format!(
        ".{name}.tmp-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        File::open(parent)?.sync_all()
    };
    write().map_err(|e| {
        let _ = fs::remove_file(&tmp);
        CampaignError::io(path, e)
    })
}

fn task_file(id: usize, ext: &str) -> String {
    format!("task-{id:06}.{ext}")
}

impl Store {
    /// The campaign directory `dir` (not checked).
    pub fn at(dir: &Path) -> Self {
        Store {
            dir: dir.to_path_buf(),
        }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `campaign.json`.
    pub fn meta_path(&self) -> PathBuf {
        self.dir.join("campaign.json")
    }

    /// `tasks.jsonl`.
    pub fn tasks_path(&self) -> PathBuf {
        self.dir.join("tasks.jsonl")
    }

    /// Where task `id`'s result goes.
    pub fn result_path(&self, id: usize) -> PathBuf {
        self.dir.join("results").join(task_file(id, "json"))
    }

    /// Where task `id`'s error record goes.
    pub fn error_path(&self, id: usize) -> PathBuf {
        self.dir.join("errors").join(task_file(id, "json"))
    }

    /// Where task `id`'s checkpoint goes.
    pub fn checkpoint_path(&self, id: usize) -> PathBuf {
        self.dir.join("checkpoints").join(task_file(id, "ckpt"))
    }

    /// The folder for files task `id` writes besides its result.
    pub fn run_dir(&self, id: usize) -> PathBuf {
        self.dir.join("runs").join(format!("task-{id:06}"))
    }

    /// The Slurm folder.
    pub fn slurm_dir(&self) -> PathBuf {
        self.dir.join("slurm")
    }

    /// Create the sub-folders.
    pub fn create_dirs(&self) -> Result<(), CampaignError> {
        for sub in ["results", "errors", "checkpoints", "runs", "slurm"] {
            let p = self.dir.join(sub);
            fs::create_dir_all(&p).map_err(|e| CampaignError::io(&p, e))?;
        }
        Ok(())
    }

    /// Read `campaign.json`.
    pub fn meta(&self) -> Result<Meta, CampaignError> {
        let path = self.meta_path();
        let text = fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                CampaignError::store(
                    &path,
                    format!(
                        "{} is not a campaign directory (no campaign.json): run `campaign plan FILE --dir {}` first",
                        self.dir.display(),
                        self.dir.display()
                    ),
                )
            } else {
                CampaignError::io(&path, e)
            }
        })?;
        let meta: Meta = serde_json::from_str(&text)
            .map_err(|e| CampaignError::store(&path, format!("not a campaign.json: {e}")))?;
        if meta.format != FORMAT {
            return Err(CampaignError::store(
                &path,
                format!(
                    "layout version {} (this program reads {FORMAT})",
                    meta.format
                ),
            ));
        }
        Ok(meta)
    }

    /// Read the whole task table, checking that row k is task k.
    pub fn tasks(&self) -> Result<Vec<Task>, CampaignError> {
        let path = self.tasks_path();
        let text = fs::read_to_string(&path).map_err(|e| CampaignError::io(&path, e))?;
        let mut out = Vec::new();
        for (k, line) in text.lines().enumerate() {
            let t: Task = serde_json::from_str(line).map_err(|e| {
                CampaignError::store(&path, format!("line {}: not a task: {e}", k + 1))
            })?;
            if t.id != k {
                return Err(CampaignError::store(
                    &path,
                    format!("line {} holds task {} (want {k})", k + 1, t.id),
                ));
            }
            out.push(t);
        }
        Ok(out)
    }

    /// Task `id` of the table (reads only up to its line).
    pub fn task(&self, meta: &Meta, id: usize) -> Result<Task, CampaignError> {
        if id >= meta.tasks {
            return Err(CampaignError::NoTask {
                dir: self.dir.clone(),
                id,
                last: meta.tasks.saturating_sub(1),
            });
        }
        let path = self.tasks_path();
        let text = fs::read_to_string(&path).map_err(|e| CampaignError::io(&path, e))?;
        let line = text.lines().nth(id).ok_or_else(|| {
            CampaignError::store(&path, format!("has no line for task {id}: truncated?"))
        })?;
        let t: Task = serde_json::from_str(line).map_err(|e| {
            CampaignError::store(&path, format!("line {}: not a task: {e}", id + 1))
        })?;
        if t.id != id {
            return Err(CampaignError::store(
                &path,
                format!("line {} holds task {} (want {id})", id + 1, t.id),
            ));
        }
        Ok(t)
    }

    /// Task `id`'s result, checked against the campaign; `Ok(None)` if there is none.
    pub fn result(&self, meta: &Meta, id: usize) -> Result<Option<TaskResult>, CampaignError> {
        let path = self.result_path(id);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(CampaignError::io(&path, e)),
        };
        let r: TaskResult = serde_json::from_str(&text).map_err(|e| {
            CampaignError::store(
                &path,
                format!("not a complete result ({e}); move it away to run task {id} again"),
            )
        })?;
        if r.campaign != meta.fingerprint {
            return Err(CampaignError::store(
                &path,
                format!(
                    "belongs to another campaign (fingerprint {}, this one {})",
                    short(&r.campaign),
                    short(&meta.fingerprint)
                ),
            ));
        }
        if r.task.id != id {
            return Err(CampaignError::store(
                &path,
                format!("holds the result of task {}, not {id}", r.task.id),
            ));
        }
        Ok(Some(r))
    }

    /// Write task `id`'s result (refuses to replace an existing one).
    pub fn write_result(&self, r: &TaskResult) -> Result<(), CampaignError> {
        let path = self.result_path(r.task.id);
        if path.exists() {
            return Err(CampaignError::store(
                &path,
                "a result exists already; results are never overwritten",
            ));
        }
        let text = serde_json::to_vec(r)
            .map_err(|e| CampaignError::store(&path, format!("encoding: {e}")))?;
        write_atomic(&path, &text)?;
        let _ = fs::remove_file(self.error_path(r.task.id));
        Ok(())
    }

    /// Record why task `id` failed (replaces the previous attempt's record).
    pub fn write_failure(&self, f: &TaskFailure) -> Result<(), CampaignError> {
        let path = self.error_path(f.task);
        let text = serde_json::to_vec(f)
            .map_err(|e| CampaignError::store(&path, format!("encoding: {e}")))?;
        write_atomic(&path, &text)
    }

    /// Task `id`'s last failure, if recorded.
    pub fn failure(&self, id: usize) -> Option<TaskFailure> {
        let text = fs::read_to_string(self.error_path(id)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Save a checkpoint of task `id`. An existing checkpoint file must be this task's.
    pub fn write_checkpoint(
        &self,
        header: &CheckpointHeader,
        payload: &[u8],
    ) -> Result<(), CampaignError> {
        let path = self.checkpoint_path(header.task);
        if path.exists() {
            // Never replace another task's or campaign's state (a copied directory, a
            // mistyped id): read the old header first.
            let old = read_checkpoint_header(&path)?;
            if old.campaign != header.campaign || old.task != header.task {
                return Err(CampaignError::store(
                    &path,
                    format!(
                        "holds task {} of campaign {}, not task {}: not replaced",
                        old.task,
                        short(&old.campaign),
                        header.task
                    ),
                ));
            }
        }
        let h = serde_json::to_vec(header)
            .map_err(|e| CampaignError::store(&path, format!("encoding: {e}")))?;
        let mut crc = crc32fast::Hasher::new();
        crc.update(&h);
        crc.update(payload);
        let mut bytes = Vec::with_capacity(8 + 4 + h.len() + 8 + payload.len() + 4);
        bytes.extend_from_slice(CHECKPOINT_MAGIC);
        bytes.extend_from_slice(&(h.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&h);
        bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        bytes.extend_from_slice(payload);
        bytes.extend_from_slice(&crc.finalize().to_le_bytes());
        write_atomic(&path, &bytes)
    }

    /// Task `id`'s checkpoint, checked (magic, lengths, CRC, campaign, task, build);
    /// `Ok(None)` if there is none.
    pub fn checkpoint(
        &self,
        meta: &Meta,
        id: usize,
        program: &str,
    ) -> Result<Option<(CheckpointHeader, Vec<u8>)>, CampaignError> {
        let path = self.checkpoint_path(id);
        let mut bytes = Vec::new();
        match File::open(&path) {
            Ok(mut f) => f
                .read_to_end(&mut bytes)
                .map_err(|e| CampaignError::io(&path, e))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(CampaignError::io(&path, e)),
        };
        let (header, payload) = parse_checkpoint(&bytes).map_err(|m| {
            CampaignError::store(
                &path,
                format!("{m}; delete it to restart task {id} from the beginning"),
            )
        })?;
        if header.campaign != meta.fingerprint || header.task != id {
            return Err(CampaignError::store(
                &path,
                format!(
                    "holds task {} of campaign {}, not task {id} of {}",
                    header.task,
                    short(&header.campaign),
                    short(&meta.fingerprint)
                ),
            ));
        }
        if header.program != program
            || header.version != crate::VERSION
            || header.commit != crate::COMMIT
        {
            return Err(CampaignError::store(
                &path,
                format!(
                    "written by {} {} (commit {}), this is {program} {} (commit {}): a checkpoint resumes only in the build that wrote it; delete it to restart task {id}",
                    header.program,
                    header.version,
                    short(&header.commit),
                    crate::VERSION,
                    short(crate::COMMIT)
                ),
            ));
        }
        Ok(Some((header, payload.to_vec())))
    }

    /// The progress (periods) in task `id`'s checkpoint header, if it has a readable one.
    pub fn checkpoint_progress(&self, id: usize) -> Option<u64> {
        read_checkpoint_header(&self.checkpoint_path(id))
            .ok()
            .map(|h| h.progress)
    }

    /// Remove task `id`'s checkpoint (after its result is written).
    pub fn remove_checkpoint(&self, id: usize) {
        let _ = fs::remove_file(self.checkpoint_path(id));
    }

    /// Ids of the tasks that have a result file.
    pub fn done_ids(&self) -> Result<Vec<usize>, CampaignError> {
        ids_in(&self.dir.join("results"), "json")
    }

    /// Ids of the tasks that have an error record.
    pub fn failed_ids(&self) -> Result<Vec<usize>, CampaignError> {
        ids_in(&self.dir.join("errors"), "json")
    }

    /// Ids of the tasks that have a checkpoint.
    pub fn checkpointed_ids(&self) -> Result<Vec<usize>, CampaignError> {
        ids_in(&self.dir.join("checkpoints"), "ckpt")
    }
}

fn ids_in(dir: &Path, ext: &str) -> Result<Vec<usize>, CampaignError> {
    let rd = match fs::read_dir(dir) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CampaignError::io(dir, e)),
    };
    let mut ids = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| CampaignError::io(dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if let Some(id) = name
            .strip_prefix("task-")
            .and_then(|s| s.strip_suffix(&format!(".{ext}")))
            .and_then(|s| s.parse::<usize>().ok())
        {
            ids.push(id);
        }
    }
    ids.sort_unstable();
    Ok(ids)
}

fn read_checkpoint_header(path: &Path) -> Result<CheckpointHeader, CampaignError> {
    let bytes = fs::read(path).map_err(|e| CampaignError::io(path, e))?;
    parse_checkpoint(&bytes)
        .map(|(h, _)| h)
        .map_err(|m| CampaignError::store(path, format!("{m}: not replaced; remove it by hand")))
}

fn parse_checkpoint(bytes: &[u8]) -> Result<(CheckpointHeader, &[u8]), String> {
    let take = |at: usize, n: usize| -> Result<&[u8], String> {
        bytes
            .get(at..at.checked_add(n).ok_or("length overflow")?)
            .ok_or_else(|| format!("truncated checkpoint ({} bytes)", bytes.len()))
    };
    if take(0, 8)? != CHECKPOINT_MAGIC {
        return Err("not a checkpoint file (bad magic)".into());
    }
    let hlen = u32::from_le_bytes(take(8, 4)?.try_into().map_err(|_| "header length")?) as usize;
    let h = take(12, hlen)?;
    let plen_at = 12 + hlen;
    let plen = u64::from_le_bytes(take(plen_at, 8)?.try_into().map_err(|_| "payload length")?);
    let plen = usize::try_from(plen).map_err(|_| "payload length too large")?;
    let payload = take(plen_at + 8, plen)?;
    let crc_at = plen_at + 8 + plen;
    let crc = u32::from_le_bytes(take(crc_at, 4)?.try_into().map_err(|_| "crc")?);
    if bytes.len() != crc_at + 4 {
        return Err(format!(
            "{} bytes after the end of the checkpoint",
            bytes.len() - crc_at - 4
        ));
    }
    let mut c = crc32fast::Hasher::new();
    c.update(h);
    c.update(payload);
    if c.finalize() != crc {
        return Err("checksum mismatch (corrupt checkpoint)".into());
    }
    let header: CheckpointHeader =
        serde_json::from_slice(h).map_err(|e| format!("bad checkpoint header: {e}"))?;
    if header.format != FORMAT {
        return Err(format!("checkpoint layout version {}", header.format));
    }
    Ok((header, payload))
}

/// The first 12 hex digits of a fingerprint or commit.
pub fn short(s: &str) -> &str {
    s.get(..12).unwrap_or(s)
}

/// The point of a task as `key=value` pairs, for messages and labels.
pub fn point_label(point: &BTreeMap<String, toml::Value>) -> String {
    point
        .iter()
        .map(|(k, v)| format!("{k}={}", value_label(v)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// A TOML value as a short label (strings without quotes).
pub fn value_label(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(task: usize) -> CheckpointHeader {
        CheckpointHeader {
            format: FORMAT,
            campaign: "abc".into(),
            task,
            program: "test".into(),
            version: crate::VERSION.into(),
            commit: crate::COMMIT.into(),
            progress: 7,
        }
    }

    #[test]
    fn checkpoints_round_trip_and_corruption_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let s = Store::at(d.path());
        s.create_dirs().unwrap();
        s.write_checkpoint(&header(3), b"state bytes").unwrap();
        let bytes = fs::read(s.checkpoint_path(3)).unwrap();
        let (h, p) = parse_checkpoint(&bytes).unwrap();
        assert_eq!((h.task, p), (3, &b"state bytes"[..]));
        for cut in [0, 5, 12, bytes.len() - 1] {
            assert!(parse_checkpoint(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut flipped = bytes.clone();
        let k = flipped.len() - 6;
        flipped[k] ^= 1;
        assert!(parse_checkpoint(&flipped).unwrap_err().contains("checksum"));
        // Task 4's checkpoint written under task 3's name is refused.
        fs::copy(s.checkpoint_path(3), s.checkpoint_path(4)).unwrap();
        let e = s.write_checkpoint(&header(4), b"x").unwrap_err();
        assert!(e.to_string().contains("holds task 3"), "{e}");
    }
}

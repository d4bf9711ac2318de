//! Campaigns: sweeps of simulation tasks that outgrow one machine.
//!
//! A campaign file ([`spec`]) names a protocol, base parameters and a grid of overrides;
//! [`plan`] expands it into a task table in a campaign directory; executors run the tasks
//! there — [`local`] on this machine's cores, [`slurm`] as job arrays on a cluster — each
//! task through [`task::execute`], which resumes from a checkpoint, stops cleanly on SIGTERM
//! or SIGUSR1 and writes its result atomically ([`store`]); [`status`] says what is done,
//! failed, queued or running, and [`collect`] turns the results into the paper's tables and
//! figures.
//!
//! The engine knows no physics: a program supplies a [`task::Runner`] that resolves
//! parameters and runs one task (`cellsim` does, for the MD, GL and plant protocols, and runs
//! closed-loop tasks through `shakerd`). [`cli`] is the command line both share.
//!
//! - [`spec`]: the campaign file, protocols and their settings, grid values and ranges
//! - [`plan`]: grid → task table, fingerprint, idempotent planning
//! - [`store`]: the campaign directory, atomic writes, results, error records, checkpoints
//! - [`task`]: the runner trait and the execution of one task
//! - [`local`]: the rayon executor
//! - [`slurm`]: sbatch scripts, submission, squeue / scontrol
//! - [`status`]: done / failed / pending / running
//! - [`collect`]: per-point statistics, fits and figures
//! - [`cli`]: `campaign plan|run|task|status|collect`
#![warn(missing_docs)]

pub mod cli;
pub mod collect;
pub mod local;
pub mod plan;
pub mod slurm;
pub mod spec;
pub mod status;
pub mod store;
pub mod task;

use std::path::{Path, PathBuf};

pub use spec::{Campaign, Protocol};
pub use store::Store;
pub use task::{Runner, Task, TaskContext, TaskError};

/// The version and commit of the engine (and so of the program linking it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git commit the engine was built from.
pub const COMMIT: &str = env!("CAMPAIGN_GIT_COMMIT");

/// What went wrong, and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CampaignError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The campaign file is invalid.
    #[error("{path}: {message}")]
    Spec {
        /// The campaign file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file of the campaign directory is invalid (truncated, another campaign's, …).
    #[error("{path}: {message}")]
    Store {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A grid key overrides nothing, or a value does not fit the parameters.
    #[error("{path}: {message}")]
    Params {
        /// The campaign file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A task index out of range.
    #[error("{dir}: no task {id} (the campaign has tasks 0 to {last})")]
    NoTask {
        /// The campaign directory.
        dir: PathBuf,
        /// The index asked for.
        id: usize,
        /// The last index.
        last: usize,
    },
    /// The cluster's tools failed or are missing.
    #[error("slurm: {0}")]
    Slurm(String),
    /// Anything else, said in words.
    #[error("{0}")]
    Other(String),
}

impl CampaignError {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        CampaignError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A bad file of the campaign directory.
    pub fn store(path: &Path, message: impl Into<String>) -> Self {
        CampaignError::Store {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

//! What can go wrong reading a log.

use std::path::Path;

/// What can go wrong reading a log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LogError {
    /// A file or directory could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic.
    #[error("{path}: not an MCAP file ({reason})")]
    NotMcap {
        /// The file.
        path: String,
        /// What the first bytes were.
        reason: String,
    },
    /// A complete record that does not parse, or one whose declared length is past the limits.
    #[error("{path}: malformed {record} at byte {offset}: {reason}")]
    Malformed {
        /// The file.
        path: String,
        /// Byte offset of the record's opcode.
        offset: u64,
        /// Which record (opcode name, chunk number).
        record: String,
        /// What is wrong.
        reason: String,
    },
    /// Nothing to read.
    #[error("{path}: {reason}")]
    NoFiles {
        /// The path given.
        path: String,
        /// Why no file was found.
        reason: String,
    },
    /// The consumer of the messages failed (e.g. a closed stdout).
    #[error("writing the output: {0}")]
    Output(String),
}

/// A [`LogError::Io`] for `path`.
pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> LogError + '_ {
    move |source| LogError::Io {
        path: path.display().to_string(),
        source,
    }
}

//! Reading the daemon's MCAP logs: one streaming, cut-tolerant reader, and `recover` on it.
//!
//! A file cut by a killed writer (no footer, a record whose declared length runs past the end)
//! is read up to its last complete record, and the [`End::Cut`] says where and what was lost;
//! a record that is complete but does not parse (or a chunk that does not decompress or fails
//! its CRC, or a length past the limits) is a [`LogError::Malformed`] naming the file, the
//! byte offset and the record. Memory is bounded by the largest record plus one chunk
//! decompressed, never by the size of the file.
//!
//! - [`reader`](mod@reader): [`LogReader`], record by record (chunks whole).
//! - [`recover`](mod@recover): rewrite the readable part of a cut file into a valid file.
//! - `chunk`, `check`: a chunk's decompression and records; the lengths inside a record
//!   checked before it is parsed.

mod check;
mod chunk;
mod error;
pub mod reader;
pub mod recover;

#[cfg(test)]
mod testlog;

pub use chunk::MAX_CHUNK_BYTES;
pub(crate) use error::io_err;
pub use error::LogError;
pub use reader::{Chunk, Cut, End, Item, LogReader, MAX_RECORD_BYTES};
pub use recover::{recover, RecoverReport};

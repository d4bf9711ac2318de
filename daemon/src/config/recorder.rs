//! `[recorder]`: MCAP chunking, compression, flushing and rotation.

use serde::{Deserialize, Serialize};

/// `[recorder]`: the MCAP files.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Target uncompressed chunk size, in bytes. Default 1 MiB.
    pub chunk_size_bytes: u64,
    /// zstd level (1..=19). Default 3.
    pub zstd_level: u32,
    /// Close the open chunk and flush the file at least this often (wall clock), in s, so a
    /// killed process loses at most this much. Default 1 s.
    pub flush_interval_s: f64,
    /// Start a new file when the current one reaches this size, in bytes. Default 1 GiB.
    pub rotate_size_bytes: u64,
    /// Start a new file after this much device time, in s; `0` = never. Default 3600 s.
    pub rotate_duration_s: f64,
    /// Capacity of the ring from the control thread to the recorder, in records. Default
    /// 65536.
    pub ring_capacity: usize,
    /// Frames per recorded raw-sample message: batches from the source are regrouped to
    /// this size. Default 1000.
    pub frames_per_message: usize,
    /// A write failure of the recorder (disk full, I/O error) stops the run safely: the
    /// drive ramps down as for an operator stop. `false`: the run goes on unrecorded.
    /// Default true.
    pub stop_on_failure: bool,
    /// `fsync` the file at every flush (`flush_interval_s`), so a power cut, not only a
    /// killed process, loses at most that much. Default true.
    pub fsync: bool,
    /// What a run writes per hour, in MB (10⁶ bytes): `shakerd serve` refuses to start a
    /// run with less free space than its longest length needs at this rate (plus
    /// `disk_reserve_mb`). Default 340, what the default plant's 2 × 10.24 kHz writes.
    pub data_rate_mb_per_hour: f64,
    /// Free space kept in reserve, in MB: a run is refused below it at start, and a
    /// running one warns (`disk_low`) when the free space falls under it. Default 256.
    pub disk_reserve_mb: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            chunk_size_bytes: 1 << 20,
            zstd_level: 3,
            flush_interval_s: 1.0,
            rotate_size_bytes: 1 << 30,
            rotate_duration_s: 3600.0,
            ring_capacity: 65536,
            frames_per_message: 1000,
            stop_on_failure: true,
            fsync: true,
            data_rate_mb_per_hour: 340.0,
            disk_reserve_mb: 256.0,
        }
    }
}

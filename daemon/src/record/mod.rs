//! Recording a run: what goes on which topic, with which encoding and schema ([`records`]),
//! and the MCAP recorder thread that writes it durably ([`recorder`]).

pub mod recorder;
pub mod records;

/// Bytes free for an unprivileged writer on the file system of `dir` (statvfs); `None` if
/// it cannot be asked.
pub fn disk_free_bytes(dir: &std::path::Path) -> Option<u64> {
    let st = rustix::fs::statvfs(dir).ok()?;
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

//! `[realtime]`: real-time scheduling of the control thread.

use serde::{Deserialize, Serialize};

/// `[realtime]`: the control thread under `SCHED_FIFO`, the process's memory locked
/// ([`crate::runtime::realtime`]). What the host refuses is one warning (and a
/// `realtime_refused` event in the log), then the run goes on without it. Off by default:
/// a run in virtual time gains nothing from it; the rig template turns it on.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Ask for real-time scheduling at the start of the control thread. It needs
    /// `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` of at least `priority` (systemd:
    /// `LimitRTPRIO=`). Default false.
    pub enabled: bool,
    /// `SCHED_FIFO` priority of the control thread, 1..=99 (higher preempts lower). Default
    /// 40: above every normal task, below the kernel's threaded interrupt handlers (50 on a
    /// PREEMPT_RT kernel), so the serial and USB interrupts that bring the samples are
    /// never held off by the thread that waits for them.
    pub priority: u32,
    /// With `enabled`, lock the process's memory, present and future (`mlockall`), so that
    /// no page fault stalls the control path. It needs `CAP_IPC_LOCK` or an unlimited
    /// `RLIMIT_MEMLOCK` (systemd: `LimitMEMLOCK=infinity`): under a finite limit it is
    /// refused, since the allocations past the limit would then fail. Default true.
    pub lock_memory: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            enabled: false,
            priority: 40,
            lock_memory: true,
        }
    }
}

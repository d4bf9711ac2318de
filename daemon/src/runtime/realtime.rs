//! `[realtime]` applied: the control thread under `SCHED_FIFO` (the `thread-priority`
//! crate) and the process's memory locked (`mlockall`, through rustix), as far as the host
//! allows. What it refuses is said once, with what was asked, what failed and how to grant
//! it; the run goes on under the normal scheduler.

use rustix::mm::{mlockall, MlockAllFlags};
use rustix::process::{getrlimit, Resource};
use rustix::thread::{capabilities, CapabilitySet};
use serde::Serialize;
use thread_priority::unix::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
    ThreadSchedulePolicy,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

use crate::config::RealtimeConfig;

/// What the control thread got of `[realtime]` (in the run's summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RealtimeReport {
    /// `realtime.enabled`: whether it was asked for.
    pub requested: bool,
    /// The control thread ran under `SCHED_FIFO` at `priority`.
    pub fifo: bool,
    /// Its `SCHED_FIFO` priority, when `fifo`.
    pub priority: Option<u32>,
    /// The process's memory was locked, present and future.
    pub memory_locked: bool,
    /// What was asked and refused, and how to grant it (the warning logged), if anything.
    pub refused: Option<String>,
}

impl RealtimeReport {
    /// Everything asked for is in force.
    pub fn in_force(&self) -> bool {
        self.requested && self.refused.is_none()
    }
}

/// Apply `cfg` to the calling thread (and, for the memory, the process). Never fails: a
/// refusal is in [`RealtimeReport::refused`].
pub fn apply(cfg: &RealtimeConfig) -> RealtimeReport {
    let mut report = RealtimeReport {
        requested: cfg.enabled,
        ..RealtimeReport::default()
    };
    if !cfg.enabled {
        return report;
    }
    let mut refused = Vec::new();
    match set_fifo(cfg.priority) {
        Ok(()) => {
            report.fifo = true;
            report.priority = Some(cfg.priority);
        }
        Err(why) => refused.push(format!(
            "SCHED_FIFO priority {} for the control thread refused ({why}); it runs under the \
             normal scheduler. Grant it with an RLIMIT_RTPRIO of at least {} (systemd: \
             LimitRTPRIO={}; a shell: ulimit -r {}, or rtprio in limits.conf) or \
             CAP_SYS_NICE (systemd: AmbientCapabilities=CAP_SYS_NICE; or setcap \
             cap_sys_nice+ep on the binary)",
            cfg.priority, cfg.priority, cfg.priority, cfg.priority
        )),
    }
    if cfg.lock_memory {
        match lock_memory() {
            Ok(()) => report.memory_locked = true,
            Err(why) => refused.push(format!(
                "locking the memory (mlockall current and future) refused ({why}); it stays \
                 pageable. Grant it with LimitMEMLOCK=infinity (systemd; a shell: ulimit -l \
                 unlimited) or CAP_IPC_LOCK (systemd: AmbientCapabilities=CAP_IPC_LOCK)"
            )),
        }
    }
    if !refused.is_empty() {
        report.refused = Some(format!("[realtime] {}", refused.join("; ")));
    }
    report
}

/// `SCHED_FIFO` at `priority` for the calling thread.
fn set_fifo(priority: u32) -> Result<(), String> {
    let value = u8::try_from(priority)
        .ok()
        .and_then(|p| ThreadPriorityValue::try_from(p).ok())
        .ok_or_else(|| format!("priority {priority} out of 1..=99"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(code) => os_error(code),
        other => other.to_string(),
    })
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`, only where no limit can make a later allocation
/// fail: with `CAP_IPC_LOCK` or an unlimited `RLIMIT_MEMLOCK`.
fn lock_memory() -> Result<(), String> {
    let can_lock_any = capabilities(None)
        .map(|c| c.effective.contains(CapabilitySet::IPC_LOCK))
        .unwrap_or(false);
    if !can_lock_any {
        if let Some(limit) = getrlimit(Resource::Memlock).current {
            return Err(format!(
                "RLIMIT_MEMLOCK is {limit} bytes and the process has no CAP_IPC_LOCK: every \
                 allocation past the limit would fail once future memory is locked"
            ));
        }
    }
    mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE).map_err(|e| os_error(e.raw_os_error()))
}

/// An errno with its name where it is one the limits give, and its text.
fn os_error(code: i32) -> String {
    let text = std::io::Error::from_raw_os_error(code);
    match code {
        1 => format!("EPERM: {text}"),
        12 => format!("ENOMEM: {text}"),
        11 => format!("EAGAIN: {text}"),
        _ => text.to_string(),
    }
}

#[cfg(test)]
mod tests {
    //! `apply` changes the process (its memory lock, its limits): each case runs in a child
    //! process, this test binary run again on [`child`] alone.

    use super::*;
    use rustix::process::{setrlimit, Rlimit};
    use rustix::thread::set_capabilities;
    use thread_priority::unix::thread_schedule_policy;

    /// Which case the child runs.
    const CASE_ENV: &str = "SHAKERD_TEST_REALTIME_CASE";

    fn cfg() -> RealtimeConfig {
        RealtimeConfig {
            enabled: true,
            priority: 40,
            lock_memory: true,
        }
    }

    /// Run [`child`] in a child process for `case`; its output on failure.
    fn in_child(case: &str) {
        let exe = std::env::current_exe().expect("test binary");
        let out = std::process::Command::new(exe)
            .args([
                "--ignored",
                "--exact",
                "runtime::realtime::tests::child",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env(CASE_ENV, case)
            .output()
            .expect("running the child");
        let text = format!(
            "{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(out.status.success(), "child {case} failed:\n{text}");
        assert!(
            text.contains("1 passed"),
            "child {case} ran no test:\n{text}"
        );
    }

    fn vm_locked_kb() -> u64 {
        let status = std::fs::read_to_string("/proc/self/status").expect("status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmLck:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .expect("VmLck")
    }

    /// A host that allows nothing: the thread without CAP_SYS_NICE and CAP_IPC_LOCK (capset
    /// on itself), the process with RLIMIT_RTPRIO 0 and a 64 KiB RLIMIT_MEMLOCK. The
    /// refusals are real ones from the kernel, and the report says how to grant them.
    #[test]
    fn a_host_that_refuses_gets_one_message_saying_what_failed_and_how_to_grant_it() {
        in_child("refused");
    }

    /// The host as it is: what `apply` reports in force is in force (the policy and
    /// priority read back, memory locked), what it reports refused is not.
    #[test]
    fn what_is_reported_in_force_is_in_force() {
        in_child("as-is");
    }

    #[test]
    fn nothing_is_asked_when_disabled() {
        let r = apply(&RealtimeConfig::default());
        assert_eq!(r, RealtimeReport::default());
        assert!(!r.in_force());
    }

    #[test]
    #[ignore = "run in a child process by the tests above"]
    fn child() {
        match std::env::var(CASE_ENV).expect(CASE_ENV).as_str() {
            "refused" => refused_case(),
            "as-is" => as_is_case(),
            other => panic!("unknown case {other}"),
        }
    }

    fn refused_case() {
        let limit = |n| Rlimit {
            current: Some(n),
            maximum: Some(n),
        };
        setrlimit(Resource::Rtprio, limit(0)).expect("RLIMIT_RTPRIO");
        setrlimit(Resource::Memlock, limit(64 * 1024)).expect("RLIMIT_MEMLOCK");
        let report = std::thread::spawn(|| {
            let mut caps = capabilities(None).expect("capget");
            let dropped = CapabilitySet::SYS_NICE | CapabilitySet::IPC_LOCK;
            caps.effective.remove(dropped);
            caps.permitted.remove(dropped);
            caps.inheritable.remove(dropped);
            set_capabilities(None, caps).expect("capset");
            let report = apply(&cfg());
            let policy = thread_schedule_policy().expect("policy");
            assert!(
                !matches!(policy, ThreadSchedulePolicy::Realtime(_)),
                "{policy:?}"
            );
            report
        })
        .join()
        .expect("thread");
        assert!(report.requested && !report.fifo && !report.memory_locked);
        assert_eq!(report.priority, None);
        assert!(!report.in_force());
        let msg = report.refused.expect("a refusal");
        eprintln!("{msg}");
        for part in [
            "SCHED_FIFO priority 40",
            "EPERM",
            "LimitRTPRIO=40",
            "CAP_SYS_NICE",
            "RLIMIT_MEMLOCK is 65536 bytes",
            "LimitMEMLOCK=infinity",
            "CAP_IPC_LOCK",
        ] {
            assert!(msg.contains(part), "{part:?} not in {msg}");
        }
        assert_eq!(vm_locked_kb(), 0);
    }

    fn as_is_case() {
        let report = std::thread::spawn(|| {
            let report = apply(&cfg());
            let policy = thread_schedule_policy().expect("policy");
            let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
            assert_eq!(policy == fifo, report.fifo, "{policy:?} vs {report:?}");
            if report.fifo {
                let p = thread_priority::unix::get_thread_priority(thread_native_id())
                    .expect("priority");
                assert_eq!(p, ThreadPriority::Crossplatform(40u8.try_into().unwrap()));
            }
            report
        })
        .join()
        .expect("thread");
        eprintln!("{report:?}");
        assert_eq!(report.memory_locked, vm_locked_kb() > 0, "{report:?}");
        assert_eq!(
            report.in_force(),
            report.fifo && report.memory_locked,
            "{report:?}"
        );
        assert_eq!(report.refused.is_some(), !report.in_force());
    }
}

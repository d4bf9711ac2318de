//! The watchdog on the control thread: if the thread stops making progress (its heartbeat
//! does not move for the timeout, wall clock), the watchdog makes the drive safe through its
//! own handle and tells the control thread never to drive again.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::control::Shared;

/// A running watchdog thread.
pub struct Watchdog {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<Option<Result<(), String>>>>,
}

impl Watchdog {
    /// Watch `shared.heartbeat`; after `timeout` without progress call `make_safe` once,
    /// set `shared.watchdog_tripped` and log why.
    pub fn spawn(
        shared: Arc<Shared>,
        timeout: Duration,
        mut make_safe: impl FnMut() -> Result<(), String> + Send + 'static,
    ) -> std::io::Result<Watchdog> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = stop.clone();
        let handle = std::thread::Builder::new().name("watchdog".into()).spawn(move || {
            let mut last = shared.heartbeat.load(Ordering::Relaxed);
            let mut since = Instant::now();
            let poll = (timeout / 10).max(Duration::from_millis(1));
            while !thread_stop.load(Ordering::Acquire) {
                std::thread::sleep(poll);
                if shared.control_done.load(Ordering::Acquire) {
                    return None;
                }
                let now = shared.heartbeat.load(Ordering::Relaxed);
                if now != last {
                    last = now;
                    since = Instant::now();
                } else if since.elapsed() >= timeout {
                    shared.watchdog_tripped.store(true, Ordering::Release);
                    let res = make_safe();
                    match &res {
                        Ok(()) => tracing::error!(
                            stalled_s = since.elapsed().as_secs_f64(),
                            "watchdog: the control thread stalled; drive made safe"
                        ),
                        Err(e) => tracing::error!(
                            "watchdog: the control thread stalled; making the drive safe FAILED: {e}"
                        ),
                    }
                    return Some(res);
                }
            }
            None
        })?;
        Ok(Watchdog {
            stop,
            handle: Some(handle),
        })
    }

    /// Stop watching; returns, if the watchdog had tripped, what its make-safe returned.
    pub fn stop(mut self) -> Option<Result<(), String>> {
        self.stop.store(true, Ordering::Release);
        self.handle.take().and_then(|h| h.join().ok().flatten())
    }

    /// The control thread died without saying it was done: let the watchdog trip (its
    /// heartbeat stands still) and return what its make-safe returned.
    pub fn trip_after_death(mut self) -> Option<Result<(), String>> {
        self.handle.take().and_then(|h| h.join().ok().flatten())
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
    }
}

// The test stalls a control thread against the simulated plant's drive.
#[cfg(all(test, feature = "sim"))]
mod tests {
    use super::*;
    use drivers::DriveOutput;
    use std::sync::atomic::AtomicU64;

    /// The control thread stalls (no heartbeat): the watchdog makes the plant's drive safe.
    #[test]
    fn stalled_control_thread_makes_the_drive_safe() {
        let cfg = crate::config::Config::embedded().unwrap();
        let plant = sim_plant::plant::Plant::from_config(cfg.plant.as_ref().unwrap(), 1).unwrap();
        let shared_plant = plant.into_shared();
        let mut drive = shared_plant.drive();
        drive.set_amplitude(2.0).unwrap();
        let shared = Arc::new(Shared::default());
        let calls = Arc::new(AtomicU64::new(0));
        let c = calls.clone();
        let mut wd_drive = shared_plant.drive();
        // 5 ms beats against a 1 s timeout: a loaded machine does not trip it early.
        let wd = Watchdog::spawn(shared.clone(), Duration::from_secs(1), move || {
            c.fetch_add(1, Ordering::Relaxed);
            wd_drive.make_safe().map_err(|e| e.to_string())
        })
        .unwrap();
        // A live control thread keeps it quiet...
        for _ in 0..20 {
            shared.heartbeat.fetch_add(1, Ordering::Relaxed);
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(!shared.watchdog_tripped.load(Ordering::Acquire));
        // ...a stalled one trips it.
        while !shared.watchdog_tripped.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(wd.stop(), Some(Ok(())));
        assert_eq!(calls.load(Ordering::Relaxed), 1);
        // The generator takes a new amplitude at its next zero crossing: run the plant past it.
        let mut p = shared_plant.lock();
        let t = p.time_s() + 0.05;
        p.advance_to(t).unwrap();
        assert_eq!(p.drive_amplitude_v(), 0.0);
    }
}

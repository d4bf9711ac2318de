//! The drive output on a thread of its own, fed through a latest-value mailbox, so that a
//! slow instrument (a SCPI round trip over RS-232 takes tens of ms) never holds up the
//! control thread.
//!
//! [`DriveThread::spawn`] moves the device onto a `drive` thread and returns a
//! [`DriveMailbox`], the control thread's [`DriveOutput`]:
//!
//! - [`DriveMailbox::set_amplitude`] posts the amplitude and returns at once. An amplitude not
//!   yet taken by the drive thread is replaced by the newer one (the device only ever needs
//!   the latest); [`DriveStats::merged`] counts those. A failure of the device is reported by
//!   the next call (one control update later), as the error of the command that failed.
//! - [`DriveMailbox::make_safe`] supersedes any pending amplitude and *waits* (at most its
//!   deadline) for the drive thread to confirm the safe state, so that the caller knows whether
//!   the output really is off.
//!
//! The lock of the mailbox is only ever held for a few field updates, never across device
//! I/O. [`DriveHandle::make_safe_latched`] is the watchdog's way in: it makes the drive safe
//! and refuses every later amplitude.
//!
//! With a [`Reopen`], [`DriveMailbox::reconnect`] has the drive thread reopen a failed device
//! with backoff (`[devices.reconnect]`), reporting every attempt
//! ([`DriveMailbox::poll_reconnect`]).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drivers::{DriveOutput, ErrorKind};

use crate::config::ReconnectConfig;
use crate::control::LatencyHistogram;

/// How the drive thread reopens a failed device.
pub struct Reopen<D> {
    /// Backoff and limits.
    pub cfg: ReconnectConfig,
    /// The device, for the log.
    pub device: String,
    /// Open and set the device up afresh (for the SCPI generator: `*RST`, output off).
    pub open: Box<dyn FnMut() -> Result<D, String> + Send>,
}

impl<D> std::fmt::Debug for Reopen<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reopen")
            .field("cfg", &self.cfg)
            .field("device", &self.device)
            .finish()
    }
}

/// What became of a reconnection: of the generator, asked for with
/// [`DriveMailbox::reconnect`]; of the sample source, on the source thread.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum ReconnectReport {
    /// Attempt `attempt` failed with `error`; the next follows after `next_wait_s` s
    /// (`None`: it was the last).
    AttemptFailed {
        /// 1-based.
        attempt: u32,
        /// Why.
        error: String,
        /// Wait before the next attempt, in s.
        next_wait_s: Option<f64>,
    },
    /// The device is open and set up again.
    Reconnected {
        /// The attempt that succeeded.
        attempt: u32,
        /// When the device was open again (for a sample source: streaming from index 0).
        started: Instant,
    },
    /// No more attempts.
    GaveUp {
        /// Why, for the log.
        message: String,
    },
}

/// Errors of the mailbox drive.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum DriveThreadError {
    /// The device failed a command (its error, as text, with its kind).
    #[error("{message}")]
    Device {
        /// The device error's kind.
        kind: ErrorKind,
        /// The device error, with the device and the command.
        message: String,
    },
    /// The drive thread did not confirm the safe state in time (it is stuck in a device
    /// call).
    #[error("the drive thread did not confirm the safe state within {0:?}")]
    SafeTimeout(Duration),
    /// The drive was made safe by the watchdog; it takes no amplitude any more.
    #[error("the drive is latched safe (watchdog)")]
    Latched,
    /// The drive thread has ended.
    #[error("the drive thread has ended")]
    Stopped,
}

impl drivers::Error for DriveThreadError {
    fn kind(&self) -> ErrorKind {
        match self {
            DriveThreadError::Device { kind, .. } => *kind,
            DriveThreadError::SafeTimeout(_) => ErrorKind::Timeout,
            DriveThreadError::Latched => ErrorKind::Rejected,
            DriveThreadError::Stopped => ErrorKind::Disconnected,
        }
    }
}

/// A device whose own rate limit may hold an amplitude back (the SCPI generator's
/// `min_update_interval`): the drive thread sends it when the limit allows.
pub trait RateLimited: DriveOutput {
    /// Whether an amplitude is held back.
    fn held(&self) -> bool {
        false
    }
    /// Send a held-back amplitude if the limit allows it now.
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

impl<P: std::io::Read + std::io::Write> RateLimited for drivers::scpi::FunctionGenerator<P> {
    fn held(&self) -> bool {
        self.has_pending()
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        self.flush_pending()
    }
}

/// What the drive thread did, for the run's summary.
#[derive(Debug, Clone, Default)]
pub struct DriveStats {
    /// Amplitudes sent to the device.
    pub sent: u64,
    /// Amplitudes replaced in the mailbox by a newer one before the device took them.
    pub merged: u64,
    /// From the post of an amplitude (the oldest one not yet sent) to the device's
    /// acknowledgement of the command that sent it (after any hold of the device's rate
    /// limit), in s.
    pub latency: LatencyHistogram,
}

#[derive(Debug, Default)]
struct Mail {
    /// The latest amplitude not yet taken, in V peak, and when the oldest unsent one was
    /// posted.
    target: Option<(f64, Instant)>,
    /// Safe-state requests made, and done (with the error of the last one done, if any).
    safe_wanted: u64,
    safe_done: u64,
    safe_error: Option<DriveThreadError>,
    /// Set by the watchdog: no more amplitudes.
    latched: bool,
    /// The first device failure not yet reported to the control thread.
    error: Option<DriveThreadError>,
    /// When the device last failed: a reconnection's give-up clock starts there, as the
    /// DAQ's does, not after the make-safe wait that follows.
    failed_at: Option<Instant>,
    merged: u64,
    /// The control thread asked for the device to be reopened.
    reconnect_wanted: bool,
    /// What became of it, oldest first.
    reports: VecDeque<ReconnectReport>,
    /// The drive thread is to end (after any pending safe request).
    stop: bool,
    /// The drive thread has ended.
    ended: bool,
}

#[derive(Debug, Default)]
struct Shared {
    mail: Mutex<Mail>,
    /// Wakes the drive thread.
    work: Condvar,
    /// Wakes those waiting for a safe request to be done.
    done: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Mail> {
        self.mail.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Request the safe state and wait for it, at most `timeout`.
    fn make_safe(&self, timeout: Duration, latch: bool) -> Result<(), DriveThreadError> {
        let mut m = self.lock();
        if m.ended {
            return Err(DriveThreadError::Stopped);
        }
        m.target = None;
        m.latched |= latch;
        m.safe_wanted += 1;
        let ticket = m.safe_wanted;
        self.work.notify_one();
        let deadline = Instant::now() + timeout;
        while m.safe_done < ticket {
            let now = Instant::now();
            if now >= deadline || m.ended {
                return Err(if m.ended {
                    DriveThreadError::Stopped
                } else {
                    DriveThreadError::SafeTimeout(timeout)
                });
            }
            m = self
                .done
                .wait_timeout(m, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        match m.safe_error.clone() {
            None => Ok(()),
            Some(e) => Err(e),
        }
    }
}

/// The control thread's end of the drive: posts amplitudes, waits only for the safe state.
#[derive(Debug)]
pub struct DriveMailbox {
    shared: Arc<Shared>,
    safe_timeout: Duration,
}

/// A handle for other threads (the watchdog) to make the drive safe.
#[derive(Debug, Clone)]
pub struct DriveHandle {
    shared: Arc<Shared>,
    safe_timeout: Duration,
}

impl DriveHandle {
    /// Make the drive safe and refuse every later amplitude; waits at most the safe
    /// deadline for the confirmation.
    pub fn make_safe_latched(&self) -> Result<(), DriveThreadError> {
        self.shared.make_safe(self.safe_timeout, true)
    }
}

impl DriveOutput for DriveMailbox {
    type Error = DriveThreadError;

    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), DriveThreadError> {
        let mut m = self.shared.lock();
        if let Some(e) = m.error.take() {
            return Err(e);
        }
        if m.latched {
            return Err(DriveThreadError::Latched);
        }
        if m.ended {
            return Err(DriveThreadError::Stopped);
        }
        let since = match m.target {
            Some((_, t)) => {
                m.merged += 1;
                t
            }
            None => Instant::now(),
        };
        m.target = Some((volts_peak, since));
        self.shared.work.notify_one();
        Ok(())
    }

    fn make_safe(&mut self) -> Result<(), DriveThreadError> {
        self.shared.make_safe(self.safe_timeout, false)
    }
}

impl DriveMailbox {
    /// Ask the drive thread to reopen its device (after a failure); the outcome comes
    /// through [`DriveMailbox::poll_reconnect`]. Pending amplitudes and the failure not yet
    /// reported are dropped.
    pub fn reconnect(&mut self) {
        let mut m = self.shared.lock();
        m.target = None;
        m.error = None;
        if m.ended {
            // Nobody left to reopen it: say so at once rather than wait for attempts.
            m.reports.push_back(ReconnectReport::GaveUp {
                message: "the drive thread has ended: the generator cannot be reopened".into(),
            });
            return;
        }
        m.reconnect_wanted = true;
        self.shared.work.notify_one();
    }

    /// The next report of a reconnection, if any.
    pub fn poll_reconnect(&mut self) -> Option<ReconnectReport> {
        self.shared.lock().reports.pop_front()
    }
}

/// The drive thread: owns the device until [`DriveThread::stop`].
#[derive(Debug)]
pub struct DriveThread<D> {
    shared: Arc<Shared>,
    handle: JoinHandle<(D, DriveStats)>,
}

/// What the drive thread does next.
enum Job {
    Safe(u64),
    /// Reopen the device; the loss was at this instant.
    Reconnect(Instant),
    Amplitude(f64, Instant),
    Flush,
}

/// Wait `d` on the drive thread, serving safe requests meanwhile with `device` (the failed
/// one: they fail fast, or time out on its deadline); `false` if the thread is to stop.
fn nap_serving_safe<D: DriveOutput>(
    sh: &Shared,
    device: &mut D,
    d: Duration,
    failed: &dyn Fn(&D::Error) -> DriveThreadError,
) -> bool {
    let until = Instant::now() + d;
    let mut m = sh.lock();
    loop {
        if m.stop {
            return false;
        }
        if m.safe_wanted > m.safe_done {
            let ticket = m.safe_wanted;
            drop(m);
            let res = device.make_safe().map_err(|e| failed(&e));
            m = sh.lock();
            m.safe_done = ticket;
            m.safe_error = res.err();
            sh.done.notify_all();
            continue;
        }
        let now = Instant::now();
        if now >= until {
            return true;
        }
        m = sh
            .work
            .wait_timeout(m, until - now)
            .unwrap_or_else(|e| e.into_inner())
            .0;
    }
}

/// Marks the mailbox ended when the drive thread ends, by a panic too: a caller then hears
/// [`DriveThreadError::Stopped`] at once instead of waiting out its timeout on a thread that
/// is gone (the device, dropped in the unwinding, turns its output off if it can).
struct Ended(Arc<Shared>);

impl Drop for Ended {
    fn drop(&mut self) {
        self.0.lock().ended = true;
        self.0.done.notify_all();
    }
}

impl<D> DriveThread<D>
where
    D: RateLimited + Send + 'static,
{
    /// Move `device` onto a `drive` thread. `safe_timeout` bounds the wait of
    /// [`DriveMailbox::make_safe`]; `reopen`, if given, is how [`DriveMailbox::reconnect`]
    /// reopens it.
    pub fn spawn(
        mut device: D,
        safe_timeout: Duration,
        mut reopen: Option<Reopen<D>>,
    ) -> std::io::Result<(DriveThread<D>, DriveMailbox, DriveHandle)> {
        let shared = Arc::new(Shared::default());
        let sh = shared.clone();
        let handle = std::thread::Builder::new()
            .name("drive".into())
            .spawn(move || {
                let _ended = Ended(sh.clone());
                let mut stats = DriveStats::default();
                let failed = |e: &D::Error| DriveThreadError::Device {
                    kind: drivers::Error::kind(e),
                    message: e.to_string(),
                };
                // The post time of an amplitude the device holds back.
                let mut held_since: Option<Instant> = None;
                loop {
                    // Poll a held amplitude often; otherwise just wait for work.
                    let nap = if held_since.is_some() {
                        Duration::from_millis(2)
                    } else {
                        Duration::from_millis(50)
                    };
                    let job = {
                        let mut m = sh.lock();
                        loop {
                            if m.safe_wanted > m.safe_done {
                                break Job::Safe(m.safe_wanted);
                            }
                            if m.reconnect_wanted && !m.stop {
                                break Job::Reconnect(
                                    m.failed_at.take().unwrap_or_else(Instant::now),
                                );
                            }
                            if let Some((v, t)) = m.target.take() {
                                break Job::Amplitude(v, t);
                            }
                            if m.stop {
                                m.ended = true;
                                stats.merged = m.merged;
                                sh.done.notify_all();
                                drop(m);
                                return (device, stats);
                            }
                            let (g, to) = sh
                                .work
                                .wait_timeout(m, nap)
                                .unwrap_or_else(|e| e.into_inner());
                            m = g;
                            if to.timed_out()
                                && held_since.is_some()
                                && !m.stop
                                && m.safe_wanted == m.safe_done
                                && m.target.is_none()
                            {
                                break Job::Flush;
                            }
                        }
                    };
                    match job {
                        Job::Safe(ticket) => {
                            held_since = None;
                            let res = device.make_safe().map_err(|e| failed(&e));
                            let mut m = sh.lock();
                            if res.is_err() {
                                m.failed_at.get_or_insert_with(Instant::now);
                            }
                            m.safe_done = ticket;
                            m.safe_error = res.err();
                            sh.done.notify_all();
                        }
                        Job::Reconnect(lost_at) => {
                            held_since = None;
                            let Some(r) = reopen.as_mut() else {
                                let mut m = sh.lock();
                                m.reconnect_wanted = false;
                                m.reports.push_back(ReconnectReport::GaveUp {
                                    message: "the drive cannot be reopened".into(),
                                });
                                continue;
                            };
                            let t0 = lost_at;
                            let mut attempt = 0u32;
                            loop {
                                attempt += 1;
                                let wait = Duration::from_secs_f64(r.cfg.backoff_s(attempt));
                                if !nap_serving_safe(&sh, &mut device, wait, &failed) {
                                    break;
                                }
                                let report = match (r.open)() {
                                    Ok(d) => {
                                        device = d;
                                        Some(ReconnectReport::Reconnected {
                                            attempt,
                                            started: Instant::now(),
                                        })
                                    }
                                    Err(error) => {
                                        let next =
                                            r.cfg.after_failure(&r.device, attempt, t0.elapsed());
                                        let mut m = sh.lock();
                                        m.reports.push_back(ReconnectReport::AttemptFailed {
                                            attempt,
                                            error,
                                            next_wait_s: next.as_ref().ok().copied(),
                                        });
                                        next.err()
                                            .map(|message| ReconnectReport::GaveUp { message })
                                    }
                                };
                                if let Some(report) = report {
                                    let mut m = sh.lock();
                                    m.reconnect_wanted = false;
                                    m.error = None;
                                    m.target = None;
                                    m.reports.push_back(report);
                                    break;
                                }
                            }
                        }
                        Job::Amplitude(v, posted) => {
                            // A held amplitude is replaced by this one: the wait counts from
                            // the older post.
                            let since = held_since.take().map_or(posted, |h| h.min(posted));
                            match device.set_amplitude(v) {
                                Ok(()) if device.held() => held_since = Some(since),
                                Ok(()) => {
                                    stats.sent += 1;
                                    stats.latency.push(since.elapsed().as_secs_f64());
                                }
                                Err(e) => {
                                    let mut m = sh.lock();
                                    m.error.get_or_insert(failed(&e));
                                    m.failed_at.get_or_insert_with(Instant::now);
                                }
                            }
                        }
                        Job::Flush => match device.flush() {
                            Ok(()) if device.held() => {}
                            Ok(()) => {
                                if let Some(since) = held_since.take() {
                                    stats.sent += 1;
                                    stats.latency.push(since.elapsed().as_secs_f64());
                                }
                            }
                            Err(e) => {
                                held_since = None;
                                let mut m = sh.lock();
                                m.error.get_or_insert(failed(&e));
                                m.failed_at.get_or_insert_with(Instant::now);
                            }
                        },
                    }
                }
            })?;
        Ok((
            DriveThread {
                shared: shared.clone(),
                handle,
            },
            DriveMailbox {
                shared: shared.clone(),
                safe_timeout,
            },
            DriveHandle {
                shared,
                safe_timeout,
            },
        ))
    }

    /// End the drive thread (after a safe request still pending) and return the device
    /// and what the thread did; `None` if the thread panicked.
    pub fn stop(self) -> Option<(D, DriveStats)> {
        {
            let mut m = self.shared.lock();
            m.stop = true;
            // An amplitude posted after the run's last safe state is not sent.
            m.target = None;
            self.shared.work.notify_one();
        }
        self.handle.join().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A device that takes `delay` per command and records what it was told.
    struct Slow {
        delay: Duration,
        log: Arc<Mutex<Vec<f64>>>,
        fail_at: Option<f64>,
        safe_calls: Arc<AtomicU64>,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("slow device: {0} V refused")]
    struct SlowError(f64);

    impl drivers::Error for SlowError {
        fn kind(&self) -> ErrorKind {
            ErrorKind::Rejected
        }
    }

    impl RateLimited for Slow {}

    impl DriveOutput for Slow {
        type Error = SlowError;
        fn set_amplitude(&mut self, v: f64) -> Result<(), SlowError> {
            std::thread::sleep(self.delay);
            if self.fail_at == Some(v) {
                return Err(SlowError(v));
            }
            self.log.lock().unwrap().push(v);
            Ok(())
        }
        fn make_safe(&mut self) -> Result<(), SlowError> {
            std::thread::sleep(self.delay);
            self.safe_calls.fetch_add(1, Ordering::Relaxed);
            self.log.lock().unwrap().push(0.0);
            Ok(())
        }
    }

    fn slow(delay_ms: u64, fail_at: Option<f64>) -> (Slow, Arc<Mutex<Vec<f64>>>, Arc<AtomicU64>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let safe = Arc::new(AtomicU64::new(0));
        (
            Slow {
                delay: Duration::from_millis(delay_ms),
                log: log.clone(),
                fail_at,
                safe_calls: safe.clone(),
            },
            log,
            safe,
        )
    }

    #[test]
    fn the_device_gets_the_latest_amplitude_and_make_safe_is_confirmed() {
        let (dev, log, safe) = slow(20, None);
        let (thread, mut mailbox, _) =
            DriveThread::spawn(dev, Duration::from_secs(5), None).unwrap();
        // Posted faster than the device takes them: some merge, the last one arrives.
        for k in 1..=20 {
            mailbox.set_amplitude(f64::from(k) * 0.1).unwrap();
        }
        mailbox.make_safe().unwrap();
        assert_eq!(safe.load(Ordering::Relaxed), 1);
        let (_, stats) = thread.stop().unwrap();
        let seen = log.lock().unwrap().clone();
        assert_eq!(seen.last(), Some(&0.0), "{seen:?}");
        // Every amplitude the device got was posted, in order; all others were merged.
        let sent: Vec<f64> = seen[..seen.len() - 1].to_vec();
        assert!(sent.windows(2).all(|w| w[0] < w[1]), "{sent:?}");
        assert_eq!(stats.sent as usize, sent.len());
        assert!(stats.merged > 0, "{stats:?}");
        assert!(stats.sent + stats.merged <= 20);
        assert_eq!(stats.latency.count(), stats.sent);
    }

    /// A device that panics on its first amplitude (a driver bug).
    struct Panicking;

    impl RateLimited for Panicking {}

    impl DriveOutput for Panicking {
        type Error = SlowError;
        fn set_amplitude(&mut self, _: f64) -> Result<(), SlowError> {
            panic!("driver bug");
        }
        fn make_safe(&mut self) -> Result<(), SlowError> {
            Ok(())
        }
    }

    /// A drive thread that died is said to have ended: make-safe fails at once with
    /// `Stopped` (the drive state is unknown), never waits out its timeout.
    #[test]
    fn a_panicked_drive_thread_is_ended_not_waited_for() {
        let (thread, mut mailbox, _) =
            DriveThread::spawn(Panicking, Duration::from_secs(3600), None).unwrap();
        mailbox.set_amplitude(1.0).unwrap();
        // The thread takes the amplitude and panics: from then on every call says so. A
        // generous deadline: the panic's report (a backtrace, with RUST_BACKTRACE) may take
        // seconds on a loaded machine.
        let deadline = Instant::now() + Duration::from_secs(120);
        while !matches!(mailbox.set_amplitude(1.0), Err(DriveThreadError::Stopped)) {
            assert!(
                Instant::now() < deadline,
                "the panicked thread is not marked ended"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        // At once, not after the hour-long safe timeout.
        assert!(matches!(
            mailbox.make_safe(),
            Err(DriveThreadError::Stopped)
        ));
        // Reconnecting it gives up at once: nobody is left to make the attempts.
        mailbox.reconnect();
        assert!(matches!(
            mailbox.poll_reconnect(),
            Some(ReconnectReport::GaveUp { .. })
        ));
        assert!(thread.stop().is_none(), "the thread panicked");
    }

    #[test]
    fn a_device_failure_is_reported_by_the_next_call_with_its_command() {
        let (dev, _, _) = slow(0, Some(0.5));
        let (thread, mut mailbox, _) =
            DriveThread::spawn(dev, Duration::from_secs(5), None).unwrap();
        mailbox.set_amplitude(0.5).unwrap();
        // The failure surfaces on a later call (after the drive thread took the command;
        // the same refused amplitude is posted again, so a merge cannot hide it).
        let deadline = Instant::now() + Duration::from_secs(60);
        let err = loop {
            std::thread::sleep(Duration::from_millis(2));
            if let Err(e) = mailbox.set_amplitude(0.5) {
                break e;
            }
            assert!(Instant::now() < deadline, "the failure was never reported");
        };
        assert_eq!(drivers::Error::kind(&err), ErrorKind::Rejected);
        assert!(err.to_string().contains("0.5 V refused"), "{err}");
        mailbox.make_safe().unwrap();
        thread.stop().unwrap();
    }

    #[test]
    fn the_watchdog_latch_refuses_later_amplitudes() {
        let (dev, log, _) = slow(0, None);
        let (thread, mut mailbox, handle) =
            DriveThread::spawn(dev, Duration::from_secs(5), None).unwrap();
        mailbox.set_amplitude(1.0).unwrap();
        handle.make_safe_latched().unwrap();
        assert!(matches!(
            mailbox.set_amplitude(2.0),
            Err(DriveThreadError::Latched)
        ));
        thread.stop().unwrap();
        assert_eq!(log.lock().unwrap().last(), Some(&0.0));
        assert!(!log.lock().unwrap().contains(&2.0));
    }

    /// A device with a rate limit: every amplitude is held until one `flush` later.
    struct Limited {
        pending: Option<f64>,
        sent: Arc<Mutex<Vec<f64>>>,
    }

    impl DriveOutput for Limited {
        type Error = SlowError;
        fn set_amplitude(&mut self, v: f64) -> Result<(), SlowError> {
            self.pending = Some(v);
            Ok(())
        }
    }

    impl RateLimited for Limited {
        fn held(&self) -> bool {
            self.pending.is_some()
        }
        fn flush(&mut self) -> Result<(), SlowError> {
            if let Some(v) = self.pending.take() {
                self.sent.lock().unwrap().push(v);
            }
            Ok(())
        }
    }

    #[test]
    fn an_amplitude_held_by_the_device_rate_limit_is_sent_without_another_post() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let dev = Limited {
            pending: None,
            sent: sent.clone(),
        };
        let (thread, mut mailbox, _) =
            DriveThread::spawn(dev, Duration::from_secs(5), None).unwrap();
        mailbox.set_amplitude(0.7).unwrap();
        for _ in 0..1000 {
            if !sent.lock().unwrap().is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let (_, stats) = thread.stop().unwrap();
        assert_eq!(*sent.lock().unwrap(), [0.7]);
        assert_eq!(stats.sent, 1);
        assert_eq!(stats.latency.count(), 1);
    }

    #[test]
    fn make_safe_on_a_stuck_device_times_out() {
        let (dev, _, _) = slow(400, None);
        let (thread, mut mailbox, _) =
            DriveThread::spawn(dev, Duration::from_millis(100), None).unwrap();
        mailbox.set_amplitude(1.0).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        // The drive thread is inside the 400 ms command.
        assert!(matches!(
            mailbox.make_safe(),
            Err(DriveThreadError::SafeTimeout(_))
        ));
        thread.stop().unwrap();
    }
}

//! The trigger box's serial I/O on its own thread, so that arming (a command and its reply,
//! up to the box's reply timeout) and polling for fired pulses never block the control path.
//!
//! The control thread holds a [`TriggerMailbox`], itself a [`TriggerOutput`]: `arm` and
//! `disarm` queue the request and return at once; `poll_fired` hands over the pulses the
//! thread has read since the last call, and the first device failure not yet reported (so a
//! refused `ARM` comes back as the next poll's error, naming the request).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use drivers::{ErrorKind, FiredTrigger, TriggerOutput, TriggerPattern};

/// How often the thread asks the box for fired pulses while nothing else is to be done.
const POLL_EVERY: Duration = Duration::from_millis(20);

/// Errors of the mailbox trigger.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum TriggerThreadError {
    /// The box failed a request (its error, as text, with its kind).
    #[error("{request}: {message}")]
    Device {
        /// What was asked: `arm`, `disarm` or `poll`.
        request: &'static str,
        /// The device error's kind.
        kind: ErrorKind,
        /// The device error.
        message: String,
    },
    /// The trigger thread has ended.
    #[error("the trigger thread has ended")]
    Stopped,
}

impl drivers::Error for TriggerThreadError {
    fn kind(&self) -> ErrorKind {
        match self {
            TriggerThreadError::Device { kind, .. } => *kind,
            TriggerThreadError::Stopped => ErrorKind::Disconnected,
        }
    }
}

enum Request {
    Arm(TriggerPattern),
    Disarm,
}

#[derive(Default)]
struct Mail {
    requests: VecDeque<Request>,
    fired: Vec<FiredTrigger>,
    error: Option<TriggerThreadError>,
    stop: bool,
    ended: bool,
}

#[derive(Default)]
struct Shared {
    mail: Mutex<Mail>,
    work: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Mail> {
        self.mail.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The control thread's end of the trigger box: never waits on the device.
pub struct TriggerMailbox {
    shared: Arc<Shared>,
}

impl TriggerMailbox {
    fn post(&mut self, r: Request) -> Result<(), TriggerThreadError> {
        let mut m = self.shared.lock();
        if m.ended {
            return Err(TriggerThreadError::Stopped);
        }
        m.requests.push_back(r);
        self.shared.work.notify_one();
        Ok(())
    }
}

impl TriggerOutput for TriggerMailbox {
    type Error = TriggerThreadError;

    fn arm(&mut self, pattern: &TriggerPattern) -> Result<(), TriggerThreadError> {
        self.post(Request::Arm(*pattern))
    }

    fn disarm(&mut self) -> Result<(), TriggerThreadError> {
        self.post(Request::Disarm)
    }

    fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), TriggerThreadError> {
        let mut m = self.shared.lock();
        out.append(&mut m.fired);
        match m.error.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// Marks the mailbox ended when the trigger thread ends, by a panic too: requests then fail
/// at once with [`TriggerThreadError::Stopped`] instead of queueing for a thread that is
/// gone.
struct Ended(Arc<Shared>);

impl Drop for Ended {
    fn drop(&mut self) {
        let mut m = self.0.lock();
        m.ended = true;
        if !m.stop {
            // Not asked to end: the next poll reports it (once), as a device error would be.
            m.error.get_or_insert(TriggerThreadError::Stopped);
        }
    }
}

/// The trigger thread: owns the box until [`TriggerThread::stop`].
pub struct TriggerThread<T> {
    shared: Arc<Shared>,
    handle: JoinHandle<T>,
}

impl<T> TriggerThread<T>
where
    T: TriggerOutput + Send + 'static,
{
    /// Move `device` onto a `trigger` thread.
    pub fn spawn(mut device: T) -> std::io::Result<(TriggerThread<T>, TriggerMailbox)> {
        let shared = Arc::new(Shared::default());
        let sh = shared.clone();
        let handle = std::thread::Builder::new()
            .name("trigger".into())
            .spawn(move || {
                let _ended = Ended(sh.clone());
                let mut fired = Vec::new();
                loop {
                    let request = {
                        let mut m = sh.lock();
                        if m.requests.is_empty() && !m.stop {
                            m = sh
                                .work
                                .wait_timeout(m, POLL_EVERY)
                                .unwrap_or_else(|e| e.into_inner())
                                .0;
                        }
                        // Requests still queued at a stop are done first (a last disarm).
                        match m.requests.pop_front() {
                            Some(r) => Some(r),
                            None if m.stop => {
                                m.ended = true;
                                return device;
                            }
                            None => None,
                        }
                    };
                    let failed = |request: &'static str, e: &T::Error| TriggerThreadError::Device {
                        request,
                        kind: drivers::Error::kind(e),
                        message: e.to_string(),
                    };
                    let res = match &request {
                        Some(Request::Arm(p)) => device.arm(p).map_err(|e| failed("arm", &e)),
                        Some(Request::Disarm) => device.disarm().map_err(|e| failed("disarm", &e)),
                        None => Ok(()),
                    };
                    let polled = device
                        .poll_fired(&mut fired)
                        .map_err(|e| failed("poll", &e));
                    let mut m = sh.lock();
                    m.fired.append(&mut fired);
                    if let Err(e) = res.and(polled) {
                        m.error.get_or_insert(e);
                    }
                }
            })?;
        Ok((
            TriggerThread {
                shared: shared.clone(),
                handle,
            },
            TriggerMailbox { shared },
        ))
    }

    /// End the thread after the requests still queued; returns the device (`None` if the
    /// thread panicked).
    pub fn stop(self) -> Option<T> {
        {
            let mut m = self.shared.lock();
            m.stop = true;
            self.shared.work.notify_one();
        }
        self.handle.join().ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::Instant;

    /// A box that answers slowly and fires one pulse per arm.
    struct SlowBox {
        delay: Duration,
        /// Set when an `arm` has been answered.
        answered: Arc<AtomicBool>,
        armed: Option<TriggerPattern>,
        fired: bool,
        refuse: Arc<AtomicBool>,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("refused")]
    struct Refused;

    impl drivers::Error for Refused {
        fn kind(&self) -> ErrorKind {
            ErrorKind::Rejected
        }
    }

    impl TriggerOutput for SlowBox {
        type Error = Refused;
        fn arm(&mut self, p: &TriggerPattern) -> Result<(), Refused> {
            std::thread::sleep(self.delay);
            self.answered.store(true, Ordering::Release);
            if self.refuse.load(Ordering::Relaxed) {
                return Err(Refused);
            }
            self.armed = Some(*p);
            self.fired = false;
            Ok(())
        }
        fn disarm(&mut self) -> Result<(), Refused> {
            std::thread::sleep(self.delay);
            self.armed = None;
            Ok(())
        }
        fn poll_fired(&mut self, out: &mut Vec<FiredTrigger>) -> Result<(), Refused> {
            if let (Some(p), false) = (self.armed, self.fired) {
                self.fired = true;
                out.push(FiredTrigger {
                    pulse: 0,
                    device_time_s: p.start_s,
                });
            }
            Ok(())
        }
    }

    /// A box whose driver panics when armed.
    struct PanickingBox;

    impl TriggerOutput for PanickingBox {
        type Error = Refused;
        fn arm(&mut self, _: &TriggerPattern) -> Result<(), Refused> {
            panic!("driver bug");
        }
        fn disarm(&mut self) -> Result<(), Refused> {
            Ok(())
        }
        fn poll_fired(&mut self, _: &mut Vec<FiredTrigger>) -> Result<(), Refused> {
            Ok(())
        }
    }

    /// A trigger thread that died is said to have ended: requests fail with `Stopped`
    /// (the control thread logs a trigger error) instead of queueing for nobody.
    #[test]
    fn a_panicked_trigger_thread_is_ended() {
        let (thread, mut mailbox) = TriggerThread::spawn(PanickingBox).unwrap();
        mailbox.arm(&pattern(1.0)).unwrap();
        // Generous: the panic's report may take seconds on a loaded machine.
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut fired = Vec::new();
        while !matches!(
            mailbox.poll_fired(&mut fired),
            Err(TriggerThreadError::Stopped)
        ) {
            assert!(
                Instant::now() < deadline,
                "the poll never reports the dead thread"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        while !matches!(mailbox.disarm(), Err(TriggerThreadError::Stopped)) {
            assert!(
                Instant::now() < deadline,
                "the panicked thread is not marked ended"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(thread.stop().is_none(), "the thread panicked");
    }

    fn pattern(start_s: f64) -> TriggerPattern {
        TriggerPattern {
            start_s,
            pair_spacing_s: 0.004,
            period_s: 0.2,
            pairs: 1,
        }
    }

    /// Arming a box that takes 300 ms to answer returns at once; the pulse arrives through
    /// a later poll; a refusal is the next poll's error, naming the request.
    #[test]
    fn a_slow_box_never_blocks_the_caller() {
        let refuse = Arc::new(AtomicBool::new(false));
        let answered = Arc::new(AtomicBool::new(false));
        let dev = SlowBox {
            delay: Duration::from_millis(300),
            answered: answered.clone(),
            armed: None,
            fired: false,
            refuse: refuse.clone(),
        };
        let (thread, mut mailbox) = TriggerThread::spawn(dev).unwrap();
        mailbox.arm(&pattern(1.5)).unwrap();
        // Returned before the box answered (it takes 300 ms).
        assert!(!answered.load(Ordering::Acquire));
        let mut out = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        while out.is_empty() {
            assert!(Instant::now() < deadline, "no pulse reported");
            mailbox.poll_fired(&mut out).unwrap();
            std::thread::park_timeout(Duration::from_millis(10));
        }
        assert_eq!(out[0].device_time_s, 1.5);
        refuse.store(true, Ordering::Relaxed);
        mailbox.arm(&pattern(2.0)).unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        let err = loop {
            assert!(Instant::now() < deadline, "the refusal never came back");
            match mailbox.poll_fired(&mut out) {
                Err(e) => break e,
                Ok(()) => std::thread::park_timeout(Duration::from_millis(10)),
            }
        };
        assert!(err.to_string().starts_with("arm: refused"), "{err}");
        assert_eq!(drivers::Error::kind(&err), ErrorKind::Rejected);
        // An arm and a disarm queued just before the stop are still done, in order.
        refuse.store(false, Ordering::Relaxed);
        mailbox.arm(&pattern(2.5)).unwrap();
        mailbox.disarm().unwrap();
        let dev = thread.stop().unwrap();
        assert!(dev.armed.is_none());
        assert!(matches!(
            mailbox.arm(&pattern(3.0)),
            Err(TriggerThreadError::Stopped)
        ));
    }
}

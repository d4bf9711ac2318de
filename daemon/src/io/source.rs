//! The source thread of a paced run: reads the sample source (the DAQ, or the paced plant)
//! batch by batch into an SPSC ring for the control thread, and around a loss reopens it
//! with backoff (`[devices.reconnect]`), reporting every attempt in order with the batches.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use drivers::{SampleBatch, SampleSource};
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::io::drive::Reopen;

/// Batches (and messages) in flight between the source and the control thread.
const RING_LEN: usize = 64;

/// What the source thread hands the control thread, in order: batches of the stream and,
/// around a loss, what became of the source.
pub enum Incoming {
    /// A batch of the current stream.
    Batch {
        /// The samples (device indices of the current stream).
        batch: SampleBatch,
        /// When it reached the host.
        received: Instant,
    },
    /// The source failed or ended.
    Lost {
        /// `sensor_lost` or `stream_ended`.
        kind: &'static str,
        /// What happened.
        message: String,
    },
    /// A reopening attempt failed.
    AttemptFailed {
        /// Its number, from 1.
        attempt: u32,
        /// Why it failed.
        error: String,
        /// When the next follows, in s (`None`: no more attempts).
        next_wait_s: Option<f64>,
    },
    /// The source is open again and streaming from its index 0.
    Reconnected {
        /// The attempt that succeeded.
        attempt: u32,
        /// When it started streaming.
        started: Instant,
    },
    /// No more attempts.
    GaveUp {
        /// Why.
        message: String,
    },
}

/// How the source thread reopens a lost sample source (`[devices.reconnect]`): as the drive
/// thread reopens the generator ([`Reopen`]: `open` sets the source up and starts it from
/// its index 0), and what becomes of the lost one.
pub struct Reopener<S> {
    /// How to reopen it.
    pub reopen: Reopen<S>,
    /// Take a lost source's counters before it is dropped (which closes its port).
    pub retire: Box<dyn FnMut(S) + Send>,
}

/// The flags between the control thread and the source thread.
#[derive(Debug, Default)]
pub struct Links {
    /// Control → source: the run is ending; stop reading.
    pub stop: AtomicBool,
    /// Frames of batches dropped because the ring was full.
    pub overflow: AtomicU64,
    /// Control → source: give up the current source (the control thread declared it lost).
    pub abandon: AtomicBool,
    /// Control → source: the drive is safe, reopen the source.
    pub safe: AtomicBool,
}

/// The control thread's end of a running source thread.
pub struct SourceThread<S> {
    /// Batches and messages, in order.
    pub incoming: HeapCons<Incoming>,
    /// Emptied batches handed back for reuse.
    pub free: HeapProd<SampleBatch>,
    /// The flags both threads share.
    pub links: Arc<Links>,
    handle: std::io::Result<JoinHandle<Option<S>>>,
}

impl<S: SampleSource + Send + 'static> SourceThread<S> {
    /// Start reading `samples` on the `source` thread; it wakes `control` (the calling
    /// thread) whenever something arrives. With a `reopener`, a lost source is reopened
    /// once the control thread sets [`Links::safe`].
    pub fn spawn(samples: S, reopener: Option<Reopener<S>>) -> SourceThread<S> {
        let (out, incoming) = HeapRb::<Incoming>::new(RING_LEN).split();
        let (free, free_cons) = HeapRb::<SampleBatch>::new(RING_LEN).split();
        let links = Arc::new(Links::default());
        let control = std::thread::current();
        let l = links.clone();
        let handle = std::thread::Builder::new()
            .name("source".into())
            .spawn(move || source_loop(samples, reopener, &l, out, free_cons, &control));
        SourceThread {
            incoming,
            free,
            links,
            handle,
        }
    }

    /// Stop the thread and take back the source it held (`None` if it was lost, or the
    /// thread failed to start or panicked).
    pub fn stop(self) -> Option<S> {
        self.links.stop.store(true, Ordering::Release);
        self.handle.ok().and_then(|h| h.join().ok()).flatten()
    }
}

/// The source thread's work: read, hand over, and around a loss reopen.
fn source_loop<S: SampleSource>(
    samples: S,
    mut reopener: Option<Reopener<S>>,
    links: &Links,
    mut out: HeapProd<Incoming>,
    mut free: HeapCons<SampleBatch>,
    control: &Thread,
) -> Option<S> {
    let mut current = Some(samples);
    let mut lost_at = Instant::now();
    while !links.stop.load(Ordering::Acquire) {
        let Some(src) = current.as_mut() else {
            let Some(r) = reopener.as_mut() else { break };
            current = reopen(
                r,
                lost_at,
                &links.stop,
                &links.safe,
                &links.abandon,
                &mut out,
                control,
            );
            if current.is_none() {
                break;
            }
            continue;
        };
        let mut batch = free.try_pop().unwrap_or_default();
        let res = src.read_batch(&mut batch);
        if links.abandon.swap(false, Ordering::AcqRel) {
            // Declared lost by the control thread meanwhile: whatever came back
            // belongs to the outage.
            lost_at = Instant::now();
            if let (Some(old), Some(r)) = (current.take(), reopener.as_mut()) {
                (r.retire)(old);
            }
            continue;
        }
        let lost = match res {
            Ok(true) => {
                let frames = batch.frames() as u64;
                let inc = Incoming::Batch {
                    batch,
                    received: Instant::now(),
                };
                if out.try_push(inc).is_err() {
                    links.overflow.fetch_add(frames, Ordering::Relaxed);
                }
                control.unpark();
                continue;
            }
            Ok(false) => Incoming::Lost {
                kind: "stream_ended",
                message: "the sample stream ended".into(),
            },
            Err(e) => Incoming::Lost {
                kind: "sensor_lost",
                message: format!("sample source failed ({}): {e}", drivers::Error::kind(&e)),
            },
        };
        lost_at = Instant::now();
        push_message(&mut out, lost, &links.stop);
        control.unpark();
        match reopener.as_mut() {
            Some(r) => {
                if let Some(old) = current.take() {
                    (r.retire)(old);
                }
            }
            None => break,
        }
    }
    current
}

/// Push a message (not a batch) to the control thread: waits for room rather than drop it,
/// unless the run is stopping.
fn push_message(prod: &mut HeapProd<Incoming>, mut msg: Incoming, stop: &AtomicBool) {
    loop {
        match prod.try_push(msg) {
            Ok(()) => return,
            Err(m) if !stop.load(Ordering::Acquire) => {
                msg = m;
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(_) => return,
        }
    }
}

/// Sleep until `until`, in slices, returning `false` at once if `stop` is set.
fn sleep_until(until: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::Acquire) {
            return false;
        }
        let now = Instant::now();
        if now >= until {
            return true;
        }
        std::thread::sleep((until - now).min(Duration::from_millis(10)));
    }
}

/// The source thread's side of an outage: wait until the control thread has made the drive
/// safe (`safe`), then reopen the source with backoff, reporting every attempt. `lost_at` is
/// when the loss was seen. Returns the reopened source, or `None` (gave up, or stopping).
fn reopen<S>(
    r: &mut Reopener<S>,
    lost_at: Instant,
    stop: &AtomicBool,
    safe: &AtomicBool,
    abandon: &AtomicBool,
    out: &mut HeapProd<Incoming>,
    control: &std::thread::Thread,
) -> Option<S> {
    while !safe.swap(false, Ordering::AcqRel) {
        if !sleep_until(Instant::now() + Duration::from_millis(5), stop) {
            return None;
        }
    }
    // The control thread sets `abandon` only before it makes the drive safe: a request
    // still pending concerns the old source, not the one about to be opened.
    abandon.store(false, Ordering::Release);
    let mut attempt = 0u32;
    loop {
        attempt += 1;
        let wait = Duration::from_secs_f64(r.reopen.cfg.backoff_s(attempt));
        if !sleep_until(Instant::now() + wait, stop) {
            return None;
        }
        match (r.reopen.open)() {
            Ok(s) => {
                let started = Instant::now();
                push_message(out, Incoming::Reconnected { attempt, started }, stop);
                control.unpark();
                return Some(s);
            }
            Err(error) => {
                let next = r
                    .reopen
                    .cfg
                    .after_failure(&r.reopen.device, attempt, lost_at.elapsed());
                push_message(
                    out,
                    Incoming::AttemptFailed {
                        attempt,
                        error,
                        next_wait_s: next.as_ref().ok().copied(),
                    },
                    stop,
                );
                if let Err(message) = next {
                    push_message(out, Incoming::GaveUp { message }, stop);
                    control.unpark();
                    return None;
                }
                control.unpark();
            }
        }
    }
}

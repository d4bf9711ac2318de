//! The source thread of a paced run: reads the sample source (the DAQ, or the paced plant)
//! batch by batch and hands the batches to the control thread on a bounded channel; around
//! a loss it reopens the source with backoff (`[devices.reconnect]`), reporting every
//! attempt in order with the batches. The control thread talks back on a second channel
//! (give the source up; the drive is safe, reopen it); dropping its end stops the thread.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TryRecvError, TrySendError};
use drivers::{SampleBatch, SampleSource};

use crate::io::drive::{ReconnectReport, Reopen};

/// Batches (and messages) in flight between the source and the control thread: how long
/// the host may hold the control thread off before samples are lost. The batches are short
/// (the embedded plant's 10 frames at 10.24 kHz, ~1 ms; the HIL DAQ's 16-frame blocks,
/// 1.6 ms), so this is 1–1.6 s of them; at 64 it was 62 ms, and a loaded host (load 5 on 2
/// cores) held a normal-priority control thread off longer than that, losing samples and
/// the reference in paced runs.
const QUEUE_LEN: usize = 1024;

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
    /// How its reopening goes, as the drive thread reports the generator's
    /// ([`ReconnectReport::Reconnected`]: streaming again from its index 0).
    Reopen(ReconnectReport),
}

/// What the control thread tells the source thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToSource {
    /// Give up the current source: the control thread declared it lost (no samples within
    /// the sensor timeout); what the read in progress returns belongs to the outage.
    Abandon,
    /// The drive is safe: reopen the source.
    Safe,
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

/// The control thread's end of a running source thread.
pub struct SourceThread<S> {
    /// Batches and messages, in order.
    pub incoming: Receiver<Incoming>,
    /// Emptied batches handed back for reuse.
    pub free: Sender<SampleBatch>,
    /// Abandon the source, or let it be reopened; dropped, the thread stops.
    pub to_source: Sender<ToSource>,
    /// Frames of batches dropped because the control thread had not taken the previous
    /// `QUEUE_LEN` (1024) yet.
    pub overflow: Arc<AtomicU64>,
    handle: std::io::Result<JoinHandle<Option<S>>>,
}

impl<S: SampleSource + Send + 'static> SourceThread<S> {
    /// Start reading `samples` on the `source` thread. With a `reopener`, a lost source is
    /// reopened once the control thread sends [`ToSource::Safe`].
    pub fn spawn(samples: S, reopener: Option<Reopener<S>>) -> SourceThread<S> {
        let (out, incoming) = bounded(QUEUE_LEN);
        let (free, free_rx) = bounded(QUEUE_LEN);
        let (to_source, from_control) = bounded(QUEUE_LEN);
        let overflow = Arc::new(AtomicU64::new(0));
        let links = Links {
            out,
            free: free_rx,
            control: from_control,
            overflow: overflow.clone(),
        };
        let handle = std::thread::Builder::new()
            .name("source".into())
            .spawn(move || source_loop(samples, reopener, &links));
        SourceThread {
            incoming,
            free,
            to_source,
            overflow,
            handle,
        }
    }

    /// Stop the thread and take back the source it held (`None` if it was lost, or the
    /// thread failed to start or panicked). It stops after the read in progress.
    pub fn stop(self) -> Option<S> {
        let SourceThread {
            incoming,
            to_source,
            handle,
            ..
        } = self;
        drop(to_source);
        // A thread waiting for room to report something sees the receiver gone.
        drop(incoming);
        handle.ok().and_then(|h| h.join().ok()).flatten()
    }
}

/// The source thread's ends of the channels.
struct Links {
    out: Sender<Incoming>,
    free: Receiver<SampleBatch>,
    control: Receiver<ToSource>,
    overflow: Arc<AtomicU64>,
}

/// The source thread's work: read, hand over, and around a loss reopen.
fn source_loop<S: SampleSource>(
    samples: S,
    mut reopener: Option<Reopener<S>>,
    links: &Links,
) -> Option<S> {
    let mut current = Some(samples);
    let mut lost_at = Instant::now();
    loop {
        let Some(src) = current.as_mut() else {
            let Some(r) = reopener.as_mut() else { break };
            current = reopen(r, lost_at, links);
            if current.is_none() {
                break;
            }
            continue;
        };
        let mut batch = links.free.try_recv().unwrap_or_default();
        let res = src.read_batch(&mut batch);
        match links.control.try_recv() {
            Ok(ToSource::Abandon) => {
                // Declared lost by the control thread meanwhile: whatever came back
                // belongs to the outage.
                lost_at = Instant::now();
                if let (Some(old), Some(r)) = (current.take(), reopener.as_mut()) {
                    (r.retire)(old);
                }
                continue;
            }
            // `Safe` answers a loss this thread reported; it has no source to reopen now.
            Ok(ToSource::Safe) | Err(TryRecvError::Empty) => {}
            Err(TryRecvError::Disconnected) => break,
        }
        let lost = match res {
            Ok(true) => {
                let frames = batch.frames() as u64;
                let inc = Incoming::Batch {
                    batch,
                    received: Instant::now(),
                };
                match links.out.try_send(inc) {
                    Ok(()) => continue,
                    Err(TrySendError::Full(_)) => {
                        links.overflow.fetch_add(frames, Ordering::Relaxed);
                        continue;
                    }
                    // The run is ending: the batch was read after the control thread's last.
                    Err(TrySendError::Disconnected(_)) => break,
                }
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
        if !report(links, lost) {
            break;
        }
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

/// Hand a message (not a batch) to the control thread: waits for room rather than drop it.
/// `false` if the run is ending (the control thread's end is gone).
fn report(links: &Links, msg: Incoming) -> bool {
    links.out.send(msg).is_ok()
}

/// Wait `wait`; `false` at once if the run is ending. Messages meanwhile concern the lost
/// source and are dropped.
fn wait_or_stop(links: &Links, wait: Duration) -> bool {
    let until = Instant::now() + wait;
    loop {
        match links.control.recv_deadline(until) {
            Ok(_) => continue,
            Err(RecvTimeoutError::Timeout) => return true,
            Err(RecvTimeoutError::Disconnected) => return false,
        }
    }
}

/// The source thread's side of an outage: wait until the control thread has made the drive
/// safe ([`ToSource::Safe`]), then reopen the source with backoff, reporting every attempt.
/// `lost_at` is when the loss was seen. Returns the reopened source, or `None` (gave up, or
/// the run is ending).
fn reopen<S>(r: &mut Reopener<S>, lost_at: Instant, links: &Links) -> Option<S> {
    // An `Abandon` still queued was sent before the drive was made safe: it concerns the
    // old source, not the one about to be opened.
    loop {
        match links.control.recv() {
            Ok(ToSource::Safe) => break,
            Ok(ToSource::Abandon) => continue,
            Err(_) => return None,
        }
    }
    let mut attempt = 0u32;
    loop {
        attempt += 1;
        let wait = Duration::from_secs_f64(r.reopen.cfg.backoff_s(attempt));
        if !wait_or_stop(links, wait) {
            return None;
        }
        match (r.reopen.open)() {
            Ok(s) => {
                let started = Instant::now();
                let back = ReconnectReport::Reconnected { attempt, started };
                // Kept even if the run is ending: the caller stops it and counts it.
                report(links, Incoming::Reopen(back));
                return Some(s);
            }
            Err(error) => {
                let next = r
                    .reopen
                    .cfg
                    .after_failure(&r.reopen.device, attempt, lost_at.elapsed());
                let failed = ReconnectReport::AttemptFailed {
                    attempt,
                    error,
                    next_wait_s: next.as_ref().ok().copied(),
                };
                if !report(links, Incoming::Reopen(failed)) {
                    return None;
                }
                if let Err(message) = next {
                    report(links, Incoming::Reopen(ReconnectReport::GaveUp { message }));
                    return None;
                }
            }
        }
    }
}

//! The control thread's loops: in virtual time it reads the plant itself, batch by batch;
//! paced, it waits on the source thread's ring ([`crate::io::source`]) and handles what
//! arrives — batches, losses, reconnections — with the sensor timeout. Both drain the
//! command queue between batches.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use drivers::{SampleBatch, SampleSource};
use ringbuf::traits::{Consumer, Producer};
use ringbuf::HeapCons;

use crate::control::{Controller, Phase, Queued};
use crate::io::drive::ReconnectReport;
use crate::io::source::{Incoming, Reopener, SourceThread};
use crate::record::recorder::RecorderSink;
use crate::rig::Rig;

/// Apply the queued commands (and an abort the second SIGINT asked for), replying to each.
fn drain_commands<R: Rig>(
    ctl: &mut Controller,
    rig: &mut R,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
) {
    ctl.abort_if_requested(rig, sink);
    while let Some(q) = cmds.try_pop() {
        // A command may wait on a device (an abort's make-safe): one beat per command.
        ctl.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        let reply = ctl.command(q.cmd, rig, sink);
        if let Some(tx) = q.reply {
            // The asker may have given up waiting; the event is in the log either way.
            let _ = tx.send(reply);
        }
    }
}

/// Virtual time: the control thread runs the plant itself, batch by batch.
pub(super) fn inline_loop<R: Rig, S: SampleSource>(
    ctl: &mut Controller,
    rig: &mut R,
    mut samples: S,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
) {
    let mut batch = SampleBatch::default();
    while !ctl.finished() {
        drain_commands(ctl, rig, sink, cmds);
        match samples.read_batch(&mut batch) {
            Ok(true) => ctl.on_batch(&batch, Instant::now(), rig, sink),
            Ok(false) => ctl.lost_samples_shutdown(
                rig,
                sink,
                "stream_ended",
                "the sample stream ended".into(),
            ),
            Err(e) => ctl.lost_samples_shutdown(
                rig,
                sink,
                "sensor_lost",
                format!("sample source failed ({}): {e}", drivers::Error::kind(&e)),
            ),
        }
    }
}

/// Paced: a source thread reads batches into a ring; the control thread waits on it. With
/// a `reopener`, a lost source is reopened ([`Controller::begin_outage`] and on). Returns the
/// source when its thread ends normally.
pub(super) fn threaded_loop<R: Rig, S: SampleSource + Send + 'static>(
    ctl: &mut Controller,
    rig: &mut R,
    samples: S,
    sink: &mut RecorderSink,
    cmds: &mut HeapCons<Queued>,
    sensor_timeout: Duration,
    reopener: Option<Reopener<S>>,
) -> Option<S> {
    let plan = reopener
        .as_ref()
        .map(|r| r.reopen.cfg.plan(&r.reopen.device));
    let mut source = SourceThread::spawn(samples, reopener);
    let links = source.links.clone();
    let mut last_rx = Instant::now();
    // Added to the device indices of the current stream: its index 0 on the run's clock.
    let mut index_offset = 0u64;
    let mut outage_frames = 0u64;
    while !ctl.finished() {
        ctl.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        drain_commands(ctl, rig, sink, cmds);
        while let Some(r) = rig.poll_drive_reconnect() {
            match r {
                ReconnectReport::AttemptFailed {
                    attempt,
                    error,
                    next_wait_s,
                } => ctl.reconnect_failed(sink, attempt, &error, next_wait_s),
                ReconnectReport::Reconnected { attempt } => {
                    ctl.drive_reconnected(rig, sink, attempt)
                }
                ReconnectReport::GaveUp { message } => ctl.reconnect_gave_up(sink, message),
            }
        }
        if let Some(inc) = source.incoming.try_pop() {
            match inc {
                Incoming::Batch {
                    mut batch,
                    received,
                } => {
                    if ctl.phase() == Phase::Reconnecting && !ctl.waiting_for_drive() {
                        // Read before the loss was declared, after the stream was given up.
                        outage_frames += batch.frames() as u64;
                    } else {
                        batch.first_index += index_offset;
                        ctl.on_batch(&batch, received, rig, sink);
                        last_rx = Instant::now();
                    }
                    let _ = source.free.try_push(batch);
                }
                Incoming::Lost { kind, message } => {
                    if ctl.phase() != Phase::Reconnecting || ctl.waiting_for_drive() {
                        ctl.lost_samples_shutdown(rig, sink, kind, message);
                        wait_out(ctl, sink, plan.as_deref(), last_rx, &links.safe);
                    }
                }
                Incoming::AttemptFailed {
                    attempt,
                    error,
                    next_wait_s,
                } => ctl.reconnect_failed(sink, attempt, &error, next_wait_s),
                Incoming::Reconnected { attempt, started } => {
                    if ctl.phase() == Phase::Reconnecting {
                        let mut detail = format!("DAQ reopened at attempt {attempt}");
                        if outage_frames > 0 {
                            detail += &format!(
                                "; {outage_frames} frames read after the loss was declared \
                                 were discarded with the old stream"
                            );
                        }
                        outage_frames = 0;
                        index_offset = ctl.reconnected(rig, sink, started, &detail);
                        last_rx = Instant::now();
                    }
                }
                Incoming::GaveUp { message } => ctl.reconnect_gave_up(sink, message),
            }
            continue;
        }
        if ctl.phase() == Phase::Reconnecting && !ctl.waiting_for_drive() {
            ctl.outage_tick(sink);
            std::thread::park_timeout(Duration::from_millis(5));
        } else if last_rx.elapsed() > sensor_timeout {
            let msg = format!(
                "no samples for {:.3} s (limit {:.3} s)",
                last_rx.elapsed().as_secs_f64(),
                sensor_timeout.as_secs_f64()
            );
            if plan.is_some() {
                links.abandon.store(true, Ordering::Release);
            }
            ctl.lost_samples_shutdown(rig, sink, "sensor_timeout", msg);
            wait_out(ctl, sink, plan.as_deref(), last_rx, &links.safe);
        } else {
            std::thread::park_timeout(Duration::from_millis(5));
        }
    }
    ctl.shared.control_done.store(true, Ordering::Release);
    let samples = source.stop();
    // A batch dropped in the ring shows as an index gap to the controller unless it was the
    // last one; count whichever is larger.
    let overflow = links.overflow.load(Ordering::Relaxed);
    ctl.counters.dropped_samples = ctl.counters.dropped_samples.max(overflow);
    samples
}

/// After a loss and its shutdown: with reconnection configured and the drive safe, enter
/// `reconnecting` and let the source thread reopen the source.
fn wait_out(
    ctl: &mut Controller,
    sink: &mut RecorderSink,
    plan: Option<&str>,
    last_rx: Instant,
    safe: &AtomicBool,
) {
    if let Some(plan) = plan {
        if ctl.can_wait_for_source() {
            ctl.begin_outage(sink, last_rx, plan);
            safe.store(true, Ordering::Release);
        }
    }
}

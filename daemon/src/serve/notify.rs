//! systemd's notification protocol for `shakerd serve` (sd_notify(3), through the `sd-notify`
//! crate; nothing is sent without `$NOTIFY_SOCKET`): `READY=1` once the API answers,
//! `STATUS=` lines, `WATCHDOG=1` only while the service makes progress, `STOPPING=1`.

use std::sync::Arc;
use std::time::Duration;

use sd_notify::NotifyState;
use tokio_util::sync::CancellationToken;

use super::service::Service;

/// Send `states`; a failure is logged, never fatal (the service runs on without systemd).
pub fn send(states: &[NotifyState]) {
    if let Err(e) = sd_notify::notify(states) {
        tracing::warn!("sd_notify to $NOTIFY_SOCKET failed: {e}");
    }
}

/// How often the service looks at its progress and its status line: a third of systemd's
/// `WatchdogSec=` (so that one late look still pings in time), at most 2 s.
pub fn period(watchdog: Option<Duration>) -> Duration {
    watchdog.map_or(Duration::from_secs(2), |w| {
        (w / 3).min(Duration::from_secs(2))
    })
}

/// Until `stop`: `WATCHDOG=1` at each look that finds progress since the last one — the run
/// in progress's control thread advanced its heartbeat, or, idle, the run worker went round
/// its wait — and never otherwise, so a stuck control loop lets systemd's watchdog fire;
/// `STATUS=` when the status line changed; the disk's reserve checked.
pub async fn watch(service: Arc<Service>, stop: CancellationToken) {
    // `WATCHDOG_USEC=0` is no watchdog.
    let watchdog = sd_notify::watchdog_enabled().filter(|w| !w.is_zero());
    let mut tick = tokio::time::interval(period(watchdog));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // The first tick is now: the first look is one period on.
    tick.tick().await;
    let mut last = service.progress();
    let mut last_status = String::new();
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tick.tick() => {}
        }
        let now = service.progress();
        if watchdog.is_some() && now != last {
            send(&[NotifyState::Watchdog]);
        }
        if watchdog.is_some() && now == last {
            tracing::warn!(
                run = now.0,
                "no progress since the last look: WATCHDOG=1 withheld"
            );
        }
        last = now;
        let status = service.status_line();
        if status != last_status {
            send(&[NotifyState::Status(&status)]);
            last_status = status;
        }
        // statvfs off this thread: a hung file system must not stop the pings of a run that
        // advances (nor the socket, which this thread serves too).
        let svc = service.clone();
        let _ = tokio::time::timeout(
            Duration::from_secs(1),
            tokio::task::spawn_blocking(move || svc.check_disk()),
        )
        .await;
    }
}

//! The API server: one task per connection, one JSON response line per request line, each
//! command answered after the control thread has applied or refused it.

use std::sync::Arc;

use anyhow::{Context, Result};
use futures_util::{SinkExt, StreamExt};
use tokio_util::codec::{Framed, LinesCodec, LinesCodecError};
use tokio_util::sync::CancellationToken;

use super::{Listener, Request, MAX_LINE_BYTES};
use crate::control::{CommandQueue, Shared};

/// How long a request waits for the control thread's reply.
const REPLY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// Who answers the socket's requests.
#[derive(Clone)]
pub enum Host {
    /// One run (`shakerd run`): its status and its control thread.
    Run {
        /// The run's published state.
        shared: Arc<Shared>,
        /// Its control thread's queue.
        commands: Arc<CommandQueue>,
    },
    /// `shakerd serve`: the run queue, and the run in progress for the commands.
    Service(Arc<crate::serve::Service>),
}

/// Answer one request line: a command's answer comes after the control thread applied or
/// refused it, with the event it logged.
async fn answer(line: &str, host: &Host) -> serde_json::Value {
    let req = match serde_json::from_str(line) {
        Ok(req) => req,
        Err(e) => return serde_json::json!({ "ok": false, "error": format!("bad request: {e}") }),
    };
    match host {
        Host::Run { shared, commands } => answer_socket(req, shared, commands).await,
        Host::Service(service) => service.answer(req).await,
    }
}

/// [`answer_request`] for the socket: its `status` also says where the live view serves,
/// with its token. The socket (mode 0600) is the operator's, the live view's own status
/// never carries the token.
pub async fn answer_socket(
    req: Request,
    shared: &Shared,
    commands: &CommandQueue,
) -> serde_json::Value {
    let status = req == Request::Status {};
    let mut reply = answer_request(req, shared, commands).await;
    if status {
        add_where(&mut reply, shared);
    }
    reply
}

/// A socket's `status` reply gets where the run's live view (with its token) and its
/// metrics serve.
pub(crate) fn add_where(reply: &mut serde_json::Value, shared: &Shared) {
    if let Some(live) = shared.live.get() {
        reply["live"] = serde_json::to_value(live).unwrap_or_default();
    }
    if let Some(url) = shared.metrics_url.get() {
        reply["metrics"] = url.clone().into();
    }
}

/// Answer a request, whichever interface it came from (this socket, the live view's
/// Foxglove services and dashboard): `status`, or a command answered after the control
/// thread applied or refused it, with the event it logged.
pub async fn answer_request(
    req: Request,
    shared: &Shared,
    commands: &CommandQueue,
) -> serde_json::Value {
    let cmd = match req {
        Request::Status {} => {
            let status = shared.status_snapshot();
            return serde_json::json!({ "ok": true, "status": status });
        }
        Request::Command(cmd) => cmd,
        Request::Service(_) => {
            return serde_json::json!({
                "ok": false,
                "error": "queued runs are `shakerd serve`'s (on its control socket); this is \
                          one run"
            })
        }
    };
    let rx = match commands.send(cmd) {
        Ok(rx) => rx,
        Err(why) => return serde_json::json!({ "ok": false, "error": why }),
    };
    match tokio::time::timeout(REPLY_TIMEOUT, rx).await {
        Ok(Ok(r)) if r.ok => {
            serde_json::json!({ "ok": true, "event": r.event, "message": r.message })
        }
        Ok(Ok(r)) => serde_json::json!({ "ok": false, "event": r.event, "error": r.message }),
        Ok(Err(_)) => serde_json::json!({
            "ok": false,
            "error": "the run ended before the command was handled"
        }),
        Err(_) => serde_json::json!({
            "ok": false,
            "error": format!(
                "no reply from the control thread within {} s; the command is still queued \
                 and its outcome will be in the events",
                REPLY_TIMEOUT.as_secs()
            )
        }),
    }
}

/// One connection, until the client closes it, sends a line the API refuses to read, or
/// `shutdown` is cancelled.
async fn connection(stream: tokio::net::UnixStream, host: Host, shutdown: CancellationToken) {
    let mut lines = Framed::new(stream, LinesCodec::new_with_max_length(MAX_LINE_BYTES));
    loop {
        let line = tokio::select! {
            _ = shutdown.cancelled() => return,
            l = lines.next() => l,
        };
        let (out, last) = match line {
            None => return,
            Some(Ok(line)) if line.trim().is_empty() => continue,
            Some(Ok(line)) => (answer(line.trim(), &host).await, false),
            Some(Err(LinesCodecError::MaxLineLengthExceeded)) => (
                serde_json::json!({
                    "ok": false,
                    "error": format!(
                        "request line longer than {MAX_LINE_BYTES} bytes; closing the connection"
                    )
                }),
                true,
            ),
            Some(Err(LinesCodecError::Io(e))) if e.kind() == std::io::ErrorKind::InvalidData => (
                serde_json::json!({
                    "ok": false,
                    "error": "the request is not UTF-8; closing the connection"
                }),
                true,
            ),
            Some(Err(LinesCodecError::Io(e))) => {
                tracing::debug!("control API: reading a request failed: {e}");
                return;
            }
        };
        if lines.send(out.to_string()).await.is_err() || last {
            return;
        }
    }
}

/// Serve the API on `listener` until `shutdown` is cancelled; the socket is removed then
/// (if still ours).
pub async fn serve(listener: Listener, host: Host, shutdown: CancellationToken) -> Result<()> {
    listener
        .listener
        .set_nonblocking(true)
        .context("setting the control socket non-blocking")?;
    let accept = tokio::net::UnixListener::from_std(
        listener
            .listener
            .try_clone()
            .context("cloning the control socket")?,
    )
    .context("registering the control socket")?;
    tracing::info!(socket = %listener.path().display(), "control API listening");
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            conn = accept.accept() => match conn {
                Ok((stream, _)) => {
                    tokio::spawn(connection(stream, host.clone(), shutdown.clone()));
                }
                Err(e) => {
                    tracing::warn!("control API: accepting a connection failed: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            },
        }
    }
}

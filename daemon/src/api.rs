//! The control API: a Unix socket (mode 0600) speaking JSON lines, one request per line,
//! one response per line. Nothing else listens.
//!
//! Requests (`cmd` selects): `{"cmd":"status"}`, `{"cmd":"set_setpoint","gamma":2.3}`,
//! `{"cmd":"ramp","gamma":2.5,"duration_s":10}`, `{"cmd":"video_start","duration_s":60}`,
//! `{"cmd":"video_stop"}`, `{"cmd":"manual","volts":1.2}`, `{"cmd":"automatic"}`,
//! `{"cmd":"stop"}`, `{"cmd":"abort"}`.
//! Responses: `{"ok":true}` (with `"status":{...}` for status) or
//! `{"ok":false,"error":"..."}`. A setpoint outside `[control.setpoint_min,
//! control.setpoint_max]` or a video longer than the camera's memory is refused here.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt};

use crate::control::{Command, Shared};
use crate::runtime::CommandQueue;

/// One request.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// The controller's status.
    Status {},
    /// Step the setpoint.
    SetSetpoint {
        /// Γ.
        gamma: f64,
    },
    /// Ramp the setpoint.
    Ramp {
        /// Final Γ.
        gamma: f64,
        /// Duration, in s.
        duration_s: f64,
    },
    /// Start a video.
    VideoStart {
        /// Length, in s.
        duration_s: f64,
    },
    /// Stop the video.
    VideoStop {},
    /// Manual drive, in V peak.
    Manual {
        /// Volts peak.
        volts: f64,
    },
    /// Back to closed loop.
    Automatic {},
    /// Soft stop.
    Stop {},
    /// Drive safe at once.
    Abort {},
}

/// Check a request against the bounds `(setpoint_min, setpoint_max, max_video_s)` and turn
/// it into a command (`Ok(None)` for status).
pub fn to_command(req: &Request, bounds: (f64, f64, f64)) -> Result<Option<Command>, String> {
    let (lo, hi, max_video) = bounds;
    let check = |g: f64| {
        if g.is_finite() && g >= lo && g <= hi {
            Ok(())
        } else {
            Err(format!(
                "setpoint {g} outside the configured bounds [{lo}, {hi}]"
            ))
        }
    };
    Ok(Some(match *req {
        Request::Status {} => return Ok(None),
        Request::SetSetpoint { gamma } => {
            check(gamma)?;
            Command::SetSetpoint { gamma }
        }
        Request::Ramp { gamma, duration_s } => {
            check(gamma)?;
            if !(duration_s.is_finite() && duration_s >= 0.0) {
                return Err(format!(
                    "ramp duration {duration_s} must be a finite number >= 0"
                ));
            }
            Command::Ramp { gamma, duration_s }
        }
        Request::VideoStart { duration_s } => {
            if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= max_video) {
                return Err(format!("video of {duration_s} s: must be > 0 and at most the camera's memory, {max_video} s"));
            }
            Command::VideoStart { duration_s }
        }
        Request::VideoStop {} => Command::VideoStop,
        Request::Manual { volts } => {
            if !(volts.is_finite() && volts >= 0.0) {
                return Err(format!(
                    "manual drive {volts} V must be a finite number >= 0"
                ));
            }
            Command::ManualDrive { volts }
        }
        Request::Automatic {} => Command::Automatic,
        Request::Stop {} => Command::Stop,
        Request::Abort {} => Command::Abort,
    }))
}

/// Answer one request line.
fn answer(
    line: &str,
    shared: &Shared,
    commands: &CommandQueue,
    bounds: (f64, f64, f64),
) -> serde_json::Value {
    let req: Request = match serde_json::from_str(line) {
        Ok(r) => r,
        Err(e) => return serde_json::json!({ "ok": false, "error": format!("bad request: {e}") }),
    };
    match to_command(&req, bounds) {
        Ok(None) => {
            let status = shared.status.lock().map(|s| s.clone()).unwrap_or_default();
            serde_json::json!({ "ok": true, "status": status })
        }
        Ok(Some(cmd)) => {
            if commands.send(cmd) {
                serde_json::json!({ "ok": true })
            } else {
                serde_json::json!({ "ok": false, "error": "command queue full" })
            }
        }
        Err(e) => serde_json::json!({ "ok": false, "error": e }),
    }
}

/// Serve the API on `path` until `shutdown` is notified.
pub async fn serve(
    path: PathBuf,
    shared: Arc<Shared>,
    commands: Arc<CommandQueue>,
    bounds: (f64, f64, f64),
    shutdown: Arc<tokio::sync::Notify>,
) -> Result<()> {
    if path.exists() {
        // A socket nobody answers on is a leftover from a killed run.
        if std::os::unix::net::UnixStream::connect(&path).is_ok() {
            anyhow::bail!("{} is in use by another shakerd", path.display());
        }
        std::fs::remove_file(&path)
            .with_context(|| format!("removing stale {}", path.display()))?;
    }
    let listener = tokio::net::UnixListener::bind(&path)
        .with_context(|| format!("binding {}", path.display()))?;
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
        .with_context(|| format!("chmod 0600 {}", path.display()))?;
    tracing::info!(socket = %path.display(), "control API listening");
    loop {
        tokio::select! {
            _ = shutdown.notified() => return Ok(()),
            conn = listener.accept() => {
                let Ok((stream, _)) = conn else { continue };
                let (shared, commands) = (shared.clone(), commands.clone());
                let shutdown = shutdown.clone();
                tokio::spawn(async move {
                    let (rd, mut wr) = stream.into_split();
                    let mut lines = tokio::io::BufReader::new(rd).lines();
                    loop {
                        let line = tokio::select! {
                            _ = shutdown.notified() => break,
                            l = lines.next_line() => l,
                        };
                        let Ok(Some(line)) = line else { break };
                        if line.trim().is_empty() {
                            continue;
                        }
                        let mut out = answer(&line, &shared, &commands, bounds).to_string();
                        out.push('\n');
                        if wr.write_all(out.as_bytes()).await.is_err() {
                            break;
                        }
                    }
                });
            }
        }
    }
}

/// `shakerd ctl`: send one request line to `socket`, return the response line.
pub fn client(socket: &Path, request: &Request) -> Result<serde_json::Value> {
    let mut stream = std::os::unix::net::UnixStream::connect(socket)
        .with_context(|| format!("connecting to {}", socket.display()))?;
    let mut line = serde_json::to_string(request)?;
    line.push('\n');
    stream.write_all(line.as_bytes())?;
    let mut resp = String::new();
    BufReader::new(stream).read_line(&mut resp)?;
    serde_json::from_str(resp.trim()).with_context(|| format!("bad response {resp:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setpoints_outside_bounds_are_refused() {
        let b = (0.5, 3.0, 300.0);
        assert!(to_command(&Request::SetSetpoint { gamma: 3.5 }, b).is_err());
        assert!(to_command(&Request::SetSetpoint { gamma: f64::NAN }, b).is_err());
        assert_eq!(
            to_command(&Request::SetSetpoint { gamma: 2.5 }, b),
            Ok(Some(Command::SetSetpoint { gamma: 2.5 }))
        );
        assert!(to_command(&Request::VideoStart { duration_s: 301.0 }, b).is_err());
    }

    #[test]
    fn requests_parse_from_json_lines() {
        let r: Request =
            serde_json::from_str(r#"{"cmd":"ramp","gamma":2.4,"duration_s":5}"#).unwrap();
        assert_eq!(
            r,
            Request::Ramp {
                gamma: 2.4,
                duration_s: 5.0
            }
        );
        assert!(serde_json::from_str::<Request>(r#"{"cmd":"status","x":1}"#).is_err());
    }
}

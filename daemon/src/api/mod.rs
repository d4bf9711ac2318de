//! The control API: a Unix socket (mode 0600) speaking JSON lines, one request per line,
//! one response per line. Nothing else listens.
//!
//! Requests (`cmd` selects): `{"cmd":"status"}`, `{"cmd":"set_setpoint","gamma":2.3}`,
//! `{"cmd":"ramp","gamma":2.5,"duration_s":10}`, `{"cmd":"video_start","duration_s":60}`,
//! `{"cmd":"video_stop"}`, `{"cmd":"manual","volts":1.2}`, `{"cmd":"automatic"}`,
//! `{"cmd":"resume"}`,
//! `{"cmd":"stop"}`, `{"cmd":"abort"}`.
//! Responses come after the control thread applied or refused the command:
//! `{"ok":true,"event":KIND,"message":...}` (the event it logged; `{"ok":true,"status":{...}}`
//! for status) or `{"ok":false,"error":"..."}` (refused here, or by the control thread, or no
//! reply within 5 s). Lines longer than [`MAX_LINE_BYTES`] are refused. A setpoint outside `[control.setpoint_min,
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

/// One request: the control API's vocabulary, on the socket (JSON, `cmd` selects) and on
/// the command line (`shakerd ctl …`) alike.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, clap::Subcommand)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// Print the controller's status.
    Status {},
    /// Step the setpoint to GAMMA (ramped at `control.setpoint_rate_per_s`).
    #[command(name = "setpoint")]
    SetSetpoint {
        /// Γ.
        #[arg(allow_negative_numbers = true)]
        gamma: f64,
    },
    /// Ramp the setpoint to GAMMA over DURATION_S seconds (at most at the setpoint rate).
    Ramp {
        /// Final Γ.
        #[arg(allow_negative_numbers = true)]
        gamma: f64,
        /// Duration, in s.
        #[arg(allow_negative_numbers = true)]
        duration_s: f64,
    },
    /// Start a video of DURATION_S seconds.
    VideoStart {
        /// Length, in s.
        #[arg(allow_negative_numbers = true)]
        duration_s: f64,
    },
    /// Stop the video.
    VideoStop {},
    /// Hold the drive at VOLTS (V peak; PID in manual).
    Manual {
        /// Volts peak.
        #[arg(allow_negative_numbers = true)]
        volts: f64,
    },
    /// Back to closed loop.
    #[command(name = "auto", alias = "automatic")]
    Automatic {},
    /// Hand the setpoint back to the config's protocol (after `setpoint` or `ramp`).
    Resume {},
    /// Soft stop.
    Stop {},
    /// Make the drive safe at once.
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
        Request::Resume {} => Command::Resume,
        Request::Stop {} => Command::Stop,
        Request::Abort {} => Command::Abort,
    }))
}

/// How long a request waits for the control thread's reply.
const REPLY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// Answer one request line: a command's answer comes after the control thread applied or
/// refused it, with the event it logged.
async fn answer(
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
            let Some(rx) = commands.send(cmd) else {
                return serde_json::json!({ "ok": false, "error": "command queue full" });
            };
            match tokio::time::timeout(REPLY_TIMEOUT, rx).await {
                Ok(Ok(r)) if r.ok => {
                    serde_json::json!({ "ok": true, "event": r.event, "message": r.message })
                }
                Ok(Ok(r)) => {
                    serde_json::json!({ "ok": false, "event": r.event, "error": r.message })
                }
                Ok(Err(_)) => serde_json::json!({
                    "ok": false,
                    "error": "the run ended before the command was handled"
                }),
                Err(_) => serde_json::json!({
                    "ok": false,
                    "error": format!(
                        "no reply from the control thread within {} s; the command is still \
                         queued and its outcome will be in the events",
                        REPLY_TIMEOUT.as_secs()
                    )
                }),
            }
        }
        Err(e) => serde_json::json!({ "ok": false, "error": e }),
    }
}

/// Longest request line accepted, in bytes; a longer one is answered with an error and the
/// connection is closed.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// The control socket, bound: created with mode 0600 from the start (bound in a private
/// directory, then moved into place), and removed at shutdown only if it is still ours.
#[derive(Debug)]
pub struct Listener {
    listener: std::os::unix::net::UnixListener,
    path: PathBuf,
    /// Device and inode of the socket we created.
    identity: (u64, u64),
}

fn file_identity(meta: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (meta.dev(), meta.ino())
}

impl Listener {
    /// Bind `path`. An existing socket that answers belongs to another daemon: refused. One
    /// that does not answer is a leftover of a killed run: replaced. Anything else at `path`
    /// (a file, a directory) is refused and left as it is.
    pub fn bind(path: &Path) -> Result<Listener> {
        use std::os::unix::fs::FileTypeExt;
        match std::fs::symlink_metadata(path) {
            Ok(meta) if meta.file_type().is_socket() => {
                match std::os::unix::net::UnixStream::connect(path) {
                    Ok(_) => anyhow::bail!(
                        "{} is in use by another running shakerd (it answers); choose another \
                         --socket",
                        path.display()
                    ),
                    // Nobody listens: a leftover of a killed run.
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                        std::fs::remove_file(path).with_context(|| {
                            format!("removing the stale socket {}", path.display())
                        })?;
                    }
                    // Not ours to judge (another user's socket, a full backlog): leave it.
                    Err(e) => anyhow::bail!(
                        "{} is a socket that may be in use ({e}); refusing to replace it: \
                         choose another --socket",
                        path.display()
                    ),
                }
            }
            Ok(meta) => anyhow::bail!(
                "{} exists and is not a socket (it is a {}); refusing to replace it: choose \
                 another --socket",
                path.display(),
                if meta.is_dir() { "directory" } else { "file" }
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(e).with_context(|| format!("checking {}", path.display()));
            }
        }
        // Bind inside a directory only we can enter, set the mode, then move the socket to
        // its name: it is never reachable with the umask's permissions.
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let private = tempfile_dir(&parent)?;
        let tmp = private.join("s");
        let bound = (|| -> Result<Listener> {
            let listener = std::os::unix::net::UnixListener::bind(&tmp)
                .with_context(|| format!("binding {}", path.display()))?;
            std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o600))
                .with_context(|| format!("chmod 0600 {}", tmp.display()))?;
            // A link fails if anything appeared at `path` meanwhile (a rename would replace it).
            std::fs::hard_link(&tmp, path)
                .with_context(|| format!("moving the socket to {}", path.display()))?;
            let meta = std::fs::symlink_metadata(path)
                .with_context(|| format!("checking {}", path.display()))?;
            Ok(Listener {
                listener,
                path: path.to_path_buf(),
                identity: file_identity(&meta),
            })
        })();
        let _ = std::fs::remove_file(&tmp);
        let _ = std::fs::remove_dir(&private);
        bound
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Remove the socket file if it is still the one we bound (not a newer daemon's).
    fn remove(&self) {
        if let Ok(meta) = std::fs::symlink_metadata(&self.path) {
            if file_identity(&meta) == self.identity {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        self.remove();
    }
}

/// A new directory of mode 0700 in `parent`, named for this process.
fn tempfile_dir(parent: &Path) -> Result<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    for k in 0..100u32 {
        let dir = parent.join(format!(".shakerd-sock-{}-{k}", std::process::id()));
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("creating {}", dir.display()));
            }
        }
    }
    anyhow::bail!("no free private directory name in {}", parent.display())
}

/// Read one request line of at most [`MAX_LINE_BYTES`]: `Ok(None)` at the end of the
/// stream, `Err` for a longer line.
async fn read_request<R: tokio::io::AsyncBufRead + Unpin>(
    rd: &mut R,
    buf: &mut Vec<u8>,
) -> std::result::Result<Option<String>, String> {
    use tokio::io::AsyncReadExt;
    buf.clear();
    let n = rd
        .take(MAX_LINE_BYTES as u64 + 1)
        .read_until(b'\n', buf)
        .await
        .map_err(|e| format!("reading the request: {e}"))?;
    if n == 0 {
        return Ok(None);
    }
    if buf.last() != Some(&b'\n') && buf.len() > MAX_LINE_BYTES {
        return Err(format!(
            "request line longer than {MAX_LINE_BYTES} bytes; closing the connection"
        ));
    }
    String::from_utf8(std::mem::take(buf))
        .map(Some)
        .map_err(|_| "the request is not UTF-8; closing the connection".into())
}

/// Serve the API on `listener` until `shutdown` is notified; the socket is removed then
/// (if still ours).
pub async fn serve(
    listener: Listener,
    shared: Arc<Shared>,
    commands: Arc<CommandQueue>,
    bounds: (f64, f64, f64),
    shutdown: Arc<tokio::sync::Notify>,
) -> Result<()> {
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
            _ = shutdown.notified() => return Ok(()),
            conn = accept.accept() => {
                let stream = match conn {
                    Ok((stream, _)) => stream,
                    Err(e) => {
                        tracing::warn!("control API: accepting a connection failed: {e}");
                        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                        continue;
                    }
                };
                let (shared, commands) = (shared.clone(), commands.clone());
                let shutdown = shutdown.clone();
                tokio::spawn(async move {
                    let (rd, mut wr) = stream.into_split();
                    let mut rd = tokio::io::BufReader::new(rd);
                    let mut buf = Vec::new();
                    loop {
                        let line = tokio::select! {
                            _ = shutdown.notified() => break,
                            l = read_request(&mut rd, &mut buf) => l,
                        };
                        let (out, last) = match line {
                            Ok(None) => break,
                            Ok(Some(line)) if line.trim().is_empty() => continue,
                            Ok(Some(line)) => {
                                (answer(line.trim(), &shared, &commands, bounds).await, false)
                            }
                            Err(e) => (serde_json::json!({ "ok": false, "error": e }), true),
                        };
                        let mut out = out.to_string();
                        out.push('\n');
                        if wr.write_all(out.as_bytes()).await.is_err() || last {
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

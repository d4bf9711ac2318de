//! The control API: a Unix socket (mode 0600) speaking JSON lines, one request per line,
//! one response per line. The live view ([`crate::live`]: Foxglove services and parameters,
//! the dashboard's `POST /api/command`) takes the same requests and answers them through the
//! same function ([`server::answer_request`]), so every interface has the same bounds and
//! replies.
//!
//! Requests ([`Request`]; `cmd` selects): `{"cmd":"status"}`, and the control thread's
//! [`Command`](crate::control::Command)s: `{"cmd":"set_setpoint","gamma":2.3}`,
//! `{"cmd":"ramp","gamma":2.5,"duration_s":10}`, `{"cmd":"video_start","duration_s":60}`,
//! `{"cmd":"video_stop"}`, `{"cmd":"manual","volts":1.2}`, `{"cmd":"automatic"}`,
//! `{"cmd":"resume"}`, `{"cmd":"stop"}`, `{"cmd":"abort"}`.
//!
//! Responses come after the control thread applied or refused the command:
//! `{"ok":true,"event":KIND,"message":...}` (the event it logged; `{"ok":true,"status":{...}}`
//! for status) or `{"ok":false,"error":"..."}` (unreadable here, refused by the control
//! thread — a setpoint outside `[control.setpoint_min, control.setpoint_max]`, a video
//! longer than the camera's memory: [`Command::check`](crate::control::Command::check) — or
//! no reply within 5 s). Lines longer than [`MAX_LINE_BYTES`] are refused and the connection
//! closed.
//!
//! - [`request`]: the vocabulary.
//! - [`socket`]: the socket file, bound safely.
//! - [`server`]: the connections.
//! - [`client`](mod@client): `shakerd ctl`.

pub mod client;
pub mod request;
pub mod server;
pub mod socket;

pub use client::client;
pub use request::{Request, RunRequest, ServiceRequest};
pub use server::{serve, Host};
pub use socket::Listener;

/// Longest request line accepted, in bytes; a longer one is answered with an error and the
/// connection is closed.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

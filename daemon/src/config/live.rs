//! `[live]`: the live view of a run, a Foxglove WebSocket server and the dashboard page.

use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// `[live]`: the live view ([`crate::live`]). Off by default; `shakerd run --live` turns it
/// on.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveConfig {
    /// Serve the live view during a run. Default false.
    pub enabled: bool,
    /// Address both servers bind. A non-loopback address needs `token` or `token_file`.
    /// Default `127.0.0.1`.
    pub address: IpAddr,
    /// TCP port of the Foxglove WebSocket server (`ws://ADDRESS:PORT`); 0 = any free port,
    /// reported by `shakerd ctl status` and in the log. Default 8765.
    pub foxglove_port: u16,
    /// TCP port of the dashboard (`http://ADDRESS:PORT/`); 0 = any free port. Default 8080.
    pub http_port: u16,
    /// The token that every control action needs (setpoint, ramp, video, manual, stop,
    /// abort), and, on a non-loopback address, every view too. At least 16 characters.
    /// Default absent: with neither this nor `token_file`, each run makes a random one and
    /// tells it in the log (with the dashboard's URL) and in `shakerd ctl status`.
    pub token: Option<String>,
    /// A file whose first line is the token (instead of `token`, to keep it out of a config
    /// that is recorded in every log). Default absent.
    pub token_file: Option<PathBuf>,
    /// Serve Foxglove on a non-loopback `address` too. The Foxglove protocol has no
    /// authentication: there, anyone who reaches the port sees the run (control still needs
    /// the token). Without this, only the dashboard, which checks the token for views too,
    /// serves off loopback. Default false.
    pub foxglove_off_loopback: bool,
    /// Most `/control` and `/truth` records per second sent to a dashboard page (wall
    /// clock); events and triggers all go. Foxglove clients get every record. Default 20.
    pub dashboard_rate_hz: f64,
}

impl Default for LiveConfig {
    fn default() -> Self {
        LiveConfig {
            enabled: false,
            address: IpAddr::V4(Ipv4Addr::LOCALHOST),
            foxglove_port: 8765,
            http_port: 8080,
            token: None,
            token_file: None,
            foxglove_off_loopback: false,
            dashboard_rate_hz: 20.0,
        }
    }
}

//! `[api]`: the control socket, and the metrics' own port.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// `[api]`: the control socket, and the metrics' own port.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiConfig {
    /// Path of the Unix socket (mode 0600); absent = no API. `--socket` overrides it.
    /// Default absent.
    pub socket: Option<PathBuf>,
    /// Address of a port of its own for `GET /metrics` (Prometheus text format), e.g.
    /// `"127.0.0.1:9464"`: for a run without the live view (whose dashboard serves
    /// `/metrics` too), and for `shakerd serve`, where it outlives the runs and adds the
    /// service's state, queue and finished runs. Read only; loopback unless the metrics may
    /// be seen from the network. Default absent.
    pub metrics: Option<SocketAddr>,
}

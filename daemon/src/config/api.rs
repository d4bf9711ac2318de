//! `[api]`: the control socket.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// `[api]`: the control socket.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiConfig {
    /// Path of the Unix socket (mode 0600); absent = no API. `--socket` overrides it.
    /// Default absent.
    pub socket: Option<PathBuf>,
}

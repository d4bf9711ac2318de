//! `shakerd ctl`'s side of the socket.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;

use anyhow::{Context, Result};

use super::Request;

/// `shakerd ctl`: send one request line to `socket`, return the response line.
pub fn client(socket: &Path, request: &Request) -> Result<serde_json::Value> {
    let mut stream = std::os::unix::net::UnixStream::connect(socket)
        .with_context(|| format!("connecting to {}", socket.display()))?;
    let mut line = serde_json::to_string(request)?;
    anyhow::ensure!(
        line.len() < super::MAX_LINE_BYTES,
        "the request is {} bytes as a JSON line; the control API takes at most {} (a protocol \
         that long is not a protocol)",
        line.len(),
        super::MAX_LINE_BYTES
    );
    line.push('\n');
    stream.write_all(line.as_bytes())?;
    let mut resp = String::new();
    BufReader::new(stream).read_line(&mut resp)?;
    serde_json::from_str(resp.trim()).with_context(|| format!("bad response {resp:?}"))
}

//! The live view's token: every control action needs it, and on a non-loopback address
//! every view too. From `live.token`, `live.token_file`, or made at random for the run.

use std::collections::HashSet;
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use subtle::ConstantTimeEq;

use crate::config::LiveConfig;

/// The token, and the Foxglove clients that have given it.
pub struct Gate {
    token: String,
    /// Where the token came from (`live.token`, the file, or `generated`).
    pub source: String,
    /// Whether views need the token too (a non-loopback address).
    pub views_need_token: bool,
    clients: Mutex<HashSet<u32>>,
}

impl Gate {
    /// The token of `cfg`: its `token`, the first line of its `token_file`, or a random
    /// one (128 bits, hex).
    pub fn new(cfg: &LiveConfig) -> Result<Gate> {
        let (token, source) = if let Some(t) = &cfg.token {
            (t.clone(), "live.token".to_string())
        } else if let Some(path) = &cfg.token_file {
            let text = std::fs::read_to_string(path).with_context(|| {
                format!("live.token_file: reading the token from {}", path.display())
            })?;
            let t = text.lines().next().unwrap_or("").trim().to_string();
            if t.chars().count() < 16 || t.chars().any(char::is_whitespace) {
                bail!(
                    "live.token_file: the first line of {} must be a token of at least 16 \
                     characters, without spaces",
                    path.display()
                );
            }
            (t, format!("live.token_file ({})", path.display()))
        } else {
            (
                format!("{:032x}", rand::random::<u128>()),
                "generated for this run".to_string(),
            )
        };
        Ok(Gate {
            token,
            source,
            views_need_token: !cfg.address.is_loopback(),
            clients: Mutex::new(HashSet::new()),
        })
    }

    /// The token itself (for the status over the Unix socket, mode 0600, and the log line
    /// that gives the dashboard's URL when the token was generated).
    pub fn token(&self) -> &str {
        &self.token
    }

    /// Whether `given` is the token (compared in constant time).
    pub fn matches(&self, given: &str) -> bool {
        given.as_bytes().ct_eq(self.token.as_bytes()).into()
    }

    /// Remember that Foxglove client `id` gave the token.
    pub fn admit(&self, id: u32) {
        if let Ok(mut c) = self.clients.lock() {
            c.insert(id);
        }
    }

    /// Whether Foxglove client `id` gave the token, now (`given`) or before.
    pub fn admits(&self, id: u32, given: Option<&str>) -> bool {
        if given.is_some_and(|t| self.matches(t)) {
            self.admit(id);
            return true;
        }
        self.clients
            .lock()
            .map(|c| c.contains(&id))
            .unwrap_or(false)
    }
}

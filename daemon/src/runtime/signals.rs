//! The signals a run answers.

use anyhow::{Context, Result};

/// The signals a run answers: SIGINT (soft stop; a second one aborts), SIGTERM and SIGHUP
/// (soft stop; SIGHUP's default would kill the process with the drive on).
pub(crate) struct Signals {
    pub int: tokio::signal::unix::Signal,
    pub term: tokio::signal::unix::Signal,
    pub hup: tokio::signal::unix::Signal,
}

impl Signals {
    pub fn new() -> Result<Signals> {
        use tokio::signal::unix::{signal, SignalKind};
        let on = |k: SignalKind, name: &str| {
            signal(k).with_context(|| format!("installing the {name} handler"))
        };
        Ok(Signals {
            int: on(SignalKind::interrupt(), "SIGINT")?,
            term: on(SignalKind::terminate(), "SIGTERM")?,
            hup: on(SignalKind::hangup(), "SIGHUP")?,
        })
    }
}

//! Query/reply over the lock-in's port: commands out terminated by LF, replies in terminated
//! by CR or LF ([`take_reply`]), each reply waited for at most the reply timeout.
//!
//! A reply that comes after its deadline would otherwise be taken for the answer to the next
//! query; after a timeout or an unparsable reply the link is marked out of step, and before
//! the next query it reads and drops whatever the port still holds.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use super::reply::take_reply;
use crate::link::LinkError;

/// A query/reply link to one instrument.
#[derive(Debug)]
pub(super) struct ReplyLink<P> {
    port: P,
    device: String,
    buf: Vec<u8>,
    timeout: Duration,
    out_of_step: bool,
    /// Bytes dropped to get back in step.
    pub(super) dropped_bytes: u64,
}

impl<P: Read + Write> ReplyLink<P> {
    pub(super) fn new(port: P, device: String, timeout: Duration) -> ReplyLink<P> {
        ReplyLink {
            port,
            device,
            buf: Vec::with_capacity(128),
            timeout,
            out_of_step: false,
            dropped_bytes: 0,
        }
    }

    pub(super) fn device(&self) -> &str {
        &self.device
    }

    pub(super) fn into_port(self) -> P {
        self.port
    }

    /// The next reply may belong to an earlier query: drop stale bytes before the next one.
    pub(super) fn mark_out_of_step(&mut self) {
        self.out_of_step = true;
    }

    /// Send one command (no reply expected).
    pub(super) fn send(&mut self, command: &str) -> Result<(), LinkError> {
        if self.out_of_step {
            self.resync(command)?;
        }
        crate::link::write_line(&mut self.port, command)
            .map_err(|source| self.io(format!("sending `{command}`"), source))
    }

    /// Send `command` and return its reply.
    pub(super) fn query(&mut self, command: &str) -> Result<String, LinkError> {
        self.send(command)?;
        self.read_reply(command)
    }

    /// The next reply, waiting at most the reply timeout.
    fn read_reply(&mut self, command: &str) -> Result<String, LinkError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            match take_reply(&mut self.buf) {
                Ok(Some(reply)) => return Ok(reply),
                Ok(None) => {}
                Err(e) => {
                    self.out_of_step = true;
                    return Err(self.protocol(command, e.to_string()));
                }
            }
            if Instant::now() >= deadline {
                self.out_of_step = true;
                return Err(LinkError::Timeout {
                    device: self.device.clone(),
                    command: command.to_owned(),
                    timeout: self.timeout,
                });
            }
            self.fill(command)?;
        }
    }

    /// Drop buffered bytes and whatever the port delivers until it goes quiet for one port
    /// timeout (at most 64 reads: the instruments never talk unasked).
    fn resync(&mut self, command: &str) -> Result<(), LinkError> {
        self.dropped_bytes += self.buf.len() as u64;
        self.buf.clear();
        for _ in 0..64 {
            if self.fill(command)? == 0 {
                break;
            }
            self.dropped_bytes += self.buf.len() as u64;
            self.buf.clear();
        }
        self.out_of_step = false;
        Ok(())
    }

    /// Read what the port has (at most one port timeout of waiting); 0 if nothing came.
    fn fill(&mut self, command: &str) -> Result<usize, LinkError> {
        let mut chunk = [0u8; 256];
        let n = crate::link::read_available(&mut self.port, &mut chunk)
            .map_err(|e| self.io(format!("waiting for the reply to `{command}`"), e))?;
        self.buf.extend_from_slice(&chunk[..n]);
        Ok(n)
    }

    fn io(&self, context: String, source: io::Error) -> LinkError {
        LinkError::Io {
            device: self.device.clone(),
            context,
            source,
        }
    }

    /// A protocol error for `command`'s reply.
    pub(super) fn protocol(&self, command: &str, reply: String) -> LinkError {
        LinkError::Protocol {
            device: self.device.clone(),
            command: command.to_owned(),
            reply,
        }
    }
}

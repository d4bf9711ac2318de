//! An in-memory port with a scripted device on the other end: each command line the driver
//! writes is handed to the device closure, whose bytes become readable. Reads with nothing
//! to give time out, as a serial port does.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::{Arc, Mutex};

/// The device side: receives each line written (without `\n`), returns the bytes to send.
pub type Device = Box<dyn FnMut(&str) -> Vec<u8> + Send>;

/// What the device was sent, shared with the test.
pub type Log = Arc<Mutex<Vec<String>>>;

pub struct ScriptedPort {
    device: Device,
    line: Vec<u8>,
    inbox: Arc<Mutex<VecDeque<u8>>>,
    pub log: Log,
    /// When set, reads report end of stream (the device was unplugged).
    pub closed: Arc<Mutex<bool>>,
}

impl ScriptedPort {
    pub fn new(device: Device) -> ScriptedPort {
        ScriptedPort {
            device,
            line: Vec::new(),
            inbox: Arc::default(),
            log: Arc::default(),
            closed: Arc::default(),
        }
    }

    /// A handle to push unsolicited bytes (a streaming device).
    pub fn inbox(&self) -> Arc<Mutex<VecDeque<u8>>> {
        Arc::clone(&self.inbox)
    }
}

impl Read for ScriptedPort {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut inbox = self.inbox.lock().unwrap();
        if inbox.is_empty() {
            if *self.closed.lock().unwrap() {
                return Ok(0);
            }
            return Err(io::Error::new(io::ErrorKind::TimedOut, "port timeout"));
        }
        let n = buf.len().min(inbox.len());
        for b in buf.iter_mut().take(n) {
            *b = inbox.pop_front().unwrap();
        }
        Ok(n)
    }
}

impl Write for ScriptedPort {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if *self.closed.lock().unwrap() {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "device gone"));
        }
        for &b in buf {
            if b == b'\n' {
                let line = String::from_utf8_lossy(&self.line).into_owned();
                self.line.clear();
                self.log.lock().unwrap().push(line.clone());
                let reply = (self.device)(&line);
                self.inbox.lock().unwrap().extend(reply);
            } else {
                self.line.push(b);
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl std::fmt::Debug for ScriptedPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScriptedPort")
            .field("log", &self.log)
            .finish_non_exhaustive()
    }
}

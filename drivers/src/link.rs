//! What the byte-stream drivers share: their error type and line-oriented I/O with deadlines.
//!
//! A port is anything `Read + Write`: a `serialport` port, a `TcpStream`, a pseudo-terminal,
//! an in-memory pipe. Reads must return within the port's own timeout (set on the serial port
//! or with `TcpStream::set_read_timeout`); the drivers add a deadline over whole replies.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use crate::error::{Error, ErrorKind};

/// Errors of the byte-stream drivers. Every variant names the device.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The port failed or closed (end of stream, broken pipe, connection reset).
    #[error("{device}: {context}: {source}")]
    Io {
        /// Device name, as configured.
        device: String,
        /// What the driver was doing.
        context: String,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// No complete reply within the deadline.
    #[error("{device}: no reply to `{command}` within {timeout:?}")]
    Timeout {
        /// Device name.
        device: String,
        /// The command waiting for its reply (or `stream` for sample data).
        command: String,
        /// The deadline.
        timeout: Duration,
    },
    /// The device answered something the protocol does not allow.
    #[error("{device}: unexpected reply to `{command}`: {reply:?}")]
    Protocol {
        /// Device name.
        device: String,
        /// The command that was answered.
        command: String,
        /// What came back.
        reply: String,
    },
    /// The device reported an error caused by `command`.
    #[error("{device}: `{command}` was refused: {reply}")]
    Rejected {
        /// Device name.
        device: String,
        /// The command that caused the error.
        command: String,
        /// The device's error report.
        reply: String,
    },
    /// The caller asked for something out of range.
    #[error("{device}: {what}")]
    InvalidArgument {
        /// Device name.
        device: String,
        /// What was wrong.
        what: String,
    },
}

impl Error for LinkError {
    fn kind(&self) -> ErrorKind {
        match self {
            LinkError::Io { source, .. } => match source.kind() {
                io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => ErrorKind::Timeout,
                _ => ErrorKind::Disconnected,
            },
            LinkError::Timeout { .. } => ErrorKind::Timeout,
            LinkError::Protocol { .. } => ErrorKind::Protocol,
            LinkError::Rejected { .. } => ErrorKind::Rejected,
            LinkError::InvalidArgument { .. } => ErrorKind::InvalidArgument,
        }
    }
}

/// Read what `port` has into `chunk`, waiting at most one of its own timeouts: `Ok(0)` when
/// nothing came (a timeout, a would-block or an interrupted read), the end of the stream an
/// [`io::ErrorKind::UnexpectedEof`] error (an unplugged device).
pub fn read_available(port: &mut impl Read, chunk: &mut [u8]) -> io::Result<usize> {
    match port.read(chunk) {
        Ok(0) => Err(io::Error::new(
            io::ErrorKind::UnexpectedEof,
            "end of stream",
        )),
        Ok(n) => Ok(n),
        Err(e)
            if matches!(
                e.kind(),
                io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        Err(e) => Err(e),
    }
}

/// Write `command` and a LF in one write, and flush.
pub fn write_line(port: &mut impl Write, command: &str) -> io::Result<()> {
    let mut line = Vec::with_capacity(command.len() + 1);
    line.extend_from_slice(command.as_bytes());
    line.push(b'\n');
    port.write_all(&line)?;
    port.flush()
}

/// Open the serial device `path` at `baud` (8N1) with reads that time out after
/// `read_timeout`, the way every byte-stream driver here wants its port.
pub fn open_serial(
    path: &str,
    baud: u32,
    read_timeout: Duration,
) -> Result<Box<dyn serialport::SerialPort>, LinkError> {
    serialport::new(path, baud)
        .timeout(read_timeout)
        .open()
        .map_err(|e| LinkError::Io {
            device: path.to_owned(),
            context: "opening the serial port".into(),
            source: e.into(),
        })
}

/// Longest line a line-oriented device may send, in bytes; longer is a protocol error.
pub const MAX_LINE: usize = 4096;

/// A line-oriented link: commands out terminated by `\n`, replies in split at `\n` (a
/// trailing `\r` is dropped). Bytes after a line stay buffered for the next one.
#[derive(Debug)]
pub struct LineLink<P> {
    port: P,
    device: String,
    buf: Vec<u8>,
    timeout: Duration,
}

impl<P: Read + Write> LineLink<P> {
    /// Wrap `port`; `timeout` bounds the wait for each reply line.
    pub fn new(port: P, device: impl Into<String>, timeout: Duration) -> LineLink<P> {
        LineLink {
            port,
            device: device.into(),
            buf: Vec::with_capacity(256),
            timeout,
        }
    }

    /// The device name used in errors.
    pub fn device(&self) -> &str {
        &self.device
    }

    /// The reply deadline.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// The port, e.g. to change its settings.
    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// Give the port back.
    pub fn into_port(self) -> P {
        self.port
    }

    /// Send one command line.
    pub fn send(&mut self, command: &str) -> Result<(), LinkError> {
        write_line(&mut self.port, command)
            .map_err(|source| self.io(format!("sending `{command}`"), source))
    }

    /// The next complete line, waiting at most the timeout; `command` names what the line
    /// answers, for errors.
    pub fn read_line(&mut self, command: &str) -> Result<String, LinkError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Some(line) = self.take_line(command)? {
                return Ok(line);
            }
            if Instant::now() >= deadline {
                return Err(LinkError::Timeout {
                    device: self.device.clone(),
                    command: command.to_owned(),
                    timeout: self.timeout,
                });
            }
            self.fill(command)?;
        }
    }

    /// A complete line already received, if any, without reading the port.
    pub fn take_line(&mut self, command: &str) -> Result<Option<String>, LinkError> {
        let Some(end) = self.buf.iter().position(|&b| b == b'\n') else {
            if self.buf.len() > MAX_LINE {
                let reply = String::from_utf8_lossy(&self.buf[..64]).into_owned();
                self.buf.clear();
                return Err(self.protocol(
                    command,
                    format!("line longer than {MAX_LINE} bytes: {reply}…"),
                ));
            }
            return Ok(None);
        };
        let mut line: Vec<u8> = self.buf.drain(..=end).collect();
        line.pop();
        if line.last() == Some(&b'\r') {
            line.pop();
        }
        match String::from_utf8(line) {
            Ok(s) => Ok(Some(s)),
            Err(e) => {
                let reply = String::from_utf8_lossy(e.as_bytes()).into_owned();
                Err(self.protocol(command, reply))
            }
        }
    }

    /// Read whatever the port has (at most one port timeout of waiting). Returns the number
    /// of bytes read; 0 means the port's own timeout passed with nothing.
    pub fn fill(&mut self, command: &str) -> Result<usize, LinkError> {
        let mut chunk = [0u8; 512];
        let n = read_available(&mut self.port, &mut chunk)
            .map_err(|e| self.io(format!("waiting for the reply to `{command}`"), e))?;
        self.buf.extend_from_slice(&chunk[..n]);
        Ok(n)
    }

    /// Send `command` and return its one-line reply.
    pub fn query(&mut self, command: &str) -> Result<String, LinkError> {
        self.send(command)?;
        self.read_line(command)
    }

    pub(crate) fn io(&self, context: String, source: io::Error) -> LinkError {
        LinkError::Io {
            device: self.device.clone(),
            context,
            source,
        }
    }

    pub(crate) fn protocol(&self, command: &str, reply: String) -> LinkError {
        LinkError::Protocol {
            device: self.device.clone(),
            command: command.to_owned(),
            reply,
        }
    }
}

//! A loopback TCP port for the virtual SCPI generator (the raw SCPI socket of LAN
//! instruments, normally port 5025): accepts one client at a time and, like an instrument,
//! accepts the next one when it hangs up.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

/// A listening socket that behaves as one byte stream: reads and writes would block until a
/// client is connected.
#[derive(Debug)]
pub struct TcpEndpoint {
    listener: TcpListener,
    client: Option<TcpStream>,
    /// Clients accepted so far.
    pub connections: u64,
}

impl TcpEndpoint {
    /// Listen on `addr` (use a loopback address).
    pub fn bind(addr: SocketAddr) -> io::Result<TcpEndpoint> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        Ok(TcpEndpoint {
            listener,
            client: None,
            connections: 0,
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    fn client(&mut self) -> io::Result<&mut TcpStream> {
        if self.client.is_none() {
            let (stream, _) = self.listener.accept()?;
            stream.set_nonblocking(true)?;
            stream.set_nodelay(true)?;
            self.connections += 1;
            self.client = Some(stream);
        }
        self.client
            .as_mut()
            .ok_or_else(|| io::ErrorKind::WouldBlock.into())
    }
}

impl Read for TcpEndpoint {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self.client()?.read(buf) {
            Ok(0) => {
                // The client hung up: wait for the next one.
                self.client = None;
                Err(io::ErrorKind::WouldBlock.into())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::ConnectionReset | io::ErrorKind::BrokenPipe
                ) =>
            {
                self.client = None;
                Err(io::ErrorKind::WouldBlock.into())
            }
            other => other,
        }
    }
}

impl Write for TcpEndpoint {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self.client()?.write(buf) {
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::ConnectionReset | io::ErrorKind::BrokenPipe
                ) =>
            {
                self.client = None;
                // What the departed client did not read is gone with it.
                Ok(buf.len())
            }
            other => other,
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.client {
            Some(c) => c.flush(),
            None => Ok(()),
        }
    }
}

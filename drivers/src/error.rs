//! Error kinds shared by every device, so the daemon can react to a failure (reconnect, make
//! the drive safe, abort) without knowing which driver produced it.

use std::fmt;

/// What went wrong with a device, independent of the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The device is gone: port closed, cable pulled, socket reset, plant stopped.
    Disconnected,
    /// The device did not answer within its deadline.
    Timeout,
    /// The device answered, but not in the protocol we expect (bad frame, bad reply).
    Protocol,
    /// The device refused a command or reported an error of its own.
    Rejected,
    /// The caller asked for something outside the device's range (amplitude, rate, pattern).
    InvalidArgument,
    /// Anything else.
    Other,
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            ErrorKind::Disconnected => "device disconnected",
            ErrorKind::Timeout => "device timed out",
            ErrorKind::Protocol => "protocol error",
            ErrorKind::Rejected => "command rejected by the device",
            ErrorKind::InvalidArgument => "invalid argument",
            ErrorKind::Other => "device error",
        };
        f.write_str(s)
    }
}

/// Implemented by every driver's error type.
pub trait Error: std::error::Error + Send + Sync + 'static {
    /// The driver-independent kind of this error.
    fn kind(&self) -> ErrorKind;
}

impl Error for std::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

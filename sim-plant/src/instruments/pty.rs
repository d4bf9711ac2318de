//! Pseudo-terminal pairs for the virtual instruments: the instrument keeps the master side,
//! the client opens the slave's path as it would open `/dev/ttyUSB0`, optionally through a
//! symlink at a configured path.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serialport::{SerialPort, TTYPort};

/// One pseudo-terminal: the master side for the instrument, the slave's path for the client.
#[derive(Debug)]
pub struct Pty {
    /// The instrument's side; reads return at once when there is nothing to read.
    pub master: TTYPort,
    /// Kept open so the pair stays valid while clients come and go.
    _slave: TTYPort,
    path: String,
    link: Option<PathBuf>,
}

impl Pty {
    /// Open a pair; with `link`, also create a symlink there pointing at the slave (an
    /// existing symlink is replaced; any other file is an error).
    pub fn open(link: Option<&Path>) -> io::Result<Pty> {
        // The pair takes no lock on the slave, so a client can open it exclusively.
        let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
        master
            .set_timeout(Duration::ZERO)
            .map_err(io::Error::from)?;
        let path = slave
            .name()
            .ok_or_else(|| io::Error::other("pseudo-terminal without a name"))?;
        if let Some(link) = link {
            match std::fs::symlink_metadata(link) {
                Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
                Ok(_) => {
                    return Err(io::Error::new(
                        io::ErrorKind::AlreadyExists,
                        format!("{} exists and is not a symlink", link.display()),
                    ))
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
            std::os::unix::fs::symlink(&path, link)?;
        }
        Ok(Pty {
            master,
            _slave: slave,
            path,
            link: link.map(Path::to_path_buf),
        })
    }

    /// The path a client opens: the symlink if one was made, else the slave device.
    pub fn path(&self) -> String {
        self.link
            .as_ref()
            .map_or_else(|| self.path.clone(), |l| l.display().to_string())
    }

    /// The slave device itself (`/dev/pts/N`).
    pub fn device(&self) -> &str {
        &self.path
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        if let Some(link) = &self.link {
            let _ = std::fs::remove_file(link);
        }
    }
}

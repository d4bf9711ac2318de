//! The control socket's file: bound with mode 0600 from the start (in a private directory,
//! then linked into place), never replacing anything but a dead daemon's socket, and removed
//! at the end only if it is still ours.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The control socket, bound: created with mode 0600 from the start (bound in a private
/// directory, then moved into place), and removed at shutdown only if it is still ours.
#[derive(Debug)]
pub struct Listener {
    pub(super) listener: std::os::unix::net::UnixListener,
    path: PathBuf,
    /// Device and inode of the socket we created.
    identity: (u64, u64),
}

fn file_identity(meta: &std::fs::Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (meta.dev(), meta.ino())
}

impl Listener {
    /// Bind `path`. An existing socket that answers belongs to another daemon: refused. One
    /// that does not answer is a leftover of a killed run: replaced. Anything else at `path`
    /// (a file, a directory) is refused and left as it is.
    pub fn bind(path: &Path) -> Result<Listener> {
        use std::os::unix::fs::FileTypeExt;
        match std::fs::symlink_metadata(path) {
            Ok(meta) if meta.file_type().is_socket() => {
                match std::os::unix::net::UnixStream::connect(path) {
                    Ok(_) => anyhow::bail!(
                        "{} is in use by another running shakerd (it answers); choose another \
                         --socket",
                        path.display()
                    ),
                    // Nobody listens: a leftover of a killed run.
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                        std::fs::remove_file(path).with_context(|| {
                            format!("removing the stale socket {}", path.display())
                        })?;
                    }
                    // Not ours to judge (another user's socket, a full backlog): leave it.
                    Err(e) => anyhow::bail!(
                        "{} is a socket that may be in use ({e}); refusing to replace it: \
                         choose another --socket",
                        path.display()
                    ),
                }
            }
            Ok(meta) => anyhow::bail!(
                "{} exists and is not a socket (it is a {}); refusing to replace it: choose \
                 another --socket",
                path.display(),
                if meta.is_dir() { "directory" } else { "file" }
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(e).with_context(|| format!("checking {}", path.display()));
            }
        }
        // Bind inside a directory only we can enter, set the mode, then move the socket to
        // its name: it is never reachable with the umask's permissions.
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let private = tempfile_dir(&parent)?;
        let tmp = private.join("s");
        let bound = (|| -> Result<Listener> {
            let listener = std::os::unix::net::UnixListener::bind(&tmp)
                .with_context(|| format!("binding {}", path.display()))?;
            std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o600))
                .with_context(|| format!("chmod 0600 {}", tmp.display()))?;
            // A link fails if anything appeared at `path` meanwhile (a rename would replace it).
            std::fs::hard_link(&tmp, path)
                .with_context(|| format!("moving the socket to {}", path.display()))?;
            let meta = std::fs::symlink_metadata(path)
                .with_context(|| format!("checking {}", path.display()))?;
            Ok(Listener {
                listener,
                path: path.to_path_buf(),
                identity: file_identity(&meta),
            })
        })();
        let _ = std::fs::remove_file(&tmp);
        let _ = std::fs::remove_dir(&private);
        bound
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Remove the socket file if it is still the one we bound (not a newer daemon's).
    fn remove(&self) {
        if let Ok(meta) = std::fs::symlink_metadata(&self.path) {
            if file_identity(&meta) == self.identity {
                let _ = std::fs::remove_file(&self.path);
            }
        }
    }
}

impl Drop for Listener {
    fn drop(&mut self) {
        self.remove();
    }
}

/// A new directory of mode 0700 in `parent`, named for this process.
fn tempfile_dir(parent: &Path) -> Result<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    for k in 0..100u32 {
        let dir = parent.join(format!(".shakerd-sock-{}-{k}", std::process::id()));
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("creating {}", dir.display()));
            }
        }
    }
    anyhow::bail!("no free private directory name in {}", parent.display())
}

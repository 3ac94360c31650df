//! The run-directory lock. `auvctl run`, `auvctl sim` and `auvctl exp` hold an exclusive
//! `flock(2)` on [`LOCK_FILE`] in their output directory for as long as they run, so that a
//! second run on the same directory — started at the same instant, or with `--force` into a
//! live run — is refused at once and changes nothing. The kernel drops the lock when the
//! holder exits, however it exits (a SIGKILL too), so a lock is never stale. The file stays
//! (removing it would let two runs lock two different files of the same name) and holds the
//! holder's pid and command line for the refusal message; it does not make a directory
//! "non-empty".

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{self, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The lock file's name in a run or experiment directory.
pub const LOCK_FILE: &str = ".auvmpc.lock";

/// Why a directory could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another run holds it.
    #[error(
        "{}: in use by another run ({holder}); wait for it to finish, or choose another output directory",
        dir.display()
    )]
    Busy {
        /// The directory.
        dir: PathBuf,
        /// Who holds it: `pid N: command line`, as the holder wrote it.
        holder: String,
    },
    /// A command that reads a finished run was pointed at a live one.
    #[error("{}: a run is still going on in it ({holder}); wait until it has finished", dir.display())]
    Live {
        /// The directory.
        dir: PathBuf,
        /// Who holds it.
        holder: String,
    },
    /// A new run's output directory holds files, and `--force` was not given.
    #[error("{}: the output directory is not empty; choose a new one or pass --force", dir.display())]
    NotEmpty {
        /// The directory.
        dir: PathBuf,
    },
    /// The lock file is not one this user can trust: a symbolic link, not a regular file, or
    /// another user's.
    #[error("{}: {why}; refusing to use it as this run's lock (remove it if it is not another user's live run)", path.display())]
    Unsafe {
        /// The lock file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// The directory or its lock file could not be created or locked.
    #[error("{}: cannot lock it: {source}", path.display())]
    Io {
        /// The lock file (or the directory).
        path: PathBuf,
        /// Why.
        #[source]
        source: io::Error,
    },
}

impl LockError {
    /// The exit code ([`crate::exit`]): a directory that is not free is a refusal (2); one
    /// that cannot be created or locked, a failure (1).
    pub fn exit(&self) -> crate::exit::Exit {
        match self {
            LockError::Io { .. } => crate::exit::Exit::Failed,
            _ => crate::exit::Exit::Usage,
        }
    }
}

/// An exclusive lock on a directory, held until dropped.
#[derive(Debug)]
pub struct DirLock {
    _file: File,
}

/// Opens `dir/.auvmpc.lock`, creating `dir` and the file (exclusively, mode 0600) if missing.
/// A lock file that is a symbolic link, not a regular file, or another user's is refused: in a
/// directory others can write to, a link planted there would have a run write its pid over the
/// file it points to, and a lock another user can open is a lock they can hold.
fn open_lock_file(dir: &Path) -> Result<(File, PathBuf), LockError> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
    std::fs::create_dir_all(dir).map_err(|source| LockError::Io { path: dir.to_path_buf(), source })?;
    let path = dir.join(LOCK_FILE);
    let io = |source: io::Error| LockError::Io { path: path.clone(), source };
    // Never follow a link; never block on a FIFO planted under the name.
    let no_follow = (nix::fcntl::OFlag::O_NOFOLLOW | nix::fcntl::OFlag::O_NONBLOCK).bits();
    let mut created = false;
    let file = loop {
        match OpenOptions::new().read(true).write(true).custom_flags(no_follow).open(&path) {
            Ok(file) => break file,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) if e.raw_os_error() == Some(nix::errno::Errno::ELOOP as i32) => {
                return Err(LockError::Unsafe { path, why: "is a symbolic link".into() });
            }
            Err(e) => return Err(io(e)),
        }
        match OpenOptions::new().read(true).write(true).create_new(true).mode(0o600).custom_flags(no_follow).open(&path)
        {
            Ok(file) => {
                created = true;
                break file;
            }
            // Another run created it in between: open that one.
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(io(e)),
        }
    };
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(LockError::Unsafe { path, why: "is not a regular file".into() });
    }
    if meta.uid() != nix::unistd::getuid().as_raw() {
        return Err(LockError::Unsafe { path, why: format!("belongs to another user (uid {})", meta.uid()) });
    }
    if !created && meta.permissions().mode() & 0o077 != 0 {
        // A lock file of an earlier auvmpc (mode 0644): ours, made private.
        file.set_permissions(std::fs::Permissions::from_mode(0o600)).map_err(io)?;
    }
    Ok((file, path))
}

/// What the holder wrote into the lock file. A holder that has just taken the lock may not
/// have written yet: wait a little for it.
fn read_holder(file: &mut File) -> String {
    for _ in 0..20 {
        let mut text = String::new();
        if file.rewind().is_ok() && file.read_to_string(&mut text).is_ok() && !text.trim().is_empty() {
            return text.trim().lines().collect::<Vec<_>>().join(": ");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    "pid unknown".to_owned()
}

impl DirLock {
    /// Creates `dir` if needed and locks it; [`LockError::Busy`] at once if another run holds it.
    pub fn acquire(dir: &Path) -> Result<Self, LockError> {
        let (mut file, path) = open_lock_file(dir)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(LockError::Busy { dir: dir.to_path_buf(), holder: read_holder(&mut file) });
            }
            Err(TryLockError::Error(source)) => return Err(LockError::Io { path, source }),
        }
        let command: Vec<String> = std::env::args().collect();
        let stamp = format!("pid {}\n{}\n", std::process::id(), command.join(" "));
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(stamp.as_bytes()))
            .map_err(|source| LockError::Io { path, source })?;
        Ok(Self { _file: file })
    }
}

impl DirLock {
    /// Claims `dir` as a new run's output directory: refuses it, writing nothing — not even the
    /// directory or its lock file — if another run holds it ([`LockError::Busy`]) or, without
    /// `force`, if it holds any file but the lock ([`LockError::NotEmpty`]); then creates and
    /// locks it. Every refusal of a run is decided before its first write, so a refused run
    /// leaves the directory as it was; the one exception is a run that starts writing into
    /// `dir` between the check and the lock (then its lock file is left behind, empty-handed).
    pub fn claim(dir: &Path, force: bool) -> Result<Self, LockError> {
        if let Some(holder) = holder(dir) {
            return Err(LockError::Busy { dir: dir.to_path_buf(), holder });
        }
        let emptiness = |dir: &Path| match is_empty_but_lock(dir) {
            Ok(false) if !force => Err(LockError::NotEmpty { dir: dir.to_path_buf() }),
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(LockError::Io { path: dir.to_path_buf(), source: e }),
            _ => Ok(()),
        };
        emptiness(dir)?;
        let lock = Self::acquire(dir)?;
        // Again under the lock: a run that wrote into it meanwhile is not overwritten.
        emptiness(dir).map(|()| lock)
    }
}

/// The holder of `dir`'s lock, if a run holds it now (for commands that read a run and must
/// not read a live one). A directory without a lock file is not held.
pub fn holder(dir: &Path) -> Option<String> {
    use std::os::unix::fs::OpenOptionsExt;
    let no_follow = (nix::fcntl::OFlag::O_NOFOLLOW | nix::fcntl::OFlag::O_NONBLOCK).bits();
    let mut file = OpenOptions::new().read(true).custom_flags(no_follow).open(dir.join(LOCK_FILE)).ok()?;
    match file.try_lock_shared() {
        Ok(()) => {
            let _ = file.unlock();
            None
        }
        Err(TryLockError::WouldBlock) => Some(read_holder(&mut file)),
        Err(TryLockError::Error(_)) => None,
    }
}

/// [`LockError::Live`] if a run holds `dir` now: for commands that read a finished run.
pub fn ensure_finished(dir: &Path) -> Result<(), LockError> {
    match holder(dir) {
        Some(holder) => Err(LockError::Live { dir: dir.to_path_buf(), holder }),
        None => Ok(()),
    }
}

/// True if `dir` holds nothing but (possibly) its lock file.
pub fn is_empty_but_lock(dir: &Path) -> io::Result<bool> {
    for entry in std::fs::read_dir(dir)? {
        if entry?.file_name() != LOCK_FILE {
            return Ok(false);
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_with_the_holder_and_the_lock_goes_with_its_holder() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let first = DirLock::acquire(&run).unwrap();
        assert!(is_empty_but_lock(&run).unwrap());
        let refused = DirLock::acquire(&run).unwrap_err();
        let message = refused.to_string();
        assert!(message.contains(&format!("pid {}", std::process::id())), "{message}");
        assert!(holder(&run).is_some());
        drop(first);
        assert_eq!(holder(&run), None);
        let _again = DirLock::acquire(&run).unwrap();
        std::fs::write(run.join("x"), "").unwrap();
        assert!(!is_empty_but_lock(&run).unwrap());
    }
}

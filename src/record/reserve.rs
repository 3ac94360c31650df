//! Room kept for the last words of a process: a file of [`RESERVE_BYTES`] that a process
//! of the loop (and the supervisor) writes into `logs/` when it starts and removes when a write
//! fails for want of space, so that the line saying why it stops — and the supervisor's event
//! that it stopped — still fit on a full disk (without it, every log of a run that filled its
//! disk was empty and its events ended without the exit).
//!
//! One reserve per process, held in a process-wide slot as the signal flags are
//! ([`crate::signals`]): the exit path that needs it ([`crate::cli::exit_with`]) is far from
//! the loop that set it up.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The room kept: 16 KiB, about eighty log lines or events — what a process says as it stops
/// (each process writes one a loop, so more would cost an experiment's thousands of loops).
pub const RESERVE_BYTES: usize = 16 << 10;

static HELD: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Writes the reserve at `path` (real bytes: the file system accounts for them as they are
/// written, delayed allocation included, so no fsync — which costs milliseconds a loop on a
/// loaded disk) and holds it for this process, replacing (and removing) one held before. A
/// reserve that cannot be written is not an error of the run: the run goes on without one.
pub fn hold(path: &Path) {
    let written = std::fs::File::create(path).and_then(|mut f| f.write_all(&[0u8; RESERVE_BYTES]));
    let mut held = HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(old) = held.take() {
        let _ = std::fs::remove_file(old);
    }
    match written {
        Ok(()) => *held = Some(path.to_path_buf()),
        Err(_) => {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Removes the reserve (to make room, or at a normal end); true if there was one.
pub fn release() -> bool {
    let taken = HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
    taken.is_some_and(|path| std::fs::remove_file(path).is_ok())
}

/// Whether `error`, or a cause of it, is a full disk (ENOSPC, EDQUOT).
pub fn is_disk_full(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if let Some(io) = e.downcast_ref::<std::io::Error>()
            && matches!(io.raw_os_error(), Some(28 | 122))
        {
            return true;
        }
        if let Some(file) = e.downcast_ref::<super::FileError>()
            && matches!(file.source.raw_os_error(), Some(28 | 122))
        {
            return true;
        }
        cause = e.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reserve_takes_its_room_and_gives_it_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".reserve");
        hold(&path);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), RESERVE_BYTES as u64);
        assert!(release());
        assert!(!path.exists());
        assert!(!release(), "released once");
        let full = crate::record::file_error("x")(std::io::Error::from_raw_os_error(28));
        assert!(is_disk_full(&full));
        assert!(!is_disk_full(&crate::record::file_error("x")(std::io::Error::from_raw_os_error(13))));
    }
}

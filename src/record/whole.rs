//! A file written in whole records: the writers of `trajectory.csv`, `timing.csv` and
//! `run.log` flush after every record, and each flush here appends the record at once or not
//! at all, so that a reader never meets half a row, whatever the disk does (a full disk
//! mid-run cut `trajectory.csv` in the middle of a row).

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::Path;

/// Writes `bytes` to `path` so that a reader meets the old file, or none, or the whole new one,
/// never part of it: into `path` with the extension `tmp`, then renamed over `path` (atomic
/// on POSIX within one directory). For files that other processes poll for, e.g. a run's
/// `config/iceoryx2.toml` (a reader that found it half-written could not parse it).
pub fn write_whole(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(tmp, path)
}

/// Buffers what is written and appends it on [`Write::flush`]: on success the record is on
/// disk whole; on a failure (a full disk) the part that was written is cut off again
/// (`ftruncate`, which needs no space) and the error returned. The buffer keeps its capacity,
/// so a loop that writes records of a steady size allocates nothing after its first.
#[derive(Debug)]
pub struct WholeRecords {
    file: File,
    buffer: Vec<u8>,
    /// Bytes of whole records in the file.
    committed: u64,
}

impl WholeRecords {
    /// Appends to `file` from its current end.
    pub fn new(mut file: File) -> io::Result<Self> {
        let committed = file.seek(SeekFrom::End(0))?;
        Ok(Self { file, buffer: Vec::with_capacity(1 << 10), committed })
    }

    /// Bytes of whole records in the file.
    pub fn committed(&self) -> u64 {
        self.committed
    }
}

impl Write for WholeRecords {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        self.buffer.extend_from_slice(bytes);
        Ok(bytes.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let written = self.file.write_all(&self.buffer);
        let length = self.buffer.len() as u64;
        self.buffer.clear();
        match written {
            Ok(()) => {
                self.committed += length;
                Ok(())
            }
            Err(e) => {
                // Best effort: the write's own error is the one to report.
                let _ = self.file.set_len(self.committed);
                let _ = self.file.seek(SeekFrom::Start(self.committed));
                Err(e)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_reach_the_file_whole_on_flush_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rows.csv");
        let mut out = WholeRecords::new(File::create(&path).unwrap()).unwrap();
        write!(out, "a,b").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"", "nothing before the flush");
        writeln!(out, ",c").unwrap();
        out.flush().unwrap();
        writeln!(out, "1,2,3").unwrap();
        out.flush().unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b,c\n1,2,3\n");
        assert_eq!(out.committed(), 12);
    }

    /// On a full device (`/dev/full` answers every write with ENOSPC) the flush fails with the
    /// device's error and nothing counts as written.
    #[test]
    fn a_failed_flush_returns_the_error_and_commits_nothing() {
        let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else { return };
        let mut out = WholeRecords { file: full, buffer: Vec::new(), committed: 0 };
        writeln!(out, "a row").unwrap();
        let error = out.flush().unwrap_err();
        assert_eq!(error.raw_os_error(), Some(28), "{error}");
        assert_eq!(out.committed(), 0);
        assert!(out.buffer.is_empty(), "the failed record is dropped, not retried into the next");
    }
}

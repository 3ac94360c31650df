//! The link's per-run credential (`DIR/link.key`): made by `auvctl run --link-listen`, read by
//! `auvctl join --link-key FILE` and by each side's `auv-link`.
//!
//! It is one line, `ROLE:SECRET`, with SECRET 256 bits from the OS's random source as 64
//! lowercase hex digits: the format of Zenoh's user/password dictionary (`transport.auth.usrpwd
//! .dictionary_file`), so that the listening `auv-link` hands Zenoh the file as it is and the
//! secret never passes through a command line (which every user reads in `/proc/*/cmdline`) or
//! another file. ROLE is Zenoh's user name, the subject of the listening side's access control
//! ([`ROLE_CONTROLLER`]: a far controller's topics only).
//!
//! The file is created exclusively with mode 0600 and without following a link, and a key
//! file is read only when it is a regular file of this user that nobody else may read.

use super::PipelineError;
use crate::record::file_error;
use std::io::{Read, Write};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The key file's name in the run directory.
pub const KEY_FILE: &str = "link.key";

/// The role of a controller joining over the link: it may publish only its commands and its
/// status (the listening side's access control).
pub const ROLE_CONTROLLER: &str = "controller";

/// Bytes of secret: 256 bits (the issue asks for ≥ 128).
const SECRET_BYTES: usize = 32;

/// The file's exact length: `controller:` + 64 hex digits + a newline.
const KEY_FILE_LEN: usize = ROLE_CONTROLLER.len() + 1 + 2 * SECRET_BYTES + 1;

/// A credential: the role (Zenoh's user) and the secret (its password). The secret is never
/// printed: `Debug` hides it.
#[derive(Clone, PartialEq, Eq)]
pub struct LinkKey {
    role: String,
    secret: String,
}

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LinkKey {{ role: {}, secret: … }}", self.role)
    }
}

impl LinkKey {
    /// A new controller credential from the OS's random source (`/dev/urandom`: the kernel's
    /// CSPRNG, read directly so that no RNG crate's feature or seeding is in the way).
    pub fn generate() -> Result<Self, PipelineError> {
        let mut bytes = [0u8; SECRET_BYTES];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .map_err(|e| PipelineError::Process(format!("cannot read /dev/urandom for the link's key: {e}")))?;
        let secret = bytes.iter().map(|b| format!("{b:02x}")).collect();
        Ok(Self { role: ROLE_CONTROLLER.to_owned(), secret })
    }

    /// The role: Zenoh's user name.
    pub fn role(&self) -> &str {
        &self.role
    }

    /// The secret: Zenoh's password (for the connecting side's configuration only).
    pub fn secret(&self) -> &str {
        &self.secret
    }

    /// The file's text.
    fn to_line(&self) -> String {
        format!("{}:{}\n", self.role, self.secret)
    }

    /// Writes the key into `dir/link.key`: created exclusively (an existing file or link there
    /// is an error, never followed), mode 0600 from the start.
    pub fn write_new(&self, dir: &Path) -> Result<PathBuf, PipelineError> {
        let path = dir.join(KEY_FILE);
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .custom_flags(nix::libc::O_NOFOLLOW)
            .open(&path)
            .map_err(file_error(&path))?;
        // The mode is also the umask's: set it exactly.
        file.set_permissions(std::fs::Permissions::from_mode(0o600)).map_err(file_error(&path))?;
        file.write_all(self.to_line().as_bytes()).map_err(file_error(&path))?;
        file.sync_all().map_err(file_error(&path))?;
        Ok(path)
    }

    /// Reads the key file `path` (`flag` names where it was given), refusing — as a usage
    /// error, with the fix — a missing or unreadable file, a link or anything but a regular
    /// file, another user's file, one that group or others may read or write, and one that is
    /// not exactly a key.
    pub fn read(path: &Path, flag: &str) -> Result<Self, PipelineError> {
        let usage = |what: String| PipelineError::Usage(format!("{flag} {}: {what}", path.display()));
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(nix::libc::O_NOFOLLOW | nix::libc::O_NONBLOCK)
            .open(path)
            .map_err(|e| match e.raw_os_error() {
                Some(nix::libc::ELOOP) => usage("is a symbolic link; give the key file itself".into()),
                _ => usage(format!(
                    "cannot be read ({e}); give the `{KEY_FILE}` that `auvctl run --link-listen` wrote in its run directory"
                )),
            })?;
        let meta = file.metadata().map_err(|e| usage(format!("cannot be read ({e})")))?;
        if !meta.is_file() {
            return Err(usage("is not a regular file".into()));
        }
        let me = nix::unistd::geteuid().as_raw();
        if meta.uid() != me {
            return Err(usage(format!(
                "belongs to uid {}, not to this user (uid {me}): copy it, then `chmod 600` the copy",
                meta.uid()
            )));
        }
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(usage(format!(
                "is open to others (mode {mode:03o}): whoever reads it can command the loop; `chmod 600 {}`",
                path.display()
            )));
        }
        if meta.len() != KEY_FILE_LEN as u64 {
            return Err(usage(format!(
                "is {} bytes, not a link key ({KEY_FILE_LEN} bytes: `{ROLE_CONTROLLER}:` and 64 hex digits)",
                meta.len()
            )));
        }
        let mut text = String::new();
        Read::by_ref(&mut file)
            .take(KEY_FILE_LEN as u64 + 1)
            .read_to_string(&mut text)
            .map_err(|e| usage(format!("cannot be read as text ({e})")))?;
        Self::parse(&text).ok_or_else(|| usage(format!("is not a link key (`{ROLE_CONTROLLER}:` and 64 hex digits)")))
    }

    /// The key in `text` (one line), if it is one.
    fn parse(text: &str) -> Option<Self> {
        let line = text.strip_suffix('\n')?;
        let (role, secret) = line.split_once(':')?;
        let hex = secret.len() == 2 * SECRET_BYTES && secret.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'));
        (role == ROLE_CONTROLLER && hex).then(|| Self { role: role.to_owned(), secret: secret.to_owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_is_256_random_bits_written_once_owner_only_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let key = LinkKey::generate().unwrap();
        assert_ne!(key, LinkKey::generate().unwrap(), "two keys differ");
        let path = key.write_new(dir.path()).unwrap();
        let meta = std::fs::metadata(&path).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        assert_eq!(meta.len(), KEY_FILE_LEN as u64);
        assert_eq!(LinkKey::read(&path, "--link-key").unwrap(), key);
        assert!(!format!("{key:?}").contains(key.secret()), "Debug hides the secret");
        assert!(key.write_new(dir.path()).is_err(), "never overwritten");
    }

    #[test]
    fn key_files_open_to_others_of_the_wrong_size_or_links_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = LinkKey::generate().unwrap().write_new(dir.path()).unwrap();
        let refusal = |p: &Path| match LinkKey::read(p, "--link-key") {
            Err(PipelineError::Usage(m)) => m,
            other => panic!("{other:?}"),
        };
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(refusal(&path).contains("chmod 600"), "{}", refusal(&path));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&path, &link).unwrap();
        assert!(refusal(&link).contains("symbolic link"));
        let short = dir.path().join("short");
        std::fs::write(&short, "controller:abc\n").unwrap();
        std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(refusal(&short).contains("is 15 bytes"));
        let upper = dir.path().join("upper");
        std::fs::write(&upper, format!("controller:{}\n", "A".repeat(64))).unwrap();
        std::fs::set_permissions(&upper, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(refusal(&upper).contains("not a link key"));
        assert!(refusal(&dir.path().join("missing")).contains("cannot be read"));
        assert!(refusal(dir.path()).contains("not a regular file") || refusal(dir.path()).contains("cannot be read"));
    }
}

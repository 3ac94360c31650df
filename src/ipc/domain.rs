//! A run's own iceoryx2 domain: a short name from which every process derives the same
//! iceoryx2 prefix and root path, so that runs and tests never see each other's services.
//!
//! The roots live in a per-user runtime directory ([`runtime_dir`]): `$XDG_RUNTIME_DIR/auvmpc`
//! when that variable names a directory of this user with mode 0700 (as systemd makes it)
//! and the socket paths fit in it, else [`fallback_runtime_dir`] (`/dev/shm/auv-<uid>`, on
//! tmpfs, or `/tmp/auvmpc-<uid>` where there is no `/dev/shm`). It is created with mode 0700,
//! and one that belongs to another user or is open to group or others is refused: two
//! users' runs never share a directory, and nobody else can read or remove a run's files.

use super::IpcError;
use iceoryx2::prelude::{FileName, Path as IoxPath, SemanticString};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// A domain as a run plan writes it: its name and root.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct DomainInFile {
    name: String,
    root: PathBuf,
}

impl TryFrom<DomainInFile> for Domain {
    type Error = IpcError;
    fn try_from(d: DomainInFile) -> Result<Self, IpcError> {
        Domain::with_root(&d.name, d.root)
    }
}

impl From<Domain> for DomainInFile {
    fn from(d: Domain) -> Self {
        DomainInFile { name: d.name, root: d.root }
    }
}

/// The domain of one run.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "DomainInFile", into = "DomainInFile")]
pub struct Domain {
    name: String,
    /// `<runtime dir>/<name>/`, or the root a run directory names.
    root: PathBuf,
}

/// Longest runtime directory (bytes) that keeps every listener socket path within the
/// 108-byte `sun_path`: a socket is `<root><prefix><id ≤ 39 digits>.event` plus the NUL,
/// with root = `<dir>/<name>/` and prefix = `auv_<name>_`, names up to [`Domain::MAX_NAME`].
pub const MAX_RUNTIME_DIR: usize = 108 - 1 - 39 - ".event".len() - 2 * Domain::MAX_NAME - "//auv__".len();

/// This user's id.
pub fn user_id() -> u32 {
    nix::unistd::getuid().as_raw()
}

/// The per-user directory under which every domain's root lives: `$XDG_RUNTIME_DIR/auvmpc`
/// if `$XDG_RUNTIME_DIR` is an existing directory owned by this user with no group or other
/// permissions and short enough ([`MAX_RUNTIME_DIR`]), else [`fallback_runtime_dir`]. Nothing
/// is created here (see [`Domain::iceoryx_config`]).
pub fn runtime_dir() -> PathBuf {
    let uid = user_id();
    if let Some(xdg) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        let candidate = xdg.join("auvmpc");
        let private = std::fs::symlink_metadata(&xdg)
            .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0);
        if xdg.is_absolute() && private && candidate.as_os_str().len() <= MAX_RUNTIME_DIR {
            return candidate;
        }
    }
    fallback_runtime_dir(uid)
}

/// The runtime directory of user `uid` without a usable `$XDG_RUNTIME_DIR`: `/dev/shm/auv-<uid>`
/// where `/dev/shm` exists — tmpfs, where iceoryx2's shared memory already lives, because
/// iceoryx2 fsyncs the files it writes under its root (~130 per loop): on a disk file system
/// they cost ~4 ms each under load, on tmpfs nothing (experiment 1 took 62.7 s in `/tmp` on ext4
/// and 9.7 s on tmpfs at the same load) — else `/tmp/auvmpc-<uid>`. The name is short so that
/// any uid fits [`MAX_RUNTIME_DIR`].
pub fn fallback_runtime_dir(uid: u32) -> PathBuf {
    if Path::new("/dev/shm").is_dir() {
        PathBuf::from(format!("/dev/shm/auv-{uid}"))
    } else {
        PathBuf::from(format!("/tmp/auvmpc-{uid}"))
    }
}

/// Makes sure `dir` is a directory of this user that nobody else can enter: creates it
/// (mode 0700) if it is missing and `create`, and refuses one owned by another user, open to
/// group or others, or a symbolic link.
pub fn ensure_private_dir(dir: &Path, create: bool) -> Result<(), IpcError> {
    let refuse = |problem: String| IpcError::RuntimeDir { dir: dir.to_path_buf(), problem };
    if create {
        match std::fs::DirBuilder::new().mode(0o700).create(dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(refuse(format!("cannot create it ({e})"))),
        }
    }
    let meta = std::fs::symlink_metadata(dir).map_err(|e| refuse(format!("cannot read it ({e})")))?;
    let uid = user_id();
    if !meta.is_dir() {
        return Err(refuse("is not a directory (or is a symbolic link); remove it".into()));
    }
    if meta.uid() != uid {
        let advice = if create {
            "auvmpc never uses another user's directory: remove it (as its owner or root), \
             or set XDG_RUNTIME_DIR to a directory of yours with mode 0700"
        } else {
            "the run is another user's, and only that user can attach to it"
        };
        return Err(refuse(format!("belongs to uid {}, not to you (uid {uid}); {advice}", meta.uid())));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(refuse(format!("has mode {mode:o}, open to group or others; run `chmod 700 {}`", dir.display())));
    }
    Ok(())
}

impl Domain {
    /// Longest accepted name: the listener socket path (root + prefix + a 40-character hash +
    /// `.event`) must fit in the 108-byte `sun_path`.
    pub const MAX_NAME: usize = 16;

    /// A domain named `name` (1–16 of `a-z 0-9 -`), rooted in this user's [`runtime_dir`].
    pub fn new(name: &str) -> Result<Self, IpcError> {
        Self::check_name(name)?;
        Ok(Self { name: name.to_owned(), root: runtime_dir().join(name).join("") })
    }

    /// A domain named `name` with the root `root` (as a run's `config/iceoryx2.toml` gives it).
    pub fn with_root(name: &str, root: PathBuf) -> Result<Self, IpcError> {
        Self::check_name(name)?;
        Ok(Self { name: name.to_owned(), root: root.join("") })
    }

    fn check_name(name: &str) -> Result<(), IpcError> {
        let valid = !name.is_empty()
            && name.len() <= Self::MAX_NAME
            && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if valid { Ok(()) } else { Err(IpcError::BadDomain(name.to_owned())) }
    }

    /// A fresh name from the process id, the time and a counter: `r` + 8 hex digits.
    pub fn unique() -> Self {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos = crate::clock::wall().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let mix = u64::from(std::process::id()).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (nanos as u64).rotate_left(17)
            ^ COUNTER.fetch_add(1, Ordering::Relaxed).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        let name = format!("r{:08x}", (mix ^ (mix >> 32)) as u32);
        Self { root: runtime_dir().join(&name).join(""), name }
    }

    /// The name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// iceoryx2's file-name prefix for this domain (`auv_<name>_`).
    pub fn prefix(&self) -> String {
        format!("auv_{}_", self.name.replace('-', "_"))
    }

    /// iceoryx2's root path for this domain (`<runtime dir>/<name>/`).
    pub fn root_path(&self) -> PathBuf {
        self.root.clone()
    }

    /// The iceoryx2 configuration every process of the run uses. First makes sure the root's
    /// parent — this user's [`runtime_dir`] — exists with mode 0700 (see
    /// [`ensure_private_dir`]); a root elsewhere (from a run directory) must already be in
    /// such a directory.
    pub fn iceoryx_config(&self) -> Result<iceoryx2::config::Config, IpcError> {
        let base = self.root.parent().unwrap_or(Path::new("/"));
        ensure_private_dir(base, base == runtime_dir())?;
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = FileName::new(self.prefix().as_bytes())
            .map_err(|e| IpcError::setup(format!("prefix of domain {}", self.name), e))?;
        let root = self.root_path();
        let root = IoxPath::new(root.to_string_lossy().as_bytes())
            .map_err(|e| IpcError::setup(format!("root path of domain {}", self.name), e))?;
        config.global.set_root_path(&root);
        Ok(config)
    }

    /// The same settings as an `iceoryx2.toml` for iceoryx2's own `iox2` tools.
    pub fn iceoryx_toml(&self) -> String {
        format!(
            "# iceoryx2 settings of auvmpc domain {name}: run `iox2 ...` from the directory holding\n\
             # config/iceoryx2.toml to inspect this run's nodes and services.\n\
             [global]\nroot-path = \"{root}\"\nprefix = \"{prefix}\"\n",
            name = self.name,
            root = self.root_path().display(),
            prefix = self.prefix()
        )
    }

    /// Nodes of this domain that are (or may be) alive; an unreadable domain counts as one,
    /// so that nobody removes the files of a run it cannot see into.
    pub fn live_nodes(&self) -> usize {
        use iceoryx2::prelude::{CallbackProgression, NodeState, ipc};
        let Ok(config) = self.iceoryx_config() else { return 1 };
        let mut alive = 0;
        let listed = iceoryx2::node::Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Alive(_) | NodeState::Inaccessible(_) | NodeState::Undefined(_) = state {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        if listed.is_err() { alive.max(1) } else { alive }
    }

    /// Removes this domain's files: the root directory and this user's `/dev/shm/<prefix>*`,
    /// which include the `…_node.0_10_0.global_mgmt` segment iceoryx2 creates once per domain
    /// and never removes itself. Call it only once every process of the run has exited:
    /// removing the files of a live run corrupts it.
    pub fn remove_files(&self) -> std::io::Result<()> {
        let root = self.root_path();
        if root.exists() {
            std::fs::remove_dir_all(&root)?;
        }
        remove_shared_memory(&self.prefix());
        Ok(())
    }
}

/// Where iceoryx2 keeps shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

impl Domain {
    /// Makes this user's shared memory of the domain owner-only (0600): iceoryx2 0.10 creates
    /// its `…_node.0_10_0.global_mgmt` segment for every user on purpose (`enable_global_access`,
    /// mode 0666; its services' segments are 0600), so another user could overwrite it and make
    /// this domain's node creation fail. Called right after each node of the domain is created;
    /// between iceoryx2's chmod to 0666 and this one there is a window of microseconds in which
    /// another user could open the segment — closing it would take a change in iceoryx2.
    /// Returns the files it made private.
    pub fn protect_shared_memory(&self) -> Vec<PathBuf> {
        use std::os::unix::fs::PermissionsExt;
        let (uid, prefix) = (user_id(), self.prefix());
        let mut protected = Vec::new();
        for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
            let open = entry.metadata().is_ok_and(|m| m.uid() == uid && m.permissions().mode() & 0o077 != 0);
            if open && entry.file_name().to_string_lossy().starts_with(&prefix) {
                let path = entry.path();
                if std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).is_ok() {
                    protected.push(path);
                }
            }
        }
        protected
    }
}

/// Removes this user's files in [`SHM_DIR`] whose names start with `prefix` (another user's
/// are left alone, even when run as root).
fn remove_shared_memory(prefix: &str) {
    let uid = user_id();
    for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
        let mine = entry.metadata().is_ok_and(|m| m.uid() == uid);
        if mine && entry.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The domain prefix of an `auv_…` file of [`SHM_DIR`]: `auv_<name>_` is followed by a
/// 40-hex-digit hash and `_`.
pub fn shm_prefix(file_name: &str) -> Option<&str> {
    let rest = file_name.strip_prefix("auv_")?;
    let bytes = rest.as_bytes();
    // The first `_<40 hex>_` after the name ends the prefix.
    (0..bytes.len()).find_map(|i| {
        let hash = bytes.get(i + 1..i + 41)?;
        (bytes[i] == b'_' && bytes.get(i + 41) == Some(&b'_') && hash.iter().all(u8::is_ascii_hexdigit))
            .then(|| &file_name[..4 + i + 1])
    })
}

/// Removes the `global_mgmt` segments that dead domains of this user left in [`SHM_DIR`]
/// without a root directory: iceoryx2 creates that segment before the domain's root, so a
/// node that could not be created (e.g. in a directory it may not write) leaves it behind,
/// and nothing else ever removes it. Only a prefix whose files there are nothing but
/// `*.global_mgmt`, all older than `stale_after`, and whose domain has no root under `roots`
/// is removed: a live domain always has its root and its services' segments. Returns the
/// prefixes removed.
pub fn remove_orphaned_shared_memory(roots: &[PathBuf], stale_after: std::time::Duration) -> Vec<String> {
    use std::collections::{BTreeMap, BTreeSet};
    let uid = user_id();
    let mut claimed = BTreeSet::new();
    for root in roots {
        for entry in std::fs::read_dir(root).into_iter().flatten().flatten() {
            if let Ok(domain) = Domain::new(&entry.file_name().to_string_lossy()) {
                claimed.insert(domain.prefix());
            }
        }
    }
    // prefix → every file of it is an old global_mgmt segment of this user
    let mut orphans: BTreeMap<String, bool> = BTreeMap::new();
    for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(prefix) = shm_prefix(&name) else { continue };
        if claimed.contains(prefix) {
            continue;
        }
        let orphan = entry.metadata().is_ok_and(|meta| {
            let old = meta.modified().ok().and_then(|t| t.elapsed().ok()).is_some_and(|age| age >= stale_after);
            meta.uid() == uid && old && name.ends_with(".global_mgmt")
        });
        *orphans.entry(prefix.to_owned()).or_insert(true) &= orphan;
    }
    let removed: Vec<String> = orphans.into_iter().filter(|(_, orphan)| *orphan).map(|(p, _)| p).collect();
    for prefix in &removed {
        remove_shared_memory(prefix);
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked_and_unique_names_differ() {
        assert!(Domain::new("run-1").is_ok());
        for bad in ["", "Run", "a/b", "seventeen-chars-x"] {
            assert!(Domain::new(bad).is_err(), "{bad:?}");
        }
        let a = Domain::unique();
        let b = Domain::unique();
        assert_ne!(a, b);
        assert_eq!(Domain::new(a.name()).unwrap(), a);
        assert!(a.iceoryx_config().is_ok());
    }

    #[test]
    fn every_socket_path_fits_in_sun_path() {
        let longest = format!("{}/{}/", "d".repeat(MAX_RUNTIME_DIR), "n".repeat(Domain::MAX_NAME));
        let domain = Domain::with_root(&"n".repeat(Domain::MAX_NAME), PathBuf::from(longest)).unwrap();
        let socket = format!("{}{}{}.event", domain.root_path().display(), domain.prefix(), "9".repeat(39));
        assert_eq!(socket.len() + 1, 108, "{socket}");
        for fallback in [format!("/dev/shm/auv-{}", u32::MAX), format!("/tmp/auvmpc-{}", u32::MAX)] {
            assert!(fallback.len() <= MAX_RUNTIME_DIR, "{fallback}");
        }
        assert!(fallback_runtime_dir(u32::MAX).as_os_str().len() <= MAX_RUNTIME_DIR);
        assert!(runtime_dir().as_os_str().len() <= MAX_RUNTIME_DIR);
    }

    #[test]
    fn the_runtime_directory_is_private_and_others_are_refused() {
        let dir = runtime_dir();
        ensure_private_dir(&dir, true).unwrap();
        let meta = std::fs::metadata(&dir).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o700);
        assert_eq!(meta.uid(), user_id());
        let tmp = std::env::temp_dir().join(format!("auvmpc-unit-{}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o750)).unwrap();
        let refused = ensure_private_dir(&tmp, true).unwrap_err().to_string();
        assert!(refused.contains("mode 750") && refused.contains("chmod 700"), "{refused}");
        let link = tmp.with_extension("link");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        assert!(ensure_private_dir(&link, true).unwrap_err().to_string().contains("symbolic link"));
        std::fs::remove_file(&link).unwrap();
        std::fs::remove_dir(&tmp).unwrap();
    }

    #[test]
    fn shared_memory_names_give_their_domain_prefix() {
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        assert_eq!(shm_prefix(&format!("auv_rc014fe56_{hash}_node.0_10_0.global_mgmt")), Some("auv_rc014fe56_"));
        assert_eq!(shm_prefix(&format!("auv_run_1_{hash}_1743019805717111056664086184910.data")), Some("auv_run_1_"));
        assert_eq!(shm_prefix("iox2_abc"), None);
        assert_eq!(shm_prefix("auv_short_1234_x"), None);
    }
}

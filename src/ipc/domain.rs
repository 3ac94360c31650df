//! A run's own iceoryx2 domain: a short name from which every process derives the same
//! iceoryx2 prefix and root path, so that runs and tests never see each other's services.

use super::IpcError;
use iceoryx2::prelude::{FileName, Path as IoxPath, SemanticString};
use std::path::PathBuf;

/// The domain of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    name: String,
}

impl Domain {
    /// Longest accepted name: the listener socket path (root + prefix + a 40-character hash +
    /// `.event`) must fit in the 108-byte `sun_path`.
    pub const MAX_NAME: usize = 16;

    /// A domain named `name` (1–16 of `a-z 0-9 -`).
    pub fn new(name: &str) -> Result<Self, IpcError> {
        let valid = !name.is_empty()
            && name.len() <= Self::MAX_NAME
            && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if !valid {
            return Err(IpcError::BadDomain(name.to_owned()));
        }
        Ok(Self { name: name.to_owned() })
    }

    /// A fresh name from the process id, the time and a counter: `r` + 8 hex digits.
    pub fn unique() -> Self {
        use std::sync::atomic::{AtomicU64, Ordering};
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let mix = u64::from(std::process::id()).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (nanos as u64).rotate_left(17)
            ^ COUNTER.fetch_add(1, Ordering::Relaxed).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        Self { name: format!("r{:08x}", (mix ^ (mix >> 32)) as u32) }
    }

    /// The name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// iceoryx2's file-name prefix for this domain (`auv_<name>_`).
    pub fn prefix(&self) -> String {
        format!("auv_{}_", self.name.replace('-', "_"))
    }

    /// iceoryx2's root path for this domain (`/tmp/auvmpc/<name>/`).
    pub fn root_path(&self) -> PathBuf {
        PathBuf::from(format!("/tmp/auvmpc/{}/", self.name))
    }

    /// The iceoryx2 configuration every process of the run uses.
    pub fn iceoryx_config(&self) -> Result<iceoryx2::config::Config, IpcError> {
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

    /// Removes this domain's files (the root directory and `/dev/shm/<prefix>*`). Call it only
    /// once every process of the run has exited: removing the files of a live run corrupts it.
    pub fn remove_files(&self) -> std::io::Result<()> {
        let root = self.root_path();
        if root.exists() {
            std::fs::remove_dir_all(&root)?;
        }
        let prefix = self.prefix();
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        Ok(())
    }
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
        assert!(Domain::new(a.name()).is_ok());
        assert!(a.iceoryx_config().is_ok());
    }
}

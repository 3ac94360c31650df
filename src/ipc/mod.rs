//! Inter-process communication over iceoryx2: the sample layouts ([`samples`]), the services
//! with their pinned QoS and ports ([`services`]), the per-run domain ([`domain`]), who sent a sample
//! ([`senders`]) and the rules for waiting on a WaitSet ([`waiting`]).

pub mod domain;
pub mod samples;
pub mod senders;
pub mod services;
pub mod waiting;

pub use domain::{Domain, runtime_dir};
pub use samples::{
    Command, CommandHeader, ControlRequest, ControlResponse, ControllerEntry, Estimate, HOST_LEN, LAYOUT_VERSION,
    MAX_CONTROLLERS, NodeStatus, PLAN_TEXT_CAPACITY, PlanText, PlantState, Rejection, Sender, Supervisor, SwitchEvent,
    host_bytes, host_text,
};
pub use services::{Inbox, Outbox, Reader, Services, Topic};
pub use waiting::{Cadence, Pace, Pending, RunningTimeout, SPIN_WINDOW, SpinWindow, Waiter, Waiting, Woke};

/// A failure of the transport.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// Creating a node, service or port failed.
    #[error("iceoryx2: {what}: {source}")]
    Setup {
        /// What was being set up.
        what: String,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Sending, receiving or waiting failed.
    #[error("iceoryx2: {what}: {source}")]
    Runtime {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A domain name outside `[a-z0-9-]{1,16}`.
    #[error("domain name `{0}` must be 1–16 characters of a-z, 0-9 and -")]
    BadDomain(String),
    /// The per-user runtime directory (or a run's root) cannot be used.
    #[error("iceoryx2 runtime directory {}: {problem}", dir.display())]
    RuntimeDir {
        /// The directory.
        dir: std::path::PathBuf,
        /// What is wrong with it and how to fix it.
        problem: String,
    },
}

impl IpcError {
    pub(crate) fn setup(what: String, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Setup { what, source: Box::new(source) }
    }

    pub(crate) fn runtime(what: String, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Runtime { what, source: Box::new(source) }
    }
}

//! Waiting for samples: the WaitSet every process sleeps on, and the rules for what ends a
//! wait.
//!
//! A wait ends when an attached listener fires, when its timeout passes, or when a signal
//! interrupts it. Only a stopping signal (see [`crate::signals`]) makes it report
//! [`Woke::Terminate`]; any other interruption (SIGUSR1, SIGCONT after a pause) is reported as
//! [`Woke::Events`], and the caller drains its inboxes and waits again.

use super::IpcError;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder, ipc};
use iceoryx2::waitset::{WaitSet, WaitSetGuard};
use std::time::{Duration, Instant};

/// The longest single block: a stopping signal that lands between the flag check and the
/// `epoll_wait` call (and so interrupts nothing) is seen within this.
pub const MAX_SLICE: Duration = Duration::from_millis(100);

/// How a process waits for its next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Waiting {
    /// Sleep on the WaitSet until a listener fires (the default; no CPU while idle).
    #[default]
    Block,
    /// Poll without sleeping (transport benchmarks only: each process burns a core).
    Spin,
}

impl Waiting {
    /// The timeout to give the WaitSet: `timeout` when blocking, zero when spinning.
    pub fn timeout(self, timeout: Duration) -> Duration {
        match self {
            Waiting::Block => timeout,
            Waiting::Spin => Duration::ZERO,
        }
    }
}

/// What a bounded wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke {
    /// An attachment fired, the timeout passed, or a signal that is not a stop arrived.
    Events,
    /// SIGINT, SIGTERM or SIGHUP: flush and exit.
    Terminate,
}

fn stop_requested() -> Woke {
    if crate::signals::termination().is_some() { Woke::Terminate } else { Woke::Events }
}

/// A WaitSet that leaves signals to [`crate::signals`].
pub fn new_waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::setup("WaitSet".into(), e))
}

/// Attaches `listener` to `waitset`.
pub fn attach<'w, 'a>(
    waitset: &'w WaitSet<ipc::Service>,
    listener: &'a Listener<ipc::Service>,
) -> Result<WaitSetGuard<'w, 'a, ipc::Service>, IpcError> {
    waitset.attach_notification(listener).map_err(|e| IpcError::setup("attaching a listener".into(), e))
}

/// Blocks on `waitset` for at most `timeout` (capped at [`MAX_SLICE`]; no busy polling); the
/// caller drains its inboxes either way.
pub fn wait(waitset: &WaitSet<ipc::Service>, timeout: Duration) -> Result<Woke, IpcError> {
    if stop_requested() == Woke::Terminate {
        return Ok(Woke::Terminate);
    }
    // Every result but an error means "look at the inboxes and the flags": the events were
    // handled, the time passed, or a signal interrupted the wait (WaitSetRunResult::Interrupt).
    waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout.min(MAX_SLICE))
        .map_err(|e| IpcError::runtime("waiting on the WaitSet".into(), e))?;
    Ok(stop_requested())
}

/// Sleeps until `until` in slices of at most `slice`, calling `between` after each; returns
/// [`Woke::Terminate`] as soon as a stopping signal arrives or `between` returns true. A plain
/// sleep, not the WaitSet: its timeouts have epoll's 1 ms granularity, too coarse for
/// millisecond periods. A signal that cuts a slice short only shortens it.
pub fn sleep_until(
    node: &iceoryx2::node::Node<ipc::Service>,
    until: Instant,
    slice: Duration,
    mut between: impl FnMut() -> Result<bool, IpcError>,
) -> Result<Woke, IpcError> {
    loop {
        if stop_requested() == Woke::Terminate {
            return Ok(Woke::Terminate);
        }
        let now = crate::clock::now();
        if now >= until {
            return Ok(Woke::Events);
        }
        // With signal handling disabled the only failure is an interruption by a signal.
        let _ = node.wait((until - now).min(slice));
        if between()? {
            return Ok(Woke::Terminate);
        }
    }
}

/// A timeout that counts only the time this process was running: a pause (SIGSTOP, Ctrl-Z of
/// the job, a stalled virtual machine) does not use it up. The owner checks it at least every
/// [`MAX_SLICE`] (every [`wait`] returns within that), so a longer gap between two checks is a
/// pause, and only [`MAX_SLICE`] of it counts.
#[derive(Debug, Clone, Copy)]
pub struct RunningTimeout {
    left: Duration,
    last: Instant,
}

/// A gap between two checks longer than this is a pause.
const PAUSE_GAP: Duration = Duration::from_millis(400);

impl RunningTimeout {
    /// A timeout of `limit` from now.
    pub fn new(limit: Duration) -> Self {
        Self { left: limit, last: crate::clock::now() }
    }

    /// The running time left (zero once expired).
    pub fn remaining(&mut self) -> Duration {
        let now = crate::clock::now();
        let gap = now - self.last;
        self.last = now;
        let counted = if gap > PAUSE_GAP { MAX_SLICE } else { gap };
        self.left = self.left.saturating_sub(counted);
        self.left
    }

    /// True once the running time is used up.
    pub fn expired(&mut self) -> bool {
        self.remaining().is_zero()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_running_timeout_does_not_count_a_pause() {
        let mut t = RunningTimeout::new(Duration::from_millis(300));
        std::thread::sleep(Duration::from_millis(50));
        let left = t.remaining();
        assert!(left <= Duration::from_millis(250), "{left:?}");
        // A gap longer than PAUSE_GAP is a pause: only MAX_SLICE of it counts.
        std::thread::sleep(PAUSE_GAP + Duration::from_millis(50));
        let after_pause = t.remaining();
        assert_eq!(left - after_pause, MAX_SLICE);
        // A short gap counts in full: 200 ms is more than the ≤ 150 ms left.
        t.last -= Duration::from_millis(200);
        assert!(t.expired());
    }
}

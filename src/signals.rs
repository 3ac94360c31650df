//! The signals every auvmpc process owns, in one place.
//!
//! iceoryx2's own handling of SIGINT/SIGTERM is switched off (every node and WaitSet is built
//! with `SignalHandlingMode::Disabled`), so that one set of flags, set by handlers installed
//! here, decides what a signal means:
//!
//! | signal | meaning |
//! |---|---|
//! | SIGINT, SIGTERM, SIGHUP | stop: finish or abandon the current tick, flush every file, log why, exit |
//! | SIGUSR1 | write the `.hgrm`/`.hlog` latency files now, and go on |
//! | SIGSTOP/SIGTSTP, SIGCONT | the kernel pauses and resumes the process; the loops carry on |
//!
//! Any handled signal interrupts a blocking wait (`epoll_wait` returns EINTR, which iceoryx2
//! reports as `WaitSetRunResult::Interrupt`; SIGCONT after a stop does the same). An
//! interrupted wait is *not* a stop: the loops look at these flags and wait again.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

struct Flags {
    /// The number of the last stopping signal (0: none).
    terminate: Arc<AtomicUsize>,
    /// Set by SIGUSR1, cleared by [`take_dump_request`].
    dump: Arc<AtomicBool>,
}

static FLAGS: OnceLock<Flags> = OnceLock::new();
/// Serializes [`install`], so that handlers are registered once.
static INSTALLING: Mutex<()> = Mutex::new(());

/// The signals that stop a process.
pub const STOPPING: [i32; 3] = [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP];

/// Installs the handlers (once per process; later calls do nothing).
///
/// # Errors
/// If the operating system refuses a handler.
pub fn install() -> std::io::Result<()> {
    let _installing = INSTALLING.lock().unwrap_or_else(PoisonError::into_inner);
    if FLAGS.get().is_some() {
        return Ok(());
    }
    let flags = Flags { terminate: Arc::new(AtomicUsize::new(0)), dump: Arc::new(AtomicBool::new(false)) };
    for signal in STOPPING {
        signal_hook::flag::register_usize(signal, Arc::clone(&flags.terminate), signal as usize)?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&flags.dump))?;
    // Cannot fail: the lock is held and FLAGS was empty.
    let _ = FLAGS.set(flags);
    Ok(())
}

/// The stopping signal received, if any (e.g. `Some("SIGTERM")`).
pub fn termination() -> Option<&'static str> {
    let number = FLAGS.get()?.terminate.load(Ordering::Relaxed);
    (number != 0).then(|| name(number as i32))
}

/// True once after each SIGUSR1.
pub fn take_dump_request() -> bool {
    FLAGS.get().is_some_and(|f| f.dump.swap(false, Ordering::Relaxed))
}

/// A signal's name for messages.
pub fn name(signal: i32) -> &'static str {
    use signal_hook::consts::*;
    match signal {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        SIGHUP => "SIGHUP",
        SIGKILL => "SIGKILL",
        SIGQUIT => "SIGQUIT",
        SIGABRT => "SIGABRT",
        SIGSEGV => "SIGSEGV",
        SIGBUS => "SIGBUS",
        SIGFPE => "SIGFPE",
        SIGILL => "SIGILL",
        SIGPIPE => "SIGPIPE",
        SIGALRM => "SIGALRM",
        SIGUSR1 => "SIGUSR1",
        SIGUSR2 => "SIGUSR2",
        SIGSTOP => "SIGSTOP",
        SIGTSTP => "SIGTSTP",
        SIGCONT => "SIGCONT",
        _ => "a signal",
    }
}

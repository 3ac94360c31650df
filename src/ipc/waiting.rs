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

/// How a process waits for its next sample (`--wait`; it travels in the run plan).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Waiting {
    /// Sleep on the WaitSet until a listener fires: no CPU while idle, one wake-up (~40 µs on
    /// this VM) per hop.
    Block,
    /// Poll without sleeping (transport benchmarks only: each process burns a core, and three
    /// on two cores fight over them).
    Spin,
    /// Sleep until shortly before the next input is due, spin around its arrival for a
    /// bounded time ([`SpinWindow`]), then block: [`Pace`] decides (the lockstep default:
    /// see `plan::default_waiting`).
    Adaptive,
}

impl Waiting {
    /// Its name on the command line and in the plan.
    pub fn name(self) -> &'static str {
        match self {
            Waiting::Block => "block",
            Waiting::Spin => "spin",
            Waiting::Adaptive => "adaptive",
        }
    }
}

/// Where an adaptive waiter spins, relative to the instant its input is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpinWindow {
    /// Spinning starts this long before the input is due: it covers how late a sleep ends
    /// (timer slack and wake-up, ~60–100 µs here) and how early a sample can come.
    pub lead: Duration,
    /// Spinning stops this long after the input was due, and the waiter blocks: the most CPU
    /// one late input costs.
    pub budget: Duration,
}

/// The window every stage uses: 150 µs before the input is due to 300 µs after.
pub const SPIN_WINDOW: SpinWindow = SpinWindow { lead: Duration::from_micros(150), budget: Duration::from_micros(300) };

/// Gaps shorter than this before the spin window are slept precisely (a plain sleep), longer
/// ones on the WaitSet, whose timeouts have epoll's 1 ms granularity.
const PRECISE_SLEEP: Duration = Duration::from_millis(2);

/// The longest stretch of spinning [`Waiting::Spin`] does before it looks at its deadline
/// and the stop flags again.
const SPIN_SLICE: Duration = Duration::from_millis(1);

/// What a waiter does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Block on the WaitSet for at most this long (an input wakes it).
    Block(Duration),
    /// Sleep this long without watching the inputs: the spin window is near.
    Sleep(Duration),
    /// Poll the inputs for at most this long.
    Spin(Duration),
}

/// The adaptive waiter's state machine: when the next input is due and what to do until it
/// comes. Pure (the caller passes the clock), so its rules are tested without timing.
///
/// * Nothing expected: block.
/// * More than the window's lead before the input is due: sleep until the lead starts (on the
///   WaitSet if the gap is long, so an early input still wakes it).
/// * From the lead until the budget after the due instant: spin.
/// * Past the budget: give up on this input (counted in [`Pace::fallbacks`]) and block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pace {
    mode: Waiting,
    window: SpinWindow,
    due: Option<Instant>,
    fallbacks: u64,
}

impl Pace {
    /// A waiter in `mode` with `window`, expecting nothing yet.
    pub fn new(mode: Waiting, window: SpinWindow) -> Self {
        Self { mode, window, due: None, fallbacks: 0 }
    }

    /// The next input is due at `at`.
    pub fn expect(&mut self, at: Instant) {
        self.due = Some(at);
    }

    /// The input came: nothing is expected until the next [`Pace::expect`].
    pub fn arrived(&mut self) {
        self.due = None;
    }

    /// Inputs that did not come within the spin window, after which the waiter blocked.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// What to do at `now`, with `timeout` left of the caller's wait.
    pub fn next(&mut self, now: Instant, timeout: Duration) -> Action {
        match self.mode {
            Waiting::Block => Action::Block(timeout),
            Waiting::Spin => Action::Spin(timeout.min(SPIN_SLICE)),
            Waiting::Adaptive => self.adaptive(now, timeout),
        }
    }

    fn adaptive(&mut self, now: Instant, timeout: Duration) -> Action {
        let Some(due) = self.due else { return Action::Block(timeout) };
        let start = due.checked_sub(self.window.lead).unwrap_or(due);
        let end = due + self.window.budget;
        if now < start {
            let gap = start - now;
            return if gap > timeout {
                Action::Block(timeout)
            } else if gap >= PRECISE_SLEEP {
                // epoll rounds to whole milliseconds: wake a millisecond early at most.
                Action::Block(gap - Duration::from_millis(1))
            } else {
                Action::Sleep(gap)
            };
        }
        if now < end {
            return Action::Spin((end - now).min(timeout));
        }
        self.fallbacks += 1;
        self.due = None;
        Action::Block(timeout)
    }
}

/// When the next sample of a periodic stream is due on the realtime clock, from the ticks and
/// arrival instants of the samples seen so far: the earliest arrival relative to the tick grid
/// (the least-delayed sample), allowed to move later by [`Cadence::DRIFT_PER_PERIOD`] of a
/// period per tick so that a peer whose clock runs slow (a controller on another host) is
/// followed.
///
/// Why not "the last arrival plus a period": an arrival is late by the sender's wake-up and by
/// this stage's own (a timed wait overshot by 50–350 µs here), and a due instant taken
/// from a late arrival is late itself, so the next spin window starts after its sample came
/// and the waiter blocks (measured: the estimator's window opened 46 µs *after* x(k) at the
/// median). The tick grid of the plant's schedule does not move, so its lower envelope is the
/// instant to spin around.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cadence {
    period: Duration,
    /// The envelope's arrival instant for `.0`, the last tick seen.
    anchor: Option<(u64, Instant)>,
}

impl Cadence {
    /// How much later per tick, as a fraction of the period, the envelope may follow arrivals:
    /// 1e-4 (100 ppm) covers two hosts' oscillators (±50 ppm) with room.
    pub const DRIFT_PER_PERIOD: f64 = 1e-4;

    /// A cadence of `period`, nothing seen yet.
    pub fn new(period: Duration) -> Self {
        Self { period, anchor: None }
    }

    /// The sample of `tick` arrived at `at`.
    pub fn observe(&mut self, tick: u64, at: Instant) {
        let envelope = match self.anchor {
            Some((seen, was)) if tick > seen => {
                let ticks = u32::try_from(tick - seen).unwrap_or(u32::MAX);
                let relaxed = self.period.mul_f64(1.0 + Self::DRIFT_PER_PERIOD);
                was.checked_add(relaxed.saturating_mul(ticks)).map_or(at, |e| e.min(at))
            }
            // A repeated or older tick (a restarted stream): start over from it.
            _ => at,
        };
        self.anchor = Some((tick, envelope));
    }

    /// When the sample after the last one seen is due (`None` before any).
    pub fn next_due(&self) -> Option<Instant> {
        self.anchor.map(|(_, at)| at + self.period)
    }
}

/// An input a [`Waiter`] watches.
pub trait Pending {
    /// A sample is waiting (or the port failed, which its drain then reports).
    fn pending(&self) -> bool;
    /// Clears the wake-ups its listener holds, so that the WaitSet blocks until the next one.
    fn clear_wake_ups(&self) -> Result<(), IpcError>;
}

/// Waits on a WaitSet the way [`Pace`] says.
pub struct Waiter<'w> {
    waitset: &'w WaitSet<ipc::Service>,
    pace: Pace,
}

impl<'w> Waiter<'w> {
    /// A waiter on `waitset` (its listeners attached already) in `mode`.
    pub fn new(waitset: &'w WaitSet<ipc::Service>, mode: Waiting) -> Self {
        Self { waitset, pace: Pace::new(mode, SPIN_WINDOW) }
    }

    /// The next input is due at `at` (see [`Pace::expect`]).
    pub fn expect(&mut self, at: Instant) {
        self.pace.expect(at);
    }

    /// The input came (see [`Pace::arrived`]).
    pub fn arrived(&mut self) {
        self.pace.arrived();
    }

    /// Inputs that did not come within the spin window.
    pub fn fallbacks(&self) -> u64 {
        self.pace.fallbacks()
    }

    /// Waits at most `timeout` (capped at [`MAX_SLICE`]) until one of `inputs` has a sample;
    /// the caller takes its samples either way. `inputs` are all the inboxes whose listeners
    /// are attached to the WaitSet: this clears their wake-ups, so the caller reads them with
    /// `Inbox::take`.
    pub fn wait(&mut self, timeout: Duration, inputs: &[&dyn Pending]) -> Result<Woke, IpcError> {
        let until = crate::clock::now() + timeout.min(MAX_SLICE);
        loop {
            if stop_requested() == Woke::Terminate {
                return Ok(Woke::Terminate);
            }
            let now = crate::clock::now();
            if now >= until {
                return Ok(Woke::Events);
            }
            match self.pace.next(now, until - now) {
                Action::Block(d) => {
                    // The wake-ups of samples already taken would end the block at once. A
                    // sample that came before the clearing is seen here; one after it
                    // notifies again.
                    for input in inputs {
                        input.clear_wake_ups()?;
                    }
                    if inputs.iter().any(|i| i.pending()) {
                        return Ok(stop_requested());
                    }
                    return wait(self.waitset, d);
                }
                Action::Sleep(d) => std::thread::sleep(d),
                Action::Spin(d) => {
                    if spin(now + d, inputs) {
                        return Ok(stop_requested());
                    }
                }
            }
        }
    }
}

/// Polls `inputs` until one has a sample (true), a stop is requested (true) or `until`
/// passes (false).
fn spin(until: Instant, inputs: &[&dyn Pending]) -> bool {
    loop {
        if inputs.iter().any(|i| i.pending()) || crate::signals::termination().is_some() {
            return true;
        }
        if crate::clock::now() >= until {
            return false;
        }
        for _ in 0..SPINS_PER_POLL {
            std::hint::spin_loop();
        }
        // Three processes share two cores: a spinner that holds its core while the stage it
        // waits for is runnable on it would delay its own input (up to a time slice). Yielding
        // hands the core over at once, and costs one cheap syscall when nobody else wants it.
        std::thread::yield_now();
    }
}

/// `spin_loop` hints between two polls of the inputs (a poll reads shared memory; the hints
/// keep a spinning core from hammering it), before the yield.
const SPINS_PER_POLL: u32 = 16;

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

/// Ends this thread's timed sleeps as close to their deadlines as the kernel can: timer slack
/// of 1 ns instead of Linux's default 50 µs, which a sleep otherwise overshoots by (measured by
/// `scripts/bench_pipeline.sh`: a 1 ms sleep after 18 ms of idling ends 85 µs late at the median
/// with the default slack, 51 µs with 1 ns, in Python, whose own overhead is in both). On the
/// realtime clock the plant sleeps until each slot and an adaptive stage until a spin window
/// 150 µs ahead of its input, so the default slack would be a third of that lead. Best effort: a kernel that refuses leaves the default, which costs
/// accuracy, not correctness.
pub fn precise_timers() {
    if let Err(e) = nix::sys::prctl::set_timerslack(1) {
        tracing::warn!("could not lower the timer slack (sleeps end up to ~50 µs late): {e}");
    }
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

    const W: SpinWindow = SPIN_WINDOW;
    const LONG: Duration = Duration::from_millis(500);

    fn us(n: u64) -> Duration {
        Duration::from_micros(n)
    }

    #[test]
    fn block_and_spin_ignore_when_the_input_is_due() {
        let t0 = crate::clock::now();
        for due in [None, Some(t0), Some(t0 + Duration::from_millis(20))] {
            let mut block = Pace::new(Waiting::Block, W);
            let mut spin = Pace::new(Waiting::Spin, W);
            if let Some(at) = due {
                block.expect(at);
                spin.expect(at);
            }
            assert_eq!(block.next(t0, LONG), Action::Block(LONG));
            // Spinning forever, in slices that let the caller look at its stop flags.
            assert_eq!(spin.next(t0, LONG), Action::Spin(SPIN_SLICE));
            assert_eq!(spin.next(t0, us(10)), Action::Spin(us(10)));
        }
    }

    #[test]
    fn adaptive_sleeps_until_the_lead_spins_through_the_budget_then_blocks() {
        let t0 = crate::clock::now();
        let due = t0 + Duration::from_millis(20);
        let mut pace = Pace::new(Waiting::Adaptive, W);
        // Nothing expected: block for the whole timeout.
        assert_eq!(pace.next(t0, LONG), Action::Block(LONG));
        pace.expect(due);
        // Far from the window: on the WaitSet, waking 1 ms before the lead (epoll's grain).
        let gap = Duration::from_millis(20) - W.lead;
        assert_eq!(pace.next(t0, LONG), Action::Block(gap - Duration::from_millis(1)));
        // A shorter timeout than the gap wins.
        assert_eq!(pace.next(t0, us(100)), Action::Block(us(100)));
        // Close to the window: a precise sleep to the lead.
        let near = due - W.lead - us(700);
        assert_eq!(pace.next(near, LONG), Action::Sleep(us(700)));
        // In the window: spin until the budget after the due instant is used up.
        assert_eq!(pace.next(due - W.lead, LONG), Action::Spin(W.lead + W.budget));
        assert_eq!(pace.next(due, LONG), Action::Spin(W.budget));
        assert_eq!(pace.next(due, us(5)), Action::Spin(us(5)));
        assert_eq!(pace.fallbacks(), 0);
        // Past it: one fallback, then blocking until something is expected again.
        assert_eq!(pace.next(due + W.budget, LONG), Action::Block(LONG));
        assert_eq!(pace.fallbacks(), 1);
        assert_eq!(pace.next(due, LONG), Action::Block(LONG));
        assert_eq!(pace.fallbacks(), 1);
    }

    #[test]
    fn an_input_that_came_stops_the_spinning() {
        let t0 = crate::clock::now();
        let mut pace = Pace::new(Waiting::Adaptive, W);
        pace.expect(t0);
        assert!(matches!(pace.next(t0, LONG), Action::Spin(_)));
        pace.arrived();
        assert_eq!(pace.next(t0, LONG), Action::Block(LONG));
        assert_eq!(pace.fallbacks(), 0);
    }

    /// Follows the actions on a simulated clock for an input that never comes: the time spent
    /// spinning adds up to the window and no more, and the waiter then blocks for good.
    #[test]
    fn an_input_that_never_comes_costs_one_window_of_spinning() {
        let t0 = crate::clock::now();
        let mut pace = Pace::new(Waiting::Adaptive, W);
        pace.expect(t0 + Duration::from_millis(5));
        let (mut now, mut spun, mut blocks) = (t0, Duration::ZERO, 0);
        for _ in 0..1000 {
            match pace.next(now, Duration::from_millis(100)) {
                Action::Spin(d) => {
                    // A spin polls until its time is up; here in steps of at most 7 µs.
                    let step = d.min(us(7));
                    spun += step;
                    now += step;
                }
                Action::Sleep(d) => now += d,
                Action::Block(d) => {
                    blocks += 1;
                    now += d;
                }
            }
        }
        assert_eq!(spun, W.lead + W.budget);
        assert_eq!(pace.fallbacks(), 1);
        assert!(blocks > 900, "{blocks}");
    }

    #[test]
    fn a_cadence_follows_the_earliest_arrival_on_the_tick_grid() {
        let period = Duration::from_millis(20);
        let t0 = crate::clock::now();
        let grid = |k: u64| t0 + period * k as u32;
        let mut c = Cadence::new(period);
        assert_eq!(c.next_due(), None);
        // Tick 0 came 80 µs late, tick 1 10 µs late: tick 2 is due 10 µs after its slot.
        c.observe(0, grid(0) + us(80));
        assert_eq!(c.next_due(), Some(grid(1) + us(80)));
        c.observe(1, grid(1) + us(10));
        assert_eq!(c.next_due(), Some(grid(2) + us(10)));
        // A late arrival (a stall) moves the envelope by the drift allowance only.
        c.observe(2, grid(2) + us(900));
        let drift = period.mul_f64(Cadence::DRIFT_PER_PERIOD);
        assert_eq!(c.next_due(), Some(grid(3) + us(10) + drift));
        // Lost ticks: the grid holds across the gap.
        c.observe(6, grid(6) + us(500));
        assert_eq!(c.next_due(), Some(grid(7) + us(10) + drift * 5));
    }

    #[test]
    fn a_cadence_follows_a_peer_whose_clock_runs_slow_and_restarts_on_an_old_tick() {
        let period = Duration::from_millis(20);
        let t0 = crate::clock::now();
        let mut c = Cadence::new(period);
        // 50 ppm slow: every arrival 1 µs later on the grid than the one before.
        for k in 0..1000u32 {
            c.observe(u64::from(k), t0 + period * k + us(u64::from(k)));
        }
        let due = c.next_due().expect("seen");
        let next = t0 + period * 1000 + us(1000);
        assert!(due <= next && next - due < us(2), "{:?}", next - due);
        // A stream that starts over (tick 0 again) is followed from its new first sample.
        let later = t0 + Duration::from_secs(30);
        c.observe(0, later);
        assert_eq!(c.next_due(), Some(later + period));
    }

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

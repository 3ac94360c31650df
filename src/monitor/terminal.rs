//! The two faces of `auvctl monitor`: a ratatui screen on a terminal, or text snapshots
//! (for pipes, logs and CI).

use super::feed::{Ended, Flow, MonitorError, watch};
use super::{render, to_text};
use crate::ipc::Domain;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
use std::io::Write;
use std::time::Duration;

/// How often the screen is redrawn.
const REDRAW: Duration = Duration::from_millis(100);

/// Prints a `width` × `height` text snapshot to `out` every `interval`, and a last one at the end.
pub fn plain(
    domain: &Domain,
    interval: Duration,
    (width, height): (u16, u16),
    out: &mut impl Write,
) -> Result<Ended, MonitorError> {
    let mut failed = None;
    let ended = watch(domain, interval, |state| match writeln!(out, "{}", to_text(state, width, height)) {
        Ok(()) => Flow::Continue,
        Err(e) => {
            failed = Some(e);
            Flow::Stop
        }
    })?;
    // A closed pipe (`| head`) detaches quietly; other write errors are errors.
    match failed {
        Some(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(MonitorError::Terminal(e)),
        _ => Ok(ended),
    }
}

/// Draws the screen on this terminal until the loop ends or q, Esc or Ctrl-C; returns the
/// last screen as text too, so that it stays readable once the terminal is restored.
pub fn interactive(domain: &Domain, size: (u16, u16)) -> Result<(Ended, Option<String>), MonitorError> {
    let mut terminal = ratatui::try_init().map_err(MonitorError::Terminal)?;
    let mut last = None;
    let mut failed = None;
    let ended = watch(domain, REDRAW, |state| {
        last = Some(to_text(state, size.0, size.1));
        if let Err(e) = terminal.draw(|f| render(state, f.area(), f.buffer_mut())) {
            failed = Some(e);
            return Flow::Stop;
        }
        while event::poll(Duration::ZERO).unwrap_or(false) {
            if let Ok(Event::Key(key)) = event::read() {
                let ctrl_c = key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL);
                if ctrl_c || matches!(key.code, KeyCode::Char('q') | KeyCode::Esc) {
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    });
    ratatui::restore();
    match failed {
        Some(e) => Err(MonitorError::Terminal(e)),
        None => Ok((ended?, last)),
    }
}

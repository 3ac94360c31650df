//! `auvctl monitor`: a live, read-only view of a running loop.
//!
//! [`MonitorState`] folds the samples a monitor receives (plant state, estimate, node status,
//! commands, switches, the supervisor's order) into what the screen shows; [`render`] draws it
//! into a ratatui buffer. Neither touches a clock or the terminal, so the screen for given
//! samples is fixed (and tested against a fixed buffer). [`feed`] subscribes to a loop;
//! [`terminal`] shows it.

pub mod feed;
pub mod terminal;

use crate::ipc::{Command, CommandHeader, Estimate, NodeStatus, PlantState, Supervisor, SwitchEvent};
use crate::model::state_difference;
use crate::plan::ControllerKind;
use hdrhistogram::Histogram;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Table, Widget};
use std::collections::BTreeMap;

/// One controller as the monitor knows it.
#[derive(Debug, Clone)]
pub struct ControllerView {
    /// What it runs (a scheme, `noop`, `custom`), from its heartbeat or its commands.
    pub kind: Option<ControllerKind>,
    /// Its process id (0 until a heartbeat arrived).
    pub pid: u32,
    /// The last phase it reported ([`NodeStatus::RUNNING`], …).
    pub phase: u32,
    /// No heartbeat for longer than [`feed::SILENT_AFTER`]: dead or hung.
    pub silent: bool,
    /// The last tick it answered.
    pub last_tick: Option<u64>,
    /// Compute time of the commands seen since the monitor attached (ns).
    pub compute_ns: Histogram<u64>,
    /// The language of process `pid` (`rust`, `python`, …), once looked up ([`feed`] does).
    pub language: Option<(u32, String)>,
}

impl ControllerView {
    #[expect(clippy::expect_used, reason = "constant bounds that HdrHistogram accepts")]
    fn new() -> Self {
        Self {
            kind: None,
            pid: 0,
            phase: 0,
            silent: false,
            last_tick: None,
            compute_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static histogram bounds are valid"),
            language: None,
        }
    }
}

/// What the monitor shows: the latest of each sample, and what it has counted since it
/// attached.
#[derive(Debug, Clone, Default)]
pub struct MonitorState {
    /// The loop's iceoryx2 domain.
    pub domain: String,
    /// The latest plant state: x(k) at the start of tick k.
    pub state: Option<PlantState>,
    /// The latest estimate.
    pub estimate: Option<Estimate>,
    /// The plant sent its "finished" sample.
    pub finished: bool,
    /// The controller the supervisor last ordered active (orders are sent on changes only,
    /// so a monitor that attached later has none until the next one).
    pub ordered: Option<u32>,
    /// Every controller seen, by id.
    pub controllers: BTreeMap<u32, ControllerView>,
    /// The plant's own counts, from its heartbeat: deadline misses, rejected samples, loop
    /// latency p99 (ns).
    pub plant: Option<(u64, u64, u64)>,
    /// Ticks seen with τ held (no command applied), since the monitor attached.
    pub held_seen: u64,
    /// Switches seen, oldest first (the plant sends its last 16 to a late monitor with the
    /// next switch).
    pub switches: Vec<SwitchEvent>,
}

impl MonitorState {
    /// A state for the loop in `domain`, before any sample.
    pub fn new(domain: &str) -> Self {
        Self { domain: domain.to_owned(), ..Self::default() }
    }

    /// A plant state sample.
    pub fn on_state(&mut self, s: &PlantState) {
        if s.flags & PlantState::FINISHED != 0 {
            self.finished = true;
            return;
        }
        // applied_by = 0 after the first tick: τ(k−1) was held.
        if s.tick > 0 && s.applied_by == 0 && self.state.is_none_or(|p| p.tick < s.tick) {
            self.held_seen += 1;
        }
        self.state = Some(*s);
    }

    /// An estimate sample.
    pub fn on_estimate(&mut self, e: &Estimate) {
        self.estimate = Some(*e);
    }

    /// A heartbeat (a controller heard from is no longer silent).
    pub fn on_status(&mut self, s: &NodeStatus) {
        match s.role {
            NodeStatus::PLANT => self.plant = Some((s.misses, s.rejected, s.p99_ns)),
            NodeStatus::CONTROLLER => {
                let c = self.controllers.entry(s.id).or_insert_with(ControllerView::new);
                c.kind = ControllerKind::from_code(s.scheme);
                c.pid = s.pid;
                c.phase = s.phase;
                c.silent = false;
            }
            _ => {}
        }
    }

    /// Whether controller `id`'s process `pid` has no language noted yet.
    pub fn needs_language(&self, id: u32, pid: u32) -> bool {
        self.controllers.get(&id).is_some_and(|c| c.language.as_ref().is_none_or(|(p, _)| *p != pid))
    }

    /// Notes the language of controller `id`'s process `pid`.
    pub fn set_language(&mut self, id: u32, pid: u32, language: String) {
        if let Some(c) = self.controllers.get_mut(&id) {
            c.language = Some((pid, language));
        }
    }

    /// A controller's command.
    pub fn on_command(&mut self, header: &CommandHeader, c: &Command) {
        let view = self.controllers.entry(header.controller_id).or_insert_with(ControllerView::new);
        view.kind = view.kind.or(ControllerKind::from_code(c.scheme));
        view.last_tick = Some(view.last_tick.map_or(c.tick, |t| t.max(c.tick)));
        let _ = view.compute_ns.record(c.compute_ns.max(1));
    }

    /// A switch the plant made.
    pub fn on_switch(&mut self, s: &SwitchEvent) {
        if !self.switches.iter().any(|o| (o.tick, o.from, o.to) == (s.tick, s.from, s.to)) {
            self.switches.push(*s);
            self.switches.sort_by_key(|o| o.tick);
        }
    }

    /// The supervisor's order.
    pub fn on_supervisor(&mut self, s: &Supervisor) {
        self.ordered = Some(s.active_id);
    }

    /// The active controller: the one whose command the plant applied last, else the
    /// supervisor's latest order.
    pub fn active(&self) -> Option<u32> {
        self.state.map(|s| s.applied_by).filter(|&id| id != 0).or(self.ordered)
    }

    /// Marks controller `id` as not heard from for too long.
    pub fn mark_silent(&mut self, id: u32) {
        if let Some(c) = self.controllers.get_mut(&id) {
            c.silent = true;
        }
    }

    fn role(&self, id: u32, c: &ControllerView) -> &'static str {
        if c.phase >= NodeStatus::FINISHED {
            "exited"
        } else if c.silent {
            "silent"
        } else if self.active() == Some(id) {
            "active"
        } else if c.last_tick.is_none() {
            "starting"
        } else {
            "standby"
        }
    }
}

fn number(v: f64) -> String {
    if v.is_finite() { format!("{v:>9.3}") } else { format!("{:>9}", "–") }
}

fn micros(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// Draws `state` into `area` of `buf`: the header, x vs x̂ vs x_ref, the controllers with
/// their latency, the plant's counts and the switches.
pub fn render(state: &MonitorState, area: Rect, buf: &mut Buffer) {
    let [head, vehicle, controllers, switches] =
        Layout::vertical([Constraint::Length(2), Constraint::Length(7), Constraint::Min(4), Constraint::Length(4)])
            .areas(area);

    let (tick, time) =
        state.state.map_or(("–".to_owned(), "–".to_owned()), |s| (s.tick.to_string(), format!("{:.1} s", s.time)));
    let phase = if state.finished {
        "finished"
    } else if state.state.is_some() {
        "running"
    } else {
        "waiting for samples"
    };
    let plant = state.plant.map_or(" plant: no heartbeat yet".to_owned(), |(misses, rejected, p99)| {
        format!(" plant: missed ticks {misses} │ rejected samples {rejected} │ loop latency p99 {} µs", micros(p99))
    });
    let title = format!(" auvmpc monitor │ domain {} │ tick {tick} │ t {time} │ {phase}", state.domain);
    Paragraph::new(vec![Line::from(title), Line::from(plant)]).render(head, buf);

    // x, x̂ and x_ref: positions in the earth frame, velocities in the body frame.
    let header = Row::new(["", "x [m]", "y [m]", "ψ [rad]", "u [m/s]", "v [m/s]", "r [rad/s]"]);
    let widths = [
        Constraint::Length(14),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(10),
    ];
    let row = |name: &str, v: Option<[f64; 6]>| {
        let v = v.unwrap_or([f64::NAN; 6]);
        Row::new(std::iter::once(name.to_owned()).chain(v.iter().map(|x| number(*x))))
    };
    let truth = state.state.map(|s| s.state);
    let estimate = state.estimate.map(|e| e.estimate);
    let reference = state.estimate.map(|e| e.reference);
    let error = truth.zip(reference).map(|(x, r)| {
        let e = state_difference(&x.into(), &r.into());
        [e[0], e[1], e[2], e[3], e[4], e[5]]
    });
    let applied = state.state.map_or("–".to_owned(), |s| {
        let by = match (s.tick, s.applied_by) {
            (0, _) => "before the first tick".to_owned(),
            (_, 0) => "held: no command in time".to_owned(),
            (_, id) => format!("from controller {id}"),
        };
        let [x, y, n] = s.applied.map(|v| number(v).trim().to_owned());
        format!("X {x} N, Y {y} N, N {n} N·m ({by})")
    });
    let rows =
        vec![row("true x", truth), row("estimate x̂", estimate), row("reference", reference), row("x − x_ref", error)];
    let block = Block::bordered().title(" vehicle ").title_bottom(format!(" τ(k−1) {applied} "));
    Table::new(rows, widths).header(header).block(block).render(vehicle, buf);

    let mut rows = Vec::new();
    for (id, c) in &state.controllers {
        let scheme = c.kind.map_or("?", ControllerKind::name);
        // Another language than the supervisor's own is shown beside the scheme: `lmpc/py`.
        let scheme = match &c.language {
            Some((_, l)) if l != "rust" && l != "?" => format!("{scheme}/{}", l.chars().take(2).collect::<String>()),
            _ => scheme.to_owned(),
        };
        let last = c.last_tick.map_or("–".to_owned(), |t| t.to_string());
        let h = &c.compute_ns;
        let (p50, p99, max) = if h.is_empty() {
            ("–".to_owned(), "–".to_owned(), "–".to_owned())
        } else {
            (micros(h.value_at_quantile(0.5)), micros(h.value_at_quantile(0.99)), micros(h.max()))
        };
        rows.push(Row::new([
            id.to_string(),
            scheme,
            state.role(*id, c).to_owned(),
            c.pid.to_string(),
            last,
            h.len().to_string(),
            p50,
            p99,
            max,
        ]));
    }
    let header = Row::new(["id", "scheme", "role", "pid", "last tick", "commands", "p50 µs", "p99 µs", "max µs"]);
    let widths = [4, 7, 9, 8, 10, 9, 9, 9, 9].map(Constraint::Length);
    let title = format!(" controllers (compute latency since attach; ticks seen with τ held: {}) ", state.held_seen);
    Table::new(rows, widths).header(header).block(Block::bordered().title(title)).render(controllers, buf);

    let lines: Vec<Line> = if state.switches.is_empty() {
        vec![Line::from(" none")]
    } else {
        let shown = state.switches.len().saturating_sub(2);
        state.switches[shown..]
            .iter()
            .map(|s| {
                Line::from(format!(" tick {}: {} → {} ({})", s.tick, s.from, s.to, SwitchEvent::reason_name(s.reason)))
            })
            .collect()
    };
    let title = format!(" switches ({}) ", state.switches.len());
    Paragraph::new(lines).block(Block::bordered().title(title)).render(switches, buf);
}

/// The screen as plain text, one line per row (for `--plain` and logs).
pub fn to_text(state: &MonitorState, width: u16, height: u16) -> String {
    let area = Rect::new(0, 0, width, height);
    let mut buf = Buffer::empty(area);
    render(state, area, &mut buf);
    let mut out = String::new();
    for y in 0..height {
        let line: String = (0..width).map(|x| buf[(x, y)].symbol()).collect();
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Scheme;

    /// A loop at tick 81 of the swap scenario: controller 2 (rnn) died, 3 (lmpc) took over.
    fn scenario() -> MonitorState {
        let mut m = MonitorState::new("r1234abcd");
        m.on_supervisor(&Supervisor { active_id: 2, ..Supervisor::default() });
        m.on_status(&NodeStatus {
            role: NodeStatus::PLANT,
            misses: 0,
            rejected: 1,
            p99_ns: 412_345,
            ..NodeStatus::default()
        });
        for (id, scheme, pid) in [(1, Scheme::Nmpc, 1001), (2, Scheme::Rnn, 1002), (3, Scheme::Lmpc, 1003)] {
            m.on_status(&NodeStatus {
                role: NodeStatus::CONTROLLER,
                id,
                scheme: scheme.code(),
                pid,
                phase: if id == 1 { NodeStatus::FINISHED } else { NodeStatus::RUNNING },
                ..NodeStatus::default()
            });
        }
        m.mark_silent(2);
        for (id, ticks, ns) in [(2, 78..81, 30_000), (3, 78..82, 8_000)] {
            for (k, tick) in ticks.enumerate() {
                let c = Command { tick, compute_ns: ns + 1_000 * k as u64, scheme: 0, ..Command::default() };
                m.on_command(&CommandHeader { controller_id: id, generation: 1 }, &c);
            }
        }
        m.on_switch(&SwitchEvent { tick: 81, from: 2, to: 3, reason: SwitchEvent::FAILOVER, ..SwitchEvent::default() });
        m.on_switch(&SwitchEvent { tick: 51, from: 1, to: 2, reason: SwitchEvent::MANUAL, ..SwitchEvent::default() });
        m.on_switch(&SwitchEvent { tick: 51, from: 1, to: 2, reason: SwitchEvent::MANUAL, ..SwitchEvent::default() });
        let state = PlantState {
            tick: 82,
            time: 16.4,
            state: [2.39, 1.995, 0.78, 0.01, -0.002, 0.001],
            applied: [1.5, -0.25, 0.125],
            applied_by: 3,
            ..PlantState::default()
        };
        m.on_state(&PlantState { tick: 81, applied_by: 0, ..state });
        m.on_state(&state);
        m.on_estimate(&Estimate {
            tick: 82,
            estimate: [2.391, 1.994, 0.781, 0.011, f64::NAN, 0.0],
            reference: [2.4, 2.0, std::f64::consts::FRAC_PI_4, 0.0, 0.0, 0.0],
            ..Estimate::default()
        });
        m
    }

    #[test]
    fn the_screen_for_fixed_samples_is_fixed() {
        // Checked by hand against the samples above: ψ − ψ_ref = 0.78 − π/4 = −0.005;
        // p50/p99/max over 30/31/32 µs and 8…11 µs; one held tick (81, applied_by 0); the
        // active one is who the plant applied (3), not the stale order (2); the duplicate
        // switch sample is shown once, in tick order; NaN is a dash.
        assert_eq!(to_text(&scenario(), 100, 24).lines().collect::<Vec<_>>(), EXPECTED);
    }

    #[test]
    fn a_controller_in_another_language_says_so_beside_its_scheme() {
        let mut m = scenario();
        assert!(m.needs_language(3, 1003));
        m.set_language(3, 1003, "python".into());
        m.set_language(2, 1002, "rust".into());
        assert!(!m.needs_language(3, 1003) && m.needs_language(3, 1004), "a new process is looked up again");
        let text = to_text(&m, 100, 24);
        assert!(text.contains(" lmpc/py "), "{text}");
        assert!(text.contains(" rnn ") && !text.contains("rnn/"), "{text}");
    }

    #[test]
    fn a_narrow_screen_still_renders() {
        let text = to_text(&scenario(), 60, 16);
        assert_eq!(text.lines().count(), 16);
        assert!(text.starts_with(" auvmpc monitor │ domain r1234abcd │ tick 82"), "{text}");
    }

    const EXPECTED: [&str; 24] = [
        " auvmpc monitor │ domain r1234abcd │ tick 82 │ t 16.4 s │ running",
        " plant: missed ticks 0 │ rejected samples 1 │ loop latency p99 412.3 µs",
        "┌ vehicle ─────────────────────────────────────────────────────────────────────────────────────────┐",
        "│               x [m]      y [m]      ψ [rad]    u [m/s]    v [m/s]    r [rad/s]                   │",
        "│true x             2.390      1.995      0.780      0.010     -0.002      0.001                   │",
        "│estimate x̂         2.391      1.994      0.781      0.011          –      0.000                   │",
        "│reference          2.400      2.000      0.785      0.000      0.000      0.000                   │",
        "│x − x_ref         -0.010     -0.005     -0.005      0.010     -0.002      0.001                   │",
        "└ τ(k−1) X 1.500 N, Y -0.250 N, N 0.125 N·m (from controller 3) ───────────────────────────────────┘",
        "┌ controllers (compute latency since attach; ticks seen with τ held: 1) ───────────────────────────┐",
        "│id   scheme  role      pid      last tick  commands  p50 µs    p99 µs    max µs                   │",
        "│1    nmpc    exited    1001     –          0         –         –         –                        │",
        "│2    rnn     silent    1002     80         3         31.0      32.0      32.0                     │",
        "│3    lmpc    active    1003     81         4         9.0       11.0      11.0                     │",
        "│                                                                                                  │",
        "│                                                                                                  │",
        "│                                                                                                  │",
        "│                                                                                                  │",
        "│                                                                                                  │",
        "└──────────────────────────────────────────────────────────────────────────────────────────────────┘",
        "┌ switches (2) ────────────────────────────────────────────────────────────────────────────────────┐",
        "│ tick 51: 1 → 2 (manual)                                                                          │",
        "│ tick 81: 2 → 3 (failover)                                                                        │",
        "└──────────────────────────────────────────────────────────────────────────────────────────────────┘",
    ];
}

//! `events.jsonl`: what the supervisor did and saw during a run (controllers started and
//! stopped, requests carried out, switches, deaths), one JSON object per line, each flushed
//! as it happens. Scenario scripts add what they injected (a SIGKILL) to `injected.jsonl`
//! in the same format.

use super::{FormatError, RecordError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// One event.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Event {
    /// Wall clock (ns since the Unix epoch).
    pub time_ns: u64,
    /// The plant's latest tick when it happened.
    pub tick: u64,
    /// What: `start_controller`, `swap_planned`, `start_request`, `swap_request`,
    /// `stop_request`, `switch`, `controller_exited`, `failover_ordered`, `no_standby`,
    /// `stop_controller`, or (injected) `sigkill`.
    pub event: String,
    /// The controller concerned.
    pub id: u32,
    /// Its scheme (`lmpc`, `nmpc`, `rnn`, `noop`; `?` if unknown).
    pub scheme: String,
    /// Free text.
    pub detail: String,
}

/// Appends events to a file, flushing each.
#[derive(Debug)]
pub struct EventWriter {
    /// Whole lines: a failed write (a full disk) leaves no half event behind.
    out: super::whole::WholeRecords,
}

impl EventWriter {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        Ok(Self { out: super::whole::WholeRecords::new(File::create(path)?)? })
    }

    /// Appends one event stamped now.
    pub fn write(&mut self, tick: u64, event: &str, id: u32, scheme: &str, detail: &str) -> io::Result<()> {
        let time_ns = crate::clock::wall_ns();
        let record =
            Event { time_ns, tick, event: event.to_owned(), id, scheme: scheme.to_owned(), detail: detail.to_owned() };
        let line = serde_json::to_string(&record).map_err(io::Error::other)?;
        let written = writeln!(self.out, "{line}").and_then(|()| self.out.flush());
        match written {
            // The disk is full: the process's reserve makes room for this event (the exit
            // it is likely to record), once.
            Err(e) if matches!(e.raw_os_error(), Some(28 | 122)) && super::reserve::release() => {
                writeln!(self.out, "{line}")?;
                self.out.flush()
            }
            other => other,
        }
    }
}

/// Reads an events file; a missing file is no events. A line that does not parse (a crash
/// mid-write leaves at most the last one cut short) is an error naming its line.
pub fn read_events(path: &Path) -> Result<Vec<Event>, RecordError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(super::file_error(path)(e).into()),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            serde_json::from_str(l).map_err(|e| {
                RecordError::Format(FormatError {
                    file: Some(path.to_path_buf()),
                    line: Some(n + 1),
                    message: e.to_string(),
                })
            })
        })
        .collect()
}

/// Whether `e` says a controller came up: started by the supervisor (`start_controller` at
/// the start, `start_request` later) or joined from outside it (`controller_joined`, whose
/// detail starts with the language: `python, pid 4711, started outside auvctl`).
fn controller_started(e: &Event) -> bool {
    matches!(e.event.as_str(), "start_controller" | "start_request" | "controller_joined")
}

/// The scheme name each controller id started with, from a run's events.
pub fn controller_schemes(events: &[Event]) -> BTreeMap<u32, String> {
    events.iter().filter(|e| controller_started(e)).map(|e| (e.id, e.scheme.clone())).collect()
}

/// The language each controller id ran in, from a run's events: `rust` for the supervisor's
/// own `auv-controller`s, the `controller_joined` detail's first word for one joined from
/// outside (`python`, …). The last start of an id wins, as in [`controller_schemes`].
pub fn controller_languages(events: &[Event]) -> BTreeMap<u32, String> {
    let language = |e: &Event| match e.event.as_str() {
        "controller_joined" => e.detail.split(',').next().unwrap_or("?").trim().to_owned(),
        _ => "rust".to_owned(),
    };
    events.iter().filter(|e| controller_started(e)).map(|e| (e.id, language(e))).collect()
}

/// The host each controller id joined from over a link, from a run's events (the
/// `controller_joined` detail `rust, pid 4711 on vehicle, joined over the link`); ids that ran
/// on the loop's host are absent. The last start of an id wins.
pub fn controller_hosts(events: &[Event]) -> BTreeMap<u32, String> {
    let host = |e: &Event| {
        let linked = e.event == "controller_joined" && e.detail.ends_with(", joined over the link");
        let host = e.detail.split(" on ").nth(1).and_then(|rest| rest.split(',').next());
        linked.then_some(host).flatten().map(str::to_owned)
    };
    let mut hosts = BTreeMap::new();
    for e in events.iter().filter(|e| controller_started(e)) {
        match host(e) {
            Some(h) => hosts.insert(e.id, h),
            None => hosts.remove(&e.id),
        };
    }
    hosts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_round_trip_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let mut w = EventWriter::create(&path).unwrap();
        w.write(3, "switch", 2, "rnn", "from 1 (manual)").unwrap();
        w.write(9, "controller_exited", 1, "nmpc", "signal: 9").unwrap();
        let events = read_events(&path).unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!((events[0].tick, events[0].event.as_str(), events[0].id), (3, "switch", 2));
        assert!(events[0].time_ns <= events[1].time_ns);
        std::fs::write(&path, "{\"time_ns\": 1}\n").unwrap();
        assert!(read_events(&path).unwrap_err().to_string().contains("events.jsonl:1:"));
        assert_eq!(read_events(&dir.path().join("none.jsonl")).unwrap(), Vec::new());
        let mut w = EventWriter::create(&path).unwrap();
        w.write(0, "start_controller", 1, "nmpc", "at start, active").unwrap();
        w.write(7, "controller_joined", 2, "lmpc", "python, pid 4711, started outside auvctl").unwrap();
        w.write(8, "controller_joined", 5, "nmpc", "rust, pid 99 on vehicle, joined over the link").unwrap();
        let events = read_events(&path).unwrap();
        assert_eq!(controller_schemes(&events).get(&2).map(String::as_str), Some("lmpc"));
        let languages = controller_languages(&events);
        assert_eq!((languages[&1].as_str(), languages[&2].as_str()), ("rust", "python"));
        assert_eq!(languages[&5], "rust");
        let hosts = controller_hosts(&events);
        assert_eq!(hosts.into_iter().collect::<Vec<_>>(), vec![(5, "vehicle".to_owned())], "only the linked one");
    }
}

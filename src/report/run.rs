//! The report of one pipeline run (`auvctl report DIR`): the timeline of controllers
//! starting, stopping and switching, Δu at each switch, misses, swap and failover latency,
//! per-controller latency, and a trajectory figure with the switch instants marked. Every
//! number is recomputed from the run's files.

use super::ReportError;
use crate::config::Config;
use crate::record::events::{Event, controller_hosts, controller_languages, controller_schemes, read_events};
use crate::record::latency::LatencySummary;
use crate::record::latency::{read_interval_log, summarize};
use crate::record::plant_report::{PlantReport, SwapRecord};
use crate::record::run_log::{RunLog, TickLog, read_run_log_file};
use crate::record::{TrajectoryRow, file_error, read_trajectory};
use crate::report::figures::{CurveColour, latency_percentiles, switch_timeline};
use serde::Serialize;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

/// One switch of the applied controller and how smooth it was.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SwitchReport {
    /// The plant's record.
    #[serde(flatten)]
    pub swap: SwapRecord,
    /// Δu(k) = τ(k) − τ(k−1) at the switch tick (N, N, N·m).
    pub delta: [f64; 3],
    /// τ_to(k) − τ_from(k) when both answered tick k: what switching to the outgoing
    /// controller's own plan instead would have changed.
    pub proposals_gap: Option<[f64; 3]>,
}

/// A manual swap: request → first command of the new controller applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SwapLatency {
    /// The controller swapped to.
    pub to: u32,
    /// The plant's tick when the supervisor carried out the request.
    pub request_tick: u64,
    /// The first tick applied from `to`.
    pub switch_tick: u64,
    /// `switch_tick − request_tick`.
    pub ticks: u64,
    /// Request carried out → that command applied (µs).
    pub latency_us: f64,
}

/// A failover: the active controller's end → first standby command applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailoverLatency {
    /// The controller that died, went silent or was stopped.
    pub from: u32,
    /// The standby that took over.
    pub to: u32,
    /// What ended `from`: `sigkill` (injected, exact time), `exit` (noticed by the
    /// supervisor: an upper bound on the death), `forced_stop` (`stop-controller --force`:
    /// the request's time) or `silence` (no death seen: the first covered tick's publish).
    pub cause: String,
    /// The plant's tick when it happened.
    pub cause_tick: u64,
    /// The first tick applied from a standby.
    pub first_standby_tick: u64,
    /// `first_standby_tick − cause_tick`.
    pub ticks: u64,
    /// Cause → that command applied (µs).
    pub latency_us: f64,
}

/// One controller's share of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerReport {
    /// Id.
    pub id: u32,
    /// Scheme name.
    pub scheme: String,
    /// What it ran in: `rust` (`auv-controller`), or the language of a controller joined from
    /// outside the supervisor (`python` for `scripts/py_controller.py`).
    pub language: String,
    /// Where it ran: `local` (the loop's host) or `link:<host>` (joined over a link by
    /// `auvctl join`; its latency files are on that host).
    pub place: String,
    /// Ticks its command was applied.
    pub applied_ticks: usize,
    /// Estimate received → command ready, from its HDR interval log (µs).
    pub compute_us: LatencySummary,
    /// The solver alone (µs).
    pub solve_us: LatencySummary,
}

/// What `auvctl report` computes (also written as `report/report.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunReport {
    /// Ticks recorded.
    pub ticks: u64,
    /// Ticks without a valid command in time (τ held).
    pub missed_ticks: u64,
    /// Ticks a standby covered for a silent active controller.
    pub covered_ticks: u64,
    /// Every switch.
    pub switches: Vec<SwitchReport>,
    /// Every manual swap's latency.
    pub swap_latency: Vec<SwapLatency>,
    /// Every failover's latency.
    pub failover_latency: Vec<FailoverLatency>,
    /// Per controller.
    pub controllers: Vec<ControllerReport>,
}

fn read(dir: &Path, name: &str) -> Result<Vec<u8>, ReportError> {
    let path = dir.join(name);
    fs::read(&path).map_err(|e| ReportError::NotARun { dir: dir.to_path_buf(), missing: file_error(&path)(e) })
}

fn us_between(from_ns: u64, to_ns: u64) -> f64 {
    (to_ns as f64 - from_ns as f64) / 1e3
}

/// The last tick published at or before `time_ns`.
fn tick_at(log: &RunLog, time_ns: u64) -> u64 {
    log.ticks.iter().take_while(|t| t.published_ns <= time_ns).last().map_or(0, |t| t.tick)
}

fn swap_latencies(events: &[Event], log: &RunLog, swaps: &[SwapRecord]) -> Vec<SwapLatency> {
    let applied_ns = |tick: u64| log.ticks.get(tick as usize).map(|t| t.applied_ns);
    events
        .iter()
        .filter(|e| e.event == "swap_request")
        .filter_map(|e| {
            let swap = swaps.iter().find(|s| s.to == e.id && s.reason == "manual" && s.tick > e.tick)?;
            Some(SwapLatency {
                to: e.id,
                request_tick: e.tick,
                switch_tick: swap.tick,
                ticks: swap.tick - e.tick,
                latency_us: us_between(e.time_ns, applied_ns(swap.tick)?),
            })
        })
        .collect()
}

fn failover_latencies(events: &[Event], log: &RunLog, swaps: &[SwapRecord]) -> Vec<FailoverLatency> {
    swaps
        .iter()
        .filter(|s| s.reason == "failover")
        .filter_map(|s| {
            let before = |e: &&Event| e.id == s.from && e.tick <= s.tick;
            let forced =
                events.iter().filter(before).rfind(|e| e.event == "stop_request" && e.detail.contains("failing over"));
            let killed = events.iter().filter(before).rfind(|e| e.event == "sigkill");
            let exited = events.iter().filter(before).rfind(|e| e.event == "controller_exited");
            let (cause, time_ns) = match (killed, forced, exited) {
                (Some(k), _, _) => ("sigkill", k.time_ns),
                (None, Some(f), _) => ("forced_stop", f.time_ns),
                (None, None, Some(x)) => ("exit", x.time_ns),
                (None, None, None) => ("silence", log.ticks.get(s.tick as usize)?.published_ns),
            };
            let cause_tick = tick_at(log, time_ns);
            let first: &TickLog =
                log.ticks.iter().find(|t| t.applied_ns > time_ns && t.controller != s.from && t.controller != 0)?;
            Some(FailoverLatency {
                from: s.from,
                to: s.to,
                cause: cause.to_owned(),
                cause_tick,
                first_standby_tick: first.tick,
                ticks: first.tick.saturating_sub(cause_tick),
                latency_us: us_between(time_ns, first.applied_ns),
            })
        })
        .collect()
}

fn hlog_summary(path: &Path) -> LatencySummary {
    fs::read(path).ok().and_then(|b| read_interval_log(&b).ok()).map(|(h, _)| summarize(&h)).unwrap_or_default()
}

/// Reads the run in `dir`, writes `dir/report/` (report.md, report.json, trajectory.svg,
/// latency.svg) and returns what it computed.
pub fn write_run_report(dir: &Path) -> Result<RunReport, ReportError> {
    read(dir, "config.toml")?;
    let config: Config = crate::config::load(Some(&dir.join("config.toml")), &[])?.config;
    let plant_path = dir.join("plant.json");
    let plant: PlantReport =
        serde_json::from_slice(&read(dir, "plant.json")?).map_err(super::content_error(&plant_path))?;
    let rows: Vec<TrajectoryRow> = read_trajectory(std::io::Cursor::new(read(dir, "trajectory.csv")?))
        .map_err(|e| e.in_file(&dir.join("trajectory.csv")))?;
    let log = read_run_log_file(&dir.join("run.log"))?;
    // A run the supervisor did not see to its end (a controller in another language that
    // wrote its `.hlog` after): the `.hgrm` from the same writer as every other's.
    let latency = dir.join("latency");
    let (_, unreadable) =
        crate::record::latency::write_missing_distributions(&latency).map_err(file_error(&latency))?;
    if let Some(why) = unreadable.first() {
        return Err(ReportError::Content { path: latency, message: format!("a latency log does not decode: {why}") });
    }
    let mut events = read_events(&dir.join("events.jsonl"))?;
    events.extend(read_events(&dir.join("injected.jsonl"))?);
    events.sort_by_key(|e| e.time_ns);

    let mut schemes = controller_schemes(&events);
    for row in &rows {
        schemes.entry(row.controller).or_insert_with(|| "?".into());
    }
    schemes.remove(&0);
    let languages = controller_languages(&events);
    let language = |id: u32| languages.get(&id).map_or("?", String::as_str);
    let hosts = controller_hosts(&events);
    let place = |id: u32| hosts.get(&id).map_or_else(|| "local".to_owned(), |h| format!("link:{h}"));

    let switches: Vec<SwitchReport> = plant
        .swaps
        .iter()
        .map(|s| {
            let delta = rows.get(s.tick as usize).map_or([f64::NAN; 3], |r| r.delta.into());
            let proposal = |id: u32| {
                log.ticks
                    .get(s.tick as usize)
                    .and_then(|t| t.commands.iter().find(|c| c.controller == id))
                    .map(|c| c.tau)
            };
            let proposals_gap = proposal(s.to)
                .zip(proposal(s.from))
                .map(|(to, from)| [to[0] - from[0], to[1] - from[1], to[2] - from[2]]);
            SwitchReport { swap: s.clone(), delta, proposals_gap }
        })
        .collect();
    let latency = dir.join("latency");
    let controllers: Vec<ControllerReport> = schemes
        .iter()
        .map(|(&id, scheme)| ControllerReport {
            id,
            scheme: scheme.clone(),
            language: language(id).to_owned(),
            place: place(id),
            applied_ticks: rows.iter().filter(|r| r.controller == id).count(),
            compute_us: hlog_summary(&latency.join(format!("controller-{id}.compute.hlog"))),
            solve_us: hlog_summary(&latency.join(format!("controller-{id}.solve.hlog"))),
        })
        .collect();
    let report = RunReport {
        ticks: plant.ticks,
        missed_ticks: plant.misses,
        covered_ticks: plant.covered,
        swap_latency: swap_latencies(&events, &log, &plant.swaps),
        failover_latency: failover_latencies(&events, &log, &plant.swaps),
        switches,
        controllers,
    };

    let out = dir.join("report");
    fs::create_dir_all(&out).map_err(file_error(&out))?;
    // A controller in another language than the supervisor's own says so: `2 lmpc (python)`.
    let label = |id: u32| {
        let scheme = schemes.get(&id).map_or("?", String::as_str);
        match (language(id), hosts.get(&id)) {
            (_, Some(host)) => format!("{id} {scheme} (link:{host})"),
            ("rust" | "?", None) => format!("{id} {scheme}"),
            (other, None) => format!("{id} {scheme} ({other})"),
        }
    };
    let legend: Vec<(u32, String)> =
        schemes.keys().map(|&id| (id, label(id))).chain([(0, "0 held".to_owned())]).collect();
    let marks: Vec<(f64, String)> = report
        .switches
        .iter()
        .map(|s| (s.swap.tick as f64 * config.scenario.ts, format!("→{} {}", s.swap.to, s.swap.reason)))
        .collect();
    switch_timeline(
        &out.join("trajectory.svg"),
        "The run, coloured by the controller applied each tick (dashed: switches)",
        &rows,
        &config.reference_path(),
        &legend,
        &marks,
    )?;
    let mut curves = Vec::new();
    for &id in schemes.keys() {
        if let Ok(bytes) = fs::read(latency.join(format!("controller-{id}.compute.hlog")))
            && let Ok((h, _)) = read_interval_log(&bytes)
            && !h.is_empty()
        {
            curves.push((format!("controller {}", label(id)), CurveColour::Controller(id), h));
        }
    }
    latency_percentiles(&curves, &out.join("latency.svg"))?;
    let (json_path, md_path) = (out.join("report.json"), out.join("report.md"));
    let json = serde_json::to_string_pretty(&report).map_err(super::content_error(&json_path))?;
    fs::write(&json_path, json + "\n").map_err(file_error(&json_path))?;
    let start_ns = log.ticks.first().map_or(0, |t| t.published_ns);
    fs::write(&md_path, markdown(dir, &report, &events, &rows, start_ns, &label)).map_err(file_error(&md_path))?;
    Ok(report)
}

fn vector(v: &[f64; 3]) -> String {
    format!("({:+.3}, {:+.3}, {:+.3})", v[0], v[1], v[2])
}

fn markdown(
    dir: &Path,
    report: &RunReport,
    events: &[Event],
    rows: &[TrajectoryRow],
    start_ns: u64,
    label: &dyn Fn(u32) -> String,
) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Run report: {}\n", dir.display());
    let _ = writeln!(
        md,
        "{} ticks; **missed ticks: {}** (τ held); ticks covered by a standby: {}; switches: {}.\n",
        report.ticks,
        report.missed_ticks,
        report.covered_ticks,
        report.switches.len()
    );
    let _ = writeln!(
        md,
        "Recomputed from `trajectory.csv`, `run.log`, `plant.json`, `events.jsonl` (and `injected.jsonl`, what a scenario did to the run) and `latency/*.hlog`.\n"
    );

    let _ = writeln!(md, "## Timeline\n\n| t [s] | tick | event | controller | detail |\n|---:|---:|---|---|---|");
    for e in events {
        let t = if start_ns == 0 || e.time_ns < start_ns {
            "–".to_owned()
        } else {
            format!("{:.3}", us_between(start_ns, e.time_ns) / 1e6)
        };
        let _ = writeln!(md, "| {t} | {} | {} | {} {} | {} |", e.tick, e.event, e.id, e.scheme, e.detail);
    }

    let _ = writeln!(md, "\n## Switches\n");
    if report.switches.is_empty() {
        let _ = writeln!(md, "None: one controller ran the whole loop.");
    } else {
        // Scale for Δu: its 95th percentile over the run's other ticks, per channel.
        let switch_ticks: Vec<u64> = report.switches.iter().map(|s| s.swap.tick).collect();
        let mut scale = [0.0; 3];
        for (i, s) in scale.iter_mut().enumerate() {
            let mut v: Vec<f64> =
                rows.iter().skip(1).filter(|r| !switch_ticks.contains(&r.tick)).map(|r| r.delta[i].abs()).collect();
            v.sort_by(f64::total_cmp);
            *s = v.get((v.len() * 95 / 100).min(v.len().saturating_sub(1))).copied().unwrap_or(f64::NAN);
        }
        let _ = writeln!(
            md,
            "Δu(k) = τ(k) − τ(k−1) at the switch tick (N, N, N·m); for scale, the 95th percentile of |Δu| over the other ticks is {}. The gap is what the two controllers proposed for the same tick (incoming − outgoing): a switch applies the incoming one's command, computed from the applied u(k−1).\n",
            vector(&scale)
        );
        let _ = writeln!(md, "| tick | from → to | reason | Δu(k) | proposals gap |\n|---:|---|---|---|---|");
        for s in &report.switches {
            let gap = s.proposals_gap.as_ref().map_or("– (one answered)".to_owned(), vector);
            let _ = writeln!(
                md,
                "| {} | {} → {} | {} | {} | {gap} |",
                s.swap.tick,
                label(s.swap.from),
                label(s.swap.to),
                s.swap.reason,
                vector(&s.delta)
            );
        }
    }

    let _ = writeln!(md, "\n## Swap and failover latency\n");
    let _ = writeln!(
        md,
        "Swap: the supervisor carries out `auvctl swap` → the first command of the new controller applied. Failover: the active controller's end → the first standby command applied.\n"
    );
    if report.swap_latency.is_empty() && report.failover_latency.is_empty() {
        let _ = writeln!(md, "No requested swap and no failover in this run.");
    } else {
        let _ = writeln!(
            md,
            "| kind | controllers | from tick | to tick | ticks | latency |\n|---|---|---:|---:|---:|---:|"
        );
    }
    for s in &report.swap_latency {
        let _ = writeln!(
            md,
            "| swap | → {} | {} | {} | {} | {:.1} ms |",
            label(s.to),
            s.request_tick,
            s.switch_tick,
            s.ticks,
            s.latency_us / 1e3
        );
    }
    for f in &report.failover_latency {
        let _ = writeln!(
            md,
            "| failover ({}) | {} → {} | {} | {} | {} | {:.1} ms |",
            f.cause,
            label(f.from),
            label(f.to),
            f.cause_tick,
            f.first_standby_tick,
            f.ticks,
            f.latency_us / 1e3
        );
    }

    let _ = writeln!(
        md,
        "\n## Controllers\n\nEvery controller computes on each estimate it receives, applied or not; its latency comes from its own HDR histogram (`latency/controller-<id>.compute.hlog`).\n"
    );
    let _ = writeln!(
        md,
        "| controller | ticks applied | compute p50 | p90 | p99 | max | solve p50 | p99 | samples |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for c in &report.controllers {
        let l = &c.compute_us;
        if l.count == 0 {
            // No histogram here: a controller linked from another host keeps its files there.
            let whence = c
                .place
                .strip_prefix("link:")
                .map_or_else(|| "no latency file".to_owned(), |host| format!("its files are on {host}"));
            let _ = writeln!(md, "| {} | {} | – ({whence}) | – | – | – | – | – | 0 |", label(c.id), c.applied_ticks);
            continue;
        }
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {} |",
            label(c.id),
            c.applied_ticks,
            l.p50,
            l.p90,
            l.p99,
            l.max,
            c.solve_us.p50,
            c.solve_us.p99,
            l.count
        );
    }
    let _ = writeln!(md, "\n![trajectory](trajectory.svg)\n\n![latency](latency.svg)");
    md
}

//! Per-cycle latency in HDR histograms, and their files.
//!
//! Values are recorded in ns with 3 significant digits between 1 ns and 10 s. A process keeps
//! one histogram for the whole run and one per interval (1 s of wall time by default), and
//! writes into the run's `latency/` directory:
//! - `<tag>.hlog` — an HdrHistogram interval log, each interval V2-deflate compressed (values
//!   in ns; `MaxValueDivisor` 1000 makes the max column µs), which Java's HistogramLogReader
//!   and Python's `hdrh` read. Each interval is appended and flushed as it closes, so a
//!   process killed with SIGKILL loses at most its last interval. A process that takes over
//!   the tag of an earlier one (a controller id started again) appends to its log.
//! - `<tag>.hgrm` — HdrHistogram's percentile-distribution text of the whole log (as Java's
//!   `outputPercentileDistribution` prints it, values in µs), which the HdrHistogram plotter
//!   reads; written at exit and on SIGUSR1, to a temporary name and renamed, so a reader
//!   never sees half a file.

use crate::metrics::LatencySummary;
use hdrhistogram::Histogram;
use hdrhistogram::serialization::interval_log::{
    IntervalLogHistogram, IntervalLogIterator, IntervalLogWriterBuilder, LogEntry, Tag,
};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Significant digits of every latency histogram.
pub const SIGNIFICANT_DIGITS: u8 = 3;
/// Largest recordable latency (ns); larger values are clamped to it.
pub const MAX_LATENCY_NS: u64 = 10_000_000_000;
/// The interval log's max column is in µs.
const MAX_VALUE_DIVISOR: f64 = 1000.0;

/// An empty latency histogram (ns, 1 ns … 10 s, 3 significant digits).
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_LATENCY_NS, SIGNIFICANT_DIGITS).expect("valid histogram bounds")
}

/// Records one latency per cycle into `<tag>.hlog` and `<tag>.hgrm`.
pub struct LatencyRecorder {
    tag: String,
    hgrm_path: PathBuf,
    log: File,
    /// The log's StartTime: interval timestamps count from it.
    log_start: SystemTime,
    total: Histogram<u64>,
    interval: Histogram<u64>,
    interval_start: (Instant, SystemTime),
    interval_length: Duration,
    serializer: V2DeflateSerializer,
    line: Vec<u8>,
}

impl LatencyRecorder {
    /// A recorder writing `dir/<tag>.hlog` (tag: letters, digits, `-`, `_`, `.`), closing an
    /// interval every `interval_length`. An existing log of the tag is continued: its
    /// intervals count in the totals and new ones are appended.
    pub fn create(dir: &Path, tag: &str, interval_length: Duration) -> io::Result<Self> {
        let hlog_path = dir.join(format!("{tag}.hlog"));
        let mut total = new_histogram();
        let mut log_start = None;
        if let Ok(bytes) = std::fs::read(&hlog_path)
            && !bytes.is_empty()
        {
            let (earlier, _) = read_interval_log(&bytes)
                .map_err(|e| io::Error::other(format!("{}: cannot continue it: {e}", hlog_path.display())))?;
            total.add(&earlier).map_err(|e| io::Error::other(format!("{e:?}")))?;
            log_start = start_time(&bytes).map(|since_epoch| UNIX_EPOCH + since_epoch);
        }
        let mut log = OpenOptions::new().create(true).append(true).open(&hlog_path)?;
        let now = (Instant::now(), SystemTime::now());
        let log_start = match log_start {
            Some(start) => start,
            None => {
                let mut header = Vec::new();
                let mut builder = IntervalLogWriterBuilder::new();
                builder
                    .add_comment(&format!("auvmpc latency `{tag}`: values in ns"))
                    .with_start_time(now.1)
                    .with_base_time(now.1)
                    .with_max_value_divisor(MAX_VALUE_DIVISOR);
                drop(builder.begin_log_with(&mut header, &mut V2DeflateSerializer::new())?);
                log.write_all(&header)?;
                log.flush()?;
                now.1
            }
        };
        Ok(Self {
            tag: tag.to_owned(),
            hgrm_path: dir.join(format!("{tag}.hgrm")),
            log,
            log_start,
            total,
            interval: new_histogram(),
            interval_start: now,
            interval_length,
            serializer: V2DeflateSerializer::new(),
            line: Vec::with_capacity(4096),
        })
    }

    /// Records one value (ns), clamped to [1, 10 s]. Allocation-free.
    #[inline]
    pub fn record(&mut self, nanoseconds: u64) {
        let v = nanoseconds.clamp(1, MAX_LATENCY_NS);
        self.total.saturating_record(v);
        self.interval.saturating_record(v);
    }

    /// The whole log so far.
    pub fn total(&self) -> &Histogram<u64> {
        &self.total
    }

    /// Closes the current interval if it has lasted `interval_length`. Call it outside the
    /// timed part of a cycle: encoding and appending take tens of µs, once per interval.
    pub fn roll_if_due(&mut self) -> io::Result<()> {
        if self.interval_start.0.elapsed() >= self.interval_length { self.close_interval() } else { Ok(()) }
    }

    /// Appends the current interval (if it has values) to the log and flushes it.
    fn close_interval(&mut self) -> io::Result<()> {
        let now = (Instant::now(), SystemTime::now());
        let started = std::mem::replace(&mut self.interval_start, now);
        if self.interval.is_empty() {
            return Ok(());
        }
        // A header-less writer for one line: the builder adds only the divisor comment,
        // which is dropped so the log keeps one header.
        self.line.clear();
        {
            let mut builder = IntervalLogWriterBuilder::new();
            builder.with_max_value_divisor(MAX_VALUE_DIVISOR);
            let mut writer = builder.begin_log_with(&mut self.line, &mut self.serializer)?;
            let start = started.1.duration_since(self.log_start).unwrap_or_default();
            writer
                .write_histogram(&self.interval, start, now.0 - started.0, Tag::new(&self.tag))
                .map_err(|e| io::Error::other(format!("encoding an interval: {e}")))?;
        }
        let mut body = 0;
        while self.line.get(body) == Some(&b'#') {
            body += self.line[body..].iter().position(|&b| b == b'\n').map_or(self.line.len() - body, |p| p + 1);
        }
        self.log.write_all(&self.line[body..])?;
        self.log.flush()?;
        self.interval.reset();
        Ok(())
    }

    /// Closes the current interval and writes `<tag>.hgrm` (the whole log so far).
    pub fn flush(&mut self) -> io::Result<()> {
        self.close_interval()?;
        let mut hgrm = Vec::new();
        write_percentile_distribution(&self.total, &mut hgrm, 1000.0)?;
        write_atomically(&self.hgrm_path, &hgrm)
    }
}

/// The first StartTime of an interval log (since the Unix epoch).
fn start_time(bytes: &[u8]) -> Option<Duration> {
    IntervalLogIterator::new(bytes).find_map(|entry| match entry {
        Ok(LogEntry::StartTime(t)) => Some(t),
        _ => None,
    })
}

fn write_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(tmp, path)
}

/// HdrHistogram's percentile distribution, byte for byte as the Java implementation writes it
/// (`outputPercentileDistribution(out, 5, ratio)`), with values divided by `ratio`.
pub fn write_percentile_distribution(h: &Histogram<u64>, out: &mut impl Write, ratio: f64) -> io::Result<()> {
    writeln!(out, "{:>12} {:>14} {:>10} {:>14}\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)")?;
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let value = v.value_iterated_to() as f64 / ratio;
        let q = v.quantile_iterated_to();
        if q < 1.0 {
            writeln!(out, "{value:12.3} {q:2.12} {total:10} {:14.2}", 1.0 / (1.0 - q))?;
        } else {
            writeln!(out, "{value:12.3} {q:2.12} {total:10}")?;
        }
    }
    let sub_buckets = 2u64.pow((2.0 * 10f64.powi(i32::from(h.sigfig()))).log2().ceil() as u32);
    writeln!(out, "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]", h.mean() / ratio, h.stdev() / ratio)?;
    writeln!(out, "#[Max     = {:12.3}, Total count    = {:12}]", h.max() as f64 / ratio, h.len())?;
    writeln!(out, "#[Buckets = {:12}, SubBuckets     = {:12}]", h.buckets(), sub_buckets)
}

/// A parsed `.hgrm`: its rows (value, quantile, running count) and footer.
#[derive(Debug, Clone, PartialEq)]
pub struct PercentileDistribution {
    /// (value in the file's unit, quantile in [0, 1], running total count).
    pub rows: Vec<(f64, f64, u64)>,
    /// The footer's mean.
    pub mean: f64,
    /// The footer's max.
    pub max: f64,
    /// The footer's total count.
    pub total_count: u64,
}

impl PercentileDistribution {
    /// The smallest tabulated value at or above quantile `q` (the table's reading of it).
    pub fn value_at_quantile(&self, q: f64) -> Option<f64> {
        self.rows.iter().find(|row| row.1 >= q).map(|row| row.0)
    }
}

/// Parses the text written by [`write_percentile_distribution`].
pub fn parse_percentile_distribution(text: &str) -> Result<PercentileDistribution, String> {
    let mut rows = Vec::new();
    let (mut mean, mut max, mut total_count) = (None, None, None);
    let field = |line: &str, key: &str| -> Option<String> {
        let start = line.find(key)? + key.len();
        let rest = &line[start..];
        let end = rest.find([',', ']']).unwrap_or(rest.len());
        Some(rest[..end].trim().to_owned())
    };
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with("Value") {
            continue;
        }
        if line.starts_with("#[Mean") {
            mean = field(line, "Mean    =").and_then(|v| v.parse::<f64>().ok());
        } else if line.starts_with("#[Max") {
            max = field(line, "Max     =").and_then(|v| v.parse::<f64>().ok());
            total_count = field(line, "Total count    =").and_then(|v| v.parse::<u64>().ok());
        } else if line.starts_with("#[") {
            continue;
        } else {
            let parts: Vec<&str> = line.split_whitespace().collect();
            let parse = |i: usize| parts.get(i).ok_or(format!("line {}: too few columns", n + 1));
            let value = parse(0)?.parse::<f64>().map_err(|e| format!("line {}: {e}", n + 1))?;
            let q = parse(1)?.parse::<f64>().map_err(|e| format!("line {}: {e}", n + 1))?;
            let count = parse(2)?.parse::<u64>().map_err(|e| format!("line {}: {e}", n + 1))?;
            rows.push((value, q, count));
        }
    }
    Ok(PercentileDistribution {
        rows,
        mean: mean.ok_or("no #[Mean ...] line")?,
        max: max.ok_or("no #[Max ...] line")?,
        total_count: total_count.ok_or("no Total count")?,
    })
}

/// Decodes an interval log and merges its intervals; returns the merged histogram and the
/// number of intervals.
pub fn read_interval_log(bytes: &[u8]) -> Result<(Histogram<u64>, usize), String> {
    let mut merged = new_histogram();
    let mut deserializer = Deserializer::new();
    let mut intervals = 0;
    for entry in IntervalLogIterator::new(bytes) {
        match entry.map_err(|e| format!("{e:?}"))? {
            LogEntry::Interval(interval) => {
                merged.add(decode(&mut deserializer, &interval)?).map_err(|e| format!("{e:?}"))?;
                intervals += 1;
            }
            LogEntry::StartTime(_) | LogEntry::BaseTime(_) => {}
        }
    }
    Ok((merged, intervals))
}

fn decode(deserializer: &mut Deserializer, interval: &IntervalLogHistogram<'_>) -> Result<Histogram<u64>, String> {
    use base64::Engine as _;
    let raw =
        base64::engine::general_purpose::STANDARD.decode(interval.encoded_histogram()).map_err(|e| e.to_string())?;
    deserializer.deserialize(&mut raw.as_slice()).map_err(|e| format!("{e:?}"))
}

/// Percentiles of an HDR histogram in µs (HDR's value-at-quantile reading: the highest value
/// equivalent to the sample at that quantile).
pub fn summarize(h: &Histogram<u64>) -> LatencySummary {
    if h.is_empty() {
        return LatencySummary::default();
    }
    let us = |ns: u64| ns as f64 / 1e3;
    LatencySummary {
        count: h.len(),
        mean: h.mean() / 1e3,
        p50: us(h.value_at_quantile(0.5)),
        p90: us(h.value_at_quantile(0.9)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        max: us(h.max()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut recorder = LatencyRecorder::create(dir.path(), "unit", Duration::from_millis(1)).unwrap();
        for i in 1..=1000u64 {
            recorder.record(i * 1000);
            if i % 250 == 0 {
                std::thread::sleep(Duration::from_millis(2));
                recorder.roll_if_due().unwrap();
            }
        }
        recorder.flush().unwrap();
        let (merged, intervals) = read_interval_log(&std::fs::read(dir.path().join("unit.hlog")).unwrap()).unwrap();
        assert_eq!(merged.len(), 1000);
        assert!(intervals >= 4, "{intervals} intervals");
        assert_eq!(merged.value_at_quantile(0.99), recorder.total().value_at_quantile(0.99));
        let table =
            parse_percentile_distribution(&std::fs::read_to_string(dir.path().join("unit.hgrm")).unwrap()).unwrap();
        assert_eq!(table.total_count, 1000);
        assert!((table.max - 1000.0).abs() <= 1.0, "max {} µs", table.max);
        assert_eq!(table.rows.last().map(|r| r.2), Some(1000));
    }

    #[test]
    fn closed_intervals_survive_a_kill_and_a_restart_continues_the_log() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.hlog");
        let mut first = LatencyRecorder::create(dir.path(), "c", Duration::ZERO).unwrap();
        for v in [10_000, 20_000, 30_000] {
            first.record(v);
            first.roll_if_due().unwrap();
        }
        first.record(99_000_000); // in the open interval: lost with the process
        drop(first); // no flush, as after SIGKILL
        let (kept, intervals) = read_interval_log(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!((kept.len(), intervals), (3, 3));
        assert!(kept.max() < 31_000);

        let mut second = LatencyRecorder::create(dir.path(), "c", Duration::ZERO).unwrap();
        assert_eq!(second.total().len(), 3, "the earlier intervals count in the totals");
        second.record(40_000);
        second.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.matches("#[StartTime").count(), 1, "one header:\n{text}");
        let (merged, intervals) = read_interval_log(text.as_bytes()).unwrap();
        assert_eq!((merged.len(), intervals), (4, 4));
        let hgrm = parse_percentile_distribution(&std::fs::read_to_string(dir.path().join("c.hgrm")).unwrap()).unwrap();
        assert_eq!(hgrm.total_count, 4);
    }
}

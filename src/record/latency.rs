//! Per-cycle latency in HDR histograms, and their files.
//!
//! Values are recorded in ns with 3 significant digits between 1 ns and 10 s. A process keeps
//! one histogram for the whole run and one per interval (1 s of wall time by default), and
//! writes into the run's `latency/` directory:
//! - `<tag>.hlog` — an HdrHistogram interval log, each interval V2-deflate compressed (values
//!   in ns; `MaxValueDivisor` 1000 makes the max column µs), which Java's HistogramLogReader
//!   and Python's `hdrh` read. Intervals are untagged: the file holds one histogram (its name
//!   says which), and HdrHistogram's `HistogramLogProcessor` reads only untagged intervals
//!   unless it is given `-tag`. Each interval is appended and flushed as it closes, so a
//!   process killed with SIGKILL loses at most its last interval. A process that takes over
//!   the tag of an earlier one (a controller id started again) appends to its log.
//! - `<tag>.hgrm` — HdrHistogram's percentile-distribution text of the whole log, values in
//!   µs, which the HdrHistogram plotter reads: Java's percentile iteration and number
//!   formatting ([`write_percentile_distribution`]), so it is what
//!   `java -cp /usr/share/java/hdrhistogram.jar org.HdrHistogram.HistogramLogProcessor -i <tag>.hlog
//!   -outputValueUnitRatio 1000` prints for the `.hlog`, less that tool's `#[StartTime: …]` first
//!   line. Written at exit and on SIGUSR1, to a temporary name and renamed, so a reader never
//!   sees half a file.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::interval_log::{
    IntervalLogHistogram, IntervalLogIterator, IntervalLogWriterBuilder, LogEntry,
};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Percentiles of a latency sample (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct LatencySummary {
    /// Number of samples.
    pub count: u64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
}

impl LatencySummary {
    /// Exact nearest-rank percentiles (the smallest sample with at least p·n samples at or
    /// below it) of nanosecond samples, reported in µs.
    pub fn from_nanoseconds(samples: &[u64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut sorted = samples.to_vec();
        sorted.sort_unstable();
        let n = sorted.len();
        let rank = |p: f64| sorted[((p * n as f64).ceil() as usize).clamp(1, n) - 1] as f64 / 1e3;
        Self {
            count: n as u64,
            mean: sorted.iter().map(|&v| v as f64).sum::<f64>() / n as f64 / 1e3,
            p50: rank(0.5),
            p90: rank(0.9),
            p99: rank(0.99),
            p999: rank(0.999),
            max: sorted[n - 1] as f64 / 1e3,
        }
    }
}

/// Significant digits of every latency histogram.
pub const SIGNIFICANT_DIGITS: u8 = 3;
/// Largest recordable latency (ns); larger values are clamped to it.
pub const MAX_LATENCY_NS: u64 = 10_000_000_000;
/// The interval log's max column is in µs.
const MAX_VALUE_DIVISOR: f64 = 1000.0;

/// An empty latency histogram (ns, 1 ns … 10 s, 3 significant digits).
#[expect(clippy::expect_used, reason = "constant bounds that HdrHistogram accepts")]
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_LATENCY_NS, SIGNIFICANT_DIGITS).expect("valid histogram bounds")
}

/// Records one latency per cycle into `<tag>.hlog` and `<tag>.hgrm`.
pub struct LatencyRecorder {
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
    /// Intervals in the log (earlier ones of a continued log included).
    intervals: usize,
}

impl LatencyRecorder {
    /// A recorder writing `dir/<tag>.hlog` (tag: letters, digits, `-`, `_`, `.`), closing an
    /// interval every `interval_length`. An existing log of the tag is continued: its
    /// intervals count in the totals and new ones are appended.
    pub fn create(dir: &Path, tag: &str, interval_length: Duration) -> io::Result<Self> {
        let hlog_path = dir.join(format!("{tag}.hlog"));
        let mut total = new_histogram();
        let mut log_start = None;
        let mut intervals = 0;
        if let Ok(bytes) = std::fs::read(&hlog_path)
            && !bytes.is_empty()
        {
            let earlier;
            (earlier, intervals) = read_interval_log(&bytes)
                .map_err(|e| io::Error::other(format!("{}: cannot continue it: {e}", hlog_path.display())))?;
            total.add(&earlier).map_err(|e| io::Error::other(format!("{e:?}")))?;
            log_start = start_time(&bytes).map(|since_epoch| UNIX_EPOCH + since_epoch);
        }
        let mut log = OpenOptions::new().create(true).append(true).open(&hlog_path)?;
        let now = (crate::clock::now(), crate::clock::wall());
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
            hgrm_path: dir.join(format!("{tag}.hgrm")),
            log,
            log_start,
            total,
            interval: new_histogram(),
            interval_start: now,
            interval_length,
            serializer: V2DeflateSerializer::new(),
            line: Vec::with_capacity(4096),
            intervals,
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
        if self.interval_start.0.elapsed() >= self.interval_length { self.close_interval(false) } else { Ok(()) }
    }

    /// Appends the current interval to the log and flushes it: if it has values, or if
    /// `even_empty` and the log has no interval yet — so that a log of a process that recorded
    /// nothing (a standby that never answered) still holds one interval, which HdrHistogram's
    /// `HistogramLogProcessor` needs (it fails on a log without one).
    fn close_interval(&mut self, even_empty: bool) -> io::Result<()> {
        let now = (crate::clock::now(), crate::clock::wall());
        let started = std::mem::replace(&mut self.interval_start, now);
        if self.interval.is_empty() && !(even_empty && self.intervals == 0) {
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
                .write_histogram(&self.interval, start, now.0 - started.0, None)
                .map_err(|e| io::Error::other(format!("encoding an interval: {e}")))?;
        }
        let mut body = 0;
        while self.line.get(body) == Some(&b'#') {
            body += self.line[body..].iter().position(|&b| b == b'\n').map_or(self.line.len() - body, |p| p + 1);
        }
        self.log.write_all(&self.line[body..])?;
        self.log.flush()?;
        self.interval.reset();
        self.intervals += 1;
        Ok(())
    }

    /// Closes the current interval and writes `<tag>.hgrm` (the whole log so far).
    pub fn flush(&mut self) -> io::Result<()> {
        self.close_interval(true)?;
        let mut hgrm = Vec::new();
        write_percentile_distribution(&self.total, &mut hgrm, 1000.0)?;
        super::whole::write_whole(&self.hgrm_path, &hgrm)
    }
}

/// Writes `<tag>.hgrm` beside every `<tag>.hlog` in `dir` that has none: the percentile
/// distribution of the whole log ([`write_percentile_distribution`], as HdrHistogram's
/// `HistogramLogProcessor` prints it). Every `.hgrm` of a run then comes from this one writer,
/// whoever wrote the interval log: a controller in another language (scripts/py_controller.py)
/// writes only the `.hlog`, and auvctl writes its `.hgrm` when the run ends (and `auvctl
/// report` for a run that ended without). Returns the `.hgrm` files written, and the logs it
/// could not read with why (not an error of the run: an outside process's file).
pub fn write_missing_distributions(dir: &Path) -> io::Result<(Vec<PathBuf>, Vec<String>)> {
    let (mut written, mut unreadable) = (Vec::new(), Vec::new());
    let mut logs: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries.flatten().map(|e| e.path()).filter(|p| p.extension() == Some("hlog".as_ref())).collect(),
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok((written, unreadable)),
        Err(e) => return Err(e),
    };
    logs.sort();
    for log in logs {
        let hgrm = log.with_extension("hgrm");
        if hgrm.exists() {
            continue;
        }
        match read_interval_log(&std::fs::read(&log)?) {
            Ok((histogram, _)) => {
                let mut text = Vec::new();
                write_percentile_distribution(&histogram, &mut text, 1000.0)?;
                super::whole::write_whole(&hgrm, &text)?;
                written.push(hgrm);
            }
            Err(why) => unreadable.push(format!("{}: {why}", log.display())),
        }
    }
    Ok((written, unreadable))
}

/// The first StartTime of an interval log (since the Unix epoch).
fn start_time(bytes: &[u8]) -> Option<Duration> {
    IntervalLogIterator::new(bytes).find_map(|entry| match entry {
        Ok(LogEntry::StartTime(t)) => Some(t),
        _ => None,
    })
}

/// Percentile reporting ticks per half-distance to 100 %: Java's default, and the
/// `HistogramLogProcessor`'s (`-percentilesOutputTicksPerHalf 5`).
pub const PERCENTILE_TICKS_PER_HALF_DISTANCE: u32 = 5;

/// HdrHistogram's percentile distribution as Java's `AbstractHistogram.outputPercentileDistribution(out,
/// 5, ratio)` prints it, with values divided by `ratio` — HdrHistogram 2.1.11, the version Debian's
/// `libhdrhistogram-java` ships (<https://github.com/HdrHistogram/HdrHistogram>, tag
/// `HdrHistogram-2.1.11`, `src/main/java/org/HdrHistogram/AbstractHistogram.java`); this is our own
/// implementation of what that code does.
///
/// Identical to Java, byte for byte: the header, every value row (the value, the percentile level,
/// the total count and 1/(1−percentile), from [`PercentileSteps`] and printed with [`JavaFixed`],
/// values with as many decimals as the histogram has significant digits), the last row at 100 %
/// without the 1/(1−percentile) column, and the footer (mean and standard deviation summed in
/// Java's order, max, total count, buckets, sub-buckets). Not written: the `#[StartTime: …]` line
/// the `HistogramLogProcessor` prints before the table (the log's start with a local-time date), and
/// the processor's `-csv` form. `tests/pipeline.rs`
/// (`hdr_files_are_what_the_java_histogram_log_processor_reads`) runs the Java processor on every
/// `.hlog` of a run and of an experiment and compares its output with the `.hgrm` beside it; the unit
/// tests below hold Java's output for hand-built histograms.
pub fn write_percentile_distribution(h: &Histogram<u64>, out: &mut impl Write, ratio: f64) -> io::Result<()> {
    let digits = usize::from(h.sigfig());
    writeln!(out, "{:>12} {:>14} {:>10} {:>14}\n", "Value", "Percentile", "TotalCount", "1/(1-Percentile)")?;
    for step in PercentileSteps::new(h, PERCENTILE_TICKS_PER_HALF_DISTANCE) {
        let value = JavaFixed(step.value as f64 / ratio, digits);
        let quantile = step.percentile / 100.0;
        let count = step.total_count;
        // Java tells the last row by its level, not by its position.
        if step.percentile == 100.0 {
            writeln!(out, "{value:>12} {:>2} {count:>10}", JavaFixed(quantile, 12))?;
        } else {
            writeln!(
                out,
                "{value:>12} {:>2} {count:>10} {:>14}",
                JavaFixed(quantile, 12),
                JavaFixed(1.0 / (1.0 - quantile), 2)
            )?;
        }
    }
    let (mean, std_deviation) = java_mean_and_std_deviation(h);
    let fixed = |v: f64| JavaFixed(v / ratio, digits);
    writeln!(out, "#[Mean    = {:>12}, StdDeviation   = {:>12}]", fixed(mean), fixed(std_deviation))?;
    writeln!(out, "#[Max     = {:>12}, Total count    = {:>12}]", fixed(h.max() as f64), h.len())?;
    // Java's subBucketCount: 2^⌈log₂(2·10^digits)⌉.
    let sub_buckets = (2 * 10u64.pow(u32::from(h.sigfig()))).next_power_of_two();
    writeln!(out, "#[Buckets = {:>12}, SubBuckets     = {:>12}]", h.buckets(), sub_buckets)
}

/// Mean and standard deviation as Java's `getMean` and `getStdDeviation` compute them: each
/// bucket's median-equivalent value times its count, summed in bucket order and divided once
/// by the total (the Rust crate divides each term, which can differ in the last bit and so in a
/// printed digit).
fn java_mean_and_std_deviation(h: &Histogram<u64>) -> (f64, f64) {
    if h.is_empty() {
        return (0.0, 0.0);
    }
    let n = h.len() as f64;
    // (median-equivalent value, count) of each recorded bucket, in bucket order.
    let buckets =
        || h.iter_recorded().map(|v| (h.median_equivalent(v.value_iterated_to()) as f64, v.count_at_value() as f64));
    let mean = buckets().fold(0.0, |sum, (value, count)| sum + value * count) / n;
    let deviations = buckets().fold(0.0, |sum, (value, count)| sum + (value - mean) * (value - mean) * count);
    (mean, (deviations / n).sqrt())
}

/// One step of HdrHistogram's percentile iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PercentileStep {
    /// The highest value equivalent to the bucket the step stopped at (histogram units).
    pub value: u64,
    /// The percentile level iterated to, in [0, 100] — the step's level, not the bucket's own
    /// cumulative percentile (which is at least this).
    pub percentile: f64,
    /// Values in the buckets up to and including the one the step stopped at.
    pub total_count: u64,
}

/// HdrHistogram's percentile iteration, as Java's `PercentileIterator` walks a histogram
/// (HdrHistogram 2.1.11, `PercentileIterator.java` with `AbstractHistogramIterator.java` and
/// `HistogramIterationValue.java`; our own implementation).
///
/// Levels start at 0 % and advance in fixed ticks that halve with each half-distance to 100 %:
/// from level L the next is L + 100 / (t · 2^(⌊log₂(100 / (100 − L))⌋ + 1)), t ticks per half
/// distance (`incrementIterationLevel`, computed with the same floating-point operations and
/// integer truncations as Java's). A step is reported at the first recorded bucket whose
/// cumulative percentile, 100 · count / total, reaches the level (`reachedIterationLevel`); a
/// bucket that reaches several levels reports one step per level. Each step reports the
/// bucket's highest equivalent value, the level (not the bucket's percentile) and the
/// cumulative count. Once the bucket holding the last value has reported a step, one more
/// step at exactly 100 % repeats it (`hasNext`'s "one additional last step"). An empty
/// histogram has no steps.
///
/// The `hdrhistogram` crate's `iter_quantiles` differs: it steps in fractions, whose sums
/// round differently (0.1 + 0.1 + 0.1 = 0.30000000000000004, which 18 of 60 values do not
/// reach, where Java's 10 + 10 + 10 = 30 % is reached), so some of its rows move on to the
/// next bucket (`31.903 0.7 3501` where Java prints `31.855 0.7 3500`).
pub struct PercentileSteps<'a> {
    buckets: hdrhistogram::iterators::HistogramIterator<'a, u64, hdrhistogram::iterators::recorded::Iter>,
    total_count: u64,
    ticks_per_half_distance: u32,
    level: f64,
    /// The bucket reached: its highest equivalent value and the count up to it.
    bucket: Option<(u64, u64)>,
    stage: Stage,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Levels,
    Last,
    Done,
}

impl<'a> PercentileSteps<'a> {
    /// The steps through `h` with `ticks_per_half_distance` levels per half-distance to 100 %.
    pub fn new(h: &'a Histogram<u64>, ticks_per_half_distance: u32) -> Self {
        Self {
            buckets: h.iter_recorded(),
            total_count: h.len(),
            ticks_per_half_distance,
            level: 0.0,
            bucket: None,
            stage: if h.is_empty() { Stage::Done } else { Stage::Levels },
        }
    }

    /// Java's `incrementIterationLevel`, with its `long` arithmetic (saturating casts from
    /// `double`, wrapping products) so that even a degenerate level cannot panic.
    fn next_level(&self) -> f64 {
        let halvings = ((100.0 / (100.0 - self.level)).ln() / 2f64.ln()) as i64;
        let scale = 2f64.powf(halvings.wrapping_add(1) as f64) as i64;
        let ticks = i64::from(self.ticks_per_half_distance).wrapping_mul(scale);
        self.level + 100.0 / ticks as f64
    }
}

impl Iterator for PercentileSteps<'_> {
    type Item = PercentileStep;

    fn next(&mut self) -> Option<PercentileStep> {
        match self.stage {
            Stage::Done => None,
            Stage::Last => {
                self.stage = Stage::Done;
                let (value, total_count) = self.bucket?;
                Some(PercentileStep { value, percentile: 100.0, total_count })
            }
            Stage::Levels => loop {
                if let Some((value, count)) = self.bucket
                    && 100.0 * count as f64 / self.total_count as f64 >= self.level
                {
                    let step = PercentileStep { value, percentile: self.level, total_count: count };
                    self.level = self.next_level();
                    if count >= self.total_count {
                        self.stage = Stage::Last;
                    }
                    return Some(step);
                }
                let Some(bucket) = self.buckets.next() else {
                    // Only a level past 100 % (beyond f64's resolution) gets here; Java throws.
                    self.stage = Stage::Last;
                    return self.next();
                };
                let before = self.bucket.map_or(0, |(_, count)| count);
                self.bucket = Some((bucket.value_iterated_to(), before + bucket.count_at_value()));
            },
        }
    }
}

/// `value` with `decimals` decimals as Java's `Formatter` prints `%.<decimals>f`: the decimal
/// digits of `Double.toString` (the shortest that read back as `value`) rounded half up
/// (`FormattedFloatingDecimal.applyPrecision`). Rust's `{:.N}` rounds the exact binary value
/// half to even instead, which differs where the shortest digits end in a 5 just past the last
/// decimal: the level 0.9997802734375 is `0.999780273438` in Java. Pads like `{}` (width,
/// alignment). Java 17's `Double.toString` is not always the shortest (JDK-4511638); the
/// difference could only show on a tie at the last printed digit, and the Java processor
/// comparison in `tests/pipeline.rs` would see it.
#[derive(Debug, Clone, Copy)]
pub struct JavaFixed(pub f64, pub usize);

impl std::fmt::Display for JavaFixed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let JavaFixed(value, decimals) = *self;
        if value.is_nan() {
            return f.pad("NaN");
        }
        let sign = if value.is_sign_negative() { "-" } else { "" };
        if value.is_infinite() {
            return f.pad(&format!("{sign}Infinity"));
        }
        // Shortest digits d₁d₂…dₙ and exponent e: |value| = d₁.d₂…dₙ · 10^e.
        let shortest = format!("{:e}", value.abs());
        let (mantissa, exponent) = shortest.split_once('e').unwrap_or((&shortest, "0"));
        let mut digits: Vec<u8> = mantissa.bytes().filter(u8::is_ascii_digit).map(|b| b - b'0').collect();
        // Digits before the decimal point (may be ≤ 0 or past the digits).
        let mut point = exponent.parse::<i64>().unwrap_or(0) + 1;
        let keep = point + decimals as i64;
        if keep < 0 {
            digits.clear();
        } else if (keep as usize) < digits.len() {
            let round_up = digits[keep as usize] >= 5;
            digits.truncate(keep as usize);
            if round_up {
                let mut i = digits.len();
                loop {
                    if i == 0 {
                        digits.insert(0, 1);
                        point += 1;
                        break;
                    }
                    i -= 1;
                    if digits[i] == 9 {
                        digits[i] = 0;
                    } else {
                        digits[i] += 1;
                        break;
                    }
                }
            }
        }
        let at = |position: i64| -> char {
            // Position 0 is the first digit; anything outside the digits is a 0.
            usize::try_from(position).ok().and_then(|p| digits.get(p)).map_or('0', |d| char::from(b'0' + d))
        };
        let mut text = String::with_capacity(32);
        text.push_str(sign);
        if point <= 0 {
            text.push('0');
        } else {
            (0..point).for_each(|k| text.push(at(k)));
        }
        if decimals > 0 {
            text.push('.');
            (point..point + decimals as i64).for_each(|k| text.push(at(k)));
        }
        f.pad(&text)
    }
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
    fn nearest_rank_percentiles() {
        let samples: Vec<u64> = (1..=1000).map(|v| v * 1000).collect();
        let s = LatencySummary::from_nanoseconds(&samples);
        assert_eq!((s.p50, s.p90, s.p99, s.p999, s.max), (500.0, 900.0, 990.0, 999.0, 1000.0));
        assert!((s.mean - 500.5).abs() < 1e-9);
    }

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
        let log = std::fs::read_to_string(dir.path().join("unit.hlog")).unwrap();
        assert!(!log.contains("Tag="), "intervals are untagged, for HistogramLogProcessor without -tag:\n{log}");
    }

    #[test]
    fn a_log_without_its_distribution_gets_the_one_its_recorder_writes() {
        let dir = tempfile::tempdir().unwrap();
        let mut recorder = LatencyRecorder::create(dir.path(), "ours", Duration::from_secs(3600)).unwrap();
        for i in 1..=500u64 {
            recorder.record(i * 997);
        }
        recorder.flush().unwrap();
        drop(recorder);
        let own = std::fs::read(dir.path().join("ours.hgrm")).unwrap();
        // A log without its `.hgrm` (as another language's controller leaves it), one with,
        // and one that does not decode.
        std::fs::copy(dir.path().join("ours.hlog"), dir.path().join("theirs.hlog")).unwrap();
        std::fs::write(dir.path().join("kept.hgrm"), "left as it is").unwrap();
        std::fs::copy(dir.path().join("ours.hlog"), dir.path().join("kept.hlog")).unwrap();
        std::fs::write(dir.path().join("broken.hlog"), "0.000,1.000,1.0,not-base64!\n").unwrap();
        let (written, unreadable) = write_missing_distributions(dir.path()).unwrap();
        assert_eq!(written, [dir.path().join("theirs.hgrm")]);
        assert_eq!(std::fs::read(dir.path().join("theirs.hgrm")).unwrap(), own, "the same bytes as its recorder's");
        assert_eq!(std::fs::read_to_string(dir.path().join("kept.hgrm")).unwrap(), "left as it is");
        assert!(matches!(unreadable.as_slice(), [why] if why.contains("broken.hlog")), "{unreadable:?}");
        assert!(!dir.path().join("broken.hgrm").exists());
        let missing = dir.path().join("no-such-dir");
        assert_eq!(write_missing_distributions(&missing).unwrap(), (Vec::new(), Vec::new()));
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

    /// Java's output for hand-built histograms, generated once with HdrHistogram 2.1.11
    /// (Debian's libhdrhistogram-java): each histogram written untagged to an interval log and
    /// read by `java -cp /usr/share/java/hdrhistogram.jar org.HdrHistogram.HistogramLogProcessor
    /// -i F.hlog -outputValueUnitRatio 1000`, without its first line (`#[StartTime: …]`).
    const JAVA_EMPTY: &str = r"       Value     Percentile TotalCount 1/(1-Percentile)

#[Mean    =        0.000, StdDeviation   =        0.000]
#[Max     =        0.000, Total count    =            0]
#[Buckets =           24, SubBuckets     =         2048]
";

    /// 3 × 1 µs, 5 µs, 1 ms: several levels in one bucket, one row once the last bucket is
    /// reached, then the 100 % row.
    const JAVA_FIVE: &str = r"       Value     Percentile TotalCount 1/(1-Percentile)

       1.000 0.000000000000          3           1.00
       1.000 0.100000000000          3           1.11
       1.000 0.200000000000          3           1.25
       1.000 0.300000000000          3           1.43
       1.000 0.400000000000          3           1.67
       1.000 0.500000000000          3           2.00
       1.000 0.550000000000          3           2.22
       1.000 0.600000000000          3           2.50
       5.003 0.650000000000          4           2.86
       5.003 0.700000000000          4           3.33
       5.003 0.750000000000          4           4.00
       5.003 0.775000000000          4           4.44
       5.003 0.800000000000          4           5.00
    1000.447 0.825000000000          5           5.71
    1000.447 1.000000000000          5
#[Mean    =      201.639, StdDeviation   =      399.280]
#[Max     =     1000.447, Total count    =            5]
#[Buckets =           24, SubBuckets     =         2048]
";

    /// 9 999 × 2 µs and one 3 ms: the levels to 99.99 % (the iteration's floating-point steps and
    /// truncations), and Java's half-up rounding (0.999780273438, where Rust's `{:.12}` prints
    /// …437).
    const JAVA_DEEP: &str = r"       Value     Percentile TotalCount 1/(1-Percentile)

       2.000 0.000000000000       9999           1.00
       2.000 0.100000000000       9999           1.11
       2.000 0.200000000000       9999           1.25
       2.000 0.300000000000       9999           1.43
       2.000 0.400000000000       9999           1.67
       2.000 0.500000000000       9999           2.00
       2.000 0.550000000000       9999           2.22
       2.000 0.600000000000       9999           2.50
       2.000 0.650000000000       9999           2.86
       2.000 0.700000000000       9999           3.33
       2.000 0.750000000000       9999           4.00
       2.000 0.775000000000       9999           4.44
       2.000 0.800000000000       9999           5.00
       2.000 0.825000000000       9999           5.71
       2.000 0.850000000000       9999           6.67
       2.000 0.875000000000       9999           8.00
       2.000 0.887500000000       9999           8.89
       2.000 0.900000000000       9999          10.00
       2.000 0.912500000000       9999          11.43
       2.000 0.925000000000       9999          13.33
       2.000 0.937500000000       9999          16.00
       2.000 0.943750000000       9999          17.78
       2.000 0.950000000000       9999          20.00
       2.000 0.956250000000       9999          22.86
       2.000 0.962500000000       9999          26.67
       2.000 0.968750000000       9999          32.00
       2.000 0.971875000000       9999          35.56
       2.000 0.975000000000       9999          40.00
       2.000 0.978125000000       9999          45.71
       2.000 0.981250000000       9999          53.33
       2.000 0.984375000000       9999          64.00
       2.000 0.985937500000       9999          71.11
       2.000 0.987500000000       9999          80.00
       2.000 0.989062500000       9999          91.43
       2.000 0.990625000000       9999         106.67
       2.000 0.992187500000       9999         128.00
       2.000 0.992968750000       9999         142.22
       2.000 0.993750000000       9999         160.00
       2.000 0.994531250000       9999         182.86
       2.000 0.995312500000       9999         213.33
       2.000 0.996093750000       9999         256.00
       2.000 0.996484375000       9999         284.44
       2.000 0.996875000000       9999         320.00
       2.000 0.997265625000       9999         365.71
       2.000 0.997656250000       9999         426.67
       2.000 0.998046875000       9999         512.00
       2.000 0.998242187500       9999         568.89
       2.000 0.998437500000       9999         640.00
       2.000 0.998632812500       9999         731.43
       2.000 0.998828125000       9999         853.33
       2.000 0.999023437500       9999        1024.00
       2.000 0.999121093750       9999        1137.78
       2.000 0.999218750000       9999        1280.00
       2.000 0.999316406250       9999        1462.86
       2.000 0.999414062500       9999        1706.67
       2.000 0.999511718750       9999        2048.00
       2.000 0.999560546875       9999        2275.56
       2.000 0.999609375000       9999        2560.00
       2.000 0.999658203125       9999        2925.71
       2.000 0.999707031250       9999        3413.33
       2.000 0.999755859375       9999        4096.00
       2.000 0.999780273438       9999        4551.11
       2.000 0.999804687500       9999        5120.00
       2.000 0.999829101563       9999        5851.43
       2.000 0.999853515625       9999        6826.67
       2.000 0.999877929688       9999        8192.00
       2.000 0.999890136719       9999        9102.22
    3000.319 0.999902343750      10000       10240.00
    3000.319 1.000000000000      10000
#[Mean    =        2.300, StdDeviation   =       29.971]
#[Max     =     3000.319, Total count    =        10000]
#[Buckets =           24, SubBuckets     =         2048]
";

    /// 60 values 20 µs + 997 i² ns, i = 0…59, as a 60-tick run records: the crate's
    /// `iter_quantiles` differs from Java at 9 rows here.
    const JAVA_SIXTY: &str = r"       Value     Percentile TotalCount 1/(1-Percentile)

      20.015 0.000000000000          1           1.00
      44.927 0.100000000000          6           1.11
     140.671 0.200000000000         12           1.25
     308.223 0.300000000000         18           1.43
     547.839 0.400000000000         24           1.67
     858.623 0.500000000000         30           2.00
    1041.407 0.550000000000         33           2.22
    1242.111 0.600000000000         36           2.50
    1460.223 0.650000000000         39           2.86
    1696.767 0.700000000000         42           3.33
    1950.719 0.750000000000         45           4.00
    2129.919 0.775000000000         47           4.44
    2224.127 0.800000000000         48           5.00
    2414.591 0.825000000000         50           5.71
    2512.895 0.850000000000         51           6.67
    2717.695 0.875000000000         53           8.00
    2822.143 0.887500000000         54           8.89
    2822.143 0.900000000000         54          10.00
    2928.639 0.912500000000         55          11.43
    3037.183 0.925000000000         56          13.33
    3147.775 0.937500000000         57          16.00
    3147.775 0.943750000000         57          17.78
    3147.775 0.950000000000         57          20.00
    3260.415 0.956250000000         58          22.86
    3260.415 0.962500000000         58          26.67
    3375.103 0.968750000000         59          32.00
    3375.103 0.971875000000         59          35.56
    3375.103 0.975000000000         59          40.00
    3375.103 0.978125000000         59          45.71
    3375.103 0.981250000000         59          53.33
    3491.839 0.984375000000         60          64.00
    3491.839 1.000000000000         60
#[Mean    =     1186.705, StdDeviation   =     1053.250]
#[Max     =     3491.839, Total count    =           60]
#[Buckets =           24, SubBuckets     =         2048]
";

    fn distribution(values: impl IntoIterator<Item = (u64, u64)>) -> String {
        let mut h = new_histogram();
        for (value, count) in values {
            h.record_n(value, count).unwrap();
        }
        let mut text = Vec::new();
        write_percentile_distribution(&h, &mut text, 1000.0).unwrap();
        String::from_utf8(text).unwrap()
    }

    #[test]
    fn the_percentile_distribution_is_javas() {
        assert_eq!(distribution([]), JAVA_EMPTY);
        assert_eq!(distribution([(1000, 3), (5000, 1), (1_000_000, 1)]), JAVA_FIVE);
        assert_eq!(distribution([(2000, 9999), (3_000_000, 1)]), JAVA_DEEP);
        assert_eq!(distribution((0..60).map(|i| (20_000 + 997 * i * i, 1))), JAVA_SIXTY);
    }

    #[test]
    fn percentile_steps_report_the_level_and_the_buckets_highest_value() {
        let mut h = new_histogram();
        h.record_n(1000, 3).unwrap();
        h.record(5000).unwrap();
        let steps: Vec<PercentileStep> = PercentileSteps::new(&h, 5).collect();
        // 3 of 4 values (75 %) are in the first bucket: it reports every level up to 75 %
        // (0, 10, … 50, 55, … 75), the next bucket the next level only, then the 100 % row.
        let first: Vec<f64> = steps.iter().take_while(|s| s.value == 1000).map(|s| s.percentile).collect();
        assert_eq!(first, [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 55.0, 60.0, 65.0, 70.0, 75.0]);
        // 5000 ns is in a bucket of width 4 (2048 sub-buckets, 3 digits): its highest value is 5003.
        let last = &steps[first.len()..];
        assert_eq!(
            last,
            [
                PercentileStep { value: 5003, percentile: 77.5, total_count: 4 },
                PercentileStep { value: 5003, percentile: 100.0, total_count: 4 }
            ]
        );
        assert_eq!(PercentileSteps::new(&new_histogram(), 5).count(), 0);
    }

    #[test]
    fn fixed_point_is_javas_half_up_of_the_shortest_digits() {
        // Expected strings from Java 17's String.format(Locale.US, "%.Nf", v).
        for (value, decimals, java) in [
            (0.9997802734375, 12, "0.999780273438"),
            (3072.0000000006985, 12, "3072.000000000699"),
            (10621376.07934197, 12, "10621376.079341970000"),
            (0.825, 2, "0.83"),
            (2.5, 0, "3"),
            (0.0005, 3, "0.001"),
            (0.000_049, 3, "0.000"),
            (99.9995, 3, "100.000"),
            (0.0, 3, "0.000"),
            (f64::INFINITY, 2, "Infinity"),
        ] {
            assert_eq!(JavaFixed(value, decimals).to_string(), java, "{value:e} to {decimals}");
        }
        assert_eq!(format!("{:>8}", JavaFixed(1.5, 2)), "    1.50");
    }
}

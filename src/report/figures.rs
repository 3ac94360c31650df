//! SVG figures of experiment reports (plotters' SVG backend: no fonts or system libraries;
//! text is left to the SVG viewer's sans-serif).

use super::ReportError;
use super::statistics::quantile_sorted;
use crate::config::Config;
use crate::control::Scheme;
use crate::plan::RunResult;
use crate::record::{TrajectoryRow, file_error, read_trajectory};
use hdrhistogram::Histogram;
use plotters::prelude::*;
use std::path::Path;

fn colour(scheme: Scheme) -> RGBColor {
    match scheme {
        Scheme::Lmpc => RGBColor(31, 119, 180),
        Scheme::Nmpc => RGBColor(214, 39, 40),
        Scheme::Rnn => RGBColor(44, 160, 44),
        Scheme::Qp => RGBColor(148, 103, 189),
    }
}

/// For `map_err` while drawing the figure `path`: the plotting library's error, naming the file.
fn drawing<E: std::error::Error + Send + Sync>(
    path: &Path,
) -> impl Fn(DrawingAreaErrorKind<E>) -> ReportError + Copy + '_ {
    move |e| ReportError::Content { path: path.to_path_buf(), message: format!("cannot draw it: {e}") }
}

fn load(result: &RunResult) -> Result<Vec<TrajectoryRow>, ReportError> {
    let path = result.dir.join("trajectory.csv");
    let file = std::fs::File::open(&path).map_err(file_error(&path))?;
    Ok(read_trajectory(std::io::BufReader::new(file)).map_err(|e| e.in_file(&path))?)
}

/// One quantity of a row.
type Pick = fn(&TrajectoryRow) -> f64;

/// What a panel draws dashed as its reference.
#[derive(Clone, Copy)]
enum Reference {
    /// Nothing.
    None,
    /// The zero line.
    Zero,
    /// Component i of x_ref(k): the set-point, or the moving reference along its path.
    State(usize),
}

struct Panel {
    label: &'static str,
    pick: Pick,
    reference: Reference,
    /// An angle: each run's series (and the reference) is unwrapped, so a heading that
    /// crosses ±π is drawn continuous instead of jumping by 2π.
    angle: bool,
}

/// `values` made continuous: each step by its difference wrapped into (−π, π].
fn unwrapped(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for v in values {
        let next = match out.last() {
            Some(&prev) if v.is_finite() && prev.is_finite() => prev + crate::model::wrap_angle(v - prev),
            _ => v,
        };
        out.push(next);
    }
    out
}

/// The dash pattern of a scheme's line (dash, gap in px; a gap of 0 is solid): MPC-QP and
/// MPC-RNN often coincide, so the one drawn on top is dashed and the other stays visible.
fn dashes(scheme: Scheme) -> (u32, u32) {
    match scheme {
        Scheme::Lmpc | Scheme::Nmpc => (1, 0),
        Scheme::Rnn => (14, 6),
        Scheme::Qp => (4, 6),
    }
}

/// x, y and ψ against their reference, in NED.
fn pose_panels() -> [Panel; 3] {
    [
        Panel { label: "x, north [m]", pick: |r| r.state[0], reference: Reference::State(0), angle: false },
        Panel { label: "y, east [m]", pick: |r| r.state[1], reference: Reference::State(1), angle: false },
        Panel {
            label: "ψ from north, clockwise [rad]",
            pick: |r| r.state[2],
            reference: Reference::State(2),
            angle: true,
        },
    ]
}

/// The applied τ (body frame).
fn input_panels() -> [Panel; 3] {
    [
        Panel { label: "τ_X [N]", pick: |r| r.command[0], reference: Reference::None, angle: false },
        Panel { label: "τ_Y [N]", pick: |r| r.command[1], reference: Reference::None, angle: false },
        Panel { label: "τ_N [N·m]", pick: |r| r.command[2], reference: Reference::None, angle: false },
    ]
}

/// A run's values of `panel`, unwrapped if it is an angle.
fn panel_values(panel: &Panel, rows: &[TrajectoryRow]) -> Vec<f64> {
    let values = rows.iter().map(|r| (panel.pick)(r));
    if panel.angle { unwrapped(values) } else { values.collect() }
}

/// The reference curve of `panel` at the ticks of `rows`, (t, value), unwrapped for an angle.
fn reference_curve(panel: &Panel, path: &crate::control::ReferencePath, rows: &[TrajectoryRow]) -> Vec<(f64, f64)> {
    let curve = raw_reference_curve(panel, path, rows);
    if !panel.angle {
        return curve;
    }
    let values = unwrapped(curve.iter().map(|&(_, v)| v));
    curve.iter().zip(values).map(|(&(t, _), v)| (t, v)).collect()
}

fn raw_reference_curve(panel: &Panel, path: &crate::control::ReferencePath, rows: &[TrajectoryRow]) -> Vec<(f64, f64)> {
    match panel.reference {
        Reference::None => Vec::new(),
        Reference::Zero => rows.iter().map(|r| (r.t, 0.0)).collect(),
        Reference::State(i) => rows.iter().map(|r| (r.t, path.at(r.tick)[i])).collect(),
    }
}

/// Tick labels for an axis spanning [lo, hi]: enough decimals for ticks a tenth of the span
/// apart, and never "-0.0" (a tick at zero that rounding signed).
fn ticks(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs().max(1e-12);
    let decimals = (-(span / 10.0).log10().floor()).clamp(0.0, 6.0) as usize;
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        match text.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_owned(),
            _ => text,
        }
    }
}

/// A panel's per-tick quartiles over one scheme's seeds, (t, value) each.
struct Quartiles {
    runs: usize,
    q1: Vec<(f64, f64)>,
    median: Vec<(f64, f64)>,
    q3: Vec<(f64, f64)>,
}

impl Quartiles {
    /// Over the ticks every run has.
    fn of(panel: &Panel, runs: &[Vec<TrajectoryRow>]) -> Self {
        let series: Vec<Vec<f64>> = runs.iter().map(|rows| panel_values(panel, rows)).collect();
        let k = series.iter().map(Vec::len).min().unwrap_or(0);
        let mut q = Self { runs: runs.len(), q1: Vec::new(), median: Vec::new(), q3: Vec::new() };
        let Some(first) = runs.first() else { return q };
        for i in 0..k {
            let mut at: Vec<f64> = series.iter().map(|v| v[i]).filter(|v| v.is_finite()).collect();
            at.sort_by(f64::total_cmp);
            let t = first[i].t;
            q.q1.push((t, quantile_sorted(&at, 0.25)));
            q.median.push((t, quantile_sorted(&at, 0.5)));
            q.q3.push((t, quantile_sorted(&at, 0.75)));
        }
        q
    }
}

/// A figure of stacked panels against time: for each scheme the median over its seeds per tick
/// (dashed for MPC-RNN and MPC-QP, which often coincide) and, shaded, their interquartile range;
/// the reference dashed in black where there is one.
fn time_panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    schemes: &[(Scheme, Vec<Vec<TrajectoryRow>>)],
    reference: &crate::control::ReferencePath,
    ts: f64,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let root = SVGBackend::new(path, (1400, 360 * panels.len() as u32 + 100)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(50);
    top.titled(title, ("sans-serif", 22)).map_err(err)?;
    // The legend in its own strip above the panels: it never covers data. Dashed entries are
    // the schemes drawn dashed, and the reference.
    let (strip, body) = body.split_vertically(40);
    let mut entries: Vec<(String, RGBColor, bool)> =
        schemes.iter().map(|(s, _)| (s.title().to_owned(), colour(*s), dashes(*s).1 > 0)).collect();
    entries.push(("reference".into(), BLACK, true));
    legend_strip(path, &strip, &entries)?;
    let areas = body.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let t_end = schemes.iter().flat_map(|(_, runs)| runs).flatten().map(|r| r.t).fold(ts, f64::max);
        let quartiles: Vec<(Scheme, Quartiles)> =
            schemes.iter().map(|(scheme, runs)| (*scheme, Quartiles::of(panel, runs))).collect();
        let longest = schemes.iter().flat_map(|(_, runs)| runs).max_by_key(|rows| rows.len());
        let curve = longest.map(|rows| reference_curve(panel, reference, rows)).unwrap_or_default();
        // The axis spans what is drawn (the bands, the medians, the reference), not every
        // seed: one runaway seed must not squash the rest into a line.
        let drawn = quartiles.iter().flat_map(|(_, q)| q.q1.iter().chain(&q.q3).chain(&q.median)).chain(&curve);
        let (mut lo, mut hi) = drawn
            .map(|&(_, v)| v)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        let pad = ((hi - lo) * 0.08).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(panel.label)
            .y_label_formatter(&ticks(lo - pad, hi + pad))
            .x_label_formatter(&ticks(0.0, t_end))
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(err)?;
        for (scheme, q) in quartiles {
            let c = colour(scheme);
            if q.runs > 1 {
                let outline: Vec<(f64, f64)> = q.q1.iter().copied().chain(q.q3.iter().rev().copied()).collect();
                chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.15)))).map_err(err)?;
            }
            let (dash, gap) = dashes(scheme);
            let style = c.stroke_width(2);
            if gap == 0 {
                chart.draw_series(LineSeries::new(q.median, style)).map_err(err)?;
            } else {
                chart.draw_series(DashedLineSeries::new(q.median, dash, gap, style)).map_err(err)?;
            }
        }
        if !curve.is_empty() {
            chart.draw_series(DashedLineSeries::new(curve, 8, 6, BLACK.stroke_width(1))).map_err(err)?;
        }
    }
    root.present().map_err(err)
}

/// Figures 3.3–3.11 of the chapter: positions and heading against the reference, inputs,
/// velocities and estimation errors, each caption ending in `label`. Returns (file name,
/// caption) pairs.
pub fn tracking_figures(
    config: &Config,
    results: &[&RunResult],
    schemes: &[Scheme],
    dir: &Path,
    label: &str,
) -> Result<Vec<(String, String)>, ReportError> {
    let mut data = Vec::new();
    for &scheme in schemes {
        let mut runs: Vec<&&RunResult> = results.iter().filter(|r| r.spec.scheme == scheme).collect();
        runs.sort_by_key(|r| r.spec.seed);
        let rows = runs.iter().map(|r| load(r)).collect::<Result<Vec<_>, _>>()?;
        data.push((scheme, rows));
    }
    let ts = config.scenario.ts;
    let reference = config.reference_path();
    let figures: Vec<(&str, String, Vec<Panel>)> = vec![
        (
            "positions.svg",
            format!(
                "Figures 3.3–3.6: position and heading against the set-point, {label} (medians over the seeds, bands: IQR)"
            ),
            pose_panels().into(),
        ),
        (
            "inputs.svg",
            format!("Figure 3.7: applied inputs, {label} (medians over the seeds, bands: IQR)"),
            input_panels().into(),
        ),
        (
            "velocities.svg",
            format!("Figure 3.8: velocities, {label} (medians over the seeds, bands: IQR)"),
            vec![
                Panel { label: "u, surge [m/s]", pick: |r| r.state[3], reference: Reference::State(3), angle: false },
                Panel {
                    label: "v, sway to starboard [m/s]",
                    pick: |r| r.state[4],
                    reference: Reference::State(4),
                    angle: false,
                },
                Panel {
                    label: "r, yaw rate [rad/s]",
                    pick: |r| r.state[5],
                    reference: Reference::State(5),
                    angle: false,
                },
            ],
        ),
        (
            "estimation_errors.svg",
            format!("Figures 3.9–3.11: estimation errors x − x̂, {label} (medians over the seeds, bands: IQR)"),
            vec![
                Panel {
                    label: "x − x̂ [m]",
                    pick: |r| r.state[0] - r.estimate[0],
                    reference: Reference::Zero,
                    angle: false,
                },
                Panel {
                    label: "y − ŷ [m]",
                    pick: |r| r.state[1] - r.estimate[1],
                    reference: Reference::Zero,
                    angle: false,
                },
                Panel {
                    label: "ψ − ψ̂ [rad]",
                    pick: |r| crate::model::wrap_angle(r.state[2] - r.estimate[2]),
                    reference: Reference::Zero,
                    angle: false,
                },
            ],
        ),
    ];
    let mut list = Vec::new();
    for (file, caption, panels) in figures {
        time_panels(&dir.join(file), &caption, &panels, &data, &reference, ts)?;
        list.push((file.to_owned(), caption));
    }
    Ok(list)
}

/// A time in µs as a short label on a log axis (1 µs, 10 µs, 1 ms, 1 s, …).
fn duration_label(us: &f64) -> String {
    let (value, unit) = if *us >= 1e6 {
        (us / 1e6, "s")
    } else if *us >= 1e3 {
        (us / 1e3, "ms")
    } else {
        (*us, "µs")
    };
    let text = format!("{value:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    format!("{text} {unit}")
}

fn percentile_label(x: &f64) -> String {
    // x = 1/(1 − p)
    let p = 100.0 * (1.0 - 1.0 / x);
    if *x <= 1.0 {
        "0%".into()
    } else if p < 99.0 {
        format!("{p:.0}%")
    } else {
        format!("{p}%")
    }
}

/// The ticks of a percentile axis x = 1/(1 − p) up to `x_max`: 0 %, 90 %, 99 %, 99.9 %, …
/// (plotters' own choice on a short log range crowds labels that round alike, "89%90%90%").
fn nines(x_max: f64) -> Vec<f64> {
    std::iter::successors(Some(1.0_f64), |x| Some(x * 10.0)).take_while(|x| *x <= x_max).collect()
}

/// The ticks of a log axis from `lo` to `hi`: 1, 2 and 5 times each power of ten between.
fn one_two_five(lo: f64, hi: f64) -> Vec<f64> {
    let first = lo.log10().floor() as i32;
    let last = hi.log10().ceil() as i32;
    (first..=last).flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e))).filter(|v| (lo..=hi).contains(v)).collect()
}

/// A curve's colour in [`latency_percentiles`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurveColour {
    /// The scheme's, as in the tracking figures.
    Scheme(Scheme),
    /// The controller id's, as in [`switch_timeline`].
    Controller(u32),
}

/// The HdrHistogram percentile plot: latency against 1/(1 − p), both on log axes.
pub fn latency_percentiles(curves: &[(String, CurveColour, Histogram<u64>)], path: &Path) -> Result<(), ReportError> {
    let err = drawing(path);
    let root = SVGBackend::new(path, (1200, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut points = Vec::new();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut x_max: f64 = 10.0;
    for (name, c, h) in curves {
        let mut curve = Vec::new();
        for v in h.iter_quantiles(5) {
            let q = v.quantile_iterated_to();
            if q >= 1.0 {
                break;
            }
            let x = 1.0 / (1.0 - q);
            let y = v.value_iterated_to().max(1) as f64 / 1e3;
            lo = lo.min(y);
            hi = hi.max(y);
            x_max = x_max.max(x);
            curve.push((x, y));
        }
        let c = match *c {
            CurveColour::Scheme(scheme) => colour(scheme),
            CurveColour::Controller(id) => controller_colour(id),
        };
        points.push((name.clone(), c, curve));
    }
    if !lo.is_finite() {
        (lo, hi) = (0.1, 10.0);
    }
    let mut chart = ChartBuilder::on(&root)
        .caption("Per-tick compute, percentile distribution", ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(80)
        .build_cartesian_2d(
            (1.0..x_max * 1.2).log_scale().with_key_points(nines(x_max * 1.2)),
            (lo * 0.8..hi * 1.25).log_scale().with_key_points(one_two_five(lo * 0.8, hi * 1.25)),
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("percentile (log scale of 1 / (1 − p))")
        .y_desc("compute per tick [time, log scale]")
        .x_label_formatter(&percentile_label)
        .y_label_formatter(&duration_label)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(err)?;
    for (name, c, curve) in points {
        chart
            .draw_series(LineSeries::new(curve, c.stroke_width(2)))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

/// A legend drawn in its own strip above the panels, so it never hides data: one entry per
/// (label, colour, dashed).
fn legend_strip<DB: DrawingBackend>(
    path: &Path,
    area: &DrawingArea<DB, plotters::coord::Shift>,
    entries: &[(String, RGBColor, bool)],
) -> Result<(), ReportError> {
    let err = drawing(path);
    let (width, height) = area.dim_in_pixel();
    // Entries side by side, each as wide as its label (~8.6 px per character at 16 px), on a
    // second row when the first is full: none overprints another.
    let widths: Vec<i32> =
        entries.iter().map(|(label, _, _)| 70 + (8.6 * label.chars().count() as f64) as i32).collect();
    let rows = if widths.iter().sum::<i32>() + 20 > width as i32 { 2 } else { 1 };
    let mut at = Vec::new();
    let (mut x, mut row) = (20, 0);
    for w in &widths {
        if x + w > width as i32 && row + 1 < rows {
            (x, row) = (20, row + 1);
        }
        at.push((x, if rows == 1 { height as i32 / 2 } else { 12 + 20 * row }));
        x += w;
    }
    for ((label, c, dashed), &(x, y)) in entries.iter().zip(&at) {
        if *dashed {
            for k in 0..3 {
                area.draw(&PathElement::new(vec![(x + 12 * k, y), (x + 12 * k + 7, y)], c.stroke_width(2)))
                    .map_err(err)?;
            }
        } else {
            area.draw(&PathElement::new(vec![(x, y), (x + 31, y)], c.stroke_width(3))).map_err(err)?;
        }
        area.draw(&Text::new(label.clone(), (x + 40, y - 8), ("sans-serif", 16))).map_err(err)?;
    }
    Ok(())
}

/// One cell of a horizon sweep as the runtime figure draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HorizonPoint {
    /// The scheme.
    pub scheme: Scheme,
    /// N.
    pub horizon: usize,
    /// Nu.
    pub control_horizon: usize,
    /// Mean per-tick compute (µs): the mean over seeds of each run's mean.
    pub mean_us: f64,
    /// Half-width of its 95 % confidence interval over the seeds (µs; NaN below 2 seeds).
    pub mean_ci95_us: f64,
}

/// Experiment 2's figure: mean per-tick compute against N, one panel per Nu, ours solid and the
/// chapter's dashed.
pub fn runtime_vs_horizon(
    grid: &[HorizonPoint],
    schemes: &[Scheme],
    controls: &[usize],
    path: &Path,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let root = SVGBackend::new(path, (1400, 580)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, root) = root.split_vertically(40);
    top.titled(
        "Table 3.7 as a figure: mean per-tick compute against N, per Nu (bars: 95 % CI over the seeds; dashed: the chapter's)",
        ("sans-serif", 20),
    )
    .map_err(err)?;
    let (strip, root) = root.split_vertically(44);
    let mut entries = Vec::new();
    for &scheme in schemes {
        entries.push((format!("{} (ours)", scheme.title()), colour(scheme), false));
        if grid.iter().any(|g| {
            g.scheme == scheme && super::chapter::horizon_runtime_s(scheme, g.horizon, g.control_horizon).is_some()
        }) {
            entries.push((format!("{} (chapter)", scheme.title()), colour(scheme), true));
        }
    }
    legend_strip(path, &strip, &entries)?;
    let (n_lo, n_hi) = grid.iter().fold((usize::MAX, 0), |(a, b), c| (a.min(c.horizon), b.max(c.horizon)));
    let ours = grid.iter().flat_map(|c| [c.mean_us - c.mean_ci95_us, c.mean_us + c.mean_ci95_us]).filter(|v| *v > 0.0);
    let theirs = grid
        .iter()
        .filter_map(|c| super::chapter::horizon_runtime_s(c.scheme, c.horizon, c.control_horizon))
        .map(|s| s * 1e6);
    let (lo, hi) = ours.chain(theirs).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo.is_finite() { (lo * 0.6, hi * 1.6) } else { (1.0, 10.0) };
    let panels = root.split_evenly((1, controls.len().max(1)));
    for (area, &nu) in panels.iter().zip(controls) {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("Nu = {nu}"), ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d((n_lo as f64 - 0.3)..(n_hi as f64 + 0.3), (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("prediction horizon N")
            .y_desc("per-tick compute [time, log scale]")
            .x_labels(n_hi - n_lo + 1)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&duration_label)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(err)?;
        for &scheme in schemes {
            let c = colour(scheme);
            let mut cells: Vec<&HorizonPoint> =
                grid.iter().filter(|g| g.scheme == scheme && g.control_horizon == nu).collect();
            cells.sort_by_key(|g| g.horizon);
            chart
                .draw_series(LineSeries::new(cells.iter().map(|g| (g.horizon as f64, g.mean_us)), c.stroke_width(2)))
                .map_err(err)?;
            chart
                .draw_series(cells.iter().map(|g| Circle::new((g.horizon as f64, g.mean_us), 4, c.filled())))
                .map_err(err)?;
            // The 95 % confidence interval of the mean over the seeds, capped at both ends; an
            // interval reaching below the log axis (mean − CI ≤ 0 µs) ends at it uncapped.
            let intervals: Vec<(f64, f64, f64, bool)> = cells
                .iter()
                .filter(|g| g.mean_ci95_us.is_finite())
                .map(|g| {
                    let low = g.mean_us - g.mean_ci95_us;
                    (g.horizon as f64, low.max(lo), g.mean_us + g.mean_ci95_us, low > lo)
                })
                .collect();
            chart
                .draw_series(
                    intervals
                        .iter()
                        .map(|&(n, low, high, _)| PathElement::new(vec![(n, low), (n, high)], c.stroke_width(2))),
                )
                .map_err(err)?;
            let caps = intervals.iter().flat_map(|&(n, low, high, capped)| {
                let cap = |v: f64| PathElement::new(vec![(n - 0.06, v), (n + 0.06, v)], c.stroke_width(2));
                std::iter::once(cap(high)).chain(capped.then(|| cap(low)))
            });
            chart.draw_series(caps).map_err(err)?;
            let published: Vec<(f64, f64)> = cells
                .iter()
                .filter_map(|g| {
                    super::chapter::horizon_runtime_s(scheme, g.horizon, nu).map(|s| (g.horizon as f64, s * 1e6))
                })
                .collect();
            if !published.is_empty() {
                chart.draw_series(DashedLineSeries::new(published, 8, 6, c.stroke_width(2))).map_err(err)?;
            }
        }
    }
    root.present().map_err(err)
}

/// Colours for controller ids in one run's figures (id 0, τ held, is grey).
pub fn controller_colour(id: u32) -> RGBColor {
    const PALETTE: [RGBColor; 6] = [
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    if id == 0 { RGBColor(128, 128, 128) } else { PALETTE[(id as usize - 1) % PALETTE.len()] }
}

/// One run against time, coloured by the controller applied at each tick, with the switch
/// instants as dashed verticals: x, y, ψ against the set-point and the applied τ.
/// `controllers` are the (id, label) pairs of the legend; `switches` (t, label) pairs.
pub fn switch_timeline(
    path: &Path,
    title: &str,
    rows: &[TrajectoryRow],
    reference: &crate::control::ReferencePath,
    controllers: &[(u32, String)],
    switches: &[(f64, String)],
) -> Result<(), ReportError> {
    let err = drawing(path);
    let [x, y, psi] = pose_panels();
    let [tx, ty, tn] = input_panels();
    let panels = [x, y, psi, tx, ty, tn];
    let root = SVGBackend::new(path, (1400, 230 * panels.len() as u32 + 110)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(50);
    top.titled(title, ("sans-serif", 24)).map_err(err)?;
    let (strip, body) = body.split_vertically(44);
    let mut entries: Vec<(String, RGBColor, bool)> =
        controllers.iter().map(|(id, label)| (label.clone(), controller_colour(*id), false)).collect();
    entries.push(("switch".into(), BLACK, true));
    legend_strip(path, &strip, &entries)?;
    let t_end = rows.last().map_or(1.0, |r| r.t.max(1e-9));
    for (index, (area, panel)) in body.split_evenly((panels.len(), 1)).iter().zip(&panels).enumerate() {
        let label = panel.label;
        let curve = reference_curve(panel, reference, rows);
        let series = panel_values(panel, rows);
        let values = series.iter().copied().chain(curve.iter().map(|&(_, v)| v)).filter(|v| v.is_finite());
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(if index + 1 == panels.len() { 44 } else { 24 })
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(if index + 1 == panels.len() { "t [s]" } else { "" })
            .y_desc(label)
            .y_label_formatter(&ticks(lo - pad, hi + pad))
            .x_label_formatter(&ticks(0.0, t_end))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(err)?;
        // Each segment takes the colour of the controller applied at its end tick.
        chart
            .draw_series(rows.windows(2).zip(series.windows(2)).map(|(w, v)| {
                PathElement::new(
                    vec![(w[0].t, v[0]), (w[1].t, v[1])],
                    controller_colour(w[1].controller).stroke_width(2),
                )
            }))
            .map_err(err)?;
        if !curve.is_empty() {
            chart.draw_series(DashedLineSeries::new(curve, 8, 6, BLACK.mix(0.5).stroke_width(1))).map_err(err)?;
        }
        for (t, text) in switches {
            chart
                .draw_series(DashedLineSeries::new(vec![(*t, lo - pad), (*t, hi + pad)], 6, 4, BLACK.stroke_width(1)))
                .map_err(err)?;
            if index == 0 {
                chart
                    .draw_series(std::iter::once(Text::new(text.clone(), (*t, hi + pad * 0.2), ("sans-serif", 14))))
                    .map_err(err)?;
            }
        }
    }
    root.present().map_err(err)
}

/// The colour of a success rate in [0, 1]: red (0) through yellow to green (1); grey if none.
fn rate_colour(rate: Option<f64>) -> RGBColor {
    let Some(p) = rate.filter(|p| p.is_finite()) else { return RGBColor(210, 210, 210) };
    let p = p.clamp(0.0, 1.0);
    let (r, g) = if p < 0.5 { (215.0, 48.0 + 2.0 * p * 167.0) } else { (215.0 - 2.0 * (p - 0.5) * 189.0, 215.0) };
    RGBColor(r as u8, g as u8, 60)
}

/// Experiment 3's heat map: one panel per scheme, a row per cell and a column per disturbance
/// model, each square coloured by its success rate and labelled with it in percent.
pub fn success_heat_map(
    title: &str,
    cells: &[String],
    models: &[crate::config::DisturbanceModel],
    schemes: &[Scheme],
    rate: &dyn Fn(&str, crate::config::DisturbanceModel, Scheme) -> Option<f64>,
    path: &Path,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let (row_h, col_w, label_w) = (30_i32, 90_i32, 150_i32);
    let panel_w = label_w + col_w * models.len() as i32 + 30;
    let height = 150 + row_h * cells.len() as i32;
    let window =
        SVGBackend::new(path, ((panel_w * schemes.len().max(1) as i32) as u32, height as u32)).into_drawing_area();
    window.fill(&WHITE).map_err(err)?;
    let (top, root) = window.split_vertically(40);
    top.titled(title, ("sans-serif", 20)).map_err(err)?;
    for (p, &scheme) in schemes.iter().enumerate() {
        let x0 = p as i32 * panel_w;
        root.draw(&Text::new(scheme.title().to_owned(), (x0 + 10, 12), ("sans-serif", 18))).map_err(err)?;
        for (j, model) in models.iter().enumerate() {
            let x = x0 + label_w + col_w * j as i32;
            root.draw(&Text::new(model.name().to_owned(), (x + 20, 50), ("sans-serif", 15))).map_err(err)?;
        }
        for (i, cell) in cells.iter().enumerate() {
            let y = 75 + row_h * i as i32;
            root.draw(&Text::new(cell.clone(), (x0 + 10, y + 8), ("sans-serif", 14))).map_err(err)?;
            for (j, &model) in models.iter().enumerate() {
                let x = x0 + label_w + col_w * j as i32;
                let r = rate(cell, model, scheme);
                root.draw(&Rectangle::new([(x, y), (x + col_w - 4, y + row_h - 4)], rate_colour(r).filled()))
                    .map_err(err)?;
                let text = r.map_or_else(|| "–".to_owned(), |v| format!("{:.0} %", 100.0 * v));
                root.draw(&Text::new(text, (x + 22, y + 7), ("sans-serif", 14))).map_err(err)?;
            }
        }
    }
    root.present().map_err(err)
}

/// The envelope's heat maps: a title, a panel per (row, column) — e.g. distance and current ×
/// yaw-rate limit — labelled above, and in each panel a square per (N, Nu) (N along x, Nu
/// down, both axes labelled), coloured by `rate(row, column, N, Nu)` and labelled with it in
/// percent; a blank square where there is no such pair (Nu > N).
pub fn envelope_heat_maps(
    title: &str,
    rows: &[String],
    columns: &[String],
    (ns, nus): (&[usize], &[usize]),
    rate: &dyn Fn(usize, usize, usize, usize) -> Option<f64>,
    path: &Path,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let (square_w, square_h, left, head) = (52_i32, 24_i32, 70_i32, 62_i32);
    // Wide enough for the panel's two label lines (~7 px per character at 13 px).
    let longest = rows.iter().chain(columns).map(|l| l.chars().count()).max().unwrap_or(0) as i32;
    let panel_w = (left + square_w * ns.len() as i32 + 24).max(7 * longest + 24);
    let panel_h = head + square_h * nus.len() as i32 + 30;
    let width = (panel_w * columns.len().max(1) as i32).max(10 * title.chars().count() as i32 + 40);
    let height = 50 + panel_h * rows.len().max(1) as i32;
    let window = SVGBackend::new(path, (width as u32, height as u32)).into_drawing_area();
    window.fill(&WHITE).map_err(err)?;
    let (top, root) = window.split_vertically(50);
    top.titled(title, ("sans-serif", 20)).map_err(err)?;
    let text = |s: String, at: (i32, i32), size: i32| Text::new(s, at, ("sans-serif", size));
    for (i, row) in rows.iter().enumerate() {
        for (j, column) in columns.iter().enumerate() {
            let (x0, y0) = (j as i32 * panel_w, i as i32 * panel_h);
            root.draw(&text(row.clone(), (x0 + 8, y0 + 4), 13)).map_err(err)?;
            root.draw(&text(column.clone(), (x0 + 8, y0 + 20), 13)).map_err(err)?;
            root.draw(&text("Nu \\ N".to_owned(), (x0 + 8, y0 + 42), 12)).map_err(err)?;
            for (a, &n) in ns.iter().enumerate() {
                let x = x0 + left + square_w * a as i32;
                root.draw(&text(format!("N = {n}"), (x + 4, y0 + 42), 12)).map_err(err)?;
                for (b, &nu) in nus.iter().enumerate() {
                    let y = y0 + head + square_h * b as i32;
                    if a == 0 {
                        root.draw(&text(format!("Nu = {nu}"), (x0 + 8, y + 5), 12)).map_err(err)?;
                    }
                    let Some(r) = rate(i, j, n, nu) else { continue };
                    let corner = (x + square_w - 3, y + square_h - 3);
                    root.draw(&Rectangle::new([(x, y), corner], rate_colour(Some(r)).filled())).map_err(err)?;
                    root.draw(&text(format!("{:.0} %", 100.0 * r), (x + 10, y + 5), 12)).map_err(err)?;
                }
            }
        }
    }
    root.present().map_err(err)
}

/// One bar of [`error_bars`]: a group's mean and standard deviation in one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorBar {
    /// The cell's index (its row in `cells`).
    pub cell: usize,
    /// The scheme.
    pub scheme: Scheme,
    /// The disturbance model.
    pub disturbance: crate::config::DisturbanceModel,
    /// Mean over the seeds.
    pub mean: f64,
    /// Sample standard deviation over the seeds.
    pub std: f64,
}

/// Error bars: per cell (a scenario cell of experiment 3, or a reading of experiment 1), a
/// mean ± standard deviation bar for each scheme and model (filled marker: `input`, open:
/// `none`), on a log axis labelled `y_label`, with `tolerance` dashed (the success tolerance,
/// or the yaw-rate limit at 1).
pub fn error_bars(
    title: &str,
    cells: &[String],
    models: &[crate::config::DisturbanceModel],
    schemes: &[Scheme],
    bars: &[ErrorBar],
    (tolerance, y_label): (f64, &str),
    path: &Path,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let root = SVGBackend::new(path, (1400, 660)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.titled(title, ("sans-serif", 20)).map_err(err)?;
    let (strip, body) = rest.split_vertically(44);
    let entries: Vec<(String, RGBColor, bool)> =
        schemes.iter().map(|&s| (s.title().to_owned(), colour(s), false)).collect();
    legend_strip(path, &strip, &entries)?;
    let values =
        bars.iter().flat_map(|b| [b.mean, b.mean + b.std]).chain([tolerance]).filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo.is_finite() { (lo * 0.5, hi * 2.0) } else { (1e-3, 1.0) };
    let n = cells.len().max(1);
    let mut chart = ChartBuilder::on(&body)
        .margin(12)
        .x_label_area_size(90)
        .y_label_area_size(80)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), (lo..hi).log_scale())
        .map_err(err)?;
    let names = cells.to_vec();
    chart
        .configure_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                names.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .x_label_style(("sans-serif", 13).into_font().transform(FontTransform::Rotate90))
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .disable_x_mesh()
        .draw()
        .map_err(err)?;
    let slots = (schemes.len() * models.len()).max(1);
    let width = 0.8 / slots as f64;
    for b in bars {
        let (Some(si), Some(mi)) =
            (schemes.iter().position(|s| *s == b.scheme), models.iter().position(|m| *m == b.disturbance))
        else {
            continue;
        };
        if !(b.mean.is_finite() && b.mean > 0.0) {
            continue;
        }
        let x = b.cell as f64 - 0.4 + width * ((si * models.len() + mi) as f64 + 0.5);
        let c = colour(b.scheme);
        let top = if b.std.is_finite() { b.mean + b.std } else { b.mean };
        let bottom = if b.std.is_finite() { (b.mean - b.std).max(lo) } else { b.mean };
        chart
            .draw_series(std::iter::once(PathElement::new(vec![(x, bottom), (x, top)], c.stroke_width(2))))
            .map_err(err)?;
        let style =
            if b.disturbance == crate::config::DisturbanceModel::Input { c.filled() } else { c.stroke_width(2) };
        chart.draw_series(std::iter::once(Circle::new((x, b.mean), 4, style))).map_err(err)?;
    }
    chart
        .draw_series(DashedLineSeries::new(
            vec![(-0.5, tolerance), (n as f64 - 0.5, tolerance)],
            8,
            6,
            BLACK.stroke_width(1),
        ))
        .map_err(err)?;
    root.present().map_err(err)
}

/// The vehicle's path in the plane (y against x) for each of `results` (one seed: a run per
/// scheme and model; solid `input`, dashed `none`), with the reference path in black and the
/// start marked.
pub fn plane_trajectories(
    config: &Config,
    results: &[&RunResult],
    label: &str,
    path: &Path,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let mut runs = Vec::new();
    for r in results {
        runs.push((r.spec.scheme, r.spec.disturbance, load(r)?));
    }
    let reference = config.reference_path();
    let ticks = runs.iter().map(|(_, _, rows)| rows.len() as u64).max().unwrap_or(0);
    let ref_curve: Vec<(f64, f64)> = (0..=ticks).map(|k| reference.at(k)).map(|x| (x[0], x[1])).collect();
    let points = runs
        .iter()
        .flat_map(|(_, _, rows)| rows.iter().map(|r| (r.state[0], r.state[1])))
        .chain(ref_curve.iter().copied());
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        (x_lo, x_hi, y_lo, y_hi) = (x_lo.min(x), x_hi.max(x), y_lo.min(y), y_hi.max(y));
    }
    if !x_lo.is_finite() {
        (x_lo, x_hi, y_lo, y_hi) = (-1.0, 1.0, -1.0, 1.0);
    }
    let pad = ((x_hi - x_lo).max(y_hi - y_lo) * 0.08).max(1e-3);
    let root = SVGBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(50);
    top.titled(&format!("The vehicle in the plane, {label}"), ("sans-serif", 22)).map_err(err)?;
    let (strip, body) = body.split_vertically(44);
    // One entry per scheme and one per line style: nine labels would not fit.
    let mut entries: Vec<(String, RGBColor, bool)> = Vec::new();
    for (scheme, _, _) in &runs {
        if !entries.iter().any(|(name, _, _)| name == scheme.name()) {
            entries.push((scheme.name().to_owned(), colour(*scheme), false));
        }
    }
    let grey = RGBColor(110, 110, 110);
    entries.extend([
        ("input".to_owned(), grey, false),
        ("none".to_owned(), grey, true),
        ("reference".into(), BLACK, false),
    ]);
    legend_strip(path, &strip, &entries)?;
    let mut chart = ChartBuilder::on(&body)
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d((x_lo - pad)..(x_hi + pad), (y_lo - pad)..(y_hi + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x, north [m]")
        .y_desc("y, east [m]")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(err)?;
    for (scheme, model, rows) in &runs {
        let c = colour(*scheme);
        let line: Vec<(f64, f64)> =
            rows.iter().map(|r| (r.state[0], r.state[1])).filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
        if *model == crate::config::DisturbanceModel::None {
            chart.draw_series(DashedLineSeries::new(line, 8, 6, c.stroke_width(2))).map_err(err)?;
        } else {
            chart.draw_series(LineSeries::new(line, c.stroke_width(2))).map_err(err)?;
        }
    }
    if reference.is_moving() {
        chart.draw_series(LineSeries::new(ref_curve.clone(), BLACK.stroke_width(1))).map_err(err)?;
    }
    if let Some(&goal) = ref_curve.first() {
        chart.draw_series(std::iter::once(Cross::new(goal, 8, BLACK.stroke_width(2)))).map_err(err)?;
    }
    let start = config.scenario.initial_position;
    chart.draw_series(std::iter::once(Circle::new((start[0], start[1]), 6, BLACK.stroke_width(2)))).map_err(err)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_never_read_minus_zero() {
        let f = ticks(-1.0, 1.0);
        assert_eq!([f(&-0.0), f(&-0.001), f(&0.2), f(&-0.2)], ["0.0", "0.0", "0.2", "-0.2"]);
        assert_eq!(ticks(0.0, 200.0)(&40.0), "40");
        assert_eq!(ticks(0.0, 0.02)(&0.004), "0.004");
    }

    #[test]
    fn an_unwrapped_heading_is_continuous_across_pi() {
        let v = unwrapped([3.1, -3.1, -3.0, 3.0].into_iter());
        let two_pi = std::f64::consts::TAU;
        assert!((v[1] - (-3.1 + two_pi)).abs() < 1e-12 && (v[3] - 3.0).abs() < 1e-12, "{v:?}");
        assert!(v.windows(2).all(|w| (w[1] - w[0]).abs() < 0.3), "{v:?}");
    }
}

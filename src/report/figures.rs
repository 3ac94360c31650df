//! SVG figures of experiment reports (plotters' SVG backend: no fonts or system libraries;
//! text is left to the SVG viewer's sans-serif).

use super::ReportError;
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

struct Panel {
    label: &'static str,
    pick: Pick,
    reference: Option<f64>,
}

/// A figure of stacked panels against time: for each scheme the figure seed's curve and,
/// shaded, the min–max band over all seeds; the reference dashed where there is one.
fn time_panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    schemes: &[(Scheme, Vec<Vec<TrajectoryRow>>)],
    ts: f64,
) -> Result<(), ReportError> {
    let err = drawing(path);
    let root = SVGBackend::new(path, (1400, 360 * panels.len() as u32 + 60)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, body) = root.split_vertically(50);
    top.titled(title, ("sans-serif", 26)).map_err(err)?;
    let areas = body.split_evenly((panels.len(), 1));
    for (index, (area, panel)) in areas.iter().zip(panels).enumerate() {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        let mut t_end: f64 = ts;
        for (_, runs) in schemes {
            for rows in runs {
                for row in rows {
                    let v = (panel.pick)(row);
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                    t_end = t_end.max(row.t);
                }
            }
        }
        if let Some(r) = panel.reference {
            lo = lo.min(r);
            hi = hi.max(r);
        }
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
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(err)?;
        for (scheme, runs) in schemes {
            let c = colour(*scheme);
            if runs.len() > 1 {
                let k = runs.iter().map(Vec::len).min().unwrap_or(0);
                let band_lo = (0..k).map(|i| {
                    let v = runs.iter().map(|r| (panel.pick)(&r[i])).fold(f64::INFINITY, f64::min);
                    (runs[0][i].t, v)
                });
                let band_hi: Vec<(f64, f64)> = (0..k)
                    .map(|i| (runs[0][i].t, runs.iter().map(|r| (panel.pick)(&r[i])).fold(f64::NEG_INFINITY, f64::max)))
                    .collect();
                let outline: Vec<(f64, f64)> = band_lo.chain(band_hi.into_iter().rev()).collect();
                chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.15)))).map_err(err)?;
            }
            if let Some(rows) = runs.first() {
                chart
                    .draw_series(LineSeries::new(rows.iter().map(|r| (r.t, (panel.pick)(r))), c.stroke_width(2)))
                    .map_err(err)?
                    .label(scheme.title())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)));
            }
        }
        if let Some(r) = panel.reference {
            chart
                .draw_series(DashedLineSeries::new(vec![(0.0, r), (t_end, r)], 8, 6, BLACK.stroke_width(1)))
                .map_err(err)?
                .label("reference")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK));
        }
        if index == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .label_font(("sans-serif", 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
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
    let reference = config.reference();
    let seed = config.experiment.first_seed;
    let figures: Vec<(&str, String, Vec<Panel>)> = vec![
        (
            "positions.svg",
            format!(
                "Figures 3.3–3.6: position and heading against the set-point, {label} (seed {seed}; bands: all seeds)"
            ),
            vec![
                Panel { label: "x [m]", pick: |r| r.state[0], reference: Some(reference[0]) },
                Panel { label: "y [m]", pick: |r| r.state[1], reference: Some(reference[1]) },
                Panel { label: "ψ [rad]", pick: |r| r.state[2], reference: Some(reference[2]) },
            ],
        ),
        (
            "inputs.svg",
            format!("Figure 3.7: applied inputs, {label} (seed {seed}; bands: all seeds)"),
            vec![
                Panel { label: "τ_X [N]", pick: |r| r.command[0], reference: None },
                Panel { label: "τ_Y [N]", pick: |r| r.command[1], reference: None },
                Panel { label: "τ_N [N·m]", pick: |r| r.command[2], reference: None },
            ],
        ),
        (
            "velocities.svg",
            format!("Figure 3.8: velocities, {label} (seed {seed}; bands: all seeds)"),
            vec![
                Panel { label: "u [m/s]", pick: |r| r.state[3], reference: Some(0.0) },
                Panel { label: "v [m/s]", pick: |r| r.state[4], reference: Some(0.0) },
                Panel { label: "r [rad/s]", pick: |r| r.state[5], reference: Some(0.0) },
            ],
        ),
        (
            "estimation_errors.svg",
            format!("Figures 3.9–3.11: estimation errors x − x̂, {label} (seed {seed}; bands: all seeds)"),
            vec![
                Panel { label: "x − x̂ [m]", pick: |r| r.state[0] - r.estimate[0], reference: Some(0.0) },
                Panel { label: "y − ŷ [m]", pick: |r| r.state[1] - r.estimate[1], reference: Some(0.0) },
                Panel {
                    label: "ψ − ψ̂ [rad]",
                    pick: |r| crate::model::wrap_angle(r.state[2] - r.estimate[2]),
                    reference: Some(0.0),
                },
            ],
        ),
    ];
    let mut list = Vec::new();
    for (file, caption, panels) in figures {
        time_panels(&dir.join(file), &caption, &panels, &data, ts)?;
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
        .build_cartesian_2d((1.0..x_max * 1.2).log_scale(), (lo * 0.8..hi * 1.25).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("latency")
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
    let slot = (width as i32 - 40) / entries.len().max(1) as i32;
    let y = height as i32 / 2;
    for (i, (label, c, dashed)) in entries.iter().enumerate() {
        let x = 20 + slot * i as i32;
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
    let root = SVGBackend::new(path, (1400, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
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
            .x_desc("N")
            .y_desc("per-tick compute")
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
            // The 95 % confidence interval of the mean over the seeds.
            chart
                .draw_series(cells.iter().filter(|g| g.mean_ci95_us.is_finite()).map(|g| {
                    let n = g.horizon as f64;
                    let bottom = (g.mean_us - g.mean_ci95_us).max(lo);
                    PathElement::new(vec![(n, bottom), (n, g.mean_us + g.mean_ci95_us)], c.stroke_width(2))
                }))
                .map_err(err)?;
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
    reference: &crate::model::StateVector,
    controllers: &[(u32, String)],
    switches: &[(f64, String)],
) -> Result<(), ReportError> {
    let err = drawing(path);
    let panels: [(&str, Pick, Option<f64>); 6] = [
        ("x [m]", |r| r.state[0], Some(reference[0])),
        ("y [m]", |r| r.state[1], Some(reference[1])),
        ("ψ [rad]", |r| r.state[2], Some(reference[2])),
        ("τ_X [N]", |r| r.command[0], None),
        ("τ_Y [N]", |r| r.command[1], None),
        ("τ_N [N·m]", |r| r.command[2], None),
    ];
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
    for (index, (area, (label, pick, reference))) in body.split_evenly((panels.len(), 1)).iter().zip(panels).enumerate()
    {
        let values = rows.iter().map(pick).chain(reference).filter(|v| v.is_finite());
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
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .draw()
            .map_err(err)?;
        // Each segment takes the colour of the controller applied at its end tick.
        chart
            .draw_series(rows.windows(2).map(|w| {
                PathElement::new(
                    vec![(w[0].t, pick(&w[0])), (w[1].t, pick(&w[1]))],
                    controller_colour(w[1].controller).stroke_width(2),
                )
            }))
            .map_err(err)?;
        if let Some(r) = reference {
            chart
                .draw_series(DashedLineSeries::new(vec![(0.0, r), (t_end, r)], 8, 6, BLACK.mix(0.5).stroke_width(1)))
                .map_err(err)?;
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

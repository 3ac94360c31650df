//! Experiment 3 (`config/exp3.toml`, the stress report): every number of a reduced run is
//! recomputed here from the run directories' own files — `trajectory.csv`, `plant.json`,
//! `config.toml` — with plain arithmetic, not the library's metrics code.
#![allow(clippy::disallowed_methods)] // tests time things with the clock itself

#[path = "support/figures.rs"]
mod figures;
#[path = "support/processes.rs"]
mod processes;

use processes::{Leftovers, bin};
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::Command as Process;

/// The mean and sample standard deviation (n − 1), computed here.
fn mean_and_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI { w - std::f64::consts::TAU } else { w }
}

/// One run's numbers, from its files.
#[derive(Debug)]
struct Recomputed {
    final_position: f64,
    final_heading: f64,
    rms_position: f64,
    rms_heading: f64,
    yaw_rate_excess: f64,
    thrust: f64,
    moment: f64,
    fallback_ticks: u64,
    diverged: bool,
    /// Every one of the last round(success_hold / Ts) rows within the tolerances (strictly).
    held: bool,
}

fn recompute(dir: &Path) -> Recomputed {
    let config: auvmpc::config::Config = toml::from_str(&fs::read_to_string(dir.join("config.toml")).unwrap()).unwrap();
    let text = fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let lines: Vec<&str> = text.lines().skip(1).collect();
    let rows: Vec<Vec<f64>> =
        lines.iter().map(|l| l.split(',').take(25).map(|v| v.parse().unwrap()).collect()).collect();
    // `status` is trajectory.csv's column 27 (the README's table; yaw_excess follows it).
    let fallback_ticks = lines.iter().filter(|l| l.split(',').nth(27).unwrap().contains('+')).count() as u64;
    let k = rows.len() as f64;
    let path = config.reference_path();
    let (mut mse, mut effort, mut excess) = ([0.0; 3], [0.0; 3], 0.0_f64);
    for row in &rows {
        let reference = path.at(row[0] as u64);
        for i in 0..3 {
            let e = if i == 2 { wrap(row[2 + i] - reference[i]) } else { row[2 + i] - reference[i] };
            mse[i] += e * e / k;
            effort[i] += row[14 + i] * row[14 + i] / k;
        }
        excess = excess.max((row[7].abs() - config.mpc.yaw_rate_max).max(0.0));
    }
    // Arrival: the errors of each of the last rows, against the reference at its tick.
    let x = &config.experiment;
    let hold = ((x.success_hold / config.scenario.ts).round() as usize).max(1);
    let held = rows[rows.len().saturating_sub(hold)..].iter().all(|row| {
        let reference = path.at(row[0] as u64);
        let (dx, dy) = (row[2] - reference[0], row[3] - reference[1]);
        (dx * dx + dy * dy).sqrt() < x.success_position && wrap(row[4] - reference[2]).abs() < x.success_heading
    });
    let plant: serde_json::Value = serde_json::from_str(&fs::read_to_string(dir.join("plant.json")).unwrap()).unwrap();
    let x: Vec<f64> = plant["final_state"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
    let goal = path.at(rows.len() as u64);
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    Recomputed {
        final_position: (x[0] - goal[0]).hypot(x[1] - goal[1]),
        final_heading: wrap(x[2] - goal[2]).abs(),
        rms_position: (mse[0] + mse[1]).sqrt(),
        rms_heading: mse[2].sqrt(),
        yaw_rate_excess: excess,
        thrust: (effort[0] + effort[1]).sqrt(),
        moment: effort[2].sqrt(),
        fallback_ticks,
        diverged: summary.get("diverged").is_some() && dir.join("estimate_diverged.json").exists(),
        held,
    }
}

/// One number of a run.
type Pick = fn(&Recomputed) -> f64;

fn close(reported: f64, expected: f64, relative: f64) -> bool {
    (reported - expected).abs() <= relative * expected.abs().max(1e-300) || (reported.is_nan() && expected.is_nan())
}

#[test]
fn a_reduced_exp3_report_is_recomputable_from_its_runs() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let overrides = ["experiment.seeds=2", "experiment.schemes=[\"lmpc\",\"nmpc\"]"];
    let mut args = vec!["exp", "--config", "config/exp3.toml", "--out", out.to_str().unwrap(), "--quiet"];
    for o in &overrides {
        args.extend(["--set", o]);
    }
    let result = Process::new(bin("auvctl")).args(&args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(stdout.contains("succeeded") && stdout.contains("report: "), "{stdout}");
    let dir = fs::canonicalize(out.join("exp3/latest")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let report = fs::read_to_string(dir.join("report.md")).unwrap();
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let config =
        auvmpc::config::load(Some(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/exp3.toml")), &overrides)
            .unwrap()
            .config;
    let x = &config.experiment;
    let cells = summary["cells"].as_array().unwrap();
    assert_eq!(cells.len(), x.cells.len() * 2 * 2, "every cell × model × scheme");

    // Each run's resolved configuration has its cell's keys and its model.
    let far5x: toml::Value =
        toml::from_str(&fs::read_to_string(dir.join("runs/ours-far5x-input-nmpc-N9-Nu1-s001/config.toml")).unwrap())
            .unwrap();
    assert_eq!(far5x["scenario"]["setpoint_position"][0].as_float(), Some(12.0));
    assert_eq!(far5x["scenario"]["ticks"].as_integer(), Some(150));
    assert_eq!(far5x["estimator"]["disturbance"].as_str(), Some("input"));
    let chapter: toml::Value =
        toml::from_str(&fs::read_to_string(dir.join("runs/ours-chapter-none-lmpc-N9-Nu1-s002/config.toml")).unwrap())
            .unwrap();
    assert_eq!(chapter["scenario"]["ticks"].as_integer(), Some(100));
    assert_eq!(chapter["estimator"]["disturbance"].as_str(), Some("none"));

    let mut successes_by_model = BTreeMap::new();
    for entry in cells {
        let (cell, model, scheme) = (
            entry["cell"].as_str().unwrap(),
            entry["disturbance"].as_str().unwrap(),
            entry["scheme"].as_str().unwrap(),
        );
        let runs: Vec<Recomputed> = (1..=2)
            .map(|seed| recompute(&dir.join(format!("runs/ours-{cell}-{model}-{scheme}-N9-Nu1-s{seed:03}"))))
            .collect();
        let what = format!("{cell} {model} {scheme}");
        let succeeded = |r: &Recomputed| {
            !r.diverged && [r.rms_position, r.thrust, r.yaw_rate_excess].iter().all(|v| v.is_finite()) && r.held
        };
        let successes = runs.iter().filter(|r| succeeded(r)).count();
        assert_eq!(entry["successes"].as_u64(), Some(successes as u64), "{what}: successes");
        assert_eq!(entry["diverged"].as_u64(), Some(runs.iter().filter(|r| r.diverged).count() as u64), "{what}");
        *successes_by_model.entry(model.to_owned()).or_insert(0) += successes;
        let pairs: [(&str, Pick); 4] = [
            ("final_position", |r| r.final_position),
            ("final_heading", |r| r.final_heading),
            ("rms_position", |r| r.rms_position),
            ("rms_heading", |r| r.rms_heading),
        ];
        for (key, pick) in pairs {
            let (mean, std) = mean_and_std(&runs.iter().map(pick).collect::<Vec<_>>());
            let unit = if key.ends_with("position") { "m" } else { "rad" };
            let (reported, reported_std) =
                (entry[format!("{key}_{unit}")].as_f64().unwrap(), entry[format!("{key}_std")].as_f64().unwrap());
            // Same arithmetic in another order: 1e-9 relative (the CSV's 17 digits round-trip).
            assert!(close(reported, mean, 1e-9), "{what} {key}: {reported} vs {mean}");
            assert!(close(reported_std, std, 1e-6), "{what} {key}_std: {reported_std} vs {std}");
            let shown = auvmpc::report::experiment::shown(reported, reported_std);
            assert!(report.contains(&shown), "{what} {key}: report.md lacks {shown}");
        }
        // The robust summaries: the seeds that did not diverge, their median (of one or two
        // values: exact), the diverged seeds named.
        for (key, pick) in [("final_position_robust", pairs[0].1), ("final_heading_robust", pairs[1].1)] {
            let kept: Vec<f64> = runs.iter().filter(|r| !r.diverged).map(pick).collect();
            let named: Vec<u64> = (1..=2).filter(|s| runs[*s as usize - 1].diverged).collect();
            let robust = &entry[key];
            assert_eq!(robust["n"].as_u64(), Some(kept.len() as u64), "{what} {key}");
            let diverged: Vec<u64> =
                robust["diverged"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
            assert_eq!(diverged, named, "{what} {key}: diverged seeds");
            if !kept.is_empty() {
                let median = kept.iter().sum::<f64>() / kept.len() as f64;
                assert!(close(robust["median"].as_f64().unwrap(), median, 1e-12), "{what} {key}: median");
            }
        }
        let excess = runs.iter().map(|r| r.yaw_rate_excess).fold(0.0, f64::max);
        assert!(close(entry["yaw_rate_excess_max"].as_f64().unwrap(), excess, 1e-9), "{what}: yaw-rate excess");
        let thrust = runs.iter().map(|r| r.thrust).sum::<f64>() / 2.0;
        assert!(close(entry["rms_thrust_n"].as_f64().unwrap(), thrust, 1e-9), "{what}: thrust");
        let moment = runs.iter().map(|r| r.moment).sum::<f64>() / 2.0;
        assert!(close(entry["rms_moment_nm"].as_f64().unwrap(), moment, 1e-9), "{what}: moment");
        let fallbacks: u64 = runs.iter().map(|r| r.fallback_ticks).sum();
        assert_eq!(entry["fallback_ticks"].as_u64(), Some(fallbacks), "{what}: fallback ticks");
        // The latency histograms merged for the group hold every tick of both seeds.
        let hlog = fs::read(dir.join(format!("latency/{cell}-{model}-{scheme}.compute.hlog"))).unwrap();
        let (merged, intervals) = auvmpc::record::latency::read_interval_log(&hlog).unwrap();
        assert_eq!(intervals, 2, "{what}: one interval per run");
        let ticks: u64 = (1..=2)
            .map(|seed| {
                let timing = fs::read_to_string(
                    dir.join(format!("runs/ours-{cell}-{model}-{scheme}-N9-Nu1-s{seed:03}/timing.csv")),
                )
                .unwrap();
                timing.lines().count() as u64 - 1
            })
            .sum();
        assert_eq!(merged.len(), ticks, "{what}: merged histogram");
    }
    // The success table shows every group's count; offset-free estimation is at least as
    // successful overall here (a constant current, a mismatched plant: cells it exists for).
    for cell in &x.cells {
        let table = report.split("## Success rate").nth(1).unwrap().split("\n## ").next().unwrap();
        let row = table.lines().find(|l| l.starts_with(&format!("| `{}` | ", cell.name))).unwrap();
        for scheme in ["lmpc", "nmpc"] {
            for model in ["none", "input"] {
                let entry = cells
                    .iter()
                    .find(|e| e["cell"] == cell.name.as_str() && e["scheme"] == scheme && e["disturbance"] == model)
                    .unwrap();
                assert!(row.contains(&format!(" {}/2 |", entry["successes"])), "success table row {row}");
            }
        }
    }
    assert!(
        successes_by_model["input"] > successes_by_model["none"],
        "offset-free estimation helps across the grid: {successes_by_model:?}"
    );
    for section in ["## Success rate", "## What this shows", "## Per cell", "## Figures", "## How to recompute"] {
        assert!(report.contains(section), "report lacks {section}");
    }
    let figures: Vec<String> = fs::read_dir(dir.join("figures"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .collect();
    for name in ["success.svg", "final_error.svg"] {
        assert!(figures.contains(&name.to_owned()), "{name} in {figures:?}");
    }
    assert_eq!(figures.iter().filter(|n| n.starts_with("trajectories-")).count(), 2, "{figures:?}");
    for name in &figures {
        assert!(report.contains(&format!("figures/{name}")), "report links {name}");
    }
    assert_eq!(figures::check_figures(&dir.join("figures")), figures.len());
}

#[test]
fn the_committed_figures_render_with_a_title_and_labelled_axes() {
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs");
    assert!(figures::check_figures(&docs) >= 1);
}

#[test]
fn bad_cells_are_refused_naming_the_cell_and_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let base = fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/exp3.toml")).unwrap();
    for (cell, words) in [
        ("name = \"x\"\nset = { \"scenario.tickz\" = 3 }", "unknown field `tickz`"),
        (
            "name = \"x\"\nset = { \"scenario.ticks\" = 0 }",
            "cell `x` with estimator.disturbance = none: scenario.ticks",
        ),
        ("name = \"x\"\nset = { \"experiment.seeds\" = 3 }", "cannot change the experiment itself"),
        ("name = \"X y\"", "its name must be 1–24 of a-z"),
        ("name = \"chapter\"", "two cells are named \"chapter\""),
        ("name = \"x\"\nset = { \"estimator.filter\" = \"truth\" }", "with estimator.disturbance = input"),
        ("name = \"x\"\nsett = {}", "unknown field `sett`"),
    ] {
        let path = tmp.path().join("bad.toml");
        fs::write(&path, format!("{base}\n[[experiment.cells]]\n{cell}\n")).unwrap();
        let e = auvmpc::config::load(Some(&path), &[]).unwrap_err().to_string();
        assert!(e.contains(words), "{cell}: {e}");
        let out = Process::new(bin("auvctl"))
            .args(["exp", "--config", path.to_str().unwrap(), "--out", tmp.path().join("o").to_str().unwrap()])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{cell}");
        assert!(!tmp.path().join("o").exists(), "{cell}: nothing written");
    }
}

//! What a run says about itself beside the solver's `solved`: the yaw-rate limit as the plant
//! held it (recomputed here from `trajectory.csv` parsed as text), the prediction formulation
//! it resolved `mpc.prestabilize` to, and the weights `mpc.tuning` resolved to (in the run's
//! own config.toml, which reproduces the run).

use crate::util::{repo_path, run_auvctl, temp_dir};
use std::collections::HashMap;
use std::fs;
use std::path::Path;

/// Runs `auvctl sim` into `out` and returns its summary.json.
fn sim(out: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["sim", "--out", out.to_str().unwrap(), "--force"];
    all.extend_from_slice(args);
    let result = run_auvctl(&all);
    assert_eq!(result.status.code(), Some(0), "{}", String::from_utf8_lossy(&result.stderr));
    serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// trajectory.csv as columns by header name, every value parsed as f64 here (not by the
/// library's reader), but `status`.
fn columns(dir: &Path) -> HashMap<String, Vec<f64>> {
    let text = fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut out: HashMap<String, Vec<f64>> = header.iter().map(|h| ((*h).to_owned(), Vec::new())).collect();
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), header.len(), "{line}");
        for (name, field) in header.iter().zip(fields) {
            if *name != "status" {
                out.get_mut(*name).unwrap().push(field.parse().unwrap());
            }
        }
    }
    out
}

/// Recomputes `metrics.yaw_rate_limit` from the `r` column and checks the `yaw_excess` column;
/// returns (peak/r_max, ticks over).
fn check_yaw_rate_limit(dir: &Path, summary: &serde_json::Value, r_max: f64, ts: f64) -> (f64, u64) {
    let c = columns(dir);
    let (r, excess, tick) = (&c["r"], &c["yaw_excess"], &c["tick"]);
    let mut peak = 0.0_f64;
    let mut peak_tick = 0.0;
    let mut over = 0;
    let mut integral = 0.0;
    for k in 0..r.len() {
        let e = (r[k].abs() - r_max).max(0.0);
        // The column is the plant's excess of that very row: the same number.
        assert_eq!(excess[k], e, "yaw_excess at row {k}");
        if r[k].abs() > peak {
            (peak, peak_tick) = (r[k].abs(), tick[k]);
        }
        over += u64::from(r[k].abs() > r_max);
        integral += e * ts;
    }
    let y = &summary["metrics"]["yaw_rate_limit"];
    assert_eq!(y["r_max"].as_f64(), Some(r_max));
    // The peak, its tick and the count are exact (a maximum and a comparison); the ratio and
    // the integral are the same few operations in the same order: equal to 1e-12 relative.
    assert_eq!(y["peak"].as_f64(), Some(peak));
    assert_eq!(y["peak_tick"].as_f64(), Some(peak_tick));
    assert_eq!(y["ticks_over"].as_u64(), Some(over));
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-300);
    assert!(close(y["peak_ratio"].as_f64().unwrap(), peak / r_max), "{y}");
    assert!(close(y["excess_integral"].as_f64().unwrap(), integral), "{y}: ∫ {integral}");
    assert!(
        close(summary["metrics"]["yaw_rate_excess_max"].as_f64().unwrap(), (peak - r_max).max(0.0)),
        "yaw_rate_excess_max agrees with the peak"
    );
    (peak / r_max, over)
}

#[test]
fn the_plant_side_yaw_rate_metrics_are_recomputed_from_trajectory_csv() {
    let tmp = temp_dir();
    let ts = 0.2;
    // A tight limit that NMPC's diagonal model cannot make the plant hold: exceeded.
    let tight = tmp.path().join("tight");
    let summary = sim(&tight, &["--scheme", "nmpc", "--seed", "1", "--set", "mpc.yaw_rate_max=0.05"]);
    let (ratio, over) = check_yaw_rate_limit(&tight, &summary, 0.05, ts);
    assert!(ratio > 1.0 && over > 0, "the tight limit is exceeded in the plant: {ratio}, {over} ticks");
    // The solver reported every tick solved all the same: the plant's numbers are what says it.
    assert_eq!(summary["metrics"]["unsolved_ticks"], 0, "{}", summary["metrics"]);
    // A limit of 1.5 rad/s, three times the turn's peak (0.5–0.75 rad/s at π/6): held.
    let loose = tmp.path().join("loose");
    let summary = sim(&loose, &["--scheme", "qp", "--seed", "2", "--set", "mpc.yaw_rate_max=1.5"]);
    let (ratio, over) = check_yaw_rate_limit(&loose, &summary, 1.5, ts);
    assert!(ratio < 1.0 && over == 0, "1.5 rad/s is held: {ratio}, {over}");
    assert_eq!(summary["metrics"]["yaw_rate_limit"]["excess_integral"], 0.0);
}

#[test]
fn summary_json_prints_the_resolved_prediction() {
    let tmp = temp_dir();
    let cases: [(&str, &[&str], &str); 7] = [
        // The default, the chapter's rule `auto`, at the chapter's N: held; above N = 11
        // pre-stabilized — printed, so no table hides the switch.
        ("default", &[], "held"),
        ("default12", &["--set", "mpc.horizon=12"], "prestabilized"),
        ("feedback", &["--set", "mpc.prestabilize=feedback", "--set", "mpc.horizon=8"], "prestabilized"),
        ("none", &["--set", "mpc.prestabilize=none"], "held"),
        // `auto` only where it is set: the chapter's rule N > 11.
        ("auto11", &["--set", "mpc.prestabilize=auto", "--set", "mpc.horizon=11"], "held"),
        ("auto12", &["--set", "mpc.prestabilize=auto", "--set", "mpc.horizon=12"], "prestabilized"),
        // The old names, read as aliases.
        ("never", &["--set", "mpc.prestabilize=never", "--set", "mpc.horizon=20"], "held"),
    ];
    for (name, extra, expected) in cases {
        let out = tmp.path().join(name);
        let mut args = vec!["--scheme", "lmpc", "--seed", "1", "--set", "scenario.ticks=5"];
        args.extend_from_slice(extra);
        let summary = sim(&out, &args);
        assert_eq!(summary["prediction"], expected, "{name}");
    }
    // The configuration's default is the chapter's rule `auto`, and its chapter readings `auto`.
    use auvmpc::config::{Config, Prestabilize, Reading};
    let c = Config::default();
    assert_eq!(c.mpc.prestabilize, Prestabilize::Auto);
    for reading in [Reading::Chapter, Reading::ChapterTuned] {
        assert_eq!(c.for_reading(reading).mpc.prestabilize, Prestabilize::Auto, "{reading}");
    }
    assert_eq!(c.for_reading(Reading::Ours).mpc.prestabilize, Prestabilize::Auto);
    // Experiment 2's files pin the chapter's rule (so its trajectories stay what they were).
    for file in ["config/exp2.toml", "config/exp2_long.toml"] {
        let loaded = auvmpc::config::load(Some(&repo_path(file)), &[]).unwrap();
        assert_eq!(loaded.config.mpc.prestabilize, Prestabilize::Auto, "{file}");
    }
}

/// The `[mpc]` table of a run's config.toml.
fn mpc_table(dir: &Path) -> toml::Table {
    let run: toml::Table = toml::from_str(&fs::read_to_string(dir.join("config.toml")).unwrap()).unwrap();
    run["mpc"].as_table().unwrap().clone()
}

fn floats(value: &toml::Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(|v| v.as_float().unwrap()).collect()
}

#[test]
fn bryson_tuning_writes_its_weights_and_the_runs_own_config_reproduces_it() {
    let tmp = temp_dir();
    let first = tmp.path().join("bryson");
    let range = [0.3, 0.25, 0.05, 1.0, 0.4, 0.2];
    let range_arg = format!("mpc.state_range={range:?}");
    let args = ["--scheme", "nmpc", "--seed", "3", "--set", "scenario.ticks=40", "--set", "mpc.tuning=bryson"];
    let mut with_range = args.to_vec();
    with_range.extend_from_slice(&["--set", &range_arg, "--set", "plant.tau_min=[-300, -400, -80]"]);
    sim(&first, &with_range);
    let mpc = mpc_table(&first);
    assert_eq!(mpc["tuning"].as_str(), Some("bryson"));
    // Q_ii = 1/x_i,max², R_jj = 1/max(|tau_min_j|, |tau_max_j|)², computed here; the file holds
    // the shortest round-trip form of the run's f64, so the values are equal to 1e-15 relative
    // (one rounding of 1/r² apart at most).
    let q: Vec<f64> = range.iter().map(|r| 1.0 / (r * r)).collect();
    let r = [1.0 / (400.0 * 400.0), 1.0 / (400.0 * 400.0), 1.0 / (100.0 * 100.0)];
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-15 * y.abs());
    assert!(close(&floats(&mpc["state_weight"]), &q), "{:?} vs {q:?}", mpc["state_weight"]);
    assert!(close(&floats(&mpc["input_rate_weight"]), &r), "{:?} vs {r:?}", mpc["input_rate_weight"]);
    // The run again from its own config.toml alone: the same trajectory, byte for byte.
    let again = tmp.path().join("again");
    sim(&again, &["--scheme", "nmpc", "--seed", "3", "--config", first.join("config.toml").to_str().unwrap()]);
    assert_eq!(fs::read(first.join("trajectory.csv")).unwrap(), fs::read(again.join("trajectory.csv")).unwrap());
    // … and it is not the chapter's tuning's run.
    let chapter = tmp.path().join("chapter");
    sim(&chapter, &["--scheme", "nmpc", "--seed", "3", "--set", "scenario.ticks=40"]);
    assert_ne!(fs::read(first.join("trajectory.csv")).unwrap(), fs::read(chapter.join("trajectory.csv")).unwrap());
    assert_eq!(floats(&mpc_table(&chapter)["state_weight"]), vec![1e4; 6], "the default stays the chapter's");
}

#[test]
fn bryson_tuning_with_other_explicit_weights_is_refused_where_they_are_written() {
    let tmp = temp_dir();
    let file = tmp.path().join("conflict.toml");
    fs::write(&file, "[mpc]\ntuning = \"bryson\"\nstate_weight = [1, 1, 1, 1, 1, 1]\n").unwrap();
    let out = tmp.path().join("out");
    let result =
        run_auvctl(&["sim", "--scheme", "lmpc", "--config", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(&format!("{}:3:1: mpc.state_weight:", file.display())), "located: {stderr}");
    assert!(
        stderr.contains("remove mpc.state_weight") && stderr.contains("mpc.tuning = \"chapter\""),
        "says how to fix it: {stderr}"
    );
    assert!(!out.exists(), "nothing written");
    // The same through --set on the input weights.
    let result = run_auvctl(&[
        "sim",
        "--scheme",
        "lmpc",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "mpc.tuning=bryson",
        "--set",
        "mpc.input_rate_weight=[1, 1, 1]",
    ]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--set mpc.input_rate_weight=[1, 1, 1]: mpc.input_rate_weight:"), "{stderr}");
    // Weights equal to Bryson's (what a resolved file holds) are accepted.
    let resolved = tmp.path().join("resolved.toml");
    fs::write(&resolved, "[mpc]\ntuning = \"bryson\"\ninput_rate_weight = [6.25e-6, 6.25e-6, 1e-4]\n").unwrap();
    let loaded = auvmpc::config::load(Some(&resolved), &[]).unwrap();
    assert_eq!(loaded.config.mpc.state_weight[2], 1.0 / (0.1 * 0.1));
}

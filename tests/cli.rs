//! `auvctl` as a user meets it: exit codes, one-line errors, nothing written on bad input,
//! and the QP and NMPC dumps.

use crate::util::{clarabel_solve, relative_error, run_auvctl, temp_dir};
use auvmpc::record::{NmpcProblemRecord, parse_qp_record};
use std::fs;

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn bad_configurations_exit_2_with_one_line_and_write_nothing() {
    let tmp = temp_dir();
    let cases = [
        ("unknown.toml", "[mpc]\nhorizn = 9\n", ":2:1: mpc.horizn:"),
        ("type.toml", "[mpc]\nhorizon = \"nine\"\n", ":2:11: mpc.horizon:"),
        ("horizon.toml", "[mpc]\nhorizon = 0\n", ":2:1: mpc.horizon:"),
        ("nu.toml", "[mpc]\nhorizon = 3\ncontrol_horizon = 4\n", ":3:1: mpc.control_horizon:"),
        ("ts.toml", "[scenario]\nts = -1\n", ":2:1: scenario.ts:"),
        ("weights.toml", "[mpc]\nstate_weight = [1, 1, 1, 1, 1, -1]\n", ":2:1: mpc.state_weight:"),
        ("limits.toml", "[plant]\ntau_min = [-1, 400, -1]\n", ":2:1: plant.tau_max:"),
        ("feedback.toml", "[nmpc]\nfeedback_tolerance = 0\n", ":2:1: nmpc.feedback_tolerance:"),
        (
            "differenced.toml",
            "[nmpc]\nmethod = \"sqp\"\njacobian = \"forward_difference\"\n",
            " (default value): nmpc.kkt_tolerance:",
        ),
    ];
    for (name, text, expected) in cases {
        let file = tmp.path().join(name);
        fs::write(&file, text).unwrap();
        let out_dir = tmp.path().join(format!("out-{name}"));
        let out = run_auvctl(&[
            "sim",
            "--scheme",
            "rnn",
            "--config",
            file.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        let message = stderr(&out);
        assert_eq!(message.lines().count(), 1, "{name}: one line, got {message:?}");
        assert!(message.contains(&format!("{}{expected}", file.display())), "{name}: {message}");
        assert!(!out_dir.exists(), "{name}: nothing may be written");
    }
}

#[test]
fn bad_arguments_and_overrides_exit_2() {
    let tmp = temp_dir();
    let out_dir = tmp.path().join("out");
    let out = out_dir.to_str().unwrap();
    for args in [
        vec!["sim", "--scheme", "pid", "--out", out],
        vec!["sim", "--out", out],
        vec!["sim", "--scheme", "rnn", "--out", out, "--seed", "minus-one"],
        vec!["sim", "--scheme", "rnn", "--out", out, "--set", "mpc.horizon=0"],
        vec!["sim", "--scheme", "rnn", "--out", out, "--set", "mpc.horizn=9"],
        vec!["sim", "--scheme", "lmpc", "--out", out, "--dump-qp", "/tmp/never.jsonl"],
        vec!["sim", "--scheme", "rnn", "--out", out, "--config", "/nonexistent/exp.toml"],
    ] {
        let result = run_auvctl(&args);
        assert_eq!(result.status.code(), Some(2), "{args:?}: {}", stderr(&result));
        assert!(!out_dir.exists(), "{args:?} wrote output");
    }
}

#[test]
fn a_non_empty_output_directory_is_not_overwritten_without_force() {
    let tmp = temp_dir();
    let out = tmp.path().join("run");
    let args = ["sim", "--scheme", "lmpc", "--out", out.to_str().unwrap()];
    assert!(run_auvctl(&args).status.success());
    let refused = run_auvctl(&args);
    assert_eq!(refused.status.code(), Some(2));
    assert!(stderr(&refused).contains("--force"));
    let forced = run_auvctl(&[&args[..], &["--force"]].concat());
    assert!(forced.status.success(), "{}", stderr(&forced));
}

#[test]
fn sim_prints_a_summary_and_writes_the_run_directory() {
    let tmp = temp_dir();
    let out = tmp.path().join("run");
    let result = run_auvctl(&["sim", "--scheme", "nmpc", "--seed", "3", "--out", out.to_str().unwrap()]);
    assert!(result.status.success(), "{}", stderr(&result));
    let stdout = String::from_utf8_lossy(&result.stdout);
    for words in ["nmpc with ekf", "final |error|", "MSE, tracking", "compute [µs]", "iterations"] {
        assert!(stdout.contains(words), "summary lacks {words:?}:\n{stdout}");
    }
    for file in ["trajectory.csv", "timing.csv", "config.toml", "summary.json"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let timing = fs::read_to_string(out.join("timing.csv")).unwrap();
    assert_eq!(timing.lines().next(), Some("tick,controller,compute_ns,solve_ns"));
    assert_eq!(timing.lines().count(), 101);
    let resolved = auvmpc::config::load(Some(&out.join("config.toml")), &[]).expect("the resolved config reloads");
    assert_eq!(resolved.config, auvmpc::config::Config::default());
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scheme"], "nmpc");
    assert_eq!(summary["compute_us"]["count"], 100);
}

#[test]
fn dump_qp_writes_one_checkable_qp_per_tick() {
    let tmp = temp_dir();
    let out = tmp.path().join("run");
    let dump = tmp.path().join("qps.jsonl");
    let result = run_auvctl(&[
        "sim",
        "--scheme",
        "rnn",
        "--out",
        out.to_str().unwrap(),
        "--dump-qp",
        dump.to_str().unwrap(),
        "--set",
        "mpc.yaw_rate_max=0.05",
    ]);
    assert!(result.status.success(), "{}", stderr(&result));
    let text = fs::read_to_string(&dump).unwrap();
    let records: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).expect("JSON line")).collect();
    assert_eq!(records.len(), 100);
    for (k, record) in records.iter().enumerate().step_by(10) {
        assert_eq!(record["tick"], k);
        assert_eq!(record["neurons"], 12);
        assert!(record["status"].is_string() && record["iterations"].is_u64());
        let (qp, solution) = parse_qp_record(record).expect("a complete QP");
        let (reference, _) = clarabel_solve(&qp);
        assert!(relative_error(&solution, &reference) < 1e-6, "tick {k}");
    }
}

#[test]
fn dump_nmpc_writes_every_ticks_problem_and_changes_nothing() {
    // Held inputs (N = 9, the chapter's) and the pre-stabilized rollout (N = 12, its gain
    // recorded), at 3× the chapter's distance with the yaw-rate limit active. The dump must not
    // touch the loop: the trajectory is the same bytes with and without it. (The records'
    // numbers are checked against an independent rebuild in tests/nmpc_reference.rs.)
    let tmp = temp_dir();
    for (horizon, prestabilize) in [("9", "never"), ("12", "always")] {
        let sim = |name: &str, dump: Option<&std::path::Path>| {
            let out = tmp.path().join(format!("{name}-{horizon}"));
            let n = format!("mpc.horizon={horizon}");
            let p = format!("mpc.prestabilize={prestabilize}");
            let mut args = vec!["sim", "--scheme", "nmpc", "--out", out.to_str().unwrap(), "--set", &n, "--set", &p];
            args.extend(["--set", "mpc.control_horizon=3", "--set", "mpc.yaw_rate_max=0.05"]);
            args.extend(["--set", "scenario.setpoint_position=[7.2, 6.0, 0.785398]", "--set", "scenario.ticks=40"]);
            if let Some(dump) = dump {
                args.extend(["--dump-nmpc", dump.to_str().unwrap()]);
            }
            let result = run_auvctl(&args);
            assert!(result.status.success(), "{}", stderr(&result));
            fs::read_to_string(out.join("trajectory.csv")).unwrap()
        };
        let dump = tmp.path().join(format!("nested/nmpc-{horizon}.jsonl"));
        let dumped = sim("dumped", Some(&dump));
        assert_eq!(dumped, sim("plain", None), "N = {horizon}: the dump changed the loop");
        // `status` is trajectory.csv's column 27 (the README's table; yaw_excess follows it).
        let statuses: Vec<&str> = dumped.lines().skip(1).map(|l| l.split(',').nth(27).unwrap()).collect();
        let text = fs::read_to_string(&dump).unwrap();
        let records: Vec<NmpcProblemRecord> =
            text.lines().map(|l| serde_json::from_str(l).expect("an NmpcProblemRecord per line")).collect();
        assert_eq!(records.len(), 40);
        for (k, record) in records.iter().enumerate() {
            assert_eq!(record.tick, k as u64);
            assert_eq!(
                (record.method.as_str(), record.horizon, record.control_horizon),
                ("lm", horizon.parse().unwrap(), 3)
            );
            assert_eq!(record.references.len(), record.horizon);
            assert_eq!((record.warm_start.len(), record.solution.len()), (9, 9));
            assert!(statuses[k].starts_with(&record.status), "tick {k}: {} vs {}", statuses[k], record.status);
            assert_eq!(record.prestabilized.is_some(), prestabilize == "always");
            assert!(record.terminal.is_none() && record.safeguard.is_none());
            assert_eq!(record.yaw_rate_max, 0.05);
            assert!(record.merit.is_finite() && record.merit > 0.0);
            // U⁰ is the shifted last solution after a solved tick: its first moves are the
            // last solution's later ones (pre-stabilized, less the carried feedback).
            if k > 0 && records[k - 1].status == "solved" && prestabilize == "never" {
                assert_eq!(record.warm_start[..6], records[k - 1].solution[3..]);
            }
        }
        // The solutions are where the solver ended, not where it started.
        assert!(records.iter().filter(|r| r.solution != r.warm_start).count() > 30);
    }
}

#[test]
fn every_bound_is_refused_one_past_it_at_once_and_runs_at_it() {
    // One past a bound: exit 2, one located line naming the bound, nothing written. The
    // refusal happens while the configuration is validated, before anything is created:
    // "nothing written" is what shows nothing started (no timed assertion: the machine is
    // shared).
    let tmp = temp_dir();
    for (i, bound) in crate::config::bounds().into_iter().enumerate() {
        let scheme = if bound.key.starts_with("rnn.") { "rnn" } else { "nmpc" };
        let out_dir = tmp.path().join(format!("past-{i}"));
        let mut args = vec!["sim", "--scheme", scheme, "--out", out_dir.to_str().unwrap()];
        for set in &bound.past {
            args.extend(["--set", set]);
        }
        let refused = run_auvctl(&args);
        let message = stderr(&refused);
        assert_eq!(refused.status.code(), Some(2), "{:?}: {message}", bound.past);
        assert_eq!(message.lines().count(), 1, "{:?}: {message:?}", bound.past);
        assert!(message.contains(&format!(": {}: ", bound.key)) && message.contains(bound.words), "{message}");
        assert!(!out_dir.exists(), "{:?} wrote output", bound.past);

        // At the bound: a short run works (or, where even that is long, e.g. 10⁷ ticks or
        // an experiment, the configuration is accepted).
        let out_dir = tmp.path().join(format!("at-{i}"));
        let mut args = if bound.runnable {
            vec!["sim", "--scheme", scheme, "--out", out_dir.to_str().unwrap(), "--set", "scenario.ticks=2"]
        } else {
            vec!["config", "show"]
        };
        for set in &bound.at {
            args.extend(["--set", set]);
        }
        let accepted = run_auvctl(&args);
        assert!(accepted.status.success(), "{:?}: {}", bound.at, stderr(&accepted));
        if bound.runnable {
            let rows = fs::read_to_string(out_dir.join("trajectory.csv")).unwrap().lines().count();
            assert_eq!(rows, 3, "{:?}: a header and two ticks", bound.at);
        }
    }
}

#[test]
fn sim_and_exp_beyond_the_directory_budget_are_refused_before_writing() {
    let tmp = temp_dir();
    let out = tmp.path().join("out");
    let dump = tmp.path().join("dump/qps.jsonl");
    // MPC-RNN's largest QP (260 variables, 800 rows) dumped every tick: ~6.9 MB per tick.
    let result = run_auvctl(&[
        "sim",
        "--scheme",
        "rnn",
        "--out",
        out.to_str().unwrap(),
        "--dump-qp",
        dump.to_str().unwrap(),
        "--set",
        "mpc.horizon=200",
        "--set",
        "mpc.control_horizon=20",
        "--set",
        "rnn.amplitude_rows=prediction_horizon",
        "--set",
        "scenario.ticks=3000",
    ]);
    let message = stderr(&result);
    assert_eq!(result.status.code(), Some(2), "{message}");
    assert_eq!(message.lines().count(), 1, "{message}");
    assert!(message.contains("beyond the 16.0 GiB") && message.contains("3000 ticks"), "{message}");
    assert!(!out.exists() && !dump.exists(), "nothing may be written");
    // An experiment of 240 runs (3 readings × 4 schemes × 20 seeds) of 10⁷ ticks: hundreds of GiB.
    let result = run_auvctl(&["exp", "--out", out.to_str().unwrap(), "--set", "scenario.ticks=10000000"]);
    let message = stderr(&result);
    assert_eq!(result.status.code(), Some(2), "{message}");
    assert!(message.contains("the experiment would write") && message.contains("240 runs"), "{message}");
    assert!(!out.exists(), "nothing may be written");
}

#[test]
fn envelope_configurations_that_cannot_run_are_refused_with_the_key_and_write_nothing() {
    let tmp = temp_dir();
    let envelope = crate::util::repo_path("config/envelope.toml");
    let envelope = envelope.to_str().unwrap();
    let cases: [(&[&str], &str); 7] = [
        (&["--set", "experiment.grid.setpoint_scale=[0.1234567]"], "experiment.grid.setpoint_scale: each value names"),
        (&["--set", "experiment.report=tracking"], "cells need report = \"stress\" or \"envelope\""),
        (&["--set", "experiment.grid.setpoint_scale=[]"], "experiment.grid.setpoint_scale"),
        (&["--set", "experiment.grid.yaw_rate_max=[0.1, 0.1]"], "experiment.grid.yaw_rate_max"),
        (&["--set", "experiment.grid.current_speed=[-0.2]"], "experiment.grid.current_speed"),
        (&["--set", "experiment.control_horizons=[101]"], "experiment.control_horizons"),
        (&["--set", "experiment.success_hold=0"], "experiment.success_hold"),
    ];
    for (i, (sets, key)) in cases.iter().enumerate() {
        let out_dir = tmp.path().join(format!("case-{i}"));
        let mut args = vec!["exp", "--config", envelope, "--out", out_dir.to_str().unwrap()];
        args.extend_from_slice(sets);
        let refused = run_auvctl(&args);
        let message = stderr(&refused);
        assert_eq!(refused.status.code(), Some(2), "{sets:?}: {message}");
        assert!(message.contains(key), "{sets:?}: {message} lacks {key}");
        assert!(!out_dir.exists(), "{sets:?} wrote output");
    }
    // In process needs the envelope report (the others read the processes' latency files).
    let exp1 = crate::util::repo_path("config/exp1.toml");
    let out_dir = tmp.path().join("in-process-exp1");
    let refused = run_auvctl(&[
        "exp",
        "--config",
        exp1.to_str().unwrap(),
        "--set",
        "experiment.runner=in_process",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let message = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{message}");
    assert!(message.contains("experiment.runner") && message.contains("envelope"), "{message}");
    assert!(!out_dir.exists(), "wrote output");
    // The envelope report needs its axes: an envelope without a grid is refused before it runs.
    let out_dir = tmp.path().join("no-grid");
    let config = tmp.path().join("no-grid.toml");
    let text = fs::read_to_string(envelope).unwrap();
    let without: String = text.split("[experiment.grid]").next().unwrap().to_owned();
    fs::write(&config, without).unwrap();
    let refused = run_auvctl(&["exp", "--config", config.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]);
    let message = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{message}");
    assert!(message.contains("[experiment.grid]"), "{message}");
    assert!(!out_dir.exists(), "wrote output");
}

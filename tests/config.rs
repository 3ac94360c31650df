//! The configuration schema: the shipped file equals the built-in default, and every kind of
//! bad input is reported with its file, line and key.

use crate::util::repo_path;
use auvmpc::config::{Config, ConfigError, load, load::from_str};

#[test]
fn config_exp1_toml_holds_exactly_the_built_in_defaults() {
    let loaded = load(Some(&repo_path("config/exp1.toml")), &[]).expect("config/exp1.toml is valid");
    assert_eq!(loaded.config, Config::default());
}

#[test]
fn the_resolved_configuration_round_trips_through_toml() {
    let config = Config::default();
    let text = toml::to_string(&config).unwrap();
    assert_eq!(from_str("resolved", &text).unwrap(), config);
}

#[test]
fn initial_damping_takes_a_number_or_auto_resolved_by_the_prediction() {
    use auvmpc::config::InitialDamping;
    let at = |text: &str, horizon: usize| {
        let mut c = from_str("t.toml", text).unwrap();
        c.mpc.horizon = horizon;
        (c.nmpc.initial_damping, c.nmpc_settings().lm.initial_damping)
    };
    // `auto` follows the resolved prediction: held (`none`, or the chapter's rule `auto` up to
    // N = 11, the default) takes the chapter's 1e-5; pre-stabilized (`feedback` at every N, or
    // `auto` above N = 11) 1e-6.
    let held = "[mpc]\nprestabilize = \"none\"\n[nmpc]\ninitial_damping = \"auto\"\n";
    let rule = "[mpc]\nprestabilize = \"auto\"\n[nmpc]\ninitial_damping = \"auto\"\n";
    assert_eq!(at(held, 9), (InitialDamping::Auto, 1e-5), "held: the chapter's");
    assert_eq!(at(held, 50), (InitialDamping::Auto, 1e-5), "held at any N");
    assert_eq!(at(rule, 11), (InitialDamping::Auto, 1e-5), "the chapter's rule at N = 11: held");
    assert_eq!(at(rule, 12), (InitialDamping::Auto, 1e-6), "the chapter's rule at N = 12: pre-stabilized");
    assert_eq!(
        at("[nmpc]\ninitial_damping = \"auto\"\n", 9),
        (InitialDamping::Auto, 1e-5),
        "default (auto) at N = 9: held"
    );
    assert_eq!(
        at("[nmpc]\ninitial_damping = \"auto\"\n", 50),
        (InitialDamping::Auto, 1e-6),
        "default at N = 50: pre-stabilized"
    );
    let feedback = "[mpc]\nprestabilize = \"feedback\"\n[nmpc]\ninitial_damping = \"auto\"\n";
    assert_eq!(at(feedback, 9), (InitialDamping::Auto, 1e-6), "feedback at N = 9: pre-stabilized");
    assert_eq!(at("[nmpc]\ninitial_damping = 1e-3\n", 50), (InitialDamping::Value(1e-3), 1e-3), "a number is kept");
    assert_eq!(at("[nmpc]\ninitial_damping = 2\n", 9), (InitialDamping::Value(2.0), 2.0), "an integer too");
    let (location, key, message) = rejected("[nmpc]\ninitial_damping = \"big\"\n");
    assert!(location.starts_with("bad.toml:2:") && key == "nmpc.initial_damping", "{location} {key}");
    assert!(message.contains("a positive number or \"auto\""), "{message}");
    let mut c = Config::default();
    c.nmpc.initial_damping = InitialDamping::Value(3e-7);
    assert_eq!(from_str("resolved", &toml::to_string(&c).unwrap()).unwrap(), c, "a number round-trips");
}

/// (location, key, message) of a rejected text.
fn rejected(text: &str) -> (String, String, String) {
    match from_str("bad.toml", text) {
        Err(ConfigError::Invalid { location, key, message }) => (location, key, message),
        other => panic!("expected a located error, got {other:?}"),
    }
}

#[test]
fn bad_values_are_reported_with_file_line_and_key() {
    let cases: &[(&str, &str, &str, &str)] = &[
        // (text, expected location prefix, key, words in the message)
        ("[mpc]\nhorizn = 9\n", "bad.toml:2:", "mpc.horizn", "unknown field"),
        ("[scenario]\nts = 0.2\n[mpc]\nhorizon = \"nine\"\n", "bad.toml:4:", "mpc.horizon", "invalid type"),
        ("[mpc]\nhorizon = 0\n", "bad.toml:2:", "mpc.horizon", "≥ 1"),
        ("[mpc]\nhorizon = 3\ncontrol_horizon = 5\n", "bad.toml:3:", "mpc.control_horizon", "≤ mpc.horizon"),
        ("[scenario]\nts = 0.0\n", "bad.toml:2:", "scenario.ts", "> 0"),
        ("\n[scenario]\nts = -0.2\n", "bad.toml:3:", "scenario.ts", "> 0"),
        ("[mpc]\nstate_weight = [1, 1, -1, 1, 1, 1]\n", "bad.toml:2:", "mpc.state_weight", "≥ 0"),
        ("[mpc]\ninput_rate_weight = [1, -2, 1]\n", "bad.toml:2:", "mpc.input_rate_weight", "> 0"),
        ("[plant]\ntau_min = [-400, -400, 100]\n", "bad.toml:2:", "plant.tau_max", "plant.tau_min"),
        ("[plant]\ntau_max = [400, -500, 100]\n", "bad.toml:2:", "plant.tau_max", "plant.tau_min"),
        ("[rnn]\nyaw_rate_rows = 12\n", "bad.toml:2:", "rnn.yaw_rate_rows", "≤ mpc.horizon"),
        ("colour = 1\n", "bad.toml:1:", "colour", "unknown field"),
        ("[mpc\nhorizon = 3\n", "bad.toml:1:", "", "expected"),
        ("[estimator]\ndisturbance = \"output\"\n", "bad.toml:2:", "estimator.disturbance", "unknown variant"),
        ("[estimator]\nfilter = \"truth\"\ndisturbance = \"input\"\n", "bad.toml:3:", "estimator.disturbance", "truth"),
        (
            "[scenario]\nsetpoint_velocity = [0.5, 0, 0]\n[estimator]\ndisturbance = \"input\"\n",
            "bad.toml:4:",
            "estimator.disturbance",
            "scenario.setpoint_velocity",
        ),
        ("[scenario]\nreference = \"spiral\"\n", "bad.toml:2:", "scenario.reference", "unknown variant"),
        (
            "[experiment]\ndisturbance_models = [\"none\", \"input\"]\n",
            "bad.toml:2:",
            "experiment.disturbance_models",
            "need report = \"stress\"",
        ),
        (
            "[experiment]\ndisturbance_models = [\"input\", \"input\"]\n",
            "bad.toml:2:",
            "experiment.disturbance_models",
            "once",
        ),
        ("[experiment]\nreport = \"stress\"\n", "bad.toml:2:", "experiment.report", "one reading"),
        ("[experiment]\nsuccess_heading = -0.1\n", "bad.toml:2:", "experiment.success_heading", "> 0"),
        (
            "[scenario]\nreference = \"line\"\nsetpoint_velocity = [0.5, 0, 0]\n",
            "bad.toml:2:",
            "scenario.reference",
            "setpoint_velocity",
        ),
        ("[scenario]\nreference_radius = 0.0\n", "bad.toml:2:", "scenario.reference_radius", "> 0"),
        (
            "[scenario]\nreference = \"circle\"\nreference_speed = 4.0\nreference_radius = 1.0\n",
            "bad.toml:4:",
            "scenario.reference_radius",
            "≤ π rad/s",
        ),
        (
            "[estimator]\ndisturbance_noise_std = [0.1, -1, 0.1]\n",
            "bad.toml:2:",
            "estimator.disturbance_noise_std",
            "≥ 0",
        ),
        (
            "[estimator]\ndisturbance_initial_std = [1, 1, 1e4]\n",
            "bad.toml:2:",
            "estimator.disturbance_initial_std",
            "≤",
        ),
    ];
    for (text, location, key, words) in cases {
        let (got_location, got_key, message) = rejected(text);
        assert!(got_location.starts_with(location), "{text:?}: location {got_location}");
        if !key.is_empty() {
            assert_eq!(&got_key, key, "{text:?}");
        }
        assert!(message.contains(words), "{text:?}: message {message:?}");
        assert!(!message.contains('\n'), "one line: {message:?}");
    }
}

#[test]
fn overrides_are_applied_in_order_and_checked_like_the_file() {
    let set = |s: &[&str]| load(None, &s.iter().map(|x| x.to_string()).collect::<Vec<_>>());
    let c = set(&["mpc.horizon=11", "mpc.control_horizon=5", "estimator.filter=truth", "rnn.rate_limit=[5, 5, 1]"])
        .expect("valid overrides")
        .config;
    assert_eq!((c.mpc.horizon, c.mpc.control_horizon), (11, 5));
    assert_eq!(c.estimator.filter, auvmpc::config::FilterChoice::Truth);
    assert_eq!(c.rnn.rate_limit, Some([5.0, 5.0, 1.0]));
    for (spec, words) in [
        ("mpc.horizn=3", "unknown field"),
        ("mpc.horizon=abc", "invalid type"),
        ("mpc.control_horizon=12", "≤ mpc.horizon"),
        ("warp.drive=1", "unknown table"),
        ("mpc.horizon", "key.path=value"),
    ] {
        match set(&[spec]) {
            Err(ConfigError::Invalid { location, message, .. }) => {
                assert_eq!(location, format!("--set {spec}"));
                assert!(message.contains(words), "{spec}: {message}");
            }
            other => panic!("{spec}: expected an error, got {other:?}"),
        }
    }
}

/// A resource or magnitude bound: `--set` overrides at the bound (accepted) and one past it
/// (refused on `key` with a message naming the bound), plus words of that message.
pub struct Bound {
    /// The key refused one past the bound.
    pub key: &'static str,
    /// Overrides at the bound.
    pub at: Vec<String>,
    /// Overrides one past it.
    pub past: Vec<String>,
    /// Words the refusal contains (the bound).
    pub words: &'static str,
    /// Whether a run at the bound is cheap enough to run a few ticks in a test.
    pub runnable: bool,
}

/// The next f64 above `x`, printed so that TOML reads back exactly that value.
fn up(x: f64) -> String {
    format!("{:?}", x.next_up())
}

/// Every bound of the configuration (src/config/validate.rs), at and one past it.
pub fn bounds() -> Vec<Bound> {
    use auvmpc::config::validate as v;
    use std::f64::consts::PI;
    let b = |key, at: &[String], past: &[String], words, runnable| Bound {
        key,
        at: at.to_vec(),
        past: past.to_vec(),
        words,
        runnable,
    };
    let s = |text: &str| text.to_owned();
    // A controllers' model slow enough for Ts = 60 s (its fastest m/d is 67.6 s).
    // (The diagonal model's bound: its own m/d; the coupled model's is the plant's below.)
    let slow_model = s("model.damping=[0.2, 0.5, 0.04]");
    let diagonal = s("model.structure=diagonal");
    let t_model = 33.8f64 / 7.0;
    let plant = auvmpc::config::Config::default().plant_parameters();
    let t_coupled = v::plant_time_constant(&plant.mass, &plant.damping).expect("the seed's plant has one");
    let coupled_substeps = format!("plant.substeps={}", (t_coupled / 0.05).ceil() + 1.0);
    let mut all = vec![
        b(
            "scenario.ticks",
            &[format!("scenario.ticks={}", v::MAX_TICKS)],
            &[format!("scenario.ticks={}", v::MAX_TICKS + 1)],
            "≤ 10000000",
            false,
        ),
        b(
            "scenario.ts",
            &[s("scenario.ts=60"), s("plant.substeps=1200"), slow_model.clone(), diagonal.clone()],
            &[format!("scenario.ts={}", up(60.0)), s("plant.substeps=1200"), slow_model, diagonal.clone()],
            "[0.001, 60]",
            true,
        ),
        b(
            "scenario.ts",
            &[s("scenario.ts=0.001")],
            &[format!("scenario.ts={:?}", 0.001f64.next_down())],
            "[0.001, 60]",
            true,
        ),
        b(
            "scenario.ts",
            &[format!("scenario.ts={t_model:?}"), s("plant.substeps=97"), diagonal.clone()],
            &[format!("scenario.ts={}", up(t_model)), s("plant.substeps=97"), diagonal],
            "must be ≤ 4.829 s",
            true,
        ),
        b(
            "scenario.ts",
            &[format!("scenario.ts={t_coupled:?}"), coupled_substeps.clone(), s("model.structure=coupled")],
            &[format!("scenario.ts={}", up(t_coupled)), coupled_substeps, s("model.structure=coupled")],
            "the coupled model's fastest time constant",
            true,
        ),
        b(
            "plant.substeps",
            &[s("scenario.ts=0.5"), s("plant.substeps=10")],
            &[format!("scenario.ts={}", up(0.5)), s("plant.substeps=10")],
            "≤ 0.0500 s",
            true,
        ),
        b("plant.substeps", &[s("plant.substeps=10000")], &[s("plant.substeps=10001")], "≤ 10000", true),
        b(
            "scenario.reference_speed",
            &[s("scenario.reference_speed=10")],
            &[format!("scenario.reference_speed={}", up(10.0))],
            "10.0",
            true,
        ),
        b(
            "scenario.reference_radius",
            &[s("scenario.reference_radius=10000")],
            &[format!("scenario.reference_radius={}", up(10_000.0))],
            "10000",
            true,
        ),
        b(
            "plant.mass_scale",
            &[s("plant.mass_scale=10")],
            &[format!("plant.mass_scale={}", up(10.0))],
            "[0.1, 10]",
            true,
        ),
        b(
            "plant.mass_scale",
            &[s("plant.mass_scale=0.1"), s("plant.substeps=20")],
            &[format!("plant.mass_scale={:?}", 0.1f64.next_down()), s("plant.substeps=20")],
            "[0.1, 10]",
            true,
        ),
        b(
            "plant.damping_scale",
            &[s("plant.damping_scale=0.1")],
            &[format!("plant.damping_scale={:?}", 0.1f64.next_down())],
            "[0.1, 10]",
            true,
        ),
        b(
            "plant.damping_scale",
            &[s("plant.damping_scale=10"), s("plant.substeps=20")],
            &[format!("plant.damping_scale={}", up(10.0)), s("plant.substeps=20")],
            "[0.1, 10]",
            true,
        ),
        b("model.substeps", &[s("model.substeps=100")], &[s("model.substeps=101")], "≤ 100", true),
        b("estimator.substeps", &[s("estimator.substeps=100")], &[s("estimator.substeps=101")], "≤ 100", true),
        b("mpc.horizon", &[s("mpc.horizon=200")], &[s("mpc.horizon=201")], "≤ 200", true),
        b(
            "mpc.control_horizon",
            &[s("mpc.horizon=200"), s("mpc.control_horizon=200")],
            &[s("mpc.horizon=200"), s("mpc.control_horizon=201")],
            "≤ 200",
            true,
        ),
        b("nmpc.max_iterations", &[s("nmpc.max_iterations=10000")], &[s("nmpc.max_iterations=10001")], "≤ 10000", true),
        b("rnn.max_iterations", &[s("rnn.max_iterations=100000")], &[s("rnn.max_iterations=100001")], "≤ 100000", true),
        b(
            "experiment.seeds",
            &[s("experiment.seeds=50000"), s("experiment.schemes=[\"rnn\"]"), s("experiment.readings=[\"ours\"]")],
            &[s("experiment.seeds=50001"), s("experiment.schemes=[\"rnn\"]"), s("experiment.readings=[\"ours\"]")],
            "≤ 50000",
            false,
        ),
        // 3 readings × 4 schemes × 4166 seeds = 49 992 runs; 4167 seeds are 50 004.
        b("experiment.seeds", &[s("experiment.seeds=4166")], &[s("experiment.seeds=4167")], "at most 50000", false),
        b(
            "experiment.horizons",
            &[s("experiment.horizons=[8, 200]")],
            &[s("experiment.horizons=[8, 201]")],
            "1..=200",
            false,
        ),
        b(
            "experiment.control_horizons",
            &[s("experiment.horizons=[200]"), s("experiment.control_horizons=[1, 200]")],
            &[s("experiment.horizons=[200]"), s("experiment.control_horizons=[1, 201]")],
            "1..=200",
            false,
        ),
        b(
            "estimator.initial_covariance",
            &[s("estimator.initial_covariance=1e6")],
            &[format!("estimator.initial_covariance={}", up(1e6))],
            "≤ 1000000",
            true,
        ),
        b(
            "mpc.yaw_rate_penalty",
            &[s("mpc.yaw_rate_penalty=1e12")],
            &[format!("mpc.yaw_rate_penalty={}", up(1e12))],
            "≤ 1000000000000",
            true,
        ),
    ];
    // Per-component magnitudes: every component at its bound (signs mixed), then one past.
    let vectors: [(&'static str, Vec<f64>, &'static str); 14] = [
        ("scenario.initial_position", vec![10_000.0, -10_000.0, -2.0 * PI], "10000.0"),
        ("scenario.setpoint_position", vec![-10_000.0, 10_000.0, 2.0 * PI], "10000.0"),
        ("scenario.initial_velocity", vec![10.0, -10.0, PI], "10.0"),
        ("scenario.setpoint_velocity", vec![-10.0, 10.0, -PI], "10.0"),
        ("plant.tau_max", vec![1e6, 1e6, 1e6], "1000000"),
        ("disturbance.drift_std", vec![4000.0, 4000.0], "4000"),
        ("disturbance.drift_initial", vec![-4000.0, 4000.0], "4000"),
        ("disturbance.random_force_scale", vec![4000.0, 4000.0, 1000.0], "1000.0"),
        ("sensor.noise_std", vec![1000.0, 1000.0, PI], "1000.0"),
        ("estimator.measurement_noise_std", vec![1000.0, 1000.0, PI], "1000.0"),
        ("estimator.process_noise_std", vec![1000.0, 1000.0, PI, 10.0, 10.0, PI], "1000.0"),
        ("mpc.state_weight", vec![1e12; 6], "1000000000000"),
        ("estimator.disturbance_noise_std", vec![4000.0, 4000.0, 1000.0], "1000.0"),
        ("estimator.disturbance_initial_std", vec![4000.0, 4000.0, 1000.0], "1000.0"),
    ];
    for (key, at, words) in vectors {
        let list = |values: &[f64]| values.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
        for i in 0..at.len() {
            let mut past = at.clone();
            past[i] = if past[i] < 0.0 { -(-past[i]).next_up() } else { past[i].next_up() };
            all.push(b(key, &[format!("{key}=[{}]", list(&at))], &[format!("{key}=[{}]", list(&past))], words, true));
        }
    }
    all.push(b(
        "plant.tau_min",
        &[s("plant.tau_min=[-1e6, -1e6, -1e6]")],
        &[format!("plant.tau_min=[-{}, -1e6, -1e6]", up(1e6))],
        "1000000",
        true,
    ));
    all.push(b(
        "mpc.input_rate_weight",
        &[s("mpc.input_rate_weight=[1e12, 1e12, 1e12]")],
        &[format!("mpc.input_rate_weight=[1e12, {}, 1e12]", up(1e12))],
        "1000000000000",
        true,
    ));
    all
}

#[test]
fn every_bound_accepts_its_value_and_refuses_one_past_it_naming_the_bound() {
    let set = |s: &[String]| load(None, s);
    for bound in bounds() {
        if let Err(e) = set(&bound.at) {
            panic!("{:?} at the bound: {e}", bound.at);
        }
        match set(&bound.past) {
            Err(ConfigError::Invalid { key, message, location }) => {
                assert_eq!(key, bound.key, "{:?}: {message}", bound.past);
                assert!(message.contains(bound.words), "{:?}: {message:?} lacks {:?}", bound.past, bound.words);
                assert!(message.contains('(') || message.contains(':'), "{:?}: no reason in {message:?}", bound.past);
                assert!(location.starts_with("--set "), "{location}");
            }
            other => panic!("{:?} one past the bound: expected a refusal, got {other:?}", bound.past),
        }
    }
}

#[test]
fn config_exp3_toml_is_valid_and_round_trips_through_its_toml() {
    // `auvctl exp --resume` compares the stored config.toml with the configuration: the cells'
    // values (arrays, floats such as 1e9, strings) must come back equal.
    let loaded = load(Some(&repo_path("config/exp3.toml")), &[]).expect("config/exp3.toml is valid");
    let c = loaded.config;
    assert_eq!(c.experiment.cells.len(), 12);
    assert_eq!(c.experiment.report, auvmpc::config::ReportKind::Stress);
    let text = toml::to_string(&c).unwrap();
    let back: auvmpc::config::Config = toml::from_str(&text).unwrap();
    assert_eq!(back, c);
    // Every planned loop's configuration is its cell's: 12 × 2 × 4 × 20 loops, and the cell
    // `current` sets its keys over the base.
    let runs = auvmpc::plan::experiment_runs(&c);
    assert_eq!(runs.len(), 12 * 2 * 4 * 20);
    let current = c.experiment.cells.iter().position(|cell| cell.name == "current").unwrap();
    let spec = runs.iter().find(|r| r.cell == current).unwrap();
    let run = spec.config(&c);
    assert_eq!(run.disturbance.drift_initial, [3.0, -2.0]);
    assert_eq!(run.scenario.ticks, 150);
    assert!(run.experiment.cells.is_empty(), "a loop's configuration has no cells of its own");
    assert_eq!(spec.dir_name(&c), "ours-current-none-lmpc-N9-Nu1-s001");
}

#[test]
fn a_cell_that_sets_its_own_disturbance_model_runs_with_it_unless_models_are_listed() {
    let text = "[experiment]\nname = \"own\"\nreport = \"stress\"\nreadings = [\"ours\"]\nschemes = [\"lmpc\"]\nseeds = 1\n\
                [[experiment.cells]]\nname = \"plain\"\n\
                [[experiment.cells]]\nname = \"offsetfree\"\nset = { \"estimator.disturbance\" = \"input\" }\n";
    let config = from_str("own.toml", text).unwrap();
    let runs = auvmpc::plan::experiment_runs(&config);
    let models: Vec<_> =
        runs.iter().map(|r| (r.cell, r.disturbance, r.config(&config).estimator.disturbance)).collect();
    use auvmpc::config::DisturbanceModel::{Input, None};
    assert_eq!(models, [(0, None, None), (1, Input, Input)]);
    // Listed models win over the cell's own.
    let listed =
        from_str("own.toml", &text.replace("seeds = 1\n", "seeds = 1\ndisturbance_models = [\"none\"]\n")).unwrap();
    let runs = auvmpc::plan::experiment_runs(&listed);
    assert!(runs.iter().all(|r| r.disturbance == None && r.config(&listed).estimator.disturbance == None));
}

#[test]
fn config_exp2_and_exp3_toml_hold_experiment_1s_scenario_key_for_key() {
    // Their own tables are [experiment]; everything else is experiment 1's (so their numbers are
    // about the same controllers and filters; exp2.toml once kept an older MPC-RNN stop) — but
    // experiment 2's `mpc.prestabilize`, pinned to the chapter's rule `auto` so that its
    // trajectories stay what they were (our default too).
    for file in ["config/exp2.toml", "config/exp2_long.toml", "config/exp3.toml"] {
        let mut c = load(Some(&repo_path(file)), &[]).unwrap().config;
        c.experiment = Config::default().experiment;
        // The controllers' model: diagonal everywhere (the default; coupled is opt-in).
        assert_eq!(c.model.structure, auvmpc::config::ModelStructure::Diagonal, "{file}");
        if file.starts_with("config/exp2") {
            assert_eq!(c.mpc.prestabilize, auvmpc::config::Prestabilize::Auto, "{file}");
            c.mpc.prestabilize = Config::default().mpc.prestabilize;
            // Experiment 2's files pin the chapter's `mpc.terminal_cost = "none"` (its
            // trajectories stay bit for bit); everything else is experiment 1's.
            assert_eq!(c.mpc.terminal_cost, auvmpc::control::TerminalCostKind::None, "{file}");
            c.mpc.terminal_cost = Config::default().mpc.terminal_cost;
        }
        assert_eq!(c, Config::default(), "{file}");
    }
}

#[test]
fn the_model_structure_is_diagonal_by_default_coupled_when_asked_and_diagonal_for_the_chapter_readings() {
    use auvmpc::config::{ModelStructure, Reading};
    // Coupled is opt-in: it did not make the plant hold the yaw-rate limit (README's yaw-rate
    // section: with true-state feedback MPC-QP's peak rose from 1.17 to 1.25 r_max).
    assert_eq!(Config::default().model.structure, ModelStructure::Diagonal);
    let mut ours = Config::default();
    ours.model.structure = ModelStructure::Coupled;
    assert_eq!(ours.control_model().structure(), ModelStructure::Coupled);
    assert_eq!(ours.for_reading(Reading::Ours).control_model().structure(), ModelStructure::Coupled);
    for reading in [Reading::Chapter, Reading::ChapterTuned] {
        let chapter = ours.for_reading(reading);
        assert_eq!(chapter.model.structure, ModelStructure::Diagonal, "{reading:?}");
        assert_eq!(chapter.control_model().structure(), ModelStructure::Diagonal, "{reading:?}");
        assert_eq!(chapter.control_model().parameters().map(|p| p.mass), Some([25.8, 33.8, 2.76]));
    }
    // The coupled model takes plant.mass as written: plant.mass_scale scales the vehicle only.
    let mut scaled = ours.clone();
    scaled.plant.mass_scale = 2.0;
    assert_eq!(scaled.control_model().mass_matrix(), ours.control_model().mass_matrix());
    assert_eq!(ours.control_model().mass_matrix()[(1, 2)], 1.0115);
    assert_eq!(ours.control_model().damping_matrix()[(2, 1)], 0.1);
    assert_eq!(scaled.plant_parameters().mass[(1, 1)], 2.0 * 33.8);
    // Set by name, and refused when misspelt, with its location.
    let diagonal = load(None, &["model.structure=diagonal".to_owned()]).unwrap().config;
    assert_eq!(diagonal.control_model().structure(), ModelStructure::Diagonal);
    assert!(load(None, &["model.structure=full".to_owned()]).is_err());
}

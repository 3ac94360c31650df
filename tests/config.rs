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

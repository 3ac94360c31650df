//! Setting keys of a configuration by their dotted names: `--set key=value` (from
//! [`super::load`]) and the keys of an experiment's cells (`[[experiment.cells]]`, checked by
//! [`super::validate`]). Through the configuration's TOML form, so that every key and every
//! error is the schema's own.

use super::ConfigError;
use super::schema::{CellConfig, Config};
use serde::Deserialize;

/// `config` with `key` set to `value`; an error is located at `location` (where the override
/// was written).
pub(super) fn apply_override(
    config: &Config,
    location: &str,
    key: &str,
    value: toml::Value,
) -> Result<Config, ConfigError> {
    let fail = |message: String| ConfigError::Invalid { location: location.to_owned(), key: key.to_owned(), message };
    let mut root = toml::Value::try_from(config).map_err(|e| fail(e.to_string()))?;
    let segments: Vec<&str> = key.split('.').collect();
    let mut table = root.as_table_mut().ok_or_else(|| fail("configuration is not a table".into()))?;
    for (i, segment) in segments.iter().enumerate() {
        if i + 1 == segments.len() {
            table.insert((*segment).to_owned(), value);
            break;
        }
        let known: Vec<String> = table.keys().cloned().collect();
        table = match table.get_mut(*segment).and_then(toml::Value::as_table_mut) {
            Some(t) => t,
            None => {
                return Err(fail(format!(
                    "unknown table `{}`, expected one of {}",
                    segments[..=i].join("."),
                    known.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
                )));
            }
        };
    }
    Config::deserialize(root).map_err(|e| fail(one_line(e.message())))
}

/// `base` with the keys of `cell` set, and no cells of its own: the configuration of one cell
/// of an experiment (not validated here: [`super::validate::validate`] checks every cell).
/// An error names the cell and the key.
pub fn with_cell(base: &Config, cell: &CellConfig) -> Result<Config, ConfigError> {
    let mut config = base.clone();
    config.experiment.cells.clear();
    config.experiment.grid = None;
    for (key, value) in &cell.set {
        let location = format!("experiment.cells `{}`: \"{key}\" = {value}", cell.name);
        let invalid = |message: String| ConfigError::Invalid { location: location.clone(), key: key.clone(), message };
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(invalid("expected a dotted key such as \"scenario.ticks\"".into()));
        }
        if key == "experiment" || key.starts_with("experiment.") {
            return Err(invalid("a cell cannot change the experiment itself (experiment.*)".into()));
        }
        config = apply_override(&config, &location, key, value.clone())?;
    }
    // `mpc.tuning = "bryson"` (the cell's or the base's) computes the weights from the cell's
    // ranges; a weight the cell sets itself must agree.
    if config.mpc.tuning == super::schema::Tuning::Bryson {
        let sets = |key: &str| cell.set.contains_key(key);
        let explicit = super::tuning::Explicit {
            state_weight: sets("mpc.state_weight"),
            input_rate_weight: sets("mpc.input_rate_weight"),
        };
        super::tuning::resolve_tuning(&mut config, explicit).map_err(|p| ConfigError::Invalid {
            location: format!("experiment.cells `{}`", cell.name),
            key: p.key,
            message: p.message,
        })?;
    }
    Ok(config)
}

/// A message on one line (the TOML parser's span several).
pub(super) fn one_line(message: &str) -> String {
    message.split_whitespace().collect::<Vec<_>>().join(" ")
}

//! Loading a configuration: TOML text (a file or the built-in default) → `--set`
//! overrides → validation → the weights' tuning resolved ([`super::tuning`]), with errors
//! that name the file, line, column and dotted key.

use super::ConfigError;
use super::overrides::{apply_override, one_line};
use super::schema::Config;
use super::tuning::{Explicit, resolve_tuning};
use super::validate::{Problem, validate};
use std::path::Path;
use toml::de::{DeTable, DeValue};

/// A configuration with where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedConfig {
    /// The validated configuration.
    pub config: Config,
    /// The file it was read from, or `None` for the built-in default.
    pub path: Option<String>,
    /// The `--set` overrides applied, in order.
    pub overrides: Vec<String>,
}

/// The largest configuration or plan file read: 1 MiB (a full configuration is ~6 KB, a plan
/// ~7 KB). A larger file is refused before it is read.
pub const MAX_INPUT_BYTES: u64 = 1 << 20;

/// The text of an input file — a configuration or a run plan — refused at once, with the
/// reason, unless it is a regular file (following links) of at most [`MAX_INPUT_BYTES`] in
/// UTF-8: a FIFO without a writer or a device such as /dev/zero must not block or fill memory.
/// Opened without blocking; the size is checked on the opened file too, and no more than the
/// limit is read, so a file that grows meanwhile cannot either.
pub fn read_input_file(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let refuse = |why: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, why);
    let check = |meta: &std::fs::Metadata| {
        let kind = meta.file_type();
        let what = if kind.is_dir() {
            Some("a directory")
        } else if kind.is_fifo() {
            Some("a FIFO")
        } else if kind.is_char_device() || kind.is_block_device() {
            Some("a device")
        } else if kind.is_socket() {
            Some("a socket")
        } else {
            None
        };
        match what {
            Some(what) => Err(refuse(format!("is {what}, not a regular file"))),
            None if meta.len() > MAX_INPUT_BYTES => {
                Err(refuse(format!("is {} bytes, more than the {MAX_INPUT_BYTES} an input file may have", meta.len())))
            }
            None => Ok(()),
        }
    };
    check(&std::fs::metadata(path)?)?;
    let file = std::fs::OpenOptions::new().read(true).custom_flags(nix::fcntl::OFlag::O_NONBLOCK.bits()).open(path)?;
    check(&file.metadata()?)?;
    let mut bytes = Vec::new();
    file.take(MAX_INPUT_BYTES + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_INPUT_BYTES {
        return Err(refuse(format!("grew beyond the {MAX_INPUT_BYTES} bytes an input file may have")));
    }
    String::from_utf8(bytes).map_err(|_| refuse("is not UTF-8 text".to_owned()))
}

/// Loads `path` (or the built-in default), applies `overrides` (`key.path=value`, the value
/// in TOML syntax or a bare word for a string) and validates the result.
pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<LoadedConfig, ConfigError> {
    let (name, text) = match path {
        Some(p) => {
            let name = p.display().to_string();
            let text = read_input_file(p).map_err(|source| ConfigError::Read { path: name.clone(), source })?;
            (Some(name), text)
        }
        None => (None, String::new()),
    };
    let display_name = name.clone().unwrap_or_else(|| "<built-in default>".to_owned());
    let mut config: Config = toml::from_str(&text).map_err(|e| parse_error(&display_name, &text, &e))?;
    let mut overridden = Vec::new();
    for spec in overrides {
        let (key, value) = parse_override(spec)?;
        config = apply_override(&config, &format!("--set {spec}"), &key, value)?;
        overridden.push(key);
    }
    if let Err(problem) = validate(&config) {
        return Err(locate(problem, &display_name, &text, overrides, &overridden));
    }
    resolve_tuning(&mut config, explicit_weights(&text, &overridden))
        .map_err(|p| locate(tuning_problem(p), &display_name, &text, overrides, &overridden))?;
    Ok(LoadedConfig { config, path: name, overrides: overrides.to_vec() })
}

/// Loads and validates TOML text (for tests and embedded configs).
pub fn from_str(name: &str, text: &str) -> Result<Config, ConfigError> {
    let mut config: Config = toml::from_str(text).map_err(|e| parse_error(name, text, &e))?;
    validate(&config).map_err(|p| locate(p, name, text, &[], &[]))?;
    resolve_tuning(&mut config, explicit_weights(text, &[]))
        .map_err(|p| locate(tuning_problem(p), name, text, &[], &[]))?;
    Ok(config)
}

fn tuning_problem(p: super::tuning::Problem) -> Problem {
    Problem { key: p.key, message: p.message, related: p.related }
}

/// Which of the weights `mpc.tuning` may compute the text or an override sets.
fn explicit_weights(text: &str, overridden: &[String]) -> Explicit {
    let given = |key: &str| key_offset(text, key).is_some() || overridden.iter().any(|k| k == key || k == "mpc");
    Explicit { state_weight: given("mpc.state_weight"), input_rate_weight: given("mpc.input_rate_weight") }
}

fn parse_error(name: &str, text: &str, error: &toml::de::Error) -> ConfigError {
    let (location, key) = match error.span() {
        Some(span) => {
            let (line, column) = line_column(text, span.start);
            let key = key_at(text, span.start).unwrap_or_else(|| "(document)".to_owned());
            (format!("{name}:{line}:{column}"), key)
        }
        None => (name.to_owned(), "(document)".to_owned()),
    };
    ConfigError::Invalid { location, key, message: one_line(error.message()) }
}

fn parse_override(spec: &str) -> Result<(String, toml::Value), ConfigError> {
    let invalid = |message: &str| ConfigError::Invalid {
        location: format!("--set {spec}"),
        key: spec.split('=').next().unwrap_or(spec).trim().to_owned(),
        message: message.to_owned(),
    };
    let (key, raw) = spec.split_once('=').ok_or_else(|| invalid("expected key.path=value"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(invalid("expected a dotted key such as mpc.horizon"));
    }
    let raw = raw.trim();
    let value = match toml::from_str::<toml::Table>(&format!("value = {raw}")) {
        Ok(mut table) => table.remove("value").unwrap_or(toml::Value::String(raw.to_owned())),
        Err(_) => toml::Value::String(raw.to_owned()),
    };
    Ok((key.to_owned(), value))
}

fn locate(problem: Problem, name: &str, text: &str, specs: &[String], overridden: &[String]) -> ConfigError {
    let candidates: Vec<&str> =
        std::iter::once(problem.key.as_str()).chain(problem.related.iter().map(String::as_str)).collect();
    // An override of either key first (it is the latest change), then the file.
    let overridden_at = candidates.iter().find_map(|key| overridden.iter().rposition(|k| k == key));
    let location = overridden_at.map(|i| format!("--set {}", specs[i])).or_else(|| {
        candidates.iter().find_map(|key| {
            key_offset(text, key).map(|offset| {
                let (line, column) = line_column(text, offset);
                format!("{name}:{line}:{column}")
            })
        })
    });
    ConfigError::Invalid {
        location: location.unwrap_or_else(|| format!("{name} (default value)")),
        key: problem.key,
        message: problem.message,
    }
}

/// 1-based line and column of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// The dotted key whose key or value span contains `offset`.
fn key_at(text: &str, offset: usize) -> Option<String> {
    let root = DeTable::parse(text).ok()?;
    let mut path = Vec::new();
    descend(root.get_ref(), offset, &mut path).then(|| path.join("."))
}

/// A table opened by a `[header]` spans only its header, so every table is searched,
/// whether or not its own span contains the offset.
fn descend(table: &DeTable<'_>, offset: usize, path: &mut Vec<String>) -> bool {
    for (key, value) in table.iter() {
        path.push(key.get_ref().to_string());
        if let DeValue::Table(inner) = value.get_ref()
            && descend(inner, offset, path)
        {
            return true;
        }
        let span = value.span();
        if key.span().contains(&offset) || (span.start <= offset && offset <= span.end) {
            return true;
        }
        path.pop();
    }
    false
}

/// Byte offset of the key `dotted` in the text, if the text sets it.
fn key_offset(text: &str, dotted: &str) -> Option<usize> {
    let root = DeTable::parse(text).ok()?;
    let mut table = root.get_ref();
    let segments: Vec<&str> = dotted.split('.').collect();
    for (i, segment) in segments.iter().enumerate() {
        let (key, value) = table.iter().find(|(k, _)| k.get_ref() == segment)?;
        if i + 1 == segments.len() {
            return Some(key.span().start);
        }
        match value.get_ref() {
            DeValue::Table(inner) => table = inner,
            _ => return None,
        }
    }
    None
}

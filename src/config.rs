//! Configs at the edges: TOML files and `--set KEY=VALUE` overrides become typed configs
//! here, and nowhere else. Inside the crate every config is its typed struct.

use std::path::Path;

use crate::error::{Error, Result, config_err, format_err};
use crate::train::TrainConfig;

/// Sets `key` (dotted) in a TOML table, creating tables on the way.
pub fn set_key(root: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().filter(|k| !k.is_empty()).ok_or_else(|| config_err(key, "is not a key"))?;
    let mut table = root;
    for p in parts {
        table = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .ok_or_else(|| config_err(key, format!("'{p}' is not a table")))?;
    }
    table.insert(last.to_string(), value);
    Ok(())
}

/// Parses a command-line value as TOML (`0.1`, `[64, 64]`, `true`), or else as a string.
pub fn parse_value(text: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

/// Builds a config from a base table, validating every key.
pub fn config_from_table(table: toml::Table, origin: &str) -> Result<TrainConfig> {
    let text = toml::to_string(&table).map_err(|e| config_err(origin, e))?;
    let cfg = TrainConfig::from_toml(&text, origin)?;
    cfg.validate().map_err(|e| config_err(origin, e))?;
    Ok(cfg)
}

/// Splits `KEY=VALUE` (a `--set` argument) into the key and its value parsed by
/// [`parse_value`].
pub fn parse_set(kv: &str) -> Result<(String, toml::Value)> {
    let (k, v) = kv.split_once('=').ok_or_else(|| config_err(&format!("--set {kv}"), "expected KEY=VALUE"))?;
    Ok((k.trim().to_string(), parse_value(v.trim())))
}

/// Applies `--set KEY=VALUE` arguments to `table`.
pub fn apply_sets(table: &mut toml::Table, sets: &[String]) -> Result<()> {
    for kv in sets {
        let (k, v) = parse_set(kv)?;
        set_key(table, &k, v)?;
    }
    Ok(())
}

/// Reads a TOML file as a table, naming the file in any error.
pub fn read_table(path: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(path).map_err(|err| Error::Io { path: path.display().to_string(), err })?;
    text.parse::<toml::Table>().map_err(|e| format_err(path, e.message()))
}

/// A run's config from an optional TOML file, then `overrides` (flags, in order), then the
/// `--set` arguments; validated.
pub fn train_config(file: Option<&Path>, overrides: &[(&str, toml::Value)], sets: &[String]) -> Result<TrainConfig> {
    let mut table = match file {
        Some(path) => read_table(path)?,
        None => toml::Table::new(),
    };
    for (key, value) in overrides {
        set_key(&mut table, key, value.clone())?;
    }
    apply_sets(&mut table, sets)?;
    config_from_table(table, "config")
}

/// A TOML integer for a flag's value, or an error naming the flag when it does not fit.
pub fn int_value(flag: &str, v: u64) -> Result<toml::Value> {
    i64::try_from(v).map(toml::Value::Integer).map_err(|_| config_err(flag, format!("{v} is above {}", i64::MAX)))
}

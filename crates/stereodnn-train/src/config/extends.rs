//! Config files that start from another (`extends`), and `--set key=value` overrides.

use super::bad;
use crate::TrainError;
use std::path::{Path, PathBuf};

/// How many files one `extends` chain may name: deeper than any curriculum needs, and a bound on
/// what a typo can make the loader read.
pub(super) const MAX_EXTENDS_DEPTH: usize = 16;

/// `path` parsed, with its `extends` chain resolved; `chain` holds the files that led here, to
/// refuse a cycle by naming it.
pub(super) fn load_extended(path: &Path, chain: &mut Vec<PathBuf>) -> Result<toml::Value, TrainError> {
    let file_error = |reason: String| TrainError::ConfigFile { path: path.to_path_buf(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut value: toml::Value = toml::from_str(&text).map_err(|e| file_error(e.to_string()))?;
    let Some(table) = value.as_table_mut() else { return Ok(value) };
    let Some(base) = table.remove("extends") else { return Ok(value) };
    let base = base
        .as_str()
        .map(|b| path.parent().unwrap_or(Path::new("")).join(b))
        .ok_or_else(|| file_error(format!("`extends` must be a file name in quotes, not {base}")))?;
    // Canonical names, so that `a.toml` and `./a.toml` are seen as one file in a cycle.
    let me = std::fs::canonicalize(path).map_err(|e| TrainError::io(path, e))?;
    chain.push(me);
    let base_canonical = std::fs::canonicalize(&base).map_err(|e| TrainError::io(&base, e))?;
    let names = || {
        let names: Vec<String> =
            chain.iter().chain([&base_canonical]).map(|p| p.display().to_string()).collect();
        names.join(" → ")
    };
    if chain.contains(&base_canonical) {
        return Err(file_error(format!("`extends` goes round in a cycle: {}", names())));
    }
    if chain.len() >= MAX_EXTENDS_DEPTH {
        return Err(file_error(format!(
            "`extends` chain is deeper than {MAX_EXTENDS_DEPTH} files: {}",
            names()
        )));
    }
    let mut merged = load_extended(&base, chain)?;
    chain.pop();
    merge_over(&mut merged, value);
    Ok(merged)
}

/// Merges `top` over `base`: tables key by key, any other value (arrays included) replaces.
fn merge_over(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (key, value) in t {
                match b.get_mut(&key) {
                    Some(slot) => merge_over(slot, value),
                    None => {
                        b.insert(key, value);
                    }
                }
            }
        }
        (slot, value) => *slot = value,
    }
}

/// Applies one `key=value` override to a TOML tree (creating tables on the way).
pub fn apply_override(root: &mut toml::Value, assignment: &str) -> Result<(), TrainError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| bad(assignment, "an override must look like key=value (e.g. run.steps=200)"))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad(assignment, "empty key"));
    }
    // A TOML value (number, bool, string in quotes, array); anything else is a bare string.
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = root;
    for part in &parts[..parts.len() - 1] {
        let table = node.as_table_mut().ok_or_else(|| bad(key, format!("{part:?} is not inside a table")))?;
        node = table.entry(part.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
    }
    let table = node.as_table_mut().ok_or_else(|| bad(key, "the parent is not a table"))?;
    table.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// `s` as a TOML basic string literal (quoted, escaped): for `--set key=value` overrides built
/// from paths and names.
pub fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

//! Bounds on the shape of raw config input, checked before anything recursive or costly reads
//! it: how deep a table nests ([`MAX_PATH_DEPTH`], the merge and serde recurse once per level)
//! and how wide one is ([`MAX_TABLE_KEYS`], the error's location tries one key at a time).
//! Iterative: the input may be deep enough to overflow any recursion.

use toml::{Table, Value};

use super::path::MAX_PATH_DEPTH;
use crate::error::Error;

/// The most keys any table of a config may have: several times the widest table of the schema
/// (about 20 keys). A wider table cannot be a config (every table of the schema is a struct that
/// refuses unknown keys), and naming it at once keeps the error's location (one trial
/// deserialisation per key) linear in the input's size.
pub const MAX_TABLE_KEYS: usize = 256;

/// Refuse a table (at any depth, in arrays too) with more than [`MAX_TABLE_KEYS`] keys, naming
/// its path. Iterative, like [`check_depth`].
pub(super) fn check_width(table: &Table) -> Result<(), Error> {
    let wide = |path: &str, n: usize| {
        Error::invalid(
            if path.is_empty() { "config" } else { path },
            format!("a table of {n} keys"),
            format!("at most {MAX_TABLE_KEYS} keys (MAX_TABLE_KEYS; no table of the schema has more than about 20)"),
        )
    };
    if table.len() > MAX_TABLE_KEYS {
        return Err(wide("", table.len()));
    }
    let mut stack: Vec<(String, &Value)> = table.iter().map(|(k, v)| (k.clone(), v)).collect();
    while let Some((path, value)) = stack.pop() {
        match value {
            Value::Table(t) => {
                if t.len() > MAX_TABLE_KEYS {
                    return Err(wide(&path, t.len()));
                }
                stack.extend(t.iter().map(|(k, v)| (format!("{path}.{k}"), v)));
            }
            Value::Array(a) => stack.extend(a.iter().enumerate().map(|(i, v)| (format!("{path}[{}]", i + 1), v))),
            _ => {}
        }
    }
    Ok(())
}

/// Refuse a table nested deeper than [`MAX_PATH_DEPTH`] (tables and arrays both count), naming
/// the start of the deep path. Iterative: the input may be deep enough to overflow any recursion.
pub(super) fn check_depth(table: &Table) -> Result<(), Error> {
    let mut path: Vec<&str> = Vec::new();
    let mut stack: Vec<(usize, &str, &Value)> = table.iter().rev().map(|(k, v)| (0, k.as_str(), v)).collect();
    while let Some((depth, key, value)) = stack.pop() {
        path.truncate(depth);
        path.push(key);
        if depth >= MAX_PATH_DEPTH {
            return Err(too_deep(&path));
        }
        match value {
            Value::Table(t) => stack.extend(t.iter().rev().map(|(k, v)| (depth + 1, k.as_str(), v))),
            Value::Array(a) => stack.extend(a.iter().rev().map(|v| (depth + 1, "[]", v))),
            _ => {}
        }
    }
    Ok(())
}

/// The error of a path (or nesting) deeper than [`MAX_PATH_DEPTH`], showing its first keys.
pub(super) fn too_deep(keys: &[&str]) -> Error {
    let shown: Vec<&str> = keys.iter().take(4).copied().collect();
    Error::invalid(
        "config path",
        format!("`{}.…` ({} or more keys)", shown.join("."), keys.len()),
        format!("at most {MAX_PATH_DEPTH} keys (MAX_PATH_DEPTH; the config schema nests at most 6)"),
    )
}

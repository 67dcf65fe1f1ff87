//! The one grammar of config paths, used by every front end: `--set` overrides
//! ([`super::Layers::set`]), the tuner's search parameters and `set` lists, and Python's
//! overrides. A path is dotted keys with an optional 1-based index into an array at its end:
//! `sim.duration`, `controller.k[2]`.

use toml::{Table, Value};

use crate::error::Error;

/// The most keys a config path may have, in a `--set` path, a file or a dict (array levels count
/// as keys): far above the schema's own nesting, at most 6 levels as in
/// `controller.rbf.joints[1].centres_q[1]`. Deeper input is refused before it is merged:
/// the merge and serde recurse once per level, so a path of 50 000 keys would overflow the stack.
pub const MAX_PATH_DEPTH: usize = 32;

/// A parsed config path: its keys and the optional 1-based index of an array element.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ConfigPath<'a> {
    pub keys: Vec<&'a str>,
    pub index: Option<usize>,
}

/// Split `a.b.c[2]` into keys and an optional 1-based index.
pub fn parse(path: &str) -> Result<ConfigPath<'_>, Error> {
    let bad =
        || Error::invalid("config path", path, "a dotted path with an optional 1-based index, like controller.k[1]");
    let (keys, index) = match path.split_once('[') {
        None => (path, None),
        Some((k, rest)) => {
            let i: usize = rest.strip_suffix(']').ok_or_else(bad)?.parse().map_err(|_| bad())?;
            if i == 0 {
                return Err(bad());
            }
            (k, Some(i))
        }
    };
    let keys: Vec<&str> = keys.split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(bad());
    }
    if keys.len() > MAX_PATH_DEPTH {
        return Err(Error::invalid(
            "config path",
            format!("{} keys", keys.len()),
            format!("at most {MAX_PATH_DEPTH} keys"),
        ));
    }
    Ok(ConfigPath { keys, index })
}

/// Set a value at a config path, creating tables on the way; array elements must exist. An
/// indexed path names an element of the base, so a key missing on the way is reported as
/// unknown (with the keys there are), not as "not an array".
pub fn set(table: &mut Table, path: &str, value: Value) -> Result<(), Error> {
    let ConfigPath { keys, index } = parse(path)?;
    let (last, parents) = keys.split_last().expect("non-empty");
    let unknown = |key: &str, within: &str, t: &Table| {
        let known: Vec<&str> = t.keys().map(String::as_str).collect();
        Error::invalid(
            "config path",
            path,
            format!("a path of the base config: it has no `{key}`{within} (there: {})", known.join(", ")),
        )
    };
    let mut t = table;
    let mut within = String::new();
    for (depth, k) in parents.iter().enumerate() {
        if index.is_some() && !t.contains_key(*k) {
            return Err(unknown(k, &within, t));
        }
        let entry = t.entry(k.to_string()).or_insert_with(|| Value::Table(Table::new()));
        t = entry
            .as_table_mut()
            .ok_or_else(|| Error::invalid("config path", path, format!("a path through tables (`{k}` is a value)")))?;
        within = format!(" in `{}`", keys[..=depth].join("."));
    }
    match index {
        None => {
            t.insert(last.to_string(), value);
        }
        Some(i) => {
            if !t.contains_key(*last) {
                return Err(unknown(last, &within, t));
            }
            let arr = t.get_mut(*last).and_then(Value::as_array_mut).ok_or_else(|| {
                Error::invalid("config path", path, format!("`{last}` to be an array in the base config"))
            })?;
            let n = arr.len();
            let slot = arr
                .get_mut(i - 1)
                .ok_or_else(|| Error::invalid("config path", path, format!("an index in 1..={n}")))?;
            *slot = value;
        }
    }
    Ok(())
}

/// Read a number at a config path.
pub fn get(table: &Table, path: &str) -> Option<f64> {
    let ConfigPath { keys, index } = parse(path).ok()?;
    let mut v = table.get(keys[0])?;
    for k in &keys[1..] {
        v = v.get(k)?;
    }
    if let Some(i) = index {
        v = v.as_array()?.get(i - 1)?;
    }
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

//! Built-in presets: every TOML file of `env/presets/`, embedded at compile time (by
//! `env/build.rs`, so there is no hand-kept list to forget) so the binaries work anywhere and
//! users can read and copy the files. Names under `layers/` are partial configs that presets
//! `extends`; they are not runnable on their own.

include!(concat!(env!("OUT_DIR"), "/presets.rs"));

/// Names of the runnable presets (layers excluded), sorted.
pub fn names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).filter(|n| !n.starts_with("layers/")).collect()
}

/// Names of every embedded file, layers included, sorted.
pub fn all_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).collect()
}

/// The TOML text of a preset or layer.
pub fn text(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

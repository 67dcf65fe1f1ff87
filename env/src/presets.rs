//! Built-in presets: the TOML files of `experiments/presets/`, embedded at compile time so the
//! binaries work anywhere and users can read and copy the files. Names under `layers/` are
//! partial configs that presets `extends`; they are not runnable on their own.

macro_rules! presets {
    ($($name:literal),* $(,)?) => {
        const ALL: &[(&str, &str)] = &[
            $(($name, include_str!(concat!("../../experiments/presets/", $name, ".toml")))),*
        ];
    };
}

presets!(
    "bench-pcc-1khz",
    "paper-exp-asym-pcc",
    "paper-exp-circle-fsmc",
    "paper-exp-circle-pcc",
    "paper-exp-circle-smc",
    "paper-exp-sine-fsmc",
    "paper-exp-sine-pcc",
    "paper-exp-sine-smc",
    "paper-sim-fsmc-k10",
    "paper-sim-fsmc-k15",
    "paper-sim-fsmc-k5",
    "paper-sim-pcc-k10",
    "paper-sim-pcc-k15",
    "paper-sim-pcc-k5",
    "paper-sim-smc-k10",
    "paper-sim-smc-k15",
    "paper-sim-smc-k5",
    "layers/paper-circle",
    "layers/paper-exp",
    "layers/paper-sim",
);

/// Names of the runnable presets (layers excluded), sorted.
pub fn names() -> Vec<&'static str> {
    let mut v: Vec<_> = ALL.iter().map(|(n, _)| *n).filter(|n| !n.starts_with("layers/")).collect();
    v.sort_unstable();
    v
}

/// The TOML text of a preset or layer.
pub fn text(name: &str) -> Option<&'static str> {
    ALL.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

//! What the integration tests share: the small problem the tune CLI tests tune, and scratch
//! directories that remove themselves.
#![allow(dead_code)] // each test crate uses its own part of this module

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

/// A fresh scratch directory `funnelbot-{kind}-{pid}-{name}` in the system's temp dir, removed
/// with everything in it when dropped (also when the test fails; not when it is killed).
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(kind: &str, name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("funnelbot-{kind}-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<OsStr> for Scratch {
    fn as_ref(&self) -> &OsStr {
        self.0.as_os_str()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A small tuning problem: 1 s runs, two perturbed training scenarios, λ = 8, 96 evaluations,
/// `validation` held-out scenarios; `extra` (TOML tables the test needs) is appended.
pub fn small_problem(validation: usize, extra: &str) -> String {
    format!(
        r#"set = ["sim.duration=1.0"]
[search]
budget = 96
population = 8
seed = 3
[scenarios]
count = 2
[validation]
count = {validation}
substeps = 2
[certify]
epsilon = 0.2
delta = 0.01
{extra}"#
    )
}

/// `bin` (a debug binary: `env!("CARGO_BIN_EXE_tune")`) with `--config` a file holding `config`
/// and `--out` a fresh scratch directory `name` of `kind`, then `extra`; the output directory
/// (the config sits beside it: `tune` refuses a directory with files it does not know) and the
/// process's output.
pub fn run_with_config(
    bin: &str,
    kind: &str,
    name: &str,
    config: &str,
    extra: &[&str],
) -> (Scratch, std::process::Output) {
    let d = Scratch::new(kind, name);
    let c = Scratch::new(&format!("{kind}-config"), name);
    let cfg = c.join("tune.toml");
    std::fs::write(&cfg, config).unwrap();
    let mut args = vec!["--config", cfg.to_str().unwrap(), "--out", d.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = std::process::Command::new(bin).args(&args).output().unwrap_or_else(|e| panic!("run {bin}: {e}"));
    (d, out)
}

/// A JSON file, parsed (the test fails naming the file if it cannot be read).
pub fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A process's stderr as text.
pub fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The run of `config` by `bin` (`tune`), stopped as if killed at each of `stops` (the hidden
/// flags: inside a round, between rounds, after the last) and resumed, writes `expected`, the
/// uninterrupted run's result.json, byte for byte; an interrupted run writes no result.
pub fn assert_resumes_to(bin: &str, kind: &str, config: &str, expected: &str, stops: &[(&str, Vec<&str>)]) {
    for (name, stop) in stops {
        let (d, out) = run_with_config(bin, kind, name, config, stop);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        assert!(!d.join("result.json").exists(), "{name}: an interrupted run must not write a result");
        let out = std::process::Command::new(bin)
            .args(["--resume", d.to_str().unwrap(), "--threads", "2"])
            .output()
            .unwrap_or_else(|e| panic!("run {bin}: {e}"));
        assert!(matches!(out.status.code(), Some(0 | 3)), "{name}: {}", stderr(&out));
        assert_eq!(std::fs::read_to_string(d.join("result.json")).unwrap(), expected, "{name}: resumed result differs");
    }
}

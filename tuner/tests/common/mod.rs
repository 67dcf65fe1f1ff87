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

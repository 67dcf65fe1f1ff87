//! Real write faults, injected without root: the binaries run under a file-size limit
//! (`ulimit -f`, with SIGXFSZ ignored so that a write past it fails with EFBIG, as a full disk
//! fails with ENOSPC). Every output write fails; each must exit 1 naming the file, and leave no
//! temporary file and no lock behind. (The in-process seam, an injected ENOSPC half-way through
//! a write, is `io::tests::a_failed_write_leaves_the_old_file_and_no_temporary_file`.)

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::path::Path;
use std::process::{Command, Output};

fn dir(name: &str) -> Scratch {
    Scratch::new("faults", name)
}

/// `binary args…` with writes limited to `blocks` × 512 bytes (1024 in some shells).
fn limited(blocks: u32, binary: &str, args: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -f {blocks} && trap '' XFSZ && exec \"$0\" \"$@\""))
        .arg(binary)
        .args(args)
        .output()
        .expect("run sh")
}

fn entries(d: &Path) -> Vec<String> {
    std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect()
}

#[test]
fn a_trajectory_larger_than_the_disk_allows_fails_cleanly() {
    let d = dir("simulate");
    let csv = d.join("trajectory.csv");
    std::fs::write(&csv, "old").unwrap();
    let out = limited(
        8,
        env!("CARGO_BIN_EXE_simulate"),
        &[
            "--preset",
            "paper-exp-sine-pcc",
            "--set",
            "sim.duration=2",
            "--set",
            "sim.log_period=0.001",
            "--out",
            csv.to_str().unwrap(),
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("trajectory.csv") && err.contains("File too large"), "{err}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), "old", "the old file is kept whole");
    assert_eq!(entries(&d), ["trajectory.csv"], "nothing left beside it");
}

#[test]
fn a_checkpoint_that_cannot_be_written_stops_the_run_cleanly() {
    let d = dir("tune");
    let cfg = d.join("tune.toml");
    std::fs::write(
        &cfg,
        "set = [\"sim.duration=1.0\"]\n[search]\nbudget = 16\npopulation = 8\n[scenarios]\ncount = 1\n[validation]\ncount = 1\n[benchmark]\nenabled = false\n[certify]\nepsilon = 0.2\ndelta = 0.01\n",
    )
    .unwrap();
    let out_dir = d.join("out");
    let out = limited(
        2,
        env!("CARGO_BIN_EXE_tune"),
        &["--config", cfg.to_str().unwrap(), "--out", out_dir.to_str().unwrap()],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("checkpoint.json") && err.contains("File too large"), "{err}");
    assert!(entries(&out_dir).is_empty(), "left behind: {:?}", entries(&out_dir));
}

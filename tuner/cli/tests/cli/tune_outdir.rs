//! One run per output directory, and input files that cannot be read: two `tune` runs on one
//! `--out` cannot both write, a directory holding another run's files is refused (or emptied of
//! them with `--fresh`), `--resume` refuses a directory mixing two runs, a lock left by a killed
//! run is named and taken over, and a missing, directory or unreadable input is exit code 2
//! with the path and what was expected.

// The tuner crate's test helpers (scratch directories, the small problem), shared, not copied.
use crate::common;

use common::Scratch;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A tiny problem: 1 s runs, one perturbed scenario, λ = 8, no benchmark.
const TINY: &str = r#"
set = ["sim.duration=1.0"]
[search]
budget = 16
population = 8
seed = 3
[scenarios]
count = 1
[validation]
count = 1
substeps = 2
[certify]
epsilon = 0.2
delta = 0.01
[benchmark]
enabled = false
# One CMA-ES run: the counterexample rounds have their own tests (rounds_cli.rs).
[rounds]
max = 0
"#;

fn dir(name: &str) -> Scratch {
    Scratch::new("outdir", name)
}

fn config(d: &Path, text: &str) -> String {
    let p = d.join("tune.toml");
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

fn tune(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tune")).args(args).output().expect("run tune")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn refused(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
}

fn seed_of(d: &Path, file: &str) -> u64 {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join(file)).unwrap()).unwrap();
    v["config"]["search"]["seed"].as_u64().unwrap()
}

/// While one run writes into a directory, a second one on the same `--out` is refused, naming
/// the first one's pid; after the first is killed, its lock is named and taken over.
#[test]
fn two_concurrent_runs_cannot_share_an_output_directory() {
    let work = dir("concurrent");
    let out = work.join("out");
    let long = TINY.replace("budget = 16", "budget = 400000");
    let cfg = config(&work, &long);
    let mut first = Command::new(env!("CARGO_BIN_EXE_tune"))
        .args(["--config", &cfg, "--out", out.to_str().unwrap(), "--threads", "1"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !out.join("checkpoint.json").exists() && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let second = tune(&["--config", &cfg, "--out", out.to_str().unwrap()]);
    let pid = format!("pid {}", first.id());
    refused(&second, &["another run is writing into it", &format!("{pid} tune"), "lock"]);
    // The other commands take the same lock.
    let falsify = Command::new(env!("CARGO_BIN_EXE_falsify"))
        .args(["--preset", "paper-exp-sine-pcc", "--budget", "10", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    refused(&falsify, &["another run is writing into it", &pid]);
    let _ = first.kill();
    let _ = first.wait();
    // The killed run left its lock file: the next run on the directory names it and goes on.
    assert!(out.join("lock").exists());
    let resumed = tune(&["--resume", out.to_str().unwrap(), "--stop-after-generations", "2"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert!(
        stderr(&resumed).contains(&format!("left by a run that no longer holds it ({pid}")),
        "{}",
        stderr(&resumed)
    );
    assert!(!out.join("lock").exists(), "the lock is removed on exit");
}

/// A run killed after its first checkpoint, then a new run with another seed into the same
/// directory: refused (the checkpoint would be the other run's); with `--fresh` the old run's
/// files are deleted first and every file is the new run's.
#[test]
fn a_new_run_into_another_runs_directory_is_refused_unless_fresh() {
    let work = dir("rerun");
    let out = work.join("out");
    let cfg = config(&work, TINY);
    let o = out.to_str().unwrap();
    let killed = tune(&["--config", &cfg, "--out", o, "--stop-after-generations", "1"]);
    assert!(killed.status.success(), "{}", stderr(&killed));
    let other = tune(&["--config", &cfg, "--out", o, "--seed", "9"]);
    refused(&other, &["checkpoint.json of another run", "seed 3", "seed 9", "--resume", "--fresh"]);
    assert_eq!(seed_of(&out, "checkpoint.json"), 3, "the refused run wrote nothing");
    // The same config again from scratch is the same run: allowed.
    let same = tune(&["--config", &cfg, "--out", o, "--stop-after-generations", "1"]);
    assert!(same.status.success(), "{}", stderr(&same));
    let fresh = tune(&["--config", &cfg, "--out", o, "--seed", "9", "--fresh"]);
    assert!(fresh.status.code().is_some_and(|c| c <= 1), "{}", stderr(&fresh));
    assert_eq!((seed_of(&out, "checkpoint.json"), seed_of(&out, "result.json")), (9, 9));
}

/// `--resume` on a directory whose result.json is one run's and checkpoint.json another's.
#[test]
fn resume_refuses_a_directory_that_mixes_two_runs() {
    let work = dir("mixed");
    let (a, b) = (work.join("a"), work.join("b"));
    let cfg = config(&work, TINY);
    let done = tune(&["--config", &cfg, "--out", a.to_str().unwrap()]);
    assert!(done.status.code().is_some_and(|c| c <= 1), "{}", stderr(&done));
    let cut = tune(&["--config", &cfg, "--out", b.to_str().unwrap(), "--seed", "9", "--stop-after-generations", "1"]);
    assert!(cut.status.success(), "{}", stderr(&cut));
    std::fs::copy(b.join("checkpoint.json"), a.join("checkpoint.json")).unwrap();
    let r = tune(&["--resume", a.to_str().unwrap()]);
    refused(&r, &["result.json belongs to another run", "seed 3", "mixes two runs"]);
    assert_eq!(seed_of(&a, "result.json"), 3, "result.json untouched");
}

/// Input files that cannot be read: exit code 2, the path, and what the file should be.
#[test]
fn unreadable_inputs_are_exit_code_2_with_the_path() {
    let work = dir("files");
    let missing = work.join("missing.toml");
    let m = missing.to_str().unwrap();
    refused(&tune(&["--config", m]), &["cannot read", "missing.toml", "no such file", "expected a tune.toml"]);
    refused(&tune(&["--config", work.to_str().unwrap()]), &["it is a directory", "expected a tune.toml"]);
    refused(&tune(&["--resume", work.to_str().unwrap()]), &["checkpoint.json", "no such file", "--resume DIR"]);
    let binary = work.join("binary.toml");
    std::fs::write(&binary, [0xff, 0xfe, 0x00, 0x80]).unwrap();
    refused(&tune(&["--config", binary.to_str().unwrap()]), &["binary.toml", "not UTF-8 text"]);
    let simulate = Command::new(env!("CARGO_BIN_EXE_simulate")).args(["--config", m]).output().unwrap();
    refused(&simulate, &["missing.toml", "no such file", "expected a TOML config file"]);
}

/// A typo in a `tune.toml` parameter path or override names the unknown key.
#[test]
fn a_typo_in_a_path_names_the_unknown_key() {
    let work = dir("typo");
    let cfg = config(&work, "[[search.params]]\npath = \"controler.k[1]\"\nlo = 1.0\nhi = 2.0\n");
    refused(&tune(&["--config", &cfg, "--dump-config"]), &["controler.k[1]", "it has no `controler`", "controller"]);
    let cfg = config(&work, "set = [\"controler.k[1]=2\"]\n");
    refused(&tune(&["--config", &cfg, "--dump-config"]), &["controler"]);
}

/// `DIR/lock` a symbolic link to a file of the user's: refused before anything is written, and
/// the file it points to is untouched (the lock is truncated and written, so a followed link
/// would overwrite it).
#[cfg(unix)]
#[test]
fn a_symlinked_lock_is_refused_and_its_target_untouched() {
    let work = dir("symlock");
    let out = work.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let precious = work.join("precious.txt");
    std::fs::write(&precious, "mine\n").unwrap();
    std::os::unix::fs::symlink(&precious, out.join("lock")).unwrap();
    let cfg = config(&work, TINY);
    let o = tune(&["--config", &cfg, "--out", out.to_str().unwrap(), "--stop-after-generations", "1"]);
    refused(&o, &["lock", "not a regular file"]);
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "mine\n");
    assert!(!out.join("checkpoint.json").exists(), "nothing written");
}

//! The reproduction in `--quick` mode (short horizons, coarse grids) runs end to end and writes
//! every expected file: non-empty PNGs, `claims.md` with a verdict for every claim, `studies.md`.

use std::path::PathBuf;

use funnelbot_experiments::claims::Verdict;
use funnelbot_experiments::{Options, run};

const PNGS: [&str; 20] = [
    "fig2_simulation.png",
    "fig4_sine_link1.png",
    "fig5_sine_link2.png",
    "fig6_asymmetric.png",
    "fig7_circle.png",
    "study1_sampling_motor_rms.png",
    "study1_sampling_motor_time.png",
    "study1_sampling_motor_saturation.png",
    "study1_sampling_ideal_rms.png",
    "study1_sampling_ideal_time.png",
    "study1_sampling_estimate.png",
    "study2_sdot.png",
    "study3_plants.png",
    "study4_robust_paper_breach.png",
    "study4_robust_tuned_breach.png",
    "study4_robust_paper_rms.png",
    "study4_robust_tuned_rms.png",
    "claims.md",
    "studies.md",
    "tune/result.json",
];

fn out_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("funnelbot-repro-quick-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn quick_reproduction_writes_every_output() {
    let dir = out_dir();
    let opts = Options { out: dir.clone(), quick: true, progress: false, ..Options::default() };
    let files = run(&opts).expect("quick reproduction runs");
    for name in PNGS {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(!bytes.is_empty(), "{name} is empty");
        if name.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
            assert!(files.iter().any(|f| f == name), "{name} not reported as written");
        }
    }
    let claims = std::fs::read_to_string(dir.join("claims.md")).expect("claims.md");
    let rows: Vec<&str> = claims.lines().filter(|l| l.starts_with("| C")).collect();
    assert_eq!(rows.len(), 10, "one row per claim C1..C10");
    for row in rows {
        assert!(Verdict::LABELS.iter().any(|v| row.contains(v)), "no verdict in `{row}`");
        assert!(row.contains("cargo run --release --bin simulate -- --preset"), "no command in `{row}`");
    }
    let studies = std::fs::read_to_string(dir.join("studies.md")).expect("studies.md");
    for study in ["## Study 1", "## Study 2", "## Study 3", "## Study 4"] {
        assert!(studies.contains(study), "studies.md lacks {study}");
    }
    assert!(!studies.contains("NaN"), "a study number is NaN");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn unknown_job_is_a_usage_error() {
    let e = funnelbot_experiments::Job::parse("fig3").expect_err("no Fig. 3");
    assert_eq!(e.exit_code(), 2);
    assert_eq!(funnelbot_experiments::Job::parse("robustness").unwrap().name(), "robustness");
    // A name from before a rename is refused naming the current one.
    let e = funnelbot_experiments::Job::parse("study4").expect_err("renamed");
    assert!(e.to_string().contains("renamed `robustness`") && e.exit_code() == 2, "{e}");
}

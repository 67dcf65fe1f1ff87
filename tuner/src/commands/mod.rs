//! The `tune` and `falsify` commands as library functions, so that one definition of their flags,
//! outputs and exit codes serves both the binaries (which call them with
//! [`crate::evaluator::Local`]) and `python -m funnelbot.distributed` (with a Ray cluster's
//! evaluator).

pub mod falsify;
pub mod tune;

/// Print clap's help, version or usage error and return its exit code (0 or 2).
fn clap_exit(e: clap::Error) -> u8 {
    let _ = e.print();
    e.exit_code().clamp(0, 255) as u8
}

/// Print a command's error and return its exit code (2 bad input, 1 failure).
fn report_error(e: &crate::TunerError) -> u8 {
    eprintln!("error: {e}");
    e.exit_code() as u8
}

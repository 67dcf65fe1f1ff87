//! The `tune` and `falsify` commands as library functions, so that one definition of their flags,
//! outputs and exit codes serves both the binaries (which call them with
//! [`funnelbot_tuner::evaluator::Local`]) and `python -m funnelbot.distributed` (with a Ray cluster's
//! evaluator).

pub mod falsify;
pub mod tune;

use std::ffi::OsString;

/// Parse `argv` (clap's help, version or usage error printed, exit code 0 or 2) and run the
/// command; its error is printed and mapped to its exit code (2 bad input, 1 failure).
fn run<A, I, T>(argv: I, command: impl FnOnce(A) -> Result<u8, funnelbot_tuner::TunerError>) -> u8
where
    A: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let args = match A::try_parse_from(argv) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return e.exit_code().clamp(0, 255) as u8;
        }
    };
    command(args).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        e.exit_code() as u8
    })
}

//! `falsify`: a worst-case search of an uncertainty box around one config for the lowest
//! robustness of the funnel guarantee ([`funnelbot_cli::commands::falsify`]).

use std::process::ExitCode;

use funnelbot_tuner::evaluator::Local;

fn main() -> ExitCode {
    ExitCode::from(funnelbot_cli::commands::falsify::main(std::env::args_os(), &Local))
}

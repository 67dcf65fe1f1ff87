//! `tune`: find the gains and funnel that use the least torque while never leaving the spec
//! funnel, on every scenario ([`funnelbot_cli::commands::tune`]).

use std::process::ExitCode;

use funnelbot_tuner::evaluator::Local;

fn main() -> ExitCode {
    ExitCode::from(funnelbot_cli::commands::tune::main(std::env::args_os(), &Local))
}

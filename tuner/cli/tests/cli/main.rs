//! The command-line tests, one module per binary or concern, in one test binary: each test
//! binary links the CLI crate's whole dependency graph, and eight of them were a minute of the
//! test command's build on a 2-core machine. The tests run the debug binaries as
//! subprocesses, each in its own scratch directory (`common::Scratch`, named per module), so
//! sharing a process changes nothing they depend on.

#[path = "../../../tests/common/mod.rs"]
mod common;

mod falsify_cli;
mod mintorque;
mod mintorque_arm;
mod rounds_cli;
mod simulate_cli;
mod tune_arm_cli;
mod tune_cli;
mod tune_config;
mod tune_outdir;
mod writer_faults;

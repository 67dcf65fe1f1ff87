//! funnelbot-cli: the command line. The binaries in `src/bin/` are thin: they parse their
//! arguments and call the library functions here, which the Python cluster driver
//! (`funnelbot.distributed`) calls too, with its own evaluator.
//!
//! - [`arm`]: `simulate --arm` / `--arm-preset`: the n-joint loop's config, files and summary.
//! - [`cli`]: what the binaries share (config flags, thread flags, exit codes).
//! - [`commands`]: `tune` and `falsify` as library functions: flags, outputs, exit codes.
//! - [`report`]: `result.json`, `report.md`, `tuned.toml` and the figures of a tune; [`tuned`]:
//!   what those need of each kind of arm (the 2-link arm, any serial arm);
//!   [`falsify_output`]: `falsify.json`, `counterexamples/NNN.toml`, `falsify.md` and its figure.
//! - [`io`]: the command line's file formats (layered configs, torque tables, trajectory CSVs,
//!   figures), read and written through [`funnelbot_tuner::files`].
//! - [`benchmark`]: the minimum-torque benchmark (`funnelbot-mintorque`) as a tune uses it.

pub mod arm;
pub mod benchmark;
pub mod cli;
pub mod commands;
pub mod falsify_output;
pub mod io;
pub mod report;
pub mod tuned;

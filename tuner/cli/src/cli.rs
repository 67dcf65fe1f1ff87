//! What the binaries share: the flags that build a simulation config, the worker-thread flag, and
//! the mapping of a result to an exit code (0 success, 2 bad input, 1 failure). Each binary in
//! `src/bin/` is then only its own flags and a call into the library.

use std::path::PathBuf;
use std::process::ExitCode;

use funnelbot_env::Resolved;

use crate::io::load_config;
use funnelbot_tuner::TunerError;

/// The most worker threads a command accepts (the env's bound, shared with the Python binding).
pub use funnelbot_env::config::MAX_THREADS;

/// `--preset`, `--config` and `--set`: a simulation config built from layers.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ConfigArgs {
    /// Built-in preset to start from (`simulate --list-presets` lists them).
    #[arg(long)]
    pub preset: Option<String>,
    /// TOML config file(s) merged over the preset, in order.
    #[arg(long = "config", value_name = "FILE.toml")]
    pub config: Vec<PathBuf>,
    /// Override one value, e.g. `--set sim.duration=5 --set controller.k=[20,20]`.
    #[arg(long = "set", value_name = "KEY.PATH=VALUE", allow_hyphen_values = true)]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// The layers merged, resolved and validated.
    pub fn load(&self) -> Result<Resolved, TunerError> {
        load_config(self.preset.as_deref(), &self.config, &self.set)
    }
}

/// `--threads N`: worker threads for the rollouts (default: all cores). Results never depend on it.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct ThreadArgs {
    /// Worker threads for the rollouts (default: all cores, at most 1024). The result does not
    /// depend on it.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
}

impl ThreadArgs {
    /// A rayon pool of the requested size (all cores when unset).
    pub fn pool(&self) -> Result<rayon::ThreadPool, TunerError> {
        let threads = match self.threads {
            None => std::thread::available_parallelism().map_or(1, |n| n.get()).min(MAX_THREADS),
            Some(n) if (1..=MAX_THREADS).contains(&n) => n,
            Some(n) => return Err(TunerError::invalid("--threads", n, format!("1..={MAX_THREADS}"))),
        };
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| TunerError::ThreadPool { threads, message: e.to_string() })
    }
}

/// `main`'s last line: print the error (if any) and map it to the exit code.
pub fn exit(result: Result<(), TunerError>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

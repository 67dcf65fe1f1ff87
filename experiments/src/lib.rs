//! # funnelbot-experiments
//!
//! `repro` regenerates every paper figure (Fig. 2, 4-7 of Han & Lee 2015), the claims table
//! and the four studies beyond the paper from the presets in `env/presets/`, into one
//! output directory:
//!
//! - [`figures`]: Fig. 2 (a)-(j), Figs. 4-5, Fig. 6, Fig. 7 as PNGs.
//! - [`claims`]: `claims.md`, each claim of the paper next to the measured numbers and a verdict.
//! - [`studies`]: sampling period × c/ρ∞, the `paper`/`exact` ṡ variants, the two plant
//!   presets, and robustness over payload × friction for paper and tuned gains; PNGs plus
//!   `studies.md`.
//!
//! Every rollout goes through [`Ctx::rollout`], which applies the quick-mode horizon and counts
//! the job on the progress bar; independent rollouts run in parallel with rayon.

mod common;
mod jobs;

pub mod claims;
pub mod figures;
pub mod studies;

pub use common::{Ctx, ExpError, Outputs, QUICK_DURATION, Run};
pub use jobs::{Job, Options, run};

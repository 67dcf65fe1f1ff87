//! The studies beyond the paper; each writes its figures and a section of `studies.md`.
//!
//! 1. [`sampling`]: breach, breach time and RMS torque over sample period × c/ρ∞ for PCC,
//!    against the estimate c·T_s/ρ∞ ≲ 1 (`docs/decisions.md` D-17).
//! 2. [`sdot`]: the `paper` (|ė|) versus `exact` (sgn(e) ė) ṡ variant, continuous and 1 kHz.
//! 3. [`plants`]: `scorbot-paper` (N = 65.5) versus `scorbot-er4u` (N = 510).
//! 4. [`robustness`]: breach rate and torque over payload × friction, paper and tuned gains.

pub mod plants;
pub mod robustness;
pub mod sampling;
pub mod sdot;

use std::fmt::Write as _;

use funnelbot_env::Metrics;

use crate::common::breach_text;

/// A markdown table row of the usual metrics.
pub(crate) fn metrics_row(label: &str, m: &Metrics) -> String {
    format!(
        "| {label} | {} | {:.3} / {:.3} | {:.3} ({:.3}, {:.3}) | {:.1} / {:.1} |\n",
        breach_text(m),
        m.max_error_ratio[0],
        m.max_error_ratio[1],
        m.rms_norm(),
        m.rms_torque[0],
        m.rms_torque[1],
        100.0 * m.saturated_fraction[0],
        100.0 * m.saturated_fraction[1]
    )
}

/// The header of [`metrics_row`] tables.
pub(crate) fn metrics_header(first: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| {first} | breach | max \\|e\\|/F joint 1 / 2 | RMS ‖τ‖ (τ1, τ2) [N·m] | saturated joint 1 / 2 [%] |"
    );
    s.push_str("|---|---|---|---|---|\n");
    s
}

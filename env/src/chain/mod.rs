//! A rigid serial chain of 1..=7 revolute joints on a fixed base: any arm of that shape, from a
//! DH table (standard or modified), a URDF file or a preset, with the same dynamics terms as the
//! 2-link [`plant`](crate::plant) (`docs/model.md` §General serial chain):
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + G(q) + F_f(q̇) = τ,     q, q̇, τ ∈ Rⁿ
//! ```
//!
//! ```
//! use funnelbot_env::chain::{Chain, JointVector};
//!
//! let puma = Chain::preset("puma560")?;
//! let q = JointVector::from_row_slice(&[0.0, 0.7, -1.2, 0.1, 0.5, 0.0, 0.0]);
//! let tau = puma.gravity(&q);                      // holding torque
//! let ddq = puma.forward_dynamics(&q, &JointVector::zeros(), &tau);
//! assert!(ddq.norm() < 1e-9);
//! # Ok::<(), funnelbot_env::Error>(())
//! ```
//!
//! Layout, each module naming only those above it:
//! - `spatial`: motion and force vectors, rigid transforms, rigid-body inertias (a leaf);
//! - `dh`: standard and modified DH rows as joint transforms;
//! - `model`: the built [`Chain`] (one fixed transform, axis and link per joint);
//! - `dynamics`: RNEA, CRBA, Cholesky forward dynamics, energy, RK4 (no allocation);
//! - `kinematics`: a point on the last link in the base frame and its position Jacobian;
//! - `config`: [`ChainConfig`], the TOML description, its validation and build;
//! - `urdf`: URDF → [`ChainConfig`];
//! - `presets`: `scorbot-2link` (the plant as a chain), `puma560`, `scorbot-er4u-5axis`.
//!
//! Joint-space values are [`JointVector`]s of fixed capacity [`MAX_JOINTS`]: entries `0..n` are
//! the joints; on output the rest are zero, on input they are ignored. [`Chain::vector`] checks
//! a slice's length and makes one.

mod config;
mod dh;
mod dynamics;
mod kinematics;
mod model;
mod presets;
pub mod spatial;
mod urdf;

use std::path::Path;

pub use config::{ChainConfig, ChainPerturbation, Convention, Dh, LinkConfig, Origin, Payload, diagonal};
pub use kinematics::PointJacobian;
pub use model::{Chain, Joint, JointMatrix, JointVector, MAX_JOINTS};
pub use presets::PRESET_NAMES;
pub use urdf::MAX_URDF_BYTES;

use crate::error::Error;
use crate::plant::PlantConfig;

impl Chain {
    /// The true chain: perturbation factors and payload applied (like `Plant::actual`).
    pub fn actual(cfg: &ChainConfig) -> Result<Chain, Error> {
        cfg.build(true)
    }

    /// The controller's nominal model: no perturbation, no payload (like `Plant::nominal`).
    pub fn nominal(cfg: &ChainConfig) -> Result<Chain, Error> {
        cfg.build(false)
    }

    /// A built-in chain ([`PRESET_NAMES`]), as the true chain (the presets carry no
    /// perturbation or payload, so it is also their nominal model).
    pub fn preset(name: &str) -> Result<Chain, Error> {
        Chain::actual(&ChainConfig::preset(name)?)
    }

    /// The true 2-link plant of this config as a chain ([`ChainConfig::from_plant`]).
    pub fn from_plant_config(cfg: &PlantConfig) -> Result<Chain, Error> {
        Chain::actual(&ChainConfig::from_plant(cfg))
    }

    /// The chain of a URDF file, root to `tip` (or to its single leaf) ([`ChainConfig::from_urdf`]).
    pub fn from_urdf_file(path: &Path, tip: Option<&str>) -> Result<Chain, Error> {
        Chain::actual(&ChainConfig::from_urdf_file(path, tip)?)
    }

    /// A joint-space vector from a slice of exactly n finite values; the error names `field`, the
    /// length or the entry (from 1) and what is expected.
    pub fn vector(&self, field: &str, values: &[f64]) -> Result<JointVector, Error> {
        let n = self.n_joints();
        if values.len() != n {
            return Err(Error::invalid(field, format!("{} values", values.len()), format!("{n} (one per joint)")));
        }
        crate::check::all_finite(field, values)?;
        let mut v = JointVector::zeros();
        v.rows_mut(0, n).copy_from_slice(values);
        Ok(v)
    }
}

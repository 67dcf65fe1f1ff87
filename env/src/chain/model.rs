//! The built chain: one [`Joint`] per revolute joint, each a fixed transform from the previous
//! link's frame to the joint's frame, a unit axis in that frame, and the link the joint moves.
//! Standard DH, modified DH and URDF descriptions all become this one form (`config.rs` and
//! `urdf.rs` build it), so there is one dynamics code path (`dynamics.rs`).

use nalgebra::{SMatrix, SVector, Vector3};

use super::spatial::{Inertia, Pose};

/// The most joints a chain may have (a 7-DOF arm); every per-call array is this long.
pub const MAX_JOINTS: usize = 7;

/// A joint-space vector: entries `0..n` are the chain's joints, the rest are zero on output
/// and ignored on input.
pub type JointVector = SVector<f64, MAX_JOINTS>;

/// A joint-space matrix, its top-left n × n block used (zero elsewhere on output).
pub type JointMatrix = SMatrix<f64, MAX_JOINTS, MAX_JOINTS>;

/// One revolute joint and the link it moves, as the dynamics see them (SI units).
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The joint's name (a URDF joint name, or `joint i`).
    pub name: String,
    /// The joint frame at q = 0 in the previous link's body frame (the base frame for joint 1).
    pub tree: Pose,
    /// The joint axis, a unit vector in the joint frame; the link's body frame is the joint frame
    /// rotated by q about it.
    pub axis: Vector3<f64>,
    /// The link's inertia in its body frame (the payload folded into the last link of the true
    /// chain).
    pub body: Inertia,
    /// Viscous friction F_v (N·m·s/rad).
    pub viscous_friction: f64,
    /// Coulomb friction F_c (N·m), smoothed as F_c tanh(q̇ / ε).
    pub coulomb_friction: f64,
    /// Reflected rotor inertia N² J_m added to M's diagonal (kg·m²), 0 when not reflected.
    pub rotor: f64,
    /// Joint position limits (rad), if any. The dynamics do not use them.
    pub limits: Option<[f64; 2]>,
}

/// A rigid serial chain of 1..=[`MAX_JOINTS`] revolute joints on a fixed base. Built from a
/// [`ChainConfig`](super::ChainConfig) by [`Chain::actual`](super::Chain::actual) (perturbation
/// and payload applied) or [`Chain::nominal`](super::Chain::nominal) (neither).
#[derive(Clone, Debug, PartialEq)]
pub struct Chain {
    pub(super) joints: Vec<Joint>,
    /// Gravitational acceleration in the base frame (m/s²).
    pub(super) gravity: Vector3<f64>,
    /// 1 / ε of the smoothed Coulomb friction (s/rad).
    pub(super) inv_eps: f64,
    /// The last link's own frame (its DH frame n, or its URDF link frame) in its body frame:
    /// where a tool point and the payload are given.
    pub(super) tip: Pose,
}

impl Chain {
    pub(super) fn from_parts(joints: Vec<Joint>, gravity: Vector3<f64>, coulomb_smoothing: f64) -> Self {
        debug_assert!((1..=MAX_JOINTS).contains(&joints.len()));
        Chain { joints, gravity, inv_eps: 1.0 / coulomb_smoothing, tip: Pose::IDENTITY }
    }

    /// Number of joints n.
    #[inline]
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }

    /// The joints, base to tip.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Gravitational acceleration in the base frame (m/s²).
    pub fn gravity_vector(&self) -> Vector3<f64> {
        self.gravity
    }

    /// Smoothing velocity ε of the Coulomb friction (rad/s).
    pub fn coulomb_smoothing(&self) -> f64 {
        1.0 / self.inv_eps
    }
}

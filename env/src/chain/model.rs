//! The built chain: one [`Joint`] per revolute joint, each a fixed transform from the previous
//! link's frame to the joint's frame, a unit axis in that frame, and the link the joint moves.
//! Standard DH, modified DH and URDF descriptions all become this one form (`config.rs` and
//! `urdf.rs` build it), so there is one dynamics code path (`dynamics.rs`). Its numbers are
//! `f64` for one rollout; [`Chain::splat`] and [`Chain::set_lane`] pack [`LANES`](crate::lanes::LANES) chains into one
//! of [`Packed`] numbers, whose dynamics run every lane at once with each lane's own bits.

use nalgebra::{SMatrix, SVector, Vector3};

use super::spatial::{Inertia, Pose};
use crate::lanes::{Packed, Real, SimdValue};

/// The most joints a chain may have (a 7-DOF arm); every per-call array is this long.
pub const MAX_JOINTS: usize = 7;

/// A joint-space vector: entries `0..n` are the chain's joints, the rest are zero on output
/// and ignored on input.
pub type JointVector<T = f64> = SVector<T, MAX_JOINTS>;

/// A joint-space matrix, its top-left n × n block used (zero elsewhere on output).
pub type JointMatrix<T = f64> = SMatrix<T, MAX_JOINTS, MAX_JOINTS>;

/// One revolute joint and the link it moves, as the dynamics see them (SI units).
#[derive(Clone, Debug, PartialEq)]
pub struct Joint<T: Real = f64> {
    /// The joint's name (a URDF joint name, or `joint i`).
    pub name: String,
    /// The joint frame at q = 0 in the previous link's body frame (the base frame for joint 1).
    pub tree: Pose<T>,
    /// The joint axis, a unit vector in the joint frame; the link's body frame is the joint frame
    /// rotated by q about it.
    pub axis: Vector3<T>,
    /// The link's inertia in its body frame (the payload folded into the last link of the true
    /// chain).
    pub body: Inertia<T>,
    /// Viscous friction F_v (N·m·s/rad).
    pub viscous_friction: T,
    /// Coulomb friction F_c (N·m), smoothed as F_c tanh(q̇ / ε).
    pub coulomb_friction: T,
    /// Reflected rotor inertia N² J_m added to M's diagonal (kg·m²), 0 when not reflected.
    pub rotor: T,
    /// Joint position limits (rad), if any. The dynamics do not use them.
    pub limits: Option<[f64; 2]>,
}

/// A rigid serial chain of 1..=[`MAX_JOINTS`] revolute joints on a fixed base. Built from a
/// [`ChainConfig`](super::ChainConfig) by [`Chain::actual`](super::Chain::actual) (perturbation
/// and payload applied) or [`Chain::nominal`](super::Chain::nominal) (neither).
#[derive(Clone, Debug, PartialEq)]
pub struct Chain<T: Real = f64> {
    pub(super) joints: Vec<Joint<T>>,
    /// Gravitational acceleration in the base frame (m/s²).
    pub(super) gravity: Vector3<T>,
    /// 1 / ε of the smoothed Coulomb friction (s/rad).
    pub(super) inv_eps: T,
    /// The last link's own frame (its DH frame n, or its URDF link frame) in its body frame:
    /// where a tool point and the payload are given.
    pub(super) tip: Pose,
}

impl<T: Real> Chain<T> {
    /// Number of joints n.
    #[inline]
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }
}

impl Chain {
    pub(super) fn from_parts(joints: Vec<Joint>, gravity: Vector3<f64>, coulomb_smoothing: f64) -> Self {
        debug_assert!((1..=MAX_JOINTS).contains(&joints.len()));
        Chain { joints, gravity, inv_eps: 1.0 / coulomb_smoothing, tip: Pose::IDENTITY }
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

impl Chain<Packed> {
    /// `chain` in every lane: what the batched engine starts a batch of its shape from.
    pub fn splat(chain: &Chain) -> Self {
        let all = |v: &Vector3<f64>| v.map(Packed::splat);
        let joints = chain
            .joints
            .iter()
            .map(|j| Joint {
                name: j.name.clone(),
                tree: Pose { rot: j.tree.rot.map(Packed::splat), pos: all(&j.tree.pos) },
                axis: all(&j.axis),
                body: Inertia { mass: Packed::splat(j.body.mass), h: all(&j.body.h), io: j.body.io.map(Packed::splat) },
                viscous_friction: Packed::splat(j.viscous_friction),
                coulomb_friction: Packed::splat(j.coulomb_friction),
                rotor: Packed::splat(j.rotor),
                limits: j.limits,
            })
            .collect();
        Chain { joints, gravity: all(&chain.gravity), inv_eps: Packed::splat(chain.inv_eps), tip: chain.tip }
    }

    /// Lane `l` becomes `chain` (of this chain's joint count).
    pub fn set_lane(&mut self, l: usize, chain: &Chain) -> Result<(), crate::Error> {
        if chain.n_joints() != self.n_joints() {
            return Err(crate::Error::invalid(
                "chain",
                format!("{} joints", chain.n_joints()),
                format!("{} joints, as the other lanes'", self.n_joints()),
            ));
        }
        let put = |dst: &mut Packed, x: f64| dst.0[l] = x;
        for (d, s) in self.joints.iter_mut().zip(&chain.joints) {
            d.tree.rot.iter_mut().zip(s.tree.rot.iter()).for_each(|(d, &x)| put(d, x));
            d.tree.pos.iter_mut().zip(s.tree.pos.iter()).for_each(|(d, &x)| put(d, x));
            d.axis.iter_mut().zip(s.axis.iter()).for_each(|(d, &x)| put(d, x));
            put(&mut d.body.mass, s.body.mass);
            d.body.h.iter_mut().zip(s.body.h.iter()).for_each(|(d, &x)| put(d, x));
            d.body.io.iter_mut().zip(s.body.io.iter()).for_each(|(d, &x)| put(d, x));
            put(&mut d.viscous_friction, s.viscous_friction);
            put(&mut d.coulomb_friction, s.coulomb_friction);
            put(&mut d.rotor, s.rotor);
        }
        self.gravity.iter_mut().zip(chain.gravity.iter()).for_each(|(d, &x)| put(d, x));
        put(&mut self.inv_eps, chain.inv_eps);
        Ok(())
    }
}

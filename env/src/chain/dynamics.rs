//! Rigid-body dynamics of the chain, in the body frames of its links (Featherstone, *Rigid Body
//! Dynamics Algorithms*, 2008: RNEA ch. 5.3, CRBA ch. 6.2):
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + G(q) + F_f(q̇) = τ,        F_f,i = F_v,i q̇_i + F_c,i tanh(q̇_i / ε)
//! ```
//!
//! - **RNEA** (recursive Newton–Euler) gives the inverse dynamics M q̈ + C q̇ + G in O(n): a
//!   forward pass of link velocities and accelerations (gravity enters as a base acceleration
//!   −g), a backward pass of link forces projected on the joint axes. With q̈ = 0 it is the bias
//!   C q̇ + G, with q̇ = q̈ = 0 the gravity torque G.
//! - **CRBA** (composite rigid body) gives M(q): the inertias of the links beyond each joint,
//!   summed tip to base, projected on pairs of joint axes; the reflected rotor inertias N² J_m
//!   go on the diagonal.
//! - **Forward dynamics** q̈ = M⁻¹ (τ − bias) solves with an in-place Cholesky factorisation of
//!   M (n ≤ 7, so n³/6 ≈ 57 multiply-adds).
//!
//! Why CRBA + Cholesky rather than the articulated-body algorithm (ABA, O(n)): for n ≤ 7 the
//! O(n³) part is a few dozen flops and the two take about the same time (ABA's per-joint
//! constant, 6 × 6 articulated inertias, is larger); the controllers and the tuner need M itself
//! (nominal inertias, energy, the decentralized view), and inverse∘forward = identity is then a
//! check between two different algorithms (RNEA against CRBA + Cholesky) instead of one
//! algorithm against itself. ABA would pay off for long chains, which this type does not model.
//!
//! Every per-call array lives on the stack (fixed capacity [`MAX_JOINTS`]): nothing here
//! allocates.

use nalgebra::Vector3;

use super::model::{Chain, JointMatrix, JointVector, MAX_JOINTS};
use super::spatial::{Force, Inertia, Motion, Pose};
use crate::math;

/// The parent → body transforms at q, one per joint.
type Poses = [Pose; MAX_JOINTS];

impl Chain {
    /// Each link's body frame in the previous link's body frame at q.
    #[inline]
    fn poses(&self, q: &JointVector) -> Poses {
        let mut x = [Pose::IDENTITY; MAX_JOINTS];
        for (i, j) in self.joints.iter().enumerate() {
            x[i] = Pose { rot: j.tree.rot * Pose::axis_angle(&j.axis, q[i]), pos: j.tree.pos };
        }
        x
    }

    /// RNEA: M q̈ + C q̇ + (G if `with_gravity`), rotor inertia included, friction not.
    #[inline]
    fn rnea(&self, x: &Poses, dq: &JointVector, ddq: &JointVector, with_gravity: bool) -> JointVector {
        let n = self.n_joints();
        let mut f = [Force::default(); MAX_JOINTS];
        let mut v = Motion::ZERO;
        // Gravity as an upward acceleration of the base: every link then feels −g.
        let mut a = Motion { ang: Vector3::zeros(), lin: if with_gravity { -self.gravity } else { Vector3::zeros() } };
        for (i, j) in self.joints.iter().enumerate() {
            let s_dq = Motion { ang: j.axis * dq[i], lin: Vector3::zeros() };
            v = x[i].motion_to_child(&v) + s_dq;
            a = x[i].motion_to_child(&a)
                + Motion { ang: j.axis * ddq[i], lin: Vector3::zeros() }
                + v.cross_motion(&s_dq);
            f[i] = j.body.apply(&a) + v.cross_force(&j.body.apply(&v));
        }
        let mut tau = JointVector::zeros();
        for i in (0..n).rev() {
            let j = &self.joints[i];
            tau[i] = j.axis.dot(&f[i].ang) + j.rotor * ddq[i];
            if i > 0 {
                let back = x[i].force_to_parent(&f[i]);
                f[i - 1] += back;
            }
        }
        tau
    }

    /// CRBA: the joint-space inertia matrix, rotor inertia on the diagonal.
    #[inline]
    fn crba(&self, x: &Poses) -> JointMatrix {
        let n = self.n_joints();
        let mut ic = [Inertia::default(); MAX_JOINTS];
        for (i, j) in self.joints.iter().enumerate() {
            ic[i] = j.body;
        }
        for i in (1..n).rev() {
            let up = ic[i].to_parent(&x[i]);
            ic[i - 1] += up;
        }
        let mut m = JointMatrix::zeros();
        for i in 0..n {
            let axis = self.joints[i].axis;
            let mut f = ic[i].apply(&Motion { ang: axis, lin: Vector3::zeros() });
            m[(i, i)] = axis.dot(&f.ang) + self.joints[i].rotor;
            for k in (0..i).rev() {
                f = x[k + 1].force_to_parent(&f);
                let mik = self.joints[k].axis.dot(&f.ang);
                m[(i, k)] = mik;
                m[(k, i)] = mik;
            }
        }
        m
    }

    /// Joint-space inertia matrix M(q) (kg·m²), reflected rotor inertia included.
    pub fn mass_matrix(&self, q: &JointVector) -> JointMatrix {
        self.crba(&self.poses(q))
    }

    /// Gravity torque G(q) = ∂V/∂q (N·m).
    pub fn gravity(&self, q: &JointVector) -> JointVector {
        let z = JointVector::zeros();
        self.rnea(&self.poses(q), &z, &z, true)
    }

    /// Coriolis and centrifugal torque C(q, q̇) q̇ (N·m).
    pub fn coriolis_times_dq(&self, q: &JointVector, dq: &JointVector) -> JointVector {
        self.rnea(&self.poses(q), dq, &JointVector::zeros(), false)
    }

    /// Friction torque F_f(q̇) = F_v q̇ + F_c tanh(q̇ / ε) (N·m).
    pub fn friction(&self, dq: &JointVector) -> JointVector {
        let mut out = JointVector::zeros();
        for (i, j) in self.joints.iter().enumerate() {
            out[i] = j.viscous_friction * dq[i] + j.coulomb_friction * math::tanh(dq[i] * self.inv_eps);
        }
        out
    }

    /// Everything but the inertial term: C q̇ + G + F_f (N·m).
    pub fn bias(&self, q: &JointVector, dq: &JointVector) -> JointVector {
        self.rnea(&self.poses(q), dq, &JointVector::zeros(), true) + self.friction(dq)
    }

    /// Inverse dynamics τ = M q̈ + C q̇ + G + F_f (N·m), by RNEA.
    pub fn inverse_dynamics(&self, q: &JointVector, dq: &JointVector, ddq: &JointVector) -> JointVector {
        self.rnea(&self.poses(q), dq, ddq, true) + self.friction(dq)
    }

    /// Forward dynamics q̈ = M⁻¹ (τ − C q̇ − G − F_f) (rad/s²), by CRBA and Cholesky. All NaN when
    /// M is not numerically positive definite at q (a chain whose links carry no inertia about
    /// some joint axis) or the input is not finite.
    pub fn forward_dynamics(&self, q: &JointVector, dq: &JointVector, tau: &JointVector) -> JointVector {
        let x = self.poses(q);
        let rhs = tau - self.rnea(&x, dq, &JointVector::zeros(), true) - self.friction(dq);
        let mut m = self.crba(&x);
        let mut ddq = solve_spd(&mut m, rhs, self.n_joints());
        ddq.rows_mut(self.n_joints(), MAX_JOINTS - self.n_joints()).fill(0.0);
        ddq
    }

    /// Kinetic plus potential energy (J): Σ ½ vᵢᵀ Iᵢ vᵢ over the links' body velocities,
    /// ½ Σ N² J_m q̇² of the rotors, and V = −Σ mᵢ g·cᵢ with cᵢ the centre of mass in the base
    /// frame (V = 0 with every centre of mass at the base origin). Conserved without friction
    /// and torque.
    pub fn energy(&self, q: &JointVector, dq: &JointVector) -> f64 {
        let x = self.poses(q);
        let (mut kinetic, mut potential) = (0.0, 0.0);
        let mut v = Motion::ZERO;
        let mut world = Pose::IDENTITY;
        for (i, j) in self.joints.iter().enumerate() {
            v = x[i].motion_to_child(&v) + Motion { ang: j.axis * dq[i], lin: Vector3::zeros() };
            world = world.then(&x[i]);
            kinetic += j.body.kinetic_energy(&v) + 0.5 * j.rotor * dq[i] * dq[i];
            // m c in the base frame is R h + m p.
            potential -= self.gravity.dot(&(world.rot * j.body.h + j.body.mass * world.pos));
        }
        kinetic + potential
    }

    /// One classical RK4 step of length `h` (s) of q̈ = [`Chain::forward_dynamics`] with the
    /// torque `tau(q, q̇)` evaluated at each stage. Returns (q, q̇) at the end.
    pub fn rk4_step(
        &self,
        h: f64,
        q: &JointVector,
        dq: &JointVector,
        tau: impl Fn(&JointVector, &JointVector) -> JointVector,
    ) -> (JointVector, JointVector) {
        let accel = |q: &JointVector, dq: &JointVector| self.forward_dynamics(q, dq, &tau(q, dq));
        let a1 = accel(q, dq);
        let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
        let a2 = accel(&q2, &v2);
        let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
        let a3 = accel(&q3, &v3);
        let (q4, v4) = (q + h * v3, dq + h * a3);
        let a4 = accel(&q4, &v4);
        (q + (h / 6.0) * (dq + 2.0 * v2 + 2.0 * v3 + v4), dq + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4))
    }
}

/// Solves M x = b for a symmetric positive definite M in its top-left n × n block, by Cholesky
/// M = L Lᵀ overwriting M's lower triangle. All NaN when a pivot is not positive and finite.
#[inline]
fn solve_spd(m: &mut JointMatrix, mut b: JointVector, n: usize) -> JointVector {
    for j in 0..n {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return JointVector::from_element(f64::NAN);
        }
        let d = d.sqrt();
        m[(j, j)] = d;
        for i in j + 1..n {
            let mut s = m[(i, j)];
            for k in 0..j {
                s -= m[(i, k)] * m[(j, k)];
            }
            m[(i, j)] = s / d;
        }
    }
    // L y = b, then Lᵀ x = y, in place.
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= m[(i, k)] * b[k];
        }
        b[i] = s / m[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= m[(k, i)] * b[k];
        }
        b[i] = s / m[(i, i)];
    }
    b
}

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
//! allocates. The algorithms are generic over the number type ([`Real`]): one rollout's `f64`,
//! or [`Packed`](crate::lanes::Packed) lanes (the batched engine), each lane then computing the
//! bits one `f64` call gives.

use nalgebra::Vector3;

use super::model::{Chain, JointMatrix, JointVector, MAX_JOINTS};
use super::spatial::{Force, Motion, Pose};
use crate::lanes::Real;

/// The parent → body transforms at q, one per joint.
type Poses<T> = [Pose<T>; MAX_JOINTS];

impl<T: Real> Chain<T> {
    /// Each link's body frame in the previous link's body frame at q (entries n.. unused).
    #[inline(always)]
    fn poses(&self, q: &JointVector<T>) -> Poses<T> {
        let mut x = [self.joints[0].tree; MAX_JOINTS];
        for (i, j) in self.joints.iter().enumerate() {
            x[i] = Pose { rot: Pose::rotated(&j.tree.rot, &j.axis, q[i]), pos: j.tree.pos };
        }
        x
    }

    /// RNEA: M q̈ + C q̇ + (G if `with_gravity`), rotor inertia included, friction not.
    #[inline(always)]
    fn rnea(&self, x: &Poses<T>, dq: &JointVector<T>, ddq: &JointVector<T>, with_gravity: bool) -> JointVector<T> {
        let n = self.n_joints();
        let mut f = [Force { ang: Vector3::zeros(), lin: Vector3::zeros() }; MAX_JOINTS];
        let mut v = Motion::zero();
        // Gravity as an upward acceleration of the base: every link then feels −g.
        let mut a = Motion { ang: Vector3::zeros(), lin: if with_gravity { -self.gravity } else { Vector3::zeros() } };
        for (i, j) in self.joints.iter().enumerate() {
            let s_dq = Motion::rotation(j.axis * dq[i]);
            v = x[i].motion_to_child(&v) + s_dq;
            a = x[i].motion_to_child(&a) + Motion::rotation(j.axis * ddq[i]) + v.cross_motion(&s_dq);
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
    #[inline(always)]
    fn crba(&self, x: &Poses<T>) -> JointMatrix<T> {
        let n = self.n_joints();
        let mut ic = [self.joints[0].body; MAX_JOINTS];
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
            let mut f = ic[i].apply(&Motion::rotation(axis));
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

    /// Friction torque F_f(q̇) = F_v q̇ + F_c tanh(q̇ / ε) (N·m).
    #[inline(always)]
    pub fn friction(&self, dq: &JointVector<T>) -> JointVector<T> {
        let mut out = JointVector::zeros();
        for (i, j) in self.joints.iter().enumerate() {
            out[i] = j.viscous_friction * dq[i] + j.coulomb_friction * (dq[i] * self.inv_eps).tanh();
        }
        out
    }

    /// Forward dynamics q̈ = M⁻¹ (τ − C q̇ − G − F_f) (rad/s²), by CRBA and Cholesky. All NaN when
    /// M is not numerically positive definite at q (a chain whose links carry no inertia about
    /// some joint axis) or the input is not finite.
    #[inline(always)]
    pub fn forward_dynamics(&self, q: &JointVector<T>, dq: &JointVector<T>, tau: &JointVector<T>) -> JointVector<T> {
        let x = self.poses(q);
        let rhs = tau - self.rnea(&x, dq, &JointVector::zeros(), true) - self.friction(dq);
        let mut m = self.crba(&x);
        let mut ddq = solve_spd(&mut m, rhs, self.n_joints());
        ddq.rows_mut(self.n_joints(), MAX_JOINTS - self.n_joints()).fill(T::splat(0.0));
        ddq
    }

    /// One classical RK4 step of length `h` (s) of q̈ = [`Chain::forward_dynamics`] with the
    /// torque `tau(k, q, q̇)` at each stage, k naming the stage's time t0 + k·h/2 (k = 0, 1, 1, 2).
    /// Returns (q, q̇) at the end. The four stages are one loop, so that the forward dynamics are
    /// compiled once per caller (the batched engine inlines this into each instruction set's
    /// code).
    #[inline(always)]
    pub fn rk4_step(
        &self,
        h: f64,
        q: &JointVector<T>,
        dq: &JointVector<T>,
        tau: impl Fn(usize, &JointVector<T>, &JointVector<T>) -> JointVector<T>,
    ) -> (JointVector<T>, JointVector<T>) {
        let (q, dq, _) = self.rk4_step_stages(h, q, dq, tau);
        (q, dq)
    }

    /// [`Chain::rk4_step`] with its four stage accelerations q̈ (for the dense-time margin); the
    /// same floating-point operations.
    #[inline(always)]
    pub fn rk4_step_stages(
        &self,
        h: f64,
        q: &JointVector<T>,
        dq: &JointVector<T>,
        tau: impl Fn(usize, &JointVector<T>, &JointVector<T>) -> JointVector<T>,
    ) -> (JointVector<T>, JointVector<T>, [JointVector<T>; 4]) {
        // Stage s is evaluated at (q + c_s v_{s−1}, q̇ + c_s a_{s−1}) with c = (h/2, h/2, h).
        const TIME: [usize; 4] = [0, 1, 1, 2];
        let step = [T::splat(0.5 * h), T::splat(0.5 * h), T::splat(h)];
        let (mut v, mut a) = ([*dq; 4], [JointVector::zeros(); 4]);
        let mut qs = *q;
        for s in 0..4 {
            a[s] = self.forward_dynamics(&qs, &v[s], &tau(TIME[s], &qs, &v[s]));
            if s < 3 {
                qs = q + v[s] * step[s];
                v[s + 1] = dq + a[s] * step[s];
            }
        }
        let (two, sixth) = (T::splat(2.0), T::splat(h / 6.0));
        (q + (v[0] + v[1] * two + v[2] * two + v[3]) * sixth, dq + (a[0] + a[1] * two + a[2] * two + a[3]) * sixth, a)
    }
}

impl Chain {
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

    /// Everything but the inertial term: C q̇ + G + F_f (N·m).
    pub fn bias(&self, q: &JointVector, dq: &JointVector) -> JointVector {
        self.rnea(&self.poses(q), dq, &JointVector::zeros(), true) + self.friction(dq)
    }

    /// Inverse dynamics τ = M q̈ + C q̇ + G + F_f (N·m), by RNEA.
    pub fn inverse_dynamics(&self, q: &JointVector, dq: &JointVector, ddq: &JointVector) -> JointVector {
        self.rnea(&self.poses(q), dq, ddq, true) + self.friction(dq)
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
}

/// Solves M x = b for a symmetric positive definite M in its top-left n × n block, by Cholesky
/// M = L Lᵀ overwriting M's lower triangle. All NaN when a pivot is not positive and finite (a
/// NaN pivot spreads to every entry of L after it, and so to every entry of x).
#[inline(always)]
fn solve_spd<T: Real>(m: &mut JointMatrix<T>, mut b: JointVector<T>, n: usize) -> JointVector<T> {
    for j in 0..n {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        let d = d.positive_or_nan().sqrt();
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

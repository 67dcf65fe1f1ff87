//! Spatial vectors for the serial chain, as pairs of 3-vectors (Featherstone, *Rigid Body
//! Dynamics Algorithms*, ch. 2): a motion m = (ω, v) (angular velocity, linear velocity of the
//! point at the frame's origin), a force f = (n, f) (moment about the origin, force), a rigid
//! transform between two frames, and a rigid body's inertia about a frame's origin.
//!
//! Everything is `Copy` and fixed-size, so the dynamics built on it allocate nothing; what the
//! dynamics use is generic over the number type ([`Real`]: one rollout's `f64`, or a lane per
//! rollout), what only builds a chain is `f64`. Names nothing of the crate but the number type
//! and the elementary functions.

use nalgebra::{Matrix3, Vector3};

use crate::lanes::Real;
use crate::math;

// 3 × 3 products written out, with nalgebra's operations in nalgebra's order (its fixed-size
// product accumulates column by column, (m_i0 v_0 + m_i1 v_1) + m_i2 v_2; its 3-vector dot is
// (a_0 b_0 + a_1 b_1) + a_2 b_2), so `f64` gets nalgebra's bits. Why by hand: on `Packed` numbers
// nalgebra's product routines are too large to be inlined, and called out of line they are
// compiled without the batch's vector instructions and pass their 576-byte matrices through
// memory.

/// m v.
#[inline(always)]
fn mat_vec<T: Real>(m: &Matrix3<T>, v: &Vector3<T>) -> Vector3<T> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(0, 1)] * v[1] + m[(0, 2)] * v[2],
        m[(1, 0)] * v[0] + m[(1, 1)] * v[1] + m[(1, 2)] * v[2],
        m[(2, 0)] * v[0] + m[(2, 1)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// mᵀ v.
#[inline(always)]
fn mat_tr_vec<T: Real>(m: &Matrix3<T>, v: &Vector3<T>) -> Vector3<T> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(1, 0)] * v[1] + m[(2, 0)] * v[2],
        m[(0, 1)] * v[0] + m[(1, 1)] * v[1] + m[(2, 1)] * v[2],
        m[(0, 2)] * v[0] + m[(1, 2)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// a b: entry (i, j) is (a_i0 b_0j + a_i1 b_1j) + a_i2 b_2j (written out: a closure would not be
/// inlined).
#[inline(always)]
fn mat_mat<T: Real>(a: &Matrix3<T>, b: &Matrix3<T>) -> Matrix3<T> {
    Matrix3::new(
        a[(0, 0)] * b[(0, 0)] + a[(0, 1)] * b[(1, 0)] + a[(0, 2)] * b[(2, 0)],
        a[(0, 0)] * b[(0, 1)] + a[(0, 1)] * b[(1, 1)] + a[(0, 2)] * b[(2, 1)],
        a[(0, 0)] * b[(0, 2)] + a[(0, 1)] * b[(1, 2)] + a[(0, 2)] * b[(2, 2)],
        a[(1, 0)] * b[(0, 0)] + a[(1, 1)] * b[(1, 0)] + a[(1, 2)] * b[(2, 0)],
        a[(1, 0)] * b[(0, 1)] + a[(1, 1)] * b[(1, 1)] + a[(1, 2)] * b[(2, 1)],
        a[(1, 0)] * b[(0, 2)] + a[(1, 1)] * b[(1, 2)] + a[(1, 2)] * b[(2, 2)],
        a[(2, 0)] * b[(0, 0)] + a[(2, 1)] * b[(1, 0)] + a[(2, 2)] * b[(2, 0)],
        a[(2, 0)] * b[(0, 1)] + a[(2, 1)] * b[(1, 1)] + a[(2, 2)] * b[(2, 1)],
        a[(2, 0)] * b[(0, 2)] + a[(2, 1)] * b[(1, 2)] + a[(2, 2)] * b[(2, 2)],
    )
}

/// a bᵀ: entry (i, j) is (a_i0 b_j0 + a_i1 b_j1) + a_i2 b_j2.
#[inline(always)]
fn mat_mat_tr<T: Real>(a: &Matrix3<T>, b: &Matrix3<T>) -> Matrix3<T> {
    Matrix3::new(
        a[(0, 0)] * b[(0, 0)] + a[(0, 1)] * b[(0, 1)] + a[(0, 2)] * b[(0, 2)],
        a[(0, 0)] * b[(1, 0)] + a[(0, 1)] * b[(1, 1)] + a[(0, 2)] * b[(1, 2)],
        a[(0, 0)] * b[(2, 0)] + a[(0, 1)] * b[(2, 1)] + a[(0, 2)] * b[(2, 2)],
        a[(1, 0)] * b[(0, 0)] + a[(1, 1)] * b[(0, 1)] + a[(1, 2)] * b[(0, 2)],
        a[(1, 0)] * b[(1, 0)] + a[(1, 1)] * b[(1, 1)] + a[(1, 2)] * b[(1, 2)],
        a[(1, 0)] * b[(2, 0)] + a[(1, 1)] * b[(2, 1)] + a[(1, 2)] * b[(2, 2)],
        a[(2, 0)] * b[(0, 0)] + a[(2, 1)] * b[(0, 1)] + a[(2, 2)] * b[(0, 2)],
        a[(2, 0)] * b[(1, 0)] + a[(2, 1)] * b[(1, 1)] + a[(2, 2)] * b[(1, 2)],
        a[(2, 0)] * b[(2, 0)] + a[(2, 1)] * b[(2, 1)] + a[(2, 2)] * b[(2, 2)],
    )
}

/// u vᵀ.
#[inline(always)]
fn outer<T: Real>(u: &Vector3<T>, v: &Vector3<T>) -> Matrix3<T> {
    Matrix3::new(
        u[0] * v[0],
        u[0] * v[1],
        u[0] * v[2],
        u[1] * v[0],
        u[1] * v[1],
        u[1] * v[2],
        u[2] * v[0],
        u[2] * v[1],
        u[2] * v[2],
    )
}

/// (angular, linear) motion vector: a velocity or an acceleration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion<T: Real = f64> {
    pub ang: Vector3<T>,
    pub lin: Vector3<T>,
}

/// (moment, force) force vector, the moment about the frame's origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force<T: Real = f64> {
    pub ang: Vector3<T>,
    pub lin: Vector3<T>,
}

impl Motion {
    pub const ZERO: Motion = Motion { ang: Vector3::new(0.0, 0.0, 0.0), lin: Vector3::new(0.0, 0.0, 0.0) };
}

impl<T: Real> Motion<T> {
    /// The zero motion.
    #[inline(always)]
    pub fn zero() -> Self {
        Motion { ang: Vector3::zeros(), lin: Vector3::zeros() }
    }

    /// A pure rotation ω about the origin.
    #[inline(always)]
    pub fn rotation(ang: Vector3<T>) -> Self {
        Motion { ang, lin: Vector3::zeros() }
    }

    /// The spatial cross product m × u (motion on motion, Featherstone's crm): the rate of
    /// change of u seen from a frame moving with m.
    #[inline(always)]
    pub fn cross_motion(&self, u: &Motion<T>) -> Motion<T> {
        Motion { ang: self.ang.cross(&u.ang), lin: self.ang.cross(&u.lin) + self.lin.cross(&u.ang) }
    }

    /// The spatial cross product m ×* f (motion on force, Featherstone's crf).
    #[inline(always)]
    pub fn cross_force(&self, f: &Force<T>) -> Force<T> {
        Force { ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin), lin: self.ang.cross(&f.lin) }
    }

    /// The power pairing m · f.
    #[inline(always)]
    pub fn dot(&self, f: &Force<T>) -> T {
        self.ang.dot(&f.ang) + self.lin.dot(&f.lin)
    }
}

impl<T: Real> std::ops::Add for Motion<T> {
    type Output = Motion<T>;
    #[inline(always)]
    fn add(self, o: Motion<T>) -> Motion<T> {
        Motion { ang: self.ang + o.ang, lin: self.lin + o.lin }
    }
}

impl<T: Real> std::ops::Add for Force<T> {
    type Output = Force<T>;
    #[inline(always)]
    fn add(self, o: Force<T>) -> Force<T> {
        Force { ang: self.ang + o.ang, lin: self.lin + o.lin }
    }
}

impl<T: Real> std::ops::AddAssign for Force<T> {
    #[inline(always)]
    fn add_assign(&mut self, o: Force<T>) {
        self.ang += o.ang;
        self.lin += o.lin;
    }
}

/// The pose of a child frame C in a parent frame P: p_P = rot · p_C + pos.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose<T: Real = f64> {
    /// C's axes in P's coordinates (columns).
    pub rot: Matrix3<T>,
    /// C's origin in P's coordinates (m).
    pub pos: Vector3<T>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose =
        Pose { rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), pos: Vector3::new(0.0, 0.0, 0.0) };

    pub fn new(rot: Matrix3<f64>, pos: Vector3<f64>) -> Self {
        Pose { rot, pos }
    }

    pub fn translation(x: f64, y: f64, z: f64) -> Self {
        Pose { rot: Matrix3::identity(), pos: Vector3::new(x, y, z) }
    }

    /// Rotation by `angle` (rad) about the x axis.
    pub fn rot_x(angle: f64) -> Self {
        let (s, c) = math::sin_cos(angle);
        Pose { rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c), pos: Vector3::zeros() }
    }

    /// Rotation by `angle` (rad) about the z axis.
    pub fn rot_z(angle: f64) -> Self {
        let (s, c) = math::sin_cos(angle);
        Pose { rot: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0), pos: Vector3::zeros() }
    }

    /// URDF's roll-pitch-yaw: rotations about the fixed x, y, z axes in that order,
    /// R = Rz(yaw) Ry(pitch) Rx(roll).
    pub fn rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let (sr, cr) = math::sin_cos(rpy[0]);
        let (sp, cp) = math::sin_cos(rpy[1]);
        let (sy, cy) = math::sin_cos(rpy[2]);
        let rot = Matrix3::new(
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        );
        Pose { rot, pos: Vector3::from(xyz) }
    }

    /// Roll, pitch, yaw of this rotation (the inverse of [`Pose::rpy`]; pitch in [−π/2, π/2]).
    pub fn to_rpy(&self) -> [f64; 3] {
        let r = &self.rot;
        let pitch = (-r[(2, 0)]).atan2(r[(0, 0)].hypot(r[(1, 0)]));
        if r[(0, 0)].hypot(r[(1, 0)]) < 1e-9 {
            // Gimbal lock: only roll ∓ yaw is defined; put it all in roll (yaw = 0).
            let roll = if pitch > 0.0 { r[(0, 1)].atan2(r[(1, 1)]) } else { (-r[(0, 1)]).atan2(r[(1, 1)]) };
            return [roll, pitch, 0.0];
        }
        [r[(2, 1)].atan2(r[(2, 2)]), pitch, r[(1, 0)].atan2(r[(0, 0)])]
    }
}

impl<T: Real> Pose<T> {
    /// Rotation by `angle` (rad) about the unit `axis` (Rodrigues):
    /// R = c I + s \[k\]× + (1 − c) k kᵀ. For a coordinate axis the entries are exact sines,
    /// cosines, zeros and ones, up to the one rounding of c + (1 − c).
    #[inline(always)]
    pub fn axis_angle(axis: &Vector3<T>, angle: T) -> Matrix3<T> {
        let (s, c) = angle.sin_cos();
        let k = axis;
        let v = T::splat(1.0) - c;
        Matrix3::new(
            c + v * k.x * k.x,
            v * k.x * k.y - s * k.z,
            v * k.x * k.z + s * k.y,
            v * k.y * k.x + s * k.z,
            c + v * k.y * k.y,
            v * k.y * k.z - s * k.x,
            v * k.z * k.x - s * k.y,
            v * k.z * k.y + s * k.x,
            c + v * k.z * k.z,
        )
    }

    /// `rot` followed by the rotation by `angle` about `axis`: rot · [`Pose::axis_angle`].
    #[inline(always)]
    pub fn rotated(rot: &Matrix3<T>, axis: &Vector3<T>, angle: T) -> Matrix3<T> {
        mat_mat(rot, &Self::axis_angle(axis, angle))
    }

    /// This pose followed by `child` (a frame given in this one's child frame).
    #[inline(always)]
    pub fn then(&self, child: &Pose<T>) -> Pose<T> {
        Pose { rot: mat_mat(&self.rot, &child.rot), pos: mat_vec(&self.rot, &child.pos) + self.pos }
    }

    /// A point given in the child frame, in the parent frame.
    #[inline(always)]
    pub fn point(&self, p: &Vector3<T>) -> Vector3<T> {
        mat_vec(&self.rot, p) + self.pos
    }

    /// A motion given in the parent frame, in the child frame:
    /// ω_C = Rᵀ ω_P, v_C = Rᵀ (v_P + ω_P × pos) (the velocity of the point at C's origin).
    #[inline(always)]
    pub fn motion_to_child(&self, m: &Motion<T>) -> Motion<T> {
        Motion { ang: mat_tr_vec(&self.rot, &m.ang), lin: mat_tr_vec(&self.rot, &(m.lin + m.ang.cross(&self.pos))) }
    }

    /// A force given in the child frame, in the parent frame (the dual of
    /// [`Pose::motion_to_child`]): f_P = R f_C, n_P = R n_C + pos × f_P.
    #[inline(always)]
    pub fn force_to_parent(&self, f: &Force<T>) -> Force<T> {
        let lin = mat_vec(&self.rot, &f.lin);
        Force { ang: mat_vec(&self.rot, &f.ang) + self.pos.cross(&lin), lin }
    }
}

/// A rigid body's spatial inertia about a frame's origin: mass m (kg), first moment h = m c
/// (kg·m, c the centre of mass) and rotational inertia I_o about the origin (kg·m²), all in
/// that frame's coordinates. Inertias of bodies rigidly joined add.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia<T: Real = f64> {
    pub mass: T,
    pub h: Vector3<T>,
    pub io: Matrix3<T>,
}

impl Default for Inertia {
    fn default() -> Self {
        Inertia { mass: 0.0, h: Vector3::zeros(), io: Matrix3::zeros() }
    }
}

/// \[c\]×\[c\]×ᵀ = |c|² I − c cᵀ: the rotational inertia of a unit point mass at c.
#[inline(always)]
fn point_inertia<T: Real>(c: &Vector3<T>) -> Matrix3<T> {
    Matrix3::from_diagonal_element(c.norm_squared()) - outer(c, c)
}

impl Inertia {
    /// A body of `mass` with centre of mass `com` and rotational inertia `ic` about it.
    pub fn from_com(mass: f64, com: Vector3<f64>, ic: Matrix3<f64>) -> Self {
        Inertia { mass, h: mass * com, io: ic + mass * point_inertia(&com) }
    }

    /// A point mass at `p`.
    pub fn point(mass: f64, p: Vector3<f64>) -> Self {
        Self::from_com(mass, p, Matrix3::zeros())
    }

    /// The centre of mass (the origin when massless).
    pub fn com(&self) -> Vector3<f64> {
        if self.mass > 0.0 { self.h / self.mass } else { Vector3::zeros() }
    }

    /// Rotational inertia about the centre of mass.
    pub fn about_com(&self) -> Matrix3<f64> {
        if self.mass > 0.0 { self.io - point_inertia(&self.h) / self.mass } else { self.io }
    }

    /// ½ mᵀ I m: the kinetic energy of the body moving with m (J).
    #[inline]
    pub fn kinetic_energy(&self, m: &Motion) -> f64 {
        0.5 * m.dot(&self.apply(m))
    }
}

impl<T: Real> Inertia<T> {
    /// I · m: the momentum of the body moving with m,
    /// (I_o ω + h × v, m v − h × ω).
    #[inline(always)]
    pub fn apply(&self, m: &Motion<T>) -> Force<T> {
        Force { ang: mat_vec(&self.io, &m.ang) + self.h.cross(&m.lin), lin: m.lin * self.mass - self.h.cross(&m.ang) }
    }

    /// This inertia (given in a child frame) expressed in the parent frame of `pose`:
    /// h_P = R h + m t, I_P = R I_o Rᵀ + m \[t\]×\[t\]×ᵀ − (\[t\]×\[R h\]× + \[R h\]×\[t\]×) (the parallel-axis
    /// rule for a shift t of the reference point).
    #[inline(always)]
    pub fn to_parent(&self, pose: &Pose<T>) -> Inertia<T> {
        let t = &pose.pos;
        let rh = mat_vec(&pose.rot, &self.h);
        let rot_io = mat_mat_tr(&mat_mat(&pose.rot, &self.io), &pose.rot);
        // −([t]×[y]× + [y]×[t]×) = 2 (t·y) I − t yᵀ − y tᵀ.
        let cross = Matrix3::from_diagonal_element(T::splat(2.0) * t.dot(&rh)) - outer(t, &rh) - outer(&rh, t);
        Inertia { mass: self.mass, h: rh + t * self.mass, io: rot_io + point_inertia(t) * self.mass + cross }
    }
}

impl<T: Real> std::ops::Add for Inertia<T> {
    type Output = Inertia<T>;
    #[inline(always)]
    fn add(self, o: Inertia<T>) -> Inertia<T> {
        Inertia { mass: self.mass + o.mass, h: self.h + o.h, io: self.io + o.io }
    }
}

impl<T: Real> std::ops::AddAssign for Inertia<T> {
    #[inline(always)]
    fn add_assign(&mut self, o: Inertia<T>) {
        self.mass += o.mass;
        self.h += o.h;
        self.io += o.io;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64) -> bool {
        (a - b).abs().max() <= tol
    }

    #[test]
    fn shifting_an_inertia_is_the_parallel_axis_rule() {
        let ic = Matrix3::new(0.3, 0.01, -0.02, 0.01, 0.2, 0.03, -0.02, 0.03, 0.25);
        let com = Vector3::new(0.1, -0.2, 0.3);
        let body = Inertia::from_com(2.0, com, ic);
        let pose = Pose::rpy([0.4, -0.5, 0.6], [0.7, -1.1, 0.9]);
        let moved = body.to_parent(&pose);
        // The same body built directly in the parent frame.
        let direct = Inertia::from_com(2.0, pose.point(&com), pose.rot * ic * pose.rot.transpose());
        assert!(close(&moved.io, &direct.io, 1e-14), "{} vs {}", moved.io, direct.io);
        assert!((moved.h - direct.h).abs().max() <= 1e-15);
        assert!(close(&moved.about_com(), &(pose.rot * ic * pose.rot.transpose()), 1e-14));
    }

    #[test]
    fn motion_and_force_transforms_are_dual() {
        let pose = Pose::rpy([0.1, 0.2, -0.3], [1.0, 0.5, -0.25]);
        let m = Motion { ang: Vector3::new(0.3, -0.1, 2.0), lin: Vector3::new(1.0, 2.0, -0.5) };
        let f = Force { ang: Vector3::new(-0.7, 0.2, 0.1), lin: Vector3::new(0.4, -1.2, 3.0) };
        // Power is frame-independent: (X m) · f_child = m · (Xᵀ f_child).
        let lhs = pose.motion_to_child(&m).dot(&f);
        let rhs = m.dot(&pose.force_to_parent(&f));
        assert!((lhs - rhs).abs() <= 1e-14, "{lhs} vs {rhs}");
    }

    #[test]
    fn rpy_round_trips_including_gimbal_lock() {
        for rpy in [[0.3, -0.7, 2.9], [0.0, std::f64::consts::FRAC_PI_2, 0.0], [1.2, -std::f64::consts::FRAC_PI_2, 0.4]]
        {
            let p = Pose::rpy([0.0; 3], rpy);
            let back = Pose::rpy([0.0; 3], p.to_rpy());
            assert!(close(&p.rot, &back.rot, 1e-15), "{rpy:?}: {} vs {}", p.rot, back.rot);
        }
    }

    #[test]
    fn axis_angle_about_z_is_rot_z() {
        let r = Pose::axis_angle(&Vector3::z(), 0.7);
        assert!(close(&r, &Pose::rot_z(0.7).rot, 1e-16));
        let k = Vector3::new(1.0, 2.0, -2.0) / 3.0;
        let r = Pose::axis_angle(&k, 1.3);
        assert!(close(&(r * r.transpose()), &Matrix3::identity(), 1e-15));
        assert!((r * k - k).abs().max() <= 1e-15);
    }
}

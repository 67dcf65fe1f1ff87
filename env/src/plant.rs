//! The 2-link Scorbot arm in the vertical plane, paper eq. (1):
//!
//! ```text
//! M(q) q̈ + C(q, q̇) q̇ + G(q) + F_f(q̇) + F_d(t) = τ
//! ```
//!
//! Angles are measured from the vertical (forward kinematics (53): x = L1 sin q1 + L2 sin(q1+q2),
//! y = L1 cos q1 + L2 cos(q1+q2), gravity along −y). With the lumped constants
//! a1 = m1 lc1² + I1 + m2 (L1² + lc2²) + I2, a2 = m2 L1 lc2, a3 = m2 lc2² + I2,
//! g1 = (m1 lc1 + m2 L1) g, g2 = m2 lc2 g (see `docs/model.md` §Plant):
//!
//! ```text
//! M = [[a1 + 2 a2 cos q2, a3 + a2 cos q2], [a3 + a2 cos q2, a3]]  (+ N_i² J_m on the diagonal)
//! C = a2 sin q2 · [[−q̇2, −(q̇1+q̇2)], [q̇1, 0]]
//! G = −[g1 sin q1 + g2 sin(q1+q2), g2 sin(q1+q2)]
//! F_f,i = F_v,i q̇_i + F_c,i tanh(q̇_i / ε)
//! ```

use std::sync::OnceLock;

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::math;

/// Physical parameters of the arm (SI units). Defaults are the `scorbot-paper` preset of
/// `docs/model.md` §Plant (values and how good they are); every value can be overridden.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Link lengths L1, L2 (m).
    pub length: [f64; 2],
    /// Link masses m1, m2 (kg).
    pub mass: [f64; 2],
    /// Distance from each joint to its link's centre of mass lc1, lc2 (m).
    pub com: [f64; 2],
    /// Link inertias about their centres of mass I1, I2 (kg·m²).
    pub inertia: [f64; 2],
    /// Gravitational acceleration (m/s²).
    pub gravity: f64,
    /// Viscous friction F_v per joint (N·m·s/rad).
    pub viscous_friction: [f64; 2],
    /// Coulomb friction F_c per joint (N·m), smoothed by tanh(q̇/ε).
    pub coulomb_friction: [f64; 2],
    /// Smoothing velocity ε of the Coulomb term (rad/s).
    pub coulomb_smoothing: f64,
    /// Tip payload (kg), a point mass at distance L2 on link 2. Unknown to the controller.
    pub payload: f64,
    /// Gear ratio N per joint (used by the DC motor and the reflected rotor inertia).
    pub gear_ratio: [f64; 2],
    /// Rotor inertia J_m of each motor (kg·m²).
    pub rotor_inertia: f64,
    /// Add the reflected rotor inertia N² J_m to the diagonal of M.
    pub reflect_rotor_inertia: bool,
    /// Multiplicative perturbation of the true plant (unknown to the controller).
    pub perturbation: Perturbation,
}

/// Multiplicative factors applied to the true plant; the controller's nominal model ignores them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Perturbation {
    /// Factors on m1, m2.
    pub mass: [f64; 2],
    /// Factors on I1, I2.
    pub inertia: [f64; 2],
    /// Factors on both friction terms of joints 1, 2.
    pub friction: [f64; 2],
}

impl Default for Perturbation {
    fn default() -> Self {
        Self { mass: [1.0; 2], inertia: [1.0; 2], friction: [1.0; 2] }
    }
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self::scorbot_paper()
    }
}

impl PlantConfig {
    /// `scorbot-paper`: the paper's gear ratio N = 65.5, rotor inertia not reflected.
    pub fn scorbot_paper() -> Self {
        Self {
            length: [0.221, 0.221],
            mass: [2.25, 2.27],
            com: [0.111, 0.152],
            inertia: [0.0172, 0.0276],
            gravity: 9.81,
            viscous_friction: [0.1, 0.1],
            coulomb_friction: [0.5, 0.5],
            coulomb_smoothing: 0.01,
            payload: 0.0,
            gear_ratio: [65.5, 65.5],
            rotor_inertia: 3.0e-6,
            reflect_rotor_inertia: false,
            perturbation: Perturbation::default(),
        }
    }

    /// `scorbot-er4u`: the real shoulder/elbow gearing N ≈ 510 with the reflected rotor inertia.
    pub fn scorbot_er4u() -> Self {
        Self { gear_ratio: [510.0, 510.0], reflect_rotor_inertia: true, ..Self::scorbot_paper() }
    }

    pub(crate) fn validate(&self, path: &str) -> Result<(), Error> {
        for i in 0..2 {
            let j = i + 1;
            check::positive(format_args!("{path}.length[{j}]"), self.length[i])?;
            check::positive(format_args!("{path}.mass[{j}]"), self.mass[i])?;
            check::in_range(format_args!("{path}.com[{j}]"), self.com[i], 0.0, self.length[i])?;
            check::non_negative(format_args!("{path}.inertia[{j}]"), self.inertia[i])?;
            check::non_negative(format_args!("{path}.viscous_friction[{j}]"), self.viscous_friction[i])?;
            check::non_negative(format_args!("{path}.coulomb_friction[{j}]"), self.coulomb_friction[i])?;
            check::positive(format_args!("{path}.gear_ratio[{j}]"), self.gear_ratio[i])?;
            check::positive(format_args!("{path}.perturbation.mass[{j}]"), self.perturbation.mass[i])?;
            check::positive(format_args!("{path}.perturbation.inertia[{j}]"), self.perturbation.inertia[i])?;
            check::non_negative(format_args!("{path}.perturbation.friction[{j}]"), self.perturbation.friction[i])?;
        }
        check::non_negative(format_args!("{path}.gravity"), self.gravity)?;
        check::positive(format_args!("{path}.coulomb_smoothing"), self.coulomb_smoothing)?;
        check::non_negative(format_args!("{path}.payload"), self.payload)?;
        check::non_negative(format_args!("{path}.rotor_inertia"), self.rotor_inertia)?;
        Ok(())
    }
}

/// The arm's dynamics with its parameters folded into the lumped constants.
#[derive(Clone, Debug, PartialEq)]
pub struct Plant {
    a1: f64,
    a2: f64,
    a3: f64,
    g1: f64,
    g2: f64,
    /// Reflected rotor inertia added to M11, M22.
    rotor: [f64; 2],
    fv: [f64; 2],
    fc: [f64; 2],
    inv_eps: f64,
    length: [f64; 2],
}

impl Plant {
    /// The true plant: perturbation factors and payload applied.
    pub fn actual(cfg: &PlantConfig) -> Self {
        Self::build(cfg, true)
    }

    /// The controller's nominal model: no perturbation, no payload (both are unknown to it).
    pub fn nominal(cfg: &PlantConfig) -> Self {
        Self::build(cfg, false)
    }

    fn build(cfg: &PlantConfig, perturbed: bool) -> Self {
        let (pm, pi, pf, mp) = if perturbed {
            let p = &cfg.perturbation;
            (p.mass, p.inertia, p.friction, cfg.payload)
        } else {
            ([1.0; 2], [1.0; 2], [1.0; 2], 0.0)
        };
        let [l1, l2] = cfg.length;
        let [lc1, lc2] = cfg.com;
        let (m1, m2) = (cfg.mass[0] * pm[0], cfg.mass[1] * pm[1]);
        let (i1, i2) = (cfg.inertia[0] * pi[0], cfg.inertia[1] * pi[1]);
        let g = cfg.gravity;
        let rotor =
            if cfg.reflect_rotor_inertia { cfg.gear_ratio.map(|n| n * n * cfg.rotor_inertia) } else { [0.0; 2] };
        Self {
            a1: m1 * lc1 * lc1 + i1 + m2 * (l1 * l1 + lc2 * lc2) + i2 + mp * (l1 * l1 + l2 * l2),
            a2: m2 * l1 * lc2 + mp * l1 * l2,
            a3: m2 * lc2 * lc2 + i2 + mp * l2 * l2,
            g1: (m1 * lc1 + m2 * l1 + mp * l1) * g,
            g2: (m2 * lc2 + mp * l2) * g,
            rotor,
            fv: [cfg.viscous_friction[0] * pf[0], cfg.viscous_friction[1] * pf[1]],
            fc: [cfg.coulomb_friction[0] * pf[0], cfg.coulomb_friction[1] * pf[1]],
            inv_eps: 1.0 / cfg.coulomb_smoothing,
            length: cfg.length,
        }
    }

    /// Lumped constants (a1, a2, a3, g1, g2), for documentation and tests.
    pub fn lumped(&self) -> [f64; 5] {
        [self.a1, self.a2, self.a3, self.g1, self.g2]
    }

    /// Link lengths (m).
    pub fn length(&self) -> [f64; 2] {
        self.length
    }

    /// Inertia matrix M(q).
    pub fn mass_matrix(&self, q: Vector2<f64>) -> Matrix2<f64> {
        self.mass_matrix_at(math::sin_cos(q[1]).1)
    }

    /// M as a function of c2 = cos q2 (of the configuration, M depends on nothing else).
    #[inline]
    fn mass_matrix_at(&self, c2: f64) -> Matrix2<f64> {
        let off = self.a3 + self.a2 * c2;
        Matrix2::new(self.a1 + 2.0 * self.a2 * c2 + self.rotor[0], off, off, self.a3 + self.rotor[1])
    }

    /// Coriolis/centrifugal matrix C(q, q̇) (the factorisation with Ṁ − 2C skew-symmetric).
    pub fn coriolis(&self, q: Vector2<f64>, dq: Vector2<f64>) -> Matrix2<f64> {
        let h = self.a2 * math::sin_cos(q[1]).0;
        Matrix2::new(-h * dq[1], -h * (dq[0] + dq[1]), h * dq[0], 0.0)
    }

    /// Gravity torque G(q) = ∂V/∂q with V = g1 cos q1 + g2 cos(q1+q2).
    pub fn gravity(&self, q: Vector2<f64>) -> Vector2<f64> {
        let s12 = math::sin_cos(q[0] + q[1]).0;
        Vector2::new(-(self.g1 * math::sin_cos(q[0]).0 + self.g2 * s12), -self.g2 * s12)
    }

    /// Friction torque F_f(q̇): viscous plus tanh-smoothed Coulomb.
    pub fn friction(&self, dq: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.fv[0] * dq[0] + self.fc[0] * math::tanh(dq[0] * self.inv_eps),
            self.fv[1] * dq[1] + self.fc[1] * math::tanh(dq[1] * self.inv_eps),
        )
    }

    /// Everything but the inertial term: C q̇ + G + F_f.
    pub fn bias(&self, q: Vector2<f64>, dq: Vector2<f64>) -> Vector2<f64> {
        self.coriolis(q, dq) * dq + self.gravity(q) + self.friction(dq)
    }

    /// Forward dynamics q̈ = M⁻¹ (τ − C q̇ − G − F_f − F_d), with `load` = τ − F_d.
    #[inline]
    pub fn acceleration(&self, q: Vector2<f64>, dq: Vector2<f64>, load: Vector2<f64>) -> Vector2<f64> {
        self.acceleration_at(&Trig::of(q), dq, load)
    }

    /// [`Plant::acceleration`] with sin and cos of the angles already known.
    #[inline]
    pub fn acceleration_at(&self, trig: &Trig, dq: Vector2<f64>, load: Vector2<f64>) -> Vector2<f64> {
        let tanh = [math::tanh(self.coulomb_argument(dq, 0)), math::tanh(self.coulomb_argument(dq, 1))];
        self.acceleration_using(trig, dq, load, tanh)
    }

    /// q̇_i / ε, the argument of joint i's smoothed Coulomb friction tanh.
    #[inline(always)]
    pub(crate) fn coulomb_argument(&self, dq: Vector2<f64>, i: usize) -> f64 {
        dq[i] * self.inv_eps
    }

    /// [`Plant::acceleration_at`] with the friction's tanh(q̇_i / ε) given (on SIMD lanes they
    /// come from [`math::tanh_lanes`], the same bits).
    #[inline(always)]
    pub(crate) fn acceleration_using(
        &self,
        trig: &Trig,
        dq: Vector2<f64>,
        load: Vector2<f64>,
        tanh: [f64; 2],
    ) -> Vector2<f64> {
        let ([s1, s2], [c1, c2]) = (trig.sin, trig.cos);
        let s12 = s1 * c2 + c1 * s2;
        let h = self.a2 * s2;
        let m11 = self.a1 + 2.0 * self.a2 * c2 + self.rotor[0];
        let m12 = self.a3 + self.a2 * c2;
        let m22 = self.a3 + self.rotor[1];
        let f = Vector2::new(self.fv[0] * dq[0] + self.fc[0] * tanh[0], self.fv[1] * dq[1] + self.fc[1] * tanh[1]);
        let b1 = -h * dq[1] * (2.0 * dq[0] + dq[1]) - (self.g1 * s1 + self.g2 * s12) + f[0];
        let b2 = h * dq[0] * dq[0] - self.g2 * s12 + f[1];
        let (r1, r2) = (load[0] - b1, load[1] - b2);
        let det = m11 * m22 - m12 * m12;
        Vector2::new((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)
    }

    /// One classical RK4 step of length `h` with the actuator input held: `torque(q̇)` is the
    /// actuator's torque at the true velocity, `disturbance` F_d at the step's start, middle and
    /// end. Returns (q, q̇) at the end. This is the sampled loop's integrator; the
    /// minimum-torque benchmark calls it too, so both integrate the same floating-point map.
    ///
    /// The three later stages sit within h·|q̇| of the first, so their sines and cosines come
    /// from the first stage's by the addition theorem ([`Trig::shifted`]): one `sin_cos` pair
    /// per step instead of four, which is most of a tick's libm time.
    #[inline]
    pub fn rk4_step(
        &self,
        h: f64,
        q: Vector2<f64>,
        dq: Vector2<f64>,
        disturbance: [[f64; 2]; 3],
        torque: impl Fn(Vector2<f64>) -> Vector2<f64>,
    ) -> (Vector2<f64>, Vector2<f64>) {
        let (q, dq, _) = self.rk4_step_stages(h, q, dq, disturbance, torque);
        (q, dq)
    }

    /// [`Plant::rk4_step`] with its four stage accelerations q̈ (the dense-time margin estimates
    /// the trajectory's fourth derivative from them); the same floating-point operations.
    #[inline(always)]
    pub fn rk4_step_stages(
        &self,
        h: f64,
        q: Vector2<f64>,
        dq: Vector2<f64>,
        disturbance: [[f64; 2]; 3],
        torque: impl Fn(Vector2<f64>) -> Vector2<f64>,
    ) -> (Vector2<f64>, Vector2<f64>, [Vector2<f64>; 4]) {
        let [d_start, d_mid, d_end] = disturbance;
        let trig = Trig::of(q);
        let accel = |d: [f64; 2], trig: &Trig, dq: Vector2<f64>| {
            let tau = torque(dq);
            self.acceleration_at(trig, dq, Vector2::new(tau[0] - d[0], tau[1] - d[1]))
        };
        let a1 = accel(d_start, &trig, dq);
        let (q2, v2) = (q + 0.5 * h * dq, dq + 0.5 * h * a1);
        let a2 = accel(d_mid, &trig.shifted(q, q2), v2);
        let (q3, v3) = (q + 0.5 * h * v2, dq + 0.5 * h * a2);
        let a3 = accel(d_mid, &trig.shifted(q, q3), v3);
        let (q4, v4) = (q + h * v3, dq + h * a3);
        let a4 = accel(d_end, &trig.shifted(q, q4), v4);
        (
            q + (h / 6.0) * (dq + 2.0 * v2 + 2.0 * v3 + v4),
            dq + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
            [a1, a2, a3, a4],
        )
    }

    /// Inverse dynamics τ = M q̈ + C q̇ + G + F_f (no disturbance).
    pub fn inverse_dynamics(&self, q: Vector2<f64>, dq: Vector2<f64>, ddq: Vector2<f64>) -> Vector2<f64> {
        self.mass_matrix(q) * ddq + self.bias(q, dq)
    }

    /// Kinetic plus potential energy (J); conserved without friction, torque and disturbance.
    pub fn energy(&self, q: Vector2<f64>, dq: Vector2<f64>) -> f64 {
        0.5 * dq.dot(&(self.mass_matrix(q) * dq))
            + self.g1 * math::sin_cos(q[0]).1
            + self.g2 * math::sin_cos(q[0] + q[1]).1
    }

    /// Fastest decay rate (1/s) of the velocity dynamics near rest, over all configurations:
    /// the largest λ with det(D − λ M(q)) = 0, D = diag(F_v + F_c/ε + `extra_damping`), the
    /// Jacobian −M⁻¹ ∂F/∂q̇ at q̇ = 0 (the smooth Coulomb term is steepest there). `extra_damping`
    /// is the motor's back-EMF damping B_e. M depends on q2 only; a 1° grid plus the
    /// stretched and folded poses bounds it.
    pub fn stiffest_rate(&self, extra_damping: [f64; 2]) -> f64 {
        // cos q2 on the grid, once per process: every resolved config asks for this rate.
        static COS_GRID: OnceLock<[f64; 361]> = OnceLock::new();
        let grid = COS_GRID.get_or_init(|| std::array::from_fn(|k| math::sin_cos((k as f64).to_radians()).1));
        let d = [0, 1].map(|i| self.fv[i] + self.fc[i] * self.inv_eps + extra_damping[i]);
        grid.iter()
            .map(|&c2| {
                let m = self.mass_matrix_at(c2);
                // det(D − λM) = 0: a λ² − b λ + c = 0.
                let a = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(0, 1)];
                let b = d[0] * m[(1, 1)] + d[1] * m[(0, 0)];
                let c = d[0] * d[1];
                (b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a)
            })
            .fold(0.0, f64::max)
    }

    /// Time derivative of M along a motion, for the skew-symmetry check.
    pub fn mass_matrix_rate(&self, q: Vector2<f64>, dq: Vector2<f64>) -> Matrix2<f64> {
        let d = -self.a2 * math::sin_cos(q[1]).0 * dq[1];
        Matrix2::new(2.0 * d, d, d, 0.0)
    }
}

crate::lanes::soa! {
    /// [`Plant`]s on SIMD lanes, one column per lane.
    pub(crate) struct PlantLanes of Plant { a1, a2, a3, g1, g2, inv_eps; pairs: rotor, fv, fc, length }
}

/// sin and cos of both joint angles: all the dynamics need of q.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trig {
    pub sin: [f64; 2],
    pub cos: [f64; 2],
}

impl Trig {
    /// Largest shift |δ| (rad) [`Trig::shifted`] takes by the addition theorem; beyond it,
    /// and for non-finite input, it calls `sin_cos`. RK4's stage shifts are h|q̇| or less, so
    /// this covers |q̇| ≤ 31 rad/s at h = 0.5 ms. The Taylor series below stop after δ⁵ and δ⁶;
    /// the first omitted terms, δ⁷/7! and δ⁸/8!, are below 5e-17 here.
    pub const MAX_SHIFT: f64 = 1.0 / 64.0;

    #[inline]
    pub fn of(q: Vector2<f64>) -> Self {
        let ((s1, c1), (s2, c2)) = (math::sin_cos(q[0]), math::sin_cos(q[1]));
        Trig { sin: [s1, s2], cos: [c1, c2] }
    }

    /// sin and cos at `to` from these, taken at `from`, when the two are close:
    /// sin(q + δ) = sin q + (cos q sin δ − sin q (1 − cos δ)) and
    /// cos(q + δ) = cos q − (sin q sin δ + cos q (1 − cos δ)), with δ = to − from and sin δ,
    /// 1 − cos δ from their Taylor series. The correction is small, so the result carries the
    /// rounding of sin q and cos q plus about one ulp: within 4.5e-16 of `Trig::of(to)`
    /// (tested); an error in q̈ of that relative size is far below RK4's own O(h⁵) local error.
    #[inline]
    pub fn shifted(&self, from: Vector2<f64>, to: Vector2<f64>) -> Self {
        if !Self::shift_fits(from, to) {
            return Trig::of(to);
        }
        self.shifted_by_series(from, to)
    }

    /// [`Trig::shifted`] may take the series from `from` to `to`.
    #[inline(always)]
    pub(crate) fn shift_fits(from: Vector2<f64>, to: Vector2<f64>) -> bool {
        // `<=` rather than a `>` test that rejects: NaN does not fit and takes the exact path.
        (to[0] - from[0]).abs() <= Self::MAX_SHIFT && (to[1] - from[1]).abs() <= Self::MAX_SHIFT
    }

    /// The series of [`Trig::shifted`], branch-free (for SIMD lanes, which check
    /// [`Trig::shift_fits`] per lane afterwards).
    #[inline(always)]
    pub(crate) fn shifted_by_series(&self, from: Vector2<f64>, to: Vector2<f64>) -> Self {
        let d = [to[0] - from[0], to[1] - from[1]];
        let mut out = *self;
        for i in 0..2 {
            let d2 = d[i] * d[i];
            // d − d³/3! + d⁵/5! and d²/2! − d⁴/4! + d⁶/6!, nested.
            let sin_d = d[i] * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)));
            let vers_d = 0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
            let (s, c) = (self.sin[i], self.cos[i]);
            out.sin[i] = s + (c * sin_d - s * vers_d);
            out.cos[i] = c - (s * sin_d + c * vers_d);
        }
        out
    }
}

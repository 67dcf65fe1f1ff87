//! Joint references q_d(t) with analytic q̇_d, q̈_d.
//!
//! - `sine`: q_d,i = offset_i + A_i sin(ω_i t + φ_i).
//! - `circle` (paper §4.3): the tip follows Y_d = (x_c + R cos(ωt + φ), y_c + R sin(ωt + φ));
//!   joints from the closed-form inverse kinematics of (53), velocities q̇_d = J⁻¹ Ẏ_d and
//!   accelerations q̈_d = J⁻¹ (Ÿ_d − J̇ q̇_d).
//! - `point_to_point`: a quintic minimum-jerk move s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ between two poses.

use std::cell::Cell;

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::check;
use crate::dense::ReferenceBound;
use crate::error::Error;
use crate::lanes::{LANES, Lanes};
use crate::math;

/// Reference of one joint at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointRef {
    /// q_d (rad).
    pub q: f64,
    /// q̇_d (rad/s).
    pub dq: f64,
    /// q̈_d (rad/s²).
    pub ddq: f64,
}

/// Which of the two inverse-kinematics solutions to follow: the sign of q2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Elbow {
    /// q2 > 0.
    Positive,
    /// q2 < 0.
    Negative,
}

impl Elbow {
    /// 0 for `Positive`, 1 for `Negative` (a cache key's word).
    fn index(self) -> u64 {
        match self {
            Elbow::Positive => 0,
            Elbow::Negative => 1,
        }
    }
}

fn zero2() -> [f64; 2] {
    [0.0; 2]
}

/// `[reference]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReferenceConfig {
    Sine {
        /// A_i (rad).
        amplitude: [f64; 2],
        /// ω_i (rad/s).
        omega: [f64; 2],
        /// φ_i (rad).
        #[serde(default = "zero2")]
        phase: [f64; 2],
        /// Constant offset (rad).
        #[serde(default = "zero2")]
        offset: [f64; 2],
    },
    Circle {
        /// Centre (x_c, y_c) of the tip circle (m).
        centre: [f64; 2],
        /// Radius R (m).
        radius: f64,
        /// Angular rate ω (rad/s).
        omega: f64,
        /// Phase φ (rad).
        #[serde(default)]
        phase: f64,
        /// Inverse-kinematics branch.
        elbow: Elbow,
    },
    PointToPoint {
        /// Start pose (rad).
        start: [f64; 2],
        /// End pose (rad).
        end: [f64; 2],
        /// Time the move starts (s).
        #[serde(default)]
        t_start: f64,
        /// Duration of the move (s).
        move_time: f64,
    },
}

impl ReferenceConfig {
    /// The variant and the bits of every parameter: two configs with the same bits are the same
    /// function of time (f64's `==` would take −0 for +0).
    fn bits(&self) -> [u64; 9] {
        let b = f64::to_bits;
        match self {
            Self::Sine { amplitude: a, omega: w, phase: p, offset: o } => {
                [0, b(a[0]), b(a[1]), b(w[0]), b(w[1]), b(p[0]), b(p[1]), b(o[0]), b(o[1])]
            }
            Self::Circle { centre: c, radius, omega, phase, elbow } => {
                [1, b(c[0]), b(c[1]), b(*radius), b(*omega), b(*phase), elbow.index(), 0, 0]
            }
            Self::PointToPoint { start: s, end: e, t_start, move_time } => {
                [2, b(s[0]), b(s[1]), b(e[0]), b(e[1]), b(*t_start), b(*move_time), 0, 0]
            }
        }
    }
}

/// An evaluable reference.
#[derive(Clone, Debug)]
pub struct Reference {
    cfg: ReferenceConfig,
    length: [f64; 2],
    /// Per joint, what the dense-time margin needs of q_d.
    dense: [ReferenceBound; 2],
}

/// The rest-to-rest quintic profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = (t − t_start)/move_time
/// clamped to [0, 1], and its first two time derivatives: (s, ṡ, s̈), zero velocity and
/// acceleration outside the move. Every point-to-point path (joint space, task space) moves by it.
#[inline]
pub(crate) fn quintic(t: f64, t_start: f64, move_time: f64) -> (f64, f64, f64) {
    let tau = ((t - t_start) / move_time).clamp(0.0, 1.0);
    let inside = t > t_start && t < t_start + move_time;
    if inside {
        let (t2, t3) = (tau * tau, tau * tau * tau);
        (
            10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2,
            (30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2) / move_time,
            (60.0 * tau - 180.0 * t2 + 120.0 * t3) / (move_time * move_time),
        )
    } else {
        (tau, 0.0, 0.0)
    }
}

/// One joint's sine reference from sin and cos of its phase ω t + φ.
#[inline(always)]
fn sine_at(a: f64, w: f64, offset: f64, s: f64, c: f64) -> JointRef {
    JointRef { q: offset + a * s, dq: a * w * c, ddq: -a * w * w * s }
}

/// Sine references on SIMD lanes; a lane with another reference is marked and left to
/// [`Reference::eval`].
#[derive(Clone, Debug, Default)]
pub(crate) struct SineLanes {
    pub(crate) sine: [bool; LANES],
    amplitude: [Lanes; 2],
    omega: [Lanes; 2],
    phase: [Lanes; 2],
    offset: [Lanes; 2],
}

impl SineLanes {
    pub(crate) fn set(&mut self, l: usize, r: &Reference) {
        self.sine[l] = false;
        if let ReferenceConfig::Sine { amplitude, omega, phase, offset } = &r.cfg {
            self.sine[l] = true;
            for i in 0..2 {
                (self.amplitude[i][l], self.omega[i][l]) = (amplitude[i], omega[i]);
                (self.phase[i][l], self.offset[i][l]) = (phase[i], offset[i]);
            }
        }
    }

    /// [`Reference::eval`] of the sine lanes at their times `t`: `[joint]` of (q, q̇, q̈) lanes.
    #[inline(always)]
    pub(crate) fn eval(&self, t: &Lanes) -> [[Lanes; 3]; 2] {
        let mut out = [[[0.0; LANES]; 3]; 2];
        for i in 0..2 {
            let mut x = [0.0; LANES];
            for l in 0..LANES {
                x[l] = self.omega[i][l] * t[l] + self.phase[i][l];
            }
            let (s, c) = math::sin_cos_lanes(&x);
            for l in 0..LANES {
                let r = sine_at(self.amplitude[i][l], self.omega[i][l], self.offset[i][l], s[l], c[l]);
                (out[i][0][l], out[i][1][l], out[i][2][l]) = (r.q, r.dq, r.ddq);
            }
        }
        out
    }
}

/// The running bounds of [`Reference::extent`], widened instant by instant in time order (so the
/// lane scan folds exactly as the scalar one, signed zeros included).
struct Extent {
    duration: f64,
    n: usize,
    low: [[f64; 2]; 2],
    high: [[f64; 2]; 2],
}

impl Extent {
    #[inline(always)]
    fn time(&self, s: usize) -> f64 {
        self.duration * s as f64 / self.n as f64
    }

    #[inline(always)]
    fn widen(&mut self, r: &[JointRef; 2]) {
        for i in 0..2 {
            self.low[i][0] = self.low[i][0].min(r[i].q);
            self.high[i][0] = self.high[i][0].max(r[i].q);
            self.low[i][1] = self.low[i][1].min(r[i].dq);
            self.high[i][1] = self.high[i][1].max(r[i].dq);
        }
    }
}

/// [`Reference::extent`] of a sine reference, [`LANES`] instants per [`SineLanes::eval`].
struct SineExtent<'a> {
    lanes: &'a SineLanes,
    scan: &'a mut Extent,
}

impl pulp::WithSimd for SineExtent<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let scan = self.scan;
        for first in (0..=scan.n).step_by(LANES) {
            let mut t = [0.0; LANES];
            for (l, t) in t.iter_mut().enumerate() {
                *t = scan.time((first + l).min(scan.n));
            }
            let r = self.lanes.eval(&t);
            for l in 0..LANES.min(scan.n + 1 - first) {
                scan.widen(&[0, 1].map(|i| JointRef { q: r[i][0][l], dq: r[i][1][l], ddq: r[i][2][l] }));
            }
        }
    }
}

impl Reference {
    /// `length` are the link lengths, used by the task-space circle.
    pub fn new(cfg: &ReferenceConfig, length: [f64; 2]) -> Self {
        let mut me = Self { cfg: cfg.clone(), length, dense: [ReferenceBound::default(); 2] };
        me.dense = match cfg {
            ReferenceConfig::Sine { amplitude, omega, .. } => {
                [0, 1].map(|i| ReferenceBound::sine(amplitude[i], omega[i]))
            }
            ReferenceConfig::PointToPoint { start, end, t_start, move_time } => {
                [0, 1].map(|i| ReferenceBound::quintic(end[i] - start[i], *t_start, *move_time))
            }
            ReferenceConfig::Circle { omega, .. } => {
                // One period, 4096 samples: q_d is periodic and smooth.
                let n = 4096;
                let step = std::f64::consts::TAU / omega.abs().max(1e-9) / n as f64;
                [0, 1].map(|i| ReferenceBound::estimated((0..n + 4).map(|k| me.eval(k as f64 * step)[i].q), step))
            }
        };
        me
    }

    /// The Hermite remainder the reference adds to the dense-time margin of each joint over
    /// [t_a, t_a + T] (rad).
    #[inline(always)]
    pub(crate) fn dense_slack(&self, t_a: f64, period: f64) -> [f64; 2] {
        [self.dense[0].slack(t_a, period), self.dense[1].slack(t_a, period)]
    }

    /// The least and greatest q_d and q̇_d of each joint over the instants t_s = T s / n,
    /// s = 0..=n (T = `duration`): `(low, high)`, each `[joint][q_d, q̇_d]`. The span the RBF
    /// layout is derived from.
    pub fn extent(&self, duration: f64, n: usize) -> ([[f64; 2]; 2], [[f64; 2]; 2]) {
        // Every resolved config scans its reference, and the rollouts of a batch, a tuner's
        // candidates and a falsifier's scenarios mostly share one: the last scan of each thread
        // is kept, keyed by the bits of everything it depends on.
        type Key = ([u64; 9], [u64; 2], u64, usize);
        type Span = ([[f64; 2]; 2], [[f64; 2]; 2]);
        thread_local! {
            static LAST: Cell<Option<(Key, Span)>> = const { Cell::new(None) };
        }
        let key = (self.cfg.bits(), self.length.map(f64::to_bits), duration.to_bits(), n);
        if let Some((k, span)) = LAST.get()
            && k == key
        {
            return span;
        }
        let span = self.scan(duration, n);
        LAST.set(Some((key, span)));
        span
    }

    /// [`Reference::extent`], computed.
    fn scan(&self, duration: f64, n: usize) -> ([[f64; 2]; 2], [[f64; 2]; 2]) {
        let mut scan = Extent { duration, n, low: [[f64::INFINITY; 2]; 2], high: [[f64::NEG_INFINITY; 2]; 2] };
        if matches!(self.cfg, ReferenceConfig::Sine { .. }) {
            // Eight instants at a time on SIMD lanes (the same bits as `eval`): every resolved
            // config scans its reference, and a tuner resolves one per candidate and scenario,
            // where the scalar scan took 15 % of the tuning time.
            let mut lanes = SineLanes::default();
            for l in 0..LANES {
                lanes.set(l, self);
            }
            pulp::Arch::new().dispatch(SineExtent { lanes: &lanes, scan: &mut scan });
        } else {
            for s in 0..=n {
                scan.widen(&self.eval(scan.time(s)));
            }
        }
        (scan.low, scan.high)
    }

    /// q_d, q̇_d, q̈_d of both joints at time t.
    #[inline]
    pub fn eval(&self, t: f64) -> [JointRef; 2] {
        match &self.cfg {
            ReferenceConfig::Sine { amplitude, omega, phase, offset } => {
                let x = [0, 1].map(|i| omega[i] * t + phase[i]);
                let (s0, c0) = math::sin_cos(x[0]);
                // The joints usually share ω and φ: one sin_cos of the common phase then.
                let (s1, c1) = if x[1].to_bits() == x[0].to_bits() { (s0, c0) } else { math::sin_cos(x[1]) };
                [sine_at(amplitude[0], omega[0], offset[0], s0, c0), sine_at(amplitude[1], omega[1], offset[1], s1, c1)]
            }
            ReferenceConfig::Circle { centre, radius, omega, phase, elbow } => {
                let (s, c) = math::sin_cos(omega * t + phase);
                let p = Vector2::new(centre[0] + radius * c, centre[1] + radius * s);
                let v = Vector2::new(-radius * omega * s, radius * omega * c);
                let a = Vector2::new(-radius * omega * omega * c, -radius * omega * omega * s);
                // The IK is valid for every point inside the annulus; config validation checks
                // the whole circle lies in it, so this cannot fail here.
                let mut q = inverse_kinematics(self.length, p, *elbow).unwrap_or_else(Vector2::zeros);
                // atan2 jumps by 2π where the circle crosses the negative y axis; the circle
                // never contains the shoulder (validated), so keeping the tip's direction
                // within π of the centre's makes q1 continuous.
                let (phi, phi_c) = (p[0].atan2(p[1]), centre[0].atan2(centre[1]));
                q[0] += std::f64::consts::TAU * ((phi_c - phi) / std::f64::consts::TAU).round();
                let jinv = jacobian(self.length, q).try_inverse().unwrap_or_else(Matrix2::zeros);
                let dq = jinv * v;
                let ddq = jinv * (a - jacobian_rate(self.length, q, dq) * dq);
                [0, 1].map(|i| JointRef { q: q[i], dq: dq[i], ddq: ddq[i] })
            }
            ReferenceConfig::PointToPoint { start, end, t_start, move_time } => {
                let (s, ds, dds) = quintic(t, *t_start, *move_time);
                [0, 1].map(|i| {
                    let d = end[i] - start[i];
                    JointRef { q: start[i] + d * s, dq: d * ds, ddq: d * dds }
                })
            }
        }
    }

    pub(crate) fn validate(cfg: &ReferenceConfig, length: [f64; 2], path: &str) -> Result<(), Error> {
        match cfg {
            ReferenceConfig::Sine { amplitude, omega, phase, offset } => {
                check::all_finite(format_args!("{path}.amplitude"), amplitude)?;
                check::all_finite(format_args!("{path}.omega"), omega)?;
                check::all_finite(format_args!("{path}.phase"), phase)?;
                check::all_finite(format_args!("{path}.offset"), offset)?;
            }
            ReferenceConfig::Circle { centre, radius, omega, phase, .. } => {
                check::all_finite(format_args!("{path}.centre"), centre)?;
                check::positive(format_args!("{path}.radius"), *radius)?;
                check::finite(format_args!("{path}.omega"), *omega)?;
                check::finite(format_args!("{path}.phase"), *phase)?;
                let d = (centre[0] * centre[0] + centre[1] * centre[1]).sqrt();
                let (lo, hi) = ((length[0] - length[1]).abs(), length[0] + length[1]);
                // Keep a margin from the workspace boundary, where J is singular.
                let (lo, hi) = (lo + 1e-3 * hi, hi * (1.0 - 1e-3));
                if d - radius <= lo || d + radius >= hi {
                    return Err(Error::invalid(
                        format!("{path}.radius"),
                        radius,
                        format!(
                            "the circle must stay inside the reachable annulus {lo:.4} < |Y| < {hi:.4} m \
                             (its distance from the shoulder spans {:.4}..{:.4} m)",
                            d - radius,
                            d + radius
                        ),
                    ));
                }
            }
            ReferenceConfig::PointToPoint { start, end, t_start, move_time } => {
                check::all_finite(format_args!("{path}.start"), start)?;
                check::all_finite(format_args!("{path}.end"), end)?;
                check::non_negative(format_args!("{path}.t_start"), *t_start)?;
                check::positive(format_args!("{path}.move_time"), *move_time)?;
            }
        }
        Ok(())
    }
}

/// Tip position of the forward kinematics (53).
pub fn forward_kinematics(length: [f64; 2], q: Vector2<f64>) -> Vector2<f64> {
    let [l1, l2] = length;
    Vector2::new(l1 * q[0].sin() + l2 * (q[0] + q[1]).sin(), l1 * q[0].cos() + l2 * (q[0] + q[1]).cos())
}

/// Closed-form inverse kinematics of (53); `None` outside the reachable annulus.
pub fn inverse_kinematics(length: [f64; 2], p: Vector2<f64>, elbow: Elbow) -> Option<Vector2<f64>> {
    let [l1, l2] = length;
    let c2 = (p.norm_squared() - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
    if !(-1.0..=1.0).contains(&c2) {
        return None;
    }
    let mut q2 = c2.acos();
    if elbow == Elbow::Negative {
        q2 = -q2;
    }
    // Angles from the vertical: the roles of x and y are swapped with respect to the usual
    // planar-arm formula.
    let q1 = p[0].atan2(p[1]) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos());
    Some(Vector2::new(q1, q2))
}

/// Jacobian J(q) = ∂Y/∂q of the forward kinematics.
pub fn jacobian(length: [f64; 2], q: Vector2<f64>) -> Matrix2<f64> {
    let [l1, l2] = length;
    let (s1, c1) = math::sin_cos(q[0]);
    let (s12, c12) = math::sin_cos(q[0] + q[1]);
    Matrix2::new(l1 * c1 + l2 * c12, l2 * c12, -l1 * s1 - l2 * s12, -l2 * s12)
}

/// J̇(q, q̇), the time derivative of the Jacobian along a motion.
pub fn jacobian_rate(length: [f64; 2], q: Vector2<f64>, dq: Vector2<f64>) -> Matrix2<f64> {
    let [l1, l2] = length;
    let (s1, c1) = math::sin_cos(q[0]);
    let (s12, c12) = math::sin_cos(q[0] + q[1]);
    let w12 = dq[0] + dq[1];
    Matrix2::new(-l1 * s1 * dq[0] - l2 * s12 * w12, -l2 * s12 * w12, -l1 * c1 * dq[0] - l2 * c12 * w12, -l2 * c12 * w12)
}

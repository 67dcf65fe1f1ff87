//! Task-space references: a path of a point on the last link (the tool point) in the base
//! frame, a circle or a straight line, turned into joint references by inverse kinematics.
//!
//! The path fixes `axes` (m of x, y, z) of the tool point; `joints` (m of them) follow it and
//! every other joint holds its `posture` angle, so the IK is square: q_T solves
//! p_axes(q) = x_d(t), and q̇_T = J⁻¹ ẋ_d, q̈_T = J⁻¹ (ẍ_d − J̇ q̇_T), J the m × m block of the
//! position Jacobian (J̇ q̇ by a central difference of J along q̇).
//!
//! Which solution: the branch the posture starts on. Knots every [`KNOT_STEP`] are solved by
//! Newton's method from the previous knot (from the posture at t = 0); q_d(t) is Newton's
//! solution from the knot before t, so it is a function of t alone (the same for every caller
//! and every sampling).
//!
//! Refused when the run is built, naming `reference` and the time: a path point out of reach
//! (Newton does not converge), one within [`MIN_SINGULAR_RATIO`] of a singularity (the smallest
//! singular value of J over the largest), a joint angle beyond the joint's limits. A path that
//! passes these checks at the knots is followed; between knots it is only checked by the run
//! itself (a joint limit ends the run, see `ArmMetrics::joint_limit`).
//!
//! The leaf of `arm`: it names only the chain and the crate's shared pieces.

use nalgebra::{DMatrix, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::chain::{Chain, JointVector};
use crate::check;
use crate::error::Error;
use crate::math;
use crate::reference::JointRef;

/// Seconds between two IK knots.
pub const KNOT_STEP: f64 = 0.01;
/// σ_min / σ_max of J below this is refused as (too near) a singularity.
pub const MIN_SINGULAR_RATIO: f64 = 1e-3;
/// The most knots (a path of sim.duration / KNOT_STEP); longer runs use a joint-space reference.
pub const MAX_KNOTS: usize = 1_000_000;

/// The tool point's path in the base frame (m, s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TaskPath {
    /// x_d(t) = centre + radius (cos(ω t + φ) u + sin(ω t + φ) v), u ⊥ v unit vectors.
    Circle {
        centre: [f64; 3],
        radius: f64,
        omega: f64,
        #[serde(default)]
        phase: f64,
        #[serde(default = "ex")]
        u: [f64; 3],
        #[serde(default = "ey")]
        v: [f64; 3],
    },
    /// A quintic rest-to-rest move from `start` to `end` over `move_time` from `t_start`.
    Line {
        start: [f64; 3],
        end: [f64; 3],
        #[serde(default)]
        t_start: f64,
        move_time: f64,
    },
}

fn ex() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}

fn ey() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}

/// `[reference] kind = "task"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskReference {
    pub path: TaskPath,
    /// The tool point in the last link's frame (m).
    #[serde(default)]
    pub tool: [f64; 3],
    /// The joints (from 1) that follow the path, as many as `axes`.
    pub joints: Vec<usize>,
    /// The coordinates of the tool point (1 = x, 2 = y, 3 = z of the base frame) the path fixes.
    pub axes: Vec<usize>,
    /// Every joint's angle (rad): the start of the IK for the path's joints, the held angle of
    /// the others.
    pub posture: Vec<f64>,
}

impl TaskPath {
    /// x_d, ẋ_d, ẍ_d at t.
    fn at(&self, t: f64) -> [Vector3<f64>; 3] {
        match self {
            TaskPath::Circle { centre, radius, omega, phase, u, v } => {
                let (s, c) = math::sin_cos(omega * t + phase);
                let (u, v, centre) = (Vector3::from(*u), Vector3::from(*v), Vector3::from(*centre));
                let (w, r) = (*omega, *radius);
                [centre + r * (c * u + s * v), r * w * (-s * u + c * v), -r * w * w * (c * u + s * v)]
            }
            TaskPath::Line { start, end, t_start, move_time } => {
                let (s, ds, dds) = crate::reference::quintic(t, *t_start, *move_time);
                let (a, d) = (Vector3::from(*start), Vector3::from(*end) - Vector3::from(*start));
                [a + s * d, ds * d, dds * d]
            }
        }
    }

    fn validate(&self) -> Result<(), Error> {
        match self {
            TaskPath::Circle { centre, radius, omega, phase, u, v } => {
                check::all_finite("reference.path.centre", centre)?;
                check::positive("reference.path.radius", *radius)?;
                check::finite("reference.path.omega", *omega)?;
                check::finite("reference.path.phase", *phase)?;
                let (u, v) = (Vector3::from(*u), Vector3::from(*v));
                for (name, w) in [("u", &u), ("v", &v)] {
                    if !((w.norm() - 1.0).abs() < 1e-9) {
                        return Err(Error::invalid(
                            format!("reference.path.{name}"),
                            format!("{w:?}"),
                            "a unit vector",
                        ));
                    }
                }
                if !(u.dot(&v).abs() < 1e-9) {
                    return Err(Error::invalid(
                        "reference.path.v",
                        format!("{v:?}"),
                        "a unit vector orthogonal to `u`",
                    ));
                }
            }
            TaskPath::Line { start, end, t_start, move_time } => {
                check::all_finite("reference.path.start", start)?;
                check::all_finite("reference.path.end", end)?;
                check::non_negative("reference.path.t_start", *t_start)?;
                check::positive("reference.path.move_time", *move_time)?;
            }
        }
        Ok(())
    }
}

/// The task reference, built: its chain (the controller's nominal model: the geometry is the
/// true chain's, perturbations change no length), the solved knots.
pub(crate) struct TaskRef {
    cfg: TaskReference,
    chain: Chain,
    joints: Vec<usize>,
    axes: Vec<usize>,
    posture: JointVector,
    knots: Vec<JointVector>,
}

impl TaskRef {
    pub(crate) fn new(cfg: &TaskReference, chain: &Chain, duration: f64) -> Result<Self, Error> {
        let n = chain.n_joints();
        cfg.path.validate()?;
        check::all_finite("reference.tool", &cfg.tool)?;
        if cfg.posture.len() != n {
            return Err(Error::invalid(
                "reference.posture",
                format!("{} values", cfg.posture.len()),
                format!("{n} (one per joint of the chain)"),
            ));
        }
        check::all_finite("reference.posture", &cfg.posture)?;
        let m = cfg.axes.len();
        if !(1..=3).contains(&m) || cfg.axes.iter().any(|a| !(1..=3).contains(a)) || has_repeats(&cfg.axes) {
            return Err(Error::invalid(
                "reference.axes",
                format!("{:?}", cfg.axes),
                "1 to 3 distinct coordinates in 1..=3 (x, y, z)",
            ));
        }
        if cfg.joints.len() != m || cfg.joints.iter().any(|j| !(1..=n).contains(j)) || has_repeats(&cfg.joints) {
            return Err(Error::invalid(
                "reference.joints",
                format!("{:?}", cfg.joints),
                format!("{m} distinct joints in 1..={n} (as many as `axes`)"),
            ));
        }
        let knots_needed = (duration / KNOT_STEP).ceil() as usize + 1;
        if knots_needed > MAX_KNOTS {
            return Err(Error::invalid(
                "sim.duration",
                duration,
                format!(
                    "at most {} s with a task reference ({MAX_KNOTS} IK knots of {KNOT_STEP} s)",
                    MAX_KNOTS as f64 * KNOT_STEP
                ),
            ));
        }
        let mut posture = JointVector::zeros();
        posture.rows_mut(0, n).copy_from_slice(&cfg.posture);
        let mut task = TaskRef {
            cfg: cfg.clone(),
            chain: chain.clone(),
            joints: cfg.joints.iter().map(|j| j - 1).collect(),
            axes: cfg.axes.iter().map(|a| a - 1).collect(),
            posture,
            knots: Vec::with_capacity(knots_needed),
        };
        let mut q = posture;
        for k in 0..knots_needed {
            let t = (k as f64 * KNOT_STEP).min(duration);
            q = task.solve(t, &q)?;
            task.check_knot(t, &q)?;
            task.knots.push(q);
        }
        Ok(task)
    }

    /// The m × m Jacobian block and the fixed coordinates of the tool point at q, padded to
    /// 3 × 3 with the identity (so that one fixed-size solve serves m = 1, 2, 3 with no
    /// allocation; the padding's rows and columns meet zeros in every right-hand side).
    fn block(&self, q: &JointVector) -> (Matrix3<f64>, Vector3<f64>) {
        let (p, columns) = self.chain.point_jacobian(q, &Vector3::from(self.cfg.tool));
        let m = self.axes.len();
        let j = Matrix3::from_fn(|r, c| {
            if r < m && c < m {
                columns[self.joints[c]][self.axes[r]]
            } else if r == c {
                1.0
            } else {
                0.0
            }
        });
        (j, Vector3::from_fn(|r, _| if r < m { p[self.axes[r]] } else { 0.0 }))
    }

    /// x_d, ẋ_d, ẍ_d on the fixed coordinates (zero beyond m).
    fn target(&self, t: f64) -> [Vector3<f64>; 3] {
        let m = self.axes.len();
        self.cfg.path.at(t).map(|v| Vector3::from_fn(|r, _| if r < m { v[self.axes[r]] } else { 0.0 }))
    }

    /// Newton's method for p_axes(q) = x_d(t) from `start` over the path's joints.
    fn solve(&self, t: f64, start: &JointVector) -> Result<JointVector, Error> {
        let [x, _, _] = self.target(t);
        let scale = 1.0 + x.amax();
        let mut q = *start;
        for _ in 0..50 {
            let (j, p) = self.block(&q);
            let r = x - p;
            if r.amax() <= 1e-13 * scale {
                return Ok(q);
            }
            let Some(step) = j.lu().solve(&r) else { break };
            for (c, &i) in self.joints.iter().enumerate() {
                q[i] += step[c];
            }
            if !q.iter().all(|v| v.is_finite()) {
                break;
            }
        }
        let point = self.cfg.path.at(t)[0];
        Err(Error::invalid(
            "reference.path",
            format!("the point [{:.4}, {:.4}, {:.4}] m at t = {t} s", point.x, point.y, point.z),
            "a path the tool point can reach with the joints `reference.joints` (the inverse kinematics did not converge)",
        ))
    }

    fn check_knot(&self, t: f64, q: &JointVector) -> Result<(), Error> {
        let (j, _) = self.block(q);
        let m = self.axes.len();
        let sv = DMatrix::from_fn(m, m, |r, c| j[(r, c)]).singular_values();
        let ratio = sv.min() / sv.max();
        if !(ratio >= MIN_SINGULAR_RATIO) {
            return Err(Error::invalid(
                "reference.path",
                format!("a path through a singularity at t = {t} s (σ_min/σ_max of the Jacobian = {ratio:.2e})"),
                format!("a path that keeps σ_min/σ_max ≥ {MIN_SINGULAR_RATIO:e} (move it away from the singular pose)"),
            ));
        }
        for (i, joint) in self.chain.joints().iter().enumerate() {
            if let Some([lo, hi]) = joint.limits
                && !(lo <= q[i] && q[i] <= hi)
            {
                return Err(Error::invalid(
                    "reference.path",
                    format!("a path that needs q_{} = {:.4} rad at t = {t} s", i + 1, q[i]),
                    format!("joint angles inside the joint's limits [{lo:.4}, {hi:.4}] rad"),
                ));
            }
        }
        Ok(())
    }

    /// Joint `i`'s angle at the knots, every [`KNOT_STEP`] s.
    pub(crate) fn knot_angles(&self, i: usize) -> impl Iterator<Item = f64> + '_ {
        self.knots.iter().map(move |q| q[i])
    }

    /// q_d, q̇_d, q̈_d of every joint at t.
    pub(crate) fn eval(&self, t: f64, out: &mut [JointRef]) {
        let k = ((t.max(0.0) / KNOT_STEP).floor() as usize).min(self.knots.len() - 1);
        // Built from the same knots, Newton converges from any of them; failing here would
        // mean the path left the reach between two checked knots: keep the knot's angles.
        let q = self.solve(t, &self.knots[k]).unwrap_or(self.knots[k]);
        let [_, dx, ddx] = self.target(t);
        let (j, _) = self.block(&q);
        let lu = j.lu();
        let dq_t = lu.solve(&dx).unwrap_or_else(Vector3::zeros);
        let mut dq = JointVector::zeros();
        for (c, &i) in self.joints.iter().enumerate() {
            dq[i] = dq_t[c];
        }
        // J̇ q̇ by a central difference of J along q̇.
        let h = 1e-6 / (1.0 + dq.norm());
        let (jp, _) = self.block(&(q + h * dq));
        let (jm, _) = self.block(&(q - h * dq));
        let jdot_dq = (jp - jm) * dq_t / (2.0 * h);
        let ddq_t = lu.solve(&(ddx - jdot_dq)).unwrap_or_else(Vector3::zeros);
        for i in 0..self.chain.n_joints() {
            out[i] = JointRef { q: self.posture[i], dq: 0.0, ddq: 0.0 };
        }
        for (c, &i) in self.joints.iter().enumerate() {
            out[i] = JointRef { q: q[i], dq: dq_t[c], ddq: ddq_t[c] };
        }
    }
}

fn has_repeats(v: &[usize]) -> bool {
    v.iter().enumerate().any(|(i, a)| v[..i].contains(a))
}

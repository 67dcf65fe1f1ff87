//! Forward kinematics of a point on the last link and its position Jacobian, for task-space
//! references: p(q) in the base frame and J(q) = ∂p/∂q, whose column j is a_j × (p − o_j) for
//! joint j's axis a_j through the point o_j (both in the base frame).

use nalgebra::{Matrix3xX, Vector3};

use super::model::{Chain, JointVector, MAX_JOINTS};
use super::spatial::Pose;

/// The base-frame position of a point and its position Jacobian (3 × n, columns 0..n).
pub type PointJacobian = (Vector3<f64>, [Vector3<f64>; MAX_JOINTS]);

impl Chain {
    /// Each link's body frame in the base frame at q.
    pub fn link_poses(&self, q: &JointVector) -> [Pose; MAX_JOINTS] {
        let mut world = Pose::IDENTITY;
        let mut out = [Pose::IDENTITY; MAX_JOINTS];
        for (i, j) in self.joints.iter().enumerate() {
            world = world.then(&Pose { rot: j.tree.rot * Pose::axis_angle(&j.axis, q[i]), pos: j.tree.pos });
            out[i] = world;
        }
        out
    }

    /// `point` (given in the last link's own frame: standard DH frame n at the link's far end,
    /// modified DH frame n on joint n's axis, a URDF link's frame; where the payload is given
    /// too) in the base frame, and ∂p/∂q_j for every joint.
    pub fn point_jacobian(&self, q: &JointVector, point: &Vector3<f64>) -> PointJacobian {
        let poses = self.link_poses(q);
        let n = self.n_joints();
        let p = poses[n - 1].point(&self.tip.point(point));
        let mut columns = [Vector3::zeros(); MAX_JOINTS];
        for (j, joint) in self.joints.iter().enumerate() {
            // The body frame turns about the axis through its own origin; the axis is the same
            // vector in the joint frame and the body frame.
            let frame = &poses[j];
            let axis = frame.rot * joint.axis;
            columns[j] = axis.cross(&(p - frame.pos));
        }
        (p, columns)
    }

    /// The 3 × n position Jacobian of `point` as a matrix (for callers that want one).
    pub fn point_jacobian_matrix(&self, q: &JointVector, point: &Vector3<f64>) -> Matrix3xX<f64> {
        let (_, c) = self.point_jacobian(q, point);
        Matrix3xX::from_columns(&c[..self.n_joints()])
    }
}

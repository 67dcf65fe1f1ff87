//! Denavit–Hartenberg link transforms, as the chain's internal form needs them: for each joint
//! the fixed pose of its frame in the previous link's body frame (`tree`), and for each link
//! the pose of its DH frame in its body frame (where its mass, centre of mass and inertia are
//! given). The joint axis is z of the joint frame in both conventions.
//!
//! - **Standard (distal) DH**, the default: frame i sits at the far end of link i and
//!   ⁱ⁻¹Tᵢ = Rz(θᵢ) Tz(dᵢ) Tx(aᵢ) Rx(αᵢ) with θᵢ = qᵢ + offsetᵢ. Joint i turns about z of
//!   frame i − 1, so link i's body frame is frame i − 1 turned by θᵢ, and frame i is that body
//!   frame moved by Dᵢ = Tz(dᵢ) Tx(aᵢ) Rx(αᵢ).
//! - **Modified (proximal, Craig) DH**: row i holds (aᵢ₋₁, αᵢ₋₁, dᵢ, θᵢ) and
//!   ⁱ⁻¹Tᵢ = Rx(αᵢ₋₁) Tx(aᵢ₋₁) Rz(θᵢ) Tz(dᵢ); frame i sits on joint i's axis, and since Tz(dᵢ)
//!   commutes with Rz(θᵢ), frame i is the body frame.
//!
//! A leaf over `spatial`.

use super::spatial::Pose;

/// One DH row's numbers (m, rad); their meaning depends on the convention (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    pub a: f64,
    pub alpha: f64,
    pub d: f64,
    pub offset: f64,
}

/// Dᵢ = Tz(d) Tx(a) Rx(α): standard DH frame i in link i's body frame.
pub fn standard_link_frame(row: &DhRow) -> Pose {
    let mut p = Pose::rot_x(row.alpha);
    p.pos.x = row.a;
    p.pos.z = row.d;
    p
}

/// Standard DH: the joint frames in the previous body frames (D_{i−1} Rz(offset_i), D_0 = I)
/// and the DH frames in the body frames (D_i).
pub fn standard(rows: &[DhRow]) -> (Vec<Pose>, Vec<Pose>) {
    let frames: Vec<Pose> = rows.iter().map(standard_link_frame).collect();
    let tree = rows
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let before = if i == 0 { Pose::IDENTITY } else { frames[i - 1] };
            before.then(&Pose::rot_z(r.offset))
        })
        .collect();
    (tree, frames)
}

/// Modified DH: the joint frames Rx(α) Tx(a) Tz(d) Rz(offset) in the previous body frames; each
/// DH frame is its body frame.
pub fn modified(rows: &[DhRow]) -> (Vec<Pose>, Vec<Pose>) {
    let tree = rows
        .iter()
        .map(|r| {
            let mut p = Pose::rot_x(r.alpha);
            p.pos.x = r.a;
            // Tz(d) after Rx(α): d along the rotated z axis.
            p.pos += p.rot.column(2) * r.d;
            p.then(&Pose::rot_z(r.offset))
        })
        .collect();
    (tree, vec![Pose::IDENTITY; rows.len()])
}

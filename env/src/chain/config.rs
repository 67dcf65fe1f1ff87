//! The description of a serial chain as a user writes it (TOML, or built in Rust), its
//! validation, and how it becomes a [`Chain`]: one `[[links]]` table per revolute joint, base
//! to tip, each with the joint's geometry (a DH row, or a URDF-style origin and axis), the
//! link's mass, centre of mass and inertia, and the joint's friction, gearing, rotor and limits.
//!
//! ```toml
//! convention = "standard"          # "standard" (default) or "modified" DH, or "origin"
//! gravity = [0.0, 0.0, -9.81]      # m/s², in the base frame
//! [[links]]
//! dh = { a = 0.0, alpha = 1.5707963267948966, d = 0.0, offset = 0.0 }
//! mass = 0.0
//! com = [0.0, 0.0, 0.0]            # m, in the link's frame
//! inertia = [[0.175, 0.0, 0.0], [0.0, 0.35, 0.0], [0.0, 0.0, 0.175]]   # kg·m², about the COM
//! ```
//!
//! Fields are named in errors as `links[i].field` with i from 1 (joint i's link), the way the
//! 2-link plant names `mass[1]`.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use super::dh::{self, DhRow};
use super::model::{Chain, Joint, MAX_JOINTS};
use super::spatial::{Inertia, Pose};
use crate::check;
use crate::error::Error;

/// How each link's joint geometry is given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Convention {
    /// Standard (distal) DH: `links[i].dh`, mass properties in frame i at the link's far end.
    #[default]
    Standard,
    /// Modified (proximal, Craig) DH: `links[i].dh` holds (a_{i−1}, α_{i−1}, d_i, offset_i);
    /// mass properties in frame i on joint i's axis.
    Modified,
    /// A joint origin in the previous link's frame and an axis, as URDF writes them:
    /// `links[i].origin`; mass properties in the link's (child) frame.
    Origin,
}

/// A DH row (m, rad). `offset` is the joint angle's zero: θ = q + offset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dh {
    pub a: f64,
    pub alpha: f64,
    pub d: f64,
    pub offset: f64,
}

/// A joint frame in the previous link's frame (URDF's `<origin>` and `<axis>`): position `xyz`
/// (m) and orientation as roll-pitch-yaw `rpy` (rad; R = Rz(yaw) Ry(pitch) Rx(roll)) or as a
/// rotation matrix `rotation` (rows; its columns are the joint frame's axes), not both.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    #[serde(default)]
    pub xyz: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rpy: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[[f64; 3]; 3]>,
    /// The joint axis in the joint frame (any non-zero vector; normalised).
    pub axis: [f64; 3],
}

/// One link and the revolute joint that moves it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// The joint's name (errors and URDF round trips); `joint i` when empty.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub name: String,
    /// The DH row (conventions `standard` and `modified`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dh: Option<Dh>,
    /// The joint origin and axis (convention `origin`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<Origin>,
    /// Link mass (kg), ≥ 0.
    pub mass: f64,
    /// Centre of mass in the link frame (m).
    pub com: [f64; 3],
    /// Inertia tensor about the centre of mass in the link frame (kg·m², rows), symmetric
    /// positive semi-definite, its principal moments obeying the triangle inequality.
    pub inertia: [[f64; 3]; 3],
    /// Viscous friction F_v (N·m·s/rad), link side.
    #[serde(default)]
    pub viscous_friction: f64,
    /// Coulomb friction F_c (N·m), link side, smoothed by tanh(q̇ / ε).
    #[serde(default)]
    pub coulomb_friction: f64,
    /// Gear ratio N (> 0; motor turns per joint turn, its sign not modelled).
    #[serde(default = "one")]
    pub gear_ratio: f64,
    /// Rotor inertia J_m of the joint's motor (kg·m², motor side).
    #[serde(default)]
    pub rotor_inertia: f64,
    /// Joint position limits [lower, upper] (rad); none when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<[f64; 2]>,
}

fn one() -> f64 {
    1.0
}

/// A point mass carried by the last link, unknown to the nominal model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Payload {
    /// Mass (kg), ≥ 0.
    pub mass: f64,
    /// Where it sits, in the last link's frame (m): for standard DH frame n at the link's far
    /// end, for modified DH frame n on joint n's axis, for `origin` the link's own frame.
    pub point: [f64; 3],
}

/// Multiplicative factors on the true chain, one per link (empty: all 1); the nominal model
/// ignores them. `mass` scales mᵢ (the centre of mass stays), `inertia` the tensor about the
/// centre of mass, `friction` both friction terms of joint i.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChainPerturbation {
    pub mass: Vec<f64>,
    pub inertia: Vec<f64>,
    pub friction: Vec<f64>,
}

/// A serial chain of 1..=7 revolute joints, base to tip (module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainConfig {
    /// A label (the preset's or URDF robot's name).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub name: String,
    #[serde(default)]
    pub convention: Convention,
    /// Gravitational acceleration in the base frame (m/s²).
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    /// Smoothing velocity ε of the Coulomb terms (rad/s).
    #[serde(default = "default_smoothing")]
    pub coulomb_smoothing: f64,
    /// Add the reflected rotor inertia N² J_m to M's diagonal.
    #[serde(default)]
    pub reflect_rotor_inertia: bool,
    /// Refuse inertia tensors whose principal moments break the triangle inequality
    /// (I_a + I_b ≥ I_c: no rigid body breaks it). Only for published tables that do.
    #[serde(default = "yes")]
    pub require_triangle_inequality: bool,
    pub links: Vec<LinkConfig>,
    #[serde(default)]
    pub payload: Payload,
    #[serde(default)]
    pub perturbation: ChainPerturbation,
}

fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}

fn default_smoothing() -> f64 {
    0.01
}

fn yes() -> bool {
    true
}

impl LinkConfig {
    /// A link with this joint geometry and mass properties, no friction, gear ratio 1, no rotor
    /// inertia and no limits.
    pub fn new(mass: f64, com: [f64; 3], inertia: [[f64; 3]; 3]) -> Self {
        LinkConfig {
            name: String::new(),
            dh: None,
            origin: None,
            mass,
            com,
            inertia,
            viscous_friction: 0.0,
            coulomb_friction: 0.0,
            gear_ratio: 1.0,
            rotor_inertia: 0.0,
            limits: None,
        }
    }
}

/// A diagonal inertia tensor [[ixx, 0, 0], [0, iyy, 0], [0, 0, izz]].
pub fn diagonal(ixx: f64, iyy: f64, izz: f64) -> [[f64; 3]; 3] {
    [[ixx, 0.0, 0.0], [0.0, iyy, 0.0], [0.0, 0.0, izz]]
}

/// How a matrix reads in an error message.
fn show(m: &[[f64; 3]; 3]) -> String {
    format!("{m:?}")
}

/// Relative tolerance of the symmetry, definiteness and triangle checks: tensors typed with a
/// dozen digits, or rotated into a link frame, pass; a violation of physics does not.
const INERTIA_TOL: f64 = 1e-9;

/// The inertia checks of `links[i].inertia`.
fn check_inertia(field: &str, m: &[[f64; 3]; 3], triangle: bool) -> Result<(), Error> {
    if let Some(x) = m.iter().flatten().find(|x| !x.is_finite()) {
        return Err(Error::invalid(field, x, "finite entries"));
    }
    let scale = m.iter().flatten().fold(0.0f64, |s, x| s.max(x.abs()));
    let tol = INERTIA_TOL * scale;
    for (r, c) in [(0, 1), (0, 2), (1, 2)] {
        if (m[r][c] - m[c][r]).abs() > tol {
            return Err(Error::invalid(
                field,
                show(m),
                format!("a symmetric matrix (entry [{}][{}] ≠ entry [{}][{}])", r + 1, c + 1, c + 1, r + 1),
            ));
        }
    }
    let mut moments = SymmetricEigen::new(Matrix3::from_fn(|r, c| m[r][c])).eigenvalues;
    moments.as_mut_slice().sort_by(f64::total_cmp);
    if moments[0] < -tol {
        return Err(Error::invalid(
            field,
            show(m),
            format!("positive semi-definite (its principal moments are {:?})", moments.as_slice()),
        ));
    }
    if triangle && moments[0] + moments[1] < moments[2] - tol {
        return Err(Error::invalid(
            field,
            show(m),
            format!(
                "principal moments with I_a + I_b ≥ I_c (they are {:?}: no rigid body has these; \
                 set require_triangle_inequality = false only to keep a published table as printed)",
                moments.as_slice()
            ),
        ));
    }
    Ok(())
}

fn check_vec3(field: impl std::fmt::Display, v: &[f64; 3]) -> Result<(), Error> {
    check::all_finite(field, v)
}

/// The rotation of an `origin`: its `rotation` matrix, or its roll-pitch-yaw (zero when neither).
fn origin_pose(o: &Origin) -> Pose {
    let mut p = Pose::rpy(o.xyz, o.rpy.unwrap_or([0.0; 3]));
    if let Some(r) = o.rotation {
        p.rot = Matrix3::from_fn(|i, j| r[i][j]);
    }
    p
}

impl ChainConfig {
    /// Number of links (= joints).
    pub fn n_joints(&self) -> usize {
        self.links.len()
    }

    /// Every field checked; errors name the field path under `path` (empty: top level).
    pub fn validate(&self, path: &str) -> Result<(), Error> {
        let at = |field: &str| if path.is_empty() { field.to_string() } else { format!("{path}.{field}") };
        let n = self.links.len();
        if !(1..=MAX_JOINTS).contains(&n) {
            return Err(Error::invalid(
                at("links"),
                format!("{n} links"),
                format!("1..={MAX_JOINTS} links, one per revolute joint"),
            ));
        }
        check_vec3(at("gravity"), &self.gravity)?;
        check::positive(at("coulomb_smoothing"), self.coulomb_smoothing)?;
        for (k, l) in self.links.iter().enumerate() {
            let p = at(&format!("links[{}]", k + 1));
            match (self.convention, &l.dh, &l.origin) {
                (Convention::Standard | Convention::Modified, Some(dh), None) => {
                    for (name, v) in [("a", dh.a), ("alpha", dh.alpha), ("d", dh.d), ("offset", dh.offset)] {
                        check::finite(format_args!("{p}.dh.{name}"), v)?;
                    }
                }
                (Convention::Origin, None, Some(o)) => self.check_origin(&p, o)?,
                (c, _, _) => {
                    let (want, other) = if c == Convention::Origin { ("origin", "dh") } else { ("dh", "origin") };
                    let given = if l.dh.is_some() && l.origin.is_some() { "both `dh` and `origin`" } else { "" };
                    let value = if given.is_empty() {
                        if (c == Convention::Origin && l.dh.is_some())
                            || (c != Convention::Origin && l.origin.is_some())
                        {
                            format!("`{other}` only")
                        } else {
                            "neither `dh` nor `origin`".into()
                        }
                    } else {
                        given.into()
                    };
                    let conv = serde_plain_convention(c);
                    return Err(Error::invalid(
                        format!("{p}.{want}"),
                        value,
                        format!("`{want}` (and not `{other}`) on every link of a chain with convention = \"{conv}\""),
                    ));
                }
            }
            check::non_negative(format_args!("{p}.mass"), l.mass)?;
            check_vec3(format_args!("{p}.com"), &l.com)?;
            check_inertia(&format!("{p}.inertia"), &l.inertia, self.require_triangle_inequality)?;
            check::non_negative(format_args!("{p}.viscous_friction"), l.viscous_friction)?;
            check::non_negative(format_args!("{p}.coulomb_friction"), l.coulomb_friction)?;
            check::positive(format_args!("{p}.gear_ratio"), l.gear_ratio)?;
            check::non_negative(format_args!("{p}.rotor_inertia"), l.rotor_inertia)?;
            if let Some([lo, hi]) = l.limits {
                check::finite(format_args!("{p}.limits[1]"), lo)?;
                check::finite(format_args!("{p}.limits[2]"), hi)?;
                if !(lo < hi) {
                    return Err(Error::invalid(format!("{p}.limits"), format!("[{lo}, {hi}]"), "lower < upper"));
                }
            }
        }
        check::non_negative(at("payload.mass"), self.payload.mass)?;
        check_vec3(at("payload.point"), &self.payload.point)?;
        let pert = &self.perturbation;
        for (name, v, zero_ok) in
            [("mass", &pert.mass, false), ("inertia", &pert.inertia, false), ("friction", &pert.friction, true)]
        {
            let field = at(&format!("perturbation.{name}"));
            if !v.is_empty() && v.len() != n {
                return Err(Error::invalid(
                    field,
                    format!("{} entries", v.len()),
                    format!("{n} entries (one per link) or none"),
                ));
            }
            for (i, &x) in v.iter().enumerate() {
                if zero_ok {
                    check::non_negative(format_args!("{field}[{}]", i + 1), x)?;
                } else {
                    check::positive(format_args!("{field}[{}]", i + 1), x)?;
                }
            }
        }
        Ok(())
    }

    fn check_origin(&self, p: &str, o: &Origin) -> Result<(), Error> {
        check_vec3(format_args!("{p}.origin.xyz"), &o.xyz)?;
        if let Some(rpy) = &o.rpy {
            check_vec3(format_args!("{p}.origin.rpy"), rpy)?;
        }
        if let Some(r) = &o.rotation {
            if o.rpy.is_some() {
                return Err(Error::invalid(format!("{p}.origin"), "both `rpy` and `rotation`", "one of them"));
            }
            let m = Matrix3::from_fn(|i, j| r[i][j]);
            let err = (m.transpose() * m - Matrix3::identity()).abs().max();
            if !(err <= 1e-9) || !(m.determinant() > 0.0) {
                return Err(Error::invalid(
                    format!("{p}.origin.rotation"),
                    show(r),
                    "a rotation matrix (orthonormal rows to 1e-9, determinant +1)",
                ));
            }
        }
        check_vec3(format_args!("{p}.origin.axis"), &o.axis)?;
        let norm = Vector3::from(o.axis).norm();
        if !(norm > 1e-12) {
            return Err(Error::invalid(format!("{p}.origin.axis"), format!("{:?}", o.axis), "a non-zero vector"));
        }
        Ok(())
    }

    /// The chain this describes: `perturbed` applies the perturbation factors and the payload
    /// (the true chain), otherwise neither (the nominal model).
    pub(super) fn build(&self, perturbed: bool) -> Result<Chain, Error> {
        self.validate("")?;
        let n = self.links.len();
        let factor = |v: &Vec<f64>, i: usize| if perturbed && !v.is_empty() { v[i] } else { 1.0 };
        let (tree, frames): (Vec<Pose>, Vec<Pose>) = match self.convention {
            Convention::Standard | Convention::Modified => {
                let rows: Vec<DhRow> = self
                    .links
                    .iter()
                    .map(|l| {
                        let d = l.dh.unwrap_or_default();
                        DhRow { a: d.a, alpha: d.alpha, d: d.d, offset: d.offset }
                    })
                    .collect();
                if self.convention == Convention::Standard { dh::standard(&rows) } else { dh::modified(&rows) }
            }
            Convention::Origin => (
                self.links.iter().map(|l| origin_pose(l.origin.as_ref().expect("validated"))).collect(),
                vec![Pose::IDENTITY; n],
            ),
        };
        let joints = self
            .links
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let axis = match (&self.convention, &l.origin) {
                    (Convention::Origin, Some(o)) => Vector3::from(o.axis).normalize(),
                    _ => Vector3::z(),
                };
                let ic = Matrix3::from_fn(|r, c| l.inertia[r][c]) * factor(&self.perturbation.inertia, i);
                let mass = l.mass * factor(&self.perturbation.mass, i);
                let mut body = Inertia::from_com(mass, Vector3::from(l.com), ic);
                if perturbed && i + 1 == n && self.payload.mass > 0.0 {
                    body += Inertia::point(self.payload.mass, Vector3::from(self.payload.point));
                }
                let friction = factor(&self.perturbation.friction, i);
                Joint {
                    name: if l.name.is_empty() { format!("joint {}", i + 1) } else { l.name.clone() },
                    tree: tree[i],
                    axis,
                    body: body.to_parent(&frames[i]),
                    viscous_friction: l.viscous_friction * friction,
                    coulomb_friction: l.coulomb_friction * friction,
                    rotor: if self.reflect_rotor_inertia { l.gear_ratio * l.gear_ratio * l.rotor_inertia } else { 0.0 },
                    limits: l.limits,
                }
            })
            .collect();
        let mut chain = Chain::from_parts(joints, Vector3::from(self.gravity), self.coulomb_smoothing);
        chain.tip = frames[n - 1];
        Ok(chain)
    }

    /// This config as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a chain config serialises")
    }

    /// A config from TOML text, validated.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let cfg: ChainConfig = toml::from_str(text).map_err(|e| Error::Parse { message: e.to_string() })?;
        cfg.validate("")?;
        Ok(cfg)
    }
}

fn serde_plain_convention(c: Convention) -> &'static str {
    match c {
        Convention::Standard => "standard",
        Convention::Modified => "modified",
        Convention::Origin => "origin",
    }
}

//! URDF → [`ChainConfig`] (convention `origin`): the one place that reads XML.
//!
//! Read: `<link>` with its `<inertial>` (`<origin xyz rpy>`, `<mass value>`, `<inertia ixx …
//! izz>`), and `<joint>` of type `revolute`, `continuous` or `fixed` with `<parent>`, `<child>`,
//! `<origin xyz rpy>`, `<axis xyz>` (any direction; URDF's default (1, 0, 0)), `<limit lower
//! upper>` and `<dynamics damping friction>` (viscous and Coulomb friction). Everything else
//! (visuals, collisions, transmissions, gazebo tags) is ignored.
//!
//! The chain runs from the root link (the one that is no joint's child; its own inertia is the
//! fixed base's and is dropped) to the tip: the single leaf, or a tip link the caller names, in
//! which case whatever hangs below the tip through a non-fixed joint is not modelled. Links
//! attached by fixed joints are merged into the link they hang from: their inertias add, and the
//! fixed origins compose into the next joint's origin. Refused, naming the element: prismatic,
//! floating and planar joints (and unknown types) on the modelled part, a link moved by a joint
//! that carries no `<inertial>` (neither itself nor anything fixed to it), a tree that branches
//! into more than one moving chain, a link that is the child of two joints or a loop (a closed
//! chain), several roots, and malformed XML.
//!
//! Why roxmltree rather than `urdf-rs`: `urdf-rs` fills a missing `<inertial>` with zero mass
//! (so "no inertial on a moving link" cannot be told from a massless one) and reports structure
//! errors through serde without the element's name; this module is the only XML reader, and it
//! needs the document tree and names only.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use roxmltree::{Document, Node};

use super::config::{ChainConfig, ChainPerturbation, Convention, LinkConfig, Origin, Payload};
use super::spatial::{Inertia, Pose};
use crate::error::Error;

/// The largest URDF file read (bytes): real arms are tens of kB.
pub const MAX_URDF_BYTES: u64 = 16 << 20;

fn invalid(field: impl std::fmt::Display, value: impl std::fmt::Display, expected: impl Into<String>) -> Error {
    Error::invalid(field, value, expected)
}

/// A space-separated triple of numbers.
fn triple(what: &str, attr: &str, text: &str) -> Result<[f64; 3], Error> {
    let v: Vec<f64> = text.split_whitespace().map(str::parse).collect::<Result<_, _>>().map_err(|_| {
        invalid(format!("URDF {what} {attr}"), format!("\"{text}\""), "three numbers separated by spaces")
    })?;
    let [a, b, c] = v[..] else {
        return Err(invalid(format!("URDF {what} {attr}"), format!("\"{text}\""), "three numbers separated by spaces"));
    };
    if ![a, b, c].iter().all(|x| x.is_finite()) {
        return Err(invalid(format!("URDF {what} {attr}"), format!("\"{text}\""), "finite numbers"));
    }
    Ok([a, b, c])
}

fn number(what: &str, node: Node, attr: &str) -> Result<Option<f64>, Error> {
    let Some(text) = node.attribute(attr) else { return Ok(None) };
    match text.trim().parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(Some(x)),
        _ => Err(invalid(
            format!("URDF {what} <{}> {attr}", node.tag_name().name()),
            format!("\"{text}\""),
            "a finite number",
        )),
    }
}

fn child<'a, 'i>(node: Node<'a, 'i>, tag: &str) -> Option<Node<'a, 'i>> {
    node.children().find(|c| c.is_element() && c.tag_name().name() == tag)
}

/// `<origin xyz rpy>` of `node` (identity when absent): (xyz, rpy).
fn origin(what: &str, node: Node) -> Result<([f64; 3], [f64; 3]), Error> {
    let Some(o) = child(node, "origin") else { return Ok(([0.0; 3], [0.0; 3])) };
    let xyz = o.attribute("xyz").map(|t| triple(what, "<origin> xyz", t)).transpose()?.unwrap_or([0.0; 3]);
    let rpy = o.attribute("rpy").map(|t| triple(what, "<origin> rpy", t)).transpose()?.unwrap_or([0.0; 3]);
    Ok((xyz, rpy))
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Revolute,
    Continuous,
    Fixed,
    /// prismatic, floating, planar or anything else: refused where it is modelled.
    Unsupported,
}

struct UJoint<'a> {
    name: &'a str,
    kind: Kind,
    type_name: &'a str,
    parent: &'a str,
    child: &'a str,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limits: Option<[f64; 2]>,
    damping: f64,
    friction: f64,
}

struct ULink {
    /// (pose of the inertial frame in the link frame, mass, inertia about the COM in that frame)
    inertial: Option<(Pose, f64, Matrix3<f64>)>,
}

fn parse_link(node: Node) -> Result<(String, ULink), Error> {
    let name =
        node.attribute("name").ok_or_else(|| invalid("URDF <link>", "no name attribute", "<link name=\"...\">"))?;
    let what = format!("link \"{name}\"");
    let inertial = match child(node, "inertial") {
        None => None,
        Some(i) => {
            let (xyz, rpy) = origin(&what, i)?;
            let mass_node = child(i, "mass")
                .ok_or_else(|| invalid(format!("URDF {what} <inertial>"), "no <mass>", "<mass value=\"...\"/>"))?;
            let mass = number(&what, mass_node, "value")?
                .ok_or_else(|| invalid(format!("URDF {what} <mass>"), "no value", "<mass value=\"...\"/>"))?;
            let inertia = child(i, "inertia").ok_or_else(|| {
                invalid(
                    format!("URDF {what} <inertial>"),
                    "no <inertia>",
                    "<inertia ixx=… ixy=… ixz=… iyy=… iyz=… izz=…/>",
                )
            })?;
            let mut v = [0.0; 6];
            for (k, attr) in ["ixx", "ixy", "ixz", "iyy", "iyz", "izz"].iter().enumerate() {
                v[k] = number(&what, inertia, attr)?.unwrap_or(0.0);
            }
            let [ixx, ixy, ixz, iyy, iyz, izz] = v;
            let ic = Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
            Some((Pose::rpy(xyz, rpy), mass, ic))
        }
    };
    Ok((name.to_string(), ULink { inertial }))
}

fn parse_joint<'a>(node: Node<'a, '_>) -> Result<UJoint<'a>, Error> {
    let name =
        node.attribute("name").ok_or_else(|| invalid("URDF <joint>", "no name attribute", "<joint name=\"...\">"))?;
    let what = format!("joint \"{name}\"");
    let type_name = node.attribute("type").unwrap_or("");
    let kind = match type_name {
        "revolute" => Kind::Revolute,
        "continuous" => Kind::Continuous,
        "fixed" => Kind::Fixed,
        _ => Kind::Unsupported,
    };
    let link_of = |tag: &str| -> Result<&'a str, Error> {
        child(node, tag)
            .and_then(|c| c.attribute("link"))
            .ok_or_else(|| invalid(format!("URDF {what} <{tag}>"), "missing", format!("<{tag} link=\"...\"/>")))
    };
    let (xyz, rpy) = origin(&what, node)?;
    let axis = child(node, "axis")
        .and_then(|a| a.attribute("xyz"))
        .map(|t| triple(&what, "<axis> xyz", t))
        .transpose()?
        .unwrap_or([1.0, 0.0, 0.0]);
    let limits = match (kind, child(node, "limit")) {
        (Kind::Revolute, Some(l)) => match (number(&what, l, "lower")?, number(&what, l, "upper")?) {
            (Some(lo), Some(hi)) => Some([lo, hi]),
            _ => None,
        },
        _ => None,
    };
    let dynamics = child(node, "dynamics");
    let damping = dynamics.map(|d| number(&what, d, "damping")).transpose()?.flatten().unwrap_or(0.0);
    let friction = dynamics.map(|d| number(&what, d, "friction")).transpose()?.flatten().unwrap_or(0.0);
    Ok(UJoint {
        name,
        kind,
        type_name,
        parent: link_of("parent")?,
        child: link_of("child")?,
        xyz,
        rpy,
        axis,
        limits,
        damping,
        friction,
    })
}

/// Where a link sits: the moving joint whose link it is part of (None: the fixed base) and its
/// frame's pose in that link's body frame (`composed`: through at least one fixed joint).
#[derive(Clone, Copy)]
struct Place {
    body: Option<usize>,
    pose: Pose,
    composed: bool,
}

impl ChainConfig {
    /// The chain of a URDF document (module docs of `urdf.rs`), from its root link to `tip` (a
    /// link name) or, without one, to its single leaf. Gravity is [0, 0, −9.81] m/s² in the
    /// root link's frame; gear ratio 1, no rotor inertia; `<dynamics damping friction>` become
    /// the viscous and Coulomb friction.
    pub fn from_urdf(text: &str, tip: Option<&str>) -> Result<Self, Error> {
        let doc =
            Document::parse(text).map_err(|e| Error::Parse { message: format!("URDF is not well-formed XML: {e}") })?;
        let robot = doc.root_element();
        if robot.tag_name().name() != "robot" {
            return Err(invalid("URDF root element", format!("<{}>", robot.tag_name().name()), "<robot>"));
        }
        let mut links: HashMap<String, ULink> = HashMap::new();
        let mut joints: Vec<UJoint> = Vec::new();
        for node in robot.children().filter(Node::is_element) {
            match node.tag_name().name() {
                "link" => {
                    let (name, link) = parse_link(node)?;
                    if links.insert(name.clone(), link).is_some() {
                        return Err(invalid(format!("URDF link \"{name}\""), "defined twice", "unique link names"));
                    }
                }
                "joint" => {
                    let j = parse_joint(node)?;
                    if joints.iter().any(|k| k.name == j.name) {
                        return Err(invalid(
                            format!("URDF joint \"{}\"", j.name),
                            "defined twice",
                            "unique joint names",
                        ));
                    }
                    joints.push(j);
                }
                _ => {}
            }
        }
        // Structure: every link the child of at most one joint, one root, no loop.
        let mut parent_joint: HashMap<&str, usize> = HashMap::new();
        for (k, j) in joints.iter().enumerate() {
            for (role, l) in [("parent", j.parent), ("child", j.child)] {
                if !links.contains_key(l) {
                    return Err(invalid(
                        format!("URDF joint \"{}\" <{role}>", j.name),
                        format!("\"{l}\""),
                        "the name of a <link> of this robot",
                    ));
                }
            }
            if let Some(&other) = parent_joint.get(j.child) {
                return Err(invalid(
                    format!("URDF link \"{}\"", j.child),
                    format!("the child of joints \"{}\" and \"{}\"", joints[other].name, j.name),
                    "the child of one joint at most (closed chains are not supported)",
                ));
            }
            parent_joint.insert(j.child, k);
        }
        let mut roots: Vec<&str> = links.keys().map(String::as_str).filter(|l| !parent_joint.contains_key(l)).collect();
        roots.sort_unstable();
        let root = match roots[..] {
            [r] => r,
            [] => {
                return Err(invalid(
                    "URDF robot",
                    "every link is some joint's child",
                    "one root link (closed chains are not supported)",
                ));
            }
            _ => {
                return Err(invalid(
                    "URDF robot",
                    format!("root links {}", roots.join(", ")),
                    "one root link (a single tree)",
                ));
            }
        };
        let mut children: HashMap<&str, Vec<usize>> = HashMap::new();
        for (k, j) in joints.iter().enumerate() {
            children.entry(j.parent).or_default().push(k);
        }
        // Depth-first from the root, in document order.
        let mut order: Vec<usize> = Vec::new();
        let mut stack: Vec<usize> = children.get(root).map(|c| c.iter().rev().copied().collect()).unwrap_or_default();
        while let Some(k) = stack.pop() {
            order.push(k);
            if let Some(c) = children.get(joints[k].child) {
                stack.extend(c.iter().rev());
            }
        }
        if order.len() != joints.len() {
            let lost = joints.iter().enumerate().find(|(k, _)| !order.contains(k)).map(|(_, j)| j.name).unwrap_or("");
            return Err(invalid(
                format!("URDF joint \"{lost}\""),
                format!("not connected to the root link \"{root}\""),
                "a tree (this joint is part of a loop: closed chains are not supported)",
            ));
        }
        // Which joints are modelled: with a tip, the subtree below it is, through fixed joints only.
        let below_tip = |k: usize| -> bool {
            let Some(tip) = tip else { return false };
            let mut link = joints[k].parent;
            loop {
                if link == tip {
                    return true;
                }
                match parent_joint.get(link) {
                    Some(&p) => link = joints[p].parent,
                    None => return false,
                }
            }
        };
        let mut on_path: Vec<bool> = vec![tip.is_none(); joints.len()];
        if let Some(tip) = tip {
            if !links.contains_key(tip) {
                let mut leaves: Vec<&str> =
                    links.keys().map(String::as_str).filter(|l| !children.contains_key(l)).collect();
                leaves.sort_unstable();
                return Err(invalid(
                    "URDF tip link",
                    format!("\"{tip}\""),
                    format!("a link of this robot, e.g. a leaf: {}", leaves.join(", ")),
                ));
            }
            let mut link = tip;
            while let Some(&p) = parent_joint.get(link) {
                on_path[p] = true;
                link = joints[p].parent;
            }
        }
        let mut place: HashMap<&str, Place> = HashMap::new();
        place.insert(root, Place { body: None, pose: Pose::IDENTITY, composed: false });
        let mut moving: Vec<usize> = Vec::new();
        let mut dropped: Vec<bool> = vec![false; joints.len()];
        for &k in &order {
            let j = &joints[k];
            let Some(&from) = place.get(j.parent) else {
                dropped[k] = true;
                continue;
            };
            let cut = tip.is_some() && !on_path[k] && below_tip(k);
            if cut && j.kind != Kind::Fixed {
                dropped[k] = true;
                continue;
            }
            if j.kind == Kind::Unsupported {
                let t = if j.type_name.is_empty() { "(none)" } else { j.type_name };
                return Err(invalid(
                    format!("URDF joint \"{}\" type", j.name),
                    t,
                    "revolute, continuous or fixed (prismatic, floating and planar joints are not supported)",
                ));
            }
            let origin = Pose::rpy(j.xyz, j.rpy);
            if j.kind == Kind::Fixed {
                place.insert(j.child, Place { body: from.body, pose: from.pose.then(&origin), composed: true });
                continue;
            }
            if tip.is_some() && !on_path[k] {
                return Err(invalid(
                    format!("URDF joint \"{}\"", j.name),
                    format!("a moving joint off the chain to tip \"{}\"", tip.unwrap_or("")),
                    "a single chain (a tree with branches is not supported)",
                ));
            }
            if let Some(&other) = moving.iter().find(|&&m| place[joints[m].parent].body == from.body) {
                let at = from.body.map_or(format!("the base link \"{root}\""), |b| {
                    format!("the link moved by \"{}\"", joints[b].name)
                });
                return Err(invalid(
                    format!("URDF joints \"{}\" and \"{}\"", joints[other].name, j.name),
                    format!("both move {at}"),
                    "a single chain (a tree with branches is not supported; name a tip link to pick one branch)",
                ));
            }
            moving.push(k);
            place.insert(j.child, Place { body: Some(k), pose: Pose::IDENTITY, composed: false });
        }
        if moving.is_empty() {
            return Err(invalid("URDF robot", "no revolute or continuous joint", "1 to 7 revolute joints"));
        }
        // Inertias: each link's into the body it is part of.
        let mut bodies: HashMap<usize, (Inertia, bool)> =
            moving.iter().map(|&k| (k, (Inertia::default(), false))).collect();
        for (name, link) in &links {
            let Some(p) = place.get(name.as_str()) else { continue };
            let (Some(b), Some((frame, mass, ic))) = (p.body, &link.inertial) else { continue };
            let at = p.pose.then(frame);
            let entry = bodies.get_mut(&b).expect("a moving body");
            entry.0 += Inertia::from_com(*mass, Vector3::zeros(), *ic).to_parent(&at);
            entry.1 = true;
        }
        let mut out = Vec::with_capacity(moving.len());
        for &k in &moving {
            let j = &joints[k];
            let (body, has_inertial) = bodies[&k];
            if !has_inertial {
                return Err(invalid(
                    format!("URDF link \"{}\"", j.child),
                    format!("moved by joint \"{}\" and without <inertial> (nor anything fixed to it)", j.name),
                    "an <inertial> with <mass> and <inertia> on every moving link",
                ));
            }
            let from = place[j.parent];
            let origin = if from.composed {
                let pose = from.pose.then(&Pose::rpy(j.xyz, j.rpy));
                let r = pose.rot;
                Origin {
                    xyz: pose.pos.into(),
                    rpy: None,
                    rotation: Some([0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]])),
                    axis: j.axis,
                }
            } else {
                Origin {
                    xyz: from.pose.point(&Vector3::from(j.xyz)).into(),
                    rpy: Some(j.rpy),
                    rotation: None,
                    axis: j.axis,
                }
            };
            let ic = body.about_com();
            out.push(LinkConfig {
                name: j.name.to_string(),
                origin: Some(origin),
                viscous_friction: j.damping,
                coulomb_friction: j.friction,
                limits: j.limits,
                ..LinkConfig::new(body.mass, body.com().into(), [0, 1, 2].map(|r| [ic[(r, 0)], ic[(r, 1)], ic[(r, 2)]]))
            });
        }
        let cfg = ChainConfig {
            name: robot.attribute("name").unwrap_or("").to_string(),
            convention: Convention::Origin,
            gravity: [0.0, 0.0, -9.81],
            coulomb_smoothing: 0.01,
            reflect_rotor_inertia: false,
            require_triangle_inequality: true,
            links: out,
            payload: Payload::default(),
            perturbation: ChainPerturbation::default(),
        };
        cfg.validate("urdf").map_err(|e| match e {
            // Name the URDF joint rather than its index in the chain.
            Error::InvalidField { field, value, expected } => {
                let named = name_link(&field, &cfg);
                Error::InvalidField { field: named, value, expected }
            }
            e => e,
        })?;
        Ok(cfg)
    }

    /// [`ChainConfig::from_urdf`] of a file (at most [`MAX_URDF_BYTES`]).
    pub fn from_urdf_file(path: &Path, tip: Option<&str>) -> Result<Self, Error> {
        let fail = |why: String| Error::Parse { message: format!("cannot read URDF file `{}`: {why}", path.display()) };
        let meta = std::fs::metadata(path).map_err(|e| fail(e.to_string()))?;
        if !meta.is_file() {
            return Err(fail("not a regular file".into()));
        }
        if meta.len() > MAX_URDF_BYTES {
            return Err(fail(format!("{} bytes, more than the {MAX_URDF_BYTES} read", meta.len())));
        }
        use std::io::Read;
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_URDF_BYTES + 1).read_to_string(&mut text))
            .map_err(|e| fail(e.to_string()))?;
        if text.len() as u64 > MAX_URDF_BYTES {
            return Err(fail(format!("more than the {MAX_URDF_BYTES} bytes read")));
        }
        Self::from_urdf(&text, tip)
    }
}

/// `urdf.links[3].inertia` → `urdf.links[3] (joint "elbow").inertia`.
fn name_link(field: &str, cfg: &ChainConfig) -> String {
    let Some(rest) = field.strip_prefix("urdf.links[") else { return field.to_string() };
    let Some((index, tail)) = rest.split_once(']') else { return field.to_string() };
    match index.parse::<usize>().ok().and_then(|i| cfg.links.get(i.wrapping_sub(1))) {
        Some(l) => format!("URDF joint \"{}\" link{tail}", l.name),
        None => field.to_string(),
    }
}

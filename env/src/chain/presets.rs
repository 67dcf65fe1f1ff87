//! Built-in chains: `scorbot-2link` (the 2-link plant as a chain), `puma560` and
//! `scorbot-er4u-5axis`. Where every value comes from is in `docs/model.md` §General serial
//! chain; the derivations that are arithmetic are written out here.

use std::f64::consts::FRAC_PI_2;

use super::config::{ChainConfig, ChainPerturbation, Convention, Dh, LinkConfig, Payload, diagonal};
use crate::error::Error;
use crate::plant::PlantConfig;

/// The preset names, sorted.
pub const PRESET_NAMES: [&str; 3] = ["puma560", "scorbot-2link", "scorbot-er4u-5axis"];

impl ChainConfig {
    /// A built-in chain by name ([`PRESET_NAMES`]).
    pub fn preset(name: &str) -> Result<Self, Error> {
        match name {
            "puma560" => Ok(Self::puma560()),
            "scorbot-2link" => Ok(Self::from_plant(&PlantConfig::scorbot_paper())),
            "scorbot-er4u-5axis" => Ok(Self::scorbot_er4u_5axis()),
            _ => Err(Error::UnknownPreset { what: "chain preset", name: name.into(), known: PRESET_NAMES.join(", ") }),
        }
    }

    /// The 2-link plant of `plant.rs` as a planar chain, the one mapping between the two models:
    /// standard DH rows (a = L_i, α = d = offset = 0), so the joint axes are z and joint angles
    /// are the plant's. The base frame's x axis points up (the plant's y) and its y axis along
    /// the plant's x, so θ from the vertical turns x toward y as the plant's q does; gravity is
    /// [−g, 0, 0]. Link i's centre of mass lies on its x axis, lc_i − L_i from frame i (at the
    /// link's far end); its inertia about z is I_i, and about x and y I_i / 2 each (a lamina in
    /// the plane of motion; only the z moment acts in planar motion). The payload sits at the
    /// origin of frame 2, the tip. Friction, gearing, rotor inertia, its reflection and the
    /// perturbation factors carry over one for one.
    pub fn from_plant(p: &PlantConfig) -> Self {
        let links = (0..2)
            .map(|i| LinkConfig {
                name: format!("joint {}", i + 1),
                dh: Some(Dh { a: p.length[i], alpha: 0.0, d: 0.0, offset: 0.0 }),
                viscous_friction: p.viscous_friction[i],
                coulomb_friction: p.coulomb_friction[i],
                gear_ratio: p.gear_ratio[i],
                rotor_inertia: p.rotor_inertia,
                ..LinkConfig::new(
                    p.mass[i],
                    [p.com[i] - p.length[i], 0.0, 0.0],
                    diagonal(0.5 * p.inertia[i], 0.5 * p.inertia[i], p.inertia[i]),
                )
            })
            .collect();
        ChainConfig {
            name: "scorbot-2link".into(),
            convention: Convention::Standard,
            gravity: [-p.gravity, 0.0, 0.0],
            coulomb_smoothing: p.coulomb_smoothing,
            reflect_rotor_inertia: p.reflect_rotor_inertia,
            require_triangle_inequality: true,
            links,
            payload: Payload { mass: p.payload, point: [0.0; 3] },
            perturbation: ChainPerturbation {
                mass: p.perturbation.mass.to_vec(),
                inertia: p.perturbation.inertia.to_vec(),
                friction: p.perturbation.friction.to_vec(),
            },
        }
    }

    /// PUMA 560, standard DH: kinematics, masses, centres of mass and inertias of Corke &
    /// Armstrong-Hélouvry (1994), motor inertias, gear ratios and friction of Armstrong, Khatib &
    /// Burdick (1986), in the form of the Robotics Toolbox's `mdl_puma560`. Friction there is
    /// motor side: viscous B (link side B N²) and Coulomb [T_c+, T_c−] (link side N T_c; the
    /// chain's symmetric Coulomb term takes the mean magnitude N (T_c+ − T_c−) / 2).
    /// Link 1's tensor (only its moment about the joint axis is published, 0.35) and link 3's
    /// (I_yy = 0.086 > I_xx + I_zz = 0.0785) are kept as printed, so this preset relaxes the
    /// triangle-inequality check; M is positive definite all the same.
    pub fn puma560() -> Self {
        struct Row {
            a: f64,
            alpha: f64,
            d: f64,
            m: f64,
            r: [f64; 3],
            i: [f64; 3],
            jm: f64,
            g: f64,
            b: f64,
            tc: [f64; 2],
            lim_deg: [f64; 2],
        }
        #[rustfmt::skip]
        let rows = [
            Row { a: 0.0, alpha: FRAC_PI_2, d: 0.0, m: 0.0, r: [0.0, 0.0, 0.0], i: [0.0, 0.35, 0.0],
                  jm: 200e-6, g: -62.6111, b: 1.48e-3, tc: [0.395, -0.435], lim_deg: [-160.0, 160.0] },
            Row { a: 0.4318, alpha: 0.0, d: 0.0, m: 17.4, r: [-0.3638, 0.006, 0.2275], i: [0.13, 0.524, 0.539],
                  jm: 200e-6, g: 107.815, b: 0.817e-3, tc: [0.126, -0.071], lim_deg: [-45.0, 225.0] },
            Row { a: 0.0203, alpha: -FRAC_PI_2, d: 0.15005, m: 4.8, r: [-0.0203, -0.0141, 0.070], i: [0.066, 0.086, 0.0125],
                  jm: 200e-6, g: -53.7063, b: 1.38e-3, tc: [0.132, -0.105], lim_deg: [-225.0, 45.0] },
            Row { a: 0.0, alpha: FRAC_PI_2, d: 0.4318, m: 0.82, r: [0.0, 0.019, 0.0], i: [1.8e-3, 1.3e-3, 1.8e-3],
                  jm: 33e-6, g: 76.0364, b: 71.2e-6, tc: [11.2e-3, -16.9e-3], lim_deg: [-110.0, 170.0] },
            Row { a: 0.0, alpha: -FRAC_PI_2, d: 0.0, m: 0.34, r: [0.0, 0.0, 0.0], i: [0.3e-3, 0.4e-3, 0.3e-3],
                  jm: 33e-6, g: 71.923, b: 82.6e-6, tc: [9.26e-3, -14.5e-3], lim_deg: [-100.0, 100.0] },
            Row { a: 0.0, alpha: 0.0, d: 0.0, m: 0.09, r: [0.0, 0.0, 0.032], i: [0.15e-3, 0.15e-3, 0.04e-3],
                  jm: 33e-6, g: 76.686, b: 36.7e-6, tc: [3.96e-3, -10.5e-3], lim_deg: [-266.0, 266.0] },
        ];
        let links = rows
            .iter()
            .enumerate()
            .map(|(k, r)| {
                let n = r.g.abs();
                LinkConfig {
                    name: format!("joint {}", k + 1),
                    dh: Some(Dh { a: r.a, alpha: r.alpha, d: r.d, offset: 0.0 }),
                    viscous_friction: r.b * n * n,
                    coulomb_friction: n * 0.5 * (r.tc[0] - r.tc[1]),
                    gear_ratio: n,
                    rotor_inertia: r.jm,
                    limits: Some(r.lim_deg.map(f64::to_radians)),
                    ..LinkConfig::new(r.m, r.r, diagonal(r.i[0], r.i[1], r.i[2]))
                }
            })
            .collect();
        ChainConfig {
            name: "puma560".into(),
            convention: Convention::Standard,
            gravity: [0.0, 0.0, -9.81],
            coulomb_smoothing: 0.01,
            reflect_rotor_inertia: true,
            require_triangle_inequality: false,
            links,
            payload: Payload::default(),
            perturbation: ChainPerturbation::default(),
        }
    }

    /// The 5-axis Scorbot ER-4u (base, shoulder, elbow, wrist pitch, wrist roll), standard DH.
    /// Geometry from the vendor's DH table (d1 = 0.349, a1 = 0.016, a2 = a3 = 0.221,
    /// d5 = 0.145125 m), with α1 = −π/2 and offsets −π/2 (shoulder) and π/2 (wrist pitch) so that
    /// joints 2 and 3 use the 2-link plant's angles (shoulder from the vertical, elbow relative,
    /// both turning the same way) and q4 = 0 holds the hand straight along the forearm. The
    /// upper arm is the plant's link 1; the plant's lumped link 2 (2.27 kg) is split into the
    /// forearm (1.19 kg), the wrist-pitch housing (0.63 kg, centred on the pitch axis) and the
    /// roll/gripper body (0.45 kg, 0.06 m beyond the pitch axis on the roll axis), with the
    /// forearm's centre of mass and its moment about the pitch axis chosen so that the three
    /// together have exactly the plant's lc2 and I2. So with the base still and the wrist
    /// straight, joints 2–3 obey `scorbot-er4u`'s M, C and G (tested). Masses and inertias
    /// beyond that split, the base body and the limits are estimates (docs/model.md).
    pub fn scorbot_er4u_5axis() -> Self {
        let p = PlantConfig::scorbot_er4u();
        let [l1, l2] = p.length;
        let (m2, lc2, i2) = (p.mass[1], p.com[1], p.inertia[1]);
        let (m_f, m_w, m_g) = (1.19, 0.63, 0.45);
        // Roll/gripper centre of mass beyond the pitch axis, and the wrist's own moments (estimates).
        let d_g = 0.06;
        let (iw_normal, ig_normal) = (0.0008, 0.0016);
        let (x_w, x_g) = (l2, l2 + d_g);
        // The forearm's centre of mass from the elbow, so that Σ m x = m2 lc2 ...
        let x_f = (m2 * lc2 - m_w * x_w - m_g * x_g) / m_f;
        // ... and its moment about the pitch-axis direction, so that the parallel-axis sum is I2.
        let spread = m_f * (x_f - lc2).powi(2) + m_w * (x_w - lc2).powi(2) + m_g * (x_g - lc2).powi(2);
        let if_normal = i2 - iw_normal - ig_normal - spread;
        let d5 = 0.145125;
        let dh = |a: f64, alpha: f64, d: f64, offset: f64| Some(Dh { a, alpha, d, offset });
        let joint = |name: &str, n: f64, limits: Option<[f64; 2]>, link: LinkConfig| LinkConfig {
            name: name.into(),
            viscous_friction: p.viscous_friction[0],
            coulomb_friction: p.coulomb_friction[0],
            gear_ratio: n,
            rotor_inertia: p.rotor_inertia,
            limits,
            ..link
        };
        let n_arm = p.gear_ratio[0];
        let n_wrist = 65.5;
        let links = vec![
            joint(
                "base",
                n_arm,
                Some([-155f64.to_radians(), 155f64.to_radians()]),
                LinkConfig {
                    dh: dh(0.016, -FRAC_PI_2, 0.349, 0.0),
                    ..LinkConfig::new(2.5, [-0.016, 0.05, 0.0], diagonal(0.010, 0.012, 0.010))
                },
            ),
            joint(
                "shoulder",
                n_arm,
                Some([-0.63, 2.06]),
                LinkConfig {
                    dh: dh(l1, 0.0, 0.0, -FRAC_PI_2),
                    ..LinkConfig::new(p.mass[0], [p.com[0] - l1, 0.0, 0.0], diagonal(0.003, p.inertia[0], p.inertia[0]))
                },
            ),
            joint(
                "elbow",
                n_arm,
                Some([0.09, 2.46]),
                LinkConfig {
                    dh: dh(l2, 0.0, 0.0, 0.0),
                    ..LinkConfig::new(m_f, [x_f - l2, 0.0, 0.0], diagonal(0.0015, if_normal, if_normal))
                },
            ),
            joint(
                "wrist pitch",
                n_wrist,
                Some([-130f64.to_radians(), 130f64.to_radians()]),
                LinkConfig {
                    dh: dh(0.0, FRAC_PI_2, 0.0, FRAC_PI_2),
                    ..LinkConfig::new(m_w, [0.0; 3], diagonal(iw_normal, iw_normal, 0.0006))
                },
            ),
            joint(
                "wrist roll",
                n_wrist,
                None,
                LinkConfig {
                    dh: dh(0.0, 0.0, d5, 0.0),
                    ..LinkConfig::new(m_g, [0.0, 0.0, d_g - d5], diagonal(ig_normal, ig_normal, 0.0004))
                },
            ),
        ];
        ChainConfig {
            name: "scorbot-er4u-5axis".into(),
            convention: Convention::Standard,
            gravity: [0.0, 0.0, -p.gravity],
            coulomb_smoothing: p.coulomb_smoothing,
            reflect_rotor_inertia: true,
            require_triangle_inequality: true,
            links,
            payload: Payload::default(),
            perturbation: ChainPerturbation::default(),
        }
    }
}

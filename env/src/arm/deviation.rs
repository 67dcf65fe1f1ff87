//! One point of the uncertainty box for an n-joint arm ([`ArmDeviation`]), and how it applies to
//! an [`ArmConfig`].
//!
//! The box is the 2-link arm's [`Uncertainty`]: the same schema (`[scenarios]` of tune.toml),
//! the same dimensions per joint, the same draw law (scale factors and substeps log-uniform,
//! everything else uniform) in the same order ([`Uncertainty::dimensions_for`]), so a box means
//! the same thing whatever arm it is put around. Only the point differs: one entry per joint.
//!
//! # How a deviation is applied ([`ArmDeviation::apply`])
//! As for the 2-link arm, relative to the base config:
//! - factors multiply the chain's own: `chain.perturbation.{friction, mass, inertia}[i] *=
//!   friction_scale[i]` (…; an empty perturbation list is all 1), `disturbance.scale *=
//!   disturbance_scale`, the sine amplitude and ω of joint i by `reference_amplitude_scale[i]`
//!   and `reference_frequency_scale[i]`;
//! - offsets add: `chain.payload.mass += payload` (kg, at the payload's point), the sine offset
//!   of joint i `+= reference_offset[i]`;
//! - the initial error, `sim.seed`, `sim.substeps` (when given) and the sensor (with
//!   `encoder_noise` given: the encoder with that noise) replace the base's.
//!
//! A chain named by preset (`arm = "puma560"`) is written out as its `[chain]` table, so the
//! deviated config is complete and `simulate --arm` reproduces it. The nominal model (the
//! controller's M_n and the RBF layout) is built from the unperturbed chain and the deviated
//! reference, as for a config written by hand.
//!
//! A point-to-point reference takes one amplitude and one frequency factor for every joint (the
//! travel and 1 / move time) and an offset per joint (both poses shift); a task-space path takes
//! no reference factor at all: its joint motion comes from inverse kinematics, where scaling a
//! joint's motion has no meaning. Either refusal names the field.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::check;
use crate::error::Error;
use crate::sensor::{DEFAULT_ENCODER, SensorConfig};
use crate::uncertainty::{BoxPoint, Dimension, Slot, Uncertainty};

use super::config::{ArmConfig, ArmReference};

/// One point of an [`Uncertainty`] box around an n-joint arm (module docs); every per-joint
/// field holds n values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmDeviation {
    /// Added to the payload's mass (kg, ≥ 0).
    pub payload: f64,
    /// Factors on `chain.perturbation.friction` (> 0).
    pub friction_scale: Vec<f64>,
    /// Factors on `chain.perturbation.mass` (> 0).
    pub mass_scale: Vec<f64>,
    /// Factors on `chain.perturbation.inertia` (> 0).
    pub inertia_scale: Vec<f64>,
    /// Factor on `disturbance.scale` (≥ 0).
    pub disturbance_scale: f64,
    /// Replaces `initial.error` (rad); `None` keeps the base's.
    pub initial_error: Option<Vec<f64>>,
    /// Encoder noise std (rad): the sensor becomes the encoder with this noise; `None` keeps the
    /// base sensor.
    pub encoder_noise: Option<f64>,
    /// Replaces `sim.seed`.
    pub seed: u64,
    /// Replaces `sim.substeps`.
    pub substeps: Option<usize>,
    /// Quantisation step of the encoder (rad/count), used with `encoder_noise`.
    pub encoder_resolution: f64,
    /// Velocity-filter cut-off of the encoder (Hz), used with `encoder_noise`.
    pub velocity_cutoff_hz: f64,
    /// Factors on the reference's amplitude per joint.
    pub reference_amplitude_scale: Vec<f64>,
    /// Added to the reference's offset per joint (rad).
    pub reference_offset: Vec<f64>,
    /// Factors on the reference's frequency per joint.
    pub reference_frequency_scale: Vec<f64>,
}

impl ArmDeviation {
    /// No change at all for an arm of `n` joints, seed 0.
    pub fn none(n: usize) -> Self {
        Self {
            payload: 0.0,
            friction_scale: vec![1.0; n],
            mass_scale: vec![1.0; n],
            inertia_scale: vec![1.0; n],
            disturbance_scale: 1.0,
            initial_error: None,
            encoder_noise: None,
            seed: 0,
            substeps: None,
            encoder_resolution: DEFAULT_ENCODER.resolution,
            velocity_cutoff_hz: DEFAULT_ENCODER.velocity_cutoff_hz,
            reference_amplitude_scale: vec![1.0; n],
            reference_offset: vec![0.0; n],
            reference_frequency_scale: vec![1.0; n],
        }
    }

    /// The joint count the deviation is for.
    pub fn joints(&self) -> usize {
        self.friction_scale.len()
    }

    /// Check every field against `n` joints; errors name the field.
    pub fn validate(&self, n: usize) -> Result<(), Error> {
        check::non_negative("payload", self.payload)?;
        let lists: [(&str, &[f64]); 6] = [
            ("friction_scale", &self.friction_scale),
            ("mass_scale", &self.mass_scale),
            ("inertia_scale", &self.inertia_scale),
            ("reference_amplitude_scale", &self.reference_amplitude_scale),
            ("reference_frequency_scale", &self.reference_frequency_scale),
            ("reference_offset", &self.reference_offset),
        ];
        for (name, v) in lists {
            if v.len() != n {
                return Err(Error::invalid(name, format!("{} values", v.len()), format!("{n}, one per joint")));
            }
            for (i, x) in v.iter().enumerate() {
                if name == "reference_offset" {
                    check::finite(format_args!("{name}[{}]", i + 1), *x)?;
                } else {
                    check::positive(format_args!("{name}[{}]", i + 1), *x)?;
                }
            }
        }
        check::non_negative("disturbance_scale", self.disturbance_scale)?;
        if let Some(e) = &self.initial_error {
            if e.len() != n {
                return Err(Error::invalid(
                    "initial_error",
                    format!("{} values", e.len()),
                    format!("{n}, one per joint"),
                ));
            }
            check::all_finite("initial_error", e)?;
        }
        if let Some(std) = self.encoder_noise {
            check::non_negative("encoder_noise", std)?;
            check::positive("encoder_resolution", self.encoder_resolution)?;
            check::positive("velocity_cutoff_hz", self.velocity_cutoff_hz)?;
        }
        if let Some(s) = self.substeps
            && !(1..=10_000).contains(&s)
        {
            return Err(Error::invalid("substeps", s, "1..=10000"));
        }
        Ok(())
    }

    /// Apply to `cfg` as the module docs say; `cfg` is left unchanged when the deviation is
    /// refused. The result is not checked beyond the deviation itself: the rollout checks it.
    pub fn apply(&self, cfg: &mut ArmConfig) -> Result<(), Error> {
        let mut chain = cfg.chain_config()?;
        let n = chain.n_joints();
        self.validate(n)?;
        let mut reference = cfg.reference.clone();
        self.apply_reference(&mut reference)?;
        let p = &mut chain.perturbation;
        for (list, scale) in [
            (&mut p.friction, &self.friction_scale),
            (&mut p.mass, &self.mass_scale),
            (&mut p.inertia, &self.inertia_scale),
        ] {
            if list.is_empty() {
                *list = vec![1.0; n];
            }
            if list.len() != n {
                // The chain's own check names the perturbation list; its length is not the box's.
                return Err(Error::invalid(
                    "chain.perturbation",
                    format!("{} factors", list.len()),
                    format!("{n}, one per link (or none)"),
                ));
            }
            list.iter_mut().zip(scale).for_each(|(f, s)| *f *= s);
        }
        chain.payload.mass += self.payload;
        cfg.arm = None;
        cfg.chain = Some(chain);
        cfg.reference = reference;
        cfg.disturbance.scale *= self.disturbance_scale;
        if let Some(e) = &self.initial_error {
            cfg.initial.error = e.clone();
        }
        cfg.sim.seed = self.seed;
        if let Some(s) = self.substeps {
            cfg.sim.substeps = s;
        }
        if let Some(std) = self.encoder_noise {
            cfg.sensor = SensorConfig::Encoder {
                resolution: self.encoder_resolution,
                velocity_cutoff_hz: self.velocity_cutoff_hz,
                noise_std: std,
            };
        }
        Ok(())
    }

    fn apply_reference(&self, r: &mut ArmReference) -> Result<(), Error> {
        let (sa, so, sf) = (&self.reference_amplitude_scale, &self.reference_offset, &self.reference_frequency_scale);
        let unit = |v: &[f64]| v.iter().all(|x| x.to_bits() == 1.0f64.to_bits());
        let zero = |v: &[f64]| v.iter().all(|x| x.to_bits() == 0.0f64.to_bits());
        let shared = |name: &str, v: &[f64]| -> Result<f64, Error> {
            match v.first() {
                Some(&x) if v.iter().all(|y| y.to_bits() == x.to_bits()) => Ok(x),
                None => Ok(1.0),
                _ => Err(Error::invalid(
                    name,
                    format!("{v:?}"),
                    "one factor for every joint with a point-to-point reference",
                )),
            }
        };
        match r {
            ArmReference::Sine { amplitude, omega, offset, .. } => {
                let n = amplitude.len();
                if offset.is_empty() {
                    *offset = vec![0.0; n];
                }
                for i in 0..n {
                    amplitude[i] *= sa[i];
                    omega[i] *= sf[i];
                    offset[i] += so[i];
                }
            }
            ArmReference::PointToPoint { start, end, move_time, .. } => {
                let (a, f) = (shared("reference_amplitude_scale", sa)?, shared("reference_frequency_scale", sf)?);
                for i in 0..start.len() {
                    end[i] = start[i] + a * (end[i] - start[i]) + so[i];
                    start[i] += so[i];
                }
                *move_time /= f;
            }
            ArmReference::Task(_) => {
                for (name, v, ok) in [
                    ("reference_amplitude_scale", sa, unit(sa)),
                    ("reference_frequency_scale", sf, unit(sf)),
                    ("reference_offset", so, zero(so)),
                ] {
                    if !ok {
                        return Err(Error::invalid(
                            name,
                            format!("{v:?}"),
                            "no change with a task-space reference (its joint motion comes from inverse kinematics)",
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

impl BoxPoint for ArmDeviation {
    fn set_slot(&mut self, slot: Slot, v: f64) {
        match slot {
            Slot::Payload => self.payload = v,
            Slot::Friction(j) => self.friction_scale[j] = v,
            Slot::Mass(j) => self.mass_scale[j] = v,
            Slot::Inertia(j) => self.inertia_scale[j] = v,
            Slot::Disturbance => self.disturbance_scale = v,
            Slot::InitialError(j) => {
                let n = self.joints();
                self.initial_error.get_or_insert_with(|| vec![0.0; n])[j] = v;
            }
            Slot::EncoderNoise => self.encoder_noise = Some(v),
            Slot::Seed => self.seed = v as u64,
            Slot::ReferenceAmplitude(j) => self.reference_amplitude_scale[j] = v,
            Slot::ReferenceOffset(j) => self.reference_offset[j] = v,
            Slot::ReferenceFrequency(j) => self.reference_frequency_scale[j] = v,
            Slot::Substeps => self.substeps = Some(v.round() as usize),
        }
    }
}

impl Uncertainty {
    /// Every dimension at its lower bound, for `n` joints (the value of the fixed ones).
    fn arm_fixed(&self, n: usize) -> ArmDeviation {
        let encoder = self.encoder_resolution > 0.0;
        ArmDeviation {
            payload: self.payload[0],
            friction_scale: vec![self.friction_scale[0]; n],
            mass_scale: vec![self.mass_scale[0]; n],
            inertia_scale: vec![self.inertia_scale[0]; n],
            disturbance_scale: self.disturbance_scale[0],
            initial_error: Some(vec![-self.initial_error; n]),
            encoder_noise: encoder.then_some(self.encoder_noise[0]),
            seed: 0,
            substeps: self.substeps.map(|s| s[0]),
            encoder_resolution: if encoder { self.encoder_resolution } else { DEFAULT_ENCODER.resolution },
            velocity_cutoff_hz: self.velocity_cutoff_hz,
            reference_amplitude_scale: vec![self.reference_amplitude_scale[0]; n],
            reference_offset: vec![self.reference_offset[0]; n],
            reference_frequency_scale: vec![self.reference_frequency_scale[0]; n],
        }
    }

    /// One random deviation of an `n`-joint arm, drawn as [`Uncertainty::draw`] draws (the
    /// dimensions of [`Uncertainty::dimensions_for`] `n`, in order).
    pub fn draw_arm(&self, n: usize, rng: &mut impl Rng) -> ArmDeviation {
        self.draw_into(&self.dimensions_for(n), self.arm_fixed(n), rng)
    }

    /// The deviation of an `n`-joint arm at a point u of the unit cube, one coordinate per
    /// [`Uncertainty::dimensions_for`] `n` entry.
    pub fn at_arm(&self, n: usize, u: &[f64]) -> Result<ArmDeviation, Error> {
        let dims: Vec<Dimension> = self.dimensions_for(n);
        Self::at_into(&dims, u, self.arm_fixed(n))
    }
}

#[cfg(test)]
mod tests {
    // Applying a deviation is exact arithmetic on exactly representable values.
    #![allow(clippy::float_cmp)]
    use super::*;
    use crate::Deviation;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn wide() -> Uncertainty {
        Uncertainty { substeps: Some([1, 16]), ..Uncertainty::default() }
    }

    /// The 2-link point's fields as n-joint lists, to compare the two points of one box.
    fn as_arm(d: &Deviation) -> ArmDeviation {
        ArmDeviation {
            payload: d.payload,
            friction_scale: d.friction_scale.to_vec(),
            mass_scale: d.mass_scale.to_vec(),
            inertia_scale: d.inertia_scale.to_vec(),
            disturbance_scale: d.disturbance_scale,
            initial_error: d.initial_error.map(|e| e.to_vec()),
            encoder_noise: d.encoder_noise,
            seed: d.seed,
            substeps: d.substeps,
            encoder_resolution: d.encoder_resolution,
            velocity_cutoff_hz: d.velocity_cutoff_hz,
            reference_amplitude_scale: d.reference_amplitude_scale.to_vec(),
            reference_offset: d.reference_offset.to_vec(),
            reference_frequency_scale: d.reference_frequency_scale.to_vec(),
        }
    }

    #[test]
    fn at_two_joints_the_box_draws_and_maps_exactly_as_for_the_two_link_arm() {
        let b = wide();
        assert_eq!(b.dimensions_for(2), b.dimensions());
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(7), ChaCha8Rng::seed_from_u64(7));
        for _ in 0..50 {
            assert_eq!(b.draw_arm(2, &mut r1), as_arm(&b.draw(&mut r2)));
        }
        let d = b.dimensions().len();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..50 {
            let u: Vec<f64> = (0..d).map(|_| rng.random_range(0.0..=1.0)).collect();
            assert_eq!(b.at_arm(2, &u).unwrap(), as_arm(&b.at(&u).unwrap()));
        }
    }

    #[test]
    fn per_joint_fields_are_one_dimension_per_joint() {
        let b = Uncertainty::default();
        // 11 perturbations and 6 reference dimensions at 2 joints: 1 payload + 1 disturbance
        // + 1 encoder noise shared, 4 per joint (friction, mass, inertia, initial error) and
        // 3 per joint of the reference, and the seed.
        for n in 1..=7 {
            let dims = b.dimensions_for(n);
            assert_eq!(dims.len(), 4 + 7 * n, "n = {n}");
            assert!(dims.iter().any(|d| d.name == format!("mass_scale[{n}]")));
            let u = vec![1.0; dims.len()];
            let dev = b.at_arm(n, &u).unwrap();
            assert_eq!(dev.joints(), n);
            dev.validate(n).unwrap();
        }
    }

    #[test]
    fn apply_writes_the_chain_out_and_multiplies_adds_and_replaces() {
        let mut cfg = ArmConfig::preset("puma560-pcc").unwrap();
        let base_chain = cfg.chain_config().unwrap();
        let mut d = ArmDeviation::none(6);
        d.payload = 0.5;
        d.mass_scale[1] = 1.25;
        d.friction_scale[5] = 0.5;
        d.initial_error = Some(vec![0.01; 6]);
        d.reference_offset[2] = 0.1;
        d.reference_amplitude_scale[0] = 0.5;
        d.seed = 3;
        d.encoder_noise = Some(1e-5);
        d.apply(&mut cfg).unwrap();
        assert_eq!(cfg.arm, None);
        let chain = cfg.chain.as_ref().unwrap();
        assert_eq!(chain.links, base_chain.links, "the links are the preset's");
        assert_eq!(chain.payload.mass, base_chain.payload.mass + 0.5);
        assert_eq!(chain.perturbation.mass, [1.0, 1.25, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(chain.perturbation.friction, [1.0, 1.0, 1.0, 1.0, 1.0, 0.5]);
        assert_eq!(cfg.initial.error, vec![0.01; 6]);
        assert_eq!(cfg.sim.seed, 3);
        assert_eq!(cfg.sensor, DEFAULT_ENCODER.with_noise(1e-5));
        let ArmReference::Sine { amplitude, offset, .. } = &cfg.reference else { panic!("a sine preset") };
        assert_eq!(amplitude[0], 0.1);
        assert_eq!(offset[2], -1.2 + 0.1);
        // The deviated config runs.
        cfg.sim.duration = 0.1;
        crate::arm::simulate_arm(&cfg).unwrap();
    }

    #[test]
    fn bad_points_are_refused_naming_the_field_and_leave_the_config_unchanged() {
        let base = ArmConfig::preset("puma560-pcc").unwrap();
        let mut short = ArmDeviation::none(6);
        short.mass_scale.pop();
        let mut zero = ArmDeviation::none(6);
        zero.inertia_scale[3] = 0.0;
        let mut nan = ArmDeviation::none(6);
        nan.reference_offset[0] = f64::NAN;
        for (d, field) in [
            (ArmDeviation::none(2), "friction_scale"),
            (short, "mass_scale"),
            (zero, "inertia_scale[4]"),
            (nan, "reference_offset[1]"),
            (ArmDeviation { payload: -1.0, ..ArmDeviation::none(6) }, "payload"),
        ] {
            let mut cfg = base.clone();
            let e = d.apply(&mut cfg).unwrap_err();
            assert_eq!(e.field(), Some(field), "{e}");
            assert_eq!(cfg, base);
        }
    }
}

//! The uncertainty set: a box of perturbations around a base config ([`Uncertainty`]) and one
//! point of it ([`Deviation`]). Every consumer uses these two types: the tuner's training and
//! held-out scenario sets (drawn with [`Uncertainty::draw`]), the Gymnasium envs'
//! `reset(options=...)` ([`Deviation::set`], [`DEVIATION_OPTIONS`]) and worst-case searches over
//! the box ([`Uncertainty::dimensions`], [`Uncertainty::at`]).
//!
//! Why one file: the box, its dimensions, its draws and the point they produce are one definition
//! (the names, order and ranges that `dimensions` lists are what `at` and `draw` read, and what
//! `Deviation::apply` applies); split, each part would have to be read with the others open.
//!
//! # How a deviation is applied ([`Deviation::apply`])
//! A deviation is *relative to the base config*:
//! - factors multiply the base's own factors: `plant.perturbation.{friction, mass, inertia}[i] *=
//!   friction_scale[i]` (…), `disturbance.scale *= disturbance_scale`, the sine amplitude and
//!   frequency of joint i by `reference_amplitude_scale[i]`, `reference_frequency_scale[i]`;
//! - offsets add: `plant.payload += payload` (kg), the sine offset of joint i `+= reference_offset[i]`;
//! - settings that are not magnitudes replace the base's: `initial.error` (when given),
//!   `sim.seed`, `sim.substeps` (when given) and the sensor: with `encoder_noise` given, the
//!   sensor is the encoder (`encoder_resolution`, `velocity_cutoff_hz`, noise std `encoder_noise`).
//!
//! Why relative: a box means "this much around the arm the base config describes". Overwriting
//! would silently discard a base config's own perturbation (a preset modelling a heavier or
//! stiffer arm) and make the same box mean different arms under different bases. For a base
//! with factors 1 and payload 0 (every built-in preset) both readings give the same bits.
//!
//! When the reference changes, the RBF layout and the nominal inertia M_n are re-derived from the
//! new reference (as the config's resolution does for a fresh config), so the controller is the
//! one a user would get by writing the changed reference into the config.
//!
//! # Drawing and searching
//! Each range `[lo, hi]` is one dimension per joint where the field is per joint. Scale factors
//! and substeps are drawn log-uniformly, everything else uniformly; a range with lo = hi is fixed
//! at lo and draws nothing. [`Uncertainty::dimensions`] lists the varying dimensions in draw order
//! (name, bounds, [`Scale`]); [`Uncertainty::at`] maps a point u of the unit cube to a deviation
//! (u_k = 0 gives lo, u_k = 1 gives hi, exactly).

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::check;
use crate::config::Config;
use crate::error::Error;
use crate::reference::ReferenceConfig;
use crate::sensor::{DEFAULT_ENCODER, SensorConfig};

/// A box of perturbations (the `[scenarios]` table of `tune.toml`). `Default` is the default
/// problem's box: a Scorbot-class arm with unknown payload, friction, masses, inertias and
/// disturbance, a small initial error and an encoder, doing sine motions of a family around the
/// base reference: amplitude ×0.75–1.25, offset ±0.1 rad, frequency ×0.8–1.2 per joint (for
/// the paper's §4.2 sine, 0.1 rad at 0.4 Hz: amplitudes 0.075–0.125 rad, 0.32–0.48 Hz, around
/// operating points within ±0.1 rad). Wider families are a `[scenarios]` setting away: over
/// ×0.5–2 / ±0.2 rad / ×0.5–1.5 the default `tune` also ends robust, at 87 % more torque
/// (docs/tuning.md, "Scenarios").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Uncertainty {
    /// Tip payload added to `plant.payload` (kg).
    pub payload: [f64; 2],
    /// Factor on both friction terms, per joint.
    pub friction_scale: [f64; 2],
    /// Factor on the link masses, per joint.
    pub mass_scale: [f64; 2],
    /// Factor on the link inertias, per joint.
    pub inertia_scale: [f64; 2],
    /// Factor on the disturbance amplitude.
    pub disturbance_scale: [f64; 2],
    /// Largest |initial error| per joint (rad); drawn uniformly in ±this.
    pub initial_error: f64,
    /// Encoder on every drawn deviation: quantisation step (rad/count); 0 keeps the base sensor.
    pub encoder_resolution: f64,
    /// Cut-off of the encoder's velocity filter (Hz).
    pub velocity_cutoff_hz: f64,
    /// Range of the encoder's Gaussian position noise std (rad).
    pub encoder_noise: [f64; 2],
    /// Factor on the sine reference's amplitude, per joint.
    pub reference_amplitude_scale: [f64; 2],
    /// Added to the sine reference's offset (operating point), per joint (rad).
    pub reference_offset: [f64; 2],
    /// Factor on the sine reference's frequency, per joint.
    pub reference_frequency_scale: [f64; 2],
    /// RK4 substeps per sample period; `None` keeps the base config's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub substeps: Option<[usize; 2]>,
}

fn is_unit(r: &[f64; 2]) -> bool {
    r.iter().all(|x| x.to_bits() == 1.0f64.to_bits())
}

fn is_zero(r: &[f64; 2]) -> bool {
    r.iter().all(|x| x.to_bits() == 0.0f64.to_bits())
}

impl Default for Uncertainty {
    fn default() -> Self {
        Self {
            payload: [0.0, 1.0],
            friction_scale: [0.5, 2.0],
            mass_scale: [0.8, 1.2],
            inertia_scale: [0.8, 1.2],
            disturbance_scale: [0.5, 2.0],
            initial_error: 0.05,
            encoder_resolution: DEFAULT_ENCODER.resolution,
            velocity_cutoff_hz: DEFAULT_ENCODER.velocity_cutoff_hz,
            encoder_noise: [0.0, 1e-4],
            reference_amplitude_scale: [0.75, 1.25],
            reference_offset: [-0.1, 0.1],
            reference_frequency_scale: [0.8, 1.2],
            substeps: None,
        }
    }
}

/// How a dimension is drawn and searched.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Uniform in [lo, hi].
    Linear,
    /// Uniform in [ln lo, ln hi] (0 < lo).
    Log,
}

/// Which field of a point of the box a dimension sets (joint index where per joint).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Slot {
    Payload,
    Friction(usize),
    Mass(usize),
    Inertia(usize),
    Disturbance,
    InitialError(usize),
    EncoderNoise,
    Seed,
    ReferenceAmplitude(usize),
    ReferenceOffset(usize),
    ReferenceFrequency(usize),
    Substeps,
}

/// One varying dimension of the box.
#[derive(Clone, Debug, PartialEq)]
pub struct Dimension {
    /// The deviation field it sets, with a 1-based joint index where per joint:
    /// `friction_scale[2]`.
    pub name: String,
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
    pub(crate) slot: Slot,
}

/// A point of the box as one kind of arm holds it: the 2-link [`Deviation`] or the n-joint
/// [`crate::arm::ArmDeviation`]. The box fills either through this, so both are drawn and
/// searched by the same law, in the same order, under the same names.
pub(crate) trait BoxPoint {
    /// Set the field `slot` names to `v`.
    fn set_slot(&mut self, slot: Slot, v: f64);
}

impl Dimension {
    /// The value at u ∈ [0, 1]: exactly `lo` at 0 and `hi` at 1.
    pub fn at(&self, u: f64) -> f64 {
        if u >= 1.0 {
            return self.hi;
        }
        match self.scale {
            Scale::Linear => self.lo + (self.hi - self.lo) * u,
            Scale::Log => self.lo * (self.hi / self.lo).powf(u),
        }
    }

    pub(crate) fn draw(&self, rng: &mut impl Rng) -> f64 {
        match (self.slot, self.scale) {
            // A fraction of 1e9 (the draw the scenario sets have always made).
            (Slot::Seed, _) => rng.random_range(0.0..=1.0) * self.hi,
            (_, Scale::Linear) => rng.random_range(self.lo..=self.hi),
            (_, Scale::Log) => rng.random_range(self.lo.ln()..=self.hi.ln()).exp(),
        }
    }
}

/// Largest `initial_error` of a box (rad): half a turn; a larger error of a revolute joint is
/// the same pose as a smaller one.
const MAX_INITIAL_ERROR: f64 = std::f64::consts::PI;

/// Noise seeds are drawn from [0, this).
const SEED_RANGE: f64 = 1e9;

impl Uncertainty {
    /// The box with no perturbation at all: every draw is [`Deviation::none`] but for its seed.
    pub fn none() -> Self {
        Self {
            payload: [0.0; 2],
            friction_scale: [1.0; 2],
            mass_scale: [1.0; 2],
            inertia_scale: [1.0; 2],
            disturbance_scale: [1.0; 2],
            initial_error: 0.0,
            encoder_resolution: 0.0,
            encoder_noise: [0.0; 2],
            reference_amplitude_scale: [1.0; 2],
            reference_offset: [0.0; 2],
            reference_frequency_scale: [1.0; 2],
            ..Self::default()
        }
    }

    /// Check every range; errors name `path.field`.
    pub fn validate(&self, path: &str) -> Result<(), Error> {
        let range = |name: &str, r: [f64; 2], lo_rule: &str| -> Result<(), Error> {
            let ok_lo = match lo_rule {
                "> 0" => r[0] > 0.0,
                "≥ 0" => r[0] >= 0.0,
                _ => true,
            };
            // The width too: a draw is lo + (hi − lo)·u, and an infinite width has no draws.
            if ok_lo && r[0] <= r[1] && (r[1] - r[0]).is_finite() {
                Ok(())
            } else {
                let rule = if lo_rule.is_empty() { String::new() } else { format!(", lo {lo_rule}") };
                Err(Error::invalid(
                    format!("{path}.{name}"),
                    format!("[{}, {}]", r[0], r[1]),
                    format!("[lo, hi] with lo ≤ hi, finite, hi − lo finite{rule}"),
                ))
            }
        };
        range("payload", self.payload, "≥ 0")?;
        range("friction_scale", self.friction_scale, "> 0")?;
        range("mass_scale", self.mass_scale, "> 0")?;
        range("inertia_scale", self.inertia_scale, "> 0")?;
        range("disturbance_scale", self.disturbance_scale, "> 0")?;
        if !(0.0..=MAX_INITIAL_ERROR).contains(&self.initial_error) {
            return Err(Error::invalid(
                format!("{path}.initial_error"),
                // Debug: 1e308, not its 309 digits.
                format!("{:?}", self.initial_error),
                "in [0, π] rad (the largest |initial error| per joint)",
            ));
        }
        check::non_negative(format_args!("{path}.encoder_resolution"), self.encoder_resolution)?;
        check::positive(format_args!("{path}.velocity_cutoff_hz"), self.velocity_cutoff_hz)?;
        range("encoder_noise", self.encoder_noise, "≥ 0")?;
        range("reference_amplitude_scale", self.reference_amplitude_scale, "> 0")?;
        range("reference_offset", self.reference_offset, "")?;
        range("reference_frequency_scale", self.reference_frequency_scale, "> 0")?;
        if let Some([lo, hi]) = self.substeps
            && !(1 <= lo && lo <= hi && hi <= 10_000)
        {
            return Err(Error::invalid(format!("{path}.substeps"), format!("[{lo}, {hi}]"), "1 ≤ lo ≤ hi ≤ 10000"));
        }
        Ok(())
    }

    /// The varying dimensions of the 2-link arm ([`Uncertainty::dimensions_for`] 2 joints).
    pub fn dimensions(&self) -> Vec<Dimension> {
        self.dimensions_for(2)
    }

    /// The varying dimensions (lo < hi) for an arm of `joints` joints, in the order
    /// [`Uncertainty::draw`] draws them: each per-joint field is one dimension per joint. The
    /// noise seed is always one (a fraction of 10⁹, truncated); the encoder noise is one only
    /// when `encoder_resolution` > 0.
    pub fn dimensions_for(&self, joints: usize) -> Vec<Dimension> {
        let mut out = Vec::new();
        let mut push = |name: String, r: [f64; 2], scale: Scale, slot: Slot| {
            if r[1] > r[0] {
                out.push(Dimension { name, lo: r[0], hi: r[1], scale, slot });
            }
        };
        let joint = |name: &str, j: usize| format!("{name}[{}]", j + 1);
        push("payload".into(), self.payload, Scale::Linear, Slot::Payload);
        for j in 0..joints {
            push(joint("friction_scale", j), self.friction_scale, Scale::Log, Slot::Friction(j));
        }
        for j in 0..joints {
            push(joint("mass_scale", j), self.mass_scale, Scale::Log, Slot::Mass(j));
        }
        for j in 0..joints {
            push(joint("inertia_scale", j), self.inertia_scale, Scale::Log, Slot::Inertia(j));
        }
        push("disturbance_scale".into(), self.disturbance_scale, Scale::Log, Slot::Disturbance);
        let e = self.initial_error;
        for j in 0..joints {
            push(joint("initial_error", j), [-e, e], Scale::Linear, Slot::InitialError(j));
        }
        if self.encoder_resolution > 0.0 {
            push("encoder_noise".into(), self.encoder_noise, Scale::Linear, Slot::EncoderNoise);
        }
        push("seed".into(), [0.0, SEED_RANGE], Scale::Linear, Slot::Seed);
        for j in 0..joints {
            push(
                joint("reference_amplitude_scale", j),
                self.reference_amplitude_scale,
                Scale::Log,
                Slot::ReferenceAmplitude(j),
            );
        }
        for j in 0..joints {
            push(joint("reference_offset", j), self.reference_offset, Scale::Linear, Slot::ReferenceOffset(j));
        }
        for j in 0..joints {
            push(
                joint("reference_frequency_scale", j),
                self.reference_frequency_scale,
                Scale::Log,
                Slot::ReferenceFrequency(j),
            );
        }
        if let Some([lo, hi]) = self.substeps {
            push("substeps".into(), [lo as f64, hi as f64], Scale::Log, Slot::Substeps);
        }
        out
    }

    /// One random deviation: every varying dimension drawn in [`Uncertainty::dimensions`]' order.
    pub fn draw(&self, rng: &mut impl Rng) -> Deviation {
        self.draw_into(&self.dimensions(), self.fixed(), rng)
    }

    /// `fixed` with every dimension of `dims` drawn, in order.
    pub(crate) fn draw_into<P: BoxPoint>(&self, dims: &[Dimension], mut fixed: P, rng: &mut impl Rng) -> P {
        for dim in dims {
            fixed.set_slot(dim.slot, dim.draw(rng));
        }
        fixed
    }

    /// The deviation at a point u of the unit cube [0, 1]^n, one coordinate per
    /// [`Uncertainty::dimensions`] entry.
    pub fn at(&self, u: &[f64]) -> Result<Deviation, Error> {
        Self::at_into(&self.dimensions(), u, self.fixed())
    }

    /// `fixed` with dimension k of `dims` set to its value at u_k; u must hold one coordinate
    /// in [0, 1] per dimension.
    pub(crate) fn at_into<P: BoxPoint>(dims: &[Dimension], u: &[f64], mut d: P) -> Result<P, Error> {
        if u.len() != dims.len() {
            return Err(Error::invalid(
                "u",
                format!("{} coordinates", u.len()),
                format!("{} (one per dimension)", dims.len()),
            ));
        }
        for (k, (dim, &x)) in dims.iter().zip(u).enumerate() {
            if !(0.0..=1.0).contains(&x) {
                return Err(Error::invalid(format!("u[{}] ({})", k + 1, dim.name), x, "in [0, 1]"));
            }
            d.set_slot(dim.slot, dim.at(x));
        }
        Ok(d)
    }

    /// Every dimension at its lower bound (the value of the fixed ones).
    fn fixed(&self) -> Deviation {
        let encoder = self.encoder_resolution > 0.0;
        Deviation {
            payload: self.payload[0],
            friction_scale: [self.friction_scale[0]; 2],
            mass_scale: [self.mass_scale[0]; 2],
            inertia_scale: [self.inertia_scale[0]; 2],
            disturbance_scale: self.disturbance_scale[0],
            initial_error: Some([-self.initial_error; 2]),
            encoder_noise: encoder.then_some(self.encoder_noise[0]),
            seed: 0,
            substeps: self.substeps.map(|s| s[0]),
            encoder_resolution: if encoder { self.encoder_resolution } else { DEFAULT_ENCODER.resolution },
            velocity_cutoff_hz: self.velocity_cutoff_hz,
            reference_amplitude_scale: [self.reference_amplitude_scale[0]; 2],
            reference_offset: [self.reference_offset[0]; 2],
            reference_frequency_scale: [self.reference_frequency_scale[0]; 2],
        }
    }
}

/// One point of an [`Uncertainty`] box: how one scenario or episode deviates from the base
/// config (see the module docs for the semantics). `Default` is [`Deviation::none`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Deviation {
    /// Tip payload added to `plant.payload` (kg, ≥ 0).
    pub payload: f64,
    /// Factors on `plant.perturbation.friction` (> 0).
    pub friction_scale: [f64; 2],
    /// Factors on `plant.perturbation.mass` (> 0).
    pub mass_scale: [f64; 2],
    /// Factors on `plant.perturbation.inertia` (> 0).
    pub inertia_scale: [f64; 2],
    /// Factor on `disturbance.scale` (≥ 0).
    pub disturbance_scale: f64,
    /// Replaces `initial.error` (rad); `None` keeps the base's.
    pub initial_error: Option<[f64; 2]>,
    /// Encoder noise std (rad): the sensor becomes the encoder below with this noise; `None`
    /// keeps the base sensor.
    pub encoder_noise: Option<f64>,
    /// Replaces `sim.seed` (sensor and disturbance noise).
    pub seed: u64,
    /// Replaces `sim.substeps` (RK4 substeps per sample period).
    pub substeps: Option<usize>,
    /// Quantisation step of the encoder (rad/count), used with `encoder_noise`.
    #[serde(skip_serializing_if = "is_default_resolution")]
    pub encoder_resolution: f64,
    /// Velocity-filter cut-off of the encoder (Hz), used with `encoder_noise`.
    #[serde(skip_serializing_if = "is_default_cutoff")]
    pub velocity_cutoff_hz: f64,
    /// Factors on the reference's amplitude per joint (sine amplitude; a circle's radius and a
    /// point-to-point travel take one factor for both joints).
    #[serde(skip_serializing_if = "is_unit")]
    pub reference_amplitude_scale: [f64; 2],
    /// Added to the sine reference's offset per joint (rad); a point-to-point move shifts both
    /// poses; a circle takes none.
    #[serde(skip_serializing_if = "is_zero")]
    pub reference_offset: [f64; 2],
    /// Factors on the reference's frequency per joint (sine ω; a circle's ω and a point-to-point
    /// 1 / move time take one factor for both joints).
    #[serde(skip_serializing_if = "is_unit")]
    pub reference_frequency_scale: [f64; 2],
}

fn is_default_resolution(x: &f64) -> bool {
    x.to_bits() == DEFAULT_ENCODER.resolution.to_bits()
}

fn is_default_cutoff(x: &f64) -> bool {
    x.to_bits() == DEFAULT_ENCODER.velocity_cutoff_hz.to_bits()
}

impl Default for Deviation {
    fn default() -> Self {
        Self::none()
    }
}

/// How a deviation field is given from outside ([`Deviation::set`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OptionKind {
    /// One number.
    Number,
    /// One integer (≥ 0).
    Integer,
    /// One number per joint (one number means both); drawn per joint.
    PerJoint,
    /// One number per joint (one number means both); drawn once for both joints, since a circle
    /// or point-to-point reference takes a single factor.
    Shared,
}

/// The options that set a deviation from outside (the Gymnasium envs' `reset(options=...)` and
/// `randomize` keys), in the order the envs draw them; the noise seed is set by `reset(seed=...)`.
pub const DEVIATION_OPTIONS: [(&str, OptionKind); 13] = [
    ("initial_error", OptionKind::PerJoint),
    ("friction_scale", OptionKind::PerJoint),
    ("mass_scale", OptionKind::PerJoint),
    ("inertia_scale", OptionKind::PerJoint),
    ("payload", OptionKind::Number),
    ("disturbance_scale", OptionKind::Number),
    ("reference_amplitude_scale", OptionKind::Shared),
    ("reference_frequency_scale", OptionKind::Shared),
    ("encoder_noise", OptionKind::Number),
    ("reference_offset", OptionKind::PerJoint),
    ("encoder_resolution", OptionKind::Number),
    ("velocity_cutoff_hz", OptionKind::Number),
    ("substeps", OptionKind::Integer),
];

/// Renamed options: (old name, new name). The old names are not read; they are only known so
/// that [`Deviation::option_kind`] refuses them with an error naming the new name.
pub const RENAMED_OPTIONS: [(&str, &str); 1] = [("sensor_noise_std", "encoder_noise")];

/// A value given for one option.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OptionValue {
    Integer(u64),
    Numbers([f64; 2]),
}

impl Deviation {
    /// No change at all, seed 0.
    pub fn none() -> Self {
        Self {
            payload: 0.0,
            friction_scale: [1.0; 2],
            mass_scale: [1.0; 2],
            inertia_scale: [1.0; 2],
            disturbance_scale: 1.0,
            initial_error: None,
            encoder_noise: None,
            seed: 0,
            substeps: None,
            encoder_resolution: DEFAULT_ENCODER.resolution,
            velocity_cutoff_hz: DEFAULT_ENCODER.velocity_cutoff_hz,
            reference_amplitude_scale: [1.0; 2],
            reference_offset: [0.0; 2],
            reference_frequency_scale: [1.0; 2],
        }
    }

    /// The kind of the option `name`, or an error: naming the new name of a renamed option (see
    /// [`RENAMED_OPTIONS`]), listing the known ones for any other unknown name.
    pub fn option_kind(name: &str) -> Result<OptionKind, Error> {
        if name == "seed" {
            return Ok(OptionKind::Integer);
        }
        if let Some((_, new)) = RENAMED_OPTIONS.iter().find(|(old, _)| *old == name) {
            return Err(Error::invalid("option", name, format!("`{new}` (renamed; the old name is not read)")));
        }
        DEVIATION_OPTIONS.iter().find(|(n, _)| *n == name).map(|(_, k)| *k).ok_or_else(|| {
            let known: Vec<&str> = DEVIATION_OPTIONS.iter().map(|(n, _)| *n).collect();
            Error::invalid("option", name, format!("one of seed, {}", known.join(", ")))
        })
    }

    /// Set one field by its option name (see [`DEVIATION_OPTIONS`]; also `seed`). Unknown and
    /// renamed names are errors (see [`Deviation::option_kind`]). `Numbers` holds one value per
    /// joint; for a [`OptionKind::Number`] option its first value is used.
    pub fn set(&mut self, name: &str, value: OptionValue) -> Result<(), Error> {
        let kind = Self::option_kind(name)?;
        let expected = match kind {
            OptionKind::Integer => "an integer ≥ 0",
            OptionKind::Number => "a number",
            OptionKind::PerJoint | OptionKind::Shared => "a number or two numbers",
        };
        let (int, pair) = match (kind, value) {
            (OptionKind::Integer, OptionValue::Integer(i)) => (i, [0.0; 2]),
            (OptionKind::Integer, _) | (_, OptionValue::Integer(_)) => {
                let shown = match value {
                    OptionValue::Integer(i) => i.to_string(),
                    OptionValue::Numbers(v) => format!("{v:?}"),
                };
                return Err(Error::invalid(name, shown, expected));
            }
            (_, OptionValue::Numbers(v)) => (0, v),
        };
        let x = pair[0];
        match name {
            "seed" => self.seed = int,
            "substeps" => {
                self.substeps =
                    Some(usize::try_from(int).map_err(|_| Error::invalid(name, int, "an integer in 1..=10000"))?)
            }
            "initial_error" => self.initial_error = Some(pair),
            "friction_scale" => self.friction_scale = pair,
            "mass_scale" => self.mass_scale = pair,
            "inertia_scale" => self.inertia_scale = pair,
            "payload" => self.payload = x,
            "disturbance_scale" => self.disturbance_scale = x,
            "reference_amplitude_scale" => self.reference_amplitude_scale = pair,
            "reference_frequency_scale" => self.reference_frequency_scale = pair,
            "reference_offset" => self.reference_offset = pair,
            "encoder_noise" => self.encoder_noise = Some(x),
            "encoder_resolution" => self.encoder_resolution = x,
            "velocity_cutoff_hz" => self.velocity_cutoff_hz = x,
            other => return Err(Error::invalid("option", other, "a field of DEVIATION_OPTIONS")),
        }
        Ok(())
    }
}

impl BoxPoint for Deviation {
    fn set_slot(&mut self, slot: Slot, v: f64) {
        match slot {
            Slot::Payload => self.payload = v,
            Slot::Friction(j) => self.friction_scale[j] = v,
            Slot::Mass(j) => self.mass_scale[j] = v,
            Slot::Inertia(j) => self.inertia_scale[j] = v,
            Slot::Disturbance => self.disturbance_scale = v,
            Slot::InitialError(j) => {
                let mut e = self.initial_error.unwrap_or_default();
                e[j] = v;
                self.initial_error = Some(e);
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

impl Deviation {
    /// Check every field; errors name it.
    pub fn validate(&self) -> Result<(), Error> {
        check::non_negative("payload", self.payload)?;
        for (name, v) in [
            ("friction_scale", self.friction_scale),
            ("mass_scale", self.mass_scale),
            ("inertia_scale", self.inertia_scale),
            ("reference_amplitude_scale", self.reference_amplitude_scale),
            ("reference_frequency_scale", self.reference_frequency_scale),
        ] {
            for (i, x) in v.iter().enumerate() {
                check::positive(format_args!("{name}[{}]", i + 1), *x)?;
            }
        }
        check::all_finite("reference_offset", &self.reference_offset)?;
        check::non_negative("disturbance_scale", self.disturbance_scale)?;
        if let Some(e) = self.initial_error {
            check::all_finite("initial_error", &e)?;
        }
        if let Some(std) = self.encoder_noise {
            check::non_negative("encoder_noise", std)?;
            check::positive("encoder_resolution", self.encoder_resolution)?;
            check::positive("velocity_cutoff_hz", self.velocity_cutoff_hz)?;
        }
        if let Some(n) = self.substeps
            && !(1..=10_000).contains(&n)
        {
            return Err(Error::invalid("substeps", n, "1..=10000"));
        }
        Ok(())
    }

    /// Whether the deviation changes the reference (then the RBF layout and M_n are re-derived).
    fn changes_reference(&self) -> bool {
        !(is_unit(&self.reference_amplitude_scale)
            && is_unit(&self.reference_frequency_scale)
            && is_zero(&self.reference_offset))
    }

    /// Apply to `cfg` as the module docs say. The result is not resolved: callers resolve and
    /// validate it (the rollout does).
    pub fn apply(&self, cfg: &mut Config) -> Result<(), Error> {
        self.validate()?;
        // The reference first: it is the only part that can still refuse the deviation, and
        // `cfg` is left unchanged when it does.
        if self.changes_reference() {
            self.apply_reference(&mut cfg.reference)?;
            cfg.controller.follow_reference();
        }
        let p = &mut cfg.plant;
        p.payload += self.payload;
        for i in 0..2 {
            p.perturbation.friction[i] *= self.friction_scale[i];
            p.perturbation.mass[i] *= self.mass_scale[i];
            p.perturbation.inertia[i] *= self.inertia_scale[i];
        }
        cfg.disturbance.scale *= self.disturbance_scale;
        if let Some(e) = self.initial_error {
            cfg.initial.error = e;
        }
        cfg.sim.seed = self.seed;
        if let Some(n) = self.substeps {
            cfg.sim.substeps = n;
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

    fn apply_reference(&self, r: &mut ReferenceConfig) -> Result<(), Error> {
        let (sa, so, sf) = (self.reference_amplitude_scale, self.reference_offset, self.reference_frequency_scale);
        let shared = |name: &str, v: [f64; 2]| -> Result<f64, Error> {
            if v[0].to_bits() == v[1].to_bits() {
                Ok(v[0])
            } else {
                Err(Error::invalid(
                    name,
                    format!("{v:?}"),
                    "one factor for both joints with a circle or point-to-point reference",
                ))
            }
        };
        match r {
            ReferenceConfig::Sine { amplitude, omega, offset, .. } => {
                for i in 0..2 {
                    amplitude[i] *= sa[i];
                    omega[i] *= sf[i];
                    offset[i] += so[i];
                }
            }
            ReferenceConfig::Circle { radius, omega, .. } => {
                if !is_zero(&so) {
                    return Err(Error::invalid(
                        "reference_offset",
                        format!("{so:?}"),
                        "[0, 0] with a circle reference",
                    ));
                }
                let (a, f) = (shared("reference_amplitude_scale", sa)?, shared("reference_frequency_scale", sf)?);
                *radius *= a;
                *omega *= f;
            }
            ReferenceConfig::PointToPoint { start, end, move_time, .. } => {
                let (a, f) = (shared("reference_amplitude_scale", sa)?, shared("reference_frequency_scale", sf)?);
                for i in 0..2 {
                    end[i] = start[i] + a * (end[i] - start[i]) + so[i];
                    start[i] += so[i];
                }
                *move_time /= f;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    // Applying a deviation is exact arithmetic on exactly representable values.
    #![allow(clippy::float_cmp)]
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn wide() -> Uncertainty {
        Uncertainty {
            reference_amplitude_scale: [0.75, 1.25],
            reference_offset: [-0.1, 0.1],
            reference_frequency_scale: [0.8, 1.2],
            substeps: Some([1, 16]),
            ..Uncertainty::default()
        }
    }

    /// The value of the field a dimension sets.
    fn value(d: &Deviation, slot: Slot) -> f64 {
        match slot {
            Slot::Payload => d.payload,
            Slot::Friction(j) => d.friction_scale[j],
            Slot::Mass(j) => d.mass_scale[j],
            Slot::Inertia(j) => d.inertia_scale[j],
            Slot::Disturbance => d.disturbance_scale,
            Slot::InitialError(j) => d.initial_error.unwrap()[j],
            Slot::EncoderNoise => d.encoder_noise.unwrap(),
            Slot::Seed => d.seed as f64,
            Slot::ReferenceAmplitude(j) => d.reference_amplitude_scale[j],
            Slot::ReferenceOffset(j) => d.reference_offset[j],
            Slot::ReferenceFrequency(j) => d.reference_frequency_scale[j],
            Slot::Substeps => d.substeps.unwrap() as f64,
        }
    }

    #[test]
    fn unit_cube_corners_are_the_bounds() {
        let b = wide();
        let dims = b.dimensions();
        for (k, dim) in dims.iter().enumerate() {
            for (u, bound) in [(0.0, dim.lo), (1.0, dim.hi)] {
                let mut x = vec![0.5; dims.len()];
                x[k] = u;
                let got = value(&b.at(&x).unwrap(), dim.slot);
                assert_eq!(got.to_bits(), bound.to_bits(), "{} at u = {u}: {got} vs {bound}", dim.name);
            }
        }
    }

    #[test]
    fn every_varying_field_is_a_dimension() {
        let names: Vec<String> = wide().dimensions().into_iter().map(|d| d.name).collect();
        assert_eq!(names.len(), 19, "{names:?}");
        assert_eq!(Uncertainty::default().dimensions().len(), 18, "11 perturbations, the seed, 6 of the reference");
        assert_eq!(Uncertainty::none().dimensions().len(), 1, "only the seed varies");
        assert!(names.iter().any(|n| n == "reference_offset[2]"));
    }

    #[test]
    fn draws_stay_inside_the_box() {
        let b = wide();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let d = b.draw(&mut rng);
            assert!((0.0..=1.0).contains(&d.payload));
            assert!(d.friction_scale.iter().all(|x| (0.5..=2.0).contains(x)));
            assert!(d.reference_offset.iter().all(|x| (-0.2..=0.2).contains(x)));
            assert!(d.substeps.is_some_and(|n| (1..=16).contains(&n)));
            assert!(d.seed < 1_000_000_000);
            d.validate().unwrap();
        }
    }

    #[test]
    fn the_unit_cube_needs_one_coordinate_in_range_per_dimension() {
        let b = Uncertainty::default();
        let n = b.dimensions().len();
        assert!(b.at(&vec![0.5; n - 1]).is_err());
        let mut u = vec![0.5; n];
        u[0] = 1.5;
        let e = b.at(&u).unwrap_err().to_string();
        assert!(e.contains("payload"), "{e}");
    }

    #[test]
    fn apply_multiplies_adds_and_replaces() {
        let mut cfg = Config::preset("paper-exp-sine-pcc").unwrap().into_inner();
        cfg.plant.perturbation.friction = [2.0, 2.0];
        cfg.plant.payload = 0.5;
        let d = Deviation {
            payload: 0.25,
            friction_scale: [1.5, 0.5],
            initial_error: Some([0.01, -0.02]),
            encoder_noise: Some(1e-5),
            seed: 9,
            reference_offset: [0.1, 0.0],
            ..Deviation::none()
        };
        d.apply(&mut cfg).unwrap();
        assert_eq!(cfg.plant.perturbation.friction, [3.0, 1.0]);
        assert_eq!(cfg.plant.payload, 0.75);
        assert_eq!(cfg.initial.error, [0.01, -0.02]);
        assert_eq!(cfg.sim.seed, 9);
        assert_eq!(cfg.sensor, DEFAULT_ENCODER.with_noise(1e-5));
        let ReferenceConfig::Sine { offset, .. } = cfg.reference else { panic!("a sine preset") };
        assert_eq!(offset, [0.1, 0.0]);
        crate::Resolved::new(cfg).unwrap();
    }

    #[test]
    fn bad_fields_are_named() {
        let mut cfg = Config::preset("paper-exp-circle-pcc").unwrap().into_inner();
        for (d, field) in [
            (Deviation { payload: -1.0, ..Deviation::none() }, "payload"),
            (Deviation { mass_scale: [1.0, 0.0], ..Deviation::none() }, "mass_scale[2]"),
            (Deviation { reference_amplitude_scale: [1.0, 2.0], ..Deviation::none() }, "reference_amplitude_scale"),
            (Deviation { reference_offset: [0.1, 0.0], ..Deviation::none() }, "reference_offset"),
        ] {
            let e = d.apply(&mut cfg).unwrap_err();
            assert_eq!(e.field(), Some(field), "{e}");
        }
        let bad = Uncertainty { friction_scale: [0.0, 2.0], ..Uncertainty::default() };
        assert_eq!(bad.validate("scenarios").unwrap_err().field(), Some("scenarios.friction_scale"));
    }

    #[test]
    fn options_cover_every_settable_field() {
        let mut d = Deviation::none();
        for (name, kind) in DEVIATION_OPTIONS {
            let v = match kind {
                OptionKind::Integer => OptionValue::Integer(2),
                _ => OptionValue::Numbers([0.5, 0.5]),
            };
            d.set(name, v).unwrap();
        }
        assert_ne!(d, Deviation::none());
        assert!(d.set("bogus", OptionValue::Numbers([1.0; 2])).unwrap_err().to_string().contains("bogus"));
        assert!(d.set("payload", OptionValue::Integer(1)).is_err());
    }

    #[test]
    fn renamed_options_are_refused_naming_the_new_name() {
        for (old, new) in RENAMED_OPTIONS {
            let mut d = Deviation::none();
            let e = d.set(old, OptionValue::Numbers([2e-5; 2])).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(&format!("`{new}`")) && msg.contains("renamed"), "{msg}");
            assert_eq!(d, Deviation::none(), "the old name sets nothing");
            assert_eq!(Deviation::option_kind(old).unwrap_err(), e);
            assert!(
                DEVIATION_OPTIONS.iter().any(|(n, _)| *n == new) && DEVIATION_OPTIONS.iter().all(|(n, _)| *n != old)
            );
        }
        let e = Deviation::none().set("sensor_noise_std", OptionValue::Numbers([2e-5; 2])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid `option` = sensor_noise_std: expected `encoder_noise` (renamed; the old name is not read)"
        );
    }
}
